//! The loop transfer function measured over the in-process CAN bus in lockstep
//! (`bpc_harness::measure::loop_tf`), judged against the loop model of the
//! bench and the design UGFs of the corrector file (an independent
//! derivation: the model is the bench's resonances, driving matrix, piezo
//! hysteresis and delay, never a previous measurement):
//! - swept sine on a tilt DOF (`theta_y`) and a shift DOF (`x`): UGF within
//!   10 % of the design (20 Hz, 1 Hz), PM ≥ 30°, GM ≥ 6 dB, and measured vs
//!   model within 1 dB / 5° at every point;
//! - noise injection on `theta_y`: coherence > 0.99 over 12–40 Hz, and within
//!   1 dB / 5° of the model there;
//! - a `theta_y` corrector with 25× its gain (the model's GM is 24 dB), measured
//!   with the loop broken: negative phase margin, failing verdicts.

mod bench_scenarios;

use std::time::Duration;

use bench_scenarios::{Rig, RunningBench, lockstep_bench, lockstep_rig};
use bpc_daq::servo::{CorrectorSet, DOF_NAMES, Excitation, ServoState};
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};
use bpc_harness::closed_loop::LoopStats;
use bpc_harness::measure::loop_tf::{
    Amplitude, Injection, LoopTf, LoopTfLimits, Method, NoisePlan, SweptSinePlan, WireLoop,
    design_ugf_hz, loop_model, measure_noise, measure_swept_sine, model_open_loop,
};
use bpc_harness::verdict::{Outcome, Verdict};
use bpc_sim::bench::Bench;

const FS: f64 = 10_000.0;

fn bus(name: &'static str) -> impl FnMut() -> AnyCanBus {
    move || AnyCanBus::Loopback(LoopbackSocket::open(name, &OpenOptions::fd()))
}

/// The virtual bench and the host rig on bus `name`, the servo engaged and run
/// until locked, then `settle_s` more.
async fn locked(name: &'static str, seed: u64, settle_s: f64) -> (RunningBench, Rig, u64) {
    let mut open = bus(name);
    let bench = lockstep_bench(open(), seed);
    let mut rig = lockstep_rig(&mut open).await;
    rig.servo.engage().unwrap();
    let mut next = 1;
    {
        let mut wire = wire(&mut rig, next);
        let mut chunks = 0;
        while wire.servo.state() != ServoState::Locked {
            wire.run(1000, |_| Excitation::default(), |_, _| {})
                .await
                .unwrap();
            chunks += 1;
            assert!(chunks < 50, "no lock after 5 s: {:?}", wire.servo.state());
        }
        wire.run((settle_s * FS) as u64, |_| Excitation::default(), |_, _| {})
            .await
            .unwrap();
        assert_eq!(wire.servo.state(), ServoState::Locked);
        next = wire.next_sync;
    }
    (bench, rig, next)
}

fn wire(rig: &mut Rig, next_sync: u64) -> WireLoop<'_, AnyCanBus> {
    WireLoop {
        nf: &mut rig.nf,
        ff: &mut rig.ff,
        dac: &mut rig.dac,
        servo: &mut rig.servo,
        adc_gain: 0,
        sample_timeout: Duration::from_millis(500),
        next_sync,
        stats: LoopStats::default(),
    }
}

fn print(tf: &LoopTf, verdicts: &[Verdict]) {
    println!("{} ({:?}):", tf.dof, tf.method);
    for p in &tf.points {
        println!(
            "  {:8.2} Hz  {:7.2} dB {:8.2}°   model {:7.2} dB {:8.2}°   Δ {:+.3} dB {:+.2}°  σ {:?} γ² {:?} {}",
            p.frequency_hz,
            p.magnitude_db,
            p.phase_deg,
            p.model_magnitude_db,
            p.model_phase_deg,
            p.delta_db,
            p.delta_phase_deg,
            p.relative_sigma,
            p.coherence,
            if p.good { "" } else { "(not used)" }
        );
    }
    println!("  measured {:?}", tf.measured_margins);
    println!("  model    {:?}", tf.model_margins);
    for v in verdicts {
        println!(
            "  {} {} = {:.3} {} ({:?})",
            v.outcome.name(),
            v.id,
            v.measured,
            v.unit,
            v.limit
        );
    }
}

/// Swept sine at the error point of `dof` on the default bench; every verdict
/// passes, the measured UGF is within 10 % of the corrector file's design (the
/// procedure's limit) and within its own statistical error (3σ) + 1 % of the
/// loop model's.
async fn swept_sine_meets_the_design(name: &'static str, dof: usize, plan: SweptSinePlan) {
    let settle_s = if dof < 2 { 2.0 } else { 0.2 };
    let (bench, mut rig, next) = locked(name, 31 + dof as u64, settle_s).await;
    let mut wire = wire(&mut rig, next);
    let points = measure_swept_sine(&mut wire, &plan).await.unwrap();
    assert_eq!(wire.stats.lost_periods, 0);
    assert_eq!(
        wire.servo.state(),
        ServoState::Locked,
        "the sine tripped the loop"
    );
    let bench_def = Bench::virgo_lab();
    let model = loop_model(&bench_def, dof).unwrap();
    let module = wire.servo.module(dof).clone();
    let limits = LoopTfLimits::default();
    let tf = LoopTf::from_swept_sine(
        dof,
        Method::SweptSine,
        &points,
        |f| model_open_loop(&model, &module, f),
        &limits,
    );
    let design = design_ugf_hz(&CorrectorSet::default_set().dofs[dof]);
    let verdicts = tf.verdicts(design, &limits);
    print(&tf, &verdicts);
    // What the corrector file declares: 1 Hz shift, 20 Hz tilt.
    assert_eq!(design, if dof < 2 { 1.0 } else { 20.0 });
    let m = tf.measured_margins.expect("a unity-gain crossing");
    assert!(
        (m.ugf_hz / design - 1.0).abs() <= 0.10,
        "{}: UGF {} Hz vs {design}",
        DOF_NAMES[dof],
        m.ugf_hz
    );
    // Tighter, from the measurement's own error: the model's UGF (itself the design's within
    // 2 %), within 3σ of the estimate — the lock-in's relative σ of |L| at the two points
    // around the crossing over the local slope of ln|L| against ln f — plus 1 % for what the
    // model leaves out (hysteresis as its small-signal gain, creep).
    let model_ugf = tf.model_margins.as_ref().expect("model margins").ugf_hz;
    assert!(
        (model_ugf / design - 1.0).abs() < 0.02,
        "model UGF {model_ugf}"
    );
    let above = tf
        .points
        .iter()
        .position(|p| p.frequency_hz >= m.ugf_hz)
        .expect("points above the UGF")
        .max(1);
    let (a, b) = (&tf.points[above - 1], &tf.points[above]);
    let slope =
        (b.magnitude_db - a.magnitude_db) / 20.0 / (b.frequency_hz / a.frequency_hz).log10();
    let sigma = a
        .relative_sigma
        .unwrap_or(1.0)
        .max(b.relative_sigma.unwrap_or(1.0))
        / slope.abs();
    let tol = 3.0 * sigma + 0.01;
    assert!(
        (m.ugf_hz / model_ugf - 1.0).abs() <= tol,
        "{}: UGF {} Hz vs the model's {model_ugf} Hz ± {:.2} %",
        DOF_NAMES[dof],
        m.ugf_hz,
        100.0 * tol
    );
    assert!(tf.points.iter().all(|p| p.good), "{:?}", tf.points);
    for p in &tf.points {
        assert!(
            p.delta_db.abs() <= 1.0 && p.delta_phase_deg.abs() <= 5.0,
            "{} at {} Hz: Δ {} dB {}°",
            DOF_NAMES[dof],
            p.frequency_hz,
            p.delta_db,
            p.delta_phase_deg
        );
    }
    for v in &verdicts {
        assert_ne!(v.outcome, Outcome::Fail, "{v:?}");
    }
    bench.stop().await;
}

#[tokio::test(start_paused = true)]
async fn swept_sine_on_a_tilt_dof_gives_the_design_ugf_and_matches_the_model() {
    let plan = SweptSinePlan {
        dof: 2,
        // Around the 20 Hz UGF and the ~259 Hz phase crossover.
        frequencies_hz: vec![8.0, 14.0, 20.0, 28.0, 60.0, 150.0, 220.0, 300.0, 400.0],
        // Above the UGF the sensed beam moves by |L|·e only: more excitation there.
        amplitude: Amplitude::PerFrequency {
            values: vec![3e-6, 3e-6, 3e-6, 3e-6, 3e-6, 6e-6, 1e-5, 1.5e-5, 2e-5],
        },
        injection: Injection::ErrorPoint,
        settle_cycles: 3.0,
        integrate_cycles: 10.0,
        min_settle_samples: 1000,
        min_integrate_samples: 1000,
    };
    swept_sine_meets_the_design("loop-tf-sine-theta-y", 2, plan).await;
}

#[tokio::test(start_paused = true)]
async fn swept_sine_on_a_shift_dof_gives_the_design_ugf_and_matches_the_model() {
    let plan = SweptSinePlan {
        dof: 0,
        // Around the 1 Hz UGF and the ~29 Hz phase crossover.
        frequencies_hz: vec![0.7, 1.0, 2.0, 15.0, 25.0, 35.0],
        amplitude: Amplitude::PerFrequency {
            values: vec![5e-5, 5e-5, 5e-5, 1e-4, 2e-4, 3e-4],
        },
        injection: Injection::ErrorPoint,
        settle_cycles: 1.0,
        integrate_cycles: 2.0,
        min_settle_samples: 5000,
        min_integrate_samples: 5000,
    };
    swept_sine_meets_the_design("loop-tf-sine-x", 0, plan).await;
}

#[tokio::test(start_paused = true)]
async fn noise_injection_on_a_tilt_dof_is_coherent_around_the_ugf_and_matches_the_model() {
    let dof = 2;
    let (bench, mut rig, next) = locked("loop-tf-noise", 41, 0.2).await;
    let mut wire = wire(&mut rig, next);
    let plan = NoisePlan {
        dof,
        asd_per_rt_hz: 6e-7,
        band_hz: (3.0, 300.0),
        settle_s: 0.3,
        duration_s: 6.0,
        segment_s: 0.5,
        seed: 7,
    };
    let result = measure_noise(&mut wire, &plan).await.unwrap();
    assert_eq!(wire.servo.state(), ServoState::Locked);
    assert_eq!(wire.stats.lost_periods, 0);
    let model = loop_model(&Bench::virgo_lab(), dof).unwrap();
    let module = wire.servo.module(dof).clone();
    let limits = LoopTfLimits::default();
    let band = (12.0, 40.0);
    let tf = LoopTf::from_noise(
        dof,
        &result,
        band,
        |f| model_open_loop(&model, &module, f),
        &limits,
    );
    let verdicts = tf.verdicts(20.0, &limits);
    print(&tf, &verdicts);
    assert!(tf.points.len() >= 10, "{} points", tf.points.len());
    for p in &tf.points {
        let c = p.coherence.unwrap();
        assert!(c > 0.99, "coherence {c} at {} Hz", p.frequency_hz);
        assert!(
            p.delta_db.abs() <= 1.0 && p.delta_phase_deg.abs() <= 5.0,
            "at {} Hz: Δ {} dB {}°",
            p.frequency_hz,
            p.delta_db,
            p.delta_phase_deg
        );
    }
    let m = tf.measured_margins.unwrap();
    assert!((m.ugf_hz / 20.0 - 1.0).abs() <= 0.10, "{m:?}");
    for id in ["ugf", "phase_margin", "model_magnitude", "model_phase"] {
        let v = verdicts
            .iter()
            .find(|v| v.id == format!("loop.tf.theta_y.{id}"))
            .unwrap();
        assert_ne!(v.outcome, Outcome::Fail, "{v:?}");
    }
    bench.stop().await;
}

#[tokio::test(start_paused = true)]
async fn a_loop_with_too_much_gain_measured_broken_has_a_negative_phase_margin_and_fails() {
    let dof = 2;
    let gain = 25.0;
    let (bench, mut rig, next) = locked("loop-tf-unstable", 51, 0.2).await;
    let mut wire = wire(&mut rig, next);
    // Open the θy loop first (the corrector's integrators hold, its output
    // fades out over 0.1 s), then give the corrector 25× its gain: closed, it
    // would run away.
    {
        let m = wire.servo.module_mut(dof);
        m.set_input(false);
        m.set_output(false).unwrap();
    }
    wire.run(2000, |_| Excitation::default(), |_, _| {})
        .await
        .unwrap();
    let design_gain = wire.servo.module(dof).target_gain();
    wire.servo
        .module_mut(dof)
        .ramp_gain(gain * design_gain, 0.0)
        .unwrap();
    let plan = SweptSinePlan {
        dof,
        frequencies_hz: vec![20.0, 100.0, 200.0, 260.0, 330.0, 420.0, 600.0],
        amplitude: Amplitude::Constant { value: 3e-6 },
        injection: Injection::ControlPointLoopBroken,
        settle_cycles: 3.0,
        integrate_cycles: 20.0,
        min_settle_samples: 1000,
        min_integrate_samples: 2000,
    };
    let points = measure_swept_sine(&mut wire, &plan).await.unwrap();
    assert_eq!(wire.stats.lost_periods, 0);
    // The other DOFs kept the beam: the servo is still running.
    assert!(wire.servo.state().is_running(), "{:?}", wire.servo.state());
    let model = loop_model(&Bench::virgo_lab(), dof).unwrap();
    let module = wire.servo.module(dof).clone();
    let limits = LoopTfLimits::default();
    let tf = LoopTf::from_swept_sine(
        dof,
        Method::LoopBroken,
        &points,
        |f| model_open_loop(&model, &module, f),
        &limits,
    );
    let verdicts = tf.verdicts(20.0, &limits);
    print(&tf, &verdicts);
    // Independent: the model with the same corrector is unstable too (its GM
    // at the nominal gain is 24 dB < 20·log10 25 = 28 dB).
    assert!(tf.model_margins.unwrap().phase_margin_deg < 0.0);
    let m = tf.measured_margins.unwrap();
    assert!(m.phase_margin_deg < 0.0, "{m:?}");
    for p in &tf.points {
        assert!(
            p.delta_db.abs() <= 1.0 && p.delta_phase_deg.abs() <= 5.0,
            "at {} Hz: Δ {} dB {}°",
            p.frequency_hz,
            p.delta_db,
            p.delta_phase_deg
        );
    }
    let pm = verdicts
        .iter()
        .find(|v| v.id == "loop.tf.theta_y.phase_margin")
        .unwrap();
    assert_eq!(pm.outcome, Outcome::Fail);
    assert_eq!(
        bpc_harness::verdict::overall(&verdicts),
        Outcome::Fail,
        "{verdicts:#?}"
    );
    bench.stop().await;
}
