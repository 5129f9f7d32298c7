//! Fuzz the DAC decoder: arbitrary frames must decode or fail cleanly, and every decoded
//! setpoint/readback must re-encode to a frame that decodes to the same value.
//!
//! The body is `bpc_drivers::fuzzing::dac_decode`, which the stable test `drivers/tests/fuzz_bodies.rs`
//! also runs over the corpus in `drivers/fuzz/corpus/dac_decode/`. Run: `ci/fuzz.sh` (nightly and
//! cargo-fuzz), or from `drivers/`: `cargo +nightly fuzz run dac_decode -- -max_total_time=60`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = bpc_drivers::fuzzing::dac_decode(data);
});
