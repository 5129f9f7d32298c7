//! The motorised translation stage under the PSD: a position in pulses, moving
//! at a constant speed to its target, within travel limits.

/// Stage description.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageSpec {
    /// Motor pulses per metre of travel.
    pub pulses_per_m: f64,
    /// Travel limits `(min, max)` in pulses from the mechanical origin.
    pub travel_pulses: (i64, i64),
    /// Speed, pulses per second.
    pub speed_pulses_per_s: f64,
}

/// A requested target lies outside the travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("target {target} pulses is outside the travel {min}..={max}")]
pub struct OutOfTravel {
    /// The requested target, pulses.
    pub target: i64,
    /// Lower limit, pulses.
    pub min: i64,
    /// Upper limit, pulses.
    pub max: i64,
}

/// Stage state.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    spec: StageSpec,
    position: f64,
    target: i64,
}

impl Stage {
    /// A stage at the origin.
    pub fn new(spec: StageSpec) -> Self {
        Stage {
            spec,
            position: 0.0,
            target: 0,
        }
    }

    /// The description.
    pub fn spec(&self) -> &StageSpec {
        &self.spec
    }

    /// Present position, whole pulses (as the controller reports it).
    pub fn position_pulses(&self) -> i64 {
        self.position.round() as i64
    }

    /// Present position, m (continuous, what the optics sees).
    pub fn position_m(&self) -> f64 {
        self.position / self.spec.pulses_per_m
    }

    /// Whether the stage is moving.
    pub fn busy(&self) -> bool {
        (self.position - self.target as f64).abs() > 1e-9
    }

    /// Start a move to an absolute target, pulses.
    pub fn move_to(&mut self, target: i64) -> Result<(), OutOfTravel> {
        let (min, max) = self.spec.travel_pulses;
        if target < min || target > max {
            return Err(OutOfTravel { target, min, max });
        }
        self.target = target;
        Ok(())
    }

    /// Stop where it is (the target becomes the present whole-pulse position).
    pub fn stop(&mut self) {
        self.position = self.position.round();
        self.target = self.position as i64;
    }

    /// Change the travel speed (the controller's `D:` maximum speed), pulses per
    /// second; non-positive or non-finite speeds are ignored.
    pub fn set_speed_pulses_per_s(&mut self, speed: f64) {
        if speed.is_finite() && speed > 0.0 {
            self.spec.speed_pulses_per_s = speed;
        }
    }

    /// Declare the present position the origin.
    pub fn set_origin(&mut self) {
        self.stop();
        self.target -= self.position as i64;
        self.position = 0.0;
    }

    /// Advance time by `dt_s`.
    #[inline]
    pub fn advance(&mut self, dt_s: f64) {
        let step = self.spec.speed_pulses_per_s * dt_s;
        let d = self.target as f64 - self.position;
        self.position = if d.abs() <= step {
            self.target as f64
        } else {
            self.position + step * d.signum()
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_at_its_speed_and_refuses_out_of_travel() {
        let mut s = Stage::new(StageSpec {
            pulses_per_m: 1e6,
            travel_pulses: (-1000, 1000),
            speed_pulses_per_s: 100.0,
        });
        s.move_to(50).unwrap();
        s.advance(0.25);
        assert_eq!(s.position_pulses(), 25);
        assert!(s.busy());
        s.advance(1.0);
        assert_eq!(s.position_pulses(), 50);
        assert!(!s.busy());
        assert!((s.position_m() - 50e-6).abs() < 1e-15);
        s.set_speed_pulses_per_s(400.0);
        s.move_to(0).unwrap();
        s.advance(0.1);
        assert_eq!(s.position_pulses(), 10);
        assert_eq!(
            s.move_to(2000),
            Err(OutOfTravel {
                target: 2000,
                min: -1000,
                max: 1000
            })
        );
    }
}
