//! Switching a calibrated rig to the lockstep loop: the bench's clock to the
//! loop (the embedded bench switched to lockstep, one plant sample per SYNC; a
//! served bench's pacer stopped), the NF, FF and PSD boards to sync-triggered
//! single-sample frames, and the servo built from the calibration. Only this
//! module knows how the loop phases set the rig up.

use std::time::Duration;

use bpc_daq::servo::{CorrectorSet, Excitation, Servo, ServoState, TripConfig};
use bpc_drivers::adc::codec::AdcMode;
use bpc_drivers::can::AnyCanBus;
use bpc_drivers::device::{AdcConfig, QuadrantAdc};
use bpc_sim::bench::Bench;

use crate::calibration::CalibrationError;
use crate::closed_loop::{LoopCalibration, LoopStats, servo_config};
use crate::measure::loop_tf::WireLoop;
use crate::rig::Rig;

/// The ADC gain code of the quadrant and PSD boards in the loop.
pub const ADC_GAIN: u8 = 0;

/// Largest change of a piezo command per sample, V (a hardware safety limit
/// the servo holds whatever its correctors compute).
pub const SLEW_V_PER_SAMPLE: f64 = 0.1;

/// How long the host waits for a board's sample after its SYNC.
pub const SAMPLE_TIMEOUT: Duration = Duration::from_millis(500);

/// The servo's trip settings: beam lost below 0.4 V of quadrant sum for 10
/// samples, saturation for 0.2 s, outputs held 0.1 s then ramped to the
/// safe voltages at 10 V/s.
pub fn trip_config() -> TripConfig {
    TripConfig {
        min_qpd_sum_v: 0.4,
        beam_lost_samples: 10,
        saturation_samples: 2000,
        hold_samples: 1000,
        ramp_v_per_sample: 1e-3,
    }
}

/// The servo of `bench` with a calibration and a corrector set (not engaged).
pub fn build_servo(
    bench: &Bench,
    cal: &LoopCalibration,
    correctors: &CorrectorSet,
) -> Result<Servo, CalibrationError> {
    const STEP: &str = "loop set-up";
    let config = servo_config(bench, cal, SLEW_V_PER_SAMPLE, trip_config()).ok_or_else(|| {
        CalibrationError::measurement(
            STEP,
            format!(
                "bench `{}`: no [plant] section or actuators that do not separate shift and tilt",
                bench.name
            ),
        )
    })?;
    Servo::new(config, correctors)
        .map_err(|e| CalibrationError::measurement(STEP, format!("the servo: {e}")))
}

/// Put the rig in lockstep: the bench's clock to the loop
/// ([`Rig::lockstep_clock`]), then the NF, FF and PSD boards sync-triggered
/// with one sample per frame, all stopped: each phase starts the boards it
/// reads ([`start_loop_boards`] for the loop; a board nobody reads fills its
/// queue with stale samples). Returns the SYNC index of the first period.
pub async fn enter_lockstep(rig: &mut Rig) -> Result<u64, CalibrationError> {
    const STEP: &str = "loop set-up";
    let rate_hz = rig.plant()?.rate_hz;
    let first = rig.lockstep_clock().await;
    for (name, board) in [
        ("NF board", &mut rig.nf),
        ("FF board", &mut rig.ff),
        ("PSD board", &mut rig.psd),
    ] {
        let dev = |e| CalibrationError::device(STEP, name, e);
        board.stop().await.map_err(dev)?;
        board
            .configure(AdcConfig {
                rate_hz,
                gain: ADC_GAIN,
                samples_per_frame: 1,
            })
            .await
            .map_err(dev)?;
        board.set_mode(AdcMode::SyncTriggered).await.map_err(dev)?;
    }
    Ok(first)
}

/// Start the NF and FF boards for the loop (sync-triggered, set up by
/// [`enter_lockstep`]).
pub async fn start_loop_boards(rig: &mut Rig) -> Result<(), CalibrationError> {
    for (name, board) in [("NF board", &mut rig.nf), ("FF board", &mut rig.ff)] {
        board
            .start()
            .await
            .map_err(|e| CalibrationError::device("loop set-up", name, e))?;
    }
    Ok(())
}

/// The lockstep loop over the rig's NF, FF and DAC with `servo`, from SYNC `next_sync`.
pub fn wire<'a>(rig: &'a mut Rig, servo: &'a mut Servo, next_sync: u64) -> WireLoop<'a, AnyCanBus> {
    WireLoop {
        nf: &mut rig.nf,
        ff: &mut rig.ff,
        dac: &mut rig.dac,
        servo,
        adc_gain: ADC_GAIN,
        sample_timeout: SAMPLE_TIMEOUT,
        next_sync,
        stats: LoopStats::default(),
    }
}

/// Run the loop with no excitation until the servo reports locked (every
/// engage ramp done), at most `max_s`; then `settle_s` more. An error if it
/// trips or does not lock.
pub async fn lock(
    wire: &mut WireLoop<'_, AnyCanBus>,
    max_s: f64,
    settle_s: f64,
) -> Result<(), CalibrationError> {
    const STEP: &str = "loop";
    let fs = wire.servo.config().sample_rate_hz;
    let chunk = (fs / 10.0).round().max(1.0) as u64;
    let mut waited = 0u64;
    while wire.servo.state() != ServoState::Locked {
        if !wire.servo.state().is_running() {
            return Err(CalibrationError::measurement(
                STEP,
                format!(
                    "the servo is {:?} while locking: a loop ran away or the beam was lost",
                    wire.servo.state()
                ),
            ));
        }
        if waited as f64 > max_s * fs {
            return Err(CalibrationError::measurement(
                STEP,
                format!("no lock after {max_s} s: {:?}", wire.servo.state()),
            ));
        }
        wire.run(chunk, |_| Excitation::default(), |_, _| {})
            .await?;
        waited += chunk;
    }
    wire.run(
        (settle_s * fs).round() as u64,
        |_| Excitation::default(),
        |_, _| {},
    )
    .await?;
    if wire.servo.state() != ServoState::Locked {
        return Err(CalibrationError::measurement(
            STEP,
            format!("the lock was lost while settling: {:?}", wire.servo.state()),
        ));
    }
    Ok(())
}
