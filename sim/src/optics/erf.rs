//! A fast error function for the quadrant-photodiode model, exact to rounding.
//!
//! Why: the virtual bench evaluates the exact quadrant response ([`super::qpd`])
//! of two spots at every plant sample (10 kHz, and the plant must run ≥ 1000× real
//! time), and each spot needs up to eight values of `erf`/`erfc`. `libm::erf` and
//! `libm::erfc` cost 5–20 ns a call and branch on the argument range; this module
//! gives the same values to within about an ulp in a few ns of straight-line code
//! (one branch, taken only past the table, where `(erf, erfc) = (1, 0)`).
//!
//! Method: a table of the nodes `x_j = j·h`, `h = 1/2048`, `j = 0..=13312` (that
//! is `[0, 6.5]`), holds per node `erf(x_j)`, `erfc(x_j)` (from `libm`, computed
//! once on first use, ≈ 1 ms) and the Taylor coefficients `c_k = erf⁽ᵏ⁾(x_j)/k!`,
//! `k = 1..=4`, all stored halved (the quadrant model's fractions are half
//! differences; halving is exact), with `erf⁽ᵏ⁾(x) = (−1)^(k−1) (2/√π) H_(k−1)(x) e^(−x²)`
//! (physicists' Hermite polynomials). An argument `a ≥ 0` is split as
//! `a = x_j + d` with `x_j` the nearest node, `|d| ≤ h/2 = 1/4096`, and
//! `erf(a) = erf(x_j) + p(d)`, `erfc(a) = erfc(x_j) − p(d)`, `p(d) = Σ c_k d^k`.
//! Both come from the same `p(d)`, so neither has cancellation: `erfc` keeps its
//! small values in the tail (`|p(d)| ≤ 0.004·erfc(x_j)` there). The node is
//! found by the add-1.5·2⁵²-and-subtract rounding trick (no float-to-integer
//! conversion), and `d` is exact. The fine grid is a speed choice: a quartic is a
//! short dependency chain (degree 6 on `h = 1/128` measured slower); the price is
//! a 1 MB table (16 384 rows, padded to a power of two so that a mask bounds the
//! index; each row of 48 bytes of data is aligned to its own 64-byte cache line,
//! so a lookup touches one line), of which a plant touches only the few rows near
//! its spots' inner edges. [`ErfTable::half_erf_erfc_x4`] evaluates four
//! arguments in the lanes of a `wide::f64x4` (the quadrant's usual case): the
//! rounding, the offsets and the quartic lane-parallel, only the row loads
//! scalar, with the same operations in the same order as the scalar function,
//! so the same bits on every machine ([`ErfTable::half_erfc_x4`] gives the
//! `erfc` half alone).
//!
//! Accuracy (absolute, for every argument):
//! - truncation: the remainder of the degree-4 Taylor polynomial is
//!   `erf⁽⁵⁾(ξ) d⁵/5!`, and `max |erf⁽⁵⁾| / 5! · (1/4096)⁵ = 9.8e-20` (the maximum
//!   of `(2/√π)|H_4(x)| e^(−x²)` over `x ≥ 0` is `(2/√π)·12 = 13.5`, at `x = 0`);
//! - rounding: `|p(d)| ≤ 2.8e-4`, so the arithmetic of `p` costs < 1e-19; the
//!   result carries the rounding of the stored node value (half an ulp of it) and
//!   of the final sum (half an ulp of the result). The node value can sit in the
//!   binade above the result, so together that is at most 1.5 ulp of the result:
//!   ≤ 1.7e-16 for values near 1, ≤ 1.1e-17 for values below 1/16 (tails and
//!   small arguments are far more accurate in absolute terms than values near 1);
//! - past the cutoff: ≤ `erfc(6.5)` = 3.8e-20.
//!
//! In short `|error| ≤ 1.5 ulp(value) + 4e-18`, and ≤ 2e-17 absolute wherever the
//! value is below 1/16; `libm` is within about two ulps. The contract is absolute:
//! in the far tail the relative error of `erfc` grows (the Taylor remainder
//! relative to a value of 1e-20) but stays within a few 1e-15 up to the cutoff.
//!
//! Tests: `tests` below compare with 50-digit `mpmath` values at 576 arguments in
//! `[−7, 7]` (nodes of a coarser grid, midpoints between them, the cutoff and
//! just past it, 6.0, tiny arguments: the fixture `fixtures/mpmath/erf.csv`,
//! written by `ci/erf_reference.py`) and with `libm` at 200 001 points, and
//! check the four-lane evaluation against the scalar one bit for bit. The
//! quadrant model's tests compare `Qpd::signals` with a `libm` reference (and
//! check fractions, sums and symmetry by proptest); the benchmark
//! `sim/benches/erf.rs` measures it against the same computation on `libm`.

use std::sync::LazyLock;

use wide::{f64x4, u64x4};

/// Nodes per unit of argument, `1/h`.
pub const NODES_PER_UNIT: f64 = 2048.0;

/// Node spacing `h`.
const STEP: f64 = 1.0 / NODES_PER_UNIT;

/// The last node: arguments past it have `erfc = 0` and `erf = 1` to 3.8e-20.
pub const CUTOFF: f64 = 6.5;

/// `1.5·2^52`: adding it rounds a non-negative `f64 < 2^51` to an integer.
const ROUNDER: f64 = 6_755_399_441_055_744.0;

/// Index of the node at [`CUTOFF`].
const LAST_NODE: usize = 13_312;

/// In units of `h`, the row after the last node, where `(erf, erfc) = (1, 0)`
/// exactly: every argument from half a step past [`CUTOFF`] on gets it.
pub const ZERO_TAIL_STEPS: f64 = (LAST_NODE + 1) as f64;

/// Rows in the table: the nodes and the row past them, padded with zeros to a
/// power of two so that a mask keeps every index inside without a comparison.
const ROWS: usize = 16_384;

/// `ROWS - 1`.
const INDEX_MASK: u64 = ROWS as u64 - 1;

/// One node: values and Taylor coefficients (48 bytes, padded to a 64-byte
/// cache line).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Row {
    /// `erf(x_j)/2`.
    half_erf: f64,
    /// `erfc(x_j)/2`.
    half_erfc: f64,
    /// `c[k-1] = h^k erf⁽ᵏ⁾(x_j)/(2·k!)`: half the Taylor coefficients, in
    /// units of `h`. (Halves, because the quadrant model wants half the values;
    /// halving is exact, so nothing is lost.)
    c: [f64; 4],
}

/// The node table (built once, on first use).
static TABLE: LazyLock<Box<[Row; ROWS]>> = LazyLock::new(build);

fn build() -> Box<[Row; ROWS]> {
    let two_over_sqrt_pi = std::f64::consts::FRAC_2_SQRT_PI;
    let zero = Row {
        half_erf: 0.0,
        half_erfc: 0.0,
        c: [0.0; 4],
    };
    let mut rows = vec![zero; ROWS];
    rows[LAST_NODE + 1].half_erf = 0.5;
    for (j, row) in rows.iter_mut().take(LAST_NODE + 1).enumerate() {
        // j·h and its square are exact in f64.
        let x = j as f64 * STEP;
        let g = two_over_sqrt_pi * (-x * x).exp();
        // H_0 .. H_3 at x.
        let h = [1.0, 2.0 * x, 4.0 * x * x - 2.0, 8.0 * x * x * x - 12.0 * x];
        let mut factorial = 1.0;
        let mut sign = 1.0;
        let mut h_pow = 1.0;
        for k in 1..=4 {
            factorial *= k as f64;
            h_pow *= STEP;
            row.c[k - 1] = 0.5 * (sign * g * h[k - 1] / factorial * h_pow);
            sign = -sign;
        }
        row.half_erf = 0.5 * libm::erf(x);
        row.half_erfc = 0.5 * libm::erfc(x);
    }
    match rows.into_boxed_slice().try_into() {
        Ok(rows) => rows,
        Err(_) => unreachable!("the table has ROWS rows"),
    }
}

/// The node table, forced. Callers that evaluate many values hold it across them
/// so the one-time initialisation check is paid once.
#[derive(Debug, Clone, Copy)]
pub struct ErfTable {
    rows: &'static [Row; ROWS],
}

impl ErfTable {
    /// The table (built on the first call of the process).
    #[inline]
    pub fn get() -> Self {
        ErfTable { rows: &TABLE }
    }

    /// `(erf(a), erfc(a))` for `a ≥ 0` (NaN gives NaN; negative `a` is not
    /// allowed and gives a wrong value, never a panic).
    #[inline(always)]
    pub fn erf_erfc_nonneg(self, a: f64) -> (f64, f64) {
        self.erf_erfc_steps(a * NODES_PER_UNIT)
    }

    /// `(erf(a), erfc(a))` for `a = s·h ≥ 0` given in units of the node spacing
    /// `h` = 1/[`NODES_PER_UNIT`]: twice [`Self::half_erf_erfc_steps`].
    #[inline(always)]
    pub fn erf_erfc_steps(self, s: f64) -> (f64, f64) {
        let (e, c) = self.half_erf_erfc_steps(s);
        (2.0 * e, 2.0 * c)
    }

    /// `(erf(a)/2, erfc(a)/2)` for `a = s·h ≥ 0` given in units of the node
    /// spacing `h` = 1/[`NODES_PER_UNIT`]. The quadrant model wants exactly
    /// these: callers that scale their argument anyway fold the factor in, and
    /// both save a multiplication on the critical path (halving and scaling by
    /// a power of two are exact, so the bits are those of the full values).
    /// One predictable branch for arguments past the table, else straight-line
    /// code: one row load and a quartic.
    #[inline(always)]
    pub fn half_erf_erfc_steps(self, s: f64) -> (f64, f64) {
        // Past the table (1, 0)/2 exactly; NaN goes on (NaN >= x is false). A
        // clamp onto the zero row instead of the branch measured slower.
        if s >= ZERO_TAIL_STEPS {
            return (0.5, 0.0);
        }
        // Round s to the nearest integer j by adding 1.5·2^52: the sum's low
        // mantissa bits are j, and subtracting it back gives j as an f64,
        // exactly; u = s - j is exact too (|u| ≤ 1/2). Cheaper than
        // float-to-integer conversions. NaN gives u = NaN.
        let r = s + ROUNDER;
        let u = s - (r - ROUNDER);
        // j ≤ LAST_NODE + 1 here (the row after the last node is (1, 0)/2 with
        // zero coefficients); the mask keeps even a NaN's payload in the table.
        let row = &self.rows[(r.to_bits() & INDEX_MASK) as usize];
        let c = &row.c;
        // u·c1 + u²·((c2 + u·c3) + u²·c4): the coefficients are stored scaled by
        // h^k/2, a power of two, so this is bit for bit half the polynomial in
        // d = u·h; |p| ≤ 1.4e-4, so its rounding costs < 1e-19.
        let u2 = u * u;
        let p = u * c[0] + u2 * ((c[1] + u * c[2]) + u2 * c[3]);
        (row.half_erf + p, row.half_erfc - p)
    }

    /// Four [`Self::half_erf_erfc_steps`] at once, for arguments that the
    /// caller has checked are all below [`ZERO_TAIL_STEPS`]: the same arithmetic
    /// lane by lane (bit for bit the same results); see [`Self::half_erf_erfc_x4`].
    #[inline(always)]
    pub fn half_erf_erfc_steps4(self, s: [f64; 4]) -> ([f64; 4], [f64; 4]) {
        let (e, c) = self.half_erf_erfc_x4(f64x4::new(s));
        (e.to_array(), c.to_array())
    }

    /// [`Self::half_erf_erfc_steps`] in the four lanes of a SIMD vector, for
    /// arguments that the caller has checked are all below [`ZERO_TAIL_STEPS`]
    /// (others give wrong values, never a panic). The rounding to the node, the
    /// offsets and the quartic run lane-parallel (SSE2 pairs on x86-64) with
    /// plain `+`, `-`, `*` in the scalar order, so every lane has the bits of the
    /// scalar function on every machine; only the four row loads are scalar.
    #[inline(always)]
    pub fn half_erf_erfc_x4(self, s: f64x4) -> (f64x4, f64x4) {
        let (rows, p) = self.taylor_x4(s);
        let field = |f: fn(&Row) -> f64| f64x4::new(rows.map(f));
        (field(|r| r.half_erf) + p, field(|r| r.half_erfc) - p)
    }

    /// The second half of [`Self::half_erf_erfc_x4`], `erfc(a)/2` alone (the same
    /// bits), for callers that need no `erf`: it saves the four loads of the
    /// node values of `erf`.
    #[inline(always)]
    pub fn half_erfc_x4(self, s: f64x4) -> f64x4 {
        let (rows, p) = self.taylor_x4(s);
        f64x4::new(rows.map(|r| r.half_erfc)) - p
    }

    /// The rows of the four nodes nearest to `s` (in units of `h`) and the
    /// Taylor step `p` from them, lane-parallel.
    #[inline(always)]
    fn taylor_x4(self, s: f64x4) -> ([&'static Row; 4], f64x4) {
        let rounder = f64x4::splat(ROUNDER);
        let r = s + rounder;
        let u = s - (r - rounder);
        let bits = (r.to_bits() & u64x4::splat(INDEX_MASK)).to_array();
        let rows = bits.map(|i| &self.rows[i as usize]);
        let field = |f: fn(&Row) -> f64| f64x4::new(rows.map(f));
        let (k0, k1) = (field(|r| r.c[0]), field(|r| r.c[1]));
        let (k2, k3) = (field(|r| r.c[2]), field(|r| r.c[3]));
        let u2 = u * u;
        (rows, u * k0 + u2 * ((k1 + u * k2) + u2 * k3))
    }

    /// `erf(x)`, within 1.5 ulp + 4e-18 (see the module doc).
    #[inline]
    pub fn erf(self, x: f64) -> f64 {
        self.erf_erfc_nonneg(x.abs()).0.copysign(x)
    }

    /// `erfc(x)`, within 1.5 ulp + 4e-18 (0 from half a node step past
    /// [`CUTOFF`] on, where the exact value is below 3.8e-20).
    #[inline]
    pub fn erfc(self, x: f64) -> f64 {
        let (e, c) = self.erf_erfc_nonneg(x.abs());
        if x < 0.0 { 1.0 + e } else { c }
    }
}

/// `erf(x)` by the table (see the module doc for accuracy).
pub fn erf(x: f64) -> f64 {
    ErfTable::get().erf(x)
}

/// `erfc(x)` by the table (see the module doc for accuracy).
pub fn erfc(x: f64) -> f64 {
    ErfTable::get().erfc(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unit in the last place of `v`.
    fn ulp(v: f64) -> f64 {
        let v = v.abs();
        f64::from_bits(v.to_bits() + 1) - v
    }

    /// The stated bound: 1.5 ulp of the value plus 4e-18.
    fn bound(exact: f64) -> f64 {
        1.5 * ulp(exact) + 4e-18
    }

    struct Case {
        x: f64,
        erf: f64,
        erfc: f64,
    }

    fn fixture() -> Vec<Case> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/mpmath/erf.csv");
        let text = std::fs::read_to_string(path).expect("fixtures/mpmath/erf.csv is readable");
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("x,"))
            .map(|l| {
                let f: Vec<f64> = l
                    .split(',')
                    .map(|v| v.trim().parse().expect("a number in erf.csv"))
                    .collect();
                assert_eq!(f.len(), 3, "erf.csv line {l:?} has three fields");
                Case {
                    x: f[0],
                    erf: f[1],
                    erfc: f[2],
                }
            })
            .collect()
    }

    #[test]
    fn agrees_with_mpmath_to_1_5_ulp_and_2e_17_below_one_sixteenth() {
        let cases = fixture();
        assert!(cases.len() > 400, "fixture has {} cases", cases.len());
        let t = ErfTable::get();
        let (mut worst_erf, mut worst_erfc) = (0.0f64, 0.0f64);
        for c in &cases {
            let (e, ec) = (t.erf(c.x), t.erfc(c.x));
            let (de, dc) = ((e - c.erf).abs(), (ec - c.erfc).abs());
            assert!(
                de <= bound(c.erf),
                "erf({:e}) = {e:e}, mpmath {:e}",
                c.x,
                c.erf
            );
            assert!(
                dc <= bound(c.erfc),
                "erfc({:e}) = {ec:e}, mpmath {:e}",
                c.x,
                c.erfc
            );
            if c.erf.abs() < 0.0625 {
                assert!(de <= 2e-17, "erf({:e}) off by {de:e}", c.x);
            }
            if c.erfc < 0.0625 {
                assert!(dc <= 2e-17, "erfc({:e}) off by {dc:e}", c.x);
            }
            worst_erf = worst_erf.max(de);
            worst_erfc = worst_erfc.max(dc);
        }
        // |erf| ≤ 1 and erfc ≤ 2 bound the absolute error.
        assert!(worst_erf <= 1.7e-16 && worst_erfc <= 3.4e-16);
    }

    #[test]
    fn agrees_with_libm_densely() {
        // 200 001 points over [-7, 7]: this is within 1.5 ulp of the truth and
        // libm within about 2, so they differ by at most 4 ulps (plus the cutoff:
        // libm's erfc beyond 6.5 is below 3.8e-20).
        let t = ErfTable::get();
        let n = 200_000;
        for i in 0..=n {
            let x = -7.0 + 14.0 * i as f64 / n as f64;
            let (e, le) = (t.erf(x), libm::erf(x));
            let (c, lc) = (t.erfc(x), libm::erfc(x));
            assert!((e - le).abs() <= 4.0 * ulp(le) + 4e-18, "erf({x})");
            assert!((c - lc).abs() <= 4.0 * ulp(lc) + 4e-18, "erfc({x})");
        }
    }

    #[test]
    fn four_lanes_give_the_bits_of_the_scalar_evaluation() {
        // Arguments across the table (nodes, midpoints, the last row), in
        // units of the node spacing, four at a time in scrambled lanes.
        let t = ErfTable::get();
        let n = 4000;
        let s: Vec<f64> = (0..n)
            .map(|i| (i * 7919 % n) as f64 / n as f64 * (ZERO_TAIL_STEPS - 1e-9))
            .chain([0.0, 0.5, 1.5, ZERO_TAIL_STEPS - 0.5, ZERO_TAIL_STEPS - 1e-9])
            .chain([0.25, 1e-300, 13312.0])
            .collect();
        for lanes in s.chunks_exact(4) {
            let lanes = [lanes[0], lanes[1], lanes[2], lanes[3]];
            let (e, c) = t.half_erf_erfc_steps4(lanes);
            for i in 0..4 {
                let (se, sc) = t.half_erf_erfc_steps(lanes[i]);
                assert_eq!(
                    (e[i].to_bits(), c[i].to_bits()),
                    (se.to_bits(), sc.to_bits()),
                    "{}",
                    lanes[i]
                );
            }
        }
    }

    #[test]
    fn exact_at_special_arguments() {
        let t = ErfTable::get();
        assert_eq!(t.erf(0.0), 0.0);
        assert!(t.erf(-0.0).is_sign_negative());
        assert_eq!(t.erfc(0.0), 1.0);
        assert_eq!(t.erf(f64::INFINITY), 1.0);
        assert_eq!(t.erf(f64::NEG_INFINITY), -1.0);
        assert_eq!(t.erfc(f64::INFINITY), 0.0);
        assert_eq!(t.erfc(f64::NEG_INFINITY), 2.0);
        assert!(t.erf(f64::NAN).is_nan());
        assert!(t.erfc(f64::NAN).is_nan());
        // The last node is the cutoff itself; from half a step past it on, the
        // beyond row gives exactly (1, 0).
        assert_eq!(t.erf_erfc_nonneg(CUTOFF), (1.0, libm::erfc(CUTOFF)));
        assert_eq!(t.erf_erfc_nonneg(CUTOFF + STEP), (1.0, 0.0));
        assert_eq!(t.erf_erfc_nonneg(1e300), (1.0, 0.0));
    }

    #[test]
    fn tail_has_no_cancellation() {
        // erfc is not 1 - erf: its tail values keep their own digits, relative
        // error ≤ 4e-15 (both) up to the cutoff. A cancelling 1 - erf would be off by
        // 100 % beyond x ≈ 5.9.
        let t = ErfTable::get();
        for i in 0..=6000 {
            let x = 0.5 + 6.0 * i as f64 / 6000.0 - 1e-9;
            let (c, lc) = (t.erfc(x), libm::erfc(x));
            assert!(
                (c - lc).abs() <= 4e-15 * lc,
                "erfc({x}) = {c:e}, libm {lc:e}"
            );
        }
    }
}
