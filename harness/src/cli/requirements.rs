//! `bpc requirements`: requirement curves as data (derive the IMC-input curves).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use bpc_daq::requirements::{Dof, RequirementCurve};
use bpc_harness::requirements::{derive_imc, imc_file_name, itf_file_name};
use bpc_sim::bench::Bench;

/// Requirement curves (CSV with a metadata header, see fixtures/requirements/README.md).
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: RequirementsCommand,
}

#[derive(Debug, clap::Subcommand)]
enum RequirementsCommand {
    Derive(DeriveArgs),
}

/// Derive the IMC-input curves imc-x.csv, imc-y.csv, imc-theta_y.csv and imc-theta_x.csv
/// from the four ITF-input curves.
///
/// Per plane (paper §II.A), through the true inverse [[A', B'], [C', D']] of the bench's
/// shaping-optics ABCD matrix and its IMC filtering factors:
/// x_IMC = γ_h √((A' x)² + (B' θy)²), θy_IMC = γ_h √((C' x)² + (D' θy)²), and y, θx with γ_v
/// from the vertical ITF curves. Each plane's curves get a point at every frequency of its
/// shift or tilt curve inside the range both cover. The ITF curves are read from --itf-dir as
/// itf-x.csv, itf-y.csv, itf-theta_y.csv, itf-theta_x.csv, or each from its own option.
#[derive(Debug, clap::Args)]
struct DeriveArgs {
    /// Bench definition (TOML). Default: the embedded fixtures/benches/virgo-lab.toml.
    #[arg(long)]
    bench: Option<PathBuf>,
    /// Directory holding itf-x.csv, itf-y.csv, itf-theta_y.csv and itf-theta_x.csv.
    #[arg(long)]
    itf_dir: Option<PathBuf>,
    /// ITF-input curve of x (instead of ITF_DIR/itf-x.csv).
    #[arg(long)]
    itf_x: Option<PathBuf>,
    /// ITF-input curve of y (instead of ITF_DIR/itf-y.csv).
    #[arg(long)]
    itf_y: Option<PathBuf>,
    /// ITF-input curve of theta_y (instead of ITF_DIR/itf-theta_y.csv).
    #[arg(long)]
    itf_theta_y: Option<PathBuf>,
    /// ITF-input curve of theta_x (instead of ITF_DIR/itf-theta_x.csv).
    #[arg(long)]
    itf_theta_x: Option<PathBuf>,
    /// Directory to write the four IMC-input curves to (created if missing; files replaced).
    #[arg(long)]
    out: PathBuf,
}

/// Run `bpc requirements`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        RequirementsCommand::Derive(args) => derive(args),
    }
}

fn derive(args: DeriveArgs) -> anyhow::Result<ExitCode> {
    let bench = match &args.bench {
        Some(path) => Bench::load(path)?,
        None => Bench::virgo_lab(),
    };
    let explicit = [
        &args.itf_x,
        &args.itf_y,
        &args.itf_theta_y,
        &args.itf_theta_x,
    ];
    let mut paths = Vec::with_capacity(4);
    for (dof, given) in Dof::ALL.into_iter().zip(explicit) {
        let path = match (given, &args.itf_dir) {
            (Some(p), _) => p.clone(),
            (None, Some(dir)) => dir.join(itf_file_name(dof)),
            (None, None) => {
                eprintln!(
                    "error: no ITF-input curve for {dof}: give --itf-dir DIR (holding {}) or --itf-{}",
                    itf_file_name(dof),
                    dof.name().replace('_', "-")
                );
                return Ok(ExitCode::from(super::EXIT_USAGE));
            }
        };
        paths.push(path);
    }
    let curves = paths
        .iter()
        .map(|p| RequirementCurve::load(p))
        .collect::<Result<Vec<_>, _>>()?;
    let imc = derive_imc([&curves[0], &curves[1], &curves[2], &curves[3]], &bench)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    println!(
        "bpc requirements derive: bench `{}`, γ_h = {}, γ_v = {}",
        bench.name, bench.requirements.imc.gamma_h, bench.requirements.imc.gamma_v
    );
    for curve in &imc {
        let path: PathBuf = Path::new(&args.out).join(imc_file_name(curve.dof()));
        curve
            .write(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        let (low, high) = curve.frequency_range();
        println!(
            "wrote {} ({} {} in {} at {}, {} points, {low} … {high} Hz)",
            path.display(),
            curve.dof(),
            curve.quantity(),
            curve.unit(),
            curve.plane(),
            curve.points().len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
