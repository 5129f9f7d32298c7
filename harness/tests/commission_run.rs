//! `bpc commission` end to end, as a crew runs it: the binary against the
//! embedded virtual bench (lockstep, in process), its exit code, its run
//! directory, and the numbers in it judged against independent derivations:
//! the bench file's truth (piezo gains), the exact optics theory (sensing
//! gains), the corrector file's design UGFs, the quadrants' noise in closed
//! form (front-end data of the bench file), and a re-judgement from the raw
//! MCAP files alone. Then the two ways a run must fail: a bench with loud
//! jitter (exit 3, the failing DOF and band named) and a loop with too much
//! gain (caught open, exit 3, stopped before acceptance).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bpc_daqd::recorder::read_raw;
use bpc_daqd::stream::Source;
use bpc_drivers::adc::codec::counts_to_volts;
use bpc_sim::bench::Bench;
use bpc_sim::theory::Theory;
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bpc"))
        .args(args)
        .current_dir(repo())
        .output()
        .expect("bpc runs")
}

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bpc-commission-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!("{}: {e}", path.display());
    }))
    .unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn verdict<'a>(verdicts: &'a Value, id: &str) -> &'a Value {
    verdicts["verdicts"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["id"] == id)
        .unwrap_or_else(|| panic!("no verdict {id}"))
}

fn within(got: f64, want: f64, rel: f64) -> bool {
    ((got - want) / want).abs() <= rel
}

/// A decoded RGB PNG.
fn pixels(path: &Path) -> (usize, Vec<[u8; 3]>) {
    let bytes = std::fs::read(path).unwrap();
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; dec.output_buffer_size().unwrap()];
    let info = dec.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (
        info.width as usize,
        buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    )
}

#[test]
fn the_default_run_passes_and_its_directory_holds_what_was_measured() {
    let dir = fresh("default");
    let out = bpc(&["commission", "--run-dir", dir.to_str().unwrap()]);
    let text = stdout(&out);
    println!("{text}");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("outcome: PASS"), "{text}");
    assert!(text.contains("s of wall time"), "{text}");

    // The run directory.
    for f in [
        "run.json",
        "procedure.toml",
        "bench.toml",
        "calibration.json",
        "loop.json",
        "acceptance.json",
        "verdicts.json",
        "junit.xml",
        "report.html",
        "report.md",
        "raw/closed-loop-truth.f64le",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let run = json(&dir.join("run.json"));
    assert_eq!(run["schema"], "bpc-run/1");
    assert_eq!(run["outcome"], "pass");
    let procedure = std::fs::read_to_string(dir.join("procedure.toml")).unwrap();
    assert_eq!(
        run["procedure_sha256"],
        bpc_harness::run_dir::sha256_hex(&procedure)
    );
    let verdicts = json(&dir.join("verdicts.json"));
    assert_eq!(verdicts["outcome"], "pass");
    let n = verdicts["verdicts"].as_array().unwrap().len();
    assert!(n > 60, "{n} verdicts");

    // Calibrated gains from the wire against the virtual bench's truth, within 1 %.
    let bench = Bench::virgo_lab();
    let plant = bench.plant.clone().unwrap();
    let cal = json(&dir.join("calibration.json"));
    let truth = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y].map(|a| a.gain_rad_per_v);
    for (i, want) in truth.iter().enumerate() {
        let got = cal["piezo_rad_per_v"][i][0].as_f64().unwrap();
        assert!(within(got, *want, 0.01), "piezo {i}: {got} vs {want}");
    }
    let theory = Theory::derive(&bench).sensing_matrix.0;
    for k in 0..4 {
        let got = cal["sensing_gain"][k][0].as_f64().unwrap();
        assert!(
            within(got, theory[k][k], 0.01),
            "sensing {k}: {got} vs {}",
            theory[k][k]
        );
    }
    // The actuators' dynamics against the bench file: first resonances (Pzt1 1.6 kHz, Pzt2
    // 1 kHz) within 2 % (the fit sees the zero-order hold's droop), and the hysteresis
    // plateau near the play model's `g·w·2h` (creep during the loop lowers it a few %).
    let axes = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y];
    for (i, spec) in axes.iter().enumerate() {
        let r = &cal["response"][i];
        let f = r["resonance_hz"].as_f64().unwrap();
        assert!(
            within(f, spec.resonance_hz, 0.02),
            "axis {i}: resonance {f} Hz"
        );
        let flat = r["flat_band_gain_rad_per_v"].as_f64().unwrap();
        let small = spec.gain_rad_per_v * (1.0 - spec.hysteresis_weight);
        assert!(
            within(flat, small, 0.03),
            "axis {i}: flat band {flat} vs {small}"
        );
        let h = cal["hysteresis"][i]["plateau_width_rad"].as_f64().unwrap();
        let model = spec.gain_rad_per_v * spec.hysteresis_weight * 2.0 * spec.hysteresis_v;
        assert!(
            within(h, model, 0.10),
            "axis {i}: hysteresis {h} vs {model}"
        );
    }
    let m = &cal["matrix"];
    let ratio =
        m["condition_number"].as_f64().unwrap() / m["theory_condition_number"].as_f64().unwrap();
    assert!(within(ratio, 1.0, 0.02), "condition number ratio {ratio}");
    // The report puts theory beside measurement.
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        md.contains("theory") && md.contains("measured/theory"),
        "{md}"
    );

    // The loops: measured UGFs within 10 % of the corrector file's design (the procedure's
    // limit) and close to the model's (below), and the measured open loop within 1 dB / 5° of
    // the model at every good point.
    let l = json(&dir.join("loop.json"));
    let design = [1.0, 1.0, 20.0, 20.0];
    for tf in l["swept_sine"].as_array().unwrap() {
        let dof = tf["dof"].as_str().unwrap();
        let d = ["x", "y", "theta_y", "theta_x"]
            .iter()
            .position(|n| *n == dof)
            .unwrap();
        let ugf = tf["measured_margins"]["ugf_hz"].as_f64().unwrap();
        assert!(within(ugf, design[d], 0.10), "{dof}: UGF {ugf}");
        // And the model's UGF (the design's within 2 %) within 3σ of the swept sine's estimate
        // (the lock-in's relative σ of |L| around the crossing over the slope of ln|L|) + 1 %
        // for what the model leaves out.
        let model_ugf = tf["model_margins"]["ugf_hz"].as_f64().unwrap();
        assert!(
            within(model_ugf, design[d], 0.02),
            "{dof}: model UGF {model_ugf}"
        );
        let pts: Vec<&Value> = tf["points"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["good"] == true)
            .collect();
        let above = pts
            .iter()
            .position(|p| p["frequency_hz"].as_f64().unwrap() >= ugf)
            .expect("points above the UGF")
            .max(1);
        let num = |p: &Value, k: &str| p[k].as_f64().unwrap();
        let (a, b) = (pts[above - 1], pts[above]);
        let slope = (num(b, "magnitude_db") - num(a, "magnitude_db"))
            / 20.0
            / (num(b, "frequency_hz") / num(a, "frequency_hz")).log10();
        let sigma = num(a, "relative_sigma").max(num(b, "relative_sigma")) / slope.abs();
        assert!(
            within(ugf, model_ugf, 3.0 * sigma + 0.01),
            "{dof}: UGF {ugf} vs the model's {model_ugf} ± {:.2} %",
            100.0 * (3.0 * sigma + 0.01)
        );
        let mut good = 0;
        for p in tf["points"].as_array().unwrap() {
            if p["good"] == true {
                good += 1;
                let (db, ph) = (
                    p["delta_db"].as_f64().unwrap(),
                    p["delta_phase_deg"].as_f64().unwrap(),
                );
                assert!(
                    db.abs() <= 1.0 && ph.abs() <= 5.0,
                    "{dof} at {}: {db} dB {ph}°",
                    p["frequency_hz"]
                );
            }
        }
        assert!(good >= 5, "{dof}: {good} good points");
    }
    assert_eq!(l["noise"].as_array().unwrap().len(), 2);

    // The low-frequency verdict judges the true beam (the truth trace), not the in-loop error.
    let acc = json(&dir.join("acceptance.json"));
    let trace = |label: &str, dof: &str| -> Value {
        acc["reports"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r["traces"].as_array().unwrap().iter())
            .find(|t| t["label"] == label && t["dof"] == dof)
            .cloned()
            .unwrap_or_else(|| panic!("no {label} trace of {dof}"))
    };
    for dof in ["x", "y", "theta_y", "theta_x"] {
        let v = verdict(&verdicts, &format!("accept.lf.{dof}"));
        assert_eq!(
            v["measured"],
            trace("truth", dof)["cumulative_rms"][0],
            "{dof}"
        );
    }

    // Sensing noise against the closed form of the quadrants' readout: per segment white
    // electronic noise, shot noise of its photocurrent and the ADC's quantisation, through
    // the normalisation (∂h/∂s_k = ±1/Σ at the centre) and the control matrix.
    let fe = plant.qpd_front_end;
    let q = 1.602_176_634e-19;
    let fs = plant.rate_hz;
    let lsb = counts_to_volts(1, 0);
    let mut mean = [[0.0f64; 4]; 2];
    let mut count = [0usize; 2];
    for entry in std::fs::read_dir(dir.join("raw/open-loop")).unwrap() {
        for b in read_raw(&entry.unwrap().path()).unwrap() {
            let k = match b.source {
                Source::Nf => 0,
                Source::Ff => 1,
                _ => continue,
            };
            for s in &b.samples {
                for c in 0..4 {
                    mean[k][c] += counts_to_volts(s[c], 0);
                }
                count[k] += 1;
            }
        }
    }
    let noise_of = |k: usize| -> f64 {
        let v = mean[k].map(|m| m / count[k] as f64);
        let sum: f64 = v.iter().sum();
        let e2: f64 = v
            .iter()
            .map(|&seg| {
                let shot =
                    2.0 * q * (seg / fe.transimpedance_v_per_a) * fe.transimpedance_v_per_a.powi(2);
                fe.electronic_noise_v_per_rthz.powi(2) + shot + lsb * lsb / 12.0 / (fs / 2.0)
            })
            .sum();
        e2.sqrt() / sum
    };
    let (nf_n, ff_n) = (noise_of(0), noise_of(1));
    let c = &cal["control_matrix"];
    for (d, dof) in [(2usize, "theta_y"), (3, "theta_x")] {
        let cm = |s: usize| c[d][s].as_f64().unwrap();
        let want = ((cm(0) * nf_n).powi(2)
            + (cm(1) * nf_n).powi(2)
            + (cm(2) * ff_n).powi(2)
            + (cm(3) * ff_n).powi(2))
        .sqrt();
        let t = trace("quadrant_noise", dof);
        let mut asd: Vec<f64> = t["asd"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        asd.sort_by(f64::total_cmp);
        let median = asd[asd.len() / 2];
        println!("{dof}: sensing noise median {median:e} rad/√Hz, closed form {want:e}");
        assert!(within(median, want, 0.10), "{dof}: {median} vs {want}");
        assert_eq!(
            verdict(&verdicts, &format!("accept.sensing.{dof}"))["outcome"],
            "pass"
        );
    }

    // The JUnit file validates against the JUnit schema.
    let schema = repo().join("harness/tests/data/junit.xsd");
    match Command::new("xmllint")
        .args(["--noout", "--schema"])
        .arg(&schema)
        .arg(dir.join("junit.xml"))
        .output()
    {
        Ok(o) => assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "xmllint missing on CI"
            );
            eprintln!("xmllint not found: schema validation skipped");
        }
        Err(e) => panic!("xmllint: {e}"),
    }

    // Figures are drawn: the open-loop curve's red and the true beam's green are in the
    // θy figure, the measured points' blue and the model's orange in a Bode plot.
    let (_, px) = pixels(&dir.join("figures/asd-theta_y.png"));
    let has = |px: &[[u8; 3]], c: [u8; 3]| px.iter().filter(|p| **p == c).count();
    assert!(has(&px, [214, 39, 40]) > 200, "open-loop curve");
    assert!(has(&px, [44, 160, 44]) > 200, "true-beam curve");
    let (_, px) = pixels(&dir.join("figures/bode-theta_y.png"));
    assert!(has(&px, [31, 119, 180]) > 50, "measured points");
    assert!(has(&px, [255, 127, 14]) > 200, "model curve");

    // `bpc report` draws the same report again; `bpc accept --from` re-judges the raw
    // records alone and reaches the same verdicts.
    let before = std::fs::read(dir.join("report.md")).unwrap();
    let png_before = std::fs::read(dir.join("figures/asd-x.png")).unwrap();
    let o = bpc(&["report", dir.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(std::fs::read(dir.join("report.md")).unwrap(), before);
    assert_eq!(
        std::fs::read(dir.join("figures/asd-x.png")).unwrap(),
        png_before
    );
    let o = bpc(&["accept", "--from", dir.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}\n{}",
        stdout(&o),
        String::from_utf8_lossy(&o.stderr)
    );
    let again = json(&dir.join("rejudged/verdicts.json"));
    let live: Vec<&Value> = verdicts["verdicts"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|v| v["step"] == "accept")
        .collect();
    let rejudged: Vec<&Value> = again["verdicts"].as_array().unwrap().iter().collect();
    assert_eq!(live, rejudged);

    // A calibration compared with itself differs nowhere.
    let o = bpc(&[
        "calibration",
        "diff",
        dir.to_str().unwrap(),
        dir.join("calibration.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stdout(&o));
    assert!(stdout(&o).contains("0 of "), "{}", stdout(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bpc commission OPTION FIXTURE` into a fresh run directory: it must exit 3 (a verdict
/// failed). Returns the directory, the summary and the verdicts.
fn failing_run(name: &str, option: &str, fixture: &str) -> (PathBuf, String, Value) {
    let dir = fresh(name);
    let file = repo().join(fixture);
    let out = bpc(&[
        "commission",
        option,
        file.to_str().unwrap(),
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    let text = stdout(&out);
    println!("{text}");
    assert_eq!(out.status.code(), Some(3), "{text}");
    let verdicts = json(&dir.join("verdicts.json"));
    (dir, text, verdicts)
}

#[test]
fn a_bench_with_loud_jitter_fails_acceptance_naming_the_dof_and_the_band() {
    let (dir, text, verdicts) = failing_run(
        "loud",
        "--bench",
        "fixtures/benches/virgo-lab-loud-jitter.toml",
    );
    assert!(
        text.contains("FAIL     accept.jitter.theta_y.100-1000hz"),
        "{text}"
    );
    let v = verdict(&verdicts, "accept.jitter.theta_y.100-1000hz");
    assert_eq!(v["outcome"], "fail");
    assert_eq!(v["worst_at"]["dof"], "theta_y");
    let f = v["worst_at"]["frequency_hz"].as_f64().unwrap();
    assert!((f - 143.0).abs() <= 3.0, "worst at {f} Hz");
    // Only the raised resonance fails: every other verdict passes.
    for v in verdicts["verdicts"].as_array().unwrap() {
        let id = v["id"].as_str().unwrap();
        if !id.starts_with("accept.jitter.theta_y") {
            assert_ne!(v["outcome"], "fail", "{id}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_loop_with_too_much_gain_is_caught_open_and_the_run_stops_before_acceptance() {
    let (dir, text, verdicts) = failing_run(
        "unstable",
        "--correctors",
        "fixtures/servo/too-much-gain-correctors.toml",
    );
    assert!(text.contains("stopped before acceptance"), "{text}");
    let v = verdict(&verdicts, "loop.check.theta_y.gain_margin");
    assert_eq!(v["outcome"], "fail");
    // Independent: the model's gain margin of the default corrector is 24 dB, and 25× is
    // 28 dB, so about −4 dB at the ~260-280 Hz phase crossover.
    let gm = v["measured"].as_f64().unwrap();
    assert!((-6.0..-1.0).contains(&gm), "gain margin {gm} dB");
    let f = v["worst_at"]["frequency_hz"].as_f64().unwrap();
    assert!((240.0..320.0).contains(&f), "crossover {f} Hz");
    assert!(!dir.join("acceptance.json").exists(), "acceptance ran");
    assert!(dir.join("report.html").exists());
    let run = json(&dir.join("run.json"));
    assert!(
        run["stopped_early"]
            .as_str()
            .unwrap()
            .contains("loop.check.theta_y")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_procedure_is_refused_before_any_device_with_file_line_column() {
    let dir = fresh("bad-procedure");
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(repo().join("fixtures/procedures/default.toml"))
        .unwrap()
        .replace(
            "amplitudes = [3e-6, 3e-6, 3e-6, 3e-6, 3e-6]",
            "amplitudes = [3e-6, 3e-6]",
        );
    let file = dir.join("bad.toml");
    std::fs::write(&file, &text).unwrap();
    let out = bpc(&[
        "commission",
        "--procedure",
        file.to_str().unwrap(),
        "--run-dir",
        dir.join("run").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let line = text
        .lines()
        .position(|l| l.starts_with("[loop.check.tilt]"))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!(
            "bad.toml:{line}:1: `[loop.check.tilt]`: `amplitudes`"
        )),
        "{err}"
    );
    assert!(
        !dir.join("run").exists(),
        "a run directory was made for a bad procedure"
    );
    let out = bpc(&["commission", "--no-such-option"]);
    assert_eq!(out.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_calibrations_and_the_loop_run_alone() {
    let dir = fresh("calibrate-psd");
    let out = bpc(&["calibrate", "psd", "-q", "--run-dir", dir.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = stdout(&out);
    assert!(
        text.contains("PSD: ") && text.contains("fit residual"),
        "{text}"
    );
    let cal = json(&dir.join("calibration.json"));
    assert_eq!(cal["parts"], serde_json::json!(["psd"]));
    assert!(!dir.join("loop.json").exists());
    let _ = std::fs::remove_dir_all(&dir);

    let dir = fresh("calibrate-sensing");
    let out = bpc(&[
        "calibrate",
        "sensing",
        "-q",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = stdout(&out);
    for want in [
        "first resonance",
        "condition number",
        "decoupling",
        "theory",
    ] {
        assert!(text.contains(want), "{want}: {text}");
    }
    let cal = json(&dir.join("calibration.json"));
    assert_eq!(
        cal["parts"],
        serde_json::json!(["psd", "actuators", "sensing", "response"])
    );
    assert!(!dir.join("loop.json").exists());
    let _ = std::fs::remove_dir_all(&dir);

    let dir = fresh("loop-tf");
    let out = bpc(&["loop", "tf", "-q", "--run-dir", dir.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = stdout(&out);
    assert!(
        text.contains("SweptSine") && text.contains("Noise"),
        "{text}"
    );
    assert!(dir.join("loop.json").exists());
    assert!(!dir.join("acceptance.json").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
