//! The vcan suite's commissioning run, two processes over kernel SocketCAN:
//! `bpc sim serve --bus socketcan:vcan0 --serial-dir TMP` (vcan0, or
//! `BPC_VCAN_IFACE`) serves the paper's bench in lockstep, and
//! `bpc commission --bus socketcan:vcan0 --serial-dir TMP` runs the crew's
//! whole flow against it with the short procedure
//! (`fixtures/procedures/vcan-short.toml`: the guest has one CPU). Exit code 0,
//! every verdict of the run directory passing, the calibrated piezo gains
//! within 1 % of the bench file's, the measured UGFs within 10 % of the
//! corrector file's design (20 Hz tilt, 1 Hz shift). Run by `ci/vcan.sh`:
//!
//! ```text
//! ci/vcan.sh (or, where vcan exists: cargo test --workspace --test vcan_commission)
//! ```

mod bench_scenarios;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bench_scenarios::Serve;
use bpc_sim::bench::Bench;
use serde_json::Value;

fn iface() -> String {
    std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// A run that hangs fails here, with what it printed, instead of at the
/// guest's timeout (`VCAN_TIMEOUT`, 1200 s by default). Not a speed limit:
/// the run takes 4 to 7 minutes in the guest, depending on the host's load.
const HANG: Duration = Duration::from_secs(900);

#[test]
fn bpc_commission_passes_against_bpc_sim_serve_over_vcan() {
    let tmp = std::env::temp_dir().join(format!("bpc-vcan-commission-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let bus = format!("socketcan:{}", iface());
    let serve = Serve::start(&["--bus", &bus, "--serial-dir", tmp.to_str().unwrap()]);
    assert!(
        serve.announced.iter().any(|l| l.contains("stage-shot")),
        "{:?}",
        serve.announced
    );

    let run = tmp.join("run");
    let procedure = repo().join("fixtures/procedures/vcan-short.toml");
    let wall = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_bpc"))
        .args(["commission", "--bus", &bus, "--serial-dir"])
        .arg(&tmp)
        .arg("--procedure")
        .arg(&procedure)
        .arg("--run-dir")
        .arg(&run)
        .current_dir(repo())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start bpc commission");
    // Its output, read to the end (the pipes close when it exits); its
    // progress lines (stderr) shown as they come, past the test harness's
    // capture (a run of minutes in the guest says where it is).
    let (tx, rx) = std::sync::mpsc::channel();
    let mut stdout_pipe = child.stdout.take().unwrap();
    let stderr_pipe = child.stderr.take().unwrap();
    let out_tx = tx.clone();
    std::thread::spawn(move || {
        let mut text = String::new();
        let _ = stdout_pipe.read_to_string(&mut text);
        let _ = out_tx.send((0, text));
    });
    std::thread::spawn(move || {
        let mut text = String::new();
        for line in BufReader::new(stderr_pipe).lines().map_while(Result::ok) {
            let _ = writeln!(std::io::stderr(), "  bpc commission: {line}");
            text.push_str(&line);
            text.push('\n');
        }
        let _ = tx.send((1, text));
    });
    let mut out = [String::new(), String::new()];
    let mut hung = false;
    for _ in 0..2 {
        let (k, text) = match rx.recv_timeout(HANG.saturating_sub(wall.elapsed())) {
            Ok(got) => got,
            Err(_) => {
                // Killed, it closes its pipes: what it said comes out.
                hung = true;
                let _ = child.kill();
                rx.recv().unwrap()
            }
        };
        out[k] = text;
    }
    assert!(
        !hung,
        "bpc commission did not finish within {HANG:?}:\n{}\n{}",
        out[0], out[1]
    );
    let status = child.wait().unwrap();
    let [stdout, stderr] = out;
    println!("{stdout}");
    let _ = writeln!(
        std::io::stderr(),
        "bpc commission over {bus}: {:.1} s of wall time",
        wall.elapsed().as_secs_f64()
    );
    assert_eq!(status.code(), Some(0), "{stdout}\n{stderr}");

    // Every verdict passes.
    let verdicts = json(&run.join("verdicts.json"));
    assert_eq!(verdicts["outcome"], "pass", "{stdout}");
    let all = verdicts["verdicts"].as_array().unwrap();
    assert!(all.len() > 60, "{} verdicts", all.len());
    for v in all {
        assert_eq!(v["outcome"], "pass", "{v}");
    }
    let info = json(&run.join("run.json"));
    assert!(info["seed"].is_null(), "{info}");
    assert!(info["rig"].as_str().unwrap().contains(&bus), "{info}");
    assert!(!run.join("raw/closed-loop-truth.f64le").exists());

    // The calibrated piezo gains within 1 % of the bench file's.
    let plant = Bench::virgo_lab().plant.unwrap();
    let truth = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y].map(|a| a.gain_rad_per_v);
    let cal = json(&run.join("calibration.json"));
    for (i, want) in truth.iter().enumerate() {
        let got = cal["piezo_rad_per_v"][i][0].as_f64().unwrap();
        assert!(
            ((got - want) / want).abs() <= 0.01,
            "piezo {i}: {got} vs {want}"
        );
    }
    // The measured UGFs within 10 % of the design: 20 Hz tilt, 1 Hz shift.
    let l = json(&run.join("loop.json"));
    let swept = l["swept_sine"].as_array().unwrap();
    assert_eq!(swept.len(), 4);
    for tf in swept {
        let dof = tf["dof"].as_str().unwrap();
        let design = if dof.starts_with("theta") { 20.0 } else { 1.0 };
        let ugf = tf["measured_margins"]["ugf_hz"].as_f64().unwrap();
        assert!(
            ((ugf - design) / design).abs() <= 0.10,
            "{dof}: UGF {ugf} Hz, design {design} Hz"
        );
    }

    // Stop the server.
    let status = serve.stop();
    println!("bpc sim serve stopped: {status:?}");
    let _ = std::fs::remove_dir_all(&tmp);
}
