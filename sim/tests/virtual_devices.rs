//! The real drivers of `bpc-drivers` against the virtual GCS and SHOT
//! controllers, over `tokio::io::duplex` with paused (virtual) tokio time, and
//! once each over a real pseudo-terminal pair (real I/O, the plant stepped per
//! request: injected time there too).
//!
//! The test shell below is deliberately small (the production shell is the
//! virtual bench's): one task per device port pumps host bytes into
//! `receive(...)` and writes the replies back; one clock task steps the plant
//! every millisecond of tokio time, ten 10 kHz samples per tick, calling the
//! devices in the contract's order (before_sample, plant step, after_sample).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use bpc_drivers::device::{Axis, TipTilt, TranslationStage};
use bpc_drivers::error::{Error, ErrorKind};
use bpc_drivers::gcs::command::{Command, PosQuery, Svo};
use bpc_drivers::gcs::{AxisId, GcsConfig, GcsDriver, GcsError, GcsErrorCode};
use bpc_drivers::serial::{BoxedStream, Connector, OnceConnector};
use bpc_drivers::shot::codec::{Ack, Go, MoveAbsolute};
use bpc_drivers::shot::{AxisScale, ShotConfig, ShotDriver, ShotError, ShotModel};
use bpc_sim::bench::Bench;
use bpc_sim::devices::DEFAULT_GARBAGE;
use bpc_sim::devices::gcs::{GcsController, GcsControllerConfig, GcsFaults};
use bpc_sim::devices::shot::{ShotController, ShotFaults};
use bpc_sim::plant::Plant;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

/// The mirror the GCS controller drives (0: Pzt1).
const MIRROR: usize = 0;

/// Plant samples per clock tick (10 kHz plant, 1 ms tick).
const SAMPLES_PER_TICK: usize = 10;

struct Rig {
    plant: Plant,
    gcs: GcsController,
    shot: ShotController,
    now: Duration,
}

impl Rig {
    fn new(seed: u64, sensor_noise_rad: f64) -> Rig {
        let plant = Plant::new(&Bench::virgo_lab(), seed).unwrap();
        let c = plant.config();
        let mut cfg = GcsControllerConfig::for_mirror(&c.pzt1.x, &c.pzt1.y, c.rate_hz);
        cfg.sensor_noise_rad = sensor_noise_rad;
        cfg.noise_seed = seed;
        Rig {
            gcs: GcsController::new(cfg).unwrap(),
            shot: ShotController::default(),
            plant,
            now: Duration::ZERO,
        }
    }

    /// One plant sample, in the device contract's order.
    fn sample(&mut self) {
        let v = self.gcs.before_sample();
        let mut volts: [f64; 4] = std::array::from_fn(|i| self.plant.piezos().spec(i).v_zero);
        volts[2 * MIRROR] = v[0];
        volts[2 * MIRROR + 1] = v[1];
        let s = self.plant.step(volts);
        self.gcs.after_sample([
            s.mirror_tilt_rad[2 * MIRROR],
            s.mirror_tilt_rad[2 * MIRROR + 1],
        ]);
        self.now += Duration::from_secs_f64(self.plant.dt_s());
    }
}

type Shared = Arc<Mutex<Rig>>;

#[derive(Clone, Copy)]
enum Port {
    Gcs,
    Shot,
}

/// Pump bytes between a device end and the device until the host hangs up.
fn serve<S>(stream: S, rig: Shared, port: Port)
where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    serve_stepped(stream, rig, port, 0);
}

/// [`serve`], stepping the plant `samples_per_line` samples for every line terminator (LF) the
/// host sends, before the device reads it: virtual time advances with the requests, not with
/// the wall clock, whatever the chunking of the bytes (0: a clock task steps the plant).
fn serve_stepped<S>(mut stream: S, rig: Shared, port: Port, samples_per_line: usize)
where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    tokio::spawn(async move {
        let mut buf = [0u8; 512];
        loop {
            let n = match stream.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let reply = {
                let mut r = rig.lock().unwrap();
                let r = &mut *r;
                let lines = buf[..n].iter().filter(|&&b| b == b'\n').count();
                for _ in 0..lines * samples_per_line {
                    r.sample();
                }
                match port {
                    Port::Gcs => r.gcs.receive(&buf[..n], r.now),
                    Port::Shot => r.shot.receive(&buf[..n], r.now, r.plant.stage_mut()),
                }
            };
            if !reply.is_empty() && stream.write_all(&reply).await.is_err() {
                return;
            }
        }
    });
}

/// Step the plant as tokio time passes.
fn run_clock(rig: Shared) {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        loop {
            tick.tick().await;
            let mut r = rig.lock().unwrap();
            for _ in 0..SAMPLES_PER_TICK {
                r.sample();
            }
        }
    });
}

/// A connector that hands out one stream, then refuses.
fn once(stream: BoxedStream) -> OnceConnector {
    OnceConnector::new(stream)
}

/// A rig with both devices served over in-memory duplex streams.
fn duplex_rig(seed: u64, sensor_noise_rad: f64) -> (Shared, BoxedStream, BoxedStream) {
    let rig = Arc::new(Mutex::new(Rig::new(seed, sensor_noise_rad)));
    let (gcs_host, gcs_dev) = tokio::io::duplex(4096);
    let (shot_host, shot_dev) = tokio::io::duplex(4096);
    serve(gcs_dev, rig.clone(), Port::Gcs);
    serve(shot_dev, rig.clone(), Port::Shot);
    run_clock(rig.clone());
    (rig, Box::new(gcs_host), Box::new(shot_host))
}

fn gcs_driver(host: BoxedStream) -> GcsDriver<impl Connector> {
    GcsDriver::new(once(host), GcsConfig::e727_tip_tilt()).unwrap()
}

fn shot_config() -> ShotConfig {
    ShotConfig {
        model: ShotModel::Shot702,
        axis: 1,
        // The virgo-lab stage: 1 µm per pulse, ±10 mm. The driver's own travel is
        // set wider so that the controller's NG can be seen.
        pulses_per_m: 1e6,
        travel_m: (-0.02, 0.02),
        request_timeout: Duration::from_secs(1),
        move_timeout: Duration::from_secs(30),
        poll_interval: Duration::from_millis(10),
        other_axes: Vec::new(),
    }
}

/// [`shot_config`] with the controller's axis 2 (a motor with nothing on it
/// in the virtual bench) scaled like axis 1.
fn shot_config_both_axes() -> ShotConfig {
    ShotConfig {
        other_axes: vec![AxisScale {
            axis: 2,
            pulses_per_m: 1e6,
            travel_m: (-0.02, 0.02),
        }],
        ..shot_config()
    }
}

/// Let virtual time pass (the clock is paused: this advances it, it waits for nothing real).
async fn let_pass(d: Duration) {
    tokio::time::sleep(d).await;
}

/// A raw request line, to send what the typed commands never would.
struct Raw(&'static str);

impl Command for Raw {
    const MNEMONIC: &'static str = "RAW";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(self.0.as_bytes());
        out.push(b'\n');
        Ok(())
    }
    fn decode(_: &str) -> Result<Self, GcsError> {
        Err(GcsError::InvalidInput("test-only command".into()))
    }
}

fn device_code(e: &GcsError) -> GcsErrorCode {
    match e {
        GcsError::Device { code, .. } => *code,
        other => panic!("expected a device error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- GCS

#[tokio::test(start_paused = true)]
async fn gcs_identifies_and_reports_its_axes_and_limits() {
    let (rig, host, _) = duplex_rig(1, 0.0);
    let mut d = gcs_driver(host);
    let id = d.identify().await.unwrap();
    assert_eq!(id.model, "E-727");
    let axes = d.axes().await.unwrap();
    assert_eq!(
        axes,
        vec![AxisId::new("1").unwrap(), AxisId::new("2").unwrap()]
    );
    let (lo, hi) = d.range(Axis::X).await.unwrap();
    let (tl, th) = rig.lock().unwrap().plant.config().pzt1.x.range_rad();
    assert!((lo - 0.9 * tl).abs() < 1e-12 && (hi - 0.9 * th).abs() < 1e-12);
    assert_eq!(d.last_error().await.unwrap(), GcsErrorCode::NoError);
}

#[tokio::test(start_paused = true)]
async fn gcs_closed_loop_reaches_the_target_and_reports_on_target() {
    // 5 nrad RMS sensor noise, as a capacitive sensor would add.
    let (rig, host, _) = duplex_rig(2, 5e-9);
    let mut d = gcs_driver(host);
    d.set_servo(Axis::X, true).await.unwrap();
    d.set_servo(Axis::Y, true).await.unwrap();
    assert!(d.servo(Axis::X).await.unwrap());
    let start = Instant::now();
    d.move_to(Axis::X, 400e-6).await.unwrap();
    d.move_to(Axis::Y, -250e-6).await.unwrap();
    assert!(!d.on_target(Axis::X).await.unwrap(), "not there at once");
    let mut polls = 0;
    while !(d.on_target(Axis::X).await.unwrap() && d.on_target(Axis::Y).await.unwrap()) {
        polls += 1;
        assert!(polls < 100, "not on target after 100 ms");
        let_pass(Duration::from_millis(1)).await;
    }
    // The controller reached its 0.1 µrad band within 30 ms of virtual time.
    assert!(
        start.elapsed() <= Duration::from_millis(30),
        "{:?}",
        start.elapsed()
    );
    let x = d.position(Axis::X).await.unwrap();
    let y = d.position(Axis::Y).await.unwrap();
    assert!(
        (x - 400e-6).abs() < 1e-7 && (y + 250e-6).abs() < 1e-7,
        "{x} {y}"
    );
    // The true mirror tilt agrees with what the controller reports.
    let truth = rig.lock().unwrap().plant.piezos().tilt_rad(2 * MIRROR);
    assert!((truth - 400e-6).abs() < 1e-7, "{truth}");
    let v = d.voltage(Axis::X).await.unwrap();
    assert!(v > 75.0 && v < 85.0, "{v}");
    // Relative move from the present target.
    d.move_by(Axis::X, -50e-6).await.unwrap();
    assert!((d.target(Axis::X).await.unwrap() - 350e-6).abs() < 1e-12);
}

#[tokio::test(start_paused = true)]
async fn gcs_open_loop_voltage_drives_the_mirror_by_its_gain() {
    let (rig, host, _) = duplex_rig(3, 0.0);
    let mut d = gcs_driver(host);
    d.set_voltage(Axis::X, 80.0).await.unwrap();
    assert_eq!(d.open_loop_output(Axis::X).await.unwrap(), 80.0);
    // The output follows at the next servo sample.
    let_pass(Duration::from_millis(50)).await;
    assert_eq!(d.voltage(Axis::X).await.unwrap(), 80.0);
    let gain = rig.lock().unwrap().plant.config().pzt1.x.gain_rad_per_v;
    let tilt = d.position(Axis::X).await.unwrap();
    // 30 V above the zero voltage, less the play operator's lag (0.3 × 1.5 V).
    let want = gain * (30.0 - 0.45);
    assert!((tilt - want).abs() < 0.5e-6, "{tilt} vs {want}");
    assert!(
        !d.on_target(Axis::X).await.unwrap(),
        "ONT? is 0 in open loop"
    );
}

#[tokio::test(start_paused = true)]
async fn gcs_error_codes_reach_the_driver_with_their_kinds() {
    let (rig, host, _) = duplex_rig(4, 0.0);
    let mut d = gcs_driver(host);
    // 5: closed-loop move with the servo off.
    let e = d.move_to(Axis::X, 10e-6).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::MoveWithoutServo);
    assert_eq!(e.kind(), ErrorKind::Device);
    // 302: open-loop value beyond the amplifier (the driver allows up to 130 V).
    let e = d.set_voltage(Axis::X, 125.0).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::VoltageOutOfLimits);
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    d.set_servo(Axis::X, true).await.unwrap();
    // Beyond TMX: the driver read TMN/TMX on connecting and refuses it
    // (its own limit is 2.5 mrad) ...
    let e = d.move_to(Axis::X, 1.5e-3).await.unwrap_err();
    assert!(matches!(e, GcsError::OutOfRange { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    // ... and the controller answers 7 to what gets through anyway.
    let e = d.command(&Raw("MOV 1 1500")).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::PositionOutOfLimits);
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert_eq!(d.target(Axis::X).await.unwrap(), 0.0, "not executed");
    // 79: open-loop command with the servo on.
    let e = d.set_voltage(Axis::X, 60.0).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::OpenLoopWhileServoOn);
    assert_eq!(e.kind(), ErrorKind::Device);
    // 15: an axis the controller does not have, as a command and as a query
    // (the query gets no reply: the driver times out, then asks ERR?).
    let bad = AxisId::new("3").unwrap();
    let e = d.command(&Svo::one(bad.clone(), true)).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::InvalidAxis);
    assert_eq!(e.kind(), ErrorKind::InvalidInput);
    let e = d.query(&PosQuery::one(bad)).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::InvalidAxis);
    // 2: unknown command; 1: bad syntax of a known one.
    let e = d.command(&Raw("FRF 1")).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::UnknownCommand);
    assert_eq!(e.kind(), ErrorKind::Protocol);
    let e = d.command(&Raw("MOV 1 abc")).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::ParameterSyntax);
    assert_eq!(e.kind(), ErrorKind::Protocol);
    // One stored code: of two errors before ERR?, the first stays; ERR? clears it.
    let e = d.command(&Raw("FRF 1\nSVA 1 500")).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::UnknownCommand);
    assert_eq!(d.last_error().await.unwrap(), GcsErrorCode::NoError);
    assert_eq!(
        rig.lock().unwrap().gcs.pending_error(),
        GcsErrorCode::NoError
    );
}

#[tokio::test(start_paused = true)]
async fn gcs_auto_zero_takes_virtual_time() {
    let (_rig, host, _) = duplex_rig(5, 0.0);
    let mut d = gcs_driver(host);
    let start = Instant::now();
    let mut polls = Vec::new();
    d.auto_zero_with_progress(Axis::X, -20.0, |t| polls.push(t))
        .await
        .unwrap();
    // The driver waited for ATZ? = 1: 50 ms of procedure, polled every 100 ms.
    assert!(start.elapsed() >= Duration::from_millis(50));
    assert!(polls.is_empty(), "done at the first poll: {polls:?}");
    assert_eq!(d.voltage(Axis::X).await.unwrap(), 50.0, "axis handed back");
    let e = d.auto_zero(Axis::X, -25.0).await.unwrap_err();
    assert_eq!(device_code(&e), GcsErrorCode::VoltageOutOfLimits);
}

#[tokio::test(start_paused = true)]
async fn gcs_silent_controller_times_out_and_the_driver_recovers() {
    let (rig, host, _) = duplex_rig(6, 0.0);
    let mut d = gcs_driver(host);
    d.identify().await.unwrap();
    rig.lock().unwrap().gcs.set_faults(GcsFaults {
        silent: true,
        ..GcsFaults::default()
    });
    let e = d.identify().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e:?}");
    let e = d.set_servo(Axis::X, true).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e:?}");
    rig.lock().unwrap().gcs.set_faults(GcsFaults::default());
    assert_eq!(d.identify().await.unwrap().model, "E-727");
    assert!(
        !d.servo(Axis::X).await.unwrap(),
        "the swallowed SVO did nothing"
    );
    d.set_servo(Axis::X, true).await.unwrap();
    assert!(d.stats().timeouts >= 2);
}

#[tokio::test(start_paused = true)]
async fn gcs_injected_error_replies_and_garbage() {
    let (rig, host, _) = duplex_rig(7, 0.0);
    let mut d = gcs_driver(host);
    rig.lock().unwrap().gcs.set_faults(GcsFaults {
        fail_next: Some((GcsErrorCode::Other(555), 2)),
        ..GcsFaults::default()
    });
    for _ in 0..2 {
        let e = d.set_servo(Axis::X, true).await.unwrap_err();
        assert_eq!(device_code(&e), GcsErrorCode::Other(555));
        assert_eq!(e.kind(), ErrorKind::Device);
    }
    d.set_servo(Axis::X, true).await.unwrap();
    // Line noise before every reply: no reply is lost, the noise is counted.
    rig.lock().unwrap().gcs.set_faults(GcsFaults {
        garbage: Some(DEFAULT_GARBAGE.to_vec()),
        ..GcsFaults::default()
    });
    let before = d.stats().protocol_errors;
    assert_eq!(d.identify().await.unwrap().model, "E-727");
    assert_eq!(
        d.axes().await.unwrap().len(),
        2,
        "multi-line reply survives"
    );
    d.move_to(Axis::X, 100e-6).await.unwrap();
    assert!(d.servo(Axis::X).await.unwrap());
    assert!(d.stats().protocol_errors > before);
}

// ---------------------------------------------------------------- SHOT

fn shot_driver(host: BoxedStream) -> ShotDriver<impl Connector> {
    ShotDriver::new(once(host), shot_config()).unwrap()
}

#[tokio::test(start_paused = true)]
async fn shot_moves_take_virtual_time_and_report_metres() {
    let (rig, _, host) = duplex_rig(10, 0.0);
    let mut d = shot_driver(host);
    assert_eq!(d.version().await.unwrap(), "V1.00");
    let start = Instant::now();
    d.move_absolute(0.005).await.unwrap();
    // 5 mm at 2 mm/s, plus at most one poll interval.
    let took = start.elapsed();
    assert!(
        took >= Duration::from_millis(2500) && took <= Duration::from_millis(2520),
        "{took:?}"
    );
    assert_eq!(d.position().await.unwrap(), 0.005);
    assert_eq!(rig.lock().unwrap().plant.stage().position_pulses(), 5000);
    d.move_relative(-0.002).await.unwrap();
    assert_eq!(d.position().await.unwrap(), 0.003);
    assert!(!d.is_busy().await.unwrap());
    d.home().await.unwrap();
    assert_eq!(d.position().await.unwrap(), 0.0);
    assert!(rig.lock().unwrap().plant.stage().position_m().abs() < 1e-12);
}

#[tokio::test(start_paused = true)]
async fn shot_busy_then_ready_and_stop() {
    let (rig, _, host) = duplex_rig(11, 0.0);
    let mut d = shot_driver(host);
    // Start a 4 mm move by hand, without waiting for it.
    d.request(&MoveAbsolute::one(1, 4000)).await.unwrap();
    d.request(&Go).await.unwrap();
    assert!(d.is_busy().await.unwrap());
    let_pass(Duration::from_millis(500)).await;
    assert!(d.is_busy().await.unwrap());
    d.stop().await.unwrap();
    assert!(!d.is_busy().await.unwrap());
    let here = d.position().await.unwrap();
    assert!((here - 0.001).abs() < 5e-6, "{here}");
    let_pass(Duration::from_millis(500)).await;
    assert_eq!(d.position().await.unwrap(), here, "stopped for good");
    assert!(!rig.lock().unwrap().plant.stage().busy());
}

#[tokio::test(start_paused = true)]
async fn shot_out_of_travel_is_ng_and_nothing_moves() {
    let (rig, _, host) = duplex_rig(12, 0.0);
    let mut d = shot_driver(host);
    let e = d.move_absolute(0.015).await.unwrap_err();
    assert!(matches!(e, ShotError::Rejected { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Device);
    let e = d.move_relative(-0.012).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Device);
    assert!(!d.is_busy().await.unwrap());
    assert_eq!(rig.lock().unwrap().plant.stage().position_pulses(), 0);
    // The status shows the refused command; a good one clears it.
    let s = d.status().await.unwrap();
    assert_eq!(s.command, bpc_drivers::shot::codec::CommandAck::Error);
    d.move_absolute(-0.001).await.unwrap();
    assert_eq!(d.position().await.unwrap(), -0.001);
}

#[tokio::test(start_paused = true)]
async fn shot_silent_controller_times_out_and_garbage_loses_no_reply() {
    let (rig, _, host) = duplex_rig(13, 0.0);
    let mut d = shot_driver(host);
    d.move_absolute(0.002).await.unwrap();
    rig.lock().unwrap().shot.set_faults(ShotFaults {
        silent: true,
        ..ShotFaults::default()
    });
    let e = d.position().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e:?}");
    rig.lock().unwrap().shot.set_faults(ShotFaults {
        garbage: Some(DEFAULT_GARBAGE.to_vec()),
        ..ShotFaults::default()
    });
    assert_eq!(d.position().await.unwrap(), 0.002);
    d.move_relative(0.001).await.unwrap();
    assert_eq!(d.position().await.unwrap(), 0.003);
    assert!(d.stats().protocol_errors > 0);
    rig.lock().unwrap().shot.set_faults(ShotFaults::default());
    assert!(!d.is_busy().await.unwrap());
}

/// The virtual SHOT-702 obeys the both-axis `W` moves a real one obeys
/// (`A:W+P2000-P1000`, `M:W-P1000+P1000`), as Sigma Koki's own software sends
/// them. (It answered NG before.)
#[tokio::test(start_paused = true)]
async fn shot702_both_axis_moves_as_sigma_kokis_software_sends_them() {
    let (rig, _, host) = duplex_rig(14, 0.0);
    let mut d = ShotDriver::new(once(host), shot_config_both_axes()).unwrap();
    d.move_all_absolute(&[0.002, -0.001]).await.unwrap();
    let axis2 = |rig: &Shared| {
        let r = rig.lock().unwrap();
        r.shot.axis_position_pulses(2, r.plant.stage()).unwrap()
    };
    assert_eq!(rig.lock().unwrap().plant.stage().position_pulses(), 2000);
    assert_eq!(axis2(&rig), -1000);
    let s = d.status().await.unwrap();
    assert_eq!(s.positions_pulses, vec![2000, -1000]);
    d.move_all_relative(&[-0.001, 0.001]).await.unwrap();
    assert_eq!(rig.lock().unwrap().plant.stage().position_pulses(), 1000);
    assert_eq!(axis2(&rig), 0);
    assert_eq!(d.stats().device_errors, 0);
}

/// The virtual SHOT-702 refuses a target beyond its ±268 435 455 pulses
/// (encodable in the 9-digit field, so only the controller can say no); the
/// driver configured for a SHOT-702 never sends one.
#[tokio::test(start_paused = true)]
async fn shot702_refuses_targets_beyond_its_pulse_range() {
    let (_rig, _, host) = duplex_rig(15, 0.0);
    let mut d = ShotDriver::new(once(host), shot_config_both_axes()).unwrap();
    assert_eq!(
        d.request(&MoveAbsolute::one(2, 268_435_456)).await.unwrap(),
        Ack::Ng
    );
    assert_eq!(
        d.request(&MoveAbsolute::one(2, -268_435_455))
            .await
            .unwrap(),
        Ack::Ok
    );
}

// ---------------------------------------------------------------- pseudo-terminals

/// Real I/O on injected time: the tty layer delivers bytes asynchronously, so tokio's clock is
/// not paused (a paused clock could run a driver's deadline out while the bytes are in flight);
/// the plant does not follow the wall clock either: it steps [`PTY_SAMPLES_PER_LINE`] samples
/// per request line, so what the devices do depends only on the requests. The drivers'
/// real-time deadlines are generous ([`PTY_REQUEST_TIMEOUT`]) and only hit on failure.
#[cfg(unix)]
mod pty {
    use super::*;
    use tokio_serial::SerialStream;

    /// Virtual time per request line: 10 ms of the 10 kHz plant.
    const PTY_SAMPLES_PER_LINE: usize = 100;
    /// A request's deadline over the pseudo-terminal (real time; a reply takes microseconds).
    const PTY_REQUEST_TIMEOUT: Duration = Duration::from_secs(10);
    /// `ONT?` polls allowed for a move (0.5 s of plant time at 10 ms a line, several lines per
    /// poll: the controller is within 0.1 µrad and on target by 25 ms).
    const MAX_ON_TARGET_POLLS: usize = 50;

    fn pty_rig(port: Port) -> (Shared, BoxedStream) {
        let rig = Arc::new(Mutex::new(Rig::new(20, 0.0)));
        let (host, device) = SerialStream::pair().unwrap();
        serve_stepped(device, rig.clone(), port, PTY_SAMPLES_PER_LINE);
        (rig, Box::new(host))
    }

    #[tokio::test]
    async fn gcs_closed_loop_over_a_pseudo_terminal() {
        let (rig, host) = pty_rig(Port::Gcs);
        let mut d = GcsDriver::new(
            once(host),
            GcsConfig {
                request_timeout: PTY_REQUEST_TIMEOUT,
                ..GcsConfig::e727_tip_tilt()
            },
        )
        .unwrap();
        assert_eq!(d.identify().await.unwrap().model, "E-727");
        d.set_servo(Axis::Y, true).await.unwrap();
        d.move_to(Axis::Y, 200e-6).await.unwrap();
        // Poll over the wire as a host would; each request moves the plant on.
        let mut polls = 0;
        while !d.on_target(Axis::Y).await.unwrap() {
            polls += 1;
            if polls < MAX_ON_TARGET_POLLS {
                continue;
            }
            // Read the clock before asking (the device task needs the lock to answer).
            let ms = rig.lock().unwrap().now.as_secs_f64() * 1e3;
            let position = d.position(Axis::Y).await;
            panic!(
                "waiting for the Y axis on target at 200 µrad: not after {polls} ONT? polls \
                 ({ms:.0} ms of plant time), position {position:?}"
            );
        }
        let y = d.position(Axis::Y).await.unwrap();
        assert!((y - 200e-6).abs() < 1e-7, "{y}");
    }

    #[tokio::test]
    async fn shot_move_over_a_pseudo_terminal() {
        let (rig, host) = pty_rig(Port::Shot);
        let cfg = ShotConfig {
            request_timeout: PTY_REQUEST_TIMEOUT,
            ..shot_config()
        };
        let mut d = ShotDriver::new(once(host), cfg).unwrap();
        // 0.2 mm at 2 mm/s: 0.1 s of plant time, about ten `!:` polls.
        d.move_absolute(0.0002).await.unwrap();
        assert_eq!(d.position().await.unwrap(), 0.0002);
        assert_eq!(rig.lock().unwrap().plant.stage().position_pulses(), 200);
    }

    /// The virtual SHOT-702 on a pseudo-terminal at its real line settings
    /// (38400 Bd, RTS/CTS): the driver configured for a SHOT-702 opens the
    /// port with exactly those; a host at another baud rate gets what a real
    /// UART gives it (framing errors both ways: no command understood, no
    /// reply, nothing moves); a host without flow control still works.
    #[tokio::test]
    async fn shot702_line_settings_and_a_host_at_the_wrong_baud_rate() {
        use bpc_drivers::serial::{LineSettings, SerialConnector};
        use bpc_sim::virtual_bench::uart::DeviceUart;
        let rig = Arc::new(Mutex::new(Rig::new(21, 0.0)));
        let (master, slave) = SerialStream::pair().unwrap();
        let path = tokio_serial::SerialPort::name(&slave).unwrap();
        let (uart, line) = DeviceUart::new(master, ShotModel::Shot702.line_settings());
        serve(uart, rig.clone(), Port::Shot);
        run_clock(rig.clone());
        let stage = |rig: &Shared| rig.lock().unwrap().plant.stage().position_pulses();

        let cfg = ShotConfig {
            request_timeout: Duration::from_secs(10),
            ..shot_config()
        };
        let mut d = ShotDriver::open_serial(path.clone(), cfg.clone()).unwrap();
        d.move_absolute(0.0002).await.unwrap();
        assert_eq!(line.last_seen(), Some(LineSettings::rts_cts(38_400)));
        assert_eq!((line.garbled_bytes(), line.flow_mismatches()), (0, 0));
        assert_eq!(stage(&rig), 200);
        drop(d);

        // A configuration naming the wrong model: 9600 Bd.
        let wrong = ShotConfig {
            model: ShotModel::Shot302Gs,
            request_timeout: Duration::from_millis(300),
            ..cfg.clone()
        };
        let mut d = ShotDriver::open_serial(path.clone(), wrong).unwrap();
        let e = d.move_absolute(0.0005).await.unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
        assert_eq!(line.last_seen(), Some(LineSettings::rts_cts(9_600)));
        assert!(line.garbled_bytes() > 0);
        assert_eq!(stage(&rig), 200, "a garbled command moves nothing");
        drop(d);

        // 38400 Bd without RTS/CTS: understood (see DeviceUart), and noted.
        let mut d =
            ShotDriver::new(SerialConnector::new(path, LineSettings::plain(38_400)), cfg).unwrap();
        assert_eq!(d.position().await.unwrap(), 0.0002);
        assert!(line.flow_mismatches() > 0);
        drop(slave);
    }
}
