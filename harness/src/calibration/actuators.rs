//! Actuator calibration: the PSD from known stage steps, then each piezo axis
//! from the PSD.

use bpc_drivers::can::CanBus;
use bpc_drivers::device::{QuadrantAdc, TranslationStage};

use super::fit::{LineFit, fit_line};
use super::readout::{Boards, psd};
use super::{CalibrationError, CalibrationGeometry};

/// PSD calibration result.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PsdCalibration {
    /// Metres of spot motion per normalised unit along x (half the effective
    /// active length).
    pub m_per_unit: f64,
    /// Its standard error.
    pub m_per_unit_sigma: f64,
    /// The fit of normalised x against stage position.
    pub fit: LineFit,
    /// The points fitted: `(stage position m, mean normalised x)`.
    pub points: Vec<(f64, f64)>,
}

/// Plan of the PSD calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct PsdPlan {
    /// Stage positions, m (at least 3, spanning well under the PSD size).
    pub positions_m: Vec<f64>,
    /// Samples discarded after each move.
    pub settle_samples: u64,
    /// Samples averaged at each position.
    pub average_samples: u64,
}

/// Step the stage under the PSD and fit the normalised reading against the
/// position. The spot moves opposite to the stage, so `x = c − p / m_per_unit`.
pub async fn calibrate_psd<A: QuadrantAdc, S: TranslationStage>(
    stage: &mut S,
    psd_adc: &mut A,
    plan: &PsdPlan,
) -> Result<PsdCalibration, CalibrationError> {
    const STEP: &str = "PSD calibration";
    let mut points = Vec::with_capacity(plan.positions_m.len());
    for &p in &plan.positions_m {
        psd_adc
            .stop()
            .await
            .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
        stage
            .move_absolute(p)
            .await
            .map_err(|e| CalibrationError::device(STEP, "stage", e))?;
        let at = stage
            .position()
            .await
            .map_err(|e| CalibrationError::device(STEP, "stage", e))?;
        psd_adc
            .start()
            .await
            .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
        let mut seen = 0u64;
        let (mut sum, mut n) = (0.0, 0u64);
        while seen < plan.settle_samples + plan.average_samples {
            let block = psd_adc
                .next_block()
                .await
                .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
            for s in &block.samples {
                if seen >= plan.settle_samples
                    && let Some((x, _)) = psd(s)
                {
                    sum += x;
                    n += 1;
                }
                seen += 1;
            }
        }
        if n * 2 < plan.average_samples {
            return Err(CalibrationError::measurement(
                STEP,
                format!("no beam on the PSD at stage position {at} m: check the PSD path"),
            ));
        }
        points.push((at, sum / n as f64));
    }
    let fit = fit_line(&points).map_err(|e| CalibrationError::measurement(STEP, e.to_string()))?;
    if fit.slope == 0.0 {
        return Err(CalibrationError::measurement(
            STEP,
            "the PSD did not see the stage move",
        ));
    }
    let m_per_unit = -1.0 / fit.slope;
    Ok(PsdCalibration {
        m_per_unit,
        m_per_unit_sigma: fit.slope_sigma / (fit.slope * fit.slope),
        fit,
        points,
    })
}

/// One piezo axis calibration result.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PiezoCalibration {
    /// DAC axis, 0..=3 (Pzt1 X, Pzt1 Y, Pzt2 X, Pzt2 Y).
    pub axis: usize,
    /// Mirror tilt per volt, rad/V.
    pub gain_rad_per_v: f64,
    /// Its standard error.
    pub gain_sigma: f64,
    /// The fit of mirror tilt against voltage.
    pub fit: LineFit,
    /// The points fitted: `(V, mirror tilt rad)`.
    pub points: Vec<(f64, f64)>,
}

/// Plan of a piezo-axis staircase.
#[derive(Debug, Clone, PartialEq)]
pub struct PiezoPlan {
    /// Voltages of the other axes while this one steps, V.
    pub rest_v: [f64; 4],
    /// Voltages of the stepped axis, V, in increasing order (a monotonic sweep:
    /// past the first step hysteresis only shifts the line, not its slope). The
    /// sweep starts from `approach_v`.
    pub steps_v: Vec<f64>,
    /// Where the axis starts from, below the first step, V.
    pub approach_v: f64,
    /// Samples discarded after each step (mechanical settling).
    pub settle_samples: u64,
    /// Samples averaged at each step.
    pub average_samples: u64,
}

/// Step one axis (through the DAC, open loop) and fit the mirror tilt the PSD
/// sees: spot `u = m_per_unit · x_norm`, beam tilt `θ = u / f` (+ constant),
/// mirror tilt `α = θ / k`.
pub async fn calibrate_piezo_axis<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    axis: usize,
    psd_cal: &PsdCalibration,
    geometry: &CalibrationGeometry,
    plan: &PiezoPlan,
) -> Result<PiezoCalibration, CalibrationError> {
    const STEP: &str = "piezo calibration";
    if axis > 3 {
        return Err(CalibrationError::measurement(
            STEP,
            format!("no DAC axis {axis}"),
        ));
    }
    let vertical = axis % 2 == 1;
    let volts_at = |v: f64| {
        let mut out = plan.rest_v;
        out[axis] = v;
        out
    };
    let approach = volts_at(plan.approach_v);
    boards
        .run(STEP, plan.settle_samples, |_| approach, |_, _| {})
        .await?;
    let mut points = Vec::with_capacity(plan.steps_v.len());
    for &v in &plan.steps_v {
        let mean = boards
            .mean_psd(
                STEP,
                volts_at(v),
                vertical,
                plan.settle_samples,
                plan.average_samples,
            )
            .await?
            .ok_or_else(|| {
                CalibrationError::measurement(
                    STEP,
                    format!("no beam on the PSD with axis {axis} at {v} V: reduce the step range"),
                )
            })?;
        let theta = psd_cal.m_per_unit * mean / geometry.psd_lens_focal_length_m;
        points.push((v, theta / geometry.deflection_per_tilt));
    }
    let fit = fit_line(&points).map_err(|e| CalibrationError::measurement(STEP, e.to_string()))?;
    Ok(PiezoCalibration {
        axis,
        gain_rad_per_v: fit.slope,
        gain_sigma: fit.slope_sigma,
        fit,
        points,
    })
}

/// Plan of a hysteresis relaxation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelaxPlan {
    /// Voltages to settle at, V.
    pub rest_v: [f64; 4],
    /// Starting amplitude of the oscillation, V (above the hysteresis width).
    pub amplitude_v: f64,
    /// Period of the oscillation, samples.
    pub period_samples: u64,
    /// Number of periods over which the amplitude decays to zero.
    pub periods: u64,
}

/// Leave every piezo axis at `rest_v` with its hysteresis relaxed: an
/// oscillation about the rest voltage whose amplitude decays linearly to zero
/// (as a magnet is demagnetised). A piezo's voltage-to-tilt curve depends on the
/// path taken; after a staircase the same voltage leaves the mirror offset by up
/// to the loop's width, which would put the beam off-centre on the quadrants.
pub async fn relax_hysteresis<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    plan: &RelaxPlan,
) -> Result<(), CalibrationError> {
    let total = plan.period_samples * plan.periods;
    let mut start: Option<u64> = None;
    boards
        .run(
            "hysteresis relaxation",
            total + plan.period_samples,
            |index| {
                let t0 = *start.get_or_insert(index);
                let t = index.saturating_sub(t0) as f64;
                let left = (1.0 - t / total as f64).max(0.0);
                let s = (std::f64::consts::TAU * t / plan.period_samples as f64).sin();
                plan.rest_v.map(|v| v + plan.amplitude_v * left * s)
            },
            |_, _| {},
        )
        .await
}
