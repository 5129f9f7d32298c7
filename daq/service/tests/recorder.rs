//! The recorder end to end: files written through the real `Recorder` and
//! `Engine`, read back with the `mcap` crate; crash tolerance (truncation at
//! every offset); a full queue; a failing disk and the retry after it.

use std::collections::BTreeMap;
use std::io::{self, Cursor, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use bpc_daqd::recorder::{
    Engine, FileSink, Item, McapFile, Recorder, RecorderConfig, RecorderError, RecordingContext,
    WriteSeek, inspect, recover,
};
use bpc_daqd::stream::{DecimatedRow, Event, Level, RawBlock, Source};
use mcap::read::Options;

const T0: u64 = 1_797_541_440_000_000_000;
const PERIOD: u64 = 100_000;

fn tmp(name: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "recorder-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Block `seq` of `source`: 100 samples (10 ms), deterministic values.
fn block(source: Source, seq: u64) -> RawBlock {
    let n = 100u64;
    RawBlock {
        source,
        sequence: seq,
        first_index: seq * n,
        first_time_ns: T0 + seq * n * PERIOD,
        period_ns: PERIOD,
        index_stride: 1,
        gap_before: u64::from(seq == 3) * 7,
        flags: 0,
        volts_per_count: 1e-6,
        samples: (0..n)
            .map(|i| {
                let v = ((seq * n + i) as i32).wrapping_mul(2_654_435) >> 8;
                [v, -v, v / 3, source.index() as i32]
            })
            .collect(),
    }
}

fn context() -> RecordingContext {
    RecordingContext {
        attachments: vec![(
            "config.toml".into(),
            "application/toml".into(),
            b"[daq]\nrate = 10000\n".to_vec(),
        )],
        metadata: vec![("bench".into(), vec![("name".into(), "bench-a".into())])],
    }
}

fn config(dir: &Path) -> RecorderConfig {
    RecorderConfig {
        dir: dir.to_path_buf(),
        prefix: "t".into(),
        chunk_bytes: 4096,
        flush_interval: Duration::from_millis(50),
        host: "testhost".into(),
        ..RecorderConfig::default()
    }
}

/// Messages as `(topic, log_time, data)`.
type Msg = (String, u64, Vec<u8>);

fn messages_of(buf: &[u8]) -> Vec<Msg> {
    mcap::MessageStream::new(buf)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

fn metadata_of(buf: &[u8]) -> Vec<mcap::records::Metadata> {
    let summary = mcap::Summary::read(buf).unwrap().expect("summary");
    summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(buf, i).unwrap())
        .collect()
}

#[test]
fn recorder_writes_a_readable_file_with_every_topic() {
    let dir = tmp("roundtrip");
    let rec = Recorder::spawn(config(&dir), context()).unwrap();
    rec.raw(block(Source::Nf, 0)); // not recording yet: ignored
    rec.start_recording();
    for seq in 0..20 {
        for s in Source::ALL {
            rec.raw(block(s, seq));
        }
        rec.decimated(DecimatedRow {
            time_ns: T0 + seq * 10_000_000,
            x_m: Some(1e-6),
            ..Default::default()
        });
    }
    rec.event(Event {
        time_ns: T0 + 5,
        level: Level::Warning,
        name: "acquire.nf".into(),
        message: "gap".into(),
    });
    let files = rec.shutdown().unwrap();
    assert_eq!(files.len(), 1);
    let name = files[0].file_name().unwrap().to_str().unwrap();
    assert_eq!(name, "t-20261217T210400Z-0001.mcap");
    let buf = std::fs::read(&files[0]).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
    assert!(
        summary.chunk_indexes.len() > 1,
        "small chunk_bytes gives several chunks"
    );
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 20 * 4 + 20 + 1);
    let schemas: BTreeMap<_, _> = summary
        .schemas
        .values()
        .map(|s| (s.name.clone(), s.encoding.clone()))
        .collect();
    assert_eq!(schemas["bpc.RawBlock"], "protobuf");
    assert_eq!(schemas["bpc.DecimatedRow"], "jsonschema");
    assert_eq!(schemas["foxglove.Log"], "jsonschema");
    let ins = inspect(&files[0]).unwrap();
    assert!(ins.has_summary && ins.has_chunk_index && ins.complete);
    assert_eq!(ins.sources["nf"].blocks, 20);
    assert_eq!(ins.sources["nf"].samples, 2000);
    let expected_sum: i128 = (0..20)
        .flat_map(|seq| block(Source::Psd, seq).samples)
        .flatten()
        .map(i128::from)
        .sum();
    assert_eq!(ins.sources["psd"].sum_samples, expected_sum);
    assert_eq!(
        ins.sources["dac"].first_sample.as_deref(),
        Some(&block(Source::Dac, 0).samples[0][..])
    );
    assert_eq!(
        ins.sources["ff"].last_sample.as_deref(),
        Some(&block(Source::Ff, 19).samples[99][..])
    );
    assert_eq!(ins.sources["nf"].gaps.len(), 1);
    assert_eq!(ins.sources["nf"].gaps[0].missing_samples, 7);
    assert_eq!(ins.decimated_rows, 20);
    assert_eq!(ins.events, 1);
    assert_eq!(ins.attachments, ["config.toml"]);
    assert_eq!(ins.metadata, ["bench", "bpc"]);
    let bpc = metadata_of(&buf)
        .into_iter()
        .find(|m| m.name == "bpc")
        .unwrap();
    assert_eq!(bpc.metadata["host"], "testhost");
    assert_eq!(bpc.metadata["file_sequence"], "1");
    assert_eq!(bpc.metadata["start_time"], "2026-12-17T21:04:00.000000000Z");
    // Decimated rows are JSON with nulls for missing quantities.
    let row = messages_of(&buf)
        .into_iter()
        .find(|m| m.0 == "/bpc/decimated")
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&row.2).unwrap();
    assert_eq!(v["x_m"], 1e-6);
    assert!(v["nf"].is_null());
}

fn engine(dir: &Path, cfg: RecorderConfig, sink: Box<dyn FileSink>) -> Engine {
    let _ = dir;
    Engine::new(cfg, context(), sink, "testhost".into(), T0)
}

#[test]
fn files_rotate_by_data_time_and_size_and_each_carries_the_context() {
    let dir = tmp("rotate");
    let mut cfg = config(&dir);
    cfg.max_file_duration = Duration::from_millis(100); // 10 blocks per file
    let mut e = engine(&dir, cfg.clone(), Box::new(bpc_daqd::recorder::DiskSink));
    e.start();
    for seq in 0..35 {
        e.item(&Item::Raw(block(Source::Nf, seq)));
    }
    let files = e.finish();
    assert_eq!(files.len(), 4, "{files:?}");
    let mut total = 0;
    for (i, f) in files.iter().enumerate() {
        let buf = std::fs::read(f).unwrap();
        let n = messages_of(&buf).len();
        assert_eq!(n, if i < 3 { 10 } else { 5 });
        total += n;
        let ins = inspect(f).unwrap();
        assert_eq!(ins.attachments, ["config.toml"]);
        assert_eq!(ins.metadata, ["bench", "bpc"]);
        let bpc = metadata_of(&buf)
            .into_iter()
            .find(|m| m.name == "bpc")
            .unwrap();
        assert_eq!(bpc.metadata["file_sequence"], (i + 1).to_string());
        assert_eq!(bpc.metadata.contains_key("previous_file"), i > 0);
    }
    assert_eq!(total, 35);
    assert_eq!(e.stats().files_total, 4);
    assert_eq!(e.stats().messages_total, 35);

    // By size: a file closes once it holds max_file_bytes.
    let dir = tmp("rotate-size");
    let mut cfg = config(&dir);
    cfg.max_file_bytes = 8 * 1024;
    let mut e = engine(&dir, cfg, Box::new(bpc_daqd::recorder::DiskSink));
    e.start();
    for seq in 0..60 {
        e.item(&Item::Raw(block(Source::Psd, seq)));
    }
    let files = e.finish();
    assert!(files.len() >= 3, "{files:?}");
    let mut total = 0;
    for f in &files {
        let buf = std::fs::read(f).unwrap();
        let data_end = mcap::read::footer(&buf).unwrap().summary_start;
        // The data section passes the limit by at most one block (~2 KiB).
        assert!(
            data_end < 8 * 1024 + 2 * 1024,
            "{f:?}: data section of {data_end} bytes"
        );
        total += inspect(f).unwrap().sources["psd"].blocks;
    }
    assert_eq!(total, 60);
}

#[test]
fn start_and_stop_make_separate_files() {
    let dir = tmp("startstop");
    let rec = Recorder::spawn(config(&dir), context()).unwrap();
    rec.start_recording();
    rec.raw(block(Source::Nf, 0));
    rec.stop_recording();
    rec.raw(block(Source::Nf, 1)); // stopped: not recorded
    rec.start_recording();
    rec.raw(block(Source::Nf, 2));
    let files = rec.shutdown().unwrap();
    assert_eq!(files.len(), 2);
    for (f, seq) in files.iter().zip([0, 2]) {
        let ins = inspect(f).unwrap();
        assert!(ins.complete);
        assert_eq!(ins.sources["nf"].blocks, 1);
        assert_eq!(
            ins.sources["nf"].first_sample.as_deref(),
            Some(&block(Source::Nf, seq).samples[0][..])
        );
    }
}

/// A complete file written in memory with many small chunks.
fn sample_file() -> Vec<u8> {
    let dir = tmp("sample");
    let mut cfg = config(&dir);
    cfg.chunk_bytes = 1500;
    let info = bpc_daqd::recorder::writer::FileInfo {
        sequence: 1,
        host: "h".into(),
        service_start_ns: T0,
        start_ns: T0,
        previous: None,
    };
    let mut f = McapFile::create(Cursor::new(Vec::new()), &cfg, &context(), &info).unwrap();
    for seq in 0..12 {
        f.write(&Item::Raw(block(Source::Ff, seq))).unwrap();
        f.write(&Item::Decimated(DecimatedRow {
            time_ns: T0 + seq * 1_000_000,
            ..Default::default()
        }))
        .unwrap();
    }
    f.write(&Item::Event(Event {
        time_ns: T0,
        level: Level::Info,
        name: "x".into(),
        message: "y".into(),
    }))
    .unwrap();
    f.finish().unwrap().0.into_inner()
}

#[test]
fn a_cut_file_reads_up_to_its_last_complete_chunk_and_recovers() {
    let full = sample_file();
    let summary = mcap::Summary::read(&full).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 6,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    let chunk_messages: Vec<(u64, Vec<Msg>)> = summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            let msgs = summary
                .stream_chunk(&full, ci)
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    (m.channel.topic.clone(), m.log_time, m.data.into_owned())
                })
                .collect();
            (ci.chunk_start_offset + ci.chunk_length, msgs)
        })
        .collect();
    let all = messages_of(&full);
    assert_eq!(all.len(), 25);
    let dir = tmp("cut");
    let mut checked_recover = 0;
    let mut cut_points = vec![0, 4, 8, 12, 40];
    cut_points.extend((0..full.len()).step_by(7));
    cut_points.push(full.len() - 1);
    cut_points.sort_unstable();
    cut_points.dedup();
    for cut in cut_points {
        let part = &full[..cut];
        let expected: Vec<Msg> = chunk_messages
            .iter()
            .filter(|(end, _)| *end as usize <= cut)
            .flat_map(|(_, m)| m.clone())
            .collect();
        // The mcap crate's own reader gets exactly the messages of the complete chunks.
        let read: Vec<Msg> =
            match mcap::MessageStream::new_with_options(part, Options::IgnoreEndMagic.into()) {
                Ok(stream) => stream
                    .map_while(Result::ok)
                    .map(|m| (m.channel.topic.clone(), m.log_time, m.data.into_owned()))
                    .collect(),
                Err(_) => Vec::new(),
            };
        assert_eq!(
            read,
            expected,
            "MessageStream, cut at {cut} of {}",
            full.len()
        );
        // recover (on a subset of cuts: it writes files).
        if cut % 5 == 0 || cut < 64 || cut + 1 == full.len() {
            let input = dir.join(format!("cut-{cut}.mcap"));
            let output = dir.join(format!("cut-{cut}.recovered.mcap"));
            std::fs::write(&input, part).unwrap();
            match recover(&input, &output) {
                Ok(r) => {
                    assert_eq!(r.messages as usize, expected.len(), "recover, cut at {cut}");
                    assert_eq!(r.input.input_bytes as usize, cut);
                    let out = std::fs::read(&output).unwrap();
                    assert!(
                        mcap::Summary::read(&out).unwrap().is_some(),
                        "cut {cut}: output has a summary"
                    );
                    assert_eq!(
                        messages_of(&out),
                        expected,
                        "recovered messages, cut at {cut}"
                    );
                    let ins = inspect(&output).unwrap();
                    assert!(ins.complete && ins.has_summary);
                    let attachments: Vec<&str> = summary
                        .attachment_indexes
                        .iter()
                        .filter(|i| (i.offset + i.length) as usize <= cut)
                        .map(|i| i.name.as_str())
                        .collect();
                    let metadata: Vec<&str> = summary
                        .metadata_indexes
                        .iter()
                        .filter(|i| (i.offset + i.length) as usize <= cut)
                        .map(|i| i.name.as_str())
                        .collect();
                    assert_eq!(ins.attachments, attachments, "cut {cut}");
                    assert_eq!(ins.metadata, metadata, "cut {cut}");
                    assert_eq!(r.attachments as usize, attachments.len());
                    assert_eq!(r.metadata as usize, metadata.len());
                }
                Err(RecorderError::NotMcap { .. }) => assert!(cut < 8, "cut at {cut} is not MCAP?"),
                Err(e) => panic!("recover, cut at {cut}: {e}"),
            }
            checked_recover += 1;
        }
    }
    assert!(checked_recover > 100);
    // The complete file recovers to itself.
    let input = dir.join("full.mcap");
    std::fs::write(&input, &full).unwrap();
    let r = recover(&input, &dir.join("full.recovered.mcap")).unwrap();
    assert!(r.input.complete);
    assert_eq!(r.messages, 25);
}

#[test]
fn garbage_is_an_error_not_a_panic() {
    let dir = tmp("garbage");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file at all").unwrap();
    assert!(matches!(inspect(&junk), Err(RecorderError::NotMcap { .. })));
    assert!(matches!(
        recover(&junk, &dir.join("out.mcap")),
        Err(RecorderError::NotMcap { .. })
    ));
    let missing = dir.join("missing.mcap");
    let err = inspect(&missing).unwrap_err();
    assert!(err.to_string().contains("missing.mcap"), "{err}");
    // The magic followed by noise: readable up to nothing, never a panic.
    let mut noise = mcap::MAGIC.to_vec();
    noise.extend((0..4000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    let noisy = dir.join("noise.mcap");
    std::fs::write(&noisy, &noise).unwrap();
    let ins = inspect(&noisy).unwrap();
    assert_eq!(ins.messages, 0);
    assert!(ins.stopped_because.is_some());
}

/// A one-shot gate: the writer says it entered, then waits for release.
type Gate = Arc<Mutex<Option<(mpsc::Sender<()>, mpsc::Receiver<()>)>>>;
/// The in-memory files made so far.
type MemFiles = Arc<Mutex<Vec<(PathBuf, Arc<Mutex<Vec<u8>>>)>>>;

/// In-memory files; writes fail while `full` is set; the first write may wait on a gate.
#[derive(Clone, Default)]
struct MemSink {
    files: MemFiles,
    full: Arc<AtomicBool>,
    gate: Option<Gate>,
}

struct MemFile {
    data: Arc<Mutex<Vec<u8>>>,
    pos: usize,
    full: Arc<AtomicBool>,
    gate: Option<Gate>,
}

impl Write for MemFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if let Some(gate) = self.gate.take()
            && let Some((entered, release)) = gate.lock().unwrap().take()
        {
            entered.send(()).unwrap();
            release.recv().unwrap();
        }
        if self.full.load(Ordering::SeqCst) {
            return Err(io::Error::new(
                io::ErrorKind::StorageFull,
                "no space left on device",
            ));
        }
        let mut d = self.data.lock().unwrap();
        let end = self.pos + buf.len();
        if d.len() < end {
            d.resize(end, 0);
        }
        d[self.pos..end].copy_from_slice(buf);
        self.pos = end;
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for MemFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let len = self.data.lock().unwrap().len() as i64;
        let p = match to {
            SeekFrom::Start(p) => p as i64,
            SeekFrom::End(o) => len + o,
            SeekFrom::Current(o) => self.pos as i64 + o,
        };
        self.pos = p as usize;
        Ok(p as u64)
    }
}

impl FileSink for MemSink {
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn WriteSeek>> {
        if self.full.load(Ordering::SeqCst) {
            return Err(io::Error::new(
                io::ErrorKind::StorageFull,
                "no space left on device",
            ));
        }
        let data = Arc::new(Mutex::new(Vec::new()));
        self.files
            .lock()
            .unwrap()
            .push((path.to_path_buf(), data.clone()));
        Ok(Box::new(MemFile {
            data,
            pos: 0,
            full: self.full.clone(),
            gate: self.gate.clone(),
        }))
    }
}

impl MemSink {
    fn bytes(&self, i: usize) -> Vec<u8> {
        self.files.lock().unwrap()[i].1.lock().unwrap().clone()
    }
}

#[test]
fn a_full_queue_drops_and_counts_without_blocking() {
    let (entered_tx, entered_rx) = mpsc::channel();
    let (release_tx, release_rx) = mpsc::channel();
    let sink = MemSink {
        gate: Some(Arc::new(Mutex::new(Some((entered_tx, release_rx))))),
        ..Default::default()
    };
    let dir = tmp("queue");
    let mut cfg = config(&dir);
    cfg.queue_capacity = 8;
    let rec = Recorder::spawn_with_sink(cfg, context(), Box::new(sink.clone())).unwrap();
    rec.start_recording();
    rec.raw(block(Source::Nf, 0));
    // The writer took block 0 and is now stuck writing the file header.
    entered_rx.recv().unwrap();
    for seq in 1..=13 {
        rec.raw(block(Source::Nf, seq)); // returns although the writer is stuck
    }
    let s = rec.status();
    assert_eq!(s.queue_depth, 8);
    assert_eq!(s.dropped_total, 5);
    assert!(s.queue_lag_s >= 0.0);
    assert!(s.recording);
    release_tx.send(()).unwrap();
    let files = rec.shutdown().unwrap();
    assert_eq!(files.len(), 1);
    let dir2 = tmp("queue-out");
    let path = dir2.join("q.mcap");
    std::fs::write(&path, sink.bytes(0)).unwrap();
    let ins = inspect(&path).unwrap();
    assert!(ins.complete);
    assert_eq!(ins.sources["nf"].blocks, 9, "block 0 and the 8 queued ones");
    // Blocks 9..=13 were dropped: the file's last block is 8.
    assert_eq!(
        ins.sources["nf"].last_sample.as_deref(),
        Some(&block(Source::Nf, 8).samples[99][..])
    );
}

#[test]
fn a_full_disk_is_counted_and_recording_resumes_in_a_new_file() {
    let sink = MemSink::default();
    let dir = tmp("disk");
    let cfg = config(&dir); // flush every 50 ms of data time = every 5 blocks
    let mut e = engine(&dir, cfg, Box::new(sink.clone()));
    e.start();
    for seq in 0..10 {
        e.item(&Item::Raw(block(Source::Nf, seq)));
    }
    assert_eq!(e.stats().write_errors_total, 0);
    sink.full.store(true, Ordering::SeqCst);
    // Blocks 10..: the flush at block 10 fails; the file is abandoned.
    for seq in 10..20 {
        e.item(&Item::Raw(block(Source::Nf, seq)));
    }
    let s = e.stats().clone();
    assert_eq!(s.write_errors_total, 1, "{s:?}");
    assert!(
        s.last_error.as_deref().unwrap().contains("no space left"),
        "{s:?}"
    );
    assert!(s.file.is_none());
    assert_eq!(
        s.dropped_total, 10,
        "the failed block and the ones waiting for the retry"
    );
    // The retry (1 s of data time later) fails too: counted, backoff doubles.
    e.item(&Item::Raw(block(Source::Nf, 110)));
    assert_eq!(e.stats().write_errors_total, 2);
    // Space returns; the next try is 2 s after the failed one.
    sink.full.store(false, Ordering::SeqCst);
    e.item(&Item::Raw(block(Source::Nf, 200)));
    assert_eq!(e.stats().file, None, "still backing off");
    e.item(&Item::Raw(block(Source::Nf, 320)));
    assert!(e.stats().file.is_some(), "a fresh file after the backoff");
    e.item(&Item::Raw(block(Source::Nf, 321)));
    let files = e.finish();
    assert_eq!(files.len(), 2);
    assert_eq!(e.stats().dropped_total, 12);
    let out = tmp("disk-out");
    // The abandoned file holds what reached the disk before the error; recover saves it.
    let first = out.join("first.mcap");
    std::fs::write(&first, sink.bytes(0)).unwrap();
    let r = recover(&first, &out.join("first.recovered.mcap")).unwrap();
    // Chunks close every 4 KiB or 50 ms: blocks 0..=9 had reached the disk
    // before the flush after block 10 failed.
    assert_eq!(r.messages, 10);
    assert!(!r.input.complete);
    let second = out.join("second.mcap");
    std::fs::write(&second, sink.bytes(1)).unwrap();
    let ins = inspect(&second).unwrap();
    assert!(ins.complete);
    assert_eq!(ins.sources["nf"].blocks, 2);
    assert_eq!(ins.metadata, ["bench", "bpc"]);
}
