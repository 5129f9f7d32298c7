//! The full 4×4 sensing matrix with its cross-couplings, from injected lines
//! that move one degree of freedom (DOF) of the beam at a time.
//!
//! Boards are `[PSD, NF, FF]`, all read at once. The sequence:
//! 1. **Small-signal actuation.** A line on each piezo axis alone, seen by the
//!    PSD: the beam tilt per volt of every axis at the line's amplitude (inside
//!    the hysteresis play band this is not the staircase gain, so the lines are
//!    shaped with what they actually do, as in [`super::sensing`]).
//! 2. **One DOF at a time.** With the actuation matrix of a plane
//!    (`shift = k(α₁(l + z₂) + α₂ z₂)`, `tilt = k(α₁ + α₂)`, `z₂` from Pzt2 to the
//!    reference plane), a *pure shift* is Pzt1 against Pzt2 with opposite beam
//!    tilts (as [`super::sensing::calibrate_near_field`] makes it), and a *pure
//!    tilt* is Pzt2 with Pzt1 at `−z₂/(l + z₂)` of its shift (Pzt2 alone also
//!    shifts the beam by `z₂ θ` at the reference plane, which would show as a
//!    spurious NF-per-tilt coupling). Each drive is demodulated on all four
//!    quadrant signals and both PSD axes.
//! 3. **The DOFs of each drive.** Tilt from the PSD (`m_per_unit · x / f`);
//!    shift `t₁ l + θ z₂`, with `t₁` Pzt1's part of the tilt (step 1 times its
//!    drive) and `θ` the PSD's tilt. The undriven plane's DOFs are taken as zero
//!    (no actuator moves them). With `R` the quadrant lines (columns = drives)
//!    and `Q` the DOFs (columns = drives), `S = R Q⁻¹`: `Q` is nearly diagonal,
//!    so each column of `S` is one drive's lines over its DOF, corrected for the
//!    small leftovers of the other DOF of its plane.
//!
//! Lines are complex (lock-in amplitudes against a common reference); `S` is
//! computed complex and its real part reported (the phases are the piezos' lag
//! at the line, ~10⁻³ rad). Sigmas propagate the quadrant lock-in noise through
//! `Q⁻¹` (the PSD's noise on the DOF amplitude is not included).

use bpc_daq::lockin::LockIn;
use bpc_drivers::can::CanBus;
use bpc_drivers::device::QuadrantAdc;
use bpc_sim::optics::sensing::{ControlMatrix, SensingMatrix};
use nalgebra::Matrix4;
use num_complex::Complex64;

use super::actuators::{PiezoCalibration, PsdCalibration};
use super::matrix::{Matrix4x4, condition_number, decoupling_db, invert4, mul4};
use super::readout::{Boards, psd, quadrant};
use super::{CalibrationError, CalibrationGeometry};

/// Plan of the sensing-matrix measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensingMatrixPlan {
    /// Piezo voltages around which the lines are injected (beam centred), V.
    pub rest_v: [f64; 4],
    /// Line frequency, Hz.
    pub frequency_hz: f64,
    /// Pzt2 amplitude of the pure-tilt lines, V.
    pub tilt_amplitude_v: f64,
    /// Pzt1 amplitude of the pure-shift lines (and of every single-axis line
    /// of step 1), V.
    pub shift_amplitude_v: f64,
    /// Samples discarded before demodulating each line.
    pub settle_samples: u64,
    /// Samples demodulated per line.
    pub samples: u64,
    /// Distance from Pzt2 to the reference plane, m (bench geometry).
    pub pzt2_to_reference_m: f64,
}

/// The measured sensing matrix, its inverse, and the theory beside them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SensingMatrixCalibration {
    /// Measured `S[signal][dof]` (rows NF_h, NF_v, FF_h, FF_v; columns x, y,
    /// θy, θx), normalised signal per m or per rad.
    pub measured: SensingMatrix,
    /// Standard error of each entry (quadrant lock-in noise).
    pub sigma: Matrix4x4,
    /// The optics core's signed matrix with leaks, for comparison.
    pub theory: SensingMatrix,
    /// `C = S⁻¹` of the measured matrix: rows x, y, θy, θx.
    pub control: ControlMatrix,
    /// `σ_max/σ_min` of the measured matrix (SI units).
    pub condition_number: f64,
    /// The same for the theory's matrix.
    pub theory_condition_number: f64,
    /// Decoupling of `C · S_theory` (measured control matrix on the theory's
    /// plant), dB: `20·log10(|m_ij|/|m_ii|)`. Rows and columns are DOFs, so a
    /// term between a shift and a tilt is in m/rad or rad/m.
    pub decoupling_db: Matrix4x4,
    /// Driving matrix in volts per DOF (rows DAC axes 0..=3, columns x, y, θy,
    /// θx): the geometric driving matrix (mirror tilt per DOF) over the
    /// staircase gains (rad/V) given to the sequence.
    pub driving_v_per_dof: Matrix4x4,
    /// Small-signal mirror tilt per volt of each axis at the line amplitude,
    /// rad/V (from step 1; below the staircase gain inside the hysteresis band).
    pub small_signal_gain_rad_per_v: [f64; 4],
    /// DOF amplitude of each pure drive (m, m, rad, rad).
    pub dof_amplitude: [f64; 4],
}

/// One demodulated drive: PSD tilts `[θy, θx]` (rad) and quadrant lines
/// `[NF_h, NF_v, FF_h, FF_v]` with their sigmas.
struct Lines {
    tilt: [Complex64; 2],
    quadrant: [Complex64; 4],
    quadrant_sigma: [f64; 4],
}

async fn demodulate_all<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    step: &'static str,
    plan: &SensingMatrixPlan,
    drive: [f64; 4],
    psd_cal: &PsdCalibration,
    geometry: &CalibrationGeometry,
) -> Result<Lines, CalibrationError> {
    let rate = geometry.rate_hz;
    let omega = std::f64::consts::TAU * plan.frequency_hz / rate;
    let volts = |index: u64| {
        let s = (omega * index as f64).sin();
        std::array::from_fn(|i| plan.rest_v[i] + drive[i] * s)
    };
    boards
        .run(step, plan.settle_samples, volts, |_, _| {})
        .await?;
    let mut li_psd = LockIn::<2>::new(plan.frequency_hz, rate);
    let mut li_nf = LockIn::<2>::new(plan.frequency_hz, rate);
    let mut li_ff = LockIn::<2>::new(plan.frequency_hz, rate);
    boards
        .run(step, plan.samples, volts, |board, block| {
            for (k, s) in block.samples.iter().enumerate() {
                let index = block.first_index + k as u64;
                match board {
                    0 => {
                        if let Some((x, y)) = psd(s) {
                            li_psd.push(index, [x, y]);
                        }
                    }
                    1 => {
                        if let Some((h, v, _)) = quadrant(s) {
                            li_nf.push(index, [h, v]);
                        }
                    }
                    _ => {
                        if let Some((h, v, _)) = quadrant(s) {
                            li_ff.push(index, [h, v]);
                        }
                    }
                }
            }
        })
        .await?;
    let no_fit =
        || CalibrationError::measurement(step, "too few samples with a beam to demodulate");
    let p = li_psd.lines().ok_or_else(no_fit)?;
    let n = li_nf.lines().ok_or_else(no_fit)?;
    let f = li_ff.lines().ok_or_else(no_fit)?;
    let to_tilt = psd_cal.m_per_unit / geometry.psd_lens_focal_length_m;
    let q = [n[0], n[1], f[0], f[1]];
    Ok(Lines {
        tilt: [p[0].amplitude * to_tilt, p[1].amplitude * to_tilt],
        quadrant: q.map(|l| l.amplitude),
        quadrant_sigma: q.map(|l| l.amplitude_sigma),
    })
}

/// The driving matrix in volts per DOF from the geometry and per-axis gains
/// (rad/V): per plane `[α₁, α₂] = D [shift, tilt]` with
/// `D = M⁻¹`, `M = k [[l + z₂, z₂], [1, 1]]`, then `V = α / g`.
pub fn driving_v_per_dof(
    geometry: &CalibrationGeometry,
    pzt2_to_reference_m: f64,
    gain_rad_per_v: [f64; 4],
) -> Matrix4x4 {
    let k = geometry.deflection_per_tilt;
    let (l, z2) = (geometry.pzt_separation_m, pzt2_to_reference_m);
    // M⁻¹ = [[1, −z₂], [−1, l + z₂]] / (k l).
    let d = [[1.0, -z2], [-1.0, l + z2]].map(|r| r.map(|v| v / (k * l)));
    let mut out = [[0.0; 4]; 4];
    for plane in 0..2 {
        let (shift, tilt) = (plane, plane + 2);
        for (mirror, row) in d.iter().enumerate() {
            let axis = 2 * mirror + plane;
            out[axis][shift] = row[0] / gain_rad_per_v[axis];
            out[axis][tilt] = row[1] / gain_rad_per_v[axis];
        }
    }
    out
}

/// Measure the 4×4 sensing matrix (boards `[PSD, NF, FF]`, beam centred at
/// `plan.rest_v`), invert it, and put the theory's `theory` beside it.
/// `piezo` are the staircase calibrations of axes 0..=3 (for the driving
/// matrix reported).
pub async fn measure_sensing_matrix<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    psd_cal: &PsdCalibration,
    piezo: &[PiezoCalibration; 4],
    geometry: &CalibrationGeometry,
    theory: &SensingMatrix,
    plan: &SensingMatrixPlan,
) -> Result<SensingMatrixCalibration, CalibrationError> {
    const STEP: &str = "sensing matrix";
    let k = geometry.deflection_per_tilt;
    let (l, z2) = (geometry.pzt_separation_m, plan.pzt2_to_reference_m);
    let a = plan.shift_amplitude_v;
    // 1. Beam tilt per volt of each axis alone, in its plane.
    let mut tilt_per_v = [Complex64::new(0.0, 0.0); 4];
    for (axis, t) in tilt_per_v.iter_mut().enumerate() {
        let mut drive = [0.0; 4];
        drive[axis] = a;
        let lines = demodulate_all(boards, STEP, plan, drive, psd_cal, geometry).await?;
        *t = lines.tilt[axis % 2] / a;
        if t.norm() == 0.0 {
            return Err(CalibrationError::measurement(
                STEP,
                format!("axis {axis} did not move the beam on the PSD"),
            ));
        }
    }
    // 2–3. One DOF at a time: drives, their DOFs and their lines.
    let mut q = Matrix4::<Complex64>::zeros();
    let mut r = Matrix4::<Complex64>::zeros();
    let mut r_sigma = [[0.0; 4]; 4];
    for dof in 0..4 {
        let plane = dof % 2;
        let (a1, a2) = (plane, plane + 2);
        let (t1, t2) = (tilt_per_v[a1], tilt_per_v[a2]);
        let mut drive = [0.0; 4];
        if dof < 2 {
            drive[a1] = a;
            drive[a2] = -a * (t1 / t2).re;
        } else {
            drive[a2] = plan.tilt_amplitude_v;
            drive[a1] = -plan.tilt_amplitude_v * z2 / (l + z2) * (t2 / t1).re;
        }
        let lines = demodulate_all(boards, STEP, plan, drive, psd_cal, geometry).await?;
        let theta = lines.tilt[plane];
        let pzt1_tilt = t1 * drive[a1];
        q[(plane, dof)] = pzt1_tilt * l + theta * z2;
        q[(plane + 2, dof)] = theta;
        for s in 0..4 {
            r[(s, dof)] = lines.quadrant[s];
            r_sigma[s][dof] = lines.quadrant_sigma[s];
        }
    }
    let q_inv = q.try_inverse().ok_or_else(|| {
        CalibrationError::measurement(STEP, "the drives did not move four independent DOFs")
    })?;
    let s_complex = r * q_inv;
    let measured: Matrix4x4 =
        std::array::from_fn(|i| std::array::from_fn(|j| s_complex[(i, j)].re));
    let sigma: Matrix4x4 = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            (0..4)
                .map(|kk| (r_sigma[i][kk] * q_inv[(kk, j)].norm()).powi(2))
                .sum::<f64>()
                .sqrt()
        })
    });
    let inv = invert4(&measured).map_err(|e| CalibrationError::measurement(STEP, e.to_string()))?;
    let dof_amplitude = std::array::from_fn(|dof| q[(dof, dof)].norm());
    Ok(SensingMatrixCalibration {
        measured: SensingMatrix(measured),
        sigma,
        theory: *theory,
        control: ControlMatrix(inv.inverse),
        condition_number: inv.condition_number,
        theory_condition_number: condition_number(&theory.0),
        decoupling_db: decoupling_db(&mul4(&inv.inverse, &theory.0)),
        driving_v_per_dof: driving_v_per_dof(
            geometry,
            plan.pzt2_to_reference_m,
            piezo.each_ref().map(|p| p.gain_rad_per_v),
        ),
        small_signal_gain_rad_per_v: tilt_per_v.map(|t| t.norm() * t.re.signum() / k),
        dof_amplitude,
    })
}
