//! Sensing paths (near field and far field) and the sensing/control matrices.
//!
//! A sensing path is the list of elements from the reference plane (the IMC input)
//! to a quadrant photodiode, ending with the free space in front of the detector.
//! Its ray matrix maps the input beam's `(shift, tilt)` to the spot's offset on the
//! detector: `x_qd = A x_in + B θ_in`.
//!
//! - Near field images the reference plane: the detector belongs where `B = 0`,
//!   so it sees shift only, with `K_NF = A` there.
//! - Far field puts the detector in the focal plane: `A = 0`, so it sees tilt only,
//!   with `K_FF = B` there (metres of spot motion per radian).
//!
//! Both ideal distances are derived from the optics before the detector, never
//! taken from the paper: if `M0` is the matrix up to the last element,
//! `M = [[1, s], [0, 1]] M0` has `B(s) = B0 + s D0` and `A(s) = A0 + s C0`.
//! The path as built (its actual last distance) leaks: the near-field detector
//! sees some tilt (`B ≠ 0`, the θ-leak) and the far-field one some shift
//! (`A ≠ 0`, the x-leak).

use super::abcd::{Element, Plane, RayMatrix, path_matrix};

/// The elements from the reference plane to a detector.
#[derive(Debug, Clone, PartialEq)]
pub struct SensingPath {
    elements: Vec<Element>,
}

/// Why a list of elements is not a sensing path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    /// The list is empty.
    #[error("a sensing path needs at least one element (the distance to the detector)")]
    Empty,
    /// The last element is not free space.
    #[error("a sensing path must end with the free space in front of the detector")]
    NoDetectorDistance,
}

impl SensingPath {
    /// A path from its elements in beam order; it must end with free space.
    pub fn new(elements: Vec<Element>) -> Result<Self, PathError> {
        match elements.last() {
            None => Err(PathError::Empty),
            Some(e) if !e.is_space() => Err(PathError::NoDetectorDistance),
            Some(_) => Ok(SensingPath { elements }),
        }
    }

    /// The elements in beam order.
    pub fn elements(&self) -> &[Element] {
        &self.elements
    }

    /// Distance from the last optic to the detector as built, m.
    pub fn detector_distance_m(&self) -> f64 {
        match self.elements.last() {
            Some(Element::Space { length_m }) => *length_m,
            _ => unreachable!("checked in SensingPath::new"),
        }
    }

    /// Matrix from the reference plane to the detector as built.
    pub fn matrix(&self, plane: Plane) -> RayMatrix {
        path_matrix(&self.elements, plane)
    }

    /// Matrix from the reference plane to just after the last optic.
    pub fn optics_matrix(&self, plane: Plane) -> RayMatrix {
        path_matrix(&self.elements[..self.elements.len() - 1], plane)
    }

    /// Distance after the last optic at which the reference plane is imaged
    /// (`B = 0`), m; `None` if the optics form no image (`D0 = 0`).
    pub fn image_distance_m(&self, plane: Plane) -> Option<f64> {
        let m0 = self.optics_matrix(plane);
        (m0.d != 0.0).then(|| -m0.b / m0.d)
    }

    /// Distance after the last optic of the focal plane (`A = 0`), m; `None` for
    /// afocal optics (`C0 = 0`).
    pub fn focal_distance_m(&self, plane: Plane) -> Option<f64> {
        let m0 = self.optics_matrix(plane);
        (m0.c != 0.0).then(|| -m0.a / m0.c)
    }

    /// Matrix with the detector moved to `distance_m` after the last optic.
    pub fn matrix_at(&self, plane: Plane, distance_m: f64) -> RayMatrix {
        RayMatrix::free_space(distance_m) * self.optics_matrix(plane)
    }
}

/// Quadrant signals, in the order used by the sensing and control matrices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Signal {
    /// Near-field horizontal.
    NfHorizontal,
    /// Near-field vertical.
    NfVertical,
    /// Far-field horizontal.
    FfHorizontal,
    /// Far-field vertical.
    FfVertical,
}

impl Signal {
    /// All signals in matrix order.
    pub const ALL: [Signal; 4] = [
        Signal::NfHorizontal,
        Signal::NfVertical,
        Signal::FfHorizontal,
        Signal::FfVertical,
    ];

    /// Short name as in the paper's control-matrix table.
    pub fn name(self) -> &'static str {
        match self {
            Signal::NfHorizontal => "NF_hor",
            Signal::NfVertical => "NF_ver",
            Signal::FfHorizontal => "FF_hor",
            Signal::FfVertical => "FF_ver",
        }
    }
}

/// Degrees of freedom of the beam at the reference plane, in matrix order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dof {
    /// Horizontal shift `x`, m.
    X,
    /// Vertical shift `y`, m.
    Y,
    /// Yaw tilt `θy` (horizontal plane), rad.
    ThetaY,
    /// Pitch tilt `θx` (vertical plane), rad.
    ThetaX,
}

impl Dof {
    /// All DOFs in matrix order.
    pub const ALL: [Dof; 4] = [Dof::X, Dof::Y, Dof::ThetaY, Dof::ThetaX];

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Dof::X => "x",
            Dof::Y => "y",
            Dof::ThetaY => "theta_y",
            Dof::ThetaX => "theta_x",
        }
    }

    /// SI unit of the DOF.
    pub fn unit(self) -> &'static str {
        match self {
            Dof::X | Dof::Y => "m",
            Dof::ThetaY | Dof::ThetaX => "rad",
        }
    }

    /// The plane the DOF lives in.
    pub fn plane(self) -> Plane {
        match self {
            Dof::X | Dof::ThetaY => Plane::X,
            Dof::Y | Dof::ThetaX => Plane::Y,
        }
    }
}

/// Sensing matrix `S[signal][dof]`: normalised signal per unit DOF (1/m or 1/rad),
/// rows in [`Signal::ALL`] order, columns in [`Dof::ALL`] order.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SensingMatrix(pub [[f64; 4]; 4]);

/// Control matrix `C[dof][signal]`, the inverse of a sensing matrix: DOF per unit
/// normalised signal (m or rad), rows in [`Dof::ALL`] order.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ControlMatrix(pub [[f64; 4]; 4]);

/// The sensing matrix cannot be inverted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the sensing matrix is singular: some degree of freedom is not sensed")]
pub struct SingularSensing;

impl SensingMatrix {
    /// A diagonal sensing matrix from the four gains `NF_hor/x`, `NF_ver/y`,
    /// `FF_hor/θy`, `FF_ver/θx`.
    pub fn diagonal(gains: [f64; 4]) -> Self {
        let mut m = [[0.0; 4]; 4];
        for (i, g) in gains.into_iter().enumerate() {
            m[i][i] = g;
        }
        SensingMatrix(m)
    }

    /// The control matrix: the inverse, by LU decomposition with partial
    /// pivoting (`nalgebra`). Singular when the matrix is zero or not finite,
    /// or when a pivot is below `1e-14` of the largest entry (a DOF not sensed).
    pub fn control_matrix(&self) -> Result<ControlMatrix, SingularSensing> {
        let scale = self.0.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs()));
        if scale == 0.0 || !scale.is_finite() {
            return Err(SingularSensing);
        }
        let m = nalgebra::Matrix4::from_fn(|i, j| self.0[i][j]);
        let lu = m.lu();
        let u = lu.u();
        if (0..4).any(|i| u[(i, i)].abs() <= scale * 1e-14) {
            return Err(SingularSensing);
        }
        let inv = lu.try_inverse().ok_or(SingularSensing)?;
        Ok(ControlMatrix(std::array::from_fn(|i| {
            std::array::from_fn(|j| inv[(i, j)])
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_nf_lens_images_the_plane_three_metres_upstream() {
        // f = 0.5 m, detector 0.6 m after it: the imaged plane is at 3 m before the
        // lens (1/0.6 + 1/3 = 1/0.5), K_NF = -d'/d_obj = -0.2.
        let p = SensingPath::new(vec![
            Element::Space { length_m: 3.0 },
            Element::Lens {
                focal_length_m: 0.5,
            },
            Element::Space { length_m: 0.6 },
        ])
        .unwrap();
        let s = p.image_distance_m(Plane::X).unwrap();
        assert!((s - 0.6).abs() < 1e-12);
        let m = p.matrix(Plane::X);
        assert!((m.a + 0.2).abs() < 1e-12 && m.b.abs() < 1e-12);
    }

    #[test]
    fn a_path_must_end_at_a_detector_distance() {
        assert_eq!(SensingPath::new(vec![]), Err(PathError::Empty));
        assert_eq!(
            SensingPath::new(vec![Element::Lens {
                focal_length_m: 1.0
            }]),
            Err(PathError::NoDetectorDistance)
        );
    }

    #[test]
    fn control_matrix_inverts_a_full_matrix() {
        let s = SensingMatrix([
            [480.0, 0.0, 3.0, 0.0],
            [0.0, 430.0, 0.0, -2.0],
            [1.5, 0.0, -18000.0, 0.0],
            [0.0, 0.7, 0.0, 14000.0],
        ]);
        let c = s.control_matrix().unwrap();
        for i in 0..4 {
            for j in 0..4 {
                let p: f64 = (0..4).map(|k| c.0[i][k] * s.0[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 1e-12, "({i},{j}) = {p}");
            }
        }
        let mut singular = s;
        singular.0[3] = [0.0; 4];
        assert_eq!(singular.control_matrix(), Err(SingularSensing));
    }
}
