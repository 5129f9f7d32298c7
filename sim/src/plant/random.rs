//! The plant's one source of randomness: a seeded, portable generator, so the
//! same seed gives bit-identical streams on every run and every machine.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Seeded Gaussian noise source.
#[derive(Debug, Clone)]
pub struct Noise {
    rng: Xoshiro256PlusPlus,
}

impl Noise {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Noise {
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// One standard normal deviate.
    pub fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Fill `out` with standard normal deviates (the same sequence as as many
    /// calls of [`Noise::normal`]).
    pub fn fill_normal(&mut self, out: &mut [f64]) {
        for o in out {
            *o = self.normal();
        }
    }
}
