//! Procedure files: the steps of a commissioning run, their parameters
//! (amplitudes, durations, frequencies, settling) and their limits, as TOML.
//!
//! The default procedure (`fixtures/procedures/default.toml`, embedded)
//! reproduces the paper's flow: PSD from stage steps, each piezo axis from the
//! PSD, the sensing gains by injected lines, the loop closed and measured,
//! then acceptance. `fixtures/procedures/vcan-short.toml` is the same flow
//! with the same limits and fewer, shorter measurements, for the vcan suite's
//! one-CPU guest. A bad file is rejected whole with `file:line:col: what is
//! wrong` before any device is touched.

use std::fmt;
use std::path::Path;

use serde::Deserialize;

use crate::measure::loop_tf::LoopTfLimits;
use crate::verdict::Limit;

/// A procedure that cannot be used: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ProcedureError {
    /// The file as named.
    pub file: String,
    /// 1-based line, 0 if unknown.
    pub line: usize,
    /// 1-based column, 0 if unknown.
    pub column: usize,
    /// What is wrong and what to do.
    pub message: String,
}

impl fmt::Display for ProcedureError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        write!(f, ": {}", self.message)
    }
}

/// A judged quantity: its limit and marginal band.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Check {
    /// The limit.
    pub limit: Limit,
    /// Fraction of the limit counted as marginal.
    #[serde(default = "default_marginal")]
    pub marginal: f64,
}

fn default_marginal() -> f64 {
    0.1
}

/// The whole procedure.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Procedure {
    /// Name (shown in the report).
    pub name: String,
    /// What it is for.
    #[serde(default)]
    pub description: String,
    /// Seed of the embedded virtual bench (the command line overrides it).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Calibration steps.
    pub calibrate: Calibrate,
    /// The loop measurement.
    #[serde(rename = "loop")]
    pub loop_: LoopStep,
    /// Acceptance.
    pub accept: Accept,
}

fn default_seed() -> u64 {
    21
}

/// Calibration steps.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibrate {
    /// PSD from stage steps.
    pub psd: PsdStep,
    /// Piezo axes from the PSD.
    pub actuators: ActuatorStep,
    /// Sensing gains by injected lines.
    pub sensing: SensingStep,
}

/// PSD calibration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PsdStep {
    /// Stage positions, m.
    pub positions_m: Vec<f64>,
    /// Samples discarded after each move.
    pub settle_samples: u64,
    /// Samples averaged per position.
    pub average_samples: u64,
    /// Relative standard error of the PSD gain.
    pub relative_sigma: Check,
}

/// Piezo axis calibration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorStep {
    /// Staircase voltages, V, increasing.
    pub steps_v: Vec<f64>,
    /// Where each staircase starts from, V.
    pub approach_v: f64,
    /// Samples discarded after each step.
    pub settle_samples: u64,
    /// Samples averaged per step.
    pub average_samples: u64,
    /// Hysteresis relaxation after the staircases: amplitude, V.
    pub relax_amplitude_v: f64,
    /// Its period, samples.
    pub relax_period_samples: u64,
    /// Its number of periods.
    pub relax_periods: u64,
    /// Measured gain over the bench file's nominal gain, per axis.
    pub gain_ratio: Check,
}

/// Sensing calibration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensingStep {
    /// Frequency of the injected lines, Hz.
    pub line_hz: f64,
    /// Line amplitude on Pzt2 for the FF gains, V.
    pub ff_amplitude_v: f64,
    /// Line amplitude on Pzt1 for the NF gains (pure shift), V.
    pub nf_amplitude_v: f64,
    /// Samples discarded before demodulating.
    pub settle_samples: u64,
    /// Samples demodulated.
    pub samples: u64,
    /// Centring: probe step, V.
    pub centre_probe_v: f64,
    /// Centring: largest correction, V.
    pub centre_max_step_v: f64,
    /// Centring: normalised signal counted as centred.
    pub centre_tolerance: f64,
    /// Centring: iterations per plane.
    pub centre_iterations: usize,
    /// Centring: samples averaged per reading.
    pub centre_average_samples: u64,
    /// Measured gain over theory (exact, with the gap), per DOF.
    pub gain_ratio: Check,
}

/// The loop measurement: the loops closed one DOF at a time after a
/// loop-broken stability check, then each measured closed by swept sine, the
/// tilts also by noise injection.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopStep {
    /// Seconds locked (all four DOFs closed) before the closed-loop measurements.
    pub settle_s: f64,
    /// Before a DOF is closed: swept sine at its control point with its loop
    /// open (the others closed), around the phase crossover where too much
    /// gain shows; the DOF is closed only when that measurement is stable.
    pub check: CheckSweeps,
    /// Closed-loop swept sine of the shift DOFs (`x`, `y`).
    pub shift: Sweep,
    /// Closed-loop swept sine of the tilt DOFs (`theta_y`, `theta_x`).
    pub tilt: Sweep,
    /// Noise injection at the tilt DOFs' error points (omit to skip).
    #[serde(default)]
    pub noise: Option<NoiseStep>,
    /// Limits of the loop verdicts (UGF, margins, model agreement).
    pub limits: LoopTfLimits,
}

/// The loop-broken stability checks, per DOF family.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckSweeps {
    /// Shift DOFs.
    pub shift: Sweep,
    /// Tilt DOFs.
    pub tilt: Sweep,
}

/// One swept sine: frequencies, the amplitude at each (DOF units: m for
/// shifts, rad for tilts, peak), settling and integration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// Frequencies, Hz, increasing.
    pub frequencies_hz: Vec<f64>,
    /// Peak amplitude at each frequency, in the same order.
    pub amplitudes: Vec<f64>,
    /// Whole cycles run before demodulating.
    pub settle_cycles: f64,
    /// Whole cycles demodulated.
    pub integrate_cycles: f64,
    /// At least this many samples of settling.
    #[serde(default)]
    pub min_settle_samples: u64,
    /// At least this many samples demodulated.
    #[serde(default)]
    pub min_integrate_samples: u64,
}

/// Noise injection at the tilt DOFs' error points.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseStep {
    /// In-band ASD of the excitation, rad/√Hz.
    pub asd_rad_per_rthz: f64,
    /// Band of the excitation, Hz.
    pub band_hz: (f64, f64),
    /// Band judged (where the coherence is high), Hz.
    pub judged_hz: (f64, f64),
    /// Seconds injected before the spectra start.
    pub settle_s: f64,
    /// Seconds measured.
    pub duration_s: f64,
    /// Welch segment, s.
    pub segment_s: f64,
}

/// Acceptance.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Accept {
    /// Closed loop, locked and settled: seconds recorded.
    pub closed_loop_s: f64,
    /// Open loop (servo off): seconds recorded for the 95 % spectra.
    pub open_loop_s: f64,
    /// Fraction of the LF budget that counts as marginal.
    #[serde(default = "default_marginal")]
    pub lf_marginal: f64,
    /// Fraction of the requirement curve that counts as marginal.
    #[serde(default = "default_marginal")]
    pub band_marginal: f64,
    /// Lower edge of the detection band judged, Hz.
    pub band_low_hz: f64,
    /// Sensing noise limit, rad/√Hz (1 nrad/√Hz in the paper).
    pub sensing_noise_rad_per_rthz: f64,
}

/// The embedded default procedure.
pub const DEFAULT_TOML: &str = include_str!("../../fixtures/procedures/default.toml");

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

impl Procedure {
    /// The default procedure (the paper's flow).
    pub fn default_procedure() -> Procedure {
        Procedure::parse(DEFAULT_TOML, "<embedded fixtures/procedures/default.toml>")
            .expect("the embedded default procedure is valid (tested)")
    }

    /// Read and check a procedure file.
    pub fn load(path: &Path) -> Result<Procedure, ProcedureError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ProcedureError {
            file: file.clone(),
            line: 0,
            column: 0,
            message: format!("cannot read the procedure file: {e}"),
        })?;
        Procedure::parse(&text, &file)
    }

    /// Check procedure text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Procedure, ProcedureError> {
        let p: Procedure = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |s| line_column(text, s.start));
            ProcedureError {
                file: file.to_string(),
                line,
                column,
                message: e.message().trim().to_string(),
            }
        })?;
        let bad = |key: &str, what: &str| {
            // Point at the key where it appears in the text.
            let at = text.find(key).map_or((0, 0), |o| line_column(text, o));
            Err(ProcedureError {
                file: file.to_string(),
                line: at.0,
                column: at.1,
                message: format!("`{key}`: {what}"),
            })
        };
        let c = &p.calibrate;
        if c.psd.positions_m.len() < 3 {
            return bad(
                "positions_m",
                "the PSD fit needs at least 3 stage positions",
            );
        }
        if c.actuators.steps_v.len() < 3 || c.actuators.steps_v.windows(2).any(|w| w[1] <= w[0]) {
            return bad("steps_v", "at least 3 voltages, strictly increasing");
        }
        if c.actuators.approach_v >= c.actuators.steps_v[0] {
            return bad(
                "approach_v",
                "must be below the first step (a monotonic sweep)",
            );
        }
        if c.sensing.line_hz.is_nan() || c.sensing.line_hz <= 0.0 {
            return bad("line_hz", "must be a positive frequency");
        }
        let l = &p.loop_;
        for (key, sweep) in [
            ("check.shift", &l.check.shift),
            ("check.tilt", &l.check.tilt),
            ("shift", &l.shift),
            ("tilt", &l.tilt),
        ] {
            let f = &sweep.frequencies_hz;
            if f.len() < 2
                || f.iter().any(|x| x.is_nan() || *x <= 0.0)
                || f.windows(2).any(|w| w[1] <= w[0])
            {
                return bad(
                    &format!("[loop.{key}]"),
                    "`frequencies_hz`: at least 2 positive frequencies, strictly increasing",
                );
            }
            if sweep.amplitudes.len() != f.len()
                || sweep.amplitudes.iter().any(|a| a.is_nan() || *a <= 0.0)
            {
                return bad(
                    &format!("[loop.{key}]"),
                    "`amplitudes`: one positive amplitude per frequency",
                );
            }
            if !(sweep.integrate_cycles > 0.0 && sweep.settle_cycles >= 0.0) {
                return bad(
                    &format!("[loop.{key}]"),
                    "`integrate_cycles` > 0 and `settle_cycles` ≥ 0",
                );
            }
        }
        if let Some(n) = &l.noise {
            let ((a, b), (c, d)) = (n.band_hz, n.judged_hz);
            if !(a > 0.0 && b > a && c >= a && d <= b && d > c) {
                return bad(
                    "[loop.noise]",
                    "`band_hz` = [low, high] with 0 < low < high, and `judged_hz` inside it",
                );
            }
            if !(n.duration_s > 0.0 && n.segment_s > 0.0 && n.segment_s <= n.duration_s) {
                return bad("[loop.noise]", "0 < `segment_s` ≤ `duration_s`");
            }
        }
        if [p.accept.closed_loop_s, p.accept.open_loop_s]
            .iter()
            .any(|s| s.is_nan() || *s < 1.0)
        {
            return bad("closed_loop_s", "acceptance records need at least 1 s each");
        }
        Ok(p)
    }
}
