//! IMC-input curves from ITF-input ones: the shipped `imc-*.csv` are exactly what
//! `derive_imc` makes of the shipped `itf-*.csv` with the paper's bench, one point of each
//! plane checked by hand arithmetic, the tilt curves against the paper's sensing noise, the union
//! grid against a closed form, and the refusals.

use std::path::PathBuf;

use bpc_daq::requirements::{Dof, Plane, Quantity, RequirementCurve};
use bpc_harness::measure::acceptance::SensingPlan;
use bpc_harness::requirements::{DeriveError, derive_imc, imc_file_name, itf_file_name};
use bpc_sim::bench::Bench;
use bpc_sim::optics::abcd::RayMatrix;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/requirements")
        .join(name)
}

fn shipped_itf() -> Vec<RequirementCurve> {
    Dof::ALL
        .iter()
        .map(|&d| RequirementCurve::load(&fixture(&itf_file_name(d))).unwrap())
        .collect()
}

fn four(c: &[RequirementCurve]) -> [&RequirementCurve; 4] {
    [&c[0], &c[1], &c[2], &c[3]]
}

#[test]
fn shipped_imc_curves_are_what_derive_makes_of_the_shipped_itf_curves() {
    let itf = shipped_itf();
    let imc = derive_imc(four(&itf), &Bench::virgo_lab()).unwrap();
    for (curve, dof) in imc.iter().zip(Dof::ALL) {
        assert_eq!(curve.dof(), dof);
        assert_eq!(curve.plane(), Plane::ImcInput);
        let path = fixture(&imc_file_name(dof));
        let shipped = std::fs::read_to_string(&path).unwrap();
        assert!(
            shipped == curve.to_csv(),
            "{} differs from what `bpc requirements derive --itf-dir fixtures/requirements \
             --out fixtures/requirements` writes: regenerate it",
            path.display()
        );
    }
}

/// A row `f,value` of a shipped file, as text, so the literals below are the shipped numbers.
fn assert_row(file: &str, row: &str) {
    let text = std::fs::read_to_string(fixture(file)).unwrap();
    assert!(text.lines().any(|l| l == row), "{file} has no row `{row}`");
}

#[test]
fn one_point_per_plane_by_hand() {
    // The paper's shaping matrix [[14.36, -171.05], [-0.2, 2.46]]:
    // det = 14.36·2.46 − (−171.05)·(−0.2) = 35.3256 − 34.21 = 1.1156, and the true inverse is
    // [[2.46, 171.05], [0.2, 14.36]] / 1.1156.
    let det: f64 = 1.1156;
    let (a, b, c, d) = (2.46 / det, 171.05 / det, 0.2 / det, 14.36 / det);
    let (gamma_h, gamma_v): (f64, f64) = (670.0, 340.0);

    // Horizontal, at 10 Hz: x and θy from the shipped ITF files.
    assert_row("itf-x.csv", "10,3.203331e-10");
    assert_row("itf-theta_y.csv", "10,3.203331e-14");
    let (x, ty): (f64, f64) = (3.203331e-10, 3.203331e-14);
    let x_imc = gamma_h * ((a * x).powi(2) + (b * ty).powi(2)).sqrt();
    let ty_imc = gamma_h * ((c * x).powi(2) + (d * ty).powi(2)).sqrt();

    // Vertical, at 215.443 Hz: y and θx, with γ_v.
    assert_row("itf-y.csv", "215.443,2.938429e-11");
    assert_row("itf-theta_x.csv", "215.443,2.938429e-15");
    let (y, tx): (f64, f64) = (2.938429e-11, 2.938429e-15);
    let y_imc = gamma_v * ((a * y).powi(2) + (b * tx).powi(2)).sqrt();
    let tx_imc = gamma_v * ((c * y).powi(2) + (d * tx).powi(2)).sqrt();

    for (dof, f, want) in [
        (Dof::X, 10.0, x_imc),
        (Dof::ThetaY, 10.0, ty_imc),
        (Dof::Y, 215.443, y_imc),
        (Dof::ThetaX, 215.443, tx_imc),
    ] {
        let shipped = RequirementCurve::load(&fixture(&imc_file_name(dof))).unwrap();
        let got = shipped.value_at(f).unwrap();
        assert!(
            (got / want - 1.0).abs() < 1e-12,
            "{dof} at {f} Hz: {got:e}, by hand {want:e}"
        );
    }
    // Orders of magnitude for the record: 670 · 2.2051 · 320.3 pm ≈ 473 nm/√Hz at 10 Hz (the
    // B′ θy term adds 2e-5 of it).
    assert!((x_imc / 4.733e-7 - 1.0).abs() < 1e-3, "{x_imc:e}");
}

/// A check of the stand-ins, not a property of the derivation: the paper calls its 1 nrad/√Hz
/// tilt sensing noise compliant for all four DOFs, so the IMC-input tilt curves must stay above
/// it over the whole band (the lowest node: θx, 1.54 nrad/√Hz at 54 Hz).
#[test]
fn shipped_imc_tilt_curves_lie_above_the_papers_sensing_noise() {
    let sensing = SensingPlan::default().limit_rad_per_rthz;
    assert_eq!(sensing, 1e-9);
    let mut lowest = (f64::INFINITY, 0.0, Dof::X);
    for dof in [Dof::ThetaY, Dof::ThetaX] {
        let c = RequirementCurve::load(&fixture(&imc_file_name(dof))).unwrap();
        for &(f, v) in c.points() {
            assert!(v > sensing, "{dof} at {f} Hz: {v:e} rad/√Hz");
            if v < lowest.0 {
                lowest = (v, f, dof);
            }
        }
    }
    let (v, f, dof) = lowest;
    assert_eq!((dof, f), (Dof::ThetaX, 54.117));
    assert!((v / 1.54e-9 - 1.0).abs() < 0.01, "{v:e}");
}

#[test]
fn the_derived_source_says_how() {
    let itf = shipped_itf();
    let imc = derive_imc(four(&itf), &Bench::virgo_lab()).unwrap();
    let s = imc[Dof::X.index()].source();
    for part in [
        "x_IMC = γ_h √((A' x_ITF)² + (B' θy_ITF)²)",
        "from itf-x.csv and itf-theta_y.csv",
        "bench `virgo-lab`",
        "γ_h = 670, γ_v = 340",
        "[[14.36, -171.05], [-0.2, 2.46]] (determinant 1.1156)",
    ] {
        assert!(s.contains(part), "`{part}` not in: {s}");
    }
    let s = imc[Dof::ThetaX.index()].source();
    assert!(
        s.contains("θx_IMC = γ_v √((C' y_ITF)² + (D' θx_ITF)²)"),
        "{s}"
    );
    assert!(s.contains("from itf-y.csv and itf-theta_x.csv"), "{s}");
}

fn curve(dof: Dof, plane: Plane, quantity: Quantity, points: Vec<(f64, f64)>) -> RequirementCurve {
    RequirementCurve::new(dof, quantity, plane, "test", points, &format!("{dof}.csv")).unwrap()
}

fn power_law(scale: f64, exponent: i32, f: f64) -> f64 {
    scale * (f / 10.0).powi(exponent)
}

/// A bench whose shaping matrix [[1, 1], [0, 1]] has the inverse [[1, −1], [0, 1]], so
/// `x_IMC = γ √(x² + θ²)` and `θ_IMC = γ θ`.
fn simple_bench() -> Bench {
    let mut bench = Bench::virgo_lab();
    bench.requirements.shaping = RayMatrix::new(1.0, 1.0, 0.0, 1.0);
    bench.requirements.imc.gamma_h = 10.0;
    bench.requirements.imc.gamma_v = 20.0;
    bench
}

#[test]
fn different_grids_give_the_union_inside_the_overlap() {
    let grid = |fs: &[f64], scale: f64, e: i32| {
        fs.iter()
            .map(|&f| (f, power_law(scale, e, f)))
            .collect::<Vec<_>>()
    };
    let a = [10.0, 100.0, 1000.0];
    let b = [20.0, 200.0, 2000.0];
    let x = curve(Dof::X, Plane::ItfInput, Quantity::Asd, grid(&a, 3.0, -2));
    let y = curve(Dof::Y, Plane::ItfInput, Quantity::Asd, grid(&a, 3.0, 1));
    let ty = curve(
        Dof::ThetaY,
        Plane::ItfInput,
        Quantity::Asd,
        grid(&b, 4.0, 1),
    );
    let tx = curve(
        Dof::ThetaX,
        Plane::ItfInput,
        Quantity::Asd,
        grid(&b, 4.0, -1),
    );
    let imc = derive_imc([&x, &y, &ty, &tx], &simple_bench()).unwrap();
    let union = [20.0, 100.0, 200.0, 1000.0];
    for c in &imc {
        let fs: Vec<f64> = c.points().iter().map(|p| p.0).collect();
        assert_eq!(fs, union, "{}", c.dof());
        assert_eq!(c.quantity(), Quantity::Asd);
    }
    for &f in &union {
        let close = |got: f64, want: f64| (got / want - 1.0).abs() < 1e-12;
        let (xs, ts) = (power_law(3.0, -2, f), power_law(4.0, 1, f));
        assert!(close(imc[0].value_at(f).unwrap(), 10.0 * xs.hypot(ts)));
        assert!(close(imc[2].value_at(f).unwrap(), 10.0 * ts));
        let (ys, ts) = (power_law(3.0, 1, f), power_law(4.0, -1, f));
        assert!(close(imc[1].value_at(f).unwrap(), 20.0 * ys.hypot(ts)));
        assert!(close(imc[3].value_at(f).unwrap(), 20.0 * ts));
    }
}

#[test]
fn refusals() {
    let itf = shipped_itf();
    let bench = Bench::virgo_lab();
    let err = |c: [&RequirementCurve; 4], bench: &Bench| derive_imc(c, bench).unwrap_err();

    let e = err([&itf[1], &itf[0], &itf[2], &itf[3]], &bench);
    assert!(
        matches!(
            e,
            DeriveError::WrongDof {
                expected: Dof::X,
                found: Dof::Y,
                ..
            }
        ),
        "{e}"
    );

    let imc = RequirementCurve::load(&fixture("imc-x.csv")).unwrap();
    let e = err([&imc, &itf[1], &itf[2], &itf[3]], &bench);
    assert!(
        matches!(
            e,
            DeriveError::WrongPlane {
                found: Plane::ImcInput,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .contains("imc-x.csv: expected an itf-input curve"),
        "{e}"
    );

    let rms = curve(
        Dof::Y,
        Plane::ItfInput,
        Quantity::Rms,
        vec![(1.0, 1.0), (2.0, 1.0)],
    );
    let e = err([&itf[0], &rms, &itf[2], &itf[3]], &bench);
    assert!(matches!(e, DeriveError::MixedQuantity { .. }), "{e}");

    let high = curve(
        Dof::ThetaY,
        Plane::ItfInput,
        Quantity::Asd,
        vec![(10_000.0, 1.0), (20_000.0, 1.0)],
    );
    let e = err([&itf[0], &itf[1], &high, &itf[3]], &bench);
    assert!(matches!(e, DeriveError::NoOverlap { .. }), "{e}");
    assert!(e.to_string().contains("10 … 10000 Hz"), "{e}");

    let mut singular = Bench::virgo_lab();
    singular.requirements.shaping = RayMatrix::new(1.0, 2.0, 2.0, 4.0);
    let e = err(four(&itf), &singular);
    assert!(matches!(e, DeriveError::SingularShaping { .. }), "{e}");
}
