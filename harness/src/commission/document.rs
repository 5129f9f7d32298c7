//! The report of a run, built from its directory alone (`run.json`,
//! `calibration.json`, `loop.json`, `acceptance.json`, `verdicts.json`), so
//! `bpc report RUN` draws again exactly what `bpc commission` drew. A run
//! stopped early has fewer files; its report has fewer sections.
//!
//! Figures (the paper's §IV–V): per DOF the Bode plot of the measured loop
//! against the model with the UGF and margins marked; per DOF the open-loop
//! 95 % ASD against the IMC-input requirement, and the closed-loop ASD with
//! its cumulative RMS against the low-frequency budget.

use serde::Deserialize;

use crate::measure::acceptance::Trace;
use crate::measure::loop_tf::LoopTf;
use crate::report::{Document, Figure, Marker, Panel, Rgb, Section, Series, Table, format_number};
use crate::run_dir::{RunDir, RunDirError};
use crate::verdict::Verdict;

use super::loop_step::LoopResults;
use super::{AXES, AcceptanceResults, Calibration, DOFS, FitPoints, RunInfo};

#[derive(Deserialize)]
struct VerdictsFile {
    verdicts: Vec<Verdict>,
}

const MEASURED: Rgb = Rgb(31, 119, 180);
const MODEL: Rgb = Rgb(255, 127, 14);
const LIMIT: Rgb = Rgb(0, 0, 0);
const OPEN: Rgb = Rgb(214, 39, 40);
const CLOSED: Rgb = Rgb(31, 119, 180);
const TRUTH: Rgb = Rgb(44, 160, 44);

fn optional<T: serde::de::DeserializeOwned>(
    dir: &RunDir,
    name: &str,
) -> Result<Option<T>, RunDirError> {
    if dir.join(name).exists() {
        dir.read_json(name).map(Some)
    } else {
        Ok(None)
    }
}

fn unit(dof: usize) -> &'static str {
    if dof < 2 { "m" } else { "rad" }
}

/// The report document of the run in `dir`.
pub fn build(dir: &RunDir) -> Result<Document, RunDirError> {
    let info: RunInfo = dir.read_json("run.json")?;
    let verdicts: Vec<Verdict> = optional::<VerdictsFile>(dir, "verdicts.json")?
        .map(|v| v.verdicts)
        .unwrap_or_default();
    let mut doc = Document::new(format!("BPC commissioning of {}", info.bench));
    doc.subtitle = Some(format!("procedure `{}`", info.procedure));
    let outcome = info
        .outcome
        .map_or_else(|| "did not finish".to_string(), |o| o.name().to_uppercase());
    doc.meta = vec![
        ("outcome".into(), outcome),
        (
            "procedure".into(),
            format!(
                "{} (SHA-256 {})",
                info.procedure,
                &info.procedure_sha256[..12]
            ),
        ),
        (
            "bench".into(),
            format!("{} (SHA-256 {})", info.bench, &info.bench_sha256[..12]),
        ),
        (
            "seed".into(),
            info.seed
                .map_or_else(|| "the server's".to_string(), |s| s.to_string()),
        ),
        ("requirement curves".into(), info.curves_source.clone()),
        (
            "wall time".into(),
            info.wall_s.map_or("-".into(), |s| format!("{s:.1} s")),
        ),
    ];
    if !info.rig.is_empty() {
        doc.meta.push(("rig".into(), info.rig.clone()));
    }
    for (board, id) in &info.devices {
        doc.meta.push((format!("device {board}"), id.clone()));
    }
    let mut summary = Section::new("Verdicts");
    if let Some(why) = &info.stopped_early {
        summary
            .paragraphs
            .push(format!("The run stopped before acceptance: {why}."));
    }
    if let Some(e) = &info.error {
        summary
            .paragraphs
            .push(format!("The run ended with an error: {e}"));
    }
    summary.paragraphs.push(format!(
        "{} verdicts; each with its limit, its worst value and where it occurred.",
        verdicts.len()
    ));
    summary.verdicts = verdicts;
    doc.sections.push(summary);

    if let Some(cal) = optional::<Calibration>(dir, "calibration.json")? {
        doc.sections.push(calibration_section(&cal));
    }
    if let Some(l) = optional::<LoopResults>(dir, "loop.json")? {
        doc.sections.push(loop_section(&l));
    }
    if let Some(a) = optional::<AcceptanceResults>(dir, "acceptance.json")? {
        doc.sections.push(acceptance_section(&a));
    }
    Ok(doc)
}

fn calibration_section(cal: &Calibration) -> Section {
    let mut s = Section::new("Calibration");
    s.paragraphs.push(format!(
        "PSD: {} m of spot per normalised unit (σ {}). Piezo gains from the PSD; sensing gains \
         from injected lines, beside the exact theory of the bench (with the quadrant gap), as in \
         the paper's comparison.",
        format_number(cal.psd_m_per_unit.0),
        format_number(cal.psd_m_per_unit.1)
    ));
    s.tables.push(Table {
        caption: "Piezo axes (rad/V)".into(),
        header: vec!["axis".into(), "measured".into(), "σ".into()],
        rows: (0..4)
            .map(|i| {
                vec![
                    AXES[i].to_string(),
                    format_number(cal.piezo_rad_per_v[i].0),
                    format_number(cal.piezo_rad_per_v[i].1),
                ]
            })
            .collect(),
    });
    s.tables.push(Table {
        caption: "Sensing gains, theory beside measurement (1/m for x, y; 1/rad for θy, θx)".into(),
        header: vec![
            "DOF".into(),
            "theory".into(),
            "measured".into(),
            "σ".into(),
            "measured/theory".into(),
        ],
        rows: (0..4)
            .map(|k| {
                let (g, e) = cal.sensing_gain[k];
                let t = cal.sensing_gain_theory[k];
                vec![
                    DOFS[k].to_string(),
                    format_number(t),
                    format_number(g),
                    format_number(e),
                    format!("{:.4}", g / t),
                ]
            })
            .collect(),
    });
    let matrix = |caption: &str, m: &[[f64; 4]; 4], rows: [&str; 4], cols: [&str; 4]| Table {
        caption: caption.into(),
        header: std::iter::once(String::new())
            .chain(cols.iter().map(|c| c.to_string()))
            .collect(),
        rows: (0..4)
            .map(|r| {
                std::iter::once(rows[r].to_string())
                    .chain(m[r].iter().map(|v| format_number(*v)))
                    .collect()
            })
            .collect(),
    };
    if !cal.residuals.psd_fit.points.is_empty() {
        s.figures.push(fit_figure(
            "fit-psd",
            "PSD calibration: normalised reading against the stage position",
            "stage position [m]",
            "PSD x [normalised]",
            &[("PSD", &cal.residuals.psd_fit)],
        ));
    }
    if !cal.residuals.piezo_fit.is_empty() {
        let fits: Vec<(&str, &FitPoints)> = cal
            .residuals
            .piezo_fit
            .iter()
            .enumerate()
            .map(|(i, f)| (AXES[i], f))
            .collect();
        s.figures.push(fit_figure(
            "fit-piezos",
            "Piezo staircases: mirror tilt against voltage (seen by the PSD)",
            "voltage [V]",
            "mirror tilt [rad]",
            &fits,
        ));
    }
    let signals = ["NF h", "NF v", "FF h", "FF v"];
    let m = &cal.matrix;
    s.paragraphs.push(format!(
        "The full sensing matrix was measured one DOF at a time (cross-couplings included); \
         its condition number is {:.4} (theory {:.4}). The loop's control matrix is the inverse \
         of the measured matrix, its diagonal from the dedicated gain calibrations. Fit residuals \
         (RMS): PSD {} normalised units; piezo staircases {} rad.",
        m.condition_number,
        m.theory_condition_number,
        format_number(cal.residuals.psd_normalised),
        cal.residuals
            .piezo_rad
            .iter()
            .map(|r| format_number(*r))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    s.tables.push(matrix(
        "Sensing matrix, measured (normalised signal per m or per rad)",
        &m.measured,
        signals,
        DOFS,
    ));
    s.tables.push(matrix(
        "Sensing matrix, theory (exact optics with the gap)",
        &m.theory,
        signals,
        DOFS,
    ));
    s.tables.push(matrix(
        "Sensing matrix used by the loop (measured; diagonal from the gain calibrations)",
        &cal.sensing_matrix,
        signals,
        DOFS,
    ));
    s.tables.push(matrix(
        "Control matrix (DOF unit per normalised signal): the inverse of the loop's sensing matrix",
        &cal.control_matrix,
        DOFS,
        signals,
    ));
    s.tables.push(matrix(
        "Decoupling: the measured control matrix on the theory's plant, off-diagonal terms in dB",
        &m.decoupling_db,
        DOFS,
        DOFS,
    ));
    s.tables.push(matrix(
        "Driving matrix (V per DOF unit)",
        &m.driving_v_per_dof,
        AXES,
        DOFS,
    ));
    if !cal.hysteresis.is_empty() {
        s.tables.push(Table {
            caption: "Hysteresis loops (mirror tilt)".into(),
            header: [
                "axis",
                "loop width [rad]",
                "plateau [rad]",
                "span [rad]",
                "width/span",
            ]
            .map(String::from)
            .to_vec(),
            rows: cal
                .hysteresis
                .iter()
                .map(|h| {
                    vec![
                        AXES[h.axis].to_string(),
                        format_number(h.width_rad),
                        format_number(h.plateau_width_rad),
                        format_number(h.span_rad),
                        format!("{:.2} %", 100.0 * h.width_fraction),
                    ]
                })
                .collect(),
        });
    }
    if !cal.response.is_empty() {
        s.tables.push(Table {
            caption: "Actuator transfer functions (swept sine, small signal)".into(),
            header: [
                "axis",
                "flat band [rad/V]",
                "σ",
                "peak [Hz]",
                "resonance [Hz]",
                "Q",
            ]
            .map(String::from)
            .to_vec(),
            rows: cal
                .response
                .iter()
                .map(|r| {
                    vec![
                        AXES[r.axis].to_string(),
                        format_number(r.flat_band_gain_rad_per_v),
                        format_number(r.flat_band_gain_sigma_rad_per_v),
                        format!("{:.0}", r.peak_hz),
                        r.resonance_hz.map_or("-".into(), |f| format!("{f:.1}")),
                        r.q.map_or("-".into(), |q| format!("{q:.1}")),
                    ]
                })
                .collect(),
        });
        let mut p = Panel::new("frequency [Hz]", "mirror tilt per volt [rad/V]").log_log();
        let colors = [MEASURED, MODEL, TRUTH, OPEN];
        for (r, c) in cal.response.iter().zip(colors) {
            p.series.push(
                Series::line(
                    AXES[r.axis],
                    r.points
                        .iter()
                        .map(|q| (q.frequency_hz, q.gain_rad_per_v))
                        .collect(),
                )
                .with_color(c),
            );
            if let Some(f) = r.resonance_hz {
                p.markers
                    .push(Marker::vline(format!("{} {:.0} Hz", AXES[r.axis], f), f));
            }
        }
        s.figures.push(Figure::single(
            "actuators",
            "Piezo axes: transfer function by swept sine (PSD), first resonances",
            p,
        ));
    }
    s
}

/// Points and fitted lines in one panel, the residuals (point − line) below.
fn fit_figure(
    id: &str,
    title: &str,
    x_label: &str,
    y_label: &str,
    fits: &[(&str, &FitPoints)],
) -> Figure {
    let colors = [MEASURED, MODEL, TRUTH, OPEN];
    let mut top = Panel::new(x_label, y_label);
    let mut bottom = Panel::new(
        x_label,
        format!(
            "residual [{}]",
            y_label
                .rsplit('[')
                .next()
                .unwrap_or("]")
                .trim_end_matches(']')
        ),
    );
    for ((name, f), c) in fits.iter().zip(colors.iter().cycle()) {
        let line = |x: f64| f.intercept + f.slope * x;
        top.series
            .push(Series::points(format!("{name} measured"), f.points.clone()).with_color(*c));
        let (lo, hi) = f
            .points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.0), b.max(p.0))
            });
        top.series.push(
            Series::line(format!("{name} fit"), vec![(lo, line(lo)), (hi, line(hi))])
                .with_color(*c),
        );
        bottom.series.push(
            Series::points(
                format!("{name} residual"),
                f.points.iter().map(|&(x, y)| (x, y - line(x))).collect(),
            )
            .with_color(*c),
        );
    }
    bottom.markers.push(Marker::hline("0", 0.0));
    Figure {
        id: id.into(),
        title: title.into(),
        panels: vec![top, bottom],
        size: None,
    }
}

fn bode(tf: &LoopTf, design_ugf_hz: f64, what: &str, id: &str) -> Figure {
    let measured_db: Vec<(f64, f64)> = tf
        .points
        .iter()
        .map(|p| (p.frequency_hz, p.magnitude_db))
        .collect();
    let measured_ph: Vec<(f64, f64)> = tf
        .points
        .iter()
        .map(|p| (p.frequency_hz, p.phase_deg))
        .collect();
    let model_db: Vec<(f64, f64)> = tf
        .points
        .iter()
        .map(|p| (p.frequency_hz, p.model_magnitude_db))
        .collect();
    let model_ph: Vec<(f64, f64)> = tf
        .points
        .iter()
        .map(|p| (p.frequency_hz, p.model_phase_deg))
        .collect();
    let mut top = Panel::new("frequency [Hz]", "|L| [dB]").log_x();
    top.series
        .push(Series::points("measured", measured_db).with_color(MEASURED));
    top.series
        .push(Series::line("model", model_db).with_color(MODEL));
    top.markers.push(Marker::hline("0 dB", 0.0));
    top.markers.push(Marker::vline(
        format!("design UGF {} Hz", format_number(design_ugf_hz)),
        design_ugf_hz,
    ));
    let mut bottom = Panel::new("frequency [Hz]", "arg L [deg]").log_x();
    bottom
        .series
        .push(Series::points("measured", measured_ph).with_color(MEASURED));
    bottom
        .series
        .push(Series::line("model", model_ph).with_color(MODEL));
    if let Some(m) = tf.measured_margins {
        top.markers.push(Marker::point(
            format!("UGF {} Hz", format_number(m.ugf_hz)),
            m.ugf_hz,
            0.0,
        ));
        bottom.markers.push(Marker::point(
            format!("PM {:.1}°", m.phase_margin_deg),
            m.ugf_hz,
            m.phase_margin_deg - 180.0,
        ));
        if let (Some(gm), Some(f)) = (m.gain_margin_db, m.phase_crossover_hz) {
            top.markers
                .push(Marker::point(format!("GM {gm:.1} dB"), f, -gm));
        }
    }
    Figure {
        id: id.into(),
        title: format!("{}: open-loop transfer function ({what})", tf.dof),
        panels: vec![top, bottom],
        size: None,
    }
}

fn loop_section(l: &LoopResults) -> Section {
    let mut s = Section::new("Loop");
    s.paragraphs.push(
        "Each loop was checked open before it was closed (a sine at its control point, L = −G·K \
         around the phase crossover), then all four were measured closed by swept sine at the \
         error point (L = −before/after), the tilts also by noise injection with coherence. The \
         model is the servo's corrector times the bench's actuators (mirror resonances, \
         small-signal piezo gain) with half a sample of delay."
            .into(),
    );
    let mut rows = Vec::new();
    for tf in l.checks.iter().chain(&l.swept_sine).chain(&l.noise) {
        let m = tf.measured_margins;
        rows.push(vec![
            tf.dof.clone(),
            format!("{:?}", tf.method),
            m.map_or("-".into(), |m| format_number(m.ugf_hz)),
            m.map_or("-".into(), |m| format!("{:.1}", m.phase_margin_deg)),
            m.and_then(|m| m.gain_margin_db)
                .map_or("-".into(), |g| format!("{g:.1}")),
            tf.worst_model_deviation()
                .map_or("-".into(), |((db, _), (ph, _))| {
                    format!("{db:.2} dB / {ph:.1}°")
                }),
        ]);
    }
    s.tables.push(Table {
        caption: "Margins (measured) and the worst deviation from the model".into(),
        header: [
            "DOF",
            "method",
            "UGF [Hz]",
            "PM [deg]",
            "GM [dB]",
            "worst |Δ|",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    });
    for tf in &l.swept_sine {
        let d = DOFS.iter().position(|n| *n == tf.dof).unwrap_or(0);
        s.figures.push(bode(
            tf,
            l.design_ugf_hz[d],
            "closed-loop swept sine",
            &format!("bode-{}", tf.dof),
        ));
    }
    for tf in &l.noise {
        let d = DOFS.iter().position(|n| *n == tf.dof).unwrap_or(0);
        s.figures.push(bode(
            tf,
            l.design_ugf_hz[d],
            "noise injection",
            &format!("bode-noise-{}", tf.dof),
        ));
    }
    s
}

fn pairs(t: &Trace, values: &[f64]) -> Vec<(f64, f64)> {
    t.frequency_hz
        .iter()
        .copied()
        .zip(values.iter().copied())
        .collect()
}

fn acceptance_section(a: &AcceptanceResults) -> Section {
    let mut s = Section::new("Acceptance");
    s.paragraphs.push(format!(
        "Closed loop (locked and settled) {} s; open loop (servo off) {} s, at {} Hz. \
         (a) the RMS below {} Hz of the true beam (virtual bench) and of the in-loop error against \
         the budget; (b) the 95 % spectra of the open loop against the IMC-input requirement \
         curves; (c) the sensing noise of the quadrants, each split in two halves that see the same spot with independent noise, through the control matrix.",
        a.closed_loop.samples as f64 / a.rate_hz,
        a.open_loop.samples as f64 / a.rate_hz,
        a.rate_hz,
        a.plan.low_frequency.high_hz
    ));
    let find = |label: &str, dof: &str| {
        a.reports
            .iter()
            .flat_map(|r| &r.traces)
            .find(|t| t.label == label && t.dof.name() == dof)
    };
    for (d, dof) in DOFS.iter().enumerate() {
        let u = unit(d);
        // One figure per DOF, as the paper's §V: the open loop's 95 % spectrum in the
        // detection band against the requirement, the closed loop below 10 Hz with its
        // cumulative RMS against the budget.
        let mut p =
            Panel::new("frequency [Hz]", format!("{dof}: ASD [{u}/√Hz], RMS [{u}]")).log_log();
        if let Some(t) = find("percentile", dof) {
            p.series
                .push(Series::line("open loop, 95 %", pairs(t, &t.asd)).with_color(OPEN));
            p.series.push(
                Series::dashed("requirement, IMC input", pairs(t, &t.limit)).with_color(LIMIT),
            );
        }
        let truth = find("truth", dof);
        let in_loop = find("in_loop", dof);
        if let Some(t) = in_loop {
            p.series.push(
                Series::line("closed loop, in-loop error", pairs(t, &t.asd)).with_color(CLOSED),
            );
        }
        if let Some(t) = truth {
            p.series
                .push(Series::line("closed loop, true beam", pairs(t, &t.asd)).with_color(TRUTH));
        }
        if let Some(t) = truth.or(in_loop) {
            p.series.push(
                Series::dashed("cumulative RMS (judged)", pairs(t, &t.cumulative_rms))
                    .with_color(TRUTH),
            );
            if let Some(limit) = t.limit.first() {
                p.markers.push(Marker::hline(
                    format!("RMS budget {} {u}", format_number(*limit)),
                    *limit,
                ));
            }
        }
        if !p.series.is_empty() {
            s.figures.push(Figure::single(
                format!("asd-{dof}"),
                format!("{dof}: open loop (95 %) and closed loop"),
                p,
            ));
        }
    }
    for dof in ["theta_y", "theta_x"] {
        if let Some(t) = find("residual", dof) {
            let mut p = Panel::new("frequency [Hz]", format!("{dof} [rad/√Hz]")).log_log();
            p.series
                .push(Series::line("ASD_FF·√(1−γ²)", pairs(t, &t.asd)).with_color(MEASURED));
            p.series
                .push(Series::dashed("limit", pairs(t, &t.limit)).with_color(LIMIT));
            s.figures.push(Figure::single(
                format!("sensing-{dof}"),
                format!("{dof}: sensing noise"),
                p,
            ));
        }
    }
    s
}
