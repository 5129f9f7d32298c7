//! What acquisition hands to the recorder and the monitor: raw blocks per
//! source, decimated calibrated rows, and events.
//!
//! These types are the only contract between the parts of the service
//! (acquisition produces them; the recorder, the monitor and the metrics
//! consume them), so each part can be tested alone with hand-made values.
//! Times are nanoseconds since the Unix epoch (MCAP's log time); sample
//! indices are the boards' own counters.

use std::fmt;

/// A stream source: one board of the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// Near-field quadrant ADC board (4 segments).
    Nf,
    /// Far-field quadrant ADC board (4 segments).
    Ff,
    /// PSD readout ADC board (electrodes X1, X2, Y1, Y2).
    Psd,
    /// Piezo DAC board readback (4 axis voltages).
    Dac,
}

impl Source {
    /// Every source, in stream order.
    pub const ALL: [Source; 4] = [Source::Nf, Source::Ff, Source::Psd, Source::Dac];

    /// Lower-case name (topic suffix, metric label, config key).
    pub fn name(self) -> &'static str {
        match self {
            Source::Nf => "nf",
            Source::Ff => "ff",
            Source::Psd => "psd",
            Source::Dac => "dac",
        }
    }

    /// Names of the four channels of the source, in wire order.
    pub fn channel_names(self) -> [&'static str; 4] {
        match self {
            Source::Nf | Source::Ff => ["seg1", "seg2", "seg3", "seg4"],
            Source::Psd => ["x1", "x2", "y1", "y2"],
            Source::Dac => ["pzt1_x", "pzt1_y", "pzt2_x", "pzt2_y"],
        }
    }

    /// Unit of one count of the source's raw channels, in SI (`V` per count).
    pub fn unit(self) -> &'static str {
        "V"
    }

    /// Position in [`Source::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A run of consecutive raw samples of one source, as recorded.
///
/// Samples are the board's integer counts (ADC counts; for the DAC, units of
/// its voltage monitor); `volts_per_count` converts them to SI.
#[derive(Debug, Clone, PartialEq)]
pub struct RawBlock {
    /// Which board.
    pub source: Source,
    /// Block number of this source since the service started (0, 1, 2, ...;
    /// a gap in it means the recorder lost a block).
    pub sequence: u64,
    /// Board sample index of the first sample.
    pub first_index: u64,
    /// Time of the first sample, ns since the Unix epoch (from the board's
    /// sample counter and the stream's time origin, not from arrival).
    pub first_time_ns: u64,
    /// Sample period, ns (exact for the rate: 100 000 ns at 10 kHz).
    pub period_ns: u64,
    /// Board sample indices between consecutive samples (1, or D when decimated).
    pub index_stride: u64,
    /// Samples missing just before this block (a gap, never interpolated).
    pub gap_before: u64,
    /// Status flags the board sent with the block (PROTOCOL.md §3.3 / §5.3).
    pub flags: u16,
    /// SI volts per count.
    pub volts_per_count: f64,
    /// Samples, four channels each.
    pub samples: Vec<[i32; 4]>,
}

impl RawBlock {
    /// Board index one past the last sample.
    pub fn end_index(&self) -> u64 {
        self.first_index + self.samples.len() as u64 * self.index_stride
    }
}

/// One decimated row: every calibrated quantity of the bench over one
/// decimation window, in SI units. A quantity is `None` when its source had no
/// valid sample in the window (board down, gap, no light), never interpolated.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct DecimatedRow {
    /// Time of the window's start, ns since the Unix epoch.
    pub time_ns: u64,
    /// Board sample index of the window's start.
    pub index: u64,
    /// Samples averaged in the window, per source `[nf, ff, psd, dac]`.
    pub samples: [u32; 4],
    /// Beam shift at the reference plane, horizontal, m.
    pub x_m: Option<f64>,
    /// Beam shift at the reference plane, vertical, m.
    pub y_m: Option<f64>,
    /// Beam yaw tilt at the reference plane, rad.
    pub theta_y_rad: Option<f64>,
    /// Beam pitch tilt at the reference plane, rad.
    pub theta_x_rad: Option<f64>,
    /// NF normalised horizontal and vertical signals, and its sum in V.
    pub nf: Option<QuadrantMean>,
    /// FF normalised horizontal and vertical signals, and its sum in V.
    pub ff: Option<QuadrantMean>,
    /// PSD spot position in its plane, m.
    pub psd_x_m: Option<f64>,
    /// PSD spot position in its plane, m.
    pub psd_y_m: Option<f64>,
    /// Piezo voltages from the DAC readback, V.
    pub piezo_v: Option<[f64; 4]>,
    /// Loop state when the service runs the servo.
    pub loop_state: Option<LoopState>,
}

/// Mean normalised signals of one quadrant over a window.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct QuadrantMean {
    /// Normalised horizontal signal `((1+2) − (3+4)) / Σ`.
    pub horizontal: f64,
    /// Normalised vertical signal `((1+4) − (2+3)) / Σ`.
    pub vertical: f64,
    /// Sum of the four segments, V.
    pub sum_v: f64,
}

/// The servo's state as the service reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// Not running.
    Off,
    /// Gains ramping up.
    Engaging,
    /// Locked.
    Locked,
    /// Tripped on lost beam.
    TrippedBeamLost,
    /// Tripped on saturation.
    TrippedSaturation,
}

impl LoopState {
    /// Every state, for metrics (one gauge per state).
    pub const ALL: [LoopState; 5] = [
        LoopState::Off,
        LoopState::Engaging,
        LoopState::Locked,
        LoopState::TrippedBeamLost,
        LoopState::TrippedSaturation,
    ];

    /// Snake-case name (metric label, JSON).
    pub fn name(self) -> &'static str {
        match self {
            LoopState::Off => "off",
            LoopState::Engaging => "engaging",
            LoopState::Locked => "locked",
            LoopState::TrippedBeamLost => "tripped_beam_lost",
            LoopState::TrippedSaturation => "tripped_saturation",
        }
    }
}

/// Severity of an event (the `foxglove.Log` levels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
pub enum Level {
    /// Debug detail.
    Debug = 1,
    /// Normal operation.
    Info = 2,
    /// Something an operator should look at.
    Warning = 3,
    /// Something failed.
    Error = 4,
}

/// Something that happened: a device down or back, a gap, a trip, a file rotated.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// When, ns since the Unix epoch.
    pub time_ns: u64,
    /// Severity.
    pub level: Level,
    /// Who reports it (`acquire.nf`, `servo`, `recorder`).
    pub name: String,
    /// What happened, for a person.
    pub message: String,
}
