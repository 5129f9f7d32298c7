//! MCAP recording, off the acquisition path.
//!
//! Acquisition hands blocks, rows and events to a [`Recorder`]; its
//! `raw`/`decimated`/`event` calls only push into a bounded queue (dropping
//! and counting when it is full) so a slow or full disk never stalls
//! acquisition. A writer thread drains the queue into [`writer::Engine`],
//! which writes the files (see `daq/RECORDING.md` for the format). The
//! submodules: [`schema`] (what messages look like), [`writer`] (the MCAP
//! writing core, testable without the thread), [`scan`] (reading files back:
//! [`recover`], [`inspect`]).

pub mod scan;
pub mod schema;
pub mod writer;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::status::RecorderStatus;
use crate::stream::{DecimatedRow, Event, RawBlock};

pub use scan::{
    GapMark, Inspection, Recovery, ScanEnd, SourceInspection, inspect, read_raw, recover,
};
pub use writer::{DiskSink, Engine, FileSink, Item, McapFile, WriteSeek};

/// The chunks' zstd level unless configured (see [`RecorderConfig::zstd_level`]).
pub const DEFAULT_ZSTD_LEVEL: u32 = 1;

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
    /// zstd level of the chunks (1 = fastest; 0 = zstd's default, 3). See
    /// `daq/RECORDING.md` for the measured sizes and times.
    pub zstd_level: u32,
    /// Host name written into every file's `bpc` metadata record.
    pub host: String,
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
            zstd_level: DEFAULT_ZSTD_LEVEL,
            host: local_host_name(),
        }
    }
}

/// This machine's host name (Linux), or `unknown`.
pub fn local_host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into())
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
    /// The `mcap` crate refused to read or write a file.
    #[error("{path}: MCAP error: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: mcap::McapError,
    },
    /// The input is not an MCAP file at all.
    #[error("{path} is not an MCAP recording: {why}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A message does not decode as its schema says.
    #[error("{path}: {why}")]
    BadMessage {
        /// The file.
        path: PathBuf,
        /// Which message and why.
        why: String,
    },
    /// The writer thread could not be started.
    #[error("cannot start the recorder's writer thread: {0}")]
    Thread(std::io::Error),
    /// The writer thread panicked (a bug); the files it wrote stay on disk.
    #[error(
        "the recorder's writer thread panicked; files in {dir} may lack a summary (run `bpc-daqd recover`)"
    )]
    WriterPanicked {
        /// The recording directory.
        dir: PathBuf,
    },
}

// Control commands are rare and items are the payload: boxing items would cost
// an allocation per item on the acquisition path for nothing.
#[allow(clippy::large_enum_variant)]
enum Command {
    Item(Item),
    Start,
    Stop,
    Shutdown,
}

#[derive(Default)]
struct Queue {
    commands: VecDeque<(Instant, Command)>,
    /// Items (not control commands) waiting; control commands are never dropped.
    items: usize,
    /// Control commands waiting (the writer takes them at once).
    control: usize,
}

/// How long the writer lets items gather after the first one arrives before
/// it takes them (unless a control command comes, or the queue is half full):
/// it wakes at most about this often, not once per item.
pub const WRITER_GATHER: Duration = Duration::from_millis(10);

struct Shared {
    queue: Mutex<Queue>,
    ready: Condvar,
    capacity: usize,
    recording: AtomicBool,
    dropped: AtomicU64,
    writer: Mutex<writer::EngineStats>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not take the recorder down with it: the data is plain counters.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Shared {
    fn push(&self, command: Command) {
        let mut q = lock(&self.queue);
        let control = !matches!(command, Command::Item(_));
        if control {
            q.control += 1;
        } else {
            if q.items >= self.capacity {
                drop(q);
                self.dropped.fetch_add(1, Ordering::Relaxed);
                return;
            }
            q.items += 1;
        }
        // The writer sleeps on an empty queue, and lets items gather for
        // `WRITER_GATHER` after the first: wake it for the first item, a control
        // command, or a half-full queue; not for every item.
        let wake = q.commands.is_empty() || control || q.items == self.capacity.div_ceil(2);
        q.commands.push_back((Instant::now(), command));
        drop(q);
        if wake {
            self.ready.notify_one();
        }
    }

    /// Whether the writer should take the queue now.
    fn urgent(&self, q: &Queue) -> bool {
        q.control > 0 || q.items >= self.capacity.div_ceil(2)
    }

    /// Waits for commands, lets items gather for [`WRITER_GATHER`] after the
    /// first (less when a control command comes or the queue is half full),
    /// then moves every queued one into `into` (empty on entry), in order: the
    /// writer wakes and takes the lock once per batch, not per item.
    fn pop_all(&self, into: &mut VecDeque<(Instant, Command)>) {
        let mut q = lock(&self.queue);
        while q.commands.is_empty() {
            q = self
                .ready
                .wait(q)
                .unwrap_or_else(|poisoned| poisoned.into_inner());
        }
        let until = Instant::now() + WRITER_GATHER;
        while !self.urgent(&q) {
            let now = Instant::now();
            if now >= until {
                break;
            }
            q = self
                .ready
                .wait_timeout(q, until - now)
                .unwrap_or_else(|poisoned| poisoned.into_inner())
                .0;
        }
        std::mem::swap(&mut q.commands, into);
        q.items = 0;
        q.control = 0;
    }
}

/// Handle to the writer thread.
pub struct Recorder {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Vec<PathBuf>>>,
    dir: PathBuf,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("dir", &self.dir)
            .field("status", &self.status())
            .finish()
    }
}

impl Recorder {
    /// Start the writer thread (not recording until [`Recorder::start_recording`]).
    pub fn spawn(
        config: RecorderConfig,
        context: RecordingContext,
    ) -> Result<Recorder, RecorderError> {
        std::fs::create_dir_all(&config.dir).map_err(|source| RecorderError::Io {
            path: config.dir.clone(),
            source,
        })?;
        Recorder::spawn_with_sink(config, context, Box::new(DiskSink))
    }

    /// Like [`Recorder::spawn`], writing through `sink` (a test double, or another file system).
    pub fn spawn_with_sink(
        config: RecorderConfig,
        context: RecordingContext,
        sink: Box<dyn FileSink>,
    ) -> Result<Recorder, RecorderError> {
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
            capacity: config.queue_capacity,
            recording: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            writer: Mutex::new(writer::EngineStats::default()),
        });
        let service_start_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(writer::duration_ns)
            .unwrap_or(0);
        let dir = config.dir.clone();
        let host = config.host.clone();
        let mut engine = Engine::new(config, context, sink, host, service_start_ns);
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("bpc-recorder".into())
            .spawn(move || {
                let mut batch = VecDeque::new();
                loop {
                    thread_shared.pop_all(&mut batch);
                    for (_, command) in batch.drain(..) {
                        match command {
                            Command::Item(item) => engine.item(&item),
                            Command::Start => engine.start(),
                            Command::Stop => engine.stop(),
                            Command::Shutdown => {
                                let files = engine.finish();
                                *lock(&thread_shared.writer) = engine.stats().clone();
                                return files;
                            }
                        }
                    }
                    // The counters once per batch (they hold strings: a clone per item cost
                    // an allocation each).
                    *lock(&thread_shared.writer) = engine.stats().clone();
                }
            })
            .map_err(RecorderError::Thread)?;
        Ok(Recorder {
            shared,
            thread: Some(thread),
            dir,
        })
    }

    /// Begin writing files (the next item opens a new file).
    pub fn start_recording(&self) {
        self.shared.recording.store(true, Ordering::SeqCst);
        self.shared.push(Command::Start);
    }

    /// Finish the current file and stop writing (items queued before the call are written).
    pub fn stop_recording(&self) {
        self.shared.recording.store(false, Ordering::SeqCst);
        self.shared.push(Command::Stop);
    }

    fn push_item(&self, item: Item) {
        if self.shared.recording.load(Ordering::Relaxed) {
            self.shared.push(Command::Item(item));
        }
    }

    /// Queue a raw block (never blocks; dropped and counted when the queue is full).
    pub fn raw(&self, block: RawBlock) {
        self.push_item(Item::Raw(block));
    }

    /// Queue a decimated row (never blocks).
    pub fn decimated(&self, row: DecimatedRow) {
        self.push_item(Item::Decimated(row));
    }

    /// Queue an event (never blocks).
    pub fn event(&self, event: Event) {
        self.push_item(Item::Event(event));
    }

    /// Health. `dropped_total` counts items lost to a full queue and items the
    /// writer had to drop because no file could be written (after a write error).
    pub fn status(&self) -> RecorderStatus {
        let (depth, lag) = {
            let q = lock(&self.shared.queue);
            (
                q.items as u64,
                q.commands
                    .front()
                    .map_or(0.0, |(at, _)| at.elapsed().as_secs_f64()),
            )
        };
        let w = lock(&self.shared.writer).clone();
        RecorderStatus {
            recording: self.shared.recording.load(Ordering::Relaxed),
            file: w.file,
            files_total: w.files_total,
            bytes_written_total: w.bytes_written_total,
            messages_total: w.messages_total,
            queue_depth: depth,
            queue_lag_s: lag,
            dropped_total: self.shared.dropped.load(Ordering::Relaxed) + w.dropped_total,
            write_errors_total: w.write_errors_total,
            last_error: w.last_error,
        }
    }

    /// Flush, finish the file, join the thread; returns the files written.
    pub fn shutdown(mut self) -> Result<Vec<PathBuf>, RecorderError> {
        self.join()
    }

    fn join(&mut self) -> Result<Vec<PathBuf>, RecorderError> {
        let Some(thread) = self.thread.take() else {
            return Ok(Vec::new());
        };
        self.shared.push(Command::Shutdown);
        thread.join().map_err(|_| RecorderError::WriterPanicked {
            dir: self.dir.clone(),
        })
    }
}

impl Drop for Recorder {
    /// A recorder dropped without [`Recorder::shutdown`] still finishes its file.
    fn drop(&mut self) {
        if let Err(e) = self.join() {
            tracing::error!(error = %e, "recorder shutdown on drop");
        }
    }
}

/// Convenience for callers: [`recover`] into `<input stem>.recovered.mcap` beside the input.
pub fn recovered_path(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    input.with_file_name(format!("{stem}.recovered.mcap"))
}
