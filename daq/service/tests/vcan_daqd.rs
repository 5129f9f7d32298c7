//! The vcan suite's DAQ test: `bpc sim serve --realtime` in a second process
//! puts the virtual bench's four boards on kernel SocketCAN (`vcan0`, or
//! `BPC_VCAN_IFACE`), and the service (in this process, through
//! [`bpc_daqd::service::start`]) acquires them for a few seconds of real time
//! and records them. The recording is then checked: every ADC board's raw
//! topic holds samples, contiguous or with gaps exactly where its blocks'
//! `gap_before` say and as many as the service reported missing, and the
//! decimated topic holds rows with finite beam values. Run by `ci/vcan.sh`:
//!
//! ```text
//! cargo build -p bpc-harness --bin bpc
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_daqd)
//! ```
//!
//! The `bpc` binary is `bpc-harness`'s, so Cargo does not build it for this
//! test: it is looked up next to the test executable's directory
//! (`target/<profile>/bpc`), which `ci/vcan.sh`'s build step fills (it builds
//! `bpc-harness`'s vcan tests, which produce it, and `bpc` itself).
//!
//! The rates suit a one-CPU guest whose vcan carries some 5700 CAN FD frames/s:
//! 1 kHz, 4 samples per frame (250 frames/s per board), servo off (the DAC is
//! only listened to and polled).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bpc_daqd::config::Config;
use bpc_daqd::recorder::schema::{DECIMATED_TOPIC, RawBlockProto, raw_topic};
use bpc_daqd::service::{Options, start};
use bpc_daqd::status::{DeviceStatus, Snapshot};
use bpc_daqd::stream::Source;
use prost::Message as _;

/// Samples per ADC board to acquire before stopping (3 s at 1 kHz).
const SAMPLES_WANTED: u64 = 3000;

fn iface() -> String {
    std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())
}

/// `bpc-harness`'s `bpc` binary: `target/<profile>/bpc`, the parent of the
/// `deps/` directory this test executable is in.
fn bpc_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable lives in target/<profile>/deps/");
    let bpc = profile_dir.join("bpc");
    assert!(
        bpc.is_file(),
        "{} not found: build it with `cargo build -p bpc-harness --bin bpc` (ci/vcan.sh does)",
        bpc.display()
    );
    bpc
}

/// The served bench; killed when dropped (also when the test fails).
struct Serve(Child);

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `bpc sim serve` on the interface in real time and waits for its
/// `ready` line (read line by line on a thread, with a deadline).
fn serve_bench() -> Serve {
    let mut child = Command::new(bpc_binary())
        .args([
            "sim",
            "serve",
            "--bus",
            &format!("socketcan:{}", iface()),
            "--realtime",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start bpc sim serve");
    let stdout = child.stdout.take().unwrap();
    let serve = Serve(child);
    let (tx, rx) = mpsc::channel();
    // Reads to the end, so the child never blocks on a full pipe.
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut announced = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) if line == "ready" => break,
            Ok(line) => announced.push(line),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                panic!("bpc sim serve printed no `ready` line within 30 s; it said {announced:?}")
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                panic!("bpc sim serve ended before its `ready` line; it said {announced:?}")
            }
        }
    }
    assert!(
        announced.iter().any(|l| l.contains("real time")),
        "{announced:?}"
    );
    serve
}

/// The zero-tilt voltage of each piezo axis of the served bench.
fn zero_tilt_v() -> [f64; 4] {
    let plant = bpc_sim::bench::Bench::virgo_lab()
        .plant
        .expect("the virgo-lab bench has a plant");
    [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y].map(|a| a.v_zero)
}

/// Centres the mirrors before the service starts: with the servo off nobody
/// else drives the DAC, and at its power-on 0 V the beam misses most of the
/// FF quadrant. The board's safe voltage is its output in SAFE (its own
/// slow path; the service then only listens and polls).
async fn centre_mirrors() {
    use bpc_drivers::can::OpenOptions;
    use bpc_drivers::can::link::LinkConfig;
    use bpc_drivers::can::node::NodeId;
    use bpc_drivers::dac::codec::DacAxis;
    use bpc_drivers::dac::driver::{DacConfig, DacDriver};
    use bpc_drivers::selector::Selector;
    let sel: Selector = format!("socketcan:{}", iface()).parse().unwrap();
    let bus = sel.open_can(&OpenOptions::fd()).unwrap();
    let mut dac = DacDriver::new(
        bus,
        NodeId::DAC,
        DacConfig {
            link: LinkConfig {
                request_timeout: Duration::from_millis(500),
                heartbeat_timeout: Duration::from_secs(1),
                ..LinkConfig::default()
            },
            ..DacConfig::default()
        },
    )
    .unwrap();
    let v = zero_tilt_v();
    for axis in DacAxis::ALL {
        dac.set_safe_voltage(axis, v[axis.index()])
            .await
            .unwrap_or_else(|e| panic!("setting the DAC's {axis:?} safe voltage: {e}"));
    }
}

fn config() -> Config {
    let bus = format!("socketcan:{}", iface());
    let text = format!(
        r#"
[service]
update_interval_s = 0.1

[bench]
virtual = false

[acquisition]
rate_hz = 1000
samples_per_frame = 4
decimated_rate_hz = 100
heartbeat_timeout_s = 1
request_timeout_s = 0.5

[devices]
nf = "{bus}"
ff = "{bus}"
psd = "{bus}"
dac = "{bus}"

[recording]
autostart = true

[servo]
enabled = false
"#
    );
    Config::parse(&text, "vcan_daqd.toml", None).expect("the test's configuration is valid")
}

fn device(s: &Snapshot, source: Source) -> &DeviceStatus {
    s.devices
        .iter()
        .find(|d| d.source == source)
        .unwrap_or_else(|| panic!("no {source} in the snapshot: {:?}", s.devices))
}

/// Whether the service has acquired enough: every ADC board with
/// [`SAMPLES_WANTED`] samples more than `base`, the DAC's voltages polled.
fn enough(s: &Snapshot, base: &[u64]) -> bool {
    [Source::Nf, Source::Ff, Source::Psd]
        .iter()
        .zip(base)
        .all(|(&src, &b)| {
            // Not `up` as well: on a loaded one-CPU guest the heartbeat
            // supervision (1 s) can flap while the streams flow; the
            // recording is what is checked.
            device(s, src).samples_total >= b + SAMPLES_WANTED
        })
        && s.piezo.command_v.iter().all(Option::is_some)
}

/// A fresh directory for the recording.
fn record_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("bpc-daqd-vcan-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The raw blocks of one source over all files, in sequence order.
fn raw_blocks(files: &[PathBuf], source: Source) -> Vec<RawBlockProto> {
    let topic = raw_topic(source);
    let mut blocks = Vec::new();
    for f in files {
        let bytes = std::fs::read(f).unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == topic {
                blocks.push(RawBlockProto::decode(&m.data[..]).unwrap());
            }
        }
    }
    blocks.sort_by_key(|b| b.sequence);
    blocks
}

/// The decimated rows of all files, as JSON.
fn decimated_rows(files: &[PathBuf]) -> Vec<serde_json::Value> {
    let mut rows = Vec::new();
    for f in files {
        let bytes = std::fs::read(f).unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == DECIMATED_TOPIC {
                rows.push(serde_json::from_slice(&m.data).unwrap());
            }
        }
    }
    rows
}

/// Checks one ADC board's recorded blocks against each other and against the
/// status the service reported at `reported`: blocks numbered without a hole,
/// each starting where the previous ended plus its `gap_before`, and at the
/// block where the reported sample count is reached, the recorded gaps add up
/// to the reported missing samples. Returns `(samples, missing)` recorded.
fn check_contiguous(
    source: Source,
    blocks: &[RawBlockProto],
    reported: &DeviceStatus,
) -> (u64, u64) {
    assert!(!blocks.is_empty(), "no {source} blocks recorded");
    let (mut samples, mut missing) = (0u64, 0u64);
    let mut at_report = None;
    let mut next: Option<u64> = None;
    for (k, b) in blocks.iter().enumerate() {
        assert_eq!(
            b.sequence, k as u64,
            "{source}: a block is missing from the recording"
        );
        assert_eq!(b.channels, 4, "{source}: {b:?}");
        assert!(b.index_stride >= 1, "{source}: {b:?}");
        let n = (b.samples.len() / 4) as u64;
        assert!(n > 0 && b.samples.len() % 4 == 0, "{source}: {b:?}");
        if let Some(expected) = next {
            assert_eq!(
                b.first_index,
                expected + b.gap_before * b.index_stride,
                "{source}: block {} starts at index {} but the previous ended at {expected} \
                 and it says {} samples are missing before it",
                b.sequence,
                b.first_index,
                b.gap_before
            );
        }
        next = Some(b.first_index + n * b.index_stride);
        samples += n;
        missing += b.gap_before;
        if samples == reported.samples_total {
            at_report = Some(missing);
        }
    }
    let at_report = at_report.unwrap_or_else(|| {
        panic!(
            "{source}: no block boundary of the recording matches the {} samples the service \
             reported (recorded {samples})",
            reported.samples_total
        )
    });
    assert_eq!(
        at_report, reported.missing_samples_total,
        "{source}: the recording's gaps disagree with the missing samples the service reported ({reported:?})"
    );
    (samples, missing)
}

#[test]
fn the_service_records_every_board_of_a_bench_served_over_vcan() {
    let mut serve = serve_bench();
    let dir = record_dir();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (last, files) = runtime.block_on(async {
        tokio::time::timeout(Duration::from_secs(10), centre_mirrors())
            .await
            .expect("centring the mirrors over the DAC's slow path took over 10 s");
        let running = start(
            config(),
            Options {
                record_dir: Some(dir.clone()),
                http: false,
                ..Options::default()
            },
            bpc_daqd::acquire::system_clock(),
        )
        .await
        .expect("the service starts");
        // The snapshot is published every update interval; look at each one
        // until the service sees the beam on both quadrants (the mirrors
        // settle after the centring step), then until every board delivered
        // SAMPLES_WANTED more samples, each within a deadline.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        let beam_seen = loop {
            tick.tick().await;
            let s = running.snapshot();
            if s.beam.position.iter().all(Option::is_some) {
                break s;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "within 60 s the service never had the beam on both quadrants: {:?}\n{:#?}",
                s.beam,
                s.devices
            );
        };
        let base: Vec<u64> = [Source::Nf, Source::Ff, Source::Psd]
            .iter()
            .map(|&src| device(&beam_seen, src).samples_total)
            .collect();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        let last = loop {
            tick.tick().await;
            let s = running.snapshot();
            if enough(&s, &base) {
                break s;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "within 60 s the service did not get {SAMPLES_WANTED} more samples from every ADC \
                 board (from {base:?}) and the DAC's voltages: {:#?}\npiezo {:?}",
                s.devices,
                s.piezo
            );
        };
        let files = tokio::time::timeout(Duration::from_secs(30), running.shutdown())
            .await
            .expect("the service did not shut down within 30 s")
            .expect("the service shuts down cleanly");
        (last, files)
    });
    assert!(
        serve.0.try_wait().unwrap().is_none(),
        "bpc sim serve ended during the run"
    );
    drop(serve);

    eprintln!("last status: {:#?}", last.devices);
    assert!(!files.is_empty(), "nothing recorded in {}", dir.display());
    for f in &files {
        let inspection = bpc_daqd::recorder::inspect(f).unwrap();
        assert!(
            inspection.complete && inspection.has_summary && inspection.has_chunk_index,
            "{}: {inspection:?}",
            f.display()
        );
    }
    assert_eq!(
        (
            last.recorder.dropped_total,
            last.recorder.write_errors_total
        ),
        (0, 0),
        "{:?}",
        last.recorder
    );
    let mut by_source = BTreeMap::new();
    for source in [Source::Nf, Source::Ff, Source::Psd] {
        let reported = device(&last, source);
        let blocks = raw_blocks(&files, source);
        let (samples, missing) = check_contiguous(source, &blocks, reported);
        assert!(
            samples >= SAMPLES_WANTED,
            "{source}: {samples} samples recorded"
        );
        by_source.insert(source.name(), (samples, missing));
    }
    eprintln!("recorded (samples, missing) per board: {by_source:?}");
    // Servo off: the DAC is listened to and polled over the slow path; its
    // voltages are in the status, and it is up.
    let polled = last.piezo.command_v.map(Option::unwrap);
    for (p, z) in polled.iter().zip(zero_tilt_v()) {
        assert!(
            (p - z).abs() < 0.01,
            "polled {polled:?}, set {:?}",
            zero_tilt_v()
        );
    }

    let rows = decimated_rows(&files);
    // 100 Hz for ≥ 3 s.
    assert!(rows.len() >= 250, "{} decimated rows", rows.len());
    // A window in which one quadrant is in every sample and the other in
    // some has samples with both, so every beam value, and finite: serde_json
    // writes a NaN or infinity as null, so null fails too. (The first windows
    // start mid-way, when a board's stream began; and the aligner does not
    // wait for a board more than 50 ms behind, which a loaded one-CPU guest
    // sees now and then: such rows lack that board, its raw blocks do not.)
    let per_window = 10; // 1 kHz / 100 Hz
    let (mut with_beam, mut full) = (0, 0);
    for row in &rows {
        let c = |i: usize| row["samples"][i].as_u64().unwrap_or(0);
        let (nf, ff) = (c(0), c(1));
        if !((nf == per_window && ff > 0) || (ff == per_window && nf > 0)) {
            continue;
        }
        with_beam += 1;
        full += u32::from(nf == per_window && ff == per_window);
        for k in ["x_m", "y_m", "theta_y_rad", "theta_x_rad"] {
            assert!(
                row[k].as_f64().is_some_and(f64::is_finite),
                "a window with both quadrants but no finite `{k}`: {row}"
            );
        }
    }
    eprintln!(
        "decimated rows: {}, with both quadrants: {with_beam}, both in every sample: {full}",
        rows.len()
    );
    // 3 s after the beam was seen: 300 windows; at least a third with both. Unless the bus could
    // not carry the streams: where the served boards overflowed their transmit FIFOs (a guest so
    // slow that a system call costs 75 µs), each board loses samples at its own places, windows
    // with both quadrants are rare, and what holds is the accounting checked above (every gap in
    // the recording is a loss the service reported).
    let overflowed: u64 = [Source::Nf, Source::Ff]
        .into_iter()
        .map(|s| device(&last, s).overflow_samples_total)
        .sum();
    if overflowed == 0 {
        assert!(
            with_beam >= 100,
            "only {with_beam} of {} decimated rows had both quadrants; the first: {:?}",
            rows.len(),
            &rows[..rows.len().min(3)]
        );
    } else {
        eprintln!(
            "NOTE: the quadrant boards overflowed ({overflowed} samples: the bus did not carry their streams), so the windows with both quadrants are not counted"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
