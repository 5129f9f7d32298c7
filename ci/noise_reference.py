#!/usr/bin/env python3
"""Re-derive the first Gaussian deviates of the plant's noise source for seed 0, independently of
the Rust code: the reference `seed_zero_stream_is_pinned` in sim/src/plant/random.rs checks them
against (to 1e-14; the last bits differ, as expected when the ziggurat's tables come from
Python's exp/log/erfc instead of the pure-Rust libm's).

Written from the algorithms' published descriptions, not from the Rust source:
- SplitMix64 (Steele, Lea and Flood 2014) expands the seed into xoshiro256++'s first state, as
  `rand_xoshiro`'s `seed_from_u64` does;
- xoshiro256++ (Blackman and Vigna 2018) and its jump polynomial (2^128 steps): stream k+1 is
  stream k jumped; deviate p of a block comes from stream p mod 4;
- a 256-layer ziggurat of Marsaglia and Tsang (2000) on f(x) = exp(-x^2/2), the tail start r
  found by bisection so that all layers have the same area; a word's bit 63 is the sign, bits
  55..62 the layer, bits 0..51 the magnitude k, the uniform (k + 1/2) 2^-52. Deviates 0..3 of
  seed 0 all take the fast path (checked here), so the slow path is not needed.

No third-party packages. Usage:

    python3 ci/noise_reference.py           # print the four deviates
    python3 ci/noise_reference.py --check   # compare them with the `independent` array in
                                            # sim/src/plant/random.rs (exit 1 if off by > 1e-14)
"""

import math
import os
import re
import sys

M64 = (1 << 64) - 1
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
RANDOM_RS = os.path.join(ROOT, "sim", "src", "plant", "random.rs")
JUMP = [0x180EC6D33CFD0ABA, 0xD5A61266F0C9392C, 0xA9582618E03FC9AA, 0x39ABDC4529B1661C]
LAYERS = 256


def splitmix64(seed):
    state = seed
    while True:
        state = (state + 0x9E3779B97F4A7C15) & M64
        z = state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
        yield z ^ (z >> 31)


def rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & M64


def xoshiro_next(s):
    out = (rotl((s[0] + s[3]) & M64, 23) + s[0]) & M64
    t = (s[1] << 17) & M64
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = rotl(s[3], 45)
    return out


def jump(s):
    acc = [0, 0, 0, 0]
    for word in JUMP:
        for bit in range(64):
            if (word >> bit) & 1:
                acc = [a ^ b for a, b in zip(acc, s)]
            xoshiro_next(s)
    s[:] = acc


def density(x):
    return math.exp(-0.5 * x * x)


def edges(r):
    """Layer edges for tail start r, and how far the top layer misses the common area."""
    area = r * density(r) + math.sqrt(math.pi / 2) * math.erfc(r / math.sqrt(2))
    x = [0.0] * (LAYERS + 1)
    x[0] = area / density(r)
    x[1] = r
    for i in range(1, LAYERS - 1):
        y = density(x[i]) + area / x[i]
        if y >= 1.0:
            return x, 1.0
        x[i + 1] = math.sqrt(-2.0 * math.log(y))
    top = LAYERS - 1
    return x, density(x[top]) + area / x[top] - 1.0


def ziggurat():
    lo, hi = 3.0, 4.5
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if edges(mid)[1] > 0.0:
            lo = mid
        else:
            hi = mid
    x, _ = edges(hi)
    x[LAYERS] = 0.0
    return x


def deviates(seed, n=4):
    sm = splitmix64(seed)
    streams = [[next(sm) for _ in range(4)]]
    for _ in range(3):
        s = list(streams[-1])
        jump(s)
        streams.append(s)
    x = ziggurat()
    out = []
    for p in range(n):
        word = xoshiro_next(streams[p % 4])
        negative = word >> 63
        layer = (word >> 55) & (LAYERS - 1)
        k = word & ((1 << 52) - 1)
        u = (k + 0.5) * 2.0**-52
        candidate = u * x[layer]
        if not candidate < x[layer + 1]:
            raise SystemExit(f"deviate {p} leaves the fast path: extend this script")
        out.append(-candidate if negative else candidate)
    return out


def pinned():
    text = open(RANDOM_RS, encoding="utf-8").read()
    block = re.search(r"let independent = \[(.*?)\];", text, re.S)
    if not block:
        raise SystemExit(f"no `independent` array in {RANDOM_RS}")
    return [float(v.replace("_", "")) for v in re.findall(r"-?[0-9][0-9_.e+-]*", block.group(1))]


def main():
    got = deviates(0)
    if "--check" not in sys.argv[1:]:
        for v in got:
            print(repr(v))
        return 0
    want = pinned()
    bad = len(want) != len(got) or any(abs(a - b) > 1e-14 for a, b in zip(got, want))
    for i, (a, b) in enumerate(zip(got, want)):
        print(f"deviate {i}: python {a!r}, random.rs {b!r}, |diff| {abs(a - b):.1e}")
    if bad:
        print("noise_reference: sim/src/plant/random.rs's `independent` deviates do not match", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
