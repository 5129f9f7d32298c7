//! The service's configuration file (TOML), checked whole before anything
//! starts: an unknown key, a bad selector, a missing file or an impossible
//! value is reported as `file:line:col: what is wrong` and nothing runs.
//!
//! With no file the service runs the embedded virtual bench in real time
//! (in-process): [`Config::virtual_default`], which is exactly what
//! `fixtures/daq/virtual.toml` spells out.
//!
//! ```
//! use bpc_daqd::config::Config;
//!
//! let c = Config::parse("[bench]\nvirtual = true\n", "daq.toml", None).unwrap();
//! assert!(c.bench.virtual_bench);
//! let e = Config::parse("[bench]\nvirtul = true\n", "daq.toml", None).unwrap_err();
//! assert!(e.to_string().starts_with("daq.toml:2:1: unknown field `virtul`"), "{e}");
//! ```

use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use bpc_daq::requirements::RequirementCurve;
use bpc_daq::servo::CorrectorSet;
use bpc_drivers::selector::Selector;
use bpc_sim::bench::Bench;
use serde::Deserialize;
use toml::Spanned;

use crate::stream::Source;

/// The in-process bus the embedded virtual bench and the service share.
pub const VIRTUAL_BUS: &str = "bpc-daqd-virtual";

/// The default HTTP address (loopback only).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:9187";

/// A configuration that cannot be used: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ConfigError {
    /// The file as named.
    pub file: String,
    /// 1-based line, 0 if unknown.
    pub line: usize,
    /// 1-based column (characters), 0 if unknown.
    pub column: usize,
    /// What is wrong and what to do.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        write!(f, ": {}", self.message)
    }
}

/// The whole configuration, validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// Where the configuration came from (`<built-in virtual bench>` without a file).
    pub origin: String,
    /// The file's text (recorded as an attachment), empty without a file.
    pub text: String,
    /// HTTP and update rate.
    pub service: ServiceConfig,
    /// The bench: its file, and whether it is virtual.
    pub bench: BenchConfig,
    /// Stream settings.
    pub acquisition: AcquisitionConfig,
    /// Where each board is; `None` for a board that is not acquired.
    pub devices: [Option<Selector>; 4],
    /// Recording.
    pub recording: RecordingConfig,
    /// The servo in the acquisition loop.
    pub servo: ServoSwitch,
    /// Requirement curves per DOF (x, y, theta_y, theta_x), for the margins.
    pub requirements: [Option<RequirementCurve>; 4],
}

/// HTTP and update rate.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// HTTP address.
    pub listen: SocketAddr,
    /// How often aggregates and metrics are brought up to date (≥ 0.1 s).
    pub update_interval: Duration,
}

/// The bench.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// The bench definition (calibration for the SI values, and the virtual plant).
    pub bench: Bench,
    /// The bench file as text (recorded as an attachment), or the embedded one.
    pub bench_text: String,
    /// Run the embedded virtual bench in real time, in-process.
    pub virtual_bench: bool,
    /// Seed of the virtual bench.
    pub seed: u64,
}

/// Stream settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcquisitionConfig {
    /// Sample rate of every ADC board, Hz.
    pub rate_hz: f64,
    /// Samples per FD stream frame (1..=4).
    pub samples_per_frame: u8,
    /// ADC gain code (0 = ±10 V).
    pub adc_gain: u8,
    /// Rate of the decimated topic, Hz (divides `rate_hz`, ≤ 1 kHz).
    pub decimated_rate_hz: f64,
    /// First retry delay after a device failed.
    pub retry_initial: Duration,
    /// Longest retry delay.
    pub retry_max: Duration,
    /// Request timeout of the drivers.
    pub request_timeout: Duration,
    /// Heartbeat supervision timeout: a board silent this long is down.
    pub heartbeat_timeout: Duration,
}

/// Recording settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingConfig {
    /// Directory of the files.
    pub dir: PathBuf,
    /// Start recording at start-up.
    pub autostart: bool,
    /// Rotate at this size, bytes.
    pub max_file_bytes: u64,
    /// Rotate after this much data time.
    pub max_file_duration: Duration,
    /// Close a chunk after this much data time (what a crash can lose).
    pub flush_interval: Duration,
    /// Items queued to the writer before they are dropped.
    pub queue_capacity: usize,
}

/// The servo in the acquisition loop.
#[derive(Debug, Clone)]
pub struct ServoSwitch {
    /// Run it (the service then writes piezo setpoints: moves hardware).
    pub enabled: bool,
    /// Correctors (the embedded defaults unless a file is named).
    pub correctors: CorrectorSet,
    /// Engage at start-up.
    pub engage: bool,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    service: RawService,
    #[serde(default)]
    bench: RawBench,
    #[serde(default)]
    acquisition: RawAcquisition,
    devices: Option<RawDevices>,
    #[serde(default)]
    recording: RawRecording,
    #[serde(default)]
    servo: RawServo,
    #[serde(default)]
    requirements: RawRequirements,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawService {
    listen: Option<Spanned<String>>,
    update_interval_s: Option<Spanned<f64>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawBench {
    file: Option<Spanned<String>>,
    #[serde(rename = "virtual")]
    virtual_bench: Option<bool>,
    seed: Option<u64>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawAcquisition {
    rate_hz: Option<Spanned<f64>>,
    samples_per_frame: Option<Spanned<u8>>,
    adc_gain: Option<Spanned<u8>>,
    decimated_rate_hz: Option<Spanned<f64>>,
    retry_initial_s: Option<Spanned<f64>>,
    retry_max_s: Option<Spanned<f64>>,
    request_timeout_s: Option<Spanned<f64>>,
    heartbeat_timeout_s: Option<Spanned<f64>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawDevices {
    nf: Option<Spanned<String>>,
    ff: Option<Spanned<String>>,
    psd: Option<Spanned<String>>,
    dac: Option<Spanned<String>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRecording {
    dir: Option<String>,
    autostart: Option<bool>,
    max_file_mb: Option<Spanned<f64>>,
    max_file_minutes: Option<Spanned<f64>>,
    flush_interval_s: Option<Spanned<f64>>,
    queue_capacity: Option<Spanned<usize>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawServo {
    enabled: Option<bool>,
    engage: Option<bool>,
    correctors: Option<Spanned<String>>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRequirements {
    x: Option<Spanned<String>>,
    y: Option<Spanned<String>>,
    theta_y: Option<Spanned<String>>,
    theta_x: Option<Spanned<String>>,
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

struct Checker<'a> {
    file: &'a str,
    text: &'a str,
    base: Option<&'a Path>,
}

impl Checker<'_> {
    fn at<T>(&self, spanned: &Spanned<T>, message: impl Into<String>) -> ConfigError {
        let (line, column) = if self.text.is_empty() {
            (0, 0)
        } else {
            line_column(self.text, spanned.span().start)
        };
        ConfigError {
            file: self.file.to_string(),
            line,
            column,
            message: message.into(),
        }
    }

    /// A path relative to the config file's directory.
    fn path(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        match self.base {
            Some(dir) if p.is_relative() => dir.join(p),
            _ => p.to_path_buf(),
        }
    }

    fn seconds(
        &self,
        v: &Option<Spanned<f64>>,
        key: &str,
        default: f64,
        (lo, hi): (f64, f64),
    ) -> Result<Duration, ConfigError> {
        let Some(s) = v else {
            return Ok(Duration::from_secs_f64(default));
        };
        let x = *s.get_ref();
        if !(x.is_finite() && x >= lo && x <= hi) {
            return Err(self.at(s, format!("`{key}` = {x} s: must be within {lo} … {hi} s")));
        }
        Ok(Duration::from_secs_f64(x))
    }

    fn selector(&self, v: &Spanned<String>, key: &str) -> Result<Selector, ConfigError> {
        let s: Selector = v
            .get_ref()
            .parse()
            .map_err(|e| self.at(v, format!("`devices.{key}`: {e}")))?;
        if !s.is_can() {
            return Err(self.at(
                v,
                format!(
                    "`devices.{key}` = `{s}`: the {key} board is on CAN; name a CAN bus (socketcan:IFACE or loopback:NAME)"
                ),
            ));
        }
        Ok(s)
    }
}

impl Config {
    /// The configuration used without a file: the embedded virtual bench in
    /// real time, every board acquired, the servo running, margins against the
    /// shipped IMC-input requirement curves.
    pub fn virtual_default() -> Config {
        Config::parse(VIRTUAL_TOML, "<built-in fixtures/daq/virtual.toml>", None)
            .expect("the embedded virtual configuration is valid (tested)")
    }

    /// Read and check a configuration file; relative paths in it are relative
    /// to its directory.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            line: 0,
            column: 0,
            message: format!("cannot read the configuration file: {e}"),
        })?;
        Config::parse(&text, &file, path.parent())
    }

    /// Check configuration text; `file` names it in errors, `base` is the
    /// directory relative paths start from (`None`: the working directory, and
    /// the embedded files for the shipped requirement curves).
    pub fn parse(text: &str, file: &str, base: Option<&Path>) -> Result<Config, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |s| line_column(text, s.start));
            ConfigError {
                file: file.to_string(),
                line,
                column,
                message: e.message().trim().to_string(),
            }
        })?;
        let c = Checker { file, text, base };

        // [service]
        let listen = match &raw.service.listen {
            None => DEFAULT_LISTEN.parse().expect("valid default address"),
            Some(s) => s.get_ref().parse::<SocketAddr>().map_err(|e| {
                c.at(
                    s,
                    format!(
                        "`service.listen` = `{}`: {e}; give IP:PORT, e.g. 127.0.0.1:9187",
                        s.get_ref()
                    ),
                )
            })?,
        };
        let update_interval = c.seconds(
            &raw.service.update_interval_s,
            "service.update_interval_s",
            0.1,
            (0.1, 60.0),
        )?;

        // [bench]
        let virtual_bench = raw.bench.virtual_bench.unwrap_or(raw.devices.is_none());
        let (bench, bench_text) = match &raw.bench.file {
            None => (
                Bench::virgo_lab(),
                bpc_sim::bench::VIRGO_LAB_TOML.to_string(),
            ),
            Some(p) => {
                let path = c.path(p.get_ref());
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    c.at(
                        p,
                        format!("`bench.file`: cannot read {}: {e}", path.display()),
                    )
                })?;
                let bench = Bench::parse(&text, &path.display().to_string())
                    .map_err(|e| c.at(p, format!("`bench.file`: {e}")))?;
                (bench, text)
            }
        };
        if virtual_bench && bench.plant.is_none() {
            return Err(ConfigError {
                file: file.to_string(),
                line: 0,
                column: 0,
                message: format!(
                    "the virtual bench needs a bench file with a [plant] section; `{}` has none",
                    bench.name
                ),
            });
        }

        // [acquisition]
        let a = &raw.acquisition;
        let rate_hz = match &a.rate_hz {
            None => bench.plant.as_ref().map_or(10_000.0, |p| p.rate_hz),
            Some(s) => {
                let r = *s.get_ref();
                if !(r.is_finite() && r > 0.0 && r <= 100_000.0 && r.fract() == 0.0) {
                    return Err(c.at(
                        s,
                        format!("`acquisition.rate_hz` = {r}: a whole number of Hz in 1 … 100000"),
                    ));
                }
                r
            }
        };
        let samples_per_frame = match &a.samples_per_frame {
            None => 4,
            Some(s) if (1..=4).contains(s.get_ref()) => *s.get_ref(),
            Some(s) => {
                return Err(c.at(
                    s,
                    format!(
                        "`acquisition.samples_per_frame` = {}: must be 1 … 4",
                        s.get_ref()
                    ),
                ));
            }
        };
        let adc_gain = match &a.adc_gain {
            None => 0,
            Some(s) if *s.get_ref() <= 7 => *s.get_ref(),
            Some(s) => {
                return Err(c.at(
                    s,
                    format!("`acquisition.adc_gain` = {}: must be 0 … 7", s.get_ref()),
                ));
            }
        };
        let decimated_rate_hz = match &a.decimated_rate_hz {
            None => 1000.0_f64.min(rate_hz),
            Some(s) => {
                let d = *s.get_ref();
                let ratio = rate_hz / d;
                if !(d.is_finite() && d > 0.0 && d <= 1000.0 && ratio.fract() == 0.0) {
                    return Err(c.at(
                        s,
                        format!(
                            "`acquisition.decimated_rate_hz` = {d}: must be at most 1000 Hz and divide the sample rate {rate_hz} Hz"
                        ),
                    ));
                }
                d
            }
        };
        let acquisition = AcquisitionConfig {
            rate_hz,
            samples_per_frame,
            adc_gain,
            decimated_rate_hz,
            retry_initial: c.seconds(
                &a.retry_initial_s,
                "acquisition.retry_initial_s",
                0.5,
                (0.01, 60.0),
            )?,
            retry_max: c.seconds(
                &a.retry_max_s,
                "acquisition.retry_max_s",
                10.0,
                (0.01, 3600.0),
            )?,
            request_timeout: c.seconds(
                &a.request_timeout_s,
                "acquisition.request_timeout_s",
                0.2,
                (0.001, 10.0),
            )?,
            heartbeat_timeout: c.seconds(
                &a.heartbeat_timeout_s,
                "acquisition.heartbeat_timeout_s",
                0.35,
                (0.15, 60.0),
            )?,
        };

        // [devices]
        let devices = match &raw.devices {
            None if virtual_bench => {
                let s = Selector::Loopback {
                    name: VIRTUAL_BUS.into(),
                };
                [Some(s.clone()), Some(s.clone()), Some(s.clone()), Some(s)]
            }
            None => unreachable!("without [devices] the bench is virtual"),
            Some(d) => {
                let one = |v: &Option<Spanned<String>>, key| {
                    v.as_ref().map(|s| c.selector(s, key)).transpose()
                };
                let devices = [
                    one(&d.nf, Source::Nf.name())?,
                    one(&d.ff, Source::Ff.name())?,
                    one(&d.psd, Source::Psd.name())?,
                    one(&d.dac, Source::Dac.name())?,
                ];
                if devices.iter().all(Option::is_none) {
                    return Err(ConfigError {
                        file: file.to_string(),
                        line: 0,
                        column: 0,
                        message: "[devices] names no board: give at least one of nf, ff, psd, dac"
                            .into(),
                    });
                }
                devices
            }
        };

        // [recording]
        let r = &raw.recording;
        let mb = match &r.max_file_mb {
            None => 1024.0,
            Some(s) if s.get_ref().is_finite() && *s.get_ref() >= 1.0 => *s.get_ref(),
            Some(s) => {
                return Err(c.at(s, "`recording.max_file_mb`: must be at least 1 MB"));
            }
        };
        let minutes = match &r.max_file_minutes {
            None => 60.0,
            Some(s) if s.get_ref().is_finite() && *s.get_ref() > 0.0 => *s.get_ref(),
            Some(s) => {
                return Err(c.at(s, "`recording.max_file_minutes`: must be positive"));
            }
        };
        let queue_capacity = match &r.queue_capacity {
            None => 16_384,
            Some(s) if *s.get_ref() >= 16 => *s.get_ref(),
            Some(s) => return Err(c.at(s, "`recording.queue_capacity`: must be at least 16")),
        };
        let recording = RecordingConfig {
            dir: r
                .dir
                .as_deref()
                .map_or_else(|| PathBuf::from("recordings"), |d| c.path(d)),
            autostart: r.autostart.unwrap_or(true),
            max_file_bytes: (mb * 1e6) as u64,
            max_file_duration: Duration::from_secs_f64(minutes * 60.0),
            flush_interval: c.seconds(
                &r.flush_interval_s,
                "recording.flush_interval_s",
                1.0,
                (0.05, 60.0),
            )?,
            queue_capacity,
        };

        // [servo]
        let correctors = match &raw.servo.correctors {
            None => CorrectorSet::default_set(),
            Some(p) => {
                let path = c.path(p.get_ref());
                CorrectorSet::load(&path)
                    .map_err(|e| c.at(p, format!("`servo.correctors`: {e}")))?
            }
        };
        let servo = ServoSwitch {
            enabled: raw.servo.enabled.unwrap_or(false),
            engage: raw.servo.engage.unwrap_or(true),
            correctors,
        };
        let plant_rate = bench.plant.as_ref().map(|p| p.rate_hz);
        if servo.enabled && plant_rate != Some(rate_hz) {
            return Err(ConfigError {
                file: file.to_string(),
                line: 0,
                column: 0,
                message: format!(
                    "`servo.enabled` needs `acquisition.rate_hz` at the bench's loop rate ({} Hz), the rate the correctors are designed for; found {rate_hz} Hz",
                    plant_rate.map_or_else(|| "none".to_string(), |r| r.to_string())
                ),
            });
        }
        if servo.enabled && (devices[0].is_none() || devices[1].is_none() || devices[3].is_none()) {
            return Err(ConfigError {
                file: file.to_string(),
                line: 0,
                column: 0,
                message: "`servo.enabled` needs the nf, ff and dac boards in [devices]".into(),
            });
        }

        // [requirements]
        let q = &raw.requirements;
        let mut requirements: [Option<RequirementCurve>; 4] = Default::default();
        for (i, (v, key)) in [
            (&q.x, "x"),
            (&q.y, "y"),
            (&q.theta_y, "theta_y"),
            (&q.theta_x, "theta_x"),
        ]
        .into_iter()
        .enumerate()
        {
            let Some(p) = v else { continue };
            let curve = match (base, embedded_curve(p.get_ref())) {
                (None, Some(text)) => RequirementCurve::parse(text, p.get_ref()),
                _ => RequirementCurve::load(&c.path(p.get_ref())),
            }
            .map_err(|e| c.at(p, format!("`requirements.{key}`: {e}")))?;
            if curve.dof().name() != key {
                return Err(c.at(
                    p,
                    format!(
                        "`requirements.{key}`: the curve is for DOF `{}`, not `{key}`",
                        curve.dof().name()
                    ),
                ));
            }
            requirements[i] = Some(curve);
        }

        Ok(Config {
            origin: file.to_string(),
            text: text.to_string(),
            service: ServiceConfig {
                listen,
                update_interval,
            },
            bench: BenchConfig {
                bench,
                bench_text,
                virtual_bench,
                seed: raw.bench.seed.unwrap_or(1),
            },
            acquisition,
            devices,
            recording,
            servo,
            requirements,
        })
    }
}

/// The shipped `fixtures/daq/virtual.toml`.
pub const VIRTUAL_TOML: &str = include_str!("../../../fixtures/daq/virtual.toml");

/// The shipped IMC-input requirement curves, so the built-in configuration
/// needs no files on disk.
fn embedded_curve(path: &str) -> Option<&'static str> {
    Some(match path {
        "../requirements/imc-x.csv" => include_str!("../../../fixtures/requirements/imc-x.csv"),
        "../requirements/imc-y.csv" => include_str!("../../../fixtures/requirements/imc-y.csv"),
        "../requirements/imc-theta_y.csv" => {
            include_str!("../../../fixtures/requirements/imc-theta_y.csv")
        }
        "../requirements/imc-theta_x.csv" => {
            include_str!("../../../fixtures/requirements/imc-theta_x.csv")
        }
        _ => return None,
    })
}
