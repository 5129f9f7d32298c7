//! Transport conformance: the same SocketCAN semantics checks run against the
//! in-process bus (here, in the host suite) and against kernel SocketCAN
//! (`vcan_conformance.rs`, which includes this file, in the vcan suite, on the
//! interface named by `BPC_VCAN_IFACE`, default `vcan0`).
//!
//! Absence of a frame is shown without waiting: after the frame that must not
//! arrive, a sentinel that must arrive is sent, and the next frame received has
//! to be the sentinel (sockets keep order).

use bpc_drivers::can::{AnyCanBus, CanBus, CanFilter, CanFrame, CanId, OpenOptions};
use bpc_drivers::error::{Error, ErrorKind};
use bpc_drivers::selector::Selector;

fn classic(id: u16, b: u8) -> CanFrame {
    CanFrame::classic(CanId::Standard(id), &[b]).unwrap()
}

fn fd(id: u16) -> CanFrame {
    CanFrame::fd(CanId::Standard(id), &[0x5A; 24], true).unwrap()
}

const SENTINEL: u16 = 0x7FF;

/// How long a frame that must arrive may take, even on a loaded guest's vcan.
const DEADLINE: std::time::Duration = std::time::Duration::from_secs(10);

/// The next frame of socket `name`; a frame that never comes fails the test
/// with what was awaited instead of hanging it.
async fn next<B: CanBus>(bus: &mut B, name: &str) -> CanFrame {
    match tokio::time::timeout(DEADLINE, bus.recv()).await {
        Ok(frame) => frame.unwrap_or_else(|e| panic!("socket `{name}`: {e}")),
        Err(_) => panic!("socket `{name}`: no frame within {DEADLINE:?} (a frame was dropped?)"),
    }
}

/// Every check, on the bus `selector` names.
pub async fn conformance(selector: &str) {
    let sel: Selector = selector.parse().unwrap();
    let open = |o: OpenOptions| -> AnyCanBus { sel.open_can(&o).unwrap() };

    // Broadcast to others, never to the sender unless recv_own_msgs.
    let mut a = open(OpenOptions::fd());
    let mut b = open(OpenOptions::fd());
    let mut own = open(OpenOptions {
        recv_own_msgs: true,
        ..OpenOptions::fd()
    });
    a.send(&classic(0x100, 1)).await.unwrap();
    assert_eq!(next(&mut b, "b").await, classic(0x100, 1));
    assert_eq!(next(&mut own, "own").await, classic(0x100, 1));
    own.send(&classic(0x101, 2)).await.unwrap();
    assert_eq!(next(&mut own, "own").await, classic(0x101, 2));
    assert_eq!(next(&mut a, "a").await, classic(0x101, 2));
    assert_eq!(next(&mut b, "b").await, classic(0x101, 2));
    a.send(&classic(SENTINEL, 3)).await.unwrap();
    assert_eq!(next(&mut b, "b").await, classic(SENTINEL, 3));
    own.send(&classic(SENTINEL, 4)).await.unwrap();
    // `a` never got its own 0x100 or sentinel: the next frame is own's sentinel.
    assert_eq!(next(&mut a, "a").await, classic(SENTINEL, 4));
    drop((own, b));

    // Filters: function code 0x180 of any node, plus the sentinel; and inverted.
    let mut f = open(OpenOptions {
        filters: vec![
            CanFilter::standard(0x180, 0x780),
            CanFilter::standard_exact(SENTINEL),
        ],
        ..OpenOptions::fd()
    });
    let mut inv = open(OpenOptions {
        filters: vec![CanFilter::standard_exact(0x080).invert()],
        ..OpenOptions::default()
    });
    a.send(&classic(0x290, 5)).await.unwrap();
    a.send(&classic(0x190, 6)).await.unwrap();
    a.send(&classic(0x080, 7)).await.unwrap();
    a.send(&CanFrame::classic(CanId::Extended(0x190), &[8]).unwrap())
        .await
        .unwrap();
    a.send(&classic(SENTINEL, 9)).await.unwrap();
    assert_eq!(next(&mut f, "f").await, classic(0x190, 6));
    assert_eq!(next(&mut f, "f").await, classic(SENTINEL, 9));
    assert_eq!(next(&mut inv, "inv").await, classic(0x290, 5));
    assert_eq!(next(&mut inv, "inv").await, classic(0x190, 6));
    assert_eq!(
        next(&mut inv, "inv").await,
        CanFrame::classic(CanId::Extended(0x190), &[8]).unwrap()
    );
    assert_eq!(next(&mut inv, "inv").await, classic(SENTINEL, 9));
    // Replacing filters at run time.
    f.set_filters(&[
        CanFilter::standard_exact(0x290),
        CanFilter::standard_exact(SENTINEL),
    ])
    .unwrap();
    a.send(&classic(0x190, 10)).await.unwrap();
    a.send(&classic(0x290, 11)).await.unwrap();
    assert_eq!(next(&mut f, "f").await, classic(0x290, 11));
    drop((f, inv));

    // FD frames reach FD sockets only; a classic socket cannot send them.
    let mut c = open(OpenOptions::default());
    let mut d = open(OpenOptions::fd());
    a.send(&fd(0x190)).await.unwrap();
    a.send(&classic(SENTINEL, 12)).await.unwrap();
    let got = next(&mut d, "d").await;
    assert_eq!(got, fd(0x190));
    assert!(got.is_fd() && got.is_brs());
    assert_eq!(next(&mut d, "d").await, classic(SENTINEL, 12));
    assert_eq!(next(&mut c, "c").await, classic(SENTINEL, 12));
    let err = c.send(&fd(0x191)).await.unwrap_err();
    assert_eq!(err.kind(), ErrorKind::InvalidInput, "{err}");
}

#[tokio::test]
async fn loopback_conforms() {
    conformance("loopback:conformance").await;
}
