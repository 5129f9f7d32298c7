#!/usr/bin/env bash
# Check an MCAP recording with the generic Python readers (mcap + mcap-protobuf-support).
#
#   ci/recording_check.sh FILE.mcap EXPECTED.json   check that file against its inspect() JSON
#   ci/recording_check.sh                           first write a synthetic recording with
#                                                   `cargo run --example write_recording`, then check it
#   ci/recording_check.sh --service                 record 3 s of the real service (`bpc-daqd
#                                                   --duration-s 3`, embedded virtual bench), write
#                                                   its `bpc-daqd inspect` JSON, then check the file
#
# --service runs $BPC_DAQD when set; otherwise it builds the debug binary
# (`cargo build -p bpc-daqd`) and runs $CARGO_TARGET_DIR/debug/bpc-daqd (default target/).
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
elif [[ $# -eq 1 && "$1" == "--service" ]]; then
    if [[ -n "${BPC_DAQD:-}" ]]; then
        daqd="$BPC_DAQD"
    else
        (cd "$root" && cargo build --quiet -p bpc-daqd)
        daqd="$target/debug/bpc-daqd"
    fi
    work="$target/recording-check-service"
    rm -rf "$work"
    mkdir -p "$work"
    # A free loopback port: the check must not collide with a service already on 9187.
    RUST_LOG="${RUST_LOG:-warn}" "$daqd" --duration-s 3 --record-dir "$work/recordings" --listen 127.0.0.1:0 \
        --status-every-s 1 >"$work/stdout.txt"
    mapfile -t files < <(sed -n 's/^recorded //p' "$work/stdout.txt")
    if [[ ${#files[@]} -ne 1 ]]; then
        echo "recording_check: expected one \`recorded FILE\` line from $daqd, got ${#files[@]}:" >&2
        cat "$work/stdout.txt" >&2
        exit 1
    fi
    file="${files[0]}"
    expected="$work/expected.json"
    "$daqd" inspect "$file" >"$expected"
    # The service's file must be whole (finished at --duration-s) and hold every board.
    "$venv/bin/python" - "$expected" <<'PY'
import json, sys
e = json.load(open(sys.argv[1]))
problems = []
if not (e["complete"] and e["has_summary"] and e["has_chunk_index"]):
    problems.append(f"not a complete file: complete={e['complete']} summary={e['has_summary']} index={e['has_chunk_index']}")
for source in ("nf", "ff", "psd"):
    if e["sources"].get(source, {}).get("samples", 0) == 0:
        problems.append(f"no samples from {source}")
if e["sources"].get("dac", {}).get("samples", 0) == 0:
    sys.exit("recording_check: no DAC readback in the recording (the servo's setpoints get one each)")
if e["decimated_rows"] == 0:
    problems.append("no decimated rows")
if problems:
    sys.exit("recording_check: " + "; ".join(problems))
PY
elif [[ $# -eq 2 ]]; then
    file="$1"
    expected="$2"
else
    echo "usage: $0 [--service | FILE.mcap EXPECTED.json]" >&2
    exit 2
fi

exec "$venv/bin/python" "$root/ci/recording_check.py" "$file" "$expected"
