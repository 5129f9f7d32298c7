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

step "build the host suite and the vcan suite"
ci/vcan.sh --build-only
cargo test --workspace --locked --no-run

# vcan_commission (the whole commissioning run over vcan0, lockstep: its
# results do not depend on timing) takes most of the vcan suite's time in a
# one-CPU guest; it runs in its own guest beside the host suite, which leaves
# the second core mostly idle. The rest of the vcan suite, which has real-time
# parts, runs after the host suite.
mkdir -p target/ci
commission_log=target/ci/vcan-commission.log
step "vcan_commission in a guest, in the background (log: $commission_log)"
# Its own session, so a failure here stops the whole guest with it. Native
# vcan (no guest) is shared: ci/vcan.sh then makes the two runs take turns.
VCAN_SELECT=vcan_commission setsid ci/vcan.sh --run-built >"$commission_log" 2>&1 &
commission_pid=$!
trap 'kill -- -"$commission_pid" 2>/dev/null || true' EXIT

step "cargo test (host suite)"
cargo test --workspace --locked

step "bpc-daqd: a recording of the service read by the official Python mcap reader"
BPC_DAQD=target/debug/bpc-daqd ci/recording_check.sh --service

step "bpc-daqd: a real Prometheus scrapes the service; promtool; every Grafana panel query"
BPC_DAQD=target/debug/bpc-daqd ci/prometheus_check.sh

step "vcan suite (real kernel SocketCAN: native, or in a User-Mode Linux guest), all but vcan_commission"
VCAN_EXCLUDE=vcan_commission ci/vcan.sh --run-built

step "vcan suite: vcan_commission (the background guest's output)"
commission_rc=0
wait "$commission_pid" || commission_rc=$?
trap - EXIT
cat "$commission_log"
if [[ $commission_rc -ne 0 ]]; then
  echo "vcan_commission failed (exit $commission_rc)" >&2
  exit "$commission_rc"
fi
