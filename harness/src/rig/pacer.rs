//! SYNC pacing of a served lockstep bench while the calibrations run.
//!
//! A lockstep bench (`bpc sim serve` without `--realtime`) advances its plant
//! one sample per SYNC frame and never on its own, so the free-running
//! streams the calibrations read, and the stage's motion, need a host that
//! grants time. The [`Pacer`] is that host: a task beside the calibration,
//! on its own CAN socket, that sends `SYNC n` with `n` increasing by one,
//!
//! - **while a board streams**, no faster than the host reads: at most
//!   [`PacerConfig::window`] samples granted beyond what the host has taken
//!   from the streaming board it has read furthest, counted since each
//!   board's START
//!   ([`AdcDriver::watch_reads`](bpc_drivers::adc::driver::AdcDriver::watch_reads)),
//!   so the boards' frames never outrun the reader (nor fill a socket) and a
//!   setpoint written after reading sample `i` acts within a window of `i`,
//!   as on the embedded bench, whose paused clock advances only while the
//!   host waits. The calibrations read every streaming board in turn, so each
//!   stays within a window (a board started while another streams joins with
//!   the samples it holds then); the board read furthest decides, because a
//!   reader that reads the boards in turn waits on the one with nothing
//!   waiting while another still holds samples;
//! - **while nothing streams**, only inside [`Pacer::free_run`] (the stage's
//!   moves, [`PacedStage`]), freely but in bounded bursts: at most
//!   [`PacerConfig::free_run_budget`] SYNCs beyond the last heartbeat of an
//!   ADC board seen (the boards beat every 100 ms of the bench's time, so a
//!   bench that keeps up answers every burst); a heartbeat that does not come
//!   within [`PacerConfig::heartbeat_wait`] lets another burst go;
//! - **otherwise not at all**: between the calibration's requests the bench's
//!   time stands still, so the DAC's 20 ms watchdog never sees a gap the host
//!   did not make.
//!
//! Free-running boards ignore the SYNC's index; the pacer keeps it above the
//! plant index of every sample read and every heartbeat seen, so the lockstep
//! loop that follows continues from [`Pacer::stop`]'s index with setpoint
//! indices above the calibration's.

use std::future::Future;
use std::time::Duration;

use bpc_drivers::adc::driver::ReadProgress;
use bpc_drivers::can::node::{HEARTBEAT_BASE, Heartbeat, NodeId, Sync};
use bpc_drivers::can::{AnyCanBus, CanBus, CanError, CanFilter, recv_ready};
use bpc_drivers::device::TranslationStage;
use bpc_sim::devices::can_link::HEARTBEAT_PERIOD;
use tokio::sync::watch;

/// How a [`Pacer`] grants samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PacerConfig {
    /// Most samples granted beyond what the host has taken from the
    /// streaming board it has read furthest.
    pub window: u64,
    /// While a board streams, SYNCs go out in batches of at least this many
    /// (fewer wake-ups; at most the window).
    pub batch: u64,
    /// Free run: most SYNCs sent since the last ADC heartbeat seen (more than
    /// a heartbeat period, or the bench would wait for the pacer and the
    /// pacer for the bench).
    pub free_run_budget: u64,
    /// Free run: how long to wait for a heartbeat before the next burst goes
    /// anyway (a lost heartbeat must not stop the clock).
    pub heartbeat_wait: Duration,
}

impl PacerConfig {
    /// For a bench sampled at `rate_hz`: a window of 64 samples (16 frames of
    /// 4), batches of 16, free runs of two heartbeat periods, 1 s for a heartbeat.
    pub fn for_rate(rate_hz: f64) -> PacerConfig {
        let period = (HEARTBEAT_PERIOD.as_secs_f64() * rate_hz).ceil().max(1.0) as u64;
        PacerConfig {
            window: 64,
            batch: 16,
            free_run_budget: 2 * period,
            heartbeat_wait: Duration::from_secs(1),
        }
    }
}

/// What a pacer did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PacerStats {
    /// SYNCs sent.
    pub syncs: u64,
    /// Of which inside a free run.
    pub free_run_syncs: u64,
    /// ADC heartbeats seen.
    pub heartbeats: u64,
    /// Free-run bursts that went without a heartbeat after `heartbeat_wait`.
    pub heartbeat_waits_expired: u64,
    /// SYNCs whose send failed (tried again).
    pub send_errors: u64,
    /// The SYNC index that comes next (the lockstep loop starts from it).
    pub next_index: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Control {
    free_runs: u32,
    stop: bool,
}

/// The SYNC master of a served lockstep bench during the calibrations (see
/// the module documentation). Stopped by [`Pacer::stop`]; dropped, it stops
/// on its own.
#[derive(Debug)]
pub struct Pacer {
    control: watch::Sender<Control>,
    task: tokio::task::JoinHandle<PacerStats>,
}

impl Pacer {
    /// Start pacing on `bus` (a socket of its own) by the reads of the NF,
    /// FF and PSD boards' drivers, the first SYNC with index `first_index`.
    pub fn spawn(
        mut bus: AnyCanBus,
        reads: [watch::Receiver<ReadProgress>; 3],
        first_index: u64,
        config: PacerConfig,
    ) -> Result<Pacer, CanError> {
        // Only the ADC boards' heartbeats (0x710..=0x713) come in.
        let first = NodeId::NF.get() as u16;
        bus.set_filters(&[CanFilter::standard(HEARTBEAT_BASE + first, 0x7FC)])?;
        let (control, control_rx) = watch::channel(Control::default());
        let task = tokio::spawn(pace(bus, reads, control_rx, first_index, config));
        Ok(Pacer { control, task })
    }

    /// Run `f` with the bench's clock running freely (a stage move: the
    /// stage's motion is the plant's, and no board streams meanwhile).
    pub async fn free_run<F: Future>(&self, f: F) -> F::Output {
        struct Scope<'a>(&'a watch::Sender<Control>);
        impl Drop for Scope<'_> {
            fn drop(&mut self) {
                self.0.send_modify(|c| c.free_runs -= 1);
            }
        }
        self.control.send_modify(|c| c.free_runs += 1);
        let _scope = Scope(&self.control);
        f.await
    }

    /// Stop pacing: no SYNC goes out after this returns. What it did, and
    /// the index the next SYNC should carry.
    pub async fn stop(self) -> PacerStats {
        self.control.send_modify(|c| c.stop = true);
        match self.task.await {
            Ok(stats) => stats,
            Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
            Err(_) => PacerStats::default(),
        }
    }
}

/// One board's stream as the pacer counts it: which START, and how many
/// SYNCs had been sent when the pacer saw it.
#[derive(Debug, Clone, Copy, Default)]
struct Session {
    starts: u64,
    granted_at_start: u64,
}

async fn pace(
    mut bus: AnyCanBus,
    reads: [watch::Receiver<ReadProgress>; 3],
    mut control: watch::Receiver<Control>,
    mut next: u64,
    config: PacerConfig,
) -> PacerStats {
    let [mut r0, mut r1, mut r2] = reads;
    let mut stats = PacerStats::default();
    let mut granted = 0u64;
    let mut since_heartbeat = 0u64;
    let mut sessions = [Session::default(); 3];
    loop {
        // Heartbeats already waiting.
        while let Some(frame) = recv_ready(&mut bus) {
            if let Ok(f) = frame {
                heard(&f, &mut since_heartbeat, &mut next, &mut stats);
            }
        }
        let ctl = *control.borrow_and_update();
        if ctl.stop {
            break;
        }
        let mut streaming = false;
        let mut unread = u64::MAX;
        for (s, r) in sessions.iter_mut().zip([&mut r0, &mut r1, &mut r2]) {
            let p = *r.borrow_and_update();
            if p.starts != s.starts {
                *s = Session {
                    starts: p.starts,
                    granted_at_start: granted,
                };
            }
            // Board index one past the last read is the plant index of that
            // sample: SYNCs from here on grant later ones.
            next = next.max(p.end_index + 1);
            if p.streaming {
                streaming = true;
                let produced = granted - s.granted_at_start;
                unread = unread.min(produced.saturating_sub(p.indices_read()));
            }
        }
        let free = !streaming && ctl.free_runs > 0;
        let allowance = if streaming {
            let room = config.window.saturating_sub(unread);
            if room >= config.batch.min(config.window) {
                room
            } else {
                0
            }
        } else if free {
            // In chunks, so that heartbeats and the end of the free run are
            // seen between them.
            config
                .free_run_budget
                .saturating_sub(since_heartbeat)
                .min(64)
        } else {
            0
        };
        if allowance > 0 {
            for _ in 0..allowance {
                match bus.send(&Sync { sample_index: next }.encode()).await {
                    Ok(()) => {
                        next += 1;
                        granted += 1;
                        since_heartbeat += 1;
                        stats.syncs += 1;
                        stats.free_run_syncs += u64::from(free);
                    }
                    Err(_) => {
                        stats.send_errors += 1;
                        tokio::time::sleep(Duration::from_millis(1)).await;
                        break;
                    }
                }
            }
            // Let the readers (and an in-process bench) run before looking again.
            tokio::task::yield_now().await;
            continue;
        }
        tokio::select! {
            r = control.changed() => if r.is_err() { break },
            r = r0.changed() => if r.is_err() { break },
            r = r1.changed() => if r.is_err() { break },
            r = r2.changed() => if r.is_err() { break },
            f = bus.recv() => if let Ok(f) = f {
                heard(&f, &mut since_heartbeat, &mut next, &mut stats);
            },
            _ = tokio::time::sleep(config.heartbeat_wait), if free => {
                since_heartbeat = 0;
                stats.heartbeat_waits_expired += 1;
            }
        }
    }
    stats.next_index = next;
    stats
}

/// An ADC heartbeat: the bench has come this far (its sample index is the
/// plant's present one for a board that ticks at the plant rate).
fn heard(frame: &bpc_drivers::can::CanFrame, since: &mut u64, next: &mut u64, s: &mut PacerStats) {
    if let Ok(hb) = Heartbeat::decode(frame) {
        *since = 0;
        *next = (*next).max(hb.sample_index + 1);
        s.heartbeats += 1;
    }
}

/// A translation stage whose moves let a served lockstep bench's clock run
/// ([`Pacer::free_run`]); without a pacer (the embedded bench, whose clock
/// runs while the host waits) it is the stage itself.
pub struct PacedStage<'a, S> {
    stage: &'a mut S,
    pacer: Option<&'a Pacer>,
}

impl<'a, S> PacedStage<'a, S> {
    /// `stage`, paced by `pacer` when there is one.
    pub fn new(stage: &'a mut S, pacer: Option<&'a Pacer>) -> PacedStage<'a, S> {
        PacedStage { stage, pacer }
    }

    async fn paced<F: Future>(pacer: Option<&Pacer>, f: F) -> F::Output {
        match pacer {
            Some(p) => p.free_run(f).await,
            None => f.await,
        }
    }
}

impl<S: TranslationStage + Send> TranslationStage for PacedStage<'_, S> {
    type Error = S::Error;

    async fn home(&mut self) -> Result<(), S::Error> {
        Self::paced(self.pacer, self.stage.home()).await
    }

    async fn move_absolute(&mut self, position_m: f64) -> Result<(), S::Error> {
        Self::paced(self.pacer, self.stage.move_absolute(position_m)).await
    }

    async fn move_relative(&mut self, distance_m: f64) -> Result<(), S::Error> {
        Self::paced(self.pacer, self.stage.move_relative(distance_m)).await
    }

    async fn position(&mut self) -> Result<f64, S::Error> {
        self.stage.position().await
    }

    async fn is_busy(&mut self) -> Result<bool, S::Error> {
        self.stage.is_busy().await
    }

    async fn stop(&mut self) -> Result<(), S::Error> {
        self.stage.stop().await
    }
}
