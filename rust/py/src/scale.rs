//! Bindings of `retempo_core::scale`: the temporal-scaling kernel (Sec. III-B).

use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use retempo_core::scale::{self, Curve, Options, Scaled, Status};
use retempo_core::{Grid, TimeWarp};

use crate::limits::PyLimits;
use crate::{pooled, slice as contiguous, slice2 as contiguous2, to_py, RetempoError};

fn grid(arg: &str, origin: f64, spacing: f64, rows: usize) -> PyResult<Grid> {
    if rows < 4 {
        return Err(RetempoError::new_err(format!(
            "{arg}: need at least 4 coefficient rows, got {rows}"
        )));
    }
    Grid::new(origin, spacing, rows - 3).map_err(to_py)
}

/// The continuous result of a scaling run.
#[pyclass(name = "Scaled", module = "retempo._core", frozen)]
pub struct PyScaled {
    inner: Scaled,
}

#[pymethods]
impl PyScaled {
    /// d^nu/dtau^nu of the output at times `tau` [s]; shape (len(tau), joints).
    #[pyo3(signature = (tau, nu=0))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        tau: PyReadonlyArray1<'py, f64>,
        nu: u32,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let t = contiguous("tau", &tau)?;
        let jn = self.inner.n_joints();
        // Every element is written, so a pooled buffer needs no zeroing.
        let mut out = retempo_core::pool::take_any(t.len() * jn);
        py.detach(|| self.inner.evaluate(t, nu, &mut out))
            .map_err(to_py)?;
        pooled(py, out, t.len(), jn)
    }

    /// Derivatives 0..orders of the output at times `tau` [s]; shape
    /// (orders, len(tau), joints).
    fn evaluate_orders<'py>(
        &self,
        py: Python<'py>,
        tau: PyReadonlyArray1<'py, f64>,
        orders: usize,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let t = contiguous("tau", &tau)?;
        let jn = self.inner.n_joints();
        let mut out = vec![0.0; orders.min(3) * t.len() * jn];
        py.detach(|| self.inner.evaluate_orders(t, orders, &mut out))
            .map_err(to_py)?;
        out.into_pyarray(py).reshape([orders, t.len(), jn])
    }

    /// Detail level per segment and joint, (segments, joints), in [0, levels].
    fn levels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (s, j) = (self.inner.n_segments(), self.inner.n_joints());
        self.inner
            .levels()
            .to_vec()
            .into_pyarray(py)
            .reshape([s, j])
    }

    /// Layer weights, (segments, layers, joints), in [0, 1].
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let (s, l, j) = (
            self.inner.n_segments(),
            self.inner.n_layers(),
            self.inner.n_joints(),
        );
        self.inner.weights().into_pyarray(py).reshape([s, l, j])
    }

    /// The exact continuous-time extremes over the segments' range, per
    /// joint: `(position_max [rad], position_min [rad], |velocity| max
    /// [rad/s], |acceleration| max [rad/s^2], exact)`, or None for a
    /// fail-fast run that stopped early.
    #[allow(clippy::type_complexity)]
    fn verification<'py>(
        &self,
        py: Python<'py>,
    ) -> Option<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        bool,
    )> {
        self.inner.verification().map(|v| {
            (
                v.position_max.clone().into_pyarray(py),
                v.position_min.clone().into_pyarray(py),
                v.velocity_max.clone().into_pyarray(py),
                v.acceleration_max.clone().into_pyarray(py),
                v.exact,
            )
        })
    }

    /// Infeasible (segment, joint, details) triples; empty when feasible.
    fn problems<'py>(&self, py: Python<'py>) -> PyResult<Vec<(usize, usize, Bound<'py, PyDict>)>> {
        let jn = self.inner.n_joints();
        let mut out = Vec::new();
        for (k, st) in self.inner.status().iter().enumerate() {
            if let Status::Infeasible(v) = st {
                let d = PyDict::new(py);
                d.set_item("kind", v.kind.as_str())?;
                d.set_item("time", v.time)?;
                d.set_item("beat", v.beat)?;
                d.set_item("value", v.value)?;
                d.set_item("estimate", v.estimate)?;
                d.set_item("limit", v.limit)?;
                d.set_item("in_blend", v.in_blend)?;
                out.push((k / jn, k % jn, d));
            }
        }
        Ok(out)
    }

    #[getter]
    fn feasible(&self) -> bool {
        self.inner.feasible()
    }

    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations()
    }

    #[getter]
    fn check_points(&self) -> usize {
        self.inner.check_points()
    }

    /// Output times [s] of the segment boundaries.
    fn boundary_times<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.boundary_times().into_pyarray(py)
    }

    /// Output times [s] at which the warp reaches each beat parameter in `u`.
    fn beat_times<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let uu = contiguous("u", &u)?;
        let mut out = vec![0.0; uu.len()];
        self.inner
            .warp()
            .inverse_many(uu, &mut out)
            .map_err(to_py)?;
        Ok(out.into_pyarray(py))
    }
}

/// Runs the per-segment, per-joint weight search of Sec. III-B. The options
/// after `*` are keyword-only; left out (None), they take the core's
/// defaults (`retempo_core::scale::Options::new`).
#[pyfunction]
#[pyo3(signature = (layers, origin, spacing, reference, reference_origin, reference_spacing,
    limits, boundaries, beat_times, *, rate, oversample=None, margin=None, blend=None,
    max_iterations=None, fail_fast=false, exact_maxima=true))]
#[allow(clippy::too_many_arguments)]
fn scale_layers<'py>(
    py: Python<'py>,
    layers: Vec<PyReadonlyArray2<'py, f64>>,
    origin: f64,
    spacing: f64,
    reference: PyReadonlyArray2<'py, f64>,
    reference_origin: f64,
    reference_spacing: f64,
    limits: PyRef<'py, PyLimits>,
    boundaries: PyReadonlyArray1<'py, f64>,
    beat_times: PyReadonlyArray1<'py, f64>,
    rate: f64,
    oversample: Option<usize>,
    margin: Option<f64>,
    blend: Option<f64>,
    max_iterations: Option<usize>,
    fail_fast: bool,
    exact_maxima: bool,
) -> PyResult<PyScaled> {
    let joints = reference.shape()[1];
    let mut curves = Vec::with_capacity(layers.len());
    let mut g = grid(
        "layers",
        origin,
        spacing,
        layers.first().map_or(0, |l| l.shape()[0]),
    )?;
    for (k, layer) in layers.iter().enumerate() {
        // Each layer is on its predecessor's grid halved as often as its rows
        // say (at least once, unless it has exactly the predecessor's rows).
        let rows = layer.shape()[0];
        if k > 0 && g.n_coefficients() != rows {
            g = g.refined();
            while g.n_coefficients() < rows && g.n_intervals < (1 << 40) {
                g = g.refined();
            }
        }
        curves.push(Curve {
            grid: grid("layers", g.origin, g.spacing, layer.shape()[0])?,
            coefficients: contiguous2("layers", layer)?,
        });
    }
    let reference_curve = Curve {
        grid: grid(
            "reference",
            reference_origin,
            reference_spacing,
            reference.shape()[0],
        )?,
        coefficients: contiguous2("reference", &reference)?,
    };
    let limits = limits.view();
    let bounds = contiguous("boundaries", &boundaries)?;
    let times = contiguous("beat_times", &beat_times)?;
    let mut options = Options::new(rate);
    options.oversample = oversample.unwrap_or(options.oversample);
    options.margin = margin.unwrap_or(options.margin);
    options.blend = blend.unwrap_or(options.blend);
    options.max_iterations = max_iterations.unwrap_or(options.max_iterations);
    options.fail_fast = fail_fast;
    options.exact_maxima = exact_maxima;
    let inner = py
        .detach(|| {
            let warp = TimeWarp::new(times)?;
            scale::scale(
                &curves,
                &reference_curve,
                joints,
                &limits,
                bounds,
                &warp,
                &options,
            )
        })
        .map_err(to_py)?;
    Ok(PyScaled { inner })
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyScaled>()?;
    m.add_function(wrap_pyfunction!(scale_layers, m)?)?;
    Ok(())
}
