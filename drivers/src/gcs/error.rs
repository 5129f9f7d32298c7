//! PI GCS controller error codes and the GCS driver's error type.
//!
//! A GCS controller does not answer a bad command; it latches an error code that
//! the host reads with `ERR?` (reading clears it). [`GcsErrorCode`] names the
//! codes the bench can trigger, with the meaning PI's documentation gives them;
//! everything else stays available as [`GcsErrorCode::Other`]. [`GcsError`] is
//! what every GCS codec and driver function returns.

use std::fmt;
use std::time::Duration;

use crate::error::{Error, ErrorKind};
use crate::serial::TransportError;

/// An error code as the controller reports it through `ERR?`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GcsErrorCode {
    /// 0: no error.
    NoError,
    /// 1: parameter syntax error.
    ParameterSyntax,
    /// 2: unknown command.
    UnknownCommand,
    /// 3: command length out of limits or command buffer overrun.
    CommandTooLong,
    /// 5: move attempted on an unreferenced axis or with the servo off
    /// (not allowed in open loop).
    MoveWithoutServo,
    /// 7: position out of limits.
    PositionOutOfLimits,
    /// 10: controller was stopped by a command.
    ControllerStopped,
    /// 15: invalid axis identifier.
    InvalidAxis,
    /// 17: parameter out of range.
    ParameterOutOfRange,
    /// 79: open-loop command (SVA, SVR) while the servo is on.
    OpenLoopWhileServoOn,
    /// 302: voltage out of limits.
    VoltageOutOfLimits,
    /// Any other code, kept verbatim.
    Other(i32),
}

impl GcsErrorCode {
    /// The code for a number as printed by `ERR?`.
    pub fn from_code(code: i32) -> Self {
        match code {
            0 => Self::NoError,
            1 => Self::ParameterSyntax,
            2 => Self::UnknownCommand,
            3 => Self::CommandTooLong,
            5 => Self::MoveWithoutServo,
            7 => Self::PositionOutOfLimits,
            10 => Self::ControllerStopped,
            15 => Self::InvalidAxis,
            17 => Self::ParameterOutOfRange,
            79 => Self::OpenLoopWhileServoOn,
            302 => Self::VoltageOutOfLimits,
            other => Self::Other(other),
        }
    }

    /// The number the controller uses for this code.
    pub fn code(self) -> i32 {
        match self {
            Self::NoError => 0,
            Self::ParameterSyntax => 1,
            Self::UnknownCommand => 2,
            Self::CommandTooLong => 3,
            Self::MoveWithoutServo => 5,
            Self::PositionOutOfLimits => 7,
            Self::ControllerStopped => 10,
            Self::InvalidAxis => 15,
            Self::ParameterOutOfRange => 17,
            Self::OpenLoopWhileServoOn => 79,
            Self::VoltageOutOfLimits => 302,
            Self::Other(c) => c,
        }
    }

    /// PI's description of the code.
    pub fn meaning(self) -> &'static str {
        match self {
            Self::NoError => "no error",
            Self::ParameterSyntax => "parameter syntax error",
            Self::UnknownCommand => "unknown command",
            Self::CommandTooLong => "command length out of limits or command buffer overrun",
            Self::MoveWithoutServo => {
                "move attempted on unreferenced axis or with servo off (not allowed in open loop)"
            }
            Self::PositionOutOfLimits => "position out of limits",
            Self::ControllerStopped => "controller was stopped by command",
            Self::InvalidAxis => "invalid axis identifier",
            Self::ParameterOutOfRange => "parameter out of range",
            Self::OpenLoopWhileServoOn => {
                "open-loop command (SVA, SVR) not allowed while servo is on"
            }
            Self::VoltageOutOfLimits => "voltage out of limits",
            Self::Other(_) => "controller error (see the controller manual's error list)",
        }
    }

    /// The shared kind: limits → out of range, malformed commands → protocol,
    /// bad axis → invalid input, state errors → device.
    pub fn kind(self) -> ErrorKind {
        match self {
            Self::PositionOutOfLimits | Self::ParameterOutOfRange | Self::VoltageOutOfLimits => {
                ErrorKind::OutOfRange
            }
            Self::ParameterSyntax | Self::UnknownCommand | Self::CommandTooLong => {
                ErrorKind::Protocol
            }
            Self::InvalidAxis => ErrorKind::InvalidInput,
            Self::NoError
            | Self::MoveWithoutServo
            | Self::ControllerStopped
            | Self::OpenLoopWhileServoOn
            | Self::Other(_) => ErrorKind::Device,
        }
    }
}

impl fmt::Display for GcsErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "GCS error {}: {}", self.code(), self.meaning())
    }
}

/// Everything that can go wrong talking GCS.
#[derive(Debug, thiserror::Error)]
pub enum GcsError {
    /// Opening the transport failed.
    #[error("GCS transport: {0}")]
    Transport(#[from] TransportError),
    /// The controller reported an error after a command.
    #[error("controller rejected `{command}`: {code}")]
    Device {
        /// The command line (without LF) that caused it.
        command: String,
        /// The code read with `ERR?`.
        code: GcsErrorCode,
    },
    /// No complete reply within the deadline.
    #[error("no reply to `{command}` within {after:?}")]
    Timeout {
        /// The command line that got no answer.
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
    /// The reply did not have the shape the command expects.
    #[error("malformed reply to `{command}`: {what} (reply: {reply:?})")]
    Protocol {
        /// The command whose reply this was.
        command: String,
        /// What was wrong.
        what: String,
        /// The offending reply text.
        reply: String,
    },
    /// A request line the device side could not decode.
    #[error("malformed GCS request {line:?}: {what}")]
    BadRequest {
        /// The line as received.
        line: String,
        /// What was wrong.
        what: String,
    },
    /// A long operation (`ATZ`) did not report completion in time.
    #[error("`{command}` did not complete within {after:?}")]
    NotCompleted {
        /// The command that started it.
        command: String,
        /// The time allowed.
        after: Duration,
    },
    /// The controller is not set up as the driver needs (an axis missing, a
    /// unit that is not an angle, a channel that stays OFFLINE).
    #[error("GCS controller set-up: {0}")]
    Setup(String),
    /// The caller asked for something that cannot be encoded or is not configured.
    #[error("invalid GCS request: {0}")]
    InvalidInput(String),
    /// The value lies outside the configured limits; nothing was sent.
    #[error("{what} = {value} is outside the configured range [{min}, {max}]; nothing was sent")]
    OutOfRange {
        /// The quantity, with its unit.
        what: String,
        /// The requested value.
        value: f64,
        /// Lower limit.
        min: f64,
        /// Upper limit.
        max: f64,
    },
}

impl Error for GcsError {
    fn kind(&self) -> ErrorKind {
        match self {
            GcsError::Transport(e) => e.kind(),
            GcsError::Device { code, .. } => code.kind(),
            GcsError::Timeout { .. } | GcsError::NotCompleted { .. } => ErrorKind::Timeout,
            GcsError::Setup(_) => ErrorKind::Device,
            GcsError::Disconnected { .. } => ErrorKind::Disconnected,
            GcsError::Protocol { .. } | GcsError::BadRequest { .. } => ErrorKind::Protocol,
            GcsError::InvalidInput(_) => ErrorKind::InvalidInput,
            GcsError::OutOfRange { .. } => ErrorKind::OutOfRange,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_map_to_kinds() {
        for n in [0, 1, 2, 3, 5, 7, 10, 15, 17, 79, 302, 4, -1001, 1000] {
            assert_eq!(GcsErrorCode::from_code(n).code(), n);
        }
        assert_eq!(
            GcsErrorCode::from_code(7),
            GcsErrorCode::PositionOutOfLimits
        );
        assert_eq!(
            GcsErrorCode::from_code(302),
            GcsErrorCode::VoltageOutOfLimits
        );
        assert_eq!(GcsErrorCode::from_code(4), GcsErrorCode::Other(4));
        assert_eq!(GcsErrorCode::from_code(7).kind(), ErrorKind::OutOfRange);
        assert_eq!(GcsErrorCode::from_code(302).kind(), ErrorKind::OutOfRange);
        assert_eq!(GcsErrorCode::from_code(2).kind(), ErrorKind::Protocol);
        assert_eq!(GcsErrorCode::from_code(5).kind(), ErrorKind::Device);
        assert_eq!(GcsErrorCode::from_code(15).kind(), ErrorKind::InvalidInput);
        assert_eq!(
            GcsErrorCode::from_code(79).to_string(),
            "GCS error 79: open-loop command (SVA, SVR) not allowed while servo is on"
        );
    }
}
