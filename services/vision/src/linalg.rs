//! Small dense linear algebra for the fits: N x N solves by Gaussian elimination
//! with partial pivoting (N is 3 to 5 here).

/// Solve `m x = r`; None if `m` is singular.
pub fn solve<const N: usize>(mut m: [[f64; N]; N], mut r: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        for row in col + 1..N {
            let f = m[row][col] / m[col][col];
            let pivot_row = m[col];
            for (d, s) in m[row].iter_mut().zip(pivot_row).skip(col) {
                *d -= f * s;
            }
            r[row] -= f * r[col];
        }
    }
    let mut x = [0.0; N];
    for i in (0..N).rev() {
        let s: f64 = (i + 1..N).map(|k| m[i][k] * x[k]).sum();
        x[i] = (r[i] - s) / m[i][i];
    }
    Some(x)
}

/// The first `K` diagonal entries of `m`'s inverse (the variances of the first K
/// parameters when `m` is a Fisher information); NaN where `m` is singular.
pub fn inverse_diagonal<const N: usize, const K: usize>(m: [[f64; N]; N]) -> [f64; K] {
    let mut out = [f64::NAN; K];
    for (k, o) in out.iter_mut().enumerate() {
        let mut e = [0.0; N];
        e[k] = 1.0;
        if let Some(x) = solve(m, e) {
            *o = x[k];
        }
    }
    out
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
}
