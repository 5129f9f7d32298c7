//! Shared helpers of the servo tests: the servo configuration a calibration of the default
//! virtual bench would give (theory's control matrix, the bench's driving matrix and true piezo
//! gains), and the loop model of each DOF. bpc-sim is only a dev-dependency: the servo gets all
//! of this as data.

#![allow(dead_code)]

use bpc_daq::servo::{
    AxisCalibration, LoopModel, OutputLimits, ServoConfig, TripConfig, WeightedResonance,
};
use bpc_sim::bench::Bench;
use bpc_sim::optics::abcd::Plane;
use bpc_sim::plant::piezo::PiezoAxisSpec;
use bpc_sim::theory::Theory;

/// Slew limit used on the virtual bench, V per sample (1000 V/s).
pub const SLEW_V_PER_SAMPLE: f64 = 0.1;

/// The piezo axes in the servo's order `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`.
pub fn axes(bench: &Bench) -> [PiezoAxisSpec; 4] {
    let p = bench.plant.as_ref().expect("the bench has a [plant]");
    [p.pzt1.x, p.pzt1.y, p.pzt2.x, p.pzt2.y]
}

/// Trip settings for the virtual bench.
pub fn trip() -> TripConfig {
    TripConfig {
        // About 3.6–3.9 V reach each quadrant; a tenth of that is "no beam".
        min_qpd_sum_v: 0.4,
        beam_lost_samples: 10,
        saturation_samples: 2000,
        hold_samples: 1000,
        ramp_v_per_sample: 1e-3,
    }
}

/// The servo configuration for a bench, as a calibration would give it.
pub fn servo_config(bench: &Bench) -> ServoConfig {
    let theory = Theory::derive(bench);
    // The readout divides by the measured sum; the theoretical matrix is for that normalisation.
    assert_eq!(theory.normalisation, "sum");
    let control = theory
        .control_matrix
        .expect("the sensing matrix is invertible");
    let driving = theory.driving_matrix.expect("the bench has actuators");
    let axes = axes(bench);
    ServoConfig {
        sample_rate_hz: bench.plant.as_ref().unwrap().rate_hz,
        control_matrix: control.0,
        driving_matrix: ServoConfig::driving_from_planes(driving.x, driving.y),
        axes: axes.map(|a| AxisCalibration {
            gain_rad_per_v: a.gain_rad_per_v,
            v_zero: a.v_zero,
        }),
        limits: axes.map(|a| OutputLimits {
            v_min: a.v_min,
            v_max: a.v_max,
            slew_v_per_sample: SLEW_V_PER_SAMPLE,
            safe_v: a.v_zero,
        }),
        trip: trip(),
        setpoints: [0.0; 4],
    }
}

/// The loop model of DOF `dof` (0..4: x, y, θy, θx) on `bench`: the two mirrors' resonances
/// weighted by how the driving matrix splits the DOF between them and by the small-signal
/// piezo gain inside the hysteresis play band, one sample of delay.
pub fn loop_model(bench: &Bench, dof: usize) -> LoopModel {
    let p = bench.plant.as_ref().unwrap();
    let plane = if dof == 0 || dof == 2 {
        Plane::X
    } else {
        Plane::Y
    };
    let shift = dof < 2;
    let m = p.actuators.actuation_matrix();
    let d = m.inverse().expect("the mirrors are separated");
    let (w1, w2) = if shift {
        (m.a * d.a, m.b * d.c)
    } else {
        (m.c * d.b, m.d * d.d)
    };
    let (a1, a2) = (p.pzt1.get(plane), p.pzt2.get(plane));
    let res = |a: &PiezoAxisSpec, w: f64| WeightedResonance {
        frequency_hz: a.resonance_hz,
        damping: a.damping,
        weight: w * (1.0 - a.hysteresis_weight),
    };
    LoopModel {
        sample_rate_hz: p.rate_hz,
        delay_samples: 1.0,
        resonances: vec![res(a1, w1), res(a2, w2)],
    }
}

/// Nominal UGF of each DOF's loop (paper §IV.C), Hz.
pub const NOMINAL_UGF_HZ: [f64; 4] = [1.0, 1.0, 20.0, 20.0];

use bpc_daq::servo::{CorrectorSet, Excitation, Servo, ServoInput};
use bpc_sim::plant::{Plant, PlantSample};

/// The servo and the plant in lockstep: the servo's commands for sample `n` are held by the
/// plant over the next period and first seen in sample `n + 1`.
pub struct Loop {
    /// The plant.
    pub plant: Plant,
    /// The servo.
    pub servo: Servo,
    /// The last plant sample.
    pub sample: PlantSample,
}

impl Loop {
    /// Default bench, default correctors, servo off, one plant sample taken at the safe values.
    pub fn new(seed: u64) -> Loop {
        let bench = Bench::virgo_lab();
        let mut plant = Plant::new(&bench, seed).unwrap();
        let servo = Servo::new(servo_config(&bench), &CorrectorSet::default_set()).unwrap();
        let sample = *plant.step(servo.test_points().output_v);
        Loop {
            plant,
            servo,
            sample,
        }
    }

    /// One loop period with `excitation`.
    pub fn step(&mut self, excitation: &Excitation) -> &PlantSample {
        let input = ServoInput {
            nf_v: self.sample.nf_v,
            ff_v: self.sample.ff_v,
        };
        let cmd = self.servo.step(self.sample.index, &input, excitation);
        self.sample = *self.plant.step(cmd);
        &self.sample
    }

    /// `n` periods without excitation.
    pub fn run(&mut self, n: usize) {
        for _ in 0..n {
            self.step(&Excitation::default());
        }
    }
}
