//! `retempo._core`: thin PyO3 bindings of `retempo-core`.
//!
//! Arrays come in as C-contiguous float64 (the Python layer calls
//! `np.ascontiguousarray` once), heavy work runs with the GIL released, and
//! every core error becomes `retempo.errors.RetempoError` (a `ValueError`).

use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadwriteArray2, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use retempo_core::{self as core, CoreError, Grid, Samples};

mod mocap;
mod scale;

pyo3::import_exception!(retempo.errors, RetempoError);

pub(crate) fn to_py(e: CoreError) -> PyErr {
    RetempoError::new_err(e.to_string())
}

pub(crate) fn slice<'a>(arg: &str, a: &'a PyReadonlyArray1<'_, f64>) -> PyResult<&'a [f64]> {
    a.as_slice()
        .map_err(|_| RetempoError::new_err(format!("{arg}: must be C-contiguous")))
}

pub(crate) fn slice2<'a>(arg: &str, a: &'a PyReadonlyArray2<'_, f64>) -> PyResult<&'a [f64]> {
    a.as_slice()
        .map_err(|_| RetempoError::new_err(format!("{arg}: must be C-contiguous")))
}

fn grid_for(origin: f64, spacing: f64, rows: usize) -> PyResult<Grid> {
    if rows < 4 {
        return Err(RetempoError::new_err(format!(
            "coefficients: need at least 4 rows (n_intervals + 3), got {rows}"
        )));
    }
    Grid::new(origin, spacing, rows - 3).map_err(to_py)
}

/// Float64 memory from the core's buffer pool, lent to a numpy array as its
/// base object and given back to the pool when the last array viewing it is
/// freed: repeated evaluations then write into warm pages instead of
/// faulting in fresh ones (which costs more than the arithmetic).
#[pyclass(frozen)]
struct Pooled {
    ptr: *mut f64,
    len: usize,
    cap: usize,
}

// SAFETY: the buffer is owned by this object alone (the Vec's raw parts);
// Rust never touches it again until `drop`, numpy accesses it under the GIL.
unsafe impl Send for Pooled {}
unsafe impl Sync for Pooled {}

impl Drop for Pooled {
    fn drop(&mut self) {
        // SAFETY: the raw parts of a Vec<f64> taken apart in `pooled`.
        let v = unsafe { Vec::from_raw_parts(self.ptr, self.len, self.cap) };
        core::pool::give(v);
    }
}

/// `data` as a (rows, cols) array whose memory returns to the pool when numpy
/// frees it: every large output goes this way, since fresh pages for it cost
/// more than computing it (a loop of calls then reuses the same buffers).
pub(crate) fn pooled(
    py: Python<'_>,
    data: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<f64>>> {
    debug_assert_eq!(data.len(), rows * cols);
    let mut data = std::mem::ManuallyDrop::new(data);
    let (ptr, len, cap) = (data.as_mut_ptr(), data.len(), data.capacity());
    let owner = Bound::new(py, Pooled { ptr, len, cap })?;
    // SAFETY: `ptr` holds `len = rows * cols` initialised f64 that stay put
    // and alive as long as `owner`, which becomes the array's base.
    let view = unsafe { numpy::ndarray::ArrayView2::from_shape_ptr((rows, cols), ptr) };
    Ok(unsafe { PyArray2::borrow_from_array(&view, owner.into_any()) })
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

/// The quintic blend of Eq. 17 (or its nu-th derivative) at every x.
#[pyfunction]
#[pyo3(signature = (x, nu=0))]
fn quintic_alpha<'py>(
    py: Python<'py>,
    x: PyReadonlyArray1<'py, f64>,
    nu: u32,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let xs = slice("x", &x)?;
    let v: Vec<f64> = xs.iter().map(|&t| core::quintic_alpha(t, nu)).collect();
    Ok(v.into_pyarray(py))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_hierarchy, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(fit_hierarchy, m)?)?;
    m.add_function(wrap_pyfunction!(refine, m)?)?;
    m.add_function(wrap_pyfunction!(segment_energy, m)?)?;
    m.add_function(wrap_pyfunction!(quintic_alpha, m)?)?;
    mocap::register(m)?;
    scale::register(m)?;
    Ok(())
}
