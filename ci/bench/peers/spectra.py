"""Spectral peers of bpc's benchmarks, written the way a user of each tool would write them.

Called by the Rust benchmark `daq/benches/spectra_peers.rs` (through `ci/bench.sh`), which writes
the samples it times itself to a file of little-endian f64 and reads back what this script writes:

    python spectra.py WORKLOAD --input FILE --channels C --fs HZ --nperseg N --repeats R --out FILE

The input holds C channels one after the other (channel-major, shape (C, N)), except for
`welch-stream`, whose file is interleaved as a recorder writes it (shape (N, C)). Loading the file is
not timed; each repeat times the whole computation from the array in memory. On stdout: one JSON
object with the time of every repeat in seconds, the peak RSS of this process and the versions of
the tools; in --out, the result of the last repeat as little-endian f64 (channel-major).
"""

import argparse
import json
import resource
import sys
import time

import numpy as np
import scipy
import scipy.signal


def welch_scipy(x, fs, nperseg):
    """scipy.signal.welch over the last axis: Hann, 50 % overlap, mean detrend, density."""
    _, p = scipy.signal.welch(x, fs=fs, nperseg=nperseg, axis=-1)
    return np.sqrt(p)


def welch_numpy(x, fs, nperseg):
    """Welch by hand, batched: every segment of every channel as a strided view, one rfft call."""
    step = nperseg // 2
    window = np.hanning(nperseg + 1)[:-1]  # periodic Hann, as scipy.signal.get_window('hann')
    segments = np.lib.stride_tricks.sliding_window_view(x, nperseg, axis=-1)[..., ::step, :]
    segments = segments - segments.mean(axis=-1, keepdims=True)
    spectra = np.fft.rfft(segments * window, axis=-1)
    p = (spectra.real**2 + spectra.imag**2).mean(axis=-2) / (fs * (window**2).sum())
    p[..., 1 : (nperseg + 1) // 2] *= 2.0  # one-sided: double all but DC and Nyquist
    return np.sqrt(p)


def percentile_rms(x, fs, nperseg):
    """The 95 % spectrum and the cumulative RMS (from the top frequency down) of the mean PSD."""
    _, _, sxx = scipy.signal.spectrogram(
        x, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, axis=-1
    )
    p95 = np.percentile(sxx, 95, axis=-1)
    mean = sxx.mean(axis=-1)
    df = fs / nperseg
    cum_rms = np.sqrt(np.cumsum(mean[..., ::-1] * df, axis=-1)[..., ::-1])
    return np.concatenate([p95, cum_rms], axis=-1)


def lpsd_peer(x, fs, plan, overlap):
    """LPSD by LTPDA's C core, as the `lpsd` package drives it, at the plan bpc chose.

    The package's own wrapper (`lpsd.lpsd`) plans its frequencies itself (LTPDA's plan, not
    Tröbs & Heinzel's) and returns complex64, so agreement to 1e-9 cannot be checked through it;
    this is its `_calc_lcsd` loop at float64 with the package's C `dft`: for each frequency the
    kernel `w·exp(2πi m l/L)` is made with NumPy and the C core averages |X|² over its segments
    (LTPDA's placement: spread over the record), with mean removal. Returns the PSD and the
    number of segments of each frequency.

    The C core (lpsd 1.0.6) leaves the first segment out of its mean: its running-mean update
    divides by j where it should divide by j + 1, so it returns the mean of segments 1..K-1.
    The peer adds segment 0 back (one NumPy dot product per frequency) so both sides average
    the same K segments.
    """
    import ctypes as ct

    from lpsd._helpers import _dft

    dft = _dft()
    x = np.ascontiguousarray(x[0], dtype=np.float64)
    pr_r, pr_i, vr_r, vr_i, nsegs = (ct.c_double(0), ct.c_double(0), ct.c_double(0), ct.c_double(0), ct.c_long(0))
    psd, counts = [], []
    for _f, m, seg_len in plan:
        seg_len = int(seg_len)
        ell = np.arange(seg_len)
        window = 0.5 - 0.5 * np.cos(2.0 * np.pi * ell / seg_len)  # periodic Hann
        kernel = window * np.exp(1j * 2.0 * np.pi * m / seg_len * ell)
        cr = np.ascontiguousarray(kernel.real)
        ci = np.ascontiguousarray(kernel.imag)
        dft(ct.byref(pr_r), ct.byref(pr_i), ct.byref(vr_r), ct.byref(vr_i), ct.byref(nsegs),
            x, x, ct.c_long(len(x)), ct.c_long(seg_len), cr, ci, ct.c_double(100.0 * overlap), ct.c_int(0), ct.c_bool(False))
        k = nsegs.value
        mean = pr_r.value
        if k > 1:
            first = x[:seg_len] - x[:seg_len].mean()
            x0 = np.dot(kernel, first)
            mean = (x0.real**2 + x0.imag**2 + (k - 1) * mean) / k
        psd.append(2.0 * mean / fs / np.sum(window**2))
        counts.append(k)
    return np.concatenate([psd, counts])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("workload", choices=["welch-scipy", "welch-numpy", "welch-stream", "percentile-rms", "lpsd"])
    ap.add_argument("--input", required=True)
    ap.add_argument("--channels", type=int, required=True)
    ap.add_argument("--fs", type=float, required=True)
    ap.add_argument("--nperseg", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--plan", help="lpsd: f, m, L per frequency (little-endian f64 rows)")
    ap.add_argument("--overlap", type=float, default=0.5, help="lpsd: overlap fraction")
    args = ap.parse_args()

    x = np.fromfile(args.input, dtype="<f8")
    if args.workload == "welch-stream":
        x = x.reshape(-1, args.channels).T  # the loaded record, channels as rows (a view)
    else:
        x = x.reshape(args.channels, -1)
    versions = {"python": sys.version.split()[0], "numpy": np.__version__, "scipy": scipy.__version__}

    plan = np.fromfile(args.plan, dtype="<f8").reshape(-1, 3) if args.plan else None
    times, result = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        if args.workload in ("welch-scipy", "welch-stream"):
            result = welch_scipy(x, args.fs, args.nperseg)
        elif args.workload == "welch-numpy":
            result = welch_numpy(x, args.fs, args.nperseg)
        elif args.workload == "percentile-rms":
            result = percentile_rms(x, args.fs, args.nperseg)
        else:
            result = lpsd_peer(x, args.fs, plan, args.overlap)
        times.append(time.perf_counter() - t0)
    if args.workload == "lpsd":
        from importlib.metadata import version

        versions["lpsd"] = version("lpsd")
    np.ascontiguousarray(result, dtype="<f8").tofile(args.out)
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"times_s": times, "peak_rss_kib": peak_kib, "versions": versions}))


if __name__ == "__main__":
    main()
