//! Fuzz the GCS reply framer, every reply parser and the request decoders with arbitrary
//! bytes; what parses must survive encode → parse.
//!
//! The body is `bpc_drivers::fuzzing::gcs_reply`, which the stable test `drivers/tests/fuzz_bodies.rs`
//! also runs over the corpus in `drivers/fuzz/corpus/gcs_reply/`. Run: `ci/fuzz.sh` (nightly and
//! cargo-fuzz), or from `drivers/`: `cargo +nightly fuzz run gcs_reply -- -max_total_time=60`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = bpc_drivers::fuzzing::gcs_reply(data);
});
