//! `retempo._core`: thin PyO3 bindings of `retempo-core`.
//!
//! Arrays come in as C-contiguous float64 (the Python layer calls
//! `np.ascontiguousarray` once), heavy work runs with the GIL released, and
//! every core error becomes `retempo.errors.RetempoError` (a `ValueError`).

use numpy::{PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use retempo_core::{self as core, CoreError};

mod blend;
mod fit;
mod limits;
mod mocap;
mod scale;
mod spline;
mod warp;

pyo3::import_exception!(retempo.errors, RetempoError);

/// A `RetempoError` with the message and, as attributes, the argument, index
/// and line it is about (None where unknown).
pub(crate) fn error(
    message: String,
    arg: Option<&str>,
    index: Option<usize>,
    line: Option<usize>,
) -> PyErr {
    Python::attach(|py| {
        let made = (|| {
            let kw = PyDict::new(py);
            kw.set_item("arg", arg)?;
            kw.set_item("index", index)?;
            kw.set_item("line", line)?;
            py.get_type::<RetempoError>()
                .call((message.as_str(),), Some(&kw))
        })();
        match made {
            Ok(v) => PyErr::from_value(v),
            // The Python class refused the attributes: the message still holds.
            Err(_) => RetempoError::new_err(message),
        }
    })
}

pub(crate) fn to_py(e: CoreError) -> PyErr {
    error(e.to_string(), Some(e.arg()), e.index(), None)
}

pub(crate) fn slice<'a>(arg: &str, a: &'a PyReadonlyArray1<'_, f64>) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| {
        error(
            format!("{arg}: must be C-contiguous"),
            Some(arg),
            None,
            None,
        )
    })
}

pub(crate) fn slice2<'a>(arg: &str, a: &'a PyReadonlyArray2<'_, f64>) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| {
        error(
            format!("{arg}: must be C-contiguous"),
            Some(arg),
            None,
            None,
        )
    })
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    spline::register(m)?;
    fit::register(m)?;
    limits::register(m)?;
    blend::register(m)?;
    warp::register(m)?;
    mocap::register(m)?;
    scale::register(m)?;
    Ok(())
}
