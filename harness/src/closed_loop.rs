//! Closing the BPC loop over the wire in lockstep: the host grants the bench
//! one sample at a time (SYNC), reads both quadrant boards, runs the servo, and
//! writes the setpoints for that sample before granting the next.
//!
//! Per sample `n` (PROTOCOL.md §2.1, §3.4, §5.4; the plant's lockstep
//! contract): SYNC `n` → the NF and FF boards (sync-triggered, one sample per
//! frame) send sample `n` → the servo computes the voltages for the period
//! after `n` → setpoints tagged `n` → SYNC `n + 1`. So the loop has exactly one
//! sample of delay, like a synchronous DSP at the same rate.

use bpc_daq::servo::{Excitation, Servo, ServoInput};
use bpc_drivers::adc::codec::counts_to_volts;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::CanBus;
use bpc_drivers::dac::driver::DacDriver;
use std::time::Duration;

use bpc_drivers::device::QuadrantAdc;

use crate::calibration::CalibrationError;

pub use bpc_daqd::servo_setup::{LoopCalibration, servo_config};

/// Counters of a lockstep run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStats {
    /// Loop periods run.
    pub samples: u64,
    /// Samples missing in the quadrant streams (must be 0 on a clean bus).
    pub missing_samples: u64,
    /// Periods whose NF and FF samples did not carry the same index.
    pub misaligned: u64,
    /// Periods whose sample did not arrive in time: the servo held its output.
    pub lost_periods: u64,
}

/// What a lockstep run does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepPlan {
    /// ADC gain code the quadrant boards were configured with.
    pub adc_gain: u8,
    /// SYNC index of the first period.
    pub first: u64,
    /// Periods to run.
    pub periods: u64,
    /// How long to wait for a board's sample after its SYNC before counting
    /// the period as lost (a dropped frame must not stall the loop).
    pub sample_timeout: Duration,
}

/// Sample `n` of a sync-triggered board (one sample per frame): older frames
/// (a late sample of a period already given up) are skipped; `Ok(None)` when
/// nothing with index `n` or later arrives within `timeout`.
async fn sample_at<B: CanBus>(
    adc: &mut AdcDriver<B>,
    name: &'static str,
    n: u64,
    timeout: Duration,
    stats: &mut LoopStats,
) -> Result<Option<(u64, [i32; 4])>, CalibrationError> {
    const STEP: &str = "lockstep loop";
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let Ok(block) = tokio::time::timeout_at(deadline, adc.next_block()).await else {
            return Ok(None);
        };
        let block = block.map_err(|e| CalibrationError::device(STEP, name, e))?;
        stats.missing_samples += block.gap_before;
        let [sample] = block.samples[..] else {
            return Err(CalibrationError::measurement(
                STEP,
                "the quadrant boards must send one sample per frame in lockstep",
            ));
        };
        if block.first_index >= n {
            return Ok(Some((block.first_index, sample)));
        }
    }
}

/// Run lockstep periods (boards in sync-triggered mode with one sample per
/// frame, started; the DAC armed). `observe(n, servo)` sees the servo after
/// each period. A period whose samples do not arrive in time is counted as
/// lost and the servo's last output is held for it.
pub async fn run_lockstep<B: CanBus>(
    nf: &mut AdcDriver<B>,
    ff: &mut AdcDriver<B>,
    dac: &mut DacDriver<B>,
    servo: &mut Servo,
    plan: &LockstepPlan,
    observe: impl FnMut(u64, &Servo),
) -> Result<LoopStats, CalibrationError> {
    run_lockstep_excited(nf, ff, dac, servo, plan, |_| Excitation::default(), observe).await
}

/// One period of a lockstep run, as an observer sees it: the servo after the
/// period, and the raw samples each board gave for it (`None` when lost).
pub struct Period<'a> {
    /// SYNC index of the period.
    pub n: u64,
    /// The servo after the period.
    pub servo: &'a Servo,
    /// NF board sample (its index and counts).
    pub nf: Option<(u64, [i32; 4])>,
    /// FF board sample.
    pub ff: Option<(u64, [i32; 4])>,
    /// The witness board's sample, when one is read (the PSD).
    pub witness: Option<(u64, [i32; 4])>,
}

/// [`run_lockstep`] with an excitation: `excite(n)` is what the servo injects
/// (error and control points, DOF units) in period `n`. It is asked once per
/// period, before the period's samples are awaited; a lost period does not
/// step the servo, so its excitation is not applied (the servo's test point
/// `now` then stays at the last period that ran, which is how an observer
/// tells the two apart).
pub async fn run_lockstep_excited<B: CanBus>(
    nf: &mut AdcDriver<B>,
    ff: &mut AdcDriver<B>,
    dac: &mut DacDriver<B>,
    servo: &mut Servo,
    plan: &LockstepPlan,
    excite: impl FnMut(u64) -> Excitation,
    mut observe: impl FnMut(u64, &Servo),
) -> Result<LoopStats, CalibrationError> {
    run_lockstep_witnessed(nf, ff, None, dac, servo, plan, excite, |p| {
        observe(p.n, p.servo)
    })
    .await
}

/// [`run_lockstep_excited`], also reading a `witness` board (sync-triggered,
/// one sample per frame, started: the PSD, an out-of-loop sensor) in every
/// period; `observe` sees every board's raw sample. A witness sample that
/// does not arrive in time is `None` in its period and does not stop the loop.
#[allow(clippy::too_many_arguments)]
pub async fn run_lockstep_witnessed<B: CanBus>(
    nf: &mut AdcDriver<B>,
    ff: &mut AdcDriver<B>,
    mut witness: Option<&mut AdcDriver<B>>,
    dac: &mut DacDriver<B>,
    servo: &mut Servo,
    plan: &LockstepPlan,
    mut excite: impl FnMut(u64) -> Excitation,
    mut observe: impl FnMut(&Period<'_>),
) -> Result<LoopStats, CalibrationError> {
    const STEP: &str = "lockstep loop";
    let mut stats = LoopStats::default();
    for n in plan.first..plan.first + plan.periods {
        let excitation = excite(n);
        nf.send_sync(n)
            .await
            .map_err(|e| CalibrationError::device(STEP, "NF board", e))?;
        let a = sample_at(nf, "NF board", n, plan.sample_timeout, &mut stats).await?;
        let b = sample_at(ff, "FF board", n, plan.sample_timeout, &mut stats).await?;
        let w = match witness.as_deref_mut() {
            Some(board) => {
                let mut ignored = LoopStats::default();
                let w =
                    sample_at(board, "witness board", n, plan.sample_timeout, &mut ignored).await?;
                stats.missing_samples += ignored.missing_samples;
                w
            }
            None => None,
        };
        let volts = match (a, b) {
            (Some((ia, sa)), Some((ib, sb))) => {
                if ia != ib {
                    stats.misaligned += 1;
                }
                let input = ServoInput {
                    nf_v: sa.map(|c| counts_to_volts(c, plan.adc_gain)),
                    ff_v: sb.map(|c| counts_to_volts(c, plan.adc_gain)),
                };
                servo.step(n, &input, &excitation)
            }
            _ => {
                stats.lost_periods += 1;
                servo.test_points().output_v
            }
        };
        dac.write_setpoints(volts, n)
            .await
            .map_err(|e| CalibrationError::device(STEP, "piezo DAC", e))?;
        stats.samples += 1;
        observe(&Period {
            n,
            servo,
            nf: a,
            ff: b,
            witness: w,
        });
    }
    Ok(stats)
}
