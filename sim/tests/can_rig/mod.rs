//! A small test shell around the virtual CAN boards: one plant, the NF, FF and
//! PSD ADC boards and the DAC board, behind one socket on an in-process bus.
//!
//! A pump task moves frames between that socket and the boards and steps the
//! plant, all in paused tokio time:
//! - *free-running*: plant sample `n` is produced at virtual time `n / rate`
//!   (batched per timer tick; before each sample the boards are polled at its
//!   time, so heartbeats and the DAC watchdog act at the right sample);
//! - *lockstep*: the plant steps once per SYNC seen on the bus, after the
//!   boards got the SYNC (the virtual bench's order).
//!
//! Tests lock [`Rig::boards`] to inject faults or read the plant's truth.

#![allow(dead_code)]

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::node::SYNC_ID;
use bpc_drivers::can::{CanBus, CanFrame, CanId, LoopbackBus, LoopbackSocket, OpenOptions};
use bpc_sim::bench::Bench;
use bpc_sim::devices::adc::{AdcBoardConfig, VirtualAdcBoard};
use bpc_sim::devices::dac::{DacBoardConfig, VirtualDacBoard};
use bpc_sim::plant::{Plant, PlantSample};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// Everything on the device side.
pub struct Boards {
    pub plant: Plant,
    pub nf: VirtualAdcBoard,
    pub ff: VirtualAdcBoard,
    pub psd: VirtualAdcBoard,
    pub dac: VirtualDacBoard,
    pub lockstep: bool,
    /// Every plant sample, `history[n - 1]` = sample `n`.
    pub history: Vec<PlantSample>,
    /// The DAC outputs held over each period, `dac_out[n - 1]` for sample `n`.
    pub dac_out: Vec<[f64; 4]>,
    /// The DAC state during each period.
    pub dac_state: Vec<u8>,
    ns_per_sample: u64,
    now: Duration,
}

impl Boards {
    fn new(bench: &Bench, seed: u64) -> Boards {
        let plant = Plant::new(bench, seed).unwrap();
        let rate = plant.config().rate_hz;
        let adc = |node| {
            VirtualAdcBoard::new(AdcBoardConfig::new(node, rate).unwrap(), Duration::ZERO).unwrap()
        };
        Boards {
            nf: adc(NodeId::NF),
            ff: adc(NodeId::FF),
            psd: adc(NodeId::PSD),
            dac: VirtualDacBoard::new(DacBoardConfig::for_plant(plant.config()), Duration::ZERO)
                .unwrap(),
            ns_per_sample: (1e9 / rate) as u64,
            plant,
            lockstep: false,
            history: Vec::new(),
            dac_out: Vec::new(),
            dac_state: Vec::new(),
            now: Duration::ZERO,
        }
    }

    /// The present virtual time of the boards.
    pub fn now(&self) -> Duration {
        self.now
    }

    /// The plant sample with index `n`.
    pub fn sample(&self, n: u64) -> &PlantSample {
        &self.history[(n - 1) as usize]
    }

    fn receive(&mut self, frame: &CanFrame, now: Duration) -> Vec<CanFrame> {
        self.now = now;
        let mut out = self.nf.receive(frame, now);
        out.extend(self.ff.receive(frame, now));
        out.extend(self.psd.receive(frame, now));
        out.extend(self.dac.receive(frame, now));
        if self.lockstep && frame.id() == CanId::Standard(SYNC_ID) {
            out.extend(self.step());
        }
        out
    }

    fn poll(&mut self, now: Duration) -> Vec<CanFrame> {
        self.now = now;
        let mut out = self.nf.poll(now);
        out.extend(self.ff.poll(now));
        out.extend(self.psd.poll(now));
        out.extend(self.dac.poll(now));
        out
    }

    /// One plant sample in the virtual bench's order.
    pub fn step(&mut self) -> Vec<CanFrame> {
        let volts = self.dac.before_sample();
        self.dac_out.push(volts);
        self.dac_state.push(self.dac.state());
        let s = *self.plant.step(volts);
        let applied = self.plant.piezos().applied_volts();
        self.dac.after_sample(s.mirror_tilt_rad, applied);
        let mut out = self.nf.after_sample(s.index, s.nf_v);
        out.extend(self.ff.after_sample(s.index, s.ff_v));
        out.extend(self.psd.after_sample(s.index, s.psd_v));
        self.history.push(s);
        out
    }

    fn next_sample_time(&self) -> Duration {
        Duration::from_nanos((self.plant.index() + 1) * self.ns_per_sample)
    }

    /// Poll and step everything due up to `now`.
    fn advance(&mut self, now: Duration) -> Vec<CanFrame> {
        let mut out = Vec::new();
        while !self.lockstep && self.next_sample_time() <= now {
            let t = self.next_sample_time();
            out.extend(self.poll(t));
            out.extend(self.step());
        }
        out.extend(self.poll(now));
        out
    }

    fn next_deadline(&self) -> Duration {
        let mut t = [
            self.nf.next_deadline(),
            self.ff.next_deadline(),
            self.psd.next_deadline(),
            self.dac.next_deadline(),
        ]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(Duration::MAX);
        if !self.lockstep {
            t = t.min(self.next_sample_time());
        }
        t
    }
}

/// The rig: bus, boards and the pump task.
pub struct Rig {
    pub bus: LoopbackBus,
    boards: Arc<Mutex<Boards>>,
    pump: JoinHandle<()>,
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.pump.abort();
    }
}

impl Rig {
    /// A rig on a fresh bus named `name`, on the paper's bench, whose boards
    /// have booted 1 ms (virtual) before it returns: drivers connect to boards
    /// that are already up, as on the bench, and see their first periodic
    /// heartbeat at 100 ms.
    pub async fn new(name: &str, seed: u64, lockstep: bool) -> Rig {
        Rig::with_bench(name, &Bench::virgo_lab(), seed, lockstep).await
    }

    /// A rig on a given bench (see [`Rig::new`]).
    pub async fn with_bench(name: &str, bench: &Bench, seed: u64, lockstep: bool) -> Rig {
        let rig = Rig::spawn(name, bench, seed, lockstep);
        pass_virtual_time(Duration::from_millis(1)).await;
        rig
    }

    /// A rig whose boards boot at the first `await` (drivers opened before it
    /// see the boot-up heartbeats).
    pub fn spawn(name: &str, bench: &Bench, seed: u64, lockstep: bool) -> Rig {
        let bus = LoopbackBus::named(name);
        let sock = bus.open(&OpenOptions::fd());
        let mut b = Boards::new(bench, seed);
        b.lockstep = lockstep;
        let boards = Arc::new(Mutex::new(b));
        let pump = tokio::spawn(pump(boards.clone(), sock, Instant::now()));
        Rig { bus, boards, pump }
    }

    /// A host socket (FD) on the rig's bus.
    pub fn socket(&self) -> LoopbackSocket {
        self.bus.open(&OpenOptions::fd())
    }

    /// Lock the device side.
    pub fn boards(&self) -> MutexGuard<'_, Boards> {
        self.boards.lock().unwrap()
    }
}

async fn pump(boards: Arc<Mutex<Boards>>, mut sock: LoopbackSocket, t0: Instant) {
    loop {
        let deadline = boards.lock().unwrap().next_deadline();
        let wake = t0
            .checked_add(deadline)
            .unwrap_or(t0 + Duration::from_secs(86_400));
        let out = tokio::select! {
            r = sock.recv() => match r {
                Ok(f) => {
                    let now = Instant::now() - t0;
                    let mut b = boards.lock().unwrap();
                    let mut out = b.advance(now);
                    out.extend(b.receive(&f, now));
                    out
                }
                Err(_) => Vec::new(), // bus down / bus-off: reported once, carry on
            },
            _ = tokio::time::sleep_until(wake) => {
                boards.lock().unwrap().advance(Instant::now() - t0)
            }
        };
        for f in &out {
            // While the bus is down or bus-off the boards' frames are lost.
            let _ = sock.send_now(f);
        }
    }
}

/// Let `d` of virtual time pass: the tests run on tokio's paused clock, so this
/// advances it (the rig's clock task steps the plant meanwhile) and waits for
/// nothing real. It is how a test injects time, never a wait for an event.
pub async fn pass_virtual_time(d: Duration) {
    tokio::time::sleep(d).await;
}
