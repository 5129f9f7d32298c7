//! Calibration sequences: from the wire alone, the numbers the loop is built on.
//!
//! Order (paper §IV.A–B; ARCHITECTURE.md, "Physics conventions"):
//! 1. [`actuators::calibrate_psd`]: the PSD on its translation stage, stepped by
//!    known distances, gives the PSD gain (metres of spot per normalised unit).
//! 2. [`actuators::calibrate_piezo_axis`]: a voltage staircase on one piezo axis,
//!    seen by the calibrated PSD in the focal plane of its lens (spot `f·θ`),
//!    gives the axis gain in rad of mirror tilt per volt.
//! 3. [`sensing::calibrate_far_field`]: a line injected on Pzt2 tilts the beam;
//!    the FF quadrant and the PSD see the same tilt, so their lock-in ratio is
//!    the FF gain (per rad). [`sensing::calibrate_near_field`]: the same line on
//!    both mirrors with opposite tilts makes a pure shift `k α₁ l`; the NF
//!    quadrant's lock-in amplitude over that shift is the NF gain (per m).
//!
//! 4. [`sensing_matrix::measure_sensing_matrix`]: the full 4×4 sensing matrix with
//!    its cross-couplings, one pure DOF at a time on all four quadrant signals;
//!    its inverse (the control matrix), condition number and decoupling
//!    ([`matrix`] holds the linear algebra).
//! 5. [`response::measure_axis_response`]: a piezo axis transfer function by a
//!    swept sine seen by the PSD (flat-band gain, first resonance);
//!    [`response::measure_hysteresis`]: its hysteresis loop by an up-down staircase.
//!
//! Every step talks to devices only through the drivers (`bpc-drivers`), so the
//! same code runs against the bench and the virtual bench. Time is counted in
//! samples of the boards' streams (settling = samples discarded), never slept.

pub mod actuators;
pub mod fit;
pub mod matrix;
pub mod readout;
pub mod response;
pub mod sensing;
pub mod sensing_matrix;

use bpc_drivers::error::{Error as DeviceError, ErrorKind};

/// A calibration step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// A device did not do what was asked.
    #[error("{step}: {device} failed ({kind}): {message}")]
    Device {
        /// The calibration step.
        step: &'static str,
        /// Which device.
        device: &'static str,
        /// The shared error kind, for deciding what to do.
        kind: ErrorKind,
        /// The driver's own message.
        message: String,
    },
    /// The readings do not allow a result (no beam, too few points, ...).
    #[error("{step}: {message}")]
    Measurement {
        /// The calibration step.
        step: &'static str,
        /// What was wrong and what to check.
        message: String,
    },
}

impl CalibrationError {
    /// Wrap a driver error with the step and device it happened in.
    pub fn device<E: DeviceError>(step: &'static str, device: &'static str, e: E) -> Self {
        CalibrationError::Device {
            step,
            device,
            kind: e.kind(),
            message: e.to_string(),
        }
    }

    /// A measurement problem.
    pub fn measurement(step: &'static str, message: impl Into<String>) -> Self {
        CalibrationError::Measurement {
            step,
            message: message.into(),
        }
    }
}

/// Geometry a calibration must know (from the bench file, not measured here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationGeometry {
    /// Focal length of the lens in front of the PSD, m.
    pub psd_lens_focal_length_m: f64,
    /// Beam deflection per mirror tilt (2 for a mirror).
    pub deflection_per_tilt: f64,
    /// Distance between the two piezo mirrors, m.
    pub pzt_separation_m: f64,
    /// Sample rate of the boards, Hz.
    pub rate_hz: f64,
}
