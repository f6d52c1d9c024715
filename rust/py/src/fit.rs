//! Bindings of `retempo_core::fit`: the least-squares fits and the hierarchy.

use numpy::{PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use retempo_core::{self as core, Grid, Samples};

use crate::{pooled, slice, slice2, to_py, RetempoError};

/// Validated samples; `pins` are `(pin_at, pin_values (p, channels))`.
fn samples<'a>(
    u: &'a [f64],
    y: &'a [f64],
    ch: usize,
    weights: Option<&'a [f64]>,
    zero_velocity_at: &'a [f64],
    pins: Option<(&'a [f64], &'a [f64])>,
) -> PyResult<Samples<'a>> {
    // The fits prove y finite from their results (see Samples::deferred).
    let s = Samples::deferred(u, y, ch, weights, zero_velocity_at).map_err(to_py)?;
    match pins {
        Some((at, values)) => s.with_pins(at, values).map_err(to_py),
        None => Ok(s),
    }
}

fn pins<'a>(
    at: &'a Option<PyReadonlyArray1<'_, f64>>,
    values: &'a Option<PyReadonlyArray2<'_, f64>>,
) -> PyResult<Option<(&'a [f64], &'a [f64])>> {
    match (at, values) {
        (None, None) => Ok(None),
        (Some(a), Some(v)) => Ok(Some((slice("pin_at", a)?, slice2("pin_values", v)?))),
        _ => Err(RetempoError::new_err(
            "pin_at and pin_values: give both or neither",
        )),
    }
}

/// Weighted least-squares fit (Eq. 6) with exact zero-velocity constraints.
#[pyfunction]
#[pyo3(signature = (u, y, origin, spacing, n_intervals, weights=None, zero_velocity_at=None,
    pin_at=None, pin_values=None))]
#[allow(clippy::too_many_arguments)]
fn fit<'py>(
    py: Python<'py>,
    u: PyReadonlyArray1<'py, f64>,
    y: PyReadonlyArray2<'py, f64>,
    origin: f64,
    spacing: f64,
    n_intervals: usize,
    weights: Option<PyReadonlyArray1<'py, f64>>,
    zero_velocity_at: Option<PyReadonlyArray1<'py, f64>>,
    pin_at: Option<PyReadonlyArray1<'py, f64>>,
    pin_values: Option<PyReadonlyArray2<'py, f64>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let grid = Grid::new(origin, spacing, n_intervals).map_err(to_py)?;
    let ch = y.shape()[1];
    let (uu, yy) = (slice("u", &u)?, slice2("y", &y)?);
    let w = weights.as_ref().map(|w| slice("weights", w)).transpose()?;
    let z = match &zero_velocity_at {
        Some(z) => slice("zero_velocity_at", z)?,
        None => &[],
    };
    let s = samples(uu, yy, ch, w, z, pins(&pin_at, &pin_values)?)?;
    let c = py.detach(|| core::fit(&grid, &s)).map_err(to_py)?;
    // Through the pool, like every output: a loop of fits then reuses the
    // buffers of the coefficients it has dropped.
    pooled(py, c, grid.n_coefficients(), ch)
}

/// Hierarchical decomposition (Sec. II-A); returns (layers, residual).
#[pyfunction]
#[pyo3(signature = (u, y, origin, spacing, n_intervals, levels, weights=None,
    zero_velocity_at=None, pin_at=None, pin_values=None, vanish_at=None, residual=true,
    pin_levels=None))]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::type_complexity)]
fn fit_hierarchy<'py>(
    py: Python<'py>,
    u: PyReadonlyArray1<'py, f64>,
    y: PyReadonlyArray2<'py, f64>,
    origin: f64,
    spacing: f64,
    n_intervals: usize,
    levels: usize,
    weights: Option<PyReadonlyArray1<'py, f64>>,
    zero_velocity_at: Option<PyReadonlyArray1<'py, f64>>,
    pin_at: Option<PyReadonlyArray1<'py, f64>>,
    pin_values: Option<PyReadonlyArray2<'py, f64>>,
    vanish_at: Option<PyReadonlyArray1<'py, f64>>,
    residual: bool,
    pin_levels: Option<Vec<u32>>,
) -> PyResult<(
    Vec<Bound<'py, PyArray2<f64>>>,
    Option<Bound<'py, PyArray2<f64>>>,
)> {
    let grid = Grid::new(origin, spacing, n_intervals).map_err(to_py)?;
    let ch = y.shape()[1];
    let (uu, yy) = (slice("u", &u)?, slice2("y", &y)?);
    let w = weights.as_ref().map(|w| slice("weights", w)).transpose()?;
    let z = match &zero_velocity_at {
        Some(z) => slice("zero_velocity_at", z)?,
        None => &[],
    };
    let mut s = samples(uu, yy, ch, w, z, pins(&pin_at, &pin_values)?)?;
    if let Some(v) = &vanish_at {
        s = s.with_vanishing(slice("vanish_at", v)?).map_err(to_py)?;
    }
    if let Some(l) = &pin_levels {
        if let Some(&bad) = l.iter().find(|&&l| l as usize >= levels) {
            return Err(RetempoError::new_err(format!(
                "pin_levels: layer {bad} does not exist in a {levels}-layer hierarchy"
            )));
        }
        s = s.with_pin_levels(l).map_err(to_py)?;
    }
    let m = uu.len();
    // SAFETY: fit_hierarchy_into overwrites every element of the residual and
    // on error the array is dropped unread.
    let residual = residual.then(|| unsafe { PyArray2::<f64>::new(py, [m, ch], false) });
    let layers = match &residual {
        Some(res) => {
            let mut rw = res.try_readwrite()?;
            let r = rw
                .as_slice_mut()
                .map_err(|_| RetempoError::new_err("residual: not contiguous"))?;
            py.detach(|| core::fit::fit_hierarchy_into(&grid, levels, &s, Some(r)))
                .map_err(to_py)?
        }
        None => py
            .detach(|| core::fit::fit_hierarchy_into(&grid, levels, &s, None))
            .map_err(to_py)?,
    };
    let mut g = grid;
    let mut out = Vec::with_capacity(layers.len());
    for (k, c) in layers.into_iter().enumerate() {
        if k > 0 {
            g = g.refined();
        }
        out.push(pooled(py, c, g.n_coefficients(), ch)?);
    }
    Ok((out, residual))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(fit_hierarchy, m)?)?;
    Ok(())
}
