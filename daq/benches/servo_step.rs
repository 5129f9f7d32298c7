//! Servo step latency: ns per `Servo::step` (normalisation, control matrix, four filter modules,
//! driving matrix, rad→V, rails and slew, state machine, test points) against a named peer
//! measured in the same run: the bare biquad cascades of the same four corrector designs (the
//! same number of sections, DF-II transposed), with nothing around them.
//!
//! Then the latency of single steps: each of `LATENCY_STEPS` steps timed on its own (p50, p99,
//! max; the timer's own cost, measured the same way around nothing, is printed beside), with the
//! allocations made during those steps counted by an instrumented global allocator (target:
//! p99 ≤ 1 µs, no allocation).
//!
//! Run: `cargo bench -p bpc-daq --bench servo_step` (or through `ci/bench.sh`; `BPC_BENCH_QUICK=1`
//! takes fewer samples). (The loop budget at 10 kHz is 100 µs per sample.)

#[path = "../tests/servo_common/mod.rs"]
mod servo_common;

mod peer;

use std::alloc::System;
use std::hint::black_box;
use std::time::Instant;

use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

use bpc_daq::filter::Cascade;
use bpc_daq::servo::{CorrectorSet, Excitation, Servo, ServoInput, ServoState};
use bpc_sim::bench::Bench;

const LATENCY_STEPS: usize = 1_000_000;

fn main() {
    let quick = peer::quick();
    let samples: u64 = if quick { 100_000 } else { 2_000_000 };
    let repeats = if quick { 1 } else { 5 };
    let latency_steps = if quick { 50_000 } else { LATENCY_STEPS };
    let bench = Bench::virgo_lab();
    let set = CorrectorSet::default_set();
    let mut servo = Servo::new(servo_common::servo_config(&bench), &set).expect("servo");
    servo.engage().expect("engage");
    let mut now = 0;
    // Segment voltages with a little motion so nothing is constant-folded.
    let input = |k: u64| {
        let x = 1e-3 * ((k % 1000) as f64 * 6.283e-3).sin();
        ServoInput {
            nf_v: [1.0 + x, 1.0 - x, 1.0, 1.0],
            ff_v: [1.0, 1.0 + x, 1.0 - x, 1.0],
        }
    };
    while servo.state() != ServoState::Locked {
        now += 1;
        servo.step(now, &input(now), &Excitation::default());
    }
    let exc = Excitation::default();

    let mut best_servo = f64::INFINITY;
    let mut acc = 0.0;
    for _ in 0..repeats {
        let t0 = Instant::now();
        for _ in 0..samples {
            now += 1;
            let v = servo.step(now, black_box(&input(now)), &exc);
            acc += v[0];
        }
        best_servo = best_servo.min(t0.elapsed().as_secs_f64());
    }
    assert_eq!(servo.state(), ServoState::Locked);

    let mut banks: Vec<Cascade> = set
        .dofs
        .iter()
        .map(|d| {
            d.sos(set.sample_rate_hz)
                .expect("design")
                .cascade()
                .expect("cascade")
        })
        .collect();
    let sections: usize = set
        .dofs
        .iter()
        .map(|d| d.sos(set.sample_rate_hz).expect("design").sections.len())
        .sum();
    let mut best_bare = f64::INFINITY;
    for _ in 0..repeats {
        let t0 = Instant::now();
        for k in 0..samples {
            let x = black_box(1e-9 * ((k % 1000) as f64 * 6.283e-3).sin());
            for b in banks.iter_mut() {
                acc += b.process(x);
            }
        }
        best_bare = best_bare.min(t0.elapsed().as_secs_f64());
    }
    black_box(acc);

    let ns = |t: f64| t / samples as f64 * 1e9;
    println!(
        "servo step (4 DOFs, {sections} sections in total, locked): {:.1} ns/sample, best of {repeats} × {samples}",
        ns(best_servo)
    );
    println!(
        "peer: bare DF-II-T cascades, same {sections} sections:       {:.1} ns/sample",
        ns(best_bare)
    );
    println!(
        "ratio servo/bare = {:.2}; servo uses {:.3} % of the 100 µs period at 10 kHz",
        best_servo / best_bare,
        ns(best_servo) / 1e5 * 100.0
    );

    // Latency of single steps, and the allocations they make.
    let mut lat = vec![0u32; latency_steps];
    let mut timer = vec![0u32; latency_steps];
    let region = Region::new(GLOBAL);
    for l in timer.iter_mut() {
        let t0 = Instant::now();
        *l = t0.elapsed().as_nanos() as u32;
    }
    for l in lat.iter_mut() {
        now += 1;
        let inp = input(now);
        let t0 = Instant::now();
        let v = servo.step(now, black_box(&inp), &exc);
        *l = t0.elapsed().as_nanos() as u32;
        acc += v[0];
    }
    let allocs = region.change();
    black_box(acc);
    assert_eq!(servo.state(), ServoState::Locked);
    let pct = |v: &mut [u32], p: f64| {
        v.sort_unstable();
        v[((v.len() - 1) as f64 * p).round() as usize]
    };
    let (p50, p99, max) = (
        pct(&mut lat, 0.50),
        pct(&mut lat, 0.99),
        *lat.iter().max().unwrap_or(&0),
    );
    let (t50, t99) = (pct(&mut timer, 0.50), pct(&mut timer, 0.99));
    let allocations = allocs.allocations + allocs.reallocations;
    println!(
        "single steps ({latency_steps}): p50 {p50} ns, p99 {p99} ns, max {max} ns (timer alone: p50 {t50} ns, p99 {t99} ns); {allocations} allocations"
    );
    println!("command: cargo bench -p bpc-daq --bench servo_step");
    let verdict = if p99 <= 1000 && allocations == 0 {
        "met"
    } else {
        "MISSED"
    };
    peer::row(
        "servo step, 4 DOF (matrices + SOS banks + limits)",
        &format!(
            "{:.1} ns/step mean; single steps p50 {p50} ns, p99 {p99} ns, max {max} ns (timer {t50} ns); {allocations} allocations",
            ns(best_servo)
        ),
        &format!(
            "bare SOS cascades, same {sections} sections: {:.1} ns/step",
            ns(best_bare)
        ),
        &format!(
            "{:.2}× the bare cascades' cost (target p99 ≤ 1 µs, no allocation: {verdict})",
            best_servo / best_bare
        ),
        "- (same inputs; no result to compare)",
        "ci/bench.sh --only servo_step",
    );
    if allocations != 0 {
        eprintln!("servo_step: {allocations} allocations in {latency_steps} steps");
        std::process::exit(1);
    }
}
