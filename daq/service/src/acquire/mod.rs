//! Acquisition: the device tasks ([`devices`]) feed one core, which builds the
//! time-aligned stream ([`align`]), runs the servo when enabled, hands raw
//! blocks (gathered to 10 ms per board, [`gather`]), decimated rows and events
//! to the recorder, and keeps the status the metrics and `/status` show.
//!
//! An input carries every block a device task found ready in one wake-up. The
//! core takes them one by one, as they would have come singly: each goes
//! through the aligner, the servo steps on each completed row and one setpoint
//! goes out per block; the monitor gets the input's rows in one push (split
//! where the loop state changes, so every row is judged under its state).
//!
//! [`Core`] is sans-IO apart from the recorder's non-blocking queue and the
//! setpoint channel's `try_send`: inputs and `now` in, outputs out, so it is
//! tested with hand-made blocks. Nothing downstream can stall it: the
//! recorder drops and counts when its queue is full, a full setpoint queue
//! drops the setpoint (the DAC holds the previous one; its watchdog guards a
//! silent host).

pub mod align;
pub mod devices;
pub mod gather;

use std::sync::Arc;

use bpc_daq::servo::{Excitation, Servo, ServoInput, ServoState, TripReason};
use bpc_drivers::adc::codec::counts_to_volts;
use bpc_drivers::device::Identity;
use bpc_drivers::stats::LinkStats;
use tokio::sync::mpsc;

use crate::monitor::{Monitor, MonitorSample};
use crate::recorder::Recorder;
use crate::status::{DeviceStatus, LoopStatus, PiezoStatus, Snapshot};
use crate::stream::{Event, Level, LoopState, RawBlock, Source};
use align::{AlignedSample, Aligner, TimeBase};
use devices::{Input, Setpoint};
pub use gather::RAW_BLOCK_NS;
use gather::RawGatherer;

/// Wall-clock time, ns since the Unix epoch (injected so tests fix it).
pub type Clock = Arc<dyn Fn() -> u64 + Send + Sync>;

/// The system clock.
pub fn system_clock() -> Clock {
    Arc::new(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
    })
}

/// The loop state of a servo state.
pub fn loop_state(s: ServoState) -> LoopState {
    match s {
        ServoState::Off => LoopState::Off,
        ServoState::Engaging => LoopState::Engaging,
        ServoState::Locked => LoopState::Locked,
        ServoState::Tripped {
            reason: TripReason::BeamLost,
            ..
        } => LoopState::TrippedBeamLost,
        ServoState::Tripped { .. } => LoopState::TrippedSaturation,
    }
}

/// The servo as the core runs it.
#[derive(Debug)]
pub struct CoreServo {
    /// The servo.
    pub servo: Servo,
    /// Engage as soon as both quadrants deliver.
    pub engage: bool,
    /// Where its setpoints go.
    pub setpoints: mpsc::Sender<Setpoint>,
    /// Rails per axis, for the rail fraction.
    pub rails_v: [(f64, f64); 4],
}

/// What the core needs to start.
pub struct CoreConfig {
    /// Sample rate of the ADC boards, Hz.
    pub rate_hz: f64,
    /// ADC gain code (counts → V).
    pub adc_gain: u8,
    /// The configured boards and their selectors, by source.
    pub devices: [Option<String>; 4],
    /// Volts per count of the DAC readback voltages.
    pub dac_volts_per_count: f64,
    /// Rails per axis, for the rail fraction without a servo.
    pub rails_v: [(f64, f64); 4],
    /// Board samples between two DAC readbacks, nominally (the servo writes
    /// one setpoint per stream frame: `samples_per_frame`).
    pub dac_stride: u64,
}

/// The acquisition core.
pub struct Core {
    clock: Clock,
    start_ns: u64,
    time_base: TimeBase,
    aligner: Aligner,
    monitor: Monitor,
    servo: Option<CoreServo>,
    recorder: Arc<Recorder>,
    adc_volts_per_count: f64,
    dac_volts_per_count: f64,
    rails_v: [(f64, f64); 4],
    dac_stride: u64,
    sent_setpoints: std::collections::VecDeque<u64>,
    devices: [Option<DeviceStatus>; 4],
    identities: [Option<Identity>; 4],
    sequence: [u64; 4],
    piezo: PiezoStatus,
    piezo_v: Option<[f64; 4]>,
    loop_status: LoopStatus,
    setpoints_dropped: u64,
    last_dac_index: Option<u64>,
    rows: Vec<AlignedSample>,
    samples: Vec<MonitorSample>,
    /// The ADC boards' raw blocks being gathered to [`RAW_BLOCK_NS`].
    raw: RawGatherer,
    /// Blocks out of `raw`, to be numbered and recorded (reused).
    raw_out: Vec<RawBlock>,
}

impl std::fmt::Debug for Core {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Core")
            .field("time_base", &self.time_base)
            .field("devices", &self.devices)
            .finish_non_exhaustive()
    }
}

impl Core {
    /// A core; `servo` when the service closes the loop.
    pub fn new(
        config: CoreConfig,
        monitor: Monitor,
        servo: Option<CoreServo>,
        recorder: Arc<Recorder>,
        clock: Clock,
    ) -> Core {
        let enabled = [0, 1, 2].map(|i| config.devices[i].is_some());
        // A quadrant more than 200 ms behind the others is not waited for
        // (a scheduling hiccup is shorter; a silent board is down long before
        // its heartbeat timeout), the PSD not beyond 20 ms.
        let lag = |s: f64| (s * config.rate_hz).round() as u64;
        let max_lag = [lag(0.2), lag(0.2), lag(0.02)];
        let start_ns = clock();
        let devices = std::array::from_fn(|i| {
            config.devices[i]
                .as_ref()
                .map(|s| DeviceStatus::new(Source::ALL[i], s.clone()))
        });
        Core {
            start_ns,
            clock,
            time_base: TimeBase::new(config.rate_hz),
            aligner: Aligner::new(enabled, max_lag),
            monitor,
            loop_status: LoopStatus {
                enabled: servo.is_some(),
                ..LoopStatus::default()
            },
            servo,
            recorder,
            adc_volts_per_count: counts_to_volts(1, config.adc_gain),
            dac_volts_per_count: config.dac_volts_per_count,
            rails_v: config.rails_v,
            dac_stride: config.dac_stride.max(1),
            sent_setpoints: std::collections::VecDeque::new(),
            devices,
            identities: Default::default(),
            sequence: [0; 4],
            piezo: PiezoStatus::default(),
            piezo_v: None,
            setpoints_dropped: 0,
            last_dac_index: None,
            rows: Vec::new(),
            samples: Vec::new(),
            raw: RawGatherer::default(),
            raw_out: Vec::new(),
        }
    }

    /// Identities of the boards that answered, by source.
    pub fn identities(&self) -> &[Option<Identity>; 4] {
        &self.identities
    }

    /// Setpoints dropped because the DAC task lagged.
    pub fn setpoints_dropped(&self) -> u64 {
        self.setpoints_dropped
    }

    fn event(&self, level: Level, name: &str, message: String) {
        match level {
            Level::Error => tracing::error!(target: "bpc_daqd", "{name}: {message}"),
            Level::Warning => tracing::warn!(target: "bpc_daqd", "{name}: {message}"),
            _ => tracing::info!(target: "bpc_daqd", "{name}: {message}"),
        }
        self.recorder.event(Event {
            time_ns: (self.clock)(),
            level,
            name: name.to_string(),
            message,
        });
    }

    fn absorb_stats(&mut self, source: Source, stats: &LinkStats) {
        if let Some(d) = &mut self.devices[source.index()] {
            d.frames_rx_total = stats.frames_rx;
            d.gaps_total = stats.gaps;
            d.missing_samples_total = stats.missing_samples;
            d.duplicates_total = stats.duplicates;
            d.malformed_total = stats.malformed;
            d.emergencies_total = stats.emergencies;
            d.bus_errors_total = stats.bus_errors;
            d.timeouts_total = stats.timeouts;
            d.reconnects_total = stats.reconnects;
        }
    }

    /// Handle one input from a device task.
    pub fn on_input(&mut self, input: Input) {
        match input {
            Input::Device {
                source,
                up,
                state,
                identity,
                stats,
            } => {
                if let Some(s) = &stats {
                    self.absorb_stats(source, s);
                }
                // What the board sent before it changed state is recorded as it was.
                self.flush_raw_of(source);
                if let Some(id) = identity {
                    self.event(
                        Level::Info,
                        &format!("acquire.{source}"),
                        format!("{} serial {} firmware {}", id.model, id.serial, id.firmware),
                    );
                    self.identities[source.index()] = Some(id);
                }
                self.aligner.set_up(source, up);
                let Some(d) = &mut self.devices[source.index()] else {
                    return;
                };
                let changed = d.up != up || d.state != state;
                d.up = up;
                d.state.clone_from(&state);
                if changed {
                    let level = if up { Level::Info } else { Level::Warning };
                    self.event(level, &format!("acquire.{source}"), state);
                }
            }
            Input::Blocks {
                source,
                blocks,
                stats,
            } => {
                self.absorb_stats(source, &stats);
                for (block, overflow_samples) in blocks {
                    self.on_block(source, block, overflow_samples);
                }
                self.feed_monitor();
            }
            Input::Readback { readback, stats } => {
                self.absorb_stats(Source::Dac, &stats);
                let index = readback.sample_index;
                if self.last_dac_index.is_some_and(|last| index <= last) {
                    return; // the same setpoint reported again
                }
                // One readback per setpoint: a setpoint this core sent whose
                // readback never came is a missing sample (setpoints from
                // another host cannot be checked).
                let stride = self.dac_stride;
                let mut gap = 0;
                while self.sent_setpoints.front().is_some_and(|&i| i < index) {
                    self.sent_setpoints.pop_front();
                    gap += 1;
                }
                if self.sent_setpoints.front() == Some(&index) {
                    self.sent_setpoints.pop_front();
                }
                self.last_dac_index = Some(index);
                self.time_base.anchor(index, (self.clock)());
                let counts = readback
                    .volts
                    .map(|v| (v / self.dac_volts_per_count).round() as i32);
                for (axis, c) in self.piezo.clamped_samples_total.iter_mut().enumerate() {
                    *c += u64::from(readback.clamped >> axis & 1);
                }
                self.set_piezo(readback.volts);
                if let Some(d) = &mut self.devices[Source::Dac.index()] {
                    d.samples_total += 1;
                }
                let seq = self.next_sequence(Source::Dac);
                self.recorder.raw(RawBlock {
                    source: Source::Dac,
                    sequence: seq,
                    first_index: index,
                    first_time_ns: self.time_base.time_ns(index),
                    period_ns: self.time_base.period_ns() * stride,
                    index_stride: stride,
                    gap_before: gap,
                    flags: u16::from(readback.state) << 8 | u16::from(readback.clamped),
                    volts_per_count: self.dac_volts_per_count,
                    samples: vec![counts],
                });
            }
            Input::PiezoPoll { volts, stats } => {
                self.absorb_stats(Source::Dac, &stats);
                self.set_piezo(volts);
            }
        }
    }

    fn set_piezo(&mut self, volts: [f64; 4]) {
        self.piezo_v = Some(volts);
        self.piezo.command_v = volts.map(Some);
        self.piezo.rail_fraction = std::array::from_fn(|i| {
            let (lo, hi) = self.rails_v[i];
            (hi > lo).then(|| (volts[i] - lo) / (hi - lo))
        });
    }

    fn next_sequence(&mut self, source: Source) -> u64 {
        let s = &mut self.sequence[source.index()];
        let v = *s;
        *s += 1;
        v
    }

    fn on_block(
        &mut self,
        source: Source,
        block: bpc_drivers::device::SampleBlock,
        overflow_samples: u64,
    ) {
        let now = (self.clock)();
        self.time_base.anchor(block.first_index, now);
        if let Some(d) = &mut self.devices[source.index()] {
            d.samples_total += block.samples.len() as u64;
            d.overflow_samples_total += overflow_samples;
            if !d.up {
                d.up = true;
                d.state = "streaming".into();
            }
        }
        if block.gap_before > 0 {
            self.event(
                Level::Warning,
                &format!("acquire.{source}"),
                format!(
                    "{} samples missing before index {}",
                    block.gap_before, block.first_index
                ),
            );
        }
        if overflow_samples > 0 {
            self.event(
                Level::Warning,
                &format!("acquire.{source}"),
                format!("the board dropped {overflow_samples} samples (transmit FIFO overflow)"),
            );
        }
        self.aligner.push(source, block.first_index, &block.samples);
        let raw = RawBlock {
            source,
            sequence: 0, // numbered when recorded
            first_index: block.first_index,
            first_time_ns: self.time_base.time_ns(block.first_index),
            period_ns: self.time_base.period_ns(),
            index_stride: 1,
            gap_before: block.gap_before,
            flags: block.flags,
            volts_per_count: self.adc_volts_per_count,
            samples: block.samples,
        };
        self.gather_raw(raw);
        self.process_rows();
    }

    /// Gathers an ADC board's block (see [`gather`]) and records the blocks it completes.
    fn gather_raw(&mut self, raw: RawBlock) {
        self.raw.push(raw, &mut self.raw_out);
        self.record_gathered();
    }

    /// Records the raw block being gathered for `source`, if any.
    fn flush_raw_of(&mut self, source: Source) {
        self.raw.flush(source, &mut self.raw_out);
        self.record_gathered();
    }

    /// Numbers the gathered blocks per source and hands them to the recorder.
    fn record_gathered(&mut self) {
        let mut out = std::mem::take(&mut self.raw_out);
        for mut block in out.drain(..) {
            block.sequence = self.next_sequence(block.source);
            self.recorder.raw(block);
        }
        self.raw_out = out;
    }

    /// Records every raw block being gathered (the status tick, and the end
    /// of acquisition: nothing received stays unrecorded).
    pub fn flush_raw(&mut self) {
        self.raw.flush_all(&mut self.raw_out);
        self.record_gathered();
    }

    /// Runs the servo on every row the aligner completed (one setpoint per
    /// block, as the rows come) and gathers the rows for the monitor, which
    /// [`Core::feed_monitor`] hands over once per input.
    fn process_rows(&mut self) {
        self.rows.clear();
        self.aligner.pop_ready(&mut self.rows);
        if self.rows.is_empty() {
            return;
        }
        let v = self.adc_volts_per_count;
        let volts = |c: Option<[i32; 4]>| c.map(|c| c.map(|x| f64::from(x) * v));
        let mut last_output = None;
        for row in &self.rows {
            let nf_v = volts(row.of(Source::Nf));
            let ff_v = volts(row.of(Source::Ff));
            self.samples.push(MonitorSample {
                time_ns: self.time_base.time_ns(row.index),
                index: row.index,
                nf_v,
                ff_v,
                psd: row.of(Source::Psd),
            });
            if let (Some(s), Some(nf_v), Some(ff_v)) = (&mut self.servo, nf_v, ff_v) {
                if s.engage && s.servo.state() == ServoState::Off {
                    s.engage = false;
                    let _ = s.servo.engage();
                }
                let out = s.servo.step(
                    row.index,
                    &ServoInput { nf_v, ff_v },
                    &Excitation::default(),
                );
                last_output = Some((out, row.index + 1));
            }
        }
        if let (Some(s), Some((volts, index))) = (&self.servo, last_output) {
            if s.setpoints.try_send(Setpoint { volts, index }).is_err() {
                self.setpoints_dropped += 1;
            } else {
                if self.sent_setpoints.len() >= 4096 {
                    self.sent_setpoints.pop_front();
                }
                self.sent_setpoints.push_back(index);
            }
            let state = loop_state(s.servo.state());
            if state != self.loop_status.state {
                // The rows before this block are the monitor's under the old state.
                let this_block = self.samples.len() - self.rows.len();
                self.feed_monitor_up_to(this_block);
                let tripped = matches!(
                    state,
                    LoopState::TrippedBeamLost | LoopState::TrippedSaturation
                );
                if tripped {
                    self.loop_status.trips_total += 1;
                }
                let level = if tripped { Level::Error } else { Level::Info };
                self.loop_status.state = state;
                self.event(level, "servo", format!("loop {}", state.name()));
            }
        }
    }

    /// Hands the monitor every row gathered since the last call (one push per
    /// input, not per block), and records the decimated rows it completes.
    fn feed_monitor(&mut self) {
        self.feed_monitor_up_to(self.samples.len());
    }

    fn feed_monitor_up_to(&mut self, n: usize) {
        if n == 0 {
            return;
        }
        let state = self.servo.as_ref().map(|_| self.loop_status.state);
        let rows = self.monitor.push(&self.samples[..n], self.piezo_v, state);
        self.samples.drain(..n);
        for row in rows {
            self.recorder.decimated(row);
        }
    }

    /// The service's state now (the recorder's part filled by the caller).
    pub fn snapshot(&mut self) -> Snapshot {
        let now = (self.clock)();
        Snapshot {
            time_ns: now,
            uptime_s: now.saturating_sub(self.start_ns) as f64 * 1e-9,
            beam: self.monitor.beam_status(),
            loop_status: self.loop_status.clone(),
            piezo: self.piezo.clone(),
            devices: self.devices.iter().flatten().cloned().collect(),
            recorder: self.recorder.status(),
        }
    }
}
