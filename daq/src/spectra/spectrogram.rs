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

use super::segment::{Periodogram, Segmenter};
use super::units::Units;
use super::welch::{Spectrum, WelchConfig};
use super::{SpectraError, invalid};

/// Per-segment spectra of a stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrogram {
    /// Frequency axis.
    pub frequency_hz: Vec<f64>,
    /// Centre time of each segment, from the first sample (SciPy's `t`).
    pub time_s: Vec<f64>,
    /// `value[segment][bin]`, in [`Spectrogram::units`].
    pub value: Vec<Vec<f64>>,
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

/// One-shot spectrogram of `samples` (as `scipy.signal.spectrogram` with `mode='psd'`).
pub fn spectrogram(samples: &[f64], config: WelchConfig) -> Result<Spectrogram, SpectraError> {
    let mut stream = SpectrogramStream::new(config.clone())?;
    let (mut time_s, mut value) = (Vec::new(), Vec::new());
    stream.push(samples, |t, col| {
        time_s.push(t);
        value.push(col.to_vec());
    });
    if value.is_empty() {
        return Err(SpectraError::NotEnoughData {
            have: samples.len(),
            need: config.segment_len,
        });
    }
    Ok(Spectrogram {
        frequency_hz: config.frequencies_hz(),
        time_s,
        value,
        units: Units::new(&config.signal_unit, config.power_quantity()),
        resolution_hz: config.resolution_hz(),
        enbw_hz: stream.periodogram.enbw_hz(config.sample_rate_hz),
    })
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
    let d = b - a;
    // numpy's _lerp: the form that is exact at the nearer end.
    Ok(if t >= 0.5 {
        b - d * (1.0 - t)
    } else {
        a + d * t
    })
}

impl Spectrogram {
    /// The exact `p`-th percentile spectrum over all segments (e.g. `p = 95`). NaN values
    /// (segments rejected for non-finite input) are left out, as numpy's `nanpercentile` does;
    /// a bin with no value at all gives NaN.
    pub fn percentile(&self, p: f64) -> Result<Spectrum, SpectraError> {
        check_percentile(p)?;
        // Columns are gathered eight bins at a time: one cache line of each segment per pass
        // instead of one per bin (the gather, not the selection, dominated on long records).
        const BLOCK: usize = 8;
        let bins = self.frequency_hz.len();
        let mut columns: Vec<Vec<f64>> = (0..BLOCK)
            .map(|_| Vec::with_capacity(self.value.len()))
            .collect();
        let mut value = Vec::with_capacity(bins);
        for k0 in (0..bins).step_by(BLOCK) {
            let k1 = (k0 + BLOCK).min(bins);
            columns.iter_mut().for_each(Vec::clear);
            for seg in &self.value {
                for (column, v) in columns.iter_mut().zip(&seg[k0..k1]) {
                    if !v.is_nan() {
                        column.push(*v);
                    }
                }
            }
            for column in &mut columns[..k1 - k0] {
                value.push(if column.is_empty() {
                    f64::NAN
                } else {
                    percentile(column, p)?
                });
            }
        }
        Ok(Spectrum {
            frequency_hz: self.frequency_hz.clone(),
            value,
            units: self.units.clone(),
            resolution_hz: self.resolution_hz,
            enbw_hz: self.enbw_hz,
            averages: self.value.len(),
        })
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
