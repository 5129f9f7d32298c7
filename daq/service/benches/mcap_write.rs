//! MCAP write of raw blocks, 16 channels × 10 kHz (the four boards, four channels each, in
//! 10 ms blocks), through the recorder's own `McapFile` (protobuf encoding of every block, zstd
//! chunks, summary and index), against the official Python `mcap` writer given the same encoded
//! messages (`ci/bench/peers/mcap_write.py`; the peer does not encode protobuf, bpc does).
//!
//! Agreement: the peer reads both files back with the official reader and checks that they hold
//! the same messages (topic, log time, bytes) in the same order. The CPU figure is the time to
//! write one second of data, as a share of one core at 10 kHz (target ≤ 1 %). Two block sizes:
//! 10 ms blocks (100 samples), as the service records them (`bpc_daqd::acquire::RAW_BLOCK_NS`),
//! and 4 samples, one block per CAN FD frame, as it recorded them before it gathered them (the
//! difference is the per-message cost of the recorder).
//!
//! Run through `ci/bench.sh`, or
//! `BPC_BENCH_PYTHON=target/venv-bench/bin/python cargo bench -p bpc-daqd --bench mcap_write`;
//! `BPC_BENCH_QUICK=1` writes 5 s instead of 60 s; `BPC_BENCH_ZSTD_LEVEL` sets bpc's zstd level
//! (default: the recorder's, [`DEFAULT_ZSTD_LEVEL`]) to compare levels. The row gives both files'
//! sizes and both levels (the Python writer always uses zstandard's default, 3).

#[path = "../../benches/peer/mod.rs"]
mod peer;

use std::io::BufWriter;
use std::time::Duration;

use bpc_daqd::recorder::schema::{encode_raw, raw_schema_data, raw_topic};
use bpc_daqd::recorder::writer::FileInfo;
use bpc_daqd::recorder::{DEFAULT_ZSTD_LEVEL, McapFile, RecorderConfig, RecordingContext};
use bpc_daqd::stream::{RawBlock, Source};
use peer::{TempFile, Timings, Verdicts};

const T0: u64 = 1_797_541_440_000_000_000;

/// `seconds` of the four boards in blocks of `block` samples each.
fn blocks(seconds: u64, block: u64) -> Vec<RawBlock> {
    let mut state = 0x9E37_79B9_7F4A_7C15_u64;
    let mut noise = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 52) as i32) - 2048
    };
    let mut out = Vec::new();
    for b in 0..seconds * 10_000 / block {
        for source in Source::ALL {
            let samples = (0..block)
                .map(|_| {
                    let base = 1_000_000 * (source.index() as i32 + 1);
                    [
                        base + noise(),
                        base + noise(),
                        base + noise(),
                        base + noise(),
                    ]
                })
                .collect();
            out.push(RawBlock {
                source,
                sequence: b,
                first_index: b * block,
                first_time_ns: T0 + b * block * 100_000,
                period_ns: 100_000,
                index_stride: 1,
                gap_before: 0,
                flags: 0x0100,
                volts_per_count: 10.0 / f64::from(1u32 << 23),
                samples,
            });
        }
    }
    out
}

fn main() {
    let quick = peer::quick();
    let reps = peer::repeats();
    let seconds = if quick { 5 } else { 60 };
    let mut verdicts = Verdicts::new();
    // 10 ms blocks (100 samples), the service's size, and one block per CAN FD frame (4 samples),
    // its size before it gathered the frames' blocks.
    for block_len in [100, 4] {
        case(seconds, block_len, reps, &mut verdicts);
    }
    verdicts.finish();
}

fn case(seconds: u64, block_len: u64, reps: usize, verdicts: &mut Verdicts) {
    let blocks = blocks(seconds, block_len);
    let zstd_level = std::env::var("BPC_BENCH_ZSTD_LEVEL")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(DEFAULT_ZSTD_LEVEL);
    let config = RecorderConfig {
        chunk_bytes: 1 << 20,
        flush_interval: Duration::from_secs(1),
        host: "bench".into(),
        zstd_level,
        ..RecorderConfig::default()
    };
    let info = FileInfo {
        sequence: 1,
        host: "bench".into(),
        service_start_ns: T0,
        start_ns: T0,
        previous: None,
    };
    let bpc_file = TempFile::new("bpc.mcap");
    let (bpc_t, size) = Timings::measure(reps, || {
        let file = std::fs::File::create(&bpc_file.0).expect("create");
        let mut mcap = McapFile::create(
            BufWriter::with_capacity(1 << 16, file),
            &config,
            &RecordingContext::default(),
            &info,
        )
        .expect("mcap");
        for block in &blocks {
            mcap.write_raw(block).expect("write");
        }
        mcap.finish().expect("finish").1
    });
    let per_data_second = bpc_t.median_s() / seconds as f64;
    let core_pct = per_data_second * 100.0;
    println!(
        "mcap_write: {} blocks of {block_len} samples ({seconds} s × 16 ch × 10 kHz), {:.1} MB: bpc {} = {core_pct:.3} % of one core at 10 kHz",
        blocks.len(),
        size as f64 / 1e6,
        bpc_t.describe()
    );

    // The peer's input: the same messages, encoded once here: per message u16 source index,
    // u64 log time, u32 sequence, u32 length, the bytes; and the schema data.
    let mut framed = Vec::new();
    for block in &blocks {
        let data = encode_raw(block);
        framed.extend_from_slice(&(block.source.index() as u16).to_le_bytes());
        framed.extend_from_slice(&block.first_time_ns.to_le_bytes());
        framed.extend_from_slice(&(block.sequence as u32).to_le_bytes());
        framed.extend_from_slice(&(data.len() as u32).to_le_bytes());
        framed.extend_from_slice(&data);
    }
    let messages = TempFile::new("messages.bin");
    std::fs::write(&messages.0, &framed).expect("write messages");
    let schema = TempFile::new("schema.bin");
    std::fs::write(&schema.0, raw_schema_data()).expect("write schema");
    let topics = Source::ALL.map(raw_topic).join(",");

    let args: Vec<String> = [
        "--messages",
        messages.path(),
        "--schema",
        schema.path(),
        "--topics",
        &topics,
        "--chunk-bytes",
        &config.chunk_bytes.to_string(),
        "--repeats",
        &reps.to_string(),
        "--compare",
        bpc_file.path(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let name = format!("mcap-write-16ch-{block_len}-sample-blocks");
    let name = name.as_str();
    match peer::run_python_peer("mcap_write.py", &args) {
        Ok(run) => {
            peer::versions(&run);
            let same = run.result.first() == Some(&1.0);
            let compared = run.result.get(1).copied().unwrap_or(0.0);
            let peer_size = run.result.get(2).copied().unwrap_or(f64::NAN);
            let agree = if same && compared as usize == blocks.len() {
                format!(
                    "yes (the same {} messages, read back by the official reader)",
                    blocks.len()
                )
            } else {
                format!("NO ({} messages compared, files differ)", compared)
            };
            verdicts.check(name, same, &agree);
            println!("mcap_write: python mcap {}", run.timings.describe());
            let ratio = run.timings.median_s() / bpc_t.median_s();
            peer::row(
                &format!(
                    "MCAP write of raw blocks, 16 ch × 10 kHz, {seconds} s, {block_len}-sample blocks"
                ),
                &format!(
                    "{} = {core_pct:.3} % of one core at 10 kHz (target ≤ 1 %: {}); zstd level {zstd_level}, {:.1} MB",
                    bpc_t.describe(),
                    if core_pct <= 1.0 { "met" } else { "MISSED" },
                    size as f64 / 1e6,
                ),
                &format!(
                    "Python mcap writer, messages pre-encoded: {}; zstd level 3, {:.1} MB",
                    run.timings.describe(),
                    peer_size / 1e6,
                ),
                &format!(
                    "{ratio:.2}× (target ≥ 5×: {})",
                    if ratio >= 5.0 { "met" } else { "MISSED" }
                ),
                &agree,
                "ci/bench.sh --only mcap_write",
            );
        }
        Err(why) => peer::peer_missing(verdicts, name, &why),
    }
}
