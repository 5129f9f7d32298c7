//! What a seed produces, pinned across versions: a hash of the first second of
//! the default bench's sample stream (every field of every `PlantSample`: the
//! beam, the jitter, the mirror tilts and the NF, FF and PSD segment voltages,
//! bit for bit) for a few seeds and drives, against a golden file.
//!
//! Determinism inside one process is tested elsewhere; this catches a change
//! that alters the data of a seed — a new random draw, a reordered filter, a
//! different rounding — which must then be seen and acknowledged in the same
//! commit: rerun with `UPDATE_EXPECT=1 cargo test -p bpc-sim --test
//! stream_golden` and commit the new `tests/golden/virgo-lab-stream.txt`,
//! saying why the stream changed. (The hash covers `f64` bit patterns, so it
//! also pins the platform's `exp`/`sin`; a port to another maths library
//! re-records it.)

use bpc_sim::bench::Bench;
use bpc_sim::plant::{Plant, PlantSample};

/// FNV-1a over 64-bit words.
struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    }

    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.word(x.to_bits());
        }
    }
}

fn hash_sample(h: &mut Fnv, s: &PlantSample) {
    h.word(s.index);
    for b in [&s.beam, &s.jitter] {
        h.f64s(&[b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad]);
    }
    h.f64s(&s.mirror_tilt_rad);
    h.f64s(&s.nf_v);
    h.f64s(&s.ff_v);
    h.f64s(&s.psd_v);
}

/// One line per case: the seed, the drive, the hash of 10 000 samples (1 s), and
/// the last sample's beam (so a diff shows how far it moved, not only that it did).
fn stream_report() -> String {
    let bench = Bench::virgo_lab();
    let mut out = String::new();
    for (seed, drive) in [(1u64, "rest"), (21, "rest"), (21, "sine")] {
        let mut plant = Plant::new(&bench, seed).unwrap();
        let cfg = plant.config().clone();
        let zero = [cfg.pzt1.x, cfg.pzt1.y, cfg.pzt2.x, cfg.pzt2.y].map(|a| a.v_zero);
        let mut h = Fnv::new();
        let mut last = None;
        for n in 0..10_000u64 {
            let mut v = zero;
            if drive == "sine" {
                // 13.7 Hz, 2 V on Pzt2 x: the hysteresis and the resonances are in the stream.
                v[2] += 2.0 * (std::f64::consts::TAU * 13.7 * n as f64 / cfg.rate_hz).sin();
            }
            let s = plant.step(v);
            hash_sample(&mut h, s);
            last = Some(s.beam);
        }
        let b = last.unwrap();
        out.push_str(&format!(
            "seed {seed:>2} {drive:<4} hash {:016x} last beam x {:+.6e} m y {:+.6e} m θy {:+.6e} rad θx {:+.6e} rad\n",
            h.0, b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad
        ));
    }
    out
}

#[test]
fn the_default_benchs_stream_for_a_seed_is_pinned() {
    let report = stream_report();
    // Computing it twice gives the same (no hidden state between plants).
    assert_eq!(report, stream_report());
    expect_test::expect_file!["golden/virgo-lab-stream.txt"].assert_eq(&report);
}
