//! Bindings of `retempo_core::blend`: the quintic of Eq. 17 and the transition check.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use retempo_core as core;

use crate::limits::PyLimits;
use crate::{slice, slice as contiguous, slice2 as contiguous2, to_py, RetempoError};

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

/// Whether the quintic transition from piece `a` to piece `b` over
/// `[t0, t0 + d]`, given both pieces' derivatives on the uniform grid `t`,
/// keeps the limits in continuous time (`retempo_core::blend`).
#[pyfunction]
#[pyo3(signature = (t, t0, d, a, b, limits))]
fn blend_within<'py>(
    py: Python<'py>,
    t: PyReadonlyArray1<'py, f64>,
    t0: f64,
    d: f64,
    a: Vec<PyReadonlyArray2<'py, f64>>,
    b: Vec<PyReadonlyArray2<'py, f64>>,
    limits: PyRef<'py, PyLimits>,
) -> PyResult<bool> {
    let joints = limits.joints();
    let n = t.len();
    fn rows<'a>(
        name: &str,
        g: &'a [PyReadonlyArray2<'_, f64>],
        n: usize,
        joints: usize,
    ) -> PyResult<Vec<&'a [f64]>> {
        g.iter()
            .enumerate()
            .map(|(m, x)| {
                if x.shape() != [n, joints] {
                    return Err(RetempoError::new_err(format!(
                        "{name}[{m}]: shape {:?}, expected ({n}, {joints})",
                        x.shape()
                    )));
                }
                contiguous2(name, x)
            })
            .collect()
    }
    let (ga, gb) = (rows("a", &a, n, joints)?, rows("b", &b, n, joints)?);
    let lim = limits.view();
    let tt = contiguous("t", &t)?;
    py.detach(|| retempo_core::blend::blend_within(tt, t0, d, &ga, &gb, joints, &lim))
        .map_err(to_py)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(quintic_alpha, m)?)?;
    m.add_function(wrap_pyfunction!(blend_within, m)?)?;
    Ok(())
}
