//! Async GCS driver: the thin tokio shell over the sans-IO codec.
//!
//! [`GcsDriver`] sits on a [`Link`] (a [`Connector`] plus at most one open stream). It
//! sends one request at a time and enforces the GCS discipline:
//!
//! - on every new stream, before the first request, it reads the controller's
//!   set-up ([`ControllerSetup`]): `HLP?` (which commands it has), `SAI?`
//!   (the configured axes must be among them; a real E-727 lists 3), `PUN?`
//!   (the position unit: angles are converted with what the controller says,
//!   [`GcsConfig::units_per_rad`] is only the fallback for a controller
//!   without `PUN?`), `TMN?`/`TMX?` (its travel), and, where `HLP?` lists
//!   `ONL` (E-517, E-616), `ONL <chan> 1` for both channels checked with
//!   `ONL?` (those controllers power up OFFLINE);
//! - a command without a reply (`MOV`, `SVO`, `SVA`, ...) is always followed by
//!   `ERR?`; a non-zero code becomes [`GcsError::Device`];
//! - an answered query is followed by `ERR?` as well (as PI's own library
//!   does), so an error the query latched is reported against the query and
//!   not against the next `MOV`;
//! - a query that gets no reply in time is followed by `ERR?` as well, because
//!   a controller stays silent on a query it rejects (a bad axis id, for
//!   instance): a non-zero code is reported as the device error, otherwise the
//!   request is a [`GcsError::Timeout`] (or a [`GcsError::Protocol`] when
//!   bytes that are not cp1252 text were dropped meanwhile);
//! - `ATZ` runs for about a minute in the controller:
//!   [`auto_zero`](GcsDriver::auto_zero) sends it and polls `ATZ?` every
//!   [`GcsConfig::poll_interval`] until it reports success, or fails with
//!   [`GcsError::NotCompleted`] after [`GcsConfig::auto_zero_timeout`];
//! - every request has a deadline ([`GcsConfig::request_timeout`]);
//! - when the stream ends or fails, it is dropped and the request fails with
//!   [`GcsError::Disconnected`]; the next request opens a new stream through
//!   the connector and counts a reconnect. Requests are not retried
//!   automatically (an `MVR` must not run twice).
//!
//! Angles and voltages are converted and range-checked *before* anything is
//! sent: the driver refuses targets outside [`GcsConfig::travel_rad`] (the
//! host's own limit, checked before connecting) or outside the controller's
//! `TMN`..`TMX`, and voltages outside [`GcsConfig::voltage_range_v`], with
//! [`GcsError::OutOfRange`].
//!
//! Late replies: after a timeout, bytes that arrived in the meantime are
//! discarded before the next request is sent (see
//! [`Link`]). Known limit: a reply that arrives
//! *after* the next request went out cannot be told apart from that request's
//! answer (GCS has no request tags). Per-axis replies name their axis, so a
//! mismatch is usually caught as a protocol error; a late `ERR?` code is not.

use std::time::Duration;

use tokio::time::Instant;

use crate::device::{Axis, Identity, TipTilt};
use crate::gcs::command::{
    Atz, AtzQuery, AxisId, Command, ErrQuery, Hlp, Idn, Mov, MovQuery, Mvr, Onl, OnlQuery,
    OntQuery, PosQuery, PunQuery, Query, Sai, Sva, SvaQuery, Svo, SvoQuery, TmnQuery, TmxQuery,
    VolQuery, angle_units_per_rad,
};
use crate::gcs::error::{GcsError, GcsErrorCode};
use crate::gcs::framer::{GcsEvent, GcsFramer};
use crate::serial::Connector;
use crate::serial::link::{Link, LinkFailure};
use crate::stats::LinkStats;

/// How a tip/tilt mirror maps onto a GCS controller.
#[derive(Debug, Clone, PartialEq)]
pub struct GcsConfig {
    /// Controller axis driving [`Axis::X`].
    pub axis_x: AxisId,
    /// Controller axis driving [`Axis::Y`].
    pub axis_y: AxisId,
    /// Piezo output channel of the X axis, for `VOL?`.
    pub channel_x: AxisId,
    /// Piezo output channel of the Y axis, for `VOL?`.
    pub channel_y: AxisId,
    /// Position units per radian for a controller that cannot tell (no
    /// `PUN?`); otherwise the unit `PUN?` prints decides. Host → controller
    /// multiplies, controller → host divides, so decimal targets like
    /// 12.5 µrad go out as `12.5`.
    pub units_per_rad: f64,
    /// The host's own limit on closed-loop targets `(min_rad, max_rad)`,
    /// checked before sending, on top of the controller's `TMN`..`TMX`.
    pub travel_rad: (f64, f64),
    /// Allowed open-loop outputs `(min_v, max_v)`, checked before sending.
    pub voltage_range_v: (f64, f64),
    /// Deadline of every request (command + `ERR?`, or query + `ERR?`).
    pub request_timeout: Duration,
    /// How long an `ATZ` may take before [`GcsError::NotCompleted`] (PI: about
    /// a minute per axis).
    pub auto_zero_timeout: Duration,
    /// Interval between `ATZ?` polls.
    pub poll_interval: Duration,
}

/// What the driver read from the controller on connecting (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerSetup {
    /// Mnemonics `HLP?` listed, upper case (empty: the controller has no `HLP?`).
    pub commands: Vec<String>,
    /// The axes `SAI?` listed.
    pub axes: Vec<AxisId>,
    /// The units `PUN?` printed for X and Y (`None`: no `PUN?`, the
    /// configured [`GcsConfig::units_per_rad`] is used).
    pub units: [Option<String>; 2],
    /// Position units per radian of X and Y.
    pub units_per_rad: [f64; 2],
    /// `TMN`..`TMX` of X and Y, in radians.
    pub travel_rad: [(f64, f64); 2],
    /// Whether `ONL` was sent (the controller has it).
    pub put_online: bool,
}

impl ControllerSetup {
    /// Whether `HLP?` listed a mnemonic (`true` when there was no `HLP?`: the
    /// core commands are then assumed).
    pub fn has(&self, mnemonic: &str) -> bool {
        self.commands.is_empty() || self.commands.iter().any(|c| c == mnemonic)
    }

    fn index(axis: Axis) -> usize {
        match axis {
            Axis::X => 0,
            Axis::Y => 1,
        }
    }
}

impl GcsConfig {
    /// An E-727 driving a two-axis mirror: axes `1`/`2`, channels `1`/`2`,
    /// positions in µrad, ±2.5 mrad travel, -30..130 V output, 1 s timeout.
    pub fn e727_tip_tilt() -> Self {
        let id = |s: &str| AxisId::new(s).expect("literal axis id is valid");
        Self {
            axis_x: id("1"),
            axis_y: id("2"),
            channel_x: id("1"),
            channel_y: id("2"),
            units_per_rad: 1e6,
            travel_rad: (-2.5e-3, 2.5e-3),
            voltage_range_v: (-30.0, 130.0),
            request_timeout: Duration::from_secs(1),
            auto_zero_timeout: Duration::from_secs(180),
            poll_interval: Duration::from_millis(100),
        }
    }

    /// Check the numbers make sense (positive finite scale, ordered ranges).
    pub fn validate(&self) -> Result<(), GcsError> {
        let ordered = |(a, b): (f64, f64)| a.is_finite() && b.is_finite() && a <= b;
        if !(self.units_per_rad.is_finite() && self.units_per_rad > 0.0) {
            return Err(GcsError::InvalidInput(format!(
                "units_per_rad must be a positive number, got {}",
                self.units_per_rad
            )));
        }
        if !ordered(self.travel_rad) || !ordered(self.voltage_range_v) {
            return Err(GcsError::InvalidInput(format!(
                "travel_rad {:?} and voltage_range_v {:?} must be finite (min, max) pairs",
                self.travel_rad, self.voltage_range_v
            )));
        }
        if self.poll_interval.is_zero() || self.auto_zero_timeout.is_zero() {
            return Err(GcsError::InvalidInput(
                "poll_interval and auto_zero_timeout must not be zero".into(),
            ));
        }
        if self.request_timeout.is_zero() {
            return Err(GcsError::InvalidInput(
                "request_timeout must not be zero".into(),
            ));
        }
        Ok(())
    }

    fn axis(&self, axis: Axis) -> &AxisId {
        match axis {
            Axis::X => &self.axis_x,
            Axis::Y => &self.axis_y,
        }
    }

    fn channel(&self, axis: Axis) -> &AxisId {
        match axis {
            Axis::X => &self.channel_x,
            Axis::Y => &self.channel_y,
        }
    }
}

/// GCS controller driver over any reconnectable byte stream.
pub struct GcsDriver<C> {
    link: Link<C>,
    framer: GcsFramer,
    config: GcsConfig,
    setup: Option<ControllerSetup>,
}

enum ReadFailure {
    /// No reply; whether bytes that are not text were dropped meanwhile.
    Timeout {
        garbage: bool,
    },
    Closed(String),
}

impl<C: Connector> GcsDriver<C> {
    /// A driver that connects on its first request; fails on an invalid config.
    pub fn new(connector: C, config: GcsConfig) -> Result<Self, GcsError> {
        config.validate()?;
        Ok(Self {
            link: Link::new(connector),
            framer: GcsFramer::new(),
            config,
            setup: None,
        })
    }

    /// What was read from the controller on this stream, if connected and read.
    pub fn setup(&self) -> Option<&ControllerSetup> {
        self.setup.as_ref().filter(|_| self.link.is_connected())
    }

    /// Connect (if needed) and read the controller's set-up now, rather than
    /// at the first request.
    pub async fn connect(&mut self) -> Result<&ControllerSetup, GcsError> {
        self.ensure_setup().await?;
        self.setup
            .as_ref()
            .ok_or_else(|| GcsError::Setup("no set-up after connecting".into()))
    }

    /// The configuration in use.
    pub fn config(&self) -> &GcsConfig {
        &self.config
    }

    /// Change how long [`auto_zero`](Self::auto_zero) waits (must not be zero).
    pub fn set_auto_zero_timeout(&mut self, timeout: Duration) -> Result<(), GcsError> {
        let config = GcsConfig {
            auto_zero_timeout: timeout,
            ..self.config.clone()
        };
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// A snapshot of the link counters.
    pub fn stats(&self) -> LinkStats {
        self.link.stats
    }

    /// Whether a stream is open now.
    pub fn is_connected(&self) -> bool {
        self.link.is_connected()
    }

    /// Send a query, parse its reply and check `ERR?` (see the module docs for
    /// the timeout and `ERR?` handling). Reads the controller's set-up first
    /// on a new stream.
    pub async fn query<Q: Query>(&mut self, query: &Q) -> Result<Q::Response, GcsError> {
        self.ensure_setup().await?;
        self.exchange_query(query).await
    }

    /// Send a command that has no reply, then check `ERR?`. Reads the
    /// controller's set-up first on a new stream.
    pub async fn command<K: Command>(&mut self, command: &K) -> Result<(), GcsError> {
        self.ensure_setup().await?;
        self.exchange_command(command).await
    }

    async fn ensure_setup(&mut self) -> Result<(), GcsError> {
        if !self.link.is_connected() {
            self.setup = None;
        }
        if self.setup.is_none() {
            let setup = self.read_setup().await?;
            self.setup = Some(setup);
        }
        Ok(())
    }

    /// The connect sequence (see the module docs).
    async fn read_setup(&mut self) -> Result<ControllerSetup, GcsError> {
        let commands = match self.exchange_query(&Hlp).await {
            Ok(lines) => Hlp::mnemonics(&lines),
            Err(e) if Self::not_supported(&e) => Vec::new(),
            Err(e) => return Err(e),
        };
        let mut setup = ControllerSetup {
            commands,
            axes: Vec::new(),
            units: [None, None],
            units_per_rad: [self.config.units_per_rad; 2],
            travel_rad: [(f64::NEG_INFINITY, f64::INFINITY); 2],
            put_online: false,
        };
        setup.axes = self.exchange_query(&Sai { all: false }).await?;
        let ids = [self.config.axis_x.clone(), self.config.axis_y.clone()];
        for id in &ids {
            if !setup.axes.contains(id) {
                return Err(GcsError::Setup(format!(
                    "the controller has no axis {id} (SAI? lists {})",
                    setup
                        .axes
                        .iter()
                        .map(AxisId::as_str)
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
        if setup.has("PUN?") {
            match self.exchange_query(&PunQuery { axes: ids.to_vec() }).await {
                Ok(units) => {
                    for (i, (id, unit)) in units.into_iter().enumerate() {
                        let k = angle_units_per_rad(&unit).ok_or_else(|| {
                            GcsError::Setup(format!("axis {id} is in {unit:?}, not an angle unit"))
                        })?;
                        setup.units_per_rad[i] = k;
                        setup.units[i] = Some(unit);
                    }
                }
                Err(e) if Self::not_supported(&e) => {}
                Err(e) => return Err(e),
            }
        }
        let min = self
            .exchange_query(&TmnQuery { axes: ids.to_vec() })
            .await?;
        let max = self
            .exchange_query(&TmxQuery { axes: ids.to_vec() })
            .await?;
        for i in 0..2 {
            let k = setup.units_per_rad[i];
            setup.travel_rad[i] = (min[i].1 / k, max[i].1 / k);
        }
        if setup.commands.iter().any(|c| c == "ONL") {
            let channels = [self.config.channel_x.clone(), self.config.channel_y.clone()];
            self.exchange_command(&Onl {
                values: channels.iter().map(|c| (c.clone(), true)).collect(),
            })
            .await?;
            let online = self
                .exchange_query(&OnlQuery {
                    axes: channels.to_vec(),
                })
                .await?;
            if let Some((chan, _)) = online.iter().find(|(_, on)| !on) {
                return Err(GcsError::Setup(format!(
                    "channel {chan} stays OFFLINE after ONL (ONL? says 0)"
                )));
            }
            setup.put_online = true;
        }
        Ok(setup)
    }

    /// Whether a query failed because the controller does not have it (it
    /// stays silent and `ERR?` says 2; a plain timeout is a dead link).
    fn not_supported(e: &GcsError) -> bool {
        matches!(
            e,
            GcsError::Device {
                code: GcsErrorCode::UnknownCommand,
                ..
            }
        )
    }

    async fn exchange_query<Q: Query>(&mut self, query: &Q) -> Result<Q::Response, GcsError> {
        let mut bytes = Vec::new();
        query.encode(&mut bytes)?;
        let line = query.line();
        let deadline = Instant::now() + self.config.request_timeout;
        self.send(&bytes, &line).await?;
        match self.read_reply(deadline).await {
            Ok(lines) => {
                // The error a query latched belongs to it (PI's library asks too).
                let code = self.ask_error().await.map_err(|e| Self::blame(e, &line))?;
                if code != GcsErrorCode::NoError {
                    self.link.stats.device_errors += 1;
                    return Err(GcsError::Device {
                        command: line,
                        code,
                    });
                }
                query.parse_response(&lines).inspect_err(|_| {
                    self.link.stats.protocol_errors += 1;
                })
            }
            Err(ReadFailure::Closed(reason)) => Err(self.lost(line, reason)),
            Err(ReadFailure::Timeout { garbage }) => {
                self.link.stats.timeouts += 1;
                // A rejected query gets no reply; ask why, with a fresh deadline.
                let after = self.config.request_timeout;
                match self.ask_error().await {
                    Err(GcsError::Disconnected { reason, .. }) => Err(GcsError::Disconnected {
                        command: line,
                        reason,
                    }),
                    Ok(GcsErrorCode::NoError) | Err(_) if garbage => Err(GcsError::Protocol {
                        command: line,
                        what: format!(
                            "no usable reply within {after:?}: bytes that are not cp1252 text were dropped"
                        ),
                        reply: String::new(),
                    }),
                    Ok(GcsErrorCode::NoError) | Err(_) => Err(GcsError::Timeout {
                        command: line,
                        after,
                    }),
                    Ok(code) => {
                        self.link.stats.device_errors += 1;
                        Err(GcsError::Device {
                            command: line,
                            code,
                        })
                    }
                }
            }
        }
    }

    /// Report a failure of the follow-up `ERR?` against the request it checked.
    fn blame(e: GcsError, line: &str) -> GcsError {
        match e {
            GcsError::Timeout { after, .. } => GcsError::Timeout {
                command: line.to_owned(),
                after,
            },
            GcsError::Disconnected { reason, .. } => GcsError::Disconnected {
                command: line.to_owned(),
                reason,
            },
            other => other,
        }
    }

    async fn exchange_command<K: Command>(&mut self, command: &K) -> Result<(), GcsError> {
        let mut bytes = Vec::new();
        command.encode(&mut bytes)?;
        let line = command.line();
        self.send(&bytes, &line).await?;
        let code = self.ask_error().await.map_err(|e| Self::blame(e, &line))?;
        if code == GcsErrorCode::NoError {
            Ok(())
        } else {
            self.link.stats.device_errors += 1;
            Err(GcsError::Device {
                command: line,
                code,
            })
        }
    }

    /// `*IDN?`: who the controller is.
    pub async fn identify(&mut self) -> Result<Identity, GcsError> {
        self.query(&Idn).await
    }

    /// `SAI?`: the controller's axis ids.
    pub async fn axes(&mut self) -> Result<Vec<AxisId>, GcsError> {
        self.query(&Sai { all: false }).await
    }

    /// `ERR?`: read and clear the latched error code.
    pub async fn last_error(&mut self) -> Result<GcsErrorCode, GcsError> {
        self.ensure_setup().await?;
        self.ask_error().await
    }

    /// `SVO?`: whether the servo of an axis is on.
    pub async fn servo(&mut self, axis: Axis) -> Result<bool, GcsError> {
        let id = self.config.axis(axis).clone();
        self.query_one(&SvoQuery::one(id)).await
    }

    /// `MOV?`: the commanded closed-loop target of an axis, in radians.
    pub async fn target(&mut self, axis: Axis) -> Result<f64, GcsError> {
        let id = self.config.axis(axis).clone();
        let units = self.query_one(&MovQuery::one(id)).await?;
        Ok(units / self.units_per_rad(axis))
    }

    /// `SVA?`: the last open-loop output command of an axis, in volts.
    pub async fn open_loop_output(&mut self, axis: Axis) -> Result<f64, GcsError> {
        let id = self.config.axis(axis).clone();
        self.query_one(&SvaQuery::one(id)).await
    }

    /// `MVR` after checking, with `MOV?`, that the new target stays in travel.
    pub async fn move_by(&mut self, axis: Axis, delta_rad: f64) -> Result<(), GcsError> {
        let target = self.target(axis).await?;
        let units = self.to_units(axis, "relative move (rad)", delta_rad)?;
        self.check_travel(axis, target + delta_rad)?;
        let id = self.config.axis(axis).clone();
        self.command(&Mvr::one(id, units)).await
    }

    /// `ATZ`: automatic zero-point calibration of an axis, to completion.
    /// The mirror swings over its range meanwhile. See
    /// [`auto_zero_with_progress`](Self::auto_zero_with_progress).
    pub async fn auto_zero(&mut self, axis: Axis, low_voltage_v: f64) -> Result<(), GcsError> {
        self.auto_zero_with_progress(axis, low_voltage_v, |_| {})
            .await
    }

    /// `ATZ`, then `ATZ?` every [`GcsConfig::poll_interval`] until the
    /// controller reports success; `progress` gets the time elapsed after
    /// every poll that is not yet done. Fails with [`GcsError::NotCompleted`]
    /// after [`GcsConfig::auto_zero_timeout`].
    pub async fn auto_zero_with_progress(
        &mut self,
        axis: Axis,
        low_voltage_v: f64,
        mut progress: impl FnMut(Duration),
    ) -> Result<(), GcsError> {
        self.check_voltage(low_voltage_v)?;
        let id = self.config.axis(axis).clone();
        let atz = Atz::one(id.clone(), low_voltage_v);
        self.command(&atz).await?;
        let start = Instant::now();
        loop {
            tokio::time::sleep(self.config.poll_interval).await;
            if self.query_one(&AtzQuery::one(id.clone())).await? {
                return Ok(());
            }
            let elapsed = start.elapsed();
            if elapsed >= self.config.auto_zero_timeout {
                return Err(GcsError::NotCompleted {
                    command: atz.line(),
                    after: self.config.auto_zero_timeout,
                });
            }
            progress(elapsed);
        }
    }

    fn units_per_rad(&self, axis: Axis) -> f64 {
        self.setup.as_ref().map_or(self.config.units_per_rad, |s| {
            s.units_per_rad[ControllerSetup::index(axis)]
        })
    }

    async fn query_one<Q, V>(&mut self, query: &Q) -> Result<V, GcsError>
    where
        Q: Query<Response = Vec<(AxisId, V)>>,
    {
        let line = query.line();
        let mut pairs = self.query(query).await?;
        match pairs.pop() {
            Some((_, v)) if pairs.is_empty() => Ok(v),
            _ => Err(GcsError::Protocol {
                command: line,
                what: "expected exactly one value".into(),
                reply: String::new(),
            }),
        }
    }

    fn to_units(&self, axis: Axis, what: &str, rad: f64) -> Result<f64, GcsError> {
        if !rad.is_finite() {
            return Err(GcsError::InvalidInput(format!(
                "{what} {rad} is not finite"
            )));
        }
        Ok(rad * self.units_per_rad(axis))
    }

    /// The host limit, and the controller's travel once it is known.
    fn check_travel(&self, axis: Axis, target_rad: f64) -> Result<(), GcsError> {
        let (mut min, mut max) = self.config.travel_rad;
        if let Some(s) = &self.setup {
            let (lo, hi) = s.travel_rad[ControllerSetup::index(axis)];
            min = min.max(lo);
            max = max.min(hi);
        }
        if (min..=max).contains(&target_rad) {
            Ok(())
        } else {
            Err(GcsError::OutOfRange {
                what: "tilt target (rad)".into(),
                value: target_rad,
                min,
                max,
            })
        }
    }

    fn check_voltage(&self, volts: f64) -> Result<(), GcsError> {
        let (min, max) = self.config.voltage_range_v;
        if (min..=max).contains(&volts) {
            Ok(())
        } else {
            Err(GcsError::OutOfRange {
                what: "open-loop output (V)".into(),
                value: volts,
                min,
                max,
            })
        }
    }

    /// `ERR?` with its own deadline; used after a query timed out.
    async fn ask_error(&mut self) -> Result<GcsErrorCode, GcsError> {
        let mut bytes = Vec::new();
        ErrQuery.encode(&mut bytes)?;
        let line = ErrQuery.line();
        let deadline = Instant::now() + self.config.request_timeout;
        self.send(&bytes, &line).await?;
        match self.read_reply(deadline).await {
            Ok(lines) => ErrQuery.parse_response(&lines).inspect_err(|_| {
                self.link.stats.protocol_errors += 1;
            }),
            Err(ReadFailure::Timeout { .. }) => {
                self.link.stats.timeouts += 1;
                Err(GcsError::Timeout {
                    command: line,
                    after: self.config.request_timeout,
                })
            }
            Err(ReadFailure::Closed(reason)) => Err(self.lost(line, reason)),
        }
    }

    fn lost(&mut self, command: String, reason: String) -> GcsError {
        self.link.disconnect();
        self.framer.clear();
        self.setup = None;
        GcsError::Disconnected { command, reason }
    }

    async fn send(&mut self, bytes: &[u8], line: &str) -> Result<(), GcsError> {
        // Input left over from an earlier exchange is stale.
        if self.framer.in_reply() {
            self.link.stats.protocol_errors += 1;
            self.framer.clear();
        }
        let timeout = self.config.request_timeout;
        match self.link.write(bytes, timeout).await {
            Ok(fresh) => {
                if fresh {
                    self.framer.clear();
                }
                Ok(())
            }
            Err(LinkFailure::Connect(e)) => Err(GcsError::Transport(e)),
            Err(LinkFailure::Timeout) => {
                self.link.stats.timeouts += 1;
                Err(GcsError::Timeout {
                    command: line.to_owned(),
                    after: timeout,
                })
            }
            Err(LinkFailure::Closed(reason)) => Err(self.lost(line.to_owned(), reason)),
        }
    }

    async fn read_reply(&mut self, deadline: Instant) -> Result<Vec<String>, ReadFailure> {
        let mut buf = [0u8; 512];
        let mut garbage = false;
        loop {
            while let Some(event) = self.framer.next_event() {
                match event {
                    GcsEvent::Reply(lines) => {
                        self.link.stats.frames_rx += 1;
                        return Ok(lines);
                    }
                    GcsEvent::Discarded(_) => {
                        garbage = true;
                        self.link.stats.protocol_errors += 1;
                    }
                }
            }
            match self.link.read(&mut buf, deadline).await {
                Ok(n) => self.framer.push(&buf[..n]),
                Err(LinkFailure::Timeout) => {
                    self.framer.clear();
                    return Err(ReadFailure::Timeout { garbage });
                }
                Err(LinkFailure::Closed(reason)) => return Err(ReadFailure::Closed(reason)),
                Err(LinkFailure::Connect(e)) => return Err(ReadFailure::Closed(e.to_string())),
            }
        }
    }
}

impl<C: Connector> TipTilt for GcsDriver<C> {
    type Error = GcsError;

    async fn set_servo(&mut self, axis: Axis, on: bool) -> Result<(), GcsError> {
        let id = self.config.axis(axis).clone();
        self.command(&Svo::one(id, on)).await
    }

    async fn move_to(&mut self, axis: Axis, target_rad: f64) -> Result<(), GcsError> {
        self.to_units(axis, "tilt target (rad)", target_rad)?;
        // The host limit first, before anything is sent or connected.
        self.check_travel(axis, target_rad)?;
        self.ensure_setup().await?;
        self.check_travel(axis, target_rad)?;
        let units = self.to_units(axis, "tilt target (rad)", target_rad)?;
        let id = self.config.axis(axis).clone();
        self.exchange_command(&Mov::one(id, units)).await
    }

    async fn set_voltage(&mut self, axis: Axis, volts: f64) -> Result<(), GcsError> {
        if !volts.is_finite() {
            return Err(GcsError::InvalidInput(format!(
                "voltage {volts} is not finite"
            )));
        }
        self.check_voltage(volts)?;
        let id = self.config.axis(axis).clone();
        self.command(&Sva::one(id, volts)).await
    }

    async fn position(&mut self, axis: Axis) -> Result<f64, GcsError> {
        let id = self.config.axis(axis).clone();
        let units = self.query_one(&PosQuery::one(id)).await?;
        Ok(units / self.units_per_rad(axis))
    }

    async fn voltage(&mut self, axis: Axis) -> Result<f64, GcsError> {
        let id = self.config.channel(axis).clone();
        self.query_one(&VolQuery::one(id)).await
    }

    async fn range(&mut self, axis: Axis) -> Result<(f64, f64), GcsError> {
        let id = self.config.axis(axis).clone();
        let min = self.query_one(&TmnQuery::one(id.clone())).await?;
        let max = self.query_one(&TmxQuery::one(id)).await?;
        let k = self.units_per_rad(axis);
        Ok((min / k, max / k))
    }

    async fn on_target(&mut self, axis: Axis) -> Result<bool, GcsError> {
        let id = self.config.axis(axis).clone();
        self.query_one(&OntQuery::one(id)).await
    }
}
