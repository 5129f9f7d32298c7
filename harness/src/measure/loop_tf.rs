//! The open-loop transfer function `L(f)` of one DOF of the BPC loop, measured
//! over the wire while the servo runs in lockstep with the bench, compared with
//! the loop model, and judged: UGF near the design, phase and gain margins, and
//! model agreement (Canuel et al., "A sub-nrad beam pointing monitoring and
//! stabilization system", for the loops being measured).
//!
//! Why the excitation is the reference: with `e` injected at a DOF's error
//! point, the servo's test points give `after = error + e` (the corrector's
//! input) and `before = error`; in closed loop `after = (e + n)/(1 + L)` and
//! `before = after − e = (n − L·e)/(1 + L)`, with `n` the jitter as sensed.
//! Demodulated against `e` (lock-in) or cross-correlated with it (Welch), `n`
//! averages out and `L = −H(e→before)/H(e→after)`, unbiased by the jitter.
//!
//! Three ways, all through [`WireLoop`] (the lockstep loop of
//! [`crate::closed_loop`] with an excitation):
//! - [`measure_swept_sine`] with [`Injection::ErrorPoint`]: a sine per
//!   frequency at the error point, `settle` then `integrate` whole cycles,
//!   lock-in of `after` and `before`; the quality is the lock-in's relative
//!   1σ of `|L|` (white-residual assumption).
//! - [`measure_noise`]: band-limited Gaussian noise at the error point,
//!   `CrossWelch` of `e→before` and `e→after`; the quality is the smaller of the
//!   two coherences.
//! - [`measure_swept_sine`] with [`Injection::ControlPointLoopBroken`]: for a
//!   loop that would not be stable closed (a corrector with too much gain).
//!   Closing such a loop over the wire makes it run away and trip, so nothing
//!   is measured; instead the DOF's loop is opened (the corrector's input and
//!   output switches off, so its integrators hold and nothing it computes
//!   reaches the mirrors; the other DOFs stay locked and keep the beam on the
//!   quadrants), a sine is injected at the control point `u`, the plant
//!   `G = error/u` is demodulated, and `L = −G·K` with `K` the corrector's own
//!   response (a digital filter, known exactly: [`FilterModule::response`]).
//!   This is how an open-loop gain is measured on a loop one does not dare to
//!   close; the DOF is left open afterwards (closing it is the caller's call).
//!
//! The model is `K(f)·P(f)`: the servo's corrector ([`FilterModule::response`],
//! its target gain included) times [`loop_model`] of the bench (the two mirrors'
//! resonances weighted by the driving matrix and the small-signal piezo gain),
//! as `daq/tests/servo_design.rs` designs the correctors, but with the
//! zero-order hold's half sample of delay ([`LOOP_DELAY_SAMPLES`]) instead of
//! the design's conservative whole sample.
//!
//! Design UGFs: the corrector file normalises each corrector at its UGF
//! (`normalise_at_hz`, with `gain` ≈ 1/|P(UGF)|), so [`design_ugf_hz`] is that
//! frequency (20 Hz tilt, 1 Hz shift in the default set).

use std::f64::consts::{PI, TAU};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use bpc_daq::filter::{AnalogZpk, Cascade};
use bpc_daq::lockin::LockIn;
use bpc_daq::servo::{
    CorrectorDesign, DOF_NAMES, DOFS, Excitation, FilterModule, LoopModel, Margins, Servo,
    WeightedResonance, margins,
};
use bpc_daq::spectra::WelchConfig;
use bpc_daq::spectra::cross::CrossWelch;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::CanBus;
use bpc_drivers::dac::driver::DacDriver;
use bpc_sim::bench::Bench;
use bpc_sim::optics::abcd::Plane;
use bpc_sim::plant::piezo::PiezoAxisSpec;
use bpc_sim::plant::random::Noise;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationError;
use crate::closed_loop::{LockstepPlan, LoopStats, run_lockstep_excited};
use crate::verdict::{Limit, Location, Verdict};

const STEP: &str = "loop.tf";

/// The loop model of DOF `dof` (0..4: `x`, `y`, `theta_y`, `theta_x`) on
/// `bench`: the two mirrors' resonances weighted by how the driving matrix
/// splits the DOF between them and by the small-signal piezo gain inside the
/// hysteresis play band (`1 − hysteresis_weight`), and [`LOOP_DELAY_SAMPLES`]
/// of delay. `None` for a bench without a plant, an invalid DOF or mirrors
/// that do not separate the DOFs.
pub fn loop_model(bench: &Bench, dof: usize) -> Option<LoopModel> {
    let p = bench.plant.as_ref()?;
    if dof >= DOFS {
        return None;
    }
    let plane = if dof == 0 || dof == 2 {
        Plane::X
    } else {
        Plane::Y
    };
    let m = p.actuators.actuation_matrix();
    let d = m.inverse()?;
    let (w1, w2) = if dof < 2 {
        (m.a * d.a, m.b * d.c)
    } else {
        (m.c * d.b, m.d * d.d)
    };
    let res = |a: &PiezoAxisSpec, w: f64| WeightedResonance {
        frequency_hz: a.resonance_hz,
        damping: a.damping,
        weight: w * (1.0 - a.hysteresis_weight),
    };
    Some(LoopModel {
        sample_rate_hz: p.rate_hz,
        delay_samples: LOOP_DELAY_SAMPLES,
        resonances: vec![res(p.pzt1.get(plane), w1), res(p.pzt2.get(plane), w2)],
    })
}

/// Phase delay of the lockstep loop, samples. The command computed from
/// sample `n` is held over the next period (zero-order hold) and the beam is
/// sampled at that period's end: it is first *seen* one sample later, but the
/// zero-order-hold equivalent of the continuous plant `P` is
/// `P(jω)·e^{−jωT/2}·(1 + O((ωT)²))`, i.e. half a sample of phase delay. The
/// measurement over the wire shows exactly that (the one-sample model of
/// `bpc_daq`'s design tests lags it by `ω·T/2`: 7° at 400 Hz), so the model
/// compared with measurements uses half a sample.
pub const LOOP_DELAY_SAMPLES: f64 = 0.5;

/// The model open-loop response `K(f)·P(f)` of a corrector on a loop model.
pub fn model_open_loop(
    model: &LoopModel,
    corrector: &FilterModule,
    frequency_hz: f64,
) -> Complex64 {
    corrector.response(frequency_hz) * model.plant_response(frequency_hz)
}

/// The UGF a corrector is designed for: the corrector file normalises each
/// design at its UGF (`normalise_at_hz`), Hz.
pub fn design_ugf_hz(design: &CorrectorDesign) -> f64 {
    design.normalise_at_hz
}

/// The lockstep loop a measurement runs on: the drivers, the servo, and where
/// the SYNC count stands. Every run continues from [`WireLoop::next_sync`].
pub struct WireLoop<'a, B: CanBus> {
    /// NF board (sync-triggered, one sample per frame, started).
    pub nf: &'a mut AdcDriver<B>,
    /// FF board (same).
    pub ff: &'a mut AdcDriver<B>,
    /// The piezo DAC (armed).
    pub dac: &'a mut DacDriver<B>,
    /// The servo.
    pub servo: &'a mut Servo,
    /// ADC gain code the quadrant boards were configured with.
    pub adc_gain: u8,
    /// How long to wait for a board's sample after its SYNC.
    pub sample_timeout: Duration,
    /// SYNC index of the next period.
    pub next_sync: u64,
    /// Counters of every period run through this loop.
    pub stats: LoopStats,
}

impl<B: CanBus> WireLoop<'_, B> {
    /// Run `periods` lockstep periods from [`WireLoop::next_sync`] with
    /// `excite(n)` injected in period `n`; `observe(n, servo)` after each.
    pub async fn run(
        &mut self,
        periods: u64,
        excite: impl FnMut(u64) -> Excitation,
        observe: impl FnMut(u64, &Servo),
    ) -> Result<(), CalibrationError> {
        let plan = LockstepPlan {
            adc_gain: self.adc_gain,
            first: self.next_sync,
            periods,
            sample_timeout: self.sample_timeout,
        };
        let s = run_lockstep_excited(
            self.nf, self.ff, self.dac, self.servo, &plan, excite, observe,
        )
        .await?;
        self.next_sync += periods;
        self.stats.samples += s.samples;
        self.stats.missing_samples += s.missing_samples;
        self.stats.misaligned += s.misaligned;
        self.stats.lost_periods += s.lost_periods;
        Ok(())
    }

    fn sample_rate_hz(&self) -> f64 {
        self.servo.config().sample_rate_hz
    }
}

/// Excitation amplitude of a swept sine, DOF units (m for `x`, `y`; rad for
/// `theta_y`, `theta_x`), peak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Amplitude {
    /// The same amplitude at every frequency.
    Constant {
        /// Peak amplitude.
        value: f64,
    },
    /// One amplitude per frequency of the plan, in the same order.
    PerFrequency {
        /// Peak amplitudes.
        values: Vec<f64>,
    },
}

impl Amplitude {
    /// The amplitude at the plan's `index`-th frequency (`None` past the list).
    pub fn at(&self, index: usize) -> Option<f64> {
        match self {
            Amplitude::Constant { value } => Some(*value),
            Amplitude::PerFrequency { values } => values.get(index).copied(),
        }
    }
}

/// Where a swept sine goes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Injection {
    /// At the error point of the closed loop: `L = −before/after`.
    #[default]
    ErrorPoint,
    /// At the control point with the DOF's loop opened (corrector input and
    /// output switched off; left open afterwards): `L = −(error/u)·K`.
    ControlPointLoopBroken,
}

/// A swept-sine measurement of one DOF (data: a procedure file carries it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweptSinePlan {
    /// DOF index, 0..4 in `x`, `y`, `theta_y`, `theta_x` order.
    pub dof: usize,
    /// Frequencies, Hz, increasing (the margins are read between neighbours).
    pub frequencies_hz: Vec<f64>,
    /// Excitation amplitude.
    pub amplitude: Amplitude,
    /// Where the sine is injected.
    #[serde(default)]
    pub injection: Injection,
    /// Cycles run at each frequency before demodulating (the closed loop's
    /// transient from the frequency change).
    pub settle_cycles: f64,
    /// Cycles demodulated at each frequency (rounded to whole samples).
    pub integrate_cycles: f64,
    /// At least this many samples of settling, whatever the frequency.
    pub min_settle_samples: u64,
    /// At least this many samples demodulated, whatever the frequency.
    #[serde(default)]
    pub min_integrate_samples: u64,
}

/// One swept-sine point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweptSinePoint {
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Excitation amplitude (peak, DOF units).
    pub amplitude: f64,
    /// The measured open-loop response `L`.
    pub open_loop: Complex64,
    /// Relative 1σ of `|L|` from the lock-in fits' residuals (≈ the phase's
    /// 1σ in rad).
    pub relative_sigma: f64,
    /// Samples demodulated.
    pub samples: u64,
    /// Periods of the integration that were lost on the wire (skipped).
    pub lost_periods: u64,
}

fn invalid(message: impl Into<String>) -> CalibrationError {
    CalibrationError::measurement(STEP, message)
}

/// Measure `L` at each frequency of `plan` (see the module docs). The servo
/// must be running; for [`Injection::ErrorPoint`] locked, for
/// [`Injection::ControlPointLoopBroken`] the DOF is opened here first (the
/// first frequency's settling also covers the switches' fade).
pub async fn measure_swept_sine<B: CanBus>(
    wire: &mut WireLoop<'_, B>,
    plan: &SweptSinePlan,
) -> Result<Vec<SweptSinePoint>, CalibrationError> {
    let dof = plan.dof;
    if dof >= DOFS {
        return Err(invalid(format!("DOF index {dof}: want 0..4")));
    }
    if !wire.servo.state().is_running() {
        return Err(invalid(format!(
            "the servo is {:?}: engage it and wait for the lock before measuring",
            wire.servo.state()
        )));
    }
    let fs = wire.sample_rate_hz();
    if !(plan.settle_cycles >= 0.0 && plan.integrate_cycles > 0.0) {
        return Err(invalid("settle_cycles ≥ 0 and integrate_cycles > 0"));
    }
    let broken = plan.injection == Injection::ControlPointLoopBroken;
    if broken {
        let m = wire.servo.module_mut(dof);
        m.set_input(false);
        m.set_output(false)
            .map_err(|e| invalid(format!("opening the {} loop: {e}", DOF_NAMES[dof])))?;
    }
    let mut points = Vec::with_capacity(plan.frequencies_hz.len());
    for (i, &f) in plan.frequencies_hz.iter().enumerate() {
        let a = plan
            .amplitude
            .at(i)
            .ok_or_else(|| invalid(format!("no amplitude for frequency {i} ({f} Hz)")))?;
        if !(f > 0.0 && f < fs / 2.0 && a.is_finite() && a > 0.0) {
            return Err(invalid(format!(
                "frequency {f} Hz and amplitude {a}: want 0 < f < {} Hz and a finite amplitude > 0",
                fs / 2.0
            )));
        }
        let per_cycle = fs / f;
        let settle = ((plan.settle_cycles * per_cycle).ceil() as u64).max(plan.min_settle_samples);
        let integrate =
            ((plan.integrate_cycles * per_cycle).round() as u64).max(plan.min_integrate_samples);
        let n0 = wire.next_sync;
        let omega = TAU * f / fs;
        let sine = move |n: u64| a * ((omega * (n - n0) as f64) % TAU).sin();
        // Channels: error point: [after, before]; loop broken: [error, u].
        let mut lockin = LockIn::<2>::new(f, fs);
        let mut lost = 0u64;
        wire.run(
            settle + integrate,
            |n| {
                let mut e = Excitation::default();
                if broken {
                    e.control[dof] = sine(n);
                } else {
                    e.error[dof] = sine(n);
                }
                e
            },
            |n, servo| {
                let k = n - n0;
                if k < settle {
                    return;
                }
                let tp = servo.test_points();
                if tp.now != n {
                    lost += 1;
                    return;
                }
                let y = if broken {
                    [tp.error[dof], tp.control[dof]]
                } else {
                    [tp.error_in[dof], tp.error[dof]]
                };
                lockin.push(k, y);
            },
        )
        .await?;
        let [l0, l1] = lockin
            .lines()
            .ok_or_else(|| invalid(format!("{f} Hz: too few samples to demodulate")))?;
        let rel = |l: &bpc_daq::lockin::Line| l.amplitude_sigma / l.amplitude.norm();
        let (open_loop, relative_sigma) = if broken {
            let plant = l0.amplitude / l1.amplitude;
            let k = wire.servo.module(dof).response(f);
            (-plant * k, rel(&l0).hypot(rel(&l1)))
        } else {
            (-l1.amplitude / l0.amplitude, rel(&l0).hypot(rel(&l1)))
        };
        points.push(SweptSinePoint {
            frequency_hz: f,
            amplitude: a,
            open_loop,
            relative_sigma,
            samples: lockin.len(),
            lost_periods: lost,
        });
    }
    Ok(points)
}

/// A noise-injection measurement of one DOF (data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoisePlan {
    /// DOF index, 0..4 in `x`, `y`, `theta_y`, `theta_x` order.
    pub dof: usize,
    /// In-band amplitude spectral density of the excitation, DOF units/√Hz.
    pub asd_per_rt_hz: f64,
    /// The excitation's band `[low, high]`, Hz: white noise through a
    /// first-order high-pass at `low` and a second-order Butterworth low-pass
    /// at `high`.
    pub band_hz: (f64, f64),
    /// Time injected before the spectra start (the shaper and the loop settle), s.
    pub settle_s: f64,
    /// Time measured, s.
    pub duration_s: f64,
    /// Welch segment length, s (the resolution is its inverse; Hann, 50 %).
    pub segment_s: f64,
    /// Seed of the excitation's noise.
    pub seed: u64,
}

/// What a noise injection measured, per frequency bin of the Welch estimate
/// (DC left out).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseResult {
    /// Bin frequencies, Hz.
    pub frequency_hz: Vec<f64>,
    /// `L = −H(e→before)/H(e→after)`.
    pub open_loop: Vec<Complex64>,
    /// Coherence of `e` and `before`.
    pub coherence_before: Vec<f64>,
    /// Coherence of `e` and `after`.
    pub coherence_after: Vec<f64>,
    /// Segments averaged.
    pub averages: usize,
}

/// First-order high-pass at `low_hz` and second-order Butterworth low-pass at
/// `high_hz`, unit gain in band.
fn band_pass(low_hz: f64, high_hz: f64, fs: f64) -> Result<Cascade, CalibrationError> {
    let r = high_hz / 2f64.sqrt();
    let filter = |e: bpc_daq::filter::FilterError| invalid(format!("noise shaper: {e}"));
    AnalogZpk::from_hz(
        &[Complex64::new(0.0, 0.0)],
        &[
            Complex64::new(-low_hz, 0.0),
            Complex64::new(-r, r),
            Complex64::new(-r, -r),
        ],
        (2.0 * PI * high_hz).powi(2),
    )
    .map_err(filter)?
    .bilinear(fs, None)
    .map_err(filter)?
    .to_sos()
    .map_err(filter)?
    .cascade()
    .map_err(filter)
}

/// Inject noise at the error point of `plan.dof` (servo locked) and estimate
/// `L` from the cross-spectra with the excitation (see the module docs).
pub async fn measure_noise<B: CanBus>(
    wire: &mut WireLoop<'_, B>,
    plan: &NoisePlan,
) -> Result<NoiseResult, CalibrationError> {
    let dof = plan.dof;
    if dof >= DOFS {
        return Err(invalid(format!("DOF index {dof}: want 0..4")));
    }
    if !wire.servo.state().is_running() {
        return Err(invalid(format!(
            "the servo is {:?}: engage it and wait for the lock before measuring",
            wire.servo.state()
        )));
    }
    let fs = wire.sample_rate_hz();
    let (low, high) = plan.band_hz;
    if !(low > 0.0 && high > low && high < fs / 2.0 && plan.asd_per_rt_hz > 0.0) {
        return Err(invalid(format!(
            "band {low}..{high} Hz, ASD {}: want 0 < low < high < {} Hz, ASD > 0",
            plan.asd_per_rt_hz,
            fs / 2.0
        )));
    }
    let mut shaper = band_pass(low, high, fs)?;
    let mut noise = Noise::new(plan.seed);
    let scale = plan.asd_per_rt_hz * (fs / 2.0).sqrt();
    let settle = (plan.settle_s * fs).round() as u64;
    let total = (plan.duration_s * fs).round() as u64;
    let segment = (plan.segment_s * fs).round() as usize;
    let unit = bpc_sim::optics::sensing::Dof::ALL[dof].unit();
    let cfg = || WelchConfig::new(fs, segment).signal_unit(unit);
    let spectra = |e: bpc_daq::spectra::SpectraError| invalid(format!("spectra: {e}"));
    let mut to_after = CrossWelch::new(cfg(), unit).map_err(spectra)?;
    let mut to_before = CrossWelch::new(cfg(), unit).map_err(spectra)?;
    let n0 = wire.next_sync;
    // The excitation of this period, shared by the two closures (f64 bits; the loop may run as a
    // task that moves between threads, so the cell must be Sync).
    let last = AtomicU64::new(0f64.to_bits());
    let cap = total as usize;
    let (mut x, mut a, mut b) = (
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
    );
    let mut lost = 0u64;
    wire.run(
        settle + total,
        |_| {
            let v = scale * shaper.process(noise.normal());
            last.store(v.to_bits(), Ordering::Relaxed);
            let mut e = Excitation::default();
            e.error[dof] = v;
            e
        },
        |n, servo| {
            if n - n0 < settle {
                return;
            }
            let tp = servo.test_points();
            if tp.now != n {
                lost += 1;
            }
            // A lost period carries no excitation: it is recorded as such (the
            // held servo saw nothing), keeping the record contiguous.
            x.push(if tp.now == n {
                f64::from_bits(last.load(Ordering::Relaxed))
            } else {
                0.0
            });
            a.push(tp.error_in[dof]);
            b.push(tp.error[dof]);
        },
    )
    .await?;
    if lost > 0 {
        return Err(invalid(format!(
            "{lost} periods lost on the wire during the noise record"
        )));
    }
    to_after.push(&x, &a).map_err(spectra)?;
    to_before.push(&x, &b).map_err(spectra)?;
    let ha = to_after.transfer_function().map_err(spectra)?;
    let hb = to_before.transfer_function().map_err(spectra)?;
    let ca = to_after.coherence().map_err(spectra)?;
    let cb = to_before.coherence().map_err(spectra)?;
    let mut out = NoiseResult {
        frequency_hz: Vec::new(),
        open_loop: Vec::new(),
        coherence_before: Vec::new(),
        coherence_after: Vec::new(),
        averages: ha.averages,
    };
    for i in 1..ha.frequency_hz.len() {
        out.frequency_hz.push(ha.frequency_hz[i]);
        out.open_loop.push(-hb.value[i] / ha.value[i]);
        out.coherence_before.push(cb.value[i]);
        out.coherence_after.push(ca.value[i]);
    }
    Ok(out)
}

/// How `L` was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Swept sine at the error point, closed loop.
    SweptSine,
    /// Noise at the error point, closed loop.
    Noise,
    /// Swept sine at the control point with the loop opened, times the
    /// corrector's response.
    LoopBroken,
}

/// Margins of a response (serialisable copy of [`Margins`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarginsReport {
    /// Unity-gain frequency, Hz.
    pub ugf_hz: f64,
    /// Phase margin at the UGF, deg.
    pub phase_margin_deg: f64,
    /// Gain margin at the phase crossover above the UGF, dB (`None`: no
    /// crossover in the data).
    pub gain_margin_db: Option<f64>,
    /// Frequency of that crossover, Hz.
    pub phase_crossover_hz: Option<f64>,
}

impl From<Margins> for MarginsReport {
    fn from(m: Margins) -> Self {
        MarginsReport {
            ugf_hz: m.ugf_hz,
            phase_margin_deg: m.phase_margin_deg,
            gain_margin_db: m.gain_margin_db,
            phase_crossover_hz: m.phase_crossover_hz,
        }
    }
}

/// One frequency of a [`LoopTf`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TfPoint {
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// Measured `L` as (re, im).
    pub open_loop: (f64, f64),
    /// `20·log10|L|`, dB.
    pub magnitude_db: f64,
    /// `arg L`, deg in (−180°, 180°].
    pub phase_deg: f64,
    /// Coherence (noise injection: the smaller of `e→before` and `e→after`).
    pub coherence: Option<f64>,
    /// Relative 1σ of `|L|` (swept sine: from the lock-in).
    pub relative_sigma: Option<f64>,
    /// Model `L` at the same frequency, (re, im).
    pub model: (f64, f64),
    /// `20·log10|L_model|`, dB.
    pub model_magnitude_db: f64,
    /// `arg L_model`, deg.
    pub model_phase_deg: f64,
    /// `20·log10|L/L_model|`, dB.
    pub delta_db: f64,
    /// `arg(L/L_model)`, deg in (−180°, 180°].
    pub delta_phase_deg: f64,
    /// The point passes the quality limit (coherence or σ) and is used for the
    /// margins and the model comparison.
    pub good: bool,
}

/// The loop transfer function of one DOF: measured, model, margins of both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopTf {
    /// DOF name (`x`, `y`, `theta_y`, `theta_x`).
    pub dof: String,
    /// How it was measured.
    pub method: Method,
    /// Every point, increasing frequency.
    pub points: Vec<TfPoint>,
    /// Margins of the measured response (good points only).
    pub measured_margins: Option<MarginsReport>,
    /// Margins of the model, on a dense logarithmic grid over the measured span.
    pub model_margins: Option<MarginsReport>,
}

/// Limits of a loop transfer-function step (data: the procedure file carries
/// them); [`Default`] is the acceptance set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopTfLimits {
    /// UGF within `design·(1 ± ugf_tolerance)`.
    pub ugf_tolerance: f64,
    /// Smallest phase margin, deg.
    pub phase_margin_min_deg: f64,
    /// Smallest gain margin, dB.
    pub gain_margin_min_db: f64,
    /// Largest `|ΔdB|` against the model over the good points, dB.
    pub model_magnitude_max_db: f64,
    /// Largest `|Δphase|` against the model over the good points, deg.
    pub model_phase_max_deg: f64,
    /// Noise injection: a point is good above this coherence.
    pub min_coherence: f64,
    /// Swept sine: a point is good at or below this relative σ of `|L|`.
    pub max_relative_sigma: f64,
    /// Marginal band of every verdict (fraction of its limit).
    pub marginal: f64,
}

impl Default for LoopTfLimits {
    fn default() -> Self {
        LoopTfLimits {
            ugf_tolerance: 0.10,
            phase_margin_min_deg: 30.0,
            gain_margin_min_db: 6.0,
            model_magnitude_max_db: 1.0,
            model_phase_max_deg: 5.0,
            min_coherence: 0.99,
            max_relative_sigma: 0.02,
            marginal: 0.1,
        }
    }
}

fn wrap_deg(a: f64) -> f64 {
    let mut a = a % 360.0;
    if a > 180.0 {
        a -= 360.0;
    } else if a <= -180.0 {
        a += 360.0;
    }
    a
}

impl LoopTf {
    /// Build the result from measured points (`coherence` or `relative_sigma`
    /// per point, whichever the method gives) and the model response.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        dof: usize,
        method: Method,
        frequency_hz: &[f64],
        open_loop: &[Complex64],
        coherence: Option<&[f64]>,
        relative_sigma: Option<&[f64]>,
        model: impl Fn(f64) -> Complex64,
        limits: &LoopTfLimits,
    ) -> LoopTf {
        let mut order: Vec<usize> = (0..frequency_hz.len().min(open_loop.len())).collect();
        order.sort_by(|&i, &j| frequency_hz[i].total_cmp(&frequency_hz[j]));
        let points: Vec<TfPoint> = order
            .into_iter()
            .map(|i| {
                let (f, l) = (frequency_hz[i], open_loop[i]);
                let m = model(f);
                let coh = coherence.and_then(|c| c.get(i).copied());
                let sig = relative_sigma.and_then(|s| s.get(i).copied());
                let good = l.is_finite()
                    && coh.is_none_or(|c| c > limits.min_coherence)
                    && sig.is_none_or(|s| s <= limits.max_relative_sigma)
                    && (coh.is_some() || sig.is_some());
                let r = l / m;
                TfPoint {
                    frequency_hz: f,
                    open_loop: (l.re, l.im),
                    magnitude_db: 20.0 * l.norm().log10(),
                    phase_deg: l.arg().to_degrees(),
                    coherence: coh,
                    relative_sigma: sig,
                    model: (m.re, m.im),
                    model_magnitude_db: 20.0 * m.norm().log10(),
                    model_phase_deg: m.arg().to_degrees(),
                    delta_db: 20.0 * r.norm().log10(),
                    delta_phase_deg: wrap_deg(r.arg().to_degrees()),
                    good,
                }
            })
            .collect();
        let (gf, gl): (Vec<f64>, Vec<Complex64>) = points
            .iter()
            .filter(|p| p.good)
            .map(|p| (p.frequency_hz, Complex64::new(p.open_loop.0, p.open_loop.1)))
            .unzip();
        let measured_margins = margins(&gf, &gl).map(MarginsReport::from);
        let model_margins = match (points.first(), points.last()) {
            (Some(lo), Some(hi)) if hi.frequency_hz > lo.frequency_hz => {
                let n = 4000;
                let (a, b) = (lo.frequency_hz.ln(), hi.frequency_hz.ln());
                let f: Vec<f64> = (0..=n)
                    .map(|k| (a + (b - a) * k as f64 / n as f64).exp())
                    .collect();
                let l: Vec<Complex64> = f.iter().map(|&f| model(f)).collect();
                margins(&f, &l).map(MarginsReport::from)
            }
            _ => None,
        };
        LoopTf {
            dof: DOF_NAMES.get(dof).copied().unwrap_or("?").to_string(),
            method,
            points,
            measured_margins,
            model_margins,
        }
    }

    /// From swept-sine points.
    pub fn from_swept_sine(
        dof: usize,
        method: Method,
        points: &[SweptSinePoint],
        model: impl Fn(f64) -> Complex64,
        limits: &LoopTfLimits,
    ) -> LoopTf {
        let f: Vec<f64> = points.iter().map(|p| p.frequency_hz).collect();
        let l: Vec<Complex64> = points.iter().map(|p| p.open_loop).collect();
        let s: Vec<f64> = points.iter().map(|p| p.relative_sigma).collect();
        LoopTf::new(dof, method, &f, &l, None, Some(&s), model, limits)
    }

    /// From a noise injection, restricted to `band_hz` (the excitation's band
    /// is the useful one).
    pub fn from_noise(
        dof: usize,
        result: &NoiseResult,
        band_hz: (f64, f64),
        model: impl Fn(f64) -> Complex64,
        limits: &LoopTfLimits,
    ) -> LoopTf {
        let keep: Vec<usize> = (0..result.frequency_hz.len())
            .filter(|&i| (band_hz.0..=band_hz.1).contains(&result.frequency_hz[i]))
            .collect();
        let f: Vec<f64> = keep.iter().map(|&i| result.frequency_hz[i]).collect();
        let l: Vec<Complex64> = keep.iter().map(|&i| result.open_loop[i]).collect();
        let c: Vec<f64> = keep
            .iter()
            .map(|&i| result.coherence_before[i].min(result.coherence_after[i]))
            .collect();
        LoopTf::new(dof, Method::Noise, &f, &l, Some(&c), None, model, limits)
    }

    /// Worst `|ΔdB|` and worst `|Δphase|` against the model over the good
    /// points, with their frequencies (`None` without good points).
    pub fn worst_model_deviation(&self) -> Option<((f64, f64), (f64, f64))> {
        let good = self.points.iter().filter(|p| p.good);
        let db = good
            .clone()
            .map(|p| (p.delta_db.abs(), p.frequency_hz))
            .max_by(|a, b| a.0.total_cmp(&b.0))?;
        let ph = good
            .map(|p| (p.delta_phase_deg.abs(), p.frequency_hz))
            .max_by(|a, b| a.0.total_cmp(&b.0))?;
        Some((db, ph))
    }

    /// The verdicts of this DOF: UGF within the tolerance of `design_ugf_hz`,
    /// phase and gain margins above their limits (a missing margin fails), and
    /// the worst model deviation in magnitude and phase (no good point fails).
    pub fn verdicts(&self, design_ugf_hz: f64, limits: &LoopTfLimits) -> Vec<Verdict> {
        let dof = &self.dof;
        let at = |f: Option<f64>| Location {
            dof: Some(dof.clone()),
            frequency_hz: f,
            band_hz: None,
        };
        let m = self.measured_margins;
        let nan = f64::NAN;
        let tol = limits.ugf_tolerance;
        let ugf = m.map_or(nan, |m| m.ugf_hz);
        let mut v = vec![
            Verdict::new(
                format!("loop.tf.{dof}.ugf"),
                STEP,
                format!(
                    "{dof}: unity-gain frequency of the measured loop, design {design_ugf_hz} Hz"
                ),
                Limit::Range {
                    min: design_ugf_hz * (1.0 - tol),
                    max: design_ugf_hz * (1.0 + tol),
                },
                limits.marginal,
                ugf,
                "Hz",
                at(m.map(|m| m.ugf_hz)),
            ),
            Verdict::new(
                format!("loop.tf.{dof}.phase_margin"),
                STEP,
                format!("{dof}: phase margin at the measured UGF"),
                Limit::Above {
                    min: limits.phase_margin_min_deg,
                },
                limits.marginal,
                m.map_or(nan, |m| m.phase_margin_deg),
                "deg",
                at(m.map(|m| m.ugf_hz)),
            ),
            Verdict::new(
                format!("loop.tf.{dof}.gain_margin"),
                STEP,
                format!("{dof}: gain margin at the measured phase crossover above the UGF"),
                Limit::Above {
                    min: limits.gain_margin_min_db,
                },
                limits.marginal,
                m.and_then(|m| m.gain_margin_db).unwrap_or(nan),
                "dB",
                at(m.and_then(|m| m.phase_crossover_hz)),
            ),
        ];
        let worst = self.worst_model_deviation();
        v.push(Verdict::new(
            format!("loop.tf.{dof}.model_magnitude"),
            STEP,
            format!("{dof}: worst |measured/model| in dB over the good points"),
            Limit::Below {
                max: limits.model_magnitude_max_db,
            },
            limits.marginal,
            worst.map_or(nan, |w| w.0.0),
            "dB",
            at(worst.map(|w| w.0.1)),
        ));
        v.push(Verdict::new(
            format!("loop.tf.{dof}.model_phase"),
            STEP,
            format!("{dof}: worst |measured − model| phase over the good points"),
            Limit::Below {
                max: limits.model_phase_max_deg,
            },
            limits.marginal,
            worst.map_or(nan, |w| w.1.0),
            "deg",
            at(worst.map(|w| w.1.1)),
        ));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verdict::Outcome;

    /// The textbook loop `L = (f_u/jf)·e^{−j2πfτ}` as "measured" points: the
    /// margins are the closed forms, the model agreement is exact, and a
    /// model off by 2 dB fails the magnitude verdict.
    #[test]
    fn an_integrator_with_delay_is_judged_by_its_closed_form_margins() {
        let (fu, tau) = (20.0, 1e-3);
        let l =
            |f: f64| Complex64::new(0.0, -fu / f) * Complex64::from_polar(1.0, -2.0 * PI * f * tau);
        let f: Vec<f64> = (0..400)
            .map(|i| 10f64.powf(0.5 + 2.5 * i as f64 / 400.0))
            .collect();
        let ol: Vec<Complex64> = f.iter().map(|&f| l(f)).collect();
        let sig = vec![1e-3; f.len()];
        let limits = LoopTfLimits::default();
        let tf = LoopTf::new(2, Method::SweptSine, &f, &ol, None, Some(&sig), l, &limits);
        let m = tf.measured_margins.unwrap();
        assert!((m.ugf_hz - fu).abs() < 0.01 * fu, "{m:?}");
        assert!((m.phase_margin_deg - (90.0 - 360.0 * fu * tau)).abs() < 0.5);
        let gm = -20.0 * (fu * 4.0 * tau).log10();
        assert!((m.gain_margin_db.unwrap() - gm).abs() < 0.1, "{m:?}");
        let v = tf.verdicts(fu, &limits);
        assert!(v.iter().all(|v| v.outcome == Outcome::Pass), "{v:#?}");

        let off = |f: f64| l(f) * 10f64.powf(2.0 / 20.0);
        let tf = LoopTf::new(
            2,
            Method::SweptSine,
            &f,
            &ol,
            None,
            Some(&sig),
            off,
            &limits,
        );
        let v = tf.verdicts(fu, &limits);
        let mag = v
            .iter()
            .find(|v| v.id == "loop.tf.theta_y.model_magnitude")
            .unwrap();
        assert_eq!(mag.outcome, Outcome::Fail);
        assert!((mag.measured - 2.0).abs() < 1e-9);
    }

    #[test]
    fn limits_and_plans_read_from_procedure_data() {
        let limits: LoopTfLimits = serde_json::from_str(
            r#"{"ugf_tolerance":0.1,"phase_margin_min_deg":30,"gain_margin_min_db":6,
                "model_magnitude_max_db":1,"model_phase_max_deg":5,"min_coherence":0.99,
                "max_relative_sigma":0.02,"marginal":0.1}"#,
        )
        .unwrap();
        assert_eq!(limits, LoopTfLimits::default());
        let plan: SweptSinePlan = serde_json::from_str(
            r#"{"dof":2,"frequencies_hz":[10,20],"amplitude":{"kind":"constant","value":1e-6},
                "settle_cycles":3,"integrate_cycles":10,"min_settle_samples":500}"#,
        )
        .unwrap();
        assert_eq!(plan.injection, Injection::ErrorPoint);
        assert_eq!(plan.amplitude.at(1), Some(1e-6));
    }
}
