//! Fuzz the ADC decoder and the stream reassembler: arbitrary frames must decode or
//! fail cleanly, and whatever decodes must go through reassembly and decimated pairing without a
//! panic.
//!
//! The body is `bpc_drivers::fuzzing::adc_decode`, which the stable test `drivers/tests/fuzz_bodies.rs`
//! also runs over the corpus in `drivers/fuzz/corpus/adc_decode/`. Run: `ci/fuzz.sh` (nightly and
//! cargo-fuzz), or from `drivers/`: `cargo +nightly fuzz run adc_decode -- -max_total_time=60`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = bpc_drivers::fuzzing::adc_decode(data);
});
