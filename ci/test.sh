#!/usr/bin/env bash
# The whole test suite: formatting, lints, and every test of the workspace.
# This is the README's test command and what `.ci/run` calls. It does all
# set-up itself on a fresh Debian machine that has the Rust toolchain.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy (all targets, warnings are errors)"
cargo clippy --workspace --all-targets --locked -- -D warnings
# The vcan suite's test targets are behind the `vcan` feature; lint them too.
cargo clippy -p bpc-drivers -p bpc-harness -p bpc-daqd --features vcan --all-targets --locked -- -D warnings

step "cargo doc (broken or ambiguous doc links are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked --quiet

step "Debian tools the tests call (xmllint validates the JUnit results)"
if ! command -v xmllint >/dev/null; then
  if [[ $(id -u) -eq 0 ]]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libxml2-utils >/dev/null
  else
    echo "xmllint missing: sudo apt-get install libxml2-utils (the JUnit schema test needs it)" >&2
  fi
fi

step "cargo test (host suite)"
cargo test --workspace --locked

step "benchmarks, quick: every benchmark builds, runs and agrees with its peers (speed not judged)"
ci/bench.sh --quick

step "bpc-daqd: a recording of the service read by the official Python mcap reader"
BPC_DAQD=target/debug/bpc-daqd ci/recording_check.sh --service

step "bpc-daqd: a real Prometheus scrapes the service; promtool; every Grafana panel query"
BPC_DAQD=target/debug/bpc-daqd ci/prometheus_check.sh

step "vcan suite (real kernel SocketCAN: native, or in a User-Mode Linux guest)"
ci/vcan.sh
