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

/// Real time, real I/O: these bound a hang, named so a timeout says what it waited for. They
/// are generous (the process is ready in well under a second; a reply takes microseconds).
const READY_TIMEOUT: Duration = Duration::from_secs(60);
/// A request's deadline over the served pseudo-terminals.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the GCS axis may take to report on target (it settles in 25 ms of bench time).
const ON_TARGET_TIMEOUT: Duration = Duration::from_secs(10);

/// The lines `bpc sim serve` prints before `ready`; fails if it ends first or says nothing
/// for [`READY_TIMEOUT`].
fn until_ready(stdout: std::process::ChildStdout) -> Vec<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let mut announced = Vec::new();
    loop {
        match rx.recv_timeout(READY_TIMEOUT) {
            Ok(Ok(line)) if line == "ready" => return announced,
            Ok(Ok(line)) => announced.push(line),
            Ok(Err(e)) => panic!("reading bpc sim serve's output: {e} (so far: {announced:?})"),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                panic!("bpc sim serve ended before `ready`; it said {announced:?}")
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => panic!(
                "waiting for bpc sim serve's `ready`: nothing for {READY_TIMEOUT:?}; it said \
                 {announced:?}"
            ),
        }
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
    // Wait for the announcement, line by line (an event, not a delay), within a bound.
    let announced = until_ready(stdout);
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
            request_timeout: REQUEST_TIMEOUT,
            ..stage_driver_config(&Bench::virgo_lab().plant.unwrap().stage)
        },
    )
    .unwrap();
    stage.move_absolute(0.2e-3).await.unwrap();
    assert!((stage.position().await.unwrap() - 0.2e-3).abs() < 1e-9);

    let mut gcs = GcsDriver::new(
        SerialConnector::new(path("pzt1-gcs"), LineSettings::plain(115_200)),
        GcsConfig {
            request_timeout: REQUEST_TIMEOUT,
            ..GcsConfig::e727_tip_tilt()
        },
    )
    .unwrap();
    assert_eq!(gcs.identify().await.unwrap().model, "E-727");
    gcs.set_servo(Axis::Y, true).await.unwrap();
    gcs.move_to(Axis::Y, -80e-6).await.unwrap();
    let deadline = tokio::time::Instant::now() + ON_TARGET_TIMEOUT;
    let mut polls = 0u64;
    while !gcs.on_target(Axis::Y).await.unwrap() {
        polls += 1;
        assert!(
            tokio::time::Instant::now() < deadline,
            "waiting for the served Pzt1 Y axis on target at -80 µrad: not within \
             {ON_TARGET_TIMEOUT:?} ({polls} ONT? polls), position {:?}",
            gcs.position(Axis::Y).await
        );
    }
    assert!((gcs.position(Axis::Y).await.unwrap() + 80e-6).abs() < 0.5e-6);
    drop(serve);
    let _ = std::fs::remove_dir_all(&dir);
}
