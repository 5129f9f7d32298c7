//! LPSD: power spectral density on a logarithmic frequency axis (M. Tröbs and G. Heinzel,
//! "Improved spectrum estimation from digitized time series on a logarithmic frequency axis",
//! Measurement 39 (2006) 120–129).
//!
//! Instead of one FFT length for all frequencies, every frequency `f_j` gets its own segment
//! length `L_j`, chosen so that the resolution `r_j = fs/L_j` grows with frequency: few, long
//! segments at low frequency (fine resolution), many short ones at high frequency (many averages).
//! The DFT is evaluated directly at the (generally non-integer) bin `m_j = f_j/r_j`, so one call
//! covers e.g. 1 mHz to 5 kHz.
//!
//! ## Frequency plan (the recursion)
//! With `N` samples at `fs`, overlap fraction `ξ`, desired/minimum averages `K_des`/`K_min`,
//! desired number of frequencies `J_des` between `f_min` and `f_max`:
//! - `g = ln(f_max/f_min)`; `r_avg = fs/N·(1 + (1−ξ)(K_des−1))`; `r_min = fs/N·(1 + (1−ξ)(K_min−1))`;
//! - start at `f_0 = f_min`; for each `f_j`:
//!   - `r'_j = f_j·(e^{g/(J_des−1)} − 1)` (the spacing of `J_des` log-spaced points);
//!   - `r''_j = r'_j` if `r'_j ≥ r_avg`, else `√(r_avg·r'_j)` if that exceeds `r_min`, else `r_min`;
//!   - `L_j = round(fs/r''_j)`, lengthened if needed so that `m_j ≥ min_bin` (the first bins are
//!     inside the window's main lobe around DC), never longer than `N`;
//!   - `r_j = fs/L_j`, `m_j = f_j/r_j`, `K_j = ⌊(N − L_j)/((1−ξ)L_j)⌋ + 1` segments;
//!   - `f_{j+1} = f_j + r_j`: neighbouring estimates are one resolution bandwidth apart;
//! - stop when `f_j > f_max`.
//!
//! At high frequency the points are `J_des`-log-spaced; at low frequency the spacing widens to
//! keep at least `K_min` (and, where possible, about `K_des`) averages, so fewer than `J_des`
//! points may result.
//!
//! ## Estimate
//! Segment `k` of frequency `j` starts at `⌊k·(1−ξ)·L_j⌋` ([`SegmentPlacement::Stepped`], the
//! default; LTPDA's spreading of the segments over the whole record is
//! [`SegmentPlacement::Spread`]); it is detrended, windowed with the
//! periodic window of length `L_j`, and `X = Σ_l w_l x_l e^{−2πi m_j l/L_j}` (computed as one dot
//! product per segment with a precomputed kernel; the detrend is subtracted analytically). The one-sided PSD is
//! `2⟨|X|²⟩/(fs·Σw²)` (mean over the `K_j` segments), the power spectrum `2⟨|X|²⟩/(Σw)²`.
//! Cost: about `J·N/(1−ξ)` complex multiply-adds (every frequency uses all the data).

use std::f64::consts::PI;

use num_complex::Complex64;

use super::units::{Quantity, Units};
use super::{Detrend, SpectraError, Window, invalid};

/// Parameters of an LPSD estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct LpsdConfig {
    /// Sample rate of the input.
    pub sample_rate_hz: f64,
    /// Lowest frequency (`f_min > 0`).
    pub min_frequency_hz: f64,
    /// Highest frequency (`< fs/2`).
    pub max_frequency_hz: f64,
    /// Desired number of frequencies `J_des` (≥ 2).
    pub frequencies: usize,
    /// Desired number of averages `K_des` (≥ 1).
    pub desired_averages: usize,
    /// Minimum number of averages `K_min` (1 ≤ `K_min` ≤ `K_des`).
    pub min_averages: usize,
    /// Segment overlap fraction `ξ` in [0, 1).
    pub overlap: f64,
    /// Smallest allowed bin number `m_j` (1 by default).
    pub min_bin: f64,
    /// Window (periodic, recomputed for every segment length).
    pub window: Window,
    /// Per-segment detrending.
    pub detrend: Detrend,
    /// Unit of the input samples.
    pub signal_unit: String,
    /// Where the segments of each frequency start.
    pub placement: SegmentPlacement,
}

/// Where the `K_j` segments of one frequency lie in the record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SegmentPlacement {
    /// Tröbs & Heinzel's: `K_j = ⌊(N − L_j)/((1−ξ)L_j)⌋ + 1` segments, segment `k` starting at
    /// `⌊k·(1−ξ)·L_j⌋` (the overlap is exactly `ξ`; the tail shorter than a step is unused).
    #[default]
    Stepped,
    /// LTPDA's (`ltpda_dft.c`, the `lpsd` Python package): `K_j = round((N − L_j)/((1−ξ)L_j) + 1)`
    /// segments spread evenly from the first sample to the last: the start of segment `k` is the
    /// accumulated shift `(N − L_j)/(K_j − 1)` rounded half up (the overlap is about `ξ`; every
    /// sample is used).
    Spread,
}

impl LpsdConfig {
    /// Defaults: 1000 frequencies, `K_des = 100`, `K_min = 2`, 50 % overlap, Hann, mean
    /// removal, minimum bin 1, unit `"V"`.
    pub fn new(sample_rate_hz: f64, min_frequency_hz: f64, max_frequency_hz: f64) -> Self {
        Self {
            sample_rate_hz,
            min_frequency_hz,
            max_frequency_hz,
            frequencies: 1000,
            desired_averages: 100,
            min_averages: 2,
            overlap: 0.5,
            min_bin: 1.0,
            window: Window::Hann,
            detrend: Detrend::Constant,
            signal_unit: "V".to_string(),
            placement: SegmentPlacement::Stepped,
        }
    }

    fn validate(&self, n: usize) -> Result<(), SpectraError> {
        let fs = self.sample_rate_hz;
        if !(fs.is_finite() && fs > 0.0) {
            return Err(invalid(
                "sample_rate_hz",
                fs,
                "a finite positive sample rate",
            ));
        }
        if !(self.min_frequency_hz > 0.0 && self.max_frequency_hz > self.min_frequency_hz) {
            return Err(invalid(
                "min_frequency_hz/max_frequency_hz",
                format!("{}/{}", self.min_frequency_hz, self.max_frequency_hz),
                "0 < min_frequency_hz < max_frequency_hz",
            ));
        }
        if self.max_frequency_hz >= fs / 2.0 {
            return Err(invalid(
                "max_frequency_hz",
                self.max_frequency_hz,
                "below the Nyquist frequency fs/2",
            ));
        }
        if self.frequencies < 2 {
            return Err(invalid("frequencies", self.frequencies, "at least 2"));
        }
        if self.min_averages < 1 || self.desired_averages < self.min_averages {
            return Err(invalid(
                "min_averages/desired_averages",
                format!("{}/{}", self.min_averages, self.desired_averages),
                "1 <= min_averages <= desired_averages",
            ));
        }
        if !(0.0..1.0).contains(&self.overlap) {
            return Err(invalid("overlap", self.overlap, "a fraction in [0, 1)"));
        }
        if !(self.min_bin.is_finite() && self.min_bin > 0.0) {
            return Err(invalid("min_bin", self.min_bin, "a positive bin number"));
        }
        let lowest_hz = self.min_bin * fs / n as f64;
        if self.min_frequency_hz < lowest_hz {
            return Err(invalid(
                "min_frequency_hz",
                self.min_frequency_hz,
                "at least min_bin·fs/N: record longer data or raise min_frequency_hz",
            ));
        }
        Ok(())
    }
}

/// The per-frequency plan of an LPSD estimate for a given data length.
#[derive(Debug, Clone, PartialEq)]
pub struct LpsdPlan {
    /// Analysis frequencies `f_j`.
    pub frequency_hz: Vec<f64>,
    /// Resolution `r_j = fs/L_j`.
    pub resolution_hz: Vec<f64>,
    /// Segment length `L_j`.
    pub segment_len: Vec<usize>,
    /// DFT bin number `m_j = f_j/r_j` (non-integer in general).
    pub bin: Vec<f64>,
    /// Number of segments `K_j`.
    pub averages: Vec<usize>,
}

/// Number of overlapping segments of `len` in `n` samples with overlap fraction `xi`.
fn segment_count(n: usize, len: usize, xi: f64, placement: SegmentPlacement) -> usize {
    let step = (1.0 - xi) * len as f64;
    match placement {
        SegmentPlacement::Stepped => ((n - len) as f64 / step).floor() as usize + 1,
        SegmentPlacement::Spread => ((n - len) as f64 / step + 1.0).round() as usize,
    }
}

/// Starts of the `count` segments of `len` in `n` samples.
fn segment_starts(
    count: usize,
    n: usize,
    len: usize,
    xi: f64,
    placement: SegmentPlacement,
) -> impl Iterator<Item = usize> {
    let step = (1.0 - xi) * len as f64;
    // LTPDA accumulates the shift and rounds each start (half up).
    let shift = if count > 1 {
        ((n - len) as f64 / (count - 1) as f64).max(1.0)
    } else {
        1.0
    };
    let mut spread = 0.0_f64;
    (0..count).map(move |k| match placement {
        SegmentPlacement::Stepped => (k as f64 * step).floor() as usize,
        SegmentPlacement::Spread => {
            let start = ((spread + 0.5).floor() as usize).min(n - len);
            spread += shift;
            start
        }
    })
}

/// The frequency plan for `n_samples` samples (see the module docs for the recursion).
pub fn plan(n_samples: usize, config: &LpsdConfig) -> Result<LpsdPlan, SpectraError> {
    config.validate(n_samples)?;
    let fs = config.sample_rate_hz;
    let n = n_samples as f64;
    let xi = config.overlap;
    let g = (config.max_frequency_hz / config.min_frequency_hz).ln();
    let growth = (g / (config.frequencies - 1) as f64).exp() - 1.0;
    let r_avg = fs / n * (1.0 + (1.0 - xi) * (config.desired_averages - 1) as f64);
    let r_min = fs / n * (1.0 + (1.0 - xi) * (config.min_averages - 1) as f64);
    let mut p = LpsdPlan {
        frequency_hz: Vec::new(),
        resolution_hz: Vec::new(),
        segment_len: Vec::new(),
        bin: Vec::new(),
        averages: Vec::new(),
    };
    let mut f = config.min_frequency_hz;
    while f <= config.max_frequency_hz {
        let r1 = f * growth;
        let r2 = if r1 >= r_avg {
            r1
        } else if (r_avg * r1).sqrt() > r_min {
            (r_avg * r1).sqrt()
        } else {
            r_min
        };
        let mut len = ((fs / r2).round() as usize).clamp(1, n_samples);
        if (f * len as f64 / fs) < config.min_bin {
            len = ((config.min_bin * fs / f).ceil() as usize).min(n_samples);
        }
        let r = fs / len as f64;
        p.frequency_hz.push(f);
        p.resolution_hz.push(r);
        p.segment_len.push(len);
        p.bin.push(f / r);
        p.averages
            .push(segment_count(n_samples, len, xi, config.placement));
        f += r;
    }
    Ok(p)
}

/// An LPSD result: a PSD on the plan's frequencies, with per-frequency metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct LogSpectrum {
    /// Frequencies `f_j`.
    pub frequency_hz: Vec<f64>,
    /// One-sided PSD at `f_j`, in [`LogSpectrum::units`].
    pub value: Vec<f64>,
    /// Units (PSD of the signal).
    pub units: Units,
    /// Resolution `r_j`.
    pub resolution_hz: Vec<f64>,
    /// Equivalent noise bandwidth of each frequency's window, `fs·Σw²/(Σw)²`.
    pub enbw_hz: Vec<f64>,
    /// Segments averaged at each frequency.
    pub averages: Vec<usize>,
}

impl LogSpectrum {
    /// The power spectrum (`U²`, a line's RMS²) at each frequency: `PSD_j · ENBW_j`.
    pub fn power_spectrum(&self) -> Vec<f64> {
        self.value
            .iter()
            .zip(&self.enbw_hz)
            .map(|(p, b)| p * b)
            .collect()
    }

    /// The ASD, `√PSD`.
    pub fn asd(&self) -> Vec<f64> {
        self.value.iter().map(|p| p.sqrt()).collect()
    }
}

/// The windowed DFT kernel of one frequency: `v_l = w_l·e^{−2πi m l/L}` and the sums that let
/// detrending be applied after the dot product (one pass over each segment, no copy):
/// `Σ v_l (x_l − a − b·l) = Σ v_l x_l − a·Σ v_l − b·Σ l·v_l`.
struct Kernel {
    re: Vec<f64>,
    im: Vec<f64>,
    c0: Complex64,
    c1: Complex64,
}

impl Kernel {
    fn new(window: &[f64], m: f64) -> Self {
        let len = window.len() as f64;
        let (mut re, mut im) = (
            Vec::with_capacity(window.len()),
            Vec::with_capacity(window.len()),
        );
        let (mut c0, mut c1) = (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
        for (l, w) in window.iter().enumerate() {
            let v = Complex64::from_polar(*w, -2.0 * PI * m * l as f64 / len);
            re.push(v.re);
            im.push(v.im);
            c0 += v;
            c1 += v * l as f64;
        }
        Self { re, im, c0, c1 }
    }

    /// `Σ w_l (x_l − trend_l) e^{−2πi m l/L}` for one segment.
    fn apply(&self, seg: &[f64], detrend: Detrend) -> Complex64 {
        // Four lanes of independent sums (a float sum is not reassociated by the compiler, so
        // one chain per sum would wait on each add's latency), folded at the end; only the sums
        // the detrend needs.
        const LANES: usize = 4;
        let (mut sr, mut si, mut sx, mut slx) =
            ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
        let n4 = seg.len() / LANES * LANES;
        let chunks = seg[..n4]
            .chunks_exact(LANES)
            .zip(self.re[..n4].chunks_exact(LANES))
            .zip(self.im[..n4].chunks_exact(LANES));
        match detrend {
            Detrend::None => {
                for ((x, vr), vi) in chunks {
                    for i in 0..LANES {
                        sr[i] += x[i] * vr[i];
                        si[i] += x[i] * vi[i];
                    }
                }
            }
            Detrend::Constant => {
                for ((x, vr), vi) in chunks {
                    for i in 0..LANES {
                        sr[i] += x[i] * vr[i];
                        si[i] += x[i] * vi[i];
                        sx[i] += x[i];
                    }
                }
            }
            Detrend::Linear => {
                let mut l = [0.0, 1.0, 2.0, 3.0];
                for ((x, vr), vi) in chunks {
                    for i in 0..LANES {
                        sr[i] += x[i] * vr[i];
                        si[i] += x[i] * vi[i];
                        sx[i] += x[i];
                        slx[i] += l[i] * x[i];
                        l[i] += LANES as f64;
                    }
                }
            }
        }
        // The tail (fewer than four samples), into lane 0.
        let tail = seg[n4..].iter().zip(&self.re[n4..]).zip(&self.im[n4..]);
        for (l, ((x, vr), vi)) in (n4..).zip(tail) {
            sr[0] += x * vr;
            si[0] += x * vi;
            sx[0] += x;
            slx[0] += l as f64 * x;
        }
        let fold = |a: [f64; LANES]| (a[0] + a[1]) + (a[2] + a[3]);
        let (sr, si, sx, slx) = (fold(sr), fold(si), fold(sx), fold(slx));
        let s = Complex64::new(sr, si);
        let n = seg.len() as f64;
        match detrend {
            Detrend::None => s,
            _ if seg.len() == 1 => Complex64::new(0.0, 0.0),
            Detrend::Constant => s - self.c0 * (sx / n),
            Detrend::Linear => {
                let t_mid = (n - 1.0) / 2.0;
                // Σ (l − t_mid)² for l = 0..n−1.
                let stt = n * (n * n - 1.0) / 12.0;
                let slope = (slx - t_mid * sx) / stt;
                let offset = sx / n - slope * t_mid;
                s - self.c0 * offset - self.c1 * slope
            }
        }
    }
}

/// LPSD of `samples` (one-sided PSD on the plan's frequencies).
pub fn lpsd(samples: &[f64], config: &LpsdConfig) -> Result<LogSpectrum, SpectraError> {
    if let Some(at) = samples.iter().position(|v| !v.is_finite()) {
        return Err(invalid(
            "samples",
            format!("non-finite value at index {at}"),
            "finite samples only; cut or interpolate the bad stretch first",
        ));
    }
    let plan = plan(samples.len(), config)?;
    let fs = config.sample_rate_hz;
    let mut value = Vec::with_capacity(plan.frequency_hz.len());
    let mut enbw_hz = Vec::with_capacity(plan.frequency_hz.len());
    for j in 0..plan.frequency_hz.len() {
        let len = plan.segment_len[j];
        let window = config.window.coefficients(len);
        let s1: f64 = window.iter().sum();
        let s2: f64 = window.iter().map(|w| w * w).sum();
        let k_n = plan.averages[j];
        let kernel = Kernel::new(&window, plan.bin[j]);
        let mut power = 0.0;
        for start in segment_starts(k_n, samples.len(), len, config.overlap, config.placement) {
            let seg = &samples[start..start + len];
            power += kernel.apply(seg, config.detrend).norm_sqr();
        }
        value.push(2.0 * power / k_n as f64 / (fs * s2));
        enbw_hz.push(fs * s2 / (s1 * s1));
    }
    Ok(LogSpectrum {
        frequency_hz: plan.frequency_hz,
        value,
        units: Units::new(&config.signal_unit, Quantity::PowerSpectralDensity),
        resolution_hz: plan.resolution_hz,
        enbw_hz,
        averages: plan.averages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic detrend of the kernel equals detrending first and transforming after.
    #[test]
    fn kernel_detrend_equals_explicit_detrend_then_dft() {
        let len = 257;
        let seg: Vec<f64> = (0..len)
            .map(|l| 3.0 + 0.01 * l as f64 + (l as f64 * 0.37).sin() + ((l * l) % 17) as f64 * 0.1)
            .collect();
        let window = Window::Hann.coefficients(len);
        let m = 7.31;
        let kernel = Kernel::new(&window, m);
        for detrend in [Detrend::None, Detrend::Constant, Detrend::Linear] {
            let mut x = seg.clone();
            detrend.apply(&mut x);
            let want: Complex64 = x
                .iter()
                .zip(&window)
                .enumerate()
                .map(|(l, (x, w))| {
                    Complex64::from_polar(x * w, -2.0 * PI * m * l as f64 / len as f64)
                })
                .sum();
            let got = kernel.apply(&seg, detrend);
            assert!(
                (got - want).norm() <= 1e-11 * want.norm(),
                "{detrend:?}: {got} vs {want}"
            );
        }
    }
}
