//! The report renderers: figures are real images whose curves land where
//! the data says, the HTML is self-contained and escaped, the Markdown is
//! pinned by a snapshot.

use bpc_harness::report::plot::{PanelGeometry, render_png, render_svg};
use bpc_harness::report::{
    Document, Figure, Marker, Panel, Rgb, Section, Series, Table, markdown, write_report,
};
use bpc_harness::verdict::{Limit, Location, Verdict};

const RED: Rgb = Rgb(230, 0, 0);

/// A decoded PNG: width, height, RGB bytes.
struct Image {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Image {
    fn decode(bytes: &[u8]) -> Image {
        let mut dec = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .expect("a PNG");
        let mut buf = vec![0; dec.output_buffer_size().expect("size")];
        let info = dec.next_frame(&mut buf).expect("a frame");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        Image {
            width: info.width as usize,
            height: info.height as usize,
            rgb: buf,
        }
    }

    fn is(&self, x: i64, y: i64, c: Rgb) -> bool {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return false;
        }
        let i = (y as usize * self.width + x as usize) * 3;
        self.rgb[i..i + 3] == [c.0, c.1, c.2]
    }

    /// Whether a pixel of colour `c` lies within `r` pixels of `(x, y)`.
    fn near(&self, (x, y): (f64, f64), r: i64, c: Rgb) -> bool {
        let (x, y) = (x.round() as i64, y.round() as i64);
        (-r..=r).any(|dx| (-r..=r).any(|dy| self.is(x + dx, y + dy, c)))
    }

    /// Pixels of colour `c` in the rectangle `[x0, x1] × [y0, y1]`.
    fn count(&self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb) -> usize {
        (y0..=y1)
            .flat_map(|y| (x0..=x1).map(move |x| (x, y)))
            .filter(|&(x, y)| self.is(x, y, c))
            .count()
    }
}

fn line_figure(points: Vec<(f64, f64)>) -> Figure {
    let mut panel = Panel::new("x [1]", "y [1]");
    panel.x_range = Some((0.0, 1.0));
    panel.y_range = Some((0.0, 1.0));
    panel.series.push(Series::line("", points).with_color(RED));
    Figure::single("line", "a straight line", panel)
}

fn diagonal(n: usize) -> Vec<(f64, f64)> {
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            (t, t)
        })
        .collect()
}

fn px(g: &PanelGeometry, x: f64, y: f64) -> (f64, f64) {
    g.to_pixel(x, y).expect("drawable")
}

#[test]
fn a_straight_line_is_drawn_where_the_data_says() {
    let out = render_png(&line_figure(diagonal(10))).unwrap();
    let img = Image::decode(&out.png);
    assert_eq!(
        (img.width, img.height),
        (out.width as usize, out.height as usize)
    );
    let g = &out.panels[0];
    // The plot area is inside the image and not degenerate.
    assert!(g.x_pixels.0 > 0 && g.x_pixels.1 < out.width as i32 - 1);
    assert!(g.y_pixels.0 > 0 && g.y_pixels.1 < out.height as i32 - 1);
    assert!(g.x_pixels.1 - g.x_pixels.0 > 400 && g.y_pixels.1 - g.y_pixels.0 > 300);
    // Along the diagonal, every 1/50th, a red pixel within 2 px.
    for i in 0..=50 {
        let t = i as f64 / 50.0;
        assert!(img.near(px(g, t, t), 2, RED), "no red near t = {t}");
    }
    // Off the diagonal (the lower-right and upper-left corners of the data
    // square), none.
    let (a, b) = (px(g, 0.6, 0.1), px(g, 0.9, 0.4));
    assert_eq!(
        img.count((a.0 as i64, b.1 as i64), (b.0 as i64, a.1 as i64), RED),
        0
    );
    let (a, b) = (px(g, 0.1, 0.6), px(g, 0.4, 0.9));
    assert_eq!(
        img.count((a.0 as i64, b.1 as i64), (b.0 as i64, a.1 as i64), RED),
        0
    );
    // And red is there at all in quantity (a line, not a dot).
    let all = img.count((0, 0), (img.width as i64 - 1, img.height as i64 - 1), RED);
    assert!(all > 400, "{all} red pixels");
}

#[test]
fn a_power_law_is_straight_on_log_log_axes() {
    // y = 1e-9 · f^-2 over 1 … 1000 Hz: five decades down on log axes.
    let points: Vec<(f64, f64)> = (0..=60)
        .map(|i| {
            let f = 10f64.powf(i as f64 / 20.0);
            (f, 1e-9 / (f * f))
        })
        .collect();
    let mut panel = Panel::new("frequency [Hz]", "ASD [rad/√Hz]").log_log();
    panel
        .series
        .push(Series::line("open loop", points.clone()).with_color(RED));
    let fig = Figure::single("asd", "power law", panel);
    let out = render_png(&fig).unwrap();
    let g = &out.panels[0];
    assert!(g.x_log && g.y_log);
    // The fitted ranges cover the data with a margin.
    assert!(g.x_range.0 < 1.0 && g.x_range.1 > 1000.0);
    assert!(g.y_range.0 < 1e-15 && g.y_range.1 > 1e-9);
    let img = Image::decode(&out.png);
    for &(f, y) in points.iter().step_by(3) {
        assert!(img.near(px(g, f, y), 2, RED), "no red near f = {f}");
    }
    // The pixel path is a straight line: the middle point is half way
    // between the ends.
    let (a, m, b) = (
        px(g, 1.0, 1e-9),
        px(g, 10f64.powf(1.5), 1e-12),
        px(g, 1e3, 1e-15),
    );
    assert!((m.0 - 0.5 * (a.0 + b.0)).abs() < 1.0 && (m.1 - 0.5 * (a.1 + b.1)).abs() < 1.0);
    // Nothing red above the line in the upper right.
    let (p, q) = (px(g, 100.0, 1e-10), px(g, 900.0, 1e-12));
    assert_eq!(
        img.count((p.0 as i64, p.1 as i64), (q.0 as i64, q.1 as i64), RED),
        0
    );
}

#[test]
fn nan_points_break_the_line_and_are_not_pulled_to_zero() {
    let mut points = diagonal(10);
    points[5].1 = f64::NAN; // (0.5, NaN)
    points[6].0 = f64::INFINITY;
    let out = render_png(&line_figure(points)).unwrap();
    let g = &out.panels[0];
    let img = Image::decode(&out.png);
    // The line is drawn on both sides of the gap…
    assert!(img.near(px(g, 0.2, 0.2), 2, RED));
    assert!(img.near(px(g, 0.8, 0.8), 2, RED));
    // …not through it (0.4 → 0.7 is missing), and never down to y = 0
    // anywhere but at the start.
    assert!(!img.near(px(g, 0.55, 0.55), 2, RED));
    let (a, b) = (px(g, 0.15, 0.0), px(g, 1.0, 0.1));
    assert_eq!(
        img.count((a.0 as i64, b.1 as i64), (b.0 as i64, a.1 as i64), RED),
        0
    );
}

#[test]
fn non_positive_values_are_skipped_on_log_axes() {
    let mut panel = Panel::new("f [Hz]", "|H| [1]").log_log();
    panel.x_range = Some((1.0, 100.0));
    panel.y_range = Some((1.0, 100.0));
    panel.series.push(
        Series::line(
            "",
            vec![
                (1.0, 1.0),
                (3.0, 3.0),
                (10.0, 0.0),
                (30.0, 30.0),
                (100.0, 100.0),
            ],
        )
        .with_color(RED),
    );
    panel
        .series
        .push(Series::line("", vec![(-1.0, 5.0), (0.0, 5.0)]));
    let fig = Figure::single("log", "log", panel);
    let out = render_png(&fig).unwrap();
    let g = &out.panels[0];
    let img = Image::decode(&out.png);
    assert!(img.near(px(g, 2.0, 2.0), 2, RED));
    assert!(img.near(px(g, 50.0, 50.0), 2, RED));
    assert!(!img.near(px(g, 10.0, 10.0), 3, RED));
    // Nothing along the bottom edge: the zero was not clamped to the axis.
    let (a, b) = (px(g, 5.0, 1.0), px(g, 20.0, 1.5));
    assert_eq!(
        img.count((a.0 as i64, b.1 as i64), (b.0 as i64, a.1 as i64), RED),
        0
    );
    // Auto ranges ignore what cannot be drawn.
    let mut p = Panel::new("f", "y").log_log();
    p.series.push(Series::line(
        "",
        vec![(0.0, 1.0), (10.0, 10.0), (100.0, -3.0), (1000.0, 1000.0)],
    ));
    let out = render_png(&Figure::single("r", "r", p)).unwrap();
    let g = out.panels[0];
    assert!(g.x_range.0 > 1.0 && g.x_range.0 < 10.0, "{:?}", g.x_range);
    assert!(g.y_range.0 > 1.0 && g.y_range.0 < 10.0, "{:?}", g.y_range);
}

/// The `(x, y)` points of every `<polyline>` of a colour in an SVG.
fn svg_polylines(svg: &str, hex: &str) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    for chunk in svg.split("<polyline").skip(1) {
        let tag = &chunk[..chunk.find("/>").expect("closed")];
        if !tag.to_ascii_lowercase().contains(hex) {
            continue;
        }
        let start = tag.find("points=\"").expect("points") + 8;
        let end = start + tag[start..].find('"').unwrap();
        out.push(
            tag[start..end]
                .split_whitespace()
                .map(|p| {
                    let (x, y) = p.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect(),
        );
    }
    out
}

#[test]
fn svg_polylines_follow_the_curve() {
    let out = render_svg(&line_figure(diagonal(10))).unwrap();
    assert!(out.svg.starts_with("<svg"), "{}", &out.svg[..60]);
    let g = &out.panels[0];
    let lines = svg_polylines(&out.svg, &RED.hex());
    assert_eq!(lines.len(), 1, "one red polyline");
    assert_eq!(lines[0].len(), 11);
    for (i, &(x, y)) in lines[0].iter().enumerate() {
        let t = i as f64 / 10.0;
        let (ex, ey) = px(g, t, t);
        assert!(
            (x - ex).abs() <= 1.5 && (y - ey).abs() <= 1.5,
            "{i}: ({x}, {y}) vs ({ex}, {ey})"
        );
    }
    // With a NaN the line is two polylines, no point near y = 0 after x = 0.
    let mut points = diagonal(10);
    points[5].1 = f64::NAN;
    let out = render_svg(&line_figure(points)).unwrap();
    let lines = svg_polylines(&out.svg, &RED.hex());
    assert_eq!(lines.iter().map(Vec::len).collect::<Vec<_>>(), [5, 5]);
    let bottom = px(&out.panels[0], 0.0, 0.0).1;
    assert!(
        lines
            .iter()
            .flatten()
            .skip(1)
            .all(|&(_, y)| y < bottom - 10.0)
    );
}

fn bode() -> Figure {
    let f: Vec<f64> = (0..=40).map(|i| 10f64.powf(i as f64 / 10.0)).collect();
    let mag = f.iter().map(|&f| (f, -20.0 * (f / 20.0).log10())).collect();
    let phase = f
        .iter()
        .map(|&f| (f, -90.0 - 60.0 * (f / 1e4).min(1.0)))
        .collect();
    let mut top = Panel::new("frequency [Hz]", "|G| [dB]").log_x();
    top.series.push(Series::line("open loop", mag));
    top.markers.push(Marker::vline("UGF 20 Hz", 20.0));
    top.markers.push(Marker::hline("0 dB", 0.0));
    let mut bottom = Panel::new("frequency [Hz]", "phase [deg]").log_x();
    bottom.series.push(Series::line("open loop", phase));
    bottom.markers.push(Marker::point("PM 72°", 20.0, -108.0));
    Figure {
        id: "bode.x".into(),
        title: "x loop".into(),
        panels: vec![top, bottom],
        size: None,
    }
}

fn asd() -> Figure {
    let f: Vec<f64> = (0..=300)
        .map(|i| 10f64.powf(-1.0 + i as f64 / 100.0))
        .collect();
    let open: Vec<(f64, f64)> = f
        .iter()
        .map(|&f| (f, 1e-8 / (1.0 + f * f).sqrt()))
        .collect();
    let closed: Vec<(f64, f64)> = open
        .iter()
        .map(|&(f, a)| (f, a * (f / 20.0).min(1.0)))
        .collect();
    let mut cum = closed.clone();
    let mut acc = 0.0;
    for i in (0..cum.len()).rev() {
        let df = if i + 1 < cum.len() {
            cum[i + 1].0 - cum[i].0
        } else {
            0.0
        };
        acc += closed[i].1 * closed[i].1 * df;
        cum[i].1 = acc.sqrt();
    }
    let mut p = Panel::new("frequency [Hz]", "θy ASD [rad/√Hz]").log_log();
    p.series.push(Series::line("open loop (95 %)", open));
    p.series.push(Series::line("closed loop", closed));
    p.series.push(Series::dashed("cumulative RMS [rad]", cum));
    p.series.push(
        Series::dashed("requirement", vec![(0.1, 1e-9), (1000.0, 1e-9)]).with_color(Rgb(0, 0, 0)),
    );
    Figure::single("asd.theta_y", "θy: open and closed loop", p)
}

#[test]
fn same_figure_same_bytes_and_bode_panels_stack() {
    let fig = bode();
    let a = render_png(&fig).unwrap();
    let b = render_png(&fig).unwrap();
    assert_eq!(a.png, b.png);
    assert_eq!(render_svg(&fig).unwrap().svg, render_svg(&fig).unwrap().svg);
    assert_eq!(a.panels.len(), 2);
    assert!(a.panels[0].y_pixels.1 < a.panels[1].y_pixels.0, "stacked");
    assert_eq!(a.panels[0].x_pixels.0, a.panels[1].x_pixels.0, "aligned");
    // Empty figures and series still draw.
    let empty = Figure {
        id: "e".into(),
        title: String::new(),
        panels: vec![],
        size: Some((200, 150)),
    };
    assert_eq!(Image::decode(&render_png(&empty).unwrap().png).width, 200);
    let mut p = Panel::new("x", "y").log_log();
    p.series.push(Series::points("nothing", vec![]));
    p.series
        .push(Series::dashed("all NaN", vec![(f64::NAN, 1.0)]));
    render_png(&Figure::single("n", "n", p.clone())).unwrap();
    render_svg(&Figure::single("n", "n", p)).unwrap();
}

fn verdict(id: &str, limit: Limit, measured: f64, unit: &str, dof: Option<&str>) -> Verdict {
    Verdict::new(
        id,
        id.split('.').next().unwrap(),
        format!("{id} <check>"),
        limit,
        0.1,
        measured,
        unit,
        Location {
            dof: dof.map(String::from),
            frequency_hz: None,
            band_hz: None,
        },
    )
}

fn small_document() -> Document {
    let mut doc = Document::new("BPC commissioning <bench A>");
    doc.subtitle = Some("Beam pointing control & acceptance".into());
    doc.meta = vec![
        ("bench".into(), "sim".into()),
        ("seed".into(), "42".into()),
        ("config hash".into(), "9f2c1e".into()),
    ];
    let mut cal = Section::new("Calibration");
    cal.paragraphs
        .push("PSD gains fitted; see https://example.invalid for nothing. a < b | c".into());
    cal.verdicts.push(verdict(
        "calibrate.psd.gain_x",
        Limit::Range { min: 0.9, max: 1.1 },
        1.02,
        "1",
        Some("x"),
    ));
    cal.tables.push(Table {
        caption: "Sensing matrix".into(),
        header: vec!["".into(), "theory".into(), "measured".into()],
        rows: vec![
            vec!["x".into(), "1.00".into(), "0.98".into()],
            vec!["y".into(), "1.00".into()],
        ],
    });
    let mut fit = Panel::new("drive [V]", "position [mm]");
    fit.series.push(Series::points(
        "measured",
        vec![(0.0, 0.01), (1.0, 1.02), (2.0, 1.97)],
    ));
    fit.series
        .push(Series::line("fit", vec![(0.0, 0.0), (2.0, 2.0)]));
    let mut resid = Panel::new("drive [V]", "residual [mm]");
    resid.series.push(Series::points(
        "",
        vec![(0.0, 0.01), (1.0, 0.02), (2.0, -0.03)],
    ));
    cal.figures.push(Figure {
        id: "cal.piezo_x".into(),
        title: "piezo x calibration".into(),
        panels: vec![fit, resid],
        size: None,
    });
    let mut acc = Section::new("Acceptance");
    acc.verdicts.push(verdict(
        "accept.lf.theta_y",
        Limit::Below { max: 4.2e-9 },
        4.0e-9,
        "rad",
        Some("theta_y"),
    ));
    acc.verdicts.push(verdict(
        "loop.tf.x.phase_margin",
        Limit::Above { min: 40.0 },
        30.0,
        "deg",
        None,
    ));
    doc.sections = vec![cal, acc];
    doc
}

#[test]
fn markdown_summary_snapshot() {
    let md = markdown::render(&small_document(), "figures");
    expect_test::expect_file!["snapshots/report_small.md"].assert_eq(&md);
}

#[test]
fn write_report_writes_a_self_contained_html_and_the_figures() {
    // Left in place after the run for a person to look at.
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("report");
    let _ = std::fs::remove_dir_all(&dir);
    let mut doc = small_document();
    doc.sections[1].figures.push(bode());
    doc.sections[1].figures.push(asd());
    let files = write_report(&doc, &dir).unwrap();
    assert_eq!(files.html, dir.join("report.html"));
    assert_eq!(files.figures.len(), 3);
    let png = std::fs::read(&files.figures[0].png).unwrap();
    assert_eq!(Image::decode(&png).width, 900);
    assert!(
        std::fs::read_to_string(&files.figures[0].svg)
            .unwrap()
            .contains("<svg")
    );

    let html = std::fs::read_to_string(&files.html).unwrap();
    for s in &doc.sections {
        assert!(
            html.contains(&format!("<h2>{}</h2>", s.heading)),
            "{}",
            s.heading
        );
    }
    for v in doc.verdicts() {
        let row = format!(
            "<tr class=\"verdict {}\" data-verdict=\"{}\">",
            v.outcome.name(),
            v.id
        );
        assert!(html.contains(&row), "{row}");
    }
    assert!(
        html.contains("class=\"outcome fail\">fail</span>"),
        "overall fails"
    );
    // User text is escaped…
    assert!(html.contains("BPC commissioning &lt;bench A&gt;"));
    assert!(html.contains("a &lt; b | c"));
    assert!(!html.contains("<bench A>") && !html.contains("<check>"));
    // …the figure is inline, and no reference leaves the file: the only
    // URL is the one in the paragraph's text.
    assert!(html.contains("<figure id=\"figure-cal.piezo_x\">\n<svg"));
    assert_eq!(html.matches("http://").count(), 0);
    assert_eq!(html.matches("https://").count(), 1);
    for attr in ["src=", "href=", "url("] {
        assert!(!html.contains(attr), "{attr}");
    }
    // Deterministic: a second run writes the same bytes.
    let again = write_report(&doc, &dir.join("again")).unwrap();
    assert_eq!(std::fs::read(&again.html).unwrap(), html.as_bytes());
    assert_eq!(
        std::fs::read(&again.markdown).unwrap(),
        std::fs::read(&files.markdown).unwrap()
    );
    assert_eq!(std::fs::read(&again.figures[0].png).unwrap(), png);

    // Bad ids are refused before anything is drawn.
    let mut bad = doc.clone();
    bad.sections[0].figures[0].id = "../escape".into();
    assert!(write_report(&bad, &dir.join("bad")).is_err());
}
