//! `bpc requirements derive` end to end: the binary writes exactly the shipped IMC-input
//! curves, takes explicit files, and reports bad input with file:line:column (exit 1) or a
//! missing input as a usage error (exit 2).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bpc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bpc"))
        .args(args)
        .output()
        .expect("run bpc")
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/requirements")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bpc-req-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const DOFS: [&str; 4] = ["x", "y", "theta_y", "theta_x"];

fn assert_same_as_shipped(out_dir: &Path) {
    for dof in DOFS {
        let name = format!("imc-{dof}.csv");
        let written = std::fs::read_to_string(out_dir.join(&name)).unwrap();
        let shipped = std::fs::read_to_string(fixtures().join(&name)).unwrap();
        assert!(written == shipped, "{name}: written and shipped differ");
    }
}

#[test]
fn derive_writes_the_shipped_imc_curves() {
    let out_dir = temp_dir("derive").join("new");
    let out = bpc(&[
        "requirements",
        "derive",
        "--itf-dir",
        fixtures().to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        stdout.contains("bench `virgo-lab`, γ_h = 670, γ_v = 340"),
        "{stdout}"
    );
    for dof in DOFS {
        let want = format!("wrote {}", out_dir.join(format!("imc-{dof}.csv")).display());
        assert!(stdout.contains(&want), "{stdout}");
    }
    assert!(stdout.contains("46 points, 10 … 10000 Hz"), "{stdout}");
    assert_same_as_shipped(&out_dir);
    std::fs::remove_dir_all(out_dir.parent().unwrap()).unwrap();
}

#[test]
fn derive_takes_explicit_files_and_a_bench_file() {
    // The ITF files copied under other names: the result names them in `source`, so only
    // the rows are compared with the shipped curves.
    let dir = temp_dir("explicit");
    let mut args = vec!["requirements".to_string(), "derive".to_string()];
    for dof in DOFS {
        let copy = dir.join(format!("my-{dof}.csv"));
        std::fs::copy(fixtures().join(format!("itf-{dof}.csv")), &copy).unwrap();
        args.push(format!("--itf-{}", dof.replace('_', "-")));
        args.push(copy.display().to_string());
    }
    let bench =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/benches/virgo-lab.toml");
    args.extend([
        "--bench".to_string(),
        bench.display().to_string(),
        "--out".to_string(),
        dir.display().to_string(),
    ]);
    let out = bpc(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for dof in DOFS {
        let name = format!("imc-{dof}.csv");
        let written = std::fs::read_to_string(dir.join(&name)).unwrap();
        let shipped = std::fs::read_to_string(fixtures().join(&name)).unwrap();
        let rows = |t: &str| {
            t.lines()
                .filter(|l| !l.starts_with('#'))
                .map(String::from)
                .collect::<Vec<_>>()
        };
        assert_eq!(rows(&written), rows(&shipped), "{name}");
        assert!(written.contains("from my-"), "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_bad_curve_file_is_an_error_with_file_line_and_column() {
    let dir = temp_dir("bad");
    for dof in DOFS {
        std::fs::copy(
            fixtures().join(format!("itf-{dof}.csv")),
            dir.join(format!("itf-{dof}.csv")),
        )
        .unwrap();
    }
    let bad = dir.join("itf-theta_x.csv");
    // The first row (10 Hz, line 8) made negative, whatever its value.
    let text = std::fs::read_to_string(&bad)
        .unwrap()
        .replacen("\n10,", "\n10,-", 1);
    std::fs::write(&bad, text).unwrap();
    let out_dir = dir.join("out");
    let out = bpc(&[
        "requirements",
        "derive",
        "--itf-dir",
        dir.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    let want = format!("{}:8:4: a value must be finite and positive", bad.display());
    assert!(err.contains(&want), "{err}");
    assert!(out.stdout.is_empty());
    assert!(!out_dir.exists(), "nothing is written on bad input");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_input_is_a_usage_error() {
    let dir = temp_dir("usage");
    let out = bpc(&["requirements", "derive", "--out", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("no ITF-input curve for x: give --itf-dir DIR"),
        "{err}"
    );
    let out = bpc(&["requirements", "derive"]);
    assert_eq!(out.status.code(), Some(2), "--out is required");
    std::fs::remove_dir_all(&dir).unwrap();
}
