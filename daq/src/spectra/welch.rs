//! Welch's averaged modified periodogram as a streaming estimator: push chunks of samples as they
//! arrive; segments are transformed as soon as they are complete, and only the partial segment and
//! the per-bin accumulators are kept (mean averaging: O(bins) memory however long the stream).

use super::cores::each_on_every_core;
use super::segment::{BinAverager, Periodogram, Segmenter, check_segmentation};
use super::units::{Quantity, Units};
use super::{Detrend, SpectraError, Window, invalid};

/// One-sided scaling of a spectrum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scaling {
    /// Power spectral density, `U²/Hz` (SciPy `scaling='density'`).
    #[default]
    Density,
    /// Power spectrum, `U²`: a sine of amplitude `A` on a bin reads `A²/2` (SciPy `'spectrum'`).
    Spectrum,
}

/// How segment periodograms are averaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Average {
    /// Arithmetic mean (O(bins) memory).
    #[default]
    Mean,
    /// Median divided by SciPy's median bias (robust against glitches; keeps every segment's
    /// bins, `segments × bins` f64).
    Median,
}

/// Configuration of a Welch estimate. Defaults follow `scipy.signal.welch`: Hann window, 50 %
/// overlap, constant detrend, density scaling, mean averaging.
#[derive(Debug, Clone, PartialEq)]
pub struct WelchConfig {
    /// Sample rate of the input.
    pub sample_rate_hz: f64,
    /// Samples per segment (= FFT length; no zero padding).
    pub segment_len: usize,
    /// Samples shared by consecutive segments (`< segment_len`).
    pub overlap: usize,
    /// Window applied to each segment.
    pub window: Window,
    /// Detrending applied to each segment before windowing.
    pub detrend: Detrend,
    /// Density or spectrum scaling.
    pub scaling: Scaling,
    /// Mean or median averaging.
    pub average: Average,
    /// Unit of the input samples (for the result's units), e.g. `"V"`.
    pub signal_unit: String,
}

impl WelchConfig {
    /// SciPy's defaults for a segment length: Hann, `overlap = segment_len / 2`, constant
    /// detrend, density, mean, unit `"V"`.
    pub fn new(sample_rate_hz: f64, segment_len: usize) -> Self {
        Self {
            sample_rate_hz,
            segment_len,
            overlap: segment_len / 2,
            window: Window::Hann,
            detrend: Detrend::Constant,
            scaling: Scaling::Density,
            average: Average::Mean,
            signal_unit: "V".to_string(),
        }
    }

    /// Set the overlap in samples.
    pub fn overlap(mut self, overlap: usize) -> Self {
        self.overlap = overlap;
        self
    }
    /// Set the window.
    pub fn window(mut self, window: Window) -> Self {
        self.window = window;
        self
    }
    /// Set the detrending.
    pub fn detrend(mut self, detrend: Detrend) -> Self {
        self.detrend = detrend;
        self
    }
    /// Set the scaling.
    pub fn scaling(mut self, scaling: Scaling) -> Self {
        self.scaling = scaling;
        self
    }
    /// Set the averaging.
    pub fn average(mut self, average: Average) -> Self {
        self.average = average;
        self
    }
    /// Set the unit of the input samples.
    pub fn signal_unit(mut self, unit: impl Into<String>) -> Self {
        self.signal_unit = unit.into();
        self
    }

    pub(crate) fn validate(&self) -> Result<(), SpectraError> {
        check_segmentation(self.sample_rate_hz, self.segment_len, self.overlap)
    }

    pub(crate) fn step(&self) -> usize {
        self.segment_len - self.overlap
    }

    /// Bin spacing, `fs / segment_len`.
    pub fn resolution_hz(&self) -> f64 {
        self.sample_rate_hz / self.segment_len as f64
    }

    pub(crate) fn frequencies_hz(&self) -> Vec<f64> {
        let df = self.resolution_hz();
        (0..self.segment_len / 2 + 1)
            .map(|k| k as f64 * df)
            .collect()
    }

    pub(crate) fn power_quantity(&self) -> Quantity {
        match self.scaling {
            Scaling::Density => Quantity::PowerSpectralDensity,
            Scaling::Spectrum => Quantity::PowerSpectrum,
        }
    }
}

/// A one-sided real spectrum with its frequency axis and metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// Frequency of each value.
    pub frequency_hz: Vec<f64>,
    /// The values, in [`Spectrum::units`].
    pub value: Vec<f64>,
    /// What the values are and their unit.
    pub units: Units,
    /// Bin spacing (frequency resolution) `fs / segment_len`.
    pub resolution_hz: f64,
    /// Equivalent noise bandwidth of the window, `fs·Σw²/(Σw)²`.
    pub enbw_hz: f64,
    /// Number of segments averaged.
    pub averages: usize,
}

impl Spectrum {
    /// The square root of a power quantity: PSD → ASD, power spectrum → amplitude spectrum.
    pub fn sqrt(&self) -> Result<Spectrum, SpectraError> {
        let quantity = match self.units.quantity {
            Quantity::PowerSpectralDensity => Quantity::AmplitudeSpectralDensity,
            Quantity::PowerSpectrum => Quantity::AmplitudeSpectrum,
            _ => {
                return Err(SpectraError::WrongQuantity(
                    "sqrt needs a power spectral density or a power spectrum",
                ));
            }
        };
        Ok(Spectrum {
            value: self.value.iter().map(|v| v.sqrt()).collect(),
            units: self.units.with_quantity(quantity),
            ..self.clone()
        })
    }
}

/// Streaming Welch estimator of one channel.
#[derive(Debug, Clone)]
pub struct Welch {
    config: WelchConfig,
    segmenter: Segmenter,
    periodogram: Periodogram,
    /// Per-bin scaling (density/spectrum, one-sided doubling).
    factors: Vec<f64>,
    averager: BinAverager,
    rejected: usize,
}

impl Welch {
    /// A new estimator; fails on an invalid configuration.
    pub fn new(config: WelchConfig) -> Result<Self, SpectraError> {
        config.validate()?;
        let periodogram = Periodogram::new(config.segment_len, config.window, config.detrend);
        let factors = periodogram.factors(config.scaling, config.sample_rate_hz);
        Ok(Self {
            factors,
            segmenter: Segmenter::new(1, config.segment_len, config.step()),
            rejected: 0,
            averager: BinAverager::new(periodogram.bins(), config.average == Average::Median),
            periodogram,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &WelchConfig {
        &self.config
    }

    /// Feed samples; any number, in any chunking (the result does not depend on it). Segments
    /// that contain a non-finite sample are skipped and counted ([`Welch::rejected_segments`]).
    pub fn push(&mut self, samples: &[f64]) {
        let Self {
            segmenter,
            periodogram,
            factors,
            averager,
            rejected,
            ..
        } = self;
        // A single channel cannot have mismatched lengths.
        let _ = segmenter.push(&[samples], |seg| match periodogram.transform(seg[0]) {
            Some(bins) => averager.add(
                bins.iter()
                    .zip(factors.iter())
                    .map(|(z, f)| z.norm_sqr() * f),
            ),
            None => *rejected += 1,
        });
    }

    /// Segments skipped because they held a non-finite sample.
    pub fn rejected_segments(&self) -> usize {
        self.rejected
    }

    /// Segments averaged so far.
    pub fn averages(&self) -> usize {
        self.averager.count()
    }

    /// Forget all data, keep the configuration.
    pub fn reset(&mut self) {
        self.rejected = 0;
        self.segmenter.reset();
        self.averager.reset();
    }

    /// The PSD (or power spectrum) of everything pushed so far.
    pub fn psd(&self) -> Result<Spectrum, SpectraError> {
        if self.averager.count() == 0 && self.rejected > 0 {
            return Err(SpectraError::AllSegmentsRejected {
                rejected: self.rejected,
            });
        }
        if self.averager.count() == 0 {
            return Err(SpectraError::NotEnoughData {
                have: self.segmenter.seen(),
                need: self.config.segment_len,
            });
        }
        Ok(Spectrum {
            frequency_hz: self.config.frequencies_hz(),
            value: self.averager.average(),
            units: Units::new(&self.config.signal_unit, self.config.power_quantity()),
            resolution_hz: self.config.resolution_hz(),
            enbw_hz: self.periodogram.enbw_hz(self.config.sample_rate_hz),
            averages: self.averager.count(),
        })
    }

    /// The ASD (or amplitude spectrum) of everything pushed so far.
    pub fn asd(&self) -> Result<Spectrum, SpectraError> {
        self.psd()?.sqrt()
    }
}

/// One-shot Welch PSD of `samples` (as `scipy.signal.welch`). A long record's segments are shared
/// between two threads where the machine has two cores; the result is the one-thread result bit
/// for bit.
pub fn welch(samples: &[f64], config: WelchConfig) -> Result<Spectrum, SpectraError> {
    welch_with(samples, config, true)
}

/// [`welch`], its segments shared between two threads where `split` and the record is long.
fn welch_with(samples: &[f64], config: WelchConfig, split: bool) -> Result<Spectrum, SpectraError> {
    if samples.iter().any(|v| !v.is_finite()) {
        let at = samples.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(invalid(
            "samples",
            format!("non-finite value at index {at}"),
            "finite samples only; cut or interpolate the bad stretch first",
        ));
    }
    let mut w = Welch::new(config)?;
    w.push_record(samples, split);
    w.psd()
}

/// Segments a record must have before [`welch`] shares them between two threads: below this a
/// thread costs more than it saves.
const SPLIT_MIN_SEGMENTS: usize = 16;
/// Samples a record must have (segments × length) before [`welch`] shares them.
const SPLIT_MIN_WORK: usize = 1 << 20;
/// Segment pairs the two threads exchange at a time.
const SPLIT_BATCH: usize = 8;

impl Welch {
    /// Push a whole record into a fresh estimator. With `split`, two or more cores and a long
    /// record, the odd segments are transformed on a second thread while this one transforms the
    /// even ones, and every segment is added in its order: the result is [`Welch::push`]'s bit
    /// for bit (the same operations on the same values in the same order), in about half the time.
    fn push_record(&mut self, x: &[f64], split: bool) {
        let (len, step) = (self.config.segment_len, self.config.step());
        let segments = if x.len() >= len {
            (x.len() - len) / step + 1
        } else {
            0
        };
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        if !split
            || cores < 2
            || self.segmenter.seen() != 0
            || segments < SPLIT_MIN_SEGMENTS
            || segments * len < SPLIT_MIN_WORK
        {
            self.push(x);
            return;
        }
        let segment = |i: usize| &x[i * step..i * step + len];
        let bins = self.periodogram.bins();
        let Self {
            periodogram,
            factors,
            averager,
            rejected,
            ..
        } = self;
        let factors: &[f64] = factors;
        // One segment's scaled power per bin (None: rejected), in a buffer from `spare`.
        let values = |p: &mut Periodogram, i: usize, spare: &mut Vec<Vec<f64>>| {
            p.transform(segment(i)).map(|z| {
                let mut v = spare.pop().unwrap_or_else(|| Vec::with_capacity(bins));
                v.clear();
                v.extend(z.iter().zip(factors).map(|(z, f)| z.norm_sqr() * f));
                v
            })
        };
        // Segment pairs (2k, 2k + 1), exchanged a batch at a time (a thread's wake-up costs
        // about what one transform does); the second thread may be one batch ahead, and the
        // buffers of a batch come back to it once added.
        let pairs = segments.div_ceil(2);
        let batch_of = |b: usize| b * SPLIT_BATCH..((b + 1) * SPLIT_BATCH).min(pairs);
        let batches = pairs.div_ceil(SPLIT_BATCH);
        let (to_first, from_second) = std::sync::mpsc::sync_channel::<Vec<Option<Vec<f64>>>>(1);
        let (back, returned) = std::sync::mpsc::channel::<Vec<Vec<f64>>>();
        let mut second = periodogram.clone();
        std::thread::scope(|scope| {
            scope.spawn(move || {
                let mut spare = Vec::new();
                for b in 0..batches {
                    while let Ok(old) = returned.try_recv() {
                        spare.extend(old);
                    }
                    let odd = batch_of(b)
                        .map(|k| 2 * k + 1)
                        .filter(|&i| i < segments)
                        .map(|i| values(&mut second, i, &mut spare))
                        .collect();
                    if to_first.send(odd).is_err() {
                        return;
                    }
                }
            });
            let mut spare = Vec::new();
            let mut add = |v: Option<Vec<f64>>, spare: &mut Vec<Vec<f64>>| match v {
                Some(v) => {
                    averager.add(v.iter().copied());
                    spare.push(v);
                }
                None => *rejected += 1,
            };
            for b in 0..batches {
                let even: Vec<_> = batch_of(b)
                    .map(|k| values(periodogram, 2 * k, &mut spare))
                    .collect();
                // Err: the second thread panicked; the scope resumes its panic.
                let Ok(odd) = from_second.recv() else {
                    return;
                };
                let mut theirs = Vec::with_capacity(odd.len());
                let mut odd = odd.into_iter();
                for v in even {
                    add(v, &mut spare);
                    if let Some(w) = odd.next() {
                        add(w, &mut theirs);
                    }
                }
                let _ = back.send(theirs);
            }
        });
        // The segments are done; the segmenter counts the samples and keeps the tail, as `push`
        // would have left it.
        let _ = self.segmenter.push(&[x], |_| {});
    }
}

/// One-shot Welch ASD (or amplitude spectrum) of `samples`: the square root of [`welch`].
pub fn welch_asd(samples: &[f64], config: WelchConfig) -> Result<Spectrum, SpectraError> {
    welch(samples, config)?.sqrt()
}

/// [`welch`] of several channels, each `(samples, config)`, one channel at a time per thread on
/// up to `std::thread::available_parallelism()` threads. The results are those of calling
/// [`welch`] on each channel in turn (bit for bit), one per channel in the order of `channels`;
/// a channel's error stays at its place.
pub fn welch_spectra(channels: &[(&[f64], WelchConfig)]) -> Vec<Result<Spectrum, SpectraError>> {
    // One channel may share its segments between cores; several have the cores already.
    let split = channels.len() == 1;
    each_on_every_core(channels, |(x, config)| welch_with(x, config.clone(), split))
}
