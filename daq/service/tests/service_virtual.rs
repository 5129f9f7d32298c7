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
    run_for(Duration::from_secs(6)).await;
    let s = running.snapshot();
    for source in [Source::Nf, Source::Ff, Source::Psd] {
        let d = device(&s, source);
        assert!(d.up, "{d:?}");
        // 6 s at 10 kHz, less the set-up time.
        assert!(d.samples_total > 50_000, "{d:?}");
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
