//! Verdicts like a hardware test framework: every measurement is judged
//! against a limit declared as data next to its step, and says pass, marginal
//! or fail with its worst margin and where it occurred.
//!
//! A limit is an upper bound (`Below`), a lower bound (`Above`), a range, or
//! a curve (an ASD below a requirement curve across a band). Each has a
//! marginal band: a measurement within `marginal` of the limit (as a fraction
//! of it) is `Marginal`, not `Pass`, so a crew sees what is close. The margin
//! is always reported as a ratio `measured / limit` for upper bounds (below 1
//! passes) and `limit / measured` for lower bounds, so "worst" is the largest.

use serde::{Deserialize, Serialize};

/// Pass, marginal or fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Within the limit with room to spare.
    Pass,
    /// Within the limit, but within its marginal band.
    Marginal,
    /// Beyond the limit.
    Fail,
}

impl Outcome {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Pass => "pass",
            Outcome::Marginal => "marginal",
            Outcome::Fail => "fail",
        }
    }
}

/// A limit, declared as data (procedure files carry them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Limit {
    /// `measured ≤ max`.
    Below {
        /// The bound, in `unit`.
        max: f64,
    },
    /// `measured ≥ min`.
    Above {
        /// The bound, in `unit`.
        min: f64,
    },
    /// `min ≤ measured ≤ max`.
    Range {
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// An ASD below a requirement curve across `[low_hz, high_hz]`; the
    /// measured value is the worst ratio ASD / curve (≤ 1 passes).
    BelowCurve {
        /// Which curve (file name or id).
        curve: String,
        /// Lower edge of the band judged, Hz.
        low_hz: f64,
        /// Upper edge, Hz.
        high_hz: f64,
    },
}

/// Where the worst margin occurred.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Location {
    /// The DOF (`x`, `y`, `theta_y`, `theta_x`) or axis, when the check has one.
    pub dof: Option<String>,
    /// The frequency, Hz, when the check is spectral.
    pub frequency_hz: Option<f64>,
    /// The band `[low, high]`, Hz, when the check covers one.
    pub band_hz: Option<(f64, f64)>,
}

/// One judged measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Stable id, dotted (`accept.lf.theta_y`, `loop.tf.x.phase_margin`).
    pub id: String,
    /// The step that measured it (`calibrate.psd`, `loop.tf`, `accept`).
    pub step: String,
    /// What was measured, for a person.
    pub description: String,
    /// The limit.
    pub limit: Limit,
    /// Fraction of the limit that counts as marginal (0.1: within 10 %).
    pub marginal: f64,
    /// The measured value (for curves: the worst ratio), in `unit`; NaN when
    /// nothing could be measured (written as JSON `null`).
    #[serde(deserialize_with = "null_is_nan")]
    pub measured: f64,
    /// Its unit (SI; `1` for ratios).
    pub unit: String,
    /// The margin as a ratio (≤ 1 inside the limit; the largest is the worst).
    #[serde(deserialize_with = "null_is_nan")]
    pub ratio: f64,
    /// The outcome.
    pub outcome: Outcome,
    /// Where the worst margin occurred.
    pub worst_at: Location,
}

/// JSON has no NaN: `serde_json` writes it as `null`, which reads back as NaN.
fn null_is_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Judge `measured` against `limit`. For `BelowCurve`, `measured` is the worst
/// ASD / curve ratio already. A non-finite measurement fails.
pub fn judge(limit: &Limit, marginal: f64, measured: f64) -> (f64, Outcome) {
    if !measured.is_finite() {
        return (f64::INFINITY, Outcome::Fail);
    }
    let ratio = match *limit {
        Limit::Below { max } => measured / max,
        Limit::BelowCurve { .. } => measured,
        Limit::Above { min } => {
            if measured > 0.0 {
                min / measured
            } else if min <= 0.0 && measured >= min {
                0.0
            } else {
                f64::INFINITY
            }
        }
        Limit::Range { min, max } => {
            // Distance to the nearer bound, as a fraction of the half width:
            // 0 at the centre, 1 at a bound.
            let centre = 0.5 * (min + max);
            let half = 0.5 * (max - min);
            if half > 0.0 {
                (measured - centre).abs() / half
            } else if measured == centre {
                0.0
            } else {
                f64::INFINITY
            }
        }
    };
    let outcome = if ratio.is_nan() || ratio > 1.0 {
        Outcome::Fail
    } else if ratio > 1.0 - marginal {
        Outcome::Marginal
    } else {
        Outcome::Pass
    };
    (ratio, outcome)
}

impl Verdict {
    /// A verdict: `measured` judged against `limit`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        id: impl Into<String>,
        step: impl Into<String>,
        description: impl Into<String>,
        limit: Limit,
        marginal: f64,
        measured: f64,
        unit: impl Into<String>,
        worst_at: Location,
    ) -> Verdict {
        let (ratio, outcome) = judge(&limit, marginal, measured);
        Verdict {
            id: id.into(),
            step: step.into(),
            description: description.into(),
            limit,
            marginal,
            measured,
            unit: unit.into(),
            ratio,
            outcome,
            worst_at,
        }
    }
}

/// The worst outcome of a set (an empty set passes).
pub fn overall(verdicts: &[Verdict]) -> Outcome {
    verdicts
        .iter()
        .map(|v| v.outcome)
        .max()
        .unwrap_or(Outcome::Pass)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upper_bounds_pass_then_turn_marginal_then_fail() {
        let l = Limit::Below { max: 4.2e-6 };
        assert_eq!(judge(&l, 0.1, 2.0e-6).1, Outcome::Pass);
        assert_eq!(judge(&l, 0.1, 4.0e-6).1, Outcome::Marginal);
        assert_eq!(judge(&l, 0.1, 4.2e-6).1, Outcome::Marginal);
        assert_eq!(judge(&l, 0.1, 4.3e-6).1, Outcome::Fail);
        assert!((judge(&l, 0.1, 2.1e-6).0 - 0.5).abs() < 1e-15);
        assert_eq!(judge(&l, 0.1, f64::NAN).1, Outcome::Fail);
    }

    #[test]
    fn lower_bounds_and_ranges_use_the_same_ratio_scale() {
        let pm = Limit::Above { min: 40.0 };
        assert_eq!(judge(&pm, 0.1, 72.0).1, Outcome::Pass);
        assert_eq!(judge(&pm, 0.1, 42.0).1, Outcome::Marginal);
        assert_eq!(judge(&pm, 0.1, -5.0).1, Outcome::Fail);
        let ugf = Limit::Range {
            min: 18.0,
            max: 22.0,
        };
        assert_eq!(judge(&ugf, 0.2, 20.0), (0.0, Outcome::Pass));
        assert_eq!(judge(&ugf, 0.2, 21.9).1, Outcome::Marginal);
        assert_eq!(judge(&ugf, 0.2, 17.0).1, Outcome::Fail);
    }

    #[test]
    fn the_overall_outcome_is_the_worst() {
        let v = |m| {
            Verdict::new(
                "a",
                "s",
                "d",
                Limit::Below { max: 1.0 },
                0.1,
                m,
                "1",
                Location::default(),
            )
        };
        assert_eq!(overall(&[]), Outcome::Pass);
        assert_eq!(overall(&[v(0.5), v(0.95)]), Outcome::Marginal);
        assert_eq!(overall(&[v(0.5), v(2.0), v(0.95)]), Outcome::Fail);
    }
}
