//! The GCS driver against scripted controllers, over in-memory duplex streams
//! (paused tokio time) and over a real pseudo-terminal pair. Every expected
//! request and every reply is written out as the E-727 manual shows them.

mod serial_peer;

use std::time::Duration;

/// The deadline of every request over real I/O in these tests (pseudo-terminals,
/// loopback TCP): generous for a loaded machine, never what a test measures. A
/// request that runs out fails with the driver's Timeout, which names the command.
const REAL_IO: Duration = Duration::from_secs(10);

use bpc_drivers::device::{Axis, TipTilt};
use bpc_drivers::error::{Error, ErrorKind};
use bpc_drivers::gcs::{GcsConfig, GcsDriver, GcsError, GcsErrorCode};
use serial_peer::{Step, duplex, queue_connector, spawn_peer};
use tokio::time::Instant;

/// What the driver reads on every new link before the first request (an
/// E-727 in µrad with 3 axes, ±5 mrad travel, no `ONL`), then `rest`.
fn on_connect(rest: Vec<Step>) -> Vec<Step> {
    let mut steps = vec![
        Step::Expect(b"HLP?\n"),
        Step::Send(
            b"The following commands are available: \n*IDN? Get Device Identification \n\
              PUN? [{<AxisID>}] Get Position Unit (\xb5rad) \nend of help\n",
        ),
        Step::Expect(b"ERR?\n"),
        Step::Send(b"0\n"),
        Step::Expect(b"SAI?\n"),
        Step::Send(b"1 \n2 \n3\n"),
        Step::Expect(b"ERR?\n"),
        Step::Send(b"0\n"),
        Step::Expect(b"PUN? 1 2\n"),
        Step::Send(b"1=\xb5rad \n2=\xb5rad\n"),
        Step::Expect(b"ERR?\n"),
        Step::Send(b"0\n"),
        Step::Expect(b"TMN? 1 2\n"),
        Step::Send(b"1=-5000 \n2=-5000\n"),
        Step::Expect(b"ERR?\n"),
        Step::Send(b"0\n"),
        Step::Expect(b"TMX? 1 2\n"),
        Step::Send(b"1=5000 \n2=5000\n"),
        Step::Expect(b"ERR?\n"),
        Step::Send(b"0\n"),
    ];
    steps.extend(rest);
    steps
}

/// Requests and replies of [`on_connect`].
const CONNECT_TX: u64 = 10;
const CONNECT_RX: u64 = 10;

fn config() -> GcsConfig {
    GcsConfig {
        travel_rad: (-5e-3, 5e-3),
        ..GcsConfig::e727_tip_tilt()
    }
}

#[tokio::test(start_paused = true)]
async fn normal_operation_covers_every_tip_tilt_call() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"*IDN?\n"),
            Step::Send(
                b"(c)2015 Physik Instrumente (PI) GmbH & Co. KG, E-727, 0115012345, 13.21.00.09\n",
            ),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"SAI?\n"),
            Step::Send(b"1 \n2 \n3 \n4\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"SVO 1 1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"MOV 1 12.5\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ONT? 1\n"),
            Step::Send(b"1=1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"POS? 2\n"),
            Step::Send(b"2=-3.2500000e+00\r\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"VOL? 2\n"),
            Step::Send(b"2=42.125\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"TMN? 1\n"),
            Step::Send(b"1=-1500.000\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"TMX? 1\n"),
            Step::Send(b"1=1500.000\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"SVO 2 0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"SVA 2 50\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    let id = d.identify().await.unwrap();
    assert_eq!(id.model, "E-727");
    assert_eq!(id.serial, "0115012345");
    assert_eq!(d.axes().await.unwrap().len(), 4);
    d.set_servo(Axis::X, true).await.unwrap();
    d.move_to(Axis::X, 12.5e-6).await.unwrap();
    assert!(d.on_target(Axis::X).await.unwrap());
    assert_eq!(d.position(Axis::Y).await.unwrap(), -3.25e-6);
    assert_eq!(d.voltage(Axis::Y).await.unwrap(), 42.125);
    assert_eq!(d.range(Axis::X).await.unwrap(), (-1.5e-3, 1.5e-3));
    d.set_servo(Axis::Y, false).await.unwrap();
    d.set_voltage(Axis::Y, 50.0).await.unwrap();
    peer.await.unwrap().unwrap();
    let s = d.stats();
    // 7 queries and 4 commands, each followed by ERR?.
    assert_eq!(s.frames_tx, CONNECT_TX + 22);
    assert_eq!(s.frames_rx, CONNECT_RX + 18);
    assert_eq!(
        (s.protocol_errors, s.timeouts, s.device_errors, s.reconnects),
        (0, 0, 0, 0)
    );
    assert!(s.bytes_rx > 100 && s.bytes_tx > 80, "{s:?}");
    let setup = d.setup().unwrap();
    assert_eq!(setup.units[0].as_deref(), Some("µrad"));
    assert_eq!(setup.travel_rad[1], (-5e-3, 5e-3));
    assert!(!setup.put_online);
}

#[tokio::test(start_paused = true)]
async fn driver_specific_calls_beyond_the_trait() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"SVO? 1\n"),
            Step::Send(b"1=1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"SVA? 2\n"),
            Step::Send(b"2=12.000\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // move_by reads the target first, then sends the relative move.
            Step::Expect(b"MOV? 1\n"),
            Step::Send(b"1=100.000\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"MVR 1 -50\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // 4.9 mrad + 0.2 mrad would leave the 5 mrad travel: refused.
            Step::Expect(b"MOV? 1\n"),
            Step::Send(b"1=4900\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // ATZ runs in the background: ATZ? polls until it says 1.
            Step::Expect(b"ATZ 2 0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ATZ? 2\n"),
            Step::Send(b"2=0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ATZ? 2\n"),
            Step::Send(b"2=1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"10\n"),
            // An ATZ that never completes.
            Step::Expect(b"ATZ 1 0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ATZ? 1\n"),
            Step::Send(b"1=0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"ATZ? 1\n"),
            Step::Send(b"1=0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert!(d.servo(Axis::X).await.unwrap());
    assert_eq!(d.open_loop_output(Axis::Y).await.unwrap(), 12.0);
    d.move_by(Axis::X, -50e-6).await.unwrap();
    let e = d.move_by(Axis::X, 0.2e-3).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    let mut polls = Vec::new();
    d.auto_zero_with_progress(Axis::Y, 0.0, |t| polls.push(t))
        .await
        .unwrap();
    assert_eq!(polls, vec![Duration::from_millis(100)], "one poll said 0");
    assert_eq!(
        d.last_error().await.unwrap(),
        GcsErrorCode::ControllerStopped
    );
    d.set_auto_zero_timeout(Duration::from_millis(150)).unwrap();
    let e = d.auto_zero(Axis::X, 0.0).await.unwrap_err();
    assert!(
        matches!(&e, GcsError::NotCompleted { command, .. } if command == "ATZ 1 0"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert!(e.to_string().contains("did not complete"), "{e}");
    peer.await.unwrap().unwrap();
}

#[tokio::test(start_paused = true)]
async fn controller_error_codes_become_typed_errors() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"MOV 1 2000\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"7\n"),
            Step::Expect(b"SVA 1 120\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"302\n"),
            Step::Expect(b"SVA 1 10\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"79\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    let e = d.move_to(Axis::X, 2e-3).await.unwrap_err();
    assert!(
        matches!(&e, GcsError::Device { code: GcsErrorCode::PositionOutOfLimits, command } if command == "MOV 1 2000"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    let e = d.set_voltage(Axis::X, 120.0).await.unwrap_err();
    assert!(matches!(
        e,
        GcsError::Device {
            code: GcsErrorCode::VoltageOutOfLimits,
            ..
        }
    ));
    assert!(e.to_string().contains("voltage out of limits"), "{e}");
    let e = d.set_voltage(Axis::X, 10.0).await.unwrap_err();
    assert!(matches!(
        e,
        GcsError::Device {
            code: GcsErrorCode::OpenLoopWhileServoOn,
            ..
        }
    ));
    assert_eq!(e.kind(), ErrorKind::Device);
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().device_errors, 3);
}

#[tokio::test(start_paused = true)]
async fn out_of_range_requests_are_refused_before_sending() {
    let (host, device) = duplex();
    // The first bytes the controller sees are the connect sequence and the
    // POS? after the refusals.
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    let e = d.move_to(Axis::X, 0.01).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert!(e.to_string().contains("nothing was sent"), "{e}");
    assert_eq!(
        d.set_voltage(Axis::X, 200.0).await.unwrap_err().kind(),
        ErrorKind::OutOfRange
    );
    assert_eq!(
        d.move_to(Axis::X, f64::NAN).await.unwrap_err().kind(),
        ErrorKind::InvalidInput
    );
    assert_eq!(d.position(Axis::X).await.unwrap(), 0.0);
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().frames_tx, CONNECT_TX + 2);
}

#[tokio::test(start_paused = true)]
async fn silent_controller_times_out_and_err_query_explains_rejected_queries() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            // Plain timeout: no reply, ERR? says nothing is wrong.
            Step::Expect(b"POS? 1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // A query the controller rejected: silence, then ERR? = 15.
            Step::Expect(b"POS? 1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"15\n"),
            // A command whose ERR? never comes back.
            Step::Expect(b"SVO 1 1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Silent,
        ]),
    );
    let cfg = config();
    let timeout = cfg.request_timeout;
    let mut d = GcsDriver::new(queue_connector(vec![host]), cfg).unwrap();
    let start = Instant::now();
    let e = d.position(Axis::X).await.unwrap_err();
    assert!(
        matches!(e, GcsError::Timeout { ref command, .. } if command == "POS? 1"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert!(start.elapsed() >= timeout);
    let e = d.position(Axis::X).await.unwrap_err();
    assert!(
        matches!(
            e,
            GcsError::Device {
                code: GcsErrorCode::InvalidAxis,
                ..
            }
        ),
        "{e:?}"
    );
    let e = d.set_servo(Axis::X, true).await.unwrap_err();
    assert!(
        matches!(e, GcsError::Timeout { ref command, .. } if command == "SVO 1 1"),
        "{e:?}"
    );
    let s = d.stats();
    assert_eq!(s.timeouts, 3);
    assert_eq!(s.device_errors, 1);
    drop(d);
    peer.await.unwrap().unwrap();
}

#[tokio::test(start_paused = true)]
async fn garbage_and_truncated_replies_lose_no_good_reply() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"POS? 1\n"),
            // Line noise, a corrupt line, then the real reply.
            Step::Send(b"\xff\x00\n1=9\xfe9\n1=0.5\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // A truncated reply (no LF) then silence: the driver times out,
            // asks ERR?, and the stale half line must not poison what follows.
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=0."),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=0.75\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // Leading noise on the reply line itself is stripped.
            Step::Expect(b"ONT? 1\n"),
            Step::Send(b"\x00\x001=0\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            // Nothing but garbage: a protocol error that says so, not a
            // bare timeout.
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=\x80\x81\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert_eq!(d.position(Axis::X).await.unwrap(), 0.5e-6);
    assert_eq!(d.stats().protocol_errors, 2);
    let e = d.position(Axis::X).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert_eq!(d.position(Axis::X).await.unwrap(), 0.75e-6);
    assert!(!d.on_target(Axis::X).await.unwrap());
    let e = d.position(Axis::X).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Protocol, "{e:?}");
    assert!(e.to_string().contains("not cp1252 text"), "{e}");
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().protocol_errors, 4);
}

#[tokio::test(start_paused = true)]
async fn late_replies_after_a_timeout_do_not_answer_the_next_request() {
    let (host, device) = duplex();
    let late_sent = std::sync::Arc::new(tokio::sync::Notify::new());
    let peer = spawn_peer(
        device,
        on_connect(vec![
            // The controller answers 2.5 s late, after both the POS? deadline
            // (1 s) and the follow-up ERR? deadline (2 s) have passed.
            Step::Expect(b"POS? 1\n"),
            Step::Delay(Duration::from_millis(2500)),
            Step::Send(b"1=5\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Signal(late_sent.clone()),
            // The next POS? must get its own answer, not the stale `1=5`.
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=7\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert_eq!(
        d.position(Axis::X).await.unwrap_err().kind(),
        ErrorKind::Timeout
    );
    // The host polls again after the late lines have arrived.
    late_sent.notified().await;
    assert_eq!(d.position(Axis::X).await.unwrap(), 7e-6);
    peer.await.unwrap().unwrap();
    let s = d.stats();
    assert_eq!(s.timeouts, 2);
    assert_eq!(s.protocol_errors, 1, "the stale bytes were discarded once");
}

#[tokio::test(start_paused = true)]
async fn disconnect_is_reported_then_the_next_request_reconnects() {
    let (host1, device1) = duplex();
    let (host2, device2) = duplex();
    let peer1 = spawn_peer(
        device1,
        on_connect(vec![Step::Expect(b"POS? 1\n"), Step::Close]),
    );
    // The new link is read anew before the retried request.
    let peer2 = spawn_peer(
        device2,
        on_connect(vec![
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=2\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
            Step::Close,
        ]),
    );
    let mut d = GcsDriver::new(queue_connector(vec![host1, host2]), config()).unwrap();
    let e = d.position(Axis::X).await.unwrap_err();
    assert!(
        matches!(e, GcsError::Disconnected { ref command, .. } if command == "POS? 1"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(e.kind().is_transient());
    assert!(!d.is_connected());
    peer1.await.unwrap().unwrap();
    assert_eq!(d.position(Axis::X).await.unwrap(), 2e-6);
    assert_eq!(d.stats().reconnects, 1);
    peer2.await.unwrap().unwrap();
    // Second link closed as well, and the connector has nothing left.
    assert_eq!(
        d.position(Axis::X).await.unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    let e = d.position(Axis::X).await.unwrap_err();
    assert!(matches!(e, GcsError::Transport(_)), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
}

#[tokio::test(start_paused = true)]
async fn a_stuck_write_times_out_and_the_next_request_starts_on_a_new_link() {
    // A 4-byte pipe the controller never reads: the first line the driver
    // writes on it (`HLP?` of the connect sequence) cannot go out.
    let (stuck_host, _stuck_device) = tokio::io::duplex(4);
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        on_connect(vec![
            Step::Expect(b"POS? 1\n"),
            Step::Send(b"1=1\n"),
            Step::Expect(b"ERR?\n"),
            Step::Send(b"0\n"),
        ]),
    );
    let mut d =
        GcsDriver::new(queue_connector(vec![Box::new(stuck_host), host]), config()).unwrap();
    let e = d.move_to(Axis::X, 12.5e-6).await.unwrap_err();
    assert!(
        matches!(e, GcsError::Timeout { ref command, .. } if command == "HLP?"),
        "{e:?}"
    );
    assert!(
        !d.is_connected(),
        "a half-written line leaves the link unusable"
    );
    assert_eq!(d.position(Axis::X).await.unwrap(), 1e-6);
    peer.await.unwrap().unwrap();
    assert_eq!((d.stats().timeouts, d.stats().reconnects), (1, 1));
}

#[test]
fn invalid_config_is_rejected_up_front() {
    let cfg = GcsConfig {
        units_per_rad: 0.0,
        ..GcsConfig::e727_tip_tilt()
    };
    let e = GcsDriver::new(queue_connector(vec![]), cfg).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::InvalidInput);
    let cfg = GcsConfig {
        travel_rad: (1.0, -1.0),
        ..GcsConfig::e727_tip_tilt()
    };
    assert!(GcsDriver::new(queue_connector(vec![]), cfg).is_err());
}

#[cfg(unix)]
mod pty {
    use super::*;
    use bpc_drivers::serial::BoxedStream;
    use tokio_serial::SerialStream;

    /// Real time here: a pseudo-terminal moves bytes through the kernel's tty
    /// layer asynchronously, so a paused clock could fire the deadline before
    /// the bytes arrive. The timeout is only hit if the test fails.
    #[tokio::test]
    async fn normal_operation_over_a_pseudo_terminal() {
        let (host, device) = SerialStream::pair().unwrap();
        let peer = spawn_peer(
            device,
            on_connect(vec![
                Step::Expect(b"*IDN?\n"),
                Step::Send(b"(c)2015 Physik Instrumente (PI) GmbH & Co. KG, E-727, 0115012345, 13.21.00.09\n"),
                Step::Expect(b"ERR?\n"),
                Step::Send(b"0\n"),
                Step::Expect(b"SVO 1 1\n"),
                Step::Expect(b"ERR?\n"),
                Step::Send(b"0\n"),
                Step::Expect(b"POS? 1\n"),
                Step::Send(b"1=12.5\r\n"),
                Step::Expect(b"ERR?\n"),
                Step::Send(b"0\n"),
                Step::Expect(b"MOV 2 -7\n"),
                Step::Expect(b"ERR?\n"),
                Step::Send(b"7\n"),
            ]),
        );
        let cfg = GcsConfig {
            request_timeout: REAL_IO,
            ..config()
        };
        let boxed: BoxedStream = Box::new(host);
        let mut d = GcsDriver::new(queue_connector(vec![boxed]), cfg).unwrap();
        assert_eq!(d.identify().await.unwrap().firmware, "13.21.00.09");
        d.set_servo(Axis::X, true).await.unwrap();
        assert_eq!(d.position(Axis::X).await.unwrap(), 12.5e-6);
        let e = d.move_to(Axis::Y, -7e-6).await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::OutOfRange);
        peer.await.unwrap().unwrap();
    }

    /// Nobody answers on the pty: the paused clock runs the deadline out.
    #[tokio::test(start_paused = true)]
    async fn silent_pseudo_terminal_times_out() {
        let (host, device) = SerialStream::pair().unwrap();
        let boxed: BoxedStream = Box::new(host);
        let mut d = GcsDriver::new(queue_connector(vec![boxed]), config()).unwrap();
        let e = d.on_target(Axis::X).await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout);
        // The connect sequence's HLP? and the follow-up ERR? both timed out.
        assert_eq!(d.stats().timeouts, 2);
        drop(device);
    }

    /// The device end goes away: the host sees the link fail, not a hang.
    #[tokio::test]
    async fn closed_pseudo_terminal_is_a_disconnect() {
        let (host, device) = SerialStream::pair().unwrap();
        let peer = spawn_peer(device, vec![Step::Expect(b"HLP?\n"), Step::Close]);
        let cfg = GcsConfig {
            request_timeout: REAL_IO,
            ..config()
        };
        let boxed: BoxedStream = Box::new(host);
        let mut d = GcsDriver::new(queue_connector(vec![boxed]), cfg).unwrap();
        let e = d.on_target(Axis::X).await.unwrap_err();
        peer.await.unwrap().unwrap();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e:?}");
    }
}

/// The E-727's TCP interface (port 50000 on the controller; an ephemeral port
/// here). Real time: loopback TCP delivers through the kernel. The controller
/// drops the first connection; the driver reconnects through the
/// `TcpConnector` and the second connection serves the retry.
#[tokio::test]
async fn tcp_link_reconnects_after_the_controller_drops_it() {
    use bpc_drivers::serial::TcpConnector;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = tokio::spawn(async move {
        let (first, _) = listener.accept().await.unwrap();
        spawn_peer(
            first,
            on_connect(vec![Step::Expect(b"ONT? 1\n"), Step::Close]),
        )
        .await
        .unwrap()?;
        let (second, _) = listener.accept().await.unwrap();
        spawn_peer(
            second,
            on_connect(vec![
                Step::Expect(b"ONT? 1\n"),
                Step::Send(b"1=1\n"),
                Step::Expect(b"ERR?\n"),
                Step::Send(b"0\n"),
            ]),
        )
        .await
        .unwrap()
    });
    let connector = TcpConnector {
        host: "127.0.0.1".into(),
        port,
        connect_timeout: REAL_IO,
    };
    let cfg = GcsConfig {
        request_timeout: REAL_IO,
        ..config()
    };
    let mut d = GcsDriver::new(connector, cfg).unwrap();
    let e = d.on_target(Axis::X).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e:?}");
    assert!(d.on_target(Axis::X).await.unwrap());
    assert_eq!(d.stats().reconnects, 1);
    server.await.unwrap().unwrap();
}
