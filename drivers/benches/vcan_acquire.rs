//! ADC stream acquisition over kernel vcan: frames read and decoded per second by bpc's SocketCAN
//! transport and ADC codec, against a minimal C reader on a raw CAN FD socket reading the same
//! frames in the same run (target: bpc ≥ 0.8× the C reader's frames/s).
//!
//! Needs `vcan0` (CAN FD): `ci/bench.sh --only vcan_acquire` runs it inside the `ci/vcan.sh`
//! guest (or on native vcan). Without `vcan0` it says so and exits 0, or 1 when
//! `BPC_BENCH_REQUIRE_VCAN=1` (as `ci/bench.sh` sets it).
//!
//! How, per repeat, so that every reader reads the same frames from a full queue:
//! 1. The readers' sockets are open and bound on `vcan0` before anything is sent, each with a
//!    receive buffer for all the frames (`SO_RCVBUFFORCE`: root in the guest): bpc's
//!    (`Selector` `socketcan:vcan0` → `AnyCanBus::SocketCan`, opened with FD, as `bpc-daqd`'s
//!    device tasks open theirs) and two C readers (`ci/bench/peers/can_reader.c`, one `read()`
//!    per frame, and `recvmmsg` of up to 64 frames per call), each a process waiting on a pipe.
//! 2. A sender socket writes N genuine ADC FD stream frames (NF board, four samples each, 64
//!    bytes, encoded by `StreamFrame::encode`, the virtual boards' encoder) to `vcan0` as fast
//!    as it can. vcan delivers a copy to every bound socket; nothing reads yet.
//! 3. Each reader is released in turn (a line on its pipe; bpc's is in this process), drains
//!    its queue and reports its time from just before its first read to after its last frame
//!    is checked. The order rotates between repeats.
//!
//! What each reader does per frame: bpc takes the frame through `AnyCanBus::recv` (tokio
//! `AsyncFd`, one `read()` per frame, the frame validated into a `CanFrame`) and
//! `adc::codec::decode` (id → stream frame, every sample), and compares the decoded frame with
//! the one encoded (node, sequence, flags, index, all 16 samples). The C readers check the read
//! size, the id, count and length, the sequence and the index (no gap), sign-extend every
//! sample and sum them into a checksum. All three must get exactly N frames, none bad, and
//! the checksums must equal the sender's.
//!
//! Knobs: `BPC_BENCH_QUICK=1` (few frames, one repeat), `BPC_BENCH_REPEATS` (default 9: timings
//! in the guest move a lot on a shared machine),
//! `BPC_VCAN_FRAMES` (N), `BPC_CAN_READER` (the C reader's executable; else it is compiled
//! with `cc -O2` into the temporary directory), `BPC_VCAN_IFACE` (default `vcan0`).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use bpc_drivers::adc::codec::{AdcMessage, StreamFrame, decode};
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{AnyCanBus, CanBus, CanError, CanFrame, OpenOptions};
use bpc_drivers::selector::Selector;

/// Bytes of receive buffer asked per queued frame (the kernel doubles it; a queued CAN FD frame
/// costs well under 1 KiB of it).
const RCVBUF_PER_FRAME: usize = 2048;

fn env_usize(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// The frames of one repeat: `n` frames of four samples from `first_index` on, sequence
/// counter from 0.
fn make_frames(n: usize, first_index: u64, state: &mut u64) -> Vec<StreamFrame> {
    let mut next_count = || {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        ((*state >> 40) as i32 & 0x7F_FFFF) - 0x40_0000
    };
    (0..n)
        .map(|k| {
            let samples: Vec<[i32; 4]> = (0..4)
                .map(|_| [next_count(), next_count(), next_count(), next_count()])
                .collect();
            StreamFrame::new(k as u8, 0x0100, first_index + 4 * k as u64, &samples)
                .expect("4 samples")
        })
        .collect()
}

/// The checksum both sides compute: first_index plus every sample, summed over the frames.
fn checksum(f: &StreamFrame) -> i64 {
    f.first_index as i64
        + f.samples()
            .iter()
            .flatten()
            .map(|&v| i64::from(v))
            .sum::<i64>()
}

/// One C reader process, bound and waiting.
struct CReader {
    mode: &'static str,
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

/// What one reader reported for one repeat.
#[derive(Debug, Clone, Copy)]
struct Drain {
    frames: u64,
    seconds: f64,
    checksum: i64,
    bad: u64,
}

impl CReader {
    fn spawn(exe: &PathBuf, iface: &str, mode: &'static str, rcvbuf: usize) -> CReader {
        let mut child = Command::new(exe)
            .args([iface, mode, &rcvbuf.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run the C reader {}: {e}", exe.display()));
        let stdin = child.stdin.take().expect("piped stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .expect("the C reader's first line");
        assert_eq!(
            line.trim(),
            "ready",
            "the C reader ({mode}) did not get ready"
        );
        CReader {
            mode,
            child,
            stdin,
            stdout,
        }
    }

    fn drain(&mut self, n: usize, first_index: u64) -> Drain {
        writeln!(self.stdin, "go {n} {first_index}").expect("release the C reader");
        self.stdin.flush().expect("release the C reader");
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .expect("the C reader's result");
        let v: Vec<&str> = line.split_whitespace().collect();
        assert!(
            v.len() == 5 && v[0] == "done",
            "C reader ({}): {line}",
            self.mode
        );
        Drain {
            frames: v[1].parse().expect("frames"),
            seconds: v[2].parse::<f64>().expect("ns") * 1e-9,
            checksum: v[3].parse().expect("checksum"),
            bad: v[4].parse().expect("bad"),
        }
    }

    fn finish(mut self) {
        let _ = writeln!(self.stdin, "quit");
        drop(self.stdin);
        let _ = self.child.wait();
    }
}

/// The C reader: `BPC_CAN_READER`, else compiled from `ci/bench/peers/can_reader.c`.
fn c_reader() -> PathBuf {
    if let Ok(p) = std::env::var("BPC_CAN_READER") {
        return PathBuf::from(p);
    }
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|d| d.join("ci/bench/peers/can_reader.c"))
        .find(|p| p.is_file())
        .expect("ci/bench/peers/can_reader.c");
    let exe = std::env::temp_dir().join(format!("bpc-bench-{}-can_reader", std::process::id()));
    let ok = Command::new("cc")
        .args(["-O2", "-Wall", "-o"])
        .arg(&exe)
        .arg(&src)
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "cc -O2 {} failed", src.display());
    exe
}

/// bpc's reader: `n` frames through the transport and the codec, each checked against what
/// was encoded. Fails (frames < n) if the queue runs dry for longer than `patience`.
async fn bpc_drain(bus: &mut AnyCanBus, expected: &[StreamFrame], patience: Duration) -> Drain {
    let mut got = 0u64;
    let mut bad = 0u64;
    let mut sum = 0i64;
    let t0 = Instant::now();
    let drained = tokio::time::timeout(patience, async {
        for want in expected {
            let frame = bus.recv().await.expect("read a frame");
            got += 1;
            match decode(&frame) {
                Ok(AdcMessage::Stream(NodeId::NF, f)) if f == *want => sum += checksum(&f),
                _ => bad += 1,
            }
        }
    })
    .await;
    let seconds = t0.elapsed().as_secs_f64();
    if drained.is_err() {
        eprintln!(
            "vcan_acquire: bpc got {got} of {} frames (the rest were dropped)",
            expected.len()
        );
    }
    Drain {
        frames: got,
        seconds,
        checksum: sum,
        bad,
    }
}

async fn send_all(bus: &mut AnyCanBus, frames: &[CanFrame]) {
    for f in frames {
        loop {
            match bus.send(f).await {
                Ok(()) => break,
                Err(CanError::TxQueueFull { .. }) => tokio::task::yield_now().await,
                Err(e) => panic!("sending on the bus: {e}"),
            }
        }
    }
}

fn open(iface: &str) -> AnyCanBus {
    let sel: Selector = format!("socketcan:{iface}").parse().expect("selector");
    sel.open_can(&OpenOptions::fd())
        .unwrap_or_else(|e| panic!("open {iface}: {e}"))
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// `1.23 M/s` or `456.7 k/s`.
fn rate(r: f64) -> String {
    if r >= 1e6 {
        format!("{:.2} M/s", r / 1e6)
    } else {
        format!("{:.1} k/s", r / 1e3)
    }
}

/// `median frames/s (min–max, n runs)` of a reader's drains.
fn describe(n: usize, times: &[f64]) -> (f64, String) {
    let rates: Vec<f64> = times.iter().map(|t| n as f64 / t).collect();
    let med = n as f64 / median(times);
    let lo = rates.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = rates.iter().copied().fold(0.0, f64::max);
    (
        med,
        format!(
            "{} frames/s ({}–{}, {} runs)",
            rate(med).trim_end_matches("/s"),
            rate(lo).trim_end_matches("/s"),
            rate(hi).trim_end_matches("/s"),
            times.len()
        ),
    )
}

/// Where the vcan is: the `ci/vcan.sh` guest (its kernel command line says which) or native.
fn where_vcan() -> &'static str {
    let cmdline = std::fs::read_to_string("/proc/cmdline").unwrap_or_default();
    if cmdline.contains("bpc_vcan_backend=qemu") {
        "QEMU guest"
    } else if cmdline.contains("bpc_vcan_work=") {
        "UML guest"
    } else {
        "native vcan"
    }
}

fn main() {
    let quick = std::env::var("BPC_BENCH_QUICK").is_ok_and(|v| v == "1");
    let require = std::env::var("BPC_BENCH_REQUIRE_VCAN").is_ok_and(|v| v == "1");
    let iface = std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    let n = env_usize("BPC_VCAN_FRAMES").unwrap_or(if quick { 5_000 } else { 200_000 });
    let repeats = env_usize("BPC_BENCH_REPEATS")
        .unwrap_or(if quick { 1 } else { 9 })
        .max(1);
    if !std::path::Path::new("/sys/class/net").join(&iface).exists() {
        println!(
            "vcan_acquire: skipped: no {iface} here; run `ci/bench.sh --only vcan_acquire` (it runs this in the ci/vcan.sh guest)"
        );
        std::process::exit(i32::from(require));
    }
    let rcvbuf = n.saturating_mul(RCVBUF_PER_FRAME);
    let exe = c_reader();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");

    // Every reader bound before the first frame is sent.
    let mut c_readers = vec![
        CReader::spawn(&exe, &iface, "read", rcvbuf),
        CReader::spawn(&exe, &iface, "recvmmsg", rcvbuf),
    ];
    let (mut bpc_bus, mut sender) = rt.block_on(async {
        let bpc = open(&iface);
        match &bpc {
            AnyCanBus::SocketCan(s) => s.set_recv_buffer(rcvbuf).expect("receive buffer"),
            AnyCanBus::Loopback(_) => unreachable!("a socketcan selector"),
        }
        (bpc, open(&iface))
    });

    // Per reader (bpc, C read, C recvmmsg): the drains of every repeat.
    let names = ["bpc", "read", "recvmmsg"];
    let mut drains: Vec<Vec<Drain>> = vec![Vec::new(); 3];
    let mut sums = Vec::new();
    let mut state = 0x2545_F491_4F6C_DD1D_u64;
    let patience = Duration::from_secs(10) + Duration::from_micros(200) * n as u32;
    for r in 0..repeats {
        let first_index = (r * n * 4) as u64;
        let expected = make_frames(n, first_index, &mut state);
        let wire: Vec<CanFrame> = expected.iter().map(|f| f.encode(NodeId::NF)).collect();
        sums.push(expected.iter().map(checksum).sum::<i64>());
        let t0 = Instant::now();
        rt.block_on(send_all(&mut sender, &wire));
        let send_s = t0.elapsed().as_secs_f64();
        let mut order = [0usize, 1, 2];
        order.rotate_left(r % 3);
        for &who in &order {
            let d = if who == 0 {
                rt.block_on(bpc_drain(&mut bpc_bus, &expected, patience))
            } else {
                c_readers[who - 1].drain(n, first_index)
            };
            drains[who].push(d);
        }
        let line: Vec<String> = (0..3)
            .map(|w| {
                let d = drains[w][r];
                format!(
                    "{} {} ({} frames, {} bad)",
                    names[w],
                    rate(d.frames as f64 / d.seconds),
                    d.frames,
                    d.bad
                )
            })
            .collect();
        println!(
            "vcan_acquire: repeat {}: sent {n} frames in {:.2} s; order {:?}; {}",
            r + 1,
            send_s,
            order.map(|w| names[w]),
            line.join(", ")
        );
    }
    for c in c_readers {
        c.finish();
    }

    // Agreement: every reader got every frame of every repeat, none bad, checksums equal.
    let mut problems = Vec::new();
    for (w, ds) in drains.iter().enumerate() {
        for (r, d) in ds.iter().enumerate() {
            if d.frames != n as u64 || d.bad != 0 || d.checksum != sums[r] {
                problems.push(format!(
                    "{} repeat {}: {} of {n} frames, {} bad, checksum {}",
                    names[w],
                    r + 1,
                    d.frames,
                    d.bad,
                    if d.checksum == sums[r] {
                        "equal"
                    } else {
                        "DIFFERS"
                    }
                ));
            }
        }
    }
    let agree = if problems.is_empty() {
        format!(
            "yes ({n} of {n} frames in each of {repeats} repeats for all three readers; bpc's decoded frames equal the encoded ones; the C checksums equal the sender's)"
        )
    } else {
        format!("NO ({})", problems.join("; "))
    };
    let times: Vec<Vec<f64>> = drains
        .iter()
        .map(|ds| ds.iter().map(|d| d.seconds).collect())
        .collect();
    let (bpc_rate, bpc_cell) = describe(n, &times[0]);
    for (w, peer) in [
        (1, "minimal C reader, one read() per frame"),
        (2, "C reader, recvmmsg (64 frames per call)"),
    ] {
        let (c_rate, c_cell) = describe(n, &times[w]);
        // The ratio of each repeat (the two readers on the same frames, one after the other),
        // then their median: steadier on a shared machine than the ratio of the medians.
        let paired: Vec<f64> = times[w].iter().zip(&times[0]).map(|(c, b)| c / b).collect();
        let ratio = median(&paired);
        let lo = paired.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = paired.iter().copied().fold(0.0, f64::max);
        let verdict = if ratio >= 0.8 { "met" } else { "MISSED" };
        println!(
            "vcan_acquire: bpc {} vs {peer} {}: {ratio:.2}× (median of the repeats' ratios, {lo:.2}–{hi:.2}; {:.2}× of the medians)",
            rate(bpc_rate),
            rate(c_rate),
            bpc_rate / c_rate
        );
        println!(
            "ROW\tADC stream acquisition over {iface} ({}): {n} FD frames read and decoded\t{bpc_cell}\t{peer}: {c_cell}\t{ratio:.2}× (median of the {repeats} repeats' ratios, {lo:.2}–{hi:.2}; target ≥ 0.8×: {verdict})\t{agree}\tci/bench.sh --only vcan_acquire",
            where_vcan()
        );
    }
    if !problems.is_empty() {
        eprintln!("vcan_acquire: disagreements: {}", problems.join("; "));
        std::process::exit(1);
    }
}
