//! What a recording of the real `bpc-daqd` process holds when the process
//! dies. `kill -9` while recording (flushing every 0.2 s of data): the file
//! has no summary and `inspect` says it is not complete, yet the `mcap`
//! crate's linear `MessageStream` reads it up to the cut, every raw topic's
//! block `sequence` contiguous from 0, at least every message the service had
//! reported written more than a flush interval before the kill; `bpc-daqd
//! recover` turns it into a file with a summary holding exactly those
//! messages. SIGTERM instead: exit 0, `recorded PATH` printed, the file
//! complete with a summary and index, and `bpc-daqd inspect` of it into a
//! closed pipe exits 0 without a panic.

mod cli_support;

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use bpc_daqd::recorder::inspect;
use bpc_daqd::recorder::schema::RawBlockProto;
use cli_support::{BIN, Daqd, StatusLine, temp_dir, virtual_config};
use prost::Message as _;

const START: Duration = Duration::from_secs(60);
const LINE: Duration = Duration::from_secs(10);

/// The messages of one file, per topic, in file order: `(log_time, data)`.
type Topics = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

/// Reads `path` with the `mcap` crate's linear reader until it ends or stops
/// at a broken record; returns the messages and the error it stopped at.
fn read_linear(path: &Path) -> (Topics, Option<String>) {
    let buf = std::fs::read(path).unwrap();
    let mut topics = Topics::new();
    let mut stopped = None;
    for m in mcap::MessageStream::new(&buf).expect("the file starts like an MCAP file") {
        match m {
            Ok(m) => topics
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, m.data.into_owned())),
            Err(e) => {
                stopped = Some(e.to_string());
                break;
            }
        }
    }
    (topics, stopped)
}

fn count(topics: &Topics) -> u64 {
    topics.values().map(|v| v.len() as u64).sum()
}

/// Every raw topic decodes as `bpc.RawBlock`, with `sequence` 0, 1, 2, ... and
/// its own source; all four boards' topics are there (the DAC's readback
/// flows while the servo writes setpoints). Returns the samples per raw topic.
fn check_raw_sequences(topics: &Topics) -> BTreeMap<String, usize> {
    let mut samples = BTreeMap::new();
    for source in ["nf", "ff", "psd", "dac"] {
        let topic = format!("/bpc/raw/{source}");
        let Some(blocks) = topics.get(&topic) else {
            panic!("no {topic} in {:?}", topics.keys());
        };
        assert!(!blocks.is_empty(), "{topic}");
        let mut n = 0;
        for (i, (log_time, data)) in blocks.iter().enumerate() {
            let b = RawBlockProto::decode(data.as_slice())
                .unwrap_or_else(|e| panic!("{topic} message {i}: {e}"));
            assert_eq!(b.sequence, i as u64, "{topic}: sequence not contiguous");
            assert_eq!(b.source, source, "{topic} message {i}");
            assert_eq!(b.first_time_ns, *log_time, "{topic} message {i}");
            assert_eq!(b.samples.len() % 4, 0, "{topic} message {i}");
            n += b.samples.len() / 4;
        }
        samples.insert(topic, n);
    }
    assert!(
        topics.get("/bpc/decimated").is_some_and(|v| !v.is_empty()),
        "no decimated rows: {:?}",
        topics.keys()
    );
    samples
}

/// Waits for status lines until the recorder has written messages to a file.
fn recording_started(d: &mut Daqd) -> StatusLine {
    d.wait_listening(START);
    d.wait_status(
        "a status line with recorder messages and a file",
        START,
        |s| s.messages > 0 && s.file.is_some(),
    )
}

#[test]
fn kill_9_while_recording_leaves_a_file_readable_up_to_the_cut_and_recoverable() {
    let dir = temp_dir("kill9");
    let config = virtual_config(&dir, 0.2);
    let mut d = Daqd::spawn(
        &dir,
        &[
            "--config",
            config.to_str().unwrap(),
            "--listen",
            "127.0.0.1:0",
            "--status-every-s",
            "0.5",
        ],
    );
    let noted = recording_started(&mut d);
    let noted_at = Instant::now();
    let file = noted.file.clone().unwrap();
    assert!(
        file.starts_with(dir.join("recordings")),
        "{file:?} is not in the configured directory"
    );
    // At least two more status lines and 1 s (five flush intervals) later:
    // everything counted in `noted` is in a chunk on disk by now.
    let mut later = Vec::new();
    while later.len() < 2 || noted_at.elapsed() < Duration::from_secs(1) {
        later.push(d.wait_status("another status line", LINE, |_| true));
    }
    let last = later.last().unwrap();
    assert!(last.messages > noted.messages, "{last:?} after {noted:?}");
    assert_eq!(last.file.as_ref(), Some(&file), "the file rotated");
    assert_eq!(last.dropped, 0, "{last:?}");

    let status = d.kill9();
    assert_eq!(status.signal(), Some(9), "{status:?}");

    // `inspect`: not complete, no summary, says where it stopped.
    let cut = inspect(&file).unwrap();
    assert!(!cut.complete, "{cut:?}");
    assert!(!cut.has_summary, "{cut:?}");
    assert!(cut.stopped_because.is_some(), "{cut:?}");
    assert!(
        cut.attachments.iter().any(|a| a == "bpc-daqd.toml"),
        "{:?}",
        cut.attachments
    );

    // The linear reader: everything up to the cut.
    let (topics, _stopped) = read_linear(&file);
    let readable = count(&topics);
    assert!(
        readable >= noted.messages,
        "{readable} messages readable, the service reported {} written more than 1 s before the kill",
        noted.messages
    );
    assert_eq!(readable, cut.messages, "inspect and MessageStream disagree");
    let samples = check_raw_sequences(&topics);
    for (topic, n) in &samples {
        let source = topic.rsplit('/').next().unwrap();
        assert_eq!(cut.sources[source].samples, *n as u64, "{topic}");
    }

    // `bpc-daqd recover`: a complete file with exactly those messages.
    let out = dir.join("recovered.mcap");
    let rec = Command::new(BIN)
        .arg("recover")
        .arg(&file)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        rec.status.code(),
        Some(0),
        "recover: {}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let said = String::from_utf8_lossy(&rec.stdout);
    assert!(
        said.contains(&format!("recovered into {}", out.display())),
        "{said}"
    );
    let buf = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .expect("the recovered file has a summary");
    assert_eq!(
        summary.stats.as_ref().map(|s| s.message_count),
        Some(readable)
    );
    assert!(!summary.chunk_indexes.is_empty());
    let (recovered, stopped) = read_linear(&out);
    assert_eq!(stopped, None, "the recovered file reads to its end");
    assert_eq!(
        recovered.keys().collect::<Vec<_>>(),
        topics.keys().collect::<Vec<_>>()
    );
    for (topic, messages) in &topics {
        let got = &recovered[topic];
        assert_eq!(got.len(), messages.len(), "{topic}: message count");
        assert!(got == messages, "{topic}: message contents differ");
    }
    let whole = inspect(&out).unwrap();
    assert!(whole.complete && whole.has_summary && whole.has_chunk_index);
    assert_eq!(whole.messages, readable);
    assert_eq!(whole.sources, cut.sources);
    assert_eq!(whole.attachments, cut.attachments);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The `recorded PATH` lines among `lines`.
fn recorded(lines: &[String]) -> Vec<PathBuf> {
    lines
        .iter()
        .filter_map(|l| l.strip_prefix("recorded "))
        .map(PathBuf::from)
        .collect()
}

#[test]
fn sigterm_finishes_the_file_and_exits_0() {
    let dir = temp_dir("sigterm");
    let config = virtual_config(&dir, 1.0);
    let mut d = Daqd::spawn(
        &dir,
        &[
            "--config",
            config.to_str().unwrap(),
            "--listen",
            "127.0.0.1:0",
            "--status-every-s",
            "0.2",
        ],
    );
    let noted = recording_started(&mut d);
    let file = noted.file.clone().unwrap();
    d.terminate();
    let (status, rest) = d.wait_exit(Duration::from_secs(30));
    assert_eq!(status.code(), Some(0), "{status:?}\n{}", d.stderr());
    assert_eq!(recorded(&rest), vec![file.clone()], "{rest:#?}");

    let i = inspect(&file).unwrap();
    assert!(i.complete && i.has_summary && i.has_chunk_index, "{i:?}");
    assert!(i.messages >= noted.messages, "{i:?} vs {noted:?}");
    let buf = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
    assert_eq!(summary.stats.map(|s| s.message_count), Some(i.messages));
    let (topics, stopped) = read_linear(&file);
    assert_eq!(stopped, None);
    assert_eq!(count(&topics), i.messages);
    check_raw_sequences(&topics);

    // `bpc-daqd inspect FILE | head`: a reader that goes away is no error.
    let mut child = Command::new(BIN)
        .arg("inspect")
        .arg(&file)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}
