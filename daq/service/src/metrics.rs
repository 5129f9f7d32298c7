//! The Prometheus exposition of a [`Snapshot`]: aggregates only (positions,
//! BLRMS, margins, health counters), never raw samples. The service calls
//! [`Metrics::update`] at most at 10 Hz; each scrape calls [`Metrics::encode`].
//!
//! # Format
//!
//! [`Metrics::encode`] writes the Prometheus text format, version 0.0.4
//! ([`CONTENT_TYPE`]), which every Prometheus scrapes and `promtool check
//! metrics` lints. [`Metrics::encode_openmetrics`] writes the same families in
//! the OpenMetrics text format ([`OPENMETRICS_CONTENT_TYPE`], with `# UNIT`
//! lines and the closing `# EOF`) for an HTTP layer that negotiates it.
//!
//! # Unknown values
//!
//! A value that is `None` in the snapshot (no light on a QPD, a board down, no
//! spectrum yet) is **omitted**: its series is absent from the exposition, never
//! `0` and never `NaN`. Prometheus then marks the series stale, panels show a
//! gap, and `absent(...)` alerts on it. A family with no known series at all
//! is left out whole (no `HELP`/`TYPE` without samples). Before the first
//! [`Metrics::update`] only `bpc_build_info` is exported.
//!
//! # Counters
//!
//! The snapshot carries absolute totals from the drivers, the servo and the
//! recorder. Every exported counter is monotone: it advances by the increase of
//! its source since the previous update, and when a source total goes *down*
//! (that source restarted: a reconnected device's driver counts from zero
//! again) the new total is taken as the increase since the restart. Nothing
//! panics and the exported value never decreases, so `rate()` stays right.
//! A counter series exists from the first update in which its device appears.
//!
//! # Metrics
//!
//! Labels: `dof` (`x`, `y`, `theta_y`, `theta_x`), `band` (`0.1-1`, `1-10`,
//! `10-100`, `100-1000`, Hz), `axis` (`pzt1_x`, `pzt1_y`, `pzt2_x`,
//! `pzt2_y`), `device` (`nf`, `ff`, `psd`, `dac`), `state` (loop states).
//!
//! | metric | type | labels | unit | meaning |
//! | --- | --- | --- | --- | --- |
//! | `bpc_build_info` | gauge (1) | `version` | — | the service's build |
//! | `bpc_uptime_seconds` | gauge | — | s | time since the service started |
//! | `bpc_snapshot_timestamp_seconds` | gauge | — | s | when the exported snapshot was taken (Unix time) |
//! | `bpc_beam_shift_meters` | gauge | `dof` = `x`, `y` | m | mean beam shift at the reference plane over the last update interval |
//! | `bpc_beam_tilt_radians` | gauge | `dof` = `theta_y`, `theta_x` | rad | mean beam tilt at the reference plane |
//! | `bpc_qpd_sum_volts` | gauge | `device` = `nf`, `ff` | V | sum of the four QPD segments (light on the detector) |
//! | `bpc_beam_shift_blrms_meters` | gauge | `dof` = `x`, `y`; `band` | m | band-limited RMS of the shift |
//! | `bpc_beam_tilt_blrms_radians` | gauge | `dof` = `theta_y`, `theta_x`; `band` | rad | band-limited RMS of the tilt |
//! | `bpc_requirement_ratio` | gauge | `dof` | 1 | largest ratio of the current ASD to the requirement curve across its band (below 1 passes) |
//! | `bpc_requirement_worst_frequency_hertz` | gauge | `dof` | Hz | where that largest ratio occurs |
//! | `bpc_loop_enabled` | gauge | — | 0/1 | whether the service runs the servo |
//! | `bpc_loop_state` | gauge | `state` = `off`, `engaging`, `locked`, `tripped_beam_lost`, `tripped_saturation` | 0/1 | 1 for the present state, 0 for the others |
//! | `bpc_loop_trips_total` | counter | — | 1 | servo trips |
//! | `bpc_piezo_command_volts` | gauge | `axis` | V | last piezo voltage (DAC readback or servo command) |
//! | `bpc_piezo_rail_ratio` | gauge | `axis` | 1 | where the command sits between its rails: 0 at `v_min`, 1 at `v_max` |
//! | `bpc_piezo_clamped_samples_total` | counter | `axis` | 1 | samples clamped at a rail |
//! | `bpc_device_up` | gauge | `device` | 0/1 | whether the device delivers data now |
//! | `bpc_device_info` | gauge (1) | `device`, `selector` | — | where the device is reached |
//! | `bpc_device_frames_received_total` | counter | `device` | 1 | frames received |
//! | `bpc_device_samples_total` | counter | `device` | 1 | samples received and kept |
//! | `bpc_device_gaps_total` | counter | `device` | 1 | discontinuities in the stream |
//! | `bpc_device_missing_samples_total` | counter | `device` | 1 | samples missing in those gaps |
//! | `bpc_device_duplicate_frames_total` | counter | `device` | 1 | duplicate frames dropped |
//! | `bpc_device_malformed_frames_total` | counter | `device` | 1 | frames that did not decode |
//! | `bpc_device_overflow_samples_total` | counter | `device` | 1 | samples the board dropped (its transmit FIFO overflowed) |
//! | `bpc_device_emergencies_total` | counter | `device` | 1 | emergency reports from the board |
//! | `bpc_device_bus_errors_total` | counter | `device` | 1 | bus errors (error frames, bus-off, interface down) |
//! | `bpc_device_timeouts_total` | counter | `device` | 1 | requests without an answer |
//! | `bpc_device_reconnects_total` | counter | `device` | 1 | times the device came back after being down |
//! | `bpc_recorder_recording` | gauge | — | 0/1 | whether a recording is running |
//! | `bpc_recorder_written_bytes_total` | counter | — | bytes | bytes written to disk |
//! | `bpc_recorder_files_total` | counter | — | 1 | files started |
//! | `bpc_recorder_messages_total` | counter | — | 1 | messages written |
//! | `bpc_recorder_queue_depth` | gauge | — | 1 | items waiting for the writer thread |
//! | `bpc_recorder_queue_lag_seconds` | gauge | — | s | age of the oldest item waiting |
//! | `bpc_recorder_dropped_items_total` | counter | — | 1 | items dropped because the queue was full |
//! | `bpc_recorder_write_errors_total` | counter | — | 1 | write errors (full disk, I/O) |
//!
//! The same list, with example queries, is in `daq/METRICS.md`.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::{Registry, Unit};

use crate::status::{AXIS_NAMES, BLRMS_BANDS_HZ, DOF_NAMES, DeviceStatus, Snapshot, band_label};
use crate::stream::{LoopState, Source};

/// `Content-Type` of [`Metrics::encode`]'s output (Prometheus text format 0.0.4).
pub const CONTENT_TYPE: &str = prometheus_client::encoding::prometheus_text::CONTENT_TYPE;

/// `Content-Type` of [`Metrics::encode_openmetrics`]'s output.
pub const OPENMETRICS_CONTENT_TYPE: &str =
    "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// The `Content-Type` of [`Metrics::encode`]'s output, for the HTTP layer.
pub const fn content_type() -> &'static str {
    CONTENT_TYPE
}

/// The service's metrics: the last snapshot and the counters' memory, behind
/// one lock (held only to copy a snapshot in or to write the exposition).
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    state: Arc<Shared>,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

impl Metrics {
    /// Every metric family, registered; nothing known yet.
    pub fn new() -> Metrics {
        let state = Arc::new(Shared::default());
        let mut registry = Registry::default();
        registry.register_collector(Box::new(Arc::clone(&state)));
        Metrics { registry, state }
    }

    /// Bring every metric to the snapshot's values (counters advance by the
    /// increase of their source totals, see the module doc).
    pub fn update(&self, snapshot: &Snapshot) {
        let mut state = self.state.lock();
        state.counters.observe(snapshot);
        state.snapshot = Some(snapshot.clone());
    }

    /// The exposition in the Prometheus text format ([`CONTENT_TYPE`]).
    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail, and our collector never errs.
        let _ = prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry);
        out
    }

    /// The exposition in the OpenMetrics text format
    /// ([`OPENMETRICS_CONTENT_TYPE`], ending in `# EOF`).
    pub fn encode_openmetrics(&self) -> String {
        let mut out = String::new();
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

/// What the collector reads at each scrape.
#[derive(Debug, Default)]
struct Shared(Mutex<State>);

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic elsewhere while holding the lock leaves plain data behind;
        // keep exporting it rather than failing every scrape.
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

#[derive(Debug, Default)]
struct State {
    snapshot: Option<Snapshot>,
    counters: Counters,
}

/// A counter that follows an absolute source total and never decreases.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct Monotone {
    /// The source's total at the previous update.
    last: u64,
    /// What is exported.
    value: u64,
}

impl Monotone {
    fn observe(&mut self, total: u64) {
        let increase = if total >= self.last {
            total - self.last
        } else {
            // The source restarted from zero: all it counted since is new.
            total
        };
        self.value = self.value.saturating_add(increase);
        self.last = total;
    }
}

/// One device counter family: name (without `_total`), help, the field.
type DeviceCounter = (&'static str, &'static str, fn(&DeviceStatus) -> u64);

const DEVICE_COUNTERS: [DeviceCounter; 11] = [
    (
        "bpc_device_frames_received",
        "Frames received from the device.",
        |d| d.frames_rx_total,
    ),
    (
        "bpc_device_samples",
        "Samples received from the device and kept.",
        |d| d.samples_total,
    ),
    (
        "bpc_device_gaps",
        "Discontinuities in the device's stream.",
        |d| d.gaps_total,
    ),
    (
        "bpc_device_missing_samples",
        "Samples missing in the device's stream gaps.",
        |d| d.missing_samples_total,
    ),
    (
        "bpc_device_duplicate_frames",
        "Duplicate frames dropped.",
        |d| d.duplicates_total,
    ),
    (
        "bpc_device_malformed_frames",
        "Frames that did not decode.",
        |d| d.malformed_total,
    ),
    (
        "bpc_device_overflow_samples",
        "Samples the board reported it dropped (transmit FIFO overflow).",
        |d| d.overflow_samples_total,
    ),
    (
        "bpc_device_emergencies",
        "Emergency reports from the board.",
        |d| d.emergencies_total,
    ),
    (
        "bpc_device_bus_errors",
        "Bus errors (error frames, bus-off, interface down).",
        |d| d.bus_errors_total,
    ),
    (
        "bpc_device_timeouts",
        "Requests to the device without an answer.",
        |d| d.timeouts_total,
    ),
    (
        "bpc_device_reconnects",
        "Times the device came back after being down.",
        |d| d.reconnects_total,
    ),
];

/// Recorder counter families: name (without `_total`), unit, help, the field.
type RecorderCounter = (
    &'static str,
    Option<Unit>,
    &'static str,
    fn(&crate::status::RecorderStatus) -> u64,
);

fn recorder_counters() -> [RecorderCounter; 5] {
    [
        (
            "bpc_recorder_written",
            Some(Unit::Bytes),
            "Bytes the recorder wrote to disk.",
            |r| r.bytes_written_total,
        ),
        (
            "bpc_recorder_files",
            None,
            "Recording files started.",
            |r| r.files_total,
        ),
        ("bpc_recorder_messages", None, "Messages recorded.", |r| {
            r.messages_total
        }),
        (
            "bpc_recorder_dropped_items",
            None,
            "Items dropped because the recorder's queue was full (slow disk).",
            |r| r.dropped_total,
        ),
        (
            "bpc_recorder_write_errors",
            None,
            "Recorder write errors (full disk, I/O).",
            |r| r.write_errors_total,
        ),
    ]
}

/// The memory of every counter.
#[derive(Debug, Default)]
struct Counters {
    loop_trips: Monotone,
    piezo_clamped: [Monotone; 4],
    devices: BTreeMap<Source, [Monotone; DEVICE_COUNTERS.len()]>,
    recorder: [Monotone; 5],
}

impl Counters {
    fn observe(&mut self, s: &Snapshot) {
        self.loop_trips.observe(s.loop_status.trips_total);
        for (c, &total) in self
            .piezo_clamped
            .iter_mut()
            .zip(&s.piezo.clamped_samples_total)
        {
            c.observe(total);
        }
        for device in &s.devices {
            let counters = self.devices.entry(device.source).or_default();
            for (c, (_, _, field)) in counters.iter_mut().zip(DEVICE_COUNTERS.iter()) {
                c.observe(field(device));
            }
        }
        for (c, (_, _, _, field)) in self.recorder.iter_mut().zip(recorder_counters().iter()) {
            c.observe(field(&s.recorder));
        }
    }
}

/// Labels of one series.
type Labels = Vec<(&'static str, String)>;

fn radians() -> Unit {
    Unit::Other("radians".into())
}

/// Writes a gauge family; nothing when it has no series.
fn gauges(
    enc: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    unit: Option<&Unit>,
    series: &[(Labels, f64)],
) -> std::fmt::Result {
    if series.is_empty() {
        return Ok(());
    }
    let mut family = enc.encode_descriptor(name, help, unit, MetricType::Gauge)?;
    for (labels, value) in series {
        family.encode_family(labels)?.encode_gauge(value)?;
    }
    Ok(())
}

/// Writes a counter family (`name` without `_total`); nothing when empty.
fn counters(
    enc: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    unit: Option<&Unit>,
    series: &[(Labels, u64)],
) -> std::fmt::Result {
    if series.is_empty() {
        return Ok(());
    }
    let mut family = enc.encode_descriptor(name, help, unit, MetricType::Counter)?;
    for (labels, value) in series {
        family
            .encode_family(labels)?
            .encode_counter::<NoLabelSet, _, u64>(value, None)?;
    }
    Ok(())
}

/// One series per known value of `values`, labelled `key` = `names[i]`.
fn known<const N: usize>(
    key: &'static str,
    names: [&str; N],
    values: impl IntoIterator<Item = Option<f64>>,
) -> Vec<(Labels, f64)> {
    names
        .iter()
        .zip(values)
        .filter_map(|(name, v)| v.map(|v| (vec![(key, name.to_string())], v)))
        .collect()
}

fn bool_gauge(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Collector for Shared {
    fn encode(&self, mut enc: DescriptorEncoder) -> std::fmt::Result {
        let state = self.lock();
        enc.encode_descriptor(
            "bpc_build",
            "The service's build (always 1).",
            None,
            MetricType::Info,
        )?
        .encode_info(&[("version", env!("CARGO_PKG_VERSION"))])?;
        let Some(s) = &state.snapshot else {
            return Ok(());
        };
        let c = &state.counters;
        let none: Labels = Vec::new();

        gauges(
            &mut enc,
            "bpc_uptime",
            "Time since the service started.",
            Some(&Unit::Seconds),
            &[(none.clone(), s.uptime_s)],
        )?;
        gauges(
            &mut enc,
            "bpc_snapshot_timestamp",
            "When the exported snapshot was taken, Unix time.",
            Some(&Unit::Seconds),
            &[(none.clone(), s.time_ns as f64 * 1e-9)],
        )?;

        // Beam.
        let b = &s.beam;
        gauges(
            &mut enc,
            "bpc_beam_shift",
            "Mean beam shift at the reference plane over the last update interval.",
            Some(&Unit::Meters),
            &known(
                "dof",
                [DOF_NAMES[0], DOF_NAMES[1]],
                b.position[..2].iter().copied(),
            ),
        )?;
        gauges(
            &mut enc,
            "bpc_beam_tilt",
            "Mean beam tilt at the reference plane over the last update interval.",
            Some(&radians()),
            &known(
                "dof",
                [DOF_NAMES[2], DOF_NAMES[3]],
                b.position[2..].iter().copied(),
            ),
        )?;
        gauges(
            &mut enc,
            "bpc_qpd_sum",
            "Sum of the four segments of a quadrant photodiode.",
            Some(&Unit::Volts),
            &known(
                "device",
                [Source::Nf.name(), Source::Ff.name()],
                b.qpd_sum_v.iter().copied(),
            ),
        )?;
        let blrms = |dofs: std::ops::Range<usize>| -> Vec<(Labels, f64)> {
            let mut series = Vec::new();
            for dof in dofs {
                for (band, &v) in BLRMS_BANDS_HZ.iter().zip(&b.blrms[dof]) {
                    if let Some(v) = v {
                        series.push((
                            vec![
                                ("dof", DOF_NAMES[dof].to_string()),
                                ("band", band_label(*band)),
                            ],
                            v,
                        ));
                    }
                }
            }
            series
        };
        gauges(
            &mut enc,
            "bpc_beam_shift_blrms",
            "Band-limited RMS of the beam shift (band in Hz).",
            Some(&Unit::Meters),
            &blrms(0..2),
        )?;
        gauges(
            &mut enc,
            "bpc_beam_tilt_blrms",
            "Band-limited RMS of the beam tilt (band in Hz).",
            Some(&radians()),
            &blrms(2..4),
        )?;
        gauges(
            &mut enc,
            "bpc_requirement",
            "Largest ratio of the current ASD to the requirement curve across its band (below 1 passes).",
            Some(&Unit::Other("ratio".into())),
            &known("dof", DOF_NAMES, b.requirement_ratio.iter().copied()),
        )?;
        gauges(
            &mut enc,
            "bpc_requirement_worst_frequency",
            "Frequency of the largest ratio of the ASD to the requirement.",
            Some(&Unit::Other("hertz".into())),
            &known("dof", DOF_NAMES, b.requirement_worst_hz.iter().copied()),
        )?;

        // Loop.
        let l = &s.loop_status;
        gauges(
            &mut enc,
            "bpc_loop_enabled",
            "Whether the service runs the servo (1) or not (0).",
            None,
            &[(none.clone(), bool_gauge(l.enabled))],
        )?;
        let states: Vec<(Labels, f64)> = LoopState::ALL
            .iter()
            .map(|&st| {
                (
                    vec![("state", st.name().to_string())],
                    bool_gauge(st == l.state),
                )
            })
            .collect();
        gauges(
            &mut enc,
            "bpc_loop_state",
            "The servo's state: 1 for the present state, 0 for the others.",
            None,
            &states,
        )?;
        counters(
            &mut enc,
            "bpc_loop_trips",
            "Servo trips (beam lost, saturation).",
            None,
            &[(none.clone(), c.loop_trips.value)],
        )?;

        // Piezo.
        let p = &s.piezo;
        gauges(
            &mut enc,
            "bpc_piezo_command",
            "Last piezo voltage per axis (DAC readback or servo command).",
            Some(&Unit::Volts),
            &known("axis", AXIS_NAMES, p.command_v.iter().copied()),
        )?;
        gauges(
            &mut enc,
            "bpc_piezo_rail",
            "Where the piezo command sits between its rails: 0 at v_min, 1 at v_max.",
            Some(&Unit::Other("ratio".into())),
            &known("axis", AXIS_NAMES, p.rail_fraction.iter().copied()),
        )?;
        let clamped: Vec<(Labels, u64)> = AXIS_NAMES
            .iter()
            .zip(&c.piezo_clamped)
            .map(|(axis, m)| (vec![("axis", axis.to_string())], m.value))
            .collect();
        counters(
            &mut enc,
            "bpc_piezo_clamped_samples",
            "Piezo samples clamped at a rail.",
            None,
            &clamped,
        )?;

        // Devices.
        let device = |d: &DeviceStatus| -> Labels { vec![("device", d.source.name().to_string())] };
        let up: Vec<(Labels, f64)> = s
            .devices
            .iter()
            .map(|d| (device(d), bool_gauge(d.up)))
            .collect();
        gauges(
            &mut enc,
            "bpc_device_up",
            "Whether the device delivers data now (1) or not (0).",
            None,
            &up,
        )?;
        if !s.devices.is_empty() {
            let mut family = enc.encode_descriptor(
                "bpc_device",
                "Where the device is reached (always 1).",
                None,
                MetricType::Info,
            )?;
            for d in &s.devices {
                let labels = [
                    ("device", d.source.name().to_string()),
                    ("selector", d.selector.clone()),
                ];
                family.encode_info(&labels)?;
            }
        }
        for (i, (name, help, _)) in DEVICE_COUNTERS.iter().enumerate() {
            let series: Vec<(Labels, u64)> = s
                .devices
                .iter()
                .filter_map(|d| c.devices.get(&d.source).map(|m| (device(d), m[i].value)))
                .collect();
            counters(&mut enc, name, help, None, &series)?;
        }

        // Recorder.
        let r = &s.recorder;
        gauges(
            &mut enc,
            "bpc_recorder_recording",
            "Whether a recording is running (1) or not (0).",
            None,
            &[(none.clone(), bool_gauge(r.recording))],
        )?;
        gauges(
            &mut enc,
            "bpc_recorder_queue_depth",
            "Items waiting in the queue to the recorder's writer thread.",
            None,
            &[(none.clone(), r.queue_depth as f64)],
        )?;
        gauges(
            &mut enc,
            "bpc_recorder_queue_lag",
            "Age of the oldest item waiting for the recorder's writer thread.",
            Some(&Unit::Seconds),
            &[(none.clone(), r.queue_lag_s)],
        )?;
        for (i, (name, unit, help, _)) in recorder_counters().iter().enumerate() {
            counters(
                &mut enc,
                name,
                help,
                unit.as_ref(),
                &[(none.clone(), c.recorder[i].value)],
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotone_follows_increases_and_survives_a_restart() {
        let mut m = Monotone::default();
        m.observe(10);
        assert_eq!(m.value, 10);
        m.observe(15);
        assert_eq!(m.value, 15);
        m.observe(15);
        assert_eq!(m.value, 15);
        // The source restarted and has counted 4 since.
        m.observe(4);
        assert_eq!(m.value, 19);
        m.observe(6);
        assert_eq!(m.value, 21);
    }

    #[test]
    fn metrics_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Metrics>();
    }

    #[test]
    fn before_the_first_update_only_build_info_is_exported() {
        let text = Metrics::new().encode();
        let samples: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(samples.len(), 1, "{text}");
        assert!(
            samples[0].starts_with("bpc_build_info{version=\""),
            "{text}"
        );
    }
}
