//! The BPC servo configured for a bench: what both the service (servo in the
//! acquisition loop) and the harness (lockstep loop, loop measurements) build
//! the servo from, so the two cannot disagree on signs, rails or zeros.

use bpc_daq::servo::{AxisCalibration, OutputLimits, ServoConfig, TripConfig};
use bpc_sim::bench::Bench;
use bpc_sim::theory::Theory;

/// What the loop needs from a calibration (or, for a first lock, from theory).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopCalibration {
    /// Control matrix `C[dof][signal]` (DOF per normalised unit).
    pub control_matrix: [[f64; 4]; 4],
    /// Piezo gains `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`, rad per V.
    pub gain_rad_per_v: [f64; 4],
}

impl LoopCalibration {
    /// The theoretical control matrix of a bench with the bench file's piezo
    /// gains: what a crew would start from before calibrating.
    pub fn from_bench(bench: &Bench) -> Option<LoopCalibration> {
        let theory = Theory::derive(bench);
        let p = bench.plant.as_ref()?;
        Some(LoopCalibration {
            control_matrix: theory.control_matrix?.0,
            gain_rad_per_v: [p.pzt1.x, p.pzt1.y, p.pzt2.x, p.pzt2.y].map(|a| a.gain_rad_per_v),
        })
    }
}

/// The servo configuration for a bench and a calibration: the driving matrix
/// from the bench's actuator geometry, rails and zero voltages from its piezo
/// data, and a slew limit in V per sample.
pub fn servo_config(
    bench: &Bench,
    cal: &LoopCalibration,
    slew_v_per_sample: f64,
    trip: TripConfig,
) -> Option<ServoConfig> {
    let p = bench.plant.as_ref()?;
    let d = p.actuators.driving_matrix()?;
    let rows = |m: &bpc_sim::optics::abcd::RayMatrix| [[m.a, m.b], [m.c, m.d]];
    let axes = [p.pzt1.x, p.pzt1.y, p.pzt2.x, p.pzt2.y];
    Some(ServoConfig {
        sample_rate_hz: p.rate_hz,
        control_matrix: cal.control_matrix,
        driving_matrix: ServoConfig::driving_from_planes(rows(&d), rows(&d)),
        axes: std::array::from_fn(|i| AxisCalibration {
            gain_rad_per_v: cal.gain_rad_per_v[i],
            v_zero: axes[i].v_zero,
        }),
        limits: axes.map(|a| OutputLimits {
            v_min: a.v_min,
            v_max: a.v_max,
            slew_v_per_sample,
            safe_v: a.v_zero,
        }),
        trip,
        setpoints: [0.0; 4],
    })
}
