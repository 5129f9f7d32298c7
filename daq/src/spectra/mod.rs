//! Spectral estimation for the BPC bench: the numbers every acceptance test is judged by.
//!
//! All estimators follow SciPy's conventions (one-sided spectra, doubling of every bin except DC
//! and Nyquist, `density` = V²/Hz and `spectrum` = V² scaling) so that results can be compared
//! against `scipy.signal` on stored reference data (`fixtures/scipy/`).
//!
//! - [`window`]: window functions (periodic, as SciPy's `get_window`) and their bandwidths;
//! - [`detrend`]: per-segment detrending;
//! - [`welch`](mod@welch): the streaming Welch PSD/ASD estimator, its one-shot form, and several
//!   channels on every core;
//! - [`cross`]: cross-spectral density, H1 transfer function and coherence;
//! - [`spectrogram`]: per-segment spectra and percentile ("95 %") spectra;
//! - [`rms`]: cumulative RMS and band-limited RMS (from a PSD and on a stream);
//! - [`lpsd`]: logarithmic-frequency PSD after Tröbs & Heinzel (2006);
//! - [`units`]: the unit and bandwidth metadata every result carries.

pub mod cross;
pub mod detrend;
pub mod lpsd;
pub mod rms;
pub mod spectrogram;
pub mod units;
pub mod welch;
pub mod window;

mod cores;
mod segment;

pub use detrend::Detrend;
pub use units::{Quantity, Units};
pub use welch::{Average, Scaling, Spectrum, Welch, WelchConfig, welch, welch_spectra};
pub use window::Window;

/// Why a spectral estimate could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpectraError {
    /// A configuration value is out of its valid range.
    #[error("invalid spectral parameter `{name}` = {value}: {hint}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Its value, as given.
        value: String,
        /// What a valid value looks like.
        hint: &'static str,
    },
    /// Not one full segment has been seen yet, so there is nothing to average.
    #[error(
        "not enough data for a spectrum: {have} samples seen, a segment needs {need}; push more samples or use a shorter segment"
    )]
    NotEnoughData {
        /// Samples seen so far.
        have: usize,
        /// Samples one segment needs.
        need: usize,
    },
    /// Every complete segment held a non-finite sample, so nothing could be averaged.
    #[error(
        "all {rejected} segments held non-finite samples (NaN/∞); check the acquisition for dropouts"
    )]
    AllSegmentsRejected {
        /// Segments rejected.
        rejected: usize,
    },
    /// Two channels that must advance together were given different lengths.
    #[error(
        "channel lengths differ: {first} vs {second} samples; push the same number of samples to every channel"
    )]
    LengthMismatch {
        /// Length of the first channel's chunk.
        first: usize,
        /// Length of the second channel's chunk.
        second: usize,
    },
    /// The operation needs a spectrum with another scaling or quantity.
    #[error("wrong kind of spectrum: {0}")]
    WrongQuantity(&'static str),
}

pub(crate) fn invalid(
    name: &'static str,
    value: impl ToString,
    hint: &'static str,
) -> SpectraError {
    SpectraError::InvalidParameter {
        name,
        value: value.to_string(),
        hint,
    }
}
