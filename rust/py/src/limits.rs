//! Bindings of `retempo_core::limits`: joint limits from numpy arrays.

use numpy::PyReadonlyArray1;
use pyo3::prelude::*;
use retempo_core::limits::Limits;

use crate::slice as contiguous;

/// Borrowed joint limits from the arrays of a call.
pub(crate) fn limits<'a>(
    lower: &'a PyReadonlyArray1<'_, f64>,
    upper: &'a PyReadonlyArray1<'_, f64>,
    velocity: &'a PyReadonlyArray1<'_, f64>,
    acceleration: Option<&'a PyReadonlyArray1<'_, f64>>,
) -> PyResult<Limits<'a>> {
    Ok(Limits {
        lower: contiguous("lower", lower)?,
        upper: contiguous("upper", upper)?,
        velocity: contiguous("velocity", velocity)?,
        acceleration: acceleration
            .map(|a| contiguous("acceleration", a))
            .transpose()?,
    })
}
