#!/usr/bin/env python3
"""Writes bpc-daqd.json, the Grafana dashboard of bpc-daqd's metrics.

The dashboard is generated so that its panels stay regular (one datasource
variable, the same legend and unit conventions); edit this file, then run

    python3 daq/grafana/make_dashboard.py

and commit both. Only metric names that bpc-daqd exports may appear
(daq/METRICS.md); `cargo test -p bpc-daqd --test metrics` checks the names and
ci/prometheus_check.sh runs every query against a real Prometheus.
"""

import json
import os

DS = {"type": "prometheus", "uid": "${datasource}"}

_next_id = [0]


def _id():
    _next_id[0] += 1
    return _next_id[0]


def target(expr, legend="", ref=None):
    return {
        "datasource": DS,
        "expr": expr,
        "legendFormat": legend,
        "range": True,
        "refId": ref or "A",
    }


def targets(*pairs):
    return [target(e, l, chr(ord("A") + i)) for i, (e, l) in enumerate(pairs)]


def timeseries(title, tgts, unit="short", description="", w=12, h=8,
               log=False, thresholds=None, minv=None, maxv=None, stepped=False):
    custom = {
        "drawStyle": "line",
        "lineWidth": 1,
        "fillOpacity": 0,
        "showPoints": "never",
        "spanNulls": False,
        "lineInterpolation": "stepAfter" if stepped else "linear",
        "scaleDistribution": {"type": "log", "log": 10} if log else {"type": "linear"},
        "thresholdsStyle": {"mode": "line" if thresholds else "off"},
    }
    defaults = {
        "unit": unit,
        "custom": custom,
        "color": {"mode": "palette-classic"},
        "thresholds": {
            "mode": "absolute",
            "steps": thresholds or [{"color": "green", "value": None}],
        },
    }
    if minv is not None:
        defaults["min"] = minv
    if maxv is not None:
        defaults["max"] = maxv
    return {
        "type": "timeseries",
        "title": title,
        "description": description,
        "datasource": DS,
        "gridPos": {"w": w, "h": h},
        "fieldConfig": {"defaults": defaults, "overrides": []},
        "options": {
            "legend": {"displayMode": "table", "placement": "right",
                       "calcs": ["lastNotNull", "max"], "showLegend": True},
            "tooltip": {"mode": "multi", "sort": "none"},
        },
        "targets": tgts,
    }


def stat(title, tgts, unit="short", description="", w=6, h=4,
         thresholds=None, mappings=None):
    return {
        "type": "stat",
        "title": title,
        "description": description,
        "datasource": DS,
        "gridPos": {"w": w, "h": h},
        "fieldConfig": {
            "defaults": {
                "unit": unit,
                "mappings": mappings or [],
                "color": {"mode": "thresholds"},
                "thresholds": {
                    "mode": "absolute",
                    "steps": thresholds or [{"color": "green", "value": None}],
                },
            },
            "overrides": [],
        },
        "options": {
            "reduceOptions": {"calcs": ["lastNotNull"], "fields": "", "values": False},
            "colorMode": "background",
            "graphMode": "none",
            "textMode": "value_and_name",
            "orientation": "auto",
        },
        "targets": tgts,
    }


def table(title, tgts, description="", w=12, h=6):
    for t in tgts:
        t["format"] = "table"
        t["instant"] = True
        t["range"] = False
    return {
        "type": "table",
        "title": title,
        "description": description,
        "datasource": DS,
        "gridPos": {"w": w, "h": h},
        "fieldConfig": {"defaults": {}, "overrides": []},
        "options": {"showHeader": True},
        "transformations": [
            {"id": "organize", "options": {"excludeByName": {"Time": True, "Value": True}}}
        ],
        "targets": tgts,
    }


def row(title):
    return {"type": "row", "title": title, "collapsed": False,
            "gridPos": {"w": 24, "h": 1}, "panels": []}


UP_DOWN = [{"type": "value", "options": {
    "0": {"text": "down", "color": "red", "index": 0},
    "1": {"text": "up", "color": "green", "index": 1}}}]
OFF_ON = [{"type": "value", "options": {
    "0": {"text": "no", "color": "orange", "index": 0},
    "1": {"text": "yes", "color": "green", "index": 1}}}]
RED_ABOVE_1 = [{"color": "green", "value": None}, {"color": "red", "value": 1}]
RED_ABOVE_0 = [{"color": "green", "value": None}, {"color": "red", "value": 0.000001}]
RAILS = [{"color": "red", "value": None}, {"color": "green", "value": 0.05},
         {"color": "red", "value": 0.95}]

D = 'device=~"$device"'
R = "[$__rate_interval]"

sections = [
    ("Beam position", [
        timeseries("Beam shift", targets(
            ('bpc_beam_shift_meters{dof=~"$dof"}', "{{dof}}")), unit="lengthm",
            description="Mean beam shift at the reference plane over each update interval (m)."),
        timeseries("Beam tilt", targets(
            ('bpc_beam_tilt_radians{dof=~"$dof"}', "{{dof}}")), unit="radian",
            description="Mean beam tilt at the reference plane (rad)."),
        timeseries("QPD sums", targets(
            ("bpc_qpd_sum_volts", "{{device}}")), unit="volt", w=24, h=6,
            description="Sum of the four QPD segments: the light on NF and FF (V). "
                        "A gap means no valid sample."),
    ]),
    ("BLRMS", [
        timeseries("Shift BLRMS", targets(
            ('bpc_beam_shift_blrms_meters{dof=~"$dof",band=~"$band"}', "{{dof}} {{band}} Hz")),
            unit="lengthm", log=True,
            description="Band-limited RMS of the shift, per band (Hz)."),
        timeseries("Tilt BLRMS", targets(
            ('bpc_beam_tilt_blrms_radians{dof=~"$dof",band=~"$band"}', "{{dof}} {{band}} Hz")),
            unit="radian", log=True,
            description="Band-limited RMS of the tilt, per band (Hz)."),
    ]),
    ("Requirement margin", [
        stat("Worst requirement ratio", targets(
            ('max(bpc_requirement_ratio{dof=~"$dof"})', "worst")), unit="none",
            thresholds=RED_ABOVE_1, w=6, h=8,
            description="Largest ratio of ASD to requirement over all DOFs: below 1 passes."),
        timeseries("Requirement ratio (ASD / requirement)", targets(
            ('bpc_requirement_ratio{dof=~"$dof"}', "{{dof}}")), unit="none", log=True,
            thresholds=RED_ABOVE_1, w=10,
            description="Per DOF, the largest ratio of the current ASD to the requirement "
                        "curve across its band. The red line at 1 is the requirement."),
        timeseries("Where the margin is worst", targets(
            ('bpc_requirement_worst_frequency_hertz{dof=~"$dof"}', "{{dof}}")), unit="hertz",
            log=True, w=8,
            description="Frequency of the largest ratio, per DOF (Hz)."),
    ]),
    ("Loop", [
        stat("Servo enabled", targets(("bpc_loop_enabled", "enabled")), mappings=OFF_ON,
             w=4),
        stat("Loop state", targets(("bpc_loop_state == 1", "{{state}}")), w=8,
             description="The present state of the servo.",
             thresholds=[{"color": "blue", "value": None}]),
        stat("Trips in range", targets(
            ("increase(bpc_loop_trips_total[$__range])", "trips")), w=4,
            thresholds=RED_ABOVE_0, unit="none"),
        timeseries("Loop state history", targets(
            ("bpc_loop_state", "{{state}}")), stepped=True, minv=0, maxv=1, w=8, h=4,
            description="1 while the servo is in that state."),
        timeseries("Trip rate", targets(
            (f"rate(bpc_loop_trips_total{R})", "trips")), unit="hertz", w=24, h=6,
            description="Servo trips per second (beam lost, saturation)."),
    ]),
    ("Piezo", [
        timeseries("Piezo commands", targets(
            ('bpc_piezo_command_volts{axis=~"$axis"}', "{{axis}}")), unit="volt", w=8,
            description="Last voltage per piezo axis (DAC readback or servo command)."),
        timeseries("Rail fraction", targets(
            ('bpc_piezo_rail_ratio{axis=~"$axis"}', "{{axis}}")), unit="percentunit",
            minv=0, maxv=1, thresholds=RAILS, w=8,
            description="Where each command sits between its rails: 0 at v_min, 1 at v_max."),
        timeseries("Clamped samples", targets(
            (f'rate(bpc_piezo_clamped_samples_total{{axis=~"$axis"}}{R})', "{{axis}}")),
            unit="hertz", w=8,
            description="Samples per second clamped at a rail."),
    ]),
    ("Devices", [
        stat("Up", targets((f"bpc_device_up{{{D}}}", "{{device}}")), mappings=UP_DOWN,
             w=12, thresholds=[{"color": "red", "value": None}, {"color": "green", "value": 1}]),
        table("Where the devices are", targets(
            (f"bpc_device_info{{{D}}}", "")), w=12, h=4),
        timeseries("Frame and sample rates", targets(
            (f"rate(bpc_device_frames_received_total{{{D}}}{R})", "{{device}} frames"),
            (f"rate(bpc_device_samples_total{{{D}}}{R})", "{{device}} samples")),
            unit="hertz", w=8,
            description="Frames and kept samples per second, per device (10 kHz boards)."),
        timeseries("Gaps and missing samples", targets(
            (f"rate(bpc_device_gaps_total{{{D}}}{R})", "{{device}} gaps"),
            (f"rate(bpc_device_missing_samples_total{{{D}}}{R})", "{{device}} missing samples"),
            (f"rate(bpc_device_overflow_samples_total{{{D}}}{R})", "{{device}} board overflow")),
            unit="hertz", w=8,
            description="Stream discontinuities and lost samples per second."),
        timeseries("Errors", targets(
            (f"rate(bpc_device_duplicate_frames_total{{{D}}}{R})", "{{device}} duplicates"),
            (f"rate(bpc_device_malformed_frames_total{{{D}}}{R})", "{{device}} malformed"),
            (f"rate(bpc_device_emergencies_total{{{D}}}{R})", "{{device}} emergencies"),
            (f"rate(bpc_device_bus_errors_total{{{D}}}{R})", "{{device}} bus errors"),
            (f"rate(bpc_device_timeouts_total{{{D}}}{R})", "{{device}} timeouts"),
            (f"rate(bpc_device_reconnects_total{{{D}}}{R})", "{{device}} reconnects")),
            unit="hertz", w=8,
            description="Error events per second, per device."),
    ]),
    ("Recorder", [
        stat("Recording", targets(("bpc_recorder_recording", "recording")), mappings=OFF_ON,
             w=4),
        stat("Files", targets(("bpc_recorder_files_total", "files")), w=4),
        stat("Drops and write errors in range", targets(
            ("increase(bpc_recorder_dropped_items_total[$__range])", "dropped"),
            ("increase(bpc_recorder_write_errors_total[$__range])", "write errors")),
            w=8, thresholds=RED_ABOVE_0, unit="none"),
        stat("Queue lag", targets(("bpc_recorder_queue_lag_seconds", "lag")), unit="s",
             w=8, thresholds=[{"color": "green", "value": None},
                              {"color": "orange", "value": 1}, {"color": "red", "value": 5}]),
        timeseries("Write rate", targets(
            (f"rate(bpc_recorder_written_bytes_total{R})", "bytes"),), unit="Bps", w=8),
        timeseries("Message rate", targets(
            (f"rate(bpc_recorder_messages_total{R})", "messages"),), unit="hertz", w=8),
        timeseries("Queue", targets(
            ("bpc_recorder_queue_depth", "depth (items)"),
            ("bpc_recorder_queue_lag_seconds", "lag (s)")), w=8,
            description="Items waiting for the writer thread, and the age of the oldest."),
        timeseries("Drops and write errors", targets(
            (f"rate(bpc_recorder_dropped_items_total{R})", "dropped"),
            (f"rate(bpc_recorder_write_errors_total{R})", "write errors")),
            unit="hertz", w=24, h=6),
    ]),
    ("Service", [
        stat("Uptime", targets(("bpc_uptime_seconds", "uptime")), unit="s", w=6),
        stat("Snapshot age", targets(("time() - bpc_snapshot_timestamp_seconds", "age")),
             unit="s", w=6,
             thresholds=[{"color": "green", "value": None}, {"color": "red", "value": 5}],
             description="How old the exported snapshot is (a stuck monitor shows here)."),
        table("Build", targets(("bpc_build_info", "")), w=12, h=4),
    ]),
]


def layout():
    panels = []
    y = 0
    for title, items in sections:
        r = row(title)
        r["id"] = _id()
        r["gridPos"].update({"x": 0, "y": y})
        panels.append(r)
        y += 1
        x, line_h = 0, 0
        for p in items:
            w, h = p["gridPos"]["w"], p["gridPos"]["h"]
            if x + w > 24:
                x, y, line_h = 0, y + line_h, 0
            p["id"] = _id()
            p["gridPos"].update({"x": x, "y": y})
            panels.append(p)
            x += w
            line_h = max(line_h, h)
        y += line_h
    return panels


def query_var(name, label, query, multi=True):
    return {
        "name": name, "label": label, "type": "query", "datasource": DS,
        "query": {"query": query, "refId": name}, "definition": query,
        "refresh": 2, "multi": multi, "includeAll": True, "allValue": ".*",
        "current": {"selected": True, "text": ["All"], "value": ["$__all"]},
        "sort": 1, "hide": 0,
    }


def custom_var(name, label, values):
    return {
        "name": name, "label": label, "type": "custom", "query": ",".join(values),
        "multi": True, "includeAll": True, "allValue": ".*",
        "current": {"selected": True, "text": ["All"], "value": ["$__all"]},
        "options": [], "hide": 0,
    }


dashboard = {
    "uid": "bpc-daqd",
    "title": "BPC DAQ (bpc-daqd)",
    "description": "Beam Pointing Control bench: beam position, BLRMS, requirement margins, "
                   "servo, piezos, device and recorder health, from bpc-daqd's /metrics.",
    "tags": ["bpc", "daq"],
    "schemaVersion": 39,
    "version": 1,
    "editable": True,
    "graphTooltip": 1,
    "refresh": "5s",
    "time": {"from": "now-15m", "to": "now"},
    "timezone": "utc",
    "annotations": {"list": []},
    "links": [],
    "templating": {"list": [
        {"name": "datasource", "label": "Prometheus", "type": "datasource",
         "query": "prometheus", "current": {}, "hide": 0, "refresh": 1, "regex": ""},
        custom_var("dof", "DOF", ["x", "y", "theta_y", "theta_x"]),
        query_var("band", "BLRMS band", "label_values(bpc_beam_shift_blrms_meters, band)"),
        query_var("axis", "Piezo axis", "label_values(bpc_piezo_command_volts, axis)"),
        query_var("device", "Device", "label_values(bpc_device_up, device)"),
    ]},
    "panels": layout(),
}

if __name__ == "__main__":
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpc-daqd.json")
    with open(out, "w") as f:
        json.dump(dashboard, f, indent=2)
        f.write("\n")
    print(out)
