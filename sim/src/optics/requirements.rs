//! Requirement arithmetic of paper §II: from the interferometer input to the IMC
//! input, and the low-frequency accuracy budget.
//!
//! Detection band (§II.A): the jitter allowed at the IMC input follows from the
//! one allowed at the ITF input through the inverse `[[A', B'], [C', D']]` of the
//! shaping-optics matrix and the IMC filtering factors `γ_h`, `γ_v`:
//! `x_IMC = γ_h √((A' x_ITF)² + (B' θy_ITF)²)`,
//! `θy_IMC = γ_h √((C' x_ITF)² + (D' θy_ITF)²)`, and the vertical pair with `γ_v`
//! from the *vertical* ITF quantities `y_ITF`, `θx_ITF` (the paper's erratum E8 in ARCHITECTURE.md). The
//! inverse is the true one: the paper's matrix has determinant 1.1156, not 1
//! (erratum 6).
//!
//! Low frequency (§II.B): the beam displacement on the input mirror is
//! `x_IM = [1 L] · ABCD · [[1, d], [0, 1]] · [x_IMC, θ_IMC]ᵀ = k_x x + k_θ θ`.
//! Giving a share `s` of the budget to shift and `1 - s` to tilt:
//! `x_IMC < s·budget/|k_x|`, `θ_IMC < (1-s)·budget/|k_θ|`.

use super::abcd::RayMatrix;

/// IMC filtering factors for misalignment modes (paper §II.A: 670 and 340).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ImcFilter {
    /// Horizontal factor `γ_h`.
    pub gamma_h: f64,
    /// Vertical factor `γ_v`.
    pub gamma_v: f64,
}

/// Jitter of the four DOFs at one plane (ASD values at one frequency, or RMS).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Jitter {
    /// Horizontal shift, m (or m/√Hz).
    pub x_m: f64,
    /// Vertical shift, m (or m/√Hz).
    pub y_m: f64,
    /// Yaw tilt, rad (or rad/√Hz).
    pub theta_y_rad: f64,
    /// Pitch tilt, rad (or rad/√Hz).
    pub theta_x_rad: f64,
}

/// The shaping-optics matrix cannot be inverted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the shaping-optics ABCD matrix is singular (determinant 0)")]
pub struct SingularShaping;

/// The IMC-input requirement that corresponds to an ITF-input requirement.
pub fn imc_requirement(
    itf: Jitter,
    shaping: &RayMatrix,
    filter: ImcFilter,
) -> Result<Jitter, SingularShaping> {
    let inv = shaping.inverse().ok_or(SingularShaping)?;
    let shift = |x: f64, t: f64| (inv.a * x).hypot(inv.b * t);
    let tilt = |x: f64, t: f64| (inv.c * x).hypot(inv.d * t);
    Ok(Jitter {
        x_m: filter.gamma_h * shift(itf.x_m, itf.theta_y_rad),
        y_m: filter.gamma_v * shift(itf.y_m, itf.theta_x_rad),
        theta_y_rad: filter.gamma_h * tilt(itf.x_m, itf.theta_y_rad),
        theta_x_rad: filter.gamma_v * tilt(itf.y_m, itf.theta_x_rad),
    })
}

/// Inputs of the low-frequency accuracy budget.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LfBudget {
    /// Allowed beam displacement on the input mirror, m (paper: 1e-4 m).
    pub input_mirror_budget_m: f64,
    /// Distance from the power-recycling mirror to the input mirror `L`, m.
    pub pr_to_input_mirror_m: f64,
    /// Distance between the first two IMC mirrors `d`, m.
    pub imc_mirror_distance_m: f64,
    /// Share of the budget given to shift (the rest goes to tilt), in (0, 1).
    pub shift_share: f64,
}

/// The low-frequency requirement at the IMC input and the coefficients behind it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LfRequirement {
    /// Maximum shift at the IMC input, m.
    pub shift_m: f64,
    /// Maximum tilt at the IMC input, rad.
    pub tilt_rad: f64,
    /// Input-mirror displacement per IMC-input shift, m/m.
    pub shift_coefficient: f64,
    /// Input-mirror displacement per IMC-input tilt, m/rad.
    pub tilt_coefficient_m_per_rad: f64,
}

/// Split the input-mirror budget into shift and tilt limits at the IMC input.
pub fn lf_requirement(budget: LfBudget, shaping: &RayMatrix) -> LfRequirement {
    let l = budget.pr_to_input_mirror_m;
    // [1 L] · ABCD = [A + L C, B + L D]; times [[1, d], [0, 1]] = [r1, r1 d + r2].
    let r1 = shaping.a + l * shaping.c;
    let r2 = shaping.b + l * shaping.d;
    let k_x = r1;
    let k_theta = r1 * budget.imc_mirror_distance_m + r2;
    LfRequirement {
        shift_m: budget.shift_share * budget.input_mirror_budget_m / k_x.abs(),
        tilt_rad: (1.0 - budget.shift_share) * budget.input_mirror_budget_m / k_theta.abs(),
        shift_coefficient: k_x,
        tilt_coefficient_m_per_rad: k_theta,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_are_the_hand_expanded_row_vector() {
        // With d ≠ 0 the tilt coefficient picks up r1·d: check against the
        // explicit product [1 L]·M·[[1 d],[0 1]] written out element by element.
        let m = RayMatrix::new(2.0, 3.0, 0.5, 1.25);
        let b = LfBudget {
            input_mirror_budget_m: 1.0,
            pr_to_input_mirror_m: 4.0,
            imc_mirror_distance_m: 0.1,
            shift_share: 0.25,
        };
        let r = lf_requirement(b, &m);
        let (r1, r2) = (2.0 + 4.0 * 0.5, 3.0 + 4.0 * 1.25);
        assert!((r.shift_coefficient - r1).abs() < 1e-15);
        assert!((r.tilt_coefficient_m_per_rad - (r1 * 0.1 + r2)).abs() < 1e-15);
        assert!((r.shift_m - 0.25 / r1).abs() < 1e-15);
        assert!((r.tilt_rad - 0.75 / (r1 * 0.1 + r2)).abs() < 1e-15);
    }

    #[test]
    fn vertical_imc_requirement_uses_vertical_itf_quantities() {
        let m = RayMatrix::new(1.0, 0.0, 0.0, 1.0);
        let f = ImcFilter {
            gamma_h: 2.0,
            gamma_v: 3.0,
        };
        let itf = Jitter {
            x_m: 1.0,
            y_m: 10.0,
            theta_y_rad: 100.0,
            theta_x_rad: 1000.0,
        };
        let imc = imc_requirement(itf, &m, f).unwrap();
        assert_eq!(imc.x_m, 2.0);
        assert_eq!(imc.y_m, 30.0);
        assert_eq!(imc.theta_y_rad, 200.0);
        assert_eq!(imc.theta_x_rad, 3000.0);
        assert!(imc_requirement(itf, &RayMatrix::new(1.0, 1.0, 1.0, 1.0), f).is_err());
    }
}
