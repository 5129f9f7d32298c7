//! The optics core: pure functions of the bench geometry, no I/O.
//!
//! - [`abcd`]: ray-transfer matrices and optical elements.
//! - [`beam`]: Gaussian beams (`q` parameter), propagation, Gouy phase.
//! - [`erf`]: table-driven `erf`/`erfc` for the quadrant model's hot path.
//! - [`qpd`]: exact quadrant-photodiode response with the gap.
//! - [`sensing`]: near-/far-field sensing paths, sensing and control matrices.
//! - [`requirements`]: ITF-input → IMC-input transform, low-frequency budget.

pub mod abcd;
pub mod beam;
pub mod erf;
pub mod qpd;
pub mod requirements;
pub mod sensing;
