//! Subcommands of `bpc`, one module each.

pub mod requirements;
pub mod sim;
pub mod theory;

use std::process::ExitCode;

/// Exit code: something went wrong (bad file, I/O, device).
pub const EXIT_ERROR: u8 = 1;
/// Exit code: the command line was not understood.
pub const EXIT_USAGE: u8 = 2;

/// The subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    Theory(theory::Args),
    Sim(sim::Args),
    Requirements(requirements::Args),
}

impl Command {
    /// Run the chosen subcommand.
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            Command::Theory(args) => theory::run(args),
            Command::Sim(args) => sim::run_command(args),
            Command::Requirements(args) => requirements::run(args),
        }
    }
}
