//! Bindings of `retempo_core::spline`: evaluation, refinement, segment energies.

use numpy::{
    PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadwriteArray2,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use retempo_core::{self as core, Grid};

use crate::{pooled, slice, slice2, to_py, RetempoError};

pub(crate) fn grid_for(origin: f64, spacing: f64, rows: usize) -> PyResult<Grid> {
    if rows < 4 {
        return Err(RetempoError::new_err(format!(
            "coefficients: need at least 4 rows (n_intervals + 3), got {rows}"
        )));
    }
    Grid::new(origin, spacing, rows - 3).map_err(to_py)
}

/// Evaluates d^nu/du^nu of a uniform cubic spline at `u`; returns (len(u), channels).
#[pyfunction]
#[pyo3(signature = (coefficients, origin, spacing, u, nu=0, out=None))]
fn evaluate<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray2<'py, f64>,
    origin: f64,
    spacing: f64,
    u: PyReadonlyArray1<'py, f64>,
    nu: u32,
    out: Option<Bound<'py, PyArray2<f64>>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let [rows, ch] = [coefficients.shape()[0], coefficients.shape()[1]];
    let grid = grid_for(origin, spacing, rows)?;
    let c = slice2("coefficients", &coefficients)?;
    let uu = slice("u", &u)?;
    let Some(out) = out else {
        // Every element is written, so stale pool contents need no zeroing.
        let mut buf = core::pool::take_any(uu.len() * ch);
        py.detach(|| core::evaluate(&grid, c, ch, uu, nu, &mut buf))
            .map_err(to_py)?;
        return pooled(py, buf, uu.len(), ch);
    };
    {
        let mut rw: PyReadwriteArray2<f64> = out.try_readwrite()?;
        if rw.shape() != [uu.len(), ch] {
            return Err(RetempoError::new_err(format!(
                "out: shape {:?}, expected ({}, {ch})",
                rw.shape(),
                uu.len()
            )));
        }
        let o = rw
            .as_slice_mut()
            .map_err(|_| RetempoError::new_err("out: must be C-contiguous"))?;
        py.detach(|| core::evaluate(&grid, c, ch, uu, nu, o))
            .map_err(to_py)?;
    }
    Ok(out)
}

/// Evaluates `sum_k weights[k] * f_k^(nu)(u)` for the layers of a hierarchy.
#[pyfunction]
#[pyo3(signature = (layers, origin, spacing, u, weights, nu=0, out=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate_hierarchy<'py>(
    py: Python<'py>,
    layers: Vec<PyReadonlyArray2<'py, f64>>,
    origin: f64,
    spacing: f64,
    u: PyReadonlyArray1<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
    nu: u32,
    out: Option<Bound<'py, PyArray2<f64>>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let first = layers
        .first()
        .ok_or_else(|| RetempoError::new_err("layers: must not be empty"))?;
    let ch = first.shape()[1];
    let uu = slice("u", &u)?;
    if weights.shape() != [layers.len(), ch] {
        return Err(RetempoError::new_err(format!(
            "weights: shape {:?}, expected ({}, {ch})",
            weights.shape(),
            layers.len()
        )));
    }
    let w = slice2("weights", &weights)?;
    let mut grids = Vec::with_capacity(layers.len());
    let mut coefs = Vec::with_capacity(layers.len());
    let mut g = grid_for(origin, spacing, first.shape()[0])?;
    for (k, layer) in layers.iter().enumerate() {
        if k > 0 {
            g = g.refined();
        }
        if layer.shape() != [g.n_coefficients(), ch] {
            return Err(RetempoError::new_err(format!(
                "layers[{k}]: shape {:?}, expected ({}, {ch})",
                layer.shape(),
                g.n_coefficients()
            )));
        }
        grids.push(g);
        coefs.push(slice2("layers", layer)?);
    }
    let Some(out) = out else {
        let mut buf = core::pool::take_any(uu.len() * ch);
        py.detach(|| core::spline::evaluate_layers(&grids[0], &coefs, ch, uu, nu, w, &mut buf))
            .map_err(to_py)?;
        return pooled(py, buf, uu.len(), ch);
    };
    {
        let mut rw = out.try_readwrite()?;
        if rw.shape() != [uu.len(), ch] {
            return Err(RetempoError::new_err(format!(
                "out: shape {:?}, expected ({}, {ch})",
                rw.shape(),
                uu.len()
            )));
        }
        let o = rw
            .as_slice_mut()
            .map_err(|_| RetempoError::new_err("out: must be C-contiguous"))?;
        py.detach(|| core::spline::evaluate_layers(&grids[0], &coefs, ch, uu, nu, w, o))
            .map_err(to_py)?;
    }
    Ok(out)
}

/// Coefficients of the same curve on knots of half the spacing.
#[pyfunction]
fn refine<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray2<'py, f64>,
    origin: f64,
    spacing: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let [rows, ch] = [coefficients.shape()[0], coefficients.shape()[1]];
    let grid = grid_for(origin, spacing, rows)?;
    let c = slice2("coefficients", &coefficients)?;
    let fine = py.detach(|| core::refine(&grid, c, ch)).map_err(to_py)?;
    pooled(py, fine, 2 * grid.n_intervals + 3, ch)
}

/// Per segment between consecutive boundaries, the integral of the spline's square.
#[pyfunction]
fn segment_energy<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray2<'py, f64>,
    origin: f64,
    spacing: f64,
    boundaries: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let [rows, ch] = [coefficients.shape()[0], coefficients.shape()[1]];
    let grid = grid_for(origin, spacing, rows)?;
    let c = slice2("coefficients", &coefficients)?;
    let b = slice("boundaries", &boundaries)?;
    let segments = b.len().saturating_sub(1);
    let mut out = core::pool::take_any(segments * ch);
    py.detach(|| core::segment_energy(&grid, c, ch, b, &mut out))
        .map_err(to_py)?;
    pooled(py, out, segments, ch)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_hierarchy, m)?)?;
    m.add_function(wrap_pyfunction!(refine, m)?)?;
    m.add_function(wrap_pyfunction!(segment_energy, m)?)?;
    Ok(())
}
