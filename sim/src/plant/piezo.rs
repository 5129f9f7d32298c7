//! A tip/tilt piezo mirror axis: amplifier rails, static gain, hysteresis, creep
//! and the first mechanical resonance.
//!
//! Signal chain for one axis, per sample:
//! 1. the commanded voltage is clamped to the amplifier rails `[v_min, v_max]`
//!    (the range limit: no command can tilt the mirror beyond it);
//! 2. hysteresis: a play (backlash) operator of half width `hysteresis_v` mixed
//!    with weight `hysteresis_weight` — a monotonic sweep has exactly the static
//!    gain once past a reversal, a reversal lags by up to `2·w·h` volts;
//! 3. static tilt `gain · (v_eff - v_zero)`;
//! 4. creep: a slow first-order drift towards `(1 + creep_fraction)` of the static
//!    tilt with time constant `creep_time_s`;
//! 5. the platform + mirror resonance `ω²/(s² + 2ζω s + ω²)`.
//!
//! The model's "true gain" (what a calibration must recover) is `gain_rad_per_v`:
//! the short-term slope, before creep.

use super::lti::{Discrete1, Discrete2};

/// Datasheet-style description of one axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoAxisSpec {
    /// Static gain, rad of mirror tilt per volt.
    pub gain_rad_per_v: f64,
    /// Lower amplifier rail, V.
    pub v_min: f64,
    /// Upper amplifier rail, V.
    pub v_max: f64,
    /// Voltage of zero tilt, V.
    pub v_zero: f64,
    /// First resonance of platform + mirror, Hz.
    pub resonance_hz: f64,
    /// Damping ratio of that resonance.
    pub damping: f64,
    /// Half width of the play operator, V.
    pub hysteresis_v: f64,
    /// Weight of the play operator in [0, 1].
    pub hysteresis_weight: f64,
    /// Long-term creep as a fraction of the static tilt.
    pub creep_fraction: f64,
    /// Creep time constant, s.
    pub creep_time_s: f64,
}

impl PiezoAxisSpec {
    /// Mirror tilt range `(min_rad, max_rad)` reachable within the rails (static).
    pub fn range_rad(&self) -> (f64, f64) {
        let a = self.gain_rad_per_v * (self.v_min - self.v_zero);
        let b = self.gain_rad_per_v * (self.v_max - self.v_zero);
        (a.min(b), a.max(b))
    }
}

/// The time-domain model of the four axes `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`,
/// each with its own spec, stepped together lane by lane (the layout lets the
/// compiler turn the per-axis chain into vector operations).
#[derive(Debug, Clone)]
pub struct Piezos {
    specs: [PiezoAxisSpec; 4],
    v_min: [f64; 4],
    v_max: [f64; 4],
    v_zero: [f64; 4],
    gain_rad_per_v: [f64; 4],
    hysteresis_v: [f64; 4],
    hysteresis_weight: [f64; 4],
    play_v: [f64; 4],
    applied_v: [f64; 4],
    creep_a: [f64; 4],
    creep_b: [f64; 4],
    creep_rad: [f64; 4],
    phi: [[[f64; 4]; 2]; 2],
    gamma: [[f64; 4]; 2],
    c: [[f64; 4]; 2],
    state: [[f64; 4]; 2],
}

impl Piezos {
    /// Four axes at rest at their `v_zero`, sampled every `dt_s`.
    pub fn new(specs: [PiezoAxisSpec; 4], dt_s: f64) -> Self {
        let creep = specs.map(|s| {
            let corner_hz = 1.0 / (std::f64::consts::TAU * s.creep_time_s);
            Discrete1::new(corner_hz, s.creep_fraction, dt_s).coefficients()
        });
        let mech =
            specs.map(|s| Discrete2::resonance(s.resonance_hz, s.damping, dt_s).coefficients());
        let lanes = |f: &dyn Fn(usize) -> f64| -> [f64; 4] { std::array::from_fn(f) };
        Piezos {
            specs,
            v_min: specs.map(|s| s.v_min),
            v_max: specs.map(|s| s.v_max),
            v_zero: specs.map(|s| s.v_zero),
            gain_rad_per_v: specs.map(|s| s.gain_rad_per_v),
            hysteresis_v: specs.map(|s| s.hysteresis_v),
            hysteresis_weight: specs.map(|s| s.hysteresis_weight),
            play_v: specs.map(|s| s.v_zero),
            applied_v: specs.map(|s| s.v_zero),
            creep_a: creep.map(|c| c.0),
            creep_b: creep.map(|c| c.1),
            creep_rad: [0.0; 4],
            phi: [0, 1].map(|i| [0, 1].map(|j| lanes(&|a| mech[a].0[i][j]))),
            gamma: [0, 1].map(|k| lanes(&|a| mech[a].1[k])),
            c: [0, 1].map(|k| lanes(&|a| mech[a].2[k])),
            state: [[0.0; 4]; 2],
        }
    }

    /// The description of `axis`.
    pub fn spec(&self, axis: usize) -> &PiezoAxisSpec {
        &self.specs[axis]
    }

    /// Voltage actually applied to `axis` after the rails, V.
    pub fn applied_v(&self, axis: usize) -> f64 {
        self.applied_v[axis]
    }

    /// Voltages actually applied to the four axes after the rails, V.
    pub fn applied_volts(&self) -> [f64; 4] {
        self.applied_v
    }

    /// Whether the last command of `axis` hit a rail.
    pub fn saturated(&self, axis: usize) -> bool {
        self.applied_v[axis] <= self.v_min[axis] || self.applied_v[axis] >= self.v_max[axis]
    }

    /// Present mirror tilt of `axis`, rad.
    pub fn tilt_rad(&self, axis: usize) -> f64 {
        self.c[0][axis] * self.state[0][axis] + self.c[1][axis] * self.state[1][axis]
    }

    /// Hold `command_v` on the four axes for one period; return the tilts at its
    /// end, rad. A non-finite command holds that axis's last applied voltage.
    #[inline]
    pub fn step(&mut self, command_v: [f64; 4]) -> [f64; 4] {
        let mut tilt = [0.0; 4];
        for i in 0..4 {
            // Plain comparisons (not `f64::clamp`, whose NaN handling costs a blend
            // per bound): a non-finite command never reaches them.
            let c = command_v[i];
            let bounded = if c > self.v_max[i] {
                self.v_max[i]
            } else if c < self.v_min[i] {
                self.v_min[i]
            } else {
                c
            };
            let v = if c.is_finite() {
                bounded
            } else {
                self.applied_v[i]
            };
            self.applied_v[i] = v;
            let h = self.hysteresis_v[i];
            let p = self.play_v[i];
            let play = if p > v + h {
                v + h
            } else if p < v - h {
                v - h
            } else {
                p
            };
            self.play_v[i] = play;
            let w = self.hysteresis_weight[i];
            let v_eff = (1.0 - w) * v + w * play;
            let static_tilt = self.gain_rad_per_v[i] * (v_eff - self.v_zero[i]);
            let creep = self.creep_a[i] * self.creep_rad[i] + self.creep_b[i] * static_tilt;
            self.creep_rad[i] = creep;
            let u = static_tilt + creep;
            let [x0, x1] = [self.state[0][i], self.state[1][i]];
            let n0 = self.phi[0][0][i] * x0 + self.phi[0][1][i] * x1 + self.gamma[0][i] * u;
            let n1 = self.phi[1][0][i] * x0 + self.phi[1][1][i] * x1 + self.gamma[1][i] * u;
            self.state[0][i] = n0;
            self.state[1][i] = n1;
            tilt[i] = self.c[0][i] * n0 + self.c[1][i] * n1;
        }
        tilt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> PiezoAxisSpec {
        PiezoAxisSpec {
            gain_rad_per_v: 1.4e-5,
            v_min: -20.0,
            v_max: 120.0,
            v_zero: 50.0,
            resonance_hz: 1500.0,
            damping: 0.05,
            hysteresis_v: 1.0,
            hysteresis_weight: 0.5,
            creep_fraction: 0.0,
            creep_time_s: 30.0,
        }
    }

    /// Four axes: the spec on lane 0, and other specs on the others, which must
    /// not disturb it.
    fn axes() -> Piezos {
        let mut other = spec();
        other.gain_rad_per_v = 2.0e-5;
        other.resonance_hz = 900.0;
        other.hysteresis_weight = 0.1;
        Piezos::new([spec(), other, other, other], 1e-4)
    }

    /// Hold `v` on lane 0 (and 50 V elsewhere) until settled; the tilt of lane 0.
    fn settle(p: &mut Piezos, v: f64) -> f64 {
        let mut t = [0.0; 4];
        for _ in 0..2000 {
            t = p.step([v, 50.0, 50.0, 50.0]);
        }
        t[0]
    }

    #[test]
    fn rails_bound_the_tilt_whatever_the_command() {
        let mut p = axes();
        let (lo, hi) = spec().range_rad();
        for v in [1e9, f64::INFINITY, -1e9, f64::NAN, 300.0] {
            let t = settle(&mut p, v);
            assert!(t >= lo - 1e-12 && t <= hi + 1e-12, "{v}: {t}");
        }
        settle(&mut p, 1e9);
        assert!(p.saturated(0) && !p.saturated(1));
        assert_eq!(p.applied_v(0), 120.0);
    }

    #[test]
    fn monotonic_steps_past_a_reversal_have_exactly_the_static_gain() {
        let mut p = axes();
        settle(&mut p, 40.0);
        let a = settle(&mut p, 60.0);
        let b = settle(&mut p, 70.0);
        assert!(((b - a) / 10.0 - 1.4e-5).abs() < 1e-12);
        // Coming back down, the play operator lags: a hysteresis loop.
        let c = settle(&mut p, 60.0);
        assert!((c - a).abs() > 1e-6);
        assert!((c - a - 1.4e-5 * 0.5 * 2.0).abs() < 1e-12);
    }

    #[test]
    fn each_axis_follows_its_own_spec() {
        let mut p = axes();
        let hold = |p: &mut Piezos, v: [f64; 4]| {
            let mut t = [0.0; 4];
            for _ in 0..2000 {
                t = p.step(v);
            }
            t
        };
        hold(&mut p, [40.0; 4]);
        let a = hold(&mut p, [60.0, 60.0, 50.0, 55.0]);
        let b = hold(&mut p, [70.0, 70.0, 50.0, 65.0]);
        assert!(((b[0] - a[0]) / 10.0 - 1.4e-5).abs() < 1e-12);
        assert!(((b[1] - a[1]) / 10.0 - 2.0e-5).abs() < 1e-12);
        assert!((a[2] - b[2]).abs() < 1e-15);
        assert!(((b[3] - a[3]) / 10.0 - 2.0e-5).abs() < 1e-12);
        assert_eq!(p.tilt_rad(1), b[1]);
        assert_eq!(p.applied_volts(), [70.0, 70.0, 50.0, 65.0]);
    }
}
