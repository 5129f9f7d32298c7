//! The running `bpc-daqd` process over real HTTP (a hand-written HTTP/1.1
//! client on `std::net::TcpStream`): it binds the loopback address it prints
//! (port 0 gives a free port, printed as bound); `/healthz` is 200 once data
//! flows; `/status` is JSON with the four devices up and the recorder
//! recording; `/metrics` is the Prometheus text format with
//! `bpc_device_up{device="nf"} 1`; `POST /recording/stop` finishes the file
//! (complete per `inspect`, `/status` says not recording) and `POST
//! /recording/start` opens a new one; an unknown route is 404, `GET` on a POST
//! route 405. The default address is loopback.

mod cli_support;

use std::time::Duration;

use bpc_daqd::recorder::inspect;
use cli_support::{Daqd, http, temp_dir};

const START: Duration = Duration::from_secs(60);
const LINE: Duration = Duration::from_secs(10);

#[test]
fn the_http_api_of_the_running_service() {
    let dir = temp_dir("http");
    let record_dir = dir.join("recordings");
    let mut d = Daqd::spawn(
        &dir,
        &[
            "--listen",
            "127.0.0.1:0",
            "--record-dir",
            record_dir.to_str().unwrap(),
            "--status-every-s",
            "0.2",
        ],
    );
    let addr = d.wait_listening(START);
    assert!(addr.ip().is_loopback(), "{addr}");
    assert_ne!(addr.port(), 0, "the printed address is the bound one");
    let up = d.wait_status(
        "a status line with the four devices up and a file recording",
        START,
        |s| s.devices == 4 && s.devices_up == 4 && s.messages > 0 && s.file.is_some(),
    );
    let first = up.file.clone().unwrap();
    assert!(first.starts_with(&record_dir), "{first:?}");

    let r = http(addr, "GET", "/healthz");
    assert_eq!((r.status, r.body.as_str()), (200, "ok\n"));

    let r = http(addr, "GET", "/status");
    assert_eq!(r.status, 200);
    assert!(
        r.header("content-type")
            .is_some_and(|c| c.starts_with("application/json")),
        "{:?}",
        r.headers
    );
    let s = r.json();
    assert_eq!(s["service"]["bench"], "virgo-lab", "{s:#}");
    let devices = s["snapshot"]["devices"].as_array().expect("devices");
    let names: Vec<&str> = devices
        .iter()
        .map(|d| d["source"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["nf", "ff", "psd", "dac"]);
    for dev in devices {
        assert_eq!(dev["up"], true, "{dev:#}");
        // The DAC's count is its readback, which the servo's setpoints can
        // starve at first (see cli_crash.rs): only the ADC boards must have samples.
        if dev["source"] != "dac" {
            assert!(dev["samples_total"].as_u64().unwrap() > 0, "{dev:#}");
        }
    }
    let recorder = &s["snapshot"]["recorder"];
    assert_eq!(recorder["recording"], true, "{recorder:#}");
    assert_eq!(
        recorder["file"].as_str(),
        Some(first.to_str().unwrap()),
        "{recorder:#}"
    );
    assert!(
        !s["identities"].as_array().unwrap().is_empty(),
        "{:#}",
        s["identities"]
    );

    let r = http(addr, "GET", "/metrics");
    assert_eq!(r.status, 200);
    let content_type = r.header("content-type").unwrap_or_default();
    assert!(
        content_type.starts_with("text/plain; version=0.0.4"),
        "{content_type}"
    );
    assert_eq!(content_type, bpc_daqd::metrics::CONTENT_TYPE);
    // The sample value is a float (prometheus-client writes gauges as `1.0`).
    for dev in ["nf", "ff", "psd", "dac"] {
        let series = format!("bpc_device_up{{device=\"{dev}\"}} ");
        let value = r
            .body
            .lines()
            .find_map(|l| l.strip_prefix(&series))
            .unwrap_or_else(|| panic!("/metrics lacks `{series}`:\n{}", r.body));
        assert_eq!(value.parse::<f64>(), Ok(1.0), "{series}{value}");
    }

    // Stop: the file is finished, nothing is open.
    let r = http(addr, "POST", "/recording/stop");
    assert_eq!(
        (r.status, r.json()),
        (200, serde_json::json!({"recording": false}))
    );
    d.wait_status("a status line without a file after the stop", LINE, |s| {
        s.file.is_none()
    });
    let s = http(addr, "GET", "/status").json();
    let recorder = &s["snapshot"]["recorder"];
    assert_eq!(recorder["recording"], false, "{recorder:#}");
    assert!(recorder["file"].is_null(), "{recorder:#}");
    let i = inspect(&first).unwrap();
    assert!(i.complete && i.has_summary && i.has_chunk_index, "{i:?}");
    assert!(i.messages > 0);

    // Start: a new file.
    let r = http(addr, "POST", "/recording/start");
    assert_eq!(
        (r.status, r.json()),
        (200, serde_json::json!({"recording": true}))
    );
    let again = d.wait_status("a status line with a new file", LINE, |s| {
        s.file.as_ref().is_some_and(|f| *f != first)
    });
    let second = again.file.unwrap();
    assert!(second.starts_with(&record_dir), "{second:?}");
    let s = http(addr, "GET", "/status").json();
    assert_eq!(s["snapshot"]["recorder"]["recording"], true);
    assert_eq!(s["snapshot"]["recorder"]["files_total"], 2, "{s:#}");

    // Routes that do not exist, methods that do not fit.
    assert_eq!(http(addr, "GET", "/nope").status, 404);
    assert_eq!(http(addr, "GET", "/recording/stop").status, 405);
    assert_eq!(http(addr, "GET", "/recording/start").status, 405);
    assert_eq!(http(addr, "POST", "/status").status, 405);

    // SIGTERM finishes the second file too.
    d.terminate();
    let (status, rest) = d.wait_exit(Duration::from_secs(30));
    assert_eq!(status.code(), Some(0), "{}", d.stderr());
    let recorded: Vec<&str> = rest
        .iter()
        .filter_map(|l| l.strip_prefix("recorded "))
        .collect();
    assert_eq!(
        recorded,
        [first.to_str().unwrap(), second.to_str().unwrap()],
        "{rest:#?}"
    );
    assert!(inspect(&second).unwrap().complete);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Without --listen the service binds 127.0.0.1:9187 (or, when another
/// process holds that port, says it cannot listen there): loopback either way.
#[test]
fn the_default_address_is_loopback() {
    let dir = temp_dir("default-listen");
    let record_dir = dir.join("recordings");
    let mut d = Daqd::spawn(
        &dir,
        &[
            "--record-dir",
            record_dir.to_str().unwrap(),
            "--status-every-s",
            "0",
            "--duration-s",
            "0.5",
        ],
    );
    let (status, lines) = d.wait_exit(START);
    let stderr = d.stderr();
    match status.code() {
        Some(0) => assert!(
            lines
                .iter()
                .any(|l| l.contains("listening on http://127.0.0.1:9187 ")),
            "{lines:#?}"
        ),
        Some(1) => assert!(
            stderr.contains("cannot listen on 127.0.0.1:9187"),
            "{stderr}"
        ),
        other => panic!("exit {other:?}: {lines:#?}\n{stderr}"),
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
