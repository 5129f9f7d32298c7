//! The vcan suite's real-time bench under a slow bus: `bpc sim serve
//! --realtime` in a second process on kernel SocketCAN (`vcan0`, or
//! `BPC_VCAN_IFACE`), the ADC driver in this one. Run by `ci/vcan.sh`:
//!
//! ```text
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_realtime)
//! ```
//!
//! The UML guest's vcan carries some 5 700 CAN FD frames/s (can-utils'
//! `cangen` reaches the same), so NF at 10 kHz with one sample per frame does
//! not fit: the board's transmit FIFO overflows and the host sees what a real
//! board reports (PROTOCOL.md §2.4, §3.3): each gap flagged OVERFLOW, EMCY
//! OVERFLOW, the STATUS counter, and exactly as many frames dropped as the
//! bench says at exit. Every sample that arrives is the plant's, in its place
//! (a second bench of the same seed, stepped in this process, says what each
//! index holds). A STATUS request during the stream is answered within a
//! FIFO's worth of frames at the rate the bus was measured to carry (plus a
//! scheduling allowance: the guest has one CPU for both processes), not behind
//! everything the board made. With four samples per frame the same stream fits
//! and nothing is dropped. The bench stays within a tick or so of the wall
//! clock throughout (on a guest too slow to carry 1.3 × the four-sample stream,
//! within 4 × `LAG_MAX`: bounded, not drifting).
//!
//! In the guest the bench and this host share one CPU, where a real bench's
//! host has its own: the bench runs at a lower priority (`nice`), so the host
//! reads each frame as it arrives (its socket's backlog would otherwise delay
//! every answer, a host-side queue the bench's FIFO has no say over) and the
//! bus is what the rest of the CPU lets the bench send.
//!
//! Where vcan is native and fast enough to carry 10 000 frames/s, nothing
//! overflows and the same checks hold with no gaps; in the guest
//! (`bpc_vcan_work=` on the kernel command line) the overflow is required.

mod bench_scenarios;

use std::time::{Duration, Instant};

use bench_scenarios::Serve;
use bpc_drivers::adc::codec::flags as adc_flags;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::{NodeId, emcy};
use bpc_drivers::can::{AnyCanBus, OpenOptions};
use bpc_drivers::device::{AdcConfig, QuadrantAdc, SampleBlock};
use bpc_drivers::selector::Selector;
use bpc_sim::bench::Bench;
use bpc_sim::plant::BoardsSpec;
use bpc_sim::virtual_bench::free_running_counts;

/// How long each stream is read.
const STREAM: Duration = Duration::from_millis(1500);
/// What one-CPU guest scheduling may add to a request's answer.
const SCHEDULING: Duration = Duration::from_millis(30);
/// The most the served bench may fall behind the wall clock.
const LAG_MAX: Duration = Duration::from_millis(50);

fn iface() -> String {
    std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())
}

fn open() -> AnyCanBus {
    let sel: Selector = format!("socketcan:{}", iface()).parse().unwrap();
    sel.open_can(&OpenOptions::fd())
        .unwrap_or_else(|e| panic!("{e} (run the vcan suite through ci/vcan.sh)"))
}

fn in_the_guest() -> bool {
    std::fs::read_to_string("/proc/cmdline").is_ok_and(|c| c.contains("bpc_vcan_work="))
}

/// One stream of NF at 10 kHz.
struct Phase {
    blocks: Vec<SampleBlock>,
    missing: u64,
    overflow_emcy: Vec<u32>,
    overflow_count: u32,
    status_latency: Duration,
    frames_per_s: f64,
}

async fn stream(nf: &mut AdcDriver<AnyCanBus>, spf: u8) -> Phase {
    nf.configure(AdcConfig {
        rate_hz: 10_000.0,
        gain: 0,
        samples_per_frame: spf,
    })
    .await
    .unwrap();
    let missing_before = nf.stats().missing_samples;
    nf.take_emergencies();
    nf.start().await.unwrap();
    let t0 = Instant::now();
    let mut blocks = Vec::new();
    let mut status_latency = None;
    while t0.elapsed() < STREAM {
        let b = tokio::time::timeout(Duration::from_secs(2), nf.next_block())
            .await
            .unwrap_or_else(|_| panic!("no NF block within 2 s ({} so far)", blocks.len()))
            .unwrap();
        blocks.push(b);
        if status_latency.is_none() && t0.elapsed() >= STREAM / 2 {
            let asked = Instant::now();
            assert!(nf.status().await.unwrap().streaming);
            status_latency = Some(asked.elapsed());
        }
    }
    let frames_per_s = blocks.len() as f64 / t0.elapsed().as_secs_f64();
    let overflow_emcy = nf
        .take_emergencies()
        .into_iter()
        .filter(|e| e.code == emcy::OVERFLOW)
        .map(|e| e.info)
        .collect();
    // The driver counts the samples between the previous stream's end and
    // this one's start as a gap too (the board's index ran on while stopped):
    // that is not a loss.
    let missing = nf.stats().missing_samples - missing_before - blocks[0].gap_before;
    nf.stop().await.unwrap();
    Phase {
        blocks,
        missing,
        overflow_emcy,
        overflow_count: nf.status().await.unwrap().overflow_count,
        status_latency: status_latency.expect("the stream lasted past its half"),
        frames_per_s,
    }
}

/// Every sample is the plant's at its index, indices only increase, every
/// hole is a reported gap flagged OVERFLOW (and only those); returns the
/// samples received.
fn check(phase: &Phase, reference: &[[[i32; 4]; 3]]) -> u64 {
    let mut n = 0;
    for (k, b) in phase.blocks.iter().enumerate() {
        if k > 0 {
            let prev = &phase.blocks[k - 1];
            let end = prev.first_index + prev.samples.len() as u64;
            assert_eq!(b.first_index, end + b.gap_before, "an unreported hole");
            let flagged = b.flags & adc_flags::OVERFLOW != 0;
            assert_eq!(
                flagged,
                b.gap_before > 0,
                "block at {}: gap {}, OVERFLOW {flagged}",
                b.first_index,
                b.gap_before
            );
        }
        for (j, s) in b.samples.iter().enumerate() {
            let i = b.first_index as usize + j;
            assert_eq!(Some(s), reference.get(i).map(|r| &r[0]), "NF sample {i}");
            n += 1;
        }
    }
    n
}

/// `key N` in a status line.
fn field(line: &str, key: &str) -> f64 {
    let rest = &line[line
        .find(key)
        .unwrap_or_else(|| panic!("no `{key}` in {line:?}"))
        + key.len()..];
    let num: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.')
        .collect();
    num.parse()
        .unwrap_or_else(|_| panic!("`{key}` is not followed by a number in {line:?}"))
}

#[test]
fn a_realtime_stream_the_bus_cannot_carry_is_dropped_and_reported_like_a_real_board() {
    let serve = Serve::start_niced(&[
        "--bus",
        &format!("socketcan:{}", iface()),
        "--realtime",
        "--status-every",
        "0",
    ]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (one, four) = rt.block_on(async {
        // Requests are measured here, not bounded by the driver's 50 ms.
        let link = LinkConfig {
            request_timeout: Duration::from_secs(1),
            ..LinkConfig::default()
        };
        let mut nf = AdcDriver::new(open(), NodeId::NF, link).unwrap();
        let one = stream(&mut nf, 1).await;
        let four = stream(&mut nf, 4).await;
        (one, four)
    });
    let (status, lines) = serve.interrupt(Duration::from_secs(10));
    assert!(status.success(), "bpc sim serve: {status}; {lines:?}");
    println!("bpc sim serve at exit: {lines:?}");
    let last = four.blocks.last().unwrap();
    let reference = free_running_counts(
        &Bench::virgo_lab(),
        1,
        (last.first_index + last.samples.len() as u64) as usize,
    )
    .unwrap();
    let depth = BoardsSpec::default().tx_fifo_frames as f64;

    // One sample per frame.
    let received = check(&one, &reference);
    let reported: u64 = one.overflow_emcy.iter().map(|&i| u64::from(i)).sum();
    println!(
        "1 sample/frame: {received} samples arrived, {} missing in {} gaps, {} EMCY OVERFLOW ({reported} samples), STATUS {} dropped; {:.0} frames/s; STATUS answered in {:?}",
        one.missing,
        one.blocks.iter().filter(|b| b.gap_before > 0).count(),
        one.overflow_emcy.len(),
        one.overflow_count,
        one.frames_per_s,
        one.status_latency
    );
    if in_the_guest() {
        assert!(
            one.missing > 0,
            "the guest's vcan carried all of a 10 kHz one-sample stream: no overflow to see"
        );
    }
    // The host's gaps and the EMCY it read (the driver reads EMCY ahead of
    // the stream frames it has not returned yet) are each at most what the
    // board counted.
    assert!(
        reported <= u64::from(one.overflow_count) && one.missing <= u64::from(one.overflow_count),
        "EMCY {reported} and host {} ≤ STATUS {}",
        one.missing,
        one.overflow_count
    );
    assert_eq!(one.overflow_emcy.is_empty(), one.missing == 0);
    let fifo_time = Duration::from_secs_f64((depth + 8.0) / one.frames_per_s);
    let bound = fifo_time + Duration::from_millis(1) + SCHEDULING;
    assert!(
        one.status_latency <= bound,
        "STATUS answered after {:?}: a FIFO's worth of frames at {:.0} frames/s is {fifo_time:?} (bound {bound:?})",
        one.status_latency,
        one.frames_per_s
    );

    // Four samples per frame: 2 500 frames/s. The first stream measured what
    // this bus carries (the FIFO full, the bench sending as fast as it
    // could); where that is comfortably more (30 %), nothing may be lost.
    let received = check(&four, &reference);
    println!(
        "4 samples/frame: {received} samples arrived, {} missing; STATUS answered in {:?}",
        four.missing, four.status_latency
    );
    let needed = 10_000.0 / 4.0;
    if one.frames_per_s >= 1.3 * needed {
        assert_eq!((four.missing, four.overflow_count), (0, 0));
        assert!(four.overflow_emcy.is_empty());
        let expected = STREAM.as_secs_f64() * 10_000.0;
        assert!(
            received as f64 >= 0.95 * expected,
            "{received} samples in {STREAM:?}"
        );
    } else {
        // A bus this slow overflows at four samples per frame too: the same
        // accounting holds (checked above), but the no-loss claim is not for it.
        println!(
            "NOTE: this bus carried {:.0} frames/s, under 1.3 × {needed} (a loaded host?): the four-sample stream's no-loss check needs more",
            one.frames_per_s
        );
        assert!(four.missing <= u64::from(four.overflow_count));
    }

    // The bench's own account at exit: the frames NF dropped are the
    // samples STATUS counted (one per frame in the first stream, four in the
    // second), and it kept up with the wall clock.
    let line = lines
        .iter()
        .find(|l| l.contains("dropped for a full transmit FIFO"))
        .unwrap_or_else(|| panic!("no status line at exit: {lines:?}"));
    assert_eq!(four.overflow_count % 4, 0, "whole frames are dropped");
    assert_eq!(
        field(line, "NF"),
        f64::from(one.overflow_count + four.overflow_count / 4),
        "{line}"
    );
    assert_eq!(
        (field(line, "FF"), field(line, "PSD")),
        (0.0, 0.0),
        "{line}"
    );
    let worst_ms = field(line, "(worst");
    let last_ms = field(line, "behind the wall clock");
    let lag_max_ms = LAG_MAX.as_secs_f64() * 1e3;
    if one.frames_per_s >= 1.3 * needed {
        assert!(
            worst_ms <= lag_max_ms,
            "the bench fell {worst_ms} ms behind the wall clock: {line}"
        );
    } else {
        // A guest this slow (a system call costs 75 µs where the suite was tuned at 20-40, and
        // the bus carries a tenth of the 5 700 frames/s above) gives the niced bench too little
        // of its one CPU to hold a tick while this process reads: it runs behind by the
        // scheduler's share, but the lag must stay bounded (a bench that drifted would be
        // seconds behind by now).
        println!(
            "NOTE: this bus carried {:.0} frames/s (a slow guest): the bench was at most {worst_ms} ms behind the wall clock, {last_ms} ms at exit",
            one.frames_per_s
        );
        assert!(
            worst_ms <= 4.0 * lag_max_ms,
            "the bench fell {worst_ms} ms behind the wall clock (at exit {last_ms} ms; a slow guest is allowed {} ms): {line}",
            4.0 * lag_max_ms
        );
    }
}
