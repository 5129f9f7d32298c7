//! `bpc-daqd`'s command line and configuration as a process sees them: a bad
//! configuration (unknown key, bad selector, missing file, missing referenced
//! file, value out of range, requirement curve for the wrong DOF) is reported
//! on stderr as `file:line:col: what is wrong` with exit code 1 and nothing
//! started (no HTTP line on stdout, no recording directory); usage errors exit
//! 2, `--help` and `--version` exit 0; the shipped `fixtures/daq/*.toml` load.

mod cli_support;

use std::path::Path;
use std::process::{Command, Output};

use bpc_daqd::config::Config;
use bpc_drivers::selector::Selector;
use cli_support::{BIN, fixture, temp_dir};
use expect_test::{Expect, expect};

/// Runs `bpc-daqd --config DIR/daq.toml` with `text` as that file, expecting
/// it to refuse: exit code 1, nothing started. Returns stderr with DIR
/// written as `$DIR`.
fn refused(name: &str, text: &str) -> String {
    let dir = temp_dir(name);
    let config = dir.join("daq.toml");
    std::fs::write(&config, text).unwrap();
    let record_dir = dir.join("recordings");
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&config)
        .args(["--listen", "127.0.0.1:0", "--duration-s", "5"])
        .arg("--record-dir")
        .arg(&record_dir)
        .current_dir(&dir)
        .output()
        .expect("run bpc-daqd");
    let stderr = check_refused(&out, &dir);
    assert!(
        !record_dir.exists(),
        "a refused configuration created the recording directory"
    );
    std::fs::remove_dir_all(&dir).unwrap();
    stderr
}

fn check_refused(out: &Output, dir: &Path) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "exit code; stdout: {stdout}\nstderr: {stderr}"
    );
    assert!(stdout.is_empty(), "nothing may start; stdout: {stdout}");
    stderr.replace(&dir.display().to_string(), "$DIR")
}

fn check(name: &str, text: &str, expected: Expect) {
    expected.assert_eq(&refused(name, text));
}

#[test]
fn an_unknown_key_is_named_where_it_is() {
    check(
        "unknown-key",
        "[recording]\nmax_file_gb = 3\n",
        expect![[r#"
            error: $DIR/daq.toml:2:1: unknown field `max_file_gb`, expected one of `dir`, `autostart`, `max_file_mb`, `max_file_minutes`, `flush_interval_s`, `queue_capacity`
        "#]],
    );
}

#[test]
fn a_bad_selector_lists_the_accepted_forms() {
    check(
        "bad-selector",
        "[devices]\nnf = \"sockcan:vcan0\"\n",
        expect![[r#"
            error: $DIR/daq.toml:2:6: `devices.nf`: bad transport selector `sockcan:vcan0`: unknown scheme `sockcan`; accepted forms: socketcan:IFACE (or just canN/vcanN), loopback:NAME, serial:PATH@BAUD, tcp:HOST:PORT
        "#]],
    );
}

#[test]
fn a_serial_selector_for_a_can_board_is_refused() {
    check(
        "serial-selector",
        "[devices]\nnf = \"loopback:a\"\nff = \"serial:/dev/ttyUSB0@115200\"\n",
        expect![[r#"
            error: $DIR/daq.toml:3:6: `devices.ff` = `serial:/dev/ttyUSB0@115200`: the ff board is on CAN; name a CAN bus (socketcan:IFACE or loopback:NAME)
        "#]],
    );
}

#[test]
fn a_missing_referenced_file_is_named() {
    check(
        "missing-bench",
        "[bench]\nvirtual = true\nfile = \"nope.toml\"\n",
        expect![[r#"
            error: $DIR/daq.toml:3:8: `bench.file`: cannot read $DIR/nope.toml: No such file or directory (os error 2)
        "#]],
    );
}

#[test]
fn a_value_out_of_range_is_refused() {
    check(
        "samples-per-frame",
        "[acquisition]\nrate_hz = 10000\nsamples_per_frame = 9\n",
        expect![[r#"
            error: $DIR/daq.toml:3:21: `acquisition.samples_per_frame` = 9: must be 1 … 4
        "#]],
    );
}

#[test]
fn the_servo_only_runs_at_the_loop_rate() {
    check(
        "servo-rate",
        "[acquisition]\nrate_hz = 1000\ndecimated_rate_hz = 100\n[servo]\nenabled = true\n",
        expect![[r#"
            error: $DIR/daq.toml: `servo.enabled` needs `acquisition.rate_hz` at the bench's loop rate (10000 Hz), the rate the correctors are designed for; found 1000 Hz
        "#]],
    );
}

#[test]
fn a_flush_interval_out_of_range_is_refused() {
    check(
        "flush-interval",
        "[recording]\n  flush_interval_s = 0.001\n",
        expect![[r#"
            error: $DIR/daq.toml:2:22: `recording.flush_interval_s` = 0.001 s: must be within 0.05 … 60 s
        "#]],
    );
}

#[test]
fn a_requirement_curve_for_the_wrong_dof_is_refused() {
    let dir = temp_dir("wrong-dof");
    // The y curve, copied beside the configuration, named for x.
    std::fs::copy(fixture("requirements/imc-y.csv"), dir.join("imc-y.csv")).unwrap();
    let config = dir.join("daq.toml");
    std::fs::write(
        &config,
        "[requirements]\ny = \"imc-y.csv\"\nx = \"imc-y.csv\"\n",
    )
    .unwrap();
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&config)
        .args(["--listen", "127.0.0.1:0", "--duration-s", "5"])
        .arg("--record-dir")
        .arg(dir.join("recordings"))
        .output()
        .unwrap();
    let stderr = check_refused(&out, &dir);
    assert!(!dir.join("recordings").exists());
    expect![[r#"
        error: $DIR/daq.toml:3:5: `requirements.x`: the curve is for DOF `y`, not `x`
    "#]]
    .assert_eq(&stderr);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_syntax_error_is_placed() {
    check(
        "syntax",
        "[service]\nlisten = \"127.0.0.1:9187\"\nupdate_interval_s = \n",
        expect![[r#"
            error: $DIR/daq.toml:3:21: string values must be quoted, expected literal string
        "#]],
    );
}

#[test]
fn a_missing_configuration_file_is_named() {
    let out = Command::new(BIN)
        .args(["--config", "/nonexistent.toml", "--listen", "127.0.0.1:0"])
        .args(["--duration-s", "5"])
        .output()
        .unwrap();
    let stderr = check_refused(&out, Path::new("/nonexistent-dir"));
    expect![[r#"
        error: /nonexistent.toml: cannot read the configuration file: No such file or directory (os error 2)
    "#]].assert_eq(&stderr);
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

#[test]
fn usage_errors_exit_2() {
    for args in [
        &["--bogus"][..],
        &["--listen", "not-an-address"],
        &["--duration-s", "soon"],
        &["recover"],
        &["inspect"],
        &["inspect", "a.mcap", "b.mcap"],
        &["frobnicate", "x"],
        &["--config"],
    ] {
        let out = run(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(out.stdout.is_empty(), "{args:?}");
        assert!(stderr.starts_with("error: "), "{args:?}: {stderr}");
    }
}

#[test]
fn help_and_version_exit_0() {
    let out = run(&["--help"]);
    assert_eq!(out.status.code(), Some(0));
    let help = String::from_utf8(out.stdout).unwrap();
    for word in [
        "--config",
        "--listen",
        "--record-dir",
        "--duration-s",
        "--status-every-s",
        "recover",
        "inspect",
        "127.0.0.1:9187",
    ] {
        assert!(help.contains(word), "--help lacks {word}: {help}");
    }
    for sub in ["recover", "inspect"] {
        let out = run(&[sub, "--help"]);
        assert_eq!(out.status.code(), Some(0), "{sub} --help");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"));
    }
    let out = run(&["--version"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("bpc-daqd "));
}

#[test]
fn inspect_and_recover_of_a_missing_or_foreign_file_exit_1() {
    let dir = temp_dir("foreign");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    for args in [
        vec!["inspect".to_string(), "/nonexistent.mcap".into()],
        vec!["inspect".to_string(), junk.display().to_string()],
        vec!["recover".to_string(), junk.display().to_string()],
    ] {
        let out = Command::new(BIN).args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.starts_with("error: "), "{args:?}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_shipped_configurations_load() {
    let vcan = Config::load(&fixture("daq/vcan.toml")).unwrap();
    assert!(!vcan.bench.virtual_bench);
    assert!(!vcan.servo.enabled);
    let vcan0 = Selector::SocketCan {
        interface: "vcan0".into(),
    };
    assert!(vcan.devices.iter().all(|d| d.as_ref() == Some(&vcan0)));
    assert!(vcan.requirements.iter().all(Option::is_some));
    assert!(vcan.service.listen.ip().is_loopback());

    let file = Config::load(&fixture("daq/virtual.toml")).unwrap();
    let built_in = Config::virtual_default();
    for c in [&file, &built_in] {
        assert!(c.bench.virtual_bench);
        assert!(c.servo.enabled);
        assert!(c.devices.iter().all(Option::is_some));
        assert!(c.requirements.iter().all(Option::is_some));
        assert_eq!(c.service.listen.to_string(), "127.0.0.1:9187");
    }
    // The embedded configuration is the file, read from disk or not.
    assert_eq!(file.acquisition, built_in.acquisition);
    assert_eq!(file.devices, built_in.devices);
    assert_eq!(file.service.listen, built_in.service.listen);
    assert_eq!(
        file.recording.flush_interval,
        built_in.recording.flush_interval
    );
    // The same curves, from disk or embedded.
    let curves = |c: &Config| {
        c.requirements
            .iter()
            .map(|r| r.as_ref().map(|r| (r.dof(), r.points().to_vec())))
            .collect::<Vec<_>>()
    };
    assert_eq!(curves(&file), curves(&built_in));
}
