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

use std::time::Instant;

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
use crate::calibration::sensing::{
    CentringPlan, LinePlan, SensingGain, calibrate_far_field, calibrate_near_field, centre_beam,
};
use crate::closed_loop::LoopCalibration;
use crate::procedure::{Check, Procedure};
use crate::rig::Rig;
use crate::verdict::{Location, Outcome, Verdict, overall};

/// Version of `calibration.json`'s layout.
pub const CALIBRATION_VERSION: u32 = 1;

/// What a run reports on its way (a progress bar, a log, a test).
pub trait Progress {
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
    /// The sensing matrix the loop uses: the theory's cross-couplings with the
    /// measured diagonal.
    pub sensing_matrix: [[f64; 4]; 4],
    /// Its inverse, the control matrix `C[dof][signal]`.
    pub control_matrix: [[f64; 4]; 4],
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

/// Steps 1–3: calibrate the PSD, the piezo axes and the sensing gains.
/// Returns the calibration and its verdicts.
pub async fn calibrate(
    rig: &mut Rig,
    procedure: &Procedure,
    progress: &mut dyn Progress,
) -> Result<(Calibration, Vec<Verdict>), CalibrationError> {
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
        &mut rig.stage,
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
    rig.nf.stop().await.map_err(dev("NF board"))?;
    rig.psd.stop().await.map_err(dev("PSD board"))?;

    let theory = Theory::derive(&rig.bench);
    let t = theory.sensing_matrix.0;
    let gains = gains.map(|g| g.expect("all four measured above"));
    let mut sensing = t;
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
    Ok((
        Calibration {
            version: CALIBRATION_VERSION,
            bench: rig.bench.name.clone(),
            psd_m_per_unit: (psd_cal.m_per_unit, psd_cal.m_per_unit_sigma),
            piezo_rad_per_v: std::array::from_fn(|i| {
                (piezo[i].gain_rad_per_v, piezo[i].gain_sigma)
            }),
            centred_v: rest,
            sensing_gain: gains.map(|g| (g.gain, g.gain_sigma)),
            sensing_gain_theory: std::array::from_fn(|k| t[k][k]),
            sensing_matrix: sensing,
            control_matrix: control.0,
        },
        verdicts,
    ))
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
