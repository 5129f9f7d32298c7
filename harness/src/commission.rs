//! The commissioning run: calibrate, close the loop and measure it, accept,
//! report — stopping at the first failed prerequisite.
//!
//! Steps, in order (paper §IV–V):
//! 1. **calibrate.psd** — the PSD gain from stage steps;
//! 2. **calibrate.actuators** — each piezo axis from the PSD (staircase), then
//!    the hysteresis relaxed;
//! 3. **calibrate.sensing** — the beam centred, the FF gains from a calibrated
//!    Pzt2 tilt, the NF gains from a pure shift; the control matrix;
//! 4. **loop** — the servo built from the calibration, engaged, its open-loop
//!    transfer function measured per DOF (UGF, margins);
//! 5. **accept** — low-frequency accuracy (closed loop), detection-band jitter
//!    (open loop, 95 % spectra), sensing noise.
//!
//! A failed verdict in a calibration or the loop stops the run before
//! acceptance (what follows would be judged on a broken base). Every step's
//! results and verdicts go to the run directory as soon as they exist.
//!
//! The same run drives the embedded virtual bench ([`Rig::start_virtual`]:
//! paused clock, the calibrations in timed mode, the loop in lockstep) and a
//! bench served in another process ([`Rig::connect`]: real time, lockstep from
//! the start, the calibrations' samples granted by the rig's SYNC pacer and
//! the stage's moves through [`PacedStage`]); the loop phase takes the clock
//! from either with [`Rig::lockstep_clock`]. A served bench has no truth tap,
//! so the low-frequency verdicts judge the worse of the PSD witness and the
//! in-loop error.

pub mod accept;
pub mod document;
pub mod lockstep;
pub mod loop_step;

use std::time::Instant;

use bpc_daq::requirements::RequirementCurve;
use bpc_daq::servo::CorrectorSet;
use bpc_daqd::recorder::RecordingContext;

use bpc_drivers::device::QuadrantAdc;
use bpc_sim::optics::sensing::SensingMatrix;
use bpc_sim::theory::Theory;
use serde::Serialize;

use crate::calibration::CalibrationError;
use crate::calibration::actuators::{
    PiezoCalibration, PiezoPlan, PsdCalibration, PsdPlan, RelaxPlan, calibrate_piezo_axis,
    calibrate_psd, relax_hysteresis,
};
use crate::calibration::readout::Boards;
use crate::calibration::response::{AxisResponse, Hysteresis, HysteresisPlan, measure_hysteresis};
use crate::calibration::sensing::{
    CentringPlan, LinePlan, SensingGain, calibrate_far_field, calibrate_near_field, centre_beam,
};
use crate::calibration::sensing_matrix::{SensingMatrixPlan, measure_sensing_matrix};
use crate::closed_loop::LoopCalibration;
use crate::measure::acceptance::{
    AcceptanceError, AcceptancePlan, JitterPlan, LowFrequencyPlan, Report, SensingPlan,
};
use crate::procedure::{Check, Procedure};
use crate::results::{StepTime, write_json, write_junit};
use crate::rig::{PacedStage, Rig};
use crate::run_dir::{RunDir, RunDirError, sha256_hex};
use crate::verdict::{Location, Outcome, Verdict, overall};

/// Version of `calibration.json`'s layout.
pub const CALIBRATION_VERSION: u32 = 2;

/// What a run reports on its way (a progress bar, a log, a test).
pub trait Progress: Send {
    /// A step begins: `step` of `total`, named.
    fn step(&mut self, index: usize, total: usize, name: &str);
    /// What the step is doing now.
    fn doing(&mut self, what: &str);
}

/// A progress sink that drops everything.
#[derive(Debug, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn step(&mut self, _: usize, _: usize, _: &str) {}
    fn doing(&mut self, _: &str) {}
}

/// The calibration of a bench, as measured from the wire.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Layout version of this record.
    pub version: u32,
    /// The bench it was measured on.
    pub bench: String,
    /// What was measured: `psd`, `actuators`, `sensing`, `response` (a run
    /// stopped early, or `bpc calibrate psd`, has fewer).
    pub parts: Vec<String>,
    /// PSD: metres of spot per normalised unit, and its standard error.
    pub psd_m_per_unit: (f64, f64),
    /// Piezo gains `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`, rad/V, with standard errors.
    pub piezo_rad_per_v: [(f64, f64); 4],
    /// Piezo voltages that centre the beam on both quadrants, V.
    pub centred_v: [f64; 4],
    /// Sensing gains `[NF_h/x, NF_v/y, FF_h/θy, FF_v/θx]` (1/m, 1/rad), with standard errors.
    pub sensing_gain: [(f64, f64); 4],
    /// The theory's sensing gains for the same bench (exact, with the gap).
    pub sensing_gain_theory: [f64; 4],
    /// The sensing matrix the loop uses: the measured 4×4 matrix (cross-couplings
    /// included) with the diagonal of the dedicated gain calibrations.
    pub sensing_matrix: [[f64; 4]; 4],
    /// Its inverse, the control matrix `C[dof][signal]`.
    pub control_matrix: [[f64; 4]; 4],
    /// Fit residuals of the PSD and piezo calibrations.
    pub residuals: FitResiduals,
    /// The full 4×4 sensing matrix as measured, beside the theory.
    pub matrix: MatrixReport,
    /// The hysteresis loop of each axis (`[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`).
    pub hysteresis: Vec<Hysteresis>,
    /// The transfer function of each axis by swept sine (measured in lockstep,
    /// after the other calibrations; empty when the run stopped before).
    #[serde(default)]
    pub response: Vec<AxisResponse>,
}

/// RMS residuals of the calibration fits, and the points fitted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct FitResiduals {
    /// PSD: normalised reading against stage position (normalised units).
    pub psd_normalised: f64,
    /// Piezo staircases: mirror tilt against voltage, rad, per axis.
    pub piezo_rad: [f64; 4],
    /// The PSD fit: `(stage m, normalised)` points, slope, intercept.
    #[serde(default)]
    pub psd_fit: FitPoints,
    /// The staircase fits: `(V, mirror tilt rad)` points, slope, intercept, per axis.
    #[serde(default)]
    pub piezo_fit: Vec<FitPoints>,
}

/// A straight-line fit and the points it was made of.
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct FitPoints {
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
    /// Slope of the fit.
    pub slope: f64,
    /// Intercept of the fit.
    pub intercept: f64,
}

/// The measured 4×4 sensing matrix (rows NF_h, NF_v, FF_h, FF_v; columns x,
/// y, θy, θx) and what follows from it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct MatrixReport {
    /// Measured, normalised signal per m or per rad.
    pub measured: [[f64; 4]; 4],
    /// Standard error of each entry.
    pub sigma: [[f64; 4]; 4],
    /// The optics theory's matrix (exact, with the gap and the leaks).
    pub theory: [[f64; 4]; 4],
    /// Condition number (`σ_max/σ_min`, SI units) of the measured matrix.
    pub condition_number: f64,
    /// The same for the theory's matrix.
    pub theory_condition_number: f64,
    /// Decoupling of the measured control matrix on the theory's plant, dB.
    pub decoupling_db: [[f64; 4]; 4],
    /// Driving matrix, volts per DOF (rows DAC axes, columns x, y, θy, θx).
    pub driving_v_per_dof: [[f64; 4]; 4],
    /// Small-signal tilt per volt of each axis at the line amplitude, rad/V.
    pub small_signal_gain_rad_per_v: [f64; 4],
}

impl Calibration {
    /// What the loop is built from.
    pub fn loop_calibration(&self) -> LoopCalibration {
        LoopCalibration {
            control_matrix: self.control_matrix,
            gain_rad_per_v: self.piezo_rad_per_v.map(|g| g.0),
        }
    }
}

/// Judge one value against a procedure check.
pub fn check(
    id: impl Into<String>,
    step: &str,
    description: impl Into<String>,
    c: &Check,
    measured: f64,
    unit: &str,
    dof: Option<&str>,
) -> Verdict {
    Verdict::new(
        id,
        step,
        description,
        c.limit.clone(),
        c.marginal,
        measured,
        unit,
        Location {
            dof: dof.map(str::to_string),
            ..Location::default()
        },
    )
}

/// Names of the four DOFs.
pub const DOFS: [&str; 4] = ["x", "y", "theta_y", "theta_x"];
/// Names of the four piezo axes.
pub const AXES: [&str; 4] = ["pzt1_x", "pzt1_y", "pzt2_x", "pzt2_y"];

/// How far a run goes: `bpc calibrate psd|actuators|sensing`, `bpc loop tf`
/// and `bpc commission` are the same run stopped after different steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Until {
    /// The PSD from stage steps.
    Psd,
    /// The piezo axes: staircases, hysteresis loops, transfer functions.
    Actuators,
    /// The sensing gains and the 4×4 sensing matrix (and every calibration
    /// before it, the actuators' transfer functions included).
    Sensing,
    /// The loops closed and measured.
    Loop,
    /// Everything, acceptance included.
    Accept,
}

impl Calibration {
    /// A calibration of `bench` with nothing measured yet.
    pub fn empty(bench: &str) -> Calibration {
        Calibration {
            version: CALIBRATION_VERSION,
            bench: bench.to_string(),
            parts: Vec::new(),
            psd_m_per_unit: (0.0, 0.0),
            piezo_rad_per_v: [(0.0, 0.0); 4],
            centred_v: [0.0; 4],
            sensing_gain: [(0.0, 0.0); 4],
            sensing_gain_theory: [0.0; 4],
            sensing_matrix: [[0.0; 4]; 4],
            control_matrix: [[0.0; 4]; 4],
            residuals: FitResiduals::default(),
            matrix: MatrixReport::default(),
            hysteresis: Vec::new(),
            response: Vec::new(),
        }
    }

    /// Whether a part (`psd`, `actuators`, `sensing`, `response`) was measured.
    pub fn has(&self, part: &str) -> bool {
        self.parts.iter().any(|p| p == part)
    }
}

/// Steps 1–3: calibrate the PSD, the piezo axes and the sensing gains, up to
/// `until` (the later parts stay as [`Calibration::empty`] has them).
/// Returns the calibration and its verdicts.
pub async fn calibrate(
    rig: &mut Rig,
    procedure: &Procedure,
    until: Until,
    progress: &mut dyn Progress,
) -> Result<(Calibration, Vec<Verdict>), CalibrationError> {
    let mut out = Calibration::empty(&rig.bench.name);
    let plant = rig.plant()?.clone();
    let geometry = rig.geometry()?;
    let zero = rig.zero_v()?;
    let c = &procedure.calibrate;
    let mut verdicts = Vec::new();

    // 1. PSD.
    progress.doing("PSD: stepping the stage under the PSD");
    rig.psd
        .start()
        .await
        .map_err(|e| CalibrationError::device("PSD calibration", "PSD board", e))?;
    let psd_cal: PsdCalibration = calibrate_psd(
        &mut PacedStage::new(&mut rig.stage, rig.pacer.as_ref()),
        &mut rig.psd,
        &PsdPlan {
            positions_m: c.psd.positions_m.clone(),
            settle_samples: c.psd.settle_samples,
            average_samples: c.psd.average_samples,
        },
    )
    .await?;
    verdicts.push(check(
        "calibrate.psd.relative_sigma",
        "calibrate.psd",
        "standard error of the PSD gain over the gain",
        &c.psd.relative_sigma,
        psd_cal.m_per_unit_sigma / psd_cal.m_per_unit.abs(),
        "1",
        None,
    ));
    out.psd_m_per_unit = (psd_cal.m_per_unit, psd_cal.m_per_unit_sigma);
    out.residuals.psd_normalised = psd_cal.fit.residual_rms;
    out.residuals.psd_fit = FitPoints {
        points: psd_cal.points.clone(),
        slope: psd_cal.fit.slope,
        intercept: psd_cal.fit.intercept,
    };
    out.parts.push("psd".into());
    if until == Until::Psd {
        rig.psd
            .stop()
            .await
            .map_err(|e| CalibrationError::device("PSD calibration", "PSD board", e))?;
        return Ok((out, verdicts));
    }

    // 2. Piezo axes.
    rig.dac
        .arm()
        .await
        .map_err(|e| CalibrationError::device("piezo calibration", "piezo DAC", e))?;
    let nominal =
        [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y].map(|a| a.gain_rad_per_v);
    let mut piezo: Vec<PiezoCalibration> = Vec::new();
    for axis in 0..4 {
        progress.doing(&format!(
            "piezo {}: voltage staircase seen by the PSD",
            AXES[axis]
        ));
        let mut boards = Boards {
            adcs: vec![("PSD board", &mut rig.psd)],
            dac: &mut rig.dac,
        };
        let cal = calibrate_piezo_axis(
            &mut boards,
            axis,
            &psd_cal,
            &geometry,
            &PiezoPlan {
                rest_v: zero,
                steps_v: c.actuators.steps_v.clone(),
                approach_v: c.actuators.approach_v,
                settle_samples: c.actuators.settle_samples,
                average_samples: c.actuators.average_samples,
            },
        )
        .await?;
        verdicts.push(check(
            format!("calibrate.actuators.{}.gain_ratio", AXES[axis]),
            "calibrate.actuators",
            format!("{} gain over the bench file's nominal", AXES[axis]),
            &c.actuators.gain_ratio,
            cal.gain_rad_per_v / nominal[axis],
            "1",
            Some(AXES[axis]),
        ));
        piezo.push(cal);
    }
    let mut hysteresis = Vec::new();
    for (axis, axis_name) in AXES.iter().enumerate() {
        progress.doing(&format!(
            "piezo {}: hysteresis loop (up and down a staircase)",
            axis_name
        ));
        let a = &c.actuators;
        let mut boards = Boards {
            adcs: vec![("PSD board", &mut rig.psd)],
            dac: &mut rig.dac,
        };
        let h = measure_hysteresis(
            &mut boards,
            axis,
            &psd_cal,
            &geometry,
            &HysteresisPlan {
                rest_v: zero,
                low_v: a.hysteresis_low_v,
                high_v: a.hysteresis_high_v,
                steps: a.hysteresis_steps,
                settle_samples: a.hysteresis_settle_samples,
                average_samples: a.hysteresis_average_samples,
                plateau_margin_v: (a.hysteresis_high_v - a.hysteresis_low_v) / 4.0,
            },
        )
        .await?;
        verdicts.push(check(
            format!("calibrate.actuators.{}.hysteresis", axis_name),
            "calibrate.actuators",
            format!(
                "{}: hysteresis loop width over its tilt span ({}–{} V)",
                axis_name, a.hysteresis_low_v, a.hysteresis_high_v
            ),
            &a.hysteresis_fraction,
            h.width_fraction,
            "1",
            Some(axis_name),
        ));
        hysteresis.push(h);
    }
    progress.doing("relaxing the piezos' hysteresis");
    {
        let mut boards = Boards {
            adcs: vec![("PSD board", &mut rig.psd)],
            dac: &mut rig.dac,
        };
        relax_hysteresis(
            &mut boards,
            &RelaxPlan {
                rest_v: zero,
                amplitude_v: c.actuators.relax_amplitude_v,
                period_samples: c.actuators.relax_period_samples,
                periods: c.actuators.relax_periods,
            },
        )
        .await?;
    }
    rig.psd
        .stop()
        .await
        .map_err(|e| CalibrationError::device("piezo calibration", "PSD board", e))?;
    out.piezo_rad_per_v = std::array::from_fn(|i| (piezo[i].gain_rad_per_v, piezo[i].gain_sigma));
    out.residuals.piezo_rad = std::array::from_fn(|i| piezo[i].fit.residual_rms);
    out.residuals.piezo_fit = piezo
        .iter()
        .map(|p| FitPoints {
            points: p.points.clone(),
            slope: p.fit.slope,
            intercept: p.fit.intercept,
        })
        .collect();
    out.hysteresis = hysteresis.clone();
    out.parts.push("actuators".into());
    if until == Until::Actuators {
        out.centred_v = zero;
        return Ok((out, verdicts));
    }

    // 3. Sensing.
    let s = &c.sensing;
    let dev = |who: &'static str| move |e| CalibrationError::device("sensing calibration", who, e);
    rig.nf.start().await.map_err(dev("NF board"))?;
    rig.ff.start().await.map_err(dev("FF board"))?;
    progress.doing("centring the beam on both quadrants");
    let rest = {
        let mut boards = Boards {
            adcs: vec![("NF board", &mut rig.nf), ("FF board", &mut rig.ff)],
            dac: &mut rig.dac,
        };
        centre_beam(
            &mut boards,
            &CentringPlan {
                rest_v: zero,
                probe_v: s.centre_probe_v,
                max_step_v: s.centre_max_step_v,
                tolerance: s.centre_tolerance,
                iterations: s.centre_iterations,
                settle_samples: s.settle_samples / 4,
                average_samples: s.centre_average_samples,
            },
        )
        .await?
    };
    let line = |amplitude_v| LinePlan {
        rest_v: rest,
        frequency_hz: s.line_hz,
        amplitude_v,
        settle_samples: s.settle_samples,
        samples: s.samples,
    };
    rig.nf.stop().await.map_err(dev("NF board"))?;
    rig.psd.start().await.map_err(dev("PSD board"))?;
    let mut gains: [Option<SensingGain>; 4] = [None; 4];
    for (axis, dof) in [(2usize, 2usize), (3, 3)] {
        progress.doing(&format!(
            "FF gain: a {} Hz tilt on Pzt2 ({})",
            s.line_hz, DOFS[dof]
        ));
        let mut boards = Boards {
            adcs: vec![("PSD board", &mut rig.psd), ("FF board", &mut rig.ff)],
            dac: &mut rig.dac,
        };
        gains[dof] = Some(
            calibrate_far_field(
                &mut boards,
                axis,
                &psd_cal,
                &geometry,
                &line(s.ff_amplitude_v),
            )
            .await?,
        );
    }
    rig.ff.stop().await.map_err(dev("FF board"))?;
    rig.nf.start().await.map_err(dev("NF board"))?;
    for (vertical, dof) in [(false, 0usize), (true, 1)] {
        progress.doing(&format!(
            "NF gain: a pure {} shift from both mirrors",
            DOFS[dof]
        ));
        let mut boards = Boards {
            adcs: vec![("PSD board", &mut rig.psd), ("NF board", &mut rig.nf)],
            dac: &mut rig.dac,
        };
        gains[dof] = Some(
            calibrate_near_field(
                &mut boards,
                vertical,
                &psd_cal,
                &geometry,
                &line(s.nf_amplitude_v),
            )
            .await?,
        );
    }
    let theory = Theory::derive(&rig.bench);
    let t = theory.sensing_matrix.0;
    progress.doing("the full 4×4 sensing matrix: one DOF driven at a time");
    rig.ff.start().await.map_err(dev("FF board"))?;
    let piezo_cals: [PiezoCalibration; 4] = piezo
        .clone()
        .try_into()
        .map_err(|_| CalibrationError::measurement("sensing matrix", "four piezo axes needed"))?;
    let m = {
        let mut boards = Boards {
            adcs: vec![
                ("PSD board", &mut rig.psd),
                ("NF board", &mut rig.nf),
                ("FF board", &mut rig.ff),
            ],
            dac: &mut rig.dac,
        };
        measure_sensing_matrix(
            &mut boards,
            &psd_cal,
            &piezo_cals,
            &geometry,
            &theory.sensing_matrix,
            &SensingMatrixPlan {
                rest_v: rest,
                frequency_hz: s.line_hz,
                tilt_amplitude_v: s.ff_amplitude_v,
                shift_amplitude_v: s.nf_amplitude_v,
                settle_samples: s.settle_samples,
                samples: s.samples,
                pzt2_to_reference_m: plant.actuators.pzt2_to_reference_m,
            },
        )
        .await?
    };
    rig.ff.stop().await.map_err(dev("FF board"))?;
    rig.nf.stop().await.map_err(dev("NF board"))?;
    rig.psd.stop().await.map_err(dev("PSD board"))?;
    verdicts.push(check(
        "calibrate.sensing.condition_ratio",
        "calibrate.sensing",
        format!(
            "condition number of the measured 4×4 sensing matrix over the theory's ({:.4e})",
            m.theory_condition_number
        ),
        &s.condition_ratio,
        m.condition_number / m.theory_condition_number,
        "1",
        None,
    ));

    let gains = gains.map(|g| g.expect("all four measured above"));
    // The loop's matrix: the measured one (cross-couplings included), its
    // diagonal from the dedicated gain calibrations.
    let mut sensing = m.measured.0;
    for (k, g) in gains.iter().enumerate() {
        sensing[k][k] = g.gain;
        verdicts.push(check(
            format!("calibrate.sensing.{}.gain_ratio", DOFS[k]),
            "calibrate.sensing",
            format!("{} sensing gain over the exact theory", DOFS[k]),
            &s.gain_ratio,
            g.gain / t[k][k],
            "1",
            Some(DOFS[k]),
        ));
    }
    let control = SensingMatrix(sensing).control_matrix().map_err(|e| {
        CalibrationError::measurement(
            "sensing calibration",
            format!("the measured sensing matrix: {e}"),
        )
    })?;
    out.centred_v = rest;
    out.sensing_gain = gains.map(|g| (g.gain, g.gain_sigma));
    out.sensing_gain_theory = std::array::from_fn(|k| t[k][k]);
    out.sensing_matrix = sensing;
    out.control_matrix = control.0;
    out.matrix = MatrixReport {
        measured: m.measured.0,
        sigma: m.sigma,
        theory: t,
        condition_number: m.condition_number,
        theory_condition_number: m.theory_condition_number,
        decoupling_db: m.decoupling_db,
        driving_v_per_dof: m.driving_v_per_dof,
        small_signal_gain_rad_per_v: m.small_signal_gain_rad_per_v,
    };
    out.parts.push("sensing".into());
    Ok((out, verdicts))
}

/// The outcome of a whole run, for the exit code.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Every verdict.
    pub verdicts: Vec<Verdict>,
    /// The worst outcome.
    pub outcome: Outcome,
    /// Whether the run stopped before acceptance (a prerequisite failed).
    pub stopped_early: Option<String>,
    /// Wall time, s.
    pub wall_s: f64,
}

impl RunSummary {
    /// A summary of `verdicts` since `start`.
    pub fn new(
        verdicts: Vec<Verdict>,
        stopped_early: Option<String>,
        start: Instant,
    ) -> RunSummary {
        RunSummary {
            outcome: overall(&verdicts),
            verdicts,
            stopped_early,
            wall_s: start.elapsed().as_secs_f64(),
        }
    }
}

/// A step of the run could not be carried out (not a failed verdict: an
/// error, exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// A calibration, the loop or a record failed on the devices or the data.
    #[error(transparent)]
    Measurement(#[from] CalibrationError),
    /// An acceptance measurement could not be computed.
    #[error("acceptance: {0}")]
    Acceptance(#[from] AcceptanceError),
    /// The run directory could not be written.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
}

/// What a run is made of, besides the devices.
#[derive(Debug, Clone)]
pub struct RunInputs {
    /// The procedure.
    pub procedure: Procedure,
    /// Its text as read (stored in the run directory, hashed).
    pub procedure_text: String,
    /// The bench file's text (stored, hashed).
    pub bench_text: String,
    /// Seed of the embedded virtual bench (`None` for a served bench: the
    /// server's own).
    pub seed: Option<u64>,
    /// The corrector designs of the servo.
    pub correctors: CorrectorSet,
    /// The IMC-input requirement curves (ASD), one per DOF.
    pub curves: Vec<RequirementCurve>,
    /// Where the curves came from (shown in the report).
    pub curves_source: String,
    /// How far the run goes.
    pub until: Until,
}

/// `run.json`: what was run, on what, and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunInfo {
    /// Layout of this file: `bpc-run/1`.
    pub schema: String,
    /// The procedure's name.
    pub procedure: String,
    /// SHA-256 of `procedure.toml`.
    pub procedure_sha256: String,
    /// The bench's name.
    pub bench: String,
    /// SHA-256 of `bench.toml`.
    pub bench_sha256: String,
    /// Seed of the embedded virtual bench; absent for a served bench (its
    /// seed is the server's).
    pub seed: Option<u64>,
    /// Where the devices were: the embedded virtual bench, or the CAN bus and
    /// the stage device of a served one.
    #[serde(default)]
    pub rig: String,
    /// Start, seconds since the Unix epoch.
    pub started_unix_s: f64,
    /// The devices: `(board, model serial firmware)`.
    pub devices: Vec<(String, String)>,
    /// Where the requirement curves came from.
    pub curves_source: String,
    /// How it ended: `pass`, `marginal`, `fail`; absent while running or after an error.
    pub outcome: Option<Outcome>,
    /// Why the run stopped before acceptance, when it did.
    pub stopped_early: Option<String>,
    /// The error that ended it, when one did.
    pub error: Option<String>,
    /// Wall time of each phase, s.
    pub steps: Vec<StepTime>,
    /// Wall time of the run, s.
    pub wall_s: Option<f64>,
}

/// Schema of `run.json`.
pub const RUN_SCHEMA: &str = "bpc-run/1";

/// `acceptance.json`: the two records' files and the three measurements.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct AcceptanceResults {
    /// The plan the records were judged with.
    pub plan: AcceptancePlan,
    /// Sample rate of the records, Hz.
    pub rate_hz: f64,
    /// The closed-loop record.
    pub closed_loop: accept::RecordFiles,
    /// The open-loop record.
    pub open_loop: accept::RecordFiles,
    /// (a) low-frequency accuracy, (b) detection-band jitter, (c) sensing noise.
    pub reports: Vec<Report>,
}

/// The acceptance plan of a procedure on a bench: the bench's low-frequency
/// budget, the procedure's bands, marginal fractions and limits.
pub fn acceptance_plan(procedure: &Procedure, bench: &bpc_sim::bench::Bench) -> AcceptancePlan {
    let a = &procedure.accept;
    let req = Theory::derive(bench).lf_requirement;
    AcceptancePlan {
        marginal: a.band_marginal,
        low_frequency: LowFrequencyPlan {
            shift_limit_m: req.shift_m,
            tilt_limit_rad: req.tilt_rad,
            segment_s: (a.closed_loop_s / 4.0).clamp(1.0, 10.0),
            ..LowFrequencyPlan::default()
        },
        jitter: JitterPlan {
            low_hz: a.band_low_hz,
            ..JitterPlan::default()
        },
        sensing: SensingPlan {
            limit_rad_per_rthz: a.sensing_noise_rad_per_rthz,
            ..SensingPlan::default()
        },
    }
}

fn write_results(
    dir: &RunDir,
    suite: &str,
    verdicts: &[Verdict],
    steps: &[StepTime],
) -> Result<(), RunDirError> {
    let io = |source| RunDirError {
        path: dir.join("verdicts.json"),
        source,
    };
    let mut json = Vec::new();
    write_json(verdicts, suite, steps, &mut json).map_err(io)?;
    dir.write("verdicts.json", &json)?;
    let mut xml = Vec::new();
    write_junit(verdicts, suite, steps, &mut xml).map_err(io)?;
    dir.write("junit.xml", &xml)
}

fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The whole run on `rig`, written to `dir` as it goes: calibrate, close and
/// measure the loop, accept. A failed verdict in a calibration or the loop
/// stops the run before acceptance. The report is rendered by the caller
/// ([`document::build`], [`crate::report::write_report`]) so that
/// `bpc report RUN` draws the same one again.
pub async fn run(
    rig: &mut Rig,
    inputs: &RunInputs,
    dir: &RunDir,
    progress: &mut dyn Progress,
) -> Result<RunSummary, StepError> {
    let start = Instant::now();
    let procedure = &inputs.procedure;
    let mut info = RunInfo {
        schema: RUN_SCHEMA.into(),
        procedure: procedure.name.clone(),
        procedure_sha256: sha256_hex(&inputs.procedure_text),
        bench: rig.bench.name.clone(),
        bench_sha256: sha256_hex(&inputs.bench_text),
        seed: inputs.seed,
        rig: rig.location.clone(),
        started_unix_s: now_unix_s(),
        devices: rig.identities.boards.clone(),
        curves_source: inputs.curves_source.clone(),
        outcome: None,
        stopped_early: None,
        error: None,
        steps: Vec::new(),
        wall_s: None,
    };
    dir.write("procedure.toml", inputs.procedure_text.as_bytes())?;
    dir.write("bench.toml", inputs.bench_text.as_bytes())?;
    dir.write_json("run.json", &info)?;
    let result = run_steps(rig, inputs, dir, progress, &mut info).await;
    info.wall_s = Some(start.elapsed().as_secs_f64());
    match &result {
        Ok(summary) => {
            info.outcome = Some(summary.outcome);
            info.stopped_early = summary.stopped_early.clone();
        }
        Err(e) => info.error = Some(e.to_string()),
    }
    dir.write_json("run.json", &info)?;
    result.map(|mut s| {
        s.wall_s = start.elapsed().as_secs_f64();
        s
    })
}

async fn run_steps(
    rig: &mut Rig,
    inputs: &RunInputs,
    dir: &RunDir,
    progress: &mut dyn Progress,
    info: &mut RunInfo,
) -> Result<RunSummary, StepError> {
    let start = Instant::now();
    let procedure = &inputs.procedure;
    let suite = format!("bpc commission ({})", procedure.name);
    let mut verdicts: Vec<Verdict> = Vec::new();
    let mut mark = Instant::now();
    let mut lap = |info: &mut RunInfo, step: &str, dir: &RunDir| -> Result<(), RunDirError> {
        info.steps.push(StepTime {
            step: step.to_string(),
            time_s: mark.elapsed().as_secs_f64(),
        });
        mark = Instant::now();
        dir.write_json("run.json", info)
    };
    let stop = |what: &str, verdicts: &[Verdict]| {
        let failed: Vec<&str> = verdicts
            .iter()
            .filter(|v| v.outcome == Outcome::Fail)
            .map(|v| v.id.as_str())
            .collect();
        (!failed.is_empty()).then(|| format!("{what} failed: {}", failed.join(", ")))
    };

    // 1–3. Calibrate.
    progress.step(1, 3, "calibrate");
    let (cal, v) = calibrate(rig, procedure, inputs.until, progress).await?;
    dir.write_json("calibration.json", &cal)?;
    verdicts.extend(v);
    write_results(dir, &suite, &verdicts, &info.steps)?;
    lap(info, "calibrate", dir)?;
    if let Some(why) = stop("calibration", &verdicts) {
        return Ok(RunSummary::new(verdicts, Some(why), start));
    }
    if inputs.until == Until::Psd {
        return Ok(RunSummary::new(verdicts, None, start));
    }

    // 4. The loop (and, first, the actuators' transfer functions: they need one
    // setpoint per sample, which the lockstep gives).
    progress.step(2, 3, "loop");
    progress.doing("switching the boards to the lockstep loop");
    let mut next_sync = lockstep::enter_lockstep(rig).await?;
    let (response, v) = actuator_responses(rig, &mut next_sync, procedure, &cal, progress).await?;
    let mut cal = cal;
    cal.response = response;
    cal.parts.push("response".into());
    dir.write_json("calibration.json", &cal)?;
    verdicts.extend(v);
    write_results(dir, &suite, &verdicts, &info.steps)?;
    if let Some(why) = stop("the actuators' response", &verdicts) {
        return Ok(RunSummary::new(verdicts, Some(why), start));
    }
    if inputs.until <= Until::Sensing {
        lap(info, "calibrate.actuators.response", dir)?;
        return Ok(RunSummary::new(verdicts, None, start));
    }
    let mut servo = lockstep::build_servo(&rig.bench, &cal.loop_calibration(), &inputs.correctors)?;
    lockstep::start_loop_boards(rig).await?;
    let (loop_results, v, closed) = loop_step::run(
        rig,
        &mut servo,
        &mut next_sync,
        &inputs.correctors,
        &procedure.loop_,
        progress,
    )
    .await?;
    dir.write_json("loop.json", &loop_results)?;
    verdicts.extend(v);
    write_results(dir, &suite, &verdicts, &info.steps)?;
    lap(info, "loop", dir)?;
    if let Some(why) = stop("the loop", &verdicts) {
        return Ok(RunSummary::new(verdicts, Some(why), start));
    }
    if !closed {
        return Ok(RunSummary::new(
            verdicts,
            Some("a loop could not be closed".into()),
            start,
        ));
    }
    if inputs.until == Until::Loop {
        return Ok(RunSummary::new(verdicts, None, start));
    }

    // 5. Accept.
    progress.step(3, 3, "accept");
    let plan = acceptance_plan(procedure, &rig.bench);
    let geometry = rig.geometry()?;
    let scale = accept::PsdScale {
        m_per_unit: cal.psd_m_per_unit.0,
        focal_length_m: geometry.psd_lens_focal_length_m,
    };
    let bench_name = rig.bench.name.clone();
    let context = || RecordingContext {
        attachments: vec![
            (
                "procedure.toml".into(),
                "application/toml".into(),
                inputs.procedure_text.clone().into_bytes(),
            ),
            (
                "bench.toml".into(),
                "application/toml".into(),
                inputs.bench_text.clone().into_bytes(),
            ),
        ],
        metadata: vec![(
            "bpc-commission".into(),
            [
                ("procedure".to_string(), procedure.name.clone()),
                ("bench".into(), bench_name.clone()),
            ]
            .into_iter()
            .chain(inputs.seed.map(|s| ("seed".to_string(), s.to_string())))
            .collect(),
        )],
    };
    let a = &procedure.accept;
    progress.doing(&format!(
        "closed loop, locked: recording {} s (in-loop error, PSD witness{})",
        a.closed_loop_s,
        if rig.virtual_bench.is_some() {
            ", true beam"
        } else {
            ""
        }
    ));
    let closed_rec = accept::record(
        rig,
        &mut servo,
        &mut next_sync,
        a.closed_loop_s,
        scale,
        &dir.join("raw/closed-loop"),
        context(),
        true,
    )
    .await?;
    let closed_files = record_files(dir, "closed-loop", &closed_rec)?;
    // Open loop: the mirrors held exactly where the locked loop left them (the
    // beam centred), the servo off: a servo whose safe voltages are those outputs.
    progress.doing("servo off, mirrors held where the loop left them");
    let rate_hz = servo.config().sample_rate_hz;
    let mut held = {
        let mut config = servo.config().clone();
        let out = servo.test_points().output_v;
        for (l, v) in config.limits.iter_mut().zip(out) {
            l.safe_v = v;
        }
        bpc_daq::servo::Servo::new(config, &inputs.correctors)
            .map_err(|e| CalibrationError::measurement("accept", format!("the held servo: {e}")))?
    };
    progress.doing(&format!(
        "open loop: recording {} s (detection-band jitter, sensing noise)",
        a.open_loop_s
    ));
    let open_rec = accept::record(
        rig,
        &mut held,
        &mut next_sync,
        a.open_loop_s,
        scale,
        &dir.join("raw/open-loop"),
        context(),
        false,
    )
    .await?;
    let open_files = record_files(dir, "open-loop", &open_rec)?;
    progress.doing("judging: spectra, RMS, 95 % percentiles");
    let reports = accept::judge(
        rate_hz,
        &closed_rec,
        &open_rec,
        &plan,
        &inputs.curves,
        &cal.control_matrix,
    )?;
    for r in &reports {
        verdicts.extend(r.verdicts.iter().cloned());
    }
    dir.write_json(
        "acceptance.json",
        &AcceptanceResults {
            plan,
            rate_hz,
            closed_loop: closed_files,
            open_loop: open_files,
            reports: reports.to_vec(),
        },
    )?;
    lap(info, "accept", dir)?;
    write_results(dir, &suite, &verdicts, &info.steps)?;
    Ok(RunSummary::new(verdicts, None, start))
}

fn record_files(
    dir: &RunDir,
    name: &str,
    rec: &accept::Record,
) -> Result<accept::RecordFiles, RunDirError> {
    let truth_file = match &rec.truth {
        Some(t) => {
            let f = format!("raw/{name}-truth.f64le");
            dir.write(&f, &accept::truth_bytes(t))?;
            Some(f)
        }
        None => None,
    };
    Ok(accept::RecordFiles {
        first_index: rec.first_index,
        samples: rec.dofs[0].len() as u64,
        raw_dir: format!("raw/{name}"),
        truth_file,
    })
}

/// Judge a recorded run again without devices (`bpc accept --from RUN`): the
/// records are rebuilt from the raw MCAP files (and truth files) of `dir`
/// with its calibration, then judged with `plan` against `curves`.
pub fn rejudge(
    dir: &RunDir,
    plan: &AcceptancePlan,
    curves: &[RequirementCurve],
) -> Result<AcceptanceResults, StepError> {
    let bench_text =
        std::fs::read_to_string(dir.join("bench.toml")).map_err(|source| RunDirError {
            path: dir.join("bench.toml"),
            source,
        })?;
    let bench =
        bpc_sim::bench::Bench::parse(&bench_text, &dir.join("bench.toml").display().to_string())
            .map_err(|e| CalibrationError::measurement("accept --from", e.to_string()))?;
    let cal: Calibration = dir.read_json("calibration.json")?;
    if cal.version != CALIBRATION_VERSION {
        return Err(CalibrationError::measurement(
            "accept --from",
            format!(
                "calibration.json has layout version {}, this bpc reads {CALIBRATION_VERSION}",
                cal.version
            ),
        )
        .into());
    }
    let recorded: AcceptanceResults = dir.read_json("acceptance.json")?;
    let plant = bench.plant.as_ref().ok_or_else(|| {
        CalibrationError::measurement("accept --from", "the run's bench has no [plant] section")
    })?;
    let scale = accept::PsdScale {
        m_per_unit: cal.psd_m_per_unit.0,
        focal_length_m: plant.psd.lens_focal_length_m,
    };
    let rebuild = |files: &accept::RecordFiles| -> Result<accept::Record, StepError> {
        let mut servo = lockstep::build_servo(
            &bench,
            &cal.loop_calibration(),
            &CorrectorSet::default_set(),
        )?;
        Ok(accept::from_raw(dir.path(), files, &mut servo, scale)?)
    };
    let closed = rebuild(&recorded.closed_loop)?;
    let open = rebuild(&recorded.open_loop)?;
    let reports = accept::judge(
        recorded.rate_hz,
        &closed,
        &open,
        plan,
        curves,
        &cal.control_matrix,
    )?;
    Ok(AcceptanceResults {
        plan: plan.clone(),
        rate_hz: recorded.rate_hz,
        closed_loop: recorded.closed_loop,
        open_loop: recorded.open_loop,
        reports: reports.to_vec(),
    })
}

/// Write the verdicts of a run (or of a re-judged one) as `verdicts.json`
/// and `junit.xml` into `dir`.
pub fn write_verdicts(dir: &RunDir, suite: &str, verdicts: &[Verdict]) -> Result<(), RunDirError> {
    write_results(dir, suite, verdicts, &[])
}

/// Each piezo axis's transfer function by swept sine, seen by the PSD with one
/// setpoint per sample (the rig in lockstep, [`SyncPaced`]): flat-band gain and
/// first resonance, judged against the procedure's `[calibrate.response]`.
async fn actuator_responses(
    rig: &mut Rig,
    next_sync: &mut u64,
    procedure: &Procedure,
    cal: &Calibration,
    progress: &mut dyn Progress,
) -> Result<(Vec<AxisResponse>, Vec<Verdict>), StepError> {
    use crate::calibration::readout::SyncPaced;
    use crate::calibration::response::{SweepPlan, log_spaced_hz, measure_axis_response};
    const STEP: &str = "calibrate.actuators";
    let r = &procedure.calibrate.response;
    let geometry = rig.geometry()?;
    let psd_cal = PsdCalibration {
        m_per_unit: cal.psd_m_per_unit.0,
        m_per_unit_sigma: cal.psd_m_per_unit.1,
        fit: crate::calibration::fit::LineFit {
            slope: 0.0,
            intercept: 0.0,
            slope_sigma: 0.0,
            residual_rms: cal.residuals.psd_normalised,
            points: 0,
        },
        points: Vec::new(),
    };
    rig.psd
        .start()
        .await
        .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
    let mut out = Vec::new();
    let mut verdicts = Vec::new();
    for (axis, axis_name) in AXES.iter().enumerate() {
        progress.doing(&format!(
            "piezo {}: swept sine {}–{} Hz, one setpoint per sample",
            axis_name, r.start_hz, r.stop_hz
        ));
        let mut paced = SyncPaced {
            board: &mut rig.psd,
            next: *next_sync,
        };
        let response = {
            let mut boards = Boards {
                adcs: vec![("PSD board", &mut paced)],
                dac: &mut rig.dac,
            };
            measure_axis_response(
                &mut boards,
                axis,
                &psd_cal,
                &geometry,
                &SweepPlan {
                    rest_v: cal.centred_v,
                    amplitude_v: r.amplitude_v,
                    frequencies_hz: log_spaced_hz(r.start_hz, r.stop_hz, r.points),
                    settle_samples: r.settle_samples,
                    min_samples: r.min_samples,
                    min_periods: r.min_periods,
                    flat_band_max_hz: r.flat_band_max_hz,
                },
            )
            .await?
        };
        // One more SYNC with no setpoint after it: the sweep tagged its last
        // setpoint with the next index, which the loop's first period uses.
        paced
            .next_block()
            .await
            .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
        *next_sync = paced.next;
        verdicts.push(check(
            format!("calibrate.actuators.{}.resonance", axis_name),
            STEP,
            format!(
                "{}: first resonance of the axis (fit of a second-order response around the peak)",
                axis_name
            ),
            &r.resonance_hz,
            response.resonance_hz.unwrap_or(response.peak_hz),
            "Hz",
            Some(axis_name),
        ));
        out.push(response);
    }
    rig.psd
        .stop()
        .await
        .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
    Ok((out, verdicts))
}
