//! The machinery every FFT-based estimator shares: cutting a stream into overlapping segments with
//! bounded memory, and turning one segment into scaled one-sided periodogram bins.

use std::sync::{Arc, LazyLock, Mutex};

use num_complex::Complex64;
use realfft::{RealFftPlanner, RealToComplex};

use super::{Detrend, Scaling, SpectraError, Window, invalid};

/// Cuts one or more synchronised streams into segments of `len` samples every `step` samples.
///
/// Memory is bounded by `len + chunk` samples per channel: consumed samples are dropped after each
/// push. Segment `k` starts at sample `k·step` of the stream (SciPy's `welch` segmentation).
#[derive(Debug, Clone)]
pub(crate) struct Segmenter {
    len: usize,
    step: usize,
    bufs: Vec<Vec<f64>>,
    /// Samples seen per channel since the start.
    seen: usize,
}

impl Segmenter {
    pub(crate) fn new(channels: usize, len: usize, step: usize) -> Self {
        Self {
            len,
            step,
            bufs: vec![Vec::with_capacity(2 * len); channels],
            seen: 0,
        }
    }

    pub(crate) fn seen(&self) -> usize {
        self.seen
    }

    pub(crate) fn reset(&mut self) {
        self.bufs.iter_mut().for_each(Vec::clear);
        self.seen = 0;
    }

    /// Append one chunk per channel (equal lengths) and call `on_segment` with each completed
    /// segment (one slice per channel).
    pub(crate) fn push(
        &mut self,
        chunks: &[&[f64]],
        mut on_segment: impl FnMut(&[&[f64]]),
    ) -> Result<(), SpectraError> {
        debug_assert_eq!(chunks.len(), self.bufs.len());
        if let Some(first) = chunks.first() {
            if let Some(bad) = chunks.iter().find(|c| c.len() != first.len()) {
                return Err(SpectraError::LengthMismatch {
                    first: first.len(),
                    second: bad.len(),
                });
            }
            self.seen += first.len();
            if self.bufs.iter().all(Vec::is_empty) {
                // Nothing pending: cut the segments straight from the caller's chunks (no copy of
                // a long record) and keep only the unconsumed tail.
                self.segments_of(chunks, first.len(), on_segment);
                return Ok(());
            }
        }
        for (buf, chunk) in self.bufs.iter_mut().zip(chunks) {
            buf.extend_from_slice(chunk);
        }
        let have = self.bufs.first().map_or(0, Vec::len);
        let mut pos = 0;
        let mut views: Vec<&[f64]> = Vec::with_capacity(self.bufs.len());
        while have - pos >= self.len {
            views.clear();
            views.extend(self.bufs.iter().map(|b| &b[pos..pos + self.len]));
            on_segment(&views);
            pos += self.step;
        }
        drop(views);
        // `overlap < len` makes `step <= len`, so `pos <= have` always holds here.
        if pos > 0 {
            self.bufs.iter_mut().for_each(|b| {
                b.drain(..pos);
            });
        }
        Ok(())
    }
}

impl Segmenter {
    /// The segments of `chunks` (each `n` samples, nothing buffered before them), then their
    /// unconsumed tail into the buffers.
    fn segments_of(&mut self, chunks: &[&[f64]], n: usize, mut on_segment: impl FnMut(&[&[f64]])) {
        let mut pos = 0;
        let mut views: Vec<&[f64]> = Vec::with_capacity(chunks.len());
        while n - pos >= self.len {
            views.clear();
            views.extend(chunks.iter().map(|c| &c[pos..pos + self.len]));
            on_segment(&views);
            pos += self.step;
        }
        // `step <= len`, so `pos <= n` here, as in `push`.
        for (buf, chunk) in self.bufs.iter_mut().zip(chunks) {
            buf.extend_from_slice(&chunk[pos..]);
        }
    }
}

/// One planner for the process: a plan (twiddles, the factorisation) is made once per length and
/// shared by every estimator of that length (planning a 100 000-point FFT costs about as much as
/// running it a few times; a bank of channels or a service restarting its estimators pays it
/// once).
static PLANNER: LazyLock<Mutex<RealFftPlanner<f64>>> =
    LazyLock::new(|| Mutex::new(RealFftPlanner::new()));

/// Turns a segment into windowed, scaled one-sided FFT bins.
///
/// The transform is a real-input FFT (`realfft`): it computes only the `n/2 + 1` one-sided bins,
/// about half the work of a complex FFT of the same length. Its bins equal the complex FFT's to
/// rounding (≈ 1e-15 relative of the largest bin).
pub(crate) struct Periodogram {
    fft: Arc<dyn RealToComplex<f64>>,
    window: Vec<f64>,
    detrend: Detrend,
    /// The one-sided bins of the last segment.
    work: Vec<Complex64>,
    scratch: Vec<Complex64>,
    /// The detrended, windowed segment (the FFT's input, overwritten by it).
    real: Vec<f64>,
    /// Σw and Σw² of the window.
    pub(crate) sum_w: f64,
    pub(crate) sum_w2: f64,
}

impl std::fmt::Debug for Periodogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Periodogram")
            .field("len", &self.window.len())
            .field("detrend", &self.detrend)
            .finish()
    }
}

impl Clone for Periodogram {
    fn clone(&self) -> Self {
        Self {
            fft: Arc::clone(&self.fft),
            window: self.window.clone(),
            detrend: self.detrend,
            work: self.work.clone(),
            scratch: self.scratch.clone(),
            real: self.real.clone(),
            sum_w: self.sum_w,
            sum_w2: self.sum_w2,
        }
    }
}

impl Periodogram {
    pub(crate) fn new(len: usize, window: Window, detrend: Detrend) -> Self {
        // A poisoned lock only means another thread panicked while planning; the cache is
        // still a valid map of plans.
        let fft = PLANNER
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .plan_fft_forward(len);
        let w = window.coefficients(len);
        let sum_w = w.iter().sum();
        let sum_w2 = w.iter().map(|v| v * v).sum();
        let scratch = fft.make_scratch_vec();
        Self {
            work: fft.make_output_vec(),
            fft,
            window: w,
            detrend,
            scratch,
            real: vec![0.0; len],
            sum_w,
            sum_w2,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.window.len()
    }

    /// Number of one-sided bins, `n/2 + 1`.
    pub(crate) fn bins(&self) -> usize {
        self.len() / 2 + 1
    }

    /// Detrend, window and transform `segment`; returns the one-sided raw bins (unscaled), or
    /// `None` if the segment holds a non-finite sample (such segments are skipped and counted by
    /// the estimators, so one glitch does not poison an hour-long average).
    pub(crate) fn transform(&mut self, segment: &[f64]) -> Option<&[Complex64]> {
        let finite = |s: &[f64]| s.iter().all(|v| v.is_finite());
        match self.detrend {
            // The common case in two passes: the sum (a non-finite sample makes it non-finite, so
            // only then are the samples checked one by one), then (x − mean)·w straight into the
            // FFT's input.
            Detrend::Constant => {
                let sum = segment.iter().sum::<f64>();
                if !sum.is_finite() && !finite(segment) {
                    return None;
                }
                let mean = sum / segment.len() as f64;
                for ((r, x), w) in self.real.iter_mut().zip(segment).zip(&self.window) {
                    *r = (x - mean) * w;
                }
            }
            _ => {
                if !finite(segment) {
                    return None;
                }
                self.real.copy_from_slice(segment);
                self.detrend.apply(&mut self.real);
                for (r, w) in self.real.iter_mut().zip(&self.window) {
                    *r *= w;
                }
            }
        }
        self.fft
            .process_with_scratch(&mut self.real, &mut self.work, &mut self.scratch)
            .expect("the buffers are made by the plan, so their lengths match it");
        Some(&self.work)
    }

    /// Per-bin factors that turn `conj(X)·Y` into one-sided density or spectrum values
    /// (every bin doubled except DC and, for even lengths, Nyquist).
    pub(crate) fn factors(&self, scaling: Scaling, sample_rate_hz: f64) -> Vec<f64> {
        let base = match scaling {
            Scaling::Density => 1.0 / (sample_rate_hz * self.sum_w2),
            Scaling::Spectrum => 1.0 / (self.sum_w * self.sum_w),
        };
        let n = self.len();
        (0..self.bins())
            .map(|k| {
                let nyquist = n.is_multiple_of(2) && k == n / 2;
                if k == 0 || nyquist { base } else { 2.0 * base }
            })
            .collect()
    }

    /// Equivalent noise bandwidth of the window at `sample_rate_hz`.
    pub(crate) fn enbw_hz(&self, sample_rate_hz: f64) -> f64 {
        sample_rate_hz * self.sum_w2 / (self.sum_w * self.sum_w)
    }
}

/// Validate the segmentation parameters shared by all FFT estimators.
pub(crate) fn check_segmentation(
    sample_rate_hz: f64,
    segment_len: usize,
    overlap: usize,
) -> Result<(), SpectraError> {
    if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
        return Err(invalid(
            "sample_rate_hz",
            sample_rate_hz,
            "a finite positive sample rate",
        ));
    }
    if segment_len < 2 {
        return Err(invalid(
            "segment_len",
            segment_len,
            "at least 2 samples per segment",
        ));
    }
    if overlap >= segment_len {
        return Err(invalid(
            "overlap",
            overlap,
            "fewer overlapping samples than the segment length",
        ));
    }
    Ok(())
}

/// Per-bin averaging of a sequence of real spectra, by mean or by (bias-corrected) median.
///
/// The mean keeps one running sum per bin. The median must keep every segment's value
/// (`segments × bins` f64): SciPy's median is exact, and so is this one.
#[derive(Debug, Clone)]
pub(crate) struct BinAverager {
    median: bool,
    bins: usize,
    sum: Vec<f64>,
    history: Vec<f64>,
    count: usize,
}

impl BinAverager {
    pub(crate) fn new(bins: usize, median: bool) -> Self {
        Self {
            median,
            bins,
            sum: vec![0.0; bins],
            history: Vec::new(),
            count: 0,
        }
    }

    pub(crate) fn count(&self) -> usize {
        self.count
    }

    pub(crate) fn reset(&mut self) {
        self.sum.iter_mut().for_each(|v| *v = 0.0);
        self.history.clear();
        self.count = 0;
    }

    /// Add one segment's values (`bins` of them).
    pub(crate) fn add(&mut self, values: impl Iterator<Item = f64>) {
        if self.median {
            let before = self.history.len();
            self.history.extend(values);
            debug_assert_eq!(self.history.len() - before, self.bins);
        } else {
            for (s, v) in self.sum.iter_mut().zip(values) {
                *s += v;
            }
        }
        self.count += 1;
    }

    /// The average per bin (NaN everywhere if nothing was added).
    pub(crate) fn average(&self) -> Vec<f64> {
        if self.count == 0 {
            return vec![f64::NAN; self.bins];
        }
        if !self.median {
            let n = self.count as f64;
            return self.sum.iter().map(|s| s / n).collect();
        }
        let bias = if self.count > 1 {
            median_bias(self.count)
        } else {
            1.0
        };
        let mut column = vec![0.0; self.count];
        (0..self.bins)
            .map(|k| {
                for (i, c) in column.iter_mut().enumerate() {
                    *c = self.history[i * self.bins + k];
                }
                median_in_place(&mut column) / bias
            })
            .collect()
    }
}

/// Median of `v` as numpy computes it (mean of the two middle values for even lengths). Reorders `v`.
pub(crate) fn median_in_place(v: &mut [f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    v.sort_unstable_by(f64::total_cmp);
    if !n.is_multiple_of(2) {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// SciPy's bias of the median of `n` periodograms relative to their mean (FINDCHIRP, App. B).
pub(crate) fn median_bias(n: usize) -> f64 {
    let m = n.saturating_sub(1) / 2;
    1.0 + (1..=m)
        .map(|i| {
            let ii2 = 2.0 * i as f64;
            1.0 / (ii2 + 1.0) - 1.0 / ii2
        })
        .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segmenter_memory_stays_bounded_on_a_long_stream() {
        let (len, step) = (1000, 500);
        let mut s = Segmenter::new(8, len, step);
        let chunk = vec![0.5; 777];
        let refs: Vec<&[f64]> = (0..8).map(|_| &chunk[..]).collect();
        let mut segments = 0;
        for _ in 0..2000 {
            s.push(&refs, |_| segments += 1).unwrap();
            for b in &s.bufs {
                assert!(b.len() < len + chunk.len(), "buffer grew to {}", b.len());
            }
        }
        assert_eq!(s.seen(), 2000 * 777);
        assert_eq!(segments, (2000 * 777 - len) / step + 1);
    }

    #[test]
    fn median_bias_matches_scipy_values() {
        assert_eq!(median_bias(1), 1.0);
        assert_eq!(median_bias(2), 1.0);
        // 1 + (1/3 − 1/2) for n = 3.
        assert!((median_bias(3) - (1.0 + 1.0 / 3.0 - 0.5)).abs() < 1e-15);
        // Tends to ln 2 for many segments.
        assert!((median_bias(100_001) - std::f64::consts::LN_2).abs() < 1e-5);
    }
}
