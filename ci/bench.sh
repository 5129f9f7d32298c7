#!/usr/bin/env bash
# Every benchmark of bpc against its peers, in one command, and one table.
#
#   ci/bench.sh                      the full run (minutes; release builds, real sizes, 5 repeats)
#   ci/bench.sh --quick              small sizes, dev builds, one repeat (< 60 s once built and
#                                    the venv exists): checks that every benchmark still builds,
#                                    runs and agrees with its peer; speed figures mean nothing
#   ci/bench.sh --only BENCH [FILTER]  one benchmark (spectra_peers, servo_step, can_decode,
#                                    mcap_write, closed_loop, plant_throughput, noise, erf,
#                                    vcan_acquire, daqd_cpu), optionally only its
#                                    workloads whose name holds FILTER (this is the command each
#                                    row of the table names)
#   ci/bench.sh --write-docs         the full run, then the table and the machine into BENCHMARKS.md
#   ci/bench.sh --venv-only          only make (or check) the peers' venv (ci/test.sh does it early)
#
# Table columns: workload, bpc (median, min–max, runs), peer (the same), ratio (peer time / bpc
# time, measured in the same run on the same input bytes), whether the results agree (and to
# what), the command for that row. A benchmark prints its rows as `ROW<TAB>...` lines (see
# daq/benches/peer/mod.rs); this script collects them.
#
# The Python peers (ci/bench/peers/*.py) run from a venv in $CARGO_TARGET_DIR/venv-bench (default
# target/), made with pip from ci/bench/requirements.txt (pinned) and reused while that file is
# unchanged. A peer that cannot run fails the run (BPC_BENCH_REQUIRE_PEERS=1), as does any
# disagreement. Knobs: BPC_BENCH_REPEATS (default 5, vcan_acquire 9, 1 with --quick), DAQD_CPU_SECONDS (the
# service's real-time run in daqd_cpu, default 60).
#
# vcan_acquire needs kernel vcan: it runs inside `ci/vcan.sh -- ...` (native vcan, else the
# User-Mode Linux guest), with the C reader (ci/bench/peers/can_reader.c) compiled here by cc -O2.
# Where neither vcan nor a guest can be had it is skipped with a message (ci/vcan.sh
# --allow-no-vcan), except under CI=true, where that fails as the vcan suite does. Knob:
# BPC_VCAN_FRAMES (frames per repeat: 200000, 5000 with --quick).
#
# Not here: nothing of issue 12's list (the ADC acquisition over vcan against a C reader, the
# last one missing, is vcan_acquire).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
target="${CARGO_TARGET_DIR:-$root/target}"
venv="$target/venv-bench"
reqs="$root/ci/bench/requirements.txt"

quick=0
write_docs=0
only=""
filter=""
venv_only=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --quick) quick=1 ;;
        --write-docs) write_docs=1 ;;
        --venv-only) venv_only=1 ;;
        --only)
            only="${2:?--only needs a benchmark name}"
            shift
            if [[ $# -gt 1 && "$2" != --* ]]; then
                filter="$2"
                shift
            fi
            ;;
        -h | --help)
            sed -n '2,/^set -euo/p' "$0" | sed '$d'
            exit 0
            ;;
        *)
            echo "bench.sh: unknown argument $1 (see --help)" >&2
            exit 2
            ;;
    esac
    shift
done

say() { printf 'bench.sh: %s\n' "$*" >&2; }
t_start=$(date +%s)

# --- the peers' venv --------------------------------------------------------------------------
# Only the Python peers need it (spectra_peers, mcap_write): a run of one other benchmark skips it.
no_python=" servo_step can_decode closed_loop plant_throughput noise erf vcan_acquire daqd_cpu "
if [[ $venv_only -eq 0 && -n "$only" && "$no_python" == *" $only "* ]]; then
    :
elif [[ ! -x "$venv/bin/python" ]] || ! cmp -s "$reqs" "$venv/requirements.txt"; then
    say "making the peers' venv in $venv (pip install -r ci/bench/requirements.txt)"
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$reqs"
    cp "$reqs" "$venv/requirements.txt"
fi
export BPC_BENCH_PYTHON="$venv/bin/python"
if [[ $venv_only -eq 1 ]]; then
    say "the peers' venv is ready in $venv"
    exit 0
fi
export BPC_BENCH_REQUIRE_PEERS=1
if [[ $quick -eq 1 ]]; then
    export BPC_BENCH_QUICK=1
fi

# --- what runs ----------------------------------------------------------------------------------
# name package (cargo benchmarks); daqd_cpu is the service run, not a cargo benchmark.
benches=(
    "spectra_peers bpc-daq"
    "servo_step bpc-daq"
    "can_decode bpc-drivers"
    "mcap_write bpc-daqd"
    "closed_loop bpc-harness"
    "vcan_acquire bpc-drivers"
    "plant_throughput bpc-sim"
    "noise bpc-sim"
    "erf bpc-sim"
)
# Timing-only benchmarks with no result to agree on: not worth a dev build in --quick.
full_only=" plant_throughput noise erf "
selected=()
for b in "${benches[@]}"; do
    name="${b%% *}"
    if [[ $quick -eq 1 && "$full_only" == *" $name "* ]]; then
        continue
    fi
    if [[ -z "$only" || "$only" == "$name" ]]; then
        selected+=("$b")
    fi
done
run_daqd_cpu=0
if [[ $quick -eq 0 && (-z "$only" || "$only" == daqd_cpu) ]]; then
    run_daqd_cpu=1
fi
if [[ ${#selected[@]} -eq 0 && $run_daqd_cpu -eq 0 ]]; then
    echo "bench.sh: no benchmark named $only (see --help)" >&2
    exit 2
fi

# Quick runs use the test profile (the dev build CI already has); full runs the bench profile.
if [[ $quick -eq 1 ]]; then
    mode=(test)
else
    mode=(bench)
fi

out_dir="$target/bench"
mkdir -p "$out_dir"
rows="$out_dir/rows.tsv"
versions="$out_dir/versions.tsv"
: >"$rows"
: >"$versions"
load_before="$(cut -d' ' -f1-3 /proc/loadavg)"

# `--workspace` on every call: the same feature unification as `cargo test --workspace` and
# clippy, so the benchmarks reuse that build and no call rebuilds a dependency another way.
if [[ ${#selected[@]} -gt 0 ]]; then
    build_args=()
    for b in "${selected[@]}"; do
        build_args+=(--bench "${b%% *}")
    done
    say "building: cargo ${mode[*]} --workspace --no-run --locked ${build_args[*]}"
    cargo "${mode[@]}" --workspace --no-run --locked --quiet "${build_args[@]}"
fi

failed=()
# vcan_acquire: the benchmark's executable and the C reader run in a vcan guest (ci/vcan.sh).
run_vcan_acquire() {
    local exe reader="$out_dir/can_reader" envs=()
    exe="$(cargo "${mode[@]}" --workspace --no-run --locked --quiet --bench vcan_acquire --message-format=json |
        grep '"reason":"compiler-artifact"' | grep -o '"executable":"[^"]*vcan_acquire[^"]*"' |
        sed 's/^"executable":"//; s/"$//' | tail -n 1)"
    [[ -x "$exe" ]] || { echo "bench.sh: no vcan_acquire executable from cargo"; return 1; }
    cc -O2 -Wall -o "$reader" ci/bench/peers/can_reader.c || return 1
    envs=(BPC_CAN_READER="$reader" BPC_BENCH_REQUIRE_VCAN=1)
    [[ $quick -eq 1 ]] && envs+=(BPC_BENCH_QUICK=1)
    [[ -n "${BPC_BENCH_REPEATS:-}" ]] && envs+=(BPC_BENCH_REPEATS="$BPC_BENCH_REPEATS")
    [[ -n "${BPC_VCAN_FRAMES:-}" ]] && envs+=(BPC_VCAN_FRAMES="$BPC_VCAN_FRAMES")
    ci/vcan.sh --allow-no-vcan -- env "${envs[@]}" "$exe"
}

for b in "${selected[@]}"; do
    name="${b%% *}"
    log="$out_dir/$name.log"
    say "running $name"
    t0=$(date +%s)
    if [[ $name == vcan_acquire ]]; then
        if run_vcan_acquire >"$log" 2>&1; then
            status=ok
            grep -q '^ROW	' "$log" || status="skipped (no vcan here and no guest: see the lines above)"
        else
            status=FAILED
            failed+=("$name")
        fi
        grep -e '^vcan_acquire: ' -e '^vcan\.sh: ' -e '^==> kernel' -e '^bench\.sh: ' "$log" | sed "s/^/  $name: /" >&2 || true
        grep '^ROW	' "$log" | cut -f2- >>"$rows" || true
        say "$name: $status in $(($(date +%s) - t0)) s"
        continue
    fi
    if cargo "${mode[@]}" --workspace --locked --quiet --bench "$name" -- ${filter:+"$filter"} >"$log" 2>&1; then
        status=ok
    else
        status=FAILED
        failed+=("$name")
    fi
    grep -v -e '^ROW	' -e '^VERSION	' "$log" | grep -v -e '^running 0 tests' -e '^test result: ok. 0 passed' -e '^$' | sed "s/^/  $name: /" >&2 || true
    grep '^ROW	' "$log" | cut -f2- >>"$rows" || true
    grep '^VERSION	' "$log" | cut -f2- >>"$versions" || true
    say "$name: $status in $(($(date +%s) - t0)) s"
done

# --- the DAQ service in real time: CPU and drops (ci/soak.sh) -----------------------------------
if [[ $run_daqd_cpu -eq 1 ]]; then
    seconds="${DAQD_CPU_SECONDS:-60}"
    log="$out_dir/daqd_cpu.log"
    say "running daqd_cpu: SOAK_SECONDS=$seconds SOAK_WARMUP_S=10 ci/soak.sh"
    if SOAK_SECONDS="$seconds" SOAK_WARMUP_S=10 ci/soak.sh >"$log" 2>&1; then
        status=ok
    else
        status=FAILED
        failed+=(daqd_cpu)
    fi
    sed "s/^/  daqd_cpu: /" "$log" >&2
    cpu="$(sed -n 's/^ *service CPU (excl. virtual-bench) *\([0-9.]*\) %.*/\1/p' "$log" | tail -n 1)"
    bench_cpu="$(sed -n 's/^ *virtual-bench thread CPU *\([0-9.]*\) %.*/\1/p' "$log" | tail -n 1)"
    drops="$(sed -n 's/^ *gaps \/ missing \/ overflow (status) *\(.*\)$/gaps\/missing\/overflow \1/p' "$log" | tail -n 1)"
    recorder="$(sed -n 's/^ *recorder dropped \/ write errors *\(.*\)$/recorder dropped\/errors \1/p' "$log" | tail -n 1)"
    drops="${drops:-?}, ${recorder:-?}"
    verdict=MISSED
    if [[ -n "$cpu" ]] && awk -v c="$cpu" 'BEGIN { exit !(c <= 5) }'; then verdict=met; fi
    printf '%s\t%s\t%s\t%s\t%s\t%s\n' \
        "DAQ service, 16 ch × 10 kHz → MCAP + metrics, real time, ${seconds} s" \
        "${cpu:-?} % of one core (virtual bench thread excluded: ${bench_cpu:-?} %)" \
        "-" \
        "target ≤ 5 % of one core: $verdict" \
        "zero drops: $([[ $status == ok ]] && echo yes || echo NO) ($drops)" \
        "ci/bench.sh --only daqd_cpu" >>"$rows"
    say "daqd_cpu: $status"
fi

# --- the table ----------------------------------------------------------------------------------
cpu_model="$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1)"
table="$out_dir/table.md"
{
    echo "| workload | bpc | peer | ratio (same run) | results agree | command |"
    echo "|---|---|---|---|---|---|"
    while IFS=$'\t' read -r w bpc peer ratio agree cmd; do
        printf '| %s | %s | %s | %s | %s | `%s` |\n' "$w" "$bpc" "$peer" "$ratio" "$agree" "$cmd"
    done <"$rows"
} >"$table"
machine="$out_dir/machine.md"
{
    echo "- date: $(date -u +%Y-%m-%dT%H:%MZ), commit $(git -C "$root" rev-parse --short HEAD 2>/dev/null || echo '?')$(git -C "$root" diff --quiet 2>/dev/null || echo ' (with uncommitted changes)')"
    echo "- machine: $(nproc) cores, ${cpu_model:-unknown CPU}, $(awk '/MemTotal/ { printf "%.0f GB", $2 / 1e6 }' /proc/meminfo)"
    echo "- load average before / after: $load_before / $(cut -d' ' -f1-3 /proc/loadavg)"
    echo "- mode: $([[ $quick -eq 1 ]] && echo 'quick (small sizes, dev build: agreement only)' || echo "full (bench profile, ${BPC_BENCH_REPEATS:-5} repeats per side)")"
    echo "- rustc: $(rustc --version)"
    printf -- '- peers:'
    sort -u "$versions" | awk -F'\t' '{ printf " %s %s;", $1, $2 }'
    echo
} >"$machine"
echo
cat "$machine"
echo
cat "$table"

if [[ $write_docs -eq 1 && -z "$only" && $quick -eq 0 ]]; then
    python3 - "$root/BENCHMARKS.md" "$machine" "$table" <<'PY'
import sys
path, machine, table = sys.argv[1:4]
text = open(path).read()
for marker, body in (("machine", open(machine).read()), ("table", open(table).read())):
    start, end = f"<!-- bench.sh:{marker} -->", f"<!-- /bench.sh:{marker} -->"
    a, b = text.index(start) + len(start), text.index(end)
    text = text[:a] + "\n" + body + text[b:]
open(path, "w").write(text)
PY
    say "wrote the table and the machine into BENCHMARKS.md"
fi

say "done in $(($(date +%s) - t_start)) s"
if [[ ${#failed[@]} -gt 0 ]]; then
    say "FAILED: ${failed[*]} (see $out_dir/*.log)"
    exit 1
fi
