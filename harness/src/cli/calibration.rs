//! `bpc calibration diff A B`: compare two calibrations with their uncertainties.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use bpc_harness::calibration_diff::{Tolerances, diff};
use bpc_harness::commission::{CALIBRATION_VERSION, Calibration};

/// Calibration records (calibration.json of a run).
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: CalibrationCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CalibrationCommand {
    Diff(DiffArgs),
}

/// Compare two calibrations: a quantity with standard errors differs when
/// |a − b| > k·√(σa² + σb²); one without (matrices, voltages) when |a − b| > rel·max(|a|,|b|) + abs.
/// A JSON round trip is never a difference. Exit code 0 when nothing differs, 3 when something
/// does, 1 on an error.
#[derive(Debug, clap::Args)]
struct DiffArgs {
    /// The first calibration: a calibration.json, or a run directory holding one.
    a: PathBuf,
    /// The second.
    b: PathBuf,
    /// Standard errors allowed (k).
    #[arg(long, default_value_t = 3.0)]
    sigmas: f64,
    /// Relative tolerance of values without an uncertainty.
    #[arg(long, default_value_t = 1e-3)]
    relative: f64,
    /// Absolute tolerance added to it.
    #[arg(long, default_value_t = 0.0)]
    absolute: f64,
    /// Print every compared quantity, not only those that differ.
    #[arg(long)]
    all: bool,
}

fn load(path: &Path) -> anyhow::Result<Calibration> {
    let file = if path.is_dir() {
        path.join("calibration.json")
    } else {
        path.to_path_buf()
    };
    let text = std::fs::read_to_string(&file)
        .with_context(|| format!("cannot read the calibration {}", file.display()))?;
    let cal: Calibration = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a calibration record", file.display()))?;
    anyhow::ensure!(
        cal.version == CALIBRATION_VERSION,
        "{}: layout version {}, this bpc reads {CALIBRATION_VERSION}",
        file.display(),
        cal.version
    );
    Ok(cal)
}

/// Run `bpc calibration`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let CalibrationCommand::Diff(args) = args.command;
    let (a, b) = (load(&args.a)?, load(&args.b)?);
    let t = Tolerances {
        sigmas: args.sigmas,
        relative: args.relative,
        absolute: args.absolute,
    };
    let rows = diff(&a, &b, &t);
    let differing = rows.iter().filter(|c| c.differs).count();
    println!(
        "{:<40} {:>14} {:>14} {:>12} {:>12}",
        "quantity", "A", "B", "B − A", "allowed"
    );
    for c in rows.iter().filter(|c| args.all || c.differs) {
        println!(
            "{:<40} {:>14.6e} {:>14.6e} {:>12.3e} {:>12.3e}{}",
            c.name,
            c.a,
            c.b,
            c.difference,
            c.allowed,
            if c.differs { "  DIFFERS" } else { "" }
        );
    }
    println!("{differing} of {} quantities differ", rows.len());
    Ok(if differing > 0 {
        ExitCode::from(super::EXIT_ACCEPTANCE_FAILED)
    } else {
        ExitCode::SUCCESS
    })
}
