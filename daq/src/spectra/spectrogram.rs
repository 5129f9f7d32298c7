//! Spectrograms (one periodogram per segment) and percentile spectra: the paper's "95 % spectra",
//! the level per frequency that the spectrum stays below for 95 % of the time.
//!
//! Percentile definition: for `n` values sorted ascending `v_0 ≤ … ≤ v_{n-1}` and a percentile
//! `p` in [0, 100], the virtual index is `i = p/100·(n-1)`; the result interpolates linearly
//! between `v_⌊i⌋` and `v_⌈i⌉` (numpy's default `method='linear'`).
//!
//! Two ways to get percentiles: exact, from a stored [`Spectrogram`] (memory `segments × bins`),
//! or streaming, from a [`PercentileAccumulator`] that keeps a logarithmic histogram per bin
//! (bounded memory; relative error below one histogram bin, `10^(1/bins_per_decade) − 1`).

use super::cores::each_on_every_core;
use super::segment::{Periodogram, Segmenter};
use super::units::Units;
use super::welch::{Spectrum, WelchConfig};
use super::{SpectraError, invalid};

/// Per-segment spectra of a stream, stored bins-major as SciPy's `Sxx` is (`[bin][segment]`):
/// each bin's values over time are contiguous, which is what percentiles and means read.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrogram {
    /// Frequency axis.
    pub frequency_hz: Vec<f64>,
    /// Centre time of each segment, from the first sample (SciPy's `t`).
    pub time_s: Vec<f64>,
    /// `values[bin * segments + segment]`, in [`Spectrogram::units`].
    values: Vec<f64>,
    /// Units (PSD or power spectrum of the signal).
    pub units: Units,
    /// Bin spacing.
    pub resolution_hz: f64,
    /// Equivalent noise bandwidth of the window.
    pub enbw_hz: f64,
}

/// Streaming spectrogram: each completed segment is handed to a callback, nothing is stored.
#[derive(Debug, Clone)]
pub struct SpectrogramStream {
    config: WelchConfig,
    segmenter: Segmenter,
    periodogram: Periodogram,
    factors: Vec<f64>,
    column: Vec<f64>,
    segments: usize,
}

impl SpectrogramStream {
    /// A new stream (the `average` field of `config` is ignored).
    pub fn new(config: WelchConfig) -> Result<Self, SpectraError> {
        config.validate()?;
        let periodogram = Periodogram::new(config.segment_len, config.window, config.detrend);
        Ok(Self {
            factors: periodogram.factors(config.scaling, config.sample_rate_hz),
            column: vec![0.0; periodogram.bins()],
            segmenter: Segmenter::new(1, config.segment_len, config.step()),
            periodogram,
            segments: 0,
            config,
        })
    }

    /// Frequency axis of the columns.
    pub fn frequency_hz(&self) -> Vec<f64> {
        self.config.frequencies_hz()
    }

    /// Feed samples; `on_column(centre_time_s, column)` is called for every completed segment.
    /// A segment holding a non-finite sample yields a column of NaN (its time slot is kept, so
    /// the time axis stays regular; [`PercentileAccumulator::add`] skips NaN values).
    pub fn push(&mut self, samples: &[f64], mut on_column: impl FnMut(f64, &[f64])) {
        let Self {
            config,
            segmenter,
            periodogram,
            factors,
            column,
            segments,
        } = self;
        let _ = segmenter.push(&[samples], |seg| {
            match periodogram.transform(seg[0]) {
                Some(bins) => {
                    for ((c, z), f) in column.iter_mut().zip(bins).zip(factors.iter()) {
                        *c = z.norm_sqr() * f;
                    }
                }
                None => column.iter_mut().for_each(|c| *c = f64::NAN),
            }
            let centre = (*segments * config.step()) as f64 + config.segment_len as f64 / 2.0;
            *segments += 1;
            on_column(centre / config.sample_rate_hz, column);
        });
    }
}

/// Segments transformed before their columns are written into the bins-major store: each bin
/// then gets `TRANSPOSE_BLOCK` contiguous values (one cache line) per write instead of one value
/// per page-strided write.
const TRANSPOSE_BLOCK: usize = 8;

/// A bin's kept values are cut back to `keep` once they reach `SLACK·keep`: a larger slack cuts
/// less often but lets the threshold lag further behind (measured: 2, 3 and 4 within noise).
const SLACK: usize = 3;

/// The one-shot estimators' common loop: checks `config` and the length of `samples`, then hands
/// each segment's column (`None` for a segment with a non-finite sample) to `on_column`, in
/// order. Returns the segment count and the window's ENBW.
fn each_column(
    samples: &[f64],
    config: &WelchConfig,
    mut on_column: impl FnMut(usize, Option<&[f64]>),
) -> Result<(usize, f64), SpectraError> {
    config.validate()?;
    let (len, step) = (config.segment_len, config.step());
    if samples.len() < len {
        return Err(SpectraError::NotEnoughData {
            have: samples.len(),
            need: len,
        });
    }
    let mut periodogram = Periodogram::new(len, config.window, config.detrend);
    let factors = periodogram.factors(config.scaling, config.sample_rate_hz);
    let mut column = vec![0.0; periodogram.bins()];
    let segments = (samples.len() - len) / step + 1;
    for s in 0..segments {
        match periodogram.transform(&samples[s * step..s * step + len]) {
            Some(z) => {
                for ((c, z), f) in column.iter_mut().zip(z).zip(&factors) {
                    *c = z.norm_sqr() * f;
                }
                on_column(s, Some(&column));
            }
            None => on_column(s, None),
        }
    }
    Ok((segments, periodogram.enbw_hz(config.sample_rate_hz)))
}

/// Centre time of each of `segments` segments, from the first sample (SciPy's `t`).
fn centre_times(config: &WelchConfig, segments: usize) -> Vec<f64> {
    let (len, step) = (config.segment_len, config.step());
    (0..segments)
        .map(|s| ((s * step) as f64 + len as f64 / 2.0) / config.sample_rate_hz)
        .collect()
}

/// The segments `samples` holds for `config` (zero if fewer samples than one segment).
fn segment_count(samples: &[f64], config: &WelchConfig) -> usize {
    match samples.len().checked_sub(config.segment_len) {
        Some(rest) if config.step() > 0 => rest / config.step() + 1,
        _ => 0,
    }
}

/// One-shot spectrogram of `samples` (as `scipy.signal.spectrogram` with `mode='psd'`).
pub fn spectrogram(samples: &[f64], config: WelchConfig) -> Result<Spectrogram, SpectraError> {
    config.validate()?;
    let segments = segment_count(samples, &config);
    let bins = config.segment_len / 2 + 1;
    let mut values = vec![0.0; bins * segments];
    // Columns `first..first + count` of `block` (row-major, one row per segment) into the store.
    let flush = |values: &mut [f64], block: &[f64], first: usize, count: usize| {
        for (k, row) in values.chunks_exact_mut(segments).enumerate() {
            for (j, v) in row[first..first + count].iter_mut().enumerate() {
                *v = block[j * bins + k];
            }
        }
    };
    let mut block = vec![0.0; TRANSPOSE_BLOCK * bins];
    let (_, enbw_hz) = each_column(samples, &config, |s, column| {
        let j = s % TRANSPOSE_BLOCK;
        let row = &mut block[j * bins..(j + 1) * bins];
        match column {
            Some(c) => row.copy_from_slice(c),
            None => row.fill(f64::NAN),
        }
        if j + 1 == TRANSPOSE_BLOCK || s + 1 == segments {
            flush(&mut values, &block, s - j, j + 1);
        }
    })?;
    Ok(Spectrogram {
        frequency_hz: config.frequencies_hz(),
        time_s: centre_times(&config, segments),
        values,
        units: Units::new(&config.signal_unit, config.power_quantity()),
        resolution_hz: config.resolution_hz(),
        enbw_hz,
    })
}

/// A percentile spectrum and the mean spectrum of the same segments.
#[derive(Debug, Clone, PartialEq)]
pub struct PercentileSpectra {
    /// The `p`-th percentile per bin over the segments.
    pub percentile: Spectrum,
    /// The mean per bin over the same segments (Welch's estimate, for the cumulative RMS).
    pub mean: Spectrum,
}

/// The exact `p`-th percentile spectrum and the mean spectrum of `samples`, equal to
/// [`spectrogram`] followed by [`Spectrogram::percentile`] and [`Spectrogram::mean`], without
/// storing the spectrogram.
///
/// The percentile of `n` values at rank `i = p/100·(n−1)` needs only the order statistics
/// `⌊i⌋` and `⌊i⌋ + 1`, so each bin keeps only the values that can still be among its
/// `n − ⌊i⌋` largest (its `⌊i⌋ + 2` smallest for `p < 50`): for the paper's 95 % spectra of a
/// 600 s record in 1 s segments, at most 122 of each bin's 1199 values (10 % of the
/// spectrogram's memory), in one pass over the columns. Segments rejected for non-finite input
/// are left out as in [`Spectrogram::percentile`] (fewer values only lower the rank, so what is
/// kept still covers it).
pub fn percentile_spectrum(
    samples: &[f64],
    config: WelchConfig,
    p: f64,
) -> Result<PercentileSpectra, SpectraError> {
    check_percentile(p)?;
    config.validate()?;
    let segments = segment_count(samples, &config);
    let bins = config.segment_len / 2 + 1;
    let mut kept = KeptOrderStatistics::new(bins, segments, p);
    // The valid columns of up to TRANSPOSE_BLOCK segments, row-major: each bin's values of the
    // block are then read together (one visit of its kept values per block, not per segment).
    let mut block = vec![0.0; TRANSPOSE_BLOCK * bins];
    let mut in_block = 0;
    let (segments, enbw_hz) = each_column(samples, &config, |s, column| {
        if let Some(c) = column {
            block[in_block * bins..(in_block + 1) * bins].copy_from_slice(c);
            in_block += 1;
        }
        if in_block == TRANSPOSE_BLOCK || (s + 1 == segments && in_block > 0) {
            kept.push_block(&block[..in_block * bins]);
            in_block = 0;
        }
    })?;
    let valid = kept.count;
    let spectrum = |value: Vec<f64>| Spectrum {
        frequency_hz: config.frequencies_hz(),
        value,
        units: Units::new(&config.signal_unit, config.power_quantity()),
        resolution_hz: config.resolution_hz(),
        enbw_hz,
        averages: segments,
    };
    let mean = kept
        .sum
        .iter()
        .map(|s| {
            if valid == 0 {
                f64::NAN
            } else {
                s / valid as f64
            }
        })
        .collect();
    Ok(PercentileSpectra {
        percentile: spectrum(kept.percentile(p)),
        mean: spectrum(mean),
    })
}

/// [`percentile_spectrum`] of several channels, each `(samples, config)`, one channel at a time
/// per thread on up to `std::thread::available_parallelism()` threads; the results are those of
/// calling it on each channel in turn, one per channel in the order of `channels`.
pub fn percentile_spectra(
    channels: &[(&[f64], WelchConfig)],
    p: f64,
) -> Vec<Result<PercentileSpectra, SpectraError>> {
    each_on_every_core(channels, |(x, config)| {
        percentile_spectrum(x, config.clone(), p)
    })
}

/// Per bin, the sum of the columns pushed and the values among them that a percentile's two
/// order statistics can be: the `keep` largest (or, mirrored, the `keep` smallest, kept
/// negated so the same code serves). Each bin appends the values above its threshold to its
/// buffer; once it holds `2·keep` or more, it is cut back to its `keep` largest by selection,
/// whose smallest becomes the threshold. So the buffer always holds the largest `len` values
/// seen.
#[derive(Debug)]
struct KeptOrderStatistics {
    bins: usize,
    keep: usize,
    /// `buffers[k * (2·keep + TRANSPOSE_BLOCK)..][..lens[k]]`.
    buffers: Vec<f64>,
    lens: Vec<usize>,
    /// A value at or below its bin's threshold cannot be needed (−∞ until the first cut).
    thresholds: Vec<f64>,
    /// Scratch: each bin's largest key in the block being pushed.
    block_max: Vec<f64>,
    /// Per-bin sums of the values pushed, in push order (the stored spectrogram's mean order).
    sum: Vec<f64>,
    /// Keep the largest values (`p ≥ 50`), else the smallest (negated).
    top: bool,
    /// Columns pushed.
    count: usize,
}

impl KeptOrderStatistics {
    /// For at most `columns` columns of `bins` values and the percentile `p`.
    fn new(bins: usize, columns: usize, p: f64) -> Self {
        let lo = (p / 100.0 * columns.saturating_sub(1) as f64).floor() as usize;
        // Ranks lo and lo + 1 (ascending) of `columns` values; with fewer values (rejected
        // segments) neither `n − ⌊p/100·(n−1)⌋` nor `⌊p/100·(n−1)⌋` grows, so these counts
        // still cover both ranks.
        let (top, keep) = if p >= 50.0 {
            (true, columns - lo.min(columns))
        } else {
            (false, (lo + 2).min(columns))
        };
        let keep = keep.max(1);
        Self {
            bins,
            keep,
            buffers: vec![0.0; bins * (SLACK * keep + TRANSPOSE_BLOCK)],
            lens: vec![0; bins],
            thresholds: vec![f64::NEG_INFINITY; bins],
            block_max: vec![f64::NEG_INFINITY; bins],
            sum: vec![0.0; bins],
            top,
            count: 0,
        }
    }

    /// Push whole columns, row-major (`block.len()` a multiple of `bins`, at most
    /// [`TRANSPOSE_BLOCK`] columns).
    fn push_block(&mut self, block: &[f64]) {
        let (bins, keep) = (self.bins, self.keep);
        let columns = block.len() / bins;
        debug_assert!(columns <= TRANSPOSE_BLOCK);
        let sign = if self.top { 1.0 } else { -1.0 };
        // Row by row (contiguous): the sums, and each bin's largest key of the block: a bin whose
        // largest does not beat its threshold is not visited (its buffer is not touched).
        self.block_max.fill(f64::NEG_INFINITY);
        for row in block.chunks_exact(bins) {
            for ((s, m), v) in self.sum.iter_mut().zip(&mut self.block_max).zip(row) {
                *s += v;
                *m = m.max(sign * v);
            }
        }
        let span = SLACK * keep + TRANSPOSE_BLOCK;
        for k in 0..bins {
            if self.block_max[k] <= self.thresholds[k] {
                continue;
            }
            let buffer = &mut self.buffers[k * span..(k + 1) * span];
            let (mut len, threshold) = (self.lens[k], self.thresholds[k]);
            // Branch-free appends: every value is written, only those above the threshold
            // advance the length (the buffer has a block's slack beyond 2·keep).
            for j in 0..columns {
                let key = sign * block[j * bins + k];
                buffer[len] = key;
                len += usize::from(key > threshold);
            }
            if len >= SLACK * keep {
                // Keep the `keep` largest; the keep-th largest is the new threshold (an equal
                // value later adds nothing: the kept values are the same).
                buffer[..len].select_nth_unstable_by(keep - 1, |a, b| b.total_cmp(a));
                self.thresholds[k] = buffer[keep - 1];
                len = keep;
            }
            self.lens[k] = len;
        }
        self.count += columns;
    }

    /// The `p`-th percentile of each bin's values (NaN for every bin if nothing was pushed).
    fn percentile(&self, p: f64) -> Vec<f64> {
        let n = self.count;
        if n == 0 {
            return vec![f64::NAN; self.bins];
        }
        let idx = p / 100.0 * (n - 1) as f64;
        let lo = idx.floor() as usize;
        let t = idx - lo as f64;
        let hi = (lo + 1).min(n - 1);
        let span = SLACK * self.keep + TRANSPOSE_BLOCK;
        let mut sorted = Vec::with_capacity(span);
        (0..self.bins)
            .map(|k| {
                let held = self.lens[k];
                let buffer = &self.buffers[k * span..][..held];
                // Back to values, ascending: the `held` largest of the `n` (ranks n − held..n),
                // or, mirrored, the `held` smallest (ranks 0..held).
                sorted.clear();
                sorted.extend(buffer.iter().map(|v| if self.top { *v } else { -*v }));
                let first = if self.top { n - held } else { 0 };
                let (_, &mut a, right) = sorted.select_nth_unstable_by(lo - first, f64::total_cmp);
                let b = if hi > lo {
                    right.iter().copied().min_by(f64::total_cmp).unwrap_or(a)
                } else {
                    a
                };
                lerp(a, b, t)
            })
            .collect()
    }
}

/// numpy's `_lerp` between the order statistics `a ≤ b` at fraction `t`: the form that is exact
/// at the nearer end.
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    let d = b - a;
    if t >= 0.5 {
        b - d * (1.0 - t)
    } else {
        a + d * t
    }
}

fn check_percentile(p: f64) -> Result<(), SpectraError> {
    if (0.0..=100.0).contains(&p) {
        Ok(())
    } else {
        Err(invalid("percentile", p, "a percentile between 0 and 100"))
    }
}

/// Percentile of `values` with numpy's default linear interpolation (reorders `values`).
pub fn percentile(values: &mut [f64], p: f64) -> Result<f64, SpectraError> {
    check_percentile(p)?;
    if values.is_empty() {
        return Err(SpectraError::NotEnoughData { have: 0, need: 1 });
    }
    let idx = p / 100.0 * (values.len() - 1) as f64;
    let lo = idx.floor() as usize;
    let t = idx - lo as f64;
    // The two order statistics around the rank, by selection (O(n)) rather than a full sort:
    // everything right of `lo` after the selection is ≥ it, so its minimum is the next one.
    let (_, &mut a, right) = values.select_nth_unstable_by(lo, f64::total_cmp);
    let b = right.iter().copied().min_by(f64::total_cmp).unwrap_or(a);
    Ok(lerp(a, b, t))
}

impl Spectrogram {
    /// Number of segments (columns).
    pub fn segments(&self) -> usize {
        self.time_s.len()
    }

    /// The values of bin `k` over time, one per segment (NaN for a rejected segment).
    ///
    /// # Panics
    /// If `k` is not below `frequency_hz.len()`.
    pub fn bin(&self, k: usize) -> &[f64] {
        let n = self.segments();
        &self.values[k * n..(k + 1) * n]
    }

    /// The spectrum of segment `s`, one value per bin.
    ///
    /// # Panics
    /// If `s` is not below [`Spectrogram::segments`].
    pub fn column(&self, s: usize) -> Vec<f64> {
        assert!(s < self.segments(), "segment {s} of {}", self.segments());
        self.values
            .chunks_exact(self.segments())
            .map(|row| row[s])
            .collect()
    }

    fn spectrum(&self, value: Vec<f64>) -> Spectrum {
        Spectrum {
            frequency_hz: self.frequency_hz.clone(),
            value,
            units: self.units.clone(),
            resolution_hz: self.resolution_hz,
            enbw_hz: self.enbw_hz,
            averages: self.segments(),
        }
    }

    /// The mean spectrum over the segments (Welch's estimate from the same segments); NaN values
    /// (segments rejected for non-finite input) are left out, a bin with none gives NaN.
    pub fn mean(&self) -> Spectrum {
        let value = self
            .values
            .chunks_exact(self.segments())
            .map(|row| {
                let (sum, n) = row
                    .iter()
                    .filter(|v| !v.is_nan())
                    .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
                if n == 0 { f64::NAN } else { sum / n as f64 }
            })
            .collect();
        self.spectrum(value)
    }

    /// The exact `p`-th percentile spectrum over all segments (e.g. `p = 95`). NaN values
    /// (segments rejected for non-finite input) are left out, as numpy's `nanpercentile` does;
    /// a bin with no value at all gives NaN.
    pub fn percentile(&self, p: f64) -> Result<Spectrum, SpectraError> {
        check_percentile(p)?;
        let mut scratch = Vec::with_capacity(self.segments());
        let mut value = Vec::with_capacity(self.frequency_hz.len());
        for row in self.values.chunks_exact(self.segments()) {
            scratch.clear();
            scratch.extend(row.iter().copied().filter(|v| !v.is_nan()));
            value.push(if scratch.is_empty() {
                f64::NAN
            } else {
                percentile(&mut scratch, p)?
            });
        }
        Ok(self.spectrum(value))
    }
}

/// Streaming percentile spectra with bounded memory: a logarithmic histogram per frequency bin.
///
/// Values below `min_value` count into an underflow bin, values above `max_value` into an
/// overflow bin (reported as the range edge). The percentile is found by the same rank rule as
/// [`percentile`] (`rank = p/100·(n−1)`) and interpolated log-linearly inside the histogram bin.
#[derive(Debug, Clone)]
pub struct PercentileAccumulator {
    log_min: f64,
    bins_per_decade: f64,
    hist_bins: usize,
    /// `counts[k * (hist_bins + 2) + h]`; h = 0 underflow, h = hist_bins + 1 overflow.
    counts: Vec<u64>,
    freq_bins: usize,
    n: u64,
}

impl PercentileAccumulator {
    /// Histogram range `[min_value, max_value]` (positive), `bins_per_decade` resolution, for
    /// spectra of `freq_bins` bins.
    pub fn new(
        freq_bins: usize,
        min_value: f64,
        max_value: f64,
        bins_per_decade: usize,
    ) -> Result<Self, SpectraError> {
        if !(min_value > 0.0 && max_value > min_value && max_value.is_finite()) {
            return Err(invalid(
                "min_value/max_value",
                format!("{min_value}/{max_value}"),
                "0 < min_value < max_value < ∞",
            ));
        }
        if bins_per_decade == 0 {
            return Err(invalid("bins_per_decade", 0, "at least 1"));
        }
        let decades = (max_value / min_value).log10();
        let hist_bins = (decades * bins_per_decade as f64).ceil() as usize;
        Ok(Self {
            log_min: min_value.log10(),
            bins_per_decade: bins_per_decade as f64,
            hist_bins,
            counts: vec![0; freq_bins * (hist_bins + 2)],
            freq_bins,
            n: 0,
        })
    }

    /// Add one spectrum (one spectrogram column). NaN values (segments rejected for non-finite
    /// input) are not counted; a column of only NaN is ignored.
    pub fn add(&mut self, column: &[f64]) -> Result<(), SpectraError> {
        if column.len() != self.freq_bins {
            return Err(SpectraError::LengthMismatch {
                first: self.freq_bins,
                second: column.len(),
            });
        }
        if column.iter().all(|v| v.is_nan()) {
            return Ok(());
        }
        let stride = self.hist_bins + 2;
        for (k, v) in column.iter().enumerate() {
            if v.is_nan() {
                continue;
            }
            let h = if *v <= 0.0 {
                0
            } else {
                let x = (v.log10() - self.log_min) * self.bins_per_decade;
                if x < 0.0 {
                    0
                } else if x >= self.hist_bins as f64 {
                    self.hist_bins + 1
                } else {
                    1 + x as usize
                }
            };
            self.counts[k * stride + h] += 1;
        }
        self.n += 1;
        Ok(())
    }

    /// Spectra added so far (columns with at least one value).
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The approximate `p`-th percentile per frequency bin.
    pub fn percentile(&self, p: f64) -> Result<Vec<f64>, SpectraError> {
        check_percentile(p)?;
        if self.n == 0 {
            return Err(SpectraError::NotEnoughData { have: 0, need: 1 });
        }
        let stride = self.hist_bins + 2;
        let edge = |h: usize| 10f64.powf(self.log_min + h as f64 / self.bins_per_decade);
        Ok((0..self.freq_bins)
            .map(|k| {
                let counts = &self.counts[k * stride..(k + 1) * stride];
                let total: u64 = counts.iter().sum();
                if total == 0 {
                    return f64::NAN;
                }
                let rank = p / 100.0 * (total - 1) as f64;
                let mut below = 0u64;
                for (h, &c) in counts.iter().enumerate() {
                    if c > 0 && (below + c) as f64 > rank {
                        if h == 0 {
                            return edge(0);
                        }
                        if h == self.hist_bins + 1 {
                            return edge(self.hist_bins);
                        }
                        // Position of the rank inside this bin's c samples, log-linear.
                        let frac = ((rank - below as f64) + 0.5) / c as f64;
                        let lo = (h - 1) as f64;
                        return 10f64.powf(self.log_min + (lo + frac) / self.bins_per_decade);
                    }
                    below += c;
                }
                edge(self.hist_bins)
            })
            .collect())
    }
}
