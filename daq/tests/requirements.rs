//! Requirement curves: log-log interpolation against closed forms, range errors, every parse
//! error with its line and column, the CSV round trip, the worst-ratio helper, and the shipped
//! ITF-input stand-ins against the shape their README states.

use std::path::PathBuf;

use bpc_daq::requirements::{Dof, Plane, Quantity, RequirementCurve, Unit};
use expect_test::{Expect, expect};

const HEADER: &str = "# bpc requirement curve
# dof: x
# quantity: ASD
# unit: m/√Hz
# plane: imc-input
# source: a test
frequency_hz,value
";

/// A power law `v(f) = 4e-9 · (f / 10 Hz)^-2` sampled at uneven frequencies.
fn power_law(f: f64) -> f64 {
    4e-9 * (f / 10.0).powi(-2)
}

fn power_law_curve() -> RequirementCurve {
    let points = [10.0, 30.0, 100.0, 1000.0, 1500.0]
        .map(|f| (f, power_law(f)))
        .to_vec();
    RequirementCurve::new(
        Dof::X,
        Quantity::Asd,
        Plane::ImcInput,
        "power law",
        points,
        "power-law.csv",
    )
    .unwrap()
}

#[test]
fn log_log_interpolation_reproduces_a_power_law_between_the_nodes() {
    let c = power_law_curve();
    let mut worst = 0.0_f64;
    for k in 0..=400 {
        // 10 Hz … 1500 Hz, log-spaced, mostly between nodes.
        let f = 10.0 * 150.0_f64.powf(k as f64 / 400.0);
        let f = f.min(1500.0);
        let got = c.value_at(f).unwrap();
        worst = worst.max((got / power_law(f) - 1.0).abs());
    }
    assert!(worst < 1e-12, "worst relative error {worst:e}");
    // A point in the middle of a segment, by hand: (10·30)^½ Hz lies halfway in log f, so
    // the value is the geometric mean of the node values.
    let mid = (10.0_f64 * 30.0).sqrt();
    let want = (power_law(10.0) * power_law(30.0)).sqrt();
    assert!((c.value_at(mid).unwrap() / want - 1.0).abs() < 1e-12);
}

#[test]
fn nodes_are_exact() {
    let c = power_law_curve();
    for &(f, v) in c.points() {
        assert_eq!(c.value_at(f).unwrap(), v);
    }
    assert_eq!(c.frequency_range(), (10.0, 1500.0));
}

#[test]
fn outside_the_range_is_an_error_naming_frequency_range_and_file() {
    let c = power_law_curve();
    for f in [9.999, 1500.001, 0.0, -3.0, f64::NAN, f64::INFINITY] {
        let e = c.value_at(f).unwrap_err();
        assert_eq!(e.file, "power-law.csv");
        assert_eq!((e.low_hz, e.high_hz), (10.0, 1500.0));
        assert!(e.frequency_hz == f || f.is_nan());
    }
    expect![[r#"5 Hz is outside the requirement curve's range 10 Hz … 1500 Hz (power-law.csv); a curve is not extrapolated"#]]
        .assert_eq(&c.value_at(5.0).unwrap_err().to_string());
}

#[test]
fn ratio_worst_is_the_largest_measured_over_allowed_inside_the_range() {
    let c = power_law_curve();
    // Outside the range (5 Hz, 2 kHz) and NaN are skipped even though they would be worst.
    let freqs = [5.0, 10.0, 100.0, 500.0, 2000.0, 1000.0];
    let asd = [
        1.0,
        0.5 * power_law(10.0),
        0.9 * power_law(100.0),
        f64::NAN,
        1.0,
        0.1,
    ];
    let (ratio, f) = c.ratio_worst(&freqs, &asd).unwrap();
    assert_eq!(f, 1000.0);
    assert!((ratio - 0.1 / power_law(1000.0)).abs() < 1e-9 * ratio);
    let (ratio, f) = c.ratio_worst(&freqs[..5], &asd[..5]).unwrap();
    assert_eq!(f, 100.0);
    assert!((ratio - 0.9).abs() < 1e-12);
    assert_eq!(c.ratio_worst(&[1.0, 2e4], &[1.0, 1.0]), None);
    assert_eq!(c.ratio_worst(&[], &[]), None);
}

#[test]
fn a_file_parses_into_its_header_and_points() {
    // A byte-order mark, CR LF line ends, keys in another order, padding and blank lines.
    let text = "\u{feff}# bpc requirement curve\r\n# source:  from the paper, Fig. 2 \r\n# plane: itf-input\r\n\
                # unit: rad/sqrt(Hz)\r\n# quantity: ASD\r\n# dof: theta_x\r\n\r\nfrequency_hz,value\r\n\
                10, 2e-15\r\n 100 ,3.5e-15\r\n\r\n";
    let c = RequirementCurve::parse(text, "t.csv").unwrap();
    assert_eq!(c.dof(), Dof::ThetaX);
    assert_eq!(c.quantity(), Quantity::Asd);
    assert_eq!(c.unit(), Unit::RadianPerRootHz);
    assert_eq!(c.plane(), Plane::ItfInput);
    assert_eq!(c.source(), "from the paper, Fig. 2");
    assert_eq!(c.points(), &[(10.0, 2e-15), (100.0, 3.5e-15)]);
    assert_eq!(c.file(), "t.csv");
}

#[test]
fn round_trip_through_csv_is_exact() {
    let points: Vec<(f64, f64)> = (0..37)
        .map(|k| {
            let f = 10.0 * 1000.0_f64.powf(k as f64 / 36.0);
            (
                f,
                1.234_567_890_123_e-11 * (1.0 + (f / 300.0).powi(2)).sqrt() / 3.0,
            )
        })
        .collect();
    for (dof, quantity) in [
        (Dof::X, Quantity::Asd),
        (Dof::Y, Quantity::Rms),
        (Dof::ThetaY, Quantity::Asd),
        (Dof::ThetaX, Quantity::Rms),
    ] {
        let c = RequirementCurve::new(
            dof,
            quantity,
            Plane::ItfInput,
            "numbers with every digit: 1/3 of a made-up shape",
            points.clone(),
            "rt.csv",
        )
        .unwrap();
        let text = c.to_csv();
        assert_eq!(RequirementCurve::parse(&text, "rt.csv").unwrap(), c);
        assert_eq!(
            RequirementCurve::parse(&text, "rt.csv").unwrap().to_csv(),
            text
        );
    }
    // Through a file too.
    let c = power_law_curve();
    let dir = std::env::temp_dir().join(format!("bpc-requirements-rt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("power-law.csv");
    c.write(&path).unwrap();
    let back = RequirementCurve::load(&path).unwrap();
    assert_eq!(back.points(), c.points());
    assert_eq!(back.file(), path.display().to_string());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_written_form() {
    let c = RequirementCurve::new(
        Dof::ThetaY,
        Quantity::Rms,
        Plane::ImcInput,
        "paper §II.B",
        vec![(0.1, 3.5e-7), (10.0, 3.5e-7)],
        "lf.csv",
    )
    .unwrap();
    expect![[r#"
        # bpc requirement curve
        # dof: theta_y
        # quantity: RMS
        # unit: rad
        # plane: imc-input
        # source: paper §II.B
        frequency_hz,value
        0.1,3.5e-7
        10,3.5e-7
    "#]]
    .assert_eq(&c.to_csv());
}

fn parse_error(text: &str, want: Expect) {
    let e = RequirementCurve::parse(text, "bad.csv").unwrap_err();
    want.assert_eq(&e.to_string());
}

fn with_rows(rows: &str) -> String {
    format!("{HEADER}{rows}")
}

#[test]
fn header_errors_say_line_and_column() {
    parse_error(
        "frequency_hz,value\n10,1\n",
        expect![[
            r#"bad.csv:1:1: expected the first line `# bpc requirement curve` (is this a requirement curve?)"#
        ]],
    );
    parse_error(
        &HEADER.replace("# unit: m/√Hz\n", ""),
        expect![[
            r#"bad.csv:6:1: missing header key `unit` before the columns (the header needs dof, quantity, unit, plane, source)"#
        ]],
    );
    parse_error(
        &HEADER.replace("# plane:", "# plain:"),
        expect![[
            r#"bad.csv:5:3: unknown header key `plain` (keys: dof, quantity, unit, plane, source)"#
        ]],
    );
    parse_error(
        &HEADER.replace("# source: a test\n", "# source: a test\n#  dof: y\n"),
        expect![[r#"bad.csv:7:4: header key `dof` given twice (first on line 2)"#]],
    );
    parse_error(
        &HEADER.replace("# dof: x", "# dof: z"),
        expect![[r#"bad.csv:2:8: unknown dof `z` (one of x, y, theta_y, theta_x)"#]],
    );
    parse_error(
        &HEADER.replace("# quantity: ASD", "# quantity: PSD"),
        expect![[r#"bad.csv:3:13: unknown quantity `PSD` (ASD or RMS)"#]],
    );
    parse_error(
        &HEADER.replace("imc-input", "imc"),
        expect![[r#"bad.csv:5:10: unknown plane `imc` (imc-input or itf-input)"#]],
    );
    parse_error(
        &HEADER.replace("# unit: m/√Hz", "# unit: rad/√Hz"),
        expect![[
            r#"bad.csv:4:9: unit `rad/√Hz` does not fit dof x and quantity ASD (expected m/√Hz)"#
        ]],
    );
    parse_error(
        &HEADER.replace("# unit: m/√Hz", "# unit: m"),
        expect![[r#"bad.csv:4:9: unit `m` does not fit dof x and quantity ASD (expected m/√Hz)"#]],
    );
    parse_error(
        &HEADER.replace("# source: a test", "# source:"),
        expect![[r#"bad.csv:6:10: the source is empty: say where the numbers come from"#]],
    );
    parse_error(
        &HEADER.replace("# source: a test", "# a comment"),
        expect![[
            r#"bad.csv:6:1: a header line is `# key: value` (keys: dof, quantity, unit, plane, source)"#
        ]],
    );
    parse_error(
        &HEADER.replace("frequency_hz,value", "f,asd"),
        expect![[
            r#"bad.csv:7:1: expected a `# key: value` header line or the column header `frequency_hz,value`, found `f,asd`"#
        ]],
    );
    parse_error(
        &HEADER.replace("frequency_hz,value\n", ""),
        expect![[r#"bad.csv:7:1: the file ends before the column header `frequency_hz,value`"#]],
    );
}

#[test]
fn row_errors_say_line_and_column() {
    parse_error(
        &with_rows("10,1e-12\n20,abc\n"),
        expect![[r#"bad.csv:9:4: the value `abc` is not a number"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n  2O,1e-12\n"),
        expect![[r#"bad.csv:9:3: the frequency `2O` is not a number"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,\n"),
        expect![[r#"bad.csv:9:4: the value `` is not a number"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,1e-12,3\n"),
        expect![[r#"bad.csv:9:1: expected 2 columns (frequency_hz,value), found 3"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n20\n"),
        expect![[r#"bad.csv:9:1: expected 2 columns (frequency_hz,value), found 1"#]],
    );
    parse_error(
        &with_rows("0,1e-12\n20,1e-12\n"),
        expect![[
            r#"bad.csv:8:1: a frequency must be finite and positive (the curve is interpolated in log-log), found 0"#
        ]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,-1e-12\n"),
        expect![[
            r#"bad.csv:9:4: a value must be finite and positive (the curve is interpolated in log-log), found -1e-12"#
        ]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,0\n"),
        expect![[
            r#"bad.csv:9:4: a value must be finite and positive (the curve is interpolated in log-log), found 0"#
        ]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,inf\n"),
        expect![[
            r#"bad.csv:9:4: a value must be finite and positive (the curve is interpolated in log-log), found inf"#
        ]],
    );
    parse_error(
        &with_rows("10,1e-12\n20,1e-12\n20,2e-12\n"),
        expect![[r#"bad.csv:10:1: frequencies must be strictly increasing: 20 Hz follows 20 Hz"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n5,1e-12\n"),
        expect![[r#"bad.csv:9:1: frequencies must be strictly increasing: 5 Hz follows 10 Hz"#]],
    );
    parse_error(
        &with_rows("10,1e-12\n\n"),
        expect![[r#"bad.csv:8:1: a curve needs at least 2 points, found 1"#]],
    );
    parse_error(
        &with_rows(""),
        expect![[r#"bad.csv:7:1: a curve needs at least 2 points, found 0"#]],
    );
}

#[test]
fn an_unreadable_file_is_an_error_naming_it() {
    let e = RequirementCurve::load(std::path::Path::new("/nonexistent/curve.csv")).unwrap_err();
    assert_eq!((e.line, e.column), (0, 0));
    assert!(
        e.to_string()
            .starts_with("/nonexistent/curve.csv: cannot read the requirement curve:"),
        "{e}"
    );
}

#[test]
fn built_curves_are_checked_too() {
    let bad = |points: Vec<(f64, f64)>| {
        RequirementCurve::new(Dof::Y, Quantity::Asd, Plane::ImcInput, "t", points, "b")
            .unwrap_err()
            .to_string()
    };
    expect![[r#"b: a curve needs at least 2 points, found 1"#]].assert_eq(&bad(vec![(1.0, 1.0)]));
    expect![[r#"b: point 2: frequencies must be strictly increasing: 1 Hz follows 2 Hz"#]]
        .assert_eq(&bad(vec![(2.0, 1.0), (1.0, 1.0)]));
    assert!(
        RequirementCurve::new(Dof::Y, Quantity::Asd, Plane::ImcInput, " ", vec![], "b").is_err()
    );
}

// ---- the shipped ITF-input stand-ins -------------------------------------------------------

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/requirements")
        .join(name)
}

/// The Advanced Virgo design strain sensitivity (ASD, 1/√Hz) as the README states it: the
/// analytic fit LALSimulation's `XLALSimNoisePSDAdvVirgo` uses (Eq. 6 of Manzotti & Dietz 2012),
/// a sum of four Gaussians in `x = ln(f / 300 Hz)`.
fn h_adv(f: f64) -> f64 {
    let x = (f / 300.0).ln();
    let term = |weight: f64, c0: f64, c1: f64, c2: f64| weight * (c0 + c1 * x + c2 * x * x).exp();
    1.259e-24
        * (term(0.07, -0.142, -1.437, 0.407)
            + term(3.1, -0.466, -1.043, -0.548)
            + term(0.4, -0.304, 2.896, -0.293)
            + term(0.09, 1.466, 3.722, -0.984))
}

/// The stand-in shape stated in `fixtures/requirements/README.md`, written out here
/// independently of the generator: `r(f) = r_200 g(f)/g(200 Hz)`,
/// `g(f) = h_AdV(f) / (1 + (f_rp/f)²)`, `f_rp² = 2900 Hz²`.
fn stand_in(level_at_200_hz: f64, f: f64) -> f64 {
    let g = |f: f64| h_adv(f) / (1.0 + 2900.0 / (f * f));
    level_at_200_hz * g(f) / g(200.0)
}

#[test]
fn the_advanced_virgo_fit_by_hand() {
    // At 300 Hz (x = 0) only the constant terms are left:
    // 0.07 e^−0.142 + 3.1 e^−0.466 + 0.4 e^−0.304 + 0.09 e^1.466
    // = 0.060733 + 1.945273 + 0.295144 + 0.389869 = 2.691019, times 1.259e-24.
    assert!((h_adv(300.0) / (2.691019 * 1.259e-24) - 1.0).abs() < 2e-6);
    // The wall below ~50 Hz: the sensitivity at 10 Hz is ~300 times worse than at 200 Hz.
    let wall = h_adv(10.0) / h_adv(200.0);
    assert!((250.0..350.0).contains(&wall), "{wall}");
}

#[test]
fn shipped_itf_stand_ins_follow_the_stated_shape_and_the_papers_numbers() {
    for (dof, level) in [
        (Dof::X, 30e-12),
        (Dof::Y, 30e-12),
        (Dof::ThetaY, 3e-15),
        (Dof::ThetaX, 3e-15),
    ] {
        let c = RequirementCurve::load(&fixture(&format!("itf-{dof}.csv"))).unwrap();
        assert_eq!(c.dof(), dof);
        assert_eq!(c.plane(), Plane::ItfInput);
        assert_eq!(c.quantity(), Quantity::Asd);
        assert!(c.source().contains("STAND-IN"), "{}", c.source());
        assert!(c.source().contains("NOT the official"), "{}", c.source());
        assert!(c.source().contains("h_AdV"), "{}", c.source());
        assert_eq!(c.frequency_range(), (10.0, 10_000.0));
        assert_eq!(c.points().len(), 46);
        for &(f, v) in c.points() {
            // Values are written to 7 significant digits.
            assert!(
                (v / stand_in(level, f) - 1.0).abs() < 1e-6,
                "{dof} at {f} Hz"
            );
        }
        // Paper §II.A: tens of pm/√Hz (shift), a few frad/√Hz (tilt) near 200 Hz. 200 Hz is not
        // a node: the log-log interpolation between 184.785 and 215.443 Hz is 6e-4 low there.
        let at_200 = c.value_at(200.0).unwrap();
        assert!((at_200 / level - 1.0).abs() < 1e-3, "{dof}: {at_200:e}");
        // Stricter at low frequency: the radiation-pressure factor is 30 at 10 Hz.
        // Without it: r_200 h(10 Hz)/h(200 Hz) · (1 + 2900/200²) (the 200 Hz factor of g undone).
        let no_rp_at_10 = level * h_adv(10.0) / h_adv(200.0) * (1.0 + 2900.0 / 40_000.0);
        assert!((no_rp_at_10 / c.value_at(10.0).unwrap() / 30.0 - 1.0).abs() < 1e-6);
    }
}
