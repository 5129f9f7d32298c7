//! The service's state at one moment, as plain data: what `/status` returns
//! as JSON and what the metrics module exports. The monitor, the acquisition
//! tasks and the recorder each fill their part; nothing here knows HTTP or
//! Prometheus.

use crate::stream::{LoopState, Source};

/// BLRMS bands, Hz: `[low, high)` (metric label `band`).
pub const BLRMS_BANDS_HZ: [(f64, f64); 4] =
    [(0.1, 1.0), (1.0, 10.0), (10.0, 100.0), (100.0, 1000.0)];

/// Label of a BLRMS band (`0.1-1`, `1-10`, ...).
pub fn band_label(band: (f64, f64)) -> String {
    format!("{}-{}", band.0, band.1)
}

/// Names of the four DOFs (metric label `dof`), in the servo's order.
pub const DOF_NAMES: [&str; 4] = ["x", "y", "theta_y", "theta_x"];

/// Names of the four piezo axes (metric label `axis`).
pub const AXIS_NAMES: [&str; 4] = ["pzt1_x", "pzt1_y", "pzt2_x", "pzt2_y"];

/// Everything the service reports.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Snapshot {
    /// When the snapshot was taken, ns since the Unix epoch.
    pub time_ns: u64,
    /// Seconds since the service started.
    pub uptime_s: f64,
    /// The beam at the reference plane.
    pub beam: BeamStatus,
    /// The servo, when the service runs it.
    pub loop_status: LoopStatus,
    /// Piezo commands (DAC readback).
    pub piezo: PiezoStatus,
    /// One entry per configured device, in [`Source::ALL`] order.
    pub devices: Vec<DeviceStatus>,
    /// The recorder.
    pub recorder: RecorderStatus,
}

/// Beam aggregates, per DOF in [`DOF_NAMES`] order; `None` until known.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct BeamStatus {
    /// Mean position over the last update interval: m, m, rad, rad.
    pub position: [Option<f64>; 4],
    /// QPD sums `[NF, FF]`, V.
    pub qpd_sum_v: [Option<f64>; 2],
    /// BLRMS per DOF and band ([`BLRMS_BANDS_HZ`]): m or rad.
    pub blrms: [[Option<f64>; 4]; 4],
    /// Requirement margin per DOF: the largest ratio of the current ASD to the
    /// requirement curve across the curve's band (below 1 passes).
    pub requirement_ratio: [Option<f64>; 4],
    /// Where that largest ratio occurs, Hz.
    pub requirement_worst_hz: [Option<f64>; 4],
}

/// The servo.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LoopStatus {
    /// Whether the service runs the servo at all (config switch).
    pub enabled: bool,
    /// Present state.
    pub state: LoopState,
    /// Trips since start.
    pub trips_total: u64,
}

impl Default for LoopStatus {
    fn default() -> Self {
        LoopStatus {
            enabled: false,
            state: LoopState::Off,
            trips_total: 0,
        }
    }
}

/// Piezo commands per axis ([`AXIS_NAMES`] order).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct PiezoStatus {
    /// Last voltage per axis, V (DAC readback, or the servo's command).
    pub command_v: [Option<f64>; 4],
    /// Where the command sits in its rails: 0 at `v_min`, 1 at `v_max`.
    pub rail_fraction: [Option<f64>; 4],
    /// Samples the board or the servo clamped at a rail, per axis, since start.
    pub clamped_samples_total: [u64; 4],
}

/// One device's health.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DeviceStatus {
    /// Which board.
    pub source: Source,
    /// Where it is reached (selector as configured).
    pub selector: String,
    /// Whether it delivers data now.
    pub up: bool,
    /// Short state (`streaming`, `connecting`, `down: <why>`).
    pub state: String,
    /// Frames received.
    pub frames_rx_total: u64,
    /// Samples received (kept).
    pub samples_total: u64,
    /// Discontinuities in the stream.
    pub gaps_total: u64,
    /// Samples missing in those gaps.
    pub missing_samples_total: u64,
    /// Duplicate frames dropped.
    pub duplicates_total: u64,
    /// Frames that did not decode.
    pub malformed_total: u64,
    /// Samples the board reported it dropped (its transmit FIFO overflowed).
    pub overflow_samples_total: u64,
    /// Emergency reports from the board.
    pub emergencies_total: u64,
    /// Bus errors (error frames, bus-off, interface down).
    pub bus_errors_total: u64,
    /// Requests without an answer.
    pub timeouts_total: u64,
    /// Times the device came back after being down.
    pub reconnects_total: u64,
}

impl DeviceStatus {
    /// A device that has not been reached yet.
    pub fn new(source: Source, selector: String) -> DeviceStatus {
        DeviceStatus {
            source,
            selector,
            up: false,
            state: "connecting".into(),
            frames_rx_total: 0,
            samples_total: 0,
            gaps_total: 0,
            missing_samples_total: 0,
            duplicates_total: 0,
            malformed_total: 0,
            overflow_samples_total: 0,
            emergencies_total: 0,
            bus_errors_total: 0,
            timeouts_total: 0,
            reconnects_total: 0,
        }
    }
}

/// The recorder's health.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct RecorderStatus {
    /// Whether a recording is running.
    pub recording: bool,
    /// The file being written.
    pub file: Option<String>,
    /// Files finished or started since the service started.
    pub files_total: u64,
    /// Bytes written to disk since start.
    pub bytes_written_total: u64,
    /// Messages written since start.
    pub messages_total: u64,
    /// Items waiting in the queue to the writer thread.
    pub queue_depth: u64,
    /// Age of the oldest item waiting, s (how far the writer lags).
    pub queue_lag_s: f64,
    /// Items dropped because the queue was full (slow disk), since start.
    pub dropped_total: u64,
    /// Write errors (full disk, I/O), since start.
    pub write_errors_total: u64,
    /// The last write error, for a person.
    pub last_error: Option<String>,
}
