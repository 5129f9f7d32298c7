//! Quadrant photodiode: the exact response of a Gaussian spot on four segments
//! separated by a gap, for any spot position (not only small offsets).
//!
//! Geometry (paper §III.A.1, with the paper's errata E1–E9, ARCHITECTURE.md): each segment spans
//! `b..a` from the centre in both directions, so the detector is `2a` wide and the
//! gap between segments is `2b`. The intensity of a spot of radii `(w_x, w_y)`
//! centred at `(x0, y0)` is `2P/(π w_x w_y) exp(-2(x-x0)²/w_x² - 2(y-y0)²/w_y²)`
//! (the paper's `(x+y)²` is a typo). It separates into the two axes, so the power
//! on a segment is `P · F_x · F_y` with `F` the fraction of a 1-D Gaussian in an
//! interval, `½[erf(√2(u2-x0)/w) - erf(√2(u1-x0)/w)]`.
//!
//! Segments are numbered as in the paper: 1 `(+x, +y)`, 2 `(+x, -y)`,
//! 3 `(-x, -y)`, 4 `(-x, +y)`. A spot moved to `+x` puts more light on the `+x`
//! segments, so the horizontal signal `(1+2) - (3+4)` grows with `x0` (the paper's
//! linearised slope has the wrong sign).
//!
//! Two normalisations exist and give different slopes:
//! - [`Normalisation::IncidentPower`]: difference / incident power `P` (the
//!   paper's `S/(α I0)`); the gap throws light away, so the slope is *lower* than
//!   the gap-less `2√(2/π)/w`, and it peaks at a finite `w` (≈ 352 µm for
//!   `a` = 3.9 mm, `2b` = 200 µm).
//! - [`Normalisation::MeasuredSum`]: difference / sum of the four segments, which
//!   is what a readout computes. The light lost in the gap is lost from the sum
//!   too, so the slope is *higher* than the gap-less one and keeps growing as the
//!   spot shrinks towards the gap (while the sum itself collapses).
//!
//! The plant evaluates this at every sample, so the error functions come from
//! the table of [`super::erf`] (≤ 1.5 ulp + 4e-18 of the exact values, a few ns
//! each) rather than `libm`; each interval is a difference of two `erfc` when it lies
//! on one side of the spot centre (so tails keep absolute accuracy) and a sum of
//! two `erf` when it contains it. Every segment fraction agrees with the same
//! formulas on `libm` to ≤ 3e-16 absolute, about two ulps of values near 1, and
//! far better for small values (tested below).
//!
//! The usual case, a spot well inside the detector, needs only the four inner
//! edges: [`Qpd::signals`] computes them and the check for that case with the
//! two axes in the two lanes of `wide::f64x2`, evaluates the four edges in the
//! lanes of one `f64x4` ([`ErfTable::half_erf_erfc_x4`]) and forms the four
//! products lane-parallel; every operation is the scalar one in the scalar order
//! (no FMA), so the bits are those of the general formula on every machine. When
//! the centre is in the gap on both axes (the plant's case) every segment lies
//! beyond its inner edge, each fraction is an `erfc/2`, and the `erf` half of
//! the table evaluation is skipped.
//! [`Qpd::signals_pair`] does the bench's two spots (near and far field) in one
//! call, the same bits as two calls.

use std::f64::consts::PI;

use wide::bytemuck::cast;
use wide::{f64x2, f64x4};

use super::erf::{ErfTable, NODES_PER_UNIT, ZERO_TAIL_STEPS};

/// How a difference signal is normalised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Normalisation {
    /// Divided by the incident power on the detector.
    IncidentPower,
    /// Divided by the measured sum of the four segments.
    MeasuredSum,
}

impl Normalisation {
    /// Short name used in bench files and reports: `power` or `sum`.
    pub fn name(self) -> &'static str {
        match self {
            Normalisation::IncidentPower => "power",
            Normalisation::MeasuredSum => "sum",
        }
    }
}

/// A spot on the detector: centre and radii.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spot {
    /// Horizontal position of the centre, m.
    pub x_m: f64,
    /// Vertical position of the centre, m.
    pub y_m: f64,
    /// Horizontal 1/e² radius, m.
    pub wx_m: f64,
    /// Vertical 1/e² radius, m.
    pub wy_m: f64,
}

impl Spot {
    /// A round spot of radius `w_m` centred at `(x_m, y_m)`.
    pub fn round(x_m: f64, y_m: f64, w_m: f64) -> Self {
        Spot {
            x_m,
            y_m,
            wx_m: w_m,
            wy_m: w_m,
        }
    }
}

/// Signals of the four segments, as fractions of the incident power.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpdSignals {
    /// Power on segments 1..4 (paper numbering), fractions of the incident power.
    pub segments: [f64; 4],
}

impl QpdSignals {
    /// Horizontal difference `(1+2) - (3+4)`.
    pub fn horizontal(&self) -> f64 {
        let [s1, s2, s3, s4] = self.segments;
        (s1 + s2) - (s3 + s4)
    }

    /// Vertical difference `(1+4) - (2+3)`.
    pub fn vertical(&self) -> f64 {
        let [s1, s2, s3, s4] = self.segments;
        (s1 + s4) - (s2 + s3)
    }

    /// Sum of the four segments.
    pub fn sum(&self) -> f64 {
        self.segments.iter().sum()
    }

    /// Normalised `(horizontal, vertical)`; with [`Normalisation::MeasuredSum`] a
    /// spot with no light on the detector gives `(NaN, NaN)`.
    pub fn normalised(&self, norm: Normalisation) -> (f64, f64) {
        let denom = match norm {
            Normalisation::IncidentPower => 1.0,
            Normalisation::MeasuredSum => self.sum(),
        };
        (self.horizontal() / denom, self.vertical() / denom)
    }
}

/// The detector geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Qpd {
    /// `a`: outer edge of each segment from the centre, m.
    pub half_size_m: f64,
    /// `b`: inner edge of each segment from the centre (half the gap), m.
    pub half_gap_m: f64,
}

/// Fraction of a unit 1-D Gaussian in `[u1, u2]` (`u1 < u2`) from the scaled
/// ends `t1 = √2(u1 - c)/w`, `t2 = √2(u2 - c)/w` and `(erf, erfc)/2` at `|t1|`,
/// `|t2|` (halves: the fraction is half a difference of `erf`). An interval on
/// one side of the centre is a difference of two `erfc` (no cancellation in the
/// tails: absolute accuracy ~1e-16 even when both ends are far out), one that
/// contains the centre a sum of two `erf`.
#[inline(always)]
fn interval_fraction_from(t1: f64, t2: f64, end1: (f64, f64), end2: (f64, f64)) -> f64 {
    let ((erf1, erfc1), (erf2, erfc2)) = (end1, end2);
    if t1 >= 0.0 {
        erfc1 - erfc2
    } else if t2 <= 0.0 {
        erfc2 - erfc1
    } else {
        erf1 + erf2
    }
}

/// Fraction of a unit 1-D Gaussian of radius `w` centred at `c` that falls in
/// `[u1, u2]` (absolute accuracy better than 2e-16). For the slow paths (slopes,
/// ranges); [`Qpd::signals`] uses the same formulas, inlined.
fn interval_fraction(u1: f64, u2: f64, c: f64, w: f64) -> f64 {
    let erf = ErfTable::get();
    let k = (std::f64::consts::SQRT_2 * NODES_PER_UNIT) / w;
    let (t1, t2) = (k * (u1 - c), k * (u2 - c));
    interval_fraction_from(
        t1,
        t2,
        erf.half_erf_erfc_steps(t1.abs()),
        erf.half_erf_erfc_steps(t2.abs()),
    )
}

/// The scaled inner edges of a spot's segments, in units of the erf table's
/// node spacing, lanes `[x, y]`: `plus = k(b − c)` (inner edge of the `+`
/// segment), `minus = k(−b − c)` (of the `−` segment), `k = √2/w` times the
/// table's scale; and which fast path the spot takes.
#[derive(Clone, Copy)]
struct InnerEdges {
    plus: f64x2,
    minus: f64x2,
    /// Bits 0–1: the usual case on axis x, y (see [`Qpd::inner_edges`]); bits
    /// 2–3: every segment of axis x, y lies beyond its inner edge from the
    /// centre (`plus ≥ 0`, `minus ≤ 0`: the centre is in the gap).
    case: u32,
}

impl InnerEdges {
    /// Both axes in the usual case.
    #[inline(always)]
    fn usual(self) -> bool {
        self.case & 0b11 == 0b11
    }

    /// The usual case with the centre in the gap on both axes: every fraction
    /// is an `erfc/2`.
    #[inline(always)]
    fn in_gap(self) -> bool {
        self.case == 0b1111
    }
}

/// The segments of a spot in the usual case (see [`Qpd::inner_edges`]): each
/// fraction is that of `axis_fractions` with `(erf, erfc)/2 = (1/2, 0)` at the
/// outer edges, `erfc/2 − 0` (which is `erfc/2`) when the segment lies on one
/// side of the centre, `erf/2 + 1/2` when it contains it.
#[inline(always)]
fn usual_segments(erf: ErfTable, t: InnerEdges) -> QpdSignals {
    let s: f64x4 = cast([t.plus.abs(), t.minus.abs()]);
    let (e, c) = erf.half_erf_erfc_x4(s);
    let ([e_plus, e_minus], [c_plus, c_minus]): ([f64x2; 2], [f64x2; 2]) = (cast(e), cast(c));
    // A segment lies beyond its inner edge from the centre when t ≥ 0 for `+`,
    // t ≤ 0 for `−`.
    let half = f64x2::splat(0.5);
    let plus = t.plus.simd_ge(f64x2::ZERO).select(c_plus, e_plus + half);
    let minus = t.minus.simd_le(f64x2::ZERO).select(c_minus, e_minus + half);
    segments_of(plus, minus)
}

/// [`usual_segments`] of a spot whose centre is in the gap on both axes (the
/// plant's case): every lane takes the `erfc/2` branch, so only that half of
/// the table evaluation is needed (the same bits).
#[inline(always)]
fn in_gap_segments(erf: ErfTable, t: InnerEdges) -> QpdSignals {
    let s: f64x4 = cast([t.plus.abs(), t.minus.abs()]);
    let [plus, minus]: [f64x2; 2] = cast(erf.half_erfc_x4(s));
    segments_of(plus, minus)
}

/// The four segments from the fractions `plus = [xp, yp]`, `minus = [xm, ym]`:
/// `[xp·yp, xp·ym, xm·ym, xm·yp]`.
#[inline(always)]
fn segments_of(plus: f64x2, minus: f64x2) -> QpdSignals {
    let ([xp, yp], [xm, ym]) = (plus.to_array(), minus.to_array());
    let first = f64x2::splat(xp) * f64x2::new([yp, ym]);
    let second = f64x2::splat(xm) * f64x2::new([ym, yp]);
    let ([s1, s2], [s3, s4]) = (first.to_array(), second.to_array());
    QpdSignals {
        segments: [s1, s2, s3, s4],
    }
}

/// The gap-less, small-offset slope `2√(2/π)/w` of a normalised difference, 1/m.
pub fn gapless_slope_per_m(w_m: f64) -> f64 {
    2.0 * (2.0 / PI).sqrt() / w_m
}

impl Qpd {
    /// Fractions of a 1-D Gaussian on the `+` segment (`b..a`) and on the `-`
    /// segment (`-a..-b`). The usual case, a spot well inside the detector, has
    /// both outer edges past the table's cutoff (`erf = 1`, `erfc = 0` exactly
    /// there), so it needs only the two inner edges: two independent table
    /// evaluations (one predictable branch). The result is bit for bit that of
    /// the general formula below it, which evaluates all four edges.
    #[inline(always)]
    fn axis_fractions(&self, erf: ErfTable, centre_m: f64, w_m: f64) -> (f64, f64) {
        let (a, b) = (self.half_size_m, self.half_gap_m);
        // Scaled ends in units of the table's node spacing (√2/w times a power
        // of two: the same bits as scaling √2(u - c)/w afterwards): inner and
        // outer edge of `+`, outer and inner edge of `-`.
        let k = (std::f64::consts::SQRT_2 * NODES_PER_UNIT) / w_m;
        let (t0, t1) = (k * (b - centre_m), k * (a - centre_m));
        let (t2, t3) = (k * (-a - centre_m), k * (-b - centre_m));
        // Both outer edges where the table gives exactly (1, 0):
        // min(t1, -t2) = k(a - |c|), exactly.
        if k * (a - centre_m.abs()) >= ZERO_TAIL_STEPS {
            let (erf0, erfc0) = erf.half_erf_erfc_steps(t0.abs());
            let (erf3, erfc3) = erf.half_erf_erfc_steps(t3.abs());
            // `interval_fraction_from` with (erf, erfc)/2 = (1/2, 0) at the
            // outer edges; `[t0, t1]` cannot lie left of the centre, nor
            // `[t2, t3]` right of it.
            let plus = if t0 >= 0.0 { erfc0 - 0.0 } else { erf0 + 0.5 };
            let minus = if t3 <= 0.0 { erfc3 - 0.0 } else { 0.5 + erf3 };
            return (plus, minus);
        }
        let e0 = erf.half_erf_erfc_steps(t0.abs());
        let e1 = erf.half_erf_erfc_steps(t1.abs());
        let e2 = erf.half_erf_erfc_steps(t2.abs());
        let e3 = erf.half_erf_erfc_steps(t3.abs());
        (
            interval_fraction_from(t0, t1, e0, e1),
            interval_fraction_from(t2, t3, e2, e3),
        )
    }

    /// The four segment signals computed the straightforward way: each interval
    /// fraction from `libm`'s erf (or erfc in a tail, where erf would cancel),
    /// `erfc` taken as 0 beyond 6 (below 2.2e-17). Without the table, about twice
    /// as slow as [`Qpd::signals`]: the reference its tests compare with and the
    /// peer its benchmarks measure against.
    pub fn signals_on_libm(&self, spot: Spot) -> QpdSignals {
        let erfc_abs = |t: f64| if t >= 6.0 { 0.0 } else { libm::erfc(t) };
        let fraction = |u1: f64, u2: f64, c: f64, w: f64| {
            let k = std::f64::consts::SQRT_2 / w;
            let (t1, t2) = (k * (u1 - c), k * (u2 - c));
            if t1 >= 0.0 {
                0.5 * (erfc_abs(t1) - erfc_abs(t2))
            } else if t2 <= 0.0 {
                0.5 * (erfc_abs(-t2) - erfc_abs(-t1))
            } else {
                0.5 * (libm::erf(t2) - libm::erf(t1))
            }
        };
        let (a, b) = (self.half_size_m, self.half_gap_m);
        let (xp, xm) = (
            fraction(b, a, spot.x_m, spot.wx_m),
            fraction(-a, -b, spot.x_m, spot.wx_m),
        );
        let (yp, ym) = (
            fraction(b, a, spot.y_m, spot.wy_m),
            fraction(-a, -b, spot.y_m, spot.wy_m),
        );
        QpdSignals {
            segments: [xp * yp, xp * ym, xm * ym, xm * yp],
        }
    }

    /// The four segment signals for a spot. A spot well inside the detector
    /// (the plant's case) costs one branch and four table evaluations; any other
    /// spot up to eight, axis by axis.
    #[inline]
    pub fn signals(&self, spot: Spot) -> QpdSignals {
        // The fields go in registers, through a call: the usual case pairs x
        // with y in SIMD registers, and a caller that holds the spot in memory
        // (stored field by field) would otherwise have the pair loaded as one
        // 16-byte word, which stalls on the store forwarding (measured: 25 ns
        // a spot instead of 12 in `plant_throughput`'s quadrant line).
        self.signals_of(spot.x_m, spot.y_m, spot.wx_m, spot.wy_m)
    }

    /// [`Qpd::signals`] of a spot given by its fields.
    #[inline(never)]
    fn signals_of(&self, cx: f64, cy: f64, wx: f64, wy: f64) -> QpdSignals {
        let t = self.inner_edges(cx, cy, wx, wy);
        if t.in_gap() {
            return in_gap_segments(ErfTable::get(), t);
        }
        if t.usual() {
            return usual_segments(ErfTable::get(), t);
        }
        self.signals_by_axis(cx, cy, wx, wy)
    }

    /// [`Qpd::signals`] of two spots (the bench's near and far field), bit for
    /// bit the same as two calls, in one pass: one branch for both when both are
    /// well inside the detector, and the lane arithmetic of the two side by side,
    /// inlined into the caller. Made for a caller that computes the spots in
    /// registers (as the plant does); one that holds them in memory, stored field
    /// by field, is better served by two [`Qpd::signals`] (see there).
    #[inline]
    pub fn signals_pair(&self, first: Spot, second: Spot) -> [QpdSignals; 2] {
        let t1 = self.inner_edges(first.x_m, first.y_m, first.wx_m, first.wy_m);
        let t2 = self.inner_edges(second.x_m, second.y_m, second.wx_m, second.wy_m);
        if t1.in_gap() & t2.in_gap() {
            let erf = ErfTable::get();
            return [in_gap_segments(erf, t1), in_gap_segments(erf, t2)];
        }
        if t1.usual() & t2.usual() {
            let erf = ErfTable::get();
            return [usual_segments(erf, t1), usual_segments(erf, t2)];
        }
        self.signals_pair_apart(first, second)
    }

    /// [`Qpd::signals_pair`] when a spot is not in the usual case: out of line.
    #[inline(never)]
    fn signals_pair_apart(&self, first: Spot, second: Spot) -> [QpdSignals; 2] {
        [self.signals(first), self.signals(second)]
    }

    /// The scaled inner edges of a spot's segments (see [`InnerEdges`]), and
    /// per axis whether it is in the usual case of [`Qpd::axis_fractions`]: both
    /// outer edges past the table (`min(t_outer) = k(a − |c|)`, exactly) and
    /// both inner edges in it. The same arithmetic as `axis_fractions`, the two
    /// axes in the two lanes.
    #[inline(always)]
    fn inner_edges(&self, cx: f64, cy: f64, wx: f64, wy: f64) -> InnerEdges {
        let (a, b) = (self.half_size_m, self.half_gap_m);
        let c = f64x2::new([cx, cy]);
        let k = f64x2::splat(std::f64::consts::SQRT_2 * NODES_PER_UNIT) / f64x2::new([wx, wy]);
        let plus = k * (f64x2::splat(b) - c);
        let minus = k * (f64x2::splat(-b) - c);
        let zero_tail = f64x2::splat(ZERO_TAIL_STEPS);
        let outer = k * (f64x2::splat(a) - c.abs());
        let usual = outer.simd_ge(zero_tail)
            & plus.abs().simd_lt(zero_tail)
            & minus.abs().simd_lt(zero_tail);
        let beyond = plus.simd_ge(f64x2::ZERO) & minus.simd_le(f64x2::ZERO);
        InnerEdges {
            plus,
            minus,
            case: usual.to_bitmask() | (usual & beyond).to_bitmask() << 2,
        }
    }

    /// [`Qpd::signals`] of a spot given by its fields, axis by axis: the
    /// general case, out of line (the usual case does not reach it).
    #[inline(never)]
    fn signals_by_axis(&self, cx: f64, cy: f64, wx: f64, wy: f64) -> QpdSignals {
        let erf = ErfTable::get();
        let (xp, xm) = self.axis_fractions(erf, cx, wx);
        let (yp, ym) = self.axis_fractions(erf, cy, wy);
        QpdSignals {
            segments: [xp * yp, xp * ym, xm * ym, xm * yp],
        }
    }

    /// Normalised `(horizontal, vertical)` response to a spot.
    pub fn response(&self, spot: Spot, norm: Normalisation) -> (f64, f64) {
        self.signals(spot).normalised(norm)
    }

    /// Small-offset slope of the normalised signal along one axis, 1/m, for a
    /// centred spot of radius `w_along_m` along that axis and `w_across_m` across
    /// it (the across radius matters only for the incident-power normalisation).
    ///
    /// With `e(u) = exp(-2u²/w²)`: `d(R-L)/dx0 = 2√(2/π)/w · (e(b) - e(a))` and the
    /// sum of the two halves is `erf(√2a/w) - erf(√2b/w)` in each axis.
    pub fn slope_per_m(&self, w_along_m: f64, w_across_m: f64, norm: Normalisation) -> f64 {
        let (a, b) = (self.half_size_m, self.half_gap_m);
        let e = |u: f64| (-2.0 * u * u / (w_along_m * w_along_m)).exp();
        let d_diff = gapless_slope_per_m(w_along_m) * (e(b) - e(a));
        match norm {
            Normalisation::IncidentPower => {
                let across = interval_fraction(b, a, 0.0, w_across_m)
                    + interval_fraction(-a, -b, 0.0, w_across_m);
                d_diff * across
            }
            Normalisation::MeasuredSum => {
                let along = interval_fraction(b, a, 0.0, w_along_m)
                    + interval_fraction(-a, -b, 0.0, w_along_m);
                d_diff / along
            }
        }
    }

    /// The round-spot radius that maximises the incident-power-normalised slope,
    /// and that slope: `(w_m, slope_per_m)`. (The sum-normalised slope has no
    /// interior maximum: it grows as the spot shrinks into the gap.)
    pub fn optimal_radius_m(&self) -> (f64, f64) {
        let f = |ln_w: f64| {
            let w = ln_w.exp();
            self.slope_per_m(w, w, Normalisation::IncidentPower)
        };
        // Bracket on a log grid from a tenth of the gap to twice the detector size,
        // then refine by golden-section search.
        let (lo, hi) = ((0.1 * self.half_gap_m).ln(), (2.0 * self.half_size_m).ln());
        let n = 200;
        let grid = |i: usize| lo + (hi - lo) * i as f64 / n as f64;
        let best = (0..=n)
            .max_by(|&i, &j| f(grid(i)).total_cmp(&f(grid(j))))
            .unwrap_or(0);
        let (mut l, mut r) = (grid(best.saturating_sub(1)), grid((best + 1).min(n)));
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..100 {
            let (m1, m2) = (r - g * (r - l), l + g * (r - l));
            if f(m1) < f(m2) {
                l = m1;
            } else {
                r = m2;
            }
        }
        let ln_w = 0.5 * (l + r);
        (ln_w.exp(), f(ln_w))
    }

    /// Linear range along one axis: the offset (m, on the detector) at which the
    /// normalised response of a spot moved along that axis first falls `fraction`
    /// (0.01 for 1 %, 0.1 for 10 %) below the linear extrapolation of its
    /// small-offset slope. `None` if it never does before the detector edge.
    pub fn linear_range_m(
        &self,
        w_along_m: f64,
        w_across_m: f64,
        norm: Normalisation,
        fraction: f64,
    ) -> Option<f64> {
        let slope = self.slope_per_m(w_along_m, w_across_m, norm);
        let deficit = |x: f64| {
            let spot = Spot {
                x_m: x,
                y_m: 0.0,
                wx_m: w_along_m,
                wy_m: w_across_m,
            };
            let (h, _) = self.response(spot, norm);
            h / (slope * x) - (1.0 - fraction)
        };
        let step = w_along_m / 400.0;
        let mut prev = step;
        let mut x = step;
        while x <= self.half_size_m {
            if deficit(x) <= 0.0 {
                let (mut l, mut r) = (prev, x);
                for _ in 0..80 {
                    let m = 0.5 * (l + r);
                    if deficit(m) <= 0.0 {
                        r = m;
                    } else {
                        l = m;
                    }
                }
                return Some(0.5 * (l + r));
            }
            prev = x;
            x += step;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const EOS: Qpd = Qpd {
        half_size_m: 3.9e-3,
        half_gap_m: 100e-6,
    };

    #[test]
    fn a_spot_moved_to_plus_x_gives_a_positive_horizontal_signal() {
        let (h, v) = EOS.response(Spot::round(50e-6, 0.0, 800e-6), Normalisation::MeasuredSum);
        assert!(h > 0.0);
        assert!(v.abs() < 1e-15);
        let (_, v) = EOS.response(Spot::round(0.0, -50e-6, 800e-6), Normalisation::MeasuredSum);
        assert!(v < 0.0);
    }

    #[test]
    fn a_centred_spot_loses_exactly_the_light_in_the_gap_cross() {
        // Light outside the segments = 1 - (erf(√2a/w) - erf(√2b/w))² for a round spot.
        let w = 800e-6;
        let s = EOS.signals(Spot::round(0.0, 0.0, w));
        let k = std::f64::consts::SQRT_2 / w;
        let inside = libm::erf(k * EOS.half_size_m) - libm::erf(k * EOS.half_gap_m);
        assert!((s.sum() - inside * inside).abs() < 1e-15);
    }

    #[test]
    fn gap_lowers_the_power_slope_and_raises_the_sum_slope() {
        for w in [300e-6, 627e-6, 800e-6, 1.2e-3] {
            let g = gapless_slope_per_m(w);
            assert!(EOS.slope_per_m(w, w, Normalisation::IncidentPower) < g);
            assert!(EOS.slope_per_m(w, w, Normalisation::MeasuredSum) > g);
        }
        // With no gap and an infinite detector both reduce to 2√(2/π)/w.
        let ideal = Qpd {
            half_size_m: 1.0,
            half_gap_m: 0.0,
        };
        for norm in [Normalisation::IncidentPower, Normalisation::MeasuredSum] {
            let s = ideal.slope_per_m(1e-3, 1e-3, norm);
            assert!((s - gapless_slope_per_m(1e-3)).abs() < 1e-9);
        }
    }

    #[test]
    fn signals_agree_with_the_libm_reference_on_every_segment() {
        // Positions from the centre through the gap and the edges to far off
        // the detector, radii from a fifth of the gap to twice the detector.
        let (a, b) = (EOS.half_size_m, EOS.half_gap_m);
        let mut positions = vec![0.0, 1e-9, b, a, 1.5 * a, 5.0 * a, 0.999 * b, 1.001 * a];
        positions.extend((0..=40).map(|i| 1.6 * a * i as f64 / 40.0));
        positions.extend((-10..=10).map(|i| a + i as f64 * 20e-6));
        positions.extend((-10..=10).map(|i| b + i as f64 * 7e-6));
        let positions: Vec<f64> = positions.iter().flat_map(|&p| [p, -p]).collect();
        let radii = [
            20e-6, 70e-6, 150e-6, 352e-6, 692e-6, 800e-6, 1.5e-3, 4e-3, 8e-3,
        ];
        let mut worst = 0.0f64;
        let mut cases = 0;
        for (i, &x) in positions.iter().enumerate() {
            // y from the same list, shifted, so that every position meets
            // several others without the full square.
            for &y in positions.iter().skip(i % 7).step_by(7) {
                for (j, &wx) in radii.iter().enumerate() {
                    let wy = radii[(j + i) % radii.len()];
                    let spot = Spot {
                        x_m: x,
                        y_m: y,
                        wx_m: wx,
                        wy_m: wy,
                    };
                    let fast = EOS.signals(spot).segments;
                    let reference = EOS.signals_on_libm(spot).segments;
                    for (f, r) in fast.iter().zip(reference) {
                        let d = (f - r).abs();
                        assert!(d <= 3e-16, "{spot:?}: {fast:?} vs {reference:?}");
                        worst = worst.max(d);
                    }
                    cases += 1;
                }
            }
        }
        assert!(cases > 5000, "{cases} cases");
        // Both are within one or two ulps of the truth per fraction, and a
        // segment is a product of two fractions: near 1 (ulp 1.1e-16) they can
        // differ by two ulps (the worst here is 2.2e-16, a spot centred on a
        // segment, where 0.5·(1 + erf) of each carries erf's last-bit error).
        assert!(worst > 0.0, "worst {worst:e}");
    }

    #[test]
    fn the_fast_paths_give_the_bits_of_the_general_formula() {
        // `signals` takes shortcuts when outer edges are past the table; each
        // must reproduce the four-edge formula of `interval_fraction` exactly.
        // Positions over the detector, and finer ones in the gap (where the
        // usual case needs no erf at all).
        let (a, b) = (EOS.half_size_m, EOS.half_gap_m);
        let positions = (-60..=60)
            .map(|i| i as f64 * 70e-6)
            .chain((-20..=20).map(|i| i as f64 * 5e-6));
        let (mut usual, mut in_gap) = (0, 0);
        for x in positions {
            for &w in &[30e-6, 200e-6, 692e-6, 800e-6, 2e-3, 6e-3] {
                let spot = Spot {
                    x_m: x,
                    y_m: -0.37 * x,
                    wx_m: w,
                    wy_m: 0.9 * w,
                };
                let f = |c: f64, w: f64| {
                    (
                        interval_fraction(b, a, c, w),
                        interval_fraction(-a, -b, c, w),
                    )
                };
                let (xp, xm) = f(spot.x_m, spot.wx_m);
                let (yp, ym) = f(spot.y_m, spot.wy_m);
                let general = [xp * yp, xp * ym, xm * ym, xm * yp];
                assert_eq!(EOS.signals(spot).segments, general, "{spot:?}");
                let k = std::f64::consts::SQRT_2 * NODES_PER_UNIT / w;
                usual += usize::from(k * (a - x.abs()) >= ZERO_TAIL_STEPS);
                in_gap += usize::from(EOS.inner_edges(x, -0.37 * x, w, 0.9 * w).in_gap());
            }
        }
        assert!(
            usual > 300 && usual < 800,
            "{usual} of 972 on the fast path"
        );
        assert!(in_gap > 100 && in_gap < usual - 100, "{in_gap} in the gap");
    }

    #[test]
    fn a_pair_gives_the_bits_of_two_single_calls() {
        // Near-centre pairs (both on the usual path), and pairs where one or
        // both spots leave it (near an edge, huge, tiny, far off): every
        // combination must equal two `signals` calls exactly.
        let spots: Vec<Spot> = (-30..=30)
            .flat_map(|i| {
                let x = i as f64 * 1e-5;
                [
                    Spot::round(x, -x, 800e-6),
                    Spot::round(-x, 0.5 * x, 692e-6),
                    Spot {
                        x_m: 0.3 * x,
                        y_m: x,
                        wx_m: 40e-6,
                        wy_m: 3e-3,
                    },
                ]
            })
            .collect();
        let (mut both_usual, mut both_in_gap) = (0, 0);
        for (i, &first) in spots.iter().enumerate() {
            let second = spots[(7 * i + 3) % spots.len()];
            let pair = EOS.signals_pair(first, second);
            assert_eq!(pair[0].segments, EOS.signals(first).segments, "{first:?}");
            assert_eq!(pair[1].segments, EOS.signals(second).segments, "{second:?}");
            let edges = |s: Spot| EOS.inner_edges(s.x_m, s.y_m, s.wx_m, s.wy_m);
            let (e1, e2) = (edges(first), edges(second));
            both_usual += usize::from(e1.usual() && e2.usual());
            both_in_gap += usize::from(e1.in_gap() && e2.in_gap());
        }
        assert!(
            both_usual > 20 && both_usual < spots.len() - 20,
            "{both_usual} of {} pairs on the fast path",
            spots.len()
        );
        assert!(
            both_in_gap > 5 && both_in_gap < both_usual - 5,
            "{both_in_gap} of {both_usual} usual pairs in the gap"
        );
    }

    #[test]
    fn tiny_fractions_keep_absolute_accuracy_far_off_the_detector() {
        // A spot 5 radii beyond the outer edge: the light on the detector is a
        // difference of two small erfc, not of two numbers near 1.
        let w = 500e-6;
        let x = EOS.half_size_m + 5.0 * w / std::f64::consts::SQRT_2;
        let spot = Spot::round(x, 0.0, w);
        let fast = EOS.signals(spot).segments;
        let reference = EOS.signals_on_libm(spot).segments;
        assert!(fast[0] > 0.0 && fast[0] < 1e-11);
        for (f, r) in fast.iter().zip(reference) {
            assert!(
                (f - r).abs() <= 1e-14 * r.abs().max(1e-300),
                "{f:e} vs {r:e}"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn segments_are_fractions_and_the_horizontal_signal_is_odd(
            x in -8e-3f64..8e-3,
            y in -8e-3f64..8e-3,
            wx in 10e-6f64..10e-3,
            wy in 10e-6f64..10e-3,
        ) {
            let spot = Spot { x_m: x, y_m: y, wx_m: wx, wy_m: wy };
            let s = EOS.signals(spot);
            for v in s.segments {
                prop_assert!((0.0..=1.0).contains(&v), "{:?}", s.segments);
            }
            // The four fractions cannot hold more than all the light; their sum
            // is rounded, so allow it one ulp above 1.
            prop_assert!(s.sum() <= 1.0 + f64::EPSILON, "sum {}", s.sum());
            let mirrored = EOS.signals(Spot { x_m: -x, ..spot });
            prop_assert_eq!(mirrored.horizontal(), -s.horizontal());
            prop_assert_eq!(mirrored.vertical(), s.vertical());
        }
    }
}
