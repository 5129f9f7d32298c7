//! The virtual bench: one plant, every virtual device, one clock.
//!
//! [`VirtualBench`] is the sans-IO core: it owns the [`Plant`] and the virtual
//! devices (`crate::devices`), takes the host's CAN frames and serial bytes, and
//! returns what the devices answer. It calls the devices in the fixed order of
//! the device contract per plant sample, so a run is a pure function of the
//! bench, the seed and the host's inputs.
//!
//! Two clock modes:
//! - **Lockstep** ([`ClockMode::Lockstep`]): the plant advances one sample per
//!   SYNC frame from the host (PROTOCOL.md §2.1) and never on its own. The host
//!   grants time: it reads sample `n`, writes the setpoints for `n`, then sends
//!   SYNC `n + 1`; the core applies every frame in arrival order, so those
//!   setpoints are held over the period that ends in sample `n + 1` (the plant's
//!   lockstep contract). Same seed ⇒ bit-identical streams.
//! - **Timed** ([`ClockMode::Timed`]): the plant follows a clock given to
//!   [`VirtualBench::advance_to`] — the wall clock for realism and latency tests,
//!   or tokio's paused clock in tests (deterministic there too).
//!
//! Truth tap: [`VirtualBench::record_truth`] keeps the plant's true beam at the
//! reference plane ([`PlantSample::beam`]) of every step in a bounded buffer
//! (oldest dropped and counted), for acceptance measurements that must judge
//! the beam itself rather than the in-loop error. Hosts reach it through the
//! shell's `BenchCommand` and collect it with [`VirtualBench::take_truth`].
//!
//! Transmit path: in lockstep every frame a board makes goes out with the call
//! that made it (the host grants time, the bus carries everything). A bench run
//! in real time on a real bus ([`VirtualBench::set_realtime_tx`], `bpc sim serve
//! --realtime`) gives each ADC board a bounded transmit FIFO
//! ([`crate::devices::tx_fifo`], depth `[plant.boards] tx_fifo_frames`) while the
//! clock is timed: the shell drains them with [`VirtualBench::pop_tx`] as fast as
//! the bus takes frames, and a stream the bus cannot carry overflows as on a
//! real board. The DAC board's frames always go straight out: each answers a
//! host frame, so the host's own rate bounds them.
//!
//! `shell` is the thin tokio layer that connects a core to a CAN bus (in-process
//! or SocketCAN) and to byte streams (pseudo-terminals, TCP); `uart` is a
//! device's serial port on a pseudo-terminal, which garbles a host at the
//! wrong baud rate as a real UART does.

pub mod shell;
pub mod uart;

use std::collections::VecDeque;
use std::time::Duration;

use bpc_drivers::can::node::{NodeId, SYNC_ID};
use bpc_drivers::can::{CanFrame, CanId};
use bpc_drivers::shot::{ShotConfig, ShotModel};

use crate::bench::Bench;
use crate::devices::adc::{AdcBoardConfig, BoardConfigError, VirtualAdcBoard};
use crate::devices::dac::{DacBoardConfig, DacConfigError, VirtualDacBoard};
use crate::devices::gcs::{GcsController, GcsControllerConfig};
use crate::devices::shot::ShotController;
use crate::devices::tx_fifo::TxStats;
use crate::plant::stage::StageSpec;
use crate::plant::{NoPlant, Plant, PlantFaults, PlantSample};

/// The host's stage-driver configuration for a bench's stage (axis 1 of the
/// bench's SHOT-702, the bench's pulses per metre and travel), so hosts need
/// not restate the bench; the move deadline allows a full-travel move at the
/// stage's speed twice over.
pub fn stage_driver_config(stage: &StageSpec) -> ShotConfig {
    let (lo, hi) = stage.travel_pulses;
    let full_travel_s = (hi - lo) as f64 / stage.speed_pulses_per_s;
    ShotConfig {
        model: STAGE_CONTROLLER,
        axis: 1,
        pulses_per_m: stage.pulses_per_m,
        travel_m: (
            lo as f64 / stage.pulses_per_m,
            hi as f64 / stage.pulses_per_m,
        ),
        request_timeout: Duration::from_secs(1),
        move_timeout: Duration::from_secs_f64(2.0 * full_travel_s + 1.0),
        poll_interval: Duration::from_millis(10),
        other_axes: Vec::new(),
    }
}

/// The stage controller the virtual bench has (a SHOT-702: 38400 Bd with
/// RTS/CTS on its serial line, `bpc sim serve` serves it so).
pub const STAGE_CONTROLLER: ShotModel = ShotModel::Shot702;

/// How the plant's time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMode {
    /// One plant sample per SYNC frame from the host; nothing moves otherwise.
    Lockstep,
    /// The plant follows the time given to [`VirtualBench::advance_to`].
    Timed,
}

/// Which electronics drive the piezo amplifiers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PiezoDriver {
    /// Our CAN DAC board (the 10 kHz loop path): all four axes.
    Dac,
    /// The PI GCS controllers, one per mirror (the calibration path).
    Gcs,
}

/// A serial device of the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SerialPort {
    /// PI controller of Pzt1.
    Pzt1,
    /// PI controller of Pzt2.
    Pzt2,
    /// Optosigma stage controller under the PSD.
    Stage,
}

impl SerialPort {
    /// Every port.
    pub const ALL: [SerialPort; 3] = [SerialPort::Pzt1, SerialPort::Pzt2, SerialPort::Stage];

    /// File name of the port's pseudo-terminal link in a serial directory.
    pub fn name(self) -> &'static str {
        match self {
            SerialPort::Pzt1 => "pzt1-gcs",
            SerialPort::Pzt2 => "pzt2-gcs",
            SerialPort::Stage => "stage-shot",
        }
    }
}

/// Options of a virtual bench.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchOptions {
    /// Seed of every random process of the plant.
    pub seed: u64,
    /// Clock mode.
    pub clock: ClockMode,
    /// What drives the piezos.
    pub piezo_driver: PiezoDriver,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            seed: 1,
            clock: ClockMode::Lockstep,
            piezo_driver: PiezoDriver::Dac,
        }
    }
}

/// A virtual bench could not be built from a bench file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BenchError {
    /// The bench has no plant model.
    #[error(transparent)]
    NoPlant(#[from] NoPlant),
    /// The plant's rate or converter does not fit the ADC boards.
    #[error(transparent)]
    Board(#[from] BoardConfigError),
    /// The piezo data do not make a valid DAC board.
    #[error(transparent)]
    Dac(#[from] DacConfigError),
}

/// One sample of the truth tap: the true beam at the reference plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Plant sample index ([`PlantSample::index`]; in lockstep, the SYNC that made it).
    pub index: u64,
    /// `[x_m, y_m, theta_y_rad, theta_x_rad]`: m, m, rad, rad (the servo's DOF order).
    pub beam: [f64; 4],
}

/// The bounded truth buffer.
#[derive(Debug, Clone)]
struct TruthTap {
    capacity: usize,
    samples: VecDeque<TruthSample>,
    dropped: u64,
}

/// The sans-IO virtual bench.
pub struct VirtualBench {
    plant: Plant,
    options: BenchOptions,
    nf: VirtualAdcBoard,
    ff: VirtualAdcBoard,
    psd: VirtualAdcBoard,
    dac: VirtualDacBoard,
    gcs: [GcsController; 2],
    stage: ShotController,
    truth: Option<TruthTap>,
    realtime_tx: bool,
    /// The ADC board [`VirtualBench::pop_tx`] asks first (round robin).
    tx_next: usize,
}

impl VirtualBench {
    /// A bench for `bench` (which needs a `[plant]` section).
    pub fn new(bench: &Bench, options: BenchOptions) -> Result<VirtualBench, BenchError> {
        let plant = Plant::new(bench, options.seed)?;
        let cfg = plant.config().clone();
        let board = |node| -> Result<VirtualAdcBoard, BoardConfigError> {
            let mut c = AdcBoardConfig::new(node, cfg.rate_hz)?;
            c.adc = cfg.adc;
            VirtualAdcBoard::new(c, Duration::ZERO)
        };
        let gcs = |x, y| {
            GcsController::new(GcsControllerConfig::for_mirror(x, y, cfg.rate_hz))
                .expect("the bench's piezo data make a valid controller")
        };
        Ok(VirtualBench {
            nf: board(NodeId::NF)?,
            ff: board(NodeId::FF)?,
            psd: board(NodeId::PSD)?,
            dac: VirtualDacBoard::new(DacBoardConfig::for_plant(&cfg), Duration::ZERO)?,
            gcs: [gcs(&cfg.pzt1.x, &cfg.pzt1.y), gcs(&cfg.pzt2.x, &cfg.pzt2.y)],
            stage: ShotController::with_model(STAGE_CONTROLLER, "V1.00"),
            truth: None,
            realtime_tx: false,
            tx_next: 0,
            plant,
            options,
        })
    }

    /// The plant (truth, for tests and reports).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Start recording the true beam of every following step, keeping at most
    /// `capacity` samples (the oldest are dropped and counted in
    /// [`VirtualBench::truth_dropped`]). Restarting clears the buffer and the
    /// count; `capacity` 0 stops recording.
    pub fn record_truth(&mut self, capacity: usize) {
        self.truth = (capacity > 0).then(|| TruthTap {
            capacity,
            samples: VecDeque::with_capacity(capacity.min(1 << 20)),
            dropped: 0,
        });
    }

    /// The recorded samples, oldest first; the buffer is emptied and recording
    /// goes on (the drop count is kept). Empty when not recording.
    pub fn take_truth(&mut self) -> Vec<TruthSample> {
        self.truth
            .as_mut()
            .map(|t| t.samples.drain(..).collect())
            .unwrap_or_default()
    }

    /// Samples dropped from the truth buffer because it was full, since
    /// [`VirtualBench::record_truth`].
    pub fn truth_dropped(&self) -> u64 {
        self.truth.as_ref().map_or(0, |t| t.dropped)
    }

    /// Set faults of the plant itself.
    pub fn set_plant_faults(&mut self, faults: PlantFaults) {
        self.plant.set_faults(faults);
    }

    /// Present virtual time: the time of the last plant sample.
    pub fn now(&self) -> Duration {
        Duration::from_secs_f64(self.plant.index() as f64 * self.plant.dt_s())
    }

    /// The clock mode.
    pub fn clock(&self) -> ClockMode {
        self.options.clock
    }

    /// Change the clock mode at run time (an in-process host that calibrates
    /// with free-running streams on a clock, then closes the loop in lockstep).
    /// The plant's state carries over; in timed mode it follows the clock from
    /// its present time on.
    pub fn set_clock(&mut self, clock: ClockMode) {
        self.options.clock = clock;
        self.apply_tx_bound();
    }

    /// Give the ADC boards their bounded transmit FIFOs (`[plant.boards]
    /// tx_fifo_frames`) while the clock is timed, as a bench running in real
    /// time on a bus that may be slower than its streams needs; `false` (the
    /// default) lets every frame out with the call that made it. In lockstep
    /// the bound is lifted whatever this says.
    pub fn set_realtime_tx(&mut self, on: bool) {
        self.realtime_tx = on;
        self.apply_tx_bound();
    }

    /// Whether the ADC boards' transmit FIFOs are bounded now (then the shell
    /// must drain them with [`VirtualBench::pop_tx`]).
    pub fn tx_bounded(&self) -> bool {
        self.realtime_tx && self.options.clock == ClockMode::Timed
    }

    fn apply_tx_bound(&mut self) {
        let depth = self
            .tx_bounded()
            .then_some(self.plant.config().boards.tx_fifo_frames);
        for b in self.adc_boards_mut() {
            b.set_tx_depth(depth);
        }
    }

    /// The next frame waiting in an ADC board's transmit FIFO, the boards
    /// taking turns (each board's own frames stay in order). `None` when all
    /// are empty — always the case unless [`VirtualBench::tx_bounded`].
    pub fn pop_tx(&mut self) -> Option<CanFrame> {
        for k in 0..3 {
            let i = (self.tx_next + k) % 3;
            let board = match i {
                0 => &mut self.nf,
                1 => &mut self.ff,
                _ => &mut self.psd,
            };
            if let Some(f) = board.pop_tx() {
                self.tx_next = (i + 1) % 3;
                return Some(f);
            }
        }
        None
    }

    /// Frames waiting in the ADC boards' transmit FIFOs.
    pub fn tx_queued(&self) -> usize {
        self.nf.tx_queued() + self.ff.tx_queued() + self.psd.tx_queued()
    }

    /// The transmit counters of the ADC boards `[NF, FF, PSD]`.
    pub fn tx_stats(&self) -> [TxStats; 3] {
        [self.nf.tx_stats(), self.ff.tx_stats(), self.psd.tx_stats()]
    }

    /// The virtual ADC boards `[NF, FF, PSD]`, for fault injection.
    pub fn adc_boards_mut(&mut self) -> [&mut VirtualAdcBoard; 3] {
        [&mut self.nf, &mut self.ff, &mut self.psd]
    }

    /// The virtual DAC board, for fault injection.
    pub fn dac_board_mut(&mut self) -> &mut VirtualDacBoard {
        &mut self.dac
    }

    /// A frame from the host. In lockstep a SYNC also advances the plant one
    /// sample (after every board has seen it). Returns the devices' frames.
    pub fn on_can_frame(&mut self, frame: &CanFrame) -> Vec<CanFrame> {
        let now = self.now();
        let mut out = Vec::new();
        out.extend(self.nf.receive(frame, now));
        out.extend(self.ff.receive(frame, now));
        out.extend(self.psd.receive(frame, now));
        out.extend(self.dac.receive(frame, now));
        if self.options.clock == ClockMode::Lockstep && frame.id() == CanId::Standard(SYNC_ID) {
            out.extend(self.step());
        }
        out
    }

    /// Bytes from the host on a serial port; returns the device's reply bytes.
    pub fn on_serial(&mut self, port: SerialPort, bytes: &[u8]) -> Vec<u8> {
        let now = self.now();
        match port {
            SerialPort::Pzt1 => self.gcs[0].receive(bytes, now),
            SerialPort::Pzt2 => self.gcs[1].receive(bytes, now),
            SerialPort::Stage => self.stage.receive(bytes, now, self.plant.stage_mut()),
        }
    }

    /// Advance the plant by one sample; returns the frames the boards emit.
    pub fn step(&mut self) -> Vec<CanFrame> {
        let dac_v = self.dac.before_sample();
        let g1 = self.gcs[0].before_sample();
        let g2 = self.gcs[1].before_sample();
        let volts = match self.options.piezo_driver {
            PiezoDriver::Dac => dac_v,
            PiezoDriver::Gcs => [g1[0], g1[1], g2[0], g2[1]],
        };
        let sample: PlantSample = *self.plant.step(volts);
        if let Some(tap) = self.truth.as_mut() {
            if tap.samples.len() == tap.capacity {
                tap.samples.pop_front();
                tap.dropped += 1;
            }
            let b = sample.beam;
            tap.samples.push_back(TruthSample {
                index: sample.index,
                beam: [b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad],
            });
        }
        let t = sample.mirror_tilt_rad;
        let applied = self.plant.piezos().applied_volts();
        self.dac.after_sample(t, applied);
        self.gcs[0].after_sample([t[0], t[1]]);
        self.gcs[1].after_sample([t[2], t[3]]);
        let now = self.now();
        let mut out = Vec::new();
        out.extend(self.nf.after_sample(sample.index, sample.nf_v));
        out.extend(self.ff.after_sample(sample.index, sample.ff_v));
        out.extend(self.psd.after_sample(sample.index, sample.psd_v));
        out.extend(self.poll_at(now));
        out
    }

    /// Time-driven frames due now (the boards' boot-up and periodic heartbeats,
    /// watchdog reports). The shell calls it once at start, so the boot-up
    /// heartbeats go out before any host request, as on power-up.
    pub fn poll(&mut self) -> Vec<CanFrame> {
        self.poll_at(self.now())
    }

    /// Time-driven frames (heartbeats, watchdog) due at `now`.
    fn poll_at(&mut self, now: Duration) -> Vec<CanFrame> {
        let mut out = self.nf.poll(now);
        out.extend(self.ff.poll(now));
        out.extend(self.psd.poll(now));
        out.extend(self.dac.poll(now));
        out
    }

    /// Timed mode: step the plant up to `t`. Returns the boards' frames.
    pub fn advance_to(&mut self, t: Duration) -> Vec<CanFrame> {
        let mut out = Vec::new();
        let dt = self.plant.dt_s();
        while (self.plant.index() + 1) as f64 * dt <= t.as_secs_f64() + 1e-12 {
            out.extend(self.step());
        }
        out
    }
}

/// The counts free-running ADC boards at the plant rate and gain 0 send for
/// board indices `0..samples` of a bench made with `bench` and `seed`, as long
/// as nothing moves the mirrors (the DAC at its power-on outputs), per index
/// `[NF, FF, PSD]`: board index `i` is plant sample `i + 1`, whether or not a
/// board streams. A host checks a served bench's stream with it (every sample
/// that arrives is the plant's, in its place) without the shell, the bus or
/// the boards' transmit path.
pub fn free_running_counts(
    bench: &Bench,
    seed: u64,
    samples: usize,
) -> Result<Vec<[[i32; 4]; 3]>, BenchError> {
    let mut vb = VirtualBench::new(
        bench,
        BenchOptions {
            seed,
            clock: ClockMode::Timed,
            piezo_driver: PiezoDriver::Dac,
        },
    )?;
    let adc = vb.plant.config().adc;
    let counts =
        move |v: [f64; 4]| v.map(|x| adc.convert(x, 1.0).0.max(-bpc_drivers::can::node::I24_MAX));
    Ok((0..samples)
        .map(|_| {
            vb.step();
            let s = vb
                .plant
                .last()
                .expect("a plant that stepped has a last sample");
            [counts(s.nf_v), counts(s.ff_v), counts(s.psd_v)]
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sync_steps_the_plant_only_once_the_clock_is_switched_to_lockstep() {
        let timed = BenchOptions {
            clock: ClockMode::Timed,
            ..BenchOptions::default()
        };
        let mut bench = VirtualBench::new(&Bench::virgo_lab(), timed).unwrap();
        let sync = |n| bpc_drivers::can::node::Sync { sample_index: n }.encode();
        bench.on_can_frame(&sync(1));
        assert_eq!(
            bench.plant().index(),
            0,
            "a timed bench follows its clock, not SYNC"
        );
        bench.set_clock(ClockMode::Lockstep);
        assert_eq!(bench.clock(), ClockMode::Lockstep);
        bench.on_can_frame(&sync(1));
        bench.on_can_frame(&sync(2));
        assert_eq!(bench.plant().index(), 2);
        // Back to timed: the plant carries on from where it is.
        bench.set_clock(ClockMode::Timed);
        bench.on_can_frame(&sync(3));
        bench.advance_to(Duration::from_secs_f64(5.0 * bench.plant().dt_s()));
        assert_eq!(bench.plant().index(), 5);
    }

    #[test]
    fn the_truth_tap_holds_the_plants_beam_of_every_step_and_drops_the_oldest() {
        let mut bench = VirtualBench::new(&Bench::virgo_lab(), BenchOptions::default()).unwrap();
        bench.step();
        assert!(bench.take_truth().is_empty(), "not recording yet");
        bench.record_truth(5);
        let mut want = Vec::new();
        for _ in 0..8 {
            bench.step();
            let s = bench.plant().last().unwrap();
            let b = s.beam;
            want.push(TruthSample {
                index: s.index,
                beam: [b.x_m, b.y_m, b.theta_y_rad, b.theta_x_rad],
            });
        }
        // Capacity 5: the three oldest went, and were counted.
        assert_eq!(bench.truth_dropped(), 3);
        let got = bench.take_truth();
        assert_eq!(got, want[3..]);
        assert_eq!(got.first().unwrap().index, 5);
        // Recording goes on after a take; the drop count is kept.
        bench.step();
        let last = bench.take_truth();
        assert_eq!(last.len(), 1);
        assert_eq!(last[0].index, bench.plant().index());
        assert_eq!(bench.truth_dropped(), 3);
        // A lockstep SYNC steps the plant and is tapped too.
        let sync = CanFrame::classic(CanId::Standard(SYNC_ID), &[]).unwrap();
        bench.on_can_frame(&sync);
        assert_eq!(bench.take_truth()[0].index, bench.plant().index());
        bench.record_truth(0);
        bench.step();
        assert!(bench.take_truth().is_empty());
        assert_eq!(bench.truth_dropped(), 0);
    }
}
