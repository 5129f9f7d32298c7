//! The plant as a whole: determinism, actuation geometry, sensing decoupling and
//! the jitter levels the bench file promises.

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};

use bpc_sim::bench::Bench;
use bpc_sim::plant::jitter::Jitter;
use bpc_sim::plant::random::Noise;
use bpc_sim::plant::{Plant, PlantFaults};
use bpc_sim::theory::Theory;

/// The paper's bench with the jitter, piezo hysteresis and creep, and the
/// electronic noise switched off, so a response to a known input can be read
/// directly (shot noise remains).
fn quiet_bench() -> Bench {
    let mut b = Bench::virgo_lab();
    let p = b.plant.as_mut().unwrap();
    p.jitter.silence();
    for axis in [&mut p.pzt1.x, &mut p.pzt1.y, &mut p.pzt2.x, &mut p.pzt2.y] {
        axis.hysteresis_weight = 0.0;
        axis.creep_fraction = 0.0;
    }
    p.qpd_front_end.electronic_noise_v_per_rthz = 0.0;
    p.psd_front_end.electronic_noise_v_per_rthz = 0.0;
    b
}

fn stream_hash(seed: u64, n: usize) -> u64 {
    let mut plant = Plant::new(&Bench::virgo_lab(), seed).unwrap();
    let mut h = DefaultHasher::new();
    for i in 0..n {
        let v = 50.0 + (i % 100) as f64 * 0.01;
        let s = plant.step([v, 50.0, 50.0, v]);
        for x in s.nf_v.iter().chain(&s.ff_v).chain(&s.psd_v) {
            x.to_bits().hash(&mut h);
        }
    }
    h.finish()
}

#[test]
fn same_seed_gives_bit_identical_streams_and_different_seeds_differ() {
    assert_eq!(stream_hash(42, 5000), stream_hash(42, 5000));
    assert_ne!(stream_hash(42, 5000), stream_hash(43, 5000));
}

fn settle(plant: &mut Plant, volts: [f64; 4], n: usize) -> bpc_sim::plant::PlantSample {
    let mut last = *plant.step(volts);
    for _ in 1..n {
        last = *plant.step(volts);
    }
    last
}

#[test]
fn mirror_tilts_move_the_beam_as_the_geometry_says() {
    let b = quiet_bench();
    let cfg = b.plant.clone().unwrap();
    let mut plant = Plant::new(&b, 1).unwrap();
    let rest = settle(&mut plant, [50.0; 4], 5000);
    // +10 V on Pzt2 X: mirror tilt G2·10 V, beam tilt 2·G2·10 V, shift z2 times that.
    let s = settle(&mut plant, [50.0, 50.0, 60.0, 50.0], 5000);
    let alpha = cfg.pzt2.x.gain_rad_per_v * 10.0;
    let dtheta = s.beam.theta_y_rad - rest.beam.theta_y_rad;
    assert!((dtheta / (2.0 * alpha) - 1.0).abs() < 1e-9, "{dtheta}");
    let dx = s.beam.x_m - rest.beam.x_m;
    assert!((dx / (2.0 * alpha * 0.5) - dtheta / (2.0 * alpha)).abs() < 1e-9);
    assert_eq!(s.beam.y_m, rest.beam.y_m);
}

#[test]
fn equal_and_opposite_tilts_give_a_pure_shift_seen_only_by_the_near_field() {
    let b = quiet_bench();
    let cfg = b.plant.clone().unwrap();
    let mut plant = Plant::new(&b, 2).unwrap();
    // Voltages chosen so the two mirror tilts cancel: G1 ΔV1 = -G2 ΔV2.
    let dv2 = -4.0;
    let dv1 = -dv2 * cfg.pzt2.x.gain_rad_per_v / cfg.pzt1.x.gain_rad_per_v;
    let rest = settle(&mut plant, [50.0; 4], 3000);
    let s = settle(&mut plant, [50.0 + dv1, 50.0, 50.0 + dv2, 50.0], 3000);
    let alpha1 = cfg.pzt1.x.gain_rad_per_v * dv1;
    let dx = s.beam.x_m - rest.beam.x_m;
    // Paper §IV.B: a pure shift of 2 α l.
    assert!((dx / (2.0 * alpha1 * 1.392) - 1.0).abs() < 1e-9, "{dx}");
    assert!((s.beam.theta_y_rad - rest.beam.theta_y_rad).abs() < 1e-9 * (2.0 * alpha1));
}

fn normalised_h(v: [f64; 4]) -> f64 {
    let [s1, s2, s3, s4] = v;
    ((s1 + s2) - (s3 + s4)) / (s1 + s2 + s3 + s4)
}

fn mean_h(
    plant: &mut Plant,
    n: usize,
    f: impl Fn(&bpc_sim::plant::PlantSample) -> [f64; 4],
) -> f64 {
    mean_h_and_error(plant, n, f).0
}

/// The mean of the normalised horizontal signal over `n` samples and its standard error (the
/// samples' standard deviation over √n: shot and electronic noise are white).
fn mean_h_and_error(
    plant: &mut Plant,
    n: usize,
    f: impl Fn(&bpc_sim::plant::PlantSample) -> [f64; 4],
) -> (f64, f64) {
    let h: Vec<f64> = (0..n)
        .map(|_| normalised_h(f(plant.step([50.0; 4]))))
        .collect();
    let mean = h.iter().sum::<f64>() / n as f64;
    let var = h.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, (var / n as f64).sqrt())
}

#[test]
fn quadrant_signals_follow_the_exact_with_gap_gains() {
    let b = quiet_bench();
    let t = Theory::derive(&b);
    let mut plant = Plant::new(&b, 3).unwrap();
    settle(&mut plant, [50.0; 4], 100);
    let shift = 10e-6;
    let mut faults = PlantFaults::default();
    faults.beam_offset.x_m = shift;
    plant.set_faults(faults);
    let nf = mean_h(&mut plant, 2000, |s| s.nf_v);
    let (ff_from_shift, ff_se) = mean_h_and_error(&mut plant, 2000, |s| s.ff_v);
    // NF: gain × K sign (the image is inverted).
    let want = -t.s_nf_per_m.x.with_gap_sum * shift;
    assert!((nf / want - 1.0).abs() < 2e-3, "{nf} vs {want}");
    // FF sees its x-leak, the theory's signed FF_hor/x (the FF path's A element through the FF
    // slope), within the gains' linearisation accuracy (2e-3, above) and 5 standard errors of
    // the mean (the quadrant's noise).
    let leak = t.sensing_matrix.0[2][0] * shift;
    assert!(
        (ff_from_shift - leak).abs() < 2e-3 * leak.abs() + 5.0 * ff_se,
        "FF from a shift {ff_from_shift:e} ± {ff_se:e} vs the theory's leak {leak:e}"
    );

    let tilt = 1e-6;
    let mut faults = PlantFaults::default();
    faults.beam_offset.theta_y_rad = tilt;
    plant.set_faults(faults);
    let ff = mean_h(&mut plant, 2000, |s| s.ff_v);
    let (nf_from_tilt, nf_se) = mean_h_and_error(&mut plant, 2000, |s| s.nf_v);
    let want = t.s_ff_per_rad.x.with_gap_sum * tilt;
    assert!((ff / want - 1.0).abs() < 2e-3, "{ff} vs {want}");
    // NF sees its θ-leak, the theory's signed NF_hor/θy (zero: the NF lens images the
    // reference plane), likewise.
    let leak = t.sensing_matrix.0[0][2] * tilt;
    assert!(
        (nf_from_tilt - leak).abs() < 2e-3 * leak.abs() + 5.0 * nf_se,
        "NF from a tilt {nf_from_tilt:e} ± {nf_se:e} vs the theory's leak {leak:e}"
    );
}

#[test]
fn losing_the_beam_collapses_the_quadrant_sum() {
    let b = quiet_bench();
    let mut plant = Plant::new(&b, 4).unwrap();
    let lit: f64 = plant.step([50.0; 4]).nf_v.iter().sum();
    plant.set_faults(PlantFaults {
        qpd_power_factor: 0.0,
        ..PlantFaults::default()
    });
    let dark: f64 = plant.step([50.0; 4]).nf_v.iter().sum();
    assert!(lit > 1.0 && dark.abs() < 1e-9, "{lit} {dark}");
}

/// RMS of each jitter DOF `[x, y, θy, θx]` over `seconds` at 1 kHz (the spectra
/// are rate-independent below Nyquist).
fn jitter_rms(specs: &bpc_sim::plant::JitterSpecs, seconds: f64, seed: u64) -> [f64; 4] {
    let dt = 1e-3;
    let mut g = Jitter::new(specs, dt);
    let mut noise = Noise::new(seed);
    let n = (seconds / dt) as usize;
    let xs: Vec<[f64; 4]> = (0..n).map(|_| g.step(&mut noise)).collect();
    std::array::from_fn(|d| {
        let mean = xs.iter().map(|x| x[d]).sum::<f64>() / n as f64;
        (xs.iter().map(|x| (x[d] - mean).powi(2)).sum::<f64>() / n as f64).sqrt()
    })
}

#[test]
fn open_loop_jitter_clearly_violates_the_low_frequency_requirement() {
    let b = Bench::virgo_lab();
    let req = Theory::derive(&b).lf_requirement;
    let j = &b.plant.as_ref().unwrap().jitter;
    let rms_all = jitter_rms(j, 200.0, 11);
    for (spec, limit, what, rms) in [
        (&j.x, req.shift_m, "x", rms_all[0]),
        (&j.y, req.shift_m, "y", rms_all[1]),
        (&j.theta_y, req.tilt_rad, "theta_y", rms_all[2]),
        (&j.theta_x, req.tilt_rad, "theta_x", rms_all[3]),
    ] {
        assert!(
            rms > 2.0 * limit,
            "{what}: open-loop RMS {rms} vs requirement {limit}"
        );
        // But the part a loop cannot touch (above 10 Hz) is far below it.
        let high: f64 = (0..2000)
            .map(|i| {
                let f = 10.0 + i as f64 * 2.5;
                spec.asd(f).powi(2) * 2.5
            })
            .sum::<f64>()
            .sqrt();
        assert!(high < 0.1 * limit, "{what}: in-band RMS {high}");
    }
}

#[test]
fn driving_matrix_inverts_the_two_mirror_geometry() {
    let act = Bench::virgo_lab().plant.unwrap().actuators;
    let d = act.driving_matrix().unwrap();
    // A pure shift needs equal and opposite tilts (paper §IV.B): α1 = -α2 = x / (2 l).
    let (a1, a2) = (d.a * 1e-6, d.c * 1e-6);
    assert!((a1 - 1e-6 / (2.0 * 1.392)).abs() < 1e-18 && (a1 + a2).abs() < 1e-18);
    // A pure tilt θ at the reference plane: the beam must leave Pzt1 undeflected
    // in position at the plane, so α1 (l + z2) + α2 z2 = 0 and α1 + α2 = θ/2.
    let (t1, t2) = (d.b * 1e-6, d.d * 1e-6);
    assert!((t1 * (1.392 + 0.5) + t2 * 0.5).abs() < 1e-18);
    assert!((t1 + t2 - 0.5e-6).abs() < 1e-18);
    let same = bpc_sim::plant::Actuators {
        pzt_separation_m: 0.0,
        ..act
    };
    assert!(same.driving_matrix().is_none());
}
