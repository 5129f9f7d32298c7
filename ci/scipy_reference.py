#!/usr/bin/env python3
"""Generate SciPy reference results for the bpc-daq tests.

Writes JSON files into fixtures/scipy/ (repository root). Every float is written with Python's
repr, which round-trips f64 exactly. The tests in daq/tests/ read these files; they do not need
Python. Re-run after changing a case:

    pip install numpy scipy
    python3 ci/scipy_reference.py

Inputs are deterministic (numpy's PCG64 seeded with fixed seeds), so re-running with the same
numpy/SciPy versions reproduces the files byte for byte.
"""

import json
import math
import os
import sys

import numpy as np
import scipy
import scipy.signal as sig

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
# `--out DIR` writes elsewhere (ci/check-fixtures.sh regenerates into a scratch directory).
OUT = (
    sys.argv[sys.argv.index("--out") + 1]
    if "--out" in sys.argv
    else os.path.join(ROOT, "fixtures", "scipy")
)
FS = 1000.0
N = 4096


def floats(a):
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


def cplx(a):
    a = np.asarray(a, dtype=complex).ravel()
    return {"re": floats(a.real), "im": floats(a.imag)}


def write(name, payload):
    payload = {"numpy": np.__version__, "scipy": scipy.__version__, **payload}
    with open(os.path.join(OUT, name), "w") as f:
        json.dump(payload, f, separators=(",", ":"), allow_nan=False)
        f.write("\n")


def signals():
    rng = np.random.default_rng(20261213)
    t = np.arange(N) / FS
    x = rng.standard_normal(N) + 0.7 * np.sin(2 * np.pi * 37.3 * t) + 0.2 + 0.05 * t
    # y: x through a small filter plus independent noise, so coherence is between 0 and 1.
    b, a = sig.butter(2, 80.0, fs=FS)
    y = 2.0 * sig.lfilter(b, a, x) + 0.3 * rng.standard_normal(N) + 0.1 * np.cos(2 * np.pi * 151.0 * t)
    return x, y


WELCH_CASES = [
    dict(window="hann", nperseg=256, noverlap=128, detrend="constant", scaling="density", average="mean"),
    dict(window="hamming", nperseg=200, noverlap=50, detrend="linear", scaling="spectrum", average="mean"),
    dict(window="blackmanharris", nperseg=512, noverlap=384, detrend=False, scaling="density", average="median"),
    dict(window="flattop", nperseg=256, noverlap=128, detrend="constant", scaling="spectrum", average="median"),
    dict(window="boxcar", nperseg=255, noverlap=0, detrend="constant", scaling="density", average="median"),
    dict(window="hann", nperseg=1000, noverlap=500, detrend="linear", scaling="density", average="median"),
]

CSD_CASES = [
    dict(window="hann", nperseg=256, noverlap=128, detrend="constant", scaling="density", average="mean"),
    dict(window="hamming", nperseg=300, noverlap=100, detrend="linear", scaling="spectrum", average="median"),
]


def spectra(x, y):
    welch = []
    for c in WELCH_CASES:
        f, p = sig.welch(x, fs=FS, **c)
        welch.append({"params": c, "f": floats(f), "pxx": floats(p)})
    csd = []
    for c in CSD_CASES:
        f, p = sig.csd(x, y, fs=FS, **c)
        csd.append({"params": c, "f": floats(f), "pxy": cplx(p)})
    coh_params = dict(window="hann", nperseg=256, noverlap=128, detrend="constant")
    f, cxy = sig.coherence(x, y, fs=FS, **coh_params)
    coherence = {"params": coh_params, "f": floats(f), "cxy": floats(cxy)}
    sg_params = dict(window="hann", nperseg=128, noverlap=64, detrend="constant", scaling="density")
    f, t, sxx = sig.spectrogram(x, fs=FS, mode="psd", **sg_params)
    pct = [50.0, 95.0, 99.0]
    spectrogram = {
        "params": sg_params,
        "f": floats(f),
        "t": floats(t),
        "shape": list(sxx.shape),  # [bins, segments]
        "sxx": floats(sxx),  # row-major: bin-major
        "percentiles": pct,
        "percentile_values": [floats(np.percentile(sxx, q, axis=-1)) for q in pct],
    }
    write(
        "spectra.json",
        {
            "fs": FS,
            "welch": welch,
            "csd": csd,
            "coherence": coherence,
            "spectrogram": spectrogram,
        },
    )


def designs():
    """Continuous zpk designs (zeros/poles in rad/s, H(s) = k·Π(s-z)/Π(s-p))."""
    w = 2 * np.pi
    out = []
    z, p, k = sig.buttap(4)
    out.append(("butter4_lowpass_100hz", z * w * 100, p * w * 100, k * (w * 100) ** 4))
    # A servo-like corrector: integrator, lead, complex zero pair, resonant-gain pole pair.
    zs = np.array([-w * 5.0, -w * (3.0 + 8.0j), -w * (3.0 - 8.0j)])
    ps = np.array([0.0, -w * 200.0, -w * (2.0 + 60.0j), -w * (2.0 - 60.0j), -w * 500.0])
    out.append(("servo_mixed", zs, ps, 1.0e6))
    # Odd order with a lone real zero: exercises zpk2sos's special cases.
    out.append(("odd_order", np.array([-w * 30.0]), np.array([-w * 10.0, -w * (40.0 + 70.0j), -w * (40.0 - 70.0j)]), 5.0e4))
    z, p, k = sig.ellip(4, 1.0, 40.0, [w * 50.0, w * 200.0], btype="bandpass", analog=True, output="zpk")
    out.append(("ellip_bandpass", z, p, k))
    return out


def filters(x):
    fs_d = 10000.0
    cases = []
    f_eval = np.array([0.1, 1.0, 7.0, 50.0, 123.4, 1000.0, 4000.0])
    for name, z, p, k in designs():
        for prewarp_hz in (None, 50.0):
            if prewarp_hz is None:
                c = 2.0 * fs_d
            else:
                # Prewarping at f_w: the bilinear constant that maps s = j·2πf_w onto z = e^{j2πf_w/fs}.
                c = 2 * np.pi * prewarp_hz / math.tan(np.pi * prewarp_hz / fs_d)
            zd, pd, kd = sig.bilinear_zpk(z, p, k, fs=c / 2.0)
            sos = sig.zpk2sos(zd, pd, kd, pairing="nearest")
            freqs, h = sig.freqz_sos(sos, worN=np.geomspace(0.5, 4900.0, 64), fs=fs_d)
            case = {
                "name": name,
                "prewarp_hz": prewarp_hz,
                "zeros": cplx(z),
                "poles": cplx(p),
                "gain": float(k),
                "digital_zeros": cplx(zd),
                "digital_poles": cplx(pd),
                "digital_gain": float(kd),
                "sos": [floats(r) for r in sos],
                "freqz_f": floats(freqs),
                "freqz_h": cplx(h),
            }
            if prewarp_hz is None:
                case["sosfilt_y"] = floats(sig.sosfilt(sos, x[:2000]))
                _, ha = sig.freqs_zpk(z, p, k, worN=2 * np.pi * f_eval)
                case["analog_f"] = floats(f_eval)
                case["analog_h"] = cplx(ha)
            cases.append(case)
    write("filters.json", {"fs": fs_d, "sosfilt_input_len": 2000, "cases": cases})


LPSD_PARAMS = dict(fmin=1.0, fmax=400.0, jdes=50, kdes=20, kmin=2, xi=0.5, min_bin=1.0)


def lpsd_reference(x):
    """An independent numpy implementation of the LPSD of daq/src/spectra/lpsd.rs (Tröbs & Heinzel
    2006, frequency recursion f_{j+1} = f_j + r_j), Hann window, mean removal per segment. Not
    SciPy (which has no LPSD): it cross-checks bpc's plan, non-bin DFT and scaling in another
    language."""
    p = LPSD_PARAMS
    n, fs, xi = len(x), FS, p["xi"]
    growth = math.exp(math.log(p["fmax"] / p["fmin"]) / (p["jdes"] - 1)) - 1.0
    r_avg = fs / n * (1.0 + (1.0 - xi) * (p["kdes"] - 1))
    r_min = fs / n * (1.0 + (1.0 - xi) * (p["kmin"] - 1))
    out = {"f": [], "r": [], "L": [], "K": [], "psd": []}
    f = p["fmin"]
    while f <= p["fmax"]:
        r1 = f * growth
        if r1 >= r_avg:
            r2 = r1
        elif math.sqrt(r_avg * r1) > r_min:
            r2 = math.sqrt(r_avg * r1)
        else:
            r2 = r_min
        length = min(max(int(math.floor(fs / r2 + 0.5)), 1), n)
        if f * length / fs < p["min_bin"]:
            length = min(int(math.ceil(p["min_bin"] * fs / f)), n)
        r = fs / length
        m = f / r
        step = (1.0 - xi) * length
        k_n = int(math.floor((n - length) / step)) + 1
        w = sig.get_window("hann", length)
        e = np.exp(-2j * np.pi * m * np.arange(length) / length)
        power = 0.0
        for k in range(k_n):
            start = int(math.floor(k * step))
            seg = x[start:start + length]
            seg = seg - seg.mean()
            power += abs(np.sum(w * seg * e)) ** 2
        out["f"].append(f)
        out["r"].append(r)
        out["L"].append(length)
        out["K"].append(k_n)
        out["psd"].append(2.0 * power / k_n / (fs * np.sum(w * w)))
        f += r
    write("lpsd.json", {"fs": FS, "params": p, **{k: floats(v) for k, v in out.items()}})


def main():
    os.makedirs(OUT, exist_ok=True)
    x, y = signals()
    write("signals.json", {"fs": FS, "n": N, "seed": 20261213, "x": floats(x), "y": floats(y)})
    spectra(x, y)
    filters(x)
    lpsd_reference(x)


if __name__ == "__main__":
    main()
