#!/usr/bin/env bash
# Soak run of bpc-daqd (not part of the test suite; run by hand, see
# daq/SOAK.md for a measured result).
#
#   ci/soak.sh                     # 10 minutes
#   SOAK_SECONDS=120 ci/soak.sh    # shorter
#
# Runs the release build of the service against the embedded virtual bench in
# real time with the default configuration (no --config: NF, FF and PSD at
# 10 kHz and the DAC readback after every servo setpoint, 16 channels in all;
# the servo closes the loop), recording into a temporary directory. Every
# SOAK_SAMPLE_S seconds it samples the process: RSS (/proc/PID/status VmRSS),
# CPU time per thread (/proc/PID/task/*/stat; the virtual bench runs in its own
# thread `virtual-bench`, so the service's share is the process's total less
# that thread's), and /status (gaps, missing and overflowed samples, recorder
# drops and write errors). At the end it prints a table and exits non-zero if
# anything was dropped or the RSS grew more than SOAK_RSS_GROWTH_KIB between
# the first and the last sample after the warm-up.
#
# Knobs (environment):
#   SOAK_SECONDS        run length, s (default 600)
#   SOAK_SAMPLE_S       sampling period, s (default 5)
#   SOAK_WARMUP_S       samples before this are not used for the RSS and CPU figures (default 30)
#   SOAK_RSS_GROWTH_KIB allowed RSS growth after the warm-up, KiB (default 4096)
#   SOAK_CPU_TARGET_PCT service CPU target, % of one core (default 5; reported, not enforced)
#   SOAK_PORT           HTTP port (default: a free one)
#   SOAK_KEEP           1: keep the recording directory
#   CARGO_TARGET_DIR    where the release build goes (default target/)
set -uo pipefail

SELF="$(readlink -f "${BASH_SOURCE[0]}")"
REPO="$(dirname "$(dirname "$SELF")")"
SECONDS_WANTED="${SOAK_SECONDS:-600}"
SAMPLE_S="${SOAK_SAMPLE_S:-5}"
WARMUP_S="${SOAK_WARMUP_S:-30}"
RSS_GROWTH_KIB="${SOAK_RSS_GROWTH_KIB:-4096}"
CPU_TARGET="${SOAK_CPU_TARGET_PCT:-5}"

say() { printf 'soak.sh: %s\n' "$*" >&2; }
die() { say "error: $*"; exit 2; }

for tool in cargo curl jq awk; do
  command -v "$tool" >/dev/null || die "$tool is needed"
done
[ "$WARMUP_S" -lt "$SECONDS_WANTED" ] || die "SOAK_WARMUP_S ($WARMUP_S) must be shorter than SOAK_SECONDS ($SECONDS_WANTED)"

free_port() {
  if command -v python3 >/dev/null; then
    python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'
  else
    echo 19187
  fi
}
PORT="${SOAK_PORT:-$(free_port)}"

say "building: cargo build --release --locked -p bpc-daqd"
(cd "$REPO" && cargo build --release --locked -p bpc-daqd) || die "the release build failed"
BIN="${CARGO_TARGET_DIR:-$REPO/target}/release/bpc-daqd"
[ -x "$BIN" ] || die "no $BIN after the build"

WORK="$(mktemp -d "${TMPDIR:-/tmp}/bpc-soak.XXXXXX")" || die "mktemp failed"
REC="$WORK/recordings"
LOG="$WORK/daqd.log"
SAMPLES="$WORK/samples.tsv"
mkdir -p "$REC"
CMD=("$BIN" --listen "127.0.0.1:$PORT" --record-dir "$REC" --duration-s "$SECONDS_WANTED" --status-every-s 60)
REPRO="SOAK_SECONDS=$SECONDS_WANTED SOAK_SAMPLE_S=$SAMPLE_S ci/soak.sh   # runs: bpc-daqd --listen 127.0.0.1:PORT --record-dir DIR --duration-s $SECONDS_WANTED"

say "running for ${SECONDS_WANTED}s: ${CMD[*]}"
"${CMD[@]}" >"$LOG" 2>&1 &
PID=$!
cleanup() {
  kill "$PID" 2>/dev/null
  if [ "${SOAK_KEEP:-0}" = 1 ]; then say "kept $WORK"; else rm -rf "$WORK"; fi
}
trap cleanup EXIT

# Waits for the service's announcement (it binds HTTP last).
for _ in $(seq 1 300); do
  grep -q "listening on http://" "$LOG" 2>/dev/null && break
  kill -0 "$PID" 2>/dev/null || { cat "$LOG" >&2; die "bpc-daqd exited during start-up"; }
  sleep 0.1
done
grep -q "listening on http://" "$LOG" || { cat "$LOG" >&2; die "bpc-daqd did not announce itself within 30 s"; }

TCK="$(getconf CLK_TCK)"
START_NS="$(date +%s%N)"

# One sample: t_s rss_kib total_ticks bench_ticks threads gaps missing overflow dropped write_errors bytes
sample() {
  local now rss total bench threads st status
  now="$(date +%s%N)"
  rss="$(awk '/^VmRSS:/ { print $2 }' "/proc/$PID/status" 2>/dev/null)" || return 1
  [ -n "$rss" ] || return 1
  # utime + stime of the process (live and exited threads) and of the bench thread.
  st="$(sed 's/^.*) //' "/proc/$PID/stat" 2>/dev/null)" || return 1
  total="$(awk '{ print $12 + $13 }' <<<"$st")"
  bench=0
  threads=0
  local f line comm
  for f in /proc/"$PID"/task/*/stat; do
    line="$(cat "$f" 2>/dev/null)" || continue
    threads=$((threads + 1))
    comm="${line#*(}"
    comm="${comm%%)*}"
    if [ "$comm" = virtual-bench ]; then
      bench="$(awk '{ print $12 + $13 }' <<<"$(sed 's/^.*) //' <<<"$line")")"
    fi
  done
  status="$(curl -fsS --max-time 2 "http://127.0.0.1:$PORT/status" 2>/dev/null)" || status=""
  local counts="- - - - - -"
  if [ -n "$status" ]; then
    counts="$(jq -r '.snapshot as $s | [
        ([$s.devices[].gaps_total] | add),
        ([$s.devices[].missing_samples_total] | add),
        ([$s.devices[].overflow_samples_total] | add),
        $s.recorder.dropped_total,
        $s.recorder.write_errors_total,
        $s.recorder.bytes_written_total ] | @tsv' <<<"$status" | tr '\t' ' ')"
    printf '%s\n' "$status" >"$WORK/last-status.json"
  fi
  printf '%s %s %s %s %s %s\n' "$(((now - START_NS) / 1000000))" "$rss" "$total" "$bench" "$threads" "$counts" >>"$SAMPLES"
}

: >"$SAMPLES"
next=0
while kill -0 "$PID" 2>/dev/null; do
  sample || break
  next=$((next + SAMPLE_S))
  # Sleep to the next sampling instant (this is pacing, not waiting for an event).
  wait_s="$(awk -v n="$next" -v s="$START_NS" -v now="$(date +%s%N)" 'BEGIN { d = n - (now - s) / 1e9; print (d > 0 ? d : 0) }')"
  sleep "$wait_s"
done
wait "$PID"
RC=$?
END_NS="$(date +%s%N)"
[ "$RC" -eq 0 ] || { tail -n 40 "$LOG" >&2; say "bpc-daqd exited $RC"; }

LOADAVG="$(cut -d' ' -f1-3 /proc/loadavg)"
NSAMPLES="$(wc -l <"$SAMPLES")"
[ "$NSAMPLES" -ge 3 ] || { cat "$LOG" >&2; die "only $NSAMPLES samples taken"; }

# The last /status scrape, and the service's own final status line.
FINAL_LINE="$(grep '^t=' "$LOG" | tail -n 1)"
FINAL_FROM_LINE="$(awk '{
    for (i = 1; i <= NF; i++) {
      if ($(i+1) == "gaps") g += $i; if ($(i+1) == "missing") m += $i;
      if ($(i+1) == "dropped") d = $i; if ($(i+1) == "errors") e = $i
    }
  } END { print g + 0, m + 0, d + 0, e + 0 }' <<<"$FINAL_LINE")"

echo
echo "== bpc-daqd soak: ${SECONDS_WANTED}s, $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) CPUs, $(awk -F': ' '/^model name/ { print $2; exit }' /proc/cpuinfo)"
echo "   load average at the end: $LOADAVG"
echo
echo "-- samples (every ${SAMPLE_S}s; CPU % of one core over the interval before)"
awk -v tck="$TCK" 'BEGIN { printf "%8s %10s %9s %9s %7s %6s %8s %8s %8s %12s\n", "t_s", "rss_kib", "svc_cpu%", "bench%", "threads", "gaps", "missing", "overflow", "dropped", "bytes" }
  {
    t = $1 / 1000; svc = $3 - $4
    if (NR > 1 && t > pt) { sc = (svc - ps) / tck / (t - pt) * 100; bc = ($4 - pb) / tck / (t - pt) * 100 } else { sc = 0; bc = 0 }
    if (NR == 1 || NR % 6 == 0) printf "%8.1f %10d %9.2f %9.2f %7d %6s %8s %8s %8s %12s\n", t, $2, sc, bc, $5, $6, $7, $8, $9, $11
    pt = t; ps = svc; pb = $4
  }' "$SAMPLES"

# Steady-state figures: samples from the warm-up on.
read -r RSS_FIRST RSS_LAST RSS_MIN RSS_MAX SLOPE SVC_PCT BENCH_PCT WINDOW_S < <(awk -v tck="$TCK" -v w="$WARMUP_S" '
  $1 / 1000 >= w {
    t = $1 / 1000; n++
    if (n == 1) { t0 = t; s0 = $3 - $4; b0 = $4; first = $2; min = $2; max = $2 }
    last = $2; t1 = t; s1 = $3 - $4; b1 = $4
    if ($2 < min) min = $2; if ($2 > max) max = $2
    sx += t; sy += $2; sxx += t * t; sxy += t * $2
  }
  END {
    if (n < 2 || t1 <= t0) { print "0 0 0 0 0 0 0 0"; exit }
    slope = (n * sxy - sx * sy) / (n * sxx - sx * sx) * 60
    printf "%d %d %d %d %.1f %.2f %.2f %.0f\n", first, last, min, max, slope, (s1 - s0) / tck / (t1 - t0) * 100, (b1 - b0) / tck / (t1 - t0) * 100, t1 - t0
  }' "$SAMPLES")
read -r GAPS MISSING OVERFLOW DROPPED WERR BYTES < <(awk '$6 != "-" { l = $0 } END { split(l, a, " "); print a[6], a[7], a[8], a[9], a[10], a[11] }' "$SAMPLES")
read -r FGAPS FMISSING FDROPPED FWERR <<<"$FINAL_FROM_LINE"

echo
echo "-- recording"
FILES=("$REC"/*.mcap)
for f in "${FILES[@]}"; do
  [ -f "$f" ] || continue
  printf '   %s  %s bytes\n' "$(basename "$f")" "$(stat -c %s "$f")"
  "$BIN" inspect "$f" >"$f.inspect.json" 2>/dev/null || say "inspect $f failed"
  jq -r --argjson s "$SECONDS_WANTED" '
    "   complete \(.complete), summary \(.has_summary), \(.messages) messages, \(.decimated_rows) decimated rows",
    (.sources | to_entries[] | "   \(.key): \(.value.samples) samples (\(.value.samples / $s | floor)/s over the run), \(.value.gaps | length) gap marks")' "$f.inspect.json"
done
# Every source (NF, FF, PSD: 4 channels each at 10 kHz; DAC readback: 4) must be in the recording.
MISSING_SOURCES=""
for src in nf ff psd dac; do
  n=0
  for f in "${FILES[@]}"; do
    [ -f "$f" ] || continue
    m="$(jq -r --arg s "$src" '.sources[$s].samples // 0' "$f.inspect.json" 2>/dev/null)"
    n=$((n + ${m:-0}))
  done
  [ "$n" -gt 0 ] || MISSING_SOURCES="$MISSING_SOURCES $src"
done
TOTAL_BYTES="$(du -cb "$REC"/*.mcap 2>/dev/null | awk 'END { print $1 + 0 }')"

GROWTH=$((RSS_LAST - RSS_FIRST))
DROPS=$((GAPS + MISSING + OVERFLOW + DROPPED + WERR + FGAPS + FMISSING + FDROPPED + FWERR))
echo
echo "-- summary (steady state: ${WINDOW_S}s from t=${WARMUP_S}s)"
printf '   %-34s %s\n' \
  "RSS first / last / min / max (KiB)" "$RSS_FIRST / $RSS_LAST / $RSS_MIN / $RSS_MAX" \
  "RSS growth (bound ${RSS_GROWTH_KIB} KiB)" "$GROWTH KiB" \
  "RSS slope (least squares)" "$SLOPE KiB/min" \
  "service CPU (excl. virtual-bench)" "$SVC_PCT % of one core (target <= $CPU_TARGET %)" \
  "virtual-bench thread CPU" "$BENCH_PCT % of one core" \
  "gaps / missing / overflow (status)" "$GAPS / $MISSING / $OVERFLOW" \
  "recorder dropped / write errors" "$DROPPED / $WERR" \
  "final status line: gaps/missing/drop/err" "$FGAPS / $FMISSING / $FDROPPED / $FWERR" \
  "recorded bytes (files / status)" "$TOTAL_BYTES / $BYTES" \
  "sources without samples" "${MISSING_SOURCES:-none}" \
  "load average at the end" "$LOADAVG" \
  "service exit status" "$RC"
echo "   final status line: $FINAL_LINE"
echo "   reproduce: $REPRO"

FAIL=0
[ "$RC" -eq 0 ] || { say "FAIL: bpc-daqd exited $RC"; FAIL=1; }
[ -z "$MISSING_SOURCES" ] || { say "FAIL: no samples recorded from:$MISSING_SOURCES"; FAIL=1; }
[ "$DROPS" -eq 0 ] || { say "FAIL: $DROPS dropped/missing items (must be 0)"; FAIL=1; }
[ "$GROWTH" -le "$RSS_GROWTH_KIB" ] || { say "FAIL: RSS grew $GROWTH KiB after the warm-up (bound $RSS_GROWTH_KIB KiB)"; FAIL=1; }
if awk -v c="$SVC_PCT" -v t="$CPU_TARGET" 'BEGIN { exit !(c > t) }'; then
  say "note: service CPU $SVC_PCT % is above the $CPU_TARGET % target (reported, not a failure)"
fi
[ "$FAIL" -eq 0 ] && say "PASS"
exit "$FAIL"
