//! Cost of the plant's Gaussian deviates: `Noise::normal` one at a time in a serial
//! loop (how the plant consumes them) and `Noise::fill_normal` in bulk, each against
//! the named peer, `rand_distr::StandardNormal` over one `Xoshiro256PlusPlus`,
//! measured in the same run.
//!
//! Reproduce: `cargo bench -p bpc-sim --bench noise`

use std::hint::black_box;
use std::time::Instant;

use bpc_sim::plant::random::Noise;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Best of `runs` timings of `f`, in seconds.
fn best_of<F: FnMut() -> f64>(runs: usize, mut f: F) -> f64 {
    (0..runs).map(|_| f()).fold(f64::INFINITY, f64::min)
}

fn main() {
    let n = 20_000_000usize;
    let runs = 5;

    // Serial: one deviate per call, each folded into an xor of its bits (a float
    // sum would time the adder's 4-cycle latency instead of the generator, and a
    // `black_box` per deviate would force the generator's state through memory).
    let serial_s = best_of(runs, || {
        let mut noise = Noise::new(1);
        let t = Instant::now();
        let mut acc = 0u64;
        for _ in 0..n {
            acc ^= noise.normal().to_bits();
        }
        black_box(acc);
        t.elapsed().as_secs_f64()
    });
    let peer_serial_s = best_of(runs, || {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let t = Instant::now();
        let mut acc = 0u64;
        for _ in 0..n {
            let x: f64 = StandardNormal.sample(&mut rng);
            acc ^= x.to_bits();
        }
        black_box(acc);
        t.elapsed().as_secs_f64()
    });

    // Bulk: fill a 4096-deviate slice repeatedly.
    let mut buf = vec![0.0f64; 4096];
    let rounds = n / buf.len();
    let bulk_s = best_of(runs, || {
        let mut noise = Noise::new(1);
        let t = Instant::now();
        for _ in 0..rounds {
            noise.fill_normal(&mut buf);
            black_box(&mut buf);
        }
        t.elapsed().as_secs_f64()
    });
    let peer_bulk_s = best_of(runs, || {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let t = Instant::now();
        for _ in 0..rounds {
            for slot in buf.iter_mut() {
                *slot = StandardNormal.sample(&mut rng);
            }
            black_box(&mut buf);
        }
        t.elapsed().as_secs_f64()
    });

    let per = |s: f64, count: usize| s / count as f64 * 1e9;
    let bulk_n = rounds * buf.len();
    println!("Gaussian deviates, {n} per run (best of {runs})");
    println!(
        "  Noise::normal, serial loop:        {:6.2} ns/deviate   peer {:6.2} ns/deviate  (peer / ours = {:.2})",
        per(serial_s, n),
        per(peer_serial_s, n),
        peer_serial_s / serial_s
    );
    println!(
        "  Noise::fill_normal, 4096 at once:  {:6.2} ns/deviate   peer {:6.2} ns/deviate  (peer / ours = {:.2})",
        per(bulk_s, bulk_n),
        per(peer_bulk_s, bulk_n),
        peer_bulk_s / bulk_s
    );
    println!("  peer: rand_distr::StandardNormal over rand_xoshiro::Xoshiro256PlusPlus");
    println!("  target: <= 1.2 ns/deviate");
    println!("  reproduce: cargo bench -p bpc-sim --bench noise");
}
