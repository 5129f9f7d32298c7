//! `bpc theory`: every quantity the optics core derives for a bench.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use bpc_sim::bench::Bench;
use bpc_sim::optics::abcd::PerPlane;
use bpc_sim::optics::sensing::ControlMatrix;
use bpc_sim::theory::{Gain, LinearRange, Theory};

/// Print the theoretical sensing, Gouy phases, gains and requirements of a bench.
///
/// Everything is derived from the bench geometry (nothing is copied from the
/// paper): image and focal-plane distances, K_NF and K_FF, spots on both
/// quadrants, leaks of the geometry as built, sensing gains in the gap-less limit
/// and exactly with the gap, linear ranges, the theoretical control matrix, and
/// the requirement arithmetic. The table shows µm/µrad; `--json` gives SI units.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Bench definition (TOML). Default: the paper's bench, fixtures/benches/virgo-lab.toml (embedded).
    bench: Option<PathBuf>,
    /// Print JSON (SI units) instead of the table.
    #[arg(long)]
    json: bool,
}

/// Run `bpc theory`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (bench, source) = match &args.bench {
        Some(path) => (Bench::load(path)?, path.display().to_string()),
        None => (Bench::virgo_lab(), "embedded virgo-lab.toml".to_string()),
    };
    let theory = Theory::derive(&bench);
    if args.json {
        let text = serde_json::to_string_pretty(&theory).context("serialising the theory")?;
        println!("{text}");
    } else {
        print!("{}", render(&theory, &source));
    }
    Ok(ExitCode::SUCCESS)
}

const UM: f64 = 1e6;

fn opt(v: Option<f64>, scale: f64) -> String {
    v.map_or_else(|| "none".to_string(), |v| format!("{:.1}", v * scale))
}

struct Table {
    out: String,
}

impl Table {
    fn heading(&mut self, title: &str) {
        let _ = writeln!(
            self.out,
            "\n{title:<50} {:>17} {:>17}",
            "horizontal", "vertical"
        );
    }

    fn row(&mut self, label: &str, unit: &str, v: PerPlane<String>) {
        let _ = writeln!(self.out, "  {label:<40} {unit:>7} {:>17} {:>17}", v.x, v.y);
    }

    fn num(&mut self, label: &str, unit: &str, v: PerPlane<f64>, scale: f64, digits: usize) {
        let f = |x: f64| format!("{:.*}", digits, x * scale);
        self.row(
            label,
            unit,
            PerPlane {
                x: f(v.x),
                y: f(v.y),
            },
        );
    }

    fn gains(&mut self, what: &str, unit: &str, g: PerPlane<Gain>, readout: &str) {
        let pick = |f: fn(&Gain) -> f64| PerPlane {
            x: f(&g.x),
            y: f(&g.y),
        };
        self.num(
            &format!("{what}, gap-less 2√(2/π)|K|/w"),
            unit,
            pick(|g| g.gapless),
            1.0,
            1,
        );
        self.num(
            &format!("{what}, with gap, by sum"),
            unit,
            pick(|g| g.with_gap_sum),
            1.0,
            1,
        );
        self.num(
            &format!("{what}, with gap, by power"),
            unit,
            pick(|g| g.with_gap_power),
            1.0,
            1,
        );
        let _ = writeln!(self.out, "  (the readout normalises by {readout})");
    }

    fn ranges(&mut self, r: PerPlane<LinearRange>, input_unit: &str) {
        let both = |a: Option<f64>, b: Option<f64>| format!("{} / {}", opt(a, UM), opt(b, UM));
        self.row(
            "linear range 1 % / 10 %, on quadrant",
            "µm",
            PerPlane {
                x: both(r.x.one_percent_m, r.x.ten_percent_m),
                y: both(r.y.one_percent_m, r.y.ten_percent_m),
            },
        );
        self.row(
            "linear range 1 % / 10 %, input",
            input_unit,
            PerPlane {
                x: both(r.x.one_percent_input, r.x.ten_percent_input),
                y: both(r.y.one_percent_input, r.y.ten_percent_input),
            },
        );
    }

    /// A control matrix in the layout of the paper's Table 2: rows θx, θy, x, y;
    /// columns FF_hor, FF_ver, NF_hor, NF_ver; µrad or µm per normalised unit.
    fn control(&mut self, title: &str, c: Option<ControlMatrix>) {
        let _ = writeln!(self.out, "\n{title}");
        let Some(ControlMatrix(m)) = c else {
            let _ = writeln!(self.out, "  singular: some degree of freedom is not sensed");
            return;
        };
        let _ = writeln!(
            self.out,
            "  {:<16} {:>10} {:>10} {:>10} {:>10}",
            "", "FF_hor", "FF_ver", "NF_hor", "NF_ver"
        );
        for (label, row) in [
            ("θx [µrad]", 3),
            ("θy [µrad]", 2),
            ("x [µm]", 0),
            ("y [µm]", 1),
        ] {
            let _ = write!(self.out, "  {label:<16}");
            for col in [2, 3, 0, 1] {
                // A zero that the inverse leaves as −1e−20 prints as 0.0, not −0.0.
                let v = m[row][col] * UM;
                let v = if v.abs() < 0.05 { 0.0 } else { v };
                let _ = write!(self.out, " {v:>10.1}");
            }
            let _ = writeln!(self.out);
        }
    }
}

/// The human-readable table.
pub fn render(t: &Theory, source: &str) -> String {
    let mut tab = Table { out: String::new() };
    let readout = match t.normalisation {
        "sum" => "the measured sum",
        _ => "the incident power",
    };
    let _ = writeln!(tab.out, "bpc theory: bench `{}` ({source})", t.bench);
    let _ = writeln!(
        tab.out,
        "wavelength {:.1} nm; plane x = horizontal (x, θy), y = vertical (y, θx)",
        t.wavelength_m * 1e9
    );

    tab.heading("Input beam at the reference plane");
    tab.num("waist radius w0", "µm", t.waist_m, UM, 1);
    tab.num("Rayleigh range", "m", t.rayleigh_range_m, 1.0, 2);
    tab.num("divergence λ/(π w0)", "µrad", t.divergence_rad, UM, 2);

    tab.heading("Near field (senses shift)");
    tab.num("K_NF at the image plane", "m/m", t.k_nf_planes, 1.0, 4);
    tab.row(
        "quadrant distance: image / as built",
        "m",
        PerPlane::both(format!(
            "{:.4} / {:.4}",
            t.nf_qpd_distance_m, t.nf_qpd_distance_as_built_m
        )),
    );
    tab.num(
        "θ-leak as built (B)",
        "µm/µrad",
        t.nf_theta_leak_m_per_rad,
        1.0,
        4,
    );
    tab.num("spot radius on the quadrant", "µm", t.w_nf_m, UM, 1);
    tab.gains("gain per shift", "1/m", t.s_nf_per_m, readout);
    tab.ranges(t.nf_linear_range, "µm");

    tab.heading("Far field (senses tilt)");
    tab.num("K_FF at the focal plane", "m/rad", t.k_ff_m_planes, 1.0, 4);
    tab.row(
        "quadrant distance: focal / as built",
        "m",
        PerPlane::both(format!(
            "{:.4} / {:.4}",
            t.ff_qpd_distance_m, t.ff_qpd_distance_as_built_m
        )),
    );
    tab.num("x-leak as built (A)", "m/m", t.ff_x_leak, 1.0, 5);
    tab.num(
        "x-leak as equivalent tilt (A/B)",
        "µrad/µm",
        t.ff_x_leak_equivalent_rad_per_m,
        1.0,
        5,
    );
    tab.num("spot radius on the quadrant", "µm", t.w_ff_m, UM, 1);
    tab.gains("gain per tilt", "1/rad", t.s_ff_per_rad, readout);
    tab.ranges(t.ff_linear_range, "µrad");
    if let Some(s) = t.s_ff_gapless_for_measured_spots_per_rad {
        tab.num("gap-less gain for the measured spots", "1/rad", s, 1.0, 1);
    }

    tab.heading("Gouy phase from the reference plane");
    let g = |i: usize| PerPlane {
        x: t.gouy_planes_deg.x[i],
        y: t.gouy_planes_deg.y[i],
    };
    tab.num("near field", "deg", g(0), 1.0, 2);
    tab.num("far field", "deg", g(1), 1.0, 2);
    tab.num("difference NF - FF", "deg", g(2), 1.0, 2);

    let _ = writeln!(tab.out, "\nQuadrant photodiode");
    let _ = writeln!(
        tab.out,
        "  slope by incident power peaks at w = {:.1} µm ({:.1} 1/m); by sum it has no maximum",
        t.qpd_optimal_w_m * UM,
        t.qpd_optimal_slope_per_m
    );

    tab.control(
        &format!("Control matrix from theory (by {readout}), per normalised unit"),
        t.control_matrix,
    );
    if t.control_matrix_measured.is_some() {
        tab.control(
            "Control matrix from the measured gains in the bench file",
            t.control_matrix_measured,
        );
    }

    if let Some(d) = t.driving_matrix {
        let [[a, b], [c, dd]] = d.x;
        let _ = writeln!(
            tab.out,
            "\nDriving matrix (both planes): mirror tilts per reference-plane DOF\n  Pzt1 = {:.4} µrad/µm·shift {:+.4} µrad/µrad·tilt\n  Pzt2 = {:.4} µrad/µm·shift {:+.4} µrad/µrad·tilt",
            a, b, c, dd
        );
    }

    let _ = writeln!(tab.out, "\nRequirements");
    let [[a, b], [c, d]] = t.shaping_abcd;
    let _ = writeln!(
        tab.out,
        "  shaping optics ABCD [[{a}, {b}], [{c}, {d}]], determinant {:.4}",
        t.shaping_det
    );
    if let Some([[a, b], [c, d]]) = t.shaping_inverse {
        let _ = writeln!(
            tab.out,
            "  true inverse [[{a:.4}, {b:.4}], [{c:.5}, {d:.4}]]"
        );
    }
    let lf = t.lf_requirement;
    let _ = writeln!(
        tab.out,
        "  low frequency at the IMC input: shift < {:.2} µm, tilt < {:.3} µrad",
        lf.shift_m * UM,
        lf.tilt_rad * UM
    );
    let _ = writeln!(
        tab.out,
        "    (input-mirror displacement {:.3} m/m of shift, {:.2} m/rad of tilt)",
        lf.shift_coefficient, lf.tilt_coefficient_m_per_rad
    );
    let _ = writeln!(
        tab.out,
        "  IMC filtering factors: γ_h = {}, γ_v = {}",
        t.imc_filter.gamma_h, t.imc_filter.gamma_v
    );
    tab.out
}
