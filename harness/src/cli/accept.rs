//! `bpc accept --from RUN`: judge a recorded run again, without devices.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use bpc_harness::commission::{self, AcceptanceResults, acceptance_plan};
use bpc_harness::procedure::Procedure;
use bpc_harness::requirements::{derive_imc, load_itf_dir, stand_in_itf};
use bpc_harness::run_dir::RunDir;
use bpc_harness::verdict::{Outcome, Verdict, overall};
use bpc_sim::bench::Bench;

use super::EXIT_ACCEPTANCE_FAILED;
use super::commission::print_summary;

/// Judge the acceptance records of a run again, from its raw MCAP files alone.
///
/// The records (closed loop with the true beam where the bench had one, open loop, the PSD
/// witness) are rebuilt from RUN/raw/ with the run's calibration, exactly as the loop computed
/// them, then judged: (a) low-frequency accuracy, (b) detection-band jitter against the
/// IMC-input curves, (c) sensing noise. The limits are the run's procedure's unless
/// --procedure gives others. Results go to OUT (default RUN/rejudged): verdicts.json,
/// junit.xml, acceptance.json. Exit code 0 pass, 3 a verdict failed, 1 error.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run directory written by `bpc commission`.
    #[arg(long = "from", value_name = "RUN")]
    from: PathBuf,
    /// Judge with this procedure's `[accept]` limits instead of the run's.
    #[arg(long)]
    procedure: Option<PathBuf>,
    /// Directory with the ITF-input curves itf-x.csv … itf-theta_x.csv (default: the shipped
    /// stand-ins); the IMC-input curves are derived with the run's bench.
    #[arg(long)]
    requirements: Option<PathBuf>,
    /// Where to write the results (default: RUN/rejudged).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Run `bpc accept`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let run = RunDir::open(&args.from)?;
    let bench_path = run.join("bench.toml");
    let bench = Bench::load(&bench_path)?;
    let procedure = match &args.procedure {
        Some(p) => Procedure::load(p)?,
        None => Procedure::load(&run.join("procedure.toml"))?,
    };
    let itf = match &args.requirements {
        Some(dir) => load_itf_dir(dir)?,
        None => stand_in_itf(),
    };
    let curves = derive_imc([&itf[0], &itf[1], &itf[2], &itf[3]], &bench)?;
    let plan = acceptance_plan(&procedure, &bench);
    let results: AcceptanceResults = commission::rejudge(&run, &plan, &curves)
        .with_context(|| format!("re-judging {}", args.from.display()))?;
    let verdicts: Vec<Verdict> = results
        .reports
        .iter()
        .flat_map(|r| r.verdicts.iter().cloned())
        .collect();
    let out_dir = args.out.unwrap_or_else(|| args.from.join("rejudged"));
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let out = RunDir::create(&out_dir)?;
    out.write_json("acceptance.json", &results)?;
    commission::write_verdicts(
        &out,
        &format!("bpc accept --from {}", args.from.display()),
        &verdicts,
    )?;
    print_summary(&verdicts, None);
    println!();
    println!("results: {}", out_dir.display());
    let outcome = overall(&verdicts);
    println!("outcome: {}", outcome.name().to_uppercase());
    Ok(match outcome {
        Outcome::Fail => ExitCode::from(EXIT_ACCEPTANCE_FAILED),
        _ => ExitCode::SUCCESS,
    })
}
