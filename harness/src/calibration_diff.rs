//! Comparing two calibrations (`bpc calibration diff A B`): which numbers
//! moved by more than their uncertainty allows.
//!
//! A quantity with standard errors differs when `|a − b| > k·√(σa² + σb²)`
//! (`k` = 3 by default); one without (matrices, voltages) when
//! `|a − b| > rel·max(|a|, |b|) + abs`. Values that are equal after a JSON
//! round trip compare equal (serde writes the shortest exact decimal of an
//! f64), so rounding never shows up as a difference.

use serde::Serialize;

use crate::commission::{AXES, Calibration, DOFS};

/// Tolerances of a comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Standard errors allowed (`k`).
    pub sigmas: f64,
    /// Relative tolerance for values without an uncertainty.
    pub relative: f64,
    /// Absolute tolerance added to it (in the value's unit).
    pub absolute: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            sigmas: 3.0,
            relative: 1e-3,
            absolute: 0.0,
        }
    }
}

/// One compared quantity.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Compared {
    /// Dotted name (`piezo_rad_per_v.pzt2_x`).
    pub name: String,
    /// Value in A.
    pub a: f64,
    /// Value in B.
    pub b: f64,
    /// `b − a`.
    pub difference: f64,
    /// The difference allowed.
    pub allowed: f64,
    /// Whether it differs beyond the tolerance.
    pub differs: bool,
}

/// Compare every quantity of two calibrations.
pub fn diff(a: &Calibration, b: &Calibration, t: &Tolerances) -> Vec<Compared> {
    let mut out = Vec::new();
    let mut with_sigma = |name: String, (va, sa): (f64, f64), (vb, sb): (f64, f64)| {
        let allowed = t.sigmas * (sa * sa + sb * sb).sqrt();
        out.push(Compared {
            name,
            a: va,
            b: vb,
            difference: vb - va,
            allowed,
            differs: (vb - va).abs().is_nan() || (vb - va).abs() > allowed,
        });
    };
    with_sigma("psd_m_per_unit".into(), a.psd_m_per_unit, b.psd_m_per_unit);
    for (i, axis) in AXES.iter().enumerate() {
        with_sigma(
            format!("piezo_rad_per_v.{axis}"),
            a.piezo_rad_per_v[i],
            b.piezo_rad_per_v[i],
        );
    }
    for (k, dof) in DOFS.iter().enumerate() {
        with_sigma(
            format!("sensing_gain.{dof}"),
            a.sensing_gain[k],
            b.sensing_gain[k],
        );
    }
    let mut plain = |name: String, va: f64, vb: f64| {
        let allowed = t.relative * va.abs().max(vb.abs()) + t.absolute;
        out.push(Compared {
            name,
            a: va,
            b: vb,
            difference: vb - va,
            allowed,
            differs: (vb - va).abs().is_nan() || (vb - va).abs() > allowed,
        });
    };
    for (i, axis) in AXES.iter().enumerate() {
        plain(format!("centred_v.{axis}"), a.centred_v[i], b.centred_v[i]);
    }
    for (r, dof) in DOFS.iter().enumerate() {
        for c in 0..4 {
            plain(
                format!("control_matrix.{dof}.{c}"),
                a.control_matrix[r][c],
                b.control_matrix[r][c],
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> Calibration {
        Calibration {
            version: 1,
            bench: "b".into(),
            psd_m_per_unit: (4.5e-3, 1e-6),
            piezo_rad_per_v: [(2.0e-5, 1e-8); 4],
            centred_v: [50.0; 4],
            sensing_gain: [(492.0, 0.5), (431.0, 0.5), (14045.0, 5.0), (18182.0, 5.0)],
            sensing_gain_theory: [490.0, 430.0, 14000.0, 18000.0],
            sensing_matrix: [[1.0, 0.0, 0.0, 0.0]; 4],
            control_matrix: [[0.1, 0.2, 0.3, 0.4]; 4],
            parts: vec!["psd".into(), "actuators".into(), "sensing".into()],
            residuals: Default::default(),
            matrix: Default::default(),
            hysteresis: Vec::new(),
            response: Vec::new(),
        }
    }

    #[test]
    fn a_json_round_trip_is_no_difference() {
        let a = cal();
        let text = serde_json::to_string(&a).unwrap();
        let b: Calibration = serde_json::from_str(&text).unwrap();
        let t = Tolerances {
            sigmas: 0.0,
            relative: 0.0,
            absolute: 0.0,
        };
        assert!(diff(&a, &b, &t).iter().all(|c| !c.differs));
    }

    #[test]
    fn differences_are_judged_by_the_combined_uncertainty() {
        let a = cal();
        let mut b = cal();
        // 2.9 σ of the combined √2·5: inside; 3.1 σ: outside.
        b.sensing_gain[2].0 += 2.9 * 5.0 * 2f64.sqrt();
        b.sensing_gain[3].0 += 3.1 * 5.0 * 2f64.sqrt();
        b.control_matrix[0][0] *= 1.01;
        let d = diff(&a, &b, &Tolerances::default());
        let differs: Vec<_> = d
            .iter()
            .filter(|c| c.differs)
            .map(|c| c.name.as_str())
            .collect();
        assert_eq!(differs, ["sensing_gain.theta_x", "control_matrix.x.0"]);
    }
}
