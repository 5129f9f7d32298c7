//! The Markdown summary: meta, the overall outcome, a verdict table, every
//! section's text and tables, and its figures linked as relative PNG paths.
//!
//! Text from the document is escaped for Markdown tables (`|`) and against
//! raw HTML (`<`, `>`, `&`), so it reads as written.

use std::fmt::Write as _;

use super::{Document, Table, format_limit, format_location, format_measured, format_number};
use crate::verdict::Verdict;

/// Escape text for a Markdown paragraph or table cell: `&`, `<` and `>` as
/// entities, `|` and `\` with a backslash, line breaks as spaces.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '|' => out.push_str("\\|"),
            '\\' => out.push_str("\\\\"),
            '\n' | '\r' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// Render `doc` to Markdown, linking figures as `<figures_dir>/<id>.png`
/// (a path relative to the Markdown file, `figures` for [`super::write_report`]).
pub fn render(doc: &Document, figures_dir: &str) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# {}\n", escape(&doc.title));
    if let Some(sub) = &doc.subtitle {
        let _ = writeln!(m, "{}\n", escape(sub));
    }
    for (k, v) in &doc.meta {
        let _ = writeln!(m, "- **{}**: {}", escape(k), escape(v));
    }
    let overall = doc.overall();
    let _ = writeln!(
        m,
        "- **overall outcome**: **{}**\n",
        overall.name().to_uppercase()
    );

    let all: Vec<&Verdict> = doc.verdicts().collect();
    if !all.is_empty() {
        m.push_str("## Verdicts\n\n");
        verdict_table(&mut m, &all);
    }

    for s in &doc.sections {
        let _ = writeln!(m, "## {}\n", escape(&s.heading));
        for p in &s.paragraphs {
            let _ = writeln!(m, "{}\n", escape(p));
        }
        for t in &s.tables {
            table(&mut m, t);
        }
        for f in &s.figures {
            let _ = writeln!(m, "![{}]({}/{}.png)\n", escape(&f.title), figures_dir, f.id);
        }
    }
    // One trailing newline.
    while m.ends_with("\n\n") {
        m.pop();
    }
    m
}

fn verdict_table(m: &mut String, verdicts: &[&Verdict]) {
    m.push_str("| id | outcome | measured | limit | ratio | worst at | what |\n");
    m.push_str("|---|---|---:|---|---:|---|---|\n");
    for v in verdicts {
        let _ = writeln!(
            m,
            "| `{}` | {} | {} | {} | {} | {} | {} |",
            v.id.replace('`', "'"),
            v.outcome.name().to_uppercase(),
            escape(&format_measured(v)),
            escape(&format_limit(&v.limit, &v.unit)),
            escape(&format_number(v.ratio)),
            escape(&format_location(&v.worst_at)),
            escape(&v.description),
        );
    }
    m.push('\n');
}

fn table(m: &mut String, t: &Table) {
    if !t.caption.is_empty() {
        let _ = writeln!(m, "**{}**\n", escape(&t.caption));
    }
    let width = t
        .rows
        .iter()
        .map(Vec::len)
        .max()
        .unwrap_or(0)
        .max(t.header.len());
    if width == 0 {
        return;
    }
    let row = |m: &mut String, cells: &[String]| {
        m.push('|');
        for i in 0..width {
            let c = cells.get(i).map(String::as_str).unwrap_or("");
            let _ = write!(m, " {} |", escape(c));
        }
        m.push('\n');
    };
    // Markdown tables need a header row; an empty one when there is none.
    row(m, &t.header);
    m.push('|');
    for _ in 0..width {
        m.push_str("---|");
    }
    m.push('\n');
    for r in &t.rows {
        row(m, r);
    }
    m.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_cannot_break_the_table_or_inject_html() {
        assert_eq!(escape("a|b <i>\nc"), "a\\|b &lt;i&gt; c");
    }
}
