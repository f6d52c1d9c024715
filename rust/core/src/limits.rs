//! Joint limits and the record of a broken one, shared by the scaling and
//! the check kernels.

use crate::error::{check_len, invalid, Result};

/// Per-joint limits. Infinite values mean "unlimited"; NaN is refused.
#[derive(Debug, Clone, Copy)]
pub struct Limits<'a> {
    /// Lower position limit per joint [rad].
    pub lower: &'a [f64],
    /// Upper position limit per joint [rad].
    pub upper: &'a [f64],
    /// Velocity limit `v_max > 0` per joint [rad/s].
    pub velocity: &'a [f64],
    /// Acceleration limit `a_max > 0` per joint [rad/s^2], if any.
    pub acceleration: Option<&'a [f64]>,
}

impl Limits<'_> {
    /// Checks the lengths (`joints` each) and values: no NaN, `lower <= upper`
    /// with a non-empty range, velocity and acceleration limits > 0.
    pub fn validate(&self, joints: usize) -> Result<()> {
        let l = self;
        check_len("lower", l.lower.len(), joints)?;
        check_len("upper", l.upper.len(), joints)?;
        check_len("velocity", l.velocity.len(), joints)?;
        for j in 0..joints {
            let (lo, hi) = (l.lower[j], l.upper[j]);
            if lo.is_nan() || hi.is_nan() {
                return Err(invalid(
                    "limits",
                    format!("joint {j}: position limit is NaN"),
                ));
            }
            if lo > hi {
                return Err(invalid(
                    "limits",
                    format!("joint {j}: lower limit {lo} rad is above upper limit {hi} rad"),
                ));
            }
            if lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(invalid(
                    "limits",
                    format!("joint {j}: position range [{lo}, {hi}] rad is empty"),
                ));
            }
            let v = l.velocity[j];
            if v.is_nan() || v <= 0.0 {
                return Err(invalid(
                    "velocity",
                    format!("joint {j}: velocity limit must be > 0 rad/s, got {v}"),
                ));
            }
        }
        if let Some(a) = l.acceleration {
            check_len("acceleration", a.len(), joints)?;
            for (j, &v) in a.iter().enumerate() {
                if v.is_nan() || v <= 0.0 {
                    return Err(invalid(
                        "acceleration",
                        format!("joint {j}: acceleration limit must be > 0 rad/s^2, got {v}"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Which limit a check point violates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    Position,
    Velocity,
    Acceleration,
}

impl LimitKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            LimitKind::Position => "position",
            LimitKind::Velocity => "velocity",
            LimitKind::Acceleration => "acceleration",
        }
    }
}

pub(crate) const KINDS: [LimitKind; 3] = [
    LimitKind::Position,
    LimitKind::Velocity,
    LimitKind::Acceleration,
];

/// The worst check point of an infeasible segment and joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Violation {
    pub kind: LimitKind,
    /// Output time of the check point [s].
    pub time: f64,
    /// Beat parameter of the check point.
    pub beat: f64,
    /// Position [rad], velocity [rad/s] or acceleration [rad/s^2] there.
    pub value: f64,
    /// `value` plus or minus the bound on its overshoot before the next check
    /// point: the quantity that went beyond `limit` (same unit).
    pub estimate: f64,
    /// The bound exceeded, same unit: the joint limit itself when found by
    /// the final verification, else the limit tightened by the margin.
    pub limit: f64,
    /// Whether the point lies in a blend zone (the violation remained after
    /// the blend iterations rather than at `a = 0` with constant weights).
    pub in_blend: bool,
}
