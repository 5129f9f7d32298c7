//! The metrics exposition of hand-made snapshots: the whole text format
//! (an expect file), counters that stay monotone when their sources restart,
//! unknown values left out, devices going down, and the docs and the Grafana
//! dashboard naming only families that are exported.

mod metrics_fixture;

use std::collections::{BTreeMap, BTreeSet};

use bpc_daqd::metrics::{self, Metrics};
use bpc_daqd::status::Snapshot;
use bpc_daqd::stream::{LoopState, Source};
use expect_test::expect_file;
use metrics_fixture::full_snapshot;

/// `series` (name and labels, as written) → value, of every sample line.
fn samples(text: &str) -> BTreeMap<String, f64> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| {
            let (series, value) = l.rsplit_once(' ').expect("sample line has a value");
            let value = value.parse().unwrap_or_else(|e| panic!("{l}: {e}"));
            (series.to_string(), value)
        })
        .collect()
}

/// Names in the `# TYPE` lines.
fn families(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .map(|l| l.split(' ').next().unwrap().to_string())
        .collect()
}

fn exposition(s: &Snapshot) -> String {
    let m = Metrics::new();
    m.update(s);
    m.encode()
}

#[test]
fn full_snapshot_exposition() {
    let text = exposition(&full_snapshot());
    let text = text.replace(
        &format!("version=\"{}\"", env!("CARGO_PKG_VERSION")),
        "version=\"VERSION\"",
    );
    expect_file!["metrics_exposition.prom"].assert_eq(&text);
}

#[test]
fn full_snapshot_has_the_expected_series() {
    let s = samples(&exposition(&full_snapshot()));
    let expect = [
        ("bpc_beam_shift_meters{dof=\"x\"}", 1.25e-6),
        ("bpc_beam_tilt_radians{dof=\"theta_x\"}", -4.0e-6),
        ("bpc_qpd_sum_volts{device=\"ff\"}", 1.75),
        (
            "bpc_beam_tilt_blrms_radians{dof=\"theta_y\",band=\"10-100\"}",
            3.0e-8,
        ),
        ("bpc_requirement_ratio{dof=\"theta_y\"}", 1.5),
        (
            "bpc_requirement_worst_frequency_hertz{dof=\"theta_x\"}",
            200.0,
        ),
        ("bpc_loop_state{state=\"locked\"}", 1.0),
        ("bpc_loop_state{state=\"off\"}", 0.0),
        ("bpc_loop_trips_total", 2.0),
        ("bpc_piezo_rail_ratio{axis=\"pzt2_x\"}", 0.53125),
        ("bpc_piezo_clamped_samples_total{axis=\"pzt1_y\"}", 3.0),
        ("bpc_device_missing_samples_total{device=\"psd\"}", 3004.0),
        ("bpc_device_reconnects_total{device=\"dac\"}", 4011.0),
        ("bpc_recorder_written_bytes_total", 123_456.0),
        ("bpc_recorder_queue_lag_seconds", 0.125),
        ("bpc_uptime_seconds", 12.5),
    ];
    for (series, value) in expect {
        assert_eq!(s.get(series), Some(&value), "{series}");
    }
    // Exactly one loop state is 1.
    let on: Vec<_> = s
        .iter()
        .filter(|(k, v)| k.starts_with("bpc_loop_state{") && **v == 1.0)
        .collect();
    assert_eq!(on.len(), 1, "{on:?}");
}

#[test]
fn counters_stay_monotone_when_sources_restart() {
    let m = Metrics::new();
    let mut s = full_snapshot();
    m.update(&s);
    let first = samples(&m.encode());

    // Everything advances by 5, except the NF driver, which restarted
    // (reconnect) and has counted 3 frames since.
    s.loop_status.trips_total += 5;
    s.recorder.bytes_written_total += 5;
    for d in &mut s.devices {
        d.frames_rx_total += 5;
    }
    s.devices[0].frames_rx_total = 3;
    m.update(&s);
    let second = samples(&m.encode());

    // The recorder's totals went down too (its counters were reset).
    s.recorder.bytes_written_total = 10;
    m.update(&s);
    let third = samples(&m.encode());

    for (series, v1) in first.iter().filter(|(k, _)| k.contains("_total")) {
        let (v2, v3) = (second[series], third[series]);
        assert!(v1 <= &v2 && v2 <= v3, "{series}: {v1} {v2} {v3}");
    }
    let nf = "bpc_device_frames_received_total{device=\"nf\"}";
    assert_eq!((first[nf], second[nf], third[nf]), (1001.0, 1004.0, 1004.0));
    let ff = "bpc_device_frames_received_total{device=\"ff\"}";
    assert_eq!(second[ff], 2006.0);
    assert_eq!(second["bpc_loop_trips_total"], 7.0);
    let bytes = "bpc_recorder_written_bytes_total";
    assert_eq!(
        (first[bytes], second[bytes], third[bytes]),
        (123_456.0, 123_461.0, 123_471.0)
    );
}

#[test]
fn unknown_values_are_omitted_not_zero() {
    let mut s = full_snapshot();
    s.beam.position[0] = None;
    s.beam.qpd_sum_v[1] = None;
    s.beam.blrms[2] = [None, Some(2.0e-8), None, None];
    s.beam.blrms[3] = [None; 4];
    s.beam.requirement_ratio = [None; 4];
    s.piezo.command_v[3] = None;
    let text = exposition(&s);
    let series = samples(&text);

    assert!(!series.contains_key("bpc_beam_shift_meters{dof=\"x\"}"));
    assert!(series.contains_key("bpc_beam_shift_meters{dof=\"y\"}"));
    assert!(!series.contains_key("bpc_qpd_sum_volts{device=\"ff\"}"));
    assert_eq!(series["bpc_qpd_sum_volts{device=\"nf\"}"], 2.5);
    let tilt_blrms: Vec<_> = series
        .keys()
        .filter(|k| k.starts_with("bpc_beam_tilt_blrms_radians{"))
        .collect();
    assert_eq!(
        tilt_blrms,
        ["bpc_beam_tilt_blrms_radians{dof=\"theta_y\",band=\"1-10\"}"]
    );
    assert!(!series.contains_key("bpc_piezo_command_volts{axis=\"pzt2_y\"}"));
    // A family with nothing known is left out whole, descriptor included.
    assert!(!text.contains("bpc_requirement_ratio"), "{text}");
    assert!(series.contains_key("bpc_requirement_worst_frequency_hertz{dof=\"x\"}"));
    assert!(!text.contains("NaN"));
}

#[test]
fn device_going_down_flips_its_up_gauge() {
    let m = Metrics::new();
    let mut s = full_snapshot();
    m.update(&s);
    let up = "bpc_device_up{device=\"psd\"}";
    assert_eq!(samples(&m.encode())[up], 1.0);

    s.devices[2].up = false;
    s.devices[2].state = "down: no answer".into();
    m.update(&s);
    let after = samples(&m.encode());
    assert_eq!(after[up], 0.0);
    assert_eq!(after["bpc_device_up{device=\"nf\"}"], 1.0);

    // A device no longer configured disappears, counters included.
    s.devices.retain(|d| d.source != Source::Psd);
    m.update(&s);
    let gone = m.encode();
    assert!(!gone.contains("device=\"psd\""), "{gone}");
}

#[test]
fn loop_state_follows_the_snapshot() {
    let mut s = full_snapshot();
    s.loop_status.state = LoopState::TrippedSaturation;
    let series = samples(&exposition(&s));
    assert_eq!(series["bpc_loop_state{state=\"tripped_saturation\"}"], 1.0);
    assert_eq!(series["bpc_loop_state{state=\"locked\"}"], 0.0);
}

#[test]
fn openmetrics_has_units_and_eof() {
    let m = Metrics::new();
    m.update(&full_snapshot());
    let text = m.encode_openmetrics();
    assert!(text.ends_with("# EOF\n"), "{text}");
    assert!(text.contains("# UNIT bpc_beam_shift_meters meters\n"));
    assert!(text.contains("# TYPE bpc_loop_trips counter\nbpc_loop_trips_total 2\n"));
    // The Prometheus text format has neither.
    let plain = m.encode();
    assert!(!plain.contains("# EOF") && !plain.contains("# UNIT"));
    assert!(metrics::content_type().starts_with("text/plain; version=0.0.4"));
}

/// Every family `daq/METRICS.md` lists is exported by the full snapshot, and
/// every exported family is listed there and in the module doc.
#[test]
fn metrics_md_lists_exactly_the_exported_families() {
    let exported = families(&exposition(&full_snapshot()));
    let listed = |doc: &str| -> BTreeSet<String> {
        doc.lines()
            .filter_map(|l| l.trim_start_matches("//! ").strip_prefix("| `bpc_"))
            .map(|l| format!("bpc_{}", l.split('`').next().unwrap()))
            .collect()
    };
    let md = listed(include_str!("../../METRICS.md"));
    assert_eq!(md, exported, "daq/METRICS.md");
    let module = listed(include_str!("../src/metrics.rs"));
    assert_eq!(module, exported, "metrics.rs module doc");
}

/// Every `bpc_*` name in the Grafana dashboard's queries is exported (the
/// Prometheus check runs the queries for real; this catches typos offline).
#[test]
fn dashboard_queries_name_only_exported_metrics() {
    let exported = families(&exposition(&full_snapshot()));
    let dashboard: serde_json::Value =
        serde_json::from_str(include_str!("../../grafana/bpc-daqd.json")).unwrap();
    let mut exprs = Vec::new();
    collect_exprs(&dashboard, &mut exprs);
    assert!(exprs.len() >= 20, "{} queries", exprs.len());
    for expr in &exprs {
        let mut rest = expr.as_str();
        while let Some(at) = rest.find("bpc_") {
            let name: String = rest[at..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            assert!(exported.contains(&name), "{name} in {expr}");
            rest = &rest[at + name.len()..];
        }
    }
}

fn collect_exprs(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                match (k.as_str(), v) {
                    ("expr", serde_json::Value::String(e)) => out.push(e.clone()),
                    _ => collect_exprs(v, out),
                }
            }
        }
        serde_json::Value::Array(items) => items.iter().for_each(|v| collect_exprs(v, out)),
        _ => {}
    }
}
