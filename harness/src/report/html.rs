//! The HTML report: one self-contained file.
//!
//! Inline CSS, figures as inline SVG (their `xmlns` attribute dropped, which
//! HTML does not need), no script, no external reference of any kind: the
//! file can be mailed or archived alone. The meta block and the overall
//! outcome come first, then every section in order. Verdict rows carry the
//! class of their outcome (`pass`, `marginal`, `fail`) and are coloured by
//! it. All text from the document is escaped.

use std::fmt::Write as _;

use super::{
    Document, Figure, Table, format_limit, format_location, format_measured, format_number,
};
use crate::verdict::{Outcome, Verdict};

const STYLE: &str = "\
body{font-family:'DejaVu Sans',Verdana,sans-serif;margin:2em auto;max-width:1000px;color:#222;padding:0 1em}
h1{margin-bottom:0.2em}
.subtitle{color:#555;margin-top:0}
table{border-collapse:collapse;margin:1em 0}
th,td{border:1px solid #ccc;padding:0.25em 0.6em;text-align:left;vertical-align:top}
th{background:#f2f2f2}
caption{caption-side:top;text-align:left;font-weight:bold;padding:0.3em 0}
table.meta th{background:none;border:none;padding-right:1.5em}
table.meta td{border:none}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.outcome{font-weight:bold;text-transform:uppercase}
tr.pass td.outcome,span.outcome.pass{color:#1a7f37}
tr.marginal td.outcome,span.outcome.marginal{color:#9a6700}
tr.fail td.outcome,span.outcome.fail{color:#cf222e}
tr.pass{background:#eaf6ec}
tr.marginal{background:#fff6d6}
tr.fail{background:#fde8e8}
span.outcome{padding:0.1em 0.5em;border:2px solid currentColor;border-radius:4px}
figure{margin:1.5em 0}
figure svg{max-width:100%;height:auto}
figcaption{color:#444}
section{border-top:1px solid #ddd;margin-top:2em}
";

/// Escape text for HTML element content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Render `doc` to HTML. `svgs` holds each figure's SVG by figure id (as
/// [`super::plot::render_svg`] draws it); a figure without one is shown by
/// its title only.
pub fn render(doc: &Document, svgs: &[(String, String)]) -> String {
    let mut h = String::new();
    let overall = doc.overall();
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    let _ = writeln!(h, "<title>{}</title>", escape(&doc.title));
    let _ = writeln!(h, "<style>\n{STYLE}</style>\n</head>\n<body>");
    let _ = writeln!(h, "<header>\n<h1>{}</h1>", escape(&doc.title));
    if let Some(sub) = &doc.subtitle {
        let _ = writeln!(h, "<p class=\"subtitle\">{}</p>", escape(sub));
    }
    h.push_str("<table class=\"meta\">\n");
    for (k, v) in &doc.meta {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v));
    }
    let _ = writeln!(
        h,
        "<tr><th>overall outcome</th><td><span id=\"overall\" class=\"outcome {0}\">{0}</span></td></tr>",
        overall.name()
    );
    h.push_str("</table>\n");
    let counts = count(doc.verdicts());
    let _ = writeln!(
        h,
        "<p class=\"counts\">{} verdicts: {} pass, {} marginal, {} fail.</p>\n</header>",
        counts.iter().sum::<usize>(),
        counts[0],
        counts[1],
        counts[2]
    );

    for (i, s) in doc.sections.iter().enumerate() {
        let _ = writeln!(h, "<section id=\"section-{}\">", i + 1);
        let _ = writeln!(h, "<h2>{}</h2>", escape(&s.heading));
        for p in &s.paragraphs {
            let _ = writeln!(h, "<p>{}</p>", escape(p));
        }
        if !s.verdicts.is_empty() {
            verdict_table(&mut h, &s.verdicts);
        }
        for t in &s.tables {
            table(&mut h, t);
        }
        for f in &s.figures {
            figure(&mut h, f, svgs);
        }
        h.push_str("</section>\n");
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn count<'a>(verdicts: impl Iterator<Item = &'a Verdict>) -> [usize; 3] {
    let mut n = [0; 3];
    for v in verdicts {
        n[match v.outcome {
            Outcome::Pass => 0,
            Outcome::Marginal => 1,
            Outcome::Fail => 2,
        }] += 1;
    }
    n
}

fn verdict_table(h: &mut String, verdicts: &[Verdict]) {
    h.push_str(
        "<table class=\"verdicts\">\n<thead><tr><th>id</th><th>what</th><th>measured</th>\
         <th>limit</th><th>ratio</th><th>outcome</th><th>worst at</th></tr></thead>\n<tbody>\n",
    );
    for v in verdicts {
        let o = v.outcome.name();
        let _ = writeln!(
            h,
            "<tr class=\"verdict {o}\" data-verdict=\"{id}\"><td><code>{id}</code></td><td>{desc}</td>\
             <td class=\"num\">{measured}</td><td>{limit}</td><td class=\"num\">{ratio}</td>\
             <td class=\"outcome\">{o}</td><td>{at}</td></tr>",
            id = escape(&v.id),
            desc = escape(&v.description),
            measured = escape(&format_measured(v)),
            limit = escape(&format_limit(&v.limit, &v.unit)),
            ratio = escape(&format_number(v.ratio)),
            at = escape(&format_location(&v.worst_at)),
        );
    }
    h.push_str("</tbody>\n</table>\n");
}

fn table(h: &mut String, t: &Table) {
    h.push_str("<table>\n");
    if !t.caption.is_empty() {
        let _ = writeln!(h, "<caption>{}</caption>", escape(&t.caption));
    }
    let width = t
        .rows
        .iter()
        .map(Vec::len)
        .max()
        .unwrap_or(0)
        .max(t.header.len());
    if !t.header.is_empty() {
        h.push_str("<thead><tr>");
        for i in 0..width {
            let c = t.header.get(i).map(String::as_str).unwrap_or("");
            let _ = write!(h, "<th>{}</th>", escape(c));
        }
        h.push_str("</tr></thead>\n");
    }
    h.push_str("<tbody>\n");
    for r in &t.rows {
        h.push_str("<tr>");
        for i in 0..width {
            let c = r.get(i).map(String::as_str).unwrap_or("");
            let _ = write!(h, "<td>{}</td>", escape(c));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</tbody>\n</table>\n");
}

fn figure(h: &mut String, f: &Figure, svgs: &[(String, String)]) {
    let _ = writeln!(h, "<figure id=\"figure-{}\">", escape(&f.id));
    if let Some((_, svg)) = svgs.iter().find(|(id, _)| *id == f.id) {
        h.push_str(&inline_svg(svg));
        h.push('\n');
    }
    let _ = writeln!(
        h,
        "<figcaption>{} <small>(<code>figures/{}.png</code>)</small></figcaption>\n</figure>",
        escape(&f.title),
        escape(&f.id)
    );
}

/// An SVG document made fit to inline: the XML declaration and the
/// namespace attributes (which HTML supplies itself) removed.
pub fn inline_svg(svg: &str) -> String {
    let mut s = svg.trim();
    if s.starts_with("<?xml")
        && let Some(end) = s.find("?>")
    {
        s = s[end + 2..].trim_start();
    }
    s.replace(" xmlns=\"http://www.w3.org/2000/svg\"", "")
        .replace(" xmlns:xlink=\"http://www.w3.org/1999/xlink\"", "")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped() {
        assert_eq!(
            escape("a < b & \"c\" > 'd'"),
            "a &lt; b &amp; &quot;c&quot; &gt; &#39;d&#39;"
        );
    }

    #[test]
    fn inlined_svg_has_no_namespace_reference() {
        let svg =
            "<?xml version=\"1.0\"?>\n<svg width=\"1\" xmlns=\"http://www.w3.org/2000/svg\"></svg>";
        assert_eq!(inline_svg(svg), "<svg width=\"1\"></svg>");
    }
}
