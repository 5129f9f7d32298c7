//! Acceptance measurements of `bpc commission` (Canuel et al., "A sub-nrad beam
//! pointing monitoring and stabilization system", §II and §V), as pure
//! functions on per-DOF time series in the servo's order `[x, y, θy, θx]`
//! (m, m, rad, rad):
//!
//! - [`low_frequency_accuracy`] (a): the RMS below `high_hz` (10 Hz) of the
//!   in-loop error, of the true beam where it is known (virtual bench: the
//!   truth tap) and of an out-of-loop witness (the PSD, tilt only), against
//!   the low-frequency budget (4.2 µm / 0.35 µrad on the default bench). The
//!   crew's verdict `accept.lf.<dof>` judges the true beam when it is given,
//!   else the worse of the witness and the in-loop error (tilts), else the
//!   in-loop error alone: an in-loop error is blind to what the sensors do not
//!   see, so a small one proves nothing while the beam wanders.
//!   Method: Welch PSD, Hann window, 50 % overlap, **no detrending** (the RMS
//!   is about the reference, so a static offset counts: with a periodic Hann
//!   window the DC and first bins carry it, Parseval holds), `segment_s`
//!   long segments (10 s: 0.1 Hz bins), the bins with `f < high_hz` summed by
//!   [`cumulative_rms`] from `high_hz` down; `cumulative_rms[0]` is the RMS
//!   judged.
//! - [`detection_band_jitter`] (b): the paper's "95 % spectra": a spectrogram
//!   (Hann, 50 % overlap, mean removed per segment) and, per frequency, the
//!   level the PSD stays below `percentile` % of the time; its square root
//!   against the IMC-input requirement curve of the DOF, from `low_hz`
//!   (10 Hz) up to the lower of the Nyquist frequency of the data and the
//!   curve's top. One verdict per DOF over the whole band (with the frequency
//!   of the worst ratio and, when it fails, the contiguous band around it where
//!   the spectrum exceeds the curve) and one per sub-band of the plan.
//! - [`sensing_noise`] (c): an upper bound of the sensing noise from two
//!   sensors of the same tilt (FF-derived and PSD-derived): with `a = s + n_a`,
//!   `b = g·s + n_b` (noises independent of each other and of `s`), the
//!   incoherent part of `a`, `ASD_res = ASD_a·√(1 − γ²)`, is exactly
//!   `√((g²·S·N_a + S·N_b + N_a·N_b)/(g²·S + N_b))` (PSDs `S`, `N_a`, `N_b`),
//!   → `√(N_a + N_b/g²)` when the common tilt dominates: the sum of the two
//!   sensing noises (the second referred to `a`), whatever the relative
//!   calibration `g`. Where the common tilt does not dominate,
//!   `γ² → 0` and the bound becomes `ASD_a` itself (conservative). The worst
//!   (largest) value over `[low_hz, high_hz]` is judged against 1 nrad/√Hz.
//!   The coherence estimator is biased up by about `1/averages` for
//!   incoherent signals, so the bound needs many averages where `γ²` is small.
//!
//! Limits are data ([`AcceptancePlan`], `Deserialize`, so a TOML procedure
//! file carries them), each verdict with the plan's `marginal` fraction.

use bpc_daq::requirements::{Dof, RequirementCurve};
use bpc_daq::spectra::cross::CrossWelch;
use bpc_daq::spectra::rms::cumulative_rms;
use bpc_daq::spectra::spectrogram::{PercentileSpectra, percentile_spectra};
use bpc_daq::spectra::units::{Quantity, Units};
use bpc_daq::spectra::{Detrend, SpectraError, Spectrum, WelchConfig, Window};
use serde::{Deserialize, Serialize};

use crate::verdict::{Limit, Location, Verdict};

/// The step name of every acceptance verdict.
pub const STEP: &str = "accept";

/// Four series in the servo's DOF order `[x, y, θy, θx]` (m, m, rad, rad), one
/// sample per sample period, the same length.
pub type DofSeries<'a> = [&'a [f64]; 4];

/// Two tilt series `[θy, θx]`, rad.
pub type TiltSeries<'a> = [&'a [f64]; 2];

/// The limits and analysis settings of the acceptance measurements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcceptancePlan {
    /// Fraction of a limit that counts as marginal (0.1: within 10 %).
    pub marginal: f64,
    /// (a) low-frequency control accuracy.
    pub low_frequency: LowFrequencyPlan,
    /// (b) detection-band jitter.
    pub jitter: JitterPlan,
    /// (c) sensing noise.
    pub sensing: SensingPlan,
}

impl Default for AcceptancePlan {
    fn default() -> Self {
        AcceptancePlan {
            marginal: 0.1,
            low_frequency: LowFrequencyPlan::default(),
            jitter: JitterPlan::default(),
            sensing: SensingPlan::default(),
        }
    }
}

/// (a) Low-frequency control accuracy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LowFrequencyPlan {
    /// Welch segment length, s (bin width `1/segment_s`).
    pub segment_s: f64,
    /// Upper edge of the band judged, Hz: the RMS of `[0, high_hz)`.
    pub high_hz: f64,
    /// RMS budget of the shifts `x`, `y`, m.
    pub shift_limit_m: f64,
    /// RMS budget of the tilts `θy`, `θx`, rad.
    pub tilt_limit_rad: f64,
}

impl Default for LowFrequencyPlan {
    /// 10 s segments (0.1 Hz), below 10 Hz, the default bench's budget
    /// (`Theory::derive(virgo-lab).lf_requirement`: 4.2 µm, 0.35 µrad).
    fn default() -> Self {
        LowFrequencyPlan {
            segment_s: 10.0,
            high_hz: 10.0,
            shift_limit_m: 4.2e-6,
            tilt_limit_rad: 0.35e-6,
        }
    }
}

impl LowFrequencyPlan {
    /// The budget of a DOF (m for shifts, rad for tilts).
    pub fn limit(&self, dof: Dof) -> f64 {
        if dof.is_tilt() {
            self.tilt_limit_rad
        } else {
            self.shift_limit_m
        }
    }
}

/// (b) Detection-band jitter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JitterPlan {
    /// Spectrogram segment length, s (bin width `1/segment_s`).
    pub segment_s: f64,
    /// The percentile of the spectra (95: the paper's "95 % spectra").
    pub percentile: f64,
    /// Lower edge of the band judged, Hz.
    pub low_hz: f64,
    /// Sub-bands judged separately, `[low_hz, high_hz]` each (clipped to the
    /// band judged; empty intersections are skipped).
    pub sub_bands_hz: Vec<(f64, f64)>,
}

impl Default for JitterPlan {
    /// 1 s segments, 95 %, from 10 Hz; decades 10–100 Hz, 100 Hz–1 kHz, 1–10 kHz.
    fn default() -> Self {
        JitterPlan {
            segment_s: 1.0,
            percentile: 95.0,
            low_hz: 10.0,
            sub_bands_hz: vec![(10.0, 100.0), (100.0, 1000.0), (1000.0, 10_000.0)],
        }
    }
}

/// (c) Sensing noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensingPlan {
    /// Welch segment length, s.
    pub segment_s: f64,
    /// Lower edge of the band judged, Hz.
    pub low_hz: f64,
    /// Upper edge of the band judged, Hz.
    pub high_hz: f64,
    /// The sensing-noise limit, rad/√Hz (the paper: 1 nrad/√Hz).
    pub limit_rad_per_rthz: f64,
}

impl Default for SensingPlan {
    /// 1 s segments, 10 Hz … 1 kHz, 1 nrad/√Hz.
    fn default() -> Self {
        SensingPlan {
            segment_s: 1.0,
            low_hz: 10.0,
            high_hz: 1000.0,
            limit_rad_per_rthz: 1e-9,
        }
    }
}

/// One spectrum for plotting, with what it is judged against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// What it is: `in_loop`, `truth`, `witness` (a), `percentile` (b),
    /// `residual` (c).
    pub label: String,
    /// The DOF.
    pub dof: Dof,
    /// Frequencies, Hz.
    pub frequency_hz: Vec<f64>,
    /// ASD, m/√Hz or rad/√Hz ((b): the percentile spectrum's square root).
    pub asd: Vec<f64>,
    /// Cumulative RMS from the top of `frequency_hz` down (m or rad):
    /// `cumulative_rms[k]` is the RMS over `[frequency_hz[k], top]`. For (b)
    /// it integrates the mean PSD of the same segments (a percentile spectrum
    /// is not the density of one record).
    pub cumulative_rms: Vec<f64>,
    /// The limit sampled at `frequency_hz`, in the unit of what is judged:
    /// (a) the RMS budget (m or rad; compare `cumulative_rms`), (b) the
    /// requirement curve (ASD), (c) the sensing-noise limit (ASD).
    pub limit: Vec<f64>,
}

/// The result of one measurement: its spectra and its verdicts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Spectra for plotting.
    pub traces: Vec<Trace>,
    /// Verdicts, in a stable order.
    pub verdicts: Vec<Verdict>,
}

impl Report {
    /// The verdict with this id.
    pub fn verdict(&self, id: &str) -> Option<&Verdict> {
        self.verdicts.iter().find(|v| v.id == id)
    }

    /// The trace with this label and DOF.
    pub fn trace(&self, label: &str, dof: Dof) -> Option<&Trace> {
        self.traces
            .iter()
            .find(|t| t.label == label && t.dof == dof)
    }
}

/// Why a measurement could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AcceptanceError {
    /// A spectral estimate failed (too short a record, bad settings).
    #[error("{what}: {source}")]
    Spectra {
        /// Which series.
        what: String,
        /// The estimator's error.
        source: SpectraError,
    },
    /// Two series that must be simultaneous differ in length.
    #[error("{what}: series of {first} and {second} samples; they must be simultaneous")]
    LengthMismatch {
        /// Which series.
        what: String,
        /// Length of the first.
        first: usize,
        /// Length of the second.
        second: usize,
    },
    /// No requirement curve for a DOF.
    #[error("no requirement curve for {0}")]
    NoCurve(Dof),
    /// A quadrant sample without light on a pair of segments.
    #[error(
        "{what}: a quadrant sample has no light on a pair of segments (beam off the quadrant?)"
    )]
    NoLight {
        /// Which check.
        what: String,
    },
    /// The band judged is empty (no bin between its edges).
    #[error("{what}: no frequency bin in [{low_hz}, {high_hz}] Hz")]
    EmptyBand {
        /// Which check.
        what: String,
        /// Lower edge, Hz.
        low_hz: f64,
        /// Upper edge, Hz.
        high_hz: f64,
    },
}

fn spectra_err(what: impl Into<String>) -> impl FnOnce(SpectraError) -> AcceptanceError {
    let what = what.into();
    move |source| AcceptanceError::Spectra { what, source }
}

fn asd_unit(dof: Dof) -> &'static str {
    if dof.is_tilt() {
        "rad/√Hz"
    } else {
        "m/√Hz"
    }
}

fn rms_unit(dof: Dof) -> &'static str {
    if dof.is_tilt() { "rad" } else { "m" }
}

fn segment_len(segment_s: f64, sample_rate_hz: f64) -> usize {
    (segment_s * sample_rate_hz).round().max(1.0) as usize
}

/// The bins of `psd` with `f < high_hz`, as a density spectrum.
fn below(psd: &Spectrum, high_hz: f64) -> Spectrum {
    let n = psd.frequency_hz.partition_point(|&f| f < high_hz);
    Spectrum {
        frequency_hz: psd.frequency_hz[..n].to_vec(),
        value: psd.value[..n].to_vec(),
        ..psd.clone()
    }
}

/// The bins of `psd` with `low ≤ f ≤ high`.
fn within(psd: &Spectrum, low_hz: f64, high_hz: f64) -> Spectrum {
    let a = psd.frequency_hz.partition_point(|&f| f < low_hz);
    let b = psd.frequency_hz.partition_point(|&f| f <= high_hz);
    Spectrum {
        frequency_hz: psd.frequency_hz[a..b].to_vec(),
        value: psd.value[a..b].to_vec(),
        ..psd.clone()
    }
}

/// One LF series: its trace and its RMS below `high_hz`.
fn lf_trace(
    label: &str,
    dof: Dof,
    x: &[f64],
    sample_rate_hz: f64,
    plan: &LowFrequencyPlan,
) -> Result<(Trace, f64), AcceptanceError> {
    let what = format!("low-frequency {label} {dof}");
    let cfg = WelchConfig::new(sample_rate_hz, segment_len(plan.segment_s, sample_rate_hz))
        .detrend(Detrend::None)
        .signal_unit(rms_unit(dof));
    let psd = bpc_daq::spectra::welch(x, cfg).map_err(spectra_err(&what))?;
    let lf = below(&psd, plan.high_hz);
    if lf.value.is_empty() {
        return Err(AcceptanceError::EmptyBand {
            what,
            low_hz: 0.0,
            high_hz: plan.high_hz,
        });
    }
    let cum = cumulative_rms(&lf).map_err(spectra_err(&what))?;
    let rms = cum.value[0];
    let limit = plan.limit(dof);
    Ok((
        Trace {
            label: label.to_string(),
            dof,
            asd: lf.value.iter().map(|p| p.sqrt()).collect(),
            limit: vec![limit; lf.frequency_hz.len()],
            frequency_hz: lf.frequency_hz,
            cumulative_rms: cum.value,
        },
        rms,
    ))
}

fn check_lengths(what: &str, series: &[&[f64]]) -> Result<(), AcceptanceError> {
    if let Some(first) = series.first() {
        for s in series {
            if s.len() != first.len() {
                return Err(AcceptanceError::LengthMismatch {
                    what: what.to_string(),
                    first: first.len(),
                    second: s.len(),
                });
            }
        }
    }
    Ok(())
}

/// (a) Low-frequency control accuracy (see the module docs for the method).
///
/// `in_loop` is the servo's error per DOF while locked and settled; `truth`
/// the true beam at the reference plane over the same samples (virtual bench);
/// `witness` the tilts `[θy, θx]` an out-of-loop sensor (the PSD) saw. Verdicts,
/// per DOF in order: `accept.lf.<dof>` (the crew's: true beam, else witness and
/// in-loop, else in-loop), `accept.lf.in_loop.<dof>`, and for tilts with a
/// witness `accept.lf.witness.<dof>`. Traces: `in_loop`, `truth`, `witness`.
pub fn low_frequency_accuracy(
    sample_rate_hz: f64,
    in_loop: DofSeries<'_>,
    truth: Option<DofSeries<'_>>,
    witness: Option<TiltSeries<'_>>,
    plan: &LowFrequencyPlan,
    marginal: f64,
) -> Result<Report, AcceptanceError> {
    let mut all: Vec<&[f64]> = in_loop.to_vec();
    all.extend(truth.iter().flatten());
    all.extend(witness.iter().flatten());
    check_lengths("low-frequency series", &all)?;
    let band = Some((0.0, plan.high_hz));
    let mut traces = Vec::new();
    let mut verdicts = Vec::new();
    for dof in Dof::ALL {
        let d = dof.index();
        let limit = Limit::Below {
            max: plan.limit(dof),
        };
        let at = Location {
            dof: Some(dof.name().to_string()),
            frequency_hz: None,
            band_hz: band,
        };
        let (t, e_rms) = lf_trace("in_loop", dof, in_loop[d], sample_rate_hz, plan)?;
        traces.push(t);
        let truth_rms = match truth {
            Some(tr) => {
                let (t, r) = lf_trace("truth", dof, tr[d], sample_rate_hz, plan)?;
                traces.push(t);
                Some(r)
            }
            None => None,
        };
        let witness_rms = match (witness, dof) {
            (Some(w), Dof::ThetaY | Dof::ThetaX) => {
                let (t, r) = lf_trace("witness", dof, w[d - 2], sample_rate_hz, plan)?;
                traces.push(t);
                Some(r)
            }
            _ => None,
        };
        let hz = plan.high_hz;
        let (measured, judged) = match (truth_rms, witness_rms) {
            (Some(r), _) => (r, "the true beam at the reference plane"),
            (None, Some(w)) => (
                w.max(e_rms),
                "the worse of the out-of-loop witness (PSD) and the in-loop error",
            ),
            (None, None) => (
                e_rms,
                "the in-loop error only (blind to what the sensors do not see)",
            ),
        };
        verdicts.push(Verdict::new(
            format!("accept.lf.{dof}"),
            STEP,
            format!("{dof}: RMS below {hz} Hz of {judged}, against the low-frequency budget"),
            limit.clone(),
            marginal,
            measured,
            rms_unit(dof),
            at.clone(),
        ));
        verdicts.push(Verdict::new(
            format!("accept.lf.in_loop.{dof}"),
            STEP,
            format!("{dof}: RMS below {hz} Hz of the in-loop error (diagnostic)"),
            limit.clone(),
            marginal,
            e_rms,
            rms_unit(dof),
            at.clone(),
        ));
        if let Some(w) = witness_rms {
            verdicts.push(Verdict::new(
                format!("accept.lf.witness.{dof}"),
                STEP,
                format!("{dof}: RMS below {hz} Hz of the PSD-measured tilt (out of loop)"),
                limit,
                marginal,
                w,
                rms_unit(dof),
                at,
            ));
        }
    }
    Ok(Report { traces, verdicts })
}

/// The worst ratio over `idx` and its index.
fn worst(ratio: &[f64], idx: std::ops::Range<usize>) -> Option<(f64, usize)> {
    let mut w: Option<(f64, usize)> = None;
    for i in idx {
        let r = ratio[i];
        if r.is_finite() && w.is_none_or(|(x, _)| r > x) {
            w = Some((r, i));
        }
    }
    w
}

/// (b) Detection-band jitter (see the module docs for the method).
///
/// `series` is open-loop per-DOF jitter (or whatever the procedure wants judged)
/// at `sample_rate_hz`; `curves` holds one ASD requirement curve per DOF (any
/// order). Verdicts, per DOF: `accept.jitter.<dof>` over the whole band (worst
/// frequency; band: where the spectrum exceeds the curve around the worst
/// point when it fails, the band judged otherwise), then
/// `accept.jitter.<dof>.<low>-<high>hz` per sub-band. Traces: `percentile`.
pub fn detection_band_jitter(
    sample_rate_hz: f64,
    series: DofSeries<'_>,
    curves: &[RequirementCurve],
    plan: &JitterPlan,
    marginal: f64,
) -> Result<Report, AcceptanceError> {
    check_lengths("detection-band series", &series)?;
    let mut traces = Vec::new();
    let mut verdicts = Vec::new();
    let jobs: Vec<(&[f64], WelchConfig)> = Dof::ALL
        .iter()
        .map(|dof| {
            let cfg = WelchConfig::new(sample_rate_hz, segment_len(plan.segment_s, sample_rate_hz))
                .window(Window::Hann)
                .signal_unit(rms_unit(*dof));
            (series[dof.index()], cfg)
        })
        .collect();
    // The four DOFs' spectra on every core.
    let mut spectra = percentile_spectra(&jobs, plan.percentile).into_iter();
    for dof in Dof::ALL {
        let curve = curves
            .iter()
            .find(|c| c.dof() == dof)
            .ok_or(AcceptanceError::NoCurve(dof))?;
        let what = format!("detection-band jitter {dof}");
        let PercentileSpectra {
            percentile: pct,
            mean,
        } = spectra
            .next()
            .expect("one result per DOF")
            .map_err(spectra_err(&what))?;
        let (c_lo, c_hi) = curve.frequency_range();
        let low = plan.low_hz.max(c_lo);
        let high = (sample_rate_hz / 2.0).min(c_hi);
        let band = within(&pct, low, high);
        if band.value.is_empty() {
            return Err(AcceptanceError::EmptyBand {
                what,
                low_hz: low,
                high_hz: high,
            });
        }
        let f = band.frequency_hz.clone();
        let asd: Vec<f64> = band.value.iter().map(|p| p.sqrt()).collect();
        let allowed: Vec<f64> = f
            .iter()
            .map(|&fi| curve.value_at(fi).unwrap_or(f64::NAN))
            .collect();
        let ratio: Vec<f64> = asd.iter().zip(&allowed).map(|(a, c)| a / c).collect();
        // `mean`: the mean PSD of the same segments, for the cumulative RMS.
        let cum = cumulative_rms(&within(&mean, low, high)).map_err(spectra_err(&what))?;
        let limit = |lo: f64, hi: f64| Limit::BelowCurve {
            curve: curve.file().to_string(),
            low_hz: lo,
            high_hz: hi,
        };
        let (r, i) = worst(&ratio, 0..f.len()).unwrap_or((f64::NAN, 0));
        let excess = if r > 1.0 {
            let mut a = i;
            while a > 0 && ratio[a - 1] > 1.0 {
                a -= 1;
            }
            let mut b = i;
            while b + 1 < f.len() && ratio[b + 1] > 1.0 {
                b += 1;
            }
            (f[a], f[b])
        } else {
            (f[0], f[f.len() - 1])
        };
        let p = plan.percentile;
        verdicts.push(Verdict::new(
            format!("accept.jitter.{dof}"),
            STEP,
            format!(
                "{dof}: {p} % spectrum over {low}–{high} Hz against the IMC-input curve (worst ratio)"
            ),
            limit(low, high),
            marginal,
            r,
            "1",
            Location {
                dof: Some(dof.name().to_string()),
                frequency_hz: Some(f[i]),
                band_hz: Some(excess),
            },
        ));
        for &(sl, sh) in &plan.sub_bands_hz {
            let (lo, hi) = (sl.max(low), sh.min(high));
            let a = f.partition_point(|&x| x < lo);
            let b = f.partition_point(|&x| x <= hi);
            let Some((r, i)) = worst(&ratio, a..b) else {
                continue;
            };
            verdicts.push(Verdict::new(
                format!("accept.jitter.{dof}.{sl}-{sh}hz"),
                STEP,
                format!(
                    "{dof}: {p} % spectrum over {lo}–{hi} Hz against the IMC-input curve (worst ratio)"
                ),
                limit(lo, hi),
                marginal,
                r,
                "1",
                Location {
                    dof: Some(dof.name().to_string()),
                    frequency_hz: Some(f[i]),
                    band_hz: Some((lo, hi)),
                },
            ));
        }
        traces.push(Trace {
            label: "percentile".to_string(),
            dof,
            frequency_hz: f,
            asd,
            cumulative_rms: cum.value,
            limit: allowed,
        });
    }
    Ok(Report { traces, verdicts })
}

/// The verdict `accept.sensing.<dof>`: the largest noise ASD over the plan's
/// band against its limit, at the frequency where it occurs.
fn sensing_verdict(
    dof: Dof,
    description: String,
    plan: &SensingPlan,
    marginal: f64,
    asd: &[f64],
    frequency_hz: &[f64],
) -> Verdict {
    let (w, i) = worst(asd, 0..asd.len()).unwrap_or((f64::NAN, 0));
    Verdict::new(
        format!("accept.sensing.{dof}"),
        STEP,
        description,
        Limit::Below {
            max: plan.limit_rad_per_rthz,
        },
        marginal,
        w,
        asd_unit(dof),
        Location {
            dof: Some(dof.name().to_string()),
            frequency_hz: frequency_hz.get(i).copied(),
            band_hz: Some((plan.low_hz, plan.high_hz)),
        },
    )
}

/// (c) Sensing noise from two sensors of the same tilts (see the module docs).
///
/// `a` are the tilts `[θy, θx]` from the far-field quadrant, `b` the same tilts
/// from the PSD, simultaneous, rad. Verdicts `accept.sensing.theta_y`,
/// `accept.sensing.theta_x`: the largest `ASD_a·√(1 − γ²)` over the plan's
/// band against its limit (rad/√Hz), at the frequency where it occurs.
/// Traces: `residual`.
pub fn sensing_noise(
    sample_rate_hz: f64,
    a: TiltSeries<'_>,
    b: TiltSeries<'_>,
    plan: &SensingPlan,
    marginal: f64,
) -> Result<Report, AcceptanceError> {
    check_lengths("sensing series", &[a[0], a[1], b[0], b[1]])?;
    let mut traces = Vec::new();
    let mut verdicts = Vec::new();
    for (k, dof) in [Dof::ThetaY, Dof::ThetaX].into_iter().enumerate() {
        let what = format!("sensing noise {dof}");
        let cfg = WelchConfig::new(sample_rate_hz, segment_len(plan.segment_s, sample_rate_hz))
            .signal_unit("rad");
        let mut cw = CrossWelch::new(cfg, "rad").map_err(spectra_err(&what))?;
        cw.push(a[k], b[k]).map_err(spectra_err(&what))?;
        let pa = cw.psd_x().map_err(spectra_err(&what))?;
        let coh = cw.coherence().map_err(spectra_err(&what))?;
        let residual = Spectrum {
            value: pa
                .value
                .iter()
                .zip(&coh.value)
                .map(|(p, g)| p * (1.0 - g).clamp(0.0, 1.0))
                .collect(),
            units: Units::new("rad", Quantity::PowerSpectralDensity),
            ..pa.clone()
        };
        let band = within(&residual, plan.low_hz, plan.high_hz);
        if band.value.is_empty() {
            return Err(AcceptanceError::EmptyBand {
                what,
                low_hz: plan.low_hz,
                high_hz: plan.high_hz,
            });
        }
        let asd: Vec<f64> = band.value.iter().map(|p| p.sqrt()).collect();
        let cum = cumulative_rms(&band).map_err(spectra_err(&what))?;
        verdicts.push(sensing_verdict(
            dof,
            format!(
                "{dof}: incoherent residual FF vs PSD, ASD_FF·√(1−γ²), over {}–{} Hz (bounds the sum of both sensing noises)",
                plan.low_hz, plan.high_hz
            ),
            plan,
            marginal,
            &asd,
            &band.frequency_hz,
        ));
        traces.push(Trace {
            label: "residual".to_string(),
            dof,
            limit: vec![plan.limit_rad_per_rthz; asd.len()],
            frequency_hz: band.frequency_hz,
            asd,
            cumulative_rms: cum.value,
        });
    }
    Ok(Report { traces, verdicts })
}

/// The normalised half-quadrant signals of one sample, `[h_top, h_bottom,
/// v_right, v_left]`: the horizontal difference of the upper segments (1, 4)
/// and of the lower ones (2, 3), the vertical difference of the right
/// segments (1, 2) and of the left ones (4, 3), each over its own pair's sum
/// (segments in the paper's order: 1 (+x,+y), 2 (+x,−y), 3 (−x,−y), 4 (−x,+y));
/// `None` when a pair has no light.
pub fn half_quadrants(s: &[i32; 4]) -> Option<[f64; 4]> {
    let [s1, s2, s3, s4] = s.map(f64::from);
    let d = |a: f64, b: f64| (a + b > 0.0).then(|| (a - b) / (a + b));
    Some([d(s1, s4)?, d(s2, s3)?, d(s1, s2)?, d(s4, s3)?])
}

/// (c) Sensing noise of the four DOFs from the quadrants alone, by splitting
/// each quadrant in two halves (see the derivation below), combined through
/// the control matrix the loop uses.
///
/// Per quadrant and direction, the two halves see the same spot position with
/// independent segment noise: for a spot on rectangular segments the
/// horizontal difference of the upper pair `(1 − 4)/(1 + 4)` depends on `x`
/// exactly as the full signal does, so with `a` = upper and `b` = lower
/// `ASD_a·√(1 − γ²)` is `√(N_a + N_b)`. With the spot centred and white
/// segment noise `e` on a total `Σ`, a half has `N = 2√2·e/Σ` and the full
/// signal `2e/Σ` (its horizontal and vertical noises uncorrelated), so the full
/// signal's noise PSD is a quarter of the residual PSD. The DOF noise is then
/// `N_dof = Σ_s C[dof][s]²·N_s` over the four normalised signals `s` (NF h, NF
/// v, FF h, FF v) — the readout noise the loop injects, in beam units; noise
/// common to both halves (a moving quadrant, which is beam motion to the loop)
/// is not in it.
///
/// `nf`, `ff` are the raw segment samples of the two quadrants (same record,
/// beam centred), `control` the control matrix `C[dof][signal]`. Verdicts
/// `accept.sensing.theta_y`, `accept.sensing.theta_x`: the largest tilt noise
/// ASD over the plan's band against its limit. Traces `quadrant_noise` for
/// all four DOFs.
pub fn quadrant_sensing_noise(
    sample_rate_hz: f64,
    nf: &[[i32; 4]],
    ff: &[[i32; 4]],
    control: &[[f64; 4]; 4],
    plan: &SensingPlan,
    marginal: f64,
) -> Result<Report, AcceptanceError> {
    let what = "quadrant sensing noise";
    if nf.len() != ff.len() {
        return Err(AcceptanceError::LengthMismatch {
            what: what.to_string(),
            first: nf.len(),
            second: ff.len(),
        });
    }
    // Residual PSD of each normalised signal [NF h, NF v, FF h, FF v].
    let mut noise: Vec<Spectrum> = Vec::with_capacity(4);
    for board in [nf, ff] {
        let mut halves: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(board.len()));
        for s in board {
            let h = half_quadrants(s).ok_or_else(|| AcceptanceError::NoLight {
                what: what.to_string(),
            })?;
            for (v, x) in halves.iter_mut().zip(h) {
                v.push(x);
            }
        }
        for (a, b) in [(0usize, 1usize), (2, 3)] {
            let cfg = WelchConfig::new(sample_rate_hz, segment_len(plan.segment_s, sample_rate_hz))
                .signal_unit("1");
            let mut cw = CrossWelch::new(cfg, "1").map_err(spectra_err(what))?;
            cw.push(&halves[a], &halves[b]).map_err(spectra_err(what))?;
            let pa = cw.psd_x().map_err(spectra_err(what))?;
            let coh = cw.coherence().map_err(spectra_err(what))?;
            noise.push(Spectrum {
                value: pa
                    .value
                    .iter()
                    .zip(&coh.value)
                    .map(|(p, g)| 0.25 * p * (1.0 - g).clamp(0.0, 1.0))
                    .collect(),
                ..pa
            });
        }
    }
    let mut traces = Vec::new();
    let mut verdicts = Vec::new();
    for dof in Dof::ALL {
        let d = dof.index();
        let unit = if dof.is_tilt() { "rad" } else { "m" };
        let psd = Spectrum {
            value: (0..noise[0].value.len())
                .map(|i| {
                    (0..4)
                        .map(|s| control[d][s].powi(2) * noise[s].value[i])
                        .sum()
                })
                .collect(),
            units: Units::new(unit, Quantity::PowerSpectralDensity),
            ..noise[0].clone()
        };
        let band = within(&psd, plan.low_hz, plan.high_hz);
        if band.value.is_empty() {
            return Err(AcceptanceError::EmptyBand {
                what: format!("{what} {dof}"),
                low_hz: plan.low_hz,
                high_hz: plan.high_hz,
            });
        }
        let asd: Vec<f64> = band.value.iter().map(|p| p.sqrt()).collect();
        let cum = cumulative_rms(&band).map_err(spectra_err(what))?;
        if dof.is_tilt() {
            verdicts.push(sensing_verdict(
                dof,
                format!(
                    "{dof}: sensing noise of the quadrants (split-quadrant residual through the control matrix) over {}–{} Hz",
                    plan.low_hz, plan.high_hz
                ),
                plan,
                marginal,
                &asd,
                &band.frequency_hz,
            ));
        }
        traces.push(Trace {
            label: "quadrant_noise".to_string(),
            dof,
            limit: if dof.is_tilt() {
                vec![plan.limit_rad_per_rthz; asd.len()]
            } else {
                Vec::new()
            },
            frequency_hz: band.frequency_hz,
            asd,
            cumulative_rms: cum.value,
        });
    }
    Ok(Report { traces, verdicts })
}
