//! The one error type of the core. The bindings map it to `retempo.RetempoError`.

use thiserror::Error;

/// Every way the core can refuse its input. Messages name the argument and,
/// where there is one, the first offending index.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CoreError {
    /// A value is NaN or infinite.
    #[error("{arg}[{index}] is not finite ({value})")]
    NotFinite {
        arg: &'static str,
        index: usize,
        value: f64,
    },
    /// An element of a `(rows, columns)` array is NaN or infinite.
    #[error("{arg}[{row}, {col}] is not finite ({value})")]
    NotFiniteAt {
        arg: &'static str,
        row: usize,
        col: usize,
        value: f64,
    },
    /// A parameter lies outside the spline's domain.
    #[error("{arg}[{index}] = {value} is outside the domain [{lo}, {hi}]")]
    OutOfDomain {
        arg: &'static str,
        index: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
    /// A weight is negative.
    #[error("{arg}[{index}] = {value} is negative")]
    Negative {
        arg: &'static str,
        index: usize,
        value: f64,
    },
    /// Array lengths do not agree.
    #[error("{arg} has length {got}, expected {expected}")]
    Shape {
        arg: &'static str,
        got: usize,
        expected: usize,
    },
    /// Any other invalid argument.
    #[error("{arg}: {reason}")]
    Invalid { arg: &'static str, reason: String },
}

impl CoreError {
    /// The argument the error is about.
    pub fn arg(&self) -> &'static str {
        match self {
            CoreError::NotFinite { arg, .. }
            | CoreError::NotFiniteAt { arg, .. }
            | CoreError::OutOfDomain { arg, .. }
            | CoreError::Negative { arg, .. }
            | CoreError::Shape { arg, .. }
            | CoreError::Invalid { arg, .. } => arg,
        }
    }

    /// The first offending index (the row, for a `(rows, columns)` array), if any.
    pub fn index(&self) -> Option<usize> {
        match self {
            CoreError::NotFinite { index, .. }
            | CoreError::OutOfDomain { index, .. }
            | CoreError::Negative { index, .. } => Some(*index),
            CoreError::NotFiniteAt { row, .. } => Some(*row),
            CoreError::Shape { .. } | CoreError::Invalid { .. } => None,
        }
    }
}

pub type Result<T> = std::result::Result<T, CoreError>;

pub(crate) fn check_finite(arg: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CoreError::NotFinite {
            arg,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

pub(crate) fn check_len(arg: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(CoreError::Shape { arg, got, expected })
    }
}

pub(crate) fn invalid(arg: &'static str, reason: impl Into<String>) -> CoreError {
    CoreError::Invalid {
        arg,
        reason: reason.into(),
    }
}
