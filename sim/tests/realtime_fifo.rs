//! A real-time bench on a bus slower than its stream. The bench runs in timed
//! mode on tokio's paused clock with the boards' transmit FIFOs bounded
//! (`VirtualBench::set_realtime_tx`, what `bpc sim serve --realtime` does), on
//! an in-process bus on which every frame the bench sends costs
//! [`PER_FRAME`] of (virtual) time: the rate the vcan suite's one-CPU guest
//! carries, about 5 700 CAN FD frames/s. The host is the real ADC driver.
//!
//! What the tests check, against closed forms of that bus:
//! - the bus carries `C = 1 / PER_FRAME` frames/s; NF at 10 kHz with one sample
//!   per frame offers `R = 10 000` frames/s, so the stream gets `C` less the
//!   other frames on the bus (four boards' heartbeats at 10/s and at most ten
//!   EMCY OVERFLOW/s): a fraction `(C − 50)/R` = 56.6 % of the samples arrives;
//!   the rest is dropped by the board and reported as a real board does
//!   (PROTOCOL.md §2.4, §3.3): OVERFLOW on exactly the frames after a gap, EMCY
//!   OVERFLOW at most every 100 ms, the STATUS counter;
//! - what arrives is the plant's samples, in order, every hole accounted;
//! - the plant never falls behind the clock by more than a tick, the timer's
//!   1 ms granularity, one frame and one sample (the shell stops sending when
//!   a tick is due);
//! - a command sent during the stream is answered within the time the bus
//!   takes for a FIFO's worth of frames (plus the send phase the request
//!   arrives in), not behind everything the board produced;
//! - with four samples per frame (`R = 2 500` < `C`) nothing is dropped.

use std::time::Duration;

use bpc_drivers::adc::AdcDriver;
use bpc_drivers::adc::codec::flags as adc_flags;
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::{NodeId, emcy};
use bpc_drivers::can::{CanBus, CanError, CanFilter, CanFrame, LoopbackSocket, OpenOptions};
use bpc_drivers::device::{AdcConfig, QuadrantAdc, SampleBlock};
use bpc_sim::bench::Bench;
use bpc_sim::virtual_bench::shell::{ShellOptions, ShellStats, run};
use bpc_sim::virtual_bench::{BenchOptions, ClockMode, VirtualBench, free_running_counts};
use tokio::time::Instant;

/// What one frame costs the bench to send (the guest's ~5 700 frames/s).
const PER_FRAME: Duration = Duration::from_micros(175);
/// The plant's sample period.
const DT: Duration = Duration::from_micros(100);
/// How long the host reads the stream.
const STREAM: Duration = Duration::from_secs(1);
/// The default `[plant.boards] tx_fifo_frames`.
const DEPTH: usize = 32;

/// The bench's side of the bus: every send takes [`PER_FRAME`] of the clock.
struct SlowBus {
    inner: LoopbackSocket,
}

impl CanBus for SlowBus {
    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        // Exact on the paused clock (a sleep would round up to the timer's 1 ms).
        tokio::time::advance(PER_FRAME).await;
        self.inner.send(frame).await
    }
    async fn recv(&mut self) -> Result<CanFrame, CanError> {
        self.inner.recv().await
    }
    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        self.inner.set_filters(filters)
    }
    fn bus_name(&self) -> &str {
        self.inner.bus_name()
    }
}

/// The NF board's counts for board indices `0..samples`, from a second bench
/// stepped directly (no shell, no FIFO).
fn reference_nf(seed: u64, samples: usize) -> Vec<[i32; 4]> {
    free_running_counts(&Bench::virgo_lab(), seed, samples)
        .unwrap()
        .into_iter()
        .map(|[nf, _, _]| nf)
        .collect()
}

/// The paper's bench in timed mode with its boards' FIFOs bounded, as
/// `bpc sim serve --realtime` runs it.
fn realtime_bench(seed: u64) -> VirtualBench {
    let mut bench = VirtualBench::new(
        &Bench::virgo_lab(),
        BenchOptions {
            seed,
            clock: ClockMode::Timed,
            ..BenchOptions::default()
        },
    )
    .unwrap();
    bench.set_realtime_tx(true);
    bench
}

/// The NF board streaming at 10 kHz with `spf` samples per frame, read by the real driver.
async fn streaming_nf(host: LoopbackSocket, spf: u8) -> AdcDriver<LoopbackSocket> {
    let mut nf = AdcDriver::new(host, NodeId::NF, LinkConfig::default()).unwrap();
    nf.configure(AdcConfig {
        rate_hz: 10_000.0,
        gain: 0,
        samples_per_frame: spf,
    })
    .await
    .unwrap();
    nf.start().await.unwrap();
    nf
}

struct Outcome {
    blocks: Vec<SampleBlock>,
    overflow_emcy: Vec<u32>,
    overflow_count: u32,
    status_latency: Duration,
    missing: u64,
    shell: ShellStats,
}

/// NF streaming at 10 kHz with `spf` samples per frame through the slow bus,
/// read for [`STREAM`]; a STATUS request halfway.
async fn stream_nf(name: &str, seed: u64, spf: u8) -> Outcome {
    let bench = realtime_bench(seed);
    assert!(bench.tx_bounded());
    let bus = SlowBus {
        inner: LoopbackSocket::open(name, &OpenOptions::fd()),
    };
    let host = LoopbackSocket::open(name, &OpenOptions::fd());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let shell = tokio::spawn(run(
        bench,
        bus,
        Vec::new(),
        ShellOptions::default(),
        stop_rx,
    ));

    let mut nf = streaming_nf(host, spf).await;
    let t0 = Instant::now();
    let mut blocks = Vec::new();
    let mut status_latency = None;
    while t0.elapsed() < STREAM {
        blocks.push(nf.next_block().await.unwrap());
        if status_latency.is_none() && t0.elapsed() >= STREAM / 2 {
            let asked = Instant::now();
            let s = nf.status().await.unwrap();
            status_latency = Some(asked.elapsed());
            assert!(s.streaming);
        }
    }
    let overflow_emcy = nf
        .take_emergencies()
        .into_iter()
        .filter(|e| e.code == emcy::OVERFLOW)
        .map(|e| e.info)
        .collect();
    let missing = nf.stats().missing_samples;
    nf.stop().await.unwrap();
    let overflow_count = nf.status().await.unwrap().overflow_count;
    stop_tx.send(()).unwrap();
    let (_bench, shell) = shell.await.unwrap().unwrap();
    Outcome {
        blocks,
        overflow_emcy,
        overflow_count,
        status_latency: status_latency.expect("the stream lasted past its half"),
        missing,
        shell,
    }
}

/// Every sample received is the plant's, in order, and every hole between
/// blocks is a reported gap. Returns the samples received.
fn check_received(blocks: &[SampleBlock], reference: &[[i32; 4]]) -> u64 {
    for w in blocks.windows(2) {
        let end = w[0].first_index + w[0].samples.len() as u64;
        assert_eq!(
            w[1].first_index,
            end + w[1].gap_before,
            "an unreported hole"
        );
    }
    let mut n = 0;
    for b in blocks {
        for (k, s) in b.samples.iter().enumerate() {
            let i = b.first_index + k as u64;
            assert_eq!(
                Some(s),
                reference.get(i as usize),
                "sample {i} is not the plant's"
            );
            n += 1;
        }
    }
    n
}

/// How late the plant may be at a tick: the tick, the timer's granularity,
/// the frame being sent when the tick fell due, one sample.
fn lag_bound() -> Duration {
    ShellOptions::default().tick + Duration::from_millis(1) + PER_FRAME + DT
}

#[tokio::test(start_paused = true)]
async fn a_stream_the_bus_cannot_carry_overflows_the_fifo_and_is_reported() {
    let seed = 5;
    let out = stream_nf("rt-fifo-1spf", seed, 1).await;
    let reference = reference_nf(seed, 13_000);
    let received = check_received(&out.blocks, &reference);

    // What arrived: the bus's capacity less the other frames on it.
    let capacity_per_s = 1.0 / PER_FRAME.as_secs_f64();
    let others_per_s = 4.0 * 10.0 + 10.0;
    let expected = (capacity_per_s - others_per_s) / 10_000.0;
    let offered = received + out.missing;
    let fraction = received as f64 / offered as f64;
    assert!(
        (fraction - expected).abs() < 0.01,
        "{received} of {offered} samples arrived ({fraction:.4}), the bus's closed form says {expected:.4}"
    );

    // Every gap, and only a gap, is flagged OVERFLOW.
    let mut gaps = 0;
    for b in &out.blocks[1..] {
        let flagged = b.flags & adc_flags::OVERFLOW != 0;
        assert_eq!(
            flagged,
            b.gap_before > 0,
            "block at {}: gap {} but OVERFLOW {flagged}",
            b.first_index,
            b.gap_before
        );
        gaps += u64::from(b.gap_before > 0);
    }
    // The bus frees a slot every PER_FRAME (1.75 samples); an NF frame needs
    // at most two (itself and an EMCY), and the other three boards'
    // heartbeats (all due at once: they booted together) may each take a
    // turn first: no more than 6 × 1.75 → 11 samples are lost in a row.
    let worst = out.blocks.iter().map(|b| b.gap_before).max().unwrap();
    assert!(worst <= 11, "a gap of {worst} samples");
    assert!(
        gaps * 11 >= out.missing,
        "{gaps} gaps for {} samples",
        out.missing
    );
    // EMCY OVERFLOW: rate limited to one per 100 ms, each the count since the
    // previous one; the host's gaps are at least what they reported and at
    // most the board's own count.
    let n = out.overflow_emcy.len();
    assert!((9..=11).contains(&n), "{n} EMCY OVERFLOW in 1 s");
    let reported: u64 = out.overflow_emcy.iter().map(|&i| u64::from(i)).sum();
    assert!(
        reported <= out.missing && out.missing <= u64::from(out.overflow_count),
        "EMCY {reported} ≤ host {} ≤ STATUS {}",
        out.missing,
        out.overflow_count
    );
    assert_eq!(out.shell.tx_dropped[1..], [0, 0], "only NF streams");
    assert!(out.shell.tx_dropped[0] >= out.missing, "{:?}", out.shell);

    println!(
        "1 sample/frame: {fraction:.4} of the samples arrived (closed form {expected:.4}), {gaps} gaps (worst {worst}), {n} EMCY OVERFLOW, STATUS answered in {:?}, plant at most {:?} behind",
        out.status_latency, out.shell.worst_lag
    );
    // Virtual time followed the clock.
    assert!(
        out.shell.worst_lag <= lag_bound(),
        "the plant fell {:?} behind (bound {:?})",
        out.shell.worst_lag,
        lag_bound()
    );
    // A command waits behind at most a FIFO's worth of frames (and the
    // heartbeats taking their turn), after the send phase it arrived in.
    let bound = lag_bound() + PER_FRAME * (DEPTH as u32 + 4);
    assert!(
        out.status_latency <= bound,
        "STATUS answered after {:?} (bound {bound:?})",
        out.status_latency
    );
}

#[tokio::test(start_paused = true)]
async fn four_samples_per_frame_fit_the_same_bus_with_nothing_dropped() {
    let seed = 6;
    let out = stream_nf("rt-fifo-4spf", seed, 4).await;
    let reference = reference_nf(seed, 13_000);
    let received = check_received(&out.blocks, &reference);
    assert_eq!(out.missing, 0);
    assert_eq!(out.overflow_count, 0);
    assert!(out.overflow_emcy.is_empty());
    assert!(
        out.blocks
            .iter()
            .all(|b| b.flags & adc_flags::OVERFLOW == 0)
    );
    assert_eq!(out.shell.tx_dropped, [0, 0, 0]);
    // A second's worth, less what was in flight when the host stopped reading.
    assert!(
        (9_900..=10_000).contains(&received),
        "{received} samples in {STREAM:?}"
    );
    assert!(out.shell.worst_lag <= lag_bound(), "{:?}", out.shell);
    assert!(
        out.status_latency <= lag_bound() + PER_FRAME * (DEPTH as u32 + 4),
        "{:?}",
        out.status_latency
    );
}

#[tokio::test(start_paused = true)]
async fn a_transmit_queue_that_stays_full_is_the_bus_blocking_and_the_board_reports_the_loss() {
    // No node acknowledges for 20 ms (an unpowered board on a real bus): the
    // interface's queue of 10 fills and refuses frames (ENOBUFS), the shell
    // keeps the refused frame, the NF board's FIFO overflows and says so.
    let seed = 7;
    let name = "rt-fifo-held";
    let bench = realtime_bench(seed);
    let bus = LoopbackSocket::open(name, &OpenOptions::fd());
    let wire = bus.bus();
    let host = LoopbackSocket::open(name, &OpenOptions::fd());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let shell = tokio::spawn(run(
        bench,
        bus,
        Vec::new(),
        ShellOptions::default(),
        stop_rx,
    ));
    let mut nf = streaming_nf(host, 4).await;
    let mut blocks = vec![nf.next_block().await.unwrap()];
    wire.hold_tx();
    tokio::time::sleep(Duration::from_millis(20)).await;
    wire.release_tx();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(200) {
        blocks.push(nf.next_block().await.unwrap());
    }
    let missing = nf.stats().missing_samples;
    nf.stop().await.unwrap();
    stop_tx.send(()).unwrap();
    let (_bench, stats) = shell.await.unwrap().unwrap();
    check_received(&blocks, &reference_nf(seed, 6_000));
    assert!(stats.tx_queue_full > 0, "{stats:?}");
    // 20 ms at 10 kHz in frames of 4 is 50 frames; the bus queue holds 10,
    // the shell the one refused, the FIFO 32: at least 7 frames (28 samples)
    // were lost, and reported.
    assert!(stats.tx_dropped[0] >= 7, "{stats:?}");
    assert!(missing >= 28, "{missing} samples missing");
    assert_eq!(stats.bus_errors, 0, "a full queue is not a bus error");
    for b in &blocks[1..] {
        assert_eq!(
            b.flags & adc_flags::OVERFLOW != 0,
            b.gap_before > 0,
            "{b:?}"
        );
    }
}
