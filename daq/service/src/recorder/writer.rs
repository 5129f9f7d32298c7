//! The MCAP writing core, with no thread and no clock: [`McapFile`] writes one
//! recording to any `Write + Seek` (schemas, channels, attachments, metadata,
//! messages, chunk closing by size and by data time), and [`Engine`] turns a
//! sequence of commands and items into a series of files (rotation by size and
//! by data time, write errors, retry with backoff).
//!
//! Both are driven only by the items they get, so tests feed them hand-made
//! blocks with chosen timestamps and in-memory sinks that fail on demand; the
//! writer thread in [`super`] is a thin loop around [`Engine`].

use std::collections::BTreeMap;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, McapError, WriteOptions};

use super::schema::{self, DECIMATED_TOPIC, EVENTS_TOPIC};
use super::{RecorderConfig, RecordingContext};
use crate::stream::{DecimatedRow, Event, RawBlock, Source};

/// One thing to record.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A raw block, to `/bpc/raw/<source>`.
    Raw(RawBlock),
    /// A decimated row, to `/bpc/decimated`.
    Decimated(DecimatedRow),
    /// An event, to `/bpc/events`.
    Event(Event),
}

impl Item {
    /// The item's data time (its log time), ns since the Unix epoch.
    pub fn time_ns(&self) -> u64 {
        match self {
            Item::Raw(b) => b.first_time_ns,
            Item::Decimated(r) => r.time_ns,
            Item::Event(e) => e.time_ns,
        }
    }
}

/// A destination that counts the bytes it holds (the file size as written).
struct Counted<W> {
    inner: W,
    pos: u64,
    size: Arc<AtomicU64>,
}

impl<W: Write> Write for Counted<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.size.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counted<W> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
    }
}

/// What a file says about itself in its `bpc` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct FileInfo {
    /// Number of the file since the service started (1, 2, ...).
    pub sequence: u32,
    /// Host name of the machine recording.
    pub host: String,
    /// When the service started (wall clock), ns since the Unix epoch.
    pub service_start_ns: u64,
    /// Data time of the file's first item, ns since the Unix epoch.
    pub start_ns: u64,
    /// The file this one continues, when it follows a rotation.
    pub previous: Option<String>,
}

/// One MCAP recording being written to `W`.
pub struct McapFile<W: Write + Seek> {
    writer: mcap::Writer<Counted<W>>,
    size: Arc<AtomicU64>,
    raw_channels: [u16; 4],
    decimated_channel: u16,
    events_channel: u16,
    sequences: BTreeMap<u16, u32>,
    start_ns: u64,
    last_flush_ns: u64,
    open_chunk_bytes: u64,
    chunk_bytes: u64,
    flush_interval_ns: u64,
    messages: u64,
    /// The message being encoded (reused: no allocation per message).
    buf: Vec<u8>,
}

/// Per-message overhead counted towards a chunk's size (record header + message header).
const MESSAGE_OVERHEAD: u64 = 9 + 22;

impl<W: Write + Seek> McapFile<W> {
    /// Starts a recording in `w`: header, schemas and channels, the context's
    /// attachments and metadata and a `bpc` metadata record, then flushes it
    /// all to `w` so even a file killed at once holds them.
    pub fn create(
        w: W,
        config: &RecorderConfig,
        context: &RecordingContext,
        info: &FileInfo,
    ) -> Result<McapFile<W>, McapError> {
        let size = Arc::new(AtomicU64::new(0));
        let counted = Counted {
            inner: w,
            pos: 0,
            size: size.clone(),
        };
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(config.zstd_level)
            .profile("")
            .library(format!(
                "bpc-daqd/{} {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            // Chunks end only where this file decides (size or data time), see `write`.
            .chunk_size(None)
            .compression_threads(0)
            .create(counted)?;
        let raw_schema = writer.add_schema(
            schema::RAW_SCHEMA_NAME,
            "protobuf",
            &schema::raw_schema_data(),
        )?;
        let decimated_schema = writer.add_schema(
            schema::DECIMATED_SCHEMA_NAME,
            "jsonschema",
            schema::decimated_json_schema().to_string().as_bytes(),
        )?;
        let log_schema = writer.add_schema(
            schema::LOG_SCHEMA_NAME,
            "jsonschema",
            schema::log_json_schema().to_string().as_bytes(),
        )?;
        let mut raw_channels = [0u16; 4];
        for source in Source::ALL {
            let metadata = BTreeMap::from([
                ("source".to_string(), source.name().to_string()),
                (
                    "channel_names".to_string(),
                    source.channel_names().join(","),
                ),
                ("unit".to_string(), source.unit().to_string()),
            ]);
            raw_channels[source.index()] = writer.add_channel(
                raw_schema,
                &schema::raw_topic(source),
                "protobuf",
                &metadata,
            )?;
        }
        let decimated_channel =
            writer.add_channel(decimated_schema, DECIMATED_TOPIC, "json", &BTreeMap::new())?;
        let events_channel =
            writer.add_channel(log_schema, EVENTS_TOPIC, "json", &BTreeMap::new())?;
        for (name, media_type, data) in &context.attachments {
            writer.attach(&Attachment {
                log_time: info.start_ns,
                create_time: info.start_ns,
                name: name.clone(),
                media_type: media_type.clone(),
                data: data.as_slice().into(),
            })?;
        }
        for (name, pairs) in &context.metadata {
            writer.write_metadata(&Metadata {
                name: name.clone(),
                metadata: pairs.iter().cloned().collect(),
            })?;
        }
        let mut bpc = BTreeMap::from([
            ("service".to_string(), "bpc-daqd".to_string()),
            (
                "service_version".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            ("host".to_string(), info.host.clone()),
            ("file_sequence".to_string(), info.sequence.to_string()),
            ("start_time".to_string(), utc_rfc3339(info.start_ns)),
            ("start_time_ns".to_string(), info.start_ns.to_string()),
            (
                "service_start_time".to_string(),
                utc_rfc3339(info.service_start_ns),
            ),
        ]);
        if let Some(previous) = &info.previous {
            bpc.insert("previous_file".to_string(), previous.clone());
        }
        writer.write_metadata(&Metadata {
            name: "bpc".to_string(),
            metadata: bpc,
        })?;
        writer.flush()?;
        Ok(McapFile {
            writer,
            size,
            raw_channels,
            decimated_channel,
            events_channel,
            sequences: BTreeMap::new(),
            start_ns: info.start_ns,
            last_flush_ns: info.start_ns,
            open_chunk_bytes: 0,
            chunk_bytes: config.chunk_bytes,
            flush_interval_ns: duration_ns(config.flush_interval),
            messages: 0,
            buf: Vec::new(),
        })
    }

    /// Writes one item. Closes the chunk and flushes to `W` when the open chunk
    /// reaches `chunk_bytes` or when `flush_interval` of data time passed since
    /// the last flush.
    pub fn write(&mut self, item: &Item) -> Result<(), McapError> {
        let channel_id = match item {
            Item::Raw(block) => return self.write_raw(block),
            Item::Decimated(row) => {
                self.buf = schema::encode_decimated(row).map_err(json_error)?;
                self.decimated_channel
            }
            Item::Event(event) => {
                self.buf = schema::encode_event(event).map_err(json_error)?;
                self.events_channel
            }
        };
        self.write_buf(channel_id, item.time_ns())
    }

    /// Writes one raw block (as [`McapFile::write`] of an [`Item::Raw`], without the item).
    pub fn write_raw(&mut self, block: &RawBlock) -> Result<(), McapError> {
        schema::encode_raw_into(block, &mut self.buf);
        self.write_buf(self.raw_channels[block.source.index()], block.first_time_ns)
    }

    /// Writes the message in `self.buf` to `channel_id` at `time`.
    fn write_buf(&mut self, channel_id: u16, time: u64) -> Result<(), McapError> {
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: time,
            publish_time: time,
        };
        *sequence = sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.messages += 1;
        self.open_chunk_bytes += self.buf.len() as u64 + MESSAGE_OVERHEAD;
        if self.open_chunk_bytes >= self.chunk_bytes
            || time.saturating_sub(self.last_flush_ns) >= self.flush_interval_ns
        {
            self.flush()?;
            self.last_flush_ns = time;
        }
        Ok(())
    }

    /// Closes the open chunk (if any) and flushes `W`: everything written so
    /// far is readable even if the process dies now.
    pub fn flush(&mut self) -> Result<(), McapError> {
        self.writer.flush()?;
        self.open_chunk_bytes = 0;
        Ok(())
    }

    /// Bytes written to `W` so far.
    pub fn bytes(&self) -> u64 {
        self.size.load(Ordering::Relaxed)
    }

    /// Bytes of the open chunk not yet written to `W` (uncompressed estimate).
    pub fn pending_bytes(&self) -> u64 {
        self.open_chunk_bytes
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Data time of the file's first item.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Writes the summary and index and flushes; returns `W` and the file size.
    pub fn finish(mut self) -> Result<(W, u64), McapError> {
        self.writer.finish()?;
        let mut counted = self.writer.into_inner();
        counted.flush()?;
        let size = self.size.load(Ordering::Relaxed);
        Ok((counted.inner, size))
    }
}

/// An error and its causes, `: `-separated (the `mcap` crate's I/O errors hide the OS error in `source`).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        let text = cause.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        next = cause.source();
    }
    out
}

fn json_error(e: serde_json::Error) -> McapError {
    McapError::Io(io::Error::new(io::ErrorKind::InvalidData, e))
}

/// A `Duration` in ns, saturating.
pub(crate) fn duration_ns(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Where the engine's files go: the file system, or a test double.
pub trait FileSink: Send {
    /// Creates a new file at `path` (failing if it exists).
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn WriteSeek>>;
}

/// What a [`FileSink`] returns.
pub trait WriteSeek: Write + Seek + Send {}
impl<T: Write + Seek + Send> WriteSeek for T {}

/// The real sink: buffered files in the recording directory (created if missing).
#[derive(Debug, Default, Clone, Copy)]
pub struct DiskSink;

impl FileSink for DiskSink {
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn WriteSeek>> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)?;
        Ok(Box::new(io::BufWriter::with_capacity(256 * 1024, file)))
    }
}

/// Counters of the engine (the writer side of [`crate::status::RecorderStatus`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EngineStats {
    /// Whether a recording is running.
    pub recording: bool,
    /// The file being written.
    pub file: Option<String>,
    /// Files started since the engine was made.
    pub files_total: u64,
    /// Bytes written, all files.
    pub bytes_written_total: u64,
    /// Messages written, all files.
    pub messages_total: u64,
    /// Items dropped by the writer because no file could be written.
    pub dropped_total: u64,
    /// Write errors.
    pub write_errors_total: u64,
    /// The last write error, for a person.
    pub last_error: Option<String>,
}

struct Open {
    file: McapFile<Box<dyn WriteSeek>>,
    path: PathBuf,
}

/// Turns commands and items into files: rotation, errors, retries.
pub struct Engine {
    config: RecorderConfig,
    context: RecordingContext,
    sink: Box<dyn FileSink>,
    host: String,
    service_start_ns: u64,
    open: Option<Open>,
    files: Vec<PathBuf>,
    next_sequence: u32,
    previous: Option<String>,
    /// After a failure: data time before which no new file is tried, and the current backoff.
    retry: Option<(u64, u64)>,
    backoff_ns: u64,
    finished_bytes: u64,
    finished_messages: u64,
    stats: EngineStats,
}

/// First wait after a write error before a new file is tried (data time).
pub const RETRY_BACKOFF_MIN: std::time::Duration = std::time::Duration::from_secs(1);
/// Longest wait between tries.
pub const RETRY_BACKOFF_MAX: std::time::Duration = std::time::Duration::from_secs(60);

impl Engine {
    /// An engine writing to `sink`, not recording.
    pub fn new(
        config: RecorderConfig,
        context: RecordingContext,
        sink: Box<dyn FileSink>,
        host: String,
        service_start_ns: u64,
    ) -> Engine {
        Engine {
            config,
            context,
            sink,
            host,
            service_start_ns,
            open: None,
            files: Vec::new(),
            next_sequence: 1,
            previous: None,
            retry: None,
            backoff_ns: duration_ns(RETRY_BACKOFF_MIN),
            finished_bytes: 0,
            finished_messages: 0,
            stats: EngineStats::default(),
        }
    }

    /// Begins recording: the next item opens a new file.
    pub fn start(&mut self) {
        if !self.stats.recording {
            self.stats.recording = true;
            self.retry = None;
            self.previous = None;
        }
    }

    /// Finishes the current file and stops recording.
    pub fn stop(&mut self) {
        self.close();
        self.stats.recording = false;
        self.retry = None;
    }

    /// Records one item (ignored when not recording).
    pub fn item(&mut self, item: &Item) {
        if !self.stats.recording {
            return;
        }
        let time = item.time_ns();
        if let Some(open) = &self.open {
            let span = time.saturating_sub(open.file.start_ns());
            if open.file.bytes() + open.file.pending_bytes() >= self.config.max_file_bytes
                || span >= duration_ns(self.config.max_file_duration)
            {
                self.close();
            }
        }
        if self.open.is_none() {
            if let Some((at, _)) = self.retry
                && time < at
            {
                self.stats.dropped_total += 1;
                return;
            }
            if !self.open_file(time) {
                self.stats.dropped_total += 1;
                return;
            }
        }
        let Some(open) = self.open.as_mut() else {
            return;
        };
        let before = open.file.bytes();
        match open.file.write(item) {
            Ok(()) => {
                if open.file.bytes() > before {
                    // Something reached `W` (a chunk was flushed): the disk takes data again.
                    self.backoff_ns = duration_ns(RETRY_BACKOFF_MIN);
                }
                self.refresh();
            }
            Err(e) => {
                self.stats.dropped_total += 1;
                let message = format!("writing {}: {}", open.path.display(), error_chain(&e));
                self.fail(time, message);
            }
        }
    }

    /// Finishes the current file; returns every file started.
    pub fn finish(&mut self) -> Vec<PathBuf> {
        self.stop();
        self.files.clone()
    }

    /// The counters.
    pub fn stats(&self) -> &EngineStats {
        &self.stats
    }

    /// Files started so far.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    fn refresh(&mut self) {
        let (bytes, messages) = self
            .open
            .as_ref()
            .map_or((0, 0), |o| (o.file.bytes(), o.file.messages()));
        self.stats.bytes_written_total = self.finished_bytes + bytes;
        self.stats.messages_total = self.finished_messages + messages;
        // The path string changes only with the file: format it then, not per item.
        let open = self.open.as_ref().map(|o| o.path.as_path());
        if self.stats.file.as_deref().map(std::path::Path::new) != open {
            self.stats.file = open.map(|p| p.display().to_string());
        }
    }

    fn open_file(&mut self, time: u64) -> bool {
        let mut sequence = self.next_sequence;
        // A name already taken (a previous run in the same second) takes the next number.
        let (path, w) = loop {
            let name = format!(
                "{}-{}-{:04}.mcap",
                self.config.prefix,
                utc_compact(time),
                sequence
            );
            let path = self.config.dir.join(name);
            match self.sink.create(&path) {
                Ok(w) => break (path, w),
                Err(e)
                    if e.kind() == io::ErrorKind::AlreadyExists
                        && sequence < self.next_sequence + 1000 =>
                {
                    sequence += 1;
                }
                Err(e) => {
                    self.fail(time, format!("creating {}: {e}", path.display()));
                    return false;
                }
            }
        };
        self.next_sequence = sequence + 1;
        self.stats.files_total += 1;
        self.files.push(path.clone());
        let info = FileInfo {
            sequence,
            host: self.host.clone(),
            service_start_ns: self.service_start_ns,
            start_ns: time,
            previous: self.previous.clone(),
        };
        match McapFile::create(w, &self.config, &self.context, &info) {
            Ok(file) => {
                self.open = Some(Open { file, path });
                self.retry = None;
                self.refresh();
                true
            }
            Err(e) => {
                self.fail(
                    time,
                    format!("starting {}: {}", path.display(), error_chain(&e)),
                );
                false
            }
        }
    }

    /// Abandons the open file after an error (what reached the disk stays, up
    /// to its last complete chunk, for `recover`) and schedules a new try.
    fn fail(&mut self, time: u64, message: String) {
        if let Some(open) = self.open.take() {
            self.finished_bytes += open.file.bytes();
            self.finished_messages += open.file.messages();
            self.previous = open
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned());
            // Dropping the writer may try to write the summary; that error is the same disk's.
            drop(open);
        }
        tracing::warn!(error = %message, "recorder write error");
        self.stats.write_errors_total += 1;
        self.stats.last_error = Some(message);
        self.retry = Some((time.saturating_add(self.backoff_ns), self.backoff_ns));
        self.backoff_ns = (self.backoff_ns.saturating_mul(2)).min(duration_ns(RETRY_BACKOFF_MAX));
        self.refresh();
    }

    fn close(&mut self) {
        let Some(open) = self.open.take() else { return };
        let path = open.path.clone();
        let messages = open.file.messages();
        let written = open.file.bytes();
        match open.file.finish() {
            Ok((_, size)) => {
                self.finished_bytes += size;
                self.finished_messages += messages;
                self.previous = path.file_name().map(|n| n.to_string_lossy().into_owned());
                self.refresh();
            }
            Err(e) => {
                self.finished_bytes += written;
                self.finished_messages += messages;
                let time = 0;
                self.fail(
                    time,
                    format!("finishing {}: {}", path.display(), error_chain(&e)),
                );
                // A failed finish does not delay the next file beyond the next item.
                self.retry = None;
            }
        }
    }
}

/// Civil date of a day count since 1970-01-01 (Howard Hinnant's algorithm).
fn civil(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

fn utc_parts(ns: u64) -> (i64, u32, u32, u64, u64, u64, u64) {
    let secs = ns / 1_000_000_000;
    let (y, m, d) = civil((secs / 86_400) as i64);
    let rem = secs % 86_400;
    (
        y,
        m,
        d,
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        ns % 1_000_000_000,
    )
}

/// `20261217T210400Z`: a time for file names.
pub fn utc_compact(ns: u64) -> String {
    let (y, mo, d, h, mi, s, _) = utc_parts(ns);
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z")
}

/// `2026-12-17T21:04:00.000000000Z`.
pub fn utc_rfc3339(ns: u64) -> String {
    let (y, mo, d, h, mi, s, n) = utc_parts(ns);
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{n:09}Z")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formats() {
        // 2026-12-17T21:04:00Z
        let ns = 1_797_541_440u64 * 1_000_000_000 + 5;
        assert_eq!(utc_compact(ns), "20261217T210400Z");
        assert_eq!(utc_rfc3339(ns), "2026-12-17T21:04:00.000000005Z");
        assert_eq!(utc_compact(0), "19700101T000000Z");
        assert_eq!(utc_compact(951_782_400 * 1_000_000_000), "20000229T000000Z");
    }
}
