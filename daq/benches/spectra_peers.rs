//! The spectral workloads of an analyst against the tools they would otherwise use, on the same
//! input bytes, in the same run: Welch ASD (1 and 8 channels, 0.1 Hz and 1 Hz resolution) against
//! `scipy.signal.welch` and a batched NumPy Welch; Welch on a long record streamed from disk
//! against SciPy on the loaded array (time per sample and peak RSS); the 95 % spectrum with the
//! cumulative RMS against `scipy.signal.spectrogram` + `numpy.percentile`; LPSD against LTPDA's C
//! core (the `lpsd` package). The peers are `ci/bench/peers/spectra.py`.
//!
//! Run through `ci/bench.sh` (it makes the Python venv), or by hand:
//! `BPC_BENCH_PYTHON=target/venv-bench/bin/python cargo bench -p bpc-daq --bench spectra_peers -- [FILTER]`.
//! `BPC_BENCH_QUICK=1` takes small sizes (agreement, not speed); `BPC_BENCH_REPEATS=N` sets the
//! repeats. The process exits 1 if any result disagrees with its peer.

mod peer;

use std::io::{BufReader, BufWriter, Read, Write};
use std::process::Command;
use std::time::Instant;

use bpc_daq::spectra::lpsd::{LpsdConfig, SegmentPlacement, lpsd, plan};
use bpc_daq::spectra::rms::cumulative_rms;
use bpc_daq::spectra::spectrogram::{PercentileSpectra, percentile_spectra, percentile_spectrum};
use bpc_daq::spectra::{Welch, WelchConfig, welch_spectra};
use peer::{TempFile, Timings, Verdicts};

const FS: f64 = 10_000.0;
/// Agreement asked of every spectral result (relative, per bin).
const TOLERANCE: f64 = 1e-9;

/// Which workloads to run: the first argument that is not a flag (cargo passes `--bench`).
fn selected(name: &str) -> bool {
    std::env::args()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .is_none_or(|f| name.contains(&f))
}

fn repro(name: &str) -> String {
    format!("ci/bench.sh --only spectra_peers {name}")
}

fn ratio_cell(peer_s: f64, bpc_s: f64, target: f64) -> String {
    let r = peer_s / bpc_s;
    let verdict = if r >= target { "met" } else { "MISSED" };
    format!("{r:.2}× (target ≥ {target}×: {verdict})")
}

/// bpc timed two ways on the same input: one channel after another on one thread, and through
/// the library's every-core form; the two results must be equal bit for bit.
struct BothWays<T> {
    one: Timings,
    cores: Timings,
    threads: usize,
    result: T,
}

impl<T: PartialEq + std::fmt::Debug> BothWays<T> {
    /// `run(false)` on one thread, `run(true)` on up to `threads` (not run again where that is 1).
    fn measure(reps: usize, threads: usize, mut run: impl FnMut(bool) -> T) -> Self {
        let (one, result) = Timings::measure(reps, || run(false));
        if threads <= 1 {
            return BothWays {
                cores: one.clone(),
                one,
                threads: 1,
                result,
            };
        }
        let (cores, on_cores) = Timings::measure(reps, || run(true));
        assert_eq!(
            on_cores, result,
            "on {threads} threads bpc gives what it gives on one"
        );
        BothWays {
            one,
            cores,
            threads,
            result,
        }
    }

    /// The bpc cell: the every-core time (`how` the threads share the work), and the one-thread
    /// time with its ratio against the peer's `peer_s`.
    fn cell(&self, how: &str, peer_s: f64) -> String {
        if self.threads <= 1 {
            return format!("{} (one thread)", self.one.describe());
        }
        format!(
            "{} (up to {} threads, {how}); one thread: {} ({:.2}× the peer)",
            self.cores.describe(),
            self.threads,
            self.one.describe(),
            peer_s / self.one.median_s()
        )
    }
}

/// Threads the library's every-core forms use on this machine for `channels` channels.
fn threads_for(channels: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    // One channel: its segments shared with a second thread (a long record only).
    if channels == 1 {
        cores.min(2)
    } else {
        cores.min(channels)
    }
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("--stream-child") {
        stream_child();
        return;
    }
    let quick = peer::quick();
    let reps = peer::repeats();
    let seconds = if quick { 10 } else { 600 };
    let n = FS as usize * seconds;
    println!("spectra_peers: {seconds} s × 10 kHz per channel, {reps} repeats per side");
    let mut verdicts = Verdicts::new();

    let data8: Vec<f64> = (0..8).flat_map(|c| peer::test_signal(c, n, FS)).collect();
    let file8 = TempFile::write_f64("x8.f64", &data8);
    let file1 = TempFile::write_f64("x1.f64", &data8[..n]);

    let mut in_memory_s_per_sample = None;
    for (channels, file) in [(1usize, &file1), (8, &file8)] {
        for res_hz in [1.0, 0.1] {
            let name = format!("welch-{channels}ch-{res_hz}hz");
            if !selected(&name) {
                continue;
            }
            let t = welch_case(
                &name,
                &data8[..channels * n],
                channels,
                file,
                res_hz,
                reps,
                &mut verdicts,
            );
            if channels == 8 && res_hz == 1.0 {
                in_memory_s_per_sample = Some(t / (8 * n) as f64);
            }
        }
    }
    if selected("percentile-rms-8ch") {
        percentile_case(&data8, &file8, n, reps, &mut verdicts);
    }
    if selected("lpsd-1ch") {
        lpsd_case(&data8[..n], &file1, reps, quick, &mut verdicts);
    }
    drop(data8);
    drop(file8);
    drop(file1);
    if selected("welch-stream-8ch") {
        stream_case(quick, reps, in_memory_s_per_sample, &mut verdicts);
    }
    verdicts.finish();
}

/// bpc's Welch ASD of every channel (channel-major): `welch_spectra` (the channels on every core,
/// or one channel's segments on two threads), or one after the other on one thread.
fn bpc_welch(data: &[f64], channels: usize, segment: usize, parallel: bool) -> Vec<f64> {
    let n = data.len() / channels;
    let cfg = WelchConfig::new(FS, segment);
    if parallel {
        let jobs: Vec<(&[f64], WelchConfig)> =
            data.chunks_exact(n).map(|ch| (ch, cfg.clone())).collect();
        return welch_spectra(&jobs)
            .into_iter()
            .flat_map(|r| r.and_then(|psd| psd.sqrt()).expect("asd").value)
            .collect();
    }
    data.chunks_exact(n)
        .flat_map(|ch| {
            let mut w = Welch::new(cfg.clone()).expect("config");
            w.push(ch);
            w.asd().expect("asd").value
        })
        .collect()
}

/// Returns bpc's median time on one thread (what the streamed case is held to).
fn welch_case(
    name: &str,
    data: &[f64],
    channels: usize,
    file: &TempFile,
    res_hz: f64,
    reps: usize,
    verdicts: &mut Verdicts,
) -> f64 {
    let segment = (FS / res_hz) as usize;
    let both = BothWays::measure(reps, threads_for(channels), |cores| {
        bpc_welch(data, channels, segment, cores)
    });
    let how = if channels == 1 {
        "a long record's segments shared"
    } else {
        "a channel each"
    };
    let (bpc_t, asd) = (&both.cores, &both.result);
    let samples = data.len() as f64;
    println!(
        "{name}: bpc {} ({:.1} MS/s)",
        bpc_t.describe(),
        samples / bpc_t.median_s() / 1e6
    );
    let args = |workload: &str| {
        vec![
            workload.to_string(),
            "--input".into(),
            file.path().into(),
            "--channels".into(),
            channels.to_string(),
            "--fs".into(),
            FS.to_string(),
            "--nperseg".into(),
            segment.to_string(),
            "--repeats".into(),
            reps.to_string(),
        ]
    };
    for (peer_name, workload, target) in [
        ("scipy.signal.welch", "welch-scipy", 5.0),
        ("batched NumPy Welch", "welch-numpy", 2.0),
    ] {
        match peer::run_python_peer("spectra.py", &args(workload)) {
            Ok(run) => {
                peer::versions(&run);
                let (ok, agree) = peer::agreement(asd, &run.result, TOLERANCE);
                verdicts.check(name, ok, &agree);
                println!("{name}: {peer_name} {}", run.timings.describe());
                peer::row(
                    &format!(
                        "Welch ASD {channels} ch × {} s, {res_hz} Hz",
                        data.len() / channels / FS as usize
                    ),
                    &both.cell(how, run.timings.median_s()),
                    &format!("{peer_name} (one thread): {}", run.timings.describe()),
                    &ratio_cell(run.timings.median_s(), bpc_t.median_s(), target),
                    &agree,
                    &repro(name),
                );
            }
            Err(why) => peer::peer_missing(verdicts, name, &why),
        }
    }
    both.one.median_s()
}

/// The 95 % spectrum and the cumulative RMS of the mean PSD of every channel, from the same
/// segments (1 s, 50 % overlap, Hann), as the acceptance's detection-band check computes them:
/// the channels on every core (`percentile_spectra`), or one after another on one thread.
fn bpc_percentile_rms(data: &[f64], n: usize, parallel: bool) -> Vec<f64> {
    let cfg = WelchConfig::new(FS, FS as usize);
    let results: Vec<PercentileSpectra> = if parallel {
        let jobs: Vec<(&[f64], WelchConfig)> =
            data.chunks_exact(n).map(|ch| (ch, cfg.clone())).collect();
        percentile_spectra(&jobs, 95.0)
            .into_iter()
            .map(|r| r.expect("percentile"))
            .collect()
    } else {
        data.chunks_exact(n)
            .map(|ch| percentile_spectrum(ch, cfg.clone(), 95.0).expect("percentile"))
            .collect()
    };
    let mut out = Vec::new();
    for PercentileSpectra { percentile, mean } in results {
        let cum = cumulative_rms(&mean).expect("cumulative RMS");
        out.extend_from_slice(&percentile.value);
        out.extend_from_slice(&cum.value);
    }
    out
}

fn percentile_case(data: &[f64], file: &TempFile, n: usize, reps: usize, verdicts: &mut Verdicts) {
    let name = "percentile-rms-8ch";
    let both = BothWays::measure(reps, threads_for(8), |cores| {
        bpc_percentile_rms(data, n, cores)
    });
    println!(
        "{name}: bpc {} on up to {} threads, {} on one",
        both.cores.describe(),
        both.threads,
        both.one.describe()
    );
    let (bpc_t, result) = (&both.cores, &both.result);
    let args: Vec<String> = [
        "percentile-rms",
        "--input",
        file.path(),
        "--channels",
        "8",
        "--fs",
        &FS.to_string(),
        "--nperseg",
        &(FS as usize).to_string(),
        "--repeats",
        &reps.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    match peer::run_python_peer("spectra.py", &args) {
        Ok(run) => {
            peer::versions(&run);
            let (ok, agree) = peer::agreement(result, &run.result, TOLERANCE);
            verdicts.check(name, ok, &agree);
            println!("{name}: scipy {}", run.timings.describe());
            peer::row(
                &format!(
                    "95 % spectrum + cumulative RMS, 8 ch × {} s, 1 Hz",
                    n / FS as usize
                ),
                &both.cell("a channel each", run.timings.median_s()),
                &format!(
                    "scipy.signal.spectrogram + numpy.percentile (one thread): {}",
                    run.timings.describe()
                ),
                &ratio_cell(run.timings.median_s(), bpc_t.median_s(), 5.0),
                &agree,
                &repro(name),
            );
        }
        Err(why) => peer::peer_missing(verdicts, name, &why),
    }
}

fn lpsd_case(x: &[f64], file: &TempFile, reps: usize, quick: bool, verdicts: &mut Verdicts) {
    let name = "lpsd-1ch";
    let mut cfg = LpsdConfig::new(FS, if quick { 0.2 } else { 0.01 }, 4000.0);
    cfg.frequencies = if quick { 50 } else { 300 };
    cfg.placement = SegmentPlacement::Spread;
    let the_plan = plan(x.len(), &cfg).expect("plan");
    // The plan for the peer: f, m, L, one row per frequency.
    let plan_rows: Vec<f64> = (0..the_plan.frequency_hz.len())
        .flat_map(|j| {
            [
                the_plan.frequency_hz[j],
                the_plan.bin[j],
                the_plan.segment_len[j] as f64,
            ]
        })
        .collect();
    let plan_file = TempFile::write_f64("lpsd-plan.f64", &plan_rows);
    let (bpc_t, est) = Timings::measure(reps, || lpsd(x, &cfg).expect("lpsd"));
    let mut result = est.value.clone();
    result.extend(est.averages.iter().map(|k| *k as f64));
    let seconds = x.len() / FS as usize;
    println!(
        "{name}: bpc {} ({} frequencies, {} s)",
        bpc_t.describe(),
        est.frequency_hz.len(),
        seconds
    );
    let args: Vec<String> = [
        "lpsd",
        "--input",
        file.path(),
        "--channels",
        "1",
        "--fs",
        &FS.to_string(),
        "--repeats",
        &reps.to_string(),
        "--plan",
        plan_file.path(),
        "--overlap",
        &cfg.overlap.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    match peer::run_python_peer("spectra.py", &args) {
        Ok(run) => {
            peer::versions(&run);
            let (ok, agree) = peer::agreement(&result, &run.result, TOLERANCE);
            verdicts.check(name, ok, &agree);
            println!("{name}: lpsd C core {}", run.timings.describe());
            peer::row(
                &format!(
                    "LPSD 1 ch × {seconds} s, {} frequencies {}–{} Hz",
                    est.frequency_hz.len(),
                    cfg.min_frequency_hz,
                    cfg.max_frequency_hz
                ),
                &bpc_t.describe(),
                &format!(
                    "lpsd package (LTPDA C core), same plan: {}",
                    run.timings.describe()
                ),
                &ratio_cell(run.timings.median_s(), bpc_t.median_s(), 3.0),
                &agree,
                &repro(name),
            );
        }
        Err(why) => peer::peer_missing(verdicts, name, &why),
    }
}

/// The long record: 8 channels interleaved (as a recorder writes them), written block by block.
fn write_interleaved(path: &std::path::Path, channels: usize, n: usize) {
    let mut gens: Vec<_> = (0..channels)
        .map(|c| peer::TestSignal::new(c, FS))
        .collect();
    let mut out = BufWriter::with_capacity(1 << 20, std::fs::File::create(path).expect("create"));
    for _ in 0..n {
        for g in gens.iter_mut() {
            out.write_all(&g.next_sample().to_le_bytes())
                .expect("write record");
        }
    }
    out.flush().expect("flush record");
}

fn stream_case(
    quick: bool,
    reps: usize,
    in_memory_s_per_sample: Option<f64>,
    verdicts: &mut Verdicts,
) {
    let name = "welch-stream-8ch";
    let seconds = if quick { 10 } else { 3600 };
    let (channels, n) = (8usize, FS as usize * seconds);
    let file = TempFile::new("stream8.f64");
    write_interleaved(&file.0, channels, n);
    let out = TempFile::new("stream8.asd");
    let exe = std::env::current_exe().expect("own path");
    let mut times = Vec::new();
    let mut peak_kib: f64 = 0.0;
    for _ in 0..reps {
        let o = Command::new(&exe)
            .args(["--stream-child", file.path(), out.path()])
            .output()
            .expect("run the streaming child");
        assert!(o.status.success(), "streaming child failed");
        let text = String::from_utf8_lossy(&o.stdout);
        let mut it = text.split_whitespace();
        times.push(it.next().and_then(|v| v.parse().ok()).unwrap_or(f64::NAN));
        peak_kib = peak_kib.max(it.next().and_then(|v| v.parse().ok()).unwrap_or(f64::NAN));
    }
    let bpc_t = Timings(times);
    let per_sample = bpc_t.median_s() / (channels * n) as f64;
    let asd = peer::read_f64(&out.0);
    let vs_memory = in_memory_s_per_sample.map_or("in memory: not run".to_string(), |m| {
        format!(
            "{:.2} ns/sample vs {:.2} in memory on one thread ({:.2}×; the transforms here are one thread, the reader another)",
            per_sample * 1e9,
            m * 1e9,
            per_sample / m
        )
    });
    println!(
        "{name}: bpc {} ({vs_memory}), peak RSS {:.0} MiB",
        bpc_t.describe(),
        peak_kib / 1024.0
    );
    // SciPy needs the record in memory several times over (≈ 11 GB for 3600 s × 8 ch); run it only
    // where that leaves the machine room.
    let need_kib = (channels * n * 8) as f64 * 5.0 / 1024.0;
    let available_kib = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .unwrap_or(0.0);
    let bpc_cell = format!(
        "{}, {vs_memory}, peak RSS {:.0} MiB (target ≤ 512 MiB: {})",
        bpc_t.describe(),
        peak_kib / 1024.0,
        if peak_kib <= 512.0 * 1024.0 {
            "met"
        } else {
            "MISSED"
        }
    );
    let workload = format!("Welch ASD 8 ch × {seconds} s streamed from disk, 1 Hz");
    if available_kib < need_kib + 4.0 * 1024.0 * 1024.0 {
        let why = format!(
            "SciPy needs ≈ {:.1} GiB, {:.1} GiB available",
            need_kib / 1048576.0,
            available_kib / 1048576.0
        );
        println!("{name}: scipy skipped: {why}");
        peer::row(
            &workload,
            &bpc_cell,
            &format!("SciPy skipped: {why}"),
            "-",
            "-",
            &repro(name),
        );
        return;
    }
    let args: Vec<String> = [
        "welch-stream",
        "--input",
        file.path(),
        "--channels",
        "8",
        "--fs",
        &FS.to_string(),
        "--nperseg",
        &(FS as usize).to_string(),
        "--repeats",
        "1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    match peer::run_python_peer("spectra.py", &args) {
        Ok(run) => {
            let (ok, agree) = peer::agreement(&asd, &run.result, TOLERANCE);
            verdicts.check(name, ok, &agree);
            println!(
                "{name}: scipy on the loaded array {}, peak RSS {:.1} GiB",
                run.timings.describe(),
                run.peak_rss_kib / 1048576.0
            );
            peer::row(
                &workload,
                &bpc_cell,
                &format!(
                    "scipy.signal.welch on the loaded array: {}, peak RSS {:.1} GiB",
                    run.timings.describe(),
                    run.peak_rss_kib / 1048576.0
                ),
                &format!("{:.2}×", run.timings.median_s() / bpc_t.median_s()),
                &agree,
                &repro(name),
            );
        }
        Err(why) => peer::peer_missing(verdicts, name, &why),
    }
}

/// `--stream-child FILE OUT`: Welch of an interleaved 8-channel record read in 1 s blocks; prints
/// the time and the peak RSS (KiB), writes the ASD (channel-major) to OUT. A reader thread reads
/// and de-interleaves the next block while this one's segments are transformed (two blocks in
/// flight, their buffers handed back and reused), as a streaming analysis should: the disk and
/// the transforms overlap instead of taking turns.
fn stream_child() {
    let args: Vec<String> = std::env::args().collect();
    let (path, out) = (args[2].clone(), &args[3]);
    let channels = 8;
    let block = FS as usize;
    let t0 = Instant::now();
    let (full_tx, full_rx) = std::sync::mpsc::sync_channel::<(usize, Vec<Vec<f64>>)>(2);
    let (empty_tx, empty_rx) = std::sync::mpsc::channel::<Vec<Vec<f64>>>();
    for _ in 0..3 {
        empty_tx
            .send(vec![vec![0.0; block]; channels])
            .expect("the reader is running");
    }
    let reader = std::thread::spawn(move || {
        let mut reader =
            BufReader::with_capacity(1 << 20, std::fs::File::open(path).expect("open the record"));
        let mut bytes = vec![0u8; block * channels * 8];
        while let Ok(mut per_channel) = empty_rx.recv() {
            let mut filled = 0;
            while filled < bytes.len() {
                match reader.read(&mut bytes[filled..]).expect("read the record") {
                    0 => break,
                    k => filled += k,
                }
            }
            let frames = filled / (8 * channels);
            if frames == 0 {
                return;
            }
            for (i, frame) in bytes[..frames * channels * 8]
                .chunks_exact(channels * 8)
                .enumerate()
            {
                for (c, v) in frame.chunks_exact(8).enumerate() {
                    per_channel[c][i] = f64::from_le_bytes(v.try_into().expect("8 bytes"));
                }
            }
            if full_tx.send((frames, per_channel)).is_err() {
                return;
            }
        }
    });
    let mut welch: Vec<Welch> = (0..channels)
        .map(|_| Welch::new(WelchConfig::new(FS, FS as usize)).expect("config"))
        .collect();
    for (frames, per_channel) in full_rx {
        for (w, x) in welch.iter_mut().zip(&per_channel) {
            w.push(&x[..frames]);
        }
        // The reader may have stopped at the end of the record.
        let _ = empty_tx.send(per_channel);
    }
    reader.join().expect("the reader thread");
    let asd: Vec<f64> = welch
        .iter()
        .flat_map(|w| w.asd().expect("asd").value)
        .collect();
    let t = t0.elapsed().as_secs_f64();
    peer::write_f64(std::path::Path::new(out), &asd);
    println!("{t} {}", peer::peak_rss_kib());
}
