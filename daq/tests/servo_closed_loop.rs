//! Closed loop on the virtual bench (default bench, lockstep), issue 6 acceptance:
//! - the open-loop transfer function measured by injecting noise at the error point gives the
//!   loop model's UGFs (themselves the paper's 20 Hz tilt, 1 Hz shift within 2 %) within the
//!   estimate's own statistical error (3σ from the coherence and the averages) plus 1 % for what
//!   the model leaves out, with PM ≥ 40° and GM ≥ 6 dB;
//! - the closed-loop low-frequency RMS at the reference plane meets 4.2 µm / 0.35 µrad where the
//!   open loop (same seed, servo off) does not.
//!
//! The servo gets the theoretical control matrix (sum normalisation), the bench's driving matrix
//! and the true piezo gains, as a calibration would give them.

mod servo_common;

use std::f64::consts::PI;

use bpc_daq::filter::{AnalogZpk, Cascade};
use bpc_daq::servo::{DOF_NAMES, Excitation, ServoState, margins};
use bpc_daq::spectra::WelchConfig;
use bpc_daq::spectra::cross::CrossWelch;
use bpc_sim::bench::Bench;
use bpc_sim::plant::random::Noise;
use bpc_sim::theory::Theory;
use num_complex::Complex64;
use servo_common::{Loop, NOMINAL_UGF_HZ};

const FS: f64 = 10_000.0;
const SEED: u64 = 20_26;

/// Engage and wait for the lock, then let the shift loops (1 Hz) settle.
fn locked_loop(seed: u64) -> Loop {
    let mut l = Loop::new(seed);
    l.run(100);
    l.servo.engage().unwrap();
    let mut n = 0;
    while l.servo.state() != ServoState::Locked {
        l.run(1);
        n += 1;
        assert!(
            n < 5 * FS as usize,
            "no lock after 5 s: {:?}",
            l.servo.state()
        );
    }
    l.run(6 * FS as usize);
    assert_eq!(l.servo.state(), ServoState::Locked);
    l
}

/// A Butterworth-like band-pass `[low, high]` (1st-order high-pass, 2nd-order low-pass) with
/// unit gain in band, to shape white noise into an excitation.
fn band_pass(low_hz: f64, high_hz: f64) -> Cascade {
    let r = high_hz / 2f64.sqrt();
    let zpk = AnalogZpk::from_hz(
        &[Complex64::new(0.0, 0.0)],
        &[
            Complex64::new(-low_hz, 0.0),
            Complex64::new(-r, r),
            Complex64::new(-r, -r),
        ],
        (2.0 * PI * high_hz).powi(2),
    )
    .unwrap();
    zpk.bilinear(FS, None)
        .unwrap()
        .to_sos()
        .unwrap()
        .cascade()
        .unwrap()
}

/// `lowpass 10 Hz` (2nd-order Butterworth, unit DC gain): what "low frequency" means here.
fn low_pass_10hz() -> Cascade {
    let r = 10.0 / 2f64.sqrt();
    AnalogZpk::from_hz(
        &[],
        &[Complex64::new(-r, r), Complex64::new(-r, -r)],
        (2.0 * PI * 10.0).powi(2),
    )
    .unwrap()
    .bilinear(FS, None)
    .unwrap()
    .to_sos()
    .unwrap()
    .cascade()
    .unwrap()
}

#[test]
fn measured_open_loop_transfer_functions_give_the_paper_ugfs_and_margins() {
    let mut l = locked_loop(SEED);
    // Excitation per DOF: white noise shaped into a band around the loop's UGF, far above the
    // residual jitter there, small enough that the piezos stay in their hysteresis play band.
    // (x, y: 1e-5 m/√Hz over 0.2–60 Hz; θy, θx: 2e-7 rad/√Hz over 2–600 Hz.)
    let asd = [1e-5, 1e-5, 2e-7, 2e-7];
    let bands = [(0.2, 60.0), (0.2, 60.0), (2.0, 600.0), (2.0, 600.0)];
    let segment_s = [10.0, 10.0, 1.0, 1.0];
    let mut shapers: Vec<Cascade> = bands.iter().map(|&(a, b)| band_pass(a, b)).collect();
    let mut noise = Noise::new(SEED ^ 0xE1C);
    let cfg = |d: usize| {
        WelchConfig::new(FS, (segment_s[d] * FS) as usize)
            .signal_unit(bpc_sim::optics::sensing::Dof::ALL[d].unit())
    };
    let unit = |d: usize| bpc_sim::optics::sensing::Dof::ALL[d].unit();
    // Excitation → signal after the injection point, per DOF.
    let mut to_after: Vec<CrossWelch> = (0..4)
        .map(|d| CrossWelch::new(cfg(d), unit(d)).unwrap())
        .collect();

    let total = 60 * FS as usize;
    let chunk = 10_000;
    let mut exc_buf = vec![[0.0; 4]; chunk];
    let mut after = vec![[0.0; 4]; chunk];
    for _ in 0..total / chunk {
        for k in 0..chunk {
            let mut e = Excitation::default();
            for d in 0..4 {
                e.error[d] = asd[d] * (FS / 2.0).sqrt() * shapers[d].process(noise.normal());
            }
            l.step(&e);
            let tp = l.servo.test_points();
            exc_buf[k] = e.error;
            after[k] = tp.error_in;
            // The signal before the injection point is the one after it minus the excitation.
            assert_eq!(
                tp.error_in,
                std::array::from_fn(|d| tp.error[d] + e.error[d])
            );
        }
        for d in 0..4 {
            let col = |v: &[[f64; 4]]| v.iter().map(|r| r[d]).collect::<Vec<f64>>();
            to_after[d].push(&col(&exc_buf), &col(&after)).unwrap();
        }
    }
    assert_eq!(
        l.servo.state(),
        ServoState::Locked,
        "the excitation must not trip the loop"
    );

    for d in 0..4 {
        let name = DOF_NAMES[d];
        // With the excitation e as the reference: after = e/(1+L), before = after − e =
        // −L·e/(1+L), so L = −H(e→before)/H(e→after) = (1 − H(e→after))/H(e→after), unbiased
        // by the jitter (uncorrelated with e). (H1 of after→before directly would be biased by
        // the jitter's share of `after`.)
        let ha = to_after[d].transfer_function().unwrap();
        let coh = to_after[d].coherence().unwrap();
        let (lo, hi) = (bands[d].0 * 2.0, bands[d].1 * 0.8);
        let mut f = Vec::new();
        let mut ol = Vec::new();
        for i in 0..ha.frequency_hz.len() {
            let fi = ha.frequency_hz[i];
            if fi >= lo && fi <= hi && coh.value[i] > 0.5 {
                f.push(fi);
                let h = ha.value[i];
                ol.push((1.0 - h) / h);
            }
        }
        let m = margins(&f, &ol).unwrap_or_else(|| panic!("{name}: no unity-gain crossing"));
        // The model's prediction (corrector × loop model, as `servo_design.rs` checks it against
        // the paper's nominal UGF): the measurement must agree within its own statistical error.
        let model = model_margins(d);
        let sigma = ugf_relative_error(&f, &ol, &ha, &coh, to_after[d].averages(), m.ugf_hz);
        println!(
            "{name}: measured {m:?}, model {model:?}, UGF σ {:.2} %",
            100.0 * sigma
        );
        assert!(
            (model.ugf_hz / NOMINAL_UGF_HZ[d] - 1.0).abs() < 0.02,
            "{name}: model {model:?}"
        );
        let tol = 3.0 * sigma + MODEL_UGF_ACCURACY;
        assert!(
            (m.ugf_hz / model.ugf_hz - 1.0).abs() <= tol,
            "{name}: UGF {} Hz, model {} Hz ± {:.1} % (3σ of the estimate + {:.0} %)",
            m.ugf_hz,
            model.ugf_hz,
            100.0 * tol,
            100.0 * MODEL_UGF_ACCURACY
        );
        assert!(
            m.phase_margin_deg >= 40.0,
            "{name}: PM {}°",
            m.phase_margin_deg
        );
        let gm = m
            .gain_margin_db
            .unwrap_or_else(|| panic!("{name}: no phase crossover measured below {hi} Hz"));
        assert!(gm >= 6.0, "{name}: GM {gm} dB");
    }
}

/// What the loop model leaves out (the piezos' hysteresis taken as its small-signal gain, creep,
/// the quadrants' nonlinearity at the residual jitter), as a share of the UGF.
const MODEL_UGF_ACCURACY: f64 = 0.01;

/// Margins of the default corrector of DOF `d` on the loop model of the default bench.
fn model_margins(d: usize) -> bpc_daq::servo::Margins {
    let set = bpc_daq::servo::CorrectorSet::default_set();
    let mut module = set.dofs[d]
        .module(FS, set.switch_ramp_s, DOF_NAMES[d])
        .unwrap();
    module.ramp_gain(set.dofs[d].gain, 0.0).unwrap();
    let model = servo_common::loop_model(&Bench::virgo_lab(), d);
    let f: Vec<f64> = (0..6000)
        .map(|i| 10f64.powf(-2.0 + 5.69 * i as f64 / 6000.0))
        .filter(|&f| f < FS / 2.0)
        .collect();
    let l: Vec<Complex64> = f
        .iter()
        .map(|&f| module.response(f) * model.plant_response(f))
        .collect();
    margins(&f, &l).unwrap()
}

/// Relative standard error of a UGF measured as `L = (1 − H)/H` from the H1 estimate `H` with
/// coherence `γ²` over `n` averages: `σ(ln|H|) = √((1 − γ²)/(2 n γ²))` (Bendat & Piersol),
/// `σ(ln|L|) = σ(ln|H|) · |1 + 1/L|`, and the UGF moves by `σ(ln|L|)` over the local slope of
/// `ln|L|` against `ln f`. Taken at the two bins around the crossing (the worse one).
fn ugf_relative_error(
    f: &[f64],
    ol: &[Complex64],
    ha: &bpc_daq::spectra::cross::ComplexSpectrum,
    coh: &bpc_daq::spectra::Spectrum,
    averages: usize,
    ugf_hz: f64,
) -> f64 {
    let i = f
        .iter()
        .position(|&x| x >= ugf_hz)
        .expect("bins above the UGF")
        .max(1);
    let slope = (ol[i].norm().ln() - ol[i - 1].norm().ln()) / (f[i] / f[i - 1]).ln();
    let bin = |fi: f64| {
        ha.frequency_hz
            .iter()
            .position(|&x| x == fi)
            .expect("a selected bin")
    };
    [i - 1, i]
        .iter()
        .map(|&k| {
            let g2 = coh.value[bin(f[k])];
            let s_h = ((1.0 - g2) / (2.0 * averages as f64 * g2)).sqrt();
            s_h * (1.0 + 1.0 / ol[k]).norm() / slope.abs()
        })
        .fold(0.0, f64::max)
}

/// RMS about zero (the reference) of the 10 Hz low-passed beam, per DOF, over `seconds`.
fn low_frequency_rms(l: &mut Loop, seconds: f64) -> [f64; 4] {
    let mut lp: Vec<Cascade> = (0..4).map(|_| low_pass_10hz()).collect();
    // Let the low-pass settle on the signal first.
    let settle = FS as usize;
    let n = (seconds * FS) as usize;
    let mut sum = [0.0; 4];
    for k in 0..settle + n {
        let b = l.step(&Excitation::default()).beam;
        let v = [b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad];
        for d in 0..4 {
            let y = lp[d].process(v[d]);
            if k >= settle {
                sum[d] += y * y;
            }
        }
    }
    sum.map(|s| (s / n as f64).sqrt())
}

#[test]
fn closed_loop_meets_the_low_frequency_requirement_where_the_open_loop_does_not() {
    let req = Theory::derive(&Bench::virgo_lab()).lf_requirement;
    let limit = [req.shift_m, req.shift_m, req.tilt_rad, req.tilt_rad];
    assert!((req.shift_m - 4.2e-6).abs() < 0.1e-6 && (req.tilt_rad - 0.35e-6).abs() < 0.01e-6);

    let seconds = 30.0;
    let mut closed = locked_loop(SEED);
    let settled = closed.plant.index();
    let cl = low_frequency_rms(&mut closed, seconds);
    assert_eq!(closed.servo.state(), ServoState::Locked);

    // Open loop: same seed, servo never engaged, over the same samples of the jitter.
    let mut open = Loop::new(SEED);
    open.run((settled - open.plant.index()) as usize);
    let ol = low_frequency_rms(&mut open, seconds);
    assert_eq!(open.servo.state(), ServoState::Off);

    for d in 0..4 {
        println!(
            "{}: open loop {:.3e}, closed loop {:.3e}, requirement {:.3e} {}",
            DOF_NAMES[d],
            ol[d],
            cl[d],
            limit[d],
            bpc_sim::optics::sensing::Dof::ALL[d].unit()
        );
        assert!(
            cl[d] < limit[d],
            "{}: closed loop {} ≥ {}",
            DOF_NAMES[d],
            cl[d],
            limit[d]
        );
        assert!(
            ol[d] > limit[d],
            "{}: open loop {} already meets {}",
            DOF_NAMES[d],
            ol[d],
            limit[d]
        );
    }
}
