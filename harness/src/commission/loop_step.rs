//! Step 4 of the commissioning run: close the loops and measure them.
//!
//! A crew closes one loop at a time. The servo is engaged with every DOF's
//! corrector switched off; then, per DOF, a swept sine at its control point
//! with its loop still open (the DOFs closed so far hold the beam) measures
//! `L = −G·K` around the phase crossover, where too much gain shows. A DOF
//! whose gain margin there is not positive is left open and the run stops:
//! closing it would make it run away. Once all four are closed and settled,
//! each is measured closed by swept sine at its error point (UGF, margins,
//! model agreement), and the tilts also by noise injection with coherence.

use bpc_daq::servo::{CorrectorSet, DOF_NAMES, Servo};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

use super::lockstep::{lock, wire};
use super::{Progress, StepError};
use crate::calibration::CalibrationError;
use crate::measure::loop_tf::{
    Amplitude, Injection, LoopTf, LoopTfLimits, Method, NoisePlan, SweptSinePlan, design_ugf_hz,
    loop_model, measure_noise, measure_swept_sine, model_open_loop,
};
use crate::procedure::{LoopStep, Sweep};
use crate::rig::Rig;
use crate::verdict::{Limit, Location, Outcome, Verdict};

/// The step name of the loop verdicts.
pub const STEP: &str = "loop";

/// What the loop step measured (`loop.json`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopResults {
    /// Loop-broken checks, in the order the DOFs were closed.
    pub checks: Vec<LoopTf>,
    /// Closed-loop swept sines, per DOF.
    pub swept_sine: Vec<LoopTf>,
    /// Noise injections (tilts).
    pub noise: Vec<LoopTf>,
    /// The design UGF of each DOF's corrector, Hz (`x`, `y`, `theta_y`, `theta_x`).
    pub design_ugf_hz: [f64; 4],
}

/// The order the loops are closed in: the tilts (fast, 20 Hz) first, so the
/// beam's direction is held while the slow shift loops are checked.
pub const CLOSING_ORDER: [usize; 4] = [2, 3, 0, 1];

fn plan(dof: usize, sweep: &Sweep, injection: Injection) -> SweptSinePlan {
    SweptSinePlan {
        dof,
        frequencies_hz: sweep.frequencies_hz.clone(),
        amplitude: Amplitude::PerFrequency {
            values: sweep.amplitudes.clone(),
        },
        injection,
        settle_cycles: sweep.settle_cycles,
        integrate_cycles: sweep.integrate_cycles,
        min_settle_samples: sweep.min_settle_samples,
        min_integrate_samples: sweep.min_integrate_samples,
    }
}

/// The smallest gain margin over the phase crossovers of measured points
/// (`L` crossing the negative real axis), dB, with its frequency; `None`
/// without a crossover in the points.
pub fn crossover_gain_margin(tf: &LoopTf) -> Option<(f64, f64)> {
    let pts: Vec<(f64, Complex64)> = tf
        .points
        .iter()
        .map(|p| (p.frequency_hz, Complex64::new(p.open_loop.0, p.open_loop.1)))
        .collect();
    let mut worst: Option<(f64, f64)> = None;
    for w in pts.windows(2) {
        let ((f0, a), (f1, b)) = (w[0], w[1]);
        if a.im == b.im || a.im * b.im > 0.0 {
            continue;
        }
        let t = a.im / (a.im - b.im);
        if a.re + t * (b.re - a.re) >= 0.0 {
            continue;
        }
        let f = (f0.ln() + t * (f1.ln() - f0.ln())).exp();
        let mag = (a.norm().ln() + t * (b.norm().ln() - a.norm().ln())).exp();
        let db = -20.0 * mag.log10();
        if worst.is_none_or(|(g, _)| db < g) {
            worst = Some((db, f));
        }
    }
    worst
}

/// The verdict of a loop-broken check: the gain margin at the phase
/// crossover must be positive (closing the loop would otherwise run away).
pub fn check_verdict(tf: &LoopTf, marginal: f64) -> Verdict {
    let gm = crossover_gain_margin(tf);
    Verdict::new(
        format!("loop.check.{}.gain_margin", tf.dof),
        STEP,
        format!(
            "{}: gain margin at the phase crossover, measured with the loop open before closing it (not positive: closing it would run away)",
            tf.dof
        ),
        Limit::Above { min: 0.0 },
        marginal,
        gm.map_or(f64::NAN, |g| g.0),
        "dB",
        Location {
            dof: Some(tf.dof.clone()),
            frequency_hz: gm.map(|g| g.1),
            band_hz: tf
                .points
                .first()
                .zip(tf.points.last())
                .map(|(a, b)| (a.frequency_hz, b.frequency_hz)),
        },
    )
}

/// Engage the servo, close the DOFs one by one after their checks, settle,
/// and measure each. Returns what was measured, the verdicts, and whether
/// every DOF was closed (a failed check leaves the loop open and stops).
pub async fn run(
    rig: &mut Rig,
    servo: &mut Servo,
    next_sync: &mut u64,
    correctors: &CorrectorSet,
    step: &LoopStep,
    progress: &mut dyn Progress,
) -> Result<(LoopResults, Vec<Verdict>, bool), StepError> {
    let limits: LoopTfLimits = step.limits;
    let bench = rig.bench.clone();
    let mut results = LoopResults {
        design_ugf_hz: std::array::from_fn(|d| design_ugf_hz(&correctors.dofs[d])),
        ..LoopResults::default()
    };
    let mut verdicts = Vec::new();
    let models: Vec<_> = (0..4).map(|d| loop_model(&bench, d)).collect();
    let model = |d: usize, servo: &Servo| {
        let m = models[d].clone();
        let module = servo.module(d).clone();
        move |f: f64| {
            m.as_ref().map_or(Complex64::new(f64::NAN, 0.0), |m| {
                model_open_loop(m, &module, f)
            })
        }
    };
    servo
        .engage()
        .map_err(|e| CalibrationError::measurement(STEP, format!("engaging the servo: {e}")))?;
    for d in 0..4 {
        let m = servo.module_mut(d);
        m.set_input(false);
        m.set_output(false)
            .map_err(|e| CalibrationError::measurement(STEP, format!("opening {d}: {e}")))?;
    }
    let mut w = wire(rig, servo, *next_sync);
    for &d in &CLOSING_ORDER {
        let name = DOF_NAMES[d];
        progress.doing(&format!(
            "{name}: loop open, swept sine at the control point (stability before closing)"
        ));
        let sweep = if d < 2 {
            &step.check.shift
        } else {
            &step.check.tilt
        };
        let points =
            measure_swept_sine(&mut w, &plan(d, sweep, Injection::ControlPointLoopBroken)).await?;
        let tf =
            LoopTf::from_swept_sine(d, Method::LoopBroken, &points, model(d, w.servo), &limits);
        let v = check_verdict(&tf, limits.marginal);
        let stable = v.outcome != Outcome::Fail;
        results.checks.push(tf);
        verdicts.push(v);
        if !stable {
            *next_sync = w.next_sync;
            return Ok((results, verdicts, false));
        }
        progress.doing(&format!("{name}: closing the loop"));
        let m = w.servo.module_mut(d);
        m.reset();
        m.set_input(true);
        m.set_output(true)
            .map_err(|e| CalibrationError::measurement(STEP, format!("closing {name}: {e}")))?;
    }
    progress.doing("all four loops closed: waiting for the lock");
    lock(&mut w, 10.0, step.settle_s).await?;
    let mut swept = Vec::new();
    for d in [0usize, 1, 2, 3] {
        progress.doing(&format!(
            "{}: closed loop, swept sine at the error point",
            DOF_NAMES[d]
        ));
        let sweep = if d < 2 { &step.shift } else { &step.tilt };
        let points = measure_swept_sine(&mut w, &plan(d, sweep, Injection::ErrorPoint)).await?;
        let tf = LoopTf::from_swept_sine(d, Method::SweptSine, &points, model(d, w.servo), &limits);
        verdicts.extend(tf.verdicts(results.design_ugf_hz[d], &limits));
        swept.push(tf);
    }
    results.swept_sine = swept;
    if let Some(n) = &step.noise {
        for d in [2usize, 3] {
            progress.doing(&format!(
                "{}: noise injection at the error point (coherence)",
                DOF_NAMES[d]
            ));
            let result = measure_noise(
                &mut w,
                &NoisePlan {
                    dof: d,
                    asd_per_rt_hz: n.asd_rad_per_rthz,
                    band_hz: n.band_hz,
                    settle_s: n.settle_s,
                    duration_s: n.duration_s,
                    segment_s: n.segment_s,
                    seed: 7 + d as u64,
                },
            )
            .await?;
            let tf = LoopTf::from_noise(d, &result, n.judged_hz, model(d, w.servo), &limits);
            // Inside the judged band there is a UGF but no phase crossover: the
            // gain margin is the swept sine's to judge.
            verdicts.extend(
                tf.verdicts(results.design_ugf_hz[d], &limits)
                    .into_iter()
                    .filter(|v| !v.id.ends_with(".gain_margin"))
                    .map(|mut v| {
                        v.id = v.id.replacen("loop.tf.", "loop.noise.", 1);
                        v.description = format!("{} (noise injection)", v.description);
                        v
                    }),
            );
            results.noise.push(tf);
        }
    }
    if w.stats.lost_periods > 0 {
        return Err(CalibrationError::measurement(
            STEP,
            format!(
                "{} loop periods lost on the wire: the bus cannot keep up",
                w.stats.lost_periods
            ),
        )
        .into());
    }
    *next_sync = w.next_sync;
    Ok((results, verdicts, true))
}
