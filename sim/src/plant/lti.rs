//! Exactly discretised linear systems for the plant: what a continuous physical
//! system does between two samples when its input is held constant (zero-order
//! hold), computed from the matrix exponential, not from a bilinear
//! approximation. Used for the piezo mechanics and for shaping the jitter noise.
//!
//! (Controllers are designed differently, by the bilinear transform with
//! prewarping, in `bpc-daq`; the plant models physics, so it discretises the way
//! the physics behaves under a DAC.)

/// A 2×2 real matrix, row major.
type M2 = [[f64; 2]; 2];

fn mul(a: M2, b: M2) -> M2 {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

/// `exp(A t)` by scaling and squaring with a 12th-order Taylor series.
fn expm(a: M2, t: f64) -> M2 {
    let norm = a.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs())) * t;
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as u32
    } else {
        0
    };
    let s = t / f64::from(1u32 << squarings.min(30));
    let x = [[a[0][0] * s, a[0][1] * s], [a[1][0] * s, a[1][1] * s]];
    let mut term = [[1.0, 0.0], [0.0, 1.0]];
    let mut sum = term;
    for k in 1..=12 {
        term = mul(term, x);
        let k = f64::from(k);
        term = [
            [term[0][0] / k, term[0][1] / k],
            [term[1][0] / k, term[1][1] / k],
        ];
        for i in 0..2 {
            for j in 0..2 {
                sum[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings.min(30) {
        sum = mul(sum, sum);
    }
    sum
}

/// A continuous second-order system `ẋ = A x + B u`, `y = C x`, discretised
/// exactly for a held input over one sample period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete2 {
    phi: M2,
    gamma: [f64; 2],
    c: [f64; 2],
    state: [f64; 2],
}

impl Discrete2 {
    /// Discretise `ẋ = A x + B u`, `y = C x` at period `dt_s`. `A` must be
    /// invertible (true for every stable system used here).
    pub fn new(a: M2, b: [f64; 2], c: [f64; 2], dt_s: f64) -> Self {
        let phi = expm(a, dt_s);
        // Γ = A⁻¹ (Φ - I) B.
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        let inv = [
            [a[1][1] / det, -a[0][1] / det],
            [-a[1][0] / det, a[0][0] / det],
        ];
        let pm = [[phi[0][0] - 1.0, phi[0][1]], [phi[1][0], phi[1][1] - 1.0]];
        let m = mul(inv, pm);
        let gamma = [
            m[0][0] * b[0] + m[0][1] * b[1],
            m[1][0] * b[0] + m[1][1] * b[1],
        ];
        Discrete2 {
            phi,
            gamma,
            c,
            state: [0.0; 2],
        }
    }

    /// A resonance `ω²/(s² + 2ζω s + ω²)` (unit gain at DC): a piezo platform.
    pub fn resonance(f_hz: f64, damping: f64, dt_s: f64) -> Self {
        let w = std::f64::consts::TAU * f_hz;
        Discrete2::new(
            [[0.0, 1.0], [-w * w, -2.0 * damping * w]],
            [0.0, w * w],
            [1.0, 0.0],
            dt_s,
        )
    }

    /// A band-pass `(ω/Q) s/(s² + (ω/Q) s + ω²)` (unit gain at the peak, zero at
    /// DC): an acoustic mount resonance driven by broadband noise.
    pub fn band_pass(f_hz: f64, q: f64, dt_s: f64) -> Self {
        let w = std::f64::consts::TAU * f_hz;
        Discrete2::new(
            [[0.0, 1.0], [-w * w, -w / q]],
            [0.0, 1.0],
            [0.0, w / q],
            dt_s,
        )
    }

    /// The discretisation `(Φ, Γ, C)`: `x ← Φ x + Γ u`, `y = C x`.
    pub fn coefficients(&self) -> (M2, [f64; 2], [f64; 2]) {
        (self.phi, self.gamma, self.c)
    }

    /// Set the state so that the output rests at `y` under a constant input `y`
    /// (only meaningful for unit-DC-gain systems such as [`Discrete2::resonance`]).
    pub fn settle_at(&mut self, y: f64) {
        self.state = [y, 0.0];
    }

    /// Present output.
    #[inline]
    pub fn output(&self) -> f64 {
        self.c[0] * self.state[0] + self.c[1] * self.state[1]
    }

    /// Hold `u` for one period; return the output at the end of it.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        let [x0, x1] = self.state;
        self.state = [
            self.phi[0][0] * x0 + self.phi[0][1] * x1 + self.gamma[0] * u,
            self.phi[1][0] * x0 + self.phi[1][1] * x1 + self.gamma[1] * u,
        ];
        self.output()
    }
}

/// A first-order lag `g ω_c/(s + ω_c)`, exactly discretised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete1 {
    a: f64,
    b: f64,
    y: f64,
}

impl Discrete1 {
    /// Corner `corner_hz`, DC gain `gain`, period `dt_s`.
    pub fn new(corner_hz: f64, gain: f64, dt_s: f64) -> Self {
        let a = (-std::f64::consts::TAU * corner_hz * dt_s).exp();
        Discrete1 {
            a,
            b: gain * (1.0 - a),
            y: 0.0,
        }
    }

    /// The discretisation `(a, b)`: `y ← a y + b u`.
    pub fn coefficients(&self) -> (f64, f64) {
        (self.a, self.b)
    }

    /// Hold `u` for one period; return the output at the end of it.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        self.y = self.a * self.y + self.b * u;
        self.y
    }

    /// Present output.
    #[inline]
    pub fn output(&self) -> f64 {
        self.y
    }

    /// Set the output.
    pub fn set(&mut self, y: f64) {
        self.y = y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resonance_step_response_matches_the_closed_form() {
        // Underdamped unit step: y(t) = 1 - e^{-ζωt}(cos ω_d t + ζ/√(1-ζ²) sin ω_d t).
        let (f, z, dt) = (1000.0, 0.05, 1e-4);
        let mut r = Discrete2::resonance(f, z, dt);
        let w = std::f64::consts::TAU * f;
        let wd = w * (1.0 - z * z).sqrt();
        for k in 1..=200 {
            let y = r.step(1.0);
            let t = k as f64 * dt;
            let want = 1.0
                - (-z * w * t).exp() * ((wd * t).cos() + z / (1.0 - z * z).sqrt() * (wd * t).sin());
            assert!((y - want).abs() < 1e-10, "k={k}: {y} vs {want}");
        }
    }

    #[test]
    fn first_order_lag_is_exact_for_a_held_input() {
        let mut l = Discrete1::new(10.0, 2.0, 1e-3);
        let mut y = 0.0;
        for k in 1..=50 {
            y = l.step(1.0);
            let want = 2.0 * (1.0 - (-std::f64::consts::TAU * 10.0 * k as f64 * 1e-3).exp());
            assert!((y - want).abs() < 1e-13);
        }
        assert!(y < 2.0);
    }

    #[test]
    fn band_pass_rejects_dc() {
        let mut b = Discrete2::band_pass(100.0, 10.0, 1e-4);
        let mut y = 1.0;
        for _ in 0..200_000 {
            y = b.step(1.0);
        }
        assert!(y.abs() < 1e-9, "{y}");
    }
}
