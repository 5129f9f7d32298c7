//! Small dense linear algebra for the calibrations (`nalgebra` underneath):
//! a 4×4 inverse with its condition number, a least-squares fit with its
//! covariance, and the decoupling of a matrix in dB.
//!
//! - Condition number: `κ = σ_max / σ_min` from the singular values (2-norm).
//!   It is unit-dependent for a sensing matrix whose columns mix metres and
//!   radians: it is computed in SI units, like the matrices themselves.
//! - Least squares: `A x ≈ b` solved by SVD; residual variance
//!   `σ² = |b − A x|² / (m − n)` and covariance `σ² (AᵀA)⁻¹`.
//! - Decoupling: `20·log10(|m_ij| / |m_ii|)` for the off-diagonal terms of a
//!   product such as `C·S` (0 dB on the diagonal).

use nalgebra::{DMatrix, DVector, Matrix4};

/// A 4×4 matrix, row-major (`m[row][column]`).
pub type Matrix4x4 = [[f64; 4]; 4];

/// Why a matrix computation has no result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MatrixError {
    /// A value is not finite.
    #[error("a matrix or vector entry is not finite")]
    NotFinite,
    /// The matrix is singular (or numerically so: `σ_min ≤ 1e-14 σ_max`).
    #[error("the matrix is singular")]
    Singular,
    /// Fewer equations than unknowns + 1 (no residual left to estimate σ²).
    #[error(
        "a least-squares fit of {unknowns} unknowns needs more than {unknowns} rows, got {rows}"
    )]
    TooFewRows {
        /// Rows given.
        rows: usize,
        /// Unknowns.
        unknowns: usize,
    },
    /// Rows of different lengths, or `b` not as long as `A` has rows.
    #[error("the rows of A and b do not have matching lengths")]
    Shape,
}

/// A 4×4 inverse and the conditioning of the matrix it came from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Inverse4 {
    /// The inverse.
    pub inverse: Matrix4x4,
    /// `σ_max / σ_min` of the original matrix.
    pub condition_number: f64,
}

fn to_na(m: &Matrix4x4) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| m[i][j])
}

fn from_na(m: &Matrix4<f64>) -> Matrix4x4 {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// `σ_max / σ_min` of a 4×4 matrix (infinite when singular).
pub fn condition_number(m: &Matrix4x4) -> f64 {
    let sv = to_na(m).singular_values();
    let (max, min) = (sv.max(), sv.min());
    if min == 0.0 { f64::INFINITY } else { max / min }
}

/// Inverse of a 4×4 matrix (by SVD) with its condition number.
pub fn invert4(m: &Matrix4x4) -> Result<Inverse4, MatrixError> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(MatrixError::NotFinite);
    }
    let svd = to_na(m).svd(true, true);
    let (max, min) = (svd.singular_values.max(), svd.singular_values.min());
    if max == 0.0 || min <= 1e-14 * max {
        return Err(MatrixError::Singular);
    }
    let inv = svd.pseudo_inverse(0.0).map_err(|_| MatrixError::Singular)?;
    Ok(Inverse4 {
        inverse: from_na(&inv),
        condition_number: max / min,
    })
}

/// The product `a·b` of two 4×4 matrices.
pub fn mul4(a: &Matrix4x4, b: &Matrix4x4) -> Matrix4x4 {
    from_na(&(to_na(a) * to_na(b)))
}

/// Decoupling of `m` in dB: `20·log10(|m_ij| / |m_ii|)` off the diagonal,
/// 0 on it (`−∞` for an exactly zero term). Row `i` says how much of each
/// other input leaks into output `i`, relative to output `i`'s own input.
pub fn decoupling_db(m: &Matrix4x4) -> Matrix4x4 {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            if i == j {
                0.0
            } else {
                20.0 * (m[i][j].abs() / m[i][i].abs()).log10()
            }
        })
    })
}

/// A least-squares solution with its uncertainties.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LeastSquares {
    /// The solution `x`.
    pub x: Vec<f64>,
    /// Its covariance `σ² (AᵀA)⁻¹`, row-major `n × n`.
    pub covariance: Vec<Vec<f64>>,
    /// Residuals `b − A x`, one per row.
    pub residuals: Vec<f64>,
    /// Residual variance `σ² = |b − A x|² / (m − n)`.
    pub residual_variance: f64,
}

impl LeastSquares {
    /// Standard error of `x[k]`: `√cov[k][k]`.
    pub fn sigma(&self, k: usize) -> f64 {
        self.covariance[k][k].sqrt()
    }
}

/// Solve `A x ≈ b` in the least-squares sense; `a` holds the rows of `A`.
pub fn least_squares(a: &[Vec<f64>], b: &[f64]) -> Result<LeastSquares, MatrixError> {
    let rows = a.len();
    let n = a.first().map_or(0, Vec::len);
    if rows != b.len() || n == 0 || a.iter().any(|r| r.len() != n) {
        return Err(MatrixError::Shape);
    }
    if rows <= n {
        return Err(MatrixError::TooFewRows { rows, unknowns: n });
    }
    if a.iter().flatten().chain(b).any(|v| !v.is_finite()) {
        return Err(MatrixError::NotFinite);
    }
    let am = DMatrix::from_fn(rows, n, |i, j| a[i][j]);
    let bv = DVector::from_column_slice(b);
    let svd = am.clone().svd(true, true);
    let (max, min) = (svd.singular_values.max(), svd.singular_values.min());
    if max == 0.0 || min <= 1e-14 * max {
        return Err(MatrixError::Singular);
    }
    let x = svd.solve(&bv, 0.0).map_err(|_| MatrixError::Singular)?;
    let r = &bv - &am * &x;
    let residual_variance = r.norm_squared() / (rows - n) as f64;
    // (AᵀA)⁻¹ = V Σ⁻² Vᵀ.
    let v_t = svd.v_t.as_ref().ok_or(MatrixError::Singular)?;
    let inv_s2 = DMatrix::from_diagonal(&svd.singular_values.map(|s| 1.0 / (s * s)));
    let ata_inv = v_t.transpose() * inv_s2 * v_t;
    Ok(LeastSquares {
        x: x.iter().copied().collect(),
        covariance: (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| residual_variance * ata_inv[(i, j)])
                    .collect()
            })
            .collect(),
        residuals: r.iter().copied().collect(),
        residual_variance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2×2 block embedded in a 4×4 identity: `[[a, b], [c, d]]`.
    fn embed(a: f64, b: f64, c: f64, d: f64) -> Matrix4x4 {
        [
            [a, b, 0.0, 0.0],
            [c, d, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[test]
    fn inverse_and_condition_number_of_a_2x2_by_hand() {
        // [[2, 1], [1, 2]]: inverse [[2, -1], [-1, 2]] / 3, eigen/singular values
        // 3 and 1 (symmetric positive): κ = 3 (the identity block's 1 does not
        // change the extremes).
        let r = invert4(&embed(2.0, 1.0, 1.0, 2.0)).unwrap();
        let want = embed(2.0 / 3.0, -1.0 / 3.0, -1.0 / 3.0, 2.0 / 3.0);
        for (got, want) in r.inverse.iter().flatten().zip(want.iter().flatten()) {
            assert!((got - want).abs() < 1e-14, "{got} vs {want}");
        }
        assert!((r.condition_number - 3.0).abs() < 1e-12);
        // Diagonal [10, 1, 1, 0.5]: κ = 20; [[1, 1], [0, 1]]: σ = golden ratio
        // φ and 1/φ, κ = φ² = (3 + √5)/2.
        let mut d = embed(10.0, 0.0, 0.0, 1.0);
        d[3][3] = 0.5;
        assert!((condition_number(&d) - 20.0).abs() < 1e-12);
        let k = condition_number(&embed(1.0, 1.0, 0.0, 1.0));
        assert!((k - (3.0 + 5f64.sqrt()) / 2.0).abs() < 1e-12, "{k}");
        assert_eq!(
            invert4(&embed(1.0, 2.0, 2.0, 4.0)),
            Err(MatrixError::Singular)
        );
        assert_eq!(
            invert4(&embed(f64::NAN, 0.0, 0.0, 1.0)),
            Err(MatrixError::NotFinite)
        );
    }

    #[test]
    fn product_and_decoupling() {
        let m = embed(2.0, 1.0, 1.0, 2.0);
        let p = mul4(&m, &invert4(&m).unwrap().inverse);
        for (i, row) in p.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((v - f64::from(u8::from(i == j))).abs() < 1e-14);
            }
        }
        // 0.01 relative to 1 is −40 dB; 0.1 relative to 2 is −26.02 dB.
        let d = decoupling_db(&embed(1.0, 0.01, 0.1, 2.0));
        assert!((d[0][1] + 40.0).abs() < 1e-12);
        assert!((d[1][0] - 20.0 * 0.05f64.log10()).abs() < 1e-12);
        assert_eq!(d[0][0], 0.0);
        assert_eq!(d[0][2], f64::NEG_INFINITY);
    }

    #[test]
    fn least_squares_line_with_known_covariance() {
        // y = 1 + 2x with residuals +e, −e, −e, +e at x = 0..3 (orthogonal to
        // the columns 1 and x): x̂ = (1, 2) exactly, σ² = 4e²/(4 − 2) = 2e²,
        // AᵀA = [[4, 6], [6, 14]], (AᵀA)⁻¹ = [[14, −6], [−6, 4]] / 20.
        let e = 0.1;
        let a: Vec<Vec<f64>> = (0..4).map(|i| vec![1.0, f64::from(i)]).collect();
        let b = [1.0 + e, 3.0 - e, 5.0 - e, 7.0 + e];
        let f = least_squares(&a, &b).unwrap();
        assert!((f.x[0] - 1.0).abs() < 1e-14 && (f.x[1] - 2.0).abs() < 1e-14);
        let s2 = 2.0 * e * e;
        assert!((f.residual_variance - s2).abs() < 1e-15);
        let want = [[14.0, -6.0], [-6.0, 4.0]].map(|r| r.map(|v| s2 * v / 20.0));
        for (got, want) in f.covariance.iter().flatten().zip(want.iter().flatten()) {
            assert!((got - want).abs() < 1e-15, "{got} vs {want}");
        }
        // The slope's σ is fit_line's closed form √(σ²/Sxx), Sxx = 5.
        assert!((f.sigma(1) - (s2 / 5.0).sqrt()).abs() < 1e-15);
        let line =
            super::super::fit::fit_line(&[(0.0, b[0]), (1.0, b[1]), (2.0, b[2]), (3.0, b[3])])
                .unwrap();
        assert!((f.sigma(1) - line.slope_sigma).abs() < 1e-15);
        assert_eq!(
            least_squares(&a[..2], &b[..2]),
            Err(MatrixError::TooFewRows {
                rows: 2,
                unknowns: 2
            })
        );
        assert_eq!(least_squares(&a, &b[..3]), Err(MatrixError::Shape));
    }
}
