//! `bpc-drivers`: everything the host needs to talk to the bench hardware, real or
//! virtual, and nothing else (no physics, no MCAP, no Prometheus).
//!
//! - [`device`]: the small device traits (quadrant ADC, tip/tilt piezo, stage).
//! - [`error`]: the shared [`ErrorKind`](error::ErrorKind) every driver error maps to.
//! - [`gcs`]: PI GCS 2.0 piezo controllers (E-727), codec and [`TipTilt`](device::TipTilt) driver.
//! - [`serial`]: serial and TCP byte streams, reconnecting connectors, line splitting.
//! - [`shot`]: Optosigma SHOT stage controllers, codec and [`TranslationStage`](device::TranslationStage) driver.
//! - [`can`]: CAN frames, the in-process bus and SocketCAN; [`selector`]: transport strings;
//!   [`adc`], [`dac`]: our two CAN boards (see `drivers/PROTOCOL.md`); [`stats`]: link counters.
//!
//! # Fuzzing
//!
//! [`fuzzing`] holds the bodies of the fuzz targets as plain functions: `drivers/fuzz` (a
//! `cargo fuzz` crate outside the workspace; it needs nightly-only flags, which
//! `RUSTC_BOOTSTRAP=1` unlocks on stable) runs them under libFuzzer (`ci/fuzz.sh`), and
//! `drivers/tests/fuzz_bodies.rs` runs them on stable in every `cargo test` over the committed
//! seeds (`drivers/fuzz/seeds/`), the regressions (`drivers/fuzz/regressions/`) and seeded
//! random and mutated inputs:
//!
//! | target | decoder |
//! |---|---|
//! | `adc_decode` | [`adc::codec::decode`] on frames from [`can::fuzzing::frames_from_bytes`], then reassembly |
//! | `dac_decode` | [`dac::codec::decode`], likewise; setpoints and readback round-trip |
//! | `gcs_reply` | [`gcs::exercise_reply_parsers`]; replies and requests round-trip |
//! | `shot_reply` | [`shot::exercise_reply_parsers`]; replies and requests round-trip |
//! | `candump_line` | [`can::candump::parse_line`] (and the format/parse round trip) |
//!
//! ```text
//! ci/fuzz.sh --seconds 60            # every target, executions printed
//! ci/fuzz.sh --seconds 600 gcs_reply
//! ```

pub mod adc;
pub mod can;
pub mod dac;
pub mod device;
pub mod error;
pub mod fuzzing;
pub mod gcs;
pub mod selector;
pub mod serial;
pub mod shot;
pub mod stats;
