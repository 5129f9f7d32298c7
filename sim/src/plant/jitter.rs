//! Input beam jitter: the motion of the beam at the reference plane that the loop
//! must suppress, built from named spectral components, one set per DOF.
//!
//! Each component is white noise shaped by an exactly discretised filter whose
//! analog amplitude spectral density (ASD) is:
//! - **thermal drift**: `drift_asd · f_ref / √(f² + f_c²)` (a random walk with a
//!   very low corner `f_c`: 1/f above it), and, when `drift_rolloff_hz` = `f_roll`
//!   is set, times `1 / √(1 + (f/f_roll)²)`: temperature changes reach the beam
//!   through the mounts' thermal time constant `1/(2π f_roll)`, so the drift falls
//!   as 1/f² above `f_roll` instead of burying the detection band under its 1/f
//!   tail;
//! - **air flux**: `air_asd / (1 + (f/f_air)²)` (flat below the corner, 1/f²
//!   above: turbulence below ~10 Hz);
//! - **acoustic mount resonances**: peaks `peak_asd · |H_bp(f)|` of band-passes at
//!   `f0` with quality `Q` (unit gain at `f0`), in the detection band;
//! - **floor**: white `floor_asd`.
//!
//! Each is one exactly discretised first-order lag (drift), or two in cascade
//! (air flux; the drift with a roll-off), or a band-pass (resonances).
//! Components are independent, so the total power spectral density is the sum of
//! their squares ([`DofJitterSpec::asd`]). White noise of one-sided ASD `a`
//! sampled at `fs` has standard deviation `a √(fs/2)`.
//!
//! The floor, seen as it is, is Gaussian. The three shaped components are driven
//! by the cheaper unit-variance white drive of [`Noise::fill_white`] (uniform, not
//! Gaussian). That changes nothing in their spectra, which depend only on the
//! input variance, and their outputs are still Gaussian: each is a weighted sum
//! `Σ hₖ uₖ` over the filter's memory, whose excess kurtosis is the input's
//! (−1.2) times `Σ hₖ⁴ / (Σ hₖ²)²` ([`Jitter::max_excess_kurtosis`]). For the
//! virgo-lab bench the largest is −0.006 (the 312 Hz, Q = 30 mount resonance,
//! which rings for ~300 samples; the drift and air average over ~10⁴–10⁸); telling
//! that from a Gaussian takes a kurtosis measured to ±0.002, i.e. ~10⁷
//! independent samples: about a week of data in that resonance's 10 Hz band. The
//! tests check the prediction on a short filter where it is large, and the bound
//! for the bench.

use super::JitterSpecs;
use super::lti::{Discrete1, Discrete2};
use super::random::Noise;

/// One acoustic resonance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Resonance {
    /// Centre frequency, Hz.
    pub f_hz: f64,
    /// Quality factor.
    pub q: f64,
    /// ASD at the peak, SI/√Hz.
    pub peak_asd: f64,
}

/// Spectral components of one DOF (units: m/√Hz for shifts, rad/√Hz for tilts).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DofJitterSpec {
    /// Drift ASD at `drift_ref_hz`, of the 1/f law before any roll-off.
    pub drift_asd: f64,
    /// Reference frequency of the drift level, Hz.
    pub drift_ref_hz: f64,
    /// Corner below which the drift flattens, Hz.
    pub drift_corner_hz: f64,
    /// Thermal roll-off of the drift, Hz: above it the drift ASD falls by one more
    /// `1/√(1 + (f/f_roll)²)`. Absent (the default): no roll-off, 1/f up to Nyquist.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_rolloff_hz: Option<f64>,
    /// Air-flux ASD below its corner.
    pub air_asd: f64,
    /// Air-flux corner, Hz.
    pub air_corner_hz: f64,
    /// Mount resonances.
    pub resonances: Vec<Resonance>,
    /// White floor ASD.
    pub floor_asd: f64,
}

impl DofJitterSpec {
    /// The model's one-sided ASD at `f_hz` (analog, i.e. for `f` well below
    /// Nyquist).
    pub fn asd(&self, f_hz: f64) -> f64 {
        let mut drift = self.drift_asd * self.drift_ref_hz / f_hz.hypot(self.drift_corner_hz);
        if let Some(f_roll) = self.drift_rolloff_hz {
            drift /= (f_hz / f_roll).hypot(1.0);
        }
        let air = self.air_asd / (1.0 + (f_hz / self.air_corner_hz).powi(2));
        let mut psd = drift * drift + air * air + self.floor_asd * self.floor_asd;
        for r in &self.resonances {
            let x = f_hz / r.f_hz;
            // |H_bp|² = (x/Q)² / ((1 - x²)² + (x/Q)²)
            let h2 = (x / r.q).powi(2) / ((1.0 - x * x).powi(2) + (x / r.q).powi(2));
            psd += r.peak_asd * r.peak_asd * h2;
        }
        psd.sqrt()
    }
}

/// Time-domain generator of the four DOFs `[x, y, θy, θx]` (the order of
/// [`JitterSpecs`]).
///
/// Laid out for speed: every state is a lane per DOF, so the compiler turns each
/// update into a few vector operations and the components add lane by lane. The
/// mount resonances form packets of four band-passes, packet `k` holding the
/// `k`-th resonance of each DOF (a DOF with fewer resonances has a lane at rest
/// there). Each filter takes its deviate unscaled: the noise level σ is folded
/// into its input coefficient. One step takes every deviate it needs at once
/// ([`Jitter::step_with`]): four Gaussian ones for the floors, and
/// [`Jitter::drive_deviates`] of the white drive: `drift[4], air[4]`, then four per
/// resonance packet (a lane at rest ignores its deviate).
#[derive(Debug, Clone)]
pub struct Jitter {
    drift: Lags,
    /// The drift's thermal roll-off, a second lag after `drift`; a DOF without one
    /// has a pass-through lane (`y ← 0·y + 1·u`). None when no DOF has one: the
    /// step is then exactly what it was before roll-offs existed.
    drift_rolloff: Option<Lags>,
    air: [Lags; 2],
    floor_sigma: [f64; 4],
    resonances: Vec<ResonancePacket>,
    scratch: Vec<f64>,
}

/// Four first-order lags `y ← a y + b u`, one per DOF.
#[derive(Debug, Clone, Copy)]
struct Lags {
    a: [f64; 4],
    b: [f64; 4],
    y: [f64; 4],
}

impl Lags {
    /// Lags with their input scaled by `input_scale` per DOF.
    fn new(lag: impl Fn(usize) -> Discrete1, input_scale: [f64; 4]) -> Self {
        let lags: [Discrete1; 4] = std::array::from_fn(lag);
        Lags {
            a: lags.map(|l| l.coefficients().0),
            b: std::array::from_fn(|d| lags[d].coefficients().1 * input_scale[d]),
            y: [0.0; 4],
        }
    }

    #[inline]
    fn step(&mut self, u: &[f64; 4]) -> [f64; 4] {
        for (((y, a), b), u) in self.y.iter_mut().zip(self.a).zip(self.b).zip(u) {
            *y = a * *y + b * u;
        }
        self.y
    }
}

/// Four exactly discretised band-passes (see [`Discrete2::band_pass`]) stepped
/// together, each as its transfer function in transposed direct form II (four
/// multiplies a step where the state-space form needs six), with the input
/// scaled to the unscaled deviate (`b ← σ b`). Unused lanes have zero
/// coefficients and stay at rest (output exactly 0).
#[derive(Debug, Clone, Copy, Default)]
struct ResonancePacket {
    b0: [f64; 4],
    b1: [f64; 4],
    /// `−a₁` and `−a₂` of the denominator `1 + a₁ z⁻¹ + a₂ z⁻²`.
    minus_a1: [f64; 4],
    minus_a2: [f64; 4],
    s1: [f64; 4],
    s2: [f64; 4],
}

impl ResonancePacket {
    /// Put the band-pass `bp` driven by white noise of standard deviation `sigma`
    /// on `lane`.
    fn set(&mut self, lane: usize, bp: &Discrete2, sigma: f64) {
        let (phi, gamma, c) = bp.coefficients();
        // The output after a step is y = C x' = C (Φ x + Γ u), so
        // H(z) = C (I − Φ z⁻¹)⁻¹ Γ = (b₀ + b₁ z⁻¹) / (1 + a₁ z⁻¹ + a₂ z⁻²) with
        // a₁ = −tr Φ, a₂ = det Φ, b₀ = C Γ and b₁ = C M Γ, M = [[−φ₁₁, φ₀₁], [φ₁₀, −φ₀₀]]
        // (the adjugate of I − Φ z⁻¹, less its identity part).
        let cg = c[0] * gamma[0] + c[1] * gamma[1];
        let mg = [
            -phi[1][1] * gamma[0] + phi[0][1] * gamma[1],
            phi[1][0] * gamma[0] - phi[0][0] * gamma[1],
        ];
        self.b0[lane] = sigma * cg;
        self.b1[lane] = sigma * (c[0] * mg[0] + c[1] * mg[1]);
        self.minus_a1[lane] = phi[0][0] + phi[1][1];
        self.minus_a2[lane] = -(phi[0][0] * phi[1][1] - phi[0][1] * phi[1][0]);
    }

    #[inline]
    fn step(&mut self, z: &[f64; 4]) -> [f64; 4] {
        let mut y = [0.0; 4];
        for i in 0..4 {
            y[i] = self.b0[i] * z[i] + self.s1[i];
            self.s1[i] = self.b1[i] * z[i] + self.minus_a1[i] * y[i] + self.s2[i];
            self.s2[i] = self.minus_a2[i] * y[i];
        }
        y
    }
}

impl Jitter {
    /// A generator for `specs` at sample period `dt_s`.
    pub fn new(specs: &JitterSpecs, dt_s: f64) -> Self {
        let dofs = specs.dofs();
        // White noise of one-sided ASD `a` sampled every `dt` has σ = a √(1/(2 dt)).
        let sigma = |asd: f64| asd * (0.5 / dt_s).sqrt();
        let packets = dofs.iter().map(|s| s.resonances.len()).max().unwrap_or(0);
        let mut resonances = vec![ResonancePacket::default(); packets];
        for (dof, spec) in dofs.iter().enumerate() {
            for (p, r) in resonances.iter_mut().zip(&spec.resonances) {
                p.set(
                    dof,
                    &Discrete2::band_pass(r.f_hz, r.q, dt_s),
                    sigma(r.peak_asd),
                );
            }
        }
        let drift_rolloff = dofs.iter().any(|s| s.drift_rolloff_hz.is_some()).then(|| {
            let lag = |d: usize| {
                dofs[d]
                    .drift_rolloff_hz
                    .map(|f| Discrete1::new(f, 1.0, dt_s).coefficients())
            };
            Lags {
                a: std::array::from_fn(|d| lag(d).map_or(0.0, |(a, _)| a)),
                b: std::array::from_fn(|d| lag(d).map_or(1.0, |(_, b)| b)),
                y: [0.0; 4],
            }
        });
        Jitter {
            drift: Lags::new(
                |d| {
                    let s = dofs[d];
                    Discrete1::new(s.drift_corner_hz, s.drift_ref_hz / s.drift_corner_hz, dt_s)
                },
                dofs.map(|s| sigma(s.drift_asd)),
            ),
            drift_rolloff,
            air: [
                Lags::new(
                    |d| Discrete1::new(dofs[d].air_corner_hz, 1.0, dt_s),
                    dofs.map(|s| sigma(s.air_asd)),
                ),
                Lags::new(
                    |d| Discrete1::new(dofs[d].air_corner_hz, 1.0, dt_s),
                    [1.0; 4],
                ),
            ],
            floor_sigma: dofs.map(|s| sigma(s.floor_asd)),
            scratch: vec![0.0; SHAPED_DEVIATES + 4 * packets],
            resonances,
        }
    }

    /// The largest excess kurtosis (in magnitude) of the three shaped components'
    /// outputs under the uniform white drive: `1.2 · Σ hₖ⁴ / (Σ hₖ²)²` for the
    /// impulse response `h` of each filter (0 for a Gaussian; the drive itself has
    /// 1.2). Zero-level components count too: their shape is what matters.
    pub fn max_excess_kurtosis(&self) -> f64 {
        let mut worst = 0.0f64;
        for d in 0..4 {
            // Drift: one lag, or two with a roll-off. Its memory (~10⁸ samples) is
            // too long to sum: the closed form. A pass-through lane (a = 0) makes
            // the cascade the single lag.
            let rolloff = self.drift_rolloff.map_or(0.0, |r| r.a[d]);
            worst = worst.max(lag_cascade_ratio(self.drift.a[d], rolloff));
            // Air, two lags in cascade.
            let (a0, a1) = (self.air[0].a[d], self.air[1].a[d]);
            let (mut x0, mut x1, mut first) = (0.0, 0.0, true);
            worst = worst.max(impulse_ratio(|| {
                x0 = a0 * x0 + if first { 1.0 } else { 0.0 };
                first = false;
                x1 = a1 * x1 + x0;
                x1
            }));
        }
        for p in &self.resonances {
            for lane in 0..4 {
                let mut q = *p;
                (q.s1, q.s2) = ([0.0; 4], [0.0; 4]);
                let mut z = [0.0; 4];
                z[lane] = 1.0;
                worst = worst.max(impulse_ratio(|| {
                    let y = q.step(&z)[lane];
                    z = [0.0; 4];
                    y
                }));
            }
        }
        1.2 * worst
    }

    /// White-drive deviates one step consumes (drift, air, resonances).
    pub fn drive_deviates(&self) -> usize {
        SHAPED_DEVIATES + 4 * self.resonances.len()
    }

    /// Advance one sample and return the jitter of `[x, y, θy, θx]`, SI.
    pub fn step(&mut self, noise: &mut Noise) -> [f64; 4] {
        let mut floor = [0.0; 4];
        noise.fill_normal(&mut floor);
        let mut drive = std::mem::take(&mut self.scratch);
        noise.fill_white(&mut drive);
        let y = self.step_with(&floor, &drive);
        self.scratch = drive;
        y
    }

    /// Advance one sample with standard normal deviates `floor` for the four
    /// floors and white-drive deviates `drive` (`drive.len()` =
    /// [`Jitter::drive_deviates`], laid out as the type's doc says), and return
    /// the jitter of `[x, y, θy, θx]`, SI.
    #[inline]
    pub fn step_with(&mut self, floor: &[f64; 4], drive: &[f64]) -> [f64; 4] {
        assert_eq!(
            drive.len(),
            self.drive_deviates(),
            "one deviate per shaped jitter source"
        );
        let (shaped, bands) = drive.split_at(SHAPED_DEVIATES);
        let four = |at: usize| -> &[f64; 4] {
            shaped[at..at + 4]
                .try_into()
                .expect("eight drift and air deviates")
        };
        let mut drift = self.drift.step(four(0));
        if let Some(rolloff) = &mut self.drift_rolloff {
            drift = rolloff.step(&drift);
        }
        let a0 = self.air[0].step(four(4));
        let air = self.air[1].step(&a0);
        let mut total: [f64; 4] =
            std::array::from_fn(|d| drift[d] + air[d] + self.floor_sigma[d] * floor[d]);
        for (p, z) in self.resonances.iter_mut().zip(bands.chunks_exact(4)) {
            let y = p.step(z.try_into().expect("chunks of four"));
            // A lane at rest adds exactly 0.
            for (t, y) in total.iter_mut().zip(y) {
                *t += y;
            }
        }
        total
    }
}

/// White-drive deviates of the drift and air of the four DOFs.
const SHAPED_DEVIATES: usize = 8;

/// `Σ h⁴ / (Σ h²)²` of an impulse response given sample by sample, summed until
/// it has decayed (256 samples in a row below 1e-9 of its peak: a zero crossing
/// of a ringing response is never that long; an unused lane stays at 0).
fn impulse_ratio(mut h: impl FnMut() -> f64) -> f64 {
    let (mut s2, mut s4, mut peak, mut quiet) = (0.0f64, 0.0f64, 0.0f64, 0);
    for _ in 0..50_000_000u64 {
        let v = h();
        peak = peak.max(v.abs());
        s2 += v * v;
        s4 += v.powi(4);
        quiet = if v.abs() <= 1e-9 * peak { quiet + 1 } else { 0 };
        if quiet == 256 {
            break;
        }
    }
    if s2 == 0.0 { 0.0 } else { s4 / (s2 * s2) }
}

/// `Σ h⁴ / (Σ h²)²` of two lags `y ← p y + u`, `z ← q z + y` in cascade (`q = 0`:
/// the first alone), in closed form, for memories too long to sum.
///
/// After the impulse the state `(y, z)` starts at `(1, 1)` and moves as
/// `y' = p y`, `z' = q z + p y`; `h = z`. The sums `U_m = Σₙ yₙ^(k−m) zₙ^m` over
/// all samples of the monomials of degree `k` obey
/// `U_m − 1 = Σ_{j ≤ m} C(m, j) q^j p^(k−j) U_j` (the monomial one step on, summed,
/// is the sum less its first term), so `U_0, U_1, …` follow one by one:
/// `U_m = (1 + Σ_{j < m} C(m, j) q^j p^(k−j) U_j) / (1 − q^m p^(k−m))`, all terms
/// positive (no cancellation however close `p` and `q` are to 1 or to each
/// other). `Σ h²` is `U_2` of degree 2, `Σ h⁴` is `U_4` of degree 4. For `q = 0`:
/// `(1 − p²)² / (1 − p⁴) = (1 − p²)/(1 + p²)`.
fn lag_cascade_ratio(p: f64, q: f64) -> f64 {
    fn sum_of_power(p: f64, q: f64, k: i32) -> f64 {
        let mut u = [0.0f64; 5];
        for m in 0..=k {
            let mut binomial = 1.0;
            let mut rhs = 1.0;
            for j in 0..m {
                rhs += binomial * q.powi(j) * p.powi(k - j) * u[j as usize];
                binomial = binomial * f64::from(m - j) / f64::from(j + 1);
            }
            u[m as usize] = rhs / (1.0 - q.powi(m) * p.powi(k - m));
        }
        u[k as usize]
    }
    let s2 = sum_of_power(p, q, 2);
    sum_of_power(p, q, 4) / (s2 * s2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn only(f: impl FnOnce(&mut DofJitterSpec)) -> DofJitterSpec {
        let mut s = DofJitterSpec {
            drift_asd: 0.0,
            drift_ref_hz: 0.01,
            drift_corner_hz: 1e-4,
            drift_rolloff_hz: None,
            air_asd: 0.0,
            air_corner_hz: 1.0,
            resonances: vec![],
            floor_asd: 0.0,
        };
        f(&mut s);
        s
    }

    fn uniform(spec: DofJitterSpec) -> JitterSpecs {
        JitterSpecs {
            x: spec.clone(),
            y: spec.clone(),
            theta_y: spec.clone(),
            theta_x: spec,
        }
    }

    /// `n` samples of the four DOFs, after the filters have forgotten their zero
    /// start.
    fn settled(specs: &JitterSpecs, dt: f64, n: usize, seed: u64) -> Vec<[f64; 4]> {
        let mut g = Jitter::new(specs, dt);
        let mut noise = Noise::new(seed);
        for _ in 0..n / 10 {
            g.step(&mut noise);
        }
        (0..n).map(|_| g.step(&mut noise)).collect()
    }

    /// Second and fourth central moments of DOF `d`.
    fn moments(xs: &[[f64; 4]], d: usize) -> (f64, f64) {
        let n = xs.len() as f64;
        let mean = xs.iter().map(|x| x[d]).sum::<f64>() / n;
        let m = |k: i32| xs.iter().map(|x| (x[d] - mean).powi(k)).sum::<f64>() / n;
        (m(2), m(4))
    }

    /// Sample variance of each DOF.
    fn sample_variances(specs: &JitterSpecs, dt: f64, n: usize, seed: u64) -> [f64; 4] {
        let xs = settled(specs, dt, n, seed);
        std::array::from_fn(|d| moments(&xs, d).0)
    }

    /// Each DOF within `tol_each` of its expected variance (a wrong lane or DOF
    /// is off by factors); for equal specs also the mean ratio of the four
    /// independent realisations within `tol_mean`. The tolerances are about four
    /// standard deviations of the estimates, derived per test.
    fn assert_near(v: [f64; 4], want: [f64; 4], tol_each: f64, tol_mean: Option<f64>) {
        for d in 0..4 {
            assert!(
                (v[d] / want[d] - 1.0).abs() < tol_each,
                "DOF {d}: {} vs {}",
                v[d],
                want[d]
            );
        }
        if let Some(tol) = tol_mean {
            let mean = (0..4).map(|d| v[d] / want[d]).sum::<f64>() / 4.0;
            assert!((mean - 1.0).abs() < tol, "mean ratio {mean}");
        }
    }

    #[test]
    fn white_floor_has_the_configured_level() {
        // Variance of white noise of one-sided ASD a up to fs/2: a² fs/2.
        let spec = only(|s| s.floor_asd = 3e-9);
        let v = sample_variances(&uniform(spec), 1e-3, 100_000, 1);
        // σ of a white variance estimate: √(2/n) = 0.45 %.
        assert_near(v, [3e-9f64.powi(2) * 500.0; 4], 0.02, Some(0.01));
    }

    #[test]
    fn air_flux_variance_is_asd_squared_times_pi_corner_over_four() {
        // ∫0^∞ a²/(1 + (f/fc)²)² df = a² fc π/4.
        let spec = only(|s| {
            s.air_asd = 1e-6;
            s.air_corner_hz = 5.0;
        });
        let v = sample_variances(&uniform(spec), 1e-3, 400_000, 2);
        // 400 s of a process with ~50 ms integral time: σ ≈ √(2·0.05/400) ≈ 1.6 %.
        assert_near(
            v,
            [1e-12 * 5.0 * std::f64::consts::PI / 4.0; 4],
            0.07,
            Some(0.035),
        );
    }

    #[test]
    fn resonance_variance_is_peak_squared_times_pi_f0_over_2q() {
        // ∫0^∞ |H_bp|² df = π f0 / (2Q) for a unit-peak band-pass.
        let spec = only(|s| {
            s.resonances = vec![Resonance {
                f_hz: 120.0,
                q: 12.0,
                peak_asd: 2e-9,
            }];
        });
        let v = sample_variances(&uniform(spec), 1e-4, 400_000, 3);
        // 40 s of a ring with a 32 ms decay: σ ≈ 2.8 % per DOF.
        assert_near(
            v,
            [4e-18 * std::f64::consts::PI * 120.0 / 24.0; 4],
            0.12,
            Some(0.06),
        );
    }

    #[test]
    fn each_dof_gets_its_own_components() {
        // Five resonances over two DOFs fill one packet of four and spill into a
        // second, which also serves another DOF: the lanes must add to the right DOF.
        let res = |f_hz: f64, q: f64, peak_asd: f64| Resonance { f_hz, q, peak_asd };
        let bp = |r: &[Resonance]| {
            r.iter()
                .map(|r| r.peak_asd.powi(2) * std::f64::consts::PI * r.f_hz / (2.0 * r.q))
                .sum::<f64>()
        };
        let x_res = [
            res(90.0, 10.0, 2e-9),
            res(300.0, 20.0, 1e-9),
            res(700.0, 15.0, 5e-10),
        ];
        let ty_res = [res(150.0, 12.0, 3e-9), res(450.0, 25.0, 1.5e-9)];
        let specs = JitterSpecs {
            x: only(|s| s.resonances = x_res.to_vec()),
            y: only(|s| s.floor_asd = 2e-10),
            theta_y: only(|s| s.resonances = ty_res.to_vec()),
            theta_x: only(|s| {
                s.air_asd = 1e-7;
                s.air_corner_hz = 50.0;
            }),
        };
        let dt = 1e-4;
        let v = sample_variances(&specs, dt, 300_000, 4);
        let want = [
            bp(&x_res),
            2e-10f64.powi(2) * 0.5 / dt,
            bp(&ty_res),
            1e-14 * 50.0 * std::f64::consts::PI / 4.0,
        ];
        // σ ≈ 2.5 % per DOF (spread over seeds); a misrouted lane is off by factors.
        assert_near(v, want, 0.1, None);
    }

    /// Sample excess kurtosis of each DOF.
    fn excess_kurtosis(specs: &JitterSpecs, dt: f64, n: usize, seed: u64) -> [f64; 4] {
        let xs = settled(specs, dt, n, seed);
        std::array::from_fn(|d| {
            let (m2, m4) = moments(&xs, d);
            m4 / (m2 * m2) - 3.0
        })
    }

    #[test]
    fn the_kurtosis_bound_predicts_a_short_filter_and_the_benches_are_gaussian() {
        // A broad band-pass with a short memory keeps some of the uniform drive's
        // flatness: the predicted excess kurtosis is visible, and measured.
        let spec = only(|s| {
            s.resonances = vec![Resonance {
                f_hz: 2500.0,
                q: 0.5,
                peak_asd: 1e-9,
            }]
        });
        let specs = uniform(spec);
        let dt = 1e-4;
        let predicted = -Jitter::new(&specs, dt).max_excess_kurtosis();
        assert!(predicted < -0.15, "{predicted}");
        for k in excess_kurtosis(&specs, dt, 100_000, 9) {
            // σ of the sample kurtosis ≈ √(24/n) ≈ 0.015 for near-Gaussian data,
            // a little more for this slightly correlated one.
            assert!((k - predicted).abs() < 0.07, "{k} vs {predicted}");
        }
        // The bench's filters average over hundreds of samples and more.
        let bench = crate::bench::Bench::virgo_lab();
        let plant = bench.plant.expect("the virgo-lab bench has a plant");
        let k = Jitter::new(&plant.jitter, 1.0 / plant.rate_hz).max_excess_kurtosis();
        assert!(k < 1e-2, "{k}");
    }

    /// One-sided PSD of each DOF at the frequencies `bins · fs / len` by Welch's
    /// method: Hann segments of `len` samples at 50 % overlap, each less its mean,
    /// the DFT at those bins only, `2 |X|² / (fs Σ w²)`, averaged.
    fn welch_at(xs: &[[f64; 4]], fs: f64, len: usize, bins: &[usize]) -> Vec<[f64; 4]> {
        let tau = std::f64::consts::TAU;
        let w: Vec<f64> = (0..len)
            .map(|n| 0.5 - 0.5 * (tau * n as f64 / len as f64).cos())
            .collect();
        let w2: f64 = w.iter().map(|w| w * w).sum();
        // The window times e^{−iωn} per bin, once.
        let kernels: Vec<Vec<(f64, f64)>> = bins
            .iter()
            .map(|&k| {
                (0..len)
                    .map(|n| {
                        let phase = tau * (k * n % len) as f64 / len as f64;
                        (w[n] * phase.cos(), -w[n] * phase.sin())
                    })
                    .collect()
            })
            .collect();
        let mut psd = vec![[0.0; 4]; bins.len()];
        let mut segments = 0;
        for start in (0..=xs.len() - len).step_by(len / 2) {
            let seg = &xs[start..start + len];
            for d in 0..4 {
                let mean = seg.iter().map(|x| x[d]).sum::<f64>() / len as f64;
                for (p, kernel) in psd.iter_mut().zip(&kernels) {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (x, (c, s)) in seg.iter().zip(kernel) {
                        re += c * (x[d] - mean);
                        im += s * (x[d] - mean);
                    }
                    p[d] += 2.0 * (re * re + im * im) / (fs * w2);
                }
            }
            segments += 1;
        }
        for p in &mut psd {
            for v in p.iter_mut() {
                *v /= f64::from(segments);
            }
        }
        psd
    }

    #[test]
    fn drift_with_a_rolloff_has_the_closed_form_spectrum() {
        // Written out here: a f_ref / √(f² + f_c²) / √(1 + (f/f_roll)²). Scaled to be
        // quick: f_c = 0.05 Hz, f_roll = 1 Hz at 100 Hz sampling, judged 0.5 … 4 Hz
        // (up to fs/25, where the two exactly discretised lags are within 1 % of the
        // analog form). Without the roll-off the PSD would be 1.24 to 17 times higher.
        let (a, f_ref, f_c, f_roll) = (2e-6, 0.1, 0.05, 1.0);
        let closed =
            |f: f64| a * f_ref / (f * f + f_c * f_c).sqrt() / (1.0 + (f / f_roll).powi(2)).sqrt();
        let spec = only(|s| {
            s.drift_asd = a;
            s.drift_ref_hz = f_ref;
            s.drift_corner_hz = f_c;
            s.drift_rolloff_hz = Some(f_roll);
        });
        for f in [0.01, 0.5, 2.0, 40.0] {
            assert!(
                (spec.asd(f) / closed(f) - 1.0).abs() < 1e-12,
                "model at {f} Hz"
            );
        }
        // 41 s segments: bin 20 or more, where the Hann window's smoothing of this
        // steep spectrum biases the estimate by ~1/k² (0.25 % at bin 20).
        let (fs, len) = (100.0, 4096);
        let xs = settled(&uniform(spec), 1.0 / fs, 1_200_000, 5);
        let bins = [20, 41, 82, 164];
        // 585 segments × 4 independent DOFs: σ of each mean ≈ √(1.056 / 2340) ≈ 2.1 %,
        // of one DOF ≈ 4.2 %; the bounds are about 4 σ.
        for (p, &k) in welch_at(&xs, fs, len, &bins).iter().zip(&bins) {
            let f = k as f64 * fs / len as f64;
            let want = closed(f).powi(2);
            for (d, v) in p.iter().enumerate() {
                assert!(
                    (v / want - 1.0).abs() < 0.18,
                    "DOF {d} at {f} Hz: {v:e} vs {want:e}"
                );
            }
            let mean = p.iter().sum::<f64>() / 4.0;
            assert!(
                (mean / want - 1.0).abs() < 0.09,
                "mean at {f} Hz: {mean:e} vs {want:e}"
            );
        }
    }

    /// A bench-like spec of every component; `k` scales most levels.
    fn everything(k: f64) -> DofJitterSpec {
        let res = |f_hz: f64, q: f64, peak_asd: f64| Resonance { f_hz, q, peak_asd };
        DofJitterSpec {
            drift_asd: 1e-4 * k,
            drift_ref_hz: 0.01,
            drift_corner_hz: 1e-4,
            drift_rolloff_hz: None,
            air_asd: 1e-5 * k,
            air_corner_hz: 0.3,
            resonances: vec![res(87.0, 15.0, 3e-9 * k), res(143.0, 25.0, 1.5e-9)],
            floor_asd: 5e-11,
        }
    }

    fn everything_four() -> JitterSpecs {
        JitterSpecs {
            x: everything(1.0),
            y: everything(0.8),
            theta_y: everything(0.02),
            theta_x: everything(0.015),
        }
    }

    #[test]
    fn without_a_rolloff_the_output_is_bit_for_bit_what_it_was() {
        // Recorded with the generator as it was before `drift_rolloff_hz` existed
        // (parent of the commit that added it): an FNV-1a-style hash of the bits of
        // 50 000 steps of the four DOFs, and the last step. (It goes through `exp` of
        // the platform's libm in the discretisation.)
        let mut g = Jitter::new(&everything_four(), 1e-4);
        let mut noise = Noise::new(2024);
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut last = [0.0; 4];
        for _ in 0..50_000 {
            last = g.step(&mut noise);
            for v in last {
                h = (h ^ v.to_bits()).wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        assert_eq!(h, 0x5bbb_e0a8_2b7b_3db0);
        assert_eq!(
            last.map(f64::to_bits),
            [
                13757978208029065854,
                13736989016583225992,
                4488373625285756710,
                13722969296185644624
            ]
        );
    }

    #[test]
    fn a_rolloff_changes_its_own_dof_only() {
        // Roll-offs on y and θx: x and θy pass through their lane exactly, and every
        // DOF takes the same deviates as without roll-offs.
        let plain = everything_four();
        let mut rolled = plain.clone();
        rolled.y.drift_rolloff_hz = Some(0.01);
        rolled.theta_x.drift_rolloff_hz = Some(3.0);
        let run = |specs: &JitterSpecs| {
            let mut g = Jitter::new(specs, 1e-4);
            let mut noise = Noise::new(77);
            (0..20_000).map(|_| g.step(&mut noise)).collect::<Vec<_>>()
        };
        let (a, b) = (run(&plain), run(&rolled));
        for (a, b) in a.iter().zip(&b) {
            assert_eq!(a[0].to_bits(), b[0].to_bits());
            assert_eq!(a[2].to_bits(), b[2].to_bits());
        }
        assert!(a.iter().zip(&b).all(|(a, b)| a[1] != b[1] && a[3] != b[3]));
    }

    #[test]
    fn the_lag_cascade_ratio_is_the_summed_one() {
        // Short memories, where summing the impulse response is exact enough.
        for (p, q) in [
            (0.9, 0.0),
            (0.99, 0.5),
            (0.95, 0.95),
            (0.999, 0.99),
            (0.3, 0.998),
        ] {
            let (mut y, mut z, mut first) = (0.0, 0.0, true);
            let summed = impulse_ratio(|| {
                y = p * y + if first { 1.0 } else { 0.0 };
                first = false;
                z = q * z + y;
                z
            });
            let closed = lag_cascade_ratio(p, q);
            assert!(
                (closed / summed - 1.0).abs() < 1e-9,
                "{p} {q}: {closed} vs {summed}"
            );
        }
        // One lag: (1 − p²)/(1 + p²).
        let p: f64 = 0.999_999_9;
        let one = lag_cascade_ratio(p, 0.0);
        assert!((one / ((1.0 - p * p) / (1.0 + p * p)) - 1.0).abs() < 1e-6);
        // The bench's drift (10 kHz, corner 1e-4 Hz, roll-off 0.01 Hz): a long memory,
        // a ratio of ~1e-7.
        let lag = |f: f64| (-std::f64::consts::TAU * f * 1e-4).exp();
        let r = lag_cascade_ratio(lag(1e-4), lag(0.01));
        assert!(r > 0.0 && r < 1e-6, "{r}");
    }

    #[test]
    fn model_asd_adds_components_in_quadrature() {
        let spec = only(|s| {
            s.air_asd = 3.0;
            s.floor_asd = 4.0;
            s.air_corner_hz = 1e6;
        });
        assert!((spec.asd(1.0) - 5.0).abs() < 1e-9);
    }
}
