//! bpc's spectra against SciPy's on the stored reference data (`fixtures/scipy/spectra.json`,
//! made by `ci/scipy_reference.py`). Same algorithms, so the tolerance is `REL_TOL` = 1e-9.

mod common;

use bpc_daq::spectra::cross::{CrossWelch, coherence, csd};
use bpc_daq::spectra::spectrogram::{percentile_spectrum, spectrogram};
use bpc_daq::spectra::{Average, Detrend, Quantity, Scaling, Welch, WelchConfig, Window, welch};
use common::{REL_TOL, assert_close, assert_close_c, complexes, fixture, floats};
use serde_json::Value;

fn inputs() -> (f64, Vec<f64>, Vec<f64>) {
    let s = fixture("signals.json");
    (s["fs"].as_f64().unwrap(), floats(&s["x"]), floats(&s["y"]))
}

fn config(fs: f64, p: &Value) -> WelchConfig {
    let window = match p["window"].as_str().unwrap() {
        "hann" => Window::Hann,
        "hamming" => Window::Hamming,
        "blackmanharris" => Window::BlackmanHarris,
        "flattop" => Window::FlatTop,
        "boxcar" => Window::Rectangular,
        w => panic!("unknown window {w}"),
    };
    let detrend = match &p["detrend"] {
        Value::Bool(false) => Detrend::None,
        Value::String(s) if s == "constant" => Detrend::Constant,
        Value::String(s) if s == "linear" => Detrend::Linear,
        d => panic!("unknown detrend {d}"),
    };
    let scaling = match p["scaling"].as_str().unwrap_or("density") {
        "density" => Scaling::Density,
        _ => Scaling::Spectrum,
    };
    let average = match p["average"].as_str().unwrap_or("mean") {
        "mean" => Average::Mean,
        _ => Average::Median,
    };
    WelchConfig::new(fs, p["nperseg"].as_u64().unwrap() as usize)
        .overlap(p["noverlap"].as_u64().unwrap() as usize)
        .window(window)
        .detrend(detrend)
        .scaling(scaling)
        .average(average)
}

#[test]
fn welch_matches_scipy_for_every_window_detrend_scaling_and_average() {
    let (fs, x, _) = inputs();
    let fx = fixture("spectra.json");
    let cases = fx["welch"].as_array().unwrap();
    assert!(cases.len() >= 6);
    for case in cases {
        let cfg = config(fs, &case["params"]);
        let what = format!("welch {}", case["params"]);
        let psd = welch(&x, cfg.clone()).unwrap();
        assert_close(
            &format!("{what} f"),
            &psd.frequency_hz,
            &floats(&case["f"]),
            REL_TOL,
        );
        assert_close(&what, &psd.value, &floats(&case["pxx"]), REL_TOL);
        let step = cfg.segment_len - cfg.overlap;
        assert_eq!(
            psd.averages,
            (x.len() - cfg.segment_len) / step + 1,
            "{what}"
        );
        let want_q = match cfg.scaling {
            Scaling::Density => Quantity::PowerSpectralDensity,
            Scaling::Spectrum => Quantity::PowerSpectrum,
        };
        assert_eq!(psd.units.quantity, want_q);
        assert!((psd.resolution_hz - fs / cfg.segment_len as f64).abs() < 1e-12);
    }
}

#[test]
fn streaming_welch_does_not_depend_on_chunking() {
    let (fs, x, _) = inputs();
    let fx = fixture("spectra.json");
    let case = &fx["welch"][0];
    let cfg = config(fs, &case["params"]);
    let mut w = Welch::new(cfg).unwrap();
    // Awkward chunk sizes, including empty and single-sample chunks.
    let mut rest = &x[..];
    for size in [0usize, 1, 7, 255, 256, 1000, 3].iter().cycle() {
        if rest.is_empty() {
            break;
        }
        let n = (*size).min(rest.len());
        w.push(&rest[..n]);
        rest = &rest[n..];
    }
    let psd = w.psd().unwrap();
    assert_close("chunked welch", &psd.value, &floats(&case["pxx"]), REL_TOL);
    let asd = w.asd().unwrap();
    assert_eq!(asd.units.quantity, Quantity::AmplitudeSpectralDensity);
    assert_eq!(asd.units.to_string(), "V/√Hz");
    assert!((asd.value[10] - psd.value[10].sqrt()).abs() < 1e-15);
}

#[test]
fn csd_matches_scipy() {
    let (fs, x, y) = inputs();
    let fx = fixture("spectra.json");
    for case in fx["csd"].as_array().unwrap() {
        let cfg = config(fs, &case["params"]);
        let got = csd(&x, &y, cfg).unwrap();
        let what = format!("csd {}", case["params"]);
        assert_close(
            &format!("{what} f"),
            &got.frequency_hz,
            &floats(&case["f"]),
            REL_TOL,
        );
        assert_close_c(&what, &got.value, &complexes(&case["pxy"]), REL_TOL);
    }
}

#[test]
fn coherence_matches_scipy_and_transfer_function_is_pxy_over_pxx() {
    let (fs, x, y) = inputs();
    let fx = fixture("spectra.json");
    let case = &fx["coherence"];
    let cfg = config(fs, &case["params"]);
    let got = coherence(&x, &y, cfg.clone()).unwrap();
    assert_close("coherence", &got.value, &floats(&case["cxy"]), REL_TOL);
    assert!(got.value.iter().all(|c| (0.0..=1.0 + 1e-12).contains(c)));

    // H1 from the same estimator equals SciPy's csd / welch of the same configuration.
    let mut cw = CrossWelch::new(cfg, "V").unwrap();
    cw.push(&x, &y).unwrap();
    let h = cw.transfer_function().unwrap();
    let pxy = complexes(&fx["csd"][0]["pxy"]);
    let pxx = floats(&fx["welch"][0]["pxx"]);
    let want: Vec<_> = pxy.iter().zip(&pxx).map(|(p, d)| p / d).collect();
    assert_close_c("H1", &h.value, &want, REL_TOL);
    assert_eq!(h.units.quantity, Quantity::TransferFunction);
}

#[test]
fn spectrogram_and_percentiles_match_scipy_and_numpy() {
    let (fs, x, _) = inputs();
    let fx = fixture("spectra.json");
    let case = &fx["spectrogram"];
    let cfg = config(fs, &case["params"]);
    let sg = spectrogram(&x, cfg).unwrap();
    let shape: Vec<usize> = floats(&case["shape"]).iter().map(|v| *v as usize).collect();
    assert_eq!(sg.segments(), shape[1], "segments");
    assert_eq!(sg.frequency_hz.len(), shape[0], "bins");
    assert_close("spectrogram t", &sg.time_s, &floats(&case["t"]), REL_TOL);
    let sxx = floats(&case["sxx"]);
    for s in 0..sg.segments() {
        let want: Vec<f64> = (0..shape[0]).map(|k| sxx[k * shape[1] + s]).collect();
        assert_close(
            &format!("spectrogram segment {s}"),
            &sg.column(s),
            &want,
            REL_TOL,
        );
    }
    for k in 0..shape[0] {
        let want = &sxx[k * shape[1]..(k + 1) * shape[1]];
        assert_close(&format!("spectrogram bin {k}"), sg.bin(k), want, REL_TOL);
    }
    let mean_of_sxx: Vec<f64> = sxx
        .chunks_exact(shape[1])
        .map(|row| row.iter().sum::<f64>() / row.len() as f64)
        .collect();
    assert_close("spectrogram mean", &sg.mean().value, &mean_of_sxx, REL_TOL);
    let pcts = floats(&case["percentiles"]);
    for (p, want) in pcts
        .iter()
        .zip(case["percentile_values"].as_array().unwrap())
    {
        let got = sg.percentile(*p).unwrap();
        assert_close(
            &format!("percentile {p}"),
            &got.value,
            &floats(want),
            REL_TOL,
        );
        let one_pass = percentile_spectrum(&x, config(fs, &case["params"]), *p).unwrap();
        assert_close(
            &format!("percentile {p} in one pass"),
            &one_pass.percentile.value,
            &floats(want),
            REL_TOL,
        );
        assert_close(
            &format!("mean beside percentile {p}"),
            &one_pass.mean.value,
            &mean_of_sxx,
            REL_TOL,
        );
    }
}
