//! Cost of the plant's two noise sequences, each against a named peer measured in
//! the same run:
//!
//! - Gaussian deviates (`Noise::normal`, `fill_normal`, `normals`) against
//!   `rand_distr::StandardNormal` over one `rand_xoshiro::Xoshiro256PlusPlus`;
//! - the white drive (`Noise::fill_white`, `whites`) against `rand`'s
//!   `Uniform::new(-√3, √3)` over one `Xoshiro256PlusPlus` (the same distribution).
//!
//! Each is timed in bulk (4096 per call) and in the plant's pattern (16 Gaussians
//! and 18 white deviates per sample, by slice and by copy into a fixed buffer).
//! Best of several runs: the machine may be shared.
//!
//! Reproduce: `cargo bench -p bpc-sim --bench noise`

use std::hint::black_box;
use std::time::Instant;

use bpc_sim::plant::random::Noise;
use rand::SeedableRng;
use rand::distr::Uniform;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Deviates per timed run.
const N: usize = 8_000_000;
/// Timed runs per case; the best is reported.
const RUNS: usize = 7;

/// Best of [`RUNS`] timings of `run` (which produces [`N`] deviates), in ns per deviate.
fn ns_per<F: FnMut()>(mut run: F) -> f64 {
    (0..RUNS)
        .map(|_| {
            let t = Instant::now();
            run();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
        / N as f64
        * 1e9
}

/// The peer's loop, in bulk and per sample alike (it has no buffering).
fn peer_fill<D: Distribution<f64>>(rng: &mut Xoshiro256PlusPlus, out: &mut [f64], dist: &D) {
    for slot in out.iter_mut() {
        *slot = dist.sample(rng);
    }
}

fn row(what: &str, ours: f64, peer: f64) {
    println!(
        "  {what:<38} {ours:6.3} ns/deviate   peer {peer:6.3}   (peer / ours = {:5.2})",
        peer / ours
    );
}

fn main() {
    let mut noise = Noise::new(1);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let mut big = vec![0.0f64; 4096];
    let rounds = N / big.len();

    let normal = StandardNormal;
    let sqrt3 = 3f64.sqrt();
    let white = Uniform::new(-sqrt3, sqrt3).expect("a valid range");

    println!("Gaussian deviates, {N} per run (best of {RUNS})");
    // Serial: one deviate per call, folded into an xor of its bits (a float sum
    // would time the adder's latency, a `black_box` per deviate the state's trip
    // through memory).
    let ours = ns_per(|| {
        let mut acc = 0u64;
        for _ in 0..N {
            acc ^= noise.normal().to_bits();
        }
        black_box(acc);
    });
    let peer = ns_per(|| {
        let mut acc = 0u64;
        for _ in 0..N {
            let x: f64 = normal.sample(&mut rng);
            acc ^= x.to_bits();
        }
        black_box(acc);
    });
    row("Noise::normal, serial loop", ours, peer);
    let ours = ns_per(|| {
        for _ in 0..rounds {
            noise.fill_normal(&mut big);
            black_box(&mut big);
        }
    });
    let peer = ns_per(|| {
        for _ in 0..rounds {
            peer_fill(&mut rng, &mut big, &normal);
            black_box(&mut big);
        }
    });
    row("Noise::fill_normal, 4096 at once", ours, peer);
    let mut g = [0.0f64; 16];
    let peer_16 = ns_per(|| {
        for _ in 0..N / 16 {
            peer_fill(&mut rng, &mut g, &normal);
            black_box(&mut g);
        }
    });
    let ours = ns_per(|| {
        for _ in 0..N / 16 {
            black_box(noise.normals(16));
        }
    });
    row("Noise::normals(16) (plant, by slice)", ours, peer_16);
    let ours = ns_per(|| {
        for _ in 0..N / 16 {
            noise.fill_normal(black_box(&mut g));
            black_box(&mut g);
        }
    });
    row("Noise::fill_normal into [f64; 16]", ours, peer_16);

    println!("White drive (uniform, unit variance), {N} per run (best of {RUNS})");
    let ours = ns_per(|| {
        for _ in 0..rounds {
            noise.fill_white(&mut big);
            black_box(&mut big);
        }
    });
    let peer = ns_per(|| {
        for _ in 0..rounds {
            peer_fill(&mut rng, &mut big, &white);
            black_box(&mut big);
        }
    });
    row("Noise::fill_white, 4096 at once", ours, peer);
    let mut w = vec![0.0f64; 18];
    let n18 = N / 18;
    let scale = N as f64 / (18 * n18) as f64;
    let peer_18 = scale
        * ns_per(|| {
            for _ in 0..n18 {
                peer_fill(&mut rng, &mut w, &white);
                black_box(&mut w);
            }
        });
    let ours = scale
        * ns_per(|| {
            for _ in 0..n18 {
                black_box(noise.whites(18));
            }
        });
    row("Noise::whites(18) (plant, by slice)", ours, peer_18);
    let ours = scale
        * ns_per(|| {
            for _ in 0..n18 {
                noise.fill_white(black_box(&mut w));
                black_box(&mut w);
            }
        });
    row("Noise::fill_white into 18", ours, peer_18);
    println!("  peers: rand_distr::StandardNormal and rand::distr::Uniform(-√3, √3),");
    println!("         each over rand_xoshiro::Xoshiro256PlusPlus");
    println!("  reproduce: cargo bench -p bpc-sim --bench noise");
}
