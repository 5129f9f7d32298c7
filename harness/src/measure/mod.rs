//! Measurements of the running loop over the wire, as a commissioning crew makes
//! them: the servo runs in lockstep with the bench ([`crate::closed_loop`]), a
//! measurement injects through the servo's excitation points and reads its test
//! points, and the result is compared with the loop model and judged by
//! [`crate::verdict`] limits carried as data.
//!
//! - [`loop_tf`]: the open-loop transfer function per DOF (swept sine, noise
//!   injection, or with the loop broken), its margins and the model agreement.
//! - [`acceptance`]: pure functions on recorded time series (no I/O): the
//!   low-frequency accuracy, the detection-band 95 % spectra against the
//!   requirement curves, the sensing noise; each returns its spectra for
//!   plotting and its verdicts.

pub mod acceptance;
pub mod loop_tf;
