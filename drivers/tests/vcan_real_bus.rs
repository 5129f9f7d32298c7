//! What a real bus does that a plain `vcan0` hides, on real kernel SocketCAN:
//!
//! - a transmit queue of 10 frames (`txqueuelen 10`, as on a real `can0`) in
//!   front of a link that drains at a bus's pace: `vcan2`, which `ci/vcan.sh`
//!   gives a `netem` queue of 10 frames at 1 Mbit/s. The kernel answers a
//!   sender that outpaces it with `ENOBUFS`; the drivers must wait it out
//!   (back-pressure), lose nothing and count it;
//! - `candump` logs written by can-utils itself (`candump -L`, the `-l` file
//!   format on stdout), with remote frames sent by `cansend`: they parse,
//!   format back to the same text, and replay (remote frames skipped, and said so).
//!
//! Part of the vcan suite (needs vcan2 as `ci/vcan.sh` makes it, and
//! can-utils):
//!
//! ```text
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_real_bus)
//! ```
//!
//! Real sockets need real time: the clock is not paused, and every wait has
//! a deadline whose message says what was missing.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bpc_drivers::can::candump::{LogFrame, format_line, parse_log, replay};
use bpc_drivers::can::node::{NodeId, SETPOINT_BASE};
use bpc_drivers::can::{AnyCanBus, CanBus, CanFrame, CanId, OpenOptions};
use bpc_drivers::dac::codec::Setpoints;
use bpc_drivers::dac::{DacConfig, DacDriver};
use bpc_drivers::selector::Selector;

/// The interface with a real-sized transmit queue.
const SHAPED: &str = "vcan2";
/// The interface the candump test uses.
const DUMPED: &str = "vcan1";
/// Deadline of any one expected frame or line (only reached on failure).
const WITHIN: Duration = Duration::from_secs(10);

fn open(iface: &str) -> AnyCanBus {
    let sel: Selector = format!("socketcan:{iface}").parse().unwrap();
    sel.open_can(&OpenOptions::fd()).unwrap_or_else(|e| {
        panic!("cannot open {iface}: {e}; run this suite through ci/vcan.sh (it makes {iface})")
    })
}

async fn next_frame(bus: &mut AnyCanBus, what: &str) -> CanFrame {
    match tokio::time::timeout(WITHIN, bus.recv()).await {
        Ok(Ok(f)) => f,
        Ok(Err(e)) => panic!("{what}: receive failed: {e}"),
        Err(_) => panic!("{what}: nothing arrived within {WITHIN:?}"),
    }
}

/// The DAC's 10 kHz setpoint stream, sent as fast as the host can, on an
/// interface that takes 10 frames and drains them at 1 Mbit/s: the kernel
/// says ENOBUFS many times, every setpoint still goes out, in order, and the
/// waits are counted. (Before back-pressure handling the first ENOBUFS was an
/// I/O error and the setpoint was lost.)
#[tokio::test]
async fn setpoints_faster_than_the_bus_wait_for_the_queue_and_lose_nothing() {
    const N: u64 = 400;
    let node = NodeId::DAC;
    let mut rx = open(SHAPED);
    let mut driver = DacDriver::new(open(SHAPED), node, DacConfig::default()).unwrap();
    for i in 1..=N {
        driver
            .write_setpoints([0.5, 1.0, 1.5, 2.0], i)
            .await
            .unwrap_or_else(|e| panic!("setpoint {i} of {N} on {SHAPED}: {e}"));
    }
    let s = driver.stats();
    assert!(
        s.tx_queue_full > 0,
        "{N} setpoints never filled {SHAPED}'s transmit queue of 10: is its qdisc \
         `netem rate 1mbit limit 10` (ci/vcan.sh)? {s:?}"
    );
    assert_eq!((s.frames_tx, s.bus_errors), (N, 0), "{s:?}");
    for i in 1..=N {
        let f = next_frame(&mut rx, &format!("setpoint {i} of {N}")).await;
        assert_eq!(f.id(), node.cob_id(SETPOINT_BASE), "{f}");
        assert_eq!(Setpoints::decode(&f).unwrap().sample_index, i, "in order");
    }
}

/// A line reader over a child's stdout, on its own thread.
fn lines_of(child: &mut std::process::Child) -> mpsc::Receiver<String> {
    let out = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

fn cansend(frame: &str) {
    let status = Command::new("cansend")
        .args([DUMPED, frame])
        .status()
        .unwrap_or_else(|e| panic!("cannot run cansend ({e}): install can-utils"));
    assert!(status.success(), "cansend {DUMPED} {frame}: {status}");
}

/// Kills the child when the test ends, passed or not.
struct Kill(std::process::Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test]
async fn a_log_written_by_candump_parses_formats_back_and_replays() {
    let mut tx = open(DUMPED);
    let mut child = Command::new("candump")
        .args(["-L", DUMPED])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("cannot run candump ({e}): install can-utils (ci/vcan.sh does in its guest)")
        });
    let lines = lines_of(&mut child);
    let _candump = Kill(child);

    // candump is listening once it prints a frame: send a marker until it does.
    let marker = CanFrame::classic(CanId::Standard(0x7F0), &[0x5A]).unwrap();
    let start = Instant::now();
    loop {
        tx.send(&marker).await.unwrap();
        match lines.recv_timeout(Duration::from_millis(50)) {
            Ok(_) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => assert!(
                start.elapsed() < WITHIN,
                "candump -L {DUMPED} printed nothing within {WITHIN:?}"
            ),
            Err(mpsc::RecvTimeoutError::Disconnected) => panic!("candump exited"),
        }
    }

    let std = |id| CanId::Standard(id);
    let ours = [
        CanFrame::classic(std(0x123), &[0xDE, 0xAD, 0xBE, 0xEF, 1, 2, 3, 4]).unwrap(),
        CanFrame::classic(CanId::Extended(0x1F33_4455), &[0x11, 0x22, 0x33]).unwrap(),
        // PROTOCOL.md §3.4's stream example: FD with BRS, 24 bytes.
        CanFrame::fd(
            std(0x190),
            &[
                0x02, 0x01, 0x00, 0x01, 0x00, 0x01, 0, 0, 0, 0, 0x01, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF,
                0xFF, 0x7F, 0x01, 0x00, 0x80, 0, 0,
            ],
            true,
        )
        .unwrap(),
        CanFrame::fd(std(0x191), &[7; 12], false).unwrap(),
        CanFrame::classic(std(0x080), &[]).unwrap(),
    ];
    for f in &ours {
        tx.send(f).await.unwrap();
    }
    for rtr in ["123#R", "123#R5", "1F334455#R"] {
        cansend(rtr);
    }
    let closing = CanFrame::classic(std(0x7FF), &[0xC1, 0x05, 0xED]).unwrap();
    tx.send(&closing).await.unwrap();

    // Everything candump printed up to the closing marker, markers dropped.
    let mut text = Vec::new();
    loop {
        let line = lines.recv_timeout(WITHIN).unwrap_or_else(|e| {
            panic!("candump's line after {text:?} did not come within {WITHIN:?}: {e}")
        });
        if line.ends_with(" 7FF#C105ED") {
            break;
        }
        if !line.ends_with(" 7F0#5A") {
            text.push(line);
        }
    }
    let log = parse_log(&text.join("\n"));
    assert!(log.rejected.is_empty(), "{:?}", log.rejected);
    assert_eq!(log.lines.len(), 8, "{text:#?}");
    // Every line formats back to exactly what can-utils wrote.
    for (line, original) in log.lines.iter().zip(&text) {
        assert_eq!(&format_line(line), original);
        assert_eq!(line.interface, DUMPED);
    }
    assert!(
        log.lines
            .windows(2)
            .all(|w| w[0].timestamp <= w[1].timestamp)
    );
    for (line, want) in log.lines.iter().zip(&ours) {
        assert_eq!(line.frame.as_data(), Some(want), "{line:?}");
    }
    let remote = |l: &LogFrame| match l {
        LogFrame::Remote { id, dlc, len8_dlc } => (*id, *dlc, *len8_dlc),
        other => panic!("expected a remote frame, got {other:?}"),
    };
    assert_eq!(remote(&log.lines[5].frame), (std(0x123), 0, None));
    assert_eq!(remote(&log.lines[6].frame), (std(0x123), 5, None));
    assert_eq!(
        remote(&log.lines[7].frame),
        (CanId::Extended(0x1F33_4455), 0, None)
    );

    // Replayed on the bus: the data frames, in order; the remote frames
    // skipped and reported; nothing else (the closing marker comes next).
    let mut rx = open(DUMPED);
    let report = replay(&mut tx, &log.lines).await.unwrap();
    assert_eq!((report.sent, report.skipped()), (5, 3), "{report:?}");
    tx.send(&closing).await.unwrap();
    for want in &ours {
        assert_eq!(&next_frame(&mut rx, "a replayed frame").await, want);
    }
    assert_eq!(next_frame(&mut rx, "the closing marker").await, closing);
}
