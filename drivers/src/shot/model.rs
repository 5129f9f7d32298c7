//! The SHOT controller models and what the driver relies on for each: line
//! settings, axis count and pulse range (`drivers/DEVICES.md` gives the
//! references).
//!
//! | model | axes | line | pulse range |
//! |---|---|---|---|
//! | SHOT-702 | 2 | 38400 Bd 8N1, RTS/CTS | ±268 435 455 |
//! | SHOT-302GS | 2 | 9600 Bd 8N1 (its default), RTS/CTS | ±999 999 999 (the 9-digit field) |
//! | SHOT-304GS | 4 | 9600 Bd 8N1 (its default), RTS/CTS | ±999 999 999 (the 9-digit field) |

use std::fmt;
use std::str::FromStr;

use crate::serial::LineSettings;
use crate::shot::ShotError;
use crate::shot::codec::MAX_PULSES;

/// A SHOT stage controller model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ShotModel {
    /// SHOT-702: two axes, 38400 Bd with RTS/CTS.
    Shot702,
    /// SHOT-302GS: two axes, 9600 Bd by default.
    Shot302Gs,
    /// SHOT-304GS: four axes, 9600 Bd by default.
    Shot304Gs,
}

impl ShotModel {
    /// Every model.
    pub const ALL: [ShotModel; 3] = [
        ShotModel::Shot702,
        ShotModel::Shot302Gs,
        ShotModel::Shot304Gs,
    ];

    /// The model's name as printed on the controller.
    pub fn name(self) -> &'static str {
        match self {
            ShotModel::Shot702 => "SHOT-702",
            ShotModel::Shot302Gs => "SHOT-302GS",
            ShotModel::Shot304Gs => "SHOT-304GS",
        }
    }

    /// The serial line the controller talks on (the SHOT-702's is fixed; the
    /// GS models' is their factory default, selectable on the controller).
    pub fn line_settings(self) -> LineSettings {
        match self {
            ShotModel::Shot702 => LineSettings::rts_cts(38_400),
            ShotModel::Shot302Gs | ShotModel::Shot304Gs => LineSettings::rts_cts(9_600),
        }
    }

    /// Number of axes.
    pub fn axes(self) -> u8 {
        match self {
            ShotModel::Shot702 | ShotModel::Shot302Gs => 2,
            ShotModel::Shot304Gs => 4,
        }
    }

    /// Largest pulse count (either sign) a target may have.
    pub fn max_pulses(self) -> i64 {
        match self {
            ShotModel::Shot702 => 268_435_455,
            ShotModel::Shot302Gs | ShotModel::Shot304Gs => MAX_PULSES,
        }
    }

    /// `pulses` if the model accepts it as a target, else `OutOfRange`.
    pub fn check_pulses(self, axis: u8, pulses: i64) -> Result<i64, ShotError> {
        let max = self.max_pulses();
        if pulses.abs() <= max {
            Ok(pulses)
        } else {
            Err(ShotError::PulseRange {
                model: self.name(),
                axis,
                pulses,
                max,
            })
        }
    }
}

impl fmt::Display for ShotModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ShotModel {
    type Err = ShotError;

    /// `SHOT-702`, `shot-302gs`, `SHOT-304GS` (case and the dash optional).
    fn from_str(s: &str) -> Result<ShotModel, ShotError> {
        let key: String = s
            .chars()
            .filter(|c| *c != '-')
            .collect::<String>()
            .to_ascii_uppercase();
        ShotModel::ALL
            .into_iter()
            .find(|m| m.name().replace('-', "") == key)
            .ok_or_else(|| {
                ShotError::InvalidInput(format!(
                    "unknown SHOT controller model `{s}` (known: SHOT-702, SHOT-302GS, SHOT-304GS)"
                ))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{Error, ErrorKind};
    use crate::serial::FlowControl;

    #[test]
    fn per_model_facts() {
        let l = ShotModel::Shot702.line_settings();
        assert_eq!((l.baud, l.flow_control), (38_400, FlowControl::RtsCts));
        assert_eq!(ShotModel::Shot302Gs.line_settings().baud, 9_600);
        assert_eq!(ShotModel::Shot702.max_pulses(), 268_435_455);
        assert_eq!(ShotModel::Shot304Gs.axes(), 4);
        assert_eq!("shot-702".parse::<ShotModel>().unwrap(), ShotModel::Shot702);
        assert_eq!(
            "SHOT302GS".parse::<ShotModel>().unwrap(),
            ShotModel::Shot302Gs
        );
        let e = "GSC-01".parse::<ShotModel>().unwrap_err();
        assert!(e.to_string().contains("SHOT-702"), "{e}");
        let e = ShotModel::Shot702.check_pulses(1, 268_435_456).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::OutOfRange);
        assert!(e.to_string().contains("±268435455"), "{e}");
        assert_eq!(
            ShotModel::Shot702.check_pulses(2, -268_435_455).unwrap(),
            -268_435_455
        );
    }
}
