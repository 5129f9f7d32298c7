//! A virtual PI E-727-style piezo controller for one tip/tilt mirror.
//!
//! The controller speaks PI GCS 2.0 as the real one does, through the codec of
//! [`bpc_drivers::gcs`] (device side: `Command::decode`, `Query::encode_response`):
//! one request per LF-terminated line, set commands without a reply, queries
//! answered with `<id>=<value>` lines, and errors latched for `ERR?`.
//!
//! State per axis (two mirror axes, ids configurable, `1` and `2` by default,
//! plus [`GcsControllerConfig::extra_axes`] that `SAI?` lists but nothing
//! drives, as a 3-channel E-727 lists 3): servo
//! on/off, closed-loop target (`MOV`, in the controller's unit, µrad by default:
//! [`GcsControllerConfig::units_per_rad`], printed by `PUN?` as
//! [`GcsControllerConfig::unit`]), open-loop value (`SVA`, volts),
//! measured position (the mirror tilt handed to [`GcsController::after_sample`]
//! minus the sensor zero, plus optional sensor noise), output voltage, travel
//! limits `TMN`/`TMX`, voltage limits, on-target flag (within a settle band for a
//! settle time), auto-zero state.
//!
//! Behaviour, as seen through `ERR?`:
//! - `MOV`/`MVR` with the servo off → 5; target outside `TMN..TMX` → 7;
//! - `SVA` with the servo on → 79; outside the voltage range → 302;
//! - an axis (or channel) id the controller does not have → 15 (an extra axis
//!   is listed by `SAI?` only; any other command naming it gets 15 too);
//! - an unknown mnemonic, or a line with a non-printable byte inside → 2;
//!   a line over [`MAX_REQUEST_LINE`] bytes → 3;
//! - a known mnemonic with bad arguments → 1;
//! - a rejected command is not executed at all (no partial multi-axis moves),
//!   and a rejected query gets no reply (the host learns why with `ERR?`);
//! - the latch holds one code: by default the first error since the last `ERR?`
//!   stays ([`ErrorLatch::First`]); `ERR?` returns it and clears it to 0.
//!
//! Servo on (`SVO 1 1`) is bumpless: the target becomes the measured position
//! and the output does not jump. Servo off holds the output voltage as the
//! open-loop value. The closed loop ([`servo`]) runs once per plant sample in
//! [`GcsController::before_sample`].
//!
//! `ATZ` (auto-zero) holds the axis at its low voltage for
//! [`GcsControllerConfig::auto_zero_time_s`] of virtual time (plant samples), then sets the
//! sensor zero so that the reading at the low voltage equals the nominal tilt
//! there (`gain · (low − zero_v)`), and hands the axis back (servo state
//! unchanged). Commands given meanwhile update the state and act afterwards.
//! `ATZ?` answers 0 from the `ATZ` until it completes, then 1 (0 before any
//! `ATZ`).
//!
//! `ONT?` is 0 while the servo is off.
//!
//! Online mode ([`GcsControllerConfig::online`]): a controller with `ONL`
//! (E-517, E-616) may power up OFFLINE; then every command is accepted as
//! usual but the interface is not the control source, so the outputs stay
//! where they are until `ONL <chan> 1`. Controllers without it (E-727) answer
//! `ONL`/`ONL?` like any unknown command (silence, error 2).
//!
//! `HLP?` lists the commands the controller has (a header line, one line per
//! command, a closing line), and `PUN?` the unit; both are sent in cp1252
//! (`µ` is the byte 0xB5), as PI controllers do.
//!
//! Presets: [`GcsControllerConfig::for_mirror`] (the virtual bench's default,
//! µrad, two axes, always online), [`GcsControllerConfig::e727_s335`] (a real
//! E-727 with an S-335: mrad, one-sided travel, 3 axes, a minute-long `ATZ`)
//! and [`GcsControllerConfig::e517`] (axes `A`/`B`, starting OFFLINE).
//!
//! Fault injection ([`GcsFaults`]): stop answering (input swallowed, nothing
//! executed), the next N commands fail with a given code, the next answered
//! query latches a code, junk bytes before every reply.

pub mod servo;

use std::time::Duration;

use bpc_drivers::device::Identity;
use bpc_drivers::gcs::command::{
    Atz, AtzQuery, Command, ErrQuery, Hlp, Idn, Mov, MovQuery, Mvr, Onl, OnlQuery, OntQuery,
    PosQuery, PunQuery, Query, Sai, Sva, SvaQuery, Svo, SvoQuery, TmnQuery, TmxQuery, VolQuery,
};
use bpc_drivers::gcs::{AxisId, GcsErrorCode};
use bpc_drivers::serial::line::{LineEvent, LineSplitter};

use crate::plant::piezo::PiezoAxisSpec;
use crate::plant::random::Noise;
use servo::{Servo, ServoTuning};

/// Longest request line the controller accepts, bytes (longer: error 3).
pub const MAX_REQUEST_LINE: usize = 256;

/// Which error the single-code latch keeps when several occur before `ERR?`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ErrorLatch {
    /// The first error since the last `ERR?` stays.
    #[default]
    First,
    /// Every new error overwrites the stored one.
    Last,
}

/// One controller axis (one mirror axis).
#[derive(Debug, Clone, PartialEq)]
pub struct GcsAxisConfig {
    /// Axis id (`SVO`, `MOV`, `POS?`, ...).
    pub id: AxisId,
    /// Piezo output channel id (`VOL?`).
    pub channel: AxisId,
    /// The gain the controller believes, rad/V, for its feed-forward and ATZ.
    pub nominal_gain_rad_per_v: f64,
    /// The voltage it believes gives zero tilt, V.
    pub zero_v: f64,
    /// Amplifier range: `SVA` limits (302 outside) and the servo clamp, V.
    pub voltage_range_v: (f64, f64),
    /// `TMN`/`TMX`, in the controller's position unit.
    pub travel_units: (f64, f64),
    /// Low voltage of a bare `ATZ`, V.
    pub auto_zero_low_v: f64,
    /// Sensor zero error before any `ATZ`, rad (the reading is tilt − this).
    pub sensor_offset_rad: f64,
    /// Frequency of the servo's notch filter (the nominal mechanical
    /// resonance), Hz; `None`: no notch.
    pub notch_hz: Option<f64>,
}

impl GcsAxisConfig {
    /// An axis that knows its piezo exactly (nominal gain = true gain), with
    /// the travel at 90 % of what the rails reach, and the low ATZ voltage at
    /// the lower rail.
    pub fn for_piezo(id: AxisId, spec: &PiezoAxisSpec, units_per_rad: f64) -> Self {
        let (lo, hi) = spec.range_rad();
        GcsAxisConfig {
            channel: id.clone(),
            id,
            nominal_gain_rad_per_v: spec.gain_rad_per_v,
            zero_v: spec.v_zero,
            voltage_range_v: (spec.v_min, spec.v_max),
            travel_units: (0.9 * lo * units_per_rad, 0.9 * hi * units_per_rad),
            auto_zero_low_v: spec.v_min,
            sensor_offset_rad: 0.0,
            notch_hz: Some(spec.resonance_hz),
        }
    }
}

/// Everything the controller is configured with.
#[derive(Debug, Clone, PartialEq)]
pub struct GcsControllerConfig {
    /// What `*IDN?` answers.
    pub identity: Identity,
    /// The two axes (mirror X, mirror Y).
    pub axes: [GcsAxisConfig; 2],
    /// Position units per radian (1e6: µrad).
    pub units_per_rad: f64,
    /// Servo rate = plant sample rate, Hz.
    pub sample_rate_hz: f64,
    /// Servo gains.
    pub servo: ServoTuning,
    /// On-target band, position units.
    pub settle_band_units: f64,
    /// Time within the band before `ONT?` says 1, s.
    pub settle_time_s: f64,
    /// RMS sensor noise per sample, rad (0: none).
    pub sensor_noise_rad: f64,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
    /// Duration of one `ATZ` procedure, s.
    pub auto_zero_time_s: f64,
    /// Error latch policy.
    pub error_latch: ErrorLatch,
    /// What `PUN?` prints for every axis (must match `units_per_rad`).
    pub unit: String,
    /// Further axis ids `SAI?` lists, with nothing behind them.
    pub extra_axes: Vec<AxisId>,
    /// Online mode, for controllers that have `ONL`; `None`: no `ONL` command.
    pub online: Option<OnlineMode>,
}

/// How a controller with `ONL` starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OnlineMode {
    /// Whether the channels are ONLINE at power-up (E-517: no).
    pub starts_online: bool,
}

impl GcsControllerConfig {
    /// A controller for the mirror whose axes are `x` and `y`, at `sample_rate_hz`:
    /// axes `1`/`2`, µrad, 0.1 µrad settle band for 1 ms, no sensor noise,
    /// 50 ms auto-zero.
    pub fn for_mirror(x: &PiezoAxisSpec, y: &PiezoAxisSpec, sample_rate_hz: f64) -> Self {
        let id = |s: &str| AxisId::new(s).expect("literal axis id is valid");
        let units_per_rad = 1e6;
        GcsControllerConfig {
            identity: Identity {
                vendor: "(c)2026 bpc-sim virtual Physik Instrumente (PI) GmbH & Co. KG".into(),
                model: "E-727".into(),
                serial: "0000000001".into(),
                firmware: "sim-1.0".into(),
            },
            axes: [
                GcsAxisConfig::for_piezo(id("1"), x, units_per_rad),
                GcsAxisConfig::for_piezo(id("2"), y, units_per_rad),
            ],
            units_per_rad,
            sample_rate_hz,
            servo: ServoTuning::default(),
            settle_band_units: 0.1,
            settle_time_s: 1e-3,
            sensor_noise_rad: 0.0,
            noise_seed: 1,
            auto_zero_time_s: 0.05,
            error_latch: ErrorLatch::First,
            unit: "µrad".into(),
            extra_axes: Vec::new(),
            online: None,
        }
    }

    /// A real E-727 with an S-335 tip/tilt platform, as it comes configured:
    /// positions in mrad, travel `TMN`/`TMX` = −1.5/36.5 mrad on both axes
    /// (one-sided around 17.5 mrad), 3 axes listed by `SAI?` (`1`, `2`, `3`),
    /// no `ONL`, and an `ATZ` that takes a minute. The mirror axes drive `x`
    /// and `y` of the plant as [`for_mirror`](Self::for_mirror) does.
    pub fn e727_s335(x: &PiezoAxisSpec, y: &PiezoAxisSpec, sample_rate_hz: f64) -> Self {
        let mut cfg = Self::for_mirror(x, y, sample_rate_hz);
        cfg.units_per_rad = 1e3;
        cfg.unit = "mrad".into();
        cfg.settle_band_units = 1e-4;
        for a in &mut cfg.axes {
            a.travel_units = (-1.5, 36.5);
        }
        cfg.extra_axes = vec![AxisId::new("3").expect("literal axis id is valid")];
        cfg.auto_zero_time_s = 60.0;
        cfg
    }

    /// An E-517 driving the mirror: axes `A`/`B` on output channels `1`/`2`,
    /// µrad, and OFFLINE at power-up (`ONL 1 1 2 1` makes the interface the
    /// control source).
    pub fn e517(x: &PiezoAxisSpec, y: &PiezoAxisSpec, sample_rate_hz: f64) -> Self {
        let id = |s: &str| AxisId::new(s).expect("literal axis id is valid");
        let mut cfg = Self::for_mirror(x, y, sample_rate_hz);
        cfg.identity.model = "E-517".into();
        for (a, (axis, chan)) in cfg.axes.iter_mut().zip([("A", "1"), ("B", "2")]) {
            a.id = id(axis);
            a.channel = id(chan);
        }
        cfg.extra_axes = vec![id("C")];
        cfg.online = Some(OnlineMode {
            starts_online: false,
        });
        cfg
    }

    /// The `HLP?` reply: header, one line per command this controller has,
    /// closing line.
    pub fn help_lines(&self) -> Vec<String> {
        let mut lines = vec!["The following commands are available:".to_owned()];
        let cmds: &[(&str, &str)] = &[
            ("*IDN?", "Get Device Identification"),
            (
                "ATZ [{<AxisID> <LowVoltage>}]",
                "Set Automatic Zero Point Calibration",
            ),
            (
                "ATZ? [{<AxisID>}]",
                "Get State Of Automatic Zero Point Calibration",
            ),
            ("ERR?", "Get Error Number"),
            ("HLP?", "Get List Of Available Commands"),
            ("MOV {<AxisID> <Position>}", "Set Target Position"),
            ("MOV? [{<AxisID>}]", "Get Target Position"),
            (
                "MVR {<AxisID> <Distance>}",
                "Set Target Relative To Current Position",
            ),
            ("ONT? [{<AxisID>}]", "Get On Target State"),
            ("POS? [{<AxisID>}]", "Get Real Position"),
            ("PUN? [{<AxisID>}]", "Get Position Unit (e.g. µm, µrad)"),
            ("SAI? [ALL]", "Get List Of Current Axis Identifiers"),
            ("SVA {<AxisID> <Amplitude>}", "Set Open-Loop Axis Value"),
            ("SVA? [{<AxisID>}]", "Get Open-Loop Axis Value"),
            ("SVO {<AxisID> <ServoState>}", "Set Servo Mode"),
            ("SVO? [{<AxisID>}]", "Get Servo Mode"),
            ("TMN? [{<AxisID>}]", "Get Minimum Commandable Position"),
            ("TMX? [{<AxisID>}]", "Get Maximum Commandable Position"),
            (
                "VOL? [{<OutputChannelID>}]",
                "Get Voltage Of Output Signal Channel",
            ),
        ];
        for (syntax, what) in cmds {
            lines.push(format!("{syntax} {what}"));
        }
        if self.online.is_some() {
            lines
                .push("ONL {<OutputChannelID> <Mode>} Set Control Mode (ONLINE or OFFLINE)".into());
            lines.push("ONL? [{<OutputChannelID>}] Get Control Mode".into());
        }
        lines.push("end of help".into());
        lines
    }

    /// Check the numbers make sense.
    pub fn validate(&self) -> Result<(), InvalidGcsConfig> {
        let bad = |what: String| Err(InvalidGcsConfig(what));
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let ordered = |(a, b): (f64, f64)| a.is_finite() && b.is_finite() && a < b;
        if !positive(self.units_per_rad) || !positive(self.sample_rate_hz) {
            return bad(format!(
                "units_per_rad ({}) and sample_rate_hz ({}) must be positive",
                self.units_per_rad, self.sample_rate_hz
            ));
        }
        let t = self.servo;
        let gains_ok = t.kp.is_finite()
            && t.kp >= 0.0
            && t.ki_per_s.is_finite()
            && t.ki_per_s >= 0.0
            && positive(t.profile_hz)
            && positive(t.notch_q);
        if !gains_ok {
            return bad(format!(
                "servo gains {t:?} must be finite, >= 0, profile_hz and notch_q > 0"
            ));
        }
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !non_negative(self.settle_band_units)
            || !non_negative(self.settle_time_s)
            || !non_negative(self.sensor_noise_rad)
            || !non_negative(self.auto_zero_time_s)
        {
            return bad("settle band/time, sensor noise and auto-zero time must be >= 0".into());
        }
        if self.axes[0].id == self.axes[1].id || self.axes[0].channel == self.axes[1].channel {
            return bad("the two axes need distinct axis ids and channel ids".into());
        }
        if self
            .extra_axes
            .iter()
            .enumerate()
            .any(|(i, e)| self.axes.iter().any(|a| a.id == *e) || self.extra_axes[..i].contains(e))
        {
            return bad("extra axes need ids distinct from each other and the mirror axes".into());
        }
        if self.unit.is_empty() || self.unit.chars().any(|c| c.is_whitespace() || c == '=') {
            return bad(format!("unit {:?} must be one word without '='", self.unit));
        }
        for a in &self.axes {
            let axis_ok = a.nominal_gain_rad_per_v.is_finite()
                && a.nominal_gain_rad_per_v != 0.0
                && a.zero_v.is_finite()
                && a.sensor_offset_rad.is_finite()
                && a.notch_hz.is_none_or(positive)
                && ordered(a.voltage_range_v)
                && ordered(a.travel_units)
                && (a.voltage_range_v.0..=a.voltage_range_v.1).contains(&a.auto_zero_low_v);
            if !axis_ok {
                return bad(format!(
                    "axis {}: gain must be non-zero, ranges ordered and finite, ATZ low voltage in range",
                    a.id
                ));
            }
        }
        Ok(())
    }
}

/// The controller configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("virtual GCS controller configuration: {0}")]
pub struct InvalidGcsConfig(pub String);

/// Faults the controller can be told to show.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GcsFaults {
    /// Stop answering: input is swallowed unread, nothing is executed.
    pub silent: bool,
    /// The next `.1` commands (anything but `ERR?`) fail with code `.0`
    /// without being executed.
    pub fail_next: Option<(GcsErrorCode, u32)>,
    /// Junk emitted before every reply.
    pub garbage: Option<Vec<u8>>,
    /// The next query that is answered also latches this code (a controller
    /// that answers but flags a problem; the host must blame that query).
    pub latch_after_next_reply: Option<GcsErrorCode>,
}

#[derive(Debug, Clone, PartialEq)]
struct AutoZero {
    low_v: f64,
    remaining: u32,
    averaging: u32,
    sum_rad: f64,
    count: u32,
}

#[derive(Debug, Clone, PartialEq)]
struct AxisState {
    servo_on: bool,
    target_units: f64,
    open_loop_v: f64,
    output_v: f64,
    measured_rad: f64,
    sensor_offset_rad: f64,
    in_band_samples: u32,
    auto_zero: Option<AutoZero>,
    auto_zero_done: bool,
    online: bool,
    servo: Servo,
}

/// The virtual controller (see the module docs).
#[derive(Debug, Clone)]
pub struct GcsController {
    config: GcsControllerConfig,
    axes: [AxisState; 2],
    input: LineSplitter,
    error: GcsErrorCode,
    faults: GcsFaults,
    noise: Noise,
    settle_samples: u32,
    auto_zero_samples: u32,
}

/// Why a command was refused (the code latched).
type Refusal = GcsErrorCode;

impl GcsController {
    /// A controller at rest: servo off, outputs at the zero voltage.
    pub fn new(config: GcsControllerConfig) -> Result<Self, InvalidGcsConfig> {
        config.validate()?;
        let dt_s = 1.0 / config.sample_rate_hz;
        let axes = [0, 1].map(|i| {
            let a = &config.axes[i];
            AxisState {
                servo_on: false,
                target_units: 0.0,
                open_loop_v: a.zero_v,
                output_v: a.zero_v,
                measured_rad: -a.sensor_offset_rad,
                sensor_offset_rad: a.sensor_offset_rad,
                in_band_samples: 0,
                auto_zero: None,
                auto_zero_done: false,
                online: config.online.is_none_or(|m| m.starts_online),
                servo: Servo::new(config.servo, dt_s, a.notch_hz),
            }
        });
        let samples = |t: f64| (t * config.sample_rate_hz).round().max(1.0) as u32;
        Ok(GcsController {
            settle_samples: samples(config.settle_time_s),
            auto_zero_samples: samples(config.auto_zero_time_s),
            noise: Noise::new(config.noise_seed),
            config,
            axes,
            input: LineSplitter::new(MAX_REQUEST_LINE),
            error: GcsErrorCode::NoError,
            faults: GcsFaults::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &GcsControllerConfig {
        &self.config
    }

    /// The faults in effect.
    pub fn faults(&self) -> &GcsFaults {
        &self.faults
    }

    /// Change the faults (at start or at run time).
    pub fn set_faults(&mut self, faults: GcsFaults) {
        self.faults = faults;
    }

    /// The latched error code (what the next `ERR?` returns).
    pub fn pending_error(&self) -> GcsErrorCode {
        self.error
    }

    /// Output voltages `[x, y]` held now, V.
    pub fn output_v(&self) -> [f64; 2] {
        [self.axes[0].output_v, self.axes[1].output_v]
    }

    /// Measured positions `[x, y]`, position units (what `POS?` answers).
    pub fn position_units(&self) -> [f64; 2] {
        [0, 1].map(|i| self.axes[i].measured_rad * self.config.units_per_rad)
    }

    /// Servo states `[x, y]`.
    pub fn servo_on(&self) -> [bool; 2] {
        [self.axes[0].servo_on, self.axes[1].servo_on]
    }

    /// Bytes from the host at virtual time `now`; returns the reply bytes.
    ///
    /// `now` is not needed by this device (its timing counts plant samples);
    /// it is taken for the uniform device contract.
    pub fn receive(&mut self, bytes: &[u8], _now: Duration) -> Vec<u8> {
        let mut out = Vec::new();
        if self.faults.silent {
            return out;
        }
        self.input.push(bytes);
        while let Some(event) = self.input.next_event() {
            match event {
                LineEvent::Line(line) => self.handle_line(&line, &mut out),
                LineEvent::Garbage {
                    line_rejected: true,
                    ..
                } => self.latch(GcsErrorCode::UnknownCommand),
                LineEvent::Garbage { .. } => {}
                LineEvent::Overlong { .. } => self.latch(GcsErrorCode::CommandTooLong),
            }
        }
        out
    }

    /// The voltages `[x, y]` to hold over the coming plant period; runs the servo.
    pub fn before_sample(&mut self) -> [f64; 2] {
        let units_per_rad = self.config.units_per_rad;
        for (axis, cfg) in self.axes.iter_mut().zip(&self.config.axes) {
            let (v_min, v_max) = cfg.voltage_range_v;
            if !axis.online {
                // OFFLINE: the interface is not the control source; hold.
                continue;
            }
            axis.output_v = if let Some(az) = &axis.auto_zero {
                az.low_v
            } else if axis.servo_on {
                axis.servo.step(
                    axis.target_units / units_per_rad,
                    axis.measured_rad,
                    cfg.nominal_gain_rad_per_v,
                    cfg.zero_v,
                    (v_min, v_max),
                )
            } else {
                axis.open_loop_v
            };
        }
        self.output_v()
    }

    /// The mirror tilts `[x, y]` at the end of the period just simulated, rad.
    pub fn after_sample(&mut self, measured_tilt_rad: [f64; 2]) {
        let sigma = self.config.sensor_noise_rad;
        let band = self.config.settle_band_units;
        let k = self.config.units_per_rad;
        for (i, tilt) in measured_tilt_rad.into_iter().enumerate() {
            let noise = if sigma > 0.0 {
                sigma * self.noise.normal()
            } else {
                0.0
            };
            let raw_rad = tilt + noise;
            let cfg = &self.config.axes[i];
            let axis = &mut self.axes[i];
            axis.measured_rad = raw_rad - axis.sensor_offset_rad;
            if let Some(az) = &mut axis.auto_zero {
                az.remaining -= 1;
                if az.remaining < az.averaging {
                    az.sum_rad += raw_rad;
                    az.count += 1;
                }
                if az.remaining == 0 {
                    let mean = az.sum_rad / f64::from(az.count.max(1));
                    axis.sensor_offset_rad =
                        mean - cfg.nominal_gain_rad_per_v * (az.low_v - cfg.zero_v);
                    axis.measured_rad = raw_rad - axis.sensor_offset_rad;
                    axis.auto_zero = None;
                    axis.auto_zero_done = true;
                    if axis.servo_on {
                        axis.servo.reset(
                            axis.measured_rad,
                            axis.output_v,
                            cfg.nominal_gain_rad_per_v,
                            cfg.zero_v,
                        );
                    }
                }
            }
            let in_band = axis.servo_on
                && axis.auto_zero.is_none()
                && (axis.target_units - axis.measured_rad * k).abs() <= band;
            axis.in_band_samples = if in_band {
                axis.in_band_samples.saturating_add(1)
            } else {
                0
            };
        }
    }

    fn latch(&mut self, code: GcsErrorCode) {
        let keep =
            self.config.error_latch == ErrorLatch::First && self.error != GcsErrorCode::NoError;
        if !keep {
            self.error = code;
        }
    }

    fn reply(&self, out: &mut Vec<u8>, write: impl FnOnce(&mut Vec<u8>)) {
        if let Some(junk) = &self.faults.garbage {
            out.extend_from_slice(junk);
        }
        write(out);
    }

    fn handle_line(&mut self, line: &str, out: &mut Vec<u8>) {
        let text = line.trim();
        let Some(mnemonic) = text.split_ascii_whitespace().next() else {
            return;
        };
        if mnemonic == ErrQuery::MNEMONIC {
            match ErrQuery::decode(text) {
                Ok(_) => {
                    let code = std::mem::replace(&mut self.error, GcsErrorCode::NoError);
                    self.reply(out, |o| ErrQuery::encode_response(&code, o));
                }
                Err(_) => self.latch(GcsErrorCode::ParameterSyntax),
            }
            return;
        }
        if let Some((code, remaining)) = &mut self.faults.fail_next
            && *remaining > 0
        {
            *remaining -= 1;
            let code = *code;
            if *remaining == 0 {
                self.faults.fail_next = None;
            }
            self.latch(code);
            return;
        }
        let replied = out.len();
        let result = match mnemonic {
            Idn::MNEMONIC => self.idn(text, out),
            Hlp::MNEMONIC => self.hlp(text, out),
            PunQuery::MNEMONIC => {
                let unit = self.config.unit.clone();
                self.axis_query::<PunQuery, String>(text, out, false, |_, _| unit.clone())
            }
            AtzQuery::MNEMONIC => self.axis_query::<AtzQuery, bool>(text, out, false, |s, i| {
                s.axes[i].auto_zero_done && s.axes[i].auto_zero.is_none()
            }),
            Onl::MNEMONIC if self.config.online.is_some() => self.onl(text),
            OnlQuery::MNEMONIC if self.config.online.is_some() => {
                self.axis_query::<OnlQuery, bool>(text, out, true, |s, i| s.axes[i].online)
            }
            Sai::MNEMONIC => self.sai(text, out),
            Svo::MNEMONIC => self.svo(text),
            Mov::MNEMONIC => self.mov(text),
            Mvr::MNEMONIC => self.mvr(text),
            Sva::MNEMONIC => self.sva(text),
            Atz::MNEMONIC => self.atz(text),
            SvoQuery::MNEMONIC => {
                self.axis_query::<SvoQuery, bool>(text, out, false, |s, i| s.axes[i].servo_on)
            }
            MovQuery::MNEMONIC => {
                self.axis_query::<MovQuery, f64>(text, out, false, |s, i| s.axes[i].target_units)
            }
            PosQuery::MNEMONIC => self.axis_query::<PosQuery, f64>(text, out, false, |s, i| {
                // `+ 0.0` prints a negative zero as `0`.
                s.axes[i].measured_rad * s.config.units_per_rad + 0.0
            }),
            OntQuery::MNEMONIC => self.axis_query::<OntQuery, bool>(text, out, false, |s, i| {
                s.axes[i].servo_on && s.axes[i].in_band_samples >= s.settle_samples
            }),
            SvaQuery::MNEMONIC => {
                self.axis_query::<SvaQuery, f64>(text, out, false, |s, i| s.axes[i].open_loop_v)
            }
            VolQuery::MNEMONIC => {
                self.axis_query::<VolQuery, f64>(text, out, true, |s, i| s.axes[i].output_v)
            }
            TmnQuery::MNEMONIC => self.axis_query::<TmnQuery, f64>(text, out, false, |s, i| {
                s.config.axes[i].travel_units.0
            }),
            TmxQuery::MNEMONIC => self.axis_query::<TmxQuery, f64>(text, out, false, |s, i| {
                s.config.axes[i].travel_units.1
            }),
            _ => Err(GcsErrorCode::UnknownCommand),
        };
        if let Err(code) = result {
            self.latch(code);
        } else if out.len() > replied
            && let Some(code) = self.faults.latch_after_next_reply.take()
        {
            self.latch(code);
        }
    }

    /// Index of an axis id (or, for output channels, a channel id).
    fn index(&self, id: &AxisId, channel: bool) -> Result<usize, Refusal> {
        self.config
            .axes
            .iter()
            .position(|a| if channel { &a.channel } else { &a.id } == id)
            .ok_or(GcsErrorCode::InvalidAxis)
    }

    fn idn(&self, text: &str, out: &mut Vec<u8>) -> Result<(), Refusal> {
        Idn::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        self.reply(out, |o| Idn::encode_response(&self.config.identity, o));
        Ok(())
    }

    fn hlp(&self, text: &str, out: &mut Vec<u8>) -> Result<(), Refusal> {
        Hlp::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let lines = self.config.help_lines();
        self.reply(out, |o| Hlp::encode_response(&lines, o));
        Ok(())
    }

    fn onl(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Onl::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut plan = Vec::new();
        for (id, on) in &cmd.values {
            plan.push((self.index(id, true)?, *on));
        }
        for (i, on) in plan {
            self.axes[i].online = on;
        }
        Ok(())
    }

    fn sai(&self, text: &str, out: &mut Vec<u8>) -> Result<(), Refusal> {
        Sai::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let ids: Vec<AxisId> = self
            .config
            .axes
            .iter()
            .map(|a| a.id.clone())
            .chain(self.config.extra_axes.iter().cloned())
            .collect();
        self.reply(out, |o| Sai::encode_response(&ids, o));
        Ok(())
    }

    fn axis_query<Q, V>(
        &self,
        text: &str,
        out: &mut Vec<u8>,
        channel: bool,
        value: impl Fn(&Self, usize) -> V,
    ) -> Result<(), Refusal>
    where
        Q: Query<Response = Vec<(AxisId, V)>> + AxisList,
    {
        let q = Q::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let ids: Vec<AxisId> = if q.ids().is_empty() {
            self.config
                .axes
                .iter()
                .map(|a| {
                    if channel {
                        a.channel.clone()
                    } else {
                        a.id.clone()
                    }
                })
                .collect()
        } else {
            q.ids().to_vec()
        };
        let pairs = ids
            .into_iter()
            .map(|id| {
                let i = self.index(&id, channel)?;
                Ok((id, value(self, i)))
            })
            .collect::<Result<Vec<_>, Refusal>>()?;
        self.reply(out, |o| Q::encode_response(&pairs, o));
        Ok(())
    }

    fn svo(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Svo::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut plan = Vec::new();
        for (id, on) in &cmd.values {
            plan.push((self.index(id, false)?, *on));
        }
        for (i, on) in plan {
            let cfg = &self.config.axes[i];
            let axis = &mut self.axes[i];
            if on && !axis.servo_on {
                // `+ 0.0`: a negative zero would print as `-0`.
                axis.target_units = axis.measured_rad * self.config.units_per_rad + 0.0;
                axis.servo.reset(
                    axis.measured_rad,
                    axis.output_v,
                    cfg.nominal_gain_rad_per_v,
                    cfg.zero_v,
                );
                axis.in_band_samples = 0;
            } else if !on && axis.servo_on {
                axis.open_loop_v = axis.output_v;
            }
            axis.servo_on = on;
        }
        Ok(())
    }

    /// Validate closed-loop targets for every pair, then apply them all.
    fn set_targets(&mut self, targets: Vec<(usize, f64)>) -> Result<(), Refusal> {
        for &(i, t) in &targets {
            if !self.axes[i].servo_on {
                return Err(GcsErrorCode::MoveWithoutServo);
            }
            let (lo, hi) = self.config.axes[i].travel_units;
            if !(lo..=hi).contains(&t) {
                return Err(GcsErrorCode::PositionOutOfLimits);
            }
        }
        for (i, t) in targets {
            self.axes[i].target_units = t;
            // A new target is not reached until the settle time has passed again.
            self.axes[i].in_band_samples = 0;
        }
        Ok(())
    }

    fn mov(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Mov::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut targets = Vec::new();
        for (id, t) in &cmd.values {
            targets.push((self.index(id, false)?, *t));
        }
        self.set_targets(targets)
    }

    fn mvr(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Mvr::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut targets = Vec::new();
        for (id, d) in &cmd.values {
            let i = self.index(id, false)?;
            targets.push((i, self.axes[i].target_units + d));
        }
        self.set_targets(targets)
    }

    fn sva(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Sva::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut plan = Vec::new();
        for (id, v) in &cmd.values {
            let i = self.index(id, false)?;
            if self.axes[i].servo_on {
                return Err(GcsErrorCode::OpenLoopWhileServoOn);
            }
            let (lo, hi) = self.config.axes[i].voltage_range_v;
            if !(lo..=hi).contains(v) {
                return Err(GcsErrorCode::VoltageOutOfLimits);
            }
            plan.push((i, *v));
        }
        for (i, v) in plan {
            self.axes[i].open_loop_v = v;
        }
        Ok(())
    }

    fn atz(&mut self, text: &str) -> Result<(), Refusal> {
        let cmd = Atz::decode(text).map_err(|_| GcsErrorCode::ParameterSyntax)?;
        let mut plan = Vec::new();
        if cmd.values.is_empty() {
            for (i, a) in self.config.axes.iter().enumerate() {
                plan.push((i, a.auto_zero_low_v));
            }
        }
        for (id, low_v) in &cmd.values {
            let i = self.index(id, false)?;
            let (lo, hi) = self.config.axes[i].voltage_range_v;
            if !(lo..=hi).contains(low_v) {
                return Err(GcsErrorCode::VoltageOutOfLimits);
            }
            plan.push((i, *low_v));
        }
        let total = self.auto_zero_samples;
        for (i, low_v) in plan {
            self.axes[i].auto_zero = Some(AutoZero {
                low_v,
                remaining: total,
                averaging: (total / 2).max(1),
                sum_rad: 0.0,
                count: 0,
            });
            self.axes[i].auto_zero_done = false;
            self.axes[i].in_band_samples = 0;
        }
        Ok(())
    }
}

/// The id list of a per-axis query (the codec's query structs all carry one).
trait AxisList {
    /// The ids asked about; empty means all.
    fn ids(&self) -> &[AxisId];
}

macro_rules! axis_list {
    ($($t:ty),*) => {
        $(impl AxisList for $t {
            fn ids(&self) -> &[AxisId] {
                &self.axes
            }
        })*
    };
}

axis_list!(
    SvoQuery, MovQuery, PosQuery, OntQuery, SvaQuery, VolQuery, TmnQuery, TmxQuery, PunQuery,
    AtzQuery, OnlQuery
);

#[cfg(test)]
mod tests;
