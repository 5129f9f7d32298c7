//! Verdicts written for machines: JUnit XML (CI dashboards) and JSON (the
//! schema is `harness/RESULTS.md`).
//!
//! JUnit mapping: one `<testsuite>` per step (in order of first appearance),
//! one `<testcase>` per verdict (`classname` = step, `name` = id); a failed
//! verdict has a `<failure message=… type="fail">`; a marginal one passes and
//! carries the property `outcome=marginal` (every test case carries its
//! `outcome` property); `<system-out>` holds measured, limit, ratio and where.
//! Counts (`tests`, `failures`, `errors` = 0, `skipped` = 0) are on every
//! suite and on `<testsuites>`; times are the steps' durations given by the
//! caller (0 when not given), seconds with millisecond precision. The file
//! validates against `harness/tests/data/junit.xsd`.

use std::io::{self, Write};
use std::path::Path;

use serde::Serialize;

use crate::verdict::{Limit, Outcome, Verdict, overall};

/// The JSON schema id written in every results file.
pub const JSON_SCHEMA: &str = "bpc-results/1";

/// How long a step took, for the reports.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct StepTime {
    /// The step (`accept`, `calibrate.psd`, …).
    pub step: String,
    /// Its duration, s.
    pub time_s: f64,
}

/// Steps in order of first appearance, with their verdicts.
fn steps(verdicts: &[Verdict]) -> Vec<(&str, Vec<&Verdict>)> {
    let mut out: Vec<(&str, Vec<&Verdict>)> = Vec::new();
    for v in verdicts {
        match out.iter_mut().find(|(s, _)| *s == v.step) {
            Some((_, list)) => list.push(v),
            None => out.push((&v.step, vec![v])),
        }
    }
    out
}

fn time_of(step: &str, times: &[StepTime]) -> f64 {
    times
        .iter()
        .filter(|t| t.step == step)
        .map(|t| t.time_s)
        .sum()
}

/// XML-escape text for attributes and content; characters XML 1.0 cannot
/// hold (controls other than tab, LF, CR) become `?`.
fn esc(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            '\'' => s.push_str("&apos;"),
            '\t' | '\n' | '\r' => s.push(c),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => s.push('?'),
            c => s.push(c),
        }
    }
    s
}

/// The limit in words, with its unit.
pub fn limit_text(limit: &Limit, unit: &str) -> String {
    match limit {
        Limit::Below { max } => format!("≤ {max:e} {unit}"),
        Limit::Above { min } => format!("≥ {min:e} {unit}"),
        Limit::Range { min, max } => format!("in [{min:e}, {max:e}] {unit}"),
        Limit::BelowCurve {
            curve,
            low_hz,
            high_hz,
        } => format!("ASD below curve {curve} over {low_hz}–{high_hz} Hz (ratio ≤ 1)"),
    }
}

/// Where, in words (`dof theta_y, 143 Hz, band 130–150 Hz`), or `-`.
pub fn location_text(v: &Verdict) -> String {
    let w = &v.worst_at;
    let mut parts = Vec::new();
    if let Some(d) = &w.dof {
        parts.push(format!("dof {d}"));
    }
    if let Some(f) = w.frequency_hz {
        parts.push(format!("{f} Hz"));
    }
    if let Some((a, b)) = w.band_hz {
        parts.push(format!("band {a}–{b} Hz"));
    }
    if parts.is_empty() {
        "-".to_string()
    } else {
        parts.join(", ")
    }
}

/// Write `verdicts` as JUnit XML (module docs: the mapping) to `out`.
pub fn write_junit<W: Write>(
    verdicts: &[Verdict],
    suite_name: &str,
    step_times: &[StepTime],
    mut out: W,
) -> io::Result<()> {
    let fails = |vs: &[&Verdict]| vs.iter().filter(|v| v.outcome == Outcome::Fail).count();
    let all: Vec<&Verdict> = verdicts.iter().collect();
    let groups = steps(verdicts);
    let total_time: f64 = groups.iter().map(|(s, _)| time_of(s, step_times)).sum();
    writeln!(out, r#"<?xml version="1.0" encoding="UTF-8"?>"#)?;
    writeln!(
        out,
        r#"<testsuites name="{}" tests="{}" failures="{}" errors="0" skipped="0" time="{:.3}">"#,
        esc(suite_name),
        all.len(),
        fails(&all),
        total_time
    )?;
    for (id, (step, vs)) in groups.iter().enumerate() {
        writeln!(
            out,
            r#"  <testsuite name="{}" id="{id}" package="{}" tests="{}" failures="{}" errors="0" skipped="0" time="{:.3}">"#,
            esc(step),
            esc(suite_name),
            vs.len(),
            fails(vs),
            time_of(step, step_times)
        )?;
        for v in vs {
            writeln!(
                out,
                r#"    <testcase classname="{}" name="{}" time="0.000">"#,
                esc(&v.step),
                esc(&v.id)
            )?;
            writeln!(
                out,
                r#"      <properties><property name="outcome" value="{}"/></properties>"#,
                v.outcome.name()
            )?;
            let limit = limit_text(&v.limit, &v.unit);
            let at = location_text(v);
            if v.outcome == Outcome::Fail {
                writeln!(
                    out,
                    r#"      <failure message="{}" type="fail">{}</failure>"#,
                    esc(&format!(
                        "measured {:e} {}, limit {limit}, ratio {:.3} at {at}",
                        v.measured, v.unit, v.ratio
                    )),
                    esc(&v.description)
                )?;
            }
            writeln!(
                out,
                "      <system-out>{}</system-out>",
                esc(&format!(
                    "{}\nmeasured: {:e} {}\nlimit: {limit}\nratio: {:.4}\nmarginal fraction: {}\noutcome: {}\nwhere: {at}",
                    v.description,
                    v.measured,
                    v.unit,
                    v.ratio,
                    v.marginal,
                    v.outcome.name()
                ))
            )?;
            writeln!(out, "    </testcase>")?;
        }
        writeln!(out, "  </testsuite>")?;
    }
    writeln!(out, "</testsuites>")?;
    out.flush()
}

/// [`write_junit`] to a file (created or truncated).
pub fn write_junit_file(
    verdicts: &[Verdict],
    suite_name: &str,
    step_times: &[StepTime],
    path: &Path,
) -> io::Result<()> {
    write_junit(
        verdicts,
        suite_name,
        step_times,
        io::BufWriter::new(std::fs::File::create(path)?),
    )
}

/// Counts of a results file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Verdicts.
    pub tests: usize,
    /// Passed with room to spare.
    pub pass: usize,
    /// Passed within the marginal band.
    pub marginal: usize,
    /// Failed.
    pub fail: usize,
}

/// The JSON results document (`harness/RESULTS.md` describes every field).
#[derive(Debug, Clone, Serialize)]
pub struct ResultsDocument<'a> {
    /// Always [`JSON_SCHEMA`].
    pub schema: &'static str,
    /// The suite (the run's name).
    pub suite: &'a str,
    /// The worst outcome.
    pub outcome: Outcome,
    /// Counts per outcome.
    pub counts: Counts,
    /// Steps in order of first appearance, with their durations.
    pub steps: Vec<StepTime>,
    /// The verdicts, as given.
    pub verdicts: &'a [Verdict],
}

/// The JSON document of `verdicts`.
pub fn results_document<'a>(
    verdicts: &'a [Verdict],
    suite_name: &'a str,
    step_times: &[StepTime],
) -> ResultsDocument<'a> {
    let count = |o| verdicts.iter().filter(|v| v.outcome == o).count();
    ResultsDocument {
        schema: JSON_SCHEMA,
        suite: suite_name,
        outcome: overall(verdicts),
        counts: Counts {
            tests: verdicts.len(),
            pass: count(Outcome::Pass),
            marginal: count(Outcome::Marginal),
            fail: count(Outcome::Fail),
        },
        steps: steps(verdicts)
            .into_iter()
            .map(|(s, _)| StepTime {
                step: s.to_string(),
                time_s: time_of(s, step_times),
            })
            .collect(),
        verdicts,
    }
}

/// Write the JSON document of `verdicts` (pretty-printed) to `out`.
pub fn write_json<W: Write>(
    verdicts: &[Verdict],
    suite_name: &str,
    step_times: &[StepTime],
    mut out: W,
) -> io::Result<()> {
    serde_json::to_writer_pretty(
        &mut out,
        &results_document(verdicts, suite_name, step_times),
    )
    .map_err(io::Error::other)?;
    writeln!(out)?;
    out.flush()
}

/// [`write_json`] to a file (created or truncated).
pub fn write_json_file(
    verdicts: &[Verdict],
    suite_name: &str,
    step_times: &[StepTime],
    path: &Path,
) -> io::Result<()> {
    write_json(
        verdicts,
        suite_name,
        step_times,
        io::BufWriter::new(std::fs::File::create(path)?),
    )
}
