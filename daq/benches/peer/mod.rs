//! What every benchmark against a peer shares: the same input bytes on both sides (written once to
//! a temporary file the peer loads), timing of repeated runs (median and spread), running a
//! Python peer from `ci/bench/peers/`, checking that the results agree, and the one table row
//! `ci/bench.sh` collects from each comparison.
//!
//! A row is printed as `ROW<TAB>workload<TAB>bpc<TAB>peer<TAB>ratio<TAB>agree<TAB>command`, one per
//! line, beside the benchmark's human-readable lines.

#![allow(dead_code)] // each bench uses a part of it

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Whether `--quick` (small sizes, agreement only) was asked: `BPC_BENCH_QUICK=1`.
pub fn quick() -> bool {
    std::env::var("BPC_BENCH_QUICK").is_ok_and(|v| v == "1")
}

/// Repeats of each timed side: `BPC_BENCH_REPEATS`, else 5 (1 in quick mode).
pub fn repeats() -> usize {
    std::env::var("BPC_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if quick() { 1 } else { 5 })
        .max(1)
}

/// Times of repeated runs of one side, in seconds.
#[derive(Debug, Clone)]
pub struct Timings(pub Vec<f64>);

impl Timings {
    /// Time `f` `repeats` times; keeps the last result.
    pub fn measure<T>(repeats: usize, mut f: impl FnMut() -> T) -> (Self, T) {
        let mut times = Vec::with_capacity(repeats);
        let mut last = None;
        for _ in 0..repeats {
            let t0 = Instant::now();
            let out = f();
            times.push(t0.elapsed().as_secs_f64());
            last = Some(out);
        }
        (Self(times), last.expect("at least one repeat"))
    }

    /// The median time, s.
    pub fn median_s(&self) -> f64 {
        let mut v = self.0.clone();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    }

    /// `median (min–max, n runs)` with a unit chosen for the size.
    pub fn describe(&self) -> String {
        let min = self.0.iter().copied().fold(f64::INFINITY, f64::min);
        let max = self.0.iter().copied().fold(0.0, f64::max);
        format!(
            "{} ({}–{}, {} runs)",
            seconds(self.median_s()),
            seconds(min),
            seconds(max),
            self.0.len()
        )
    }
}

/// A duration with a readable unit.
pub fn seconds(t_s: f64) -> String {
    if t_s >= 1.0 {
        format!("{t_s:.2} s")
    } else if t_s >= 1e-3 {
        format!("{:.1} ms", t_s * 1e3)
    } else if t_s >= 1e-6 {
        format!("{:.2} µs", t_s * 1e6)
    } else {
        format!("{:.1} ns", t_s * 1e9)
    }
}

/// Where the peers live and which Python runs them (`BPC_BENCH_PYTHON`, set by `ci/bench.sh` to
/// its venv; else `python3`).
pub fn python() -> String {
    std::env::var("BPC_BENCH_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// `ci/bench/peers/NAME` in this repository (found upwards from the benchmark's crate).
pub fn peer_script(name: &str) -> PathBuf {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    crate_dir
        .ancestors()
        .map(|d| d.join("ci/bench/peers"))
        .find(|d| d.is_dir())
        .unwrap_or_else(|| crate_dir.join("ci/bench/peers"))
        .join(name)
}

/// A scratch file under the system's temporary directory, removed when dropped.
pub struct TempFile(pub PathBuf);

impl TempFile {
    /// `$TMPDIR/bpc-bench-<pid>-<name>`.
    pub fn new(name: &str) -> Self {
        Self(std::env::temp_dir().join(format!("bpc-bench-{}-{name}", std::process::id())))
    }

    /// Write `values` as little-endian f64.
    pub fn write_f64(name: &str, values: &[f64]) -> Self {
        let file = Self::new(name);
        write_f64(&file.0, values);
        file
    }

    /// The path as a string.
    pub fn path(&self) -> &str {
        self.0.to_str().expect("utf-8 temporary path")
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Write `values` as little-endian f64 to `path`.
pub fn write_f64(path: &Path, values: &[f64]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).expect("write the samples");
}

/// Read little-endian f64 from `path`.
pub fn read_f64(path: &Path) -> Vec<f64> {
    std::fs::read(path)
        .unwrap_or_default()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect()
}

/// What a Python peer reported.
#[derive(Debug, Clone)]
pub struct PeerRun {
    /// Its times.
    pub timings: Timings,
    /// Its peak RSS, KiB.
    pub peak_rss_kib: f64,
    /// `tool version` pairs it reported.
    pub versions: Vec<(String, String)>,
    /// Its result (little-endian f64 it wrote).
    pub result: Vec<f64>,
}

/// Run `ci/bench/peers/SCRIPT args… --out TMP` and parse its JSON line; `Err` says why it did not
/// run (no Python, a missing package), so the benchmark can print bpc's side alone.
pub fn run_python_peer(script: &str, args: &[String]) -> Result<PeerRun, String> {
    let out_file = TempFile::new(&format!("{script}.out"));
    let output = Command::new(python())
        .arg(peer_script(script))
        .args(args)
        .args(["--out", out_file.path()])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python()))?;
    if !output.status.success() {
        let err = String::from_utf8_lossy(&output.stderr);
        return Err(format!(
            "{script} failed: {}",
            err.lines().last().unwrap_or("(no message)")
        ));
    }
    let text = String::from_utf8_lossy(&output.stdout);
    let json: serde_json::Value = text
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| format!("{script} printed no JSON: {text}"))?;
    let times = json["times_s"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    let versions = json["versions"]
        .as_object()
        .map(|o| {
            o.iter()
                .map(|(k, v)| (k.clone(), v.as_str().unwrap_or("?").to_string()))
                .collect()
        })
        .unwrap_or_default();
    Ok(PeerRun {
        timings: Timings(times),
        peak_rss_kib: json["peak_rss_kib"].as_f64().unwrap_or(f64::NAN),
        versions,
        result: read_f64(&out_file.0),
    })
}

/// Largest relative difference `|a − b| / |b|` over the pairs, and whether the lengths match.
/// Bins where the reference is below `floor` (relative to its largest magnitude) are compared
/// against that floor instead, so an exact zero on one side does not divide by zero.
pub fn max_relative_difference(bpc: &[f64], peer: &[f64]) -> Option<f64> {
    if bpc.len() != peer.len() || bpc.is_empty() {
        return None;
    }
    let scale = peer.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let floor = scale * 1e-300_f64.max(f64::MIN_POSITIVE);
    Some(
        bpc.iter()
            .zip(peer)
            .map(|(a, b)| (a - b).abs() / b.abs().max(floor))
            .fold(0.0, f64::max),
    )
}

/// The agreement cell: `yes (2.1e-13 ≤ 1e-9)`, `NO (…)`, or why it could not be checked.
pub fn agreement(bpc: &[f64], peer: &[f64], tolerance: f64) -> (bool, String) {
    match max_relative_difference(bpc, peer) {
        Some(d) if d <= tolerance => (true, format!("yes ({d:.1e} ≤ {tolerance:.0e} rel)")),
        Some(d) => (false, format!("NO ({d:.1e} > {tolerance:.0e} rel)")),
        None => (
            false,
            format!("NO (lengths {} vs {})", bpc.len(), peer.len()),
        ),
    }
}

/// Print one table row for `ci/bench.sh`.
pub fn row(workload: &str, bpc: &str, peer: &str, ratio: &str, agree: &str, command: &str) {
    println!("ROW\t{workload}\t{bpc}\t{peer}\t{ratio}\t{agree}\t{command}");
}

/// Print the peer's versions for `ci/bench.sh`'s version list.
pub fn versions(run: &PeerRun) {
    for (tool, version) in &run.versions {
        println!("VERSION\t{tool}\t{version}");
    }
}

/// Exit non-zero at the end if any comparison disagreed (what `--quick` checks in CI).
pub struct Verdicts {
    failures: Vec<String>,
}

impl Verdicts {
    /// No failures yet.
    pub fn new() -> Self {
        Self {
            failures: Vec::new(),
        }
    }

    /// Record one agreement check.
    pub fn check(&mut self, workload: &str, ok: bool, why: &str) {
        if !ok {
            self.failures.push(format!("{workload}: {why}"));
        }
    }

    /// Exit 1 with the list if anything disagreed. A peer that could not run fails too when
    /// `BPC_BENCH_REQUIRE_PEERS=1` (as `ci/bench.sh` sets it).
    pub fn finish(self) {
        if !self.failures.is_empty() {
            eprintln!("disagreements:");
            for f in &self.failures {
                eprintln!("  {f}");
            }
            std::process::exit(1);
        }
    }
}

/// A peer that could not run: fatal when `BPC_BENCH_REQUIRE_PEERS=1`, else a note.
pub fn peer_missing(verdicts: &mut Verdicts, workload: &str, why: &str) {
    println!("{workload}: peer skipped: {why}");
    if std::env::var("BPC_BENCH_REQUIRE_PEERS").is_ok_and(|v| v == "1") {
        verdicts.check(workload, false, why);
    }
}

/// Deterministic test signal of one channel: uniform LCG noise in [−1, 1) plus a line at a
/// frequency of the channel's own and a slow drift, sample by sample (so a long record can be
/// written block by block).
pub struct TestSignal {
    state: u64,
    line_hz: f64,
    fs_hz: f64,
    i: u64,
}

impl TestSignal {
    /// Channel `ch` at `fs_hz`.
    pub fn new(ch: usize, fs_hz: f64) -> Self {
        Self {
            state: 0x1234_5678_u64 ^ (ch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            line_hz: 37.0 + 11.0 * ch as f64,
            fs_hz,
            i: 0,
        }
    }

    /// The next sample.
    pub fn next_sample(&mut self) -> f64 {
        self.state = self
            .state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let t = self.i as f64 / self.fs_hz;
        self.i += 1;
        (self.state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            + (2.0 * std::f64::consts::PI * self.line_hz * t).sin()
            + 0.3 * (2.0 * std::f64::consts::PI * 0.05 * t).sin()
    }
}

/// `n` samples of channel `ch` ([`TestSignal`]).
pub fn test_signal(ch: usize, n: usize, fs_hz: f64) -> Vec<f64> {
    let mut s = TestSignal::new(ch, fs_hz);
    (0..n).map(|_| s.next_sample()).collect()
}

/// Peak resident set size of this process so far (`VmHWM`), KiB.
pub fn peak_rss_kib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(f64::NAN)
}
