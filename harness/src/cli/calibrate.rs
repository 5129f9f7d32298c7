//! `bpc calibrate psd | actuators | sensing`: the calibration sequences alone,
//! with their uncertainties and fit residuals.

use std::process::ExitCode;

use bpc_harness::commission::{AXES, Calibration, DOFS, Until};
use bpc_harness::report::format_number;

use super::commission::{RunArgs, run_until};

/// Calibrate the bench (the embedded virtual bench by default), writing a run directory with
/// calibration.json, the verdicts and a report. Each sequence runs what it needs first.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, clap::Subcommand)]
enum What {
    /// The PSD from known stage steps: metres of spot per normalised unit, its standard error
    /// and the fit's residual.
    Psd(RunArgs),
    /// The PSD, then each piezo axis: the staircase gain (rad/V) with its standard error and
    /// residual, the hysteresis loop, and the transfer function by swept sine (one setpoint
    /// per sample): flat-band gain and first resonance.
    Actuators(RunArgs),
    /// The PSD, the actuators, then the sensors: FF gains from a calibrated Pzt2 tilt, NF gains
    /// from a pure shift, the full 4×4 sensing matrix with its cross-couplings, the control
    /// matrix as its inverse (condition number), the driving matrix, the decoupling in dB, and
    /// the theory beside the measurement.
    Sensing(RunArgs),
}

/// Run `bpc calibrate`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (run, until) = match args.what {
        What::Psd(r) => (r, Until::Psd),
        What::Actuators(r) => (r, Until::Actuators),
        What::Sensing(r) => (r, Until::Sensing),
    };
    let done = run_until(run, None, until)?;
    if done.summary.is_some() {
        let path = done.dir.join("calibration.json");
        if let Ok(text) = std::fs::read_to_string(&path) {
            let cal: Calibration = serde_json::from_str(&text)?;
            println!();
            print_calibration(&cal);
            println!("calibration: {}", path.display());
        }
    }
    Ok(done.exit_code())
}

fn pm(v: (f64, f64)) -> String {
    format!("{} ± {}", format_number(v.0), format_number(v.1))
}

/// The calibration's numbers, part by part.
pub fn print_calibration(cal: &Calibration) {
    if cal.has("psd") {
        println!(
            "PSD: {} m per normalised unit (fit residual {} normalised)",
            pm(cal.psd_m_per_unit),
            format_number(cal.residuals.psd_normalised)
        );
    }
    if cal.has("actuators") {
        println!("piezo axes (staircase, mirror tilt per volt):");
        for (i, axis) in AXES.iter().enumerate() {
            let h = cal.hysteresis.get(i);
            println!(
                "  {axis}: {} rad/V, residual {} rad, hysteresis {}",
                pm(cal.piezo_rad_per_v[i]),
                format_number(cal.residuals.piezo_rad[i]),
                h.map_or("-".into(), |h| format!(
                    "{:.2} % of the span",
                    100.0 * h.width_fraction
                ))
            );
        }
    }
    if cal.has("response") {
        println!("piezo axes (swept sine, small signal):");
        for r in &cal.response {
            println!(
                "  {}: flat band {} rad/V, first resonance {} Hz (Q {})",
                AXES[r.axis],
                pm((r.flat_band_gain_rad_per_v, r.flat_band_gain_sigma_rad_per_v)),
                r.resonance_hz.map_or("-".into(), |f| format!("{f:.1}")),
                r.q.map_or("-".into(), |q| format!("{q:.1}"))
            );
        }
    }
    if cal.has("sensing") {
        println!("sensing gains (per m for x, y; per rad for θy, θx), theory beside:");
        for (k, dof) in DOFS.iter().enumerate() {
            println!(
                "  {dof}: {} (theory {}, ratio {:.4})",
                pm(cal.sensing_gain[k]),
                format_number(cal.sensing_gain_theory[k]),
                cal.sensing_gain[k].0 / cal.sensing_gain_theory[k]
            );
        }
        let m = &cal.matrix;
        println!(
            "sensing matrix condition number {:.4} (theory {:.4})",
            m.condition_number, m.theory_condition_number
        );
        println!("control matrix (DOF per normalised signal, NF h, NF v, FF h, FF v):");
        for (k, dof) in DOFS.iter().enumerate() {
            let row: Vec<String> = cal.control_matrix[k]
                .iter()
                .map(|v| format_number(*v))
                .collect();
            println!("  {dof:>8}: {}", row.join("  "));
        }
        println!("decoupling (off-diagonal terms of C·S_theory, dB):");
        for (k, dof) in DOFS.iter().enumerate() {
            let row: Vec<String> = m.decoupling_db[k]
                .iter()
                .enumerate()
                .map(|(j, v)| {
                    if j == k {
                        "      -".into()
                    } else {
                        format!("{v:7.1}")
                    }
                })
                .collect();
            println!("  {dof:>8}: {}", row.join(" "));
        }
    }
}
