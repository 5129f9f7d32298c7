//! The GCS 2.0 commands the bench uses, one struct each, sans-IO.
//!
//! Every command struct implements [`Command`]: [`encode`](Command::encode)
//! writes the request line the host sends (terminated by LF), and
//! [`decode`](Command::decode) is the device side's parser for the same line (the
//! virtual controller in `bpc-sim` and the round-trip tests use it). Commands
//! that get a reply also implement [`Query`]: [`parse_response`](Query::parse_response)
//! turns the framed reply lines into a typed value and
//! [`encode_response`](Query::encode_response) writes a reply as a controller
//! would.
//!
//! Wire facts (PI GCS 2.0, E-727 family):
//! - a command is a mnemonic, then space-separated arguments, then LF;
//!   set commands take `{<AxisID> <Value>}` pairs: `MOV 1 12.5 2 -3`;
//! - queries end in `?` and take axis (or channel) ids; without ids they
//!   address all axes: `POS? 1 2`;
//! - per-axis replies are `<AxisID>=<Value>`, one line per axis, every line but
//!   the last ending in a space (`1=12.5 \n2=-3\n`);
//! - booleans are `0`/`1`; numbers are printed as decimal or exponent
//!   floating point (`12.5000000`, `+1.25e+01`), both accepted here;
//! - set commands get no reply: the host follows them with `ERR?`;
//! - replies are cp1252 text (`PUN?` answers `1=µrad` with `µ` as byte 0xB5);
//!   the device side encodes them so, and the framer decodes them
//!   ([`CodePage::Cp1252Symbols`]).
//!
//! Invariants: encoding never emits a non-finite number, an empty or
//! whitespace-bearing axis id, or a bare mnemonic where arguments are required
//! (such requests are refused with [`GcsError::InvalidInput`]); parsing never
//! panics and reports the offending reply text.

use std::fmt;
use std::str::FromStr;

use crate::device::Identity;
use crate::gcs::error::{GcsError, GcsErrorCode};
use crate::serial::line::CodePage;

/// A GCS axis or channel identifier (`1`, `2`, `A`, `B`, ...): 1 to 16 ASCII
/// letters, digits or `_`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct AxisId(String);

impl AxisId {
    /// Validate an identifier.
    pub fn new(id: impl Into<String>) -> Result<Self, GcsError> {
        let id = id.into();
        let ok = !id.is_empty()
            && id.len() <= 16
            && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
        if ok {
            Ok(Self(id))
        } else {
            Err(GcsError::InvalidInput(format!(
                "GCS axis id {id:?} must be 1-16 letters, digits or '_'"
            )))
        }
    }

    /// The identifier as sent on the wire.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for AxisId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for AxisId {
    type Err = GcsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// A value that travels as one GCS argument or reply field.
pub trait GcsValue: Sized + Clone + PartialEq + fmt::Debug {
    /// Text of the value as the host sends it, or why it cannot be sent.
    fn to_wire(&self) -> Result<String, String>;
    /// Parse the value as a controller prints it.
    fn from_wire(text: &str) -> Option<Self>;
}

impl GcsValue for f64 {
    fn to_wire(&self) -> Result<String, String> {
        if !self.is_finite() {
            return Err(format!("{self} is not a finite number"));
        }
        let plain = format!("{self}");
        // Keep lines short: tiny or huge magnitudes go out in exponent form.
        Ok(if plain.len() > 24 {
            format!("{self:e}")
        } else {
            plain
        })
    }
    fn from_wire(text: &str) -> Option<Self> {
        text.trim().parse::<f64>().ok().filter(|v| v.is_finite())
    }
}

impl GcsValue for bool {
    fn to_wire(&self) -> Result<String, String> {
        Ok(if *self { "1" } else { "0" }.to_owned())
    }
    fn from_wire(text: &str) -> Option<Self> {
        match text.trim() {
            "1" => Some(true),
            "0" => Some(false),
            _ => None,
        }
    }
}

impl GcsValue for String {
    fn to_wire(&self) -> Result<String, String> {
        let ok = !self.is_empty() && !self.chars().any(|c| c.is_whitespace() || c == '=');
        if ok {
            Ok(self.clone())
        } else {
            Err(format!("{self:?} must be one word without '='"))
        }
    }
    fn from_wire(text: &str) -> Option<Self> {
        let text = text.trim();
        (!text.is_empty()).then(|| text.to_owned())
    }
}

/// A request line the host can send.
pub trait Command: Sized {
    /// The GCS mnemonic, e.g. `MOV` or `POS?`.
    const MNEMONIC: &'static str;
    /// Append the request line, LF included.
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError>;
    /// Device side: decode one request line (without its LF, CR tolerated).
    fn decode(line: &str) -> Result<Self, GcsError>;
    /// The request line as text without the LF, for error messages and logs.
    fn line(&self) -> String {
        let mut out = Vec::new();
        match self.encode(&mut out) {
            Ok(()) => String::from_utf8_lossy(&out).trim_end().to_owned(),
            Err(_) => Self::MNEMONIC.to_owned(),
        }
    }
}

/// A command the controller answers.
pub trait Query: Command {
    /// The typed reply.
    type Response;
    /// Parse the framed reply lines (continuation spaces already removed).
    fn parse_response(&self, lines: &[String]) -> Result<Self::Response, GcsError>;
    /// Device side: write a reply as the controller prints it, LFs included.
    fn encode_response(response: &Self::Response, out: &mut Vec<u8>);
}

fn bad_request(line: &str, what: impl Into<String>) -> GcsError {
    GcsError::BadRequest {
        line: line.to_owned(),
        what: what.into(),
    }
}

fn protocol(command: String, lines: &[String], what: impl Into<String>) -> GcsError {
    GcsError::Protocol {
        command,
        what: what.into(),
        reply: lines.join("\\n"),
    }
}

/// Split a request line into mnemonic and arguments, checking the mnemonic.
fn request_args<'a>(mnemonic: &str, line: &'a str) -> Result<Vec<&'a str>, GcsError> {
    let line = line.trim_end_matches(['\r', '\n']);
    let mut parts = line.split_ascii_whitespace();
    match parts.next() {
        Some(m) if m == mnemonic => Ok(parts.collect()),
        Some(m) => Err(bad_request(line, format!("expected {mnemonic}, got {m}"))),
        None => Err(bad_request(line, "empty line")),
    }
}

fn encode_pairs<V: GcsValue>(
    mnemonic: &str,
    pairs: &[(AxisId, V)],
    allow_empty: bool,
    out: &mut Vec<u8>,
) -> Result<(), GcsError> {
    if pairs.is_empty() && !allow_empty {
        return Err(GcsError::InvalidInput(format!(
            "{mnemonic} needs at least one axis"
        )));
    }
    let mut line = mnemonic.to_owned();
    for (axis, value) in pairs {
        let v = value
            .to_wire()
            .map_err(|e| GcsError::InvalidInput(format!("{mnemonic} {axis}: {e}")))?;
        line.push(' ');
        line.push_str(axis.as_str());
        line.push(' ');
        line.push_str(&v);
    }
    line.push('\n');
    out.extend_from_slice(line.as_bytes());
    Ok(())
}

fn decode_pairs<V: GcsValue>(
    mnemonic: &str,
    line: &str,
    allow_empty: bool,
) -> Result<Vec<(AxisId, V)>, GcsError> {
    let args = request_args(mnemonic, line)?;
    if args.len() % 2 != 0 || (args.is_empty() && !allow_empty) {
        return Err(bad_request(line, "arguments must be <axis> <value> pairs"));
    }
    args.chunks(2)
        .map(|pair| {
            let axis = AxisId::new(pair[0]).map_err(|e| bad_request(line, e.to_string()))?;
            let value = V::from_wire(pair[1])
                .ok_or_else(|| bad_request(line, format!("bad value {:?}", pair[1])))?;
            Ok((axis, value))
        })
        .collect()
}

fn encode_ids(mnemonic: &str, ids: &[AxisId], out: &mut Vec<u8>) {
    let mut line = mnemonic.to_owned();
    for id in ids {
        line.push(' ');
        line.push_str(id.as_str());
    }
    line.push('\n');
    out.extend_from_slice(line.as_bytes());
}

fn decode_ids(mnemonic: &str, line: &str) -> Result<Vec<AxisId>, GcsError> {
    request_args(mnemonic, line)?
        .into_iter()
        .map(|a| AxisId::new(a).map_err(|e| bad_request(line, e.to_string())))
        .collect()
}

/// Parse `<id>=<value>` lines; when `asked` is not empty the reply must name
/// exactly those ids in that order.
fn parse_pairs<V: GcsValue>(
    command: String,
    asked: &[AxisId],
    lines: &[String],
) -> Result<Vec<(AxisId, V)>, GcsError> {
    if lines.is_empty() {
        return Err(protocol(command, lines, "empty reply"));
    }
    if !asked.is_empty() && asked.len() != lines.len() {
        return Err(protocol(
            command,
            lines,
            format!("expected {} lines, got {}", asked.len(), lines.len()),
        ));
    }
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        let Some((id, value)) = l.split_once('=') else {
            return Err(protocol(
                command,
                lines,
                format!("line {} has no '='", i + 1),
            ));
        };
        let id = AxisId::new(id.trim()).map_err(|_| {
            protocol(
                command.clone(),
                lines,
                format!("bad axis id on line {}", i + 1),
            )
        })?;
        if let Some(want) = asked.get(i)
            && *want != id
        {
            return Err(protocol(
                command,
                lines,
                format!("line {} is for axis {id}, expected {want}", i + 1),
            ));
        }
        let value = V::from_wire(value).ok_or_else(|| {
            protocol(
                command.clone(),
                lines,
                format!("bad value on line {}", i + 1),
            )
        })?;
        out.push((id, value));
    }
    Ok(out)
}

fn encode_reply_lines<I: IntoIterator<Item = String>>(lines: I, out: &mut Vec<u8>) {
    let lines: Vec<String> = lines.into_iter().collect();
    for (i, l) in lines.iter().enumerate() {
        out.extend_from_slice(&CodePage::Cp1252Symbols.encode(l));
        if i + 1 < lines.len() {
            out.push(b' ');
        }
        out.push(b'\n');
    }
}

fn encode_pair_reply<V: GcsValue>(pairs: &[(AxisId, V)], out: &mut Vec<u8>) {
    encode_reply_lines(
        pairs.iter().map(|(id, v)| {
            // A device reply never carries a non-finite value; print it anyway
            // rather than panic if a caller hands one in.
            let text = v.to_wire().unwrap_or_else(|_| format!("{v:?}"));
            format!("{id}={text}")
        }),
        out,
    );
}

macro_rules! set_command {
    ($(#[$doc:meta])* $name:ident, $mnemonic:literal, $value:ty, allow_empty = $empty:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name {
            /// `(axis, value)` pairs, sent in this order.
            pub values: Vec<(AxisId, $value)>,
        }

        impl $name {
            /// The command for a single axis.
            pub fn one(axis: AxisId, value: $value) -> Self {
                Self { values: vec![(axis, value)] }
            }
        }

        impl Command for $name {
            const MNEMONIC: &'static str = $mnemonic;
            fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
                encode_pairs(Self::MNEMONIC, &self.values, $empty, out)
            }
            fn decode(line: &str) -> Result<Self, GcsError> {
                Ok(Self { values: decode_pairs(Self::MNEMONIC, line, $empty)? })
            }
        }
    };
}

macro_rules! axis_query {
    ($(#[$doc:meta])* $name:ident, $mnemonic:literal, $value:ty) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq)]
        pub struct $name {
            /// Ids to ask about; empty asks about all of them.
            pub axes: Vec<AxisId>,
        }

        impl $name {
            /// The query for a single id.
            pub fn one(axis: AxisId) -> Self {
                Self { axes: vec![axis] }
            }
        }

        impl Command for $name {
            const MNEMONIC: &'static str = $mnemonic;
            fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
                encode_ids(Self::MNEMONIC, &self.axes, out);
                Ok(())
            }
            fn decode(line: &str) -> Result<Self, GcsError> {
                Ok(Self { axes: decode_ids(Self::MNEMONIC, line)? })
            }
        }

        impl Query for $name {
            type Response = Vec<(AxisId, $value)>;
            fn parse_response(&self, lines: &[String]) -> Result<Self::Response, GcsError> {
                parse_pairs(self.line(), &self.axes, lines)
            }
            fn encode_response(response: &Self::Response, out: &mut Vec<u8>) {
                encode_pair_reply(response, out)
            }
        }
    };
}

set_command!(
    /// `SVO {<AxisID> <0|1>}`: switch the closed-loop servo of axes off or on.
    Svo, "SVO", bool, allow_empty = false
);
set_command!(
    /// `MOV {<AxisID> <Position>}`: closed-loop move to absolute targets, in
    /// the controller's position unit.
    Mov, "MOV", f64, allow_empty = false
);
set_command!(
    /// `MVR {<AxisID> <Distance>}`: closed-loop move relative to the present
    /// target, in the controller's position unit.
    Mvr, "MVR", f64, allow_empty = false
);
set_command!(
    /// `SVA {<AxisID> <Amplitude>}`: open-loop output (piezo voltage) of axes,
    /// in volts; only allowed with the servo off (else error 79).
    Sva, "SVA", f64, allow_empty = false
);
set_command!(
    /// `ATZ [{<AxisID> <LowVoltage>}]`: automatic zero-point calibration; with
    /// no pairs, all axes with their stored low voltage.
    Atz, "ATZ", f64, allow_empty = true
);

axis_query!(
    /// `SVO? [{<AxisID>}]`: servo state per axis.
    SvoQuery, "SVO?", bool
);
axis_query!(
    /// `MOV? [{<AxisID>}]`: commanded target per axis.
    MovQuery, "MOV?", f64
);
axis_query!(
    /// `POS? [{<AxisID>}]`: measured position per axis.
    PosQuery, "POS?", f64
);
axis_query!(
    /// `ONT? [{<AxisID>}]`: on-target state per axis.
    OntQuery, "ONT?", bool
);
axis_query!(
    /// `SVA? [{<AxisID>}]`: last open-loop output command per axis, in volts.
    SvaQuery, "SVA?", f64
);
axis_query!(
    /// `VOL? [{<OutputChannelID>}]`: present output voltage per piezo output
    /// channel, in volts (channel ids, not axis ids).
    VolQuery, "VOL?", f64
);
axis_query!(
    /// `TMN? [{<AxisID>}]`: lower travel limit per axis.
    TmnQuery, "TMN?", f64
);
axis_query!(
    /// `TMX? [{<AxisID>}]`: upper travel limit per axis.
    TmxQuery, "TMX?", f64
);
axis_query!(
    /// `PUN? [{<AxisID>}]`: position unit per axis, as the controller prints
    /// it (`µrad`, `MRAD`, `µm`; see [`angle_units_per_rad`]).
    PunQuery, "PUN?", String
);
axis_query!(
    /// `ATZ? [{<AxisID>}]`: whether the last `ATZ` of an axis completed
    /// successfully (0 while it runs, or if it never ran or failed).
    AtzQuery, "ATZ?", bool
);
axis_query!(
    /// `ONL? [{<OutputChannelID>}]`: whether a piezo channel is in ONLINE mode
    /// (the interface is its control source). E-517/E-616 only.
    OnlQuery, "ONL?", bool
);
set_command!(
    /// `ONL {<OutputChannelID> <Mode>}`: set ONLINE (1, control by the
    /// interface) or OFFLINE (0, control by the front panel / analog input).
    /// E-517/E-616 only.
    Onl, "ONL", bool, allow_empty = false
);

/// Radians → position units for a unit text `PUN?` printed, case-insensitive:
/// `rad`, `mrad`, `µrad`/`urad`, `nrad`, `deg`/`°`. `None` for a unit that is
/// not an angle (`µm`, `mm`, `V`, ...).
pub fn angle_units_per_rad(unit: &str) -> Option<f64> {
    let u = unit.trim().to_lowercase();
    match u.as_str() {
        "rad" => Some(1.0),
        "mrad" => Some(1e3),
        "µrad" | "urad" | "\u{3bc}rad" => Some(1e6),
        "nrad" => Some(1e9),
        "deg" | "°" => Some(180.0 / std::f64::consts::PI),
        _ => None,
    }
}

/// `HLP?`: the controller's command list, one line per command after a
/// header line and before a closing line (PI prints `<mnemonic> <arguments>
/// <description>`; the descriptions may hold cp1252 symbols such as `µ`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Hlp;

impl Hlp {
    /// The mnemonics a `HLP?` reply lists, upper case: the first word of each
    /// line between the header and the closing line (as PI's own library reads
    /// it). A reply of one or two lines has no command lines.
    pub fn mnemonics(lines: &[String]) -> Vec<String> {
        if lines.len() < 3 {
            return Vec::new();
        }
        lines[1..lines.len() - 1]
            .iter()
            .filter_map(|l| l.split_whitespace().next())
            .map(str::to_uppercase)
            .collect()
    }
}

impl Command for Hlp {
    const MNEMONIC: &'static str = "HLP?";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(b"HLP?\n");
        Ok(())
    }
    fn decode(line: &str) -> Result<Self, GcsError> {
        if request_args(Self::MNEMONIC, line)?.is_empty() {
            Ok(Hlp)
        } else {
            Err(bad_request(line, "HLP? takes no arguments"))
        }
    }
}

impl Query for Hlp {
    type Response = Vec<String>;
    fn parse_response(&self, lines: &[String]) -> Result<Vec<String>, GcsError> {
        if lines.is_empty() {
            return Err(protocol(self.line(), lines, "empty reply"));
        }
        Ok(lines.to_vec())
    }
    fn encode_response(lines: &Vec<String>, out: &mut Vec<u8>) {
        encode_reply_lines(lines.iter().cloned(), out);
    }
}

/// `*IDN?`: identification string, `<vendor>, <model>, <serial>, <firmware>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Idn;

impl Command for Idn {
    const MNEMONIC: &'static str = "*IDN?";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(b"*IDN?\n");
        Ok(())
    }
    fn decode(line: &str) -> Result<Self, GcsError> {
        if request_args(Self::MNEMONIC, line)?.is_empty() {
            Ok(Idn)
        } else {
            Err(bad_request(line, "*IDN? takes no arguments"))
        }
    }
}

impl Query for Idn {
    type Response = Identity;
    fn parse_response(&self, lines: &[String]) -> Result<Identity, GcsError> {
        let text = lines.join(" ");
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() < 4 || fields.iter().any(|f| f.is_empty()) {
            return Err(protocol(
                self.line(),
                lines,
                "expected `<vendor>, <model>, <serial>, <firmware>`",
            ));
        }
        // The vendor may itself contain commas: the last three fields are fixed.
        let n = fields.len();
        Ok(Identity {
            vendor: fields[..n - 3].join(", "),
            model: fields[n - 3].to_owned(),
            serial: fields[n - 2].to_owned(),
            firmware: fields[n - 1].to_owned(),
        })
    }
    fn encode_response(id: &Identity, out: &mut Vec<u8>) {
        let line = format!(
            "{}, {}, {}, {}\n",
            id.vendor, id.model, id.serial, id.firmware
        );
        out.extend_from_slice(&CodePage::Cp1252Symbols.encode(&line));
    }
}

/// `SAI?` / `SAI? ALL`: the axis identifiers, one per line (`ALL` includes
/// deactivated axes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sai {
    /// Also list deactivated axes.
    pub all: bool,
}

impl Command for Sai {
    const MNEMONIC: &'static str = "SAI?";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(if self.all { b"SAI? ALL\n" } else { b"SAI?\n" });
        Ok(())
    }
    fn decode(line: &str) -> Result<Self, GcsError> {
        match request_args(Self::MNEMONIC, line)?.as_slice() {
            [] => Ok(Sai { all: false }),
            ["ALL"] => Ok(Sai { all: true }),
            _ => Err(bad_request(line, "SAI? takes nothing or ALL")),
        }
    }
}

impl Query for Sai {
    type Response = Vec<AxisId>;
    fn parse_response(&self, lines: &[String]) -> Result<Vec<AxisId>, GcsError> {
        lines
            .iter()
            .enumerate()
            .map(|(i, l)| {
                AxisId::new(l.trim()).map_err(|_| {
                    protocol(
                        self.line(),
                        lines,
                        format!("line {} is not an axis id", i + 1),
                    )
                })
            })
            .collect()
    }
    fn encode_response(ids: &Vec<AxisId>, out: &mut Vec<u8>) {
        encode_reply_lines(ids.iter().map(|id| id.to_string()), out);
    }
}

/// `ERR?`: read (and clear) the controller's latched error code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrQuery;

impl Command for ErrQuery {
    const MNEMONIC: &'static str = "ERR?";
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), GcsError> {
        out.extend_from_slice(b"ERR?\n");
        Ok(())
    }
    fn decode(line: &str) -> Result<Self, GcsError> {
        if request_args(Self::MNEMONIC, line)?.is_empty() {
            Ok(ErrQuery)
        } else {
            Err(bad_request(line, "ERR? takes no arguments"))
        }
    }
}

impl Query for ErrQuery {
    type Response = GcsErrorCode;
    fn parse_response(&self, lines: &[String]) -> Result<GcsErrorCode, GcsError> {
        match lines {
            [one] => one
                .trim()
                .parse::<i32>()
                .map(GcsErrorCode::from_code)
                .map_err(|_| protocol(self.line(), lines, "expected an integer error code")),
            _ => Err(protocol(self.line(), lines, "expected exactly one line")),
        }
    }
    fn encode_response(code: &GcsErrorCode, out: &mut Vec<u8>) {
        out.extend_from_slice(format!("{}\n", code.code()).as_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ax(s: &str) -> AxisId {
        AxisId::new(s).unwrap()
    }

    fn enc<C: Command>(c: &C) -> Vec<u8> {
        let mut out = Vec::new();
        c.encode(&mut out).unwrap();
        out
    }

    fn lines(s: &[&str]) -> Vec<String> {
        s.iter().map(|l| l.to_string()).collect()
    }

    #[test]
    fn request_bytes_from_the_manual() {
        assert_eq!(enc(&Mov::one(ax("1"), 12.5)), b"MOV 1 12.5\n");
        assert_eq!(
            enc(&Mov {
                values: vec![(ax("A"), 10.0), (ax("B"), -2.25)]
            }),
            b"MOV A 10 B -2.25\n"
        );
        assert_eq!(enc(&Mvr::one(ax("2"), -0.5)), b"MVR 2 -0.5\n");
        assert_eq!(
            enc(&Svo {
                values: vec![(ax("1"), true), (ax("2"), false)]
            }),
            b"SVO 1 1 2 0\n"
        );
        assert_eq!(enc(&Sva::one(ax("1"), 50.0)), b"SVA 1 50\n");
        assert_eq!(enc(&Atz { values: vec![] }), b"ATZ\n");
        assert_eq!(enc(&Atz::one(ax("1"), 0.0)), b"ATZ 1 0\n");
        assert_eq!(
            enc(&PosQuery {
                axes: vec![ax("1"), ax("2")]
            }),
            b"POS? 1 2\n"
        );
        assert_eq!(enc(&PosQuery { axes: vec![] }), b"POS?\n");
        assert_eq!(enc(&MovQuery::one(ax("A"))), b"MOV? A\n");
        assert_eq!(enc(&SvoQuery::one(ax("1"))), b"SVO? 1\n");
        assert_eq!(enc(&OntQuery::one(ax("2"))), b"ONT? 2\n");
        assert_eq!(enc(&SvaQuery::one(ax("1"))), b"SVA? 1\n");
        assert_eq!(enc(&VolQuery::one(ax("3"))), b"VOL? 3\n");
        assert_eq!(enc(&TmnQuery::one(ax("1"))), b"TMN? 1\n");
        assert_eq!(enc(&TmxQuery::one(ax("1"))), b"TMX? 1\n");
        assert_eq!(enc(&Idn), b"*IDN?\n");
        assert_eq!(enc(&Sai { all: false }), b"SAI?\n");
        assert_eq!(enc(&Sai { all: true }), b"SAI? ALL\n");
        assert_eq!(enc(&ErrQuery), b"ERR?\n");
        assert_eq!(enc(&PunQuery::one(ax("1"))), b"PUN? 1\n");
        assert_eq!(enc(&AtzQuery::one(ax("2"))), b"ATZ? 2\n");
        assert_eq!(
            enc(&Onl {
                values: vec![(ax("1"), true), (ax("2"), true)]
            }),
            b"ONL 1 1 2 1\n"
        );
        assert_eq!(enc(&OnlQuery { axes: vec![] }), b"ONL?\n");
        assert_eq!(enc(&Hlp), b"HLP?\n");
    }

    #[test]
    fn units_help_and_cp1252_replies() {
        let r = PunQuery {
            axes: vec![ax("1"), ax("2")],
        }
        .parse_response(&lines(&["1=µrad", "2=MRAD"]))
        .unwrap();
        assert_eq!(r[0].1, "µrad");
        assert_eq!(angle_units_per_rad(&r[0].1), Some(1e6));
        assert_eq!(angle_units_per_rad(&r[1].1), Some(1e3));
        assert_eq!(angle_units_per_rad("µm"), None);
        let mut wire = Vec::new();
        PunQuery::encode_response(&vec![(ax("1"), "µrad".to_owned())], &mut wire);
        assert_eq!(wire, b"1=\xb5rad\n");
        let help = lines(&[
            "The following commands are available:",
            "#7 Request Controller Ready Status",
            "ONL {<Chan> <Mode>} Set Control Mode",
            "pun? [{<AxisID>}] Get Position Unit (µrad)",
            "end of help",
        ]);
        assert_eq!(Hlp::mnemonics(&help), vec!["#7", "ONL", "PUN?"]);
        assert!(Hlp::mnemonics(&help[..2]).is_empty());
        assert_eq!(Hlp.parse_response(&help).unwrap(), help);
    }

    #[test]
    fn refuses_to_encode_what_the_controller_would_misread() {
        let mut out = Vec::new();
        assert!(Mov::one(ax("1"), f64::NAN).encode(&mut out).is_err());
        assert!(Sva::one(ax("1"), f64::INFINITY).encode(&mut out).is_err());
        assert!(Mov { values: vec![] }.encode(&mut out).is_err());
        assert!(out.is_empty(), "nothing written on refusal");
        assert!(AxisId::new("1 2").is_err());
        assert!(AxisId::new("").is_err());
        // Tiny magnitudes use exponent notation instead of 300 digits.
        assert_eq!(enc(&Mov::one(ax("1"), 1e-300)), b"MOV 1 1e-300\n");
    }

    #[test]
    fn parses_replies_as_the_controller_prints_them() {
        let q = PosQuery {
            axes: vec![ax("1"), ax("2")],
        };
        let r = q
            .parse_response(&lines(&["1=12.5000000", "2=-3.2500000e+00"]))
            .unwrap();
        assert_eq!(r, vec![(ax("1"), 12.5), (ax("2"), -3.25)]);
        let r = OntQuery::one(ax("A"))
            .parse_response(&lines(&["A=1"]))
            .unwrap();
        assert_eq!(r, vec![(ax("A"), true)]);
        let r = TmxQuery::one(ax("1"))
            .parse_response(&lines(&["1=+1500.000"]))
            .unwrap();
        assert_eq!(r, vec![(ax("1"), 1500.0)]);
        let sai = Sai::default()
            .parse_response(&lines(&["1", "2", "3"]))
            .unwrap();
        assert_eq!(sai, vec![ax("1"), ax("2"), ax("3")]);
        assert_eq!(
            ErrQuery.parse_response(&lines(&["302"])).unwrap(),
            GcsErrorCode::VoltageOutOfLimits
        );
        let id = Idn
            .parse_response(&lines(&[
                "(c)2015 Physik Instrumente (PI) GmbH & Co. KG, E-727, 0115012345, 13.21.00.09",
            ]))
            .unwrap();
        assert_eq!(id.vendor, "(c)2015 Physik Instrumente (PI) GmbH & Co. KG");
        assert_eq!(id.model, "E-727");
        assert_eq!(id.serial, "0115012345");
        assert_eq!(id.firmware, "13.21.00.09");
    }

    #[test]
    fn wrong_replies_are_protocol_errors_that_quote_the_reply() {
        let q = PosQuery::one(ax("1"));
        let e = q.parse_response(&lines(&["2=1.0"])).unwrap_err();
        assert!(e.to_string().contains("expected 1"), "{e}");
        assert!(e.to_string().contains("2=1.0"), "{e}");
        assert!(q.parse_response(&lines(&["1=abc"])).is_err());
        assert!(q.parse_response(&lines(&["1 1.0"])).is_err());
        assert!(q.parse_response(&lines(&["1=1", "2=2"])).is_err());
        assert!(
            OntQuery::one(ax("1"))
                .parse_response(&lines(&["1=2"]))
                .is_err()
        );
        assert!(ErrQuery.parse_response(&lines(&["x"])).is_err());
        assert!(Idn.parse_response(&lines(&["PI E-727"])).is_err());
    }

    #[test]
    fn device_side_decodes_requests() {
        assert_eq!(Mov::decode("MOV 1 12.5").unwrap(), Mov::one(ax("1"), 12.5));
        assert_eq!(Svo::decode("SVO A 1\r").unwrap(), Svo::one(ax("A"), true));
        assert_eq!(PosQuery::decode("POS?").unwrap(), PosQuery { axes: vec![] });
        assert!(Mov::decode("MOV 1").is_err());
        assert!(Mov::decode("MVR 1 2").is_err());
        assert!(Svo::decode("SVO 1 2").is_err());
        assert!(Sai::decode("SAI? X").is_err());
    }

    fn axis_id() -> impl Strategy<Value = AxisId> {
        "[A-Za-z0-9_]{1,16}".prop_map(|s| AxisId::new(s).unwrap())
    }

    fn finite() -> impl Strategy<Value = f64> {
        prop_oneof![
            -1e6..1e6f64,
            any::<f64>().prop_filter("finite", |v| v.is_finite())
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn mov_and_svo_round_trip_through_the_device_parser(
            pairs in proptest::collection::vec((axis_id(), finite()), 1..5),
            flags in proptest::collection::vec((axis_id(), any::<bool>()), 1..5),
        ) {
            let mov = Mov { values: pairs };
            let line = String::from_utf8(enc(&mov)).unwrap();
            prop_assert!(line.ends_with('\n'));
            prop_assert_eq!(Mov::decode(line.trim_end()).unwrap(), mov);
            let svo = Svo { values: flags };
            let line = String::from_utf8(enc(&svo)).unwrap();
            prop_assert_eq!(Svo::decode(&line).unwrap(), svo);
        }

        #[test]
        fn query_replies_round_trip(
            pairs in proptest::collection::vec((axis_id(), finite()), 1..6),
        ) {
            let q = PosQuery { axes: pairs.iter().map(|(a, _)| a.clone()).collect() };
            let line = String::from_utf8(enc(&q)).unwrap();
            prop_assert_eq!(PosQuery::decode(&line).unwrap(), q.clone());
            let mut wire = Vec::new();
            PosQuery::encode_response(&pairs, &mut wire);
            let mut framer = crate::gcs::framer::GcsFramer::new();
            framer.push(&wire);
            let Some(crate::gcs::framer::GcsEvent::Reply(lines)) = framer.next_event() else {
                return Err(TestCaseError::fail("no reply framed"));
            };
            prop_assert_eq!(q.parse_response(&lines).unwrap(), pairs);
        }

        #[test]
        fn every_set_command_and_query_round_trips(
            pairs in proptest::collection::vec((axis_id(), finite()), 1..4),
            ids in proptest::collection::vec(axis_id(), 0..4),
        ) {
            fn set<C: Command + PartialEq + fmt::Debug>(c: C) -> Result<(), TestCaseError> {
                let line = String::from_utf8(enc(&c)).unwrap();
                prop_assert_eq!(C::decode(&line).unwrap(), c);
                Ok(())
            }
            set(Mvr { values: pairs.clone() })?;
            set(Sva { values: pairs.clone() })?;
            set(Atz { values: pairs.clone() })?;
            set(MovQuery { axes: ids.clone() })?;
            set(OntQuery { axes: ids.clone() })?;
            set(SvoQuery { axes: ids.clone() })?;
            set(SvaQuery { axes: ids.clone() })?;
            set(VolQuery { axes: ids.clone() })?;
            set(TmnQuery { axes: ids.clone() })?;
            set(TmxQuery { axes: ids.clone() })?;
            set(PunQuery { axes: ids.clone() })?;
            set(AtzQuery { axes: ids.clone() })?;
            set(OnlQuery { axes: ids.clone() })?;
            set(Hlp)?;
            set(Sai { all: ids.is_empty() })?;
            set(Idn)?;
            set(ErrQuery)?;
        }

        #[test]
        fn sai_and_idn_replies_round_trip(
            ids in proptest::collection::vec(axis_id(), 1..8),
            fields in proptest::collection::vec("[A-Za-z0-9()&.-]([A-Za-z0-9()&. -]{0,18}[A-Za-z0-9()&.-])?", 4),
        ) {
            let frame = |wire: &[u8]| {
                let mut framer = crate::gcs::framer::GcsFramer::new();
                framer.push(wire);
                match framer.next_event() {
                    Some(crate::gcs::framer::GcsEvent::Reply(lines)) => lines,
                    other => panic!("expected a reply, got {other:?}"),
                }
            };
            let mut wire = Vec::new();
            Sai::encode_response(&ids, &mut wire);
            prop_assert_eq!(Sai::default().parse_response(&frame(&wire)).unwrap(), ids);
            let id = Identity {
                vendor: fields[0].clone(),
                model: fields[1].clone(),
                serial: fields[2].clone(),
                firmware: fields[3].clone(),
            };
            let mut wire = Vec::new();
            Idn::encode_response(&id, &mut wire);
            prop_assert_eq!(Idn.parse_response(&frame(&wire)).unwrap(), id);
        }

        #[test]
        fn err_reply_round_trips(code in any::<i32>()) {
            let mut wire = Vec::new();
            ErrQuery::encode_response(&GcsErrorCode::from_code(code), &mut wire);
            let text = String::from_utf8(wire).unwrap();
            let parsed = ErrQuery.parse_response(&[text.trim_end().to_owned()]).unwrap();
            prop_assert_eq!(parsed.code(), code);
        }

        #[test]
        fn parsers_never_panic(lines in proptest::collection::vec("\\PC{0,30}", 0..5)) {
            let _ = PosQuery::one(AxisId::new("1").unwrap()).parse_response(&lines);
            let _ = Idn.parse_response(&lines);
            let _ = Sai::default().parse_response(&lines);
            let _ = ErrQuery.parse_response(&lines);
            for l in &lines {
                let _ = Mov::decode(l);
                let _ = PosQuery::decode(l);
            }
        }
    }
}
