//! Small dense linear algebra for the fits: N x N symmetric positive-definite
//! systems (N is 3 to 5 here) by Cholesky, on nalgebra's stack matrices (no
//! allocation).
//!
//! Every caller's matrix is a normal matrix `J^T W J` with positive weights
//! (Gauss-Newton in `locate::fit` and `locate::fit_rotated`, the perpendicular
//! line fit in `locate::lines`) or a Fisher information `sum g g^T / var`
//! (`crlb`): symmetric positive semi-definite by construction, positive definite
//! unless the parameters are not all identifiable. So no LU fallback: a matrix on
//! which Cholesky fails (a zero, negative or NaN pivot) is one whose parameters the
//! data do not determine, and the answer is `None` (or NaN).

use nalgebra::{Cholesky, Const, SMatrix, SVector};

/// The Cholesky factor of `m` (its lower triangle `m[i][j]`, `i >= j`, is read; `m`
/// is meant to be symmetric); None if `m` is not numerically positive definite.
fn cholesky<const N: usize>(m: &[[f64; N]; N]) -> Option<Cholesky<f64, Const<N>>> {
    // Factored unchecked, then checked once: a zero, negative or NaN pivot
    // leaves a diagonal entry that is not > 0 (the test `Cholesky::new` makes
    // pivot by pivot, a little slower at these sizes).
    let c = Cholesky::new_unchecked(SMatrix::<f64, N, N>::from_fn(|i, j| m[i][j]));
    c.l_dirty().diagonal().iter().all(|&d| d > 0.0).then_some(c)
}

/// Solve `m x = r` for a symmetric positive-definite `m`; None if `m` is singular
/// or not positive definite.
pub fn solve<const N: usize>(m: [[f64; N]; N], r: [f64; N]) -> Option<[f64; N]> {
    let mut x = SVector::<f64, N>::from(r);
    cholesky(&m)?.solve_mut(&mut x);
    Some(x.into())
}

/// The first `K` diagonal entries of `m`'s inverse (the variances of the first K
/// parameters when `m` is a Fisher information); NaN where `m` is singular or not
/// positive definite.
///
/// With `m = L L^T`, `(m^-1)_kk = |L^-1 e_k|^2`: one forward substitution per entry.
pub fn inverse_diagonal<const N: usize, const K: usize>(m: [[f64; N]; N]) -> [f64; K] {
    let Some(c) = cholesky(&m) else {
        return [f64::NAN; K];
    };
    let mut e = SMatrix::<f64, N, K>::identity();
    c.l_dirty().solve_lower_triangular_unchecked_mut(&mut e);
    std::array::from_fn(|k| e.column(k).norm_squared())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_and_inverts_a_known_system() {
        let m = [[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]];
        let x = solve(m, [1.0, 2.0, 3.0]).unwrap();
        for (row, r) in m.iter().zip([1.0, 2.0, 3.0]) {
            let v: f64 = row.iter().zip(&x).map(|(a, b)| a * b).sum();
            assert!((v - r).abs() < 1e-12);
        }
        // (m^-1)_00 = (3*2 - 1*1) / det, det = 4*5 - 1*2 = 18.
        let d: [f64; 1] = inverse_diagonal(m);
        assert!((d[0] - 5.0 / 18.0).abs() < 1e-12);
        assert!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]).is_none());
    }

    #[test]
    fn the_whole_inverse_diagonal_and_indefinite_matrices() {
        // m^-1 of the matrix above: adj / 18.
        let m = [[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]];
        let d: [f64; 3] = inverse_diagonal(m);
        for (got, want) in d.iter().zip([5.0 / 18.0, 8.0 / 18.0, 11.0 / 18.0]) {
            assert!((got - want).abs() < 1e-12, "{d:?}");
        }
        // Symmetric but indefinite, singular, or not finite: no answer.
        let indefinite = [[1.0, 2.0], [2.0, 1.0]];
        assert!(solve(indefinite, [1.0, 0.0]).is_none());
        let v: [f64; 2] = inverse_diagonal(indefinite);
        assert!(v.iter().all(|x| x.is_nan()));
        assert!(solve([[0.0, 0.0], [0.0, 1.0]], [1.0, 1.0]).is_none());
        assert!(solve([[f64::NAN, 0.0], [0.0, 1.0]], [1.0, 1.0]).is_none());
    }
}
