//! Bench files: the shipped ones load, bad ones get an error that names the file,
//! line and column and says what is wrong.

use std::path::Path;

use bpc_sim::bench::{Bench, VIRGO_LAB_TOML};
use expect_test::{Expect, expect};

fn err(text: &str) -> String {
    Bench::parse(text, "bad.toml").unwrap_err().to_string()
}

/// The shipped bench with one line replaced.
fn with(find: &str, replace: &str) -> String {
    assert!(VIRGO_LAB_TOML.contains(find), "fixture changed: {find}");
    VIRGO_LAB_TOML.replacen(find, replace, 1)
}

fn check(find: &str, replace: &str, expected: Expect) {
    expected.assert_eq(&err(&with(find, replace)));
}

#[test]
fn shipped_benches_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/benches");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Bench::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2);
    assert_eq!(Bench::virgo_lab().name, "virgo-lab");
}

#[test]
fn unknown_key_is_reported_where_it_is() {
    check(
        "wavelength_m = 1.064e-6",
        "wavelength_m = 1.064e-6\ncolour = \"green\"",
        expect![
            "bad.toml:14:1: unknown field `colour`, expected one of `wavelength_m`, `waist_m`, `reference_after_waist_m`"
        ],
    );
    check(
        "{ kind = \"lens\", focal_length_m = 0.5 }",
        "{ kind = \"lens\", focal_lenght_m = 0.5 }",
        expect![
            "bad.toml:36:20: unknown field `focal_lenght_m`, expected one of `kind`, `length_m`, `focal_length_m`, `radius_m`, `incidence_rad`"
        ],
    );
    check(
        "{ kind = \"lens\", focal_length_m = 0.5 }",
        "{ kind = \"prism\", focal_length_m = 0.5 }",
        expect![
            "bad.toml:36:12: unknown variant `prism`, expected one of `space`, `lens`, `flat_mirror`, `curved_mirror`"
        ],
    );
}

#[test]
fn element_parameters_must_fit_their_kind() {
    check(
        "{ kind = \"lens\", focal_length_m = 0.5 }",
        "{ kind = \"lens\", length_m = 0.5 }",
        expect![
            "bad.toml:36:31: `nf.elements[1].length_m`: `length_m` does not apply to a `lens` (it takes `focal_length_m`) (and 1 more problem)"
        ],
    );
    check(
        "{ kind = \"lens\", focal_length_m = 0.5 }",
        "{ kind = \"lens\", focal_length_m = 0.0 }",
        expect![
            "bad.toml:36:37: `nf.elements[1].focal_length_m`: a lens needs a non-zero focal length"
        ],
    );
}

#[test]
fn missing_value_is_reported_with_its_table() {
    check(
        "wavelength_m = 1.064e-6\n",
        "",
        expect!["bad.toml:11:1: missing field `wavelength_m`"],
    );
    check(
        "waist_m = { x = 4.0e-3, y = 4.0e-3 }",
        "waist_m = { x = 4.0e-3 }",
        expect!["bad.toml:17:11: missing field `y`"],
    );
}

#[test]
fn non_physical_values_point_at_the_value() {
    check(
        "waist_m = { x = 4.0e-3, y = 4.0e-3 }",
        "waist_m = { x = -4.0e-3, y = 4.0e-3 }",
        expect!["bad.toml:17:17: `beam.waist_m.x`: a waist radius must be positive, found -0.004"],
    );
    check(
        "half_gap_m = 100e-6",
        "half_gap_m = 5e-3",
        expect![
            "bad.toml:26:14: `qpd.half_gap_m`: the half gap b = 0.005 m leaves no active area: it must be below the half size a = 0.0039 m"
        ],
    );
    check(
        "{ kind = \"space\", length_m = 0.85 },",
        "{ kind = \"space\", length_m = -0.85 },",
        expect![
            "bad.toml:51:32: `ff.elements[4].length_m`: the distance to the detector must be positive, found -0.85"
        ],
    );
    check(
        "shift_share = 0.5",
        "shift_share = 1.5",
        expect![
            "bad.toml:66:15: `requirements.shift_share`: the share of the budget given to shift must lie strictly between 0 and 1, found 1.5"
        ],
    );
    check(
        "shaping_abcd = [[14.36, -171.05], [-0.2, 2.46]]",
        "shaping_abcd = [[1.0, 2.0], [2.0, 4.0]]",
        expect![
            "bad.toml:59:16: `requirements.shaping_abcd`: the shaping-optics matrix is singular (determinant 0)"
        ],
    );
    // The optional drift roll-off, when given, is a frequency like its neighbours.
    check(
        "drift_rolloff_hz = 0.01 #",
        "drift_rolloff_hz = -0.01 #",
        expect![
            "bad.toml:149:20: `plant.jitter.x.drift_rolloff_hz`: a frequency must be positive, found -0.01"
        ],
    );
    check(
        "drift_rolloff_hz = 0.01 #",
        "drift_rolloff_hz = nan #",
        expect![
            "bad.toml:149:20: `plant.jitter.x.drift_rolloff_hz`: must be a finite number, found NaN"
        ],
    );
    // Several problems: the first is located, the count of the rest is given.
    check(
        "wavelength_m = 1.064e-6",
        "wavelength_m = -1.064e-6",
        expect![
            "bad.toml:13:16: `beam.wavelength_m`: the wavelength must be positive, found -0.000001064"
        ],
    );
}

#[test]
fn several_problems_are_counted_and_the_first_is_located() {
    let text = with("wavelength_m = 1.064e-6", "wavelength_m = 0.0").replacen(
        "half_size_m = 3.9e-3",
        "half_size_m = -3.9e-3",
        1,
    );
    expect!["bad.toml:13:16: `beam.wavelength_m`: the wavelength must be positive, found 0 (and 2 more problems)"]
    .assert_eq(&err(&text));
}

#[test]
fn wrong_types_syntax_and_structure() {
    check(
        "half_size_m = 3.9e-3",
        "half_size_m = \"big\"",
        expect![[r#"bad.toml:24:15: invalid type: string "big", expected f64"#]],
    );
    check(
        "\n[measured]\n",
        "\n[measured\n",
        expect!["bad.toml:68:10: unclosed table, expected `]`"],
    );
    check(
        "  { kind = \"space\", length_m = 0.6 },\n]",
        "]",
        expect![
            "bad.toml:36:3: `nf.elements[1]`: the last element must be the `space` in front of the quadrant"
        ],
    );
}

#[test]
fn an_unreadable_file_says_so() {
    let e = Bench::load(Path::new("/nonexistent/bench.toml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/bench.toml: cannot read the bench file")
    );
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

    /// Arbitrary text, and the shipped bench with arbitrary bytes spliced in, never
    /// panic the reader: they parse or give a located error.
    #[test]
    fn the_reader_never_panics(text in "\\PC{0,200}", at in 0usize..4000, junk in "\\PC{0,12}") {
        let _ = Bench::parse(&text, "fuzz.toml");
        let mut cut = at.min(VIRGO_LAB_TOML.len());
        while !VIRGO_LAB_TOML.is_char_boundary(cut) {
            cut -= 1;
        }
        let spliced = format!("{}{junk}{}", &VIRGO_LAB_TOML[..cut], &VIRGO_LAB_TOML[cut..]);
        if let Err(e) = Bench::parse(&spliced, "fuzz.toml") {
            proptest::prop_assert!(e.to_string().starts_with("fuzz.toml"));
        }
    }
}
