//! Two lines constrained perpendicular, fitted jointly to two sets of edge points.
//!
//! With the nominally vertical line written `x = a + b (y - y0)` and the nominally
//! horizontal one `y = c - b (x - x0)`, the two are perpendicular for every `b` and the
//! fit is linear in `(a, b, c)`: one 3x3 solve. `b = tan(theta)`, theta positive when
//! the horizontal line's right end goes up in the image.

/// Result of the perpendicular fit.
#[derive(Debug, Clone, Copy)]
pub struct Fit {
    /// Intersection, px.
    pub x: f64,
    /// Intersection, px.
    pub y: f64,
    /// Common slope: tan(theta).
    pub b: f64,
    /// Standard uncertainty of the vertical line's offset, px.
    pub sigma_a: f64,
    /// Standard uncertainty of the horizontal line's offset, px.
    pub sigma_c: f64,
}

/// Fit `x = a + b (y - y0)` to `v` (y, x) and `y = c - b (x - x0)` to `h` (x, y).
pub fn fit_perpendicular(v: &[(f64, f64)], h: &[(f64, f64)], x0: f64, y0: f64) -> Option<Fit> {
    if v.len() < 4 || h.len() < 4 {
        return None;
    }
    let (n1, n2) = (v.len() as f64, h.len() as f64);
    let (mut sy, mut sx, mut syy, mut sxy_v) = (0.0, 0.0, 0.0, 0.0);
    let (mut sx2, mut sy2, mut sxx, mut sxy_h) = (0.0, 0.0, 0.0, 0.0);
    for &(y, x) in v {
        let yp = y - y0;
        sy += yp;
        sx += x;
        syy += yp * yp;
        sxy_v += x * yp;
    }
    for &(x, y) in h {
        let xp = x - x0;
        sx2 += xp;
        sy2 += y;
        sxx += xp * xp;
        sxy_h += y * xp;
    }
    // Normal equations in (a, c, b).
    let m = [[n1, 0.0, sy], [0.0, n2, -sx2], [sy, -sx2, syy + sxx]];
    let rhs = [sx, sy2, sxy_v - sxy_h];
    let [a, c, b] = solve3(m, rhs)?;
    let x = (a + b * (c - y0) + b * b * x0) / (1.0 + b * b);
    let y = c - b * (x - x0);
    let rv: f64 = v
        .iter()
        .map(|&(yy, xx)| (xx - a - b * (yy - y0)).powi(2))
        .sum();
    let rh: f64 = h
        .iter()
        .map(|&(xx, yy)| (yy - c + b * (xx - x0)).powi(2))
        .sum();
    let sigma_a = (rv / (n1 - 2.0).max(1.0)).sqrt() / n1.sqrt();
    let sigma_c = (rh / (n2 - 2.0).max(1.0)).sqrt() / n2.sqrt();
    if !(x.is_finite() && y.is_finite() && b.is_finite()) {
        return None;
    }
    Some(Fit {
        x,
        y,
        b,
        sigma_a,
        sigma_c,
    })
}

/// Solve a 3x3 linear system by Gaussian elimination with partial pivoting.
pub fn solve3(mut m: [[f64; 3]; 3], mut r: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let piv = (col..3).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        for row in col + 1..3 {
            let f = m[row][col] / m[col][col];
            let pivot_row = m[col];
            for (dst, src) in m[row].iter_mut().zip(pivot_row).skip(col) {
                *dst -= f * src;
            }
            r[row] -= f * r[col];
        }
    }
    let mut x = [0.0; 3];
    for i in (0..3).rev() {
        let s: f64 = (i + 1..3).map(|k| m[i][k] * x[k]).sum();
        x[i] = (r[i] - s) / m[i][i];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perpendicular_fit_recovers_exact_lines() {
        // Lines through (100, 50) with b = 0.1.
        let (xc, yc, b) = (100.0, 50.0, 0.1);
        let v: Vec<(f64, f64)> = (0..20)
            .map(|i| {
                let y = 10.0 + i as f64 * 4.0;
                (y, xc + b * (y - yc))
            })
            .collect();
        let h: Vec<(f64, f64)> = (0..20)
            .map(|i| {
                let x = 60.0 + i as f64 * 4.0;
                (x, yc - b * (x - xc))
            })
            .collect();
        let f = fit_perpendicular(&v, &h, 95.0, 47.0).unwrap();
        assert!(
            (f.x - xc).abs() < 1e-9 && (f.y - yc).abs() < 1e-9 && (f.b - b).abs() < 1e-12,
            "{f:?}"
        );
    }
}
