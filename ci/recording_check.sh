#!/usr/bin/env bash
# Check an MCAP recording with the generic Python readers (mcap + mcap-protobuf-support).
#
#   ci/recording_check.sh FILE.mcap EXPECTED.json   check that file against its inspect() JSON
#   ci/recording_check.sh                           first write a synthetic recording with
#                                                   `cargo run --example write_recording`, then check it
#
# The venv lives in target/venv-recording and is reused when it already has the packages.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
venv="$target/venv-recording"

if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c 'import mcap, mcap_protobuf, google.protobuf' 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check mcap mcap-protobuf-support protobuf
fi

if [[ $# -eq 0 ]]; then
    out="$target/recording-check"
    read -r file expected < <(cd "$root" && cargo run --quiet -p bpc-daqd --example write_recording -- "$out" | tail -n 1)
elif [[ $# -eq 2 ]]; then
    file="$1"
    expected="$2"
else
    echo "usage: $0 [FILE.mcap EXPECTED.json]" >&2
    exit 2
fi

exec "$venv/bin/python" "$root/ci/recording_check.py" "$file" "$expected"
