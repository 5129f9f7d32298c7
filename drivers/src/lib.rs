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
//! `drivers/fuzz` is a `cargo fuzz` crate, outside the workspace (it needs
//! nightly-only sanitizer flags, which `RUSTC_BOOTSTRAP=1` unlocks on stable).
//! Every decoder has a target, and each calls the same functions the "never
//! panics" property tests use:
//!
//! | target | decoder |
//! |---|---|
//! | `adc_decode` | [`adc::codec::decode`] on frames from [`can::fuzzing::frames_from_bytes`] |
//! | `dac_decode` | [`dac::codec::decode`], likewise |
//! | `gcs_reply` | [`gcs::exercise_reply_parsers`] (framer and every reply parser) |
//! | `shot_reply` | [`shot::exercise_reply_parsers`] |
//! | `candump_line` | [`can::candump::parse_line`] (and the format/parse round trip) |
//!
//! ```text
//! cargo install cargo-fuzz
//! cd drivers/fuzz
//! RUSTC_BOOTSTRAP=1 cargo fuzz run adc_decode -- -max_total_time=30
//! RUSTC_BOOTSTRAP=1 cargo fuzz run gcs_reply -- -max_total_time=30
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
