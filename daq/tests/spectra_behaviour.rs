//! Behaviour of the spectra beyond the SciPy comparison: RMS integration (Parseval), BLRMS on a
//! stream, streaming percentiles, chunking invariance (property test) and errors on bad input.

use bpc_daq::spectra::cross::CrossWelch;
use bpc_daq::spectra::rms::{Band, BlrmsStream, band_rms, cumulative_rms};
use bpc_daq::spectra::spectrogram::{PercentileAccumulator, percentile};
use bpc_daq::spectra::{
    Detrend, Quantity, Scaling, SpectraError, Welch, WelchConfig, Window, welch,
};
use proptest::prelude::*;

const FS: f64 = 1000.0;

fn sine(n: usize, amp: f64, f_hz: f64) -> Vec<f64> {
    (0..n)
        .map(|i| amp * (2.0 * std::f64::consts::PI * f_hz * i as f64 / FS).sin())
        .collect()
}

/// A deterministic pseudo-random sequence (LCG), uniform in [-1, 1).
fn noise(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect()
}

#[test]
fn total_cumulative_rms_equals_windowed_mean_square_parseval() {
    let x = noise(10_000, 7);
    let len = 500;
    let cfg = WelchConfig::new(FS, len);
    let psd = welch(&x, cfg).unwrap();
    let crms = cumulative_rms(&psd).unwrap();
    assert_eq!(crms.units.quantity, Quantity::Rms);
    // Parseval: Σ P_k·Δf of one segment = Σ w²x_d² / Σ w², x_d the detrended segment.
    let w = Window::Hann.coefficients(len);
    let s2: f64 = w.iter().map(|v| v * v).sum();
    let mut want = 0.0;
    let mut segs = 0;
    let mut start = 0;
    while start + len <= x.len() {
        let mut seg = x[start..start + len].to_vec();
        Detrend::Constant.apply(&mut seg);
        want += seg
            .iter()
            .zip(&w)
            .map(|(v, w)| (v * w).powi(2))
            .sum::<f64>()
            / s2;
        segs += 1;
        start += len / 2;
    }
    let want = (want / segs as f64).sqrt();
    assert!(
        (crms.value[0] - want).abs() < 1e-12 * want,
        "{} vs {want}",
        crms.value[0]
    );
    // Monotone: integrating from high to low frequency only adds power.
    assert!(crms.value.windows(2).all(|w| w[0] >= w[1]));
    // Bands that partition the axis add up in quadrature to the total.
    let lo = band_rms(&psd, Band::new(0.0, 123.0).unwrap()).unwrap();
    let hi = band_rms(&psd, Band::new(123.0, 1e9).unwrap()).unwrap();
    assert!(((lo * lo + hi * hi).sqrt() - want).abs() < 1e-12 * want);
}

#[test]
fn cumulative_rms_of_a_sine_steps_at_its_frequency() {
    let x = sine(20_000, 2.0, 50.0);
    let psd = welch(&x, WelchConfig::new(FS, 1000)).unwrap();
    let crms = cumulative_rms(&psd).unwrap();
    let at = |f: f64| crms.value[(f / crms.resolution_hz) as usize];
    assert!((at(40.0) - 2.0 / 2f64.sqrt()).abs() < 1e-3, "{}", at(40.0));
    assert!(at(60.0) < 1e-3, "{}", at(60.0));
    // Power spectra cannot be integrated as densities.
    let ps = welch(&x, WelchConfig::new(FS, 1000).scaling(Scaling::Spectrum)).unwrap();
    assert!(matches!(
        cumulative_rms(&ps),
        Err(SpectraError::WrongQuantity(_))
    ));
}

#[test]
fn blrms_stream_tracks_a_sine_in_its_band_only() {
    let mut x = sine(10_000, 1.0, 50.0);
    x.extend(sine(10_000, 3.0, 50.0));
    let bands = [
        Band::new(40.0, 60.0).unwrap(),
        Band::new(100.0, 200.0).unwrap(),
    ];
    let mut s = BlrmsStream::new(WelchConfig::new(FS, 1000).overlap(0), &bands).unwrap();
    let mut out = Vec::new();
    for chunk in x.chunks(333) {
        s.push(chunk, |t, v| out.push((t, v[0], v[1])));
    }
    assert_eq!(out.len(), 20);
    let r = 1.0 / 2f64.sqrt();
    for (t, inband, outband) in &out {
        let want = if *t < 10.0 { r } else { 3.0 * r };
        assert!(
            (inband - want).abs() < 1e-3 * want,
            "t = {t}: {inband} vs {want}"
        );
        assert!(*outband < 1e-4, "t = {t}: out-of-band {outband}");
    }
    assert!(
        BlrmsStream::new(WelchConfig::new(FS, 100).scaling(Scaling::Spectrum), &bands).is_err()
    );
}

#[test]
fn streaming_percentiles_agree_with_exact_within_one_histogram_bin() {
    let bins = 5;
    let bpd = 100;
    let mut acc = PercentileAccumulator::new(bins, 1e-12, 1e3, bpd).unwrap();
    let mut columns = Vec::new();
    for (i, u) in noise(999, 3).iter().enumerate() {
        // Log-uniform values over 4 decades, a different scale per bin.
        let col: Vec<f64> = (0..bins)
            .map(|k| 10f64.powf(2.0 * u - 6.0 + k as f64) * (1.0 + (i % 7) as f64 * 1e-3))
            .collect();
        acc.add(&col).unwrap();
        columns.push(col);
    }
    let tol = 10f64.powf(1.0 / bpd as f64) - 1.0;
    for p in [5.0, 50.0, 95.0] {
        let approx = acc.percentile(p).unwrap();
        for k in 0..bins {
            let mut v: Vec<f64> = columns.iter().map(|c| c[k]).collect();
            let exact = percentile(&mut v, p).unwrap();
            assert!(
                (approx[k] / exact - 1.0).abs() <= tol,
                "p{p} bin {k}: {} vs {exact}",
                approx[k]
            );
        }
    }
    assert!(acc.add(&[1.0]).is_err());
    assert!(acc.percentile(101.0).is_err());
}

#[test]
fn numpy_linear_percentile_definition() {
    let mut v = vec![4.0, 1.0, 3.0, 2.0];
    // Virtual index p/100·(n−1): 95 % of 3 = 2.85 → 3 + 0.85·(4 − 3).
    assert!((percentile(&mut v, 95.0).unwrap() - 3.85).abs() < 1e-15);
    assert_eq!(percentile(&mut v, 0.0).unwrap(), 1.0);
    assert_eq!(percentile(&mut v, 100.0).unwrap(), 4.0);
    assert_eq!(percentile(&mut v, 50.0).unwrap(), 2.5);
}

#[test]
fn bad_input_gets_clear_errors_and_loses_no_data() {
    let mut x = noise(1000, 1);
    x[321] = f64::NAN;
    let err = welch(&x, WelchConfig::new(FS, 100)).unwrap_err();
    assert!(err.to_string().contains("index 321"), "{err}");
    let err = Welch::new(WelchConfig::new(FS, 100).overlap(100)).unwrap_err();
    assert!(err.to_string().contains("overlap"), "{err}");
    let mut w = Welch::new(WelchConfig::new(FS, 100)).unwrap();
    w.push(&x[..50]);
    assert_eq!(
        w.psd().unwrap_err(),
        SpectraError::NotEnoughData {
            have: 50,
            need: 100
        }
    );

    // A mismatched pair is refused without disturbing what was already pushed.
    let (a, b) = (noise(400, 2), noise(400, 3));
    let mut good = CrossWelch::new(WelchConfig::new(FS, 100), "V").unwrap();
    good.push(&a, &b).unwrap();
    let mut with_bad = CrossWelch::new(WelchConfig::new(FS, 100), "V").unwrap();
    with_bad.push(&a[..200], &b[..200]).unwrap();
    assert_eq!(
        with_bad.push(&a[200..], &b[200..300]).unwrap_err(),
        SpectraError::LengthMismatch {
            first: 200,
            second: 100
        }
    );
    with_bad.push(&a[200..], &b[200..]).unwrap();
    assert_eq!(with_bad.csd().unwrap(), good.csd().unwrap());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn cross_welch_does_not_depend_on_chunking(
        chunks in proptest::collection::vec(0usize..400, 1..30),
        seed in any::<u64>(),
        median in any::<bool>(),
    ) {
        let n = 2000;
        let (x, y) = (noise(n, seed), noise(n, seed ^ 0xABCDEF));
        let avg = if median { bpc_daq::spectra::Average::Median } else { bpc_daq::spectra::Average::Mean };
        let cfg = WelchConfig::new(FS, 128).overlap(96).average(avg);
        let mut one = CrossWelch::new(cfg.clone(), "V").unwrap();
        one.push(&x, &y).unwrap();
        let mut many = CrossWelch::new(cfg, "V").unwrap();
        let mut pos = 0;
        for c in chunks.iter().cycle() {
            if pos >= n { break; }
            let end = (pos + c).min(n);
            many.push(&x[pos..end], &y[pos..end]).unwrap();
            pos = end;
            if *c == 0 && chunks.iter().all(|c| *c == 0) { many.push(&x[pos..], &y[pos..]).unwrap(); pos = n; }
        }
        prop_assert_eq!(one.csd().unwrap(), many.csd().unwrap());
        prop_assert_eq!(one.coherence().unwrap(), many.coherence().unwrap());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The one-pass percentile keeps only the values its two order statistics can be; whatever
    /// the percentile, the record length and the rejected segments, it gives exactly what the
    /// stored spectrogram gives.
    #[test]
    fn one_pass_percentile_equals_the_stored_spectrogram(
        n in 64usize..1500,
        p in prop_oneof![Just(0.0), Just(50.0), Just(95.0), Just(100.0), 0.0f64..=100.0],
        glitches in proptest::collection::vec(0usize..1500, 0..4),
        seed in any::<u64>(),
    ) {
        use bpc_daq::spectra::spectrogram::{percentile_spectrum, spectrogram};
        let mut x = noise(n, seed);
        for g in glitches.iter().filter(|g| **g < n) {
            x[*g] = f64::NAN;
        }
        let cfg = WelchConfig::new(FS, 32).overlap(16);
        let sg = spectrogram(&x, cfg.clone()).unwrap();
        let one = percentile_spectrum(&x, cfg, p).unwrap();
        let (want_p, want_m) = (sg.percentile(p).unwrap(), sg.mean());
        for k in 0..want_p.value.len() {
            prop_assert!(
                one.percentile.value[k].to_bits() == want_p.value[k].to_bits(),
                "p {} bin {}: {} against {}", p, k, one.percentile.value[k], want_p.value[k]
            );
            prop_assert!(one.mean.value[k].to_bits() == want_m.value[k].to_bits(), "mean bin {}", k);
        }
    }
}

#[test]
fn a_glitch_costs_only_the_segments_it_touches() {
    use bpc_daq::spectra::spectrogram::SpectrogramStream;
    let clean = noise(2000, 11);
    let mut glitched = clean.clone();
    glitched[321] = f64::INFINITY;
    let cfg = WelchConfig::new(FS, 100); // step 50: segments starting at 250 and 300 hold 321
    let mut w = Welch::new(cfg.clone()).unwrap();
    w.push(&glitched);
    assert_eq!(w.rejected_segments(), 2);
    let mut all_bad = Welch::new(WelchConfig::new(FS, 100)).unwrap();
    all_bad.push(&[f64::NAN; 150]);
    assert_eq!(
        all_bad.psd().unwrap_err(),
        SpectraError::AllSegmentsRejected { rejected: 2 }
    );
    assert_eq!(w.averages(), 39 - 2);
    // Same as averaging the clean segments except those two.
    let mut cols = Vec::new();
    SpectrogramStream::new(cfg)
        .unwrap()
        .push(&clean, |_, c| cols.push(c.to_vec()));
    let kept: Vec<&Vec<f64>> = cols
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 5 && *i != 6)
        .map(|(_, c)| c)
        .collect();
    let psd = w.psd().unwrap();
    for k in 0..psd.value.len() {
        let want = kept.iter().map(|c| c[k]).sum::<f64>() / kept.len() as f64;
        assert!((psd.value[k] - want).abs() <= 1e-12 * want, "bin {k}");
    }
    // The stored spectrogram keeps the two slots as NaN; its mean and percentiles leave them out.
    let sg =
        bpc_daq::spectra::spectrogram::spectrogram(&glitched, WelchConfig::new(FS, 100)).unwrap();
    assert_eq!(sg.segments(), 39);
    assert!(sg.column(5).iter().chain(&sg.column(6)).all(|v| v.is_nan()));
    let (mean, median) = (sg.mean(), sg.percentile(50.0).unwrap());
    for k in 0..psd.value.len() {
        let want = psd.value[k];
        assert!(
            (mean.value[k] - want).abs() <= 1e-12 * want,
            "mean, bin {k}"
        );
        let mut v: Vec<f64> = kept.iter().map(|c| c[k]).collect();
        v.sort_by(f64::total_cmp);
        let want = v[v.len() / 2]; // 37 values: the middle one
        assert_eq!(median.value[k], want, "median, bin {k}");
    }
}

#[test]
fn h1_and_coherence_recover_a_known_filter() {
    use bpc_daq::filter::AnalogZpk;
    use num_complex::Complex64;
    let w = 2.0 * std::f64::consts::PI;
    // Second-order lowpass at 80 Hz, Q = 2, DC gain 2.
    let (f0, q) = (80.0, 2.0);
    let p = Complex64::new(
        -w * f0 / (2.0 * q),
        w * f0 * (1.0 - 1.0 / (4.0 * q * q)).sqrt(),
    );
    let k = 2.0 * (p * p.conj()).re;
    let sos = AnalogZpk::new(vec![], vec![p, p.conj()], k)
        .unwrap()
        .bilinear(FS, None)
        .unwrap()
        .to_sos()
        .unwrap();
    let x = noise(200_000, 5);
    let mut c = sos.cascade().unwrap();
    let y: Vec<f64> = x.iter().map(|v| c.process(*v)).collect();
    let mut cw = CrossWelch::new(WelchConfig::new(FS, 1000), "V").unwrap();
    cw.push(&x, &y).unwrap();
    let h = cw.transfer_function().unwrap();
    let coh = cw.coherence().unwrap();
    assert_eq!(h.units.to_string(), "V/V");
    for (i, f) in h.frequency_hz.iter().enumerate() {
        if *f < 1.0 || *f > 300.0 {
            continue;
        }
        let want = sos.response(*f);
        // Noise-free system: the only error is window leakage of the 1000-sample segments,
        // far below 1 % for a response this smooth (Δf = 1 Hz, resonance width ≈ 40 Hz).
        let rel = (h.value[i] - want).norm() / want.norm();
        assert!(
            rel < 1e-2,
            "f = {f} Hz: H1 {} vs {want} ({rel:e})",
            h.value[i]
        );
        // Coherence of a noise-free system falls short of 1 only by the part of the response
        // that crosses segment boundaries, of order τ/T = (2Q/ω0)/1 s ≈ 0.008.
        assert!(coh.value[i] > 0.99, "coherence {} at {f} Hz", coh.value[i]);
    }
}

#[test]
fn channels_on_every_core_give_what_they_give_one_by_one() {
    use bpc_daq::spectra::spectrogram::{percentile_spectra, percentile_spectrum};
    let xs: Vec<Vec<f64>> = (0..5)
        .map(|c| noise(3000 + 500 * c, 40 + c as u64))
        .collect();
    let short = noise(20, 9);
    let cfg = WelchConfig::new(FS, 64);
    let mut jobs: Vec<(&[f64], WelchConfig)> =
        xs.iter().map(|x| (x.as_slice(), cfg.clone())).collect();
    jobs.insert(2, (short.as_slice(), cfg.clone()));
    let got = percentile_spectra(&jobs, 90.0);
    assert_eq!(got.len(), jobs.len());
    for ((x, c), r) in jobs.iter().zip(&got) {
        assert_eq!(r, &percentile_spectrum(x, c.clone(), 90.0));
    }
    assert_eq!(
        got[2],
        Err(SpectraError::NotEnoughData { have: 20, need: 64 }),
        "the short channel's error, at its place"
    );
}

#[test]
fn welch_of_channels_on_every_core_is_welch_of_each() {
    use bpc_daq::spectra::{welch, welch_spectra};
    let xs: Vec<Vec<f64>> = (0..5)
        .map(|c| noise(3000 + 700 * c, 60 + c as u64))
        .collect();
    let short = noise(30, 11);
    let mut bad = noise(2000, 12);
    bad[17] = f64::NAN;
    let cfg = WelchConfig::new(FS, 128).overlap(32);
    let mut jobs: Vec<(&[f64], WelchConfig)> = xs
        .iter()
        .enumerate()
        .map(|(i, x)| (x.as_slice(), cfg.clone().overlap(16 * i)))
        .collect();
    jobs.insert(1, (short.as_slice(), cfg.clone()));
    jobs.push((bad.as_slice(), cfg.clone()));
    let got = welch_spectra(&jobs);
    assert_eq!(got.len(), jobs.len());
    for ((x, c), r) in jobs.iter().zip(&got) {
        assert_eq!(r, &welch(x, c.clone()), "bit for bit, error for error");
    }
    assert_eq!(
        got[1],
        Err(SpectraError::NotEnoughData {
            have: 30,
            need: 128
        }),
        "the short channel's error, at its place"
    );
    assert!(
        got.last().unwrap().is_err(),
        "the channel with a NaN is refused"
    );
    assert!(got[0].is_ok() && got[5].is_ok());
}

#[test]
fn a_long_record_on_two_threads_is_the_streamed_estimate_bit_for_bit() {
    use bpc_daq::spectra::{Average, Welch, welch, welch_spectra};
    // 600 segments of 4096 (2.4 M samples of work): long enough for `welch` to share them.
    let x = noise(4096 * 300 + 2048 + 777, 91);
    for (cfg, what) in [
        (WelchConfig::new(FS, 4096), "mean, half overlap"),
        (
            WelchConfig::new(FS, 4096)
                .overlap(1024)
                .average(Average::Median),
            "median, quarter overlap",
        ),
    ] {
        let mut streamed = Welch::new(cfg.clone()).unwrap();
        for chunk in x.chunks(10_007) {
            streamed.push(chunk);
        }
        let want = streamed.psd().unwrap();
        let got = welch(&x, cfg.clone()).unwrap();
        assert_eq!(got, want, "{what}: one-shot against streamed");
        assert_eq!(
            welch_spectra(&[(x.as_slice(), cfg)]).remove(0).unwrap(),
            want,
            "{what}: one channel through welch_spectra"
        );
    }
}
