//! Smoke test of real kernel SocketCAN on `vcan0`/`vcan1`.
//!
//! Why it exists: the drivers' CAN transport is only as good as our grasp of
//! what the kernel does with frames, filters and interfaces. These tests talk
//! to the kernel directly (through the `socketcan` crate) and pin down the
//! behaviour the vcan suite relies on: classic and CAN FD frames arrive
//! intact, an id/mask filter really drops what it should, classic sockets do
//! not see FD frames, and the two interfaces are separate buses.
//!
//! It needs `vcan0` and `vcan1` with `mtu 72`; `ci/vcan.sh` makes them (natively
//! or inside a User-Mode Linux guest) and runs this binary: a `test = false`
//! target, never run by the host suite.
//!
//! "Not received" is proven by order, not by waiting: vcan delivers the frames
//! of one sender in order, so after sending the frame that must be dropped and
//! then a marker that must pass, the receiver's next frame has to be the
//! marker. A closing marker, sent last, then has to be every receiver's next
//! frame: nothing else was queued (no silence is waited for, which a slow
//! guest could fake).

use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use socketcan::id::{CAN_EFF_FLAG, CAN_SFF_MASK, FdFlags};
use socketcan::{
    CanAnyFrame, CanFdFrame, CanFdSocket, CanFilter, CanFrame, CanSocket, EmbeddedFrame,
    ExtendedId, Frame, Socket, SocketOptions, StandardId,
};

/// How long a read may block when a frame is expected (only reached on failure).
const EXPECTED_WITHIN: Duration = Duration::from_secs(5);

/// The tests share the two buses; each one holds this while it uses them so
/// frames of one test never reach another test's receivers.
static BUSES: Mutex<()> = Mutex::new(());

fn lock_buses() -> MutexGuard<'static, ()> {
    BUSES.lock().unwrap_or_else(PoisonError::into_inner)
}

fn open_classic(iface: &str) -> CanSocket {
    let socket = CanSocket::open(iface).unwrap_or_else(|e| {
        panic!("cannot open classic CAN socket on {iface}: {e}; run this suite through ci/vcan.sh")
    });
    socket
        .set_read_timeout(EXPECTED_WITHIN)
        .expect("SO_RCVTIMEO on a CAN socket");
    socket
}

fn open_fd(iface: &str) -> CanFdSocket {
    let socket = CanFdSocket::open(iface).unwrap_or_else(|e| {
        panic!("cannot open CAN FD socket on {iface}: {e}; run this suite through ci/vcan.sh")
    });
    socket
        .set_read_timeout(EXPECTED_WITHIN)
        .expect("SO_RCVTIMEO on a CAN FD socket");
    socket
}

fn std_id(raw: u16) -> StandardId {
    StandardId::new(raw).expect("standard id below 0x800")
}

fn ext_id(raw: u32) -> ExtendedId {
    ExtendedId::new(raw).expect("extended id below 0x2000_0000")
}

fn classic(id: impl Into<socketcan::Id>, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("classic frame of at most 8 bytes")
}

fn read_classic(socket: &CanSocket) -> CanFrame {
    socket
        .read_frame()
        .unwrap_or_else(|e| panic!("expected a classic frame within {EXPECTED_WITHIN:?}: {e}"))
}

fn read_any(socket: &CanFdSocket) -> CanAnyFrame {
    socket
        .read_frame()
        .unwrap_or_else(|e| panic!("expected a frame within {EXPECTED_WITHIN:?}: {e}"))
}

/// The classic frame `got` has the id word (id and EFF/RTR/ERR flags) and data of `want`.
fn assert_same_classic(got: &CanFrame, want: &CanFrame) {
    assert_eq!(
        (got.id_word(), got.data()),
        (want.id_word(), want.data()),
        "received {got:?} where {want:?} was expected (altered, dropped, filtered or reordered)"
    );
}

/// The closing marker of a test: sent last on a bus, it must be the next
/// frame every receiver reads (sockets keep order), which shows that nothing
/// more was queued without waiting for a silence that a slow guest could fake.
fn closing(id: u16) -> CanFrame {
    classic(std_id(id), &[0xC1, 0x05, 0xED])
}

/// `rx`'s next frame is the closing marker `id`: nothing else was queued before it.
fn assert_closing_next(rx: &CanSocket, id: u16, what: &str) {
    let got = read_classic(rx);
    assert_eq!(
        (got.id_word(), got.data()),
        (closing(id).id_word(), closing(id).data()),
        "{what}: {got:?} was queued before the closing marker"
    );
}

#[test]
fn classic_frames_arrive_intact() {
    let _buses = lock_buses();
    let rx = open_classic("vcan0");
    let tx = open_classic("vcan0");
    let sent = [
        classic(
            std_id(0x123),
            &[0xDE, 0xAD, 0xBE, 0xEF, 0x01, 0x02, 0x03, 0x04],
        ),
        classic(ext_id(0x1ABC_DE0F), &[0x55, 0xAA, 0x00]),
        classic(std_id(0x7FF), &[]),
        CanFrame::new_remote(std_id(0x010), 4).expect("remote frame"),
    ];
    for frame in &sent {
        tx.write_frame(frame).expect("write classic frame to vcan0");
    }
    let got: Vec<CanFrame> = sent.iter().map(|_| read_classic(&rx)).collect();
    for (got, want) in got.iter().zip(&sent) {
        assert_same_classic(got, want);
    }
    assert!(got[3].is_remote_frame(), "RTR flag lost: {:?}", got[3]);
    assert_eq!(got[3].dlc(), 4, "remote frame DLC changed");
    tx.write_frame(&closing(0x7EE))
        .expect("write the closing marker");
    assert_closing_next(&rx, 0x7EE, "vcan0 after the classic frames");
}

#[test]
fn fd_frames_arrive_intact_and_skip_classic_sockets() {
    let _buses = lock_buses();
    let rx_fd = open_fd("vcan0");
    let rx_classic = open_classic("vcan0");
    let tx = open_fd("vcan0");

    let payload_64: Vec<u8> = (0..64u8).map(|i| i.wrapping_mul(37) ^ 0x5A).collect();
    let fd_long = CanFdFrame::with_flags(ext_id(0x18DA_F110), &payload_64, FdFlags::BRS)
        .expect("64-byte FD frame");
    let fd_short = CanFdFrame::with_flags(std_id(0x321), &[9; 12], FdFlags::empty())
        .expect("12-byte FD frame");
    let marker = classic(std_id(0x1F0), &[0x42]);

    tx.write_frame(&fd_long)
        .expect("write 64-byte FD frame to vcan0");
    tx.write_frame(&fd_short)
        .expect("write 12-byte FD frame to vcan0");
    tx.write_frame(&marker)
        .expect("write classic frame via FD socket");

    for want in [&fd_long, &fd_short] {
        match read_any(&rx_fd) {
            CanAnyFrame::Fd(got) => {
                assert_eq!(got.id_word(), want.id_word(), "FD id changed");
                assert_eq!(got.data(), want.data(), "FD payload changed");
                assert_eq!(
                    got.is_brs(),
                    want.is_brs(),
                    "FD bit-rate-switch flag changed"
                );
            }
            other => panic!("expected the FD frame {want:?}, got {other:?}"),
        }
    }
    match read_any(&rx_fd) {
        CanAnyFrame::Normal(got) => assert_eq!(
            (got.id_word(), got.data()),
            (marker.id_word(), marker.data()),
            "classic frame through an FD socket changed"
        ),
        other => panic!("expected the classic marker {marker:?}, got {other:?}"),
    }
    // A classic socket must not be handed FD frames: its first frame is the marker.
    assert_same_classic(&read_classic(&rx_classic), &marker);
    tx.write_frame(&closing(0x7EE))
        .expect("write the closing marker via the FD socket");
    match read_any(&rx_fd) {
        CanAnyFrame::Normal(got) => assert_eq!(
            (got.id_word(), got.data()),
            (closing(0x7EE).id_word(), closing(0x7EE).data()),
            "FD socket on vcan0: {got:?} was queued before the closing marker"
        ),
        other => panic!("FD socket on vcan0: {other:?} was queued before the closing marker"),
    }
    assert_closing_next(
        &rx_classic,
        0x7EE,
        "classic socket on vcan0 (FD frames must not reach it)",
    );
}

#[test]
fn id_mask_filter_drops_frames_outside_it() {
    let _buses = lock_buses();
    let filtered = open_classic("vcan0");
    // Standard ids 0x120..=0x12F only: the EFF flag is in the mask, so an
    // extended frame with a matching low id must not pass either.
    let mask = CAN_EFF_FLAG | (CAN_SFF_MASK & !0x00F);
    filtered
        .set_filters(&[CanFilter::new(0x120, mask)])
        .expect("set CAN_RAW_FILTER");
    let everything = open_classic("vcan0");
    let tx = open_classic("vcan0");

    let inside_first = classic(std_id(0x125), &[1]);
    let outside_std = classic(std_id(0x135), &[2]);
    let outside_ext = classic(ext_id(0x125), &[3]);
    let inside_marker = classic(std_id(0x12F), &[4]);
    let sent = [&inside_first, &outside_std, &outside_ext, &inside_marker];
    for frame in sent {
        tx.write_frame(frame).expect("write classic frame to vcan0");
    }

    // All four were on the bus ...
    for want in sent {
        assert_same_classic(&read_classic(&everything), want);
    }
    // ... but the filtered socket gets exactly the two inside the filter, in order.
    assert_same_classic(&read_classic(&filtered), &inside_first);
    assert_same_classic(&read_classic(&filtered), &inside_marker);
    // The closing marker passes the filter (0x12E is inside it).
    tx.write_frame(&closing(0x12E))
        .expect("write the closing marker");
    assert_closing_next(
        &filtered,
        0x12E,
        "filtered socket (frames outside the filter)",
    );
}

#[test]
fn vcan1_is_a_separate_bus() {
    let _buses = lock_buses();
    let rx0 = open_classic("vcan0");
    let rx1 = open_classic("vcan1");
    let tx0 = open_classic("vcan0");
    let tx1 = open_classic("vcan1");

    let on_vcan1 = classic(std_id(0x222), &[0x11, 0x22]);
    let marker_vcan0 = classic(std_id(0x333), &[0x33]);
    tx1.write_frame(&on_vcan1).expect("write to vcan1");
    tx0.write_frame(&marker_vcan0).expect("write to vcan0");

    assert_same_classic(&read_classic(&rx1), &on_vcan1);
    assert_same_classic(&read_classic(&rx0), &marker_vcan0);
    tx0.write_frame(&closing(0x7EE)).expect("write to vcan0");
    tx1.write_frame(&closing(0x7EE)).expect("write to vcan1");
    assert_closing_next(&rx0, 0x7EE, "vcan0 (a vcan1 frame leaked)");
    assert_closing_next(&rx1, 0x7EE, "vcan1 (a vcan0 frame leaked)");
}
