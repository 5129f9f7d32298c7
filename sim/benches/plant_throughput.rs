//! Throughput of the plant alone: every device's physics at 10 kHz with the exact
//! quadrant model (the two piezo mirrors, the input jitter, both quadrants with
//! their front ends, the PSD and the stage), against real time, and against
//! named peers measured in the same run: the per-sample work done the
//! straightforward way (34 `rand_distr` Gaussian deviates and both quadrants on
//! `libm`'s erf), and the plant's own noise and quadrant parts.
//!
//! The machine may be shared, so each figure is the best of many short runs
//! (the speed the code reaches when it has the core).
//!
//! Reproduce: `cargo bench -p bpc-sim --bench plant_throughput`

use std::hint::black_box;
use std::time::Instant;

use bpc_sim::bench::Bench;
use bpc_sim::optics::qpd::Spot;
use bpc_sim::plant::Plant;
use bpc_sim::plant::jitter::Jitter;
use bpc_sim::plant::random::Noise;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Samples per timed run.
const RUN: usize = 100_000;
/// Timed runs per figure; the best is kept.
const RUNS: usize = 30;

/// Best time per iteration over [`RUNS`] runs of [`RUN`] iterations, ns.
fn best_ns(mut f: impl FnMut(usize)) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..RUNS {
        let t = Instant::now();
        for i in 0..RUN {
            f(i);
        }
        best = best.min(t.elapsed().as_secs_f64() / RUN as f64 * 1e9);
    }
    best
}

fn main() {
    let bench = Bench::virgo_lab();
    let rate_hz = bench.plant.as_ref().expect("virgo-lab has a plant").rate_hz;

    let mut plant = Plant::new(&bench, 1).expect("virgo-lab has a plant");
    let plant_ns = best_ns(|i| {
        let v = 50.0 + (i & 63) as f64 * 1e-3;
        black_box(plant.step(black_box([v, 50.0, 50.0, v])));
    });

    let qpd = bench.qpd;
    let spots = |i: usize| {
        let x = (i & 1023) as f64 * 1e-8;
        (Spot::round(x, -x, 800e-6), Spot::round(-x, x, 692e-6))
    };
    let qpd_ns = best_ns(|i| {
        let (nf, ff) = spots(i);
        black_box(qpd.signals(black_box(nf)));
        black_box(qpd.signals(black_box(ff)));
    });
    let libm_qpd_ns = best_ns(|i| {
        let (nf, ff) = spots(i);
        black_box(qpd.signals_on_libm(black_box(nf)));
        black_box(qpd.signals_on_libm(black_box(ff)));
    });

    let config = bench.plant.as_ref().expect("virgo-lab has a plant");
    let drive = Jitter::new(&config.jitter, 1.0 / rate_hz).drive_deviates();
    let mut noise = Noise::new(2);
    let (mut gauss, mut white) = ([0.0; 16], vec![0.0; drive]);
    let noise_ns = best_ns(|_| {
        noise.fill_normal(&mut gauss);
        noise.fill_white(&mut white);
        black_box((&gauss, &white[..]));
    });
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
    let mut naive = [0.0; 34];
    let rand_distr_ns = best_ns(|_| {
        for x in &mut naive {
            *x = StandardNormal.sample(&mut rng);
        }
        black_box(&naive);
    });

    let realtime = 1e9 / rate_hz / plant_ns;
    let verdict = if realtime >= 1000.0 { "met" } else { "NOT met" };
    let peer_ns = rand_distr_ns + libm_qpd_ns;
    println!(
        "plant throughput, virgo-lab bench at {rate_hz} Hz (best of {RUNS} runs of {RUN} samples)"
    );
    println!("  full plant step:        {plant_ns:7.1} ns/sample = {realtime:6.0}x real time");
    println!("  target:                 >= 1000x real time on one core: {verdict}");
    println!(
        "  peer, the straightforward draws alone (34 rand_distr StandardNormal + both quadrants on libm erf):"
    );
    println!(
        "                          {peer_ns:7.1} ns/sample   (plant / peer = {:.2})",
        plant_ns / peer_ns
    );
    println!("  parts of the plant, same run:");
    println!(
        "    both quadrants, exact with gap:     {qpd_ns:6.1} ns  (libm peer {libm_qpd_ns:6.1} ns: {:.2}x faster)",
        libm_qpd_ns / qpd_ns
    );
    println!(
        "    one sample's noise (16 Gaussian + {drive} white): {noise_ns:6.1} ns  (rand_distr peer for 34 Gaussians {rand_distr_ns:6.1} ns: {:.2}x faster)",
        rand_distr_ns / noise_ns
    );
    println!("  reproduce: cargo bench -p bpc-sim --bench plant_throughput");
    // The table row of ci/bench.sh (format: daq/benches/peer/mod.rs).
    println!(
        "ROW\tplant step (all devices, exact quadrants, 10 kHz)\t{plant_ns:.1} ns/sample = {realtime:.0}× real time (best of {RUNS})\tthe straightforward draws alone (34 rand_distr Gaussians + both quadrants on libm): {peer_ns:.1} ns/sample\t{:.2}× (target ≥ 1000× real time: {verdict})\t- (no result to compare)\tci/bench.sh --only plant_throughput",
        peer_ns / plant_ns
    );
}
