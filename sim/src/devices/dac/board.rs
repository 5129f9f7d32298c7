//! The board's state machine: commands, FD setpoints, the servo loops, the
//! watchdog, readback and faults. See [`super`] for the rules it implements.

use std::time::Duration;

use bpc_drivers::can::node::{
    DeviceErrorCode, Emergency, Heartbeat, NodeId, PRODUCT_DAC, REQUEST_BASE, Request, Response,
    SETPOINT_BASE, STREAM_BASE, emcy, get_i24, get_u16,
};
use bpc_drivers::can::{CanFrame, CanId};
use bpc_drivers::dac::codec::{
    self, DacMessage, Readback, Setpoints, cmd, counts_to_tilt_rad, counts_to_volts, flags, state,
};

use crate::devices::can_link::{FrameFaults, HeartbeatClock, InjectedCounts, Injector};
use crate::plant::PlantConfig;
use crate::plant::piezo::PiezoAxisSpec;

/// Limits and feed-forward of one output axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DacAxisConfig {
    /// Output voltage limits `(min, max)`, V.
    pub volt_limits_v: (f64, f64),
    /// Target tilt limits `(min, max)`, rad.
    pub tilt_limits_rad: (f64, f64),
    /// Nominal piezo gain for the feed-forward, rad/V.
    pub nominal_rad_per_v: f64,
    /// Voltage of zero tilt, V.
    pub zero_v: f64,
    /// First mechanical resonance of the axis, Hz: the board shapes target
    /// changes with a moving average over whole resonance periods (which does
    /// not excite it) and filters its sensor with the same average (a notch).
    /// `0` disables both.
    pub resonance_hz: f64,
}

impl DacAxisConfig {
    /// The axis driving a plant piezo: its rails as voltage limits, the static
    /// tilt range within them as tilt limits, its gain and zero as feed-forward.
    pub fn for_piezo(spec: &PiezoAxisSpec) -> DacAxisConfig {
        DacAxisConfig {
            volt_limits_v: (spec.v_min, spec.v_max),
            tilt_limits_rad: spec.range_rad(),
            nominal_rad_per_v: spec.gain_rad_per_v,
            zero_v: spec.v_zero,
            resonance_hz: spec.resonance_hz,
        }
    }
}

/// Gains of the per-axis servo loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoGains {
    /// Proportional gain, dimensionless (volts per volt-equivalent of error).
    pub kp: f64,
    /// Integral gain, 1/s: the loop's crossover is about `ki / 2π` Hz.
    pub ki_per_s: f64,
    /// ON_TARGET band, rad.
    pub settle_band_rad: f64,
}

impl Default for ServoGains {
    /// Integral crossover ≈ 80 Hz, well below the bench's first piezo
    /// resonances (1 and 1.6 kHz, Q ≈ 10–12, notched by the sensor filter): the
    /// shaped feed-forward does the step, the integrator removes the hysteresis
    /// and creep error; on the paper's bench a 100 µrad step is within 1 µrad
    /// after 6 ms and within 0.1 µrad after 20 ms (unit test).
    fn default() -> Self {
        ServoGains {
            kp: 0.1,
            ki_per_s: 500.0,
            settle_band_rad: 20e-9,
        }
    }
}

/// Construction parameters of a virtual DAC board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DacBoardConfig {
    /// Node id (`0x20`).
    pub node: NodeId,
    /// Serial number (IDENTIFY page 1).
    pub serial: u32,
    /// Hardware revision.
    pub hw_rev: u8,
    /// Firmware version.
    pub firmware: (u8, u8, u8),
    /// Rate at which the plant calls the board, Hz (servo and ramp steps).
    pub sample_rate_hz: f64,
    /// The four axes.
    pub axes: [DacAxisConfig; 4],
    /// Servo gains (all axes).
    pub servo: ServoGains,
    /// Wire faults on the readback frames from the start.
    pub faults: FrameFaults,
}

impl DacBoardConfig {
    /// The board of a plant: node `0x20`, axes from its four piezos.
    pub fn for_plant(plant: &PlantConfig) -> DacBoardConfig {
        DacBoardConfig {
            node: NodeId::DAC,
            serial: 0x00DA_C020,
            hw_rev: 1,
            firmware: (1, 0, 0),
            sample_rate_hz: plant.rate_hz,
            axes: [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y]
                .map(|s| DacAxisConfig::for_piezo(&s)),
            servo: ServoGains::default(),
            faults: FrameFaults::default(),
        }
    }
}

/// A DAC board configuration that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DacConfigError {
    /// The sample rate is not a positive finite number.
    #[error("DAC board sample rate {0} Hz must be positive and finite (the plant rate)")]
    SampleRate(f64),
    /// An axis's limits are not finite intervals, or do not fit the wire.
    #[error(
        "DAC axis {axis}: {what} limits [{lo}, {hi}] must be a finite interval within the i24 wire range"
    )]
    Limits {
        /// Axis 0..=3.
        axis: usize,
        /// "voltage" or "tilt".
        what: &'static str,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// An axis's nominal gain is zero or not finite.
    #[error("DAC axis {axis}: nominal gain {gain} rad/V must be finite and non-zero")]
    Gain {
        /// Axis 0..=3.
        axis: usize,
        /// The gain given.
        gain: f64,
    },
}

impl DacBoardConfig {
    /// Check what the board relies on (limits, gains, rate).
    pub fn validate(&self) -> Result<(), DacConfigError> {
        let r = self.sample_rate_hz;
        if !(r.is_finite() && r > 0.0) {
            return Err(DacConfigError::SampleRate(r));
        }
        for (axis, a) in self.axes.iter().enumerate() {
            for (what, (lo, hi), fits) in [
                (
                    "voltage",
                    a.volt_limits_v,
                    codec::volts_to_counts as fn(f64) -> Option<i32>,
                ),
                ("tilt", a.tilt_limits_rad, codec::tilt_to_counts),
            ] {
                if !(lo <= hi && fits(lo).is_some() && fits(hi).is_some()) {
                    return Err(DacConfigError::Limits { axis, what, lo, hi });
                }
            }
            let g = a.nominal_rad_per_v;
            if !(g.is_finite() && g != 0.0 && a.zero_v.is_finite()) {
                return Err(DacConfigError::Gain { axis, gain: g });
            }
        }
        Ok(())
    }
}

/// Watchdog settings (PROTOCOL.md §5.2 SET_WATCHDOG).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct WatchdogSettings {
    timeout_ms: u16,
    hold_ms: u16,
    ramp_mv_per_s: u16,
}

const WATCHDOG_DEFAULTS: WatchdogSettings = WatchdogSettings {
    timeout_ms: 20,
    hold_ms: 100,
    ramp_mv_per_s: 10_000,
};

/// Samples between an output and the first sensor reading that shows it (the
/// plant holds the output over one period and samples at its end).
const PLANT_DELAY_SAMPLES: usize = 1;

/// A virtual piezo DAC board.
#[derive(Debug, Clone)]
pub struct VirtualDacBoard {
    config: DacBoardConfig,
    dt_s: f64,
    state: u8,
    servo: [bool; 4],
    target_rad: [f64; 4],
    voltage_cmd_v: [f64; 4],
    out_v: [f64; 4],
    integ_v: [f64; 4],
    shaper: [BoxFilter; 4],
    sensor_filter: [BoxFilter; 4],
    reference_model: [BoxFilter; 4],
    reference_delay: [[f64; PLANT_DELAY_SAMPLES]; 4],
    measured_rad: [f64; 4],
    measured_v: [f64; 4],
    on_target: [bool; 4],
    safe_v: [f64; 4],
    watchdog: WatchdogSettings,
    wd_deadline: Option<Duration>,
    hold_until: Option<Duration>,
    last_index: Option<u64>,
    latched: u16,
    clamped: u8,
    last_mismatch: u8,
    trips: u16,
    readback_every: u16,
    applied: u64,
    heartbeat: HeartbeatClock,
    link: Injector,
    rx_malformed: u64,
    ignored_setpoints: u64,
}

fn clamp(x: f64, (lo, hi): (f64, f64)) -> (f64, bool) {
    let c = x.clamp(lo, hi);
    (c, c != x)
}

impl VirtualDacBoard {
    /// A board that boots at virtual time `now`.
    pub fn new(config: DacBoardConfig, now: Duration) -> Result<VirtualDacBoard, DacConfigError> {
        config.validate()?;
        Ok(Self::powered_on(config, now))
    }

    /// The board as it comes out of a power cycle at `now`: SAFE, the defaults,
    /// nothing counted.
    fn powered_on(config: DacBoardConfig, now: Duration) -> VirtualDacBoard {
        let axes = config.axes;
        let safe_v = std::array::from_fn(|n| clamp(0.0, axes[n].volt_limits_v).0);
        VirtualDacBoard {
            config,
            dt_s: 1.0 / config.sample_rate_hz,
            state: state::SAFE,
            servo: [false; 4],
            target_rad: [0.0; 4],
            voltage_cmd_v: safe_v,
            out_v: safe_v,
            integ_v: [0.0; 4],
            shaper: std::array::from_fn(|n| {
                BoxFilter::new(config.axes[n].resonance_hz, config.sample_rate_hz)
            }),
            sensor_filter: std::array::from_fn(|n| {
                BoxFilter::new(config.axes[n].resonance_hz, config.sample_rate_hz)
            }),
            reference_model: std::array::from_fn(|n| {
                BoxFilter::new(config.axes[n].resonance_hz, config.sample_rate_hz)
            }),
            reference_delay: [[0.0; PLANT_DELAY_SAMPLES]; 4],
            measured_rad: [0.0; 4],
            measured_v: safe_v,
            on_target: [false; 4],
            safe_v,
            watchdog: WATCHDOG_DEFAULTS,
            wd_deadline: None,
            hold_until: None,
            last_index: None,
            latched: 0,
            clamped: 0,
            last_mismatch: 0,
            trips: 0,
            readback_every: 0,
            applied: 0,
            heartbeat: HeartbeatClock::boot(now),
            link: Injector::new(config.faults),
            rx_malformed: 0,
            ignored_setpoints: 0,
        }
    }

    /// Reset as a power cycle would: SAFE, defaults (watchdog 20 ms / 100 ms /
    /// 10 V/s, safe voltages 0 V clamped to the limits, readback off), boot-up
    /// heartbeat due at `now`. Injected faults stay.
    pub fn reset(&mut self, now: Duration) {
        let fresh = Self::powered_on(self.config, now);
        let old = std::mem::replace(self, fresh);
        // What a power cycle does not clear: the mirrors' last measured tilts (the
        // sensors read the mechanics), the link's fault injector with its counts,
        // and what the board has counted of host frames it dropped.
        self.measured_rad = old.measured_rad;
        self.link = old.link;
        self.rx_malformed = old.rx_malformed;
        self.ignored_setpoints = old.ignored_setpoints;
    }

    /// Node id.
    pub fn node(&self) -> NodeId {
        self.config.node
    }

    /// Board state (PROTOCOL.md §5.1).
    pub fn state(&self) -> u8 {
        self.state
    }

    /// The output voltages held now, V.
    pub fn outputs_v(&self) -> [f64; 4] {
        self.out_v
    }

    /// The configuration.
    pub fn config(&self) -> &DacBoardConfig {
        &self.config
    }

    /// Watchdog trips since reset.
    pub fn watchdog_trips(&self) -> u16 {
        self.trips
    }

    /// Host frames addressed to the board that it dropped as malformed.
    pub fn rx_malformed(&self) -> u64 {
        self.rx_malformed
    }

    /// Well-formed setpoints ignored because the board was not OPERATIONAL.
    pub fn ignored_setpoints(&self) -> u64 {
        self.ignored_setpoints
    }

    /// What the fault injection did so far.
    pub fn injected(&self) -> InjectedCounts {
        self.link.counts()
    }

    /// Replace the wire faults on readback frames (run time).
    pub fn set_faults(&mut self, faults: FrameFaults) {
        self.config.faults = faults;
        self.link.set_plan(faults);
    }

    /// Lose the next `n` readback frames on the wire.
    pub fn drop_next_frames(&mut self, n: u32) {
        self.link.drop_next(n);
    }

    /// Deliver each of the next `n` readback frames twice.
    pub fn duplicate_next_frames(&mut self, n: u32) {
        self.link.duplicate_next(n);
    }

    /// Follow each of the next `n` readback frames with a garbage frame.
    pub fn garbage_next_frames(&mut self, n: u32) {
        self.link.garbage_next(n);
    }

    /// Stop (or resume) answering anything.
    pub fn set_silent(&mut self, silent: bool) {
        self.link.set_silent(silent);
    }

    /// Enter FAULT: outputs at the safe voltages, servos off, EMCY
    /// HARDWARE_FAULT; only `reset` leaves it.
    pub fn inject_hardware_fault(&mut self, code: u32) -> Vec<CanFrame> {
        self.state = state::FAULT;
        self.servo = [false; 4];
        self.wd_deadline = None;
        self.hold_until = None;
        let mut out = Vec::new();
        self.emcy(emcy::HARDWARE_FAULT, code, &mut out);
        out
    }

    /// Status flags (PROTOCOL.md §5.3).
    pub fn flags(&self) -> u16 {
        let mut f = self.latched | (u16::from(self.clamped) * flags::CLAMPED0);
        for n in 0..4 {
            if self.servo[n] {
                f |= flags::SERVO0 << n;
                if self.on_target[n] {
                    f |= flags::ON_TARGET0 << n;
                }
            }
        }
        if self.state == state::FAULT {
            f |= flags::FAULT;
        }
        f
    }

    fn emcy(&mut self, code: u16, info: u32, out: &mut Vec<CanFrame>) {
        let e = Emergency {
            code,
            flags: self.flags(),
            info,
        };
        self.link.control(e.encode(self.config.node), out);
    }

    fn feed_forward_v(&self, n: usize, target_rad: f64) -> f64 {
        let a = &self.config.axes[n];
        a.zero_v + target_rad / a.nominal_rad_per_v
    }

    /// Start an axis's loop filters at rest on `target_rad` (bumpless).
    fn fill_filters(&mut self, n: usize, target_rad: f64) {
        self.shaper[n].fill(target_rad);
        self.reference_model[n].fill(target_rad);
        self.reference_delay[n] = [target_rad; PLANT_DELAY_SAMPLES];
        self.sensor_filter[n].fill(self.measured_rad[n]);
    }

    fn clamp_target(&self, n: usize, tilt_rad: f64) -> (f64, bool) {
        clamp(tilt_rad, self.config.axes[n].tilt_limits_rad)
    }

    fn clamp_volts(&self, n: usize, v: f64) -> (f64, bool) {
        clamp(v, self.config.axes[n].volt_limits_v)
    }

    fn set_clamped(&mut self, n: usize, clamped: bool, out: &mut Vec<CanFrame>) {
        let bit = 1u8 << n;
        let was = self.clamped;
        if clamped {
            self.clamped |= bit;
        } else {
            self.clamped &= !bit;
        }
        if self.clamped & !was != 0 {
            self.emcy(emcy::SETPOINT_CLAMPED, u32::from(self.clamped), out);
        }
    }

    /// Hand the board a frame from the bus; returns its replies.
    pub fn receive(&mut self, frame: &CanFrame, now: Duration) -> Vec<CanFrame> {
        let mut out = Vec::new();
        let node = self.config.node;
        let ours =
            frame.id() == node.cob_id(REQUEST_BASE) || frame.id() == node.cob_id(SETPOINT_BASE);
        if !ours || !self.link.accepts_rx() {
            return out;
        }
        self.check_watchdog(now, &mut out);
        match codec::decode(frame) {
            Ok(DacMessage::Request(_, req)) => {
                let outcome = self.command(&req, &mut out);
                let resp = Response {
                    command: req.command,
                    token: req.token,
                    outcome,
                };
                let mut all = Vec::with_capacity(out.len() + 1);
                self.link.control(resp.encode(node), &mut all);
                all.append(&mut out);
                return all;
            }
            Ok(DacMessage::Setpoints(_, sp)) => self.on_setpoints(&sp, now, &mut out),
            Ok(_) => {}
            Err(_) => self.rx_malformed += 1,
        }
        out
    }

    fn on_setpoints(&mut self, sp: &Setpoints, now: Duration, out: &mut Vec<CanFrame>) {
        if self.state != state::OPERATIONAL {
            self.ignored_setpoints += 1;
            return;
        }
        if let Some(last) = self.last_index
            && sp.sample_index <= last
        {
            self.latched |= flags::STALE_SETPOINT;
            self.emcy(emcy::STALE_SETPOINT, sp.sample_index as u32, out);
            return;
        }
        self.last_index = Some(sp.sample_index);
        self.wd_deadline = Some(now + Duration::from_millis(u64::from(self.watchdog.timeout_ms)));
        let mut mismatch = 0u8;
        for n in 0..4 {
            let tilt = sp.tilt_mask & (1 << n) != 0;
            if tilt != self.servo[n] {
                mismatch |= 1 << n;
                continue;
            }
            let clamped = if tilt {
                let (t, c) = self.clamp_target(n, counts_to_tilt_rad(sp.values[n]));
                self.target_rad[n] = t;
                c
            } else {
                let (v, c) = self.clamp_volts(n, counts_to_volts(sp.values[n]));
                self.voltage_cmd_v[n] = v;
                c
            };
            self.set_clamped(n, clamped, out);
        }
        if mismatch != 0 {
            self.latched |= flags::UNIT_MISMATCH;
            if mismatch & !self.last_mismatch != 0 {
                self.emcy(emcy::UNIT_MISMATCH, u32::from(mismatch), out);
            }
        }
        self.last_mismatch = mismatch;
        self.applied += 1;
        let every = u64::from(self.readback_every);
        if every != 0 && self.applied.is_multiple_of(every) {
            let rb = Readback {
                sample_index: sp.sample_index,
                state: self.state,
                clamped: self.clamped,
                tilt: self
                    .measured_rad
                    .map(|t| codec::tilt_to_counts(t).unwrap_or(0)),
                volts: self
                    .measured_v
                    .map(|v| codec::volts_to_counts(v).unwrap_or(0)),
            };
            // Garbage on the readback id: 24 bytes, 32 required.
            let garbage = CanFrame::fd(node_stream_id(self.config.node), &[0; 24], true).ok();
            self.link.data(rb.encode(self.config.node), garbage, out);
        }
    }

    fn check_watchdog(&mut self, now: Duration, out: &mut Vec<CanFrame>) {
        if self.state == state::OPERATIONAL
            && let Some(deadline) = self.wd_deadline
            && now >= deadline
        {
            self.emcy(
                emcy::WATCHDOG_TRIP,
                self.last_index.unwrap_or(0) as u32,
                out,
            );
            self.trips = self.trips.saturating_add(1);
            self.latched |= flags::WATCHDOG_TRIPPED;
            self.servos_off();
            self.state = state::WD_HOLD;
            self.wd_deadline = None;
            self.hold_until =
                Some(deadline + Duration::from_millis(u64::from(self.watchdog.hold_ms)));
        }
        if self.state == state::WD_HOLD
            && let Some(until) = self.hold_until
            && now >= until
        {
            self.state = state::WD_RAMP;
            self.hold_until = None;
        }
    }

    fn servos_off(&mut self) {
        self.servo = [false; 4];
        self.voltage_cmd_v = self.out_v;
    }

    fn axis(a: &[u8; 6]) -> Result<usize, DeviceErrorCode> {
        if a[0] <= 3 {
            Ok(usize::from(a[0]))
        } else {
            Err(DeviceErrorCode::BadAxis)
        }
    }

    fn command(
        &mut self,
        req: &Request,
        out: &mut Vec<CanFrame>,
    ) -> Result<[u8; 6], DeviceErrorCode> {
        use DeviceErrorCode::{BadArgument, UnknownCommand, WrongState};
        let a = &req.args;
        let slow_path_ok = matches!(self.state, state::SAFE | state::OPERATIONAL);
        let fault = self.state == state::FAULT;
        match req.command {
            cmd::IDENTIFY => match a[0] {
                0 => {
                    let (ma, mi, pa) = self.config.firmware;
                    Ok([PRODUCT_DAC, self.config.hw_rev, ma, mi, pa, 0])
                }
                1 => {
                    let s = self.config.serial.to_le_bytes();
                    Ok([s[0], s[1], s[2], s[3], 0, 0])
                }
                _ => Err(BadArgument),
            },
            cmd::STATUS => {
                let f = self.flags().to_le_bytes();
                let t = self.trips.to_le_bytes();
                Ok([self.state, 0, f[0], f[1], t[0], t[1]])
            }
            cmd::READ => {
                let n = Self::axis(a)?;
                let t = codec::tilt_to_counts(self.measured_rad[n]).unwrap_or(0);
                let v = codec::volts_to_counts(self.measured_v[n]).unwrap_or(0);
                Ok(i24_pair(t, v))
            }
            cmd::GET_LIMITS => {
                let n = Self::axis(a)?;
                let ax = self.config.axes[n];
                let (lo, hi) = match a[1] {
                    0 => (
                        codec::tilt_to_counts(ax.tilt_limits_rad.0),
                        codec::tilt_to_counts(ax.tilt_limits_rad.1),
                    ),
                    1 => (
                        codec::volts_to_counts(ax.volt_limits_v.0),
                        codec::volts_to_counts(ax.volt_limits_v.1),
                    ),
                    _ => return Err(BadArgument),
                };
                match (lo, hi) {
                    (Some(lo), Some(hi)) => Ok(i24_pair(lo, hi)),
                    _ => Err(DeviceErrorCode::InternalFault),
                }
            }
            cmd::SET_SERVO
            | cmd::SET_TARGET
            | cmd::SET_VOLTAGE
            | cmd::SET_WATCHDOG
            | cmd::SET_SAFE
            | cmd::ARM
            | cmd::DISARM
            | cmd::SET_READBACK
                if fault =>
            {
                Err(WrongState)
            }
            cmd::SET_SERVO => {
                let n = Self::axis(a)?;
                let on = match a[1] {
                    0 => false,
                    1 => true,
                    _ => return Err(BadArgument),
                };
                if !slow_path_ok {
                    return Err(WrongState);
                }
                if on && !self.servo[n] {
                    let (t, _) = self.clamp_target(n, self.measured_rad[n]);
                    self.target_rad[n] = t;
                    self.fill_filters(n, t);
                    self.integ_v[n] = self.out_v[n] - self.feed_forward_v(n, t);
                } else if !on && self.servo[n] {
                    self.voltage_cmd_v[n] = self.out_v[n];
                }
                self.servo[n] = on;
                Ok([0; 6])
            }
            cmd::SET_TARGET => {
                let n = Self::axis(a)?;
                if !slow_path_ok || !self.servo[n] {
                    return Err(WrongState);
                }
                let (t, c) = self.clamp_target(n, counts_to_tilt_rad(get_i24(a, 1)));
                self.target_rad[n] = t;
                self.set_clamped(n, c, out);
                Ok([0; 6])
            }
            cmd::SET_VOLTAGE => {
                let n = Self::axis(a)?;
                if !slow_path_ok || self.servo[n] {
                    return Err(WrongState);
                }
                let (v, c) = self.clamp_volts(n, counts_to_volts(get_i24(a, 1)));
                self.voltage_cmd_v[n] = v;
                self.set_clamped(n, c, out);
                Ok([0; 6])
            }
            cmd::SET_WATCHDOG => {
                let w = WatchdogSettings {
                    timeout_ms: get_u16(a, 0),
                    hold_ms: get_u16(a, 2),
                    ramp_mv_per_s: get_u16(a, 4),
                };
                if w.timeout_ms == 0 || w.ramp_mv_per_s == 0 {
                    return Err(BadArgument);
                }
                self.watchdog = w;
                Ok([0; 6])
            }
            cmd::SET_SAFE => {
                let n = Self::axis(a)?;
                let v = counts_to_volts(get_i24(a, 1));
                if clamp(v, self.config.axes[n].volt_limits_v).1 {
                    return Err(BadArgument);
                }
                self.safe_v[n] = v;
                if self.state == state::SAFE && !self.servo[n] {
                    self.voltage_cmd_v[n] = v;
                }
                Ok([0; 6])
            }
            cmd::ARM => {
                if !slow_path_ok {
                    return Err(WrongState);
                }
                if self.state == state::SAFE {
                    for n in 0..4 {
                        if self.servo[n] {
                            self.fill_filters(n, self.target_rad[n]);
                            self.integ_v[n] =
                                self.out_v[n] - self.feed_forward_v(n, self.target_rad[n]);
                        }
                    }
                }
                self.state = state::OPERATIONAL;
                self.latched = 0;
                self.clamped = 0;
                self.last_mismatch = 0;
                self.last_index = None;
                self.wd_deadline = None;
                self.applied = 0;
                Ok([0; 6])
            }
            cmd::DISARM => {
                if matches!(self.state, state::OPERATIONAL | state::WD_HOLD) {
                    self.servos_off();
                    self.state = state::WD_RAMP;
                    self.wd_deadline = None;
                    self.hold_until = None;
                }
                Ok([0; 6])
            }
            cmd::SET_READBACK => {
                self.readback_every = get_u16(a, 0);
                Ok([0; 6])
            }
            _ => Err(UnknownCommand),
        }
    }

    /// Frames due at virtual time `now` (watchdog trip, heartbeat).
    pub fn poll(&mut self, now: Duration) -> Vec<CanFrame> {
        let mut out = Vec::new();
        if self.link.is_silent() {
            // Cut off from the bus, the board still runs its watchdog.
            let mut sink = Vec::new();
            self.check_watchdog(now, &mut sink);
        } else {
            self.check_watchdog(now, &mut out);
        }
        if let Some(boot) = self.heartbeat.take_due(now) {
            let hb = Heartbeat {
                state: if boot { state::BOOT_UP } else { self.state },
                flags_lo: self.flags() as u8,
                sample_index: self.last_index.unwrap_or(0),
            };
            self.link.control(hb.encode(self.config.node), &mut out);
        }
        out
    }

    /// When `poll` next has something to do.
    pub fn next_deadline(&self) -> Option<Duration> {
        let mut t = self.heartbeat.next_due();
        if self.state == state::OPERATIONAL
            && let Some(d) = self.wd_deadline
        {
            t = t.min(d);
        }
        if self.state == state::WD_HOLD
            && let Some(h) = self.hold_until
        {
            t = t.min(h);
        }
        Some(t)
    }

    /// The output voltages to hold over the coming plant period, V: always
    /// within the voltage limits; in WD_RAMP at most `ramp · dt` from the last.
    pub fn before_sample(&mut self) -> [f64; 4] {
        match self.state {
            state::OPERATIONAL => {
                for n in 0..4 {
                    if !self.servo[n] {
                        self.out_v[n] = self.voltage_cmd_v[n];
                    }
                }
            }
            state::WD_HOLD => {}
            state::WD_RAMP => {
                let step = f64::from(self.watchdog.ramp_mv_per_s) * 1e-3 * self.dt_s;
                let mut done = true;
                for n in 0..4 {
                    let d = self.safe_v[n] - self.out_v[n];
                    if d.abs() <= step {
                        self.out_v[n] = self.safe_v[n];
                    } else {
                        self.out_v[n] += step.copysign(d);
                        done = false;
                    }
                }
                if done {
                    self.state = state::SAFE;
                    self.voltage_cmd_v = self.safe_v;
                }
            }
            _ => self.out_v = self.safe_v,
        }
        for n in 0..4 {
            self.out_v[n] = self.clamp_volts(n, self.out_v[n]).0;
        }
        self.out_v
    }

    /// The plant's new sample: mirror tilts (the position sensors) and the
    /// voltages its amplifiers applied (the monitors); runs the servo loops.
    pub fn after_sample(&mut self, tilts_rad: [f64; 4], applied_v: [f64; 4]) {
        self.measured_rad = tilts_rad;
        self.measured_v = applied_v;
        let g = self.config.servo;
        for (n, &tilt_rad) in tilts_rad.iter().enumerate() {
            let e = self.target_rad[n] - tilt_rad;
            self.on_target[n] = e.abs() <= g.settle_band_rad;
            if self.state != state::OPERATIONAL || !self.servo[n] {
                continue;
            }
            let gain = self.config.axes[n].nominal_rad_per_v;
            let reference = self.shaper[n].step(self.target_rad[n]);
            // Compare like with like: the reference as the filtered sensor will
            // see it (the output's one-sample hold, then the same filter).
            let d = &mut self.reference_delay[n];
            let delayed = d[PLANT_DELAY_SAMPLES - 1];
            d.rotate_right(1);
            d[0] = reference;
            let expected = self.reference_model[n].step(delayed);
            let e = expected - self.sensor_filter[n].step(tilt_rad);
            let step = g.ki_per_s * self.dt_s * e / gain;
            let integ = self.integ_v[n] + step;
            let v = self.feed_forward_v(n, reference) + integ + g.kp * e / gain;
            let (vc, clamped) = self.clamp_volts(n, v);
            // Anti-windup: the integrator only moves while the output is free.
            if !clamped {
                self.integ_v[n] = integ;
            }
            self.out_v[n] = vc;
        }
    }
}

/// Moving average over whole resonance periods: an FIR with its zeros on the
/// resonance and its harmonics. Shapes the target (no excitation) and filters
/// the sensor in the loop (a notch at the cost of half a period of delay).
#[derive(Debug, Clone)]
struct BoxFilter {
    history: std::collections::VecDeque<f64>,
    len: usize,
    sum: f64,
}

impl BoxFilter {
    fn new(resonance_hz: f64, rate_hz: f64) -> BoxFilter {
        // The shortest whole number of resonance periods that is (nearly) a
        // whole number of samples, so the zero sits on the resonance.
        let period = rate_hz / resonance_hz;
        let n = if period.is_finite() && period >= 1.0 {
            (1..=4)
                .map(|k| k as f64 * period)
                .find(|l| (l - l.round()).abs() <= 0.1)
                .unwrap_or(period)
                .round()
                .min(1000.0) as usize
        } else {
            1
        };
        BoxFilter {
            history: std::collections::VecDeque::from(vec![0.0; n]),
            len: n,
            sum: 0.0,
        }
    }

    fn fill(&mut self, x: f64) {
        self.history.iter_mut().for_each(|h| *h = x);
        self.sum = x * self.len as f64;
    }

    fn step(&mut self, x: f64) -> f64 {
        self.history.push_back(x);
        self.sum += x - self.history.pop_front().unwrap_or(0.0);
        // Recompute now and then so rounding never accumulates.
        if self.history.back() == self.history.front() {
            self.sum = self.history.iter().sum();
        }
        self.sum / self.len as f64
    }
}

fn node_stream_id(node: NodeId) -> CanId {
    node.cob_id(STREAM_BASE)
}

fn i24_pair(a: i32, b: i32) -> [u8; 6] {
    let (x, y) = (a.to_le_bytes(), b.to_le_bytes());
    [x[0], x[1], x[2], y[0], y[1], y[2]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::Bench;
    use crate::plant::Plant;

    /// The default servo on the paper's bench: a 100 µrad step on every axis
    /// settles in a few milliseconds (plant driven directly, no jitter).
    #[test]
    fn servo_converges_in_a_few_ms() {
        let mut bench = Bench::virgo_lab();
        bench.plant.as_mut().unwrap().jitter.silence();
        let mut plant = Plant::new(&bench, 1).unwrap();
        let mut dac =
            VirtualDacBoard::new(DacBoardConfig::for_plant(plant.config()), Duration::ZERO)
                .unwrap();
        let step = |dac: &mut VirtualDacBoard, plant: &mut Plant| {
            let v = dac.before_sample();
            let s = *plant.step(v);
            let applied = plant.piezos().applied_volts();
            dac.after_sample(s.mirror_tilt_rad, applied);
            s
        };
        for _ in 0..10 {
            step(&mut dac, &mut plant);
        }
        let mut t = Duration::ZERO;
        let mut send = |dac: &mut VirtualDacBoard, c: u8, args: [u8; 6]| {
            t += Duration::from_micros(1);
            let f = Request {
                command: c,
                token: 0,
                args,
            }
            .encode(NodeId::DAC);
            let r = dac.receive(&f, t);
            assert_eq!(r.len(), 1);
            assert_eq!(r[0].data()[0], c, "{c:#x} refused: {}", r[0]);
        };
        for n in 0..4u8 {
            send(&mut dac, cmd::SET_SERVO, [n, 1, 0, 0, 0, 0]);
        }
        send(&mut dac, cmd::ARM, [0; 6]);
        for n in 0..4u8 {
            send(&mut dac, cmd::SET_TARGET, [n, 0, 0, 0, 0, 0]);
        }
        for _ in 0..2000 {
            step(&mut dac, &mut plant);
        }
        let target = 100_000i32; // 100 µrad
        for n in 0..4u8 {
            let b = target.to_le_bytes();
            send(&mut dac, cmd::SET_TARGET, [n, b[0], b[1], b[2], 0, 0]);
        }
        // Last sample outside each band: a band is "reached" after it.
        let (mut last_out_1u, mut last_out_100n) = (0, 0);
        for k in 1..=400 {
            let s = step(&mut dac, &mut plant);
            let worst = s
                .mirror_tilt_rad
                .iter()
                .map(|t| (t - 1e-4).abs())
                .fold(0.0, f64::max);
            if worst > 1e-6 {
                last_out_1u = k;
            }
            if worst > 1e-7 {
                last_out_100n = k;
            }
        }
        // Within 1 % of the step after 6 ms (the 2.5 ms shaped ramp included),
        // within 0.1 µrad after 20 ms.
        assert!(
            last_out_1u < 60,
            "1 µrad band only after {last_out_1u} samples"
        );
        assert!(
            last_out_100n < 200,
            "0.1 µrad band only after {last_out_100n} samples"
        );
        assert_eq!(dac.state(), state::OPERATIONAL);
    }
}
