//! `bpc-harness`: what the commissioning crew runs — calibration sequences,
//! acceptance tests, requirement verdicts and reports. The `bpc` binary
//! (`src/main.rs`) is its command line.
//!
//! - [`calibration`]: PSD, piezo and sensing calibrations over the drivers
//!   (the 4×4 sensing matrix, actuator responses and hysteresis among them).
//! - [`closed_loop`]: the BPC servo closed over the wire in lockstep.
//! - [`measure`]: the loop's transfer function and the acceptance measurements.
//! - [`verdict`], [`results`]: verdicts against limits declared as data; JUnit and JSON.
//! - [`report`]: the report of a run (HTML, Markdown, plots).
//! - [`requirements`]: IMC-input requirement curves derived from ITF-input ones.
//! - [`commission`], [`procedure`], [`rig`], [`run_dir`]: the commissioning run's
//!   steps, its procedure files, the devices it drives, the directory it writes.
//! - [`calibration_diff`]: comparing two calibrations with their uncertainties.

pub mod calibration;
pub mod calibration_diff;
pub mod closed_loop;
pub mod commission;
pub mod measure;
pub mod procedure;
pub mod report;
pub mod requirements;
pub mod results;
pub mod rig;
pub mod run_dir;
pub mod verdict;
