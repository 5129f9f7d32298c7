//! Cost of one exact quadrant response (`Qpd::signals`, one spot) with the
//! table-driven error function, against its peer measured in the same run: the
//! same four-interval computation with `libm::erf`/`libm::erfc` (the model before
//! the table, written out below). Two workloads: the plant's (two spots near the
//! centre, as in `plant_throughput`) and a sweep over the whole detector (spots
//! near the edges and far off it, small and large radii: every branch).
//!
//! Reproduce: `cargo bench -p bpc-sim --bench erf`

use std::hint::black_box;
use std::time::Instant;

use bpc_sim::bench::Bench;
use bpc_sim::optics::qpd::{Qpd, QpdSignals, Spot};

/// Seconds for one pass of all of `spots` through `f`, `rounds` times.
fn run(spots: &[Spot], rounds: usize, f: &impl Fn(Spot) -> QpdSignals) -> f64 {
    let t = Instant::now();
    for _ in 0..rounds {
        for &s in spots {
            black_box(f(black_box(s)));
        }
    }
    t.elapsed().as_secs_f64()
}

fn report(name: &str, q: &Qpd, spots: &[Spot], rounds: usize) {
    let calls = (spots.len() * rounds) as f64;
    let fast = |s| q.signals(s);
    let peer = |s| q.signals_on_libm(s);
    // Warm both (the table is built on first use), then alternate short runs
    // (a few ms each) of the two and keep the best of each: on a busy machine the
    // best run is the one the other processes left alone, and alternating keeps
    // slow drifts from favouring either.
    run(spots, 1, &fast);
    run(spots, 1, &peer);
    let (mut fast_s, mut peer_s) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..25 {
        fast_s = fast_s.min(run(spots, rounds, &fast));
        peer_s = peer_s.min(run(spots, rounds, &peer));
    }
    let (fast_ns, peer_ns) = (fast_s / calls * 1e9, peer_s / calls * 1e9);
    println!("  {name}");
    println!("    Qpd::signals (table erf):          {fast_ns:6.2} ns/spot");
    println!(
        "    peer: same with libm erf/erfc:     {peer_ns:6.2} ns/spot  (peer / table = {:.2})",
        peer_ns / fast_ns
    );
}

/// The plant workload through `Qpd::signals_pair` (near and far field in one
/// call), against the same spots through two `Qpd::signals` calls.
fn report_pair(q: &Qpd, spots: &[Spot], rounds: usize) {
    let pairs: Vec<[Spot; 2]> = spots.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
    let run_pairs = |f: &dyn Fn([Spot; 2]) -> [QpdSignals; 2]| {
        let t = Instant::now();
        for _ in 0..rounds {
            for &p in &pairs {
                black_box(f(black_box(p)));
            }
        }
        t.elapsed().as_secs_f64()
    };
    let pair = |p: [Spot; 2]| q.signals_pair(p[0], p[1]);
    let single = |p: [Spot; 2]| [q.signals(p[0]), q.signals(p[1])];
    run_pairs(&pair);
    let (mut pair_s, mut single_s) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..25 {
        pair_s = pair_s.min(run_pairs(&pair));
        single_s = single_s.min(run_pairs(&single));
    }
    let spots = (2 * pairs.len() * rounds) as f64;
    let (pair_ns, single_ns) = (pair_s / spots * 1e9, single_s / spots * 1e9);
    println!("    Qpd::signals_pair (NF + FF at once): {pair_ns:6.2} ns/spot");
    println!(
        "    peer: two Qpd::signals per pair:     {single_ns:6.2} ns/spot  (peer / pair = {:.2})",
        single_ns / pair_ns
    );
}

fn main() {
    let q = Bench::virgo_lab().qpd;
    println!(
        "exact quadrant response, one spot per call (a = {} mm, 2b = {} um), best of 25 alternating runs",
        q.half_size_m * 1e3,
        2.0 * q.half_gap_m * 1e6
    );

    // The plant's workload: the two spots of plant_throughput.
    let plant: Vec<Spot> = (0..1024)
        .flat_map(|i| {
            let x = i as f64 * 1e-7;
            [Spot::round(x, -x, 800e-6), Spot::round(-x, x, 692e-6)]
        })
        .collect();
    report(
        "plant workload: near-centre spots, w = 800/692 um",
        &q,
        &plant,
        100,
    );
    report_pair(&q, &plant, 100);

    // A sweep: positions over ±1.5 detector half-sizes, radii 50 um .. 5 mm, in a
    // scrambled order (so branches are not predictable from one call to the next).
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let reach = 1.5 * q.half_size_m;
    let sweep: Vec<Spot> = (0..2048)
        .map(|_| Spot {
            x_m: reach * (2.0 * uniform() - 1.0),
            y_m: reach * (2.0 * uniform() - 1.0),
            wx_m: 50e-6 * 100f64.powf(uniform()),
            wy_m: 50e-6 * 100f64.powf(uniform()),
        })
        .collect();
    report(
        "sweep: anywhere on/off the detector, w = 50 um .. 5 mm",
        &q,
        &sweep,
        100,
    );

    println!(
        "  context: the plant evaluates two spots per sample within its 100 ns budget (plant_throughput)"
    );
    println!("  reproduce: cargo bench -p bpc-sim --bench erf");
}
