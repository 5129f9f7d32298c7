//! Wiring: the recorder, the device tasks, the acquisition core, the HTTP
//! server and (without hardware) the embedded virtual bench, started from one
//! [`Config`] and stopped together.
//!
//! Shutdown order: stop the device tasks (ADC boards stopped, the DAC
//! disarmed so the mirrors ramp to their safe voltages), let the core drain
//! what they sent, finish the recording (the last chunk, summary and index),
//! then stop HTTP and the virtual bench.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bpc_daq::servo::{Servo, TripConfig};
use bpc_drivers::adc::psd::PsdGeometry;
use bpc_drivers::can::{LoopbackSocket, OpenOptions};
use bpc_drivers::dac::codec::VOLT_LSB_V;
use bpc_drivers::dac::driver::Watchdog;
use bpc_drivers::selector::Selector;
use bpc_sim::theory::Theory;
use bpc_sim::virtual_bench::shell::{BenchCommand, ShellOptions, run_controlled};
use bpc_sim::virtual_bench::{BenchOptions, ClockMode, PiezoDriver, VirtualBench};
use tokio::sync::{mpsc, oneshot, watch};

use crate::acquire::devices::{DacPlan, Input, run_adc, run_dac};
use crate::acquire::{Clock, Core, CoreConfig, CoreServo};
use crate::config::Config;
use crate::metrics::Metrics;
use crate::monitor::{Monitor, MonitorConfig};
use crate::recorder::{Recorder, RecorderConfig, RecordingContext};
use crate::servo_setup::{LoopCalibration, servo_config};
use crate::status::Snapshot;
use crate::stream::Source;

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The recorder could not start.
    #[error("recorder: {0}")]
    Recorder(#[from] crate::recorder::RecorderError),
    /// The HTTP address could not be bound.
    #[error(
        "cannot listen on {addr}: {source}; is another bpc-daqd running? choose another --listen"
    )]
    Listen {
        /// The address.
        addr: SocketAddr,
        /// The error.
        source: std::io::Error,
    },
    /// The bench cannot run as configured.
    #[error("{0}")]
    Bench(String),
}

/// Where the embedded virtual bench runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchPlacement {
    /// Its own OS thread (`virtual-bench`) with its own runtime: the service's
    /// CPU use can be told apart from the bench's (per-thread accounting).
    Thread,
    /// A task of the caller's runtime (tests on tokio's paused clock).
    Task,
}

/// Options beside the configuration (the command line's).
#[derive(Debug, Clone)]
pub struct Options {
    /// Overrides `service.listen`.
    pub listen: Option<SocketAddr>,
    /// Overrides `recording.dir`.
    pub record_dir: Option<PathBuf>,
    /// Name of the in-process bus of the virtual bench (tests use their own).
    pub virtual_bus: String,
    /// Where the virtual bench runs.
    pub bench_placement: BenchPlacement,
    /// Serve HTTP (tests of the core alone turn it off).
    pub http: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            listen: None,
            record_dir: None,
            virtual_bus: crate::config::VIRTUAL_BUS.into(),
            bench_placement: BenchPlacement::Thread,
            http: true,
        }
    }
}

/// What the HTTP handlers and the core share.
#[derive(Debug)]
pub struct Shared {
    /// The latest snapshot (updated every `update_interval`).
    pub snapshot: Mutex<Snapshot>,
    /// The metrics (updated with the snapshot).
    pub metrics: Metrics,
    /// The recorder.
    pub recorder: Arc<Recorder>,
    /// Identities of the boards, as JSON-ready strings `(source, model, serial, firmware)`.
    pub identities: Mutex<Vec<(Source, String, String, String)>>,
    /// The configuration's origin and the bench's name, for `/status`.
    pub describe: (String, String),
}

/// A running service.
pub struct Running {
    /// Shared state (what HTTP serves).
    pub shared: Arc<Shared>,
    /// The HTTP address actually bound.
    pub addr: Option<SocketAddr>,
    /// Run-time commands to the embedded virtual bench (fault injection), if it runs.
    pub bench: Option<mpsc::Sender<BenchCommand>>,
    stop: watch::Sender<bool>,
    devices: Vec<tokio::task::JoinHandle<()>>,
    core: tokio::task::JoinHandle<()>,
    http: Option<(oneshot::Sender<()>, tokio::task::JoinHandle<()>)>,
    bench_stop: Option<oneshot::Sender<()>>,
    bench_done: Option<BenchDone>,
}

enum BenchDone {
    Thread(std::thread::JoinHandle<()>),
    Task(tokio::task::JoinHandle<()>),
}

impl std::fmt::Debug for Running {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Running")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

fn context(config: &Config) -> RecordingContext {
    let mut attachments = vec![(
        "bench.toml".to_string(),
        "application/toml".to_string(),
        config.bench.bench_text.clone().into_bytes(),
    )];
    let config_text = if config.text.is_empty() {
        crate::config::VIRTUAL_TOML.to_string()
    } else {
        config.text.clone()
    };
    attachments.push((
        "bpc-daqd.toml".to_string(),
        "application/toml".to_string(),
        config_text.into_bytes(),
    ));
    let theory = Theory::derive(&config.bench.bench);
    if let Ok(json) = serde_json::to_vec_pretty(&theory) {
        attachments.push((
            "calibration.json".to_string(),
            "application/json".to_string(),
            json,
        ));
    }
    let devices = Source::ALL
        .iter()
        .zip(&config.devices)
        .map(|(s, d)| {
            (
                format!("device.{s}"),
                d.as_ref()
                    .map_or_else(|| "not acquired".into(), |d| d.to_string()),
            )
        })
        .collect::<Vec<_>>();
    let mut bench = vec![
        ("config".to_string(), config.origin.clone()),
        ("bench".to_string(), config.bench.bench.name.clone()),
        (
            "virtual".to_string(),
            config.bench.virtual_bench.to_string(),
        ),
        ("seed".to_string(), config.bench.seed.to_string()),
        (
            "rate_hz".to_string(),
            config.acquisition.rate_hz.to_string(),
        ),
        ("servo".to_string(), config.servo.enabled.to_string()),
    ];
    bench.extend(devices);
    RecordingContext {
        attachments,
        metadata: vec![("bpc.acquisition".to_string(), bench)],
    }
}

/// Start everything. Must be called inside a tokio runtime.
pub async fn start(
    config: Config,
    options: Options,
    clock: Clock,
) -> Result<Running, ServiceError> {
    let bench = &config.bench.bench;
    let plant = bench.plant.as_ref();
    let cal = LoopCalibration::from_bench(bench)
        .ok_or_else(|| ServiceError::Bench(format!(
            "bench `{}` has no [plant] section or no invertible sensing matrix: the service needs the piezo data and the control matrix",
            bench.name
        )))?;

    // Recorder.
    let recording = &config.recording;
    let recorder = Arc::new(Recorder::spawn(
        RecorderConfig {
            dir: options
                .record_dir
                .clone()
                .unwrap_or_else(|| recording.dir.clone()),
            max_file_bytes: recording.max_file_bytes,
            max_file_duration: recording.max_file_duration,
            flush_interval: recording.flush_interval,
            queue_capacity: recording.queue_capacity,
            ..RecorderConfig::default()
        },
        context(&config),
    )?);
    if recording.autostart {
        recorder.start_recording();
    }

    // The virtual bench, on its own in-process bus.
    let devices: [Option<Selector>; 4] = if config.bench.virtual_bench {
        let s = Selector::Loopback {
            name: options.virtual_bus.clone(),
        };
        std::array::from_fn(|i| config.devices[i].as_ref().map(|_| s.clone()))
    } else {
        config.devices.clone()
    };
    let mut bench_ctl = None;
    let mut bench_stop = None;
    let mut bench_done = None;
    if config.bench.virtual_bench {
        let vb = VirtualBench::new(
            bench,
            BenchOptions {
                seed: config.bench.seed,
                clock: ClockMode::Timed,
                piezo_driver: PiezoDriver::Dac,
            },
        )
        .map_err(|e| ServiceError::Bench(format!("virtual bench: {e}")))?;
        let (stop_tx, stop_rx) = oneshot::channel();
        let (ctl_tx, ctl_rx) = mpsc::channel::<BenchCommand>(8);
        let socket = LoopbackSocket::open(&options.virtual_bus, &OpenOptions::fd());
        let run = async move {
            match run_controlled(
                vb,
                socket,
                Vec::new(),
                ShellOptions::default(),
                stop_rx,
                ctl_rx,
            )
            .await
            {
                Ok(_) => {}
                Err(e) => tracing::error!(target: "bpc_daqd", "virtual bench stopped: {e}"),
            }
        };
        bench_done = Some(match options.bench_placement {
            BenchPlacement::Task => BenchDone::Task(tokio::spawn(run)),
            BenchPlacement::Thread => {
                let handle = std::thread::Builder::new()
                    .name("virtual-bench".into())
                    .spawn(move || {
                        match tokio::runtime::Builder::new_current_thread()
                            .enable_all()
                            .build()
                        {
                            Ok(rt) => rt.block_on(run),
                            Err(e) => {
                                tracing::error!(target: "bpc_daqd", "virtual bench runtime: {e}")
                            }
                        }
                    })
                    .map_err(|e| ServiceError::Bench(format!("virtual bench thread: {e}")))?;
                BenchDone::Thread(handle)
            }
        });
        bench_ctl = Some(ctl_tx);
        bench_stop = Some(stop_tx);
    }

    // Device tasks.
    let (stop_tx, stop_rx) = watch::channel(false);
    let (in_tx, mut in_rx) = mpsc::channel::<Input>(4096);
    let mut tasks = Vec::new();
    for source in [Source::Nf, Source::Ff, Source::Psd] {
        if let Some(sel) = devices[source.index()].clone() {
            tasks.push(tokio::spawn(run_adc(
                source,
                sel,
                config.acquisition,
                in_tx.clone(),
                stop_rx.clone(),
            )));
        }
    }
    let axes = plant.map(|p| [p.pzt1.x, p.pzt1.y, p.pzt2.x, p.pzt2.y]);
    let rails_v = axes.map_or([(0.0, 100.0); 4], |a| a.map(|a| (a.v_min, a.v_max)));
    let mut core_servo = None;
    if let Some(sel) = devices[Source::Dac.index()].clone() {
        let (sp_tx, sp_rx) = mpsc::channel(64);
        let plan = DacPlan {
            safe_v: axes.map_or([50.0; 4], |a| a.map(|a| a.v_zero)),
            volt_limits_v: rails_v,
            poll_interval: config
                .service
                .update_interval
                .max(Duration::from_millis(100)),
            // Setpoints go out with every block (0.4 ms at 10 kHz, 4 samples per
            // frame); the aligner may hold rows for 200 ms while a quadrant
            // lags: 500 ms without one means the host is gone, not late.
            watchdog: Watchdog {
                timeout_s: 0.5,
                hold_s: 0.1,
                ramp_v_per_s: 10.0,
            },
        };
        if config.servo.enabled {
            let trip = TripConfig {
                min_qpd_sum_v: 0.4,
                beam_lost_samples: 10,
                saturation_samples: (0.2 * config.acquisition.rate_hz) as u64,
                hold_samples: (0.1 * config.acquisition.rate_hz) as u64,
                ramp_v_per_sample: 1e-3,
            };
            let sc = servo_config(bench, &cal, 0.1, trip).ok_or_else(|| {
                ServiceError::Bench("the bench's actuators give no driving matrix".into())
            })?;
            let servo = Servo::new(sc, &config.servo.correctors)
                .map_err(|e| ServiceError::Bench(format!("servo: {e}")))?;
            core_servo = Some(CoreServo {
                servo,
                engage: config.servo.engage,
                setpoints: sp_tx,
                rails_v,
            });
        }
        tasks.push(tokio::spawn(run_dac(
            sel,
            config.acquisition,
            plan,
            config.servo.enabled.then_some(sp_rx),
            in_tx.clone(),
            stop_rx.clone(),
        )));
    }
    drop(in_tx);

    // Core.
    let psd = plant.map_or(
        PsdGeometry {
            length_x_m: 0.01,
            length_y_m: 0.01,
            min_pair_sum: 1000,
        },
        |p| PsdGeometry {
            length_x_m: 2.0 * p.psd.half_length_m,
            length_y_m: 2.0 * p.psd.half_length_m,
            min_pair_sum: 1000,
        },
    );
    let monitor = Monitor::new(MonitorConfig {
        rate_hz: config.acquisition.rate_hz,
        decimation: (config.acquisition.rate_hz / config.acquisition.decimated_rate_hz).round()
            as u32,
        control_matrix: cal.control_matrix,
        psd,
        requirements: config.requirements.clone(),
        margin_window_s: 10.0,
    })
    .map_err(|e| ServiceError::Bench(e.to_string()))?;
    let mut core = Core::new(
        CoreConfig {
            rate_hz: config.acquisition.rate_hz,
            adc_gain: config.acquisition.adc_gain,
            devices: std::array::from_fn(|i| config.devices[i].as_ref().map(|s| s.to_string())),
            dac_volts_per_count: VOLT_LSB_V,
            rails_v,
            dac_stride: u64::from(config.acquisition.samples_per_frame),
        },
        monitor,
        core_servo,
        recorder.clone(),
        clock,
    );
    let shared = Arc::new(Shared {
        snapshot: Mutex::new(core.snapshot()),
        metrics: Metrics::new(),
        recorder: recorder.clone(),
        identities: Mutex::new(Vec::new()),
        describe: (config.origin.clone(), bench.name.clone()),
    });
    let interval = config.service.update_interval;
    let core_shared = shared.clone();
    let core_task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let publish = |core: &mut Core| {
            // The raw blocks being gathered go to the recorder at least once a tick.
            core.flush_raw();
            let snap = core.snapshot();
            core_shared.metrics.update(&snap);
            if let Ok(mut s) = core_shared.snapshot.lock() {
                *s = snap;
            }
            if let Ok(mut ids) = core_shared.identities.lock() {
                *ids = Source::ALL
                    .iter()
                    .zip(core.identities())
                    .filter_map(|(s, id)| {
                        id.as_ref().map(|id| {
                            (*s, id.model.clone(), id.serial.clone(), id.firmware.clone())
                        })
                    })
                    .collect();
            }
        };
        loop {
            tokio::select! {
                biased;
                input = in_rx.recv() => match input {
                    Some(input) => core.on_input(input),
                    None => break, // every device task ended
                },
                _ = tick.tick() => publish(&mut core),
            }
        }
        publish(&mut core);
    });

    // HTTP.
    let mut http = None;
    let mut addr = None;
    if options.http {
        let listen = options.listen.unwrap_or(config.service.listen);
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|source| ServiceError::Listen {
                addr: listen,
                source,
            })?;
        addr = listener.local_addr().ok();
        let (tx, rx) = oneshot::channel::<()>();
        let app = crate::http::router(shared.clone());
        let task = tokio::spawn(async move {
            let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
                let _ = rx.await;
            });
            if let Err(e) = serve.await {
                tracing::error!(target: "bpc_daqd", "HTTP server: {e}");
            }
        });
        http = Some((tx, task));
    }

    Ok(Running {
        shared,
        addr,
        bench: bench_ctl,
        stop: stop_tx,
        devices: tasks,
        core: core_task,
        http,
        bench_stop,
        bench_done,
    })
}

impl Running {
    /// The latest snapshot.
    pub fn snapshot(&self) -> Snapshot {
        self.shared
            .snapshot
            .lock()
            .map(|s| s.clone())
            .unwrap_or_default()
    }

    /// Stop everything in order; returns the files recorded.
    pub async fn shutdown(self) -> Result<Vec<PathBuf>, ServiceError> {
        let _ = self.stop.send(true);
        for t in self.devices {
            let _ = t.await;
        }
        let _ = self.core.await;
        let recorder = self.shared.recorder.clone();
        if let Some((tx, task)) = self.http {
            let _ = tx.send(());
            let _ = task.await;
        }
        if let Some(tx) = self.bench_stop {
            let _ = tx.send(());
        }
        match self.bench_done {
            Some(BenchDone::Task(t)) => {
                let _ = t.await;
            }
            Some(BenchDone::Thread(t)) => {
                let _ = tokio::task::spawn_blocking(move || t.join()).await;
            }
            None => {}
        }
        drop(self.shared);
        let recorder = Arc::try_unwrap(recorder)
            .map_err(|_| ServiceError::Bench("the recorder is still in use at shutdown".into()))?;
        Ok(recorder.shutdown()?)
    }
}
