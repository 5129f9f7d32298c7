//! Drawing a [`Figure`] with `plotters`, to PNG and to SVG.
//!
//! Text is set in DejaVu Sans, bundled (`harness/assets/fonts/`, Bitstream
//! Vera licence next to it) and registered with plotters' `ab_glyph` font
//! support: no system font is looked up, so a figure looks the same on any
//! machine, and the same figure gives the same bytes.
//!
//! Points that cannot be drawn are skipped, never moved: a non-finite
//! coordinate, or a non-positive one on a logarithmic axis, breaks a line in
//! two instead of pulling it to 0. Each panel's plot area and ranges are
//! returned as [`PanelGeometry`], so a caller (a test) can map data to pixels.

use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::{Figure, MarkerAt, Panel, Rgb, SeriesStyle, format_number};

/// The size of a figure without one, `(width, height)` in pixels.
pub const DEFAULT_SIZE: (u32, u32) = (900, 560);

/// The height each panel after the first adds to a figure without a size.
pub const EXTRA_PANEL_HEIGHT: u32 = 320;

/// The colours of series without one, in order (Tableau 10).
pub const PALETTE: [Rgb; 10] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
];

/// The colour of markers without one.
pub const MARKER_COLOR: Rgb = Rgb(64, 64, 64);

/// The width of line series, pixels.
pub const LINE_WIDTH: u32 = 2;

/// The font family name the bundled font is registered under.
const FONT_FAMILY: &str = "sans-serif";

/// DejaVu Sans 2.37, from Debian's `fonts-dejavu-core`.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The bundled font could not be registered.
    #[error("the bundled font could not be loaded")]
    Font,
    /// plotters failed to draw.
    #[error("drawing failed: {0}")]
    Draw(String),
    /// PNG encoding failed.
    #[error("PNG encoding failed: {0}")]
    Encode(String),
    /// A figure of zero width or height.
    #[error("figure size {0}×{1} is empty")]
    EmptySize(u32, u32),
}

/// Where one panel's data landed: its plot area in pixels and its ranges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanelGeometry {
    /// Pixel columns of the plot area: `(left, right)`, both inside it.
    pub x_pixels: (i32, i32),
    /// Pixel rows of the plot area: `(top, bottom)`, both inside it.
    pub y_pixels: (i32, i32),
    /// The x range shown, `(low, high)`.
    pub x_range: (f64, f64),
    /// The y range shown, `(low, high)`.
    pub y_range: (f64, f64),
    /// Whether the x axis is logarithmic.
    pub x_log: bool,
    /// Whether the y axis is logarithmic.
    pub y_log: bool,
}

impl PanelGeometry {
    /// The pixel `(column, row)` a data point is drawn at (within a pixel of
    /// plotters' own rounding), or `None` when it cannot be drawn on these
    /// axes. Points outside the ranges map outside the plot area.
    pub fn to_pixel(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let fx = fraction(x, self.x_range, self.x_log)?;
        let fy = fraction(y, self.y_range, self.y_log)?;
        let (l, r) = self.x_pixels;
        let (t, b) = self.y_pixels;
        Some((
            f64::from(l) + fx * f64::from(r - l),
            f64::from(b) - fy * f64::from(b - t),
        ))
    }
}

fn fraction(v: f64, (lo, hi): (f64, f64), log: bool) -> Option<f64> {
    if !drawable(v, log) {
        return None;
    }
    Some(if log {
        (v.ln() - lo.ln()) / (hi.ln() - lo.ln())
    } else {
        (v - lo) / (hi - lo)
    })
}

/// Whether a coordinate can be drawn on an axis.
fn drawable(v: f64, log: bool) -> bool {
    v.is_finite() && (!log || v > 0.0)
}

/// A figure drawn as PNG.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedPng {
    /// The PNG file's bytes (8-bit RGB).
    pub png: Vec<u8>,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Each panel's geometry, top to bottom.
    pub panels: Vec<PanelGeometry>,
}

/// A figure drawn as SVG.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedSvg {
    /// The SVG document.
    pub svg: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Each panel's geometry, top to bottom (the same as the PNG's).
    pub panels: Vec<PanelGeometry>,
}

/// The size a figure is drawn at.
pub fn figure_size(fig: &Figure) -> (u32, u32) {
    fig.size.unwrap_or_else(|| {
        let extra = fig.panels.len().saturating_sub(1) as u32;
        (DEFAULT_SIZE.0, DEFAULT_SIZE.1 + extra * EXTRA_PANEL_HEIGHT)
    })
}

/// Draw `fig` to PNG.
pub fn render_png(fig: &Figure) -> Result<RenderedPng, PlotError> {
    let (width, height) = checked_size(fig)?;
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    let panels = {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let panels = draw_figure(&root, fig)?;
        root.present().map_err(draw_err)?;
        panels
    };
    let mut png = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| PlotError::Encode(e.to_string()))?;
        w.write_image_data(&buf)
            .map_err(|e| PlotError::Encode(e.to_string()))?;
        w.finish().map_err(|e| PlotError::Encode(e.to_string()))?;
    }
    Ok(RenderedPng {
        png,
        width,
        height,
        panels,
    })
}

/// Draw `fig` to SVG.
pub fn render_svg(fig: &Figure) -> Result<RenderedSvg, PlotError> {
    let (width, height) = checked_size(fig)?;
    let mut svg = String::new();
    let panels = {
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        let panels = draw_figure(&root, fig)?;
        root.present().map_err(draw_err)?;
        panels
    };
    Ok(RenderedSvg {
        svg,
        width,
        height,
        panels,
    })
}

fn checked_size(fig: &Figure) -> Result<(u32, u32), PlotError> {
    let (w, h) = figure_size(fig);
    if w == 0 || h == 0 {
        return Err(PlotError::EmptySize(w, h));
    }
    Ok((w, h))
}

fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, FONT).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

fn draw_err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

fn color(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
) -> Result<Vec<PanelGeometry>, PlotError> {
    register_font()?;
    root.fill(&WHITE).map_err(draw_err)?;
    let empty = [Panel::default()];
    let panels: &[Panel] = if fig.panels.is_empty() {
        &empty
    } else {
        &fig.panels
    };
    let areas = root.split_evenly((panels.len(), 1));
    let mut geometry = Vec::with_capacity(panels.len());
    // The palette restarts at each panel, so a Bode plot's magnitude and
    // phase of one loop share a colour when given in the same order.
    for (i, (panel, area)) in panels.iter().zip(&areas).enumerate() {
        let title = if i == 0 { fig.title.as_str() } else { "" };
        let x = axis_range(panel, Axis::X);
        let y = axis_range(panel, Axis::Y);
        let g = match (panel.x_log, panel.y_log) {
            (false, false) => draw_panel(area, title, panel, x.0..x.1, y.0..y.1),
            (true, false) => draw_panel(area, title, panel, (x.0..x.1).log_scale(), y.0..y.1),
            (false, true) => draw_panel(area, title, panel, x.0..x.1, (y.0..y.1).log_scale()),
            (true, true) => draw_panel(
                area,
                title,
                panel,
                (x.0..x.1).log_scale(),
                (y.0..y.1).log_scale(),
            ),
        }?;
        geometry.push(PanelGeometry {
            x_range: x,
            y_range: y,
            x_log: panel.x_log,
            y_log: panel.y_log,
            ..g
        });
    }
    Ok(geometry)
}

#[derive(Clone, Copy)]
enum Axis {
    X,
    Y,
}

/// The range an axis shows: the panel's own, or the drawable data and
/// markers padded by 5 % (of the decades, on a log axis).
fn axis_range(panel: &Panel, axis: Axis) -> (f64, f64) {
    let (given, log) = match axis {
        Axis::X => (panel.x_range, panel.x_log),
        Axis::Y => (panel.y_range, panel.y_log),
    };
    if let Some((lo, hi)) = given
        && drawable(lo, log)
        && drawable(hi, log)
        && lo < hi
    {
        return (lo, hi);
    }
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let mut take = |v: f64| {
        lo = lo.min(v);
        hi = hi.max(v);
    };
    for s in &panel.series {
        for &(x, y) in &s.points {
            // Only points drawn on both axes count.
            if drawable(x, panel.x_log) && drawable(y, panel.y_log) {
                take(match axis {
                    Axis::X => x,
                    Axis::Y => y,
                });
            }
        }
    }
    for m in &panel.markers {
        let v = match (m.at, axis) {
            (MarkerAt::VLine { x }, Axis::X) => Some(x),
            (MarkerAt::HLine { y }, Axis::Y) => Some(y),
            (MarkerAt::Point { x, y }, _)
                if drawable(x, panel.x_log) && drawable(y, panel.y_log) =>
            {
                Some(match axis {
                    Axis::X => x,
                    Axis::Y => y,
                })
            }
            _ => None,
        };
        if let Some(v) = v
            && drawable(v, log)
        {
            take(v);
        }
    }
    if lo > hi {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        let (l, h) = (lo.log10(), hi.log10());
        let pad = if h > l { 0.05 * (h - l) } else { 0.5 };
        (10f64.powf(l - pad), 10f64.powf(h + pad))
    } else {
        let pad = if hi > lo {
            0.05 * (hi - lo)
        } else if lo != 0.0 {
            0.1 * lo.abs()
        } else {
            1.0
        };
        (lo - pad, hi + pad)
    }
}

/// Split a series into the runs of points drawable on the panel's axes.
pub fn drawable_runs(points: &[(f64, f64)], x_log: bool, y_log: bool) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for &(x, y) in points {
        if drawable(x, x_log) && drawable(y, y_log) {
            run.push((x, y));
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

fn draw_panel<'a, DB, X, Y>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    panel: &Panel,
    x_spec: X,
    y_spec: Y,
) -> Result<PanelGeometry, PlotError>
where
    DB: DrawingBackend + 'a,
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let font = |size: u32| (FONT_FAMILY, size).into_font();
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(76);
    if !title.is_empty() {
        builder.caption(title, font(20));
    }
    let mut chart = builder
        .build_cartesian_2d(x_spec, y_spec)
        .map_err(draw_err)?;
    let fmt = |v: &f64| format_number(*v);
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .x_label_formatter(&fmt)
        .y_label_formatter(&fmt)
        .label_style(font(13))
        .axis_desc_style(font(15))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(draw_err)?;

    let (xp, yp) = chart.plotting_area().get_pixel_range();
    let (x_lo, x_hi) = (chart.x_range().start, chart.x_range().end);
    let (y_lo, y_hi) = (chart.y_range().start, chart.y_range().end);

    let mut labelled = false;
    for (i, s) in panel.series.iter().enumerate() {
        let c = color(s.color.unwrap_or(PALETTE[i % PALETTE.len()]));
        let line = ShapeStyle::from(&c).stroke_width(LINE_WIDTH);
        let runs = drawable_runs(&s.points, panel.x_log, panel.y_log);
        for (k, run) in runs.iter().enumerate() {
            let anno = match s.style {
                SeriesStyle::Points => chart
                    .draw_series(run.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(draw_err)?,
                _ if run.len() == 1 => chart
                    .draw_series(std::iter::once(Circle::new(run[0], 2, c.filled())))
                    .map_err(draw_err)?,
                SeriesStyle::Line => chart
                    .draw_series(LineSeries::new(run.iter().copied(), line))
                    .map_err(draw_err)?,
                SeriesStyle::Dashed => chart
                    .draw_series(DashedLineSeries::new(run.iter().copied(), 8, 5, line))
                    .map_err(draw_err)?,
            };
            if k == 0 && !s.label.is_empty() {
                labelled = true;
                // The legend's sample: a dot for points, a short line else
                // (one element type for both, one part vanishing).
                let (r, half) = match s.style {
                    SeriesStyle::Points => (3, 0),
                    _ => (0, 10),
                };
                anno.label(s.label.as_str()).legend(move |(x, y)| {
                    EmptyElement::at((x + 10, y))
                        + Circle::new((0, 0), r, c.filled())
                        + PathElement::new(vec![(-half, 0), (half, 0)], c.stroke_width(LINE_WIDTH))
                });
            }
        }
    }

    for m in &panel.markers {
        let c = color(m.color.unwrap_or(MARKER_COLOR));
        let style = ShapeStyle::from(&c).stroke_width(1);
        let label = || Text::new(m.label.clone(), (4, 4), font(13).color(&c));
        match m.at {
            MarkerAt::VLine { x } if drawable(x, panel.x_log) => {
                chart
                    .draw_series(DashedLineSeries::new([(x, y_lo), (x, y_hi)], 6, 4, style))
                    .map_err(draw_err)?;
                chart
                    .draw_series(std::iter::once(EmptyElement::at((x, y_hi)) + label()))
                    .map_err(draw_err)?;
            }
            MarkerAt::HLine { y } if drawable(y, panel.y_log) => {
                chart
                    .draw_series(DashedLineSeries::new([(x_lo, y), (x_hi, y)], 6, 4, style))
                    .map_err(draw_err)?;
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((x_lo, y))
                            + Text::new(m.label.clone(), (4, -18), font(13).color(&c)),
                    ))
                    .map_err(draw_err)?;
            }
            MarkerAt::Point { x, y } if drawable(x, panel.x_log) && drawable(y, panel.y_log) => {
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((x, y))
                            + Circle::new((0, 0), 5, style.stroke_width(2))
                            + Text::new(m.label.clone(), (8, -18), font(13).color(&c)),
                    ))
                    .map_err(draw_err)?;
            }
            _ => {}
        }
    }

    if labelled {
        chart
            .configure_series_labels()
            .label_font(font(13))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(draw_err)?;
    }

    Ok(PanelGeometry {
        x_pixels: (xp.start, xp.end - 1),
        y_pixels: (yp.start, yp.end - 1),
        x_range: (x_lo, x_hi),
        y_range: (y_lo, y_hi),
        x_log: false,
        y_log: false,
    })
}
