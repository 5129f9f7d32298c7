//! The input jitter the loop exists for, judged frequency by frequency: the plant's jitter
//! generator (`bpc_sim::plant::jitter::Jitter`) run on the default bench's configured spectra
//! (`fixtures/benches/virgo-lab.toml`, every component on, the thermal drift with its roll-off
//! included), each DOF's spectrum estimated with the project's own Welch, and every component —
//! drift, air flux, each mount resonance, the floor — and the total compared with the ASD the
//! bench file configures, written out here from the file's numbers (not taken from
//! `DofJitterSpec::asd`).
//!
//! ## Two runs of the same generator
//! - **The detection band at the plant's rate** (10 kHz, 60 s): air flux above its corner (to
//!   40 Hz), the mount
//!   resonances, the floor (1–3 kHz) and the total in octaves from 0.2 Hz to 1 kHz, from 10 s
//!   Hann segments (0.1 Hz bins, 11 segments).
//! - **The drift at 4 Hz** (10⁵ s, 4096 s Hann segments, 0.24 mHz bins, 47 segments): the drift
//!   dominates only below ~20 mHz (x, y) and ~5 mHz (tilts), which at the plant's rate would need
//!   ~10⁹ generator steps (minutes in the test profile). Each component is an exactly discretised
//!   filter, so its spectrum does not depend on the rate far below Nyquist; the run drops the
//!   mount resonances (they cannot be represented at 4 Hz, and below 0.1 Hz they are 10⁻¹⁰ of
//!   the rest) and is judged only up to 0.1 Hz (fs/40, where the hold and the discretisation of
//!   the two lags in cascade move the spectrum by a few tenths of a percent). The air flux's flat
//!   part is judged there too.
//!
//! ## What a bin should read (the reference)
//! The expected Welch estimate at bin `k` is the model PSD seen through the window:
//! `E[P_k] = (8/3) ∫ S(r|u|) K(k − u) du` in bin units (`r = fs/N`), with the periodic Hann
//! kernel `K(δ) = (½ sinc δ + ¼ sinc(δ−1) + ¼ sinc(δ+1))²` (`∫K = 3/8`, so a white `S` reads
//! `S`). Integrated numerically around the bin, around DC (where the drift's power sits) and
//! coarsely with the kernel's averaged envelope `1/(8π²δ²(δ²−1)²)` elsewhere. Only bins `k ≥ 2`
//! are judged: there the periodic Hann window's DFT of a constant is zero, so the per-segment mean
//! removal changes nothing. The model is analog; the discrete process differs by the hold and
//! aliasing, < 1 % where judged: [`SYSTEMATIC`] allows that.
//!
//! ## The bounds (from the estimator's variance, not tuned)
//! Each check averages `R = mean(P_k / E[P_k])` over a set of bins where one component has at
//! least [`DOMINANT`] of the model's power. For Gaussian data with a locally flat spectrum,
//! `Var R = Σ_{j,m} (K−|j|)(c_m) ρ(j, m) / (K² B²)` where `K` is the number of segments, `B` the
//! bins, `c_m` the pairs of judged bins `m` apart and
//! `ρ(j, m) = |Σ_n w_n w_{n+jD} e^{2πimn/N}|² / (Σ w²)²` the correlation of the periodograms of
//! segments `j` steps apart at bins `m` apart, computed here from the window (Hann, 50 %
//! overlap: ρ(0, ±1) = 4/9, ρ(0, ±2) = 1/36; ρ(±1, 0) = 1/36, ρ(±1, ±1) = (4/9π)²,
//! ρ(±1, ±2) = 1/144, ρ(±1, ±3) = (4/45π)²; checked against these closed forms). With the
//! equivalent degrees of freedom `ν = 2 / Var R`, `ν R` is approximately χ²(ν), and `R` must lie
//! within its two-sided 10⁻⁶ quantiles (Wilson–Hilferty), widened by [`SYSTEMATIC`]. Each DOF is
//! judged alone, and the mean over the four DOFs (independent deviates: `4ν`) more tightly. The
//! tightest bounds are printed with `--nocapture`; the drift of each DOF, for example, is held to
//! about ±12 % in PSD (x) and ±22 % (tilts), and a generator whose drift is 20 % too loud in ASD
//! fails (tested).

use bpc_daq::spectra::{Welch, WelchConfig};
use bpc_sim::bench::Bench;
use bpc_sim::plant::JitterSpecs;
use bpc_sim::plant::jitter::{DofJitterSpec, Jitter};
use bpc_sim::plant::random::Noise;

/// A component must hold this share of the model's PSD at a bin for the bin to judge it.
const DOMINANT: f64 = 0.8;
/// Allowance for the analog model against the discrete process (hold, aliasing, the lag cascade)
/// where judged.
const SYSTEMATIC: f64 = 0.01;
/// The standard normal quantile of 1 − 10⁻⁶: each check's tail probability per side.
const Z_TAIL: f64 = 4.753_424_308_822_899;

const DOF_NAMES: [&str; 4] = ["x", "y", "theta_y", "theta_x"];

/// The configured one-sided PSD of one DOF, component by component, written out from the bench
/// file's parameters (module doc of `sim/src/plant/jitter.rs`).
struct Model<'a>(&'a DofJitterSpec);

impl Model<'_> {
    fn drift(&self, f: f64) -> f64 {
        let s = self.0;
        let roll = s.drift_rolloff_hz.map_or(1.0, |fr| 1.0 + (f / fr).powi(2));
        (s.drift_asd * s.drift_ref_hz).powi(2) / (f * f + s.drift_corner_hz.powi(2)) / roll
    }
    fn air(&self, f: f64) -> f64 {
        let s = self.0;
        s.air_asd.powi(2) / (1.0 + (f / s.air_corner_hz).powi(2)).powi(2)
    }
    fn resonance(&self, i: usize, f: f64) -> f64 {
        let r = &self.0.resonances[i];
        let x = f / r.f_hz;
        let b = (x / r.q).powi(2);
        r.peak_asd.powi(2) * b / ((1.0 - x * x).powi(2) + b)
    }
    fn floor(&self) -> f64 {
        self.0.floor_asd.powi(2)
    }
    fn total(&self, f: f64) -> f64 {
        let res: f64 = (0..self.0.resonances.len())
            .map(|i| self.resonance(i, f))
            .sum();
        self.drift(f) + self.air(f) + res + self.floor()
    }
}

/// The periodic Hann window's power kernel `K(δ)` (δ in bins; `K(0) = 1/4`).
fn hann_kernel(d: f64) -> f64 {
    use std::f64::consts::PI;
    if d.abs() > 2.0 {
        // −½ sin(πδ) / (π δ (δ² − 1)): the sum below without its cancellation.
        let a = 0.5 * (PI * d).sin() / (PI * d * (d * d - 1.0));
        return a * a;
    }
    let sinc = |x: f64| {
        if x.abs() < 1e-12 {
            1.0
        } else {
            (PI * x).sin() / (PI * x)
        }
    };
    let a = 0.5 * sinc(d) + 0.25 * (sinc(d - 1.0) + sinc(d + 1.0));
    a * a
}

/// `K(δ)` with `sin²` averaged to ½, for coarse steps far from the bin (|δ| > 2).
fn hann_envelope(d: f64) -> f64 {
    use std::f64::consts::PI;
    1.0 / (8.0 * PI * PI * d * d * (d * d - 1.0).powi(2))
}

/// The expected Welch PSD at bin `k` (resolution `r` Hz) of a process with one-sided PSD `s`:
/// `(8/3) ∫ s(r|u|) K(k − u) du`, by the midpoint rule on a grid fine near the bin (1/32 bin
/// within 8 bins) and near DC (1/64 bin within 4 bins, where the drift's power is), coarser
/// elsewhere (step a sixteenth of the distance, envelope kernel when the step exceeds 1/8 bin).
fn expected_welch(s: &dyn Fn(f64) -> f64, r: f64, k: f64) -> f64 {
    let (near, dc) = (8.0, 4.0);
    let (lo, hi) = (-(dc + near), k + 8.0 * near);
    let mut u = lo;
    let mut sum = 0.0;
    while u < hi {
        let to_bin = (u - k).abs();
        let h: f64 = if u.abs() < dc {
            1.0 / 64.0
        } else if to_bin < near {
            1.0 / 32.0
        } else {
            (to_bin.min(u.abs()) / 16.0).clamp(1.0 / 32.0, 4.0)
        };
        let h = h.min(hi - u);
        let mid = u + 0.5 * h;
        let d = k - mid;
        let kern = if h > 0.125 && d.abs() > 2.0 {
            hann_envelope(d)
        } else {
            hann_kernel(d)
        };
        sum += s(r * mid.abs()) * kern * h;
        u += h;
    }
    sum * 8.0 / 3.0
}

/// `ρ(j, m)` for `j ∈ {0, 1}` (segments `j` steps apart) and `m ∈ 0..=4` (bins apart) of the
/// periodic Hann window of length `n` at 50 % overlap; `ρ(j ≥ 2, ·) = 0` (no shared samples).
fn correlations(n: usize) -> [[f64; 5]; 2] {
    use std::f64::consts::TAU;
    let w: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (TAU * i as f64 / n as f64).cos())
        .collect();
    let w2: f64 = w.iter().map(|w| w * w).sum();
    let shift = n / 2;
    std::array::from_fn(|j| {
        std::array::from_fn(|m| {
            let (mut re, mut im) = (0.0, 0.0);
            for i in 0..n - j * shift {
                let p = w[i] * w[i + j * shift];
                let phase = TAU * ((m * i) % n) as f64 / n as f64;
                re += p * phase.cos();
                im += p * phase.sin();
            }
            (re * re + im * im) / (w2 * w2)
        })
    })
}

/// One Welch run: segments, correlations, per-DOF PSDs.
struct Estimate {
    resolution_hz: f64,
    segments: usize,
    rho: [[f64; 5]; 2],
    psd: [Vec<f64>; 4],
}

/// Run the generator for `specs` at `fs` for `n` samples and estimate each DOF's PSD with
/// Welch (Hann, 50 % overlap, `segment_len` samples, the project's defaults otherwise).
fn estimate(specs: &JitterSpecs, fs: f64, n: usize, segment_len: usize, seed: u64) -> Estimate {
    let mut g = Jitter::new(specs, 1.0 / fs);
    let mut noise = Noise::new(seed);
    let config = WelchConfig::new(fs, segment_len);
    let mut welch: [Welch; 4] =
        std::array::from_fn(|_| Welch::new(config.clone()).expect("valid Welch config"));
    let mut chunk: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(4096));
    for i in 0..n {
        let y = g.step(&mut noise);
        for d in 0..4 {
            chunk[d].push(y[d]);
        }
        if chunk[0].len() == 4096 || i + 1 == n {
            for d in 0..4 {
                welch[d].push(&chunk[d]);
                chunk[d].clear();
            }
        }
    }
    let segments = welch[0].averages();
    Estimate {
        resolution_hz: fs / segment_len as f64,
        segments,
        rho: correlations(segment_len),
        psd: welch.map(|w| w.psd().expect("segments averaged").value),
    }
}

/// `Var R / ⟨R⟩²` of the mean over `bins` of `P_k / E[P_k]` (module doc).
fn ratio_variance(e: &Estimate, bins: &[usize]) -> f64 {
    let k = e.segments as f64;
    let b = bins.len() as f64;
    let mut pairs = [0.0; 5];
    for (i, &p) in bins.iter().enumerate() {
        for &q in &bins[i..] {
            let m = q.abs_diff(p);
            if m < 5 {
                pairs[m] += if m == 0 { 1.0 } else { 2.0 };
            }
        }
    }
    let per_lag = |j: usize| -> f64 { (0..5).map(|m| pairs[m] * e.rho[j][m]).sum() };
    (k * per_lag(0) + 2.0 * (k - 1.0) * per_lag(1)) / (k * k * b * b)
}

/// The χ²(ν)/ν quantile at the standard normal quantile `z` (Wilson–Hilferty).
fn chi2_ratio_quantile(nu: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * nu);
    (1.0 - a + z * a.sqrt()).powi(3)
}

/// One check: a ratio and its bounds.
#[derive(Debug)]
struct Check {
    ratio: f64,
    lo: f64,
    hi: f64,
    nu: f64,
    bins: usize,
}

impl Check {
    fn new(ratio: f64, variance: f64, bins: usize) -> Check {
        let nu = 2.0 / variance;
        Check {
            ratio,
            lo: chi2_ratio_quantile(nu, -Z_TAIL) * (1.0 - SYSTEMATIC),
            hi: chi2_ratio_quantile(nu, Z_TAIL) * (1.0 + SYSTEMATIC),
            nu,
            bins,
        }
    }
    fn passes(&self) -> bool {
        self.lo <= self.ratio && self.ratio <= self.hi
    }
}

/// What the checks of one component found, per DOF and over the four.
struct Judged {
    per_dof: Vec<(usize, Check)>,
    mean: Option<Check>,
}

/// Judge the bins `select(dof, model, f)` picks in each DOF against the total model, and the
/// mean over the DOFs that have such bins.
fn judge(e: &Estimate, specs: &JitterSpecs, select: &dyn Fn(usize, &Model, f64) -> bool) -> Judged {
    let mut per_dof = Vec::new();
    for (d, spec) in specs.dofs().into_iter().enumerate() {
        let model = Model(spec);
        let bins: Vec<usize> = (2..e.psd[d].len())
            .filter(|&k| select(d, &model, k as f64 * e.resolution_hz))
            .collect();
        if bins.is_empty() {
            continue;
        }
        let total = |f: f64| model.total(f);
        let ratio = bins
            .iter()
            .map(|&k| e.psd[d][k] / expected_welch(&total, e.resolution_hz, k as f64))
            .sum::<f64>()
            / bins.len() as f64;
        per_dof.push((d, Check::new(ratio, ratio_variance(e, &bins), bins.len())));
    }
    let mean = (!per_dof.is_empty()).then(|| {
        let n = per_dof.len() as f64;
        let ratio = per_dof.iter().map(|(_, c)| c.ratio).sum::<f64>() / n;
        let variance = per_dof.iter().map(|(_, c)| 2.0 / c.nu).sum::<f64>() / (n * n);
        let bins = per_dof.iter().map(|(_, c)| c.bins).sum();
        Check::new(ratio, variance, bins)
    });
    Judged { per_dof, mean }
}

/// Assert every check of `what` passes (and that it judged each DOF in `must`).
fn assert_judged(what: &str, j: &Judged, must: &[usize]) {
    for d in must {
        assert!(
            j.per_dof.iter().any(|(k, _)| k == d),
            "{what}: no bin where it dominates in {}",
            DOF_NAMES[*d]
        );
    }
    for (d, c) in &j.per_dof {
        eprintln!(
            "{what:>24} {:>8}: R = {:.3} in [{:.3}, {:.3}] (ν = {:.0}, {} bins)",
            DOF_NAMES[*d], c.ratio, c.lo, c.hi, c.nu, c.bins
        );
        assert!(
            c.passes(),
            "{what} in {}: measured/configured PSD {:.3} outside [{:.3}, {:.3}] (ν = {:.0}, {} bins)",
            DOF_NAMES[*d],
            c.ratio,
            c.lo,
            c.hi,
            c.nu,
            c.bins
        );
    }
    if let Some(c) = &j.mean {
        eprintln!(
            "{what:>24} {:>8}: R = {:.3} in [{:.3}, {:.3}] (ν = {:.0})",
            "mean", c.ratio, c.lo, c.hi, c.nu
        );
        assert!(
            c.passes(),
            "{what}, mean of the DOFs: {:.3} outside [{:.3}, {:.3}] (ν = {:.0})",
            c.ratio,
            c.lo,
            c.hi,
            c.nu
        );
    }
}

fn bench_jitter() -> (JitterSpecs, f64) {
    let plant = Bench::virgo_lab().plant.expect("virgo-lab has a plant");
    (plant.jitter, plant.rate_hz)
}

/// The drift run's specs: the bench's, without the mount resonances (module doc).
fn without_resonances(specs: &JitterSpecs) -> JitterSpecs {
    let mut s = specs.clone();
    for d in [&mut s.x, &mut s.y, &mut s.theta_y, &mut s.theta_x] {
        d.resonances.clear();
    }
    s
}

const DRIFT_FS_HZ: f64 = 4.0;
const DRIFT_SECONDS: f64 = 1.0e5;
const DRIFT_SEGMENT: usize = 16_384;
/// Judged up to fs/40 in the drift run.
const DRIFT_MAX_HZ: f64 = 0.1;

fn drift_estimate(specs: &JitterSpecs, seed: u64) -> Estimate {
    estimate(
        specs,
        DRIFT_FS_HZ,
        (DRIFT_SECONDS * DRIFT_FS_HZ) as usize,
        DRIFT_SEGMENT,
        seed,
    )
}

fn drift_dominates(_: usize, m: &Model, f: f64) -> bool {
    f <= DRIFT_MAX_HZ && m.drift(f) >= DOMINANT * m.total(f)
}

/// Octave bands of the total, `[f0·2^i, f0·2^(i+1))` below `f_max`.
fn octaves(f0: f64, f_max: f64) -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    let mut f = f0;
    while f < f_max {
        v.push((f, (2.0 * f).min(f_max)));
        f *= 2.0;
    }
    v
}

#[test]
fn the_thermal_drift_and_the_low_frequencies_follow_the_configured_asd() {
    let (specs, _) = bench_jitter();
    let specs = without_resonances(&specs);
    let e = drift_estimate(&specs, 23);
    assert_judged("drift", &judge(&e, &specs, &drift_dominates), &[0, 1, 2, 3]);
    // The air flux's flat part, below its corner, above the drift.
    let air = |_: usize, m: &Model, f: f64| {
        f <= DRIFT_MAX_HZ && f < m.0.air_corner_hz && m.air(f) >= DOMINANT * m.total(f)
    };
    assert_judged(
        "air below its corner",
        &judge(&e, &specs, &air),
        &[0, 1, 2, 3],
    );
    // The total, octave by octave from 0.5 mHz (bin 2) to 0.1 Hz: the drift's 1/f below its
    // roll-off, 1/f² above it, the air's flat part.
    for (a, b) in octaves(2.0 * e.resolution_hz, DRIFT_MAX_HZ) {
        let band = move |_: usize, _: &Model, f: f64| f >= a && f < b;
        assert_judged(
            &format!("total {:.2}-{:.2} mHz", a * 1e3, b * 1e3),
            &judge(&e, &specs, &band),
            &[0, 1, 2, 3],
        );
    }
}

#[test]
fn a_drift_twenty_percent_too_loud_fails_the_same_judge() {
    // The judge can fail: the same run with every drift ASD ×1.2 (PSD ×1.44), judged against
    // the configured model.
    let (specs, _) = bench_jitter();
    let specs = without_resonances(&specs);
    let mut loud = specs.clone();
    for d in [
        &mut loud.x,
        &mut loud.y,
        &mut loud.theta_y,
        &mut loud.theta_x,
    ] {
        d.drift_asd *= 1.2;
    }
    let e = drift_estimate(&loud, 23);
    let j = judge(&e, &specs, &drift_dominates);
    let mean = j.mean.expect("drift bins");
    assert!(!mean.passes(), "{mean:?}");
    for (d, c) in &j.per_dof {
        assert!(c.ratio > c.hi, "{}: {c:?}", DOF_NAMES[*d]);
    }
}

#[test]
fn air_flux_resonances_floor_and_total_follow_the_configured_asd_at_the_plant_rate() {
    let (specs, fs) = bench_jitter();
    let seconds = 60.0;
    let segment = (10.0 * fs) as usize;
    let e = estimate(&specs, fs, (seconds * fs) as usize, segment, 29);
    let all = [0, 1, 2, 3];
    // Air flux: its 1/f² tail from the corner to 40 Hz, where it dominates (its flat part is
    // judged in the drift run).
    let air = |_: usize, m: &Model, f: f64| {
        (m.0.air_corner_hz..=40.0).contains(&f) && m.air(f) >= DOMINANT * m.total(f)
    };
    assert_judged("air above its corner", &judge(&e, &specs, &air), &all);
    // Each mount resonance within its half-power band, where it dominates.
    let max_resonances = specs.dofs().iter().map(|s| s.resonances.len()).max();
    for i in 0..max_resonances.unwrap_or(0) {
        let band = move |_: usize, m: &Model, f: f64| {
            m.0.resonances.get(i).is_some_and(|r| {
                (f - r.f_hz).abs() <= r.f_hz / (2.0 * r.q)
                    && m.resonance(i, f) >= DOMINANT * m.total(f)
            })
        };
        let must: Vec<usize> = (0..4)
            .filter(|&d| specs.dofs()[d].resonances.len() > i)
            .collect();
        assert_judged(
            &format!("mount resonance {}", i + 1),
            &judge(&e, &specs, &band),
            &must,
        );
    }
    // The floor, 1–3 kHz (below fs/3, where the shaped components' hold and aliasing are a
    // fraction of their few % of the power), every 20th bin.
    let floor = |_: usize, m: &Model, f: f64| {
        (1000.0..=3000.0).contains(&f) && m.floor() >= DOMINANT * m.total(f)
    };
    let r = e.resolution_hz;
    let floor_sparse = move |d: usize, m: &Model, f: f64| {
        floor(d, m, f) && ((f / r).round() as u64).is_multiple_of(50)
    };
    assert_judged("floor", &judge(&e, &specs, &floor_sparse), &all);
    // The total in octaves from 0.2 Hz to 1 kHz (fs/10), at most ~100 bins each.
    for (a, b) in octaves(0.2, 1000.0) {
        let stride = ((b - a) / e.resolution_hz / 100.0).ceil().max(1.0) as u64;
        let band = move |_: usize, _: &Model, f: f64| {
            f >= a && f < b && ((f / r).round() as u64).is_multiple_of(stride)
        };
        assert_judged(
            &format!("total {a:.1}-{b:.1} Hz"),
            &judge(&e, &specs, &band),
            &all,
        );
    }
}

#[test]
fn the_reference_integral_and_the_window_correlations_have_their_closed_forms() {
    // A white spectrum reads as itself at any bin ≥ 2 (∫K = 3/8), near DC and far from it.
    for k in [2.0, 7.0, 150.0, 20_000.0] {
        let e = expected_welch(&|_| 3.0, 0.1, k);
        assert!((e / 3.0 - 1.0).abs() < 2e-3, "bin {k}: {e}");
    }
    // Power at DC is invisible at integer bins ≥ 2 (the kernel's zeros there), which the grid
    // must resolve: unit power within 1 mHz of DC leaks ~1e-13 into bin 10 (the kernel's
    // averaged envelope would say 3.4e-7).
    let c = 1e-3;
    let dc_box = |f: f64| if f < c { 1.0 / c } else { 0.0 };
    let leak = expected_welch(&dc_box, 1.0, 10.0);
    assert!(leak < 1e-9, "{leak}");
    // Hann at 50 % overlap (module doc), in closed form: within a segment 4/9, 1/36 one and two
    // bins apart; between neighbouring segments 1/36 (Harris's overlap correlation 1/6,
    // squared), (4/9π)², 1/144, (4/45π)², 0 zero to four bins apart.
    let pi = std::f64::consts::PI;
    let rho = correlations(4096);
    let want = [
        [1.0, 4.0 / 9.0, 1.0 / 36.0, 0.0, 0.0],
        [
            1.0 / 36.0,
            (4.0 / (9.0 * pi)).powi(2),
            1.0 / 144.0,
            (4.0 / (45.0 * pi)).powi(2),
            0.0,
        ],
    ];
    for j in 0..2 {
        for m in 0..5 {
            // The half-window sums differ from their large-N limits by O(1/N).
            let tol = 2e-3 * want[j][m] + 1e-9;
            assert!(
                (rho[j][m] - want[j][m]).abs() < tol,
                "ρ({j}, {m}) = {} vs {}",
                rho[j][m],
                want[j][m]
            );
        }
    }
}
