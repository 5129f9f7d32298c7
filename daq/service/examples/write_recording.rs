//! Writes a deterministic synthetic recording through the real `Recorder`
//! (four sources, a gap, decimated rows with missing values, events) and its
//! `inspect()` JSON beside it, for `ci/recording_check.sh`.
//!
//! Usage: `cargo run -p bpc-daqd --example write_recording -- OUT_DIR`
//! prints `FILE EXPECTED_JSON`.

use std::path::PathBuf;
use std::time::Duration;

use bpc_daqd::recorder::{Recorder, RecorderConfig, RecordingContext, inspect};
use bpc_daqd::stream::{DecimatedRow, Event, Level, LoopState, QuadrantMean, RawBlock, Source};

const T0: u64 = 1_797_541_440_000_000_000;

fn main() -> anyhow::Result<()> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/recording-check".into()),
    );
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    let config = RecorderConfig {
        dir: dir.clone(),
        prefix: "synthetic".into(),
        chunk_bytes: 64 * 1024,
        flush_interval: Duration::from_millis(200),
        queue_capacity: 1 << 16,
        host: "ci".into(),
        ..RecorderConfig::default()
    };
    let context = RecordingContext {
        attachments: vec![(
            "config.toml".into(),
            "application/toml".into(),
            b"[recorder]\nprefix = \"synthetic\"\n".to_vec(),
        )],
        metadata: vec![("bench".into(), vec![("name".into(), "synthetic".into())])],
    };
    let recorder = Recorder::spawn(config, context)?;
    recorder.start_recording();
    let block_len = 100u64; // 10 ms at 10 kHz
    let mut sequence = [0u64; 4];
    for b in 0..200u64 {
        for source in Source::ALL {
            // The FF board loses block 50 (a gap of 100 samples, never interpolated).
            if source == Source::Ff && b == 50 {
                sequence[source.index()] += 1;
                continue;
            }
            let gap_before = if source == Source::Ff && b == 51 {
                block_len
            } else {
                0
            };
            let samples = (0..block_len)
                .map(|i| {
                    let n = (b * block_len + i) as i64;
                    let c = |k: i64| ((n * (k + 3) * 7919 + k * 104_729) % 65_536 - 32_768) as i32;
                    [c(0), c(1), c(2), c(3) + source.index() as i32]
                })
                .collect();
            recorder.raw(RawBlock {
                source,
                sequence: sequence[source.index()],
                first_index: b * block_len,
                first_time_ns: T0 + b * block_len * 100_000,
                period_ns: 100_000,
                index_stride: 1,
                gap_before,
                flags: 0,
                volts_per_count: 10.0 / 32_768.0,
                samples,
            });
            sequence[source.index()] += 1;
        }
        // 1 kHz decimated rows: 10 per block.
        for k in 0..10u64 {
            let i = b * 10 + k;
            let ff_missing = (500..510).contains(&i);
            recorder.decimated(DecimatedRow {
                time_ns: T0 + i * 1_000_000,
                index: i * 10,
                samples: [10, if ff_missing { 0 } else { 10 }, 10, 10],
                x_m: Some(1e-6 * (i as f64 * 0.01).sin()),
                y_m: Some(-2e-6 * (i as f64 * 0.01).cos()),
                theta_y_rad: (!ff_missing).then_some(1e-7),
                theta_x_rad: (!ff_missing).then_some(-1e-7),
                nf: Some(QuadrantMean {
                    horizontal: 0.01,
                    vertical: -0.02,
                    sum_v: 1.5,
                }),
                ff: (!ff_missing).then_some(QuadrantMean {
                    horizontal: 0.0,
                    vertical: 0.0,
                    sum_v: 1.2,
                }),
                psd_x_m: Some(0.0),
                psd_y_m: None,
                piezo_v: Some([10.0, 20.0, 30.0, 40.0]),
                loop_state: Some(LoopState::Locked),
            });
        }
    }
    recorder.event(Event {
        time_ns: T0,
        level: Level::Info,
        name: "acquire".into(),
        message: "streaming".into(),
    });
    recorder.event(Event {
        time_ns: T0 + 50 * block_len * 100_000,
        level: Level::Warning,
        name: "acquire.ff".into(),
        message: "gap of 100 samples".into(),
    });
    let status = recorder.status();
    let files = recorder.shutdown()?;
    anyhow::ensure!(files.len() == 1, "expected one file, got {files:?}");
    anyhow::ensure!(status.dropped_total == 0, "items dropped: {status:?}");
    let inspection = inspect(&files[0])?;
    let expected = files[0].with_extension("expected.json");
    std::fs::write(&expected, serde_json::to_string_pretty(&inspection)? + "\n")?;
    println!("{} {}", files[0].display(), expected.display());
    Ok(())
}
