//! Scenarios run against the virtual bench on any CAN bus: the in-process bus
//! in the host suite, kernel SocketCAN (vcan0) in the vcan suite. Each opens the
//! bench on one socket and the drivers on their own sockets of the same bus.

#![allow(dead_code)]

use std::time::Duration;

use bpc_daq::filter::{AnalogZpk, Cascade};
use bpc_daq::servo::{CorrectorSet, Servo, ServoState, TripConfig};
use bpc_drivers::adc::codec::{AdcMessage, AdcMode, decode};
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::adc::stream::{Chunk, Reassembler};
use bpc_drivers::can::candump::{Direction, Recorder, parse_log};
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{AnyCanBus, CanBus};
use bpc_drivers::dac::driver::{DacConfig, DacDriver};
use bpc_drivers::device::{AdcConfig, QuadrantAdc, SampleBlock};
use bpc_drivers::serial::BoxedStream;
use bpc_drivers::stats::LinkStats;
use bpc_harness::closed_loop::{
    LockstepPlan, LoopCalibration, LoopStats, run_lockstep, servo_config,
};
use bpc_sim::bench::Bench;
use bpc_sim::plant::PlantFaults;
use bpc_sim::theory::Theory;
use bpc_sim::virtual_bench::shell::{
    BenchCommand, ShellError, ShellOptions, ShellStats, run_controlled,
};
use bpc_sim::virtual_bench::{BenchOptions, ClockMode, PiezoDriver, SerialPort, VirtualBench};
use num_complex::Complex64;
use tokio::sync::oneshot;

/// Host link settings for a lockstep bench: the bench's heartbeats follow its
/// virtual time, which stands still between SYNCs, so supervision is relaxed.
pub fn lockstep_link() -> LinkConfig {
    LinkConfig {
        request_timeout: Duration::from_millis(500),
        heartbeat_timeout: Duration::from_secs(3600),
        ..LinkConfig::default()
    }
}

/// The host's side of a lockstep bench: NF and FF in sync-triggered mode (one
/// sample per frame, started), the DAC with its safe voltages mid-range and
/// armed, and a servo built from the bench's theory (not engaged).
pub struct Rig {
    /// NF board driver.
    pub nf: AdcDriver<AnyCanBus>,
    /// FF board driver.
    pub ff: AdcDriver<AnyCanBus>,
    /// DAC board driver.
    pub dac: DacDriver<AnyCanBus>,
    /// The servo.
    pub servo: Servo,
}

/// A DAC driver for a lockstep bench, with the piezo amplifiers' full range
/// (−20…120 V) as its voltage limits.
pub fn lockstep_dac<B: CanBus>(bus: B) -> DacDriver<B> {
    DacDriver::new(
        bus,
        NodeId::DAC,
        DacConfig {
            link: lockstep_link(),
            volt_limits_v: [(-20.0, 120.0); 4],
            ..DacConfig::default()
        },
    )
    .unwrap()
}

/// Open the NF, FF and DAC drivers on `open()` sockets and set them up for a
/// lockstep loop (the bench must already answer on that bus).
pub async fn lockstep_rig(mut open: impl FnMut() -> AnyCanBus) -> Rig {
    let bench_def = Bench::virgo_lab();
    let link = lockstep_link();
    let mut nf = AdcDriver::new(open(), NodeId::NF, link).unwrap();
    let mut ff = AdcDriver::new(open(), NodeId::FF, link).unwrap();
    let mut dac = lockstep_dac(open());
    for board in [&mut nf, &mut ff] {
        assert!(
            board
                .identify()
                .await
                .unwrap()
                .model
                .starts_with("quadrant-adc")
        );
        sync_mode(board).await;
    }
    assert!(!dac.identify().await.unwrap().model.is_empty());
    park_mirrors(&mut dac).await;
    dac.arm().await.unwrap();
    let cal = LoopCalibration::from_bench(&bench_def).unwrap();
    let trip = TripConfig {
        min_qpd_sum_v: 0.4,
        beam_lost_samples: 10,
        saturation_samples: 2000,
        hold_samples: 1000,
        ramp_v_per_sample: 1e-3,
    };
    let servo = Servo::new(
        servo_config(&bench_def, &cal, 0.1, trip).unwrap(),
        &CorrectorSet::default_set(),
    )
    .unwrap();
    Rig { nf, ff, dac, servo }
}

/// Put a quadrant board in sync-triggered mode, one sample per frame, and start it.
pub async fn sync_mode<B: CanBus>(board: &mut AdcDriver<B>) {
    board
        .configure(AdcConfig {
            rate_hz: 10_000.0,
            gain: 0,
            samples_per_frame: 1,
        })
        .await
        .unwrap();
    board.set_mode(AdcMode::SyncTriggered).await.unwrap();
    board.start().await.unwrap();
}

/// Park every mirror mid-range: the DAC board's power-up safe voltage is 0 V.
pub async fn park_mirrors<B: CanBus>(dac: &mut DacDriver<B>) {
    for axis in bpc_drivers::dac::codec::DacAxis::ALL {
        dac.set_safe_voltage(axis, 50.0).await.unwrap();
    }
}

/// A virtual bench running in its shell task.
pub struct RunningBench {
    stop: oneshot::Sender<()>,
    /// Run-time commands (faults) to the bench.
    pub ctl: tokio::sync::mpsc::Sender<BenchCommand>,
    shell: tokio::task::JoinHandle<Result<(Box<VirtualBench>, ShellStats), ShellError>>,
}

impl RunningBench {
    /// Run `f` on the bench between two of its events and return what it gives (awaited:
    /// the bench has run it when this returns, so a SYNC sent after sees its effect).
    pub async fn with<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut VirtualBench) -> R + Send + 'static,
    ) -> R {
        let (tx, rx) = oneshot::channel();
        self.ctl
            .send(Box::new(move |b: &mut VirtualBench| {
                let _ = tx.send(f(b));
                Vec::new()
            }))
            .await
            .expect("the bench takes commands");
        rx.await.expect("the bench ran the command")
    }

    /// Stop the shell and check it ended cleanly.
    pub async fn stop(self) {
        self.stop.send(()).unwrap();
        self.shell.await.unwrap().unwrap();
    }
}

/// A lockstep virtual bench of the paper's bench (DAC-driven), running on `bus`.
pub fn lockstep_bench(bus: AnyCanBus, seed: u64) -> RunningBench {
    serve_lockstep(bus, seed, Vec::new())
}

/// [`lockstep_bench`] with serial devices on `streams` (the stage on a
/// pseudo-terminal, as `bpc sim serve --serial-dir` gives it).
pub fn serve_lockstep(
    bus: AnyCanBus,
    seed: u64,
    streams: Vec<(SerialPort, BoxedStream)>,
) -> RunningBench {
    let bench = VirtualBench::new(
        &Bench::virgo_lab(),
        BenchOptions {
            seed,
            clock: ClockMode::Lockstep,
            piezo_driver: PiezoDriver::Dac,
        },
    )
    .unwrap();
    let (stop, stop_rx) = oneshot::channel();
    let (ctl, commands) = tokio::sync::mpsc::channel::<BenchCommand>(4);
    let shell = tokio::spawn(run_controlled(
        bench,
        bus,
        streams,
        ShellOptions::default(),
        stop_rx,
        commands,
    ));
    RunningBench { stop, ctl, shell }
}

/// How long `bpc sim serve` may take to say `ready` (well under a second on the host; the
/// vcan guest under load is slower).
pub const SERVE_READY_TIMEOUT: Duration = Duration::from_secs(120);

/// `bpc sim serve` in a second process, killed when dropped.
pub struct Serve {
    child: std::process::Child,
    /// What it announced before `ready`, line by line.
    pub announced: Vec<String>,
    /// What it prints after `ready` (status lines), read on a thread so the
    /// server never blocks on a full pipe.
    later: std::sync::mpsc::Receiver<std::io::Result<String>>,
}

impl Serve {
    /// Start `bpc sim serve ARGS` and wait until it says `ready` (an event,
    /// not a delay), failing with what it said if that takes longer than
    /// [`SERVE_READY_TIMEOUT`] (a guest kernel under load included).
    pub fn start(args: &[&str]) -> Serve {
        Serve::spawn(std::process::Command::new(env!("CARGO_BIN_EXE_bpc")), args)
    }

    /// [`Serve::start`] at a lower scheduling priority (`nice -n 10`): where
    /// the bench and its host share one CPU (the vcan suite's guest), the
    /// host still reads everything as it arrives, as a real DAQ host with its
    /// own CPU would, and the bench sends what the remaining time allows.
    pub fn start_niced(args: &[&str]) -> Serve {
        let mut nice = std::process::Command::new("nice");
        nice.args(["-n", "10", env!("CARGO_BIN_EXE_bpc")]);
        Serve::spawn(nice, args)
    }

    fn spawn(mut command: std::process::Command, args: &[&str]) -> Serve {
        use std::io::{BufRead, BufReader};
        use std::sync::mpsc::RecvTimeoutError;
        let mut child = command
            .args(["sim", "serve"])
            .args(args)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("start bpc sim serve");
        let stdout = child.stdout.take().unwrap();
        // Every line, read on a thread to the end, so the server never
        // blocks on a full pipe: first its announcements up to `ready`, then
        // its status lines (`Serve::interrupt`).
        let (tx, later) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        let mut serve = Serve {
            child,
            announced: Vec::new(),
            later,
        };
        loop {
            match serve.later.recv_timeout(SERVE_READY_TIMEOUT) {
                Ok(Ok(line)) if line == "ready" => return serve,
                Ok(Ok(line)) => serve.announced.push(line),
                Ok(Err(e)) => panic!("bpc sim serve's output: {e}"),
                Err(RecvTimeoutError::Disconnected) => {
                    let status = serve.child.wait();
                    panic!(
                        "bpc sim serve ended before `ready` ({status:?}): {:?}",
                        serve.announced
                    );
                }
                Err(RecvTimeoutError::Timeout) => panic!(
                    "waiting for bpc sim serve's `ready`: nothing for {SERVE_READY_TIMEOUT:?}; \
                     it said {:?}",
                    serve.announced
                ),
            }
        }
    }
}

impl Serve {
    /// Interrupt the server as Ctrl-C would (SIGINT) and wait for it to exit,
    /// at most `deadline`; returns its exit status and what it printed after
    /// `ready` (its status lines, the last ones at exit).
    pub fn interrupt(mut self, deadline: Duration) -> (std::process::ExitStatus, Vec<String>) {
        let pid = self.child.id().to_string();
        let sent = std::process::Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .expect("run kill -INT");
        assert!(sent.success(), "kill -INT {pid}: {sent}");
        // Its stdout closes when it exits: the reader thread then ends and
        // the channel disconnects (the event waited for, with a deadline).
        let until = std::time::Instant::now() + deadline;
        let mut lines = Vec::new();
        loop {
            let left = until.saturating_duration_since(std::time::Instant::now());
            match self.later.recv_timeout(left) {
                Ok(Ok(line)) => lines.push(line),
                Ok(Err(e)) => panic!("bpc sim serve's output: {e}"),
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    panic!(
                        "bpc sim serve did not exit within {deadline:?} of SIGINT; it said {lines:?}"
                    )
                }
            }
        }
        let status = self.child.wait().expect("reap bpc sim serve");
        (status, lines)
    }

    /// Stop the server (it is killed) and reap it.
    pub fn stop(mut self) -> std::io::Result<std::process::ExitStatus> {
        self.child.kill()?;
        self.child.wait()
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A lockstep plan: ADC gain 0, `periods` periods from SYNC `first`, and a
/// sample deadline generous enough for a guest kernel's vcan.
pub fn plan(first: u64, periods: u64) -> LockstepPlan {
    LockstepPlan {
        adc_gain: 0,
        first,
        periods,
        sample_timeout: Duration::from_millis(500),
    }
}

/// What a lockstep closed-loop run produced.
pub struct LoopRun {
    /// Stream counters.
    pub stats: LoopStats,
    /// Servo state at the end.
    pub state: ServoState,
    /// The crew's figure: RMS about the reference (zero) of the plant's true beam at the
    /// reference plane, low-passed at 10 Hz (2nd-order Butterworth, run from the first
    /// period), over the last `tail` periods, per DOF (m, m, rad, rad). From the bench's truth
    /// tap, one sample per period.
    pub beam_lf_rms: [f64; 4],
    /// RMS of the in-loop error over the last `tail` periods, per DOF (m, m, rad, rad): small
    /// by construction when the loop is locked, whatever the beam does; kept beside the truth.
    pub error_rms: [f64; 4],
    /// A hash of every quadrant sample received.
    pub hash: u64,
    /// The requirement the RMS is judged against: (shift_m, tilt_rad).
    pub requirement: (f64, f64),
}

/// Start the virtual bench (lockstep, DAC-driven) on `bench_bus`, then close the
/// servo over `open()` sockets for `periods` samples; `engage` false runs the
/// same periods with the servo off (open loop).
pub async fn lockstep_loop(
    bench_bus: AnyCanBus,
    mut open: impl FnMut() -> AnyCanBus,
    seed: u64,
    periods: u64,
    tail: u64,
    engage: bool,
) -> LoopRun {
    let bench = lockstep_bench(bench_bus, seed);
    let Rig {
        mut nf,
        mut ff,
        mut dac,
        mut servo,
    } = lockstep_rig(&mut open).await;
    if engage {
        servo.engage().unwrap();
    }
    let cap = periods as usize;
    bench.with(move |b| b.record_truth(cap)).await;
    let mut sq = [0.0f64; 4];
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let first_tail = 1 + periods - tail;
    let stats = run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(1, periods),
        |n, s| {
            let tp = s.test_points();
            for v in tp.signals {
                hash = (hash ^ v.to_bits()).wrapping_mul(0x100_0000_01b3);
            }
            if n >= first_tail {
                for (acc, e) in sq.iter_mut().zip(tp.error) {
                    *acc += e * e;
                }
            }
        },
    )
    .await
    .unwrap();
    let state = servo.state();
    let truth = bench.with(|b| b.take_truth()).await;
    bench.stop().await;
    assert!(
        truth.iter().map(|t| t.index).eq(1..=periods),
        "the truth tap holds {} samples, not one per period 1..={periods}",
        truth.len()
    );
    let mut lp: [Cascade; 4] = std::array::from_fn(|_| low_pass_10hz());
    let mut beam_sq = [0.0f64; 4];
    for t in &truth {
        for d in 0..4 {
            let y = lp[d].process(t.beam[d]);
            if t.index >= first_tail {
                beam_sq[d] += y * y;
            }
        }
    }
    let req = Theory::derive(&Bench::virgo_lab()).lf_requirement;
    LoopRun {
        stats,
        state,
        beam_lf_rms: beam_sq.map(|s| (s / tail as f64).sqrt()),
        error_rms: sq.map(|s| (s / tail as f64).sqrt()),
        hash,
        requirement: (req.shift_m, req.tilt_rad),
    }
}

/// The low-frequency band of the requirement: a 10 Hz 2nd-order Butterworth low-pass (unit DC
/// gain) at the plant's 10 kHz, as `daq/tests/servo_closed_loop.rs` judges the beam.
fn low_pass_10hz() -> Cascade {
    let r = 10.0 / 2f64.sqrt();
    AnalogZpk::from_hz(
        &[],
        &[Complex64::new(-r, r), Complex64::new(-r, -r)],
        (2.0 * std::f64::consts::PI * 10.0).powi(2),
    )
    .unwrap()
    .bilinear(10_000.0, None)
    .unwrap()
    .to_sos()
    .unwrap()
    .cascade()
    .unwrap()
}

/// Grant `n` samples with SYNCs from `first`, then collect from each board the
/// number of samples given with it.
pub async fn sync_and_collect<B: CanBus>(
    grant: &mut AdcDriver<B>,
    boards: &mut [(&mut AdcDriver<B>, u64)],
    first: u64,
    n: u64,
) -> Vec<Vec<SampleBlock>> {
    for k in first..first + n {
        grant.send_sync(k).await.unwrap();
    }
    let mut out = Vec::new();
    for (b, want) in boards.iter_mut() {
        let mut blocks = Vec::new();
        let mut got = 0;
        while got < *want {
            let block = b.next_block().await.unwrap();
            got += block.samples.len() as u64;
            blocks.push(block);
        }
        out.push(blocks);
    }
    out
}

/// Every board identified; FD streams from NF and FF with gap checking; the
/// PSD board's classic decimated stream; a `candump` log of the NF session
/// replayed through the stream decoder gives the same blocks. Lockstep: the
/// host's SYNCs pace the bench. `interface` is the name the log must show.
pub async fn boards_identify_stream_and_log(mut open: impl FnMut() -> AnyCanBus, interface: &str) {
    let bench = lockstep_bench(open(), 1);
    let link = lockstep_link();
    // All three are recorded so they share one driver type; the NF log is replayed below.
    let mut nf = AdcDriver::new(Recorder::new(open()), NodeId::NF, link).unwrap();
    let mut ff = AdcDriver::new(Recorder::new(open()), NodeId::FF, link).unwrap();
    let mut psd = AdcDriver::new(Recorder::new(open()), NodeId::PSD, link).unwrap();
    let mut dac = lockstep_dac(open());

    // Every board answers.
    for b in [&mut nf, &mut ff, &mut psd] {
        let id = b.identify().await.unwrap();
        assert!(id.model.starts_with("quadrant-adc"), "{id:?}");
    }
    assert!(!dac.identify().await.unwrap().serial.is_empty());
    park_mirrors(&mut dac).await;

    // FD streams, free-running at the plant rate, four samples per frame: the
    // bench steps once per SYNC, so 400 SYNCs give 100 frames per board.
    let fd = AdcConfig {
        rate_hz: 10_000.0,
        gain: 0,
        samples_per_frame: 4,
    };
    for b in [&mut nf, &mut ff] {
        b.configure(fd).await.unwrap();
        b.set_mode(AdcMode::FreeRunning).await.unwrap();
        b.start().await.unwrap();
    }
    // Classic frames: the PSD board's decimated stream, 10 samples per output.
    psd.configure(AdcConfig {
        samples_per_frame: 1,
        ..fd
    })
    .await
    .unwrap();
    psd.set_mode(AdcMode::Decimated { decimation: 10 })
        .await
        .unwrap();
    psd.start().await.unwrap();

    let got = sync_and_collect(&mut nf, &mut [(&mut ff, 400), (&mut psd, 40)], 1, 400).await;
    let (ff_blocks, psd_blocks) = (&got[0], &got[1]);
    let nf_blocks = {
        let mut v = Vec::new();
        let mut n = 0;
        while n < 400 {
            let b = nf.next_block().await.unwrap();
            n += b.samples.len();
            v.push(b);
        }
        v
    };
    for blocks in [&nf_blocks, ff_blocks] {
        assert_eq!(blocks.len(), 100);
        for w in blocks.windows(2) {
            assert_eq!(w[1].first_index, w[0].first_index + 4, "contiguous indices");
            assert_eq!(w[1].gap_before, 0);
        }
        // A lit quadrant: every segment carries light.
        assert!(
            blocks
                .iter()
                .all(|b| b.samples.iter().all(|s| s.iter().all(|&c| c > 100_000)))
        );
    }
    assert_eq!(psd_blocks.len(), 40);
    assert!(psd_blocks.iter().all(|b| b.gap_before == 0));
    assert_eq!(
        (nf.stats().gaps, ff.stats().gaps, psd.stats().gaps),
        (0, 0, 0)
    );

    // candump log of the NF session, written out, read back, and replayed
    // through the stream decoder: the same blocks come out.
    let log = nf.bus().to_log();
    let parsed = parse_log(&log);
    assert!(parsed.rejected.is_empty(), "{:?}", parsed.rejected);
    let lines = parsed.lines;
    assert_eq!(lines.len(), nf.bus().entries().len());
    assert!(lines.iter().all(|l| l.interface == interface));
    let mut re = Reassembler::new(1);
    let mut stats = LinkStats::default();
    let mut replayed = Vec::new();
    let mut started = false;
    for ((dir, _), line) in nf.bus().entries().iter().zip(&lines) {
        if *dir != Direction::Rx {
            continue;
        }
        let frame = line.frame.as_data().expect("the recorder logs data frames");
        if let Ok(AdcMessage::Stream(node, f)) = decode(frame) {
            assert_eq!(node, NodeId::NF);
            if !started {
                re.on_start();
                started = true;
            }
            if let Some(b) = re.push(Chunk::from(&f), &mut stats) {
                replayed.push(b);
            }
        }
    }
    assert_eq!(replayed, nf_blocks);

    bench.stop().await;
}

/// The beam leaves both quadrants while the loop runs (a plant fault injected
/// at run time): the boards keep streaming every sample (no data lost, the
/// sums show the lost light), the servo trips on the lost beam, and once the
/// light is back the data carry it again.
pub async fn beam_loss_trips_the_servo_and_loses_no_data(mut open: impl FnMut() -> AnyCanBus) {
    let first = open();
    let bench = lockstep_bench(first, 12);
    let Rig {
        mut nf,
        mut ff,
        mut dac,
        mut servo,
    } = lockstep_rig(&mut open).await;
    servo.engage().unwrap();
    let mut sums = Vec::new();
    let lit = run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(1, 25_000),
        |_, _| {},
    )
    .await
    .unwrap();
    assert_eq!(servo.state(), ServoState::Locked);
    let power = |factor: f64| -> BenchCommand {
        Box::new(move |b: &mut VirtualBench| {
            b.set_plant_faults(PlantFaults {
                qpd_power_factor: factor,
                ..PlantFaults::default()
            });
            Vec::new()
        })
    };
    bench.ctl.send(power(0.0)).await.unwrap();
    let dark = run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(25_001, 200),
        |_, s| {
            sums.push(s.test_points().nf.sum_v);
        },
    )
    .await
    .unwrap();
    assert!(
        matches!(
            servo.state(),
            ServoState::Tripped {
                reason: bpc_daq::servo::TripReason::BeamLost,
                ..
            }
        ),
        "{:?}",
        servo.state()
    );
    // Every period still delivered its samples, and they show the lost light.
    assert_eq!(dark.samples, 200);
    assert_eq!(lit.missing_samples + dark.missing_samples, 0);
    assert!(
        sums[2..].iter().all(|&s| s.abs() < 0.01),
        "{:?}",
        &sums[..5]
    );
    bench.ctl.send(power(1.0)).await.unwrap();
    sums.clear();
    run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(25_201, 50),
        |_, s| {
            sums.push(s.test_points().nf.sum_v);
        },
    )
    .await
    .unwrap();
    assert!(sums[2..].iter().all(|&s| s > 3.0), "{:?}", &sums[..5]);
    bench.stop().await;
}

/// NF stream frames dropped at run time (a fault injected into the virtual
/// board) while the loop runs in lockstep: each lost sample costs one period
/// (the servo holds its output), is counted as a gap, and the loop goes on
/// locked instead of waiting forever for a sample that never comes.
pub async fn dropped_frames_cost_periods_not_the_loop(mut open: impl FnMut() -> AnyCanBus) {
    let first = open();
    let bench = lockstep_bench(first, 13);
    let Rig {
        mut nf,
        mut ff,
        mut dac,
        mut servo,
    } = lockstep_rig(&mut open).await;
    servo.engage().unwrap();
    let locked = run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(1, 25_000),
        |_, _| {},
    )
    .await
    .unwrap();
    assert_eq!(servo.state(), ServoState::Locked);
    assert_eq!((locked.lost_periods, locked.missing_samples), (0, 0));
    bench
        .ctl
        .send(Box::new(|b: &mut VirtualBench| {
            b.adc_boards_mut()[0].drop_next_frames(3);
            Vec::new()
        }))
        .await
        .unwrap();
    let faulty = run_lockstep(
        &mut nf,
        &mut ff,
        &mut dac,
        &mut servo,
        &plan(25_001, 200),
        |_, _| {},
    )
    .await
    .unwrap();
    assert_eq!(faulty.samples, 200);
    assert_eq!(faulty.lost_periods, 3);
    assert_eq!(faulty.missing_samples, 3);
    assert_eq!(faulty.misaligned, 0);
    assert_eq!(servo.state(), ServoState::Locked);
    bench.stop().await;
}
