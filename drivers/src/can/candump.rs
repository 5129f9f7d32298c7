//! `candump` log files: record a CAN session in the format `candump -l` writes
//! and `canplayer` reads, read logs captured on real buses, and replay them.
//!
//! One frame per line, `(SECONDS.FRACTION) IFACE FRAME`, as can-utils'
//! `lib.c` prints it (`sprint_canframe`); the fraction has 6 digits
//! (microseconds, what `candump -l` writes) or 9 (nanoseconds, newer tools):
//!
//! | `FRAME` | what |
//! |---|---|
//! | `123#DEADBEEF` | classic data frame; `ID` 3 hex digits (standard) or 8 (extended) |
//! | `123#1122334455667788_9` | classic, 8 bytes with a raw DLC 9..F after `_` (`len8_dlc`, `candump -8`) |
//! | `123##1DEAD` | CAN FD: `##`, a flags digit (bit 0 BRS, bit 1 ESI, bit 2 FDF), the data |
//! | `123#R`, `123#R5`, `123#R8_9` | remote (RTR) frame, optionally with its DLC (and raw DLC) |
//! | `20000004#0000000000000000` | error frame: an 8-digit id with the error flag `0x20000000` set, the error class in the low bits |
//!
//! ```text
//! (0000000001.000250) vcan0 610#0107010000000000
//! (0000000001.000400) vcan0 190##102010001000100000000010000FFFFFFFFFF7F0100800000
//! ```
//!
//! [`format_line`] and [`parse_line`] are the sans-IO codec: everything a line
//! says is kept in [`LogLine`] (remote and error frames, ESI, the raw DLC, the
//! time stamp's precision), so a parsed line formats back to the same text.
//! [`parse_log`] parses a whole log and keeps going past a bad line (it is
//! reported with its line number, the rest is kept). [`replay`] sends a log's
//! data frames on any [`CanBus`] and says which lines it could not send
//! (remote and error frames: a [`CanBus`] carries data frames) and what it
//! could not reproduce (ESI, a raw DLC). [`Recorder`] wraps any [`CanBus`] and
//! logs what it sends and receives; a logged session can also be fed, parsed
//! back, to the decoders the drivers use (the vcan suite does it with the ADC
//! stream reassembler).

use std::fmt::{self, Write as _};
use std::time::Duration;

use super::{CanBus, CanError, CanFilter, CanFrame, CanId};

/// SocketCAN's error-frame flag in a `can_id` word (`CAN_ERR_FLAG`).
pub const ERR_FLAG: u32 = 0x2000_0000;
/// The error-class bits of an error frame's `can_id` (`CAN_ERR_MASK`).
pub const ERR_MASK: u32 = 0x1FFF_FFFF;

/// The CAN FD flags digit: bit-rate switch (`CANFD_BRS`).
pub const FD_FLAG_BRS: u8 = 0x1;
/// The CAN FD flags digit: error state indicator (`CANFD_ESI`).
pub const FD_FLAG_ESI: u8 = 0x2;
/// The CAN FD flags digit: FD frame (`CANFD_FDF`, set by newer kernels).
pub const FD_FLAG_FDF: u8 = 0x4;

/// What one log line carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogFrame {
    /// A classic or CAN FD data frame.
    Data {
        /// The frame (its BRS bit is the flags digit's bit 0).
        frame: CanFrame,
        /// CAN FD: the whole flags digit as logged (BRS, ESI, FDF); 0 for classic frames.
        fd_flags: u8,
        /// Classic frames of 8 bytes: the raw DLC 9..=15 the line gave after `_`.
        len8_dlc: Option<u8>,
    },
    /// A remote transmission request.
    Remote {
        /// The identifier.
        id: CanId,
        /// The requested length (DLC 0..=8).
        dlc: u8,
        /// With `dlc` 8: the raw DLC 9..=15 the line gave after `_`.
        len8_dlc: Option<u8>,
    },
    /// An error frame (made by a controller, never sent by a node).
    Error {
        /// The error class: the `can_id` word without [`ERR_FLAG`] (`CAN_ERR_*` bits).
        class: u32,
        /// The error details (`data[0..8]` of `linux/can/error.h`), as logged.
        data: Vec<u8>,
    },
}

impl LogFrame {
    /// The data frame, if this is one.
    pub fn as_data(&self) -> Option<&CanFrame> {
        match self {
            LogFrame::Data { frame, .. } => Some(frame),
            _ => None,
        }
    }

    /// A plain data frame (no ESI, no raw DLC), as a [`Recorder`] logs it.
    pub fn data(frame: CanFrame) -> LogFrame {
        LogFrame::Data {
            frame,
            fd_flags: if frame.is_fd() {
                u8::from(frame.is_brs())
            } else {
                0
            },
            len8_dlc: None,
        }
    }
}

/// How many fraction digits a time stamp has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StampPrecision {
    /// Six digits: microseconds (`candump -l`).
    #[default]
    Micros,
    /// Nine digits: nanoseconds.
    Nanos,
}

/// One line of a log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Time stamp (seconds since an epoch of the recorder's choice).
    pub timestamp: Duration,
    /// How the time stamp is written (a parsed line keeps its own).
    pub precision: StampPrecision,
    /// Interface name as recorded (`vcan0`, `can0`, a loopback bus name).
    pub interface: String,
    /// The frame.
    pub frame: LogFrame,
}

/// A line that is not a `candump` log line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("column {column}: {message}")]
pub struct ParseError {
    /// 1-based column of the problem.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

fn err(column: usize, message: impl Into<String>) -> ParseError {
    ParseError {
        column,
        message: message.into(),
    }
}

fn hex_digit(d: u8) -> char {
    char::from(b"0123456789ABCDEF"[usize::from(d & 0xF)])
}

/// Format a line (no trailing newline), as can-utils prints it.
pub fn format_line(line: &LogLine) -> String {
    let mut s = match line.precision {
        StampPrecision::Micros => format!(
            "({:010}.{:06}) {} ",
            line.timestamp.as_secs(),
            line.timestamp.subsec_micros(),
            line.interface
        ),
        StampPrecision::Nanos => format!(
            "({:010}.{:09}) {} ",
            line.timestamp.as_secs(),
            line.timestamp.subsec_nanos(),
            line.interface
        ),
    };
    let id_text = |s: &mut String, id: CanId| match id {
        CanId::Standard(id) => {
            let _ = write!(s, "{id:03X}");
        }
        CanId::Extended(id) => {
            let _ = write!(s, "{id:08X}");
        }
    };
    match &line.frame {
        LogFrame::Data {
            frame,
            fd_flags,
            len8_dlc,
        } => {
            id_text(&mut s, frame.id());
            if frame.is_fd() {
                s.push_str("##");
                s.push(hex_digit(*fd_flags));
            } else {
                s.push('#');
            }
            for b in frame.data() {
                let _ = write!(s, "{b:02X}");
            }
            if let Some(dlc) = len8_dlc {
                s.push('_');
                s.push(hex_digit(*dlc));
            }
        }
        LogFrame::Remote { id, dlc, len8_dlc } => {
            id_text(&mut s, *id);
            s.push_str("#R");
            if *dlc > 0 {
                s.push(hex_digit(*dlc));
            }
            if let Some(raw) = len8_dlc {
                s.push('_');
                s.push(hex_digit(*raw));
            }
        }
        LogFrame::Error { class, data } => {
            let _ = write!(s, "{:08X}#", class | ERR_FLAG);
            for b in data {
                let _ = write!(s, "{b:02X}");
            }
        }
    }
    s
}

/// Hex bytes, optionally separated by `.` (cansend's syntax, which canplayer
/// accepts too). `column` is where `text` starts.
fn hex_bytes(text: &str, column: usize) -> Result<Vec<u8>, ParseError> {
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'.' {
            i += 1;
            continue;
        }
        let pair = text.get(i..i + 2).filter(|p| p.len() == 2);
        let Some(pair) = pair else {
            return Err(err(column + i, "odd number of hex digits in the data"));
        };
        let b = u8::from_str_radix(pair, 16)
            .ok()
            .filter(|_| pair.bytes().all(|c| c.is_ascii_hexdigit()))
            .ok_or_else(|| err(column + i, format!("`{pair}` is not a hex byte")))?;
        out.push(b);
        i += 2;
    }
    Ok(out)
}

/// Split an optional `_X` raw-DLC suffix off a classic body; the digit must
/// be 9..=F and only follows 8 data bytes (or `R8`).
fn raw_dlc_suffix(body: &str, column: usize) -> Result<(&str, Option<u8>), ParseError> {
    let Some(at) = body.find('_') else {
        return Ok((body, None));
    };
    let digit = &body[at + 1..];
    let raw = (digit.len() == 1)
        .then(|| u8::from_str_radix(digit, 16).ok())
        .flatten()
        .filter(|d| (9..=15).contains(d))
        .ok_or_else(|| {
            err(
                column + at + 1,
                format!("raw DLC `_{digit}` must be one hex digit 9..F"),
            )
        })?;
    Ok((&body[..at], Some(raw)))
}

fn parse_frame(text: &str, col: usize) -> Result<LogFrame, ParseError> {
    let hash = text.find('#').ok_or_else(|| err(col, "expected ID#DATA"))?;
    let id_text = &text[..hash];
    let raw = u32::from_str_radix(id_text, 16)
        .ok()
        .filter(|_| id_text.bytes().all(|c| c.is_ascii_hexdigit()))
        .ok_or_else(|| err(col, format!("`{id_text}` is not a hex identifier")))?;
    let body = &text[hash + 1..];
    let body_col = col + hash + 1;
    if id_text.len() == 8 && raw & ERR_FLAG != 0 {
        if raw & !(ERR_FLAG | ERR_MASK) != 0 {
            return Err(err(
                col,
                format!("`{id_text}` has flags above the error flag; not a can_id word"),
            ));
        }
        if body.starts_with(['#', 'R', 'r']) {
            return Err(err(body_col, "an error frame carries classic data only"));
        }
        let data = hex_bytes(body, body_col)?;
        if data.len() > 8 {
            return Err(err(
                body_col,
                format!("{} bytes do not fit an error frame (max 8)", data.len()),
            ));
        }
        return Ok(LogFrame::Error {
            class: raw & ERR_MASK,
            data,
        });
    }
    let id = match id_text.len() {
        3 => CanId::standard(raw as u16),
        8 => CanId::extended(raw),
        _ => None,
    }
    .ok_or_else(|| {
        err(
            col,
            format!("identifier `{id_text}` must be 3 (standard) or 8 (extended) hex digits"),
        )
    })?;
    if let Some(fd) = body.strip_prefix('#') {
        let flags = fd
            .chars()
            .next()
            .and_then(|c| c.to_digit(16))
            .ok_or_else(|| err(body_col + 1, "expected the FD flags digit after `##`"))?
            as u8;
        if flags & !(FD_FLAG_BRS | FD_FLAG_ESI | FD_FLAG_FDF) != 0 {
            return Err(err(
                body_col + 1,
                format!("FD flags digit `{flags:X}` has bits other than BRS, ESI and FDF"),
            ));
        }
        let data = hex_bytes(&fd[1..], body_col + 2)?;
        let frame = CanFrame::fd(id, &data, flags & FD_FLAG_BRS != 0)
            .map_err(|e| err(col, e.to_string()))?;
        return Ok(LogFrame::Data {
            frame,
            fd_flags: flags,
            len8_dlc: None,
        });
    }
    if let Some(rtr) = body.strip_prefix(['R', 'r']) {
        let (dlc_text, len8_dlc) = raw_dlc_suffix(rtr, body_col + 1)?;
        let dlc = match dlc_text {
            "" => 0,
            d => u8::from_str_radix(d, 16)
                .ok()
                .filter(|&v| d.len() == 1 && v <= 8)
                .ok_or_else(|| {
                    err(
                        body_col + 1,
                        format!("remote frame DLC `{d}` must be one digit 0..8"),
                    )
                })?,
        };
        if len8_dlc.is_some() && dlc != 8 {
            return Err(err(body_col + 1, "a raw DLC follows only `R8`"));
        }
        return Ok(LogFrame::Remote { id, dlc, len8_dlc });
    }
    let (data_text, len8_dlc) = raw_dlc_suffix(body, body_col)?;
    let data = hex_bytes(data_text, body_col)?;
    if len8_dlc.is_some() && data.len() != 8 {
        return Err(err(
            body_col,
            format!("a raw DLC follows only 8 data bytes, found {}", data.len()),
        ));
    }
    let frame = CanFrame::classic(id, &data).map_err(|e| err(col, e.to_string()))?;
    Ok(LogFrame::Data {
        frame,
        fd_flags: 0,
        len8_dlc,
    })
}

/// Parse one line (surrounding whitespace ignored).
pub fn parse_line(line: &str) -> Result<LogLine, ParseError> {
    let lead = line.len() - line.trim_start().len();
    let line = line.trim();
    if !line.is_ascii() {
        return Err(err(lead + 1, "a candump line is plain ASCII"));
    }
    let rest = line
        .strip_prefix('(')
        .ok_or_else(|| err(lead + 1, "expected `(` before the time stamp"))?;
    let close = rest
        .find(')')
        .ok_or_else(|| err(lead + 2, "expected `)` after the time stamp"))?;
    let stamp = &rest[..close];
    let (secs_text, frac) = stamp
        .split_once('.')
        .ok_or_else(|| err(lead + 2, "time stamp must be SECONDS.FRACTION"))?;
    let secs: u64 = secs_text
        .parse()
        .ok()
        .filter(|_| secs_text.bytes().all(|b| b.is_ascii_digit()))
        .ok_or_else(|| err(lead + 2, format!("bad seconds `{secs_text}`")))?;
    let frac_col = lead + 3 + secs_text.len();
    if !frac.bytes().all(|b| b.is_ascii_digit()) {
        return Err(err(frac_col, "the fraction must be digits"));
    }
    let (precision, nanos) = match frac.len() {
        6 => (
            StampPrecision::Micros,
            frac.parse::<u32>().unwrap_or(0) * 1000,
        ),
        9 => (StampPrecision::Nanos, frac.parse::<u32>().unwrap_or(0)),
        _ => {
            return Err(err(
                frac_col,
                "the fraction must be 6 digits (microseconds) or 9 (nanoseconds)",
            ));
        }
    };
    let after = &rest[close + 1..];
    let mut fields = after.split_whitespace();
    let interface = fields
        .next()
        .ok_or_else(|| err(lead + close + 3, "missing interface name"))?;
    let frame_text = fields
        .next()
        .ok_or_else(|| err(lead + close + 3, "missing frame"))?;
    // The frame follows the interface name: search after it.
    let iface_end = line.find(interface).unwrap_or(0) + interface.len();
    let frame_col = lead + 1 + iface_end + line[iface_end..].find(frame_text).unwrap_or(0);
    let frame = parse_frame(frame_text, frame_col)?;
    Ok(LogLine {
        timestamp: Duration::new(secs, nanos),
        precision,
        interface: interface.to_string(),
        frame,
    })
}

/// A line of a log that did not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}, {error} (in {text:?})")]
pub struct RejectedLine {
    /// 1-based line number.
    pub line: usize,
    /// The line as it was.
    pub text: String,
    /// What is wrong with it.
    pub error: ParseError,
}

/// A parsed log: every line that parsed, and every line that did not.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ParsedLog {
    /// The lines that parsed, in order.
    pub lines: Vec<LogLine>,
    /// The 1-based line number of each entry of `lines`.
    pub line_numbers: Vec<usize>,
    /// The lines that did not parse (blank lines are not counted).
    pub rejected: Vec<RejectedLine>,
}

/// Parse a whole log. A bad line never rejects the log: it is reported in
/// [`ParsedLog::rejected`] with its line number and the others are kept.
pub fn parse_log(text: &str) -> ParsedLog {
    let mut log = ParsedLog::default();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match parse_line(l) {
            Ok(line) => {
                log.lines.push(line);
                log.line_numbers.push(i + 1);
            }
            Err(error) => log.rejected.push(RejectedLine {
                line: i + 1,
                text: l.to_owned(),
                error,
            }),
        }
    }
    log
}

/// What [`replay`] did with a log line it could not send as logged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReplayNote {
    /// Not sent: a remote frame ([`CanBus`] carries data frames).
    SkippedRemote,
    /// Not sent: an error frame (a controller reports these, nobody sends them).
    SkippedError,
    /// Sent without the ESI flag (the transmitter's error state, which a
    /// sender cannot set).
    EsiNotReproduced,
    /// Sent with DLC 8 instead of the logged raw DLC.
    RawDlcNotReproduced(u8),
}

impl fmt::Display for ReplayNote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReplayNote::SkippedRemote => f.write_str(
                "not sent: a remote (RTR) frame; the bus interface sends data frames only",
            ),
            ReplayNote::SkippedError => f.write_str(
                "not sent: an error frame is reported by a CAN controller, it cannot be sent",
            ),
            ReplayNote::EsiNotReproduced => f.write_str(
                "sent without ESI: the error state indicator is the transmitter's, not settable",
            ),
            ReplayNote::RawDlcNotReproduced(d) => {
                write!(f, "sent with DLC 8: the raw DLC {d:X} is not reproduced")
            }
        }
    }
}

/// The outcome of a [`replay`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ReplayReport {
    /// Frames sent.
    pub sent: usize,
    /// Per index into the replayed lines: what could not be sent as logged.
    pub notes: Vec<(usize, ReplayNote)>,
}

impl ReplayReport {
    /// Lines that were not sent at all.
    pub fn skipped(&self) -> usize {
        self.notes
            .iter()
            .filter(|(_, n)| matches!(n, ReplayNote::SkippedRemote | ReplayNote::SkippedError))
            .count()
    }
}

/// Send every data frame of `lines` on `bus`, in order and without the logged
/// timing (as `canplayer -t`); remote and error frames are skipped, and each
/// line not sent exactly as logged is noted in the report. Stops at the first
/// send error.
pub async fn replay<B: CanBus>(bus: &mut B, lines: &[LogLine]) -> Result<ReplayReport, CanError> {
    let mut report = ReplayReport::default();
    for (i, line) in lines.iter().enumerate() {
        match &line.frame {
            LogFrame::Remote { .. } => report.notes.push((i, ReplayNote::SkippedRemote)),
            LogFrame::Error { .. } => report.notes.push((i, ReplayNote::SkippedError)),
            LogFrame::Data {
                frame,
                fd_flags,
                len8_dlc,
            } => {
                bus.send(frame).await?;
                report.sent += 1;
                if fd_flags & FD_FLAG_ESI != 0 {
                    report.notes.push((i, ReplayNote::EsiNotReproduced));
                }
                if let Some(d) = len8_dlc {
                    report.notes.push((i, ReplayNote::RawDlcNotReproduced(*d)));
                }
            }
        }
    }
    Ok(report)
}

/// Direction of a recorded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Sent by this socket.
    Tx,
    /// Received by this socket.
    Rx,
}

/// A [`CanBus`] that records every frame it sends and receives.
pub struct Recorder<B> {
    inner: B,
    start: tokio::time::Instant,
    log: Vec<(Direction, LogLine)>,
}

impl<B: CanBus> Recorder<B> {
    /// Record `inner`; time stamps count from now.
    pub fn new(inner: B) -> Self {
        Recorder {
            inner,
            start: tokio::time::Instant::now(),
            log: Vec::new(),
        }
    }

    fn note(&mut self, direction: Direction, frame: &CanFrame) {
        self.log.push((
            direction,
            LogLine {
                timestamp: self.start.elapsed(),
                precision: StampPrecision::Micros,
                interface: self.inner.bus_name().to_string(),
                frame: LogFrame::data(*frame),
            },
        ));
    }

    /// Everything recorded so far, in order, with its direction.
    pub fn entries(&self) -> &[(Direction, LogLine)] {
        &self.log
    }

    /// The session as a `candump -l` log (both directions, as a bus monitor sees them).
    pub fn to_log(&self) -> String {
        let mut s = String::new();
        for (_, line) in &self.log {
            s.push_str(&format_line(line));
            s.push('\n');
        }
        s
    }
}

impl<B: CanBus> CanBus for Recorder<B> {
    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.inner.send(frame).await?;
        self.note(Direction::Tx, frame);
        Ok(())
    }

    async fn recv(&mut self) -> Result<CanFrame, CanError> {
        let frame = self.inner.recv().await?;
        self.note(Direction::Rx, &frame);
        Ok(frame)
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        self.inner.set_filters(filters)
    }

    fn bus_name(&self) -> &str {
        self.inner.bus_name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(s: &str) -> LogLine {
        parse_line(s).unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    fn data(l: &LogLine) -> &CanFrame {
        l.frame.as_data().expect("a data frame")
    }

    #[test]
    fn classic_fd_and_extended_lines_as_candump_writes_them() {
        let l = line("(1436509052.249713) vcan0 123#DEADBEEF");
        assert_eq!(l.timestamp, Duration::new(1436509052, 249_713_000));
        assert_eq!(l.precision, StampPrecision::Micros);
        assert_eq!(l.interface, "vcan0");
        assert_eq!(data(&l).id(), CanId::Standard(0x123));
        assert_eq!(data(&l).data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
        assert!(!data(&l).is_fd());
        assert_eq!(format_line(&l), "(1436509052.249713) vcan0 123#DEADBEEF");

        let l = line("(0000000001.000400) can1 1F334455##1112233");
        assert_eq!(data(&l).id(), CanId::Extended(0x1F33_4455));
        assert!(data(&l).is_fd() && data(&l).is_brs());
        assert_eq!(data(&l).data(), &[0x11, 0x22, 0x33]);
        assert_eq!(
            format_line(&l),
            "(0000000001.000400) can1 1F334455##1112233"
        );

        let l = line("(0000000002.000000) vcan0 080#");
        assert!(data(&l).is_empty());
    }

    #[test]
    fn the_module_doc_examples_parse() {
        let l = line("(0000000001.000250) vcan0 610#0107010000000000");
        assert_eq!(data(&l).len(), 8);
        let l = line(
            "(0000000001.000400) vcan0 190##102010001000100000000010000FFFFFFFFFF7F0100800000",
        );
        // PROTOCOL.md §3.4's example: 24 bytes, a valid FD length.
        assert_eq!(data(&l).len(), 24);
        assert!(data(&l).is_brs());
        assert_eq!(&data(&l).data()[..4], &[0x02, 0x01, 0x00, 0x01]);
    }

    #[test]
    fn remote_frames_with_and_without_dlc() {
        let l = line("(1.000000) vcan0 123#R");
        assert_eq!(
            l.frame,
            LogFrame::Remote {
                id: CanId::Standard(0x123),
                dlc: 0,
                len8_dlc: None
            }
        );
        assert_eq!(format_line(&l), "(0000000001.000000) vcan0 123#R");
        let l = line("(1.000000) vcan0 123#R5");
        assert!(matches!(l.frame, LogFrame::Remote { dlc: 5, .. }));
        assert!(format_line(&l).ends_with(" 123#R5"));
        let l = line("(1.000000) vcan0 12345678#R8_A");
        assert_eq!(
            l.frame,
            LogFrame::Remote {
                id: CanId::Extended(0x1234_5678),
                dlc: 8,
                len8_dlc: Some(10)
            }
        );
        assert!(format_line(&l).ends_with(" 12345678#R8_A"));
        assert!(l.frame.as_data().is_none());
    }

    #[test]
    fn error_frames_keep_their_class_and_data() {
        // CAN_ERR_CRTL (0x4) with CAN_ERR_CRTL_RX_WARNING (0x04) in data[1].
        let l = line("(1700000000.123456) can0 20000004#0004000000000000");
        assert_eq!(
            l.frame,
            LogFrame::Error {
                class: 0x4,
                data: vec![0, 4, 0, 0, 0, 0, 0, 0]
            }
        );
        assert_eq!(
            format_line(&l),
            "(1700000000.123456) can0 20000004#0004000000000000"
        );
        // Bus-off (CAN_ERR_BUSOFF 0x40).
        assert!(matches!(
            line("(1.000000) can0 20000040#0000000000000000").frame,
            LogFrame::Error { class: 0x40, .. }
        ));
    }

    #[test]
    fn raw_dlc_esi_fdf_nanoseconds_and_dots() {
        let l = line("(1.000000) can0 123#1122334455667788_9");
        assert!(matches!(
            l.frame,
            LogFrame::Data {
                len8_dlc: Some(9),
                ..
            }
        ));
        assert!(format_line(&l).ends_with(" 123#1122334455667788_9"));
        // ESI (bit 1) with BRS: kept, and written back.
        let l = line("(1.000000) can0 123##3AABB");
        assert!(matches!(l.frame, LogFrame::Data { fd_flags: 3, .. }));
        assert!(data(&l).is_brs());
        assert!(format_line(&l).ends_with(" 123##3AABB"));
        // FDF (bit 2), as newer kernels report FD frames.
        let l = line("(1.000000) can0 123##5AABB");
        assert!(matches!(l.frame, LogFrame::Data { fd_flags: 5, .. }));
        let l = line("(1700000000.123456789) can0 123#00");
        assert_eq!(l.timestamp, Duration::new(1_700_000_000, 123_456_789));
        assert_eq!(l.precision, StampPrecision::Nanos);
        assert_eq!(format_line(&l), "(1700000000.123456789) can0 123#00");
        // cansend's separators.
        assert_eq!(
            data(&line("(1.000000) can0 123#11.22.33")).data(),
            &[0x11, 0x22, 0x33]
        );
    }

    #[test]
    fn bad_lines_say_where() {
        let e = |s: &str| parse_line(s).unwrap_err().to_string();
        assert_eq!(
            e("1436509052.249713 vcan0 123#00"),
            "column 1: expected `(` before the time stamp"
        );
        assert_eq!(
            e("(1.5) vcan0 123#00"),
            "column 4: the fraction must be 6 digits (microseconds) or 9 (nanoseconds)"
        );
        assert_eq!(
            e("(1.000000) vcan0 12#00"),
            "column 18: identifier `12` must be 3 (standard) or 8 (extended) hex digits"
        );
        assert_eq!(
            e("(1.000000) vcan0 123#0G"),
            "column 22: `0G` is not a hex byte"
        );
        assert_eq!(
            e("(1.000000) vcan0 123#R9"),
            "column 23: remote frame DLC `9` must be one digit 0..8"
        );
        assert_eq!(
            e("(1.000000) vcan0 123#0011_9"),
            "column 22: a raw DLC follows only 8 data bytes, found 2"
        );
        assert_eq!(
            e("(1.000000) vcan0 123#1122334455667788_8"),
            "column 39: raw DLC `_8` must be one hex digit 9..F"
        );
        assert_eq!(
            e("(1.000000) vcan0 123##8AA"),
            "column 23: FD flags digit `8` has bits other than BRS, ESI and FDF"
        );
        assert_eq!(
            e("(1.000000) vcan0 123##1001122334455667788"),
            "column 18: 9 bytes is not a valid CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64)"
        );
        assert_eq!(
            e("(1.000000) vcan0 60000000#00"),
            "column 18: `60000000` has flags above the error flag; not a can_id word"
        );
        assert_eq!(
            e("(1.000000) vcan0 123#000000000000000000"),
            "column 18: 9 bytes do not fit a classic frame (max 8)"
        );
    }

    #[test]
    fn one_odd_line_never_rejects_the_log() {
        let log = parse_log(
            "(1.000000) vcan0 123#00\n\n(x.000000) vcan0 123#00\n(1.000001) vcan0 124#R\n(1.000002) vcan0 20000080#0000000000000000\n",
        );
        assert_eq!(log.lines.len(), 3);
        assert_eq!(log.line_numbers, vec![1, 4, 5]);
        assert_eq!(log.rejected.len(), 1);
        let r = &log.rejected[0];
        assert_eq!(r.line, 3);
        assert_eq!(
            r.to_string(),
            "line 3, column 2: bad seconds `x` (in \"(x.000000) vcan0 123#00\")"
        );
    }

    #[tokio::test]
    async fn replay_sends_data_skips_what_cannot_be_sent_and_says_so() {
        use crate::can::{LoopbackBus, OpenOptions};
        let bus = LoopbackBus::named("candump-replay");
        let mut tx = bus.open(&OpenOptions::fd());
        let mut rx = bus.open(&OpenOptions::fd());
        let log = parse_log(
            "(1.000000) vcan0 123#R5\n(1.000001) vcan0 124#1122334455667788_9\n(1.000002) vcan0 20000004#0004000000000000\n(1.000003) vcan0 125##3AABB\n",
        );
        assert!(log.rejected.is_empty());
        let report = replay(&mut tx, &log.lines).await.unwrap();
        assert_eq!(report.sent, 2);
        assert_eq!(report.skipped(), 2);
        assert_eq!(
            report.notes,
            vec![
                (0, ReplayNote::SkippedRemote),
                (1, ReplayNote::RawDlcNotReproduced(9)),
                (2, ReplayNote::SkippedError),
                (3, ReplayNote::EsiNotReproduced),
            ]
        );
        assert!(report.notes[0].1.to_string().contains("remote"));
        let a = rx.recv().await.unwrap();
        assert_eq!(a.id(), CanId::Standard(0x124));
        assert_eq!(a.len(), 8);
        let b = rx.recv().await.unwrap();
        assert_eq!(
            (b.id(), b.is_fd(), b.is_brs()),
            (CanId::Standard(0x125), true, true)
        );
        assert_eq!(b.data(), &[0xAA, 0xBB]);
    }

    fn any_line() -> impl proptest::strategy::Strategy<Value = LogLine> {
        use proptest::prelude::*;
        let id = (any::<bool>(), 0u32..0x2000_0000).prop_map(|(ext, raw)| {
            if ext {
                CanId::Extended(raw)
            } else {
                CanId::Standard((raw & 0x7FF) as u16)
            }
        });
        let frame = prop_oneof![
            (
                id.clone(),
                any::<bool>(),
                0u8..8,
                proptest::collection::vec(any::<u8>(), 0..=64),
                proptest::option::of(9u8..=15),
            )
                .prop_map(|(id, fd, flags, data, raw)| {
                    if fd {
                        let frame = CanFrame::fd_padded(id, &data, flags & 1 == 1).unwrap();
                        LogFrame::Data {
                            frame,
                            fd_flags: flags,
                            len8_dlc: None,
                        }
                    } else {
                        let n = if raw.is_some() { 8 } else { data.len().min(8) };
                        let mut bytes = data.clone();
                        bytes.resize(bytes.len().max(n), 0);
                        let frame = CanFrame::classic(id, &bytes[..n]).unwrap();
                        LogFrame::Data {
                            frame,
                            fd_flags: 0,
                            len8_dlc: raw,
                        }
                    }
                }),
            (id, 0u8..=8, proptest::option::of(9u8..=15)).prop_map(|(id, dlc, raw)| {
                LogFrame::Remote {
                    id,
                    dlc,
                    len8_dlc: if dlc == 8 { raw } else { None },
                }
            }),
            (
                0u32..=ERR_MASK,
                proptest::collection::vec(any::<u8>(), 0..=8)
            )
                .prop_map(|(class, data)| LogFrame::Error { class, data }),
        ];
        (
            0u64..10_000_000_000,
            0u32..1_000_000_000,
            any::<bool>(),
            frame,
        )
            .prop_map(|(secs, nanos, ns, frame)| LogLine {
                timestamp: Duration::new(secs, if ns { nanos } else { nanos / 1000 * 1000 }),
                precision: if ns {
                    StampPrecision::Nanos
                } else {
                    StampPrecision::Micros
                },
                interface: "vcan0".into(),
                frame,
            })
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        #[test]
        fn format_then_parse_is_identity(l in any_line()) {
            let text = format_line(&l);
            proptest::prop_assert_eq!(parse_line(&text).unwrap(), l);
        }

        #[test]
        fn parsing_never_panics(s in "\\PC{0,80}") {
            let _ = parse_line(&s);
        }

        #[test]
        fn a_parsed_line_formats_back_to_a_line_that_parses_the_same(s in "\\([0-9]{1,10}\\.[0-9]{6}\\) vcan0 [0-9A-F]{3,8}#{1,2}[0-9A-FR_]{0,20}") {
            if let Ok(l) = parse_line(&s) {
                proptest::prop_assert_eq!(parse_line(&format_line(&l)).unwrap(), l);
            }
        }
    }
}
