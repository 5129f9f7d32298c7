//! Commissioning reports as data, and their renderers.
//!
//! The commissioning engine fills a [`Document`] from its results — sections
//! of paragraphs, [`Figure`]s, [`Table`]s and [`Verdict`]s — and
//! [`write_report`] renders it into a directory:
//!
//! ```text
//! <dir>/report.html          one self-contained file (inline CSS, inline SVG figures)
//! <dir>/report.md            a Markdown summary, figures linked as figures/<id>.png
//! <dir>/figures/<id>.png     each figure as a bitmap
//! <dir>/figures/<id>.svg     and as a vector drawing
//! ```
//!
//! The model knows nothing of the bench: a figure is panels of series of
//! `(x, y)` points with markers, a table is strings. Rendering is
//! deterministic: the same document gives the same bytes (the renderer reads
//! no clock; dates belong in [`Document::meta`]).
//!
//! - [`plot`]: a [`Figure`] to PNG and SVG with `plotters` and a bundled font.
//! - [`html`]: the HTML report.
//! - [`markdown`]: the Markdown summary.

pub mod html;
pub mod markdown;
pub mod plot;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::verdict::{Limit, Location, Outcome, Verdict};

/// A whole report.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Document {
    /// The title (`BPC commissioning — bench A`).
    pub title: String,
    /// A line under the title, when there is one.
    pub subtitle: Option<String>,
    /// Key-value lines shown under the title, in order: bench, seed, date,
    /// config hash, wall time… The overall outcome is computed from the
    /// verdicts and shown next to them; it need not be given here.
    pub meta: Vec<(String, String)>,
    /// The sections, in order.
    pub sections: Vec<Section>,
}

impl Document {
    /// An empty document with a title.
    pub fn new(title: impl Into<String>) -> Document {
        Document {
            title: title.into(),
            ..Document::default()
        }
    }

    /// Every verdict of every section, in order.
    pub fn verdicts(&self) -> impl Iterator<Item = &Verdict> {
        self.sections.iter().flat_map(|s| s.verdicts.iter())
    }

    /// The worst outcome over all sections (a document without verdicts
    /// passes).
    pub fn overall(&self) -> Outcome {
        self.verdicts()
            .map(|v| v.outcome)
            .max()
            .unwrap_or(Outcome::Pass)
    }

    /// Every figure of every section, in order.
    pub fn figures(&self) -> impl Iterator<Item = &Figure> {
        self.sections.iter().flat_map(|s| s.figures.iter())
    }
}

/// One section: a heading, then its paragraphs, verdicts, tables and figures.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Section {
    /// The heading.
    pub heading: String,
    /// Paragraphs of plain text (escaped by the renderers, not markup).
    pub paragraphs: Vec<String>,
    /// Figures.
    pub figures: Vec<Figure>,
    /// Tables.
    pub tables: Vec<Table>,
    /// Verdicts judged in this section.
    pub verdicts: Vec<Verdict>,
}

impl Section {
    /// An empty section with a heading.
    pub fn new(heading: impl Into<String>) -> Section {
        Section {
            heading: heading.into(),
            ..Section::default()
        }
    }
}

/// A figure: one or more panels stacked vertically sharing the figure's
/// width (a Bode plot is two: magnitude over phase; a calibration fit is the
/// fit over its residuals).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Figure {
    /// The file stem (`figures/<id>.png`) and the HTML anchor: letters,
    /// digits, `_`, `-` and `.`, not starting with `.`; unique in a document.
    pub id: String,
    /// The title drawn above the first panel.
    pub title: String,
    /// The panels, top to bottom (a figure without panels draws one empty
    /// panel).
    pub panels: Vec<Panel>,
    /// Size in pixels, `(width, height)`; `None` for [`plot::DEFAULT_SIZE`].
    pub size: Option<(u32, u32)>,
}

impl Figure {
    /// A figure of one panel.
    pub fn single(id: impl Into<String>, title: impl Into<String>, panel: Panel) -> Figure {
        Figure {
            id: id.into(),
            title: title.into(),
            panels: vec![panel],
            size: None,
        }
    }
}

/// One set of axes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Panel {
    /// The x axis label, with its unit (`frequency [Hz]`).
    pub x_label: String,
    /// The y axis label, with its unit.
    pub y_label: String,
    /// Logarithmic x axis (points with `x ≤ 0` are then skipped).
    pub x_log: bool,
    /// Logarithmic y axis (points with `y ≤ 0` are then skipped).
    pub y_log: bool,
    /// The x range shown; `None` fits the data and markers.
    pub x_range: Option<(f64, f64)>,
    /// The y range shown; `None` fits the data and markers.
    pub y_range: Option<(f64, f64)>,
    /// The series, drawn in order (later ones on top).
    pub series: Vec<Series>,
    /// Markers: vertical or horizontal lines and labelled points.
    pub markers: Vec<Marker>,
}

impl Panel {
    /// An empty panel with axis labels and linear axes.
    pub fn new(x_label: impl Into<String>, y_label: impl Into<String>) -> Panel {
        Panel {
            x_label: x_label.into(),
            y_label: y_label.into(),
            ..Panel::default()
        }
    }

    /// The same panel with both axes logarithmic.
    pub fn log_log(mut self) -> Panel {
        self.x_log = true;
        self.y_log = true;
        self
    }

    /// The same panel with a logarithmic x axis only (Bode plots).
    pub fn log_x(mut self) -> Panel {
        self.x_log = true;
        self
    }
}

/// A data series.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Series {
    /// The legend label (an empty label is left out of the legend).
    pub label: String,
    /// The points. Non-finite ones (and non-positive ones on a log axis)
    /// are skipped: a line breaks there rather than being pulled to 0.
    pub points: Vec<(f64, f64)>,
    /// How it is drawn.
    pub style: SeriesStyle,
    /// Its colour; `None` takes the next one of [`plot::PALETTE`].
    pub color: Option<Rgb>,
}

impl Series {
    /// A solid line.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.into(),
            points,
            style: SeriesStyle::Line,
            color: None,
        }
    }

    /// A dashed line (requirement curves, fits).
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            style: SeriesStyle::Dashed,
            ..Series::line(label, points)
        }
    }

    /// Unconnected points (measurements).
    pub fn points(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            style: SeriesStyle::Points,
            ..Series::line(label, points)
        }
    }

    /// The same series in a given colour.
    pub fn with_color(mut self, color: Rgb) -> Series {
        self.color = Some(color);
        self
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeriesStyle {
    /// A solid line through the points.
    #[default]
    Line,
    /// A dashed line through the points.
    Dashed,
    /// A small filled circle at each point.
    Points,
}

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// `#rrggbb`, lower case.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0, self.1, self.2)
    }
}

/// A labelled mark on a panel: the UGF, a margin, a corner frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// The label written next to it.
    pub label: String,
    /// Where it is.
    pub at: MarkerAt,
    /// Its colour; `None` for dark grey.
    pub color: Option<Rgb>,
}

impl Marker {
    /// A vertical line at `x`.
    pub fn vline(label: impl Into<String>, x: f64) -> Marker {
        Marker {
            label: label.into(),
            at: MarkerAt::VLine { x },
            color: None,
        }
    }

    /// A horizontal line at `y`.
    pub fn hline(label: impl Into<String>, y: f64) -> Marker {
        Marker {
            label: label.into(),
            at: MarkerAt::HLine { y },
            color: None,
        }
    }

    /// A point at `(x, y)`.
    pub fn point(label: impl Into<String>, x: f64, y: f64) -> Marker {
        Marker {
            label: label.into(),
            at: MarkerAt::Point { x, y },
            color: None,
        }
    }
}

/// Where a [`Marker`] is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MarkerAt {
    /// A vertical line across the panel at `x`.
    VLine {
        /// Its abscissa.
        x: f64,
    },
    /// A horizontal line across the panel at `y`.
    HLine {
        /// Its ordinate.
        y: f64,
    },
    /// A point.
    Point {
        /// Its abscissa.
        x: f64,
        /// Its ordinate.
        y: f64,
    },
}

/// A table of strings (matrices, theory against measurement).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Table {
    /// The caption.
    pub caption: String,
    /// Column headings.
    pub header: Vec<String>,
    /// Rows; a row shorter than the header is padded with empty cells.
    pub rows: Vec<Vec<String>>,
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportFiles {
    /// `<dir>/report.html`.
    pub html: PathBuf,
    /// `<dir>/report.md`.
    pub markdown: PathBuf,
    /// Each figure's files, in document order.
    pub figures: Vec<FigureFiles>,
}

/// One figure's files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FigureFiles {
    /// The figure's id.
    pub id: String,
    /// `<dir>/figures/<id>.png`.
    pub png: PathBuf,
    /// `<dir>/figures/<id>.svg`.
    pub svg: PathBuf,
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Creating a directory or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A figure id that is not a safe file stem.
    #[error("figure id {0:?} is not a file stem (letters, digits, '_', '-', '.')")]
    BadFigureId(String),
    /// Two figures with the same id.
    #[error("figure id {0:?} is used twice")]
    DuplicateFigureId(String),
    /// Drawing a figure failed.
    #[error("figure {id:?}: {source}")]
    Plot {
        /// The figure's id.
        id: String,
        /// What went wrong.
        #[source]
        source: plot::PlotError,
    },
}

/// Whether `id` is a safe file stem: non-empty, ASCII letters, digits, `_`,
/// `-` and `.`, not starting with `.`.
pub fn is_valid_figure_id(id: &str) -> bool {
    !id.is_empty()
        && !id.starts_with('.')
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// Check every figure id of `doc`: valid and unique.
pub fn check_figure_ids(doc: &Document) -> Result<(), ReportError> {
    let mut seen = BTreeSet::new();
    for f in doc.figures() {
        if !is_valid_figure_id(&f.id) {
            return Err(ReportError::BadFigureId(f.id.clone()));
        }
        if !seen.insert(f.id.as_str()) {
            return Err(ReportError::DuplicateFigureId(f.id.clone()));
        }
    }
    Ok(())
}

/// Render `doc` into `dir` (created if missing): `report.html`, `report.md`,
/// and `figures/<id>.png` and `.svg` for each figure. Existing files of the
/// same names are replaced; nothing else in `dir` is touched.
pub fn write_report(doc: &Document, dir: &Path) -> Result<ReportFiles, ReportError> {
    check_figure_ids(doc)?;
    let figures_dir = dir.join("figures");
    std::fs::create_dir_all(&figures_dir).map_err(|source| ReportError::Io {
        path: figures_dir.clone(),
        source,
    })?;
    let mut svgs = Vec::new();
    let mut files = Vec::new();
    for fig in doc.figures() {
        let plot_err = |source| ReportError::Plot {
            id: fig.id.clone(),
            source,
        };
        let png = plot::render_png(fig).map_err(plot_err)?;
        let svg = plot::render_svg(fig).map_err(plot_err)?;
        let png_path = figures_dir.join(format!("{}.png", fig.id));
        let svg_path = figures_dir.join(format!("{}.svg", fig.id));
        write(&png_path, &png.png)?;
        write(&svg_path, svg.svg.as_bytes())?;
        svgs.push((fig.id.clone(), svg.svg));
        files.push(FigureFiles {
            id: fig.id.clone(),
            png: png_path,
            svg: svg_path,
        });
    }
    let html_path = dir.join("report.html");
    let md_path = dir.join("report.md");
    write(&html_path, html::render(doc, &svgs).as_bytes())?;
    write(&md_path, markdown::render(doc, "figures").as_bytes())?;
    Ok(ReportFiles {
        html: html_path,
        markdown: md_path,
        figures: files,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    std::fs::write(path, bytes).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// A number for a person: four significant digits, scientific notation
/// outside `[1e-3, 1e5)`, `NaN`, `inf` and `-inf` spelled out.
pub fn format_number(x: f64) -> String {
    if x.is_nan() {
        return "NaN".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (1e-3..1e5).contains(&a) {
        let digits = (3 - a.log10().floor() as i32).max(0) as usize;
        let s = format!("{x:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{x:.3e}");
        // 4.200e-6 → 4.2e-6
        match s.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => s,
        }
    }
}

/// A limit for a person (`≤ 4.2e-6 m`, `≥ 40 deg`, `[18, 22] Hz`,
/// `below itf_x.txt over [1, 100] Hz`).
pub fn format_limit(limit: &Limit, unit: &str) -> String {
    let u = if unit.is_empty() || unit == "1" {
        String::new()
    } else {
        format!(" {unit}")
    };
    match limit {
        Limit::Below { max } => format!("≤ {}{u}", format_number(*max)),
        Limit::Above { min } => format!("≥ {}{u}", format_number(*min)),
        Limit::Range { min, max } => {
            format!("[{}, {}]{u}", format_number(*min), format_number(*max))
        }
        Limit::BelowCurve {
            curve,
            low_hz,
            high_hz,
        } => format!(
            "below {curve} over [{}, {}] Hz",
            format_number(*low_hz),
            format_number(*high_hz)
        ),
    }
}

/// A measured value with its unit.
pub fn format_measured(v: &Verdict) -> String {
    if v.unit.is_empty() || v.unit == "1" {
        format_number(v.measured)
    } else {
        format!("{} {}", format_number(v.measured), v.unit)
    }
}

/// Where the worst margin was, for a person (`theta_y at 12.3 Hz`); empty
/// when the location is unknown.
pub fn format_location(at: &Location) -> String {
    let mut parts = Vec::new();
    if let Some(d) = &at.dof {
        parts.push(d.clone());
    }
    if let Some(f) = at.frequency_hz {
        parts.push(format!("at {} Hz", format_number(f)));
    }
    if let Some((lo, hi)) = at.band_hz {
        parts.push(format!(
            "in [{}, {}] Hz",
            format_number(lo),
            format_number(hi)
        ));
    }
    parts.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_formatted_for_people() {
        assert_eq!(format_number(4.2e-6), "4.2e-6");
        assert_eq!(format_number(20.0), "20");
        assert_eq!(format_number(0.12346), "0.1235");
        assert_eq!(format_number(-72.25), "-72.25");
        assert_eq!(format_number(12345.0), "12345");
        assert_eq!(format_number(1.0e6), "1e6");
        assert_eq!(format_number(f64::NAN), "NaN");
        assert_eq!(format_number(f64::NEG_INFINITY), "-inf");
        assert_eq!(format_number(0.0), "0");
    }

    #[test]
    fn limits_and_locations_read_as_text() {
        assert_eq!(
            format_limit(&Limit::Below { max: 4.2e-6 }, "m"),
            "≤ 4.2e-6 m"
        );
        assert_eq!(
            format_limit(
                &Limit::Range {
                    min: 18.0,
                    max: 22.0
                },
                "Hz"
            ),
            "[18, 22] Hz"
        );
        assert_eq!(format_limit(&Limit::Above { min: 40.0 }, "1"), "≥ 40");
        let at = Location {
            dof: Some("theta_y".into()),
            frequency_hz: Some(12.5),
            band_hz: None,
        };
        assert_eq!(format_location(&at), "theta_y at 12.5 Hz");
        assert_eq!(format_location(&Location::default()), "");
    }

    #[test]
    fn figure_ids_must_be_unique_file_stems() {
        assert!(is_valid_figure_id("asd.theta_y-open"));
        assert!(!is_valid_figure_id("../x"));
        assert!(!is_valid_figure_id(".hidden"));
        assert!(!is_valid_figure_id("a b"));
        assert!(!is_valid_figure_id(""));
        let mut doc = Document::new("t");
        let mut s = Section::new("s");
        s.figures
            .push(Figure::single("a", "A", Panel::new("x", "y")));
        s.figures
            .push(Figure::single("a", "A", Panel::new("x", "y")));
        doc.sections.push(s);
        assert!(matches!(
            check_figure_ids(&doc),
            Err(ReportError::DuplicateFigureId(id)) if id == "a"
        ));
    }
}
