//! An independent renderer of plain targets, for testing the locators on frames the
//! camera model did not make and the fit's model does not describe exactly.
//!
//! It shares no code with [`crate::render`] or [`crate::locate::edge`]: the scene
//! (crosshair or checker, finite or running off the frame, with or without marks)
//! is rasterised on a grid of `supersample` x `supersample` points per pixel with
//! the exact area of each sub-cell on each side of every edge, convolved there with
//! a discrete PSF (a Gaussian, a pillbox of any radius, or both: a defocused lens is
//! a pillbox), averaged over each pixel, multiplied by an illumination field (a
//! gradient and radial vignetting), and exposed with read and shot noise to 8 or 16
//! bits. Its Cramer-Rao bound ([`crlb`]) comes from central differences of the
//! renderer itself over every parameter of its own model.

use crate::locate::frame::Frame;
use pixelstage_interfaces::launch::PatternKind;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// A scene and its optics.
#[derive(Debug, Clone, PartialEq)]
pub struct Synth {
    /// Crosshair or checker.
    pub pattern: PatternKind,
    /// Frame size, px.
    pub width: usize,
    /// See `width`.
    pub height: usize,
    /// Centre, px (origin at the centre of the top-left pixel).
    pub cx: f64,
    /// See `cx`.
    pub cy: f64,
    /// Rotation, rad (positive: the horizontal line's right end goes up).
    pub theta: f64,
    /// Crosshair line widths (horizontal, vertical), px.
    pub line_w: [f64; 2],
    /// Crosshair arms' half-length, px (None: lines run off the frame); checker
    /// half-size (None: the four areas reach the frame's edges).
    pub half_len: Option<f64>,
    /// Crosshair: reference discs on the diagonals (distance from centre, radius), px.
    pub dots: Option<(f64, f64)>,
    /// Crosshair: background and line level; checker: TL, TR, BL, BR; DN before the
    /// illumination field. The background outside a finite checker is `levels[4]`.
    pub levels: [f64; 5],
    /// Gaussian PSF sigma, px (0: none).
    pub psf_sigma: f64,
    /// Pillbox PSF radius, px (0: none).
    pub psf_radius: f64,
    /// Illumination gradient (per half-frame, x and y) and vignetting (loss at the
    /// half-diagonal), relative.
    pub gradient: (f64, f64),
    /// See `gradient`.
    pub vignetting: f64,
    /// Grid points per pixel side.
    pub supersample: usize,
}

/// Read and shot noise and the bit depth of an exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Read noise, DN.
    pub read_dn: f64,
    /// Shot noise: variance per DN of signal.
    pub shot_dn2_per_dn: f64,
    /// 8 or 16.
    pub bits: u8,
}

/// `src` (a `lines x len` grid with its `len` samples `step.0` apart and its
/// lines `step.1` apart) convolved along its lines with the odd kernel `k`,
/// clamped at the ends.
fn convolve_axis(
    src: &[f64],
    len: usize,
    lines: usize,
    k: &[f64],
    step: (usize, usize),
) -> Vec<f64> {
    let r = (k.len() / 2) as isize;
    let mut out = vec![0.0; src.len()];
    for line in 0..lines {
        for i in 0..len {
            let mut acc = 0.0;
            for (t, kv) in k.iter().enumerate() {
                let ii = (i as isize + t as isize - r).clamp(0, len as isize - 1) as usize;
                acc += kv * src[line * step.1 + ii * step.0];
            }
            out[line * step.1 + i * step.0] = acc;
        }
    }
    out
}

/// Area fraction of a square of side `h` centred at signed distance `d` from a
/// line (normal at angle with |cos| = a, |sin| = b) on the positive side.
fn coverage(d: f64, h: f64, a: f64, b: f64) -> f64 {
    // The square's extent along the normal is a trapezoid of half-widths
    // h(a + b)/2 (outer) and h|a - b|/2 (inner).
    let (p, q) = (0.5 * h * (a + b), 0.5 * h * (a - b).abs());
    if d >= p {
        return 1.0;
    }
    if d <= -p {
        return 0.0;
    }
    let ramp = p - q; // length of each sloped part
                      // CDF of the trapezoid density at d (area of the part below the line).
    let total = p + q; // (2p + 2q)/2 * height 1 -> normalise by this
    let below = if d <= -q {
        let x = d + p;
        if ramp > 0.0 {
            0.5 * x * x / ramp
        } else {
            0.0
        }
    } else if d <= q {
        0.5 * ramp + (d + q)
    } else {
        let x = p - d;
        let tail = if ramp > 0.0 { 0.5 * x * x / ramp } else { 0.0 };
        total - tail
    };
    (below / total).clamp(0.0, 1.0)
}

impl Synth {
    /// Which way each grid cell lies: the scene's value over a sub-cell of side `h`
    /// centred at (x, y).
    fn scene(&self, x: f64, y: f64, h: f64) -> f64 {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        let u = dx * c - dy * s;
        let v = dx * s + dy * c;
        let (a, b) = (c.abs(), s.abs());
        let band = |t: f64, w: f64| coverage(t + 0.5 * w, h, a, b) - coverage(t - 0.5 * w, h, a, b);
        let l = &self.levels;
        match self.pattern {
            PatternKind::Crosshair => {
                let mut hh = band(v, self.line_w[0]);
                let mut vv = band(u, self.line_w[1]);
                if let Some(len) = self.half_len {
                    hh *= band(u, 2.0 * len);
                    vv *= band(v, 2.0 * len);
                }
                let mut lit = hh + vv - hh * vv;
                if let Some((dist, r)) = self.dots {
                    let k = dist / std::f64::consts::SQRT_2;
                    for (su, sv) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                        if (u - su * k).hypot(v - sv * k) < r {
                            lit = 1.0;
                        }
                    }
                }
                l[0] + (l[1] - l[0]) * lit
            }
            PatternKind::Checker => {
                let (eu, ev) = (coverage(u, h, a, b), coverage(v, h, a, b));
                let inside = (1.0 - eu) * (1.0 - ev) * l[0]
                    + eu * (1.0 - ev) * l[1]
                    + (1.0 - eu) * ev * l[2]
                    + eu * ev * l[3];
                match self.half_len {
                    None => inside,
                    Some(len) => {
                        let m = band(u, 2.0 * len) * band(v, 2.0 * len);
                        m * inside + (1.0 - m) * l[4]
                    }
                }
            }
        }
    }

    /// The expected frame, DN per pixel, noise-free and unquantised.
    pub fn ideal(&self) -> Vec<f64> {
        let ss = self.supersample.max(1);
        let h = 1.0 / ss as f64;
        // The grid reaches `m` px beyond the frame on every side, so that the
        // PSF near the frame's edges reads the scene, not a guess at it.
        let m = (4.5 * self.psf_sigma + self.psf_radius).ceil() as usize + 2;
        let (gw, gh) = ((self.width + 2 * m) * ss, (self.height + 2 * m) * ss);
        // Grid point (i, j) is at pixel coordinate (i + 0.5) h - 0.5 - m.
        let pos = |i: usize| (i as f64 + 0.5) * h - 0.5 - m as f64;
        let mut g = vec![0.0f64; gw * gh];
        for j in 0..gh {
            for i in 0..gw {
                g[j * gw + i] = self.scene(pos(i), pos(j), h);
            }
        }
        // Values beyond the grid (only the margin's outer part reads them): the
        // nearest grid value.
        if self.psf_sigma > 0.0 {
            let sg = self.psf_sigma * ss as f64;
            let r = (4.5 * sg).ceil() as isize;
            let mut k: Vec<f64> = (-r..=r)
                .map(|t| (-0.5 * (t as f64 / sg).powi(2)).exp())
                .collect();
            let sum: f64 = k.iter().sum();
            k.iter_mut().for_each(|v| *v /= sum);
            // Along rows, then along columns.
            let tmp = convolve_axis(&g, gw, gh, &k, (1, gw));
            g = convolve_axis(&tmp, gh, gw, &k, (gw, 1));
        }
        if self.psf_radius > 0.0 {
            g = self.pillbox(&g, gw, gh);
        }
        // Average each pixel's grid points, then the illumination field.
        let mut out = vec![0.0; self.width * self.height];
        let (hx, hy) = (
            0.5 * (self.width as f64 - 1.0),
            0.5 * (self.height as f64 - 1.0),
        );
        let half = 0.5 * self.width.max(self.height) as f64;
        let hd2 = (hx * hx + hy * hy) / (half * half);
        for y in 0..self.height {
            for x in 0..self.width {
                let mut acc = 0.0;
                for j in 0..ss {
                    let o = ((y + m) * ss + j) * gw + (x + m) * ss;
                    acc += g[o..o + ss].iter().sum::<f64>();
                }
                let (xx, yy) = ((x as f64 - hx) / half, (y as f64 - hy) / half);
                let field = 1.0 + self.gradient.0 * xx + self.gradient.1 * yy
                    - self.vignetting * (xx * xx + yy * yy) / hd2;
                out[y * self.width + x] = field * acc / (ss * ss) as f64;
            }
        }
        out
    }

    /// Convolution with a pillbox of `psf_radius` px: per row of the disc, a segment
    /// sum from prefix sums with fractional end weights.
    fn pillbox(&self, g: &[f64], gw: usize, gh: usize) -> Vec<f64> {
        let rs = self.psf_radius * self.supersample as f64;
        let ri = rs.ceil() as isize;
        // Prefix sums per row with clamped extension of `ri + 1` on each side.
        let pad = ri as usize + 2;
        let pw = gw + 2 * pad;
        let mut pre = vec![0.0; gh * (pw + 1)];
        for j in 0..gh {
            let base = j * (pw + 1);
            for t in 0..pw {
                let i = (t as isize - pad as isize).clamp(0, gw as isize - 1) as usize;
                pre[base + t + 1] = pre[base + t] + g[j * gw + i];
            }
        }
        // Sum of row j over grid positions [lo, hi] (real, with partial end cells).
        let seg = |j: usize, centre: usize, half: f64| -> f64 {
            let base = j * (pw + 1);
            let c = centre as f64 + pad as f64;
            let whole = half.floor();
            let frac = half - whole;
            let (a, z) = ((c - whole) as usize, (c + whole) as usize);
            let mut s = pre[base + z + 1] - pre[base + a];
            if frac > 0.0 {
                s += frac
                    * ((pre[base + a] - pre[base + a - 1])
                        + (pre[base + z + 2] - pre[base + z + 1]));
            }
            s
        };
        // Row weights of the disc: each grid row dy carries the chord of half-width
        // sqrt(rs^2 - dy^2) (less half a cell at each end, which `seg` adds back in
        // part).
        let rows: Vec<(isize, f64)> = (-ri..=ri)
            .filter_map(|dy| {
                let hw2 = rs * rs - (dy as f64).powi(2);
                (hw2 > 0.0).then(|| (dy, (hw2.sqrt() - 0.5).max(0.0)))
            })
            .collect();
        let norm: f64 = rows
            .iter()
            .map(|&(_, hw)| 2.0 * hw.floor() + 1.0 + 2.0 * (hw - hw.floor()))
            .sum();
        let mut out = vec![0.0; gw * gh];
        for j in 0..gh {
            for i in 0..gw {
                let mut acc = 0.0;
                for &(dy, hw) in &rows {
                    let jj = (j as isize + dy).clamp(0, gh as isize - 1) as usize;
                    acc += seg(jj, i, hw);
                }
                out[j * gw + i] = acc / norm;
            }
        }
        out
    }

    /// One exposure of the ideal frame `mu` with `noise` (seeded), rounded and
    /// clipped to the bit depth.
    pub fn expose(&self, mu: &[f64], noise: Noise, seed: u64) -> Frame {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let full = if noise.bits == 8 { 255.0 } else { 65535.0 };
        let mut gauss = move || {
            // Box-Muller.
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random::<f64>();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let px: Vec<u16> = mu
            .iter()
            .map(|&m| {
                let sd = (noise.read_dn.powi(2) + noise.shot_dn2_per_dn * m.max(0.0)).sqrt();
                (m + sd * gauss()).round().clamp(0.0, full) as u16
            })
            .collect();
        if noise.bits == 8 {
            let b: Vec<u8> = px.iter().map(|&v| v as u8).collect();
            Frame::from_u8(&b, self.width, self.height, self.width).expect("shape")
        } else {
            Frame::from_u16(px, self.width, self.height).expect("shape")
        }
    }

    /// The parameters of this renderer's own model, and a setter.
    fn params(&self) -> Vec<f64> {
        let mut p = vec![self.cx, self.cy, self.theta];
        if self.psf_sigma > 0.0 {
            p.push(self.psf_sigma);
        }
        if self.psf_radius > 0.0 {
            p.push(self.psf_radius);
        }
        if self.pattern == PatternKind::Crosshair {
            p.extend_from_slice(&self.line_w);
            p.extend_from_slice(&self.levels[..2]);
        } else {
            p.extend_from_slice(&self.levels[..4]);
        }
        p.extend_from_slice(&[self.gradient.0, self.gradient.1, self.vignetting]);
        p
    }

    fn with_params(&self, p: &[f64]) -> Self {
        let mut s = self.clone();
        let mut it = p.iter().copied();
        let mut next = || it.next().expect("parameter count");
        s.cx = next();
        s.cy = next();
        s.theta = next();
        if self.psf_sigma > 0.0 {
            s.psf_sigma = next();
        }
        if self.psf_radius > 0.0 {
            s.psf_radius = next();
        }
        if self.pattern == PatternKind::Crosshair {
            s.line_w = [next(), next()];
            s.levels[0] = next();
            s.levels[1] = next();
        } else {
            for k in 0..4 {
                s.levels[k] = next();
            }
        }
        s.gradient = (next(), next());
        s.vignetting = next();
        s
    }
}

/// The Cramer-Rao bound of (cx, cy), px, with every parameter of the renderer's
/// model unknown, for `noise` (with 1/12 DN^2 of rounding). Left out: the pixels
/// within 6 px of a reference disc and, where arms or the checker are finite, those
/// within 8 px of their ends or beyond (where they end is not where the centre is).
pub fn crlb(s: &Synth, noise: Noise) -> [f64; 2] {
    let p = s.params();
    let n = p.len();
    let mu = s.ideal();
    let steps: Vec<f64> = p
        .iter()
        .enumerate()
        .map(|(i, &v)| match i {
            0..=2 => 1e-3,
            _ => 1e-3 * v.abs().max(1e-2),
        })
        .collect();
    let grad = |i: usize| -> Vec<f64> {
        let mut hi = p.clone();
        let mut lo = p.clone();
        hi[i] += steps[i];
        lo[i] -= steps[i];
        let (a, b) = (s.with_params(&hi).ideal(), s.with_params(&lo).ideal());
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y) / (2.0 * steps[i]))
            .collect()
    };
    // The renders on every core.
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(n);
    let mut grads: Vec<Vec<f64>> = vec![Vec::new(); n];
    std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let grad = &grad;
                sc.spawn(move || {
                    (t..n)
                        .step_by(threads)
                        .map(|i| (i, grad(i)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            for (i, g) in h.join().expect("a render thread") {
                grads[i] = g;
            }
        }
    });
    let mut f = nalgebra::DMatrix::<f64>::zeros(n, n);
    let q = 1.0 / 12.0;
    let dots = s.dots;
    let (sn, cs) = s.theta.sin_cos();
    for (i, &m) in mu.iter().enumerate() {
        let (x, y) = ((i % s.width) as f64, (i / s.width) as f64);
        let (dx, dy) = (x - s.cx, y - s.cy);
        let (u, v) = (dx * cs - dy * sn, dx * sn + dy * cs);
        if let Some((dist, r)) = dots {
            let k = dist / std::f64::consts::SQRT_2;
            let near = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
                .iter()
                .any(|(a, b)| (u - a * k).hypot(v - b * k) < r + 6.0);
            if near {
                continue;
            }
        }
        // The ends of finite arms and a finite checker's border: information about
        // where they end, which is not the target's centre.
        if let Some(len) = s.half_len {
            if u.abs().max(v.abs()) > len - 8.0 {
                continue;
            }
        }
        let var = noise.read_dn.powi(2) + noise.shot_dn2_per_dn * m.max(0.0) + q;
        for a in 0..n {
            let ga = grads[a][i];
            if ga == 0.0 {
                continue;
            }
            for b in a..n {
                f[(a, b)] += ga * grads[b][i] / var;
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            f[(a, b)] = f[(b, a)];
        }
    }
    match f.try_inverse() {
        Some(c) => [c[(0, 0)].max(0.0).sqrt(), c[(1, 1)].max(0.0).sqrt()],
        None => [f64::NAN; 2],
    }
}

/// A random scene of `pattern` in a `width x height` frame, from `seed`: centre
/// anywhere in the middle half, rotation within +-12 deg (crosshair) or +-30 deg
/// (checker), line widths 2-15 px, bright or dark lines, unequal levels, finite or
/// running off the frame, reference discs on half the crosshairs, a Gaussian, a
/// pillbox or both as the PSF (0.5-3 px), a gradient and vignetting of up to 30 %,
/// read noise 1-3 DN and shot noise on half, 8 or 16 bits.
pub fn random_scene(
    pattern: PatternKind,
    width: usize,
    height: usize,
    seed: u64,
) -> (Synth, Noise) {
    let mut r = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut u = |a: f64, b: f64| a + (b - a) * r.random::<f64>();
    let (w, h) = (width as f64, height as f64);
    let cx = u(0.25 * w, 0.75 * w);
    let cy = u(0.25 * h, 0.75 * h);
    let kind = u(0.0, 3.0);
    let (psf_sigma, psf_radius) = if kind < 1.0 {
        (u(0.5, 3.0), 0.0)
    } else if kind < 2.0 {
        // Defocus: a pillbox, with a little Gaussian (a disc's hard rim is aliased
        // on the 4 x 4 grid, which would show as a bias of the renderer's own).
        (0.3, u(0.8, 3.0))
    } else {
        (u(0.3, 1.0), u(0.6, 2.0))
    };
    let bits = if u(0.0, 1.0) < 0.5 { 8 } else { 16 };
    let scale = if bits == 8 { 1.0 } else { 256.0 };
    let finite = u(0.0, 1.0) < 0.5;
    let gradient = (u(-0.15, 0.15), u(-0.15, 0.15));
    let vignetting = u(0.0, 0.3);
    let noise = Noise {
        read_dn: u(1.0, 3.0) * scale,
        shot_dn2_per_dn: if u(0.0, 1.0) < 0.5 {
            u(0.01, 0.03) * scale
        } else {
            0.0
        },
        bits,
    };
    // What both patterns share (no draws here: the draws below keep their order).
    let common = Synth {
        pattern,
        width,
        height,
        cx,
        cy,
        theta: 0.0,
        line_w: [0.0; 2],
        half_len: None,
        dots: None,
        levels: [0.0; 5],
        psf_sigma,
        psf_radius,
        gradient,
        vignetting,
        supersample: 4,
    };
    let s = match pattern {
        PatternKind::Crosshair => {
            let dark_lines = u(0.0, 1.0) < 0.3;
            let (bg, line) = (u(8.0, 40.0), u(140.0, 220.0));
            let levels = if dark_lines { [line, bg] } else { [bg, line] };
            let lw = [u(2.0, 15.0), u(2.0, 15.0)];
            let with_dots = u(0.0, 1.0) < 0.5;
            Synth {
                theta: u(-12.0, 12.0).to_radians(),
                line_w: lw,
                half_len: finite.then(|| u(0.3, 0.45) * h),
                dots: with_dots.then(|| (u(0.18, 0.24) * h, u(1.5, 3.5))),
                levels: [levels[0] * scale, levels[1] * scale, 0.0, 0.0, 0.0],
                ..common.clone()
            }
        }
        PatternKind::Checker => {
            let (d1, d2, b1, b2) = (
                u(15.0, 70.0),
                u(15.0, 70.0),
                u(140.0, 230.0),
                u(140.0, 230.0),
            );
            let levels = if u(0.0, 1.0) < 0.5 {
                [d1, b1, b2, d2]
            } else {
                [b1, d1, d2, b2]
            };
            Synth {
                theta: u(-30.0, 30.0).to_radians(),
                half_len: finite.then(|| u(0.3, 0.45) * h),
                levels: [
                    levels[0] * scale,
                    levels[1] * scale,
                    levels[2] * scale,
                    levels[3] * scale,
                    u(5.0, 15.0) * scale,
                ],
                ..common
            }
        }
    };
    (s, noise)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_is_an_area() {
        // Unrotated: a linear ramp over the cell.
        assert!((coverage(0.0, 1.0, 1.0, 0.0) - 0.5).abs() < 1e-12);
        assert!((coverage(0.25, 1.0, 1.0, 0.0) - 0.75).abs() < 1e-12);
        // At 45 deg the cell's corner is cut as a triangle.
        let (a, b) = (0.5f64.sqrt(), 0.5f64.sqrt());
        let d = -0.5 * (a + b) + 0.1;
        assert!((coverage(d, 1.0, a, b) - 0.5 * 0.1 * 0.1 * 2.0).abs() < 1e-12);
        assert!((coverage(0.0, 1.0, a, b) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn pillbox_keeps_the_mean_and_blurs_an_edge_symmetrically() {
        let s = Synth {
            pattern: PatternKind::Checker,
            width: 40,
            height: 40,
            cx: 19.5,
            cy: 19.5,
            theta: 0.0,
            line_w: [0.0; 2],
            half_len: None,
            dots: None,
            levels: [100.0, 0.0, 0.0, 100.0, 0.0],
            psf_sigma: 0.0,
            psf_radius: 2.0,
            gradient: (0.0, 0.0),
            vignetting: 0.0,
            supersample: 4,
        };
        let mu = s.ideal();
        // Antisymmetric about the corner: mu(x, y) + mu(39 - x, y) = 100.
        for y in [5, 12, 30] {
            for x in [15, 18, 19, 22] {
                let v = mu[y * 40 + x] + mu[y * 40 + 39 - x];
                assert!((v - 100.0).abs() < 1e-9, "{x} {y}: {v}");
            }
        }
        assert!(mu[5 * 40 + 18] > 50.0 && mu[5 * 40 + 18] < 100.0);
    }
}
