//! The ADC driver against a scripted board on the in-process bus, with paused
//! tokio time: normal operation, timeouts, device errors, garbage, gaps,
//! disconnect and reconnect.

mod can_peer;

use std::time::Duration;

use bpc_drivers::adc::codec::{DecimatedPart, Part, StreamFrame, cmd, flags, state};
use bpc_drivers::adc::driver::ReadProgress;
use bpc_drivers::adc::{AdcDriver, AdcMode};
use bpc_drivers::can::link::{LinkConfig, Presence};
use bpc_drivers::can::node::{DeviceErrorCode, Emergency, NodeId, Sync, emcy};
use bpc_drivers::can::{BusState, CanFrame, CanId, LoopbackBus, LoopbackSocket, OpenOptions};
use bpc_drivers::device::{AdcConfig, QuadrantAdc};
use bpc_drivers::error::{Error, ErrorKind};
use can_peer::Peer;
use tokio::time::Instant;

const NODE: NodeId = NodeId::NF;
const CFG: AdcConfig = AdcConfig {
    rate_hz: 10_000.0,
    gain: 2,
    samples_per_frame: 4,
};

fn setup(name: &str) -> (LoopbackBus, AdcDriver<LoopbackSocket>, Peer) {
    let bus = LoopbackBus::named(name);
    let driver = AdcDriver::new(bus.open(&OpenOptions::fd()), NODE, LinkConfig::default()).unwrap();
    let peer = Peer::new(&bus, NODE);
    (bus, driver, peer)
}

fn samples(first: u64, n: usize) -> Vec<[i32; 4]> {
    (0..n as i32)
        .map(|k| {
            let v = first as i32 + k;
            [v, -v, 2 * v, -2 * v]
        })
        .collect()
}

fn stream(seq: u8, first: u64, n: usize) -> CanFrame {
    StreamFrame::new(seq, flags::STREAMING, first, &samples(first, n))
        .unwrap()
        .encode(NODE)
}

/// Configure and start the driver with the scripted board answering.
async fn start(driver: &mut AdcDriver<LoopbackSocket>, peer: &mut Peer) {
    let (c, s) = tokio::join!(
        async {
            driver.configure(CFG).await.unwrap();
            driver.start().await.unwrap();
        },
        async {
            peer.heartbeat(state::STOPPED, 0);
            let c = peer.answer(cmd::CONFIGURE, [0; 6]).await;
            peer.answer(cmd::START, [0; 6]).await;
            c
        }
    );
    let () = c;
    // PROTOCOL.md §3.2: rate 10 000 = 10 27 00 00, gain 2, 4 samples per frame.
    assert_eq!(s.args, [0x10, 0x27, 0x00, 0x00, 0x02, 0x04]);
}

#[tokio::test(start_paused = true)]
async fn normal_operation() {
    let (_bus, mut driver, mut peer) = setup("adc-normal");
    let (id, _) = tokio::join!(driver.identify(), async {
        let r = peer.answer(cmd::IDENTIFY, [0x01, 3, 1, 2, 3, 0]).await;
        assert_eq!(r.args[0], 0);
        let r = peer
            .answer(cmd::IDENTIFY, [0x40, 0xE2, 0x01, 0x00, 0, 0])
            .await;
        assert_eq!(r.args[0], 1);
    });
    let id = id.unwrap();
    assert_eq!(id.serial, "123456");
    assert_eq!(id.firmware, "1.2.3");
    assert_eq!(id.model, "quadrant-adc rev 3");

    start(&mut driver, &mut peer).await;
    peer.heartbeat(state::STREAMING, 0);
    peer.send(&stream(0, 0, 4));
    peer.send(&stream(1, 4, 4));
    let a = driver.next_block().await.unwrap();
    let b = driver.next_block().await.unwrap();
    assert_eq!((a.first_index, a.gap_before), (0, 0));
    assert_eq!(a.samples, samples(0, 4));
    assert_eq!((b.first_index, b.gap_before), (4, 0));
    assert_eq!(b.flags, flags::STREAMING);
    assert_eq!(driver.presence(), Presence::Up);

    let (st, _) = tokio::join!(driver.status(), async {
        peer.answer(cmd::STATUS, [0x10, 0x01, 0x0C, 0, 0, 0]).await;
    });
    let st = st.unwrap();
    assert!(st.streaming);
    assert_eq!(st.overflow_count, 12);
    let (r, _) = tokio::join!(driver.stop(), peer.answer(cmd::STOP, [0; 6]));
    r.unwrap();
    // Not streaming any more: next_block says so instead of hanging.
    assert_eq!(
        driver.next_block().await.unwrap_err().kind(),
        ErrorKind::InvalidInput
    );
    let s = driver.stats();
    assert_eq!(
        (s.gaps, s.duplicates, s.malformed, s.timeouts),
        (0, 0, 0, 0)
    );
    assert_eq!(s.frames_tx, 6); // 2 identify, configure, start, status, stop
}

#[tokio::test(start_paused = true)]
async fn request_timeout_then_late_answer_is_ignored() {
    let (_bus, mut driver, mut peer) = setup("adc-timeout");
    peer.heartbeat(state::STOPPED, 0);
    let t0 = Instant::now();
    let (r, late) = tokio::join!(driver.status(), peer.next_request());
    let err = r.unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout);
    assert!(Instant::now() - t0 >= Duration::from_millis(50));
    assert_eq!(driver.stats().timeouts, 1);
    // The late answer arrives during the next request and must not be taken for it.
    peer.reply(&late, Ok([0xFF, 0xFF, 0, 0, 0, 0]));
    let (r, _) = tokio::join!(
        driver.status(),
        peer.answer(cmd::STATUS, [0, 0, 0, 0, 0, 0])
    );
    assert!(!r.unwrap().streaming);
    assert_eq!(driver.stats().protocol_errors, 1);
}

#[tokio::test(start_paused = true)]
async fn device_errors_map_to_kinds() {
    let (_bus, mut driver, mut peer) = setup("adc-device-error");
    let (r, _) = tokio::join!(
        driver.configure(CFG),
        peer.answer_err(cmd::CONFIGURE, DeviceErrorCode::WrongState)
    );
    let e = r.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Device);
    assert!(e.to_string().contains("WrongState"), "{e}");
    let (r, _) = tokio::join!(
        driver.start(),
        peer.answer_err(cmd::START, DeviceErrorCode::BadArgument)
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::OutOfRange);
    assert_eq!(driver.stats().device_errors, 2);
    // Out-of-protocol configuration is refused before anything is sent.
    let bad = AdcConfig {
        samples_per_frame: 9,
        ..CFG
    };
    assert_eq!(
        driver.configure(bad).await.unwrap_err().kind(),
        ErrorKind::OutOfRange
    );
    assert_eq!(driver.stats().frames_tx, 2);
    // IDENTIFY answered with the DAC's product code is a protocol error.
    let (r, _) = tokio::join!(
        driver.identify(),
        peer.answer(cmd::IDENTIFY, [0x02, 0, 0, 0, 0, 0])
    );
    assert_eq!(r.unwrap_err().kind(), ErrorKind::Protocol);
}

#[tokio::test(start_paused = true)]
async fn garbage_and_truncated_frames_are_counted_and_skipped() {
    let (_bus, mut driver, mut peer) = setup("adc-garbage");
    start(&mut driver, &mut peer).await;
    let sid = NODE.cob_id(0x180);
    peer.send(&stream(0, 0, 4));
    // Truncated: count 4 in a 24-byte frame.
    let mut t = stream(1, 4, 4).data()[..24].to_vec();
    t[1] = 4;
    peer.send(&CanFrame::fd(sid, &t, true).unwrap());
    // A stream id as a classic frame, a short heartbeat, a bad count.
    peer.send(&CanFrame::classic(sid, &[1, 2, 3]).unwrap());
    peer.send(&CanFrame::classic(NODE.cob_id(0x700), &[5, 0, 0]).unwrap());
    let mut z = [0u8; 24];
    z[1] = 0;
    peer.send(&CanFrame::fd(sid, &z, true).unwrap());
    // Foreign traffic: not errors.
    peer.send(&CanFrame::classic(CanId::Standard(0x123), &[0xAA]).unwrap());
    peer.send(&CanFrame::classic(CanId::Extended(0x190), &[0xAA]).unwrap());
    peer.send(&stream(1, 4, 4));
    let a = driver.next_block().await.unwrap();
    let b = driver.next_block().await.unwrap();
    assert_eq!((a.first_index, b.first_index, b.gap_before), (0, 4, 0));
    assert_eq!(b.samples, samples(4, 4));
    let s = driver.stats();
    assert_eq!(s.malformed, 4);
    assert_eq!((s.gaps, s.protocol_errors), (0, 0));
}

#[tokio::test(start_paused = true)]
async fn sequence_gaps_are_counted_and_both_sides_kept() {
    let (_bus, mut driver, mut peer) = setup("adc-gaps");
    start(&mut driver, &mut peer).await;
    peer.send(&stream(0, 100, 4));
    // Frames 1 and 2 lost, then frame 3 twice (a duplicate), then frame 4.
    peer.send(&stream(3, 112, 4));
    peer.send(&stream(3, 112, 4));
    peer.send(&stream(4, 116, 4));
    let a = driver.next_block().await.unwrap();
    let b = driver.next_block().await.unwrap();
    let c = driver.next_block().await.unwrap();
    assert_eq!(
        (a.first_index, a.gap_before, a.samples.clone()),
        (100, 0, samples(100, 4))
    );
    assert_eq!(
        (b.first_index, b.gap_before, b.samples.clone()),
        (112, 8, samples(112, 4))
    );
    assert_eq!((c.first_index, c.gap_before), (116, 0));
    let s = driver.stats();
    assert_eq!((s.gaps, s.missing_samples, s.duplicates), (1, 8, 1));
}

/// How far the host has read, as another task sees it: a new stream at every
/// START (and at the driver's own restart of a reset board), the indices read
/// since then with gaps passed over, and whether the board streams.
#[tokio::test(start_paused = true)]
async fn read_progress_is_watched_per_stream() {
    let (_bus, mut driver, mut peer) = setup("adc-read-progress");
    let mut reads = driver.watch_reads();
    assert_eq!(*reads.borrow_and_update(), ReadProgress::default());
    start(&mut driver, &mut peer).await;
    assert!(reads.has_changed().unwrap());
    let p = *reads.borrow_and_update();
    assert_eq!((p.starts, p.streaming, p.indices_read()), (1, true, 0));
    peer.heartbeat(state::STREAMING, 0);
    peer.send(&stream(0, 100, 4));
    // Frame 1 lost: its samples count as passed.
    peer.send(&stream(2, 108, 4));
    driver.next_block().await.unwrap();
    assert_eq!(reads.borrow_and_update().indices_read(), 4);
    driver.next_block().await.unwrap();
    let p = *reads.borrow_and_update();
    assert_eq!((p.first_index, p.end_index), (Some(100), 112));
    assert_eq!(p.indices_read(), 12);
    let (r, _) = tokio::join!(driver.stop(), peer.answer(cmd::STOP, [0; 6]));
    r.unwrap();
    let p = *reads.borrow_and_update();
    assert_eq!((p.starts, p.streaming, p.indices_read()), (1, false, 12));
    // A second stream starts from nothing read.
    let (r, _) = tokio::join!(driver.start(), peer.answer(cmd::START, [0; 6]));
    r.unwrap();
    let p = *reads.borrow_and_update();
    assert_eq!((p.starts, p.streaming, p.first_index), (2, true, None));
    // The board resets: the driver restarts the stream, which is a new one.
    let (blk, _) = tokio::join!(driver.next_block(), async {
        peer.heartbeat(0, 0);
        peer.heartbeat(state::STOPPED, 0);
        peer.answer(cmd::CONFIGURE, [0; 6]).await;
        peer.answer(cmd::SET_MODE, [0; 6]).await;
        peer.answer(cmd::START, [0; 6]).await;
        peer.send(&stream(0, 0, 4));
    });
    assert_eq!(blk.unwrap().first_index, 0);
    let p = *reads.borrow_and_update();
    assert_eq!((p.starts, p.first_index, p.end_index), (3, Some(0), 4));
}

#[tokio::test(start_paused = true)]
async fn heartbeat_loss_then_board_reset_is_restored() {
    let (_bus, mut driver, mut peer) = setup("adc-reconnect");
    start(&mut driver, &mut peer).await;
    peer.heartbeat(state::STREAMING, 0);
    peer.send(&stream(0, 0, 4));
    driver.next_block().await.unwrap();
    // The board goes silent: Disconnected after the supervision timeout.
    let t0 = Instant::now();
    let e = driver.next_block().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(Instant::now() - t0 >= Duration::from_millis(300));
    assert_eq!(driver.presence(), Presence::Lost);
    // It comes back reset: the driver re-sends configuration, mode and START,
    // then takes the restarted stream (index back to 0) without calling it a duplicate.
    let (blk, _) = tokio::join!(driver.next_block(), async {
        peer.heartbeat(0, 0);
        peer.heartbeat(state::STOPPED, 0);
        let c = peer.answer(cmd::CONFIGURE, [0; 6]).await;
        assert_eq!(c.args, [0x10, 0x27, 0x00, 0x00, 0x02, 0x04]);
        let m = peer.answer(cmd::SET_MODE, [0; 6]).await;
        assert_eq!(m.args[0], 0);
        peer.answer(cmd::START, [0; 6]).await;
        peer.send(&stream(0, 0, 4));
    });
    let blk = blk.unwrap();
    assert_eq!((blk.first_index, blk.gap_before), (0, 0));
    let s = driver.stats();
    assert_eq!((s.disconnects, s.reconnects, s.duplicates), (1, 1, 0));
    assert_eq!(driver.presence(), Presence::Up);
}

#[tokio::test(start_paused = true)]
async fn bus_down_and_up_is_a_disconnect_and_a_reconnect() {
    let (bus, mut driver, mut peer) = setup("adc-bus-down");
    start(&mut driver, &mut peer).await;
    peer.heartbeat(state::STREAMING, 0);
    peer.send(&stream(0, 0, 4));
    driver.next_block().await.unwrap();
    bus.set_state(BusState::Down);
    let e = driver.next_block().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    // Requests fail fast while down, and a frame that was not sent is not counted.
    let sent = driver.stats().frames_tx;
    assert_eq!(
        driver.status().await.unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    assert_eq!(driver.stats().frames_tx, sent);
    bus.set_state(BusState::Up);
    // The board kept streaming through the outage: samples 4..12 are a gap.
    peer.heartbeat(state::STREAMING, 12);
    peer.send(&stream(3, 12, 4));
    let blk = driver.next_block().await.unwrap();
    assert_eq!((blk.first_index, blk.gap_before), (12, 8));
    let s = driver.stats();
    assert_eq!((s.disconnects, s.reconnects), (1, 1));
    assert!(s.bus_errors >= 2);
    // Bus-off is reported with its own kind.
    bus.set_state(BusState::BusOff);
    assert_eq!(
        driver.next_block().await.unwrap_err().kind(),
        ErrorKind::BusOff
    );
}

#[tokio::test(start_paused = true)]
async fn emergencies_are_kept_for_the_caller() {
    let (_bus, mut driver, mut peer) = setup("adc-emcy");
    start(&mut driver, &mut peer).await;
    let e = Emergency {
        code: emcy::OVERFLOW,
        flags: flags::STREAMING | flags::OVERFLOW,
        info: 4,
    };
    peer.send(&e.encode(NODE));
    peer.send(&stream(0, 4, 4));
    let b = driver.next_block().await.unwrap();
    assert_eq!(b.first_index, 4);
    assert_eq!(driver.take_emergencies(), vec![e]);
    assert_eq!(driver.stats().emergencies, 1);
}

#[tokio::test(start_paused = true)]
async fn decimated_mode_pairs_parts() {
    let (_bus, mut driver, mut peer) = setup("adc-decimated");
    let (r, m) = tokio::join!(
        driver.set_mode(AdcMode::Decimated { decimation: 10 }),
        peer.answer(cmd::SET_MODE, [0; 6])
    );
    r.unwrap();
    assert_eq!(m.args, [2, 10, 0, 0, 0, 0]);
    start(&mut driver, &mut peer).await;
    // Heartbeat anchors the 16-bit dseq: board index 70 000 → dseq ≈ 7000.
    peer.heartbeat(state::STREAMING, 70_000);
    let part = |part, dseq, channels| DecimatedPart {
        part,
        dseq,
        channels,
    };
    peer.send(&part(Part::A, 7000, [1, 2]).encode(NODE));
    peer.send(&part(Part::B, 7000, [3, 4]).encode(NODE));
    peer.send(&part(Part::A, 7002, [5, 6]).encode(NODE)); // 7001 lost entirely
    peer.send(&part(Part::B, 7002, [7, 8]).encode(NODE));
    let a = driver.next_block().await.unwrap();
    let b = driver.next_block().await.unwrap();
    assert_eq!(
        (a.first_index, a.samples.clone()),
        (70_000, vec![[1, 2, 3, 4]])
    );
    assert_eq!(
        (b.first_index, b.gap_before, b.samples.clone()),
        (70_020, 1, vec![[5, 6, 7, 8]])
    );
}

#[tokio::test(start_paused = true)]
async fn sync_triggered_lockstep() {
    let (_bus, mut driver, mut peer) = setup("adc-sync");
    let (r, _) = tokio::join!(
        driver.set_mode(AdcMode::SyncTriggered),
        peer.answer(cmd::SET_MODE, [0; 6])
    );
    r.unwrap();
    start(&mut driver, &mut peer).await;
    for k in 0..3u64 {
        let (r, f) = tokio::join!(driver.send_sync(k), peer.next_sync());
        r.unwrap();
        assert_eq!(Sync::decode(&f).unwrap().sample_index, k);
        peer.send(
            &StreamFrame::new(k as u8, flags::SYNC_MODE, k, &samples(k, 1))
                .unwrap()
                .encode(NODE),
        );
        let b = driver.next_block().await.unwrap();
        assert_eq!((b.first_index, b.gap_before, b.samples.len()), (k, 0, 1));
    }
}

#[tokio::test(start_paused = true)]
async fn a_slow_caller_is_not_a_disconnect() {
    let (_bus, mut driver, mut peer) = setup("adc-slow-caller");
    start(&mut driver, &mut peer).await;
    peer.heartbeat(state::STREAMING, 0);
    peer.send(&stream(0, 0, 4));
    peer.send(&stream(1, 4, 4));
    // The caller comes back a second later: the queued heartbeat and frames are
    // taken first, nothing is declared lost.
    tokio::time::advance(Duration::from_secs(1)).await;
    assert_eq!(driver.next_block().await.unwrap().first_index, 0);
    assert_eq!(driver.next_block().await.unwrap().first_index, 4);
    assert_eq!(driver.stats().disconnects, 0);
    // Likewise a response that arrived in time but is read late is not a timeout.
    let (r, _) = tokio::join!(driver.status(), async {
        let req = peer.next_request().await;
        peer.reply(&req, Ok([0; 6]));
        tokio::time::advance(Duration::from_millis(200)).await;
    });
    r.unwrap();
    assert_eq!(driver.stats().timeouts, 0);
}

#[tokio::test(start_paused = true)]
async fn a_boot_up_seen_during_set_up_does_not_reconfigure_a_streaming_board() {
    // The board powers up (boot-up heartbeat) just before the host configures
    // it; the driver sees that heartbeat while its requests are answered. Its
    // first block must be the stream, not a "restore" CONFIGURE that a
    // streaming board would refuse.
    let (_bus, mut driver, mut peer) = setup("adc-boot-during-setup");
    peer.heartbeat(state::BOOT_UP, 0);
    start(&mut driver, &mut peer).await;
    peer.send(&stream(0, 0, 4));
    let block = driver.next_block().await.unwrap();
    assert_eq!((block.first_index, block.samples.len()), (0, 4));
    // Nothing else was asked of the board.
    peer.send(&stream(1, 4, 4));
    assert_eq!(driver.next_block().await.unwrap().first_index, 4);
    assert_eq!(driver.stats().protocol_errors, 0);
}
