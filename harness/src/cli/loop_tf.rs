//! `bpc loop tf`: calibrate, close the loops and measure them.

use std::process::ExitCode;

use bpc_harness::commission::Until;
use bpc_harness::commission::loop_step::{LoopResults, crossover_gain_margin};
use bpc_harness::report::format_number;

use super::commission::{RunArgs, run_until};

/// The loops of the bench.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: LoopCommand,
}

#[derive(Debug, clap::Subcommand)]
enum LoopCommand {
    /// Calibrate, then close the loops one at a time (each checked open first: a sine at its
    /// control point around the phase crossover) and measure the open-loop transfer function
    /// of each DOF: by swept sine at the error point (settling and integration cycles per
    /// point, from the procedure) and, for the tilts, by noise injection with coherence. Prints
    /// the UGF, phase margin and gain margin of each, and the worst deviation from the loop
    /// model. Exit code 0 when every verdict passes, 3 when one fails (a negative margin stops
    /// the run), 1 on an error.
    Tf(RunArgs),
}

/// Run `bpc loop`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let LoopCommand::Tf(run) = args.command;
    let done = run_until(run, None, Until::Loop)?;
    let path = done.dir.join("loop.json");
    if done.summary.is_some()
        && let Ok(text) = std::fs::read_to_string(&path)
    {
        let l: LoopResults = serde_json::from_str(&text)?;
        println!();
        println!(
            "{:<8} {:<12} {:>9} {:>9} {:>9}  worst |measured − model|",
            "DOF", "method", "UGF [Hz]", "PM [deg]", "GM [dB]"
        );
        for tf in l.checks.iter().chain(&l.swept_sine).chain(&l.noise) {
            let m = tf.measured_margins;
            println!(
                "{:<8} {:<12} {:>9} {:>9} {:>9}  {}",
                tf.dof,
                format!("{:?}", tf.method),
                m.map_or("-".into(), |m| format_number(m.ugf_hz)),
                m.map_or("-".into(), |m| format!("{:.1}", m.phase_margin_deg)),
                m.and_then(|m| m.gain_margin_db)
                    .or_else(|| crossover_gain_margin(tf).map(|g| g.0))
                    .map_or("-".into(), |g| format!("{g:.1}")),
                tf.worst_model_deviation()
                    .map_or("-".into(), |((db, _), (ph, _))| format!(
                        "{db:.2} dB, {ph:.1}°"
                    ))
            );
        }
        println!("loop results: {}", path.display());
    }
    Ok(done.exit_code())
}
