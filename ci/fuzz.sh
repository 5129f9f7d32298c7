#!/usr/bin/env bash
# Fuzz every decoder of bpc-drivers with cargo-fuzz (libFuzzer) for a given time per target, and
# print the executions each target got.
#
#   ci/fuzz.sh [--seconds N] [--min-execs N] [--allow-missing] [TARGET...]
#
# TARGET: adc_decode dac_decode gcs_reply shot_reply candump_line (default: all five).
# --seconds N      wall time per target (default 60, or $FUZZ_SECONDS)
# --min-execs N    the goal per target (default 1000000): fewer is reported and exits 3
# --allow-missing  without cargo-fuzz or a toolchain that takes -Z flags, say so and exit 0
#                  (otherwise that is exit 2)
# --sanitizer S    none (default) or address: the workspace forbids `unsafe`, so AddressSanitizer
#                  finds nothing a panic would not, and its allocator makes the allocation-heavy
#                  text parsers ~10x slower; debug assertions (overflow checks) stay on either way
#
# The bodies are `bpc_drivers::fuzzing::<target>`, which `drivers/tests/fuzz_bodies.rs` also runs
# on stable in every `cargo test`. Each run starts from the committed seeds
# (drivers/fuzz/seeds/<target>/) and regressions (drivers/fuzz/regressions/<target>/); what it
# learns goes to a corpus under $CARGO_TARGET_DIR/fuzz-corpus/<target>/ (kept between runs, never
# committed). A crash is saved by libFuzzer under drivers/fuzz/artifacts/<target>/: fix it, then
# copy the input into drivers/fuzz/regressions/<target>/ so the stable test keeps it fixed.
#
# Toolchain: nightly when rustup has it, else the default toolchain with RUSTC_BOOTSTRAP=1
# (cargo-fuzz passes -Z flags). cargo-fuzz: `cargo install cargo-fuzz`.
# Exit: 0 clean (and every target at its goal), 1 a crash or a build failure, 2 no fuzzer,
# 3 clean but a target below --min-execs.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
seconds="${FUZZ_SECONDS:-60}"
min_execs=1000000
allow_missing=0
sanitizer=none
targets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --seconds) seconds="$2"; shift 2 ;;
        --min-execs) min_execs="$2"; shift 2 ;;
        --allow-missing) allow_missing=1; shift ;;
        --sanitizer) sanitizer="$2"; shift 2 ;;
        -h|--help) sed -n '2,24p' "$0"; exit 0 ;;
        -*) echo "fuzz.sh: unknown option $1" >&2; exit 2 ;;
        *) targets+=("$1"); shift ;;
    esac
done
if [[ ${#targets[@]} -eq 0 ]]; then
    targets=(adc_decode dac_decode gcs_reply shot_reply candump_line)
fi

missing() {
    if [[ $allow_missing -eq 1 ]]; then
        echo "fuzz.sh: SKIPPED: $1 (--allow-missing)"
        exit 0
    fi
    echo "fuzz.sh: $1; install it, or pass --allow-missing to skip" >&2
    exit 2
}

toolchain=()
if command -v rustup >/dev/null && rustup toolchain list | grep -q '^nightly'; then
    toolchain=(+nightly)
    what="nightly ($(rustup run nightly rustc --version))"
else
    export RUSTC_BOOTSTRAP=1
    what="$(rustc --version) with RUSTC_BOOTSTRAP=1"
fi
cargo "${toolchain[@]}" fuzz --version >/dev/null 2>&1 || missing "cargo-fuzz is not installed (cargo install cargo-fuzz)"

cd "$root/drivers/fuzz"
# Its own target directory: sanitizer builds share nothing with the workspace's.
export CARGO_TARGET_DIR="$target/fuzz"
echo "fuzz.sh: cargo-fuzz $(cargo "${toolchain[@]}" fuzz --version | awk '{print $2}') on $what, sanitizer $sanitizer, ${seconds} s per target"
# Input size caps: a SHOT line is at most 256 bytes and a GCS reply a few lines, so 512 bytes
# hold several whole exchanges; a CAN record is at most 70 bytes, so 1024 hold a dozen frames.
# (libFuzzer's default grows to 4096, which only makes every execution longer.)
declare -A max_len=([adc_decode]=1024 [dac_decode]=1024 [gcs_reply]=512 [shot_reply]=512
    [candump_line]=512)
status=0
declare -A execs result
for t in "${targets[@]}"; do
    corpus="$target/fuzz-corpus/$t"
    mkdir -p "$corpus"
    dirs=("$corpus" "seeds/$t")
    [[ -d "regressions/$t" ]] && dirs+=("regressions/$t")
    log="$target/fuzz-$t.log"
    echo "==> $t (log: $log)"
    set +e
    cargo "${toolchain[@]}" fuzz run --sanitizer "$sanitizer" "$t" "${dirs[@]}" -- \
        -max_total_time="$seconds" -max_len="${max_len[$t]}" -print_final_stats=1 \
        -rss_limit_mb=2048 >"$log" 2>&1
    rc=$?
    set -e
    n="$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)"
    execs[$t]="${n:-0}"
    if [[ $rc -ne 0 ]]; then
        result[$t]="FAILED (exit $rc)"
        status=1
        grep -E 'panicked|ERROR: |SUMMARY|Test unit written|error(\[|:)' "$log" | head -n 20 >&2 || tail -n 30 "$log" >&2
    elif [[ "${execs[$t]}" -lt "$min_execs" ]]; then
        result[$t]="clean, below the goal of $min_execs"
        [[ $status -eq 0 ]] && status=3
    else
        result[$t]="clean"
    fi
done
printf '\n%-14s %14s  %s\n' target executions result
for t in "${targets[@]}"; do
    printf '%-14s %14s  %s\n' "$t" "${execs[$t]}" "${result[$t]}"
done
exit $status
