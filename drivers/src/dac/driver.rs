//! The async piezo DAC driver: [`TipTilt`] per mirror plus the fast setpoint
//! path of the 10 kHz loop.
//!
//! Safety rules kept here (the board keeps its own, PROTOCOL.md §5):
//! - every value is checked against the *configured* limits before anything is
//!   sent; outside them the call fails with `OutOfRange` (clamping is the
//!   servo's and the board's job, never silent here);
//! - setpoint indices must increase;
//! - the driver never ARMs by itself: after a reset or a watchdog trip the
//!   board stays SAFE until the caller arms it again. Servo states are reset to
//!   off when the board reports a reset or a trip.

use std::collections::VecDeque;

use super::codec::{
    self, Arm, DacAxis, DacMessage, DacStatus, Disarm, GetLimits, LimitKind, Mirror, Read,
    Readback, SetReadback, SetSafe, SetServo, SetTarget, SetVoltage, SetWatchdog, Setpoints,
    Status, flags,
};
use crate::can::CanBus;
use crate::can::link::{LinkConfig, NodeClient, NodeError, Notice, Presence};
use crate::can::node::{Emergency, NodeId, PRODUCT_DAC, emcy};
use crate::device::{Axis, Identity, TipTilt};
use crate::stats::LinkStats;

/// Emergencies kept for [`DacDriver::take_emergencies`].
pub const EMERGENCY_LOG_LEN: usize = 64;

/// Host-side limits and timing of the DAC driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DacConfig {
    /// Request timeout and heartbeat supervision.
    pub link: LinkConfig,
    /// Allowed tilt per axis `(min_rad, max_rad)`, for servo-on axes.
    pub tilt_limits_rad: [(f64, f64); 4],
    /// Allowed voltage per axis `(min_v, max_v)`, for servo-off axes.
    pub volt_limits_v: [(f64, f64); 4],
}

impl Default for DacConfig {
    /// ±1 mrad and 0…100 V on every axis (tighten them for the real mirrors).
    fn default() -> Self {
        DacConfig {
            link: LinkConfig::default(),
            tilt_limits_rad: [(-1e-3, 1e-3); 4],
            volt_limits_v: [(0.0, 100.0); 4],
        }
    }
}

/// Readback in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadbackSi {
    /// Index of the last applied setpoint.
    pub sample_index: u64,
    /// Board state.
    pub state: u8,
    /// Bits 0..=3: axis clamped by the board.
    pub clamped: u8,
    /// Sensor tilt per axis, radians.
    pub tilt_rad: [f64; 4],
    /// Piezo voltage per axis, volts.
    pub volts: [f64; 4],
}

/// Watchdog settings (PROTOCOL.md §5.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    /// Setpoint timeout, seconds (1 ms … 65.535 s).
    pub timeout_s: f64,
    /// Hold before the ramp, seconds (0 … 65.535 s).
    pub hold_s: f64,
    /// Ramp rate to the safe voltage, V/s (0.001 … 65.535).
    pub ramp_v_per_s: f64,
}

/// Driver of the piezo DAC board.
#[derive(Debug)]
pub struct DacDriver<B> {
    client: NodeClient<B>,
    config: DacConfig,
    servo: [bool; 4],
    last_index: Option<u64>,
    readback: Option<ReadbackSi>,
    readbacks: VecDeque<ReadbackSi>,
    emergencies: VecDeque<Emergency>,
    trips: u64,
}

/// Readback frames kept for [`DacDriver::next_readback`]; older ones are
/// dropped (and counted in `rx_dropped`) beyond it.
pub const READBACK_QUEUE_LEN: usize = 4096;

fn check(
    what: &str,
    axis: DacAxis,
    x: f64,
    (lo, hi): (f64, f64),
    unit: &str,
) -> Result<(), NodeError> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(())
    } else {
        Err(NodeError::OutOfRange(format!(
            "DAC axis {}: {what} {x} {unit} outside the configured limits [{lo}, {hi}] {unit}",
            axis.index()
        )))
    }
}

fn ms(x_s: f64, min: u16, what: &str) -> Result<u16, NodeError> {
    let v = (x_s * 1000.0).round();
    if v.is_finite() && v >= f64::from(min) && v <= f64::from(u16::MAX) {
        Ok(v as u16)
    } else {
        Err(NodeError::OutOfRange(format!(
            "watchdog {what} {x_s} is outside {} … 65.535",
            f64::from(min) / 1000.0
        )))
    }
}

impl<B: CanBus> DacDriver<B> {
    /// Drive the DAC board `node` over `bus` (opened with FD).
    pub fn new(bus: B, node: NodeId, config: DacConfig) -> Result<DacDriver<B>, NodeError> {
        for (i, (lo, hi)) in config
            .tilt_limits_rad
            .iter()
            .chain(&config.volt_limits_v)
            .enumerate()
        {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(NodeError::InvalidInput(format!(
                    "DAC limits entry {i}: [{lo}, {hi}] is not a finite interval"
                )));
            }
        }
        Ok(DacDriver {
            client: NodeClient::new(bus, node, config.link)?,
            config,
            servo: [false; 4],
            last_index: None,
            readback: None,
            readbacks: VecDeque::new(),
            emergencies: VecDeque::new(),
            trips: 0,
        })
    }

    /// Link counters.
    pub fn stats(&self) -> LinkStats {
        self.client.link().stats
    }

    /// Whether the board's heartbeats arrive.
    pub fn presence(&self) -> Presence {
        self.client.link().presence()
    }

    /// Servo state per axis, as last set (reset on board reset or watchdog trip).
    pub fn servo(&self) -> [bool; 4] {
        self.servo
    }

    /// Watchdog trips reported by the board since this driver started.
    pub fn watchdog_trips(&self) -> u64 {
        self.trips
    }

    /// The latest readback frame received.
    pub fn readback(&self) -> Option<ReadbackSi> {
        self.readback
    }

    /// Emergencies received since the last call, oldest first.
    pub fn take_emergencies(&mut self) -> Vec<Emergency> {
        self.emergencies.drain(..).collect()
    }

    /// A per-mirror view implementing [`TipTilt`].
    pub fn mirror(&mut self, mirror: Mirror) -> DacMirror<'_, B> {
        DacMirror {
            driver: self,
            mirror,
        }
    }

    fn absorb(&mut self) {
        self.absorb_notices();
        while let Some(f) = self.client.take_kept() {
            self.take_frame(&f);
        }
    }

    /// Decode a kept board frame; a readback becomes the latest one.
    fn take_frame(&mut self, f: &crate::can::CanFrame) -> Option<ReadbackSi> {
        match codec::decode(f) {
            Ok(DacMessage::Readback(_, r)) => {
                let s = si(&r);
                self.readback = Some(s);
                if self.readbacks.len() >= READBACK_QUEUE_LEN {
                    self.readbacks.pop_front();
                    self.client.link_mut().stats.rx_dropped += 1;
                }
                self.readbacks.push_back(s);
                return Some(s);
            }
            Ok(_) => self.client.link_mut().stats.protocol_errors += 1,
            Err(_) => self.client.link_mut().stats.malformed += 1,
        }
        None
    }

    /// The next readback frame, oldest first (SET_READBACK enables them; the
    /// board sends one per `every` applied setpoints, whoever sends them;
    /// readbacks that arrive during other calls are queued for this one),
    /// handling heartbeats and emergencies meanwhile. Fails with
    /// `Disconnected` when the board's heartbeats stop. Cancel-safe: a frame
    /// received before the future is dropped stays queued for the next call.
    pub async fn next_readback(&mut self) -> Result<ReadbackSi, NodeError> {
        loop {
            self.absorb_notices();
            if let Some(r) = self.readbacks.pop_front() {
                return Ok(r);
            }
            if let Some(f) = self.client.next_frame().await? {
                self.take_frame(&f);
            }
        }
    }

    fn absorb_notices(&mut self) {
        while let Some(n) = self.client.take_notice() {
            match n {
                Notice::BootUp | Notice::Back { .. } => {
                    // The board may have reset: its servos are off, it is SAFE.
                    self.servo = [false; 4];
                    self.last_index = None;
                }
                Notice::Lost => {}
                Notice::Emergency(e) => {
                    if e.code == emcy::WATCHDOG_TRIP {
                        self.trips += 1;
                        self.servo = [false; 4];
                    }
                    if self.emergencies.len() >= EMERGENCY_LOG_LEN {
                        self.emergencies.pop_front();
                    }
                    self.emergencies.push_back(e);
                }
            }
        }
    }

    /// Process what the board sent so far (heartbeats, readback, emergencies).
    pub async fn poll(&mut self) -> Result<(), NodeError> {
        let r = self.client.drain_ready().await;
        self.absorb();
        r
    }

    /// The fast loop path: one setpoint per axis for tick `sample_index`, in
    /// radians for servo-on axes and volts for servo-off axes. Checked against
    /// the configured limits (`OutOfRange`, nothing sent) and sent without
    /// waiting for an answer.
    pub async fn write_setpoints(
        &mut self,
        values: [f64; 4],
        sample_index: u64,
    ) -> Result<(), NodeError> {
        self.poll().await?;
        if self.presence() == Presence::Lost {
            return Err(NodeError::Disconnected {
                node: self.client.link().node().get(),
                detail: "no heartbeat from the DAC board; setpoint not sent".into(),
            });
        }
        if let Some(last) = self.last_index
            && sample_index <= last
        {
            return Err(NodeError::InvalidInput(format!(
                "setpoint index {sample_index} does not increase (last sent {last})"
            )));
        }
        let mut counts = [0i32; 4];
        let mut tilt_mask = 0u8;
        for axis in DacAxis::ALL {
            let n = axis.index();
            let x = values[n];
            counts[n] = if self.servo[n] {
                tilt_mask |= 1 << n;
                check("tilt", axis, x, self.config.tilt_limits_rad[n], "rad")?;
                codec::tilt_to_counts(x)
            } else {
                check("voltage", axis, x, self.config.volt_limits_v[n], "V")?;
                codec::volts_to_counts(x)
            }
            .ok_or_else(|| {
                NodeError::OutOfRange(format!("DAC axis {n}: {x} beyond the wire range"))
            })?;
        }
        let frame = Setpoints {
            sample_index,
            tilt_mask,
            values: counts,
        }
        .encode(self.client.link().node());
        self.client.send(&frame).await?;
        self.last_index = Some(sample_index);
        Ok(())
    }

    /// Index of the last setpoint sent since the last ARM, if any (the next
    /// one must be larger).
    pub fn last_setpoint_index(&self) -> Option<u64> {
        self.last_index
    }

    /// Board identity.
    pub async fn identify(&mut self) -> Result<Identity, NodeError> {
        self.client.identify(PRODUCT_DAC, "piezo-dac").await
    }

    /// Board status.
    pub async fn status(&mut self) -> Result<DacStatus, NodeError> {
        let s = self.client.call(&Status).await;
        self.absorb();
        s
    }

    /// Leave SAFE and follow setpoints.
    pub async fn arm(&mut self) -> Result<(), NodeError> {
        self.poll().await?;
        self.client.call(&Arm).await?;
        self.last_index = None;
        self.absorb();
        Ok(())
    }

    /// Ramp to the safe voltages now.
    pub async fn disarm(&mut self) -> Result<(), NodeError> {
        self.client.call(&Disarm).await?;
        self.servo = [false; 4];
        Ok(())
    }

    /// Configure the watchdog.
    pub async fn set_watchdog(&mut self, w: Watchdog) -> Result<(), NodeError> {
        let cmd = SetWatchdog {
            timeout_ms: ms(w.timeout_s, 1, "timeout (s)")?,
            hold_ms: ms(w.hold_s, 0, "hold (s)")?,
            ramp_mv_per_s: ms(w.ramp_v_per_s, 1, "ramp (V/s)")?,
        };
        self.client.call(&cmd).await
    }

    /// Safe voltage of an axis (within the configured voltage limits).
    pub async fn set_safe_voltage(&mut self, axis: DacAxis, volts: f64) -> Result<(), NodeError> {
        check(
            "safe voltage",
            axis,
            volts,
            self.config.volt_limits_v[axis.index()],
            "V",
        )?;
        let volts = codec::volts_to_counts(volts).unwrap_or(0);
        self.client.call(&SetSafe { axis, volts }).await
    }

    /// Readback frame period in setpoints (0 = off).
    pub async fn set_readback(&mut self, every: u16) -> Result<(), NodeError> {
        self.client.call(&SetReadback { every }).await
    }

    /// Closed-loop servo of one axis.
    pub async fn set_servo_axis(&mut self, axis: DacAxis, on: bool) -> Result<(), NodeError> {
        // A reset reported before this request (a boot-up heartbeat already
        // waiting) must not undo the servo state set now.
        self.poll().await?;
        self.client.call(&SetServo { axis, on }).await?;
        self.servo[axis.index()] = on;
        Ok(())
    }

    /// Slow-path closed-loop target of one axis, radians.
    pub async fn move_axis(&mut self, axis: DacAxis, tilt_rad: f64) -> Result<(), NodeError> {
        check(
            "tilt",
            axis,
            tilt_rad,
            self.config.tilt_limits_rad[axis.index()],
            "rad",
        )?;
        let tilt = codec::tilt_to_counts(tilt_rad).ok_or_else(|| {
            NodeError::OutOfRange(format!("tilt {tilt_rad} rad beyond the wire range"))
        })?;
        self.client.call(&SetTarget { axis, tilt }).await
    }

    /// Slow-path open-loop voltage of one axis, volts.
    pub async fn set_voltage_axis(&mut self, axis: DacAxis, volts: f64) -> Result<(), NodeError> {
        check(
            "voltage",
            axis,
            volts,
            self.config.volt_limits_v[axis.index()],
            "V",
        )?;
        let v = codec::volts_to_counts(volts)
            .ok_or_else(|| NodeError::OutOfRange(format!("{volts} V beyond the wire range")))?;
        self.client.call(&SetVoltage { axis, volts: v }).await
    }

    /// Measured tilt (rad) and voltage (V) of one axis.
    pub async fn read_axis(&mut self, axis: DacAxis) -> Result<(f64, f64), NodeError> {
        let (t, v) = self.client.call(&Read { axis }).await?;
        Ok((codec::counts_to_tilt_rad(t), codec::counts_to_volts(v)))
    }

    /// The board's tilt limits of one axis, radians.
    pub async fn board_tilt_limits(&mut self, axis: DacAxis) -> Result<(f64, f64), NodeError> {
        let (lo, hi) = self
            .client
            .call(&GetLimits {
                axis,
                kind: LimitKind::Tilt,
            })
            .await?;
        Ok((codec::counts_to_tilt_rad(lo), codec::counts_to_tilt_rad(hi)))
    }

    /// The board's voltage limits of one axis, volts.
    pub async fn board_volt_limits(&mut self, axis: DacAxis) -> Result<(f64, f64), NodeError> {
        let (lo, hi) = self
            .client
            .call(&GetLimits {
                axis,
                kind: LimitKind::Voltage,
            })
            .await?;
        Ok((codec::counts_to_volts(lo), codec::counts_to_volts(hi)))
    }

    /// The travel range of an axis: the board's limits narrowed by the configured ones.
    pub async fn range_axis(&mut self, axis: DacAxis) -> Result<(f64, f64), NodeError> {
        let (blo, bhi) = self.board_tilt_limits(axis).await?;
        let (clo, chi) = self.config.tilt_limits_rad[axis.index()];
        Ok((blo.max(clo), bhi.min(chi)))
    }

    /// Whether an axis is on target (STATUS flags).
    pub async fn on_target_axis(&mut self, axis: DacAxis) -> Result<bool, NodeError> {
        let s = self.status().await?;
        Ok(s.flags & (flags::ON_TARGET0 << axis.index()) != 0)
    }
}

fn si(r: &Readback) -> ReadbackSi {
    ReadbackSi {
        sample_index: r.sample_index,
        state: r.state,
        clamped: r.clamped,
        tilt_rad: r.tilt.map(codec::counts_to_tilt_rad),
        volts: r.volts.map(codec::counts_to_volts),
    }
}

/// One mirror of the DAC board, as a [`TipTilt`].
#[derive(Debug)]
pub struct DacMirror<'a, B> {
    driver: &'a mut DacDriver<B>,
    mirror: Mirror,
}

impl<B: CanBus> DacMirror<'_, B> {
    fn axis(&self, axis: Axis) -> DacAxis {
        DacAxis::of(self.mirror, axis)
    }
}

impl<B: CanBus> TipTilt for DacMirror<'_, B> {
    type Error = NodeError;

    async fn set_servo(&mut self, axis: Axis, on: bool) -> Result<(), NodeError> {
        let a = self.axis(axis);
        self.driver.set_servo_axis(a, on).await
    }

    async fn move_to(&mut self, axis: Axis, target_rad: f64) -> Result<(), NodeError> {
        let a = self.axis(axis);
        self.driver.move_axis(a, target_rad).await
    }

    async fn set_voltage(&mut self, axis: Axis, volts: f64) -> Result<(), NodeError> {
        let a = self.axis(axis);
        self.driver.set_voltage_axis(a, volts).await
    }

    async fn position(&mut self, axis: Axis) -> Result<f64, NodeError> {
        let a = self.axis(axis);
        Ok(self.driver.read_axis(a).await?.0)
    }

    async fn voltage(&mut self, axis: Axis) -> Result<f64, NodeError> {
        let a = self.axis(axis);
        Ok(self.driver.read_axis(a).await?.1)
    }

    async fn range(&mut self, axis: Axis) -> Result<(f64, f64), NodeError> {
        let a = self.axis(axis);
        self.driver.range_axis(a).await
    }

    async fn on_target(&mut self, axis: Axis) -> Result<bool, NodeError> {
        let a = self.axis(axis);
        self.driver.on_target_axis(a).await
    }
}
