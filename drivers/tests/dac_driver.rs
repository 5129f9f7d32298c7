//! The DAC driver against a scripted board on the in-process bus, with paused
//! tokio time: normal operation, limits, timeouts, device errors, garbage,
//! watchdog trips, disconnect and reconnect.

mod can_peer;

use std::time::Duration;

use bpc_drivers::can::link::Presence;
use bpc_drivers::can::node::{DeviceErrorCode, Emergency, NodeId, emcy};
use bpc_drivers::can::{CanFrame, LoopbackBus, LoopbackSocket, OpenOptions};
use bpc_drivers::dac::codec::{Readback, Setpoints, cmd, flags, state};
use bpc_drivers::dac::{DacAxis, DacConfig, DacDriver, Mirror};
use bpc_drivers::device::{Axis, TipTilt};
use bpc_drivers::error::{Error, ErrorKind};
use can_peer::Peer;

const NODE: NodeId = NodeId::DAC;

fn setup(name: &str) -> (LoopbackBus, DacDriver<LoopbackSocket>, Peer) {
    let bus = LoopbackBus::named(name);
    let driver = DacDriver::new(bus.open(&OpenOptions::fd()), NODE, DacConfig::default()).unwrap();
    let peer = Peer::new(&bus, NODE);
    (bus, driver, peer)
}

/// Servo on for Pzt1 X/Y, then ARM, with the scripted board answering.
async fn servo_pzt1_and_arm(driver: &mut DacDriver<LoopbackSocket>, peer: &mut Peer) {
    let (r, reqs) = tokio::join!(
        async {
            let mut m = driver.mirror(Mirror::Pzt1);
            m.set_servo(Axis::X, true).await?;
            m.set_servo(Axis::Y, true).await?;
            driver.arm().await
        },
        async {
            let a = peer.answer(cmd::SET_SERVO, [0; 6]).await;
            let b = peer.answer(cmd::SET_SERVO, [0; 6]).await;
            peer.answer(cmd::ARM, [0; 6]).await;
            (a, b)
        }
    );
    r.unwrap();
    assert_eq!(reqs.0.args[..2], [0, 1]);
    assert_eq!(reqs.1.args[..2], [1, 1]);
}

#[tokio::test(start_paused = true)]
async fn normal_operation() {
    let (_bus, mut driver, mut peer) = setup("dac-normal");
    let (id, _) = tokio::join!(driver.identify(), async {
        peer.answer(cmd::IDENTIFY, [0x02, 1, 0, 9, 0, 0]).await;
        peer.answer(cmd::IDENTIFY, [7, 0, 0, 0, 0, 0]).await;
    });
    let id = id.unwrap();
    assert_eq!(
        (id.model.as_str(), id.serial.as_str(), id.firmware.as_str()),
        ("piezo-dac rev 1", "7", "0.9.0")
    );
    peer.heartbeat(state::SAFE, 0);
    servo_pzt1_and_arm(&mut driver, &mut peer).await;
    assert_eq!(driver.servo(), [true, true, false, false]);

    // The loop path: exactly the PROTOCOL.md §5.4 example bytes.
    let (r, f) = tokio::join!(
        driver.write_setpoints([1e-6, -1e-6, 10.0, 0.0], 7),
        peer.next_setpoint()
    );
    r.unwrap();
    assert!(f.is_fd() && f.is_brs());
    assert_eq!(
        f.data(),
        &[
            0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x03, 0x00, 0xE8, 0x03, 0x00, 0x18, 0xFC, 0xFF,
            0x20, 0xA1, 0x07, 0x00, 0x00, 0x00
        ]
    );

    // Readback frames are picked up by poll().
    let rb = Readback {
        sample_index: 7,
        state: state::OPERATIONAL,
        clamped: 0,
        tilt: [1000, -1000, 0, 0],
        volts: [0, 0, 500_000, 0],
    };
    peer.send(&rb.encode(NODE));
    driver.poll().await.unwrap();
    let got = driver.readback().unwrap();
    assert_eq!(got.sample_index, 7);
    assert!((got.tilt_rad[0] - 1e-6).abs() < 1e-15 && (got.volts[2] - 10.0).abs() < 1e-9);

    // TipTilt reads: PROTOCOL.md §5.2 READ example (axis 2 = Pzt2 X).
    let (p, req) = tokio::join!(
        async { driver.mirror(Mirror::Pzt2).position(Axis::X).await },
        peer.answer(cmd::READ, [0xDC, 0x05, 0x00, 0x28, 0x6A, 0x09])
    );
    assert!((p.unwrap() - 1.5e-6).abs() < 1e-15);
    assert_eq!(req.args[0], 2);
    let (v, _) = tokio::join!(
        async { driver.mirror(Mirror::Pzt2).voltage(Axis::X).await },
        peer.answer(cmd::READ, [0xDC, 0x05, 0x00, 0x28, 0x6A, 0x09])
    );
    assert!((v.unwrap() - 12.34).abs() < 1e-9);
    // Range: the board says ±5 mrad, the configuration narrows it to ±1 mrad.
    let lim = 5_000_000i32.to_le_bytes();
    let nlim = (-5_000_000i32).to_le_bytes();
    let (range, req) = tokio::join!(
        async { driver.mirror(Mirror::Pzt1).range(Axis::Y).await },
        peer.answer(
            cmd::GET_LIMITS,
            [nlim[0], nlim[1], nlim[2], lim[0], lim[1], lim[2]]
        )
    );
    assert_eq!(range.unwrap(), (-1e-3, 1e-3));
    assert_eq!(req.args[..2], [1, 0]);
    // On target from STATUS flags: axis 1 on target.
    let st = (flags::ON_TARGET0 << 1).to_le_bytes();
    let (on, _) = tokio::join!(
        async { driver.mirror(Mirror::Pzt1).on_target(Axis::Y).await },
        peer.answer(cmd::STATUS, [state::OPERATIONAL, 0, st[0], st[1], 0, 0])
    );
    assert!(on.unwrap());
    let s = driver.stats();
    assert_eq!((s.malformed, s.timeouts, s.protocol_errors), (0, 0, 0));
}

#[tokio::test(start_paused = true)]
async fn limits_are_refused_not_clamped() {
    let (_bus, mut driver, mut peer) = setup("dac-limits");
    servo_pzt1_and_arm(&mut driver, &mut peer).await;
    let sent = driver.stats().frames_tx;
    for values in [
        [2e-3, 0.0, 10.0, 10.0], // tilt beyond ±1 mrad
        [0.0, 0.0, -1.0, 10.0],  // voltage below 0 V
        [0.0, f64::NAN, 10.0, 10.0],
        [0.0, 0.0, 10.0, 150.0],
    ] {
        let e = driver.write_setpoints(values, 1).await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::OutOfRange, "{values:?}: {e}");
    }
    let e = driver
        .mirror(Mirror::Pzt1)
        .move_to(Axis::X, -0.01)
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert!(e.to_string().contains("axis 0"), "{e}");
    assert_eq!(driver.stats().frames_tx, sent, "nothing may be sent");
    // Indices must increase.
    driver
        .write_setpoints([0.0, 0.0, 1.0, 1.0], 5)
        .await
        .unwrap();
    let e = driver
        .write_setpoints([0.0, 0.0, 1.0, 1.0], 5)
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::InvalidInput);
    let f = peer.next_setpoint().await;
    assert_eq!(Setpoints::decode(&f).unwrap().sample_index, 5);
}

#[tokio::test(start_paused = true)]
async fn timeout_and_device_errors() {
    let (_bus, mut driver, mut peer) = setup("dac-errors");
    let (r, _) = tokio::join!(
        driver.read_axis(DacAxis::new(0).unwrap()),
        peer.next_request()
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::Timeout);
    let (r, _) = tokio::join!(
        async { driver.mirror(Mirror::Pzt1).move_to(Axis::X, 1e-4).await },
        peer.answer_err(cmd::SET_TARGET, DeviceErrorCode::WrongState)
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::Device);
    let (r, _) = tokio::join!(
        driver.set_readback(10),
        peer.answer_err(cmd::SET_READBACK, DeviceErrorCode::Busy)
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::Busy);
    // A failed servo switch does not change the host's idea of the servo state.
    let (r, _) = tokio::join!(
        driver.set_servo_axis(DacAxis::new(3).unwrap(), true),
        peer.answer_err(cmd::SET_SERVO, DeviceErrorCode::BadAxis)
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::OutOfRange);
    assert_eq!(driver.servo(), [false; 4]);
    let s = driver.stats();
    assert_eq!((s.timeouts, s.device_errors), (1, 3));
}

#[tokio::test(start_paused = true)]
async fn garbage_is_counted_and_good_readback_kept() {
    let (_bus, mut driver, peer) = setup("dac-garbage");
    let rid = NODE.cob_id(0x180);
    peer.send(&CanFrame::fd(rid, &[0; 24], true).unwrap()); // readback must be 32 bytes
    peer.send(&CanFrame::classic(rid, &[1, 2]).unwrap());
    peer.send(&CanFrame::classic(NODE.cob_id(0x080), &[1]).unwrap()); // short EMCY
    let rb = Readback {
        sample_index: 3,
        state: state::OPERATIONAL,
        clamped: 0b0100,
        tilt: [0; 4],
        volts: [0; 4],
    };
    peer.send(&rb.encode(NODE));
    driver.poll().await.unwrap();
    assert_eq!(driver.readback().unwrap().clamped, 0b0100);
    assert_eq!(driver.stats().malformed, 3);
}

#[tokio::test(start_paused = true)]
async fn watchdog_trip_drops_servo_state() {
    let (_bus, mut driver, mut peer) = setup("dac-watchdog");
    servo_pzt1_and_arm(&mut driver, &mut peer).await;
    let trip = Emergency {
        code: emcy::WATCHDOG_TRIP,
        flags: flags::WATCHDOG_TRIPPED,
        info: 41,
    };
    peer.send(&trip.encode(NODE));
    driver.poll().await.unwrap();
    assert_eq!(driver.watchdog_trips(), 1);
    assert_eq!(driver.servo(), [false; 4]);
    assert_eq!(driver.take_emergencies(), vec![trip]);
    // Setpoints are now voltages everywhere: a negative tilt-sized value is
    // below the 0 V limit and refused.
    let e = driver.write_setpoints([-1e-6, 0.0, 1.0, 1.0], 42).await;
    assert_eq!(e.unwrap_err().kind(), ErrorKind::OutOfRange);
    let (r, f) = tokio::join!(
        driver.write_setpoints([5.0, 5.0, 1.0, 1.0], 42),
        peer.next_setpoint()
    );
    r.unwrap();
    assert_eq!(Setpoints::decode(&f).unwrap().tilt_mask, 0);
}

#[tokio::test(start_paused = true)]
async fn disconnect_and_reconnect() {
    let (_bus, mut driver, mut peer) = setup("dac-reconnect");
    peer.heartbeat(state::SAFE, 0);
    servo_pzt1_and_arm(&mut driver, &mut peer).await;
    peer.heartbeat(state::OPERATIONAL, 0);
    driver
        .write_setpoints([0.0, 0.0, 1.0, 1.0], 1)
        .await
        .unwrap();
    let first = Setpoints::decode(&peer.next_setpoint().await).unwrap();
    assert_eq!((first.sample_index, first.tilt_mask), (1, 0b0011));
    assert_eq!(driver.presence(), Presence::Up);
    // The board falls silent for longer than the supervision timeout.
    tokio::time::advance(Duration::from_millis(400)).await;
    let sent = driver.stats().frames_tx;
    let e = driver
        .write_setpoints([0.0, 0.0, 1.0, 1.0], 2)
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert_eq!(driver.stats().frames_tx, sent);
    assert_eq!(driver.stats().disconnects, 1);
    // It comes back after a reset (SAFE): counted as a reconnect, servo state
    // dropped, and the driver does not re-arm on its own.
    peer.heartbeat(0, 0);
    peer.heartbeat(state::SAFE, 0);
    driver.poll().await.unwrap();
    assert_eq!(driver.presence(), Presence::Up);
    assert_eq!(driver.stats().reconnects, 1);
    assert_eq!(driver.servo(), [false; 4]);
    let (r, f) = tokio::join!(
        driver.write_setpoints([1.0, 1.0, 1.0, 1.0], 1),
        peer.next_setpoint()
    );
    r.unwrap();
    let sp = Setpoints::decode(&f).unwrap();
    assert_eq!((sp.sample_index, sp.tilt_mask), (1, 0));
    assert!(peer.sock.rx_dropped() == 0);
}

/// The indices of the setpoint frames waiting at `rx`.
fn setpoint_indices(rx: &mut LoopbackSocket) -> Vec<u64> {
    let mut got = Vec::new();
    while let Some(Ok(f)) = bpc_drivers::can::recv_ready(rx) {
        if let Ok(sp) = Setpoints::decode(&f) {
            got.push(sp.sample_index);
        }
    }
    got
}

#[tokio::test(start_paused = true)]
async fn a_full_transmit_queue_is_back_pressure_not_a_failure() {
    // The board does not acknowledge for 5 ms (frames cannot leave): the
    // first ten setpoints wait in the transmit queue, the eleventh finds it
    // full and waits; once frames leave, every setpoint goes out, in order.
    let (bus, mut driver, _peer) = setup("dac-txq-clears");
    let mut rx = bus.open(&OpenOptions::fd());
    bus.hold_tx();
    let release = {
        let bus = bus.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(5)).await;
            bus.release_tx();
        })
    };
    let t0 = tokio::time::Instant::now();
    for i in 1..=30u64 {
        driver
            .write_setpoints([0.0; 4], i)
            .await
            .unwrap_or_else(|e| panic!("setpoint {i}: {e}"));
    }
    release.await.unwrap();
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_millis(5) && waited < Duration::from_millis(20),
        "{waited:?}"
    );
    let s = driver.stats();
    assert!(s.tx_queue_full >= 1, "{s:?}");
    assert_eq!((s.bus_errors, s.frames_tx), (0, 30), "{s:?}");
    assert_eq!(setpoint_indices(&mut rx), (1..=30).collect::<Vec<_>>());
}

#[tokio::test(start_paused = true)]
async fn a_transmit_queue_that_stays_full_is_a_clear_busy_error() {
    let (bus, mut driver, _peer) = setup("dac-txq-blocked");
    let mut rx = bus.open(&OpenOptions::fd());
    bus.hold_tx();
    for i in 1..=10u64 {
        driver.write_setpoints([0.0; 4], i).await.unwrap();
    }
    let t0 = tokio::time::Instant::now();
    let err = driver.write_setpoints([0.0; 4], 11).await.unwrap_err();
    let waited = t0.elapsed();
    assert_eq!(err.kind(), ErrorKind::Busy, "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("stayed full for 20ms") && msg.contains("acknowledges"),
        "{msg}"
    );
    // Bounded: the default back-pressure wait, not a hang.
    assert_eq!(waited, Duration::from_millis(20));
    let s = driver.stats();
    assert_eq!(s.bus_errors, 1, "{s:?}");
    assert!(s.tx_queue_full >= 5, "{s:?}");
    assert_eq!(s.frames_tx, 10, "{s:?}");
    // The refused setpoint was not sent, so its index may be sent again.
    assert_eq!(driver.last_setpoint_index(), Some(10));
    bus.release_tx();
    driver.write_setpoints([0.0; 4], 11).await.unwrap();
    assert_eq!(setpoint_indices(&mut rx), (1..=11).collect::<Vec<_>>());
}
