#!/usr/bin/env python3
"""Write fixtures/mpmath/erf.csv: erf and erfc at a few hundred arguments in [-7, 7], to 30+ digits.

The reference for sim/src/optics/erf.rs (the table-driven error function of the quadrant model).
The arguments are the f64 values written in the first column (printed with repr, which round-trips);
erf and erfc of exactly that f64 are computed with mpmath at 50 significant digits and written with
25 significant digits (the test parses them to the nearest f64). Chosen arguments: table nodes
x = j/128, midpoints between nodes (the worst case of the Taylor remainder), points just inside and
outside the cutoff 6.5, 6.0 exactly and just past it, tiny arguments, negative mirrors, and a
deterministic pseudo-random spread. Re-run after changing the points:

    pip install mpmath
    python3 ci/erf_reference.py
"""

import math
import os
import random
import sys

import mpmath

mpmath.mp.dps = 50
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
# `--out DIR` writes DIR/erf.csv instead (ci/check-fixtures.sh regenerates into a scratch directory).
OUT = os.path.join(
    sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else os.path.join(ROOT, "fixtures", "mpmath"),
    "erf.csv",
)


def points():
    xs = set()
    # Nodes and midpoints over [0, 6.5] (every 7th, so ~120 of each) and all of them near 0 and the cutoff.
    for j in range(0, 833, 7):
        xs.add(j / 128)
        xs.add((j + 0.5) / 128)
    for j in list(range(0, 6)) + list(range(826, 833)):
        xs.add(j / 128)
        xs.add((j + 0.5) / 128)
    # Cutoff 6.5, 6.0 (the quadrant model's former cutoff), just either side of both.
    for c in (6.0, 6.5):
        xs.update([c, math.nextafter(c, 0), math.nextafter(c, 10), c + 1e-9, c - 1e-9, c + 1 / 256])
    # Tiny arguments.
    xs.update([1e-300, 5e-324, 1e-20, 1e-16, 1e-12, 1e-8, 1e-4, 2.0 ** -30])
    # Beyond the table, up to 7.
    xs.update([6.6, 6.75, 6.9, 7.0])
    # A deterministic spread.
    rng = random.Random(20261213)
    xs.update(rng.uniform(0, 7) for _ in range(150))
    # Negative mirrors of a subset (erf is odd, erfc(-x) = 2 - erfc(x)).
    pos = sorted(xs)
    xs.update(-x for x in pos[::3])
    xs.add(-7.0)
    return sorted(xs)


def main():
    lines = [
        "# erf and erfc by mpmath %s at %d digits; regenerate with python3 ci/erf_reference.py"
        % (mpmath.__version__, mpmath.mp.dps),
        "x,erf,erfc",
    ]
    for x in points():
        mx = mpmath.mpf(x)  # exactly the f64 value
        lines.append("%r,%s,%s" % (x, mpmath.nstr(mpmath.erf(mx), 25), mpmath.nstr(mpmath.erfc(mx), 25)))
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote %d points to %s" % (len(lines) - 2, OUT))


if __name__ == "__main__":
    main()
