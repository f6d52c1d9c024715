//! Validation of the kernel's inputs.

use super::*;

pub(super) fn validate_curve(
    arg: &'static str,
    index: Option<usize>,
    c: &Curve,
    joints: usize,
) -> Result<OwnedCurve> {
    let what = match index {
        Some(k) => format!("layer {k}"),
        None => "reference".to_string(),
    };
    let expected = c.grid.n_coefficients() * joints;
    if c.coefficients.len() != expected {
        return Err(invalid(
            arg,
            format!(
                "{what} has {} coefficients, expected {} ({} rows x {joints} joints)",
                c.coefficients.len(),
                expected,
                c.grid.n_coefficients()
            ),
        ));
    }
    if let Some(i) = c.coefficients.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            arg,
            format!(
                "{what}: coefficient row {} joint {} is not finite",
                i / joints,
                i % joints
            ),
        ));
    }
    Ok(OwnedCurve {
        grid: c.grid,
        coef: c.coefficients.to_vec(),
    })
}

pub(super) fn validate_options(o: &Options, bounds: &[f64]) -> Result<()> {
    if !(o.rate.is_finite() && o.rate > 0.0) {
        return Err(invalid("rate", format!("must be > 0 Hz, got {}", o.rate)));
    }
    if o.oversample == 0 {
        return Err(invalid("oversample", "must be >= 1"));
    }
    if !(o.margin >= 0.0 && o.margin < 0.5) {
        return Err(invalid(
            "margin",
            format!("must be in [0, 0.5), got {}", o.margin),
        ));
    }
    if !(o.blend.is_finite() && o.blend > 0.0) {
        return Err(invalid(
            "blend",
            format!("must be > 0 beats, got {}", o.blend),
        ));
    }
    for s in 0..bounds.len() - 1 {
        let len = bounds[s + 1] - bounds[s];
        // A segment a rounding error shorter than the blend is as long.
        if o.blend > len * (1.0 + 1e-9) {
            return Err(invalid(
                "blend",
                format!(
                    "{} beats is longer than segment {s} ({len} beats); blends may not overlap",
                    o.blend
                ),
            ));
        }
    }
    Ok(())
}
