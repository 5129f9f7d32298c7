//! The closed-form quadrant response against a direct numerical 2-D integration of
//! the Gaussian intensity over the four segments (composite Gauss–Legendre in both
//! directions, no erf anywhere), at offsets from zero to well beyond the linear
//! range, for round and astigmatic spots and both normalisations.

use bpc_sim::optics::qpd::{Normalisation, Qpd, Spot, gapless_slope_per_m};

const EOS: Qpd = Qpd {
    half_size_m: 3.9e-3,
    half_gap_m: 100e-6,
};

/// Gauss–Legendre nodes and weights on [-1, 1] by Newton iteration on P_n.
fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let k = k as f64;
                    let p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// Composite rule on [lo, hi]: `pieces` panels of an n-point rule.
fn nodes(lo: f64, hi: f64, pieces: usize, rule: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let h = (hi - lo) / pieces as f64;
    (0..pieces)
        .flat_map(|p| {
            let mid = lo + (p as f64 + 0.5) * h;
            rule.iter()
                .map(move |&(x, w)| (mid + 0.5 * h * x, 0.5 * h * w))
        })
        .collect()
}

/// Power on the four segments (paper numbering), as fractions of the total, by
/// integrating I(x, y) = 2/(π wx wy) exp(-2(x-x0)²/wx² - 2(y-y0)²/wy²) in 2-D.
fn integrate(q: Qpd, s: Spot) -> [f64; 4] {
    let rule = gauss_legendre(12);
    let (a, b) = (q.half_size_m, q.half_gap_m);
    let pos = nodes(b, a, 48, &rule);
    let neg = nodes(-a, -b, 48, &rule);
    let intensity = |x: f64, y: f64| {
        2.0 / (std::f64::consts::PI * s.wx_m * s.wy_m)
            * (-2.0 * (x - s.x_m).powi(2) / (s.wx_m * s.wx_m)
                - 2.0 * (y - s.y_m).powi(2) / (s.wy_m * s.wy_m))
                .exp()
    };
    let seg = |xs: &[(f64, f64)], ys: &[(f64, f64)]| {
        let mut total = 0.0;
        for &(x, wx) in xs {
            for &(y, wy) in ys {
                total += wx * wy * intensity(x, y);
            }
        }
        total
    };
    [
        seg(&pos, &pos),
        seg(&pos, &neg),
        seg(&neg, &neg),
        seg(&neg, &pos),
    ]
}

fn numeric_response(q: Qpd, s: Spot, norm: Normalisation) -> (f64, f64) {
    let [s1, s2, s3, s4] = integrate(q, s);
    let sum = s1 + s2 + s3 + s4;
    let d = match norm {
        Normalisation::IncidentPower => 1.0,
        Normalisation::MeasuredSum => sum,
    };
    (((s1 + s2) - (s3 + s4)) / d, ((s1 + s4) - (s2 + s3)) / d)
}

#[test]
fn segment_powers_match_the_2d_integral_far_beyond_the_linear_range() {
    // The 10 % linear range of an 800 µm spot is ~255 µm; go to 2.5 mm, and off
    // both axes at once, round and astigmatic.
    let spots = [
        Spot::round(0.0, 0.0, 800e-6),
        Spot::round(40e-6, 0.0, 800e-6),
        Spot::round(255e-6, -120e-6, 800e-6),
        Spot::round(-1.1e-3, 0.7e-3, 800e-6),
        Spot::round(2.5e-3, 0.0, 800e-6),
        Spot {
            x_m: 300e-6,
            y_m: -450e-6,
            wx_m: 627e-6,
            wy_m: 800e-6,
        },
        Spot {
            x_m: -3.0e-3,
            y_m: 3.5e-3,
            wx_m: 1.5e-3,
            wy_m: 350e-6,
        },
        Spot::round(150e-6, 90e-6, 180e-6),
    ];
    for spot in spots {
        let numeric = integrate(EOS, spot);
        let closed = EOS.signals(spot).segments;
        for i in 0..4 {
            assert!(
                (numeric[i] - closed[i]).abs() < 1e-11,
                "segment {} of {spot:?}: numeric {} closed {}",
                i + 1,
                numeric[i],
                closed[i]
            );
        }
        for norm in [Normalisation::IncidentPower, Normalisation::MeasuredSum] {
            let (hn, vn) = numeric_response(EOS, spot, norm);
            let (hc, vc) = EOS.response(spot, norm);
            assert!(
                (hn - hc).abs() < 1e-10 && (vn - vc).abs() < 1e-10,
                "{spot:?} {norm:?}"
            );
        }
    }
}

#[test]
fn slope_matches_a_finite_difference_of_the_2d_integral() {
    for (w_along, w_across) in [
        (800e-6, 800e-6),
        (627e-6, 800e-6),
        (352e-6, 352e-6),
        (2e-3, 1e-3),
    ] {
        for norm in [Normalisation::IncidentPower, Normalisation::MeasuredSum] {
            let h = 1e-3 * w_along;
            let at = |x: f64| {
                let spot = Spot {
                    x_m: x,
                    y_m: 0.0,
                    wx_m: w_along,
                    wy_m: w_across,
                };
                numeric_response(EOS, spot, norm).0
            };
            // Central difference of an odd function; error O(h²) ~ 1e-6 relative.
            let numeric = (at(h) - at(-h)) / (2.0 * h);
            let closed = EOS.slope_per_m(w_along, w_across, norm);
            assert!(
                ((numeric - closed) / closed).abs() < 1e-5,
                "w = {w_along}, {norm:?}: numeric {numeric}, closed {closed}"
            );
        }
    }
}

#[test]
fn the_power_normalised_slope_peaks_near_352_micrometres() {
    // Erratum E3 (ARCHITECTURE.md): for a = 3.9 mm and 2b = 200 µm the slope peaks near
    // w ≈ 352 µm (not at the paper's 0.8-1 mm).
    let (w, s) = EOS.optimal_radius_m();
    assert!((w - 352e-6).abs() < 1e-6, "optimum at {w}");
    // It is a maximum of the numerically integrated response as well.
    let num_slope = |w: f64| {
        let h = 1e-3 * w;
        let at = |x| numeric_response(EOS, Spot::round(x, 0.0, w), Normalisation::IncidentPower).0;
        (at(h) - at(-h)) / (2.0 * h)
    };
    assert!(num_slope(w) > num_slope(0.9 * w) && num_slope(w) > num_slope(1.1 * w));
    assert!((num_slope(w) - s).abs() / s < 1e-5);
    // And the gap costs sensitivity there: well below the gap-less 2√(2/π)/w.
    assert!(s < 0.5 * gapless_slope_per_m(w));
}

#[test]
fn linear_range_is_where_the_integral_falls_one_and_ten_percent_below_linear() {
    for (w, norm) in [
        (800e-6, Normalisation::MeasuredSum),
        (800e-6, Normalisation::IncidentPower),
        (627e-6, Normalisation::MeasuredSum),
        (1.5e-3, Normalisation::IncidentPower),
    ] {
        let h = 1e-3 * w;
        let at = |x| numeric_response(EOS, Spot::round(x, 0.0, w), norm).0;
        let slope = (at(h) - at(-h)) / (2.0 * h);
        for fraction in [0.01, 0.1] {
            let x = EOS
                .linear_range_m(w, w, norm, fraction)
                .expect("a Gaussian spot saturates before the edge");
            let ratio = at(x) / (slope * x);
            assert!(
                (ratio - (1.0 - fraction)).abs() < 1e-5,
                "w {w} {norm:?} {fraction}: ratio {ratio} at {x}"
            );
            // And it is the first such offset: at 95 % of it the deficit is smaller.
            assert!(at(0.95 * x) / (slope * 0.95 * x) > 1.0 - fraction);
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

    /// Symmetries any quadrant must have: mirror the spot and the signal flips;
    /// no light is created; normalised signals stay within ±1.
    #[test]
    fn symmetry_and_bounds(
        x in -6e-3..6e-3f64, y in -6e-3..6e-3f64,
        wx in 50e-6..3e-3f64, wy in 50e-6..3e-3f64,
    ) {
        let s = Spot { x_m: x, y_m: y, wx_m: wx, wy_m: wy };
        let m = Spot { x_m: -x, ..s };
        let sig = EOS.signals(s);
        proptest::prop_assert!(sig.sum() <= 1.0 + 1e-15 && sig.segments.iter().all(|&p| p >= 0.0));
        let (h, v) = EOS.response(s, Normalisation::IncidentPower);
        let (hm, vm) = EOS.response(m, Normalisation::IncidentPower);
        proptest::prop_assert!((h + hm).abs() < 1e-15 && (v - vm).abs() < 1e-15);
        proptest::prop_assert!(h.abs() <= 1.0 && v.abs() <= 1.0);
        if sig.sum() > 1e-12 {
            let (hs, vs) = EOS.response(s, Normalisation::MeasuredSum);
            proptest::prop_assert!(hs.abs() <= 1.0 + 1e-9 && vs.abs() <= 1.0 + 1e-9);
            proptest::prop_assert!(hs * x >= 0.0);
        }
    }
}
