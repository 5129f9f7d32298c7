//! Photodetection and digitisation: segment powers → photocurrents → volts with
//! shot and electronic noise → ADC counts with quantisation and clipping.

use super::random::Noise;

/// Elementary charge, C.
const ELEMENTARY_CHARGE_C: f64 = 1.602_176_634e-19;

/// Front end of a quadrant (or PSD) readout channel set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrontEnd {
    /// Optical power reaching the detector, W.
    pub power_w: f64,
    /// Responsivity, A/W.
    pub responsivity_a_per_w: f64,
    /// Transimpedance gain, V/A.
    pub transimpedance_v_per_a: f64,
    /// Electronic (amplifier) noise per channel, V/√Hz, white.
    pub electronic_noise_v_per_rthz: f64,
}

impl FrontEnd {
    /// The per-sample constants of this front end at sample rate `rate_hz`
    /// (noise bandwidth `fs/2`).
    pub fn channels(&self, rate_hz: f64) -> Channels {
        let bandwidth = 0.5 * rate_hz;
        let r = self.transimpedance_v_per_a;
        Channels {
            volts_per_fraction: self.power_w * self.responsivity_a_per_w * r,
            // σ² = 2 q I B R² = (2 q B R) · (I R): the shot variance per signal volt.
            shot_var_v2_per_v: 2.0 * ELEMENTARY_CHARGE_C * bandwidth * r,
            electronic_var_v2: self.electronic_noise_v_per_rthz.powi(2) * bandwidth,
        }
    }

    /// Channel voltages for detector power fractions `fractions` (of `power_w`,
    /// scaled by `power_factor` for a blocked or clipped beam), with shot noise
    /// (`√(2 q I)` A/√Hz) and electronic noise over the bandwidth `fs/2`.
    pub fn volts<const N: usize>(
        &self,
        fractions: [f64; N],
        power_factor: f64,
        rate_hz: f64,
        noise: &mut Noise,
    ) -> [f64; N] {
        let mut z = [0.0; N];
        noise.fill_normal(&mut z);
        self.channels(rate_hz).volts(fractions, power_factor, &z)
    }
}

/// A front end reduced to the constants one sample needs ([`FrontEnd::channels`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Channels {
    /// Signal volts per fraction of the detector power reaching a channel.
    pub volts_per_fraction: f64,
    /// Shot-noise variance per volt of signal, V²/V.
    pub shot_var_v2_per_v: f64,
    /// Electronic-noise variance over the bandwidth, V².
    pub electronic_var_v2: f64,
}

impl Channels {
    /// Channel voltages for power fractions `fractions` scaled by `power_factor`,
    /// with one standard normal deviate per channel in `z`. Shot and electronic
    /// noise are independent Gaussians: one deviate carries their summed variance.
    #[inline]
    pub fn volts<const N: usize>(
        &self,
        fractions: [f64; N],
        power_factor: f64,
        z: &[f64; N],
    ) -> [f64; N] {
        let g = self.volts_per_fraction * power_factor;
        let mut out = [0.0; N];
        for ((o, f), z) in out.iter_mut().zip(fractions).zip(z) {
            // A select, not `f64::max` (whose NaN rule costs a blend); NaN > 0 is
            // false, so a NaN fraction gives 0 either way.
            let signal_v = g * if f > 0.0 { f } else { 0.0 };
            let var = self.shot_var_v2_per_v * signal_v + self.electronic_var_v2;
            *o = signal_v + var.sqrt() * z;
        }
        out
    }
}

/// A bipolar ADC.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Adc {
    /// Resolution, bits (sign included).
    pub bits: u32,
    /// Full-scale input at unity gain, V (the input range is ±full scale).
    pub full_scale_v: f64,
}

impl Adc {
    /// Volts per count at a programmable gain.
    pub fn volts_per_count(&self, gain: f64) -> f64 {
        self.full_scale_v / gain / f64::from(1u32 << (self.bits - 1))
    }

    /// Convert to counts at a programmable gain; `true` if the sample clipped.
    pub fn convert(&self, volts: f64, gain: f64) -> (i32, bool) {
        let max = (1i64 << (self.bits - 1)) - 1;
        let min = -(1i64 << (self.bits - 1));
        let c = (volts / self.volts_per_count(gain)).round();
        if c.is_nan() {
            return (0, true);
        }
        if c > max as f64 {
            (max as i32, true)
        } else if c < min as f64 {
            (min as i32, true)
        } else {
            (c as i32, false)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adc_quantises_and_clips() {
        let adc = Adc {
            bits: 24,
            full_scale_v: 10.0,
        };
        let lsb = 10.0 / 8_388_608.0;
        assert_eq!(adc.convert(0.0, 1.0), (0, false));
        assert_eq!(adc.convert(3.0 * lsb + 0.4 * lsb, 1.0), (3, false));
        assert_eq!(adc.convert(-3.6 * lsb, 1.0), (-4, false));
        assert_eq!(adc.convert(12.0, 1.0), (8_388_607, true));
        assert_eq!(adc.convert(-12.0, 1.0), (-8_388_608, true));
        assert_eq!(adc.convert(6.0, 2.0), (8_388_607, true));
        assert_eq!(adc.convert(f64::NAN, 1.0), (0, true));
    }

    #[test]
    fn shot_noise_has_the_poisson_variance() {
        let fe = FrontEnd {
            power_w: 1e-3,
            responsivity_a_per_w: 0.5,
            transimpedance_v_per_a: 1e4,
            electronic_noise_v_per_rthz: 0.0,
        };
        let mut noise = Noise::new(7);
        let n = 50_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| fe.volts([1.0], 1.0, 1e4, &mut noise)[0])
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // I = 0.5 mA, σ_I² = 2 q I (fs/2), σ_V = σ_I · 10 kΩ.
        let want = 2.0 * ELEMENTARY_CHARGE_C * 5e-4 * 5e3 * 1e8;
        assert!((mean - 5.0).abs() < 1e-5);
        assert!((var / want - 1.0).abs() < 0.03, "{var} vs {want}");
    }
}
