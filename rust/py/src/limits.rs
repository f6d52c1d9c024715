//! Bindings of `retempo_core::limits`: joint limits as one object, validated
//! once and passed to every kernel that checks them.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use retempo_core::limits::Limits;

use crate::{slice, to_py};

/// Per-joint limits, owned: lower and upper positions [rad], velocities
/// [rad/s] and optionally accelerations [rad/s^2]. Infinite position limits
/// mean unbounded; NaN, `lower > upper` and limits <= 0 are refused here.
#[pyclass(name = "Limits", module = "retempo._core", frozen)]
pub struct PyLimits {
    lower: Vec<f64>,
    upper: Vec<f64>,
    velocity: Vec<f64>,
    acceleration: Option<Vec<f64>>,
}

impl PyLimits {
    /// The borrowed view the core's kernels take.
    pub(crate) fn view(&self) -> Limits<'_> {
        Limits {
            lower: &self.lower,
            upper: &self.upper,
            velocity: &self.velocity,
            acceleration: self.acceleration.as_deref(),
        }
    }

    pub(crate) fn joints(&self) -> usize {
        self.lower.len()
    }
}

#[pymethods]
impl PyLimits {
    #[new]
    #[pyo3(signature = (lower, upper, velocity, acceleration=None))]
    fn new(
        lower: PyReadonlyArray1<'_, f64>,
        upper: PyReadonlyArray1<'_, f64>,
        velocity: PyReadonlyArray1<'_, f64>,
        acceleration: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let out = Self {
            lower: slice("lower", &lower)?.to_vec(),
            upper: slice("upper", &upper)?.to_vec(),
            velocity: slice("velocity", &velocity)?.to_vec(),
            acceleration: acceleration
                .map(|a| slice("acceleration", &a).map(<[f64]>::to_vec))
                .transpose()?,
        };
        out.view().validate(out.joints()).map_err(to_py)?;
        Ok(out)
    }

    /// The number of joints.
    #[getter]
    fn joints_count(&self) -> usize {
        self.joints()
    }

    /// Lower position limits [rad].
    #[getter]
    fn lower<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.lower.clone().into_pyarray(py)
    }

    /// Upper position limits [rad].
    #[getter]
    fn upper<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.upper.clone().into_pyarray(py)
    }

    /// Velocity limits [rad/s].
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.velocity.clone().into_pyarray(py)
    }

    /// Acceleration limits [rad/s^2], or None.
    #[getter]
    fn acceleration<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.acceleration.clone().map(|a| a.into_pyarray(py))
    }

    /// The same limits with velocities and accelerations times `factor`
    /// (in (0, 1]), as a plan that keeps a share of them needs.
    fn scaled_rates(&self, factor: f64) -> PyResult<Self> {
        if !(factor > 0.0 && factor <= 1.0) {
            return Err(crate::error(
                format!("factor: must be in (0, 1], got {factor}"),
                Some("factor"),
                None,
                None,
            ));
        }
        Ok(Self {
            lower: self.lower.clone(),
            upper: self.upper.clone(),
            velocity: self.velocity.iter().map(|v| v * factor).collect(),
            acceleration: self
                .acceleration
                .as_ref()
                .map(|a| a.iter().map(|v| v * factor).collect()),
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "Limits({} joints{})",
            self.joints(),
            if self.acceleration.is_some() {
                ", with accelerations"
            } else {
                ""
            }
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyLimits>()?;
    Ok(())
}
