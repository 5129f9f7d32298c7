//! Piezo axis dynamics seen by the calibrated PSD: the transfer function by a
//! swept sine, and the hysteresis loop by an up-down staircase.
//!
//! Both read the PSD only (boards `[PSD]`), which sits in the focal plane of its
//! lens: beam tilt `θ = m_per_unit · x / f`, mirror tilt `α = θ / k`. The PSD is
//! a quadrant ADC board at the plant rate, so the band ends below its Nyquist
//! frequency; in practice the DAC update rate (one setpoint per block of the
//! PSD board) limits it first — a swept sine wants one sample per block.
//!
//! - **Swept sine.** A sine of `amplitude_v` on the axis at each frequency of the
//!   plan, demodulated (lock-in): gain (rad/V) and phase per frequency. With the
//!   amplitude inside the hysteresis play band the response is linear (the
//!   small-signal gain). Flat-band gain: the mean over the points up to
//!   `flat_band_max_hz`. Resonance: the highest point, refined by fitting a
//!   second-order magnitude `1/|H|² = a + b f² + c f⁴` (a linear least-squares
//!   fit, rows weighted by `1/|H|⁻²`) to the points up to 1.5× the peak:
//!   `f₀ = (a/c)^¼`, `ζ² = (b f₀²/a + 2)/4`, `Q = 1/(2ζ)`.
//! - **Hysteresis.** A staircase from `low_v` up to `high_v` and back down
//!   (settled, averaged at each step, after one unrecorded loop): the tilt on
//!   the way up and down at each voltage; the loop width is the largest
//!   down-minus-up difference, and the plateau width its mean over the steps at
//!   least `plateau_margin_v` from both turning points.

use bpc_daq::lockin::LockIn;
use bpc_drivers::can::CanBus;
use bpc_drivers::device::QuadrantAdc;

use super::actuators::PsdCalibration;
use super::matrix::least_squares;
use super::readout::{Boards, psd};
use super::{CalibrationError, CalibrationGeometry};

/// `n` frequencies log-spaced from `start_hz` to `stop_hz` (both included).
pub fn log_spaced_hz(start_hz: f64, stop_hz: f64, n: usize) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![start_hz],
        _ => (0..n)
            .map(|i| start_hz * (stop_hz / start_hz).powf(i as f64 / (n - 1) as f64))
            .collect(),
    }
}

/// Plan of a swept sine.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPlan {
    /// Piezo voltages around which the sine is applied, V.
    pub rest_v: [f64; 4],
    /// Sine amplitude on the axis, V (inside the hysteresis band for a linear
    /// response).
    pub amplitude_v: f64,
    /// Frequencies, Hz, increasing.
    pub frequencies_hz: Vec<f64>,
    /// Samples discarded at each frequency (start-up transient).
    pub settle_samples: u64,
    /// Samples demodulated at each frequency, at least.
    pub min_samples: u64,
    /// Periods demodulated at each frequency, at least.
    pub min_periods: f64,
    /// Points up to this frequency make the flat-band gain, Hz.
    pub flat_band_max_hz: f64,
}

/// One point of a transfer function.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResponsePoint {
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Mirror tilt per volt, magnitude, rad/V.
    pub gain_rad_per_v: f64,
    /// Its standard error (lock-in noise), rad/V.
    pub gain_sigma_rad_per_v: f64,
    /// Phase of tilt against voltage, rad (includes the readout's sample of delay).
    pub phase_rad: f64,
}

/// A piezo axis transfer function and what it says.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisResponse {
    /// DAC axis, 0..=3.
    pub axis: usize,
    /// The points, in plan order.
    pub points: Vec<ResponsePoint>,
    /// Mean gain of the flat-band points, rad/V, signed (sign of the in-phase part).
    pub flat_band_gain_rad_per_v: f64,
    /// Standard error of that mean (scatter of the points), rad/V.
    pub flat_band_gain_sigma_rad_per_v: f64,
    /// Frequency of the highest point, Hz.
    pub peak_hz: f64,
    /// Resonance frequency from the second-order fit, Hz (`None` when the fit
    /// does not describe a resonance).
    pub resonance_hz: Option<f64>,
    /// Quality factor from the same fit.
    pub q: Option<f64>,
}

/// Swept sine on one axis (boards `[PSD]`), see the module doc.
pub async fn measure_axis_response<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    axis: usize,
    psd_cal: &PsdCalibration,
    geometry: &CalibrationGeometry,
    plan: &SweepPlan,
) -> Result<AxisResponse, CalibrationError> {
    const STEP: &str = "swept sine";
    if axis > 3 {
        return Err(CalibrationError::measurement(
            STEP,
            format!("no DAC axis {axis}"),
        ));
    }
    let rate = geometry.rate_hz;
    let to_mirror =
        psd_cal.m_per_unit / geometry.psd_lens_focal_length_m / geometry.deflection_per_tilt;
    let mut points = Vec::with_capacity(plan.frequencies_hz.len());
    let mut in_phase = Vec::new();
    for &f in &plan.frequencies_hz {
        if !(f > 0.0 && f < rate / 2.0) {
            return Err(CalibrationError::measurement(
                STEP,
                format!("{f} Hz is outside (0, {}) Hz", rate / 2.0),
            ));
        }
        let omega = std::f64::consts::TAU * f / rate;
        let volts = |index: u64| {
            let mut v = plan.rest_v;
            v[axis] += plan.amplitude_v * (omega * index as f64).sin();
            v
        };
        boards
            .run(STEP, plan.settle_samples, volts, |_, _| {})
            .await?;
        let samples = plan
            .min_samples
            .max((plan.min_periods * rate / f).ceil() as u64);
        let mut li = LockIn::<2>::new(f, rate);
        // The drive itself through the same lock-in: the reference of the ratio.
        let mut li_drive = LockIn::<1>::new(f, rate);
        boards
            .run(STEP, samples, volts, |board, block| {
                if board == 0 {
                    for (k, s) in block.samples.iter().enumerate() {
                        let index = block.first_index + k as u64;
                        if let Some((x, y)) = psd(s) {
                            li.push(index, [x, y]);
                            li_drive.push(index, [(omega * index as f64).sin()]);
                        }
                    }
                }
            })
            .await?;
        let no_fit = || CalibrationError::measurement(STEP, "too few samples with a beam");
        let line = li.lines().ok_or_else(no_fit)?[axis % 2];
        let [drive] = li_drive.lines().ok_or_else(no_fit)?;
        let h = line.amplitude * to_mirror / (drive.amplitude * plan.amplitude_v);
        points.push(ResponsePoint {
            frequency_hz: f,
            gain_rad_per_v: h.norm(),
            gain_sigma_rad_per_v: line.amplitude_sigma * to_mirror.abs() / plan.amplitude_v,
            phase_rad: h.arg(),
        });
        if f <= plan.flat_band_max_hz {
            in_phase.push(h.norm() * h.re.signum());
        }
    }
    if in_phase.is_empty() {
        return Err(CalibrationError::measurement(
            STEP,
            "no point in the flat band: lower the first frequency",
        ));
    }
    let n = in_phase.len() as f64;
    let flat = in_phase.iter().sum::<f64>() / n;
    let flat_sigma = if in_phase.len() > 1 {
        (in_phase.iter().map(|g| (g - flat).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
    } else {
        points[0].gain_sigma_rad_per_v
    };
    let peak = points
        .iter()
        .max_by(|a, b| a.gain_rad_per_v.total_cmp(&b.gain_rad_per_v))
        .copied()
        .expect("at least one point");
    let (resonance_hz, q) = second_order_fit(&points, peak.frequency_hz * 1.5).unzip();
    Ok(AxisResponse {
        axis,
        points,
        flat_band_gain_rad_per_v: flat,
        flat_band_gain_sigma_rad_per_v: flat_sigma,
        peak_hz: peak.frequency_hz,
        resonance_hz,
        q,
    })
}

/// `(f₀, Q)` of `1/|H|² = a + b f² + c f⁴` fitted to the points up to `max_hz`.
fn second_order_fit(points: &[ResponsePoint], max_hz: f64) -> Option<(f64, f64)> {
    let used: Vec<_> = points.iter().filter(|p| p.frequency_hz <= max_hz).collect();
    let rows: Vec<Vec<f64>> = used
        .iter()
        .map(|p| {
            let y = p.gain_rad_per_v.powi(-2);
            let f2 = p.frequency_hz.powi(2);
            // Relative residuals: each row over its own y.
            vec![1.0 / y, f2 / y, f2 * f2 / y]
        })
        .collect();
    let b = vec![1.0; rows.len()];
    // Scale the columns so the fit is well conditioned (f⁴ spans many decades).
    let scale = max_hz * max_hz;
    let rows: Vec<Vec<f64>> = rows
        .into_iter()
        .map(|r| vec![r[0], r[1] / scale, r[2] / (scale * scale)])
        .collect();
    let fit = least_squares(&rows, &b).ok()?;
    let (a, bb, c) = (fit.x[0], fit.x[1] / scale, fit.x[2] / (scale * scale));
    if !(a > 0.0 && c > 0.0) {
        return None;
    }
    let f0 = (a / c).powf(0.25);
    let zeta2 = (bb * f0 * f0 / a + 2.0) / 4.0;
    (zeta2 > 0.0).then(|| (f0, 1.0 / (2.0 * zeta2.sqrt())))
}

/// Plan of a hysteresis loop.
#[derive(Debug, Clone, PartialEq)]
pub struct HysteresisPlan {
    /// Voltages of the other axes, V.
    pub rest_v: [f64; 4],
    /// Bottom of the staircase, V.
    pub low_v: f64,
    /// Top of the staircase, V.
    pub high_v: f64,
    /// Steps from bottom to top (the same back down).
    pub steps: usize,
    /// Samples discarded after each step.
    pub settle_samples: u64,
    /// Samples averaged at each step.
    pub average_samples: u64,
    /// Steps closer than this to a turning point are left out of the plateau, V.
    pub plateau_margin_v: f64,
}

/// A measured hysteresis loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hysteresis {
    /// DAC axis.
    pub axis: usize,
    /// `(volts, tilt up, tilt down)` per interior level, V and rad of mirror tilt.
    pub branches: Vec<(f64, f64, f64)>,
    /// Largest |down − up| at equal voltage, rad.
    pub width_rad: f64,
    /// Mean down − up over the plateau (levels away from the turning points), rad.
    pub plateau_width_rad: f64,
    /// Standard error of that mean (scatter of the levels), rad.
    pub plateau_width_sigma_rad: f64,
    /// Tilt span of the loop (top minus bottom), rad.
    pub span_rad: f64,
    /// `width_rad / |span_rad|`.
    pub width_fraction: f64,
}

/// Up-down staircase on one axis (boards `[PSD]`), see the module doc.
pub async fn measure_hysteresis<A: QuadrantAdc, B: CanBus>(
    boards: &mut Boards<'_, A, B>,
    axis: usize,
    psd_cal: &PsdCalibration,
    geometry: &CalibrationGeometry,
    plan: &HysteresisPlan,
) -> Result<Hysteresis, CalibrationError> {
    const STEP: &str = "hysteresis loop";
    if axis > 3 || plan.steps < 2 || plan.high_v <= plan.low_v {
        return Err(CalibrationError::measurement(
            STEP,
            "needs an axis 0..=3, at least 2 steps and high_v > low_v",
        ));
    }
    let to_mirror =
        psd_cal.m_per_unit / geometry.psd_lens_focal_length_m / geometry.deflection_per_tilt;
    let vertical = axis % 2 == 1;
    let level = |i: usize| plan.low_v + (plan.high_v - plan.low_v) * i as f64 / plan.steps as f64;
    let mut up = vec![0.0; plan.steps + 1];
    let mut down = vec![0.0; plan.steps + 1];
    // One loop unrecorded (sets the play operator on its path), one recorded.
    for recorded in [false, true] {
        let order = (0..=plan.steps).chain((0..plan.steps).rev());
        for (n, i) in order.enumerate() {
            let mut out = plan.rest_v;
            out[axis] = level(i);
            if !recorded {
                boards
                    .run(STEP, plan.settle_samples, |_| out, |_, _| {})
                    .await?;
                continue;
            }
            let mean = boards
                .mean_psd(
                    STEP,
                    out,
                    vertical,
                    plan.settle_samples,
                    plan.average_samples,
                )
                .await?
                .ok_or_else(|| {
                    CalibrationError::measurement(
                        STEP,
                        format!("no beam on the PSD at {} V: reduce the range", level(i)),
                    )
                })?;
            let tilt = to_mirror * mean;
            if n <= plan.steps {
                up[i] = tilt;
            } else {
                down[i] = tilt;
            }
        }
    }
    // The top is visited once (the turn): it belongs to both branches.
    down[plan.steps] = up[plan.steps];
    // The bottom on the way down is the next loop's start: take the first
    // loop's bottom as the recorded up-branch start and leave it out of both.
    let branches: Vec<(f64, f64, f64)> = (1..plan.steps)
        .map(|i| (level(i), up[i], down[i]))
        .collect();
    let width = branches
        .iter()
        .map(|(_, u, d)| (d - u).abs())
        .fold(0.0, f64::max);
    let plateau: Vec<f64> = branches
        .iter()
        .filter(|(v, _, _)| {
            v - plan.low_v >= plan.plateau_margin_v && plan.high_v - v >= plan.plateau_margin_v
        })
        .map(|(_, u, d)| d - u)
        .collect();
    if plateau.len() < 2 {
        return Err(CalibrationError::measurement(
            STEP,
            "fewer than 2 levels on the plateau: more steps or a smaller margin",
        ));
    }
    let n = plateau.len() as f64;
    let mean = plateau.iter().sum::<f64>() / n;
    let sigma = (plateau.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    let span = up[plan.steps] - up[0];
    Ok(Hysteresis {
        axis,
        branches,
        width_rad: width,
        plateau_width_rad: mean,
        plateau_width_sigma_rad: sigma,
        span_rad: span,
        width_fraction: width / span.abs(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_second_order_fit_recovers_an_exact_resonance() {
        // |H| = g / √((1 − r²)² + (2ζr)²), r = f/f₀: the fit is exact.
        let (g, f0, zeta) = (1e-5, 1000.0, 0.04);
        let points: Vec<_> = log_spaced_hz(5.0, 2000.0, 25)
            .into_iter()
            .map(|f| {
                let r: f64 = f / f0;
                ResponsePoint {
                    frequency_hz: f,
                    gain_rad_per_v: g / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2)).sqrt(),
                    gain_sigma_rad_per_v: 0.0,
                    phase_rad: 0.0,
                }
            })
            .collect();
        let (f, q) = second_order_fit(&points, 1500.0).unwrap();
        assert!((f - f0).abs() < 1e-6 * f0, "{f}");
        assert!((q - 1.0 / (2.0 * zeta)).abs() < 1e-6 * q, "{q}");
        let l = log_spaced_hz(1.0, 100.0, 3);
        assert!((l[1] - 10.0).abs() < 1e-12 && l[2] == 100.0);
    }
}
