//! The extended calibrations from the wire: the full 4×4 sensing matrix with
//! its cross-couplings against the optics core's signed matrix, and a piezo
//! axis's transfer function and hysteresis loop against the plant's truth.
//!
//! The same set-up as `calibration_from_the_wire.rs`: the virtual bench in
//! timed mode on tokio's paused clock over the in-process bus, the real
//! drivers, nothing known but the bench geometry.

use std::time::Duration;

use bpc_drivers::adc::codec::AdcMode;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{LoopbackSocket, OpenOptions};
use bpc_drivers::dac::codec::DacAxis;
use bpc_drivers::dac::driver::{DacConfig, DacDriver};
use bpc_drivers::device::{AdcConfig, QuadrantAdc};
use bpc_drivers::serial::{BoxedStream, OnceConnector};
use bpc_drivers::shot::ShotDriver;
use bpc_harness::calibration::CalibrationGeometry;
use bpc_harness::calibration::actuators::{
    PiezoPlan, PsdCalibration, PsdPlan, RelaxPlan, calibrate_piezo_axis, calibrate_psd,
    relax_hysteresis,
};
use bpc_harness::calibration::readout::Boards;
use bpc_harness::calibration::response::{
    HysteresisPlan, SweepPlan, log_spaced_hz, measure_axis_response, measure_hysteresis,
};
use bpc_harness::calibration::sensing::{CentringPlan, centre_beam};
use bpc_harness::calibration::sensing_matrix::{SensingMatrixPlan, measure_sensing_matrix};
use bpc_sim::bench::Bench;
use bpc_sim::plant::PlantConfig;
use bpc_sim::theory::Theory;
use bpc_sim::virtual_bench::shell::{ShellError, ShellOptions, ShellStats, run};
use bpc_sim::virtual_bench::{
    BenchOptions, ClockMode, PiezoDriver, SerialPort, VirtualBench, stage_driver_config,
};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

type Adc = AdcDriver<LoopbackSocket>;

/// The bench, its shell and the host's drivers.
struct Rig {
    truth: PlantConfig,
    theory: Theory,
    geometry: CalibrationGeometry,
    nf: Adc,
    ff: Adc,
    psd: Adc,
    dac: DacDriver<LoopbackSocket>,
    stage: ShotDriver<OnceConnector>,
    stop: oneshot::Sender<()>,
    shell: JoinHandle<Result<(Box<VirtualBench>, ShellStats), ShellError>>,
}

impl Rig {
    /// The virgo-lab bench on `bus`, brought up to the clock every `tick`,
    /// boards streaming `samples_per_frame` samples a frame (one setpoint per
    /// PSD frame); the PSD streaming, the DAC at 50 V safe but not armed.
    async fn new(bus: &'static str, tick: Duration, samples_per_frame: u8) -> Rig {
        let bench_def = Bench::virgo_lab();
        let truth = bench_def.plant.clone().unwrap();
        let theory = Theory::derive(&bench_def);
        let bench = VirtualBench::new(
            &bench_def,
            BenchOptions {
                seed: 21,
                clock: ClockMode::Timed,
                piezo_driver: PiezoDriver::Dac,
            },
        )
        .unwrap();
        let (shot_host, shot_dev) = tokio::io::duplex(4096);
        let streams: Vec<(SerialPort, BoxedStream)> = vec![(SerialPort::Stage, Box::new(shot_dev))];
        let (stop, stop_rx) = oneshot::channel();
        let shell = tokio::spawn(run(
            bench,
            LoopbackSocket::open(bus, &OpenOptions::fd()),
            streams,
            ShellOptions {
                tick,
                ..ShellOptions::default()
            },
            stop_rx,
        ));
        let link = LinkConfig::default();
        let adc = |node| {
            AdcDriver::new(LoopbackSocket::open(bus, &OpenOptions::fd()), node, link).unwrap()
        };
        let (mut nf, mut ff, mut psd) = (adc(NodeId::NF), adc(NodeId::FF), adc(NodeId::PSD));
        let mut dac = DacDriver::new(
            LoopbackSocket::open(bus, &OpenOptions::fd()),
            NodeId::DAC,
            DacConfig {
                volt_limits_v: [(-20.0, 120.0); 4],
                ..DacConfig::default()
            },
        )
        .unwrap();
        let stage = ShotDriver::new(
            OnceConnector::new(Box::new(shot_host)),
            stage_driver_config(&truth.stage),
        )
        .unwrap();
        let config = AdcConfig {
            rate_hz: truth.rate_hz,
            gain: 0,
            samples_per_frame,
        };
        for board in [&mut nf, &mut ff, &mut psd] {
            board.configure(config).await.unwrap();
            board.set_mode(AdcMode::FreeRunning).await.unwrap();
        }
        psd.start().await.unwrap();
        for axis in DacAxis::ALL {
            dac.set_safe_voltage(axis, 50.0).await.unwrap();
        }
        let geometry = CalibrationGeometry {
            psd_lens_focal_length_m: truth.psd.lens_focal_length_m,
            deflection_per_tilt: truth.actuators.deflection_per_tilt,
            pzt_separation_m: truth.actuators.pzt_separation_m,
            rate_hz: truth.rate_hz,
        };
        Rig {
            truth,
            theory,
            geometry,
            nf,
            ff,
            psd,
            dac,
            stage,
            stop,
            shell,
        }
    }

    /// The PSD gain from stage steps (as in `calibration_from_the_wire`).
    async fn calibrate_psd(&mut self) -> PsdCalibration {
        let cal = calibrate_psd(
            &mut self.stage,
            &mut self.psd,
            &PsdPlan {
                positions_m: vec![-2e-3, -1e-3, 0.0, 1e-3, 2e-3],
                settle_samples: 300,
                average_samples: 1500,
            },
        )
        .await
        .unwrap();
        assert!(within(cal.m_per_unit, self.truth.psd.half_length_m, 0.01));
        cal
    }

    /// Boards `[PSD]`.
    fn psd_only(&mut self) -> Boards<'_, Adc, LoopbackSocket> {
        Boards {
            adcs: vec![("PSD board", &mut self.psd)],
            dac: &mut self.dac,
        }
    }

    async fn finish(self) {
        self.stop.send(()).unwrap();
        self.shell.await.unwrap().unwrap();
    }
}

fn within(got: f64, truth: f64, rel: f64) -> bool {
    let err = (got - truth) / truth;
    println!(
        "recovered {got:+.6e}, truth {truth:+.6e}, error {:+.3} %",
        100.0 * err
    );
    err.abs() <= rel
}

fn true_axes(truth: &PlantConfig) -> [bpc_sim::plant::piezo::PiezoAxisSpec; 4] {
    [truth.pzt1.x, truth.pzt1.y, truth.pzt2.x, truth.pzt2.y]
}

#[tokio::test(start_paused = true)]
async fn the_full_sensing_matrix_from_the_wire_matches_the_theory() {
    let mut rig = Rig::new("calibration-matrix", Duration::from_millis(1), 4).await;
    let psd_cal = rig.calibrate_psd().await;
    rig.dac.arm().await.unwrap();
    let axes = true_axes(&rig.truth);
    let mut piezo = Vec::new();
    for (axis, spec) in axes.iter().enumerate() {
        let geometry = rig.geometry;
        let cal = calibrate_piezo_axis(
            &mut rig.psd_only(),
            axis,
            &psd_cal,
            &geometry,
            &PiezoPlan {
                rest_v: [50.0; 4],
                steps_v: vec![30.0, 40.0, 50.0, 60.0, 70.0],
                approach_v: 20.0,
                settle_samples: 300,
                average_samples: 1000,
            },
        )
        .await
        .unwrap();
        assert!(within(cal.gain_rad_per_v, spec.gain_rad_per_v, 0.01));
        piezo.push(cal);
    }
    let piezo: [_; 4] = piezo.try_into().unwrap();
    relax_hysteresis(
        &mut rig.psd_only(),
        &RelaxPlan {
            rest_v: [50.0; 4],
            amplitude_v: 4.0,
            period_samples: 400,
            periods: 40,
        },
    )
    .await
    .unwrap();
    rig.psd.stop().await.unwrap();
    rig.nf.start().await.unwrap();
    rig.ff.start().await.unwrap();
    let rest = centre_beam(
        &mut Boards {
            adcs: vec![("NF board", &mut rig.nf), ("FF board", &mut rig.ff)],
            dac: &mut rig.dac,
        },
        &CentringPlan {
            rest_v: [50.0; 4],
            probe_v: 0.3,
            max_step_v: 10.0,
            tolerance: 0.03,
            iterations: 6,
            settle_samples: 300,
            average_samples: 4000,
        },
    )
    .await
    .unwrap();
    rig.psd.start().await.unwrap();
    let theory = rig.theory.sensing_matrix;
    let cal = measure_sensing_matrix(
        &mut Boards {
            adcs: vec![
                ("PSD board", &mut rig.psd),
                ("NF board", &mut rig.nf),
                ("FF board", &mut rig.ff),
            ],
            dac: &mut rig.dac,
        },
        &psd_cal,
        &piezo,
        &rig.geometry,
        &theory,
        &SensingMatrixPlan {
            rest_v: rest,
            frequency_hz: 13.7,
            tilt_amplitude_v: 0.15,
            shift_amplitude_v: 0.7,
            settle_samples: 2000,
            samples: 20_000,
            pzt2_to_reference_m: rig.truth.actuators.pzt2_to_reference_m,
        },
    )
    .await
    .unwrap();
    println!("{}", serde_json::to_string_pretty(&cal).unwrap());
    let (s, t) = (cal.measured.0, theory.0);
    for i in 0..4 {
        assert!(
            within(s[i][i], t[i][i], 0.01),
            "diagonal {i}: {} vs {}",
            s[i][i],
            t[i][i]
        );
    }
    // Off-diagonals: within 3σ of the theory's leak, or an error below 1 % of
    // the column's own diagonal, |ΔS_ij| ≤ 0.01 |S_jj| (the DOF that makes a
    // unit signal on its own quadrant leaks by less than 0.01 of it into
    // signal i more than the theory says; the same criterion as the
    // signal-scaled C·S below).
    for i in 0..4 {
        for j in 0..4 {
            if i == j {
                continue;
            }
            let err = (s[i][j] - t[i][j]).abs();
            let floor = 0.01 * t[j][j].abs();
            println!(
                "S[{i}][{j}] = {:+.4e} ± {:.1e}, theory {:+.4e}, |err| {:.2e} ({:.1} σ), floor {:.2e}",
                s[i][j],
                cal.sigma[i][j],
                t[i][j],
                err,
                err / cal.sigma[i][j],
                floor
            );
            assert!(
                err <= 3.0 * cal.sigma[i][j] || err <= floor,
                "S[{i}][{j}]: {} vs {}",
                s[i][j],
                t[i][j]
            );
        }
    }
    // C · S_theory = I: to first order (C S − I)_ij = −ΔS_ij / S_ii, so the
    // signal-scaled term (C S − I)_ij · S_ii / S_jj is the leak error of the
    // off-diagonal test above: below 1 % plus 3σ of the measured entry over
    // S_jj (the shift columns' FF entries are jitter-limited at ~3 %).
    let cs = bpc_harness::calibration::matrix::mul4(&cal.control.0, &t);
    for i in 0..4 {
        for j in 0..4 {
            let want = if i == j { 1.0 } else { 0.0 };
            let scaled = (cs[i][j] - want) * t[i][i] / t[j][j];
            println!(
                "(C S_th)[{i}][{j}] = {:+.3e} (signal-scaled {:+.3e})",
                cs[i][j], scaled
            );
            let tol = 0.01 + 3.0 * cal.sigma[i][j] / t[j][j].abs();
            assert!(scaled.abs() <= tol, "(C S)[{i}][{j}] = {}", cs[i][j]);
        }
    }
    assert!(within(
        cal.condition_number,
        cal.theory_condition_number,
        0.01
    ));
    rig.finish().await;
}

#[tokio::test(start_paused = true)]
async fn a_piezo_axis_transfer_function_and_hysteresis_from_the_wire() {
    // Timed mode on tokio's clock brings the plant up once per millisecond
    // (the timer's resolution, whatever the tick): a setpoint reaches the
    // piezo held for 10 samples, so the swept sine stays in the band where
    // that hold is negligible for the flat-band gain and only shows the
    // hold's roll-off above (the resonance needs a per-sample drive).
    let mut rig = Rig::new("calibration-response", Duration::from_millis(1), 4).await;
    let psd_cal = rig.calibrate_psd().await;
    rig.dac.arm().await.unwrap();
    let geometry = rig.geometry;
    let axis = 2;
    let spec = true_axes(&rig.truth)[axis];
    let frequencies = log_spaced_hz(5.0, 200.0, 8);
    let response = measure_axis_response(
        &mut rig.psd_only(),
        axis,
        &psd_cal,
        &geometry,
        &SweepPlan {
            rest_v: [50.0; 4],
            amplitude_v: 0.5,
            frequencies_hz: frequencies,
            settle_samples: 300,
            min_samples: 1500,
            min_periods: 6.0,
            flat_band_max_hz: 25.0,
        },
    )
    .await
    .unwrap();
    for p in &response.points {
        println!(
            "{:8.1} Hz  {:.4e} rad/V ± {:.1e}  {:+.3} rad",
            p.frequency_hz, p.gain_rad_per_v, p.gain_sigma_rad_per_v, p.phase_rad
        );
    }
    println!("{response:?}");
    // Inside the play band (±hysteresis_v, the sine is ±0.5 V) the play
    // operator does not move: the small-signal gain is (1 − w)·g, and neither
    // creep (corner 5 mHz) nor the resonance (> 1 kHz) matters below 25 Hz
    // (< 0.1 %).
    let small_signal = (1.0 - spec.hysteresis_weight) * spec.gain_rad_per_v;
    assert!(within(
        response.flat_band_gain_rad_per_v,
        small_signal,
        0.01
    ));
    // The 10-sample hold: |H| falls as sinc(π f · 1 ms) on top of the piezo's
    // (flat) response — within 0.5 % of that at 200 Hz (resonance factor
    // 1/(1 − 0.2²) = 1.04 for Pzt2's 1 kHz, times sinc(0.2π) = 0.935).
    let last = response.points.last().unwrap();
    let x = std::f64::consts::PI * last.frequency_hz * 1e-3;
    let r = last.frequency_hz / spec.resonance_hz;
    let model = small_signal * (x.sin() / x) / (1.0 - r * r);
    assert!(within(last.gain_rad_per_v, model, 0.02), "{response:?}");

    // Hysteresis: past a reversal by 2h the play sits at v ∓ h, so the branches
    // differ by w·2h volts: a plateau width g·w·2h of mirror tilt.
    let plan = HysteresisPlan {
        rest_v: [50.0; 4],
        low_v: 20.0,
        high_v: 80.0,
        steps: 12,
        settle_samples: 300,
        average_samples: 700,
        plateau_margin_v: 2.0 * spec.hysteresis_v + 2.0,
    };
    let h = measure_hysteresis(&mut rig.psd_only(), axis, &psd_cal, &geometry, &plan)
        .await
        .unwrap();
    println!("{h:?}");
    let want = spec.gain_rad_per_v * spec.hysteresis_weight * 2.0 * spec.hysteresis_v;
    // Creep lifts the later (down) branch: at most creep_fraction · (loop
    // duration / τ) of the static span between two visits of a level.
    let loop_s = (2 * plan.steps) as f64 * (plan.settle_samples + plan.average_samples) as f64
        / rig.truth.rate_hz;
    let creep = spec.creep_fraction * loop_s / spec.creep_time_s
        * spec.gain_rad_per_v
        * (plan.high_v - plan.low_v);
    let tolerance = creep + 3.0 * h.plateau_width_sigma_rad;
    println!(
        "plateau {:.4e} ± {:.1e}, model {want:.4e}, creep bound {creep:.1e}, tolerance {tolerance:.2e} ({:.1} %)",
        h.plateau_width_rad,
        h.plateau_width_sigma_rad,
        100.0 * tolerance / want
    );
    assert!((h.plateau_width_rad - want).abs() <= tolerance, "{h:?}");
    assert!(h.width_rad >= h.plateau_width_rad);
    let fraction = want / (spec.gain_rad_per_v * (plan.high_v - plan.low_v));
    assert!(
        (h.width_fraction - fraction).abs() <= 0.5 * fraction,
        "{h:?}"
    );
    rig.finish().await;
}
