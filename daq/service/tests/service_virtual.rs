//! The service against the embedded virtual bench, in-process, on tokio's
//! paused clock: acquisition of every board, the servo in the loop, a board
//! unplugged at run time.

mod common;

use std::time::Duration;

use bpc_daqd::stream::{LoopState, Source};
use bpc_sim::virtual_bench::VirtualBench;
use common::{run_for, start_virtual, temp_dir, virtual_config};

fn device(s: &bpc_daqd::status::Snapshot, source: Source) -> bpc_daqd::status::DeviceStatus {
    s.devices
        .iter()
        .find(|d| d.source == source)
        .unwrap()
        .clone()
}

#[tokio::test(start_paused = true)]
async fn every_board_streams_and_the_servo_locks_the_beam() {
    let dir = temp_dir("locks");
    let running = start_virtual(virtual_config(|t| t), "daqd-test-locks", &dir).await;
    run_for(Duration::from_secs(12)).await;
    let s = running.snapshot();
    for source in [Source::Nf, Source::Ff, Source::Psd] {
        let d = device(&s, source);
        assert!(d.up, "{d:?}");
        // 12 s at 10 kHz, less the set-up time.
        assert!(d.samples_total > 110_000, "{d:?}");
        assert_eq!((d.gaps_total, d.missing_samples_total), (0, 0), "{d:?}");
    }
    let dac = device(&s, Source::Dac);
    assert!(dac.up && dac.samples_total > 10_000, "{dac:?}");
    assert_eq!(
        s.loop_status.state,
        LoopState::Locked,
        "{:?}",
        s.loop_status
    );
    // Locked: the beam sits within the low-frequency requirement of its zero
    // (4.2 µm, 0.35 µrad), judged on the mean over the last update.
    let pos = s.beam.position.map(Option::unwrap);
    assert!(pos[0].abs() < 4.2e-6 && pos[1].abs() < 4.2e-6, "{pos:?}");
    assert!(pos[2].abs() < 0.35e-6 && pos[3].abs() < 0.35e-6, "{pos:?}");
    // The piezos moved off their zero voltages to hold it.
    assert!(s.piezo.command_v.iter().all(Option::is_some));
    // BLRMS (10 s segments) and the margins (10 s of spectra) are known by now.
    assert!(
        s.beam.blrms.iter().flatten().all(Option::is_some),
        "{:?}",
        s.beam.blrms
    );
    assert!(
        s.beam.requirement_ratio.iter().all(Option::is_some),
        "{:?}",
        s.beam
    );
    running.shutdown().await.unwrap();
}

#[tokio::test(start_paused = true)]
async fn a_board_unplugged_at_run_time_is_down_and_the_others_keep_recording() {
    let dir = temp_dir("unplugged");
    let running = start_virtual(
        virtual_config(|t| t.replace("enabled = true", "enabled = false")),
        "daqd-test-unplugged",
        &dir,
    )
    .await;
    run_for(Duration::from_secs(2)).await;
    let before = running.snapshot();
    assert!(device(&before, Source::Ff).up);
    let ctl = running.bench.clone().unwrap();
    ctl.send(Box::new(|b: &mut VirtualBench| {
        b.adc_boards_mut()[1].set_silent(true);
        Vec::new()
    }))
    .await
    .unwrap();
    run_for(Duration::from_secs(2)).await;
    let during = running.snapshot();
    let ff = device(&during, Source::Ff);
    assert!(!ff.up, "{ff:?}");
    assert!(ff.state.starts_with("down"), "{ff:?}");
    for source in [Source::Nf, Source::Psd] {
        let (a, b) = (device(&before, source), device(&during, source));
        assert!(b.up, "{b:?}");
        // Two more seconds at 10 kHz, every one of them delivered.
        assert!(b.samples_total >= a.samples_total + 19_000, "{a:?} → {b:?}");
        assert_eq!(b.missing_samples_total, 0, "{b:?}");
    }
    // Plugged back in: the board's heartbeats resume and it streams again,
    // the silence counted as a gap, not hidden.
    ctl.send(Box::new(|b: &mut VirtualBench| {
        b.adc_boards_mut()[1].set_silent(false);
        Vec::new()
    }))
    .await
    .unwrap();
    run_for(Duration::from_secs(2)).await;
    let after = running.snapshot();
    let ff = device(&after, Source::Ff);
    assert!(ff.up, "{ff:?}");
    assert!(ff.samples_total > device(&during, Source::Ff).samples_total + 10_000);
    assert!(ff.missing_samples_total >= 15_000, "{ff:?}");
    assert!(ff.reconnects_total >= 1, "{ff:?}");
    running.shutdown().await.unwrap();
}

/// Every NF sample the board put on the bus, decoded by an independent tap on
/// the same in-process bus, until `stop` fires: index → counts.
fn tap_nf(
    bus: &str,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) -> tokio::task::JoinHandle<std::collections::BTreeMap<u64, [i32; 4]>> {
    use bpc_drivers::adc::codec::{AdcMessage, decode};
    use bpc_drivers::can::{CanBus, CanFilter, LoopbackSocket, OpenOptions};
    let mut socket = LoopbackSocket::open(
        bus,
        &OpenOptions {
            filters: vec![CanFilter::standard_exact(0x190)],
            ..OpenOptions::fd()
        },
    );
    tokio::spawn(async move {
        let mut seen = std::collections::BTreeMap::new();
        loop {
            let f = tokio::select! {
                biased;
                f = socket.recv() => f,
                _ = &mut stop => break,
            };
            let Ok(f) = f else { break };
            if let Ok(AdcMessage::Stream(_, s)) = decode(&f) {
                for (k, v) in s.samples().iter().enumerate() {
                    seen.insert(s.first_index + k as u64, *v);
                }
            }
        }
        seen
    })
}

#[tokio::test(start_paused = true)]
async fn the_recording_holds_every_sample_the_board_sent() {
    use bpc_daqd::recorder::schema::RawBlockProto;
    use prost::Message as _;
    let dir = temp_dir("every-sample");
    let bus = "daqd-test-every-sample";
    let running = start_virtual(virtual_config(|t| t), bus, &dir).await;
    let (stop_tap, stop_rx) = tokio::sync::oneshot::channel();
    let tap = tap_nf(bus, stop_rx);
    run_for(Duration::from_secs(3)).await;
    let files = running.shutdown().await.unwrap();
    stop_tap.send(()).unwrap();
    let sent = tap.await.unwrap();
    assert_eq!(files.len(), 1, "{files:?}");
    let bytes = std::fs::read(&files[0]).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    assert!(summary.chunk_indexes.len() > 1, "zstd chunks, indexed");
    let mut recorded = std::collections::BTreeMap::new();
    let mut blocks = 0;
    let mut dac_blocks = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/bpc/raw/dac" {
            // One readback per setpoint the servo sent: none missing.
            let b = RawBlockProto::decode(&m.data[..]).unwrap();
            assert_eq!(b.gap_before, 0, "DAC block {}", b.sequence);
            dac_blocks += 1;
        }
        if m.channel.topic != "/bpc/raw/nf" {
            continue;
        }
        assert_eq!(m.channel.schema.as_ref().unwrap().encoding, "protobuf");
        let b = RawBlockProto::decode(&m.data[..]).unwrap();
        assert_eq!(
            b.sequence, blocks,
            "no block lost between acquisition and disk"
        );
        blocks += 1;
        for (k, s) in b.samples.chunks(4).enumerate() {
            let i = b.first_index + k as u64;
            let prev = recorded.insert(i, [s[0], s[1], s[2], s[3]]);
            assert!(prev.is_none(), "index {i} recorded twice");
        }
    }
    assert!(recorded.len() > 25_000, "{}", recorded.len());
    assert!(dac_blocks > 5_000, "{dac_blocks} DAC readbacks");
    // Every sample the board sent from the first recorded one to the last is
    // on disk, with its value: nothing dropped, nothing altered.
    let (first, last) = (
        *recorded.keys().next().unwrap(),
        *recorded.keys().next_back().unwrap(),
    );
    let sent_span: Vec<_> = sent.range(first..=last).collect();
    assert_eq!(sent_span.len(), recorded.len());
    for ((i, a), (j, b)) in sent_span.into_iter().zip(&recorded) {
        assert_eq!((i, a), (j, b));
    }
}

#[tokio::test(start_paused = true)]
async fn a_boards_transmit_overflow_shows_in_the_status_and_the_metrics() {
    let dir = temp_dir("overflow");
    let running = start_virtual(virtual_config(|t| t), "daqd-test-overflow", &dir).await;
    run_for(Duration::from_secs(1)).await;
    let before = device(&running.snapshot(), Source::Nf);
    assert_eq!(
        (before.missing_samples_total, before.overflow_samples_total),
        (0, 0)
    );
    // The NF board drops 500 samples from its transmit queue, as a full FIFO
    // on a slow bus does, and reports them (OVERFLOW flag, EMCY OVERFLOW).
    let ctl = running.bench.clone().unwrap();
    ctl.send(Box::new(|b: &mut VirtualBench| {
        b.adc_boards_mut()[0].overflow_next(500);
        Vec::new()
    }))
    .await
    .unwrap();
    run_for(Duration::from_secs(1)).await;
    let s = running.snapshot();
    let nf = device(&s, Source::Nf);
    assert!(nf.up, "{nf:?}");
    assert_eq!(
        (
            nf.gaps_total,
            nf.missing_samples_total,
            nf.overflow_samples_total
        ),
        (1, 500, 500),
        "{nf:?}"
    );
    assert!(nf.emergencies_total >= 1, "{nf:?}");
    for source in [Source::Ff, Source::Psd] {
        let d = device(&s, source);
        assert_eq!(
            (d.missing_samples_total, d.overflow_samples_total),
            (0, 0),
            "{d:?}"
        );
    }
    // What Prometheus scrapes says the same.
    let m = bpc_daqd::metrics::Metrics::new();
    m.update(&s);
    let text = m.encode();
    for series in [
        "bpc_device_overflow_samples_total{device=\"nf\"} 500",
        "bpc_device_missing_samples_total{device=\"nf\"} 500",
        "bpc_device_gaps_total{device=\"nf\"} 1",
    ] {
        assert!(
            text.lines().any(|l| l == series),
            "no `{series}` in:\n{text}"
        );
    }
    running.shutdown().await.unwrap();
}
