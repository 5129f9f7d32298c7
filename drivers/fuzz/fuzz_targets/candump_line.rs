//! Fuzz the candump log-line parser: any bytes, as text, must parse or give a located
//! error, and what parses must format back to a line that parses to the same frame.
//!
//! The body is `bpc_drivers::fuzzing::candump_line`, which the stable test `drivers/tests/fuzz_bodies.rs`
//! also runs over the corpus in `drivers/fuzz/corpus/candump_line/`. Run: `ci/fuzz.sh` (nightly and
//! cargo-fuzz), or from `drivers/`: `cargo +nightly fuzz run candump_line -- -max_total_time=60`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = bpc_drivers::fuzzing::candump_line(data);
});
