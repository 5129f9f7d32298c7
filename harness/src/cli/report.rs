//! `bpc report RUN`: render the report of a run directory again.

use std::path::PathBuf;
use std::process::ExitCode;

use bpc_harness::commission::document;
use bpc_harness::report::write_report;
use bpc_harness::run_dir::RunDir;

/// Render the report of a run again from its files: RUN/report.html (self-contained),
/// RUN/report.md and RUN/figures/*.png|svg. The same run gives the same bytes.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run directory written by `bpc commission`.
    run: PathBuf,
}

/// Run `bpc report`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = RunDir::open(&args.run)?;
    let doc = document::build(&dir)?;
    let files = write_report(&doc, dir.path())?;
    println!("report:  {}", files.html.display());
    println!("summary: {}", files.markdown.display());
    Ok(ExitCode::SUCCESS)
}
