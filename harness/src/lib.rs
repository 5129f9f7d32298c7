//! `bpc-harness`: what the commissioning crew runs — calibration sequences,
//! acceptance tests, requirement verdicts and reports. The `bpc` binary
//! (`src/main.rs`) is its command line.
//!
//! - [`calibration`]: PSD, piezo and sensing calibrations over the drivers.
//! - [`closed_loop`]: the BPC servo closed over the wire in lockstep.
//! - [`requirements`]: IMC-input requirement curves derived from ITF-input ones.
//! - [`measure`]: acceptance measurements on recorded series (spectra and verdicts).
//! - [`results`]: verdicts written as JUnit XML and JSON.

pub mod calibration;
pub mod closed_loop;
pub mod measure;
pub mod requirements;
pub mod results;
pub mod verdict;
