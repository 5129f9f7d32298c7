//! MCAP recording (stub: the real recorder is being written on its own branch).

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::status::RecorderStatus;
use crate::stream::{DecimatedRow, Event, RawBlock};

/// How the recorder writes files.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// Directory of the recordings (created if missing).
    pub dir: PathBuf,
    /// File name prefix (`bpc` gives `bpc-20261217T210400Z-0001.mcap`).
    pub prefix: String,
    /// Start a new file when the current one reaches this size, bytes.
    pub max_file_bytes: u64,
    /// Start a new file when the current one spans this much data time.
    pub max_file_duration: Duration,
    /// Uncompressed chunk size before a chunk is written, bytes.
    pub chunk_bytes: u64,
    /// A chunk is also closed (and flushed to the OS) after this much data time,
    /// so a killed service loses at most this much.
    pub flush_interval: Duration,
    /// Items the queue to the writer thread holds; beyond it items are dropped and counted.
    pub queue_capacity: usize,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            dir: PathBuf::from("recordings"),
            prefix: "bpc".into(),
            max_file_bytes: 1 << 30,
            max_file_duration: Duration::from_secs(3600),
            chunk_bytes: 1 << 20,
            flush_interval: Duration::from_secs(1),
            queue_capacity: 4096,
        }
    }
}

/// What goes into every file besides the stream: attachments and metadata.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingContext {
    /// Attachments `(name, media type, bytes)`: the config, the bench file, the calibration.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Metadata records `(name, key-value pairs)`.
    pub metadata: Vec<(String, Vec<(String, String)>)>,
}

/// Recorder errors.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// I/O on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// Handle to the writer thread.
#[derive(Debug)]
pub struct Recorder {}

impl Recorder {
    /// Start the writer thread (not recording until [`Recorder::start_recording`]).
    pub fn spawn(
        config: RecorderConfig,
        context: RecordingContext,
    ) -> Result<Recorder, RecorderError> {
        let _ = (config, context);
        Ok(Recorder {})
    }
    /// Begin writing files.
    pub fn start_recording(&self) {}
    /// Finish the current file and stop writing.
    pub fn stop_recording(&self) {}
    /// Queue a raw block (never blocks).
    pub fn raw(&self, block: RawBlock) {
        let _ = block;
    }
    /// Queue a decimated row (never blocks).
    pub fn decimated(&self, row: DecimatedRow) {
        let _ = row;
    }
    /// Queue an event (never blocks).
    pub fn event(&self, event: Event) {
        let _ = event;
    }
    /// Health.
    pub fn status(&self) -> RecorderStatus {
        RecorderStatus::default()
    }
    /// Flush, finish the file, join the thread; returns the files written.
    pub fn shutdown(self) -> Result<Vec<PathBuf>, RecorderError> {
        Ok(Vec::new())
    }
}

/// Rewrite a file cut short (a killed service) with a summary and index.
pub fn recover(input: &Path, output: &Path) -> Result<Inspection, RecorderError> {
    let _ = (input, output);
    Ok(Inspection {})
}

/// What a recording holds (stub).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Inspection {}

/// Summarise a recording (stub).
pub fn inspect(path: &Path) -> Result<Inspection, RecorderError> {
    let _ = path;
    Ok(Inspection {})
}
