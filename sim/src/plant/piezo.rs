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

/// The time-domain model of one axis.
#[derive(Debug, Clone)]
pub struct PiezoAxis {
    spec: PiezoAxisSpec,
    play_v: f64,
    applied_v: f64,
    creep: Discrete1,
    mechanics: Discrete2,
}

impl PiezoAxis {
    /// An axis at rest at `v_zero`, sampled every `dt_s`.
    pub fn new(spec: PiezoAxisSpec, dt_s: f64) -> Self {
        let creep_corner_hz = 1.0 / (std::f64::consts::TAU * spec.creep_time_s);
        PiezoAxis {
            spec,
            play_v: spec.v_zero,
            applied_v: spec.v_zero,
            creep: Discrete1::new(creep_corner_hz, spec.creep_fraction, dt_s),
            mechanics: Discrete2::resonance(spec.resonance_hz, spec.damping, dt_s),
        }
    }

    /// The description.
    pub fn spec(&self) -> &PiezoAxisSpec {
        &self.spec
    }

    /// Voltage actually applied after the rails, V.
    pub fn applied_v(&self) -> f64 {
        self.applied_v
    }

    /// Whether the last command hit a rail.
    pub fn saturated(&self) -> bool {
        self.applied_v <= self.spec.v_min || self.applied_v >= self.spec.v_max
    }

    /// Present mirror tilt, rad.
    pub fn tilt_rad(&self) -> f64 {
        self.mechanics.output()
    }

    /// Hold `command_v` for one period; return the tilt at its end, rad.
    /// Non-finite commands are treated as "hold the last applied voltage".
    #[inline]
    pub fn step(&mut self, command_v: f64) -> f64 {
        let s = &self.spec;
        let v = if command_v.is_finite() {
            command_v.clamp(s.v_min, s.v_max)
        } else {
            self.applied_v
        };
        self.applied_v = v;
        self.play_v = self.play_v.clamp(v - s.hysteresis_v, v + s.hysteresis_v);
        let v_eff = (1.0 - s.hysteresis_weight) * v + s.hysteresis_weight * self.play_v;
        let static_tilt = s.gain_rad_per_v * (v_eff - s.v_zero);
        let creep = self.creep.step(static_tilt);
        self.mechanics.step(static_tilt + creep)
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

    fn settle(p: &mut PiezoAxis, v: f64) -> f64 {
        let mut t = 0.0;
        for _ in 0..2000 {
            t = p.step(v);
        }
        t
    }

    #[test]
    fn rails_bound_the_tilt_whatever_the_command() {
        let mut p = PiezoAxis::new(spec(), 1e-4);
        let (lo, hi) = spec().range_rad();
        for v in [1e9, f64::INFINITY, -1e9, f64::NAN, 300.0] {
            let t = settle(&mut p, v);
            assert!(t >= lo - 1e-12 && t <= hi + 1e-12, "{v}: {t}");
        }
        settle(&mut p, 1e9);
        assert!(p.saturated());
    }

    #[test]
    fn monotonic_steps_past_a_reversal_have_exactly_the_static_gain() {
        let mut p = PiezoAxis::new(spec(), 1e-4);
        settle(&mut p, 40.0);
        let a = settle(&mut p, 60.0);
        let b = settle(&mut p, 70.0);
        assert!(((b - a) / 10.0 - 1.4e-5).abs() < 1e-12);
        // Coming back down, the play operator lags: a hysteresis loop.
        let c = settle(&mut p, 60.0);
        assert!((c - a).abs() > 1e-6);
        assert!((c - a - 1.4e-5 * 0.5 * 2.0).abs() < 1e-12);
    }
}
