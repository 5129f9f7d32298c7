//! Step 5 of the commissioning run: the acceptance records and their verdicts.
//!
//! Two records over the lockstep loop, each with the PSD read in every period
//! as an out-of-loop witness of the tilts:
//! - **closed loop** (locked and settled): the in-loop error per DOF and, on
//!   the embedded bench, the true beam at the reference plane (the truth
//!   tap), aligned by sample index: (a) low-frequency accuracy;
//! - **open loop** (servo off, the mirrors held where the loop left them): the sensed
//!   DOFs for (b) the detection-band 95 % spectra, and the FF tilts against
//!   the PSD's for (c) the sensing noise.
//!
//! The raw samples of both records (NF, FF, PSD counts) go to MCAP files in
//! the run directory through the DAQ service's recorder, the truth beside
//! them as little-endian `f64` rows. [`from_raw`] rebuilds a record from
//! those files alone, the DOFs through an unengaged servo of the same
//! calibration (the servo's error is exactly its control matrix times the
//! normalised signals): `bpc accept --from RUN` judges again without devices.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use bpc_daq::requirements::RequirementCurve;
use bpc_daq::servo::{Excitation, Servo, ServoInput};
use bpc_daqd::recorder::{Recorder, RecorderConfig, RecordingContext, read_raw};
use bpc_daqd::stream::{RawBlock, Source};
use bpc_drivers::adc::codec::counts_to_volts;
use bpc_drivers::device::QuadrantAdc as _;
use bpc_sim::virtual_bench::{TruthSample, VirtualBench};
use serde::{Deserialize, Serialize};

use super::StepError;
use super::lockstep::{ADC_GAIN, SAMPLE_TIMEOUT};
use crate::calibration::CalibrationError;
use crate::calibration::readout::psd;
use crate::closed_loop::{LockstepPlan, Period, run_lockstep_witnessed};
use crate::measure::acceptance::{
    AcceptancePlan, Report, detection_band_jitter, low_frequency_accuracy, quadrant_sensing_noise,
    sensing_noise,
};
use crate::rig::Rig;

const STEP: &str = "accept";

/// One acceptance record, in the servo's DOF order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Record {
    /// Sample index of the first period.
    pub first_index: u64,
    /// The sensed DOFs (the servo's error), m, m, rad, rad.
    pub dofs: [Vec<f64>; 4],
    /// The tilts `[θy, θx]` the PSD saw, rad, about their mean (the PSD's zero
    /// is not the reference: it witnesses the motion, not the pointing).
    pub psd_tilt_rad: [Vec<f64>; 2],
    /// The true beam at the reference plane (embedded virtual bench).
    pub truth: Option<[Vec<f64>; 4]>,
    /// Raw NF segment samples.
    pub nf_counts: Vec<[i32; 4]>,
    /// Raw FF segment samples.
    pub ff_counts: Vec<[i32; 4]>,
}

/// Where a record's files are and what they hold (in `acceptance.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordFiles {
    /// Sample index of the first period.
    pub first_index: u64,
    /// Periods recorded.
    pub samples: u64,
    /// Directory of the raw MCAP files, relative to the run.
    pub raw_dir: String,
    /// The truth file, relative to the run: `samples` rows of four
    /// little-endian `f64` `[x, y, θy, θx]`, from `first_index` on.
    pub truth_file: Option<String>,
}

/// How PSD counts become tilts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsdScale {
    /// Metres of spot per normalised unit (the PSD calibration).
    pub m_per_unit: f64,
    /// Focal length of the lens the PSD sits behind, m (spot = f·θ).
    pub focal_length_m: f64,
}

impl PsdScale {
    fn tilts(&self, counts: &[i32; 4]) -> Option<[f64; 2]> {
        // The PSD's x is horizontal: the yaw tilt θy moves the spot along it.
        psd(counts).map(|(x, y)| [x, y].map(|u| u * self.m_per_unit / self.focal_length_m))
    }
}

fn demean(v: &mut [f64]) {
    if v.is_empty() {
        return;
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    v.iter_mut().for_each(|x| *x -= m);
}

/// Raw samples to the recorder in blocks of consecutive indices.
struct RawTap {
    recorder: Recorder,
    open: [Option<RawBlock>; 3],
    sequence: [u64; 3],
    epoch_ns: u64,
    period_ns: u64,
}

const SOURCES: [Source; 3] = [Source::Nf, Source::Ff, Source::Psd];
const BLOCK: usize = 250;

impl RawTap {
    fn new(dir: &Path, context: RecordingContext, rate_hz: f64) -> Result<RawTap, StepError> {
        let recorder = Recorder::spawn(
            RecorderConfig {
                dir: dir.to_path_buf(),
                prefix: "bpc".into(),
                ..RecorderConfig::default()
            },
            context,
        )
        .map_err(|e| CalibrationError::measurement(STEP, format!("the raw recorder: {e}")))?;
        recorder.start_recording();
        Ok(RawTap {
            recorder,
            open: [None, None, None],
            sequence: [0; 3],
            epoch_ns: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            period_ns: (1e9 / rate_hz).round() as u64,
        })
    }

    fn push(&mut self, k: usize, index: u64, sample: [i32; 4]) {
        if let Some(b) = &mut self.open[k]
            && b.end_index() == index
            && b.samples.len() < BLOCK
        {
            b.samples.push(sample);
            return;
        }
        let gap = self.open[k]
            .as_ref()
            .map_or(0, |b| index.saturating_sub(b.end_index()));
        self.flush(k);
        self.open[k] = Some(RawBlock {
            source: SOURCES[k],
            sequence: self.sequence[k],
            first_index: index,
            first_time_ns: self.epoch_ns + index * self.period_ns,
            period_ns: self.period_ns,
            index_stride: 1,
            gap_before: gap,
            flags: 0,
            volts_per_count: counts_to_volts(1, ADC_GAIN),
            samples: vec![sample],
        });
        self.sequence[k] += 1;
    }

    fn flush(&mut self, k: usize) {
        if let Some(b) = self.open[k].take() {
            self.recorder.raw(b);
        }
    }

    fn finish(mut self) -> Result<Vec<PathBuf>, StepError> {
        for k in 0..3 {
            self.flush(k);
        }
        let status = self.recorder.status();
        let dropped = status.dropped_total + status.write_errors_total;
        let files = self
            .recorder
            .shutdown()
            .map_err(|e| CalibrationError::measurement(STEP, format!("the raw recorder: {e}")))?;
        if dropped > 0 {
            return Err(CalibrationError::measurement(
                STEP,
                format!("the raw recorder dropped or failed to write {dropped} blocks (disk full or too slow?)"),
            )
            .into());
        }
        Ok(files)
    }
}

/// Record `seconds` of the lockstep loop from `next_sync`, the PSD as a
/// witness, the raw samples to `raw_dir`, and the truth when `truth` is set
/// (embedded bench only).
#[allow(clippy::too_many_arguments)]
pub async fn record(
    rig: &mut Rig,
    servo: &mut Servo,
    next_sync: &mut u64,
    seconds: f64,
    scale: PsdScale,
    raw_dir: &Path,
    context: RecordingContext,
    truth: bool,
) -> Result<Record, StepError> {
    let rate_hz = servo.config().sample_rate_hz;
    let periods = (seconds * rate_hz).round() as u64;
    let first = *next_sync;
    let take_truth = truth && rig.virtual_bench.is_some();
    if take_truth {
        let cap = periods as usize;
        rig.virtual_bench
            .as_ref()
            .expect("checked")
            .with(move |b: &mut VirtualBench| b.record_truth(cap))
            .await;
    }
    rig.psd
        .start()
        .await
        .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
    let mut tap = RawTap::new(raw_dir, context, rate_hz)?;
    let mut rec = Record {
        first_index: first,
        ..Record::default()
    };
    let mut missing_psd = 0u64;
    let mut first_missing = None;
    let mut lost = 0u64;
    let stats = run_lockstep_witnessed(
        &mut rig.nf,
        &mut rig.ff,
        Some(&mut rig.psd),
        &mut rig.dac,
        servo,
        &LockstepPlan {
            adc_gain: ADC_GAIN,
            first,
            periods,
            sample_timeout: SAMPLE_TIMEOUT,
        },
        |_| Excitation::default(),
        |p: &Period<'_>| {
            for (k, s) in [p.nf, p.ff, p.witness].into_iter().enumerate() {
                if let Some((i, s)) = s {
                    tap.push(k, i, s);
                }
            }
            rec.nf_counts.push(p.nf.map_or([0; 4], |s| s.1));
            rec.ff_counts.push(p.ff.map_or([0; 4], |s| s.1));
            if p.servo.test_points().now != p.n {
                lost += 1;
            }
            for (v, e) in rec.dofs.iter_mut().zip(p.servo.test_points().error) {
                v.push(e);
            }
            match p.witness.and_then(|(_, s)| scale.tilts(&s)) {
                Some([a, b]) => {
                    rec.psd_tilt_rad[0].push(a);
                    rec.psd_tilt_rad[1].push(b);
                }
                None => {
                    missing_psd += 1;
                    first_missing.get_or_insert((p.n, p.witness));
                    rec.psd_tilt_rad[0].push(f64::NAN);
                    rec.psd_tilt_rad[1].push(f64::NAN);
                }
            }
        },
    )
    .await?;
    *next_sync = first + periods;
    rig.psd
        .stop()
        .await
        .map_err(|e| CalibrationError::device(STEP, "PSD board", e))?;
    tap.finish()?;
    if lost > 0 || stats.lost_periods > 0 {
        return Err(CalibrationError::measurement(
            STEP,
            format!("{lost} periods of the record lost on the wire: judging it would hide them"),
        )
        .into());
    }
    if missing_psd > 0 {
        return Err(CalibrationError::measurement(
            STEP,
            format!(
                "the PSD gave no beam in {missing_psd} periods of the record (first: period {:?})",
                first_missing
            ),
        )
        .into());
    }
    rec.psd_tilt_rad.iter_mut().for_each(|v| demean(v));
    if take_truth {
        let samples: Vec<TruthSample> = rig
            .virtual_bench
            .as_ref()
            .expect("checked")
            .with(|b: &mut VirtualBench| b.take_truth())
            .await
            .unwrap_or_default();
        let want: Vec<u64> = (first..first + periods).collect();
        if samples.iter().map(|s| s.index).ne(want.iter().copied()) {
            return Err(CalibrationError::measurement(
                STEP,
                format!(
                    "the truth tap holds {} samples, not the record's {periods} from {first}",
                    samples.len()
                ),
            )
            .into());
        }
        rec.truth = Some(std::array::from_fn(|d| {
            samples.iter().map(|s| s.beam[d]).collect()
        }));
    }
    Ok(rec)
}

/// Write the truth of a record as little-endian `f64` rows `[x, y, θy, θx]`.
pub fn truth_bytes(truth: &[Vec<f64>; 4]) -> Vec<u8> {
    let n = truth[0].len();
    let mut out = Vec::with_capacity(n * 32);
    for k in 0..n {
        for d in truth {
            out.extend_from_slice(&d[k].to_le_bytes());
        }
    }
    out
}

/// Read a truth file written by [`truth_bytes`].
pub fn truth_from_bytes(bytes: &[u8], path: &Path) -> Result<[Vec<f64>; 4], CalibrationError> {
    if !bytes.len().is_multiple_of(32) {
        return Err(CalibrationError::measurement(
            STEP,
            format!(
                "{}: {} bytes is not a whole number of rows of four f64",
                path.display(),
                bytes.len()
            ),
        ));
    }
    let mut out: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(bytes.len() / 32));
    for row in bytes.chunks_exact(32) {
        for (d, v) in row.chunks_exact(8).enumerate() {
            out[d].push(f64::from_le_bytes(v.try_into().expect("8 bytes")));
        }
    }
    Ok(out)
}

/// Rebuild a record from its raw MCAP files (and truth file): the DOFs
/// through `servo` (not engaged) exactly as the loop computed them.
pub fn from_raw(
    run: &Path,
    files: &RecordFiles,
    servo: &mut Servo,
    scale: PsdScale,
) -> Result<Record, CalibrationError> {
    let dir = run.join(&files.raw_dir);
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| CalibrationError::measurement(STEP, format!("{}: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(CalibrationError::measurement(
            STEP,
            format!("{}: no MCAP files of the record", dir.display()),
        ));
    }
    let n = files.samples as usize;
    let mut counts: [Vec<Option<[i32; 4]>>; 3] = std::array::from_fn(|_| vec![None; n]);
    for path in &paths {
        let blocks = read_raw(path).map_err(|e| {
            CalibrationError::measurement(STEP, format!("reading the raw record: {e}"))
        })?;
        for b in blocks {
            let Some(k) = SOURCES.iter().position(|s| *s == b.source) else {
                continue;
            };
            for (j, s) in b.samples.iter().enumerate() {
                let index = b.first_index + j as u64 * b.index_stride;
                if let Some(i) = index.checked_sub(files.first_index)
                    && (i as usize) < n
                {
                    counts[k][i as usize] = Some(*s);
                }
            }
        }
    }
    let mut rec = Record {
        first_index: files.first_index,
        ..Record::default()
    };
    let [nf, ff, psd_counts] = &counts;
    for (i, ((a, b), w)) in nf.iter().zip(ff).zip(psd_counts).enumerate() {
        let index = files.first_index + i as u64;
        let (Some(a), Some(b), Some(w)) = (*a, *b, *w) else {
            return Err(CalibrationError::measurement(
                STEP,
                format!(
                    "{}: sample {index} missing from the raw record (NF, FF and PSD are all needed)",
                    dir.display()
                ),
            ));
        };
        let input = ServoInput {
            nf_v: a.map(|c| counts_to_volts(c, ADC_GAIN)),
            ff_v: b.map(|c| counts_to_volts(c, ADC_GAIN)),
        };
        servo.step(index, &input, &Excitation::default());
        rec.nf_counts.push(a);
        rec.ff_counts.push(b);
        for (v, e) in rec.dofs.iter_mut().zip(servo.test_points().error) {
            v.push(e);
        }
        let t = scale.tilts(&w).ok_or_else(|| {
            CalibrationError::measurement(STEP, format!("sample {index}: the PSD had no beam"))
        })?;
        rec.psd_tilt_rad[0].push(t[0]);
        rec.psd_tilt_rad[1].push(t[1]);
    }
    rec.psd_tilt_rad.iter_mut().for_each(|v| demean(v));
    if let Some(t) = &files.truth_file {
        let path = run.join(t);
        let bytes = std::fs::read(&path)
            .map_err(|e| CalibrationError::measurement(STEP, format!("{}: {e}", path.display())))?;
        let truth = truth_from_bytes(&bytes, &path)?;
        if truth[0].len() != n {
            return Err(CalibrationError::measurement(
                STEP,
                format!(
                    "{}: {} rows, the record has {n}",
                    path.display(),
                    truth[0].len()
                ),
            ));
        }
        rec.truth = Some(truth);
    }
    Ok(rec)
}

/// The three acceptance measurements of a closed-loop and an open-loop record
/// (`control` is the loop's control matrix). The sensing-noise report also
/// carries, as traces only, the FF-against-PSD residual: a bound of the sum of
/// both sensors' noises, informative where the PSD is quieter than the
/// quadrants (on the default bench it is not: its readout sits near
/// 2 nrad/√Hz).
pub fn judge(
    rate_hz: f64,
    closed: &Record,
    open: &Record,
    plan: &AcceptancePlan,
    curves: &[RequirementCurve],
    control: &[[f64; 4]; 4],
) -> Result<[Report; 3], StepError> {
    fn s(r: &Record) -> [&[f64]; 4] {
        std::array::from_fn(|d| r.dofs[d].as_slice())
    }
    let truth = closed
        .truth
        .as_ref()
        .map(|t| -> [&[f64]; 4] { std::array::from_fn(|d| t[d].as_slice()) });
    let witness = [
        closed.psd_tilt_rad[0].as_slice(),
        closed.psd_tilt_rad[1].as_slice(),
    ];
    let lf = low_frequency_accuracy(
        rate_hz,
        s(closed),
        truth,
        Some(witness),
        &plan.low_frequency,
        plan.marginal,
    )?;
    let jitter = detection_band_jitter(rate_hz, s(open), curves, &plan.jitter, plan.marginal)?;
    let mut sensing = quadrant_sensing_noise(
        rate_hz,
        &open.nf_counts,
        &open.ff_counts,
        control,
        &plan.sensing,
        plan.marginal,
    )?;
    let witness = sensing_noise(
        rate_hz,
        [open.dofs[2].as_slice(), open.dofs[3].as_slice()],
        [
            open.psd_tilt_rad[0].as_slice(),
            open.psd_tilt_rad[1].as_slice(),
        ],
        &plan.sensing,
        plan.marginal,
    )?;
    sensing
        .traces
        .extend(witness.traces.into_iter().map(|mut t| {
            t.label = "witness_residual".into();
            t
        }));
    Ok([lf, jitter, sensing])
}
