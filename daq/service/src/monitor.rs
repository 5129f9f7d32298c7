//! Aggregates of the aligned stream, sans-IO: the calibrated beam per DOF, the
//! decimated rows the recorder writes, BLRMS per band and the requirement
//! margin, all with `bpc-daq`'s numerics.
//!
//! Per sample: the quadrants are normalised (difference over sum), the control
//! matrix turns `[NF_h, NF_v, FF_h, FF_v]` into the four DOFs (m, m, rad, rad).
//! A sample without both quadrants gives NaN DOFs: spectra skip the segments
//! that hold one (counted by Welch, never averaged in), decimated windows
//! average only what they have and say how many samples that was.
//!
//! - BLRMS ([`crate::status::BLRMS_BANDS_HZ`]): 10 s Hann segments (0.1 Hz
//!   bins), 50 % overlap: a new value per DOF and band every 5 s.
//! - Requirement margin: Welch ASD with 1 s segments over 10 s, then the
//!   largest ASD / requirement ratio over the curve's frequencies that the ASD
//!   covers; recomputed every 10 s of data.
//!
//! A segment that holds a missing sample gives no spectral value (counted in
//! [`Monitor::skipped_segments`]); the last value stands until a whole
//! segment comes.

use bpc_daq::requirements::RequirementCurve;
use bpc_daq::servo::quadrant::{QuadrantSignals, normalise};
use bpc_daq::spectra::rms::{Band, BlrmsStream};
use bpc_daq::spectra::{Welch, WelchConfig};
use bpc_drivers::adc::psd::{PsdGeometry, reduce};

use crate::status::{BLRMS_BANDS_HZ, BeamStatus};
use crate::stream::{DecimatedRow, LoopState, QuadrantMean};

/// What the monitor needs to know about the bench.
#[derive(Debug, Clone)]
pub struct MonitorConfig {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Samples per decimated row.
    pub decimation: u32,
    /// Control matrix `C[dof][signal]`.
    pub control_matrix: [[f64; 4]; 4],
    /// The PSD's geometry (positions in m on the PSD).
    pub psd: PsdGeometry,
    /// Requirement curves per DOF.
    pub requirements: [Option<RequirementCurve>; 4],
    /// Seconds of data per requirement-margin estimate.
    pub margin_window_s: f64,
}

/// One sample in volts (and PSD counts) as the monitor takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorSample {
    /// Time of the sample, ns since the epoch.
    pub time_ns: u64,
    /// Board index.
    pub index: u64,
    /// NF segments, V.
    pub nf_v: Option<[f64; 4]>,
    /// FF segments, V.
    pub ff_v: Option<[f64; 4]>,
    /// PSD electrodes, counts.
    pub psd: Option<[i32; 4]>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Mean {
    sum: f64,
    n: u32,
}

impl Mean {
    fn add(&mut self, x: f64) {
        if x.is_finite() {
            self.sum += x;
            self.n += 1;
        }
    }
    fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / f64::from(self.n))
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct Window {
    time_ns: u64,
    index: u64,
    started: bool,
    samples: u32,
    counts: [u32; 4],
    dof: [Mean; 4],
    nf: [Mean; 3],
    ff: [Mean; 3],
    psd: [Mean; 2],
}

/// The monitor.
pub struct Monitor {
    config: MonitorConfig,
    window: Window,
    blrms: Vec<BlrmsStream>,
    welch: Vec<Welch>,
    margin_samples: u64,
    margin_len: u64,
    since_update: [Mean; 4],
    sums: [Mean; 2],
    status: BeamStatus,
    scratch: [Vec<f64>; 4],
    skipped_blrms: u64,
    skipped_welch: u64,
}

impl std::fmt::Debug for Monitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Monitor")
            .field("config", &self.config)
            .field("status", &self.status)
            .finish_non_exhaustive()
    }
}

/// The monitor's spectral estimators could not be built.
#[derive(Debug, thiserror::Error)]
#[error("monitor: {0}")]
pub struct MonitorError(String);

fn signals(q: QuadrantSignals) -> Option<QuadrantSignals> {
    (q.sum_v.is_finite() && q.sum_v > 0.0).then_some(q)
}

impl Monitor {
    /// A monitor for `config`.
    pub fn new(config: MonitorConfig) -> Result<Monitor, MonitorError> {
        let fs = config.rate_hz;
        let err = |e: bpc_daq::spectra::SpectraError| MonitorError(e.to_string());
        let bands: Vec<Band> = BLRMS_BANDS_HZ
            .iter()
            .filter(|(_, hi)| *hi <= fs / 2.0)
            .map(|&(lo, hi)| Band::new(lo, hi))
            .collect::<Result<_, _>>()
            .map_err(err)?;
        let blrms_len = (10.0 * fs).round() as usize;
        let welch_len = fs.round() as usize;
        let blrms = (0..4)
            .map(|_| BlrmsStream::new(WelchConfig::new(fs, blrms_len), &bands))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let welch = (0..4)
            .map(|_| Welch::new(WelchConfig::new(fs, welch_len)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let margin_len = (config.margin_window_s * fs).round().max(fs) as u64;
        Ok(Monitor {
            config,
            window: Window::default(),
            blrms,
            welch,
            margin_samples: 0,
            margin_len,
            since_update: Default::default(),
            sums: Default::default(),
            status: BeamStatus::default(),
            scratch: Default::default(),
            skipped_blrms: 0,
            skipped_welch: 0,
        })
    }

    /// The four DOFs of one sample (m, m, rad, rad); NaN without both quadrants.
    pub fn dofs(&self, nf_v: Option<[f64; 4]>, ff_v: Option<[f64; 4]>) -> [f64; 4] {
        let (Some(nf), Some(ff)) = (
            nf_v.map(normalise).and_then(signals),
            ff_v.map(normalise).and_then(signals),
        ) else {
            return [f64::NAN; 4];
        };
        let s = [nf.horizontal, nf.vertical, ff.horizontal, ff.vertical];
        self.config
            .control_matrix
            .map(|row| row.iter().zip(s).map(|(c, x)| c * x).sum())
    }

    /// Take a run of samples; returns the decimated rows that completed.
    /// `piezo_v` and `loop_state` are the latest known values.
    pub fn push(
        &mut self,
        samples: &[MonitorSample],
        piezo_v: Option<[f64; 4]>,
        loop_state: Option<LoopState>,
    ) -> Vec<DecimatedRow> {
        let mut rows = Vec::new();
        for s in &mut self.scratch {
            s.clear();
        }
        let d = u64::from(self.config.decimation.max(1));
        for s in samples {
            // Windows are aligned to multiples of the decimation.
            if self.window.started && s.index / d != self.window.index / d {
                rows.push(self.finish_window(piezo_v, loop_state));
            }
            if !self.window.started {
                self.window = Window {
                    time_ns: s.time_ns,
                    index: s.index,
                    started: true,
                    ..Window::default()
                };
            }
            let w = &mut self.window;
            w.samples += 1;
            let nf = s.nf_v.map(normalise).and_then(signals);
            let ff = s.ff_v.map(normalise).and_then(signals);
            if let Some(q) = nf {
                w.counts[0] += 1;
                w.nf[0].add(q.horizontal);
                w.nf[1].add(q.vertical);
                w.nf[2].add(q.sum_v);
                self.sums[0].add(q.sum_v);
            }
            if let Some(q) = ff {
                w.counts[1] += 1;
                w.ff[0].add(q.horizontal);
                w.ff[1].add(q.vertical);
                w.ff[2].add(q.sum_v);
                self.sums[1].add(q.sum_v);
            }
            if let Some(p) = s.psd.and_then(|c| reduce(&c, &self.config.psd)) {
                w.counts[2] += 1;
                w.psd[0].add(p.x_m);
                w.psd[1].add(p.y_m);
            }
            let dofs = self.dofs(s.nf_v, s.ff_v);
            for (k, x) in dofs.into_iter().enumerate() {
                self.window.dof[k].add(x);
                self.since_update[k].add(x);
                self.scratch[k].push(x);
            }
        }
        self.spectra();
        rows
    }

    fn finish_window(
        &mut self,
        piezo_v: Option<[f64; 4]>,
        loop_state: Option<LoopState>,
    ) -> DecimatedRow {
        let w = std::mem::take(&mut self.window);
        let q = |m: &[Mean; 3]| {
            Some(QuadrantMean {
                horizontal: m[0].get()?,
                vertical: m[1].get()?,
                sum_v: m[2].get()?,
            })
        };
        DecimatedRow {
            time_ns: w.time_ns,
            index: w.index,
            samples: [
                w.counts[0],
                w.counts[1],
                w.counts[2],
                u32::from(piezo_v.is_some()),
            ],
            x_m: w.dof[0].get(),
            y_m: w.dof[1].get(),
            theta_y_rad: w.dof[2].get(),
            theta_x_rad: w.dof[3].get(),
            nf: q(&w.nf),
            ff: q(&w.ff),
            psd_x_m: w.psd[0].get(),
            psd_y_m: w.psd[1].get(),
            piezo_v,
            loop_state,
        }
    }

    fn spectra(&mut self) {
        let n = self.scratch[0].len() as u64;
        for k in 0..4 {
            let status = &mut self.status;
            let skipped = &mut self.skipped_blrms;
            self.blrms[k].push(&self.scratch[k], |_, rms| {
                for (b, v) in rms.iter().enumerate() {
                    // A segment with a missing sample gives no value: the last
                    // one stays, and the skip is counted.
                    if v.is_finite() {
                        status.blrms[k][b] = Some(*v);
                    } else {
                        *skipped += 1;
                    }
                }
            });
            self.welch[k].push(&self.scratch[k]);
        }
        self.margin_samples += n;
        if self.margin_samples >= self.margin_len {
            self.margin_samples = 0;
            for k in 0..4 {
                // Welch skips segments with a missing sample; with none left
                // the last margin stays.
                if let (Some(curve), Ok(asd)) = (&self.config.requirements[k], self.welch[k].asd())
                    && self.welch[k].averages() > 0
                    && let Some((r, f)) = curve.ratio_worst(&asd.frequency_hz, &asd.value)
                {
                    self.status.requirement_ratio[k] = Some(r);
                    self.status.requirement_worst_hz[k] = Some(f);
                }
                self.skipped_welch += self.welch[k].rejected_segments() as u64;
                self.welch[k].reset();
            }
        }
    }

    /// Spectral segments skipped because they held a missing sample:
    /// `(BLRMS values, Welch segments)`.
    pub fn skipped_segments(&self) -> (u64, u64) {
        (self.skipped_blrms, self.skipped_welch)
    }

    /// The beam aggregates: mean position and sums since the last call, the
    /// latest BLRMS and margins.
    pub fn beam_status(&mut self) -> BeamStatus {
        self.status.position = self.since_update.map(|m| m.get());
        self.status.qpd_sum_v = self.sums.map(|m| m.get());
        self.since_update = Default::default();
        self.sums = Default::default();
        self.status.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> MonitorConfig {
        MonitorConfig {
            rate_hz: 1000.0,
            decimation: 10,
            // Identity-like: x = NF_h / 100, θy = FF_h / 1000.
            control_matrix: [
                [0.01, 0.0, 0.0, 0.0],
                [0.0, 0.01, 0.0, 0.0],
                [0.0, 0.0, 0.001, 0.0],
                [0.0, 0.0, 0.0, 0.001],
            ],
            psd: PsdGeometry {
                length_x_m: 0.01,
                length_y_m: 0.01,
                min_pair_sum: 1,
            },
            requirements: Default::default(),
            margin_window_s: 10.0,
        }
    }

    fn sample(index: u64, h: f64) -> MonitorSample {
        // Segments 1..4 with horizontal = h: (1+2) − (3+4) = 4h for sum 4.
        let seg = [1.0 + h, 1.0 + h, 1.0 - h, 1.0 - h];
        MonitorSample {
            time_ns: index * 1_000_000,
            index,
            nf_v: Some(seg),
            ff_v: Some(seg),
            psd: Some([100, 300, 200, 200]),
        }
    }

    #[test]
    fn dofs_are_the_control_matrix_times_the_normalised_signals() {
        let m = Monitor::new(config()).unwrap();
        let d = m.dofs(Some([1.5, 1.5, 0.5, 0.5]), Some([1.0, 1.0, 1.0, 1.0]));
        assert_eq!(d, [0.5 * 0.01, 0.0, 0.0, 0.0]);
        assert!(m.dofs(None, Some([1.0; 4])).iter().all(|x| x.is_nan()));
        assert!(
            m.dofs(Some([0.0; 4]), Some([1.0; 4]))[0].is_nan(),
            "no light"
        );
    }

    #[test]
    fn windows_are_aligned_to_the_decimation_and_average_what_they_have() {
        let mut m = Monitor::new(config()).unwrap();
        let mut samples: Vec<_> = (5..32).map(|i| sample(i, 0.1)).collect();
        // Index 12: no FF sample; index 13: no NF either.
        samples[7].ff_v = None;
        samples[8].ff_v = None;
        samples[8].nf_v = None;
        let rows = m.push(
            &samples,
            Some([1.0, 2.0, 3.0, 4.0]),
            Some(LoopState::Locked),
        );
        // Windows [5, 10) (started mid-window), [10, 20), [20, 30); [30, 32) open.
        assert_eq!(
            rows.iter().map(|r| r.index).collect::<Vec<_>>(),
            [5, 10, 20]
        );
        assert_eq!(rows[1].samples, [9, 8, 10, 1]);
        let x = rows[1].x_m.unwrap();
        assert!((x - 0.1 * 0.01).abs() < 1e-15, "{x}");
        // PSD: x = (X2 − X1)/(X1 + X2) · L/2 = 0.5 · 0.005.
        assert!((rows[2].psd_x_m.unwrap() - 0.0025).abs() < 1e-15);
        assert_eq!(rows[2].psd_y_m, Some(0.0));
        assert_eq!(rows[0].loop_state, Some(LoopState::Locked));
    }

    #[test]
    fn position_is_the_mean_since_the_last_status() {
        let mut m = Monitor::new(config()).unwrap();
        let s: Vec<_> = (0..10)
            .map(|i| sample(i, if i < 5 { 0.1 } else { 0.3 }))
            .collect();
        m.push(&s, None, None);
        let b = m.beam_status();
        assert!((b.position[0].unwrap() - 0.2 * 0.01).abs() < 1e-15);
        assert_eq!(m.beam_status().position[0], None, "nothing new");
    }

    #[test]
    fn blrms_of_a_sine_lands_in_its_band() {
        // A 3 Hz sine of amplitude 1e-6 m on x: RMS 0.707e-6 in the 1–10 Hz band.
        let mut m = Monitor::new(config()).unwrap();
        let mut s = Vec::new();
        for i in 0..20_000u64 {
            let x = 1e-6 * (std::f64::consts::TAU * 3.0 * i as f64 / 1000.0).sin();
            s.push(sample(i, x / 0.01));
        }
        m.push(&s, None, None);
        let b = m.beam_status();
        let rms = b.blrms[0][1].unwrap();
        assert!((rms / (1e-6 / 2f64.sqrt()) - 1.0).abs() < 0.02, "{rms}");
        assert!(b.blrms[0][0].unwrap() < 0.05 * rms);
        assert!(b.blrms[0][2].unwrap() < 0.05 * rms);
        assert_eq!(
            b.blrms[0][3], None,
            "100–1000 Hz is beyond Nyquist at 1 kHz"
        );
    }
}
