//! Async SHOT driver: one stage axis as a [`TranslationStage`].
//!
//! Every request is one line out, one line back, within
//! [`ShotConfig::request_timeout`]. A move is `A:`/`M:` (target), `G:` (go),
//! then `!:` polled every [`ShotConfig::poll_interval`] until the controller
//! says ready, within [`ShotConfig::move_timeout`]; then `Q:` checks that the
//! axis did not stop on a limit sensor. A move that overruns its deadline is
//! stopped with `L:<axis>` before the timeout is reported, and so is a move
//! whose `!:` poll fails (timeout, garbage, lost link: the stop goes out over a
//! new link if need be), so a lost move never leaves the stage running.
//!
//! Positions are converted with [`ShotConfig::pulses_per_m`] and checked
//! against [`ShotConfig::travel_m`] and the controller model's pulse range
//! ([`ShotModel::max_pulses`]; a SHOT-702 takes ±268 435 455) before anything
//! is sent ([`ShotError::OutOfRange`], [`ShotError::PulseRange`], both kind
//! `OutOfRange`). `NG` replies become [`ShotError::Rejected`].
//!
//! [`ShotDriver::move_all_absolute`] and [`ShotDriver::move_all_relative`]
//! move every axis of the controller in one command (`A:W+P..+P..`, then
//! `G:`), each axis scaled and checked with its [`AxisScale`]
//! ([`ShotConfig::other_axes`] for the axes beside the stage's).
//!
//! The line: [`ShotDriver::open_serial`] opens the port with the model's
//! settings ([`ShotModel::line_settings`]: 38400 Bd with RTS/CTS for a
//! SHOT-702), so a configuration names the model, not a baud rate.
//! Link failures drop the stream; the next request reconnects through the
//! [`Connector`] (counted in [`LinkStats::reconnects`]); requests are not
//! retried automatically.

use std::time::Duration;

use tokio::time::Instant;

use crate::device::TranslationStage;
use crate::serial::line::{LineEvent, LineSplitter};
use crate::serial::link::{Link, LinkFailure};
use crate::serial::{Connector, SerialConnector};
use crate::shot::codec::{
    Ack, AxisSel, Home, Motion, MoveAbsolute, MoveRelative, QueryReady, QueryStatus, QueryVersion,
    SetSpeed, ShotCommand, Status, Stop,
};
use crate::shot::{MAX_LINE, ShotError, ShotModel};
use crate::stats::LinkStats;

/// The scale and travel of one controller axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    /// Controller axis, from 1.
    pub axis: u8,
    /// Pulses per metre of travel.
    pub pulses_per_m: f64,
    /// Allowed positions `(min_m, max_m)` relative to the origin.
    pub travel_m: (f64, f64),
}

/// One stage axis on a SHOT controller.
#[derive(Debug, Clone, PartialEq)]
pub struct ShotConfig {
    /// The controller model: line settings, axis count, pulse range.
    pub model: ShotModel,
    /// Controller axis, from 1.
    pub axis: u8,
    /// Pulses per metre of travel (e.g. 500 000 for 2 µm per pulse).
    pub pulses_per_m: f64,
    /// Allowed positions `(min_m, max_m)` relative to the origin.
    pub travel_m: (f64, f64),
    /// Deadline of one request/reply exchange.
    pub request_timeout: Duration,
    /// Deadline for a move or homing to finish.
    pub move_timeout: Duration,
    /// Pause between two `!:` polls while a move runs.
    pub poll_interval: Duration,
    /// The controller's other axes, for both-axis (`W`) moves; empty when
    /// only [`axis`](Self::axis) is driven.
    pub other_axes: Vec<AxisScale>,
}

impl ShotConfig {
    /// Axis 1 of a SHOT-702 with a 2 µm/pulse stage and 50 mm of travel.
    pub fn shot702_axis1() -> Self {
        Self {
            model: ShotModel::Shot702,
            ..Self::shot302_axis1()
        }
    }

    /// Axis 1 of a SHOT-302GS with a 2 µm/pulse stage and 50 mm of travel.
    pub fn shot302_axis1() -> Self {
        Self {
            model: ShotModel::Shot302Gs,
            axis: 1,
            pulses_per_m: 500_000.0,
            travel_m: (0.0, 0.05),
            request_timeout: Duration::from_secs(1),
            move_timeout: Duration::from_secs(60),
            poll_interval: Duration::from_millis(50),
            other_axes: Vec::new(),
        }
    }

    /// The driven axis' scale and travel.
    pub fn scale(&self) -> AxisScale {
        AxisScale {
            axis: self.axis,
            pulses_per_m: self.pulses_per_m,
            travel_m: self.travel_m,
        }
    }

    /// The scale of controller axis `axis`, if configured.
    pub fn axis_scale(&self, axis: u8) -> Option<AxisScale> {
        std::iter::once(self.scale())
            .chain(self.other_axes.iter().copied())
            .find(|a| a.axis == axis)
    }

    /// A connector for the port at `path` with the model's line settings.
    pub fn serial_connector(&self, path: impl Into<String>) -> SerialConnector {
        SerialConnector::new(path, self.model.line_settings())
    }

    /// Check the numbers make sense (axes exist on the model, travel in its
    /// pulse range).
    pub fn validate(&self) -> Result<(), ShotError> {
        let bad = |what: String| Err(ShotError::InvalidInput(format!("stage config: {what}")));
        if self.request_timeout.is_zero() || self.move_timeout.is_zero() {
            return bad("timeouts must not be zero".into());
        }
        let axes = self.model.axes();
        let mut seen = Vec::new();
        for a in std::iter::once(self.scale()).chain(self.other_axes.iter().copied()) {
            let (min, max) = a.travel_m;
            if !(1..=axes).contains(&a.axis) {
                return bad(format!(
                    "axis must be 1..={axes} on a {}, got {}",
                    self.model, a.axis
                ));
            }
            if seen.contains(&a.axis) {
                return bad(format!("axis {} is configured twice", a.axis));
            }
            seen.push(a.axis);
            if !(a.pulses_per_m.is_finite() && a.pulses_per_m > 0.0) {
                return bad(format!("axis {}: pulses_per_m must be positive", a.axis));
            }
            if !(min.is_finite() && max.is_finite() && min <= max) {
                return bad(format!(
                    "axis {}: travel_m must be a finite (min, max) pair",
                    a.axis
                ));
            }
            let reach = min.abs().max(max.abs()) * a.pulses_per_m;
            let limit = self.model.max_pulses() as f64;
            if reach > limit {
                return bad(format!(
                    "axis {}: travel_m reaches {reach:.0} pulses, beyond the {}'s ±{limit:.0}",
                    a.axis, self.model
                ));
            }
        }
        Ok(())
    }
}

/// SHOT controller driver over any reconnectable byte stream.
pub struct ShotDriver<C> {
    link: Link<C>,
    lines: LineSplitter,
    config: ShotConfig,
}

impl ShotDriver<SerialConnector> {
    /// A driver on the serial port at `path`, opened (on the first request,
    /// and again after a disconnect) with the line settings of
    /// `config.model`: 38400 Bd 8N1 with RTS/CTS for a SHOT-702.
    pub fn open_serial(path: impl Into<String>, config: ShotConfig) -> Result<Self, ShotError> {
        let connector = config.serial_connector(path);
        ShotDriver::new(connector, config)
    }
}

impl<C: Connector> ShotDriver<C> {
    /// A driver that connects on its first request; fails on an invalid config.
    pub fn new(connector: C, config: ShotConfig) -> Result<Self, ShotError> {
        config.validate()?;
        Ok(Self {
            link: Link::new(connector),
            lines: LineSplitter::new(MAX_LINE),
            config,
        })
    }

    /// A snapshot of the link counters.
    pub fn stats(&self) -> LinkStats {
        self.link.stats
    }

    /// The configuration in use.
    pub fn config(&self) -> &ShotConfig {
        &self.config
    }

    /// Whether a stream is open now.
    pub fn is_connected(&self) -> bool {
        self.link.is_connected()
    }

    /// Send one command and parse its one-line reply.
    pub async fn request<K: ShotCommand>(&mut self, command: &K) -> Result<K::Reply, ShotError> {
        let mut bytes = Vec::new();
        command.encode(&mut bytes)?;
        let line = command.line();
        let timeout = self.config.request_timeout;
        // Whatever is buffered belongs to an earlier, failed exchange.
        self.lines.clear();
        match self.link.write(&bytes, timeout).await {
            Ok(_) => {}
            Err(failure) => return Err(self.failed(line, failure)),
        }
        let deadline = Instant::now() + timeout;
        let reply = self.read_line(&line, deadline).await?;
        command.parse_reply(&reply).inspect_err(|_| {
            self.link.stats.protocol_errors += 1;
        })
    }

    /// An action command whose `NG` is an error.
    async fn act<K: ShotCommand<Reply = Ack>>(&mut self, command: &K) -> Result<(), ShotError> {
        match self.request(command).await? {
            Ack::Ok => Ok(()),
            Ack::Ng => {
                self.link.stats.device_errors += 1;
                Err(ShotError::Rejected {
                    command: command.line(),
                })
            }
        }
    }

    /// `Q:`: positions and status flags.
    pub async fn status(&mut self) -> Result<Status, ShotError> {
        self.request(&QueryStatus).await
    }

    /// `?:V`: firmware version.
    pub async fn version(&mut self) -> Result<String, ShotError> {
        self.request(&QueryVersion).await
    }

    /// `D:`: speed profile of the configured axis.
    pub async fn set_speed(
        &mut self,
        min_pps: u32,
        max_pps: u32,
        accel_ms: u32,
    ) -> Result<(), ShotError> {
        let axis = self.config.axis;
        self.act(&SetSpeed {
            axis,
            min_pps,
            max_pps,
            accel_ms,
        })
        .await
    }

    /// `L:E`: stop all axes at once.
    pub async fn emergency_stop(&mut self) -> Result<(), ShotError> {
        self.act(&Stop::Emergency).await
    }

    fn failed(&mut self, command: String, failure: LinkFailure) -> ShotError {
        match failure {
            LinkFailure::Connect(e) => ShotError::Transport(e),
            LinkFailure::Timeout => {
                self.link.stats.timeouts += 1;
                self.lines.clear();
                ShotError::Timeout {
                    command,
                    after: self.config.request_timeout,
                }
            }
            LinkFailure::Closed(reason) => {
                self.link.disconnect();
                self.lines.clear();
                ShotError::Disconnected { command, reason }
            }
        }
    }

    async fn read_line(&mut self, command: &str, deadline: Instant) -> Result<String, ShotError> {
        let mut buf = [0u8; 256];
        loop {
            while let Some(event) = self.lines.next_event() {
                match event {
                    LineEvent::Line(line) if line.trim().is_empty() => {}
                    LineEvent::Line(line) => {
                        self.link.stats.frames_rx += 1;
                        return Ok(line);
                    }
                    LineEvent::Garbage { .. } | LineEvent::Overlong { .. } => {
                        self.link.stats.protocol_errors += 1;
                    }
                }
            }
            match self.link.read(&mut buf, deadline).await {
                Ok(n) => self.lines.push(&buf[..n]),
                Err(failure) => return Err(self.failed(command.to_owned(), failure)),
            }
        }
    }

    fn to_pulses(&self, position_m: f64) -> Result<i64, ShotError> {
        self.axis_pulses(self.config.scale(), position_m)
    }

    /// `position_m` of `axis` in pulses, checked against its travel and the
    /// model's pulse range.
    fn axis_pulses(&self, axis: AxisScale, position_m: f64) -> Result<i64, ShotError> {
        if !position_m.is_finite() {
            return Err(ShotError::InvalidInput(format!(
                "axis {}: position {position_m} m is not finite",
                axis.axis
            )));
        }
        let (min_m, max_m) = axis.travel_m;
        if !(min_m..=max_m).contains(&position_m) {
            return Err(ShotError::OutOfRange {
                value_m: position_m,
                min_m,
                max_m,
            });
        }
        // In travel, so the product is small: the cast cannot saturate.
        let pulses = (position_m * axis.pulses_per_m).round() as i64;
        self.config.model.check_pulses(axis.axis, pulses)
    }

    fn position_pulses(&self, status: &Status, axis: u8) -> Result<i64, ShotError> {
        status
            .positions_pulses
            .get(usize::from(axis - 1))
            .copied()
            .ok_or_else(|| ShotError::Protocol {
                command: "Q:".into(),
                what: format!("no position for axis {axis}"),
                reply: format!("{:?}", status.positions_pulses),
            })
    }

    fn axis_position_m(&self, status: &Status) -> Result<f64, ShotError> {
        Ok(self.position_pulses(status, self.config.axis)? as f64 / self.config.pulses_per_m)
    }

    /// Every axis of the model, with its scale (all must be configured).
    fn all_axes(&self, given: usize) -> Result<Vec<AxisScale>, ShotError> {
        let n = self.config.model.axes();
        if given != usize::from(n) {
            return Err(ShotError::InvalidInput(format!(
                "a both-axis move on a {} takes {n} positions, got {given}",
                self.config.model
            )));
        }
        (1..=n)
            .map(|axis| {
                self.config.axis_scale(axis).ok_or_else(|| {
                    ShotError::InvalidInput(format!(
                        "axis {axis} has no scale and travel: add it to ShotConfig::other_axes"
                    ))
                })
            })
            .collect()
    }

    /// Move every axis of the controller to `positions_m` (axis 1 first) in
    /// one command: `A:W±P..±P..`, `G:`, wait, check the limit sensors. Every
    /// target is checked before anything is sent.
    pub async fn move_all_absolute(&mut self, positions_m: &[f64]) -> Result<(), ShotError> {
        let axes = self.all_axes(positions_m.len())?;
        let pulses = axes
            .iter()
            .zip(positions_m)
            .map(|(a, &p)| self.axis_pulses(*a, p))
            .collect::<Result<Vec<_>, _>>()?;
        let command = MoveAbsolute::all(pulses);
        self.act(&command).await?;
        self.go_and_wait_all(command.line(), &axes).await
    }

    /// Move every axis by `distances_m` (axis 1 first) in one command:
    /// `Q:` for the present positions, then `M:W±P..±P..`, `G:`, wait, check.
    /// Every target is checked before the move is sent.
    pub async fn move_all_relative(&mut self, distances_m: &[f64]) -> Result<(), ShotError> {
        let axes = self.all_axes(distances_m.len())?;
        if let Some(d) = distances_m.iter().find(|d| !d.is_finite()) {
            return Err(ShotError::InvalidInput(format!(
                "distance {d} m is not finite"
            )));
        }
        let status = self.status().await?;
        let mut steps = Vec::with_capacity(axes.len());
        for (a, &d) in axes.iter().zip(distances_m) {
            let now = self.position_pulses(&status, a.axis)?;
            let target = self.axis_pulses(*a, now as f64 / a.pulses_per_m + d)?;
            steps.push(self.config.model.check_pulses(a.axis, target - now)?);
        }
        let command = MoveRelative::all(steps);
        self.act(&command).await?;
        self.go_and_wait_all(command.line(), &axes).await
    }

    async fn go_and_wait_all(&mut self, what: String, axes: &[AxisScale]) -> Result<(), ShotError> {
        self.act(&crate::shot::codec::Go).await?;
        self.wait_ready(what.clone()).await?;
        let status = self.status().await?;
        if let Some(a) = axes.iter().find(|a| status.limits.at_limit(a.axis)) {
            self.link.stats.device_errors += 1;
            return Err(ShotError::LimitSensor {
                axis: a.axis,
                command: what,
            });
        }
        Ok(())
    }

    /// Poll `!:` until ready; on overrun, stop the axis and report a timeout.
    async fn wait_ready(&mut self, what: String) -> Result<(), ShotError> {
        let deadline = Instant::now() + self.config.move_timeout;
        loop {
            match self.request(&QueryReady).await {
                Ok(Motion::Ready) => return Ok(()),
                Ok(Motion::Busy) => {}
                Err(e) => {
                    // We lost track of a running move: stop it (best effort,
                    // over a new link if need be) and report why.
                    let _ = self.act(&Stop::Axis(AxisSel::One(self.config.axis))).await;
                    return Err(e);
                }
            }
            if Instant::now() + self.config.poll_interval > deadline {
                self.link.stats.timeouts += 1;
                // Best effort: the timeout is the error worth reporting.
                let _ = self.act(&Stop::Axis(AxisSel::One(self.config.axis))).await;
                return Err(ShotError::Timeout {
                    command: what,
                    after: self.config.move_timeout,
                });
            }
            tokio::time::sleep(self.config.poll_interval).await;
        }
    }

    /// Start the prepared move, wait for it, check the limit sensors.
    async fn go_and_wait(&mut self, what: String) -> Result<(), ShotError> {
        self.act(&crate::shot::codec::Go).await?;
        self.wait_ready(what.clone()).await?;
        let status = self.status().await?;
        if status.limits.at_limit(self.config.axis) {
            self.link.stats.device_errors += 1;
            return Err(ShotError::LimitSensor {
                axis: self.config.axis,
                command: what,
            });
        }
        Ok(())
    }
}

impl<C: Connector> TranslationStage for ShotDriver<C> {
    type Error = ShotError;

    async fn home(&mut self) -> Result<(), ShotError> {
        let command = Home {
            axis: AxisSel::One(self.config.axis),
        };
        self.act(&command).await?;
        self.wait_ready(command.line()).await
    }

    async fn move_absolute(&mut self, position_m: f64) -> Result<(), ShotError> {
        let pulses = self.to_pulses(position_m)?;
        let command = MoveAbsolute::one(self.config.axis, pulses);
        self.act(&command).await?;
        self.go_and_wait(command.line()).await
    }

    async fn move_relative(&mut self, distance_m: f64) -> Result<(), ShotError> {
        if !distance_m.is_finite() {
            return Err(ShotError::InvalidInput(format!(
                "distance {distance_m} m is not finite"
            )));
        }
        let status = self.status().await?;
        let now_m = self.axis_position_m(&status)?;
        let target = self.to_pulses(now_m + distance_m)?;
        let now_pulses = self.position_pulses(&status, self.config.axis)?;
        let step = self
            .config
            .model
            .check_pulses(self.config.axis, target - now_pulses)?;
        let command = MoveRelative::one(self.config.axis, step);
        self.act(&command).await?;
        self.go_and_wait(command.line()).await
    }

    async fn position(&mut self) -> Result<f64, ShotError> {
        let status = self.status().await?;
        self.axis_position_m(&status)
    }

    async fn is_busy(&mut self) -> Result<bool, ShotError> {
        Ok(self.request(&QueryReady).await? == Motion::Busy)
    }

    async fn stop(&mut self) -> Result<(), ShotError> {
        let axis = AxisSel::One(self.config.axis);
        self.act(&Stop::Axis(axis)).await
    }
}
