//! The GCS driver against the virtual controller configured as the real PI
//! devices of the bench (`GcsControllerConfig::e727_s335`, `::e517`), over
//! `tokio::io::duplex` with paused tokio time: what a driver written for the
//! default virtual controller gets wrong on a real bench the first time.
//!
//! The shell is the one of `virtual_devices.rs`, reduced to the GCS port: one
//! task pumps host bytes into `receive(...)`, one clock task steps the plant
//! every millisecond of tokio time (ten 10 kHz samples per tick).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use bpc_drivers::device::{Axis, TipTilt};
use bpc_drivers::gcs::command::{AtzQuery, AxisId, Command, Query};
use bpc_drivers::gcs::{GcsConfig, GcsDriver, GcsError, GcsErrorCode};
use bpc_drivers::serial::{BoxedStream, Connector, OnceConnector};
use bpc_sim::bench::Bench;
use bpc_sim::devices::gcs::{GcsController, GcsControllerConfig, GcsFaults};
use bpc_sim::plant::Plant;
use bpc_sim::plant::piezo::PiezoAxisSpec;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::Instant;

/// Plant samples per clock tick (10 kHz plant, 1 ms tick).
const SAMPLES_PER_TICK: usize = 10;

struct Rig {
    plant: Plant,
    gcs: GcsController,
    /// True mirror tilts `[x, y]` after the last sample, rad.
    tilt_rad: [f64; 2],
}

type Preset = fn(&PiezoAxisSpec, &PiezoAxisSpec, f64) -> GcsControllerConfig;

/// The controller `preset` (edited by `edit`) on mirror Pzt1, served over a
/// duplex stream, with the plant clock running.
fn rig(
    preset: Preset,
    edit: impl FnOnce(&mut GcsControllerConfig),
) -> (Arc<Mutex<Rig>>, BoxedStream) {
    let plant = Plant::new(&Bench::virgo_lab(), 1).unwrap();
    let c = plant.config();
    let mut cfg = preset(&c.pzt1.x, &c.pzt1.y, c.rate_hz);
    edit(&mut cfg);
    let rig = Arc::new(Mutex::new(Rig {
        gcs: GcsController::new(cfg).unwrap(),
        plant,
        tilt_rad: [0.0; 2],
    }));
    let (host, mut device) = tokio::io::duplex(4096);
    let served = rig.clone();
    tokio::spawn(async move {
        let mut buf = [0u8; 512];
        loop {
            let n = match device.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let reply = served
                .lock()
                .unwrap()
                .gcs
                .receive(&buf[..n], Duration::ZERO);
            if !reply.is_empty() && device.write_all(&reply).await.is_err() {
                return;
            }
        }
    });
    let clocked = rig.clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        loop {
            tick.tick().await;
            let mut r = clocked.lock().unwrap();
            let r = &mut *r;
            for _ in 0..SAMPLES_PER_TICK {
                let v = r.gcs.before_sample();
                let mut volts: [f64; 4] = std::array::from_fn(|i| r.plant.piezos().spec(i).v_zero);
                volts[0] = v[0];
                volts[1] = v[1];
                let s = r.plant.step(volts);
                let tilt = [s.mirror_tilt_rad[0], s.mirror_tilt_rad[1]];
                r.tilt_rad = tilt;
                r.gcs.after_sample(tilt);
            }
        }
    });
    (rig, Box::new(host))
}

fn driver(host: BoxedStream, config: GcsConfig) -> GcsDriver<impl Connector> {
    GcsDriver::new(OnceConnector::new(host), config).unwrap()
}

/// Let virtual time pass (the clock is paused: this waits for nothing real).
async fn let_pass(d: Duration) {
    tokio::time::sleep(d).await;
}

/// `HLP?` as raw reply lines, without the driver's own parsing.
struct HelpLines;

impl Command for HelpLines {
    const MNEMONIC: &'static str = "HLP?";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(b"HLP?\n");
        Ok(())
    }
    fn decode(_: &str) -> Result<Self, GcsError> {
        Err(GcsError::InvalidInput("test-only command".into()))
    }
}

impl Query for HelpLines {
    type Response = Vec<String>;
    fn parse_response(&self, lines: &[String]) -> Result<Vec<String>, GcsError> {
        Ok(lines.to_vec())
    }
    fn encode_response(_: &Vec<String>, _: &mut Vec<u8>) {}
}

/// Point 1: the E-727 works in mrad with a one-sided travel; the preset's µrad
/// and ±2.5 mrad must not be what the driver sends.
#[tokio::test(start_paused = true)]
async fn e727_in_mrad_gets_targets_in_mrad_and_reports_its_own_travel() {
    let (rig, host) = rig(GcsControllerConfig::e727_s335, |_| {});
    let mut d = driver(host, GcsConfig::e727_tip_tilt());
    d.set_servo(Axis::X, true).await.unwrap();
    d.move_to(Axis::X, 150e-6).await.unwrap();
    let_pass(Duration::from_millis(100)).await;
    assert!(d.on_target(Axis::X).await.unwrap());
    let x = d.position(Axis::X).await.unwrap();
    assert!((x - 150e-6).abs() < 1e-7, "{x}");
    let tilt = rig.lock().unwrap().tilt_rad[0];
    assert!((tilt - 150e-6).abs() < 1e-7, "the mirror is there: {tilt}");
    let (lo, hi) = d.range(Axis::X).await.unwrap();
    assert!(
        (lo + 1.5e-3).abs() < 1e-12 && (hi - 36.5e-3).abs() < 1e-12,
        "{lo} {hi}"
    );
}

/// Point 2: an error a query latched belongs to that query, not to the SVO
/// after it.
#[tokio::test(start_paused = true)]
async fn an_error_latched_by_an_answered_query_is_blamed_on_that_query() {
    let (rig, host) = rig(GcsControllerConfig::e727_s335, |_| {});
    let mut d = driver(host, GcsConfig::e727_tip_tilt());
    d.set_servo(Axis::X, true).await.unwrap();
    rig.lock().unwrap().gcs.set_faults(GcsFaults {
        latch_after_next_reply: Some(GcsErrorCode::Other(555)),
        ..GcsFaults::default()
    });
    let e = d.position(Axis::X).await.unwrap_err();
    assert!(
        matches!(&e, GcsError::Device { command, code: GcsErrorCode::Other(555) } if command == "POS? 1"),
        "{e:?}"
    );
    d.set_servo(Axis::Y, true).await.unwrap();
}

/// Point 3: `ATZ` runs in the background; the driver waits for `ATZ?`.
#[tokio::test(start_paused = true)]
async fn auto_zero_waits_for_the_controller_to_report_completion() {
    let (rig, host) = rig(GcsControllerConfig::e727_s335, |c| {
        c.auto_zero_time_s = 3.0;
    });
    let low_v = rig.lock().unwrap().gcs.config().axes[0].auto_zero_low_v;
    let mut d = driver(host, GcsConfig::e727_tip_tilt());
    d.set_servo(Axis::X, true).await.unwrap();
    let start = Instant::now();
    d.auto_zero(Axis::X, low_v).await.unwrap();
    assert!(
        start.elapsed() >= Duration::from_secs(3),
        "{:?}",
        start.elapsed()
    );
    let done = d
        .query(&AtzQuery::one(AxisId::new("1").unwrap()))
        .await
        .unwrap();
    assert!(done[0].1, "ATZ? says done");
}

/// Point 4: the E-517 powers up OFFLINE; without `ONL` the mirror never moves.
#[tokio::test(start_paused = true)]
async fn e517_is_put_online_and_the_mirror_moves() {
    let (rig, host) = rig(GcsControllerConfig::e517, |_| {});
    let id = |s: &str| AxisId::new(s).unwrap();
    let cfg = GcsConfig {
        axis_x: id("A"),
        axis_y: id("B"),
        ..GcsConfig::e727_tip_tilt()
    };
    let mut d = driver(host, cfg);
    d.set_servo(Axis::X, true).await.unwrap();
    d.move_to(Axis::X, 100e-6).await.unwrap();
    let_pass(Duration::from_millis(100)).await;
    let tilt = rig.lock().unwrap().tilt_rad[0];
    assert!((tilt - 100e-6).abs() < 1e-7, "the mirror moved: {tilt}");
    assert!(d.on_target(Axis::X).await.unwrap());
}

/// Point 5: `HLP?` comes in cp1252 with `µ`; it is decoded, not dropped. An
/// unanswered query is a device error named after it.
#[tokio::test(start_paused = true)]
async fn help_in_cp1252_is_decoded_and_unknown_queries_are_named() {
    let (_rig, host) = rig(GcsControllerConfig::e727_s335, |_| {});
    let mut d = driver(host, GcsConfig::e727_tip_tilt());
    let help = d.query(&HelpLines).await.unwrap();
    assert_eq!(
        help.first().unwrap(),
        "The following commands are available:"
    );
    assert!(help.iter().any(|l| l.contains("µrad")), "{help:?}");
    assert!(help.iter().any(|l| l.starts_with("PUN? ")));
    let e = d
        .query(&bpc_drivers::gcs::command::OnlQuery::one(id1()))
        .await
        .unwrap_err();
    assert!(
        matches!(&e, GcsError::Device { command, code: GcsErrorCode::UnknownCommand } if command == "ONL? 1"),
        "{e:?}"
    );
    // The link is in step afterwards.
    assert_eq!(d.position(Axis::X).await.unwrap(), 0.0);
}

fn id1() -> AxisId {
    AxisId::new("1").unwrap()
}
