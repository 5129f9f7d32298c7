//! The closed loop in lockstep, end to end: the virtual bench (plant and every board) and the host
//! (ADC and DAC drivers, the servo) on the in-process CAN bus, one tokio thread on a paused clock,
//! SYNC by SYNC, the loop a task beside the bench's — the rig and runtime `bpc commission` runs
//! its acceptance on — against real time (target ≥ 100×).
//!
//! Each run closes the loop on the paper's bench for `SECONDS` of simulated time (seed 21) and
//! checks what a real-time rig must give: the servo locked at the end (a quick run of 1 s may still
//! be engaging, never tripped), no missing sample, no lost period, and the same quadrant stream
//! (hash) in every repeat.
//!
//! Run: `cargo bench -p bpc-harness --bench closed_loop` (or through `ci/bench.sh`;
//! `BPC_BENCH_QUICK=1` simulates 1 s). It prints one `ROW` line for the table (the format of
//! `daq/benches/peer/mod.rs`).

// The scenarios the tests share (the module allows its unused parts); this uses the lockstep loop.
#[path = "../tests/bench_scenarios/mod.rs"]
mod bench_scenarios;

use std::time::Instant;

use bpc_daq::servo::ServoState;
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};

fn main() {
    let quick = std::env::var("BPC_BENCH_QUICK").is_ok_and(|v| v == "1");
    let seconds: u64 = if quick { 1 } else { 60 };
    let repeats = std::env::var("BPC_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if quick { 1 } else { 3usize })
        .max(1);
    let periods = seconds * 10_000;
    let mut times = Vec::new();
    let mut hashes = Vec::new();
    let mut problems = Vec::new();
    let mut last_state = None;
    for r in 0..repeats {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build()
            .expect("runtime");
        let name: &'static str = Box::leak(format!("bench-closed-loop-{r}").into_boxed_str());
        let open = move || AnyCanBus::Loopback(LoopbackSocket::open(name, &OpenOptions::fd()));
        let t0 = Instant::now();
        let run = rt
            .block_on(rt.spawn(bench_scenarios::lockstep_loop(
                open(),
                open,
                21,
                periods,
                periods / 2,
                true,
            )))
            .expect("the loop task");
        times.push(t0.elapsed().as_secs_f64());
        hashes.push(run.hash);
        // A full run must end locked; a quick one (1 s) may still be in its engage ramp, but
        // must not have tripped.
        let ok = match run.state {
            ServoState::Locked => true,
            ServoState::Engaging => quick,
            _ => false,
        };
        if !ok {
            problems.push(format!("run {r}: servo {:?} at the end", run.state));
        }
        last_state = Some(run.state);
        if run.stats.missing_samples + run.stats.lost_periods + run.stats.misaligned != 0 {
            problems.push(format!("run {r}: {:?}", run.stats));
        }
    }
    if hashes.iter().any(|h| *h != hashes[0]) {
        problems.push("the quadrant stream differs between repeats".to_string());
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let factor = seconds as f64 / median;
    let spread = format!(
        "{:.0}–{:.0}× over {repeats} runs",
        seconds as f64 / sorted[sorted.len() - 1],
        seconds as f64 / sorted[0]
    );
    println!(
        "closed_loop: {seconds} s simulated ({periods} periods) in {median:.2} s median: {factor:.0}× real time ({spread}), {:.2} µs per period",
        median / periods as f64 * 1e6
    );
    let agree = if problems.is_empty() {
        format!(
            "yes (servo {:?} at the end; 0 missing, lost or misaligned; same stream every run)",
            last_state.unwrap_or(ServoState::Off)
        )
    } else {
        format!("NO ({})", problems.join("; "))
    };
    println!(
        "ROW\tclosed loop in lockstep: plant + boards + servo over the in-process bus, {seconds} s simulated\t{factor:.0}× real time ({spread}), {:.2} µs per 100 µs period\t- (real time)\ttarget ≥ 100× real time: {}\t{agree}\tci/bench.sh --only closed_loop",
        median / periods as f64 * 1e6,
        if factor >= 100.0 { "met" } else { "MISSED" }
    );
    if !problems.is_empty() {
        eprintln!("closed_loop: {}", problems.join("; "));
        std::process::exit(1);
    }
}
