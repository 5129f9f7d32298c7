//! The vcan suite's bench tests: the drivers talk over kernel SocketCAN
//! (`vcan0`, or `BPC_VCAN_IFACE`) to the virtual bench's devices — every board
//! identified, FD streams from both quadrant boards with gap checking, the
//! classic decimated stream, the servo closed over the bus in lockstep (the
//! requirement judged on the plant's true beam, the in-loop error beside it), a
//! `candump` log of a session replayed through the stream decoder, and
//! `bpc sim serve` as a second process. Run by `ci/vcan.sh`:
//!
//! ```text
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_bench)
//! ```
//!
//! Real sockets need real time, so the clock is not paused; the bench runs in
//! lockstep (the host's SYNCs pace it), so the data do not depend on timing.
//! The scenarios share vcan0 and run one after the other in one test.

mod bench_scenarios;

use std::time::Duration;

use bench_scenarios::{
    Serve, boards_identify_stream_and_log, lockstep_dac, lockstep_link, lockstep_loop,
    sync_and_collect, sync_mode,
};
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{AnyCanBus, OpenOptions};

use bpc_drivers::device::QuadrantAdc;
use bpc_drivers::selector::Selector;

fn iface() -> String {
    std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())
}

fn open() -> AnyCanBus {
    let sel: Selector = format!("socketcan:{}", iface()).parse().unwrap();
    sel.open_can(&OpenOptions::fd())
        .unwrap_or_else(|e| panic!("{e} (run the vcan suite through ci/vcan.sh)"))
}

async fn servo_closes_over_vcan_in_lockstep() {
    let r = lockstep_loop(open(), open, 4, 30_000, 10_000, true).await;
    assert_eq!(r.stats.samples, 30_000);
    let s = r.stats;
    assert_eq!((s.missing_samples, s.misaligned, s.lost_periods), (0, 0, 0));
    assert_eq!(r.state, bpc_daq::servo::ServoState::Locked);
    // The tilt loops (20 Hz) settle within the 3 s run; the 1 Hz shift loops need longer
    // (`lockstep_loop.rs` judges them over 8 s on the in-process bus). The verdict is the
    // plant's true beam at the reference plane, 10 Hz low-passed; the in-loop error beside it.
    let (_, tilt) = r.requirement;
    for d in [2, 3] {
        assert!(
            r.beam_lf_rms[d] < tilt && r.error_rms[d] < tilt,
            "{}: true beam LF RMS {:e}, in-loop error RMS {:e}, requirement {tilt:e}",
            bpc_daq::servo::DOF_NAMES[d],
            r.beam_lf_rms[d],
            r.error_rms[d]
        );
    }
}

async fn a_second_process_serves_the_bench() {
    let _serve = Serve::start(&["--bus", &format!("socketcan:{}", iface()), "--seed", "3"]);
    let link = lockstep_link();
    let mut nf = AdcDriver::new(open(), NodeId::NF, link).unwrap();
    let mut ff = AdcDriver::new(open(), NodeId::FF, link).unwrap();
    let mut psd = AdcDriver::new(open(), NodeId::PSD, link).unwrap();
    let mut dac = lockstep_dac(open());
    for b in [&mut nf, &mut ff, &mut psd] {
        assert!(
            b.identify()
                .await
                .unwrap()
                .model
                .starts_with("quadrant-adc")
        );
    }
    dac.identify().await.unwrap();
    for b in [&mut nf, &mut ff] {
        sync_mode(b).await;
    }
    let got = sync_and_collect(&mut nf, &mut [(&mut ff, 200)], 1, 200).await;
    assert_eq!(got[0].len(), 200);
    assert_eq!(got[0].last().unwrap().first_index, 200);
    assert!(got[0].iter().all(|b| b.gap_before == 0));
}

/// A scenario that hangs fails here, with its name, instead of at the suite's
/// guest timeout.
async fn bounded<F: std::future::Future<Output = ()>>(name: &str, f: F) {
    tokio::time::timeout(Duration::from_secs(120), f)
        .await
        .unwrap_or_else(|_| panic!("vcan scenario `{name}` did not finish within 120 s"));
}

#[tokio::test]
async fn the_virtual_bench_over_vcan() {
    bounded("boards", boards_identify_stream_and_log(open, &iface())).await;
    bounded("servo", servo_closes_over_vcan_in_lockstep()).await;
    bounded("two processes", a_second_process_serves_the_bench()).await;
}
