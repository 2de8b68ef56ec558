//! The image of a straight step edge: a unit step blurred by an isotropic Gaussian
//! PSF of `sigma` and integrated exactly over a square pixel at rotation `theta`.
//!
//! Across the edge (coordinate `t` along its normal) the pixel's footprint projects
//! to the convolution of two boxes, of widths `a = |cos theta|` and `b = |sin theta|`,
//! so the pixel value is `S(t) = E[Phi((t + xi) / sigma)]` with `xi` the sum of two
//! uniform variables. With `Phi1`, `Phi2` the first and second antiderivatives of the
//! normal CDF,
//!
//! `S(t) = sigma^2 / (a b) * sum_{s1, s2 = +-1} s1 s2 Phi2((t + s1 a/2 + s2 b/2) / sigma)`
//!
//! (for `b -> 0`, one box and `sigma^2 + b^2/12`). Because a Gaussian blur obeys the
//! heat equation, `dS/dsigma = sigma S''(t)`. `S`, `S'`, `S''` are tabulated with
//! their derivatives once per parameter state and read by cubic Hermite
//! interpolation, so a model evaluation costs no special function per pixel.

const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

#[inline]
fn pdf(z: f64) -> f64 {
    FRAC_1_SQRT_2PI * (-0.5 * z * z).exp()
}

#[inline]
fn cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// `S`, `S'`, `S''`, `S'''` at `t`, exactly.
pub fn edge_exact(t: f64, sigma: f64, theta: f64) -> [f64; 4] {
    let a = theta.cos().abs().max(1e-9);
    let b = theta.sin().abs();
    if b < 1e-3 {
        let s = (sigma * sigma + b * b / 12.0).sqrt();
        let (zp, zm) = ((t + 0.5 * a) / s, (t - 0.5 * a) / s);
        let (cp, dp, cm, dm) = (cdf(zp), pdf(zp), cdf(zm), pdf(zm));
        // Phi1(z) = z Phi(z) + phi(z).
        return [
            s / a * ((zp * cp + dp) - (zm * cm + dm)),
            (cp - cm) / a,
            (dp - dm) / (a * s),
            (-zp * dp + zm * dm) / (a * s * s),
        ];
    }
    let mut out = [0.0; 4];
    for (s1, s2) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let sgn = s1 * s2;
        let z = (t + 0.5 * s1 * a + 0.5 * s2 * b) / sigma;
        // Phi1 and Phi2 from one CDF and one density.
        let (c, d) = (cdf(z), pdf(z));
        out[0] += sgn * 0.5 * ((z * z + 1.0) * c + z * d);
        out[1] += sgn * (z * c + d);
        out[2] += sgn * c;
        out[3] += sgn * d;
    }
    let ab = a * b;
    [
        out[0] * sigma * sigma / ab,
        out[1] * sigma / ab,
        out[2] / ab,
        out[3] / (ab * sigma),
    ]
}

/// Node spacing of the table, px.
const H: f64 = 1.0 / 32.0;

/// Below this pillbox radius (px) the pillbox is taken by its variance, `R^2 / 4`,
/// added to the Gaussian's (exact to `O(R^4)`).
const SMALL_R: f64 = 0.15;

/// `S`, `S'`, `S''` (and `dS/dq`) for one (sigma, theta, q), tabulated over the
/// edge's reach. The PSF is a Gaussian of `sigma` convolved with a pillbox (a
/// uniform disc, a defocused lens) of radius `sqrt(q)`: across an edge the disc
/// projects to a semicircle of variance `q / 4`, convolved with the Gaussian-and-
/// pixel edge on the table's grid with the exact mass of each grid cell.
#[derive(Debug, Clone, Default)]
pub struct EdgeTable {
    /// Below `-reach` S = 0; above `reach` S = 1; derivatives 0 outside.
    pub reach: f64,
    key: (f64, f64, f64),
    /// Per node: S and its first three derivatives, dS/dq and its t-derivative.
    nodes: Vec<[f64; 6]>,
    /// The Gaussian-and-pixel edge on the grid: S and its first three
    /// derivatives, each its own run.
    base: [Vec<f64>; 4],
    /// Per interval, the cubic Hermite interpolant of (S, S', S'', dS/dq) in the
    /// fraction `f` of the interval, as powers: `coef[i][p][k]` multiplies `f^p` in
    /// output `k` (the four outputs side by side, one vector operation each).
    coef: Vec<[[f64; 4]; 4]>,
}

/// S, dS/dt and d2S/dt2 at one point.
#[derive(Debug, Clone, Copy, Default)]
pub struct EdgeValue {
    /// The pixel value of a unit step, 0..1.
    pub s: f64,
    /// dS/dt.
    pub d1: f64,
    /// d2S/dt2 (so dS/dsigma = sigma d2).
    pub d2: f64,
    /// dS/dq, q the squared pillbox radius.
    pub dq: f64,
}

/// Mass and first moment of the semicircle of radius `r` between `a` and `b`.
fn semicircle_cell(r: f64, a: f64, b: f64) -> (f64, f64) {
    let cdf = |x: f64| {
        let x = x.clamp(-r, r);
        0.5 + (x * (r * r - x * x).sqrt() + r * r * (x / r).asin()) / (std::f64::consts::PI * r * r)
    };
    let m1 = |x: f64| {
        let x = x.clamp(-r, r);
        -2.0 / (3.0 * std::f64::consts::PI * r * r) * (r * r - x * x).powf(1.5)
    };
    (cdf(b) - cdf(a), m1(b) - m1(a))
}

/// Node `i` of the grid `t = (i - n) H` from `upper[m]`, the edge (S and its first
/// three derivatives) at `t = m H >= 0`: mirrored for `t < 0`.
#[inline]
fn mirrored(upper: &[[f64; 4]], n: usize, i: usize) -> [f64; 4] {
    let e = upper[i.abs_diff(n)];
    if i >= n {
        e
    } else {
        [1.0 - e[0], e[1], -e[2], e[3]]
    }
}

/// `sum a[i] b[i]` over equal lengths, in four lanes of partial sums.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for t in 0..4 {
            acc[t] += x[t] * y[t];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Sigmas of the PSF's Gaussian part the table spans beyond the pixel and the
/// pillbox: past them the step is 0 or 1 to 1e-9.
const REACH_SIGMAS: f64 = 6.0;

impl EdgeTable {
    /// How far from the edge (px along its normal) the table for (sigma, theta, q)
    /// reaches: beyond it S is exactly 0 or 1 and every derivative 0.
    pub fn reach_for(sigma: f64, theta: f64, q: f64) -> f64 {
        let q = q.max(0.0);
        let r = q.sqrt();
        let half_box = 0.5 * (theta.cos().abs() + theta.sin().abs());
        let n = if r < SMALL_R {
            let se = (sigma * sigma + 0.25 * q).sqrt();
            ((half_box + REACH_SIGMAS * se) / H).ceil()
        } else {
            ((half_box + REACH_SIGMAS * sigma + r) / H).ceil()
        };
        n * H
    }

    /// Rebuild for (sigma, theta) and a pillbox of squared radius `q` unless it is
    /// already that.
    pub fn set(&mut self, sigma: f64, theta: f64, q: f64) {
        let q = q.max(0.0);
        if (sigma, theta, q) == self.key && !self.nodes.is_empty() {
            return;
        }
        self.key = (sigma, theta, q);
        self.fill_nodes(sigma, theta, q);
        // Hermite on [0, 1] with end values y0, y1 and slopes m0, m1 (per unit f):
        // y0 + m0 f + (3 (y1 - y0) - 2 m0 - m1) f^2 + (2 (y0 - y1) + m0 + m1) f^3.
        const OUT: [(usize, usize); 4] = [(0, 1), (1, 2), (2, 3), (4, 5)];
        self.coef.clear();
        self.coef.extend(self.nodes.windows(2).map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let mut c = [[0.0; 4]; 4];
            for (k, &(v, d)) in OUT.iter().enumerate() {
                let (y0, y1, m0, m1) = (a[v], b[v], H * a[d], H * b[d]);
                c[0][k] = y0;
                c[1][k] = m0;
                c[2][k] = 3.0 * (y1 - y0) - 2.0 * m0 - m1;
                c[3][k] = 2.0 * (y0 - y1) + m0 + m1;
            }
            c
        }));
    }

    /// The nodes for (sigma, theta, q).
    fn fill_nodes(&mut self, sigma: f64, theta: f64, q: f64) {
        let r = q.sqrt();
        self.reach = Self::reach_for(sigma, theta, q);
        // `reach` is a whole number of nodes: the grid `t = (i - n) H` is symmetric
        // about the edge, and the PSF and the pixel's footprint are even, so
        // `S(-t) = 1 - S(t)`, `S'` and `S'''` are even and `S''` odd: the nodes at
        // `t < 0` are those at `-t` mirrored, and only half are computed.
        let n = (self.reach / H).round() as usize;
        self.nodes.clear();
        if r < SMALL_R {
            // The pillbox by its variance: sigma_e^2 = sigma^2 + q/4, and
            // dS/dq = dS/d(sigma_e^2) / 4 = S'' / 8.
            let se = (sigma * sigma + 0.25 * q).sqrt();
            let upper: Vec<[f64; 4]> = (0..=n)
                .map(|m| edge_exact(m as f64 * H, se, theta))
                .collect();
            self.nodes.extend((0..=2 * n).map(|i| {
                let e = mirrored(&upper, n, i);
                [e[0], e[1], e[2], e[3], e[2] / 8.0, e[3] / 8.0]
            }));
            return;
        }
        let j = (r / H).ceil() as usize;
        // The Gaussian-and-pixel edge on the grid, j cells wider on each side, by
        // output (so that each node's sums below are dot products of contiguous
        // runs, which the compiler vectorises).
        let nb = n + j;
        let upper: Vec<[f64; 4]> = (0..=nb)
            .map(|m| edge_exact(m as f64 * H, sigma, theta))
            .collect();
        for b in &mut self.base {
            b.clear();
        }
        for i in 0..=2 * nb {
            let e = mirrored(&upper, nb, i);
            for (b, v) in self.base.iter_mut().zip(e) {
                b.push(v);
            }
        }
        // The cells' mass and first moment, reversed: the cell at offset
        // r_k = (k - j) H reads the base at t - r_k, so node i of this table (node
        // i + j of the base) is the sum over k' = 2j - k of w[k'] base[i + k'].
        let (mut w0, mut w1) = (Vec::with_capacity(2 * j + 1), Vec::with_capacity(2 * j + 1));
        for k in (0..=2 * j).rev() {
            let c = (k as f64 - j as f64) * H;
            let (m0, m1) = semicircle_cell(r, c - 0.5 * H, c + 0.5 * H);
            w0.push(m0);
            w1.push(m1);
        }
        let len = 2 * j + 1;
        // dS/dR = -(1/R) sum m1 S_g'(t - r); dS/dq = dS/dR / (2R).
        let kq = -1.0 / (2.0 * q);
        let [b0, b1, b2, b3] = &self.base;
        // The nodes at t >= 0 (the pillbox is even too), then all of them: dS/dq
        // is odd like S'', its t-derivative even.
        let half: Vec<[f64; 6]> = (n..=2 * n)
            .map(|i| {
                let run = i..i + len;
                [
                    dot(&w0, &b0[run.clone()]),
                    dot(&w0, &b1[run.clone()]),
                    dot(&w0, &b2[run.clone()]),
                    dot(&w0, &b3[run.clone()]),
                    kq * dot(&w1, &b1[run.clone()]),
                    kq * dot(&w1, &b2[run]),
                ]
            })
            .collect();
        self.nodes.extend((0..=2 * n).map(|i| {
            let v = half[i.abs_diff(n)];
            if i >= n {
                v
            } else {
                [1.0 - v[0], v[1], -v[2], v[3], -v[4], v[5]]
            }
        }));
    }

    /// The edge at `t` (px along its normal, from the edge).
    #[inline(always)]
    pub fn at(&self, t: f64) -> EdgeValue {
        let x = (t + self.reach) / H;
        if x.is_nan() || x <= 0.0 {
            return EdgeValue::default();
        }
        let i = x as usize;
        if i >= self.coef.len() {
            return EdgeValue {
                s: 1.0,
                ..EdgeValue::default()
            };
        }
        let f = x - i as f64;
        let c = &self.coef[i];
        let mut o = [0.0; 4];
        for k in 0..4 {
            o[k] = c[0][k] + f * (c[1][k] + f * (c[2][k] + f * c[3][k]));
        }
        EdgeValue {
            s: o[0],
            d1: o[1],
            d2: o[2],
            dq: o[3],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pixel integral of the blurred step by brute force: a 64 x 64 grid of
    /// sub-pixel points over the rotated pixel.
    fn brute(t: f64, sigma: f64, theta: f64) -> f64 {
        let (c, s) = (theta.cos(), theta.sin());
        let n = 64;
        let mut acc = 0.0;
        for i in 0..n {
            for j in 0..n {
                let (dx, dy) = (
                    (i as f64 + 0.5) / n as f64 - 0.5,
                    (j as f64 + 0.5) / n as f64 - 0.5,
                );
                acc += cdf((t + dx * s + dy * c) / sigma);
            }
        }
        acc / (n * n) as f64
    }

    #[test]
    fn matches_brute_force_and_its_own_derivatives() {
        for &theta in &[0.0, 1e-4, 0.05, 0.3, 0.7] {
            for &sigma in &[0.5, 1.0, 2.5] {
                let mut tab = EdgeTable::default();
                tab.set(sigma, theta, 0.0);
                for &t in &[-2.3, -0.7, 0.0, 0.31, 1.4, 3.0] {
                    let e = edge_exact(t, sigma, theta);
                    let b = brute(t, sigma, theta);
                    // 64 x 64 midpoints: the rule's own error is ~1e-5.
                    assert!((e[0] - b).abs() < 3e-5, "{theta} {sigma} {t}: {} {b}", e[0]);
                    let v = tab.at(t);
                    assert!((v.s - e[0]).abs() < 1e-7, "table {} vs {}", v.s, e[0]);
                    let h = 1e-5;
                    let num = (edge_exact(t + h, sigma, theta)[0]
                        - edge_exact(t - h, sigma, theta)[0])
                        / (2.0 * h);
                    assert!((v.d1 - num).abs() < 1e-6, "d1 {} vs {num}", v.d1);
                    let ds = (edge_exact(t, sigma + h, theta)[0]
                        - edge_exact(t, sigma - h, theta)[0])
                        / (2.0 * h);
                    assert!((sigma * v.d2 - ds).abs() < 1e-5, "dsigma {} vs {ds}", v.d2);
                }
                // With a pillbox: the derivative in q matches a difference quotient
                // of the tables, and the pillbox keeps the edge antisymmetric.
                for q in [0.01f64, 0.6, 4.0] {
                    let (mut a, mut b, mut c) = (
                        EdgeTable::default(),
                        EdgeTable::default(),
                        EdgeTable::default(),
                    );
                    let h = 1e-4 * q.max(0.1);
                    a.set(sigma, theta, q);
                    b.set(sigma, theta, q + h);
                    c.set(sigma, theta, q - h);
                    for &t in &[-1.1, 0.0, 0.4, 2.2] {
                        let num = (b.at(t).s - c.at(t).s) / (2.0 * h);
                        // The grid's cell masses are exact, the moment's derivative
                        // is not quite: a fraction of a percent (it steers the
                        // iterations only; the values are what is fitted).
                        let dq = a.at(t).dq;
                        assert!(
                            (dq - num).abs() < 2e-4 + 0.01 * num.abs(),
                            "{sigma} {theta} q {q} t {t}: dq {dq} vs {num}"
                        );
                        let anti = a.at(t).s + a.at(-t).s - 1.0;
                        assert!(anti.abs() < 1e-9, "antisymmetry {anti}");
                    }
                }
                assert_eq!(tab.at(-tab.reach - 1.0).s, 0.0);
                assert_eq!(tab.at(tab.reach + 1.0).s, 1.0);
            }
        }
    }
}
