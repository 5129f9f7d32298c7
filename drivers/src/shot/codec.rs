//! SHOT command set (SHOT-702, SHOT-302GS/304GS), sans-IO, one struct per command.
//!
//! Wire facts:
//! - the host sends one command per line, terminated by CR LF; the controller
//!   answers every command with one line, also CR LF terminated;
//! - action commands (`H:`, `R:`, `M:`, `A:`, `G:`, `L:`, `D:`) answer `OK`, or
//!   `NG` when the command or a parameter is wrong or the stage is busy;
//! - moves are two steps: `M:` (relative) or `A:` (absolute) sets a pulse
//!   target, `G:` starts the motion: `A:1+P1000`, then `G:`; `W` moves every
//!   axis in one command with one signed pulse field per axis:
//!   `M:W+P1000+P0`, `A:W-P20+P0` ([`Pulses::All`]);
//! - `H:1` drives axis 1 to its mechanical origin, `H:W` all axes; `R:1` makes
//!   the present position the logical origin; `L:1` decelerates axis 1 to a
//!   stop, `L:W` all axes, `L:E` stops everything at once (emergency);
//! - `D:1S<min>F<max>R<accel>` sets the minimum speed and maximum speed in
//!   pulses per second and the acceleration/deceleration time in ms;
//! - `Q:` answers `<pos1>,<pos2>,<ACK1>,<ACK2>,<ACK3>` (one position per
//!   axis, a sign then the digits right-aligned, e.g. `-      1000`):
//!   ACK1 `K` command accepted / `X` command error; ACK2 `K` normal, `L` axis 1
//!   or `M` axis 2 stopped at a limit sensor, `W` both; ACK3 `B` busy, `R` ready;
//! - `!:` answers `B` (busy) or `R` (ready); `?:V` answers the firmware version.
//!
//! Invariants: encoders refuse out-of-range arguments with
//! [`ShotError::InvalidInput`] instead of emitting a line the controller would
//! misread; reply parsers never panic and quote the bad line.

use std::fmt;

use crate::shot::ShotError;

/// Largest pulse count the position field carries (9 digits).
pub const MAX_PULSES: i64 = 999_999_999;

/// Highest axis number of the family (SHOT-304GS).
pub const MAX_AXIS: u8 = 4;

/// Which axes a command addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AxisSel {
    /// One axis, numbered from 1.
    One(u8),
    /// All axes (`W`).
    All,
}

impl AxisSel {
    fn to_wire(self) -> Result<String, ShotError> {
        match self {
            AxisSel::One(n) => Ok(axis_digit(n)?.to_string()),
            AxisSel::All => Ok("W".to_owned()),
        }
    }

    fn from_wire(text: &str) -> Option<Self> {
        match text {
            "W" => Some(AxisSel::All),
            _ => parse_axis(text).map(AxisSel::One),
        }
    }
}

fn axis_digit(n: u8) -> Result<char, ShotError> {
    if (1..=MAX_AXIS).contains(&n) {
        Ok(char::from(b'0' + n))
    } else {
        Err(ShotError::InvalidInput(format!(
            "SHOT axis {n} does not exist (1..={MAX_AXIS})"
        )))
    }
}

fn parse_axis(text: &str) -> Option<u8> {
    match text.as_bytes() {
        [d @ b'1'..=b'4'] => Some(d - b'0'),
        _ => None,
    }
}

/// A request line the host can send.
pub trait ShotCommand: Sized {
    /// The typed reply.
    type Reply;
    /// Append the request line, CR LF included.
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError>;
    /// Parse the controller's one-line reply (without CR LF).
    fn parse_reply(&self, line: &str) -> Result<Self::Reply, ShotError>;
    /// Device side: decode a request line (CR LF tolerated).
    fn decode(line: &str) -> Result<Self, ShotError>;
    /// The request line as text without CR LF, for messages.
    fn line(&self) -> String {
        let mut out = Vec::new();
        match self.encode(&mut out) {
            Ok(()) => String::from_utf8_lossy(&out).trim_end().to_owned(),
            Err(_) => "<unencodable>".to_owned(),
        }
    }
}

fn put(out: &mut Vec<u8>, text: &str) {
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(b"\r\n");
}

fn bad_request(line: &str, what: impl Into<String>) -> ShotError {
    ShotError::BadRequest {
        line: line.to_owned(),
        what: what.into(),
    }
}

fn protocol(command: String, reply: &str, what: impl Into<String>) -> ShotError {
    ShotError::Protocol {
        command,
        what: what.into(),
        reply: reply.to_owned(),
    }
}

/// Strip CR LF and check the `X:` prefix, returning the rest.
fn request_body<'a>(prefix: &str, line: &'a str) -> Result<&'a str, ShotError> {
    let trimmed = line.trim_end_matches(['\r', '\n']);
    trimmed
        .strip_prefix(prefix)
        .ok_or_else(|| bad_request(line, format!("expected {prefix}")))
}

/// Whether an action command was accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ack {
    /// `OK`.
    Ok,
    /// `NG`: the command or a parameter was wrong, or the stage was busy.
    Ng,
}

impl Ack {
    /// The reply line.
    pub fn as_str(self) -> &'static str {
        match self {
            Ack::Ok => "OK",
            Ack::Ng => "NG",
        }
    }
}

fn parse_ack(command: String, line: &str) -> Result<Ack, ShotError> {
    match line.trim() {
        "OK" => Ok(Ack::Ok),
        "NG" => Ok(Ack::Ng),
        _ => Err(protocol(command, line, "expected OK or NG")),
    }
}

macro_rules! axis_sel_command {
    ($(#[$doc:meta])* $name:ident, $prefix:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub struct $name {
            /// The axis, or all axes.
            pub axis: AxisSel,
        }

        impl ShotCommand for $name {
            type Reply = Ack;
            fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
                put(out, &format!(concat!($prefix, "{}"), self.axis.to_wire()?));
                Ok(())
            }
            fn parse_reply(&self, line: &str) -> Result<Ack, ShotError> {
                parse_ack(self.line(), line)
            }
            fn decode(line: &str) -> Result<Self, ShotError> {
                let body = request_body($prefix, line)?;
                AxisSel::from_wire(body)
                    .map(|axis| Self { axis })
                    .ok_or_else(|| bad_request(line, "expected an axis digit or W"))
            }
        }
    };
}

axis_sel_command!(
    /// `H:<axis>`: drive to the mechanical origin and zero the position.
    Home, "H:"
);
axis_sel_command!(
    /// `R:<axis>`: make the present position the logical origin (zero).
    SetOrigin, "R:"
);

/// `L:<axis>` (decelerate to a stop) or `L:E` (emergency stop of all axes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// Decelerate and stop the selected axes.
    Axis(AxisSel),
    /// `L:E`: stop everything immediately.
    Emergency,
}

impl ShotCommand for Stop {
    type Reply = Ack;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        match self {
            Stop::Axis(axis) => put(out, &format!("L:{}", axis.to_wire()?)),
            Stop::Emergency => put(out, "L:E"),
        }
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<Ack, ShotError> {
        parse_ack(self.line(), line)
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        match request_body("L:", line)? {
            "E" => Ok(Stop::Emergency),
            body => AxisSel::from_wire(body)
                .map(Stop::Axis)
                .ok_or_else(|| bad_request(line, "expected an axis digit, W or E")),
        }
    }
}

fn pulses_to_wire(pulses: i64) -> Result<String, ShotError> {
    if pulses.abs() > MAX_PULSES {
        return Err(ShotError::InvalidInput(format!(
            "{pulses} pulses exceeds the controller's ±{MAX_PULSES}"
        )));
    }
    let sign = if pulses < 0 { '-' } else { '+' };
    Ok(format!("{sign}P{}", pulses.unsigned_abs()))
}

fn pulses_from_wire(text: &str) -> Option<i64> {
    let (sign, rest) = match text.as_bytes().first()? {
        b'+' => (1, &text[1..]),
        b'-' => (-1, &text[1..]),
        _ => return None,
    };
    let digits = rest.strip_prefix('P')?;
    if digits.is_empty() || digits.len() > 9 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse::<i64>().ok().map(|v| sign * v)
}

/// The axes and pulse counts of a move target.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pulses {
    /// One axis: `A:1+P1000`.
    One {
        /// Axis number, from 1.
        axis: u8,
        /// Pulse count, signed.
        pulses: i64,
    },
    /// Every axis at once, one signed field per axis in axis order:
    /// `A:W+P1000-P20` (two axes), as Sigma Koki's own software and common
    /// open drivers send it.
    All(Vec<i64>),
}

impl Pulses {
    fn to_wire(&self) -> Result<String, ShotError> {
        match self {
            Pulses::One { axis, pulses } => Ok(format!(
                "{}{}",
                axis_digit(*axis)?,
                pulses_to_wire(*pulses)?
            )),
            Pulses::All(values) => {
                if values.is_empty() || values.len() > usize::from(MAX_AXIS) {
                    return Err(ShotError::InvalidInput(format!(
                        "a W move needs 1 to {MAX_AXIS} pulse fields, got {}",
                        values.len()
                    )));
                }
                let mut s = String::from("W");
                for &p in values {
                    s.push_str(&pulses_to_wire(p)?);
                }
                Ok(s)
            }
        }
    }

    fn from_wire(body: &str) -> Option<Pulses> {
        if let Some(mut rest) = body.strip_prefix('W') {
            let mut values = Vec::new();
            while !rest.is_empty() {
                // A field is a sign, `P`, digits; the next field starts at the next sign.
                if !rest.starts_with(['+', '-']) {
                    return None;
                }
                let next = rest[1..].find(['+', '-']).map_or(rest.len(), |i| i + 1);
                values.push(pulses_from_wire(&rest[..next])?);
                rest = &rest[next..];
            }
            (!values.is_empty() && values.len() <= usize::from(MAX_AXIS))
                .then_some(Pulses::All(values))
        } else {
            let axis = body.get(..1).and_then(parse_axis)?;
            let pulses = body.get(1..).and_then(pulses_from_wire)?;
            Some(Pulses::One { axis, pulses })
        }
    }
}

macro_rules! target_command {
    ($(#[$doc:meta])* $name:ident, $prefix:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq)]
        pub struct $name {
            /// Which axes, and their pulse counts.
            pub target: Pulses,
        }

        impl $name {
            /// One axis.
            pub fn one(axis: u8, pulses: i64) -> Self {
                Self { target: Pulses::One { axis, pulses } }
            }

            /// Every axis, one pulse count each in axis order (`W`).
            pub fn all(pulses: Vec<i64>) -> Self {
                Self { target: Pulses::All(pulses) }
            }
        }

        impl ShotCommand for $name {
            type Reply = Ack;
            fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
                put(out, &format!(concat!($prefix, "{}"), self.target.to_wire()?));
                Ok(())
            }
            fn parse_reply(&self, line: &str) -> Result<Ack, ShotError> {
                parse_ack(self.line(), line)
            }
            fn decode(line: &str) -> Result<Self, ShotError> {
                let body = request_body($prefix, line)?;
                Pulses::from_wire(body)
                    .map(|target| Self { target })
                    .ok_or_else(|| {
                        bad_request(line, "expected <axis><+|->P<pulses> or W and one <+|->P<pulses> per axis")
                    })
            }
        }
    };
}

target_command!(
    /// `M:<axis><±>P<pulses>` or `M:W<±>P<n1><±>P<n2>...`: set a relative move
    /// target (start it with `G:`).
    MoveRelative, "M:"
);
target_command!(
    /// `A:<axis><±>P<pulses>` or `A:W<±>P<n1><±>P<n2>...`: set an absolute move
    /// target (start it with `G:`).
    MoveAbsolute, "A:"
);

/// `G:`: start the motion set up by `M:` or `A:`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Go;

impl ShotCommand for Go {
    type Reply = Ack;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        put(out, "G:");
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<Ack, ShotError> {
        parse_ack(self.line(), line)
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        match request_body("G:", line)? {
            "" => Ok(Go),
            _ => Err(bad_request(line, "G: takes no argument")),
        }
    }
}

/// Speed limits the family accepts: pulses per second and milliseconds.
pub const MAX_SPEED_PPS: u32 = 500_000;
/// Longest acceleration time accepted, in ms.
pub const MAX_ACCEL_MS: u32 = 1000;

/// `D:<axis>S<min>F<max>R<accel>`: speed profile of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetSpeed {
    /// Axis number, from 1.
    pub axis: u8,
    /// Start (minimum) speed, pulses per second, 1..=max.
    pub min_pps: u32,
    /// Maximum speed, pulses per second, up to [`MAX_SPEED_PPS`].
    pub max_pps: u32,
    /// Acceleration and deceleration time, ms, up to [`MAX_ACCEL_MS`].
    pub accel_ms: u32,
}

impl ShotCommand for SetSpeed {
    type Reply = Ack;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        let axis = axis_digit(self.axis)?;
        let ok = self.min_pps >= 1
            && self.min_pps <= self.max_pps
            && self.max_pps <= MAX_SPEED_PPS
            && self.accel_ms <= MAX_ACCEL_MS;
        if !ok {
            return Err(ShotError::InvalidInput(format!(
                "speed S{} F{} R{} must satisfy 1 <= S <= F <= {MAX_SPEED_PPS} and R <= {MAX_ACCEL_MS} ms",
                self.min_pps, self.max_pps, self.accel_ms
            )));
        }
        put(
            out,
            &format!(
                "D:{axis}S{}F{}R{}",
                self.min_pps, self.max_pps, self.accel_ms
            ),
        );
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<Ack, ShotError> {
        parse_ack(self.line(), line)
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        let body = request_body("D:", line)?;
        let bad = || bad_request(line, "expected <axis>S<min>F<max>R<accel>");
        let axis = body.get(..1).and_then(parse_axis).ok_or_else(bad)?;
        let rest = body
            .get(1..)
            .ok_or_else(bad)?
            .strip_prefix('S')
            .ok_or_else(bad)?;
        let (min, rest) = rest.split_once('F').ok_or_else(bad)?;
        let (max, accel) = rest.split_once('R').ok_or_else(bad)?;
        let num = |s: &str| {
            if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
                None
            } else {
                s.parse::<u32>().ok()
            }
        };
        Ok(SetSpeed {
            axis,
            min_pps: num(min).ok_or_else(bad)?,
            max_pps: num(max).ok_or_else(bad)?,
            accel_ms: num(accel).ok_or_else(bad)?,
        })
    }
}

/// ACK1 of `Q:`: did the last command go through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandAck {
    /// `K`: accepted normally.
    Accepted,
    /// `X`: command or parameter error.
    Error,
}

/// ACK2 of `Q:`: limit sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitAck {
    /// `K`: normal.
    Normal,
    /// `L`: axis 1 stopped at a limit sensor.
    Axis1,
    /// `M`: axis 2 stopped at a limit sensor.
    Axis2,
    /// `W`: both axes stopped at limit sensors.
    Both,
}

impl LimitAck {
    /// Whether `axis` (from 1) is stopped at a limit.
    pub fn at_limit(self, axis: u8) -> bool {
        matches!(
            (self, axis),
            (LimitAck::Axis1, 1) | (LimitAck::Axis2, 2) | (LimitAck::Both, 1 | 2)
        )
    }
}

/// Busy/ready state (ACK3 of `Q:`, and the reply to `!:`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// `B`: at least one axis is moving.
    Busy,
    /// `R`: all axes stopped.
    Ready,
}

impl Motion {
    fn from_wire(text: &str) -> Option<Self> {
        match text {
            "B" => Some(Motion::Busy),
            "R" => Some(Motion::Ready),
            _ => None,
        }
    }
    fn as_str(self) -> &'static str {
        match self {
            Motion::Busy => "B",
            Motion::Ready => "R",
        }
    }
}

/// The reply to `Q:`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    /// Position of each axis, in pulses (two on a SHOT-302GS, four on a 304GS).
    pub positions_pulses: Vec<i64>,
    /// ACK1.
    pub command: CommandAck,
    /// ACK2.
    pub limits: LimitAck,
    /// ACK3.
    pub motion: Motion,
}

impl Status {
    /// Device side: the reply line as the controller prints it, CR LF included.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut fields: Vec<String> = self
            .positions_pulses
            .iter()
            .map(|&p| {
                let sign = if p < 0 { '-' } else { ' ' };
                format!("{sign}{:>9}", p.unsigned_abs())
            })
            .collect();
        fields.push(
            match self.command {
                CommandAck::Accepted => "K",
                CommandAck::Error => "X",
            }
            .to_owned(),
        );
        fields.push(
            match self.limits {
                LimitAck::Normal => "K",
                LimitAck::Axis1 => "L",
                LimitAck::Axis2 => "M",
                LimitAck::Both => "W",
            }
            .to_owned(),
        );
        fields.push(self.motion.as_str().to_owned());
        put(out, &fields.join(","));
    }

    /// Parse a `Q:` reply line.
    pub fn parse(line: &str) -> Result<Self, String> {
        let fields: Vec<&str> = line.trim().split(',').map(str::trim).collect();
        let n = fields.len();
        if !(4..=MAX_AXIS as usize + 3).contains(&n) {
            return Err(format!(
                "expected 1 to {MAX_AXIS} positions and 3 status letters, got {n} fields"
            ));
        }
        let positions_pulses = fields[..n - 3]
            .iter()
            .enumerate()
            .map(|(i, f)| parse_position(f).ok_or(format!("position {} is not a number", i + 1)))
            .collect::<Result<Vec<_>, _>>()?;
        let command = match fields[n - 3] {
            "K" => CommandAck::Accepted,
            "X" => CommandAck::Error,
            _ => return Err("ACK1 must be K or X".into()),
        };
        let limits = match fields[n - 2] {
            "K" => LimitAck::Normal,
            "L" => LimitAck::Axis1,
            "M" => LimitAck::Axis2,
            "W" => LimitAck::Both,
            _ => return Err("ACK2 must be K, L, M or W".into()),
        };
        let motion = Motion::from_wire(fields[n - 1]).ok_or("ACK3 must be B or R")?;
        Ok(Status {
            positions_pulses,
            command,
            limits,
            motion,
        })
    }
}

/// A position field: optional sign, optional padding spaces, up to 9 digits.
fn parse_position(field: &str) -> Option<i64> {
    let (sign, rest) = match field.as_bytes().first()? {
        b'-' => (-1, &field[1..]),
        b'+' => (1, &field[1..]),
        _ => (1, field),
    };
    let digits = rest.trim_start_matches(' ');
    if digits.is_empty() || digits.len() > 9 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse::<i64>().ok().map(|v| sign * v)
}

/// `Q:`: positions and status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct QueryStatus;

impl ShotCommand for QueryStatus {
    type Reply = Status;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        put(out, "Q:");
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<Status, ShotError> {
        Status::parse(line).map_err(|what| protocol(self.line(), line, what))
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        match request_body("Q:", line)? {
            "" => Ok(QueryStatus),
            _ => Err(bad_request(line, "Q: takes no argument")),
        }
    }
}

/// `!:`: busy or ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct QueryReady;

impl QueryReady {
    /// Device side: the reply line, CR LF included.
    pub fn encode_reply(motion: Motion, out: &mut Vec<u8>) {
        put(out, motion.as_str());
    }
}

impl ShotCommand for QueryReady {
    type Reply = Motion;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        put(out, "!:");
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<Motion, ShotError> {
        Motion::from_wire(line.trim()).ok_or_else(|| protocol(self.line(), line, "expected B or R"))
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        match request_body("!:", line)? {
            "" => Ok(QueryReady),
            _ => Err(bad_request(line, "!: takes no argument")),
        }
    }
}

/// `?:V`: firmware version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct QueryVersion;

impl ShotCommand for QueryVersion {
    type Reply = String;
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), ShotError> {
        put(out, "?:V");
        Ok(())
    }
    fn parse_reply(&self, line: &str) -> Result<String, ShotError> {
        let v = line.trim();
        if v.is_empty() || v == "NG" {
            Err(protocol(self.line(), line, "expected a version string"))
        } else {
            Ok(v.to_owned())
        }
    }
    fn decode(line: &str) -> Result<Self, ShotError> {
        match request_body("?:", line)? {
            "V" => Ok(QueryVersion),
            _ => Err(bad_request(line, "only ?:V is supported")),
        }
    }
}

impl fmt::Display for Motion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Motion::Busy => "busy",
            Motion::Ready => "ready",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn enc<C: ShotCommand>(c: &C) -> Vec<u8> {
        let mut out = Vec::new();
        c.encode(&mut out).unwrap();
        out
    }

    #[test]
    fn request_bytes_from_the_manual() {
        assert_eq!(
            enc(&Home {
                axis: AxisSel::One(1)
            }),
            b"H:1\r\n"
        );
        assert_eq!(enc(&Home { axis: AxisSel::All }), b"H:W\r\n");
        assert_eq!(
            enc(&SetOrigin {
                axis: AxisSel::One(2)
            }),
            b"R:2\r\n"
        );
        assert_eq!(enc(&MoveRelative::one(1, 1000)), b"M:1+P1000\r\n");
        assert_eq!(enc(&MoveRelative::one(2, -250)), b"M:2-P250\r\n");
        assert_eq!(enc(&MoveAbsolute::one(1, 0)), b"A:1+P0\r\n");
        assert_eq!(enc(&MoveAbsolute::one(1, -20000)), b"A:1-P20000\r\n");
        // Both axes in one command, as Sigma Koki's software sends it.
        assert_eq!(enc(&MoveRelative::all(vec![1000, 0])), b"M:W+P1000+P0\r\n");
        assert_eq!(enc(&MoveAbsolute::all(vec![-20, 0])), b"A:W-P20+P0\r\n");
        assert_eq!(enc(&Go), b"G:\r\n");
        assert_eq!(enc(&Stop::Axis(AxisSel::One(1))), b"L:1\r\n");
        assert_eq!(enc(&Stop::Axis(AxisSel::All)), b"L:W\r\n");
        assert_eq!(enc(&Stop::Emergency), b"L:E\r\n");
        assert_eq!(
            enc(&SetSpeed {
                axis: 1,
                min_pps: 100,
                max_pps: 1000,
                accel_ms: 200
            }),
            b"D:1S100F1000R200\r\n"
        );
        assert_eq!(enc(&QueryStatus), b"Q:\r\n");
        assert_eq!(enc(&QueryReady), b"!:\r\n");
        assert_eq!(enc(&QueryVersion), b"?:V\r\n");
    }

    #[test]
    fn refuses_arguments_the_controller_would_misread() {
        let mut out = Vec::new();
        assert!(
            Home {
                axis: AxisSel::One(0)
            }
            .encode(&mut out)
            .is_err()
        );
        assert!(MoveAbsolute::one(5, 1).encode(&mut out).is_err());
        assert!(
            MoveAbsolute::one(1, 1_000_000_000)
                .encode(&mut out)
                .is_err()
        );
        assert!(MoveAbsolute::all(vec![]).encode(&mut out).is_err());
        assert!(MoveAbsolute::all(vec![0; 5]).encode(&mut out).is_err());
        assert!(
            MoveRelative::all(vec![0, 1_000_000_000])
                .encode(&mut out)
                .is_err()
        );
        assert!(
            SetSpeed {
                axis: 1,
                min_pps: 2000,
                max_pps: 1000,
                accel_ms: 1
            }
            .encode(&mut out)
            .is_err()
        );
        assert!(out.is_empty());
    }

    #[test]
    fn parses_replies_as_the_controller_prints_them() {
        assert_eq!(Go.parse_reply("OK").unwrap(), Ack::Ok);
        assert_eq!(Go.parse_reply("NG").unwrap(), Ack::Ng);
        assert!(Go.parse_reply("OKAY").is_err());
        let s = QueryStatus
            .parse_reply("-     1000,        0,K,K,R")
            .unwrap();
        assert_eq!(
            s,
            Status {
                positions_pulses: vec![-1000, 0],
                command: CommandAck::Accepted,
                limits: LimitAck::Normal,
                motion: Motion::Ready,
            }
        );
        let s = QueryStatus
            .parse_reply("+123456789,-       42,X,L,B")
            .unwrap();
        assert_eq!(s.positions_pulses, vec![123_456_789, -42]);
        assert_eq!(s.command, CommandAck::Error);
        assert!(s.limits.at_limit(1) && !s.limits.at_limit(2));
        assert_eq!(s.motion, Motion::Busy);
        assert_eq!(QueryReady.parse_reply("B").unwrap(), Motion::Busy);
        assert_eq!(QueryReady.parse_reply("R").unwrap(), Motion::Ready);
        assert_eq!(QueryVersion.parse_reply("V1.00").unwrap(), "V1.00");
    }

    #[test]
    fn malformed_status_is_a_protocol_error_quoting_the_line() {
        for bad in [
            "",
            "1000,K,K",
            "abc,0,K,K,R",
            "1,2,K,Z,R",
            "1,2,K,K,Q",
            "1,2,3,4,5,K,K,R",
        ] {
            let e = QueryStatus.parse_reply(bad).unwrap_err();
            assert!(e.to_string().contains(&format!("{bad:?}")), "{e}");
        }
    }

    #[test]
    fn device_side_decodes_requests() {
        assert_eq!(
            MoveAbsolute::decode("A:1-P20000\r\n").unwrap(),
            MoveAbsolute::one(1, -20000)
        );
        assert_eq!(
            MoveRelative::decode("M:W+P1000+P0").unwrap(),
            MoveRelative::all(vec![1000, 0])
        );
        assert_eq!(
            MoveAbsolute::decode("A:W-P20+P0\r\n").unwrap(),
            MoveAbsolute::all(vec![-20, 0])
        );
        for bad in [
            "A:W",
            "A:W+P",
            "A:W+P1P2",
            "A:W1+P1",
            "A:W+P1+P2+P3+P4+P5",
            "A:W+1",
        ] {
            assert!(MoveAbsolute::decode(bad).is_err(), "{bad}");
        }
        assert_eq!(Stop::decode("L:E").unwrap(), Stop::Emergency);
        assert_eq!(Home::decode("H:W").unwrap(), Home { axis: AxisSel::All });
        assert!(MoveAbsolute::decode("A:1P20").is_err());
        assert!(MoveAbsolute::decode("A:11+P1").is_err());
        assert!(Go::decode("G:1").is_err());
        assert!(SetSpeed::decode("D:1S1F2").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn moves_and_speeds_round_trip(axis in 1u8..=4, pulses in -MAX_PULSES..=MAX_PULSES,
                                       min in 1u32..=1000, extra in 0u32..=10_000, accel in 0u32..=MAX_ACCEL_MS) {
            let m = MoveAbsolute::one(axis, pulses);
            prop_assert_eq!(MoveAbsolute::decode(std::str::from_utf8(&enc(&m)).unwrap()).unwrap(), m);
            let r = MoveRelative::one(axis, pulses);
            prop_assert_eq!(MoveRelative::decode(std::str::from_utf8(&enc(&r)).unwrap()).unwrap(), r);
            let d = SetSpeed { axis, min_pps: min, max_pps: min + extra, accel_ms: accel };
            prop_assert_eq!(SetSpeed::decode(std::str::from_utf8(&enc(&d)).unwrap()).unwrap(), d);
        }

        #[test]
        fn both_axis_moves_round_trip(values in proptest::collection::vec(-MAX_PULSES..=MAX_PULSES, 1..=4)) {
            let m = MoveAbsolute::all(values.clone());
            prop_assert_eq!(MoveAbsolute::decode(std::str::from_utf8(&enc(&m)).unwrap()).unwrap(), m);
            let r = MoveRelative::all(values);
            prop_assert_eq!(MoveRelative::decode(std::str::from_utf8(&enc(&r)).unwrap()).unwrap(), r);
        }

        #[test]
        fn status_round_trips(positions in proptest::collection::vec(-MAX_PULSES..=MAX_PULSES, 1..=4),
                              c in 0u8..2, l in 0u8..4, m in any::<bool>()) {
            let status = Status {
                positions_pulses: positions,
                command: [CommandAck::Accepted, CommandAck::Error][c as usize],
                limits: [LimitAck::Normal, LimitAck::Axis1, LimitAck::Axis2, LimitAck::Both][l as usize],
                motion: if m { Motion::Busy } else { Motion::Ready },
            };
            let mut wire = Vec::new();
            status.encode(&mut wire);
            prop_assert!(wire.ends_with(b"\r\n"));
            let line = std::str::from_utf8(&wire).unwrap().trim_end_matches(['\r', '\n']);
            prop_assert_eq!(QueryStatus.parse_reply(line).unwrap(), status);
        }
    }
}
