//! The thin tokio layer around a [`VirtualBench`]: one task owns the core and
//! a CAN socket, byte streams feed it through a channel, and in timed mode a
//! ticker advances the plant to the clock (the wall clock, or tokio's paused
//! clock in tests).
//!
//! Sending: the frames a call to the core returns go out first, in order; then
//! the ADC boards' transmit FIFOs when they are bounded (a real-time bench,
//! [`VirtualBench::set_realtime_tx`]), as long as the bus takes frames and the
//! next tick is not due. So virtual time follows the clock whatever the bus
//! carries: a bus slower than the streams fills the FIFOs, and the boards drop
//! and report what does not fit, as real boards do. How far the plant is behind
//! the clock is measured at every tick ([`ShellStats::lag`]); it grows only when
//! the machine cannot run the plant itself in real time.

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use bpc_drivers::can::{CanBus, CanError};
use bpc_drivers::serial::BoxedStream;
use tokio::io::{AsyncReadExt, AsyncWriteExt, WriteHalf};
use tokio::sync::{mpsc, oneshot, watch};

use super::{ClockMode, SerialPort, VirtualBench};

/// How long the shell waits before sending again into a full transmit queue.
const TX_QUEUE_RETRY: Duration = Duration::from_micros(200);

/// Why the shell stopped on its own.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// The CAN socket failed for good.
    #[error("CAN bus `{bus}`: {source}")]
    Can {
        /// Bus name.
        bus: String,
        /// The transport error.
        source: CanError,
    },
    /// Writing to a serial stream failed.
    #[error("serial port {port:?}: {source}")]
    Serial {
        /// Which port.
        port: SerialPort,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Counters of a running shell.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ShellStats {
    /// Frames received from the host.
    pub frames_in: u64,
    /// Frames the devices sent.
    pub frames_out: u64,
    /// Bus errors seen (down, bus-off) and survived.
    pub bus_errors: u64,
    /// Serial bytes in.
    pub serial_bytes_in: u64,
    /// Sends the interface refused with a full transmit queue (the frame
    /// was kept and sent later).
    pub tx_queue_full: u64,
    /// Stream frames the ADC boards `[NF, FF, PSD]` dropped because their
    /// transmit FIFO was full (only with bounded FIFOs: real time).
    pub tx_dropped: [u64; 3],
    /// Frames waiting in the boards' transmit FIFOs.
    pub tx_queued: usize,
    /// Timed mode: how far the plant was behind the clock at the last tick.
    pub lag: Duration,
    /// Timed mode: the most the plant was behind the clock at a tick.
    pub worst_lag: Duration,
    /// Time on the shell's clock since it started.
    pub elapsed: Duration,
}

/// How to run the shell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShellOptions {
    /// Timed mode: how often the plant is brought up to the clock.
    pub tick: Duration,
    /// How often [`run_reporting`] publishes its counters.
    pub status_every: Duration,
}

impl Default for ShellOptions {
    fn default() -> Self {
        ShellOptions {
            tick: Duration::from_millis(1),
            status_every: Duration::from_millis(100),
        }
    }
}

/// Something to do to the running bench between two events (run-time fault
/// injection: plant faults, a silent board, a board reset, ...).
pub type BenchCommand =
    Box<dyn FnOnce(&mut VirtualBench) -> Vec<bpc_drivers::can::CanFrame> + Send>;

/// Run `bench` on `can` and the serial `streams` until `stop` fires (or its
/// sender is dropped). Returns the bench and the counters.
///
/// The bench comes back boxed: a task's output is part of what every poll of
/// it returns, and the bench by value (tens of kB) was copied on each of them
/// (a quarter of a lockstep period's time).
pub async fn run<B: CanBus>(
    bench: VirtualBench,
    can: B,
    streams: Vec<(SerialPort, BoxedStream)>,
    options: ShellOptions,
    stop: oneshot::Receiver<()>,
) -> Result<(Box<VirtualBench>, ShellStats), ShellError> {
    let (_keep, commands) = mpsc::channel(1);
    run_controlled(bench, can, streams, options, stop, commands).await
}

/// [`run`], taking [`BenchCommand`]s at run time; the frames a command returns
/// (an injected fault report, say) go out on the bus.
pub async fn run_controlled<B: CanBus>(
    bench: VirtualBench,
    can: B,
    streams: Vec<(SerialPort, BoxedStream)>,
    options: ShellOptions,
    stop: oneshot::Receiver<()>,
    commands: mpsc::Receiver<BenchCommand>,
) -> Result<(Box<VirtualBench>, ShellStats), ShellError> {
    let (status, _) = watch::channel(ShellStats::default());
    run_reporting(bench, can, streams, options, stop, commands, status).await
}

/// [`run_controlled`], publishing its counters on `status` every
/// [`ShellOptions::status_every`] and when it stops (`bpc sim serve`'s status
/// line).
pub async fn run_reporting<B: CanBus>(
    mut bench: VirtualBench,
    mut can: B,
    streams: Vec<(SerialPort, BoxedStream)>,
    options: ShellOptions,
    mut stop: oneshot::Receiver<()>,
    mut commands: mpsc::Receiver<BenchCommand>,
    status: watch::Sender<ShellStats>,
) -> Result<(Box<VirtualBench>, ShellStats), ShellError> {
    let (tx, mut rx) = mpsc::channel::<(SerialPort, Vec<u8>)>(64);
    let mut writers: HashMap<SerialPort, WriteHalf<BoxedStream>> = HashMap::new();
    for (port, stream) in streams {
        let (mut read, write) = tokio::io::split(stream);
        writers.insert(port, write);
        let tx = tx.clone();
        tokio::spawn(async move {
            let mut buf = vec![0u8; 1024];
            loop {
                match read.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        if tx.send((port, buf[..n].to_vec())).await.is_err() {
                            break;
                        }
                    }
                }
            }
        });
    }
    drop(tx);
    let mut stats = ShellStats::default();
    let began = tokio::time::Instant::now();
    // Virtual time zero on the clock; moved when a command switches the clock
    // mode, so timed mode always continues from the plant's present time.
    let mut start = tokio::time::Instant::now() - bench.now();
    let mut timed = bench.clock() == ClockMode::Timed;
    let mut next_tick = tokio::time::Instant::now() + options.tick;
    let mut next_status = began + options.status_every;
    // Frames the core returned, not sent yet (they never wait behind the FIFOs).
    let mut direct: VecDeque<bpc_drivers::can::CanFrame> = bench.poll().into();
    loop {
        // Send what is waiting: first what the core returned, then the boards'
        // bounded FIFOs, until the next tick is due (virtual time keeps up with
        // the clock; what the bus cannot carry stays in the FIFOs, which drop).
        let mut queue_full = false;
        while let Some(f) = direct.pop_front().or_else(|| bench.pop_tx()) {
            match can.send(&f).await {
                Ok(()) => stats.frames_out += 1,
                // The interface's transmit queue is full (ENOBUFS on a real
                // can0): the bus is busy, the frame is not lost. It goes first
                // when the shell next sends; meanwhile the FIFOs fill.
                Err(CanError::TxQueueFull { .. }) => {
                    stats.tx_queue_full += 1;
                    direct.push_front(f);
                    queue_full = true;
                    break;
                }
                Err(_) => stats.bus_errors += 1,
            }
            if timed && bench.tx_bounded() {
                // The plant runs on while the bus is busy, as a real board's
                // converter does: its frames meet the FIFO as they are made.
                direct.extend(bench.advance_to(start.elapsed()));
                if tokio::time::Instant::now() >= next_tick {
                    break;
                }
            }
        }
        if tokio::time::Instant::now() >= next_status {
            next_status = (next_status + options.status_every).max(tokio::time::Instant::now());
            status.send_replace(snapshot(&stats, &bench, began));
        }
        let out = tokio::select! {
            biased;
            _ = &mut stop => break,
            // Serial input before CAN frames: a host that keeps the bus busy
            // (SYNCs granting a lockstep bench its samples while the stage
            // moves) must not starve the serial devices. Serial bytes are few.
            Some((port, bytes)) = rx.recv() => {
                stats.serial_bytes_in += bytes.len() as u64;
                let reply = bench.on_serial(port, &bytes);
                if !reply.is_empty()
                    && let Some(w) = writers.get_mut(&port)
                {
                    w.write_all(&reply).await.map_err(|source| ShellError::Serial { port, source })?;
                    w.flush().await.map_err(|source| ShellError::Serial { port, source })?;
                }
                Vec::new()
            }
            frame = can.recv() => match frame {
                Ok(f) => {
                    stats.frames_in += 1;
                    bench.on_can_frame(&f)
                }
                // Bus states a real board rides out: the bus comes back.
                Err(CanError::Down { .. } | CanError::BusOff { .. } | CanError::BusError { .. }) => {
                    stats.bus_errors += 1;
                    Vec::new()
                }
                Err(source) => return Err(ShellError::Can { bus: can.bus_name().to_string(), source }),
            },
            Some(command) = commands.recv() => {
                let out = command(&mut bench);
                let now_timed = bench.clock() == ClockMode::Timed;
                if now_timed && !timed {
                    start = tokio::time::Instant::now() - bench.now();
                    next_tick = tokio::time::Instant::now() + options.tick;
                }
                timed = now_timed;
                out
            }
            // A full transmit queue drains at the bus's pace: try again soon
            // (in lockstep nothing else would wake the shell).
            _ = tokio::time::sleep(TX_QUEUE_RETRY), if queue_full => Vec::new(),
            _ = tokio::time::sleep_until(next_tick), if timed => {
                let now = tokio::time::Instant::now();
                // Ticks missed while busy are not made up one by one: the
                // plant catches up to the clock in one advance.
                next_tick = (next_tick + options.tick).max(now);
                let lag = start.elapsed().saturating_sub(bench.now());
                stats.lag = lag;
                stats.worst_lag = stats.worst_lag.max(lag);
                bench.advance_to(start.elapsed())
            }
        };
        direct.extend(out);
    }
    for f in direct.drain(..) {
        match can.send(&f).await {
            Ok(()) => stats.frames_out += 1,
            Err(_) => stats.bus_errors += 1,
        }
    }
    let stats = snapshot(&stats, &bench, began);
    status.send_replace(stats);
    Ok((Box::new(bench), stats))
}

/// The counters with the bench's transmit counts filled in.
fn snapshot(stats: &ShellStats, bench: &VirtualBench, began: tokio::time::Instant) -> ShellStats {
    ShellStats {
        tx_dropped: bench.tx_stats().map(|t| t.dropped_frames),
        tx_queued: bench.tx_queued(),
        elapsed: began.elapsed(),
        ..*stats
    }
}
