//! The ADC and DAC drivers over real kernel SocketCAN (`vcan0`, or
//! `BPC_VCAN_IFACE`), against a scripted board on a second socket. Needs a
//! kernel with vcan; part of the vcan suite:
//!
//! ```text
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_drivers)
//! ```
//!
//! Real sockets need real time, so these tests do not pause the clock; the
//! timeouts are generous (1 s) because the suite may run under emulation.

use std::time::Duration;

use bpc_drivers::adc::AdcDriver;
use bpc_drivers::adc::codec::{StreamFrame, cmd, flags, state};
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::{Heartbeat, NodeId, REQUEST_BASE, Request, Response, SETPOINT_BASE};
use bpc_drivers::can::{AnyCanBus, CanBus, CanFrame, OpenOptions, TxBackpressure};
use bpc_drivers::dac::codec::Setpoints;
use bpc_drivers::dac::{DacConfig, DacDriver};
use bpc_drivers::device::{AdcConfig, QuadrantAdc};
use bpc_drivers::selector::Selector;

fn open() -> AnyCanBus {
    let iface = std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    let sel: Selector = format!("socketcan:{iface}").parse().unwrap();
    sel.open_can(&OpenOptions::fd()).unwrap()
}

const LINK: LinkConfig = LinkConfig {
    request_timeout: Duration::from_secs(1),
    heartbeat_timeout: Duration::from_secs(5),
    backlog_capacity: 1024,
    tx_backpressure: TxBackpressure::DEFAULT,
};

async fn answer(peer: &mut AnyCanBus, node: NodeId, command: u8, payload: [u8; 6]) -> Request {
    loop {
        let f = peer.recv().await.unwrap();
        if f.id() == node.cob_id(REQUEST_BASE) {
            let r = Request::decode(&f).unwrap();
            assert_eq!(r.command, command);
            let resp = Response {
                command,
                token: r.token,
                outcome: Ok(payload),
            };
            peer.send(&resp.encode(node)).await.unwrap();
            return r;
        }
    }
}

#[tokio::test]
async fn adc_streams_over_vcan_with_gap_accounting() {
    let node = NodeId::FF;
    let mut driver = AdcDriver::new(open(), node, LINK).unwrap();
    let mut peer = open();
    let cfg = AdcConfig {
        rate_hz: 10_000.0,
        gain: 0,
        samples_per_frame: 4,
    };
    let (r, _) = tokio::join!(
        async {
            driver.configure(cfg).await?;
            driver.start().await
        },
        async {
            let hb = Heartbeat {
                state: state::STOPPED,
                flags_lo: 0,
                sample_index: 0,
            };
            peer.send(&hb.encode(node)).await.unwrap();
            answer(&mut peer, node, cmd::CONFIGURE, [0; 6]).await;
            answer(&mut peer, node, cmd::START, [0; 6]).await;
        }
    );
    r.unwrap();
    let frame = |seq: u8, first: u64| -> CanFrame {
        let s: Vec<[i32; 4]> = (0..4)
            .map(|k| [(first + k) as i32, -1, 8_388_607, -8_388_607])
            .collect();
        StreamFrame::new(seq, flags::STREAMING, first, &s)
            .unwrap()
            .encode(node)
    };
    for (seq, first) in [(0u8, 0u64), (1, 4), (3, 12)] {
        peer.send(&frame(seq, first)).await.unwrap();
    }
    let a = driver.next_block().await.unwrap();
    let b = driver.next_block().await.unwrap();
    let c = driver.next_block().await.unwrap();
    assert_eq!((a.first_index, b.first_index, c.first_index), (0, 4, 12));
    assert_eq!(c.gap_before, 4);
    assert_eq!(c.samples[3], [15, -1, 8_388_607, -8_388_607]);
    let s = driver.stats();
    assert_eq!((s.gaps, s.missing_samples, s.malformed), (1, 4, 0));
}

#[tokio::test]
async fn dac_setpoints_over_vcan() {
    let node = NodeId::DAC;
    let mut driver = DacDriver::new(
        open(),
        node,
        DacConfig {
            link: LINK,
            ..DacConfig::default()
        },
    )
    .unwrap();
    let mut peer = open();
    let (r, f) = tokio::join!(driver.write_setpoints([1.0, 2.0, 3.0, 4.0], 9), async {
        loop {
            let f = peer.recv().await.unwrap();
            if f.id() == node.cob_id(SETPOINT_BASE) {
                return f;
            }
        }
    });
    r.unwrap();
    assert!(f.is_fd() && f.is_brs(), "{f}");
    let sp = Setpoints::decode(&f).unwrap();
    assert_eq!(sp.sample_index, 9);
    assert_eq!(sp.values, [50_000, 100_000, 150_000, 200_000]);
}
