//! IMC-input requirement curves derived from interferometer-input ones (paper §II.A).
//!
//! The requirement at the IMC input follows from the one at the ITF input through the true
//! inverse `[[A′, B′], [C′, D′]]` of the bench's shaping-optics matrix and the IMC filtering
//! factors ([`bpc_sim::optics::requirements::imc_requirement`]), one plane at a time:
//! `x_IMC` and `θy_IMC` from `x_ITF` and `θy_ITF` with `γ_h`, `y_IMC` and `θx_IMC` from `y_ITF`
//! and `θx_ITF` with `γ_v`.
//!
//! The shift and tilt curves of a plane need not share a grid: the derived curve of a plane
//! has a point at every frequency of either curve inside the range both cover (the union of
//! the two grids, clipped to their overlap), the other curve log-log interpolated there. With
//! equal grids (the shipped curves) that is the grid itself.
//!
//! [`derive_imc`] names its inputs in the derived curves' `source` by their file names only,
//! so the result does not depend on where the files were read from; `fixtures/requirements/`
//! ships the curves `bpc requirements derive` writes, and a test holds them to it.

use std::path::Path;

use bpc_daq::requirements::{CurveError, Dof, Plane, RequirementCurve};
use bpc_sim::bench::Bench;
use bpc_sim::optics::requirements::{Jitter, imc_requirement};

/// The file name of a shipped ITF-input curve (`itf-x.csv`, …).
pub fn itf_file_name(dof: Dof) -> String {
    format!("itf-{dof}.csv")
}

/// The file name of a derived IMC-input curve (`imc-x.csv`, …).
pub fn imc_file_name(dof: Dof) -> String {
    format!("imc-{dof}.csv")
}

/// The shipped ITF-input stand-ins (`fixtures/requirements/itf-*.csv`), embedded, in DOF order.
pub const STAND_IN_ITF: [(&str, &str); 4] = [
    (
        "itf-x.csv",
        include_str!("../../fixtures/requirements/itf-x.csv"),
    ),
    (
        "itf-y.csv",
        include_str!("../../fixtures/requirements/itf-y.csv"),
    ),
    (
        "itf-theta_y.csv",
        include_str!("../../fixtures/requirements/itf-theta_y.csv"),
    ),
    (
        "itf-theta_x.csv",
        include_str!("../../fixtures/requirements/itf-theta_x.csv"),
    ),
];

/// The embedded ITF-input stand-ins, parsed (DOF order).
pub fn stand_in_itf() -> [RequirementCurve; 4] {
    STAND_IN_ITF.map(|(name, text)| {
        RequirementCurve::parse(text, name).expect("the shipped stand-ins parse (tested)")
    })
}

/// Read the four ITF-input curves `itf-x.csv` … `itf-theta_x.csv` of `dir` (DOF order).
pub fn load_itf_dir(dir: &Path) -> Result<[RequirementCurve; 4], CurveError> {
    let mut out = Vec::with_capacity(4);
    for dof in Dof::ALL {
        out.push(RequirementCurve::load(&dir.join(itf_file_name(dof)))?);
    }
    Ok(out.try_into().expect("four curves"))
}

/// Why IMC-input curves could not be derived.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeriveError {
    /// An input curve constrains another DOF than its position says.
    #[error("{file}: expected a curve for dof {expected}, found dof {found}")]
    WrongDof {
        /// The curve's file.
        file: String,
        /// The DOF of its position (x, y, theta_y, theta_x).
        expected: Dof,
        /// The DOF it constrains.
        found: Dof,
    },
    /// An input curve is not an ITF-input curve.
    #[error("{file}: expected an itf-input curve, found plane {found}")]
    WrongPlane {
        /// The curve's file.
        file: String,
        /// Its plane.
        found: Plane,
    },
    /// The four curves are not all of one quantity.
    #[error(
        "{file}: is {found} but {first_file} is {first}; derive needs one quantity for all four"
    )]
    MixedQuantity {
        /// The first curve's file.
        first_file: String,
        /// Its quantity.
        first: bpc_daq::requirements::Quantity,
        /// The differing curve's file.
        file: String,
        /// Its quantity.
        found: bpc_daq::requirements::Quantity,
    },
    /// The shift and tilt curves of a plane share less than a frequency interval.
    #[error(
        "{shift_file} ({shift_low_hz} … {shift_high_hz} Hz) and {tilt_file} ({tilt_low_hz} … \
         {tilt_high_hz} Hz) overlap in less than an interval: nothing to derive"
    )]
    NoOverlap {
        /// The shift curve's file.
        shift_file: String,
        /// Its lowest frequency, Hz.
        shift_low_hz: f64,
        /// Its highest frequency, Hz.
        shift_high_hz: f64,
        /// The tilt curve's file.
        tilt_file: String,
        /// Its lowest frequency, Hz.
        tilt_low_hz: f64,
        /// Its highest frequency, Hz.
        tilt_high_hz: f64,
    },
    /// The bench's shaping-optics matrix is singular.
    #[error("bench `{bench}`: the shaping-optics ABCD matrix is singular (determinant 0)")]
    SingularShaping {
        /// The bench's name.
        bench: String,
    },
    /// A derived curve is not a valid curve (a non-finite or zero value).
    #[error("{0}")]
    Invalid(#[from] CurveError),
}

/// The file name part of a curve's file, for the derived curves' `source`.
fn short_name(curve: &RequirementCurve) -> String {
    Path::new(curve.file()).file_name().map_or_else(
        || curve.file().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// The sorted union of two strictly increasing grids, clipped to `[low, high]`.
fn union_grid(a: &[(f64, f64)], b: &[(f64, f64)], low: f64, high: f64) -> Vec<f64> {
    let mut f: Vec<f64> = a
        .iter()
        .chain(b)
        .map(|&(f, _)| f)
        .filter(|&f| f >= low && f <= high)
        .collect();
    f.sort_by(f64::total_cmp);
    f.dedup();
    f
}

/// Derive the four IMC-input curves (x, y, theta_y, theta_x) from the four ITF-input curves in
/// the same order, with `bench`'s shaping-optics matrix and IMC filtering factors.
///
/// The inputs must be ITF-input curves of one quantity (ASD or RMS), each the DOF of its
/// position. The outputs have plane `imc-input`, the inputs' quantity, file names
/// [`imc_file_name`], and a `source` saying how they were derived: from which files, with
/// which bench, `γ_h`, `γ_v`, the shaping matrix and its determinant.
pub fn derive_imc(
    itf: [&RequirementCurve; 4],
    bench: &Bench,
) -> Result<[RequirementCurve; 4], DeriveError> {
    for (curve, dof) in itf.iter().zip(Dof::ALL) {
        if curve.dof() != dof {
            return Err(DeriveError::WrongDof {
                file: curve.file().to_string(),
                expected: dof,
                found: curve.dof(),
            });
        }
        if curve.plane() != Plane::ItfInput {
            return Err(DeriveError::WrongPlane {
                file: curve.file().to_string(),
                found: curve.plane(),
            });
        }
        if curve.quantity() != itf[0].quantity() {
            return Err(DeriveError::MixedQuantity {
                first_file: itf[0].file().to_string(),
                first: itf[0].quantity(),
                file: curve.file().to_string(),
                found: curve.quantity(),
            });
        }
    }
    let quantity = itf[0].quantity();
    let shaping = bench.requirements.shaping;
    let filter = bench.requirements.imc;
    let inverse = shaping
        .inverse()
        .ok_or_else(|| DeriveError::SingularShaping {
            bench: bench.name.clone(),
        })?;
    let matrix = format!(
        "[[{}, {}], [{}, {}]]",
        shaping.a, shaping.b, shaping.c, shaping.d
    );
    let inverse_text = format!(
        "[[{:.6}, {:.6}], [{:.6}, {:.6}]]",
        inverse.a, inverse.b, inverse.c, inverse.d
    );

    // (shift DOF, tilt DOF, γ name, ITF symbols) per plane.
    let planes = [
        (Dof::X, Dof::ThetaY, "γ_h", ["x", "θy"]),
        (Dof::Y, Dof::ThetaX, "γ_v", ["y", "θx"]),
    ];
    let mut out: [Option<RequirementCurve>; 4] = [None, None, None, None];
    for (shift_dof, tilt_dof, gamma, [s, t]) in planes {
        let shift = itf[shift_dof.index()];
        let tilt = itf[tilt_dof.index()];
        let (s_lo, s_hi) = shift.frequency_range();
        let (t_lo, t_hi) = tilt.frequency_range();
        let (low, high) = (s_lo.max(t_lo), s_hi.min(t_hi));
        if low >= high {
            return Err(DeriveError::NoOverlap {
                shift_file: shift.file().to_string(),
                shift_low_hz: s_lo,
                shift_high_hz: s_hi,
                tilt_file: tilt.file().to_string(),
                tilt_low_hz: t_lo,
                tilt_high_hz: t_hi,
            });
        }
        let grid = union_grid(shift.points(), tilt.points(), low, high);
        let mut shift_points = Vec::with_capacity(grid.len());
        let mut tilt_points = Vec::with_capacity(grid.len());
        for &f in &grid {
            let a = shift.value_at(f).expect("the grid is inside both ranges");
            let b = tilt.value_at(f).expect("the grid is inside both ranges");
            // The transform is separable by plane: the other plane's inputs are zero.
            let itf_jitter = if shift_dof == Dof::X {
                Jitter {
                    x_m: a,
                    y_m: 0.0,
                    theta_y_rad: b,
                    theta_x_rad: 0.0,
                }
            } else {
                Jitter {
                    x_m: 0.0,
                    y_m: a,
                    theta_y_rad: 0.0,
                    theta_x_rad: b,
                }
            };
            let imc = imc_requirement(itf_jitter, &shaping, filter).map_err(|_| {
                DeriveError::SingularShaping {
                    bench: bench.name.clone(),
                }
            })?;
            let (x, theta) = if shift_dof == Dof::X {
                (imc.x_m, imc.theta_y_rad)
            } else {
                (imc.y_m, imc.theta_x_rad)
            };
            shift_points.push((f, x));
            tilt_points.push((f, theta));
        }
        let common = format!(
            "from {} and {} by `bpc requirements derive` (bench `{}`), {gamma} the IMC filtering \
             factor (γ_h = {}, γ_v = {}), [[A', B'], [C', D']] = {inverse_text} the true inverse \
             of the shaping-optics ABCD {matrix} (determinant {:.4}); shift and tilt log-log \
             interpolated on the union of their grids",
            short_name(shift),
            short_name(tilt),
            bench.name,
            filter.gamma_h,
            filter.gamma_v,
            shaping.determinant(),
        );
        for (dof, points, formula) in [
            (
                shift_dof,
                shift_points,
                format!("{s}_IMC = {gamma} √((A' {s}_ITF)² + (B' {t}_ITF)²)"),
            ),
            (
                tilt_dof,
                tilt_points,
                format!("{t}_IMC = {gamma} √((C' {s}_ITF)² + (D' {t}_ITF)²)"),
            ),
        ] {
            let source = format!("derived: {formula}, {common}");
            out[dof.index()] = Some(RequirementCurve::new(
                dof,
                quantity,
                Plane::ImcInput,
                &source,
                points,
                &imc_file_name(dof),
            )?);
        }
    }
    Ok(out.map(|c| c.expect("both planes fill their two DOFs")))
}
