//! `bpc sim serve` as a separate process: a driver client in this process talks
//! to its serial devices through the pseudo-terminals it links (real time, since
//! a serial-only session sends no SYNC to pace a lockstep bench).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use bpc_drivers::device::{Axis, TipTilt, TranslationStage};
use bpc_drivers::gcs::{GcsConfig, GcsDriver};
use bpc_drivers::serial::{LineSettings, SerialConnector};
use bpc_drivers::shot::{ShotConfig, ShotDriver};
use bpc_sim::bench::Bench;
use bpc_sim::virtual_bench::stage_driver_config;

struct Serve(std::process::Child);

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test]
async fn a_driver_process_talks_to_the_served_bench() {
    let dir = std::env::temp_dir().join(format!("bpc-sim-serve-{}", std::process::id()));
    let mut child = Command::new(env!("CARGO_BIN_EXE_bpc"))
        .args([
            "sim",
            "serve",
            "--bus",
            "loopback:serve-test",
            "--realtime",
            "--piezo-driver",
            "gcs",
            "--serial-dir",
        ])
        .arg(&dir)
        .stdout(Stdio::piped())
        .spawn()
        .expect("start bpc sim serve");
    let stdout = child.stdout.take().unwrap();
    let serve = Serve(child);
    // Wait for the announcement, line by line (an event, not a delay).
    let mut announced = Vec::new();
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap();
        if line == "ready" {
            break;
        }
        announced.push(line);
    }
    assert!(
        announced.iter().any(|l| l.contains("stage-shot")),
        "{announced:?}"
    );
    assert!(announced[0].contains("NF ADC 0x10"), "{announced:?}");

    let path = |name: &str| dir.join(name).display().to_string();
    // The served bench's stage (a SHOT-702: the driver opens it at 38400 Bd
    // with RTS/CTS), with real-time request deadlines.
    let mut stage = ShotDriver::open_serial(
        path("stage-shot"),
        ShotConfig {
            request_timeout: Duration::from_secs(5),
            ..stage_driver_config(&Bench::virgo_lab().plant.unwrap().stage)
        },
    )
    .unwrap();
    stage.move_absolute(0.2e-3).await.unwrap();
    assert!((stage.position().await.unwrap() - 0.2e-3).abs() < 1e-9);

    let mut gcs = GcsDriver::new(
        SerialConnector::new(path("pzt1-gcs"), LineSettings::plain(115_200)),
        GcsConfig {
            request_timeout: Duration::from_secs(5),
            ..GcsConfig::e727_tip_tilt()
        },
    )
    .unwrap();
    assert_eq!(gcs.identify().await.unwrap().model, "E-727");
    gcs.set_servo(Axis::Y, true).await.unwrap();
    gcs.move_to(Axis::Y, -80e-6).await.unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while !gcs.on_target(Axis::Y).await.unwrap() {
        assert!(tokio::time::Instant::now() < deadline, "never on target");
    }
    assert!((gcs.position(Axis::Y).await.unwrap() + 80e-6).abs() < 0.5e-6);
    drop(serve);
    let _ = std::fs::remove_dir_all(&dir);
}
