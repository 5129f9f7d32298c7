//! Subcommands of `bpc`, one module each.

pub mod accept;
pub mod calibrate;
pub mod calibration;
pub mod commission;
pub mod loop_tf;
pub mod progress;
pub mod report;
pub mod requirements;
pub mod sim;
pub mod theory;

use std::process::ExitCode;

/// Exit code: something went wrong (bad file, I/O, device).
pub const EXIT_ERROR: u8 = 1;
/// Exit code: the command line was not understood.
pub const EXIT_USAGE: u8 = 2;
/// Exit code: the run completed and a verdict failed.
pub const EXIT_ACCEPTANCE_FAILED: u8 = 3;

/// The subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    Theory(theory::Args),
    Sim(sim::Args),
    Requirements(requirements::Args),
    Commission(commission::Args),
    Accept(accept::Args),
    Report(report::Args),
    Calibration(calibration::Args),
    Calibrate(calibrate::Args),
    Loop(loop_tf::Args),
}

impl Command {
    /// Run the chosen subcommand.
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            Command::Theory(args) => theory::run(args),
            Command::Sim(args) => sim::run_command(args),
            Command::Requirements(args) => requirements::run(args),
            Command::Commission(args) => commission::run(args),
            Command::Accept(args) => accept::run(args),
            Command::Report(args) => report::run(args),
            Command::Calibration(args) => calibration::run(args),
            Command::Calibrate(args) => calibrate::run(args),
            Command::Loop(args) => loop_tf::run(args),
        }
    }
}
