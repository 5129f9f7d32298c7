//! The SHOT stage driver against scripted controllers, over in-memory duplex
//! streams (paused tokio time) and over a real pseudo-terminal pair. Requests
//! and replies are written out as the SHOT-302GS manual shows them.

mod serial_peer;

use std::time::Duration;

/// The deadline of every request over real I/O in these tests (pseudo-terminals,
/// loopback TCP): generous for a loaded machine, never what a test measures. A
/// request that runs out fails with the driver's Timeout, which names the command.
const REAL_IO: Duration = Duration::from_secs(10);

use bpc_drivers::device::TranslationStage;
use bpc_drivers::error::{Error, ErrorKind};
use bpc_drivers::shot::{AxisScale, ShotConfig, ShotDriver, ShotError, ShotModel};
use serial_peer::{Step, duplex, queue_connector, spawn_peer};
use tokio::time::Instant;

use Step::{Expect, Send};

fn config() -> ShotConfig {
    ShotConfig::shot302_axis1()
}

#[tokio::test(start_paused = true)]
async fn normal_operation_covers_every_stage_call() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        vec![
            Expect(b"?:V\r\n"),
            Send(b"V1.00\r\n"),
            // home: H:, then poll until ready.
            Expect(b"H:1\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"B\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            // absolute move to 10 mm = 5000 pulses.
            Expect(b"A:1+P5000\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"B\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"Q:\r\n"),
            Send(b"      5000,         0,K,K,R\r\n"),
            // position.
            Expect(b"Q:\r\n"),
            Send(b"      5000,         0,K,K,R\r\n"),
            // relative move by -2 mm: read position, then M:.
            Expect(b"Q:\r\n"),
            Send(b"      5000,         0,K,K,R\r\n"),
            Expect(b"M:1-P1000\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"Q:\r\n"),
            Send(b"      4000,         0,K,K,R\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"L:1\r\n"),
            Send(b"OK\r\n"),
            Expect(b"D:1S100F1000R200\r\n"),
            Send(b"OK\r\n"),
            Expect(b"L:E\r\n"),
            Send(b"OK\r\n"),
        ],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert_eq!(d.version().await.unwrap(), "V1.00");
    let start = Instant::now();
    d.home().await.unwrap();
    // One busy poll means one poll interval of (paused) time went by.
    assert_eq!(start.elapsed(), config().poll_interval);
    d.move_absolute(0.01).await.unwrap();
    assert_eq!(d.position().await.unwrap(), 0.01);
    d.move_relative(-0.002).await.unwrap();
    assert!(!d.is_busy().await.unwrap());
    d.stop().await.unwrap();
    d.set_speed(100, 1000, 200).await.unwrap();
    d.emergency_stop().await.unwrap();
    peer.await.unwrap().unwrap();
    let s = d.stats();
    assert_eq!(s.frames_tx, 19);
    assert_eq!(s.frames_rx, 19);
    assert_eq!(
        (s.protocol_errors, s.timeouts, s.device_errors, s.reconnects),
        (0, 0, 0, 0)
    );
}

#[tokio::test(start_paused = true)]
async fn ng_and_limit_sensor_are_device_errors() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        vec![
            Expect(b"A:1+P5000\r\n"),
            Send(b"NG\r\n"),
            Expect(b"A:1+P25000\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"Q:\r\n"),
            Send(b"     12000,         0,K,L,R\r\n"),
        ],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), config()).unwrap();
    let e = d.move_absolute(0.01).await.unwrap_err();
    assert!(
        matches!(&e, ShotError::Rejected { command } if command == "A:1+P5000"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Device);
    let e = d.move_absolute(0.05).await.unwrap_err();
    assert!(matches!(e, ShotError::LimitSensor { axis: 1, .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().device_errors, 2);
}

#[tokio::test(start_paused = true)]
async fn out_of_travel_moves_are_refused_before_sending() {
    let (host, device) = duplex();
    // Only the Q: of the relative move reaches the controller.
    let peer = spawn_peer(
        device,
        vec![Expect(b"Q:\r\n"), Send(b"      5000,         0,K,K,R\r\n")],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), config()).unwrap();
    let e = d.move_absolute(0.06).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert!(e.to_string().contains("nothing was sent"), "{e}");
    assert_eq!(
        d.move_absolute(-1e-3).await.unwrap_err().kind(),
        ErrorKind::OutOfRange
    );
    assert_eq!(
        d.move_absolute(f64::NAN).await.unwrap_err().kind(),
        ErrorKind::InvalidInput
    );
    // 10 mm + 45 mm would leave the 50 mm travel.
    assert_eq!(
        d.move_relative(0.045).await.unwrap_err().kind(),
        ErrorKind::OutOfRange
    );
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().frames_tx, 1);
}

#[tokio::test(start_paused = true)]
async fn silent_controller_and_overrunning_move_time_out() {
    let (host, device) = duplex();
    let cfg = ShotConfig {
        move_timeout: Duration::from_millis(200),
        ..config()
    };
    let poll = cfg.poll_interval;
    assert_eq!(poll, Duration::from_millis(50));
    let mut steps = vec![
        // No reply at all.
        Expect(b"Q:\r\n"),
        // A move that never finishes: polls at 0, 50, 100, 150, 200 ms, then stop.
        Expect(b"A:1+P100\r\n"),
        Send(b"OK\r\n"),
        Expect(b"G:\r\n"),
        Send(b"OK\r\n"),
    ];
    for _ in 0..5 {
        steps.push(Expect(b"!:\r\n"));
        steps.push(Send(b"B\r\n"));
    }
    steps.push(Expect(b"L:1\r\n"));
    steps.push(Send(b"OK\r\n"));
    let peer = spawn_peer(device, steps);
    let mut d = ShotDriver::new(queue_connector(vec![host]), cfg).unwrap();
    let start = Instant::now();
    let e = d.position().await.unwrap_err();
    assert!(
        matches!(&e, ShotError::Timeout { command, .. } if command == "Q:"),
        "{e:?}"
    );
    assert_eq!(start.elapsed(), Duration::from_secs(1));
    let e = d.move_absolute(0.0002).await.unwrap_err();
    assert!(
        matches!(&e, ShotError::Timeout { command, .. } if command == "A:1+P100"),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Timeout);
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().timeouts, 2);
}

#[tokio::test(start_paused = true)]
async fn a_move_whose_poll_fails_is_stopped() {
    let (host1, device1) = duplex();
    let (host2, device2) = duplex();
    let peer1 = spawn_peer(
        device1,
        vec![
            // Poll unanswered: the driver stops the axis on the same link.
            Expect(b"A:1+P100\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Expect(b"L:1\r\n"),
            Send(b"OK\r\n"),
            // Link lost during the poll: the stop goes out on a new link.
            Expect(b"A:1+P200\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Step::Close,
        ],
    );
    let peer2 = spawn_peer(device2, vec![Expect(b"L:1\r\n"), Send(b"OK\r\n")]);
    let mut d = ShotDriver::new(queue_connector(vec![host1, host2]), config()).unwrap();
    let e = d.move_absolute(0.0002).await.unwrap_err();
    assert!(
        matches!(&e, ShotError::Timeout { command, .. } if command == "!:"),
        "{e:?}"
    );
    let e = d.move_absolute(0.0004).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e:?}");
    peer1.await.unwrap().unwrap();
    peer2.await.unwrap().unwrap();
    assert_eq!(d.stats().reconnects, 1);
}

#[tokio::test(start_paused = true)]
async fn garbage_and_truncated_replies_lose_no_good_reply() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        vec![
            // A noise-only line and leading noise on the good line.
            Expect(b"!:\r\n"),
            Send(b"\xff\xfe\r\n\x00\x00R\r\n"),
            // A truncated status line, then silence: timeout.
            Expect(b"Q:\r\n"),
            Send(b"      50"),
            // The stale half line must not merge with the next reply.
            Expect(b"Q:\r\n"),
            Send(b"      5000,         0,K,K,R\r\n"),
            // A malformed reply is a protocol error that quotes it.
            Expect(b"Q:\r\n"),
            Send(b"5000;0;K;K;R\r\n"),
            Expect(b"!:\r\n"),
            Send(b"B\r\n"),
        ],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert!(!d.is_busy().await.unwrap());
    assert_eq!(d.stats().protocol_errors, 2);
    assert_eq!(d.position().await.unwrap_err().kind(), ErrorKind::Timeout);
    assert_eq!(d.position().await.unwrap(), 0.01);
    let e = d.position().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert!(e.to_string().contains("5000;0;K;K;R"), "{e}");
    assert!(d.is_busy().await.unwrap());
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().protocol_errors, 3);
}

#[tokio::test(start_paused = true)]
async fn a_late_reply_does_not_answer_the_next_request() {
    let (host, device) = duplex();
    let late_sent = std::sync::Arc::new(tokio::sync::Notify::new());
    let peer = spawn_peer(
        device,
        vec![
            Expect(b"!:\r\n"),
            Step::Delay(Duration::from_millis(1500)),
            Send(b"B\r\n"),
            Step::Signal(late_sent.clone()),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
        ],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), config()).unwrap();
    assert_eq!(d.is_busy().await.unwrap_err().kind(), ErrorKind::Timeout);
    // The host polls again after the late "B" has arrived.
    late_sent.notified().await;
    // Without discarding the late "B" this would read busy.
    assert!(!d.is_busy().await.unwrap());
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().protocol_errors, 1);
}

#[tokio::test(start_paused = true)]
async fn disconnect_is_reported_then_the_next_request_reconnects() {
    let (host1, device1) = duplex();
    let (host2, device2) = duplex();
    let peer1 = spawn_peer(device1, vec![Expect(b"!:\r\n"), Step::Close]);
    let peer2 = spawn_peer(device2, vec![Expect(b"!:\r\n"), Send(b"B\r\n")]);
    let mut d = ShotDriver::new(queue_connector(vec![host1, host2]), config()).unwrap();
    let e = d.is_busy().await.unwrap_err();
    assert!(matches!(e, ShotError::Disconnected { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(!d.is_connected());
    peer1.await.unwrap().unwrap();
    assert!(d.is_busy().await.unwrap());
    assert_eq!(d.stats().reconnects, 1);
    peer2.await.unwrap().unwrap();
}

#[test]
fn invalid_config_is_rejected_up_front() {
    for cfg in [
        ShotConfig {
            axis: 0,
            ..config()
        },
        ShotConfig {
            pulses_per_m: -1.0,
            ..config()
        },
        ShotConfig {
            travel_m: (0.1, 0.0),
            ..config()
        },
        ShotConfig {
            move_timeout: Duration::ZERO,
            ..config()
        },
    ] {
        let e = ShotDriver::new(queue_connector(vec![]), cfg).err().unwrap();
        assert_eq!(e.kind(), ErrorKind::InvalidInput);
    }
}

/// A SHOT-702 driving its stage on axis 1 and a second stage on axis 2.
fn shot702_both_axes() -> ShotConfig {
    ShotConfig {
        other_axes: vec![AxisScale {
            axis: 2,
            pulses_per_m: 500_000.0,
            travel_m: (-0.01, 0.01),
        }],
        ..ShotConfig::shot702_axis1()
    }
}

#[tokio::test(start_paused = true)]
async fn both_axis_moves_use_the_w_form() {
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        vec![
            // To 10 mm on axis 1 and -2 mm on axis 2 in one command.
            Expect(b"A:W+P5000-P1000\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"Q:\r\n"),
            Send(b"      5000,-     1000,K,K,R\r\n"),
            // By +2 mm on axis 1 only: the present positions, then M:W.
            Expect(b"Q:\r\n"),
            Send(b"      5000,-     1000,K,K,R\r\n"),
            Expect(b"M:W+P1000+P0\r\n"),
            Send(b"OK\r\n"),
            Expect(b"G:\r\n"),
            Send(b"OK\r\n"),
            Expect(b"!:\r\n"),
            Send(b"R\r\n"),
            Expect(b"Q:\r\n"),
            Send(b"      6000,-     1000,K,M,R\r\n"),
        ],
    );
    let mut d = ShotDriver::new(queue_connector(vec![host]), shot702_both_axes()).unwrap();
    d.move_all_absolute(&[0.01, -0.002]).await.unwrap();
    // Axis 2 ended on a limit sensor (ACK2 `M`).
    let e = d.move_all_relative(&[0.002, 0.0]).await.unwrap_err();
    assert!(matches!(e, ShotError::LimitSensor { axis: 2, .. }), "{e:?}");
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().frames_tx, 9);
}

#[tokio::test(start_paused = true)]
async fn both_axis_moves_are_checked_before_anything_is_sent() {
    let (host, device) = duplex();
    let peer = spawn_peer(device, vec![]);
    let mut d = ShotDriver::new(queue_connector(vec![host]), shot702_both_axes()).unwrap();
    // Axis 2's travel is ±10 mm.
    let e = d.move_all_absolute(&[0.01, 0.02]).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange, "{e}");
    // A SHOT-702 has two axes: two positions.
    let e = d.move_all_absolute(&[0.01]).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidInput, "{e}");
    // Axis 2 unconfigured.
    let mut alone = ShotDriver::new(queue_connector(vec![]), ShotConfig::shot702_axis1()).unwrap();
    let e = alone.move_all_absolute(&[0.01, 0.0]).await.unwrap_err();
    assert!(e.to_string().contains("other_axes"), "{e}");
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().frames_tx, 0);
}

#[tokio::test(start_paused = true)]
async fn targets_beyond_the_models_pulse_range_are_refused_before_sending() {
    // A SHOT-702 takes ±268 435 455 pulses. With 1 pulse per µm and ±200 m of
    // travel every position is in range, but a move across the travel is
    // 400 000 000 pulses: refused, only the Q: that reads the position is sent.
    let (host, device) = duplex();
    let peer = spawn_peer(
        device,
        vec![Expect(b"Q:\r\n"), Send(b"-200000000,         0,K,K,R\r\n")],
    );
    let cfg = ShotConfig {
        pulses_per_m: 1e6,
        travel_m: (-200.0, 200.0),
        ..ShotConfig::shot702_axis1()
    };
    let mut d = ShotDriver::new(queue_connector(vec![host]), cfg.clone()).unwrap();
    let e = d.move_relative(400.0).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert_eq!(
        e.to_string(),
        "axis 1: 400000000 pulses is beyond the SHOT-702's ±268435455; nothing was sent"
    );
    peer.await.unwrap().unwrap();
    assert_eq!(d.stats().frames_tx, 1);
    // A travel the model cannot reach is a configuration error.
    let e = ShotDriver::new(
        queue_connector(vec![]),
        ShotConfig {
            travel_m: (0.0, 300.0),
            ..cfg.clone()
        },
    )
    .err()
    .unwrap();
    assert_eq!(e.kind(), ErrorKind::InvalidInput);
    assert!(
        e.to_string().contains("beyond the SHOT-702's ±268435455"),
        "{e}"
    );
    // The same travel is fine on a SHOT-302GS (9-digit field).
    assert!(
        ShotDriver::new(
            queue_connector(vec![]),
            ShotConfig {
                model: ShotModel::Shot302Gs,
                travel_m: (0.0, 300.0),
                ..cfg
            }
        )
        .is_ok()
    );
}

#[test]
fn each_model_names_its_line_settings() {
    use bpc_drivers::serial::LineSettings;
    let c = ShotConfig::shot702_axis1().serial_connector("/dev/ttyUSB1");
    assert_eq!(c.path, "/dev/ttyUSB1");
    assert_eq!(c.settings, LineSettings::rts_cts(38_400));
    let c = ShotConfig::shot302_axis1().serial_connector("/dev/ttyUSB1");
    assert_eq!(c.settings, LineSettings::rts_cts(9_600));
}

#[cfg(unix)]
mod pty {
    use super::*;
    use bpc_drivers::serial::BoxedStream;
    use tokio_serial::SerialStream;

    /// Real time: the tty layer delivers bytes asynchronously, so a paused
    /// clock could run a deadline out early. The timeouts are only hit on failure.
    #[tokio::test]
    async fn absolute_move_over_a_pseudo_terminal() {
        let (host, device) = SerialStream::pair().unwrap();
        let peer = spawn_peer(
            device,
            vec![
                Expect(b"A:1+P12500\r\n"),
                Send(b"OK\r\n"),
                Expect(b"G:\r\n"),
                Send(b"OK\r\n"),
                Expect(b"!:\r\n"),
                Send(b"R\r\n"),
                Expect(b"Q:\r\n"),
                Send(b"     12500,         0,K,K,R\r\n"),
                Expect(b"Q:\r\n"),
                Send(b"     12500,         0,K,K,R\r\n"),
                Step::Close,
            ],
        );
        let cfg = ShotConfig {
            request_timeout: REAL_IO,
            ..config()
        };
        let boxed: BoxedStream = Box::new(host);
        let mut d = ShotDriver::new(queue_connector(vec![boxed]), cfg).unwrap();
        d.move_absolute(0.025).await.unwrap();
        assert_eq!(d.position().await.unwrap(), 0.025);
        peer.await.unwrap().unwrap();
        // The device end is gone: the next request fails as a disconnect.
        let e = d.is_busy().await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e:?}");
    }

    /// The driver opens a SHOT-702's port at 38400 Bd with RTS/CTS: the
    /// kernel's settings for the line, read through the pseudo-terminal's
    /// master end while the request is on it, are the model's.
    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn a_shot702_port_is_opened_at_38400_with_rts_cts() {
        use bpc_drivers::serial::LineSettings;
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        use tokio_serial::SerialPort;
        for (cfg, want) in [
            (ShotConfig::shot702_axis1(), LineSettings::rts_cts(38_400)),
            (ShotConfig::shot302_axis1(), LineSettings::rts_cts(9_600)),
        ] {
            let (mut master, slave) = SerialStream::pair().unwrap();
            let path = slave.name().unwrap();
            let cfg = ShotConfig {
                request_timeout: REAL_IO,
                ..cfg
            };
            let mut d = ShotDriver::open_serial(path, cfg).unwrap();
            let device = async {
                let mut got = Vec::new();
                while !got.ends_with(b"\r\n") {
                    let mut b = [0u8; 16];
                    let n = tokio::time::timeout(REAL_IO, master.read(&mut b))
                        .await
                        .expect("the driver's ?:V within REAL_IO")
                        .unwrap();
                    got.extend_from_slice(&b[..n]);
                }
                assert_eq!(got, b"?:V\r\n");
                let line = LineSettings::of_port(&master).unwrap();
                master.write_all(b"V1.00\r\n").await.unwrap();
                line
            };
            let (version, line) = tokio::join!(d.version(), device);
            assert_eq!(version.unwrap(), "V1.00");
            assert_eq!(line, want);
        }
    }
}
