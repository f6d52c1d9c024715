//! Bindings of `retempo_core::warp`: the C2 time warp.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use retempo_core::TimeWarp;

use crate::{slice as contiguous, to_py};

/// The C2 time warp through beat times: d^nu u / dtau^nu at `tau` (nu 0..3).
#[pyfunction]
#[pyo3(signature = (beat_times, tau, nu=0))]
fn warp_evaluate<'py>(
    py: Python<'py>,
    beat_times: PyReadonlyArray1<'py, f64>,
    tau: PyReadonlyArray1<'py, f64>,
    nu: u32,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let warp = TimeWarp::new(contiguous("beat_times", &beat_times)?).map_err(to_py)?;
    let t = contiguous("tau", &tau)?;
    let mut out = vec![0.0; t.len()];
    warp.evaluate(t, nu, &mut out).map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

/// The C2 time warp through beat times, kept for repeated use (a
/// [`retempo.BeatGrid`] maps seconds to beats with it).
#[pyclass(name = "TimeWarp", module = "retempo._core", frozen)]
pub struct PyTimeWarp {
    inner: TimeWarp,
}

#[pymethods]
impl PyTimeWarp {
    #[new]
    fn new(beat_times: PyReadonlyArray1<'_, f64>) -> PyResult<Self> {
        let inner = TimeWarp::new(contiguous("beat_times", &beat_times)?).map_err(to_py)?;
        Ok(Self { inner })
    }

    /// d^nu u / dtau^nu [beat/s^nu] at the output times `tau` [s] (nu 0..3).
    #[pyo3(signature = (tau, nu=0))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        tau: PyReadonlyArray1<'py, f64>,
        nu: u32,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let t = contiguous("tau", &tau)?;
        let mut out = vec![0.0; t.len()];
        self.inner.evaluate(t, nu, &mut out).map_err(to_py)?;
        Ok(out.into_pyarray(py))
    }

    /// The times [s] at which the warp reaches the beats `u`.
    fn inverse<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let uu = contiguous("u", &u)?;
        let mut out = vec![0.0; uu.len()];
        self.inner.inverse_many(uu, &mut out).map_err(to_py)?;
        Ok(out.into_pyarray(py))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTimeWarp>()?;
    m.add_function(wrap_pyfunction!(warp_evaluate, m)?)?;
    Ok(())
}
