//! Optosigma / Sigma Koki SHOT stage controllers (SHOT-702, SHOT-302GS,
//! SHOT-304GS): codec and driver.
//!
//! The PSD calibration moves a translation stage on RS-232 with the SHOT ASCII
//! command set. As for GCS, the protocol core is sans-IO:
//!
//! - [`codec`]: one struct per command with `encode` / `parse_reply` (and the
//!   device-side `decode` the simulator uses); lines are split by
//!   [`crate::serial::line::LineSplitter`];
//! - [`driver`]: the tokio shell implementing
//!   [`TranslationStage`](crate::device::TranslationStage) with pulses ↔ metres
//!   conversion, travel and pulse limits checked before sending, both-axis
//!   (`W`) moves, busy polling with a deadline, timeouts, reconnects and
//!   counters;
//! - [`model`]: per controller model the line settings (the SHOT-702 talks at
//!   38400 Bd with RTS/CTS), axis count and pulse range the driver relies on.
//!
//! # Example
//!
//! ```no_run
//! use bpc_drivers::device::TranslationStage;
//! use bpc_drivers::shot::{ShotConfig, ShotDriver, ShotError};
//!
//! async fn scan_start() -> Result<(), ShotError> {
//!     // The model picks the line: a SHOT-702 is opened at 38400 Bd with RTS/CTS.
//!     let mut stage = ShotDriver::open_serial("/dev/ttyUSB1", ShotConfig::shot702_axis1())?;
//!     stage.home().await?; // H:1, then !: until R
//!     stage.move_absolute(0.010).await?; // A:1+P5000, G:, !: until R, Q:
//!     // Both axes in one command (needs axis 2 in `other_axes`): A:W+P5000+P0, G:, ...
//!     Ok(())
//! }
//! ```
//!
//! # Fuzzing
//!
//! ```text
//! cargo install cargo-fuzz
//! cd drivers/fuzz
//! RUSTC_BOOTSTRAP=1 cargo fuzz run shot_reply -- -max_total_time=30
//! ```

pub mod codec;
pub mod driver;
pub mod model;

use std::time::Duration;

pub use codec::{AxisSel, Motion, ShotCommand, Status};
pub use driver::{AxisScale, ShotConfig, ShotDriver};
pub use model::ShotModel;

use crate::error::{Error, ErrorKind};
use crate::serial::TransportError;
use crate::serial::line::{LineEvent, LineSplitter};

/// Longest reply line accepted, in bytes (a four-axis `Q:` reply is ~50).
pub const MAX_LINE: usize = 256;

/// Everything that can go wrong talking to a SHOT controller.
#[derive(Debug, thiserror::Error)]
pub enum ShotError {
    /// Opening the transport failed.
    #[error("SHOT transport: {0}")]
    Transport(#[from] TransportError),
    /// The controller answered `NG`.
    #[error("controller answered NG to `{command}` (bad parameter, or the stage is busy)")]
    Rejected {
        /// The command line.
        command: String,
    },
    /// A move ended on a limit sensor.
    #[error("axis {axis} stopped at a limit sensor during `{command}`")]
    LimitSensor {
        /// The axis, from 1.
        axis: u8,
        /// The move command.
        command: String,
    },
    /// No reply (or no end of motion) before the deadline.
    #[error("no answer to `{command}` within {after:?}")]
    Timeout {
        /// The command, or the move being waited for.
        command: String,
        /// The deadline that passed.
        after: Duration,
    },
    /// The stream ended or failed.
    #[error("link lost during `{command}`: {reason}")]
    Disconnected {
        /// The command in progress.
        command: String,
        /// What the stream reported.
        reason: String,
    },
    /// The reply did not match the command.
    #[error("malformed reply to `{command}`: {what} (reply: {reply:?})")]
    Protocol {
        /// The command.
        command: String,
        /// What was wrong.
        what: String,
        /// The reply line.
        reply: String,
    },
    /// A request line the device side could not decode.
    #[error("malformed SHOT request {line:?}: {what}")]
    BadRequest {
        /// The line as received.
        line: String,
        /// What was wrong.
        what: String,
    },
    /// An argument that cannot be encoded, or an invalid configuration.
    #[error("invalid SHOT request: {0}")]
    InvalidInput(String),
    /// A pulse count beyond what the controller model accepts; nothing was sent.
    #[error("axis {axis}: {pulses} pulses is beyond the {model}'s ±{max}; nothing was sent")]
    PulseRange {
        /// The controller model.
        model: &'static str,
        /// The axis, from 1.
        axis: u8,
        /// The pulse count asked for.
        pulses: i64,
        /// The model's limit (either sign).
        max: i64,
    },
    /// The target lies outside the configured travel; nothing was sent.
    #[error(
        "target {value_m} m is outside the configured travel [{min_m}, {max_m}] m; nothing was sent"
    )]
    OutOfRange {
        /// The requested position.
        value_m: f64,
        /// Lower travel limit.
        min_m: f64,
        /// Upper travel limit.
        max_m: f64,
    },
}

impl Error for ShotError {
    fn kind(&self) -> ErrorKind {
        match self {
            ShotError::Transport(e) => e.kind(),
            ShotError::Rejected { .. } => ErrorKind::Device,
            ShotError::LimitSensor { .. }
            | ShotError::OutOfRange { .. }
            | ShotError::PulseRange { .. } => ErrorKind::OutOfRange,
            ShotError::Timeout { .. } => ErrorKind::Timeout,
            ShotError::Disconnected { .. } => ErrorKind::Disconnected,
            ShotError::Protocol { .. } | ShotError::BadRequest { .. } => ErrorKind::Protocol,
            ShotError::InvalidInput(_) => ErrorKind::InvalidInput,
        }
    }
}

/// Feed arbitrary bytes through the line splitter and every reply parser;
/// returns the number of lines parsed. The fuzz target and the "never panics"
/// property test call this.
pub fn exercise_reply_parsers(bytes: &[u8]) -> usize {
    let mut lines = LineSplitter::new(MAX_LINE);
    let mut count = 0;
    let (a, b) = bytes.split_at(bytes.len() / 2);
    for part in [a, b] {
        lines.push(part);
        while let Some(event) = lines.next_event() {
            if let LineEvent::Line(line) = event {
                count += 1;
                let _ = codec::QueryStatus.parse_reply(&line);
                let _ = codec::QueryReady.parse_reply(&line);
                let _ = codec::QueryVersion.parse_reply(&line);
                let _ = codec::Go.parse_reply(&line);
                let _ = codec::MoveAbsolute::decode(&line);
                let _ = codec::MoveRelative::decode(&line);
                let _ = codec::SetSpeed::decode(&line);
                let _ = codec::Stop::decode(&line);
            }
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn error_kinds() {
        assert_eq!(
            ShotError::Rejected {
                command: "G:".into()
            }
            .kind(),
            ErrorKind::Device
        );
        assert_eq!(
            ShotError::OutOfRange {
                value_m: 1.0,
                min_m: 0.0,
                max_m: 0.1
            }
            .kind(),
            ErrorKind::OutOfRange
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn reply_parsers_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let n = exercise_reply_parsers(&bytes);
            prop_assert!(n <= bytes.len());
        }

        #[test]
        fn printable_lines_survive_noise_between_them(
            good in proptest::collection::vec("[!-~]{1,20}", 1..6),
            noise in proptest::collection::vec(proptest::collection::vec(128u8..=255, 1..8), 1..6),
        ) {
            // noise-only lines between good lines: every good line comes out.
            let mut wire = Vec::new();
            for (i, g) in good.iter().enumerate() {
                wire.extend_from_slice(&noise[i % noise.len()]);
                wire.extend_from_slice(b"\r\n");
                wire.extend_from_slice(g.as_bytes());
                wire.extend_from_slice(b"\r\n");
            }
            let mut s = LineSplitter::new(MAX_LINE);
            s.push(&wire);
            let got: Vec<String> = std::iter::from_fn(|| s.next_event())
                .filter_map(|e| match e { LineEvent::Line(l) => Some(l), _ => None })
                .collect();
            prop_assert_eq!(got, good);
        }
    }
}
