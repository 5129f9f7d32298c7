//! Acceptance measurements of `bpc commission`: the estimators against closed forms,
//! the verdicts against synthetic beams with known answers, the detection-band check on the
//! default and the loud-jitter bench, the low-frequency accuracy over the wire (in-process
//! bus, paused clock, lockstep) judged on the truth tap, and the JUnit/JSON results.

mod bench_scenarios;

use std::path::{Path, PathBuf};

use bench_scenarios::{Rig, lockstep_bench, lockstep_rig, plan};
use bpc_daq::filter::{AnalogZpk, Cascade};
use bpc_daq::requirements::{Dof, Plane, Quantity, RequirementCurve};
use bpc_daq::servo::ServoState;
use bpc_daq::spectra::rms::{Band, band_rms};
use bpc_daq::spectra::{Detrend, WelchConfig, welch};
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};
use bpc_harness::closed_loop::run_lockstep;
use bpc_harness::measure::acceptance::{
    AcceptancePlan, JitterPlan, LowFrequencyPlan, SensingPlan, detection_band_jitter,
    low_frequency_accuracy, sensing_noise,
};
use bpc_harness::results::{StepTime, write_json, write_junit_file};
use bpc_harness::verdict::{Outcome, Verdict};
use bpc_sim::bench::Bench;
use bpc_sim::plant::Plant;
use bpc_sim::plant::random::Noise;
use bpc_sim::theory::Theory;
use bpc_sim::virtual_bench::{TruthSample, VirtualBench};
use num_complex::Complex64;
use tokio::sync::oneshot;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn imc_curves() -> Vec<RequirementCurve> {
    Dof::ALL
        .iter()
        .map(|d| {
            RequirementCurve::load(&repo().join(format!("fixtures/requirements/imc-{d}.csv")))
                .unwrap()
        })
        .collect()
}

/// White Gaussian noise of one-sided PSD `psd` (unit²/Hz) at `fs`: σ² = psd·fs/2.
fn white(noise: &mut Noise, n: usize, psd: f64, fs: f64) -> Vec<f64> {
    let sigma = (psd * fs / 2.0).sqrt();
    (0..n).map(|_| sigma * noise.normal()).collect()
}

fn verdict<'a>(vs: &'a [Verdict], id: &str) -> &'a Verdict {
    vs.iter()
        .find(|v| v.id == id)
        .unwrap_or_else(|| panic!("no verdict {id}"))
}

// ---------------------------------------------------------------------------------------------
// Closed forms.

/// White noise of one-sided PSD `P`: the expected power in `[0, 10 Hz)` from the Welch bins is
/// `P·(10 Hz − Δf/2)` (the DC bin of a one-sided density is not doubled, so it carries half a
/// bin), in `[2, 10) Hz` it is `P·8 Hz`. Estimator variance: `K` Hann segments at 50 % overlap
/// give a per-bin variance `P²·1.056/K` (Welch's overlap correlation c = 0.167); adjacent Hann
/// bins are correlated (amplitude −2/3, next 1/6), so a sum of `M` bins has a variance
/// `M·P²·1.056/K·(1 + 2·4/9 + 2/36)`. The tolerance on the RMS is 4 of its standard deviations
/// (half the relative one of the power).
#[test]
fn white_noise_cumulative_and_band_rms_equal_the_closed_form() {
    let fs = 100.0;
    let seconds = 400.0;
    let n = (fs * seconds) as usize;
    let psd = [4e-14, 9e-14, 1e-16, 2.5e-16]; // m²/Hz, m²/Hz, rad²/Hz, rad²/Hz
    let mut noise = Noise::new(7);
    let series: Vec<Vec<f64>> = psd.iter().map(|&p| white(&mut noise, n, p, fs)).collect();
    let s: [&[f64]; 4] = std::array::from_fn(|d| series[d].as_slice());
    let lf = LowFrequencyPlan::default();
    let report = low_frequency_accuracy(fs, s, None, None, &lf, 0.1).unwrap();
    let df = 1.0 / lf.segment_s;
    let k_segments = ((seconds - lf.segment_s) / (lf.segment_s / 2.0)).floor() + 1.0;
    let rel_sd_rms = |bins: f64| {
        0.5 * (bins * 1.056 / k_segments * (1.0 + 8.0 / 9.0 + 2.0 / 36.0)).sqrt() / bins
    };
    for dof in Dof::ALL {
        let t = report.trace("in_loop", dof).unwrap();
        let p = psd[dof.index()];
        let total = (p * (10.0 - df / 2.0)).sqrt();
        let tol = 4.0 * rel_sd_rms(10.0 / df);
        let got = t.cumulative_rms[0];
        assert!(
            (got / total - 1.0).abs() < tol,
            "{dof}: RMS below 10 Hz {got:e}, closed form {total:e}, tolerance {tol}"
        );
        // The verdict's measured value is that RMS.
        assert_eq!(
            verdict(&report.verdicts, &format!("accept.lf.{dof}")).measured,
            got
        );
        // From 2 Hz up (cumulative from 10 Hz down).
        let k = t
            .frequency_hz
            .iter()
            .position(|&f| f >= 2.0 - 1e-9)
            .unwrap();
        let band = (p * 8.0).sqrt();
        let tol8 = 4.0 * rel_sd_rms(8.0 / df);
        assert!(
            (t.cumulative_rms[k] / band - 1.0).abs() < tol8,
            "{dof}: RMS 2–10 Hz {:e} vs {band:e}",
            t.cumulative_rms[k]
        );
        // band_rms on an independent Welch of the same series agrees with the trace.
        let w = welch(
            s[dof.index()],
            WelchConfig::new(fs, (lf.segment_s * fs) as usize).detrend(Detrend::None),
        )
        .unwrap();
        let b = band_rms(&w, Band::new(2.0, 10.0).unwrap()).unwrap();
        assert!((b / t.cumulative_rms[k] - 1.0).abs() < 1e-12);
        assert!((b / band - 1.0).abs() < tol8);
    }
}

/// For white Gaussian noise each bin of one segment's periodogram (k ≠ 0, Nyquist) is
/// `P·χ²₂/2`: exponential with mean `P`, so the 95 % level is `−ln 0.05 · P ≈ 2.996 P`. The
/// quantile of `n` exponential values has a standard deviation `√(p(1−p)/n)/(1−p) · P`
/// (≈ 4.36 P/√n), here ≈ 0.22 P per bin with n = 399 segments; averaged over 489 bins
/// (correlated in pairs by the Hann window, factor ≈ 1.94) it is ≈ 0.5 %: 2 % is 4 of them.
#[test]
fn the_95_percent_spectrum_of_white_noise_is_minus_ln_0_05_times_its_psd() {
    let fs = 1000.0;
    let n = (200.0 * fs) as usize;
    let p = 1e-18; // rad²/Hz or m²/Hz: the check is a ratio
    let mut noise = Noise::new(11);
    let series: Vec<Vec<f64>> = (0..4).map(|_| white(&mut noise, n, p, fs)).collect();
    let s: [&[f64]; 4] = std::array::from_fn(|d| series[d].as_slice());
    // A flat curve far above the noise, 10 Hz … 10 kHz.
    let curves: Vec<RequirementCurve> = Dof::ALL
        .iter()
        .map(|&d| {
            RequirementCurve::new(
                d,
                Quantity::Asd,
                Plane::ImcInput,
                "flat test curve",
                vec![(10.0, 1e-6), (10_000.0, 1e-6)],
                "flat.csv",
            )
            .unwrap()
        })
        .collect();
    let jp = JitterPlan {
        sub_bands_hz: vec![],
        ..JitterPlan::default()
    };
    let report = detection_band_jitter(fs, s, &curves, &jp, 0.1).unwrap();
    let want = -(0.05f64).ln();
    for dof in Dof::ALL {
        let t = report.trace("percentile", dof).unwrap();
        // 10 Hz … 500 Hz; the Nyquist bin (500 Hz) is χ²₁, leave it out.
        let bins: Vec<f64> = t
            .frequency_hz
            .iter()
            .zip(&t.asd)
            .filter(|(f, _)| **f < 499.0)
            .map(|(_, a)| a * a / p)
            .collect();
        assert_eq!(bins.len(), 489);
        let mean = bins.iter().sum::<f64>() / bins.len() as f64;
        assert!(
            (mean / want - 1.0).abs() < 0.02,
            "{dof}: 95 % level {mean} × PSD, want {want}"
        );
        let v = verdict(&report.verdicts, &format!("accept.jitter.{dof}"));
        assert_eq!(v.outcome, Outcome::Pass);
        assert_eq!(v.worst_at.band_hz, Some((10.0, 500.0)));
    }
}

// ---------------------------------------------------------------------------------------------
// The verdicts judge the true beam.

/// A beam that wanders (0.2 Hz, 10 µm and 1 µrad amplitude: RMS A/√2) while the in-loop error
/// is a quiet white noise: the in-loop diagnostic passes, the crew's verdict (true beam) fails,
/// and its measured RMS is A/√2 (the sine sits on a bin; Hann leakage stays below 10 Hz).
/// Without the truth, an out-of-loop witness seeing the wander fails the tilts too.
#[test]
fn an_in_loop_error_that_looks_good_while_the_beam_wanders_fails() {
    let fs = 200.0;
    let n = (40.0 * fs) as usize;
    let mut noise = Noise::new(3);
    let quiet: Vec<Vec<f64>> = [1e-16, 1e-16, 1e-18, 1e-18]
        .iter()
        .map(|&p| white(&mut noise, n, p, fs))
        .collect();
    let amp = [10e-6, 10e-6, 1e-6, 1e-6];
    let wander: Vec<Vec<f64>> = amp
        .iter()
        .map(|&a| {
            (0..n)
                .map(|i| a * (2.0 * std::f64::consts::PI * 0.2 * i as f64 / fs).sin())
                .collect()
        })
        .collect();
    let q: [&[f64]; 4] = std::array::from_fn(|d| quiet[d].as_slice());
    let w: [&[f64]; 4] = std::array::from_fn(|d| wander[d].as_slice());
    let lf = LowFrequencyPlan::default();
    let r = low_frequency_accuracy(fs, q, Some(w), None, &lf, 0.1).unwrap();
    for dof in Dof::ALL {
        let crew = verdict(&r.verdicts, &format!("accept.lf.{dof}"));
        let inl = verdict(&r.verdicts, &format!("accept.lf.in_loop.{dof}"));
        assert_eq!(inl.outcome, Outcome::Pass, "{inl:?}");
        assert_eq!(crew.outcome, Outcome::Fail, "{crew:?}");
        assert!(crew.description.contains("true beam"));
        let want = amp[dof.index()] / 2f64.sqrt();
        assert!(
            (crew.measured / want - 1.0).abs() < 0.01,
            "{crew:?} vs {want:e}"
        );
    }
    // No truth, but the PSD saw the tilt wander.
    let r = low_frequency_accuracy(fs, q, None, Some([w[2], w[3]]), &lf, 0.1).unwrap();
    for dof in [Dof::ThetaY, Dof::ThetaX] {
        assert_eq!(
            verdict(&r.verdicts, &format!("accept.lf.{dof}")).outcome,
            Outcome::Fail
        );
        assert_eq!(
            verdict(&r.verdicts, &format!("accept.lf.witness.{dof}")).outcome,
            Outcome::Fail
        );
    }
    // Shifts have no witness: the crew's verdict is the in-loop one, and says so.
    let x = verdict(&r.verdicts, "accept.lf.x");
    assert_eq!(x.outcome, Outcome::Pass);
    assert!(x.description.contains("in-loop error only"));
}

// ---------------------------------------------------------------------------------------------
// Sensing noise.

/// Two sensors of one tilt: `a = s + n_a`, `b = g·s + n_b`, white PSDs `S ≫ N_a, N_b`. The
/// incoherent residual `P_a(1 − γ²)` is exactly `(g²S·N_a + S·N_b + N_a·N_b)/(g²S + N_b)`. Its
/// per-bin estimate scatters by ≈ 1/√n (n = 199 averages: 7 % in power, 3.5 % in ASD), so the
/// median over the band is within 5 % of the closed form, and the worst bin (the verdict) lies
/// above it by up to ≈ 3.5 standard deviations of 990 bins (≤ 20 % allowed).
#[test]
fn the_incoherent_residual_bounds_the_sum_of_both_sensing_noises() {
    let fs = 2000.0;
    let n = (100.0 * fs) as usize;
    let g = 1.1;
    let s_psd = (10e-9f64).powi(2);
    let mut noise = Noise::new(5);
    let sp = SensingPlan::default();
    for (na, nb, outcome) in [
        (0.3e-9, 0.4e-9, Outcome::Pass),
        (1.2e-9, 0.4e-9, Outcome::Fail),
    ] {
        let (na2, nb2): (f64, f64) = (na * na, nb * nb);
        let common: Vec<Vec<f64>> = (0..2).map(|_| white(&mut noise, n, s_psd, fs)).collect();
        let a: Vec<Vec<f64>> = common
            .iter()
            .map(|c| {
                let e = white(&mut noise, n, na2, fs);
                c.iter().zip(e).map(|(s, e)| s + e).collect()
            })
            .collect();
        let b: Vec<Vec<f64>> = common
            .iter()
            .map(|c| {
                let e = white(&mut noise, n, nb2, fs);
                c.iter().zip(e).map(|(s, e)| g * s + e).collect()
            })
            .collect();
        let r = sensing_noise(fs, [&a[0], &a[1]], [&b[0], &b[1]], &sp, 0.1).unwrap();
        let exact =
            ((g * g * s_psd * na2 + s_psd * nb2 + na2 * nb2) / (g * g * s_psd + nb2)).sqrt();
        for dof in [Dof::ThetaY, Dof::ThetaX] {
            let t = r.trace("residual", dof).unwrap();
            let mut v = t.asd.clone();
            v.sort_by(f64::total_cmp);
            let median = v[v.len() / 2];
            assert!(
                (median / exact - 1.0).abs() < 0.05,
                "{dof}: median {median:e} vs {exact:e}"
            );
            let vd = verdict(&r.verdicts, &format!("accept.sensing.{dof}"));
            assert!(
                vd.measured >= exact && vd.measured < 1.2 * exact,
                "{dof}: worst {:e} vs {exact:e}",
                vd.measured
            );
            assert_eq!(vd.outcome, outcome, "{vd:?}");
            assert_eq!(vd.worst_at.band_hz, Some((10.0, 1000.0)));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Detection-band jitter on the virtual bench's plant (open loop: the piezos held at mid-range).

const JITTER_SECONDS: f64 = 20.0;

fn open_loop_beam(bench: &Bench, seed: u64, seconds: f64) -> [Vec<f64>; 4] {
    let mut plant = Plant::new(bench, seed).unwrap();
    let fs = plant.config().rate_hz;
    let v0 = [
        plant.config().pzt1.x.v_zero,
        plant.config().pzt1.y.v_zero,
        plant.config().pzt2.x.v_zero,
        plant.config().pzt2.y.v_zero,
    ];
    let n = (seconds * fs) as usize;
    let mut out: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(n));
    for _ in 0..n {
        let b = plant.step(v0).beam;
        for (o, v) in out
            .iter_mut()
            .zip([b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad])
        {
            o.push(v);
        }
    }
    out
}

fn jitter_report(bench: &Bench) -> Vec<Verdict> {
    let beam = open_loop_beam(bench, 21, JITTER_SECONDS);
    let s: [&[f64]; 4] = std::array::from_fn(|d| beam[d].as_slice());
    let plan = AcceptancePlan::default();
    detection_band_jitter(10_000.0, s, &imc_curves(), &plan.jitter, plan.marginal)
        .unwrap()
        .verdicts
}

fn print(vs: &[Verdict]) {
    for v in vs {
        println!(
            "{:32} {:8} ratio {:9.3} at {:?} Hz, band {:?}",
            v.id,
            v.outcome.name(),
            v.ratio,
            v.worst_at.frequency_hz,
            v.worst_at.band_hz
        );
    }
}

#[test]
fn detection_band_jitter_of_the_default_and_the_loud_bench() {
    let default = jitter_report(&Bench::virgo_lab());
    println!("default bench, open loop, {JITTER_SECONDS} s:");
    print(&default);
    let loud_bench =
        Bench::load(&repo().join("fixtures/benches/virgo-lab-loud-jitter.toml")).unwrap();
    let loud = jitter_report(&loud_bench);
    println!("loud-jitter bench:");
    print(&loud);
    // The default bench passes every detection-band verdict, none of them marginal (its bench
    // file's design constraint: the open-loop 95 % spectra stay below the IMC-input curves)...
    let judged: Vec<&Verdict> = default
        .iter()
        .filter(|v| v.id.starts_with("accept.jitter."))
        .collect();
    assert_eq!(
        judged.len(),
        16,
        "four DOFs, the whole band and three decades each"
    );
    for v in judged {
        assert_eq!(v.outcome, Outcome::Pass, "{v:?}");
    }
    let id = "accept.jitter.theta_y.100-1000hz";
    // ... the loud bench's raised 143 Hz resonance fails it, and the verdict says where.
    let v = verdict(&loud, id);
    assert_eq!(v.outcome, Outcome::Fail, "{v:?}");
    assert_eq!(v.worst_at.dof.as_deref(), Some("theta_y"));
    let f = v.worst_at.frequency_hz.unwrap();
    assert!((f - 143.0).abs() <= 3.0, "worst at {f} Hz");
    assert_eq!(v.worst_at.band_hz, Some((100.0, 1000.0)));
    // Nothing else changed: the other DOFs' verdicts are identical (same seed, same jitter).
    for (a, b) in default.iter().zip(&loud) {
        if !a.id.contains("theta_y") {
            assert_eq!(a, b);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Over the wire: the lockstep loop on the in-process bus, judged on the truth tap.

const FS: f64 = 10_000.0;

fn bus(name: &'static str) -> impl FnMut() -> AnyCanBus {
    move || AnyCanBus::Loopback(LoopbackSocket::open(name, &OpenOptions::fd()))
}

struct WireRun {
    in_loop: [Vec<f64>; 4],
    truth: [Vec<f64>; 4],
    state: ServoState,
    dropped: u64,
}

/// Lockstep loop on the default bench: `settle` periods, then `record` periods with the servo's
/// in-loop error and the truth tap recorded over the same samples (aligned by index).
async fn wire_run(
    name: &'static str,
    seed: u64,
    engage: bool,
    settle: u64,
    record: u64,
) -> WireRun {
    let mut open = bus(name);
    let bench = lockstep_bench(open(), seed);
    let Rig {
        mut nf,
        mut ff,
        mut dac,
        mut servo,
    } = lockstep_rig(&mut open).await;
    if engage {
        servo.engage().unwrap();
    }
    run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(1, settle),
        |_, _| {},
    )
    .await
    .unwrap();
    // Start the tap, and wait until the bench has done it (before the next SYNC).
    let (ack, acked) = oneshot::channel();
    let cap = record as usize;
    bench
        .ctl
        .send(Box::new(move |b: &mut VirtualBench| {
            b.record_truth(cap);
            ack.send(()).unwrap();
            Vec::new()
        }))
        .await
        .unwrap();
    acked.await.unwrap();
    let mut in_loop: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(cap));
    let mut index = Vec::with_capacity(cap);
    run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(settle + 1, record),
        |n, s| {
            index.push(n);
            for (v, e) in in_loop.iter_mut().zip(s.test_points().error) {
                v.push(e);
            }
        },
    )
    .await
    .unwrap();
    let (tx, rx) = oneshot::channel::<(Vec<TruthSample>, u64)>();
    bench
        .ctl
        .send(Box::new(move |b: &mut VirtualBench| {
            tx.send((b.take_truth(), b.truth_dropped())).unwrap();
            Vec::new()
        }))
        .await
        .unwrap();
    let (samples, dropped) = rx.await.unwrap();
    let state = servo.state();
    bench.stop().await;
    // The tap and the loop saw the same plant samples.
    assert_eq!(
        samples.iter().map(|s| s.index).collect::<Vec<_>>(),
        index,
        "truth and in-loop error are aligned by sample index"
    );
    let truth = std::array::from_fn(|d| samples.iter().map(|s| s.beam[d]).collect());
    WireRun {
        in_loop,
        truth,
        state,
        dropped,
    }
}

/// `lowpass 10 Hz` (2nd-order Butterworth, unit DC gain), as in `daq/tests/servo_closed_loop.rs`.
fn low_pass_10hz() -> Cascade {
    let r = 10.0 / 2f64.sqrt();
    AnalogZpk::from_hz(
        &[],
        &[Complex64::new(-r, r), Complex64::new(-r, -r)],
        (2.0 * std::f64::consts::PI * 10.0).powi(2),
    )
    .unwrap()
    .bilinear(FS, None)
    .unwrap()
    .to_sos()
    .unwrap()
    .cascade()
    .unwrap()
}

/// RMS about zero of the 10 Hz low-passed series, after `skip` samples of filter settling.
fn low_passed_rms(x: &[f64], skip: usize) -> f64 {
    let mut lp = low_pass_10hz();
    let mut sum = 0.0;
    for (k, &v) in x.iter().enumerate() {
        let y = lp.process(v);
        if k >= skip {
            sum += y * y;
        }
    }
    (sum / (x.len() - skip) as f64).sqrt()
}

/// Settle 5 s (lock, then the 1 Hz shift loops), record 15 s in 5 s segments (0.2 Hz bins,
/// five segments with the overlap): debug-build test time, ~20 s per run.
const SETTLE: u64 = 50_000;
const RECORD: u64 = 150_000;
const SEED: u64 = 2026;

fn lf_plan() -> LowFrequencyPlan {
    let req = Theory::derive(&Bench::virgo_lab()).lf_requirement;
    LowFrequencyPlan {
        shift_limit_m: req.shift_m,
        tilt_limit_rad: req.tilt_rad,
        segment_s: 5.0,
        ..LowFrequencyPlan::default()
    }
}

#[tokio::test(start_paused = true)]
async fn the_locked_loop_meets_the_low_frequency_budget_on_the_true_beam() {
    let run = wire_run("accept-lf-closed", SEED, true, SETTLE, RECORD).await;
    assert_eq!(run.state, ServoState::Locked);
    assert_eq!(run.dropped, 0);
    let il: [&[f64]; 4] = std::array::from_fn(|d| run.in_loop[d].as_slice());
    let tr: [&[f64]; 4] = std::array::from_fn(|d| run.truth[d].as_slice());
    let plan = lf_plan();
    let r = low_frequency_accuracy(FS, il, Some(tr), None, &plan, 0.1).unwrap();
    for dof in Dof::ALL {
        let crew = verdict(&r.verdicts, &format!("accept.lf.{dof}"));
        let inl = verdict(&r.verdicts, &format!("accept.lf.in_loop.{dof}"));
        // Independent: the truth tap low-passed at 10 Hz in the time domain.
        let lp = low_passed_rms(tr[dof.index()], FS as usize / 2);
        println!(
            "{dof}: true beam {:.3e}, in-loop {:.3e}, 10 Hz low-passed truth {lp:.3e}, budget {:.3e} {}",
            crew.measured,
            inl.measured,
            plan.limit(dof),
            crew.unit
        );
        assert_eq!(crew.outcome, Outcome::Pass, "{crew:?}");
        assert_eq!(inl.outcome, Outcome::Pass, "{inl:?}");
        assert!(
            (crew.measured / lp - 1.0).abs() < LP_TOLERANCE,
            "{dof}: spectral {:e} vs low-passed {lp:e}",
            crew.measured
        );
    }
}

/// Both estimates use the same samples; they differ by (i) the weighting in frequency: the
/// spectral RMS takes all of `[0, 10 Hz)` and nothing above, the 2nd-order Butterworth passes
/// `1/(1 + (f/10 Hz)⁴)` of the power (half at 10 Hz, 6 % at 20 Hz), and (ii) the weighting in
/// time: Hann-windowed 5 s segments at 50 % overlap weight the record's first and last 2.5 s
/// less than a plain time average does, which matters for a residual dominated by the 1 Hz
/// shift loops (few independent samples in 15 s). Measured on this seed: within 5 % (x) closed
/// loop, 13 % (y) open loop; 10 % is allowed closed loop.
const LP_TOLERANCE: f64 = 0.10;

#[tokio::test(start_paused = true)]
async fn with_the_servo_off_the_true_beam_fails_the_low_frequency_budget() {
    let run = wire_run("accept-lf-open", SEED, false, SETTLE, RECORD).await;
    assert_eq!(run.state, ServoState::Off);
    let il: [&[f64]; 4] = std::array::from_fn(|d| run.in_loop[d].as_slice());
    let tr: [&[f64]; 4] = std::array::from_fn(|d| run.truth[d].as_slice());
    let plan = lf_plan();
    let r = low_frequency_accuracy(FS, il, Some(tr), None, &plan, 0.1).unwrap();
    for dof in Dof::ALL {
        let crew = verdict(&r.verdicts, &format!("accept.lf.{dof}"));
        let lp = low_passed_rms(tr[dof.index()], FS as usize / 2);
        println!(
            "{dof}: open loop true beam {:.3e}, 10 Hz low-passed {lp:.3e}, budget {:.3e}",
            crew.measured,
            plan.limit(dof)
        );
        assert_eq!(crew.outcome, Outcome::Fail, "{crew:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// Results files.

fn sample_verdicts() -> Vec<Verdict> {
    use bpc_harness::verdict::{Limit, Location};
    let at = |dof: &str, f: Option<f64>| Location {
        dof: Some(dof.to_string()),
        frequency_hz: f,
        band_hz: Some((0.0, 10.0)),
    };
    vec![
        Verdict::new(
            "accept.lf.x",
            "accept",
            "x: RMS <10 Hz & \"quotes\" <tags>",
            Limit::Below { max: 4.2e-6 },
            0.1,
            2.0e-6,
            "m",
            at("x", None),
        ),
        Verdict::new(
            "accept.lf.theta_y",
            "accept",
            "θy: RMS below 10 Hz",
            Limit::Below { max: 0.35e-6 },
            0.1,
            0.34e-6,
            "rad",
            at("theta_y", None),
        ),
        Verdict::new(
            "accept.jitter.theta_y",
            "accept",
            "θy: 95 % spectrum",
            Limit::BelowCurve {
                curve: "imc-theta_y.csv".into(),
                low_hz: 10.0,
                high_hz: 5000.0,
            },
            0.1,
            3.4,
            "1",
            at("theta_y", Some(143.0)),
        ),
        Verdict::new(
            "calibrate.psd.gain",
            "calibrate.psd",
            "PSD gain",
            Limit::Range { min: 0.9, max: 1.1 },
            0.1,
            1.0,
            "1",
            Location::default(),
        ),
    ]
}

#[test]
fn junit_results_validate_against_the_schema_and_json_carries_every_field() {
    let vs = sample_verdicts();
    let dir = std::env::temp_dir().join(format!("bpc-accept-results-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("results.xml");
    let times = [StepTime {
        step: "accept".into(),
        time_s: 12.5,
    }];
    write_junit_file(&vs, "bpc commission", &times, &path).unwrap();
    let xml = std::fs::read_to_string(&path).unwrap();
    assert!(xml.contains(r#"<testsuites name="bpc commission" tests="4" failures="1""#));
    assert!(xml.contains(r#"<testsuite name="accept" id="0" package="bpc commission" tests="3" failures="1" errors="0" skipped="0" time="12.500">"#));
    assert!(xml.contains(r#"<testcase classname="accept" name="accept.lf.theta_y" time="0.000">"#));
    assert!(xml.contains(r#"<property name="outcome" value="marginal"/>"#));
    assert_eq!(xml.matches("<failure ").count(), 1);
    assert!(xml.contains("&amp; &quot;quotes&quot; &lt;tags&gt;"));

    let schema = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/junit.xsd");
    match std::process::Command::new("xmllint")
        .arg("--noout")
        .arg("--schema")
        .arg(&schema)
        .arg(&path)
        .output()
    {
        Ok(out) => assert!(
            out.status.success(),
            "xmllint rejects the JUnit file:\n{}\n{xml}",
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "xmllint is missing on CI: install Debian's libxml2-utils"
            );
            eprintln!("xmllint not found (Debian: libxml2-utils): schema validation skipped");
        }
        Err(e) => panic!("xmllint: {e}"),
    }

    let mut json = Vec::new();
    write_json(&vs, "bpc commission", &times, &mut json).unwrap();
    let doc: serde_json::Value = serde_json::from_slice(&json).unwrap();
    assert_eq!(doc["schema"], "bpc-results/1");
    assert_eq!(doc["outcome"], "fail");
    assert_eq!(doc["counts"]["tests"], 4);
    assert_eq!(doc["counts"]["pass"], 2);
    assert_eq!(doc["counts"]["marginal"], 1);
    assert_eq!(doc["counts"]["fail"], 1);
    assert_eq!(doc["steps"][0]["step"], "accept");
    assert_eq!(doc["steps"][0]["time_s"], 12.5);
    assert_eq!(doc["steps"][1]["time_s"], 0.0);
    let j = &doc["verdicts"][2];
    assert_eq!(j["id"], "accept.jitter.theta_y");
    assert_eq!(j["limit"]["kind"], "below_curve");
    assert_eq!(j["limit"]["curve"], "imc-theta_y.csv");
    assert_eq!(j["worst_at"]["frequency_hz"], 143.0);
    assert_eq!(j["worst_at"]["band_hz"], serde_json::json!([0.0, 10.0]));
    assert_eq!(j["outcome"], "fail");
    // Round trip: the verdicts come back as they were.
    let back: Vec<Verdict> = serde_json::from_value(doc["verdicts"].clone()).unwrap();
    assert_eq!(back, vs);
    std::fs::remove_dir_all(&dir).ok();
}
