//! One tokio task per board: open the bus, identify, configure, stream; on
//! failure report the board down and retry with backoff. The tasks only talk
//! to the drivers and send what they get to the core as [`Input`]s; they never
//! block on anything downstream but the core's bounded channel.
//!
//! An ADC task hands the core every block its driver completes without
//! waiting, as one [`Input::Blocks`] per wake-up (at most
//! [`MAX_BLOCKS_PER_INPUT`]): the blocks that arrived together go on together,
//! so nothing waits longer than it did, and the core is woken once for them.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use bpc_drivers::adc::codec::AdcMode;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::link::{LinkConfig, NodeError};
use bpc_drivers::can::node::{NodeId, emcy};
use bpc_drivers::can::{AnyCanBus, OpenOptions};
use bpc_drivers::dac::codec::DacAxis;
use bpc_drivers::dac::driver::{DacConfig, DacDriver, ReadbackSi, Watchdog};
use bpc_drivers::device::{AdcConfig, Identity, QuadrantAdc, SampleBlock};
use bpc_drivers::error::{Error as _, ErrorKind};
use bpc_drivers::selector::Selector;
use bpc_drivers::stats::LinkStats;
use tokio::sync::{mpsc, watch};

use crate::config::AcquisitionConfig;
use crate::stream::Source;

/// What a device task tells the core.
#[derive(Debug, Clone)]
pub enum Input {
    /// Samples of an ADC board: the blocks its driver had ready, in order.
    Blocks {
        /// Which board.
        source: Source,
        /// The blocks (gaps reported in `gap_before`), each with the samples the
        /// board reported dropped (OVERFLOW emergencies) since the block before.
        blocks: Vec<(SampleBlock, u64)>,
        /// The driver's counters after the last block.
        stats: LinkStats,
    },
    /// A DAC readback frame.
    Readback {
        /// The readback.
        readback: ReadbackSi,
        /// The driver's counters.
        stats: LinkStats,
    },
    /// Piezo voltages polled over the slow path (no setpoints flow).
    PiezoPoll {
        /// Volts per axis.
        volts: [f64; 4],
        /// The driver's counters.
        stats: LinkStats,
    },
    /// A board came up, went down, or changed state.
    Device {
        /// Which board.
        source: Source,
        /// Whether it delivers data.
        up: bool,
        /// For a person: `streaming`, `down: no heartbeat`, ...
        state: String,
        /// The board's identity once known.
        identity: Option<Identity>,
        /// The driver's counters, when a driver exists.
        stats: Option<LinkStats>,
    },
}

/// Piezo setpoints from the servo to the DAC task: volts per axis and the
/// sample index they are for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Volts per axis.
    pub volts: [f64; 4],
    /// Board sample index.
    pub index: u64,
}

/// How the DAC task runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DacPlan {
    /// Safe (and starting) voltage per axis: the bench's zero-tilt voltages.
    pub safe_v: [f64; 4],
    /// Voltage limits per axis (the amplifiers' rails).
    pub volt_limits_v: [(f64, f64); 4],
    /// How often to poll the voltages when no readback flows.
    pub poll_interval: Duration,
    /// The board's watchdog while the servo writes setpoints.
    pub watchdog: Watchdog,
}

/// Most blocks one [`Input::Blocks`] carries (a driver that always has one
/// more ready still hands them over, and sees `stop`, this often).
pub const MAX_BLOCKS_PER_INPUT: usize = 64;

/// Polls `f` once without a waker: `Ready` if it completes without waiting.
/// The future is kept by the caller and awaited later if `Pending`, so no
/// half-done read is cancelled.
fn poll_now<F: Future>(f: Pin<&mut F>) -> Poll<F::Output> {
    f.poll(&mut Context::from_waker(Waker::noop()))
}

/// Sends the gathered blocks to the core; false when the core is gone.
async fn hand_over(
    tx: &mpsc::Sender<Input>,
    source: Source,
    blocks: &mut Vec<(SampleBlock, u64)>,
    stats: &LinkStats,
) -> bool {
    if blocks.is_empty() {
        return true;
    }
    tx.send(Input::Blocks {
        source,
        blocks: std::mem::take(blocks),
        stats: *stats,
    })
    .await
    .is_ok()
}

fn link(config: &AcquisitionConfig) -> LinkConfig {
    LinkConfig {
        request_timeout: config.request_timeout,
        heartbeat_timeout: config.heartbeat_timeout,
        ..LinkConfig::default()
    }
}

fn node(source: Source) -> NodeId {
    match source {
        Source::Nf => NodeId::NF,
        Source::Ff => NodeId::FF,
        Source::Psd => NodeId::PSD,
        Source::Dac => NodeId::DAC,
    }
}

/// Exponential backoff between retries.
#[derive(Debug, Clone, Copy)]
struct Backoff {
    next: Duration,
    initial: Duration,
    max: Duration,
}

impl Backoff {
    fn new(config: &AcquisitionConfig) -> Backoff {
        Backoff {
            next: config.retry_initial,
            initial: config.retry_initial,
            max: config.retry_max,
        }
    }
    fn take(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }
    fn reset(&mut self) {
        self.next = self.initial;
    }
}

async fn say(
    tx: &mpsc::Sender<Input>,
    source: Source,
    up: bool,
    state: String,
    stats: Option<LinkStats>,
) -> bool {
    tx.send(Input::Device {
        source,
        up,
        state,
        identity: None,
        stats,
    })
    .await
    .is_ok()
}

/// Wait `d` or until stopped; true if stopped.
async fn pause(stop: &mut watch::Receiver<bool>, d: Duration) -> bool {
    tokio::select! {
        _ = stop.wait_for(|s| *s) => true,
        _ = tokio::time::sleep(d) => false,
    }
}

/// Report the board up with its identity; false when the core is gone.
async fn came_up(
    tx: &mpsc::Sender<Input>,
    source: Source,
    state: &str,
    identity: Identity,
    stats: LinkStats,
) -> bool {
    tx.send(Input::Device {
        source,
        up: true,
        state: state.into(),
        identity: Some(identity),
        stats: Some(stats),
    })
    .await
    .is_ok()
}

/// Report the board down (`message` gets the retry delay), then wait that
/// delay or until stopped; true when the task must end (stopped, or the core
/// is gone).
async fn down_then_wait(
    tx: &mpsc::Sender<Input>,
    source: Source,
    message: impl FnOnce(Duration) -> String,
    stats: Option<LinkStats>,
    backoff: &mut Backoff,
    stop: &mut watch::Receiver<bool>,
) -> bool {
    let d = backoff.take();
    !say(tx, source, false, message(d), stats).await || pause(stop, d).await
}

async fn set_up_adc(
    drv: &mut AdcDriver<AnyCanBus>,
    config: &AcquisitionConfig,
) -> Result<Identity, NodeError> {
    let id = drv.identify().await?;
    // A board left streaming by an earlier session must be stopped to configure.
    drv.stop().await?;
    drv.configure(AdcConfig {
        rate_hz: config.rate_hz,
        gain: config.adc_gain,
        samples_per_frame: config.samples_per_frame,
    })
    .await?;
    drv.set_mode(AdcMode::FreeRunning).await?;
    drv.start().await?;
    Ok(id)
}

/// Run one ADC board until `stop` turns true.
pub async fn run_adc(
    source: Source,
    selector: Selector,
    config: AcquisitionConfig,
    tx: mpsc::Sender<Input>,
    mut stop: watch::Receiver<bool>,
) {
    let mut backoff = Backoff::new(&config);
    'connect: loop {
        if *stop.borrow() {
            return;
        }
        let bus = match selector.open_can(&OpenOptions::fd()) {
            Ok(b) => b,
            Err(e) => {
                if down_then_wait(
                    &tx,
                    source,
                    |d| format!("down: {e}; retry in {d:.1?}"),
                    None,
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue;
            }
        };
        let mut drv = match AdcDriver::new(bus, node(source), link(&config)) {
            Ok(d) => d,
            Err(e) => {
                if down_then_wait(
                    &tx,
                    source,
                    |d| format!("down: {e}; retry in {d:.1?}"),
                    None,
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue;
            }
        };
        match set_up_adc(&mut drv, &config).await {
            Ok(identity) => {
                if !came_up(&tx, source, "streaming", identity, drv.stats()).await {
                    return;
                }
            }
            Err(e) => {
                if down_then_wait(
                    &tx,
                    source,
                    |d| format!("down: {e}; retry in {d:.1?}"),
                    Some(drv.stats()),
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue;
            }
        }
        let mut up = true;
        let mut batch: Vec<(SampleBlock, u64)> = Vec::new();
        let mut stats = drv.stats();
        loop {
            let block = {
                let next = drv.next_block();
                tokio::pin!(next);
                let ready = if batch.is_empty() || batch.len() >= MAX_BLOCKS_PER_INPUT {
                    None
                } else {
                    match poll_now(next.as_mut()) {
                        Poll::Ready(b) => Some(Some(b)),
                        Poll::Pending => None,
                    }
                };
                match ready {
                    Some(b) => b,
                    None => {
                        // Nothing more without waiting: what arrived goes on now,
                        // while the read in progress is kept.
                        if !hand_over(&tx, source, &mut batch, &stats).await {
                            return;
                        }
                        tokio::select! {
                            biased;
                            _ = stop.wait_for(|s| *s) => None,
                            b = &mut next => Some(b),
                        }
                    }
                }
            };
            let Some(block) = block else {
                let _ = drv.stop().await;
                return;
            };
            match block {
                Ok(block) => {
                    backoff.reset();
                    if !up {
                        up = true;
                        if !say(&tx, source, true, "streaming".into(), Some(drv.stats())).await {
                            return;
                        }
                    }
                    let overflow_samples = drv
                        .take_emergencies()
                        .iter()
                        .filter(|e| e.code == emcy::OVERFLOW)
                        .map(|e| u64::from(e.info))
                        .sum();
                    stats = drv.stats();
                    batch.push((block, overflow_samples));
                }
                Err(e) => {
                    // What came before the error goes first.
                    if !hand_over(&tx, source, &mut batch, &stats).await {
                        return;
                    }
                    // Heartbeats stopped: the driver resumes by itself when they
                    // come back (and restarts a reset board's stream).
                    if e.kind() == ErrorKind::Disconnected {
                        if up {
                            up = false;
                            if !say(&tx, source, false, format!("down: {e}"), Some(drv.stats()))
                                .await
                            {
                                return;
                            }
                        }
                        continue;
                    }
                    if down_then_wait(
                        &tx,
                        source,
                        |d| format!("down: {e}; reconnect in {d:.1?}"),
                        Some(drv.stats()),
                        &mut backoff,
                        &mut stop,
                    )
                    .await
                    {
                        return;
                    }
                    continue 'connect;
                }
            }
        }
    }
}

async fn set_up_dac(
    drv: &mut DacDriver<AnyCanBus>,
    plan: &DacPlan,
    servo: bool,
) -> Result<Identity, NodeError> {
    let id = drv.identify().await?;
    if servo {
        for axis in DacAxis::ALL {
            drv.set_safe_voltage(axis, plan.safe_v[axis.index()])
                .await?;
        }
        drv.set_readback(1).await?;
        drv.set_watchdog(plan.watchdog).await?;
        drv.arm().await?;
    }
    Ok(id)
}

/// Run the DAC board until `stop` turns true. With `setpoints` (the servo
/// runs) it arms the board, writes every setpoint and streams the readback;
/// without, it only listens to readback (someone else's setpoints) and polls
/// the voltages over the slow path when none flows. On stop it disarms (the
/// outputs ramp to the safe voltages).
pub async fn run_dac(
    selector: Selector,
    config: AcquisitionConfig,
    plan: DacPlan,
    mut setpoints: Option<mpsc::Receiver<Setpoint>>,
    tx: mpsc::Sender<Input>,
    mut stop: watch::Receiver<bool>,
) {
    let source = Source::Dac;
    let servo = setpoints.is_some();
    let mut backoff = Backoff::new(&config);
    'connect: loop {
        if *stop.borrow() {
            return;
        }
        let opened = selector
            .open_can(&OpenOptions::fd())
            .map_err(NodeError::from)
            .and_then(|bus| {
                DacDriver::new(
                    bus,
                    NodeId::DAC,
                    DacConfig {
                        link: link(&config),
                        volt_limits_v: plan.volt_limits_v,
                        ..DacConfig::default()
                    },
                )
            });
        let mut drv = match opened {
            Ok(d) => d,
            Err(e) => {
                if down_then_wait(
                    &tx,
                    source,
                    |d| format!("down: {e}; retry in {d:.1?}"),
                    None,
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue;
            }
        };
        match set_up_dac(&mut drv, &plan, servo).await {
            Ok(identity) => {
                let state = if servo { "armed" } else { "listening" };
                if !came_up(&tx, source, state, identity, drv.stats()).await {
                    return;
                }
            }
            Err(e) => {
                if down_then_wait(
                    &tx,
                    source,
                    |d| format!("down: {e}; retry in {d:.1?}"),
                    Some(drv.stats()),
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue;
            }
        }
        let mut up = true;
        let trips = drv.watchdog_trips();
        loop {
            enum Step {
                Stop,
                Setpoint(Option<Setpoint>),
                Readback(Result<ReadbackSi, NodeError>),
                Quiet,
            }
            let step = {
                let sp = async {
                    match setpoints.as_mut() {
                        Some(rx) => rx.recv().await,
                        None => std::future::pending().await,
                    }
                };
                // Readback before setpoints: one arrives per setpoint, so
                // neither starves the other.
                tokio::select! {
                    biased;
                    _ = stop.wait_for(|s| *s) => Step::Stop,
                    r = tokio::time::timeout(plan.poll_interval, drv.next_readback()) => match r {
                        Ok(r) => Step::Readback(r),
                        Err(_) => Step::Quiet,
                    },
                    s = sp => Step::Setpoint(s),
                }
            };
            let result = match step {
                Step::Stop => {
                    if servo {
                        let _ = drv.disarm().await;
                    }
                    return;
                }
                Step::Setpoint(None) => return,
                Step::Setpoint(Some(sp)) => drv.write_setpoints(sp.volts, sp.index).await,
                Step::Readback(Ok(readback)) => {
                    if tx
                        .send(Input::Readback {
                            readback,
                            stats: drv.stats(),
                        })
                        .await
                        .is_err()
                    {
                        return;
                    }
                    Ok(())
                }
                Step::Readback(Err(e)) => Err(e),
                Step::Quiet => {
                    // No readback within the poll interval: read the voltages.
                    let mut volts = [0.0; 4];
                    let mut r = Ok(());
                    for axis in DacAxis::ALL {
                        match drv.read_axis(axis).await {
                            Ok((_, v)) => volts[axis.index()] = v,
                            Err(e) => {
                                r = Err(e);
                                break;
                            }
                        }
                    }
                    if r.is_ok()
                        && tx
                            .send(Input::PiezoPoll {
                                volts,
                                stats: drv.stats(),
                            })
                            .await
                            .is_err()
                    {
                        return;
                    }
                    r
                }
            };
            if servo && drv.watchdog_trips() > trips {
                // The board stopped following (its watchdog saw no setpoint in
                // time) and went SAFE: say so, and arm it again after a pause.
                if down_then_wait(
                    &tx,
                    source,
                    |d| {
                        format!(
                            "watchdog tripped: outputs at the safe voltages; re-arming in {d:.1?}"
                        )
                    },
                    Some(drv.stats()),
                    &mut backoff,
                    &mut stop,
                )
                .await
                {
                    return;
                }
                continue 'connect;
            }
            match result {
                Ok(()) => {
                    backoff.reset();
                    if !up {
                        up = true;
                        if servo {
                            // A board that came back is SAFE: arm it again only
                            // through a fresh set-up.
                            continue 'connect;
                        }
                        if !say(&tx, source, true, "listening".into(), Some(drv.stats())).await {
                            return;
                        }
                    }
                }
                Err(e) if e.kind() == ErrorKind::OutOfRange => {
                    // The servo's output stage keeps commands inside the rails;
                    // a refusal here means the limits disagree: say so.
                    if !say(
                        &tx,
                        source,
                        up,
                        format!("setpoint refused: {e}"),
                        Some(drv.stats()),
                    )
                    .await
                    {
                        return;
                    }
                }
                Err(e) if e.kind() == ErrorKind::Disconnected || e.kind() == ErrorKind::Timeout => {
                    if up {
                        up = false;
                        if !say(&tx, source, false, format!("down: {e}"), Some(drv.stats())).await {
                            return;
                        }
                    }
                    if pause(&mut stop, backoff.take()).await {
                        return;
                    }
                }
                Err(e) => {
                    if down_then_wait(
                        &tx,
                        source,
                        |d| format!("down: {e}; reconnect in {d:.1?}"),
                        Some(drv.stats()),
                        &mut backoff,
                        &mut stop,
                    )
                    .await
                    {
                        return;
                    }
                    continue 'connect;
                }
            }
        }
    }
}
