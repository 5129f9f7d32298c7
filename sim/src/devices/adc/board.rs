//! The board's state machine: commands, sampling, framing, heartbeats and
//! faults. See the module docs of [`super`] for the clock and index rules.

use std::time::Duration;

use bpc_drivers::adc::codec::{
    self, AdcMessage, AdcMode, Configure, DecimatedPart, MAX_GAIN, MAX_RATE_HZ,
    MAX_SAMPLES_PER_FRAME, Part, SetMode, StreamFrame, cmd, flags, state,
};
use bpc_drivers::can::node::{
    DeviceErrorCode, Emergency, Heartbeat, I24_MAX, NodeId, PRODUCT_ADC, REQUEST_BASE, Request,
    Response, STREAM_BASE, emcy,
};
use bpc_drivers::can::{CanFrame, CanId};

use crate::devices::can_link::{FrameFaults, HeartbeatClock, InjectedCounts, Injector};
use crate::devices::tx_fifo::{TxFifo, TxStats};
use crate::plant::readout::Adc;

/// The shortest time between two EMCY OVERFLOW of a board, s (of its sample
/// clock): the heartbeat period.
pub const OVERFLOW_EMCY_EVERY_S: f64 = 0.1;

/// Faults of an ADC board that can be set at construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AdcFaults {
    /// Wire faults on the stream frames (FD stream and decimated parts).
    pub frames: FrameFaults,
    /// Every `skip_every`-th sample tick the index jumps by `skip_samples`
    /// (samples never sent); `0` disables.
    pub skip_every: u32,
    /// Indices skipped per jump.
    pub skip_samples: u32,
}

/// A board configuration that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardConfigError {
    /// The plant rate is not an integer number of hertz in the board's range.
    #[error(
        "plant rate {0} Hz is not an integer in 1..=100000 Hz: the virtual ADC board derives its sample clock from it"
    )]
    PlantRate(f64),
    /// The converter model is not the protocol's 24-bit ±10 V one.
    #[error(
        "ADC model {bits} bits, ±{full_scale_v} V differs from the board's 24 bits, ±10 V (PROTOCOL.md §3.2): the host would decode wrong volts"
    )]
    Converter {
        /// Bits of the model given.
        bits: u32,
        /// Full scale of the model given, V.
        full_scale_v: f64,
    },
}

/// Construction parameters of a virtual ADC board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdcBoardConfig {
    /// Node id (NF `0x10`, FF `0x11`, PSD `0x12`).
    pub node: NodeId,
    /// Serial number (IDENTIFY page 1).
    pub serial: u32,
    /// Hardware revision (IDENTIFY page 0).
    pub hw_rev: u8,
    /// Firmware version (IDENTIFY page 0).
    pub firmware: (u8, u8, u8),
    /// Rate of the plant the board is fed from, Hz.
    pub plant_rate_hz: u32,
    /// Converter model (must be 24 bits, ±10 V at unity gain).
    pub adc: Adc,
    /// Faults active from the start.
    pub faults: AdcFaults,
}

impl AdcBoardConfig {
    /// A fault-free board on `node` fed from a plant at `plant_rate_hz`.
    pub fn new(node: NodeId, plant_rate_hz: f64) -> Result<AdcBoardConfig, BoardConfigError> {
        let ok = plant_rate_hz.is_finite()
            && plant_rate_hz.fract() == 0.0
            && (1.0..=f64::from(MAX_RATE_HZ)).contains(&plant_rate_hz);
        if !ok {
            return Err(BoardConfigError::PlantRate(plant_rate_hz));
        }
        Ok(AdcBoardConfig {
            node,
            serial: 0x00AD_C000 | u32::from(node.get()),
            hw_rev: 1,
            firmware: (1, 0, 0),
            plant_rate_hz: plant_rate_hz as u32,
            adc: Adc {
                bits: 24,
                full_scale_v: codec::FULL_SCALE_V,
            },
            faults: AdcFaults::default(),
        })
    }
}

/// Settings a reset restores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Settings {
    rate_hz: u32,
    gain: u8,
    samples_per_frame: u8,
    mode: AdcMode,
}

/// An FD frame being filled.
#[derive(Debug, Clone, Default)]
struct Pending {
    first_index: u64,
    samples: Vec<[i32; 4]>,
    flags: u16,
}

/// A decimation window being averaged.
#[derive(Debug, Clone, Copy)]
struct Window {
    first_index: u64,
    n: u32,
    sum: [i64; 4],
}

/// A virtual quadrant ADC board.
#[derive(Debug, Clone)]
pub struct VirtualAdcBoard {
    config: AdcBoardConfig,
    settings: Settings,
    state: u8,
    next_index: u64,
    ticks: u64,
    seq: u8,
    pending: Pending,
    window: Option<Window>,
    grant: Option<u64>,
    last_sync: Option<u64>,
    sticky: u16,
    last_clip: u16,
    overflow_count: u32,
    overflow_pending: u32,
    /// Samples dropped (injected or FIFO full) not yet reported by EMCY OVERFLOW.
    overflow_unreported: u32,
    /// Samples were dropped since the last frame sent: the next one says so.
    overflow_flag_next: bool,
    /// Board index at the last EMCY OVERFLOW (they are rate limited).
    overflow_emcy_at: Option<u64>,
    skip_pending: u64,
    heartbeat: HeartbeatClock,
    link: Injector,
    tx: TxFifo,
    /// What the link made of one frame, on its way into `tx` (kept to reuse its allocation).
    staged: Vec<CanFrame>,
    rx_malformed: u64,
}

impl VirtualAdcBoard {
    /// A board that boots at virtual time `now` (its boot-up heartbeat is due then).
    pub fn new(config: AdcBoardConfig, now: Duration) -> Result<VirtualAdcBoard, BoardConfigError> {
        let a = config.adc;
        if a.bits != 24 || a.full_scale_v != codec::FULL_SCALE_V {
            return Err(BoardConfigError::Converter {
                bits: a.bits,
                full_scale_v: a.full_scale_v,
            });
        }
        Ok(Self::powered_on(config, now))
    }

    /// The board as it comes out of a power cycle at `now`, with no fault
    /// pending and nothing counted.
    fn powered_on(config: AdcBoardConfig, now: Duration) -> VirtualAdcBoard {
        VirtualAdcBoard {
            config,
            settings: Self::defaults(&config),
            state: state::STOPPED,
            next_index: 0,
            ticks: 0,
            seq: 0,
            pending: Pending::default(),
            window: None,
            grant: None,
            last_sync: None,
            sticky: 0,
            last_clip: 0,
            overflow_count: 0,
            overflow_pending: 0,
            overflow_unreported: 0,
            overflow_flag_next: false,
            overflow_emcy_at: None,
            skip_pending: 0,
            heartbeat: HeartbeatClock::boot(now),
            link: Injector::new(config.faults.frames),
            tx: TxFifo::unbounded(),
            staged: Vec::new(),
            rx_malformed: 0,
        }
    }

    fn defaults(config: &AdcBoardConfig) -> Settings {
        Settings {
            rate_hz: config.plant_rate_hz,
            gain: 0,
            samples_per_frame: 1,
            mode: AdcMode::FreeRunning,
        }
    }

    /// Reset the board as a power cycle would: defaults, stopped, sample index
    /// back to 0, boot-up heartbeat due at `now`. Injected faults stay.
    pub fn reset(&mut self, now: Duration) {
        let fresh = Self::powered_on(self.config, now);
        let old = std::mem::replace(self, fresh);
        // What a power cycle does not clear: the injected faults still pending
        // and the link's fault injector with its counts, and what the board
        // has counted of malformed host frames. The transmit FIFO keeps its
        // depth (hardware) and counters; what it held is lost.
        self.overflow_pending = old.overflow_pending;
        self.skip_pending = old.skip_pending;
        self.link = old.link;
        self.rx_malformed = old.rx_malformed;
        self.tx = old.tx;
        self.tx.clear();
    }

    /// Node id.
    pub fn node(&self) -> NodeId {
        self.config.node
    }

    /// Board state (PROTOCOL.md §3.1).
    pub fn state(&self) -> u8 {
        self.state
    }

    /// Index of the next sample the board will take.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// The gain code in use.
    pub fn gain(&self) -> u8 {
        self.settings.gain
    }

    /// The mode in use.
    pub fn mode(&self) -> AdcMode {
        self.settings.mode
    }

    /// Host frames addressed to the board that it dropped as malformed.
    pub fn rx_malformed(&self) -> u64 {
        self.rx_malformed
    }

    /// What the fault injection did so far.
    pub fn injected(&self) -> InjectedCounts {
        self.link.counts()
    }

    /// Replace the faults (run time).
    pub fn set_faults(&mut self, faults: AdcFaults) {
        self.config.faults = faults;
        self.link.set_plan(faults.frames);
    }

    /// Lose the next `n` stream frames on the wire.
    pub fn drop_next_frames(&mut self, n: u32) {
        self.link.drop_next(n);
    }

    /// Deliver each of the next `n` stream frames twice.
    pub fn duplicate_next_frames(&mut self, n: u32) {
        self.link.duplicate_next(n);
    }

    /// Follow each of the next `n` stream frames with a garbage frame.
    pub fn garbage_next_frames(&mut self, n: u32) {
        self.link.garbage_next(n);
    }

    /// Jump the sample index by `n` at the next tick (free-running and
    /// decimated modes; in sync mode the host's SYNC sets the index).
    pub fn skip_samples(&mut self, n: u64) {
        self.skip_pending = self.skip_pending.saturating_add(n);
    }

    /// Drop the next `n` samples from the transmit queue, as an overloaded bus
    /// would: reported with the OVERFLOW flag, EMCY OVERFLOW and STATUS.
    pub fn overflow_next(&mut self, n: u32) {
        self.overflow_pending = self.overflow_pending.saturating_add(n);
    }

    /// Stop (or resume) answering anything.
    pub fn set_silent(&mut self, silent: bool) {
        self.link.set_silent(silent);
    }

    /// Enter FAULT (EMCY HARDWARE_FAULT, streaming stops); only `reset` leaves it.
    pub fn inject_hardware_fault(&mut self, code: u32) -> Vec<CanFrame> {
        self.state = state::FAULT;
        self.pending = Pending::default();
        self.window = None;
        self.emcy(emcy::HARDWARE_FAULT, code);
        self.take_out()
    }

    /// Status flags (PROTOCOL.md §3.3) as STATUS, heartbeat and EMCY report them.
    pub fn flags(&self) -> u16 {
        let mut f = self.sticky | self.last_clip;
        match self.settings.mode {
            AdcMode::FreeRunning => {}
            AdcMode::SyncTriggered => f |= flags::SYNC_MODE,
            AdcMode::Decimated { .. } => f |= flags::DECIMATED_MODE,
        }
        match self.state {
            state::STREAMING => f |= flags::STREAMING,
            state::FAULT => f |= flags::FAULT,
            _ => {}
        }
        f
    }

    fn streaming(&self) -> bool {
        self.state == state::STREAMING
    }

    fn emcy(&mut self, code: u16, info: u32) {
        let e = Emergency {
            code,
            flags: self.flags(),
            info,
        };
        self.send_control(e.encode(self.config.node));
    }

    /// A response, heartbeat or EMCY, through the link into the FIFO (never dropped).
    fn send_control(&mut self, frame: CanFrame) {
        self.link.control(frame, &mut self.staged);
        for f in self.staged.drain(..) {
            self.tx.push_control(f);
        }
    }

    /// A data frame the FIFO has room for, through the link (wire faults) into the FIFO.
    fn send_data(&mut self, frame: CanFrame, garbage: Option<CanFrame>) {
        self.link.data(frame, garbage, &mut self.staged);
        for f in self.staged.drain(..) {
            self.tx.push_data(f);
        }
    }

    /// What an unbounded FIFO passes on now (a bounded one waits for [`Self::pop_tx`]).
    fn take_out(&mut self) -> Vec<CanFrame> {
        let mut out = Vec::new();
        self.tx.pass_through(&mut out);
        out
    }

    /// `n_frames` data frames holding `n_samples` samples do not fit the
    /// FIFO: they are dropped and counted, to be reported (OVERFLOW flag on
    /// the next frame, EMCY OVERFLOW, STATUS) once a frame fits again.
    fn drop_for_overflow(&mut self, n_frames: usize, n_samples: u32) {
        for _ in 0..n_frames {
            self.tx.count_dropped();
        }
        self.overflow_unreported = self.overflow_unreported.saturating_add(n_samples);
        self.overflow_count = self.overflow_count.saturating_add(n_samples);
        self.overflow_flag_next = true;
        self.sticky |= flags::OVERFLOW;
    }

    /// Whether an EMCY OVERFLOW goes before the next data frame: samples
    /// were dropped since the last one, and the last one is at least
    /// [`OVERFLOW_EMCY_EVERY_S`] of board samples old (a bus that stays
    /// overloaded is not flooded with reports; each carries the count since
    /// the previous one, and STATUS the total).
    fn overflow_emcy_due(&self) -> bool {
        let every = (f64::from(self.settings.rate_hz) * OVERFLOW_EMCY_EVERY_S).max(1.0) as u64;
        self.overflow_unreported > 0
            && self
                .overflow_emcy_at
                .is_none_or(|at| self.next_index.saturating_sub(at) >= every)
    }

    /// Room in the FIFO for `n` data frames, and for the EMCY OVERFLOW that
    /// goes before them if one is due.
    fn room_for_data(&self, n: usize) -> bool {
        self.tx.room_for(n + usize::from(self.overflow_emcy_due()))
    }

    /// Before a data frame: the EMCY OVERFLOW if due; `true` if the frame
    /// must carry the OVERFLOW flag (samples dropped since the last frame).
    fn report_overflow(&mut self) -> bool {
        if self.overflow_emcy_due() {
            let n = std::mem::take(&mut self.overflow_unreported);
            self.overflow_emcy_at = Some(self.next_index);
            self.emcy(emcy::OVERFLOW, n);
        }
        std::mem::take(&mut self.overflow_flag_next)
    }

    /// Bound the board's transmit FIFO to `depth` frames, or lift the bound
    /// (`None`, the default): see [`crate::devices::tx_fifo`].
    pub fn set_tx_depth(&mut self, depth: Option<usize>) {
        self.tx.set_depth(depth);
    }

    /// The next frame from a bounded transmit FIFO for the bus.
    pub fn pop_tx(&mut self) -> Option<CanFrame> {
        self.tx.pop()
    }

    /// Frames waiting in the transmit FIFO.
    pub fn tx_queued(&self) -> usize {
        self.tx.len()
    }

    /// The transmit FIFO's counters (frames sent, dropped for a full FIFO).
    pub fn tx_stats(&self) -> TxStats {
        self.tx.stats()
    }

    /// Hand the board a frame from the bus; returns its replies.
    pub fn receive(&mut self, frame: &CanFrame, _now: Duration) -> Vec<CanFrame> {
        let node = self.config.node;
        let is_mine = frame.id() == node.cob_id(REQUEST_BASE);
        let is_sync = frame.id() == CanId::Standard(bpc_drivers::can::node::SYNC_ID);
        if !(is_mine || is_sync) || !self.link.accepts_rx() {
            return Vec::new();
        }
        match codec::decode(frame) {
            Ok(AdcMessage::Request(n, req)) if n == node => {
                let outcome = self.command(&req);
                let resp = Response {
                    command: req.command,
                    token: req.token,
                    outcome,
                };
                self.send_control(resp.encode(node));
            }
            Ok(AdcMessage::Sync(s)) => self.on_sync(s.sample_index),
            Ok(_) => {}
            Err(_) => self.rx_malformed += 1,
        }
        self.take_out()
    }

    fn command(&mut self, req: &Request) -> Result<[u8; 6], DeviceErrorCode> {
        use DeviceErrorCode::{BadArgument, UnknownCommand, WrongState};
        let a = &req.args;
        let fault = self.state == state::FAULT;
        match req.command {
            cmd::IDENTIFY => match a[0] {
                0 => {
                    let (ma, mi, pa) = self.config.firmware;
                    Ok([PRODUCT_ADC, self.config.hw_rev, ma, mi, pa, 0])
                }
                1 => {
                    let s = self.config.serial.to_le_bytes();
                    Ok([s[0], s[1], s[2], s[3], 0, 0])
                }
                _ => Err(BadArgument),
            },
            cmd::STATUS => {
                let f = self.flags().to_le_bytes();
                let o = self.overflow_count.to_le_bytes();
                Ok([f[0], f[1], o[0], o[1], o[2], o[3]])
            }
            cmd::CONFIGURE | cmd::SET_MODE | cmd::START | cmd::STOP if fault => Err(WrongState),
            cmd::CONFIGURE => {
                if self.streaming() {
                    return Err(WrongState);
                }
                let c = Configure::from_args(a);
                let rate_ok = (1..=MAX_RATE_HZ).contains(&c.rate_hz)
                    && self.config.plant_rate_hz.is_multiple_of(c.rate_hz);
                let spf_ok =
                    (1..=MAX_SAMPLES_PER_FRAME).contains(&usize::from(c.samples_per_frame));
                if !rate_ok || c.gain > MAX_GAIN || !spf_ok {
                    return Err(BadArgument);
                }
                self.settings.rate_hz = c.rate_hz;
                self.settings.gain = c.gain;
                self.settings.samples_per_frame = c.samples_per_frame;
                Ok([0; 6])
            }
            cmd::SET_MODE => {
                if self.streaming() {
                    return Err(WrongState);
                }
                let SetMode(mode) = SetMode::from_args(a).map_err(|_| BadArgument)?;
                self.settings.mode = mode;
                Ok([0; 6])
            }
            cmd::START => {
                self.state = state::STREAMING;
                self.seq = 0;
                self.sticky = 0;
                self.overflow_count = 0;
                self.overflow_unreported = 0;
                self.overflow_flag_next = false;
                self.overflow_emcy_at = None;
                self.pending = Pending::default();
                self.window = None;
                self.grant = None;
                self.last_sync = None;
                Ok([0; 6])
            }
            cmd::STOP => {
                self.state = state::STOPPED;
                self.pending = Pending::default();
                self.window = None;
                self.grant = None;
                Ok([0; 6])
            }
            _ => Err(UnknownCommand),
        }
    }

    fn on_sync(&mut self, index: u64) {
        if !self.streaming() || self.settings.mode != AdcMode::SyncTriggered {
            return;
        }
        let expected = self.last_sync.map(|l| l + 1);
        if self.grant.is_some() {
            // Busy: the previous grant was not sampled yet.
            self.sticky |= flags::SYNC_MISSED;
            self.pending.flags |= flags::SYNC_MISSED;
            self.emcy(emcy::SYNC_MISSED, index as u32);
            return;
        }
        if let Some(e) = expected
            && index != e
        {
            self.sticky |= flags::SYNC_MISSED;
            self.emcy(emcy::SYNC_MISSED, e as u32);
            self.flush();
            self.pending.flags |= flags::SYNC_MISSED;
        }
        self.grant = Some(index);
    }

    /// Frames due at virtual time `now` (heartbeats).
    pub fn poll(&mut self, now: Duration) -> Vec<CanFrame> {
        if let Some(boot) = self.heartbeat.take_due(now) {
            let hb = Heartbeat {
                state: if boot { state::BOOT_UP } else { self.state },
                flags_lo: self.flags() as u8,
                sample_index: self.next_index,
            };
            self.send_control(hb.encode(self.config.node));
        }
        self.take_out()
    }

    /// When `poll` next has something to do.
    pub fn next_deadline(&self) -> Option<Duration> {
        Some(self.heartbeat.next_due())
    }

    /// The plant produced sample `index` with channel volts `volts`; returns
    /// the stream frames (and EMCY) the board sends because of it.
    pub fn after_sample(&mut self, index: u64, volts: [f64; 4]) -> Vec<CanFrame> {
        if self.state == state::FAULT {
            return Vec::new();
        }
        let board_index = match self.settings.mode {
            AdcMode::SyncTriggered => match self.grant.take() {
                Some(k) => {
                    self.last_sync = Some(k);
                    self.next_index = k.saturating_add(1);
                    k
                }
                None => return Vec::new(),
            },
            AdcMode::FreeRunning | AdcMode::Decimated { .. } => {
                let ratio = u64::from(self.config.plant_rate_hz / self.settings.rate_hz.max(1));
                if !index.is_multiple_of(ratio.max(1)) {
                    return Vec::new();
                }
                self.ticks += 1;
                let f = self.config.faults;
                if f.skip_every != 0 && self.ticks.is_multiple_of(u64::from(f.skip_every)) {
                    self.skip_pending += u64::from(f.skip_samples);
                }
                let i = self.next_index + std::mem::take(&mut self.skip_pending);
                self.next_index = i + 1;
                i
            }
        };
        if !self.streaming() {
            return self.take_out();
        }
        if self.overflow_pending > 0 {
            // An injected overflow: what was framed before the loss goes out
            // first, so the OVERFLOW flag lands on the first frame after it.
            if !self.pending.samples.is_empty() {
                self.flush();
            }
            self.overflow_pending -= 1;
            self.drop_for_overflow(0, 1);
            return self.take_out();
        }
        let (counts, clip) = self.convert(volts);
        match self.settings.mode {
            AdcMode::Decimated { decimation } => self.decimate(board_index, counts, decimation),
            _ => self.queue(board_index, counts, clip),
        }
        self.take_out()
    }

    /// Counts and clip bits of one sample; EMCY when a channel starts clipping.
    fn convert(&mut self, volts: [f64; 4]) -> ([i32; 4], u16) {
        let gain = f64::from(1u32 << self.settings.gain);
        let mut clip = 0u16;
        let counts = std::array::from_fn(|c| {
            let (v, clipped) = self.config.adc.convert(volts[c], gain);
            if clipped || v.abs() >= I24_MAX {
                clip |= flags::CLIP0 << c;
            }
            v.max(-I24_MAX)
        });
        let was = self.last_clip;
        self.last_clip = clip;
        if clip & !was != 0 {
            self.emcy(emcy::CLIPPING, u32::from(clip));
        } else if clip == 0 && was != 0 {
            self.emcy(emcy::ERROR_RESET, 0);
        }
        (counts, clip)
    }

    fn queue(&mut self, index: u64, counts: [i32; 4], clip: u16) {
        let contiguous = self.pending.first_index + self.pending.samples.len() as u64 == index;
        if !self.pending.samples.is_empty() && !contiguous {
            // The index jumped: what is held goes out as it is.
            self.flush();
        }
        if self.pending.samples.is_empty() {
            self.pending.first_index = index;
        }
        self.pending.flags |= clip;
        self.pending.samples.push(counts);
        if self.pending.samples.len() >= usize::from(self.settings.samples_per_frame) {
            self.flush();
        }
    }

    /// Send the held samples (if any) as one FD frame, or drop them if the
    /// transmit FIFO has no room.
    fn flush(&mut self) {
        let mut p = std::mem::take(&mut self.pending);
        if p.samples.is_empty() {
            self.pending.flags = p.flags; // keep OVERFLOW/SYNC_MISSED for the next frame
            return;
        }
        if !self.room_for_data(1) {
            self.drop_for_overflow(1, p.samples.len() as u32);
            self.pending.flags = p.flags & flags::SYNC_MISSED; // for the next frame
            return;
        }
        if self.report_overflow() {
            p.flags |= flags::OVERFLOW;
        }
        let flags =
            p.flags | (self.flags() & !(flags::CLIP_MASK | flags::OVERFLOW | flags::SYNC_MISSED));
        let Some(f) = StreamFrame::new(self.seq, flags, p.first_index, &p.samples) else {
            return; // 1..=4 samples by construction
        };
        self.seq = self.seq.wrapping_add(1);
        let frame = f.encode(self.config.node);
        // Garbage on the stream id: count = 1 needs 22 bytes; 12 is a valid FD
        // length but too short.
        let mut d = [0u8; 12];
        d[1] = 1;
        let garbage = CanFrame::fd(self.config.node.cob_id(STREAM_BASE), &d, true).ok();
        self.send_data(frame, garbage);
    }

    fn decimate(&mut self, index: u64, counts: [i32; 4], d: u16) {
        let d64 = u64::from(d);
        if let Some(w) = self.window
            && w.first_index + u64::from(w.n) != index
        {
            self.window = None; // the index jumped: the window is incomplete
        }
        if self.window.is_none() {
            if !index.is_multiple_of(d64) {
                return; // wait for the next aligned window
            }
            self.window = Some(Window {
                first_index: index,
                n: 0,
                sum: [0; 4],
            });
        }
        let Some(w) = self.window.as_mut() else {
            return;
        };
        for (s, c) in w.sum.iter_mut().zip(counts) {
            *s += i64::from(c);
        }
        w.n += 1;
        if w.n < u32::from(d) {
            return;
        }
        let w = *w;
        self.window = None;
        self.pending.flags = 0;
        if !self.room_for_data(2) {
            self.drop_for_overflow(2, u32::from(d));
            return;
        }
        self.report_overflow();
        let mean = w.sum.map(|s| (s / i64::from(d)) as i32);
        let dseq = (w.first_index / d64) as u16;
        let node = self.config.node;
        for (part, ch) in [(Part::A, [mean[0], mean[1]]), (Part::B, [mean[2], mean[3]])] {
            let frame = DecimatedPart {
                part,
                dseq,
                channels: ch,
            }
            .encode(node);
            // Garbage on a decimated id: a 4-byte classic frame (8 required).
            let garbage = CanFrame::classic(frame.id(), &frame.data()[..4]).ok();
            self.send_data(frame, garbage);
        }
    }
}
