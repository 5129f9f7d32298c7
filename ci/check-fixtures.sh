#!/usr/bin/env bash
# Hold the committed reference fixtures to the scripts that made them: regenerate them in a venv
# and compare (same structure and strings, numbers to 1e-12 of their scale: below), so a fixture
# edited by hand, or a script changed without its output, fails here.
#
#   ci/check-fixtures.sh
#
# - fixtures/scipy/*.json   ← ci/scipy_reference.py (numpy + SciPy, at the versions the files
#                              record: the output is byte-identical only with those)
# - fixtures/mpmath/erf.csv ← ci/erf_reference.py (mpmath, at the version the file records)
# - the `independent` deviates of sim/src/plant/random.rs ← ci/noise_reference.py --check
#   (plain Python, to 1e-14)
#
# The venv lives in $CARGO_TARGET_DIR/venv-fixtures (default target/) and is reused while it has
# the versions; the first run installs them from PyPI. Exit 0 when everything matches.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
venv="$target/venv-fixtures"
scratch="$target/fixtures-check"
start=$(date +%s)

version() { # version FILE KEY: the "KEY": "x.y.z" a JSON fixture records
    sed -n "s/.*\"$2\": *\"\([^\"]*\)\".*/\1/p" "$1" | head -n 1
}
numpy_v="$(version "$root/fixtures/scipy/signals.json" numpy)"
scipy_v="$(version "$root/fixtures/scipy/signals.json" scipy)"
mpmath_v="$(sed -n 's/^# erf and erfc by mpmath \([0-9.]*\) .*/\1/p' "$root/fixtures/mpmath/erf.csv")"
if [[ -z "$numpy_v" || -z "$scipy_v" || -z "$mpmath_v" ]]; then
    echo "check-fixtures: cannot read the generator versions the fixtures record" >&2
    exit 1
fi
want="numpy==$numpy_v scipy==$scipy_v mpmath==$mpmath_v"

have() {
    [[ -x "$venv/bin/python" ]] && "$venv/bin/python" - "$numpy_v" "$scipy_v" "$mpmath_v" <<'PY' 2>/dev/null
import sys, numpy, scipy, mpmath
sys.exit(0 if [numpy.__version__, scipy.__version__, mpmath.__version__] == sys.argv[1:] else 1)
PY
}
if ! have; then
    echo "check-fixtures: installing $want into $venv"
    python3 -m venv "$venv"
    # shellcheck disable=SC2086
    "$venv/bin/pip" install --quiet --disable-pip-version-check $want
fi

rm -rf "$scratch"
mkdir -p "$scratch/scipy" "$scratch/mpmath"
"$venv/bin/python" "$root/ci/scipy_reference.py" --out "$scratch/scipy" >/dev/null
"$venv/bin/python" "$root/ci/erf_reference.py" --out "$scratch/mpmath" >/dev/null

# Byte equality holds on the machine that wrote the files; elsewhere numpy's SIMD dispatch can
# move a last bit (seen: np.logspace 1 ulp apart). So: the same structure, every string equal,
# every number within 1e-12 of the largest magnitude among its siblings (the tests hold bpc to
# these at 1e-9 relative: a drift that could matter is a million times larger).
status=0
"$venv/bin/python" - "$root/fixtures" "$scratch" <<'PY' || status=1
import csv, json, math, os, sys
ref_root, new_root = sys.argv[1], sys.argv[2]
TOL = 1e-12
def walk(a, b, path, worst):
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            raise ValueError(f"{path}: keys differ: {sorted(set(a) ^ set(b))}")
        for k in a:
            walk(a[k], b[k], f"{path}.{k}", worst)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            raise ValueError(f"{path}: {len(a)} items committed, {len(b)} generated")
        nums = [abs(v) for v in a if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
        scale = max(nums, default=0.0)
        for i, (x, y) in enumerate(zip(a, b)):
            if isinstance(x, (int, float)) and not isinstance(x, bool) and isinstance(y, (int, float)):
                num(x, y, f"{path}[{i}]", scale, worst)
            else:
                walk(x, y, f"{path}[{i}]", worst)
    elif isinstance(a, (int, float)) and not isinstance(a, bool) and isinstance(b, (int, float)):
        num(a, b, path, abs(a), worst)
    elif a != b:
        raise ValueError(f"{path}: {a!r} committed, {b!r} generated")
def num(x, y, path, scale, worst):
    if x == y or (math.isnan(x) and math.isnan(y)):
        return
    d = abs(x - y) / scale if scale > 0 else math.inf
    if d > worst[0]:
        worst[:] = [d, path]
    if d > TOL:
        raise ValueError(f"{path}: {x!r} committed, {y!r} generated ({d:.1e} of its scale)")
def rows(path):
    return [r for r in csv.reader(open(path)) if r and not r[0].startswith("#")]
bad = 0
for rel in sorted(f"scipy/{n}" for n in os.listdir(os.path.join(ref_root, "scipy")) if n.endswith(".json")) + ["mpmath/erf.csv"]:
    worst = [0.0, ""]
    try:
        a, b = os.path.join(ref_root, rel), os.path.join(new_root, rel)
        if rel.endswith(".json"):
            walk(json.load(open(a)), json.load(open(b)), rel, worst)
        else:
            ra, rb = rows(a), rows(b)
            head = lambda p: open(p).readline()
            if head(a) != head(b):
                raise ValueError(f"{rel}: header {head(a)!r} committed, {head(b)!r} generated")
            walk([[float(v) if i else v for i, v in enumerate(r)] if r[0] != "x" else r for r in ra],
                 [[float(v) if i else v for i, v in enumerate(r)] if r[0] != "x" else r for r in rb], rel, worst)
        how = "byte for byte" if open(a, "rb").read() == open(b, "rb").read() else f"worst {worst[0]:.1e} of scale at {worst[1]}"
        print(f"check-fixtures: fixtures/{rel} matches its generator ({how})")
    except (ValueError, OSError) as e:
        print(f"check-fixtures: fixtures/{rel} differs from what its generator writes now: {e}", file=sys.stderr)
        bad = 1
sys.exit(bad)
PY
for f in "$scratch"/scipy/*.json; do
    [[ -e "$root/fixtures/scipy/$(basename "$f")" ]] || {
        echo "check-fixtures: the generator writes scipy/$(basename "$f"), which is not committed" >&2
        status=1
    }
done
if python3 "$root/ci/noise_reference.py" --check >/dev/null; then
    echo "check-fixtures: the independent deviates of sim/src/plant/random.rs match ci/noise_reference.py"
else
    python3 "$root/ci/noise_reference.py" --check >&2 || true
    status=1
fi
echo "check-fixtures: $(( $(date +%s) - start )) s"
exit $status
