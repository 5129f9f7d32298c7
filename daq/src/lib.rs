//! `bpc-daq`: the numerical heart of the BPC DAQ — spectra that every acceptance test is judged by,
//! the digital filters, and the servo built from them.
//!
//! - [`spectra`]: windows, detrending, streaming Welch PSD/ASD, cross-spectra, transfer functions,
//!   coherence, spectrograms and percentile spectra, cumulative and band-limited RMS, and LPSD.
//! - [`filter`]: continuous zpk designs, bilinear transform, second-order sections, biquad cascades,
//!   integrators, gain ramps and glitch-free filter switching.
//! - [`lockin`]: amplitude and phase of a known line in several channels at once.
//! - [`requirements`]: requirement curves as data (CSV with a metadata header), log-log
//!   interpolation, and the worst measured/allowed ratio of a spectrum.
//! - [`servo`]: the BPC loop (normalised quadrant signals, control matrix, filter modules,
//!   driving matrix, rails and slew limits, trips and states, excitations and test points), the
//!   default correctors as data and the loop model they are designed on.

pub mod filter;
pub mod lockin;
pub mod requirements;
pub mod servo;
pub mod spectra;
