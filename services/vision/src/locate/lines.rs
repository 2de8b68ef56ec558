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
    let [a, c, b] = crate::linalg::solve(m, rhs)?;
    perpendicular_from(v, h, x0, y0, a, b, c)
}

/// The fit of the lines `x = a + b (y - y0)` and `y = c - b (x - x0)` to `v` and `h`:
/// their intersection and the offsets' standard uncertainties from the residuals.
fn perpendicular_from(
    v: &[(f64, f64)],
    h: &[(f64, f64)],
    x0: f64,
    y0: f64,
    a: f64,
    b: f64,
    c: f64,
) -> Option<Fit> {
    let (n1, n2) = (v.len() as f64, h.len() as f64);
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
    if !(x.is_finite() && y.is_finite() && b.is_finite()) {
        return None;
    }
    Some(Fit {
        x,
        y,
        b,
        sigma_a: (rv / (n1 - 2.0).max(1.0)).sqrt() / n1.sqrt(),
        sigma_c: (rh / (n2 - 2.0).max(1.0)).sqrt() / n2.sqrt(),
    })
}

/// The paper's form of the constrained fit: the common slope found by Newton-Raphson
/// on the residual sum `S(b)` (with both offsets eliminated in closed form), stopping
/// when `|b(k) - b(k-1)| / max(|b(k)|, 1)` falls below `eps` (the 1 / |b| factor of
/// the paper guards roots of very large or very small size). If it does not
/// converge, the two lines are fitted unconstrained and intersected.
pub fn fit_perpendicular_nr(
    v: &[(f64, f64)],
    h: &[(f64, f64)],
    x0: f64,
    y0: f64,
) -> Option<(Fit, bool)> {
    if v.len() < 4 || h.len() < 4 {
        return None;
    }
    let (n1, n2) = (v.len() as f64, h.len() as f64);
    // S(b) = sum (x - a(b) - b y')^2 + sum (y - c(b) + b x')^2, a and c the means.
    let ds = |b: f64| {
        let a = v.iter().map(|&(y, x)| x - b * (y - y0)).sum::<f64>() / n1;
        let c = h.iter().map(|&(x, y)| y + b * (x - x0)).sum::<f64>() / n2;
        let my = v.iter().map(|&(y, _)| y - y0).sum::<f64>() / n1;
        let mx = h.iter().map(|&(x, _)| x - x0).sum::<f64>() / n2;
        // dS/db and d2S/db2 (S is quadratic in b after eliminating a and c).
        let (mut g, mut hh) = (0.0, 0.0);
        for &(y, x) in v {
            let (r, dr) = (x - a - b * (y - y0), -((y - y0) - my));
            g += 2.0 * r * dr;
            hh += 2.0 * dr * dr;
        }
        for &(x, y) in h {
            let (r, dr) = (y - c + b * (x - x0), (x - x0) - mx);
            g += 2.0 * r * dr;
            hh += 2.0 * dr * dr;
        }
        (g, hh, a, c)
    };
    let mut b = 0.0;
    let eps = 1e-12;
    for _ in 0..20 {
        let (g, hh, _, _) = ds(b);
        if hh <= 0.0 {
            break;
        }
        let next = b - g / hh;
        let done = (next - b).abs() / next.abs().max(1.0) < eps;
        b = next;
        if done {
            let (_, _, a, c) = ds(b);
            return perpendicular_from(v, h, x0, y0, a, b, c).map(|f| (f, true));
        }
    }
    unconstrained(v, h, x0, y0).map(|f| (f, false))
}

/// Two lines fitted independently (`x = a + bv y'` and `y = c + bh x'`) and
/// intersected; the slope reported is the mean of the two lines' rotations.
pub fn unconstrained(v: &[(f64, f64)], h: &[(f64, f64)], x0: f64, y0: f64) -> Option<Fit> {
    let line = |p: &[(f64, f64)], o: f64| -> Option<(f64, f64, f64)> {
        let n = p.len() as f64;
        let (mt, mu) = (
            p.iter().map(|q| q.0 - o).sum::<f64>() / n,
            p.iter().map(|q| q.1).sum::<f64>() / n,
        );
        let stt: f64 = p.iter().map(|q| (q.0 - o - mt).powi(2)).sum();
        if stt <= 0.0 {
            return None;
        }
        let s = p.iter().map(|q| (q.0 - o - mt) * (q.1 - mu)).sum::<f64>() / stt;
        let r: f64 = p
            .iter()
            .map(|q| (q.1 - mu - s * (q.0 - o - mt)).powi(2))
            .sum();
        Some((mu - s * mt, s, (r / (n - 2.0).max(1.0)).sqrt() / n.sqrt()))
    };
    let (a, bv, sa) = line(v, y0)?;
    let (c, bh, sc) = line(h, x0)?;
    // x = a + bv (y - y0), y = c + bh (x - x0).
    let den = 1.0 - bv * bh;
    if den.abs() < 1e-12 {
        return None;
    }
    let x = (a + bv * (c - y0) - bv * bh * x0) / den;
    let y = c + bh * (x - x0);
    Some(Fit {
        x,
        y,
        b: 0.5 * (bv - bh),
        sigma_a: sa,
        sigma_c: sc,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    type Points = Vec<(f64, f64)>;

    fn noisy_lines(b: f64) -> (Points, Points) {
        let (xc, yc) = (100.0, 50.0);
        let n = |i: usize| ((i * 7919) % 13) as f64 * 0.01 - 0.06;
        let v = (0..30)
            .map(|i| {
                let y = i as f64 * 3.0;
                (y, xc + b * (y - yc) + n(i))
            })
            .collect();
        let h = (0..30)
            .map(|i| {
                let x = 55.0 + i as f64 * 3.0;
                (x, yc - b * (x - xc) + n(i + 5))
            })
            .collect();
        (v, h)
    }

    #[test]
    fn newton_raphson_form_agrees_with_the_closed_form() {
        let (v, h) = noisy_lines(0.12);
        let closed = fit_perpendicular(&v, &h, 97.0, 48.0).unwrap();
        let (nr, converged) = fit_perpendicular_nr(&v, &h, 97.0, 48.0).unwrap();
        assert!(converged);
        assert!(
            (nr.x - closed.x).abs() < 1e-9
                && (nr.y - closed.y).abs() < 1e-9
                && (nr.b - closed.b).abs() < 1e-12
        );
    }

    #[test]
    fn unconstrained_fit_intersects_two_free_lines() {
        let v: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 5.0 + 0.1 * i as f64)).collect();
        let h: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 2.0 + 0.3 * i as f64)).collect();
        let f = unconstrained(&v, &h, 0.0, 0.0).unwrap();
        // x = 5 + 0.1 y, y = 2 + 0.3 x  ->  x = (5 + 0.2) / 0.97
        assert!(
            (f.x - 5.2 / 0.97).abs() < 1e-9 && (f.y - (2.0 + 0.3 * f.x)).abs() < 1e-9,
            "{f:?}"
        );
    }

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
