#!/usr/bin/env bash
# Scrapes bpc-daqd with a real Prometheus, lints the exposition with
# `promtool check metrics`, and runs every query of the Grafana dashboard
# (daq/grafana/bpc-daqd.json) against that Prometheus: each must succeed and
# return data. Exits 0 only if all of that passed.
#
#   ci/prometheus_check.sh
#
# Target (one of):
#   default               starts "$BPC_DAQD --listen 127.0.0.1:PORT --record-dir TMP"
#                         (no config: the embedded virtual bench in real time) and
#                         waits for its /healthz
#   BPC_METRICS_TARGET    host:port of an already running target (not started, not
#                         stopped, no /healthz wait)
#   BPC_METRICS_FILE      a file with an exposition, served at /metrics as
#                         text/plain; version=0.0.4 by a small python3 server, e.g.
#                           cargo run -p bpc-daqd --example metrics_exposition > m.prom
#                           BPC_METRICS_FILE=m.prom ci/prometheus_check.sh
#
# Knobs (environment):
#   BPC_DAQD              service binary (default target/debug/bpc-daqd)
#   BPC_DASHBOARD         dashboard to check (default daq/grafana/bpc-daqd.json)
#   PROM_CHECK_TIMEOUT    overall deadline for the waits, s (default 120)
#   PROM_CHECK_SCRAPES    successful scrapes to wait for before querying (default 5)
#   PROM_RATE_INTERVAL    what $__rate_interval becomes (default 10s; scrapes are 1 s apart)
#
# Prometheus and promtool come from Debian's `prometheus` package, installed
# with apt only when missing. The package's own service is never used: this
# script runs its own prometheus on a free loopback port, with a temporary
# config and TSDB, and stops everything it started on exit.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DASHBOARD="${BPC_DASHBOARD:-$ROOT/daq/grafana/bpc-daqd.json}"
BPC_DAQD="${BPC_DAQD:-$ROOT/target/debug/bpc-daqd}"
TIMEOUT="${PROM_CHECK_TIMEOUT:-120}"
MIN_SCRAPES="${PROM_CHECK_SCRAPES:-5}"
RATE_INTERVAL="${PROM_RATE_INTERVAL:-10s}"
DEADLINE=$((SECONDS + TIMEOUT))

log() { echo "prometheus_check: $*" >&2; }
fail() {
  log "FAIL: $*"
  exit 1
}

WORK="$(mktemp -d -t bpc-prometheus-check.XXXXXX)"
PIDS=()
cleanup() {
  local pid
  for pid in "${PIDS[@]}"; do
    kill "$pid" 2>/dev/null || true
  done
  for pid in "${PIDS[@]}"; do
    wait "$pid" 2>/dev/null || true
  done
  rm -rf "$WORK"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- Prometheus and promtool ---------------------------------------------------
if ! command -v prometheus >/dev/null || ! command -v promtool >/dev/null; then
  log "installing Debian's prometheus package (prometheus/promtool missing)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >&2
  apt-get install -y -q --no-install-recommends prometheus >&2
fi
command -v prometheus >/dev/null && command -v promtool >/dev/null ||
  fail "prometheus/promtool still missing after apt-get install"
log "$(prometheus --version 2>&1 | head -n1)"

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# GET URL: prints the body, fails on a connection error or a non-2xx status.
http_get() {
  python3 - "$1" <<'EOF'
import sys, urllib.request
with urllib.request.urlopen(sys.argv[1], timeout=5) as r:
    sys.stdout.buffer.write(r.read())
EOF
}

# --- the target ------------------------------------------------------------------
if [[ -n "${BPC_METRICS_TARGET:-}" ]]; then
  TARGET="$BPC_METRICS_TARGET"
  log "target: $TARGET (already running)"
elif [[ -n "${BPC_METRICS_FILE:-}" ]]; then
  [[ -r "$BPC_METRICS_FILE" ]] || fail "BPC_METRICS_FILE=$BPC_METRICS_FILE is not readable"
  TARGET="127.0.0.1:$(free_port)"
  python3 - "$BPC_METRICS_FILE" "${TARGET##*:}" >"$WORK/static.log" 2>&1 <<'EOF' &
import http.server, sys
path, port = sys.argv[1], int(sys.argv[2])
class Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        if self.path.split("?")[0] != "/metrics":
            self.send_error(404)
            return
        with open(path, "rb") as f:
            body = f.read()
        self.send_response(200)
        self.send_header("Content-Type", "text/plain; version=0.0.4; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)
    def log_message(self, *args):
        pass
http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler).serve_forever()
EOF
  PIDS+=($!)
  log "target: $BPC_METRICS_FILE served at http://$TARGET/metrics"
  until http_get "http://$TARGET/metrics" >/dev/null 2>&1; do
    ((SECONDS < DEADLINE)) || fail "static server on $TARGET did not answer; $(cat "$WORK/static.log")"
    sleep 0.2
  done
else
  [[ -x "$BPC_DAQD" ]] || fail "no service binary at $BPC_DAQD (cargo build -p bpc-daqd, or set BPC_DAQD)"
  TARGET="127.0.0.1:$(free_port)"
  mkdir -p "$WORK/record"
  "$BPC_DAQD" --listen "$TARGET" --record-dir "$WORK/record" >"$WORK/bpc-daqd.log" 2>&1 &
  PIDS+=($!)
  DAQD_PID=$!
  log "target: $BPC_DAQD (pid $DAQD_PID) on $TARGET"
  until http_get "http://$TARGET/healthz" >/dev/null 2>&1; do
    kill -0 "$DAQD_PID" 2>/dev/null || fail "bpc-daqd exited before /healthz answered; log:
$(tail -n 40 "$WORK/bpc-daqd.log")"
    ((SECONDS < DEADLINE)) || fail "bpc-daqd's /healthz did not answer within ${TIMEOUT}s; log:
$(tail -n 40 "$WORK/bpc-daqd.log")"
    sleep 0.2
  done
  log "bpc-daqd /healthz answers"
fi

# --- our own Prometheus ----------------------------------------------------------------
PROM="127.0.0.1:$(free_port)"
cat >"$WORK/prometheus.yml" <<EOF
global:
  scrape_interval: 1s
  scrape_timeout: 1s
  evaluation_interval: 1s
scrape_configs:
  - job_name: bpc-daqd
    metrics_path: /metrics
    static_configs:
      - targets: ["$TARGET"]
EOF
promtool check config "$WORK/prometheus.yml" >/dev/null || fail "generated prometheus.yml is invalid"
prometheus --config.file="$WORK/prometheus.yml" --storage.tsdb.path="$WORK/tsdb" \
  --web.listen-address="$PROM" >"$WORK/prometheus.log" 2>&1 &
PIDS+=($!)
PROM_PID=$!
log "prometheus (pid $PROM_PID) on $PROM"

until http_get "http://$PROM/-/ready" >/dev/null 2>&1; do
  kill -0 "$PROM_PID" 2>/dev/null || fail "prometheus exited; log:
$(tail -n 40 "$WORK/prometheus.log")"
  ((SECONDS < DEADLINE)) || fail "prometheus not ready within ${TIMEOUT}s"
  sleep 0.2
done

# Successful scrapes so far (sum of up over the last minute); the target's last error.
scrapes() {
  python3 - "$PROM" <<'EOF'
import json, sys, urllib.parse, urllib.request
prom = sys.argv[1]
q = urllib.parse.quote('sum_over_time(up{job="bpc-daqd"}[1m])')
with urllib.request.urlopen(f"http://{prom}/api/v1/query?query={q}", timeout=5) as r:
    res = json.load(r)["data"]["result"]
print(int(float(res[0]["value"][1])) if res else 0)
EOF
}
target_error() {
  python3 - "$PROM" <<'EOF'
import json, sys, urllib.request
with urllib.request.urlopen(f"http://{sys.argv[1]}/api/v1/targets", timeout=5) as r:
    for t in json.load(r)["data"]["activeTargets"]:
        print(f'{t["scrapeUrl"]}: health={t["health"]} lastError={t["lastError"]!r}')
EOF
}
while :; do
  n="$(scrapes 2>/dev/null || echo 0)"
  ((n >= MIN_SCRAPES)) && break
  ((SECONDS < DEADLINE)) || fail "prometheus scraped $TARGET successfully only $n times within ${TIMEOUT}s (want $MIN_SCRAPES):
$(target_error 2>&1)"
  sleep 0.5
done
log "prometheus has scraped $TARGET successfully $n times"

# --- promtool check metrics --------------------------------------------------------------
http_get "http://$TARGET/metrics" >"$WORK/metrics.txt" || fail "GET http://$TARGET/metrics failed"
if ! promtool check metrics <"$WORK/metrics.txt" >"$WORK/promtool.out" 2>&1; then
  cat "$WORK/promtool.out" >&2
  fail "promtool check metrics rejected the exposition of $TARGET"
fi
log "promtool check metrics: ok ($(grep -vc '^#' "$WORK/metrics.txt") samples)"

# --- every dashboard query -------------------------------------------------------------------
[[ -r "$DASHBOARD" ]] || fail "no dashboard at $DASHBOARD"
# Some series need data time before their first value (BLRMS: a 10 s segment;
# requirement margins: 10 s of spectra): an empty result is asked again, once a
# second, until the overall deadline; a query error fails at once.
python3 - "$DASHBOARD" "$PROM" "$RATE_INTERVAL" "$((DEADLINE - SECONDS))" <<'EOF'
import json, re, sys, time, urllib.error, urllib.parse, urllib.request

dashboard_path, prom, rate_interval = sys.argv[1:4]
deadline = time.monotonic() + max(float(sys.argv[4]), 1.0)
with open(dashboard_path) as f:
    dashboard = json.load(f)

builtins = {
    "__rate_interval": rate_interval,
    "__interval": "5s",
    "__interval_ms": "5000",
    "__range": "1m",
    "__range_s": "60",
    "__range_ms": "60000",
}
variables = {}
for v in dashboard.get("templating", {}).get("list", []):
    if v.get("type") in ("datasource", "interval", "adhoc"):
        continue
    cur = v.get("current", {}).get("value")
    if isinstance(cur, list):
        cur = cur[0] if len(cur) == 1 else "|".join(cur)
    if not cur or cur == "$__all":
        cur = v.get("allValue") or ".*"
    variables[v["name"]] = cur
values = {**builtins, **variables}
var_re = re.compile(r"\$\{(\w+)(?::\w+)?\}|\[\[(\w+)(?::\w+)?\]\]|\$(\w+)")

def substitute(expr):
    def repl(m):
        name = m.group(1) or m.group(2) or m.group(3)
        if name not in values:
            raise KeyError(f"unknown variable ${name}")
        return values[name]
    return var_re.sub(repl, expr)

def walk_panels(panels):
    for p in panels:
        yield p
        yield from walk_panels(p.get("panels", []))

queries = []  # (where, expr)
for p in walk_panels(dashboard.get("panels", [])):
    for t in p.get("targets", []):
        if t.get("expr"):
            queries.append((f'panel "{p.get("title")}" {t.get("refId", "")}', t["expr"]))
for v in dashboard.get("templating", {}).get("list", []):
    q = v.get("query")
    q = q.get("query") if isinstance(q, dict) else q
    if v.get("type") == "query" and isinstance(q, str):
        m = re.fullmatch(r"\s*label_values\((.+),\s*(\w+)\)\s*", q)
        if m:
            queries.append((f'variable "{v["name"]}"', f"count by ({m.group(2)}) ({m.group(1)})"))

def run(where, expr):
    """None when the query returns data, else why not (and whether to ask again)."""
    try:
        promql = substitute(expr)
    except KeyError as e:
        return f"{where}: {expr}: {e}", False
    url = f"http://{prom}/api/v1/query?" + urllib.parse.urlencode({"query": promql})
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            body = json.load(r)
    except urllib.error.HTTPError as e:
        body = json.load(e)
    except Exception as e:
        return f"{where}: {promql}: {e}", False
    if body.get("status") != "success":
        return f"{where}: {promql}: {body.get('errorType')}: {body.get('error')}", False
    data = body["data"]
    if data["resultType"] in ("vector", "matrix") and not data["result"]:
        return f"{where}: {promql}: empty result", True
    return None

pending = list(queries)
failures = []
while True:
    empty = []
    for where, expr in pending:
        r = run(where, expr)
        if r is None:
            continue
        msg, again = r
        (empty if again else failures).append((where, expr, msg))
    if not empty or time.monotonic() >= deadline:
        failures += empty
        break
    print(f"prometheus_check: {len(empty)} queries have no data yet; asking again", file=sys.stderr)
    pending = [(w, e) for w, e, _ in empty]
    time.sleep(1.0)
failures = [m for _, _, m in failures]

for f in failures:
    print(f"prometheus_check: query FAILED: {f}", file=sys.stderr)
print(f"prometheus_check: {len(queries)} queries checked, {len(queries) - len(failures)} passed, "
      f"{len(failures)} failed ({dashboard_path})", file=sys.stderr)
sys.exit(1 if failures or not queries else 0)
EOF
log "PASS"
