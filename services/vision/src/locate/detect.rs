//! Detection: where in a frame is a crosshair or a checker, knowing nothing of the
//! display that shows it.
//!
//! 1. The frame is binned to about 160 px across; Sobel gradients there.
//! 2. The two line (or edge) families of the target are perpendicular, so the
//!    gradient orientations folded modulo 90 deg pile up at one angle: the peak of
//!    that histogram is the target's rotation, any rotation.
//! 3. The crosshair's lines are the strongest peaks of the gradient energy projected
//!    across each family; the checker's corner is the strongest X-junction (a ChESS
//!    saddle response on the ring around each binned pixel).
//! 4. At full resolution, profiles across each line (or edge) every few pixels along
//!    it give points on it, its width and how far it runs; a robust straight-line fit
//!    through them gives each line to a few hundredths of a pixel, and their
//!    intersection starts the model fit ([`super::generic`]).
//!
//! Whatever the grey levels, polarity, illumination gradient or blur: only the
//! geometry is assumed.

use super::frame::{Frame, MAX_PIXELS, MIN_SIDE};
use pixelstage_interfaces::launch::PatternKind;

/// Why there is no detection.
#[derive(Debug, Clone, PartialEq)]
pub enum Miss {
    /// No target in the frame (the reason says what was looked for).
    NotFound(String),
    /// A target-like structure too faint to locate.
    LowContrast(String),
    /// Two or more targets of similar strength.
    Ambiguous(String),
}

impl Miss {
    /// The reason, in words.
    pub fn reason(&self) -> &str {
        match self {
            Self::NotFound(r) | Self::LowContrast(r) | Self::Ambiguous(r) => r,
        }
    }
}

/// One line of a crosshair, or one edge of a checker, at full resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineEst {
    /// A point on it, px.
    pub p: (f64, f64),
    /// Unit direction along it.
    pub d: (f64, f64),
    /// Width, px (crosshair lines; 0 for an edge).
    pub width: f64,
    /// Where it runs, px along `d` from `p`: (from, to).
    pub extent: (f64, f64),
    /// Stations that saw it.
    pub stations: usize,
}

/// A detected target.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// What it is.
    pub pattern: PatternKind,
    /// Centre, px (the lines' intersection, or the checker's corner).
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// Rotation, rad, in (-pi/4, pi/4]: positive when the nominally horizontal line's
    /// right end goes up.
    pub theta: f64,
    /// The nominally horizontal line (or edge), then the vertical one.
    pub lines: [LineEst; 2],
    /// Pixel noise, DN (robust, from pixel differences).
    pub noise_dn: f64,
    /// Median step across the lines or edges, DN (signed: a bright line is > 0).
    pub contrast_dn: f64,
    /// Background level next to the lines (crosshair), DN.
    pub background_dn: f64,
}

/// Pixel noise from the differences of horizontal neighbours (a robust 1.4826 MAD,
/// over at most about 16 000 pairs), DN.
pub fn noise_dn(f: &Frame) -> f64 {
    let mut pairs = NoisePairs::new(f);
    for y in 0..f.height {
        pairs.row(y, f.row(y));
    }
    pairs.noise()
}

/// The neighbour differences [`noise_dn`] takes, gathered row by row: those at every
/// `step`-th pixel in row-major order.
struct NoisePairs {
    width: usize,
    step: usize,
    d: Vec<u16>,
}

impl NoisePairs {
    fn new(f: &Frame) -> Self {
        Self {
            width: f.width,
            step: ((f.width * f.height) / 16_384).max(1),
            d: Vec::with_capacity(17_000),
        }
    }

    /// Row `y`'s differences.
    fn row(&mut self, y: usize, row: &[u16]) {
        let first = (self.step - (y * self.width) % self.step) % self.step;
        let mut x = first;
        while x + 1 < self.width {
            self.d.push(row[x + 1].abs_diff(row[x]));
            x += self.step;
        }
    }

    fn noise(&self) -> f64 {
        if self.d.is_empty() {
            return 0.0;
        }
        let m = nth_u16(&self.d, self.d.len() / 2);
        1.4826 * m as f64 / std::f64::consts::SQRT_2
    }
}

/// The `k`-th smallest of `v` (`k < v.len()`): counted by high byte, then by low
/// byte within the high byte that holds it (two passes, no sorting).
fn nth_u16(v: &[u16], k: usize) -> u16 {
    let mut hi = [0usize; 256];
    for &x in v {
        hi[(x >> 8) as usize] += 1;
    }
    let (h, below) = bucket_of(&hi, k);
    let mut lo = [0usize; 256];
    for &x in v {
        if (x >> 8) as usize == h {
            lo[(x & 0xff) as usize] += 1;
        }
    }
    let (l, _) = bucket_of(&lo, k - below);
    ((h << 8) | l) as u16
}

/// The bin of `counts` that holds rank `k`, and how many lie in the bins before it.
fn bucket_of(counts: &[usize], k: usize) -> (usize, usize) {
    let mut below = 0;
    for (i, &c) in counts.iter().enumerate() {
        if k < below + c {
            return (i, below);
        }
        below += c;
    }
    (counts.len() - 1, below)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// The binned frame with its gradients.
struct Binned {
    k: usize,
    w: usize,
    h: usize,
    v: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    mag: Vec<f32>,
}

impl Binned {
    /// The binned frame, and the pixel noise ([`noise_dn`]) from the same pass.
    fn new(f: &Frame) -> (Self, f64) {
        let k = (f.width.max(f.height) / 160).max(1);
        let mut pairs = NoisePairs::new(f);
        let (v, w, h) = f.binned_visiting(k, |y, row| pairs.row(y, row));
        let (mut gx, mut gy, mut mag) = (vec![0f32; w * h], vec![0f32; w * h], vec![0f32; w * h]);
        if w >= 3 {
            for y in 1..h.saturating_sub(1) {
                // Rows above, at and below, and the outputs, as slices of one length
                // (so the loop has no bounds checks and vectorises).
                let (r0, r1, r2) = (
                    &v[(y - 1) * w..y * w],
                    &v[y * w..(y + 1) * w],
                    &v[(y + 1) * w..(y + 2) * w],
                );
                let row = y * w + 1..(y + 1) * w - 1;
                let (ox, oy, om) = (&mut gx[row.clone()], &mut gy[row.clone()], &mut mag[row]);
                for i in 0..w - 2 {
                    let sx = r0[i + 2] + 2.0 * r1[i + 2] + r2[i + 2] - r0[i] - 2.0 * r1[i] - r2[i];
                    let sy =
                        r2[i] + 2.0 * r2[i + 1] + r2[i + 2] - r0[i] - 2.0 * r0[i + 1] - r0[i + 2];
                    ox[i] = sx;
                    oy[i] = sy;
                    om[i] = (sx * sx + sy * sy).sqrt();
                }
            }
        }
        (
            Self {
                k,
                w,
                h,
                v,
                gx,
                gy,
                mag,
            },
            pairs.noise(),
        )
    }

    /// Full-resolution coordinate of binned coordinate `b`.
    fn full(&self, b: f64) -> f64 {
        b * self.k as f64 + 0.5 * (self.k as f64 - 1.0)
    }

    /// Gradients above the noise: max(4 x median, 3 % of the 99.9th percentile), the
    /// median over every pixel (on a noise-free frame, 0).
    fn threshold(&self) -> f32 {
        // The magnitudes are >= 0: their bits order as they do.
        let mut m: Vec<u32> = self.mag.iter().map(|v| v.to_bits()).collect();
        if m.iter().all(|&v| v == 0) {
            return f32::INFINITY;
        }
        let mid = m.len() / 2;
        let med = f32::from_bits(*m.select_nth_unstable(mid).1);
        let hi_i = ((m.len() as f64 * 0.999) as usize).min(m.len() - 1);
        // The upper part of the first selection holds every value above the median.
        let hi = match hi_i > mid {
            true => f32::from_bits(*m[mid + 1..].select_nth_unstable(hi_i - mid - 1).1),
            false => med,
        };
        (4.0 * med).max(0.03 * hi).max(1e-6)
    }
}

/// Circular smoothing of a histogram by a triangle of half-width `r` bins.
fn smooth_circular(h: &[f64], r: usize) -> Vec<f64> {
    let n = h.len();
    (0..n)
        .map(|i| {
            (0..=2 * r)
                .map(|j| {
                    let w = (r + 1) as f64 - (j as f64 - r as f64).abs();
                    w * h[(i + n + j - r) % n]
                })
                .sum()
        })
        .collect()
}

/// Peak of a histogram and its parabolic sub-bin position.
fn peak(h: &[f64], circular: bool) -> (usize, f64) {
    let n = h.len();
    let i = (0..n).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap_or(0);
    let (l, r) = if circular {
        (h[(i + n - 1) % n], h[(i + 1) % n])
    } else if i == 0 || i + 1 == n {
        return (i, i as f64);
    } else {
        (h[i - 1], h[i + 1])
    };
    let den = l - 2.0 * h[i] + r;
    let off = if den < 0.0 { 0.5 * (l - r) / den } else { 0.0 };
    (i, i as f64 + off.clamp(-0.5, 0.5))
}

/// The angle (rad, modulo pi/2) of the strongest pair of perpendicular gradient
/// families, its share of the strong-gradient energy, and the second peak's height
/// relative to it.
fn dominant_orientation(b: &Binned, thr: f32) -> Option<(f64, f64, f64, usize)> {
    const BINS: usize = 180;
    let mut hist = vec![0.0f64; BINS];
    let mut count = 0usize;
    let quarter = std::f64::consts::FRAC_PI_2;
    for i in 0..b.mag.len() {
        let m = b.mag[i];
        if m < thr {
            continue;
        }
        count += 1;
        let a = (b.gy[i] as f64).atan2(b.gx[i] as f64).rem_euclid(quarter);
        let bin = ((a / quarter * BINS as f64) as usize).min(BINS - 1);
        hist[bin] += m as f64;
    }
    if count == 0 {
        return None;
    }
    let s = smooth_circular(&hist, 3);
    let (i, pos) = peak(&s, true);
    let total: f64 = hist.iter().sum();
    // Energy within +-3 deg of the peak, and the strongest peak 10 deg or more away.
    let near = |j: usize| {
        let d = (j as isize - i as isize).rem_euclid(BINS as isize);
        d.min(BINS as isize - d)
    };
    let share = (0..BINS)
        .filter(|&j| near(j) <= 6)
        .map(|j| hist[j])
        .sum::<f64>()
        / total;
    let second = (0..BINS)
        .filter(|&j| near(j) >= 20)
        .map(|j| s[j])
        .fold(0.0, f64::max);
    Some((
        pos / BINS as f64 * quarter,
        share,
        second / s[i].max(1e-300),
        count,
    ))
}

/// Gradient energy of the pixels whose gradient is within 4 deg of normal `alpha`
/// (either sign), projected on that normal: (profile in half-binned-px bins, the
/// offset of bin 0, binned px).
fn projection(b: &Binned, thr: f32, alpha: f64) -> (Vec<f64>, f64) {
    let (c, s) = (alpha.cos(), alpha.sin());
    let diag = ((b.w * b.w + b.h * b.h) as f64).sqrt();
    let n = (4.0 * diag) as usize + 4;
    let off = -diag - 1.0;
    let mut prof = vec![0.0; n];
    let tol = 4f64.to_radians().cos();
    for y in 0..b.h {
        for x in 0..b.w {
            let i = y * b.w + x;
            let m = b.mag[i];
            if m < thr {
                continue;
            }
            let dot = (b.gx[i] as f64 * c + b.gy[i] as f64 * s) / m as f64;
            if dot.abs() < tol {
                continue;
            }
            let rho = x as f64 * c + y as f64 * s;
            let bin = ((rho - off) * 2.0) as usize;
            if bin < n {
                prof[bin] += m as f64;
            }
        }
    }
    (prof, off)
}

/// The strongest and second strongest features of a projection after smoothing
/// with a box of `width` bins: (position in binned px, strength, second's strength).
fn strongest(prof: &[f64], off: f64, width: usize) -> (f64, f64, f64) {
    let n = prof.len();
    let half = width / 2;
    let sm: Vec<f64> = (0..n)
        .map(|i| {
            prof[i.saturating_sub(half)..(i + half + 1).min(n)]
                .iter()
                .sum()
        })
        .collect();
    let (i, pos) = peak(&sm, false);
    let second = (0..n)
        .filter(|&j| j.abs_diff(i) > 2 * width + 2)
        .map(|j| sm[j])
        .fold(0.0, f64::max);
    (pos / 2.0 + off + 0.25, sm[i], second)
}

/// The X-junction of a checker: the ChESS response (sum response minus difference
/// response minus mean response) on a ring of 16 points, its best and second best
/// (8 binned px or more away) positions.
fn chess(b: &Binned) -> Option<((usize, usize), f64, f64)> {
    let r = 4.0f64;
    let ring: Vec<(isize, isize)> = (0..16)
        .map(|i| {
            let a = i as f64 * std::f64::consts::PI / 8.0;
            (
                (r * a.cos()).round() as isize,
                (r * a.sin()).round() as isize,
            )
        })
        .collect();
    let ri = r as usize + 1;
    if b.w <= 2 * ri || b.h <= 2 * ri {
        return None;
    }
    let mut resp = vec![f64::MIN; b.w * b.h];
    // Row by row, each ring point (and the centre cross) a slice of the row it lies
    // on, all of one length: a loop without bounds checks, vectorised.
    let n = b.w - 2 * ri;
    let at = |y: usize, dx: isize, dy: isize| {
        let start = ((y as isize + dy) * b.w as isize + ri as isize + dx) as usize;
        &b.v[start..start + n]
    };
    for y in ri..b.h - ri {
        let sl: [&[f32]; 16] = std::array::from_fn(|k| at(y, ring[k].0, ring[k].1));
        let cross = [
            at(y, 0, 0),
            at(y, 1, 0),
            at(y, -1, 0),
            at(y, 0, 1),
            at(y, 0, -1),
        ];
        let out = &mut resp[y * b.w + ri..y * b.w + ri + n];
        for (i, o) in out.iter_mut().enumerate() {
            let s: [f64; 16] = std::array::from_fn(|k| sl[k][i] as f64);
            let mut sr = 0.0;
            for m in 0..4 {
                sr += (s[m] + s[m + 8] - s[m + 4] - s[m + 12]).abs();
            }
            let mut dr = 0.0;
            for m in 0..8 {
                dr += (s[m] - s[m + 8]).abs();
            }
            let mut ring_sum = 0.0;
            for v in s {
                ring_sum += v;
            }
            let ring_mean = ring_sum / 16.0;
            let local = (cross[0][i] as f64
                + cross[1][i] as f64
                + cross[2][i] as f64
                + cross[3][i] as f64
                + cross[4][i] as f64)
                / 5.0;
            *o = sr - dr - 16.0 * (ring_mean - local).abs();
        }
    }
    let best = (0..resp.len()).max_by(|&a, &c| resp[a].total_cmp(&resp[c]))?;
    let (bx, by) = (best % b.w, best / b.w);
    let mut second = 0.0f64;
    for (y, row) in resp.chunks_exact(b.w).enumerate() {
        for (x, &v) in row.iter().enumerate() {
            if x.abs_diff(bx).max(y.abs_diff(by)) >= 8 {
                second = second.max(v);
            }
        }
    }
    Some(((bx, by), resp[best], second))
}

/// Points along a line (or edge) at full resolution: the line of unit direction `d`
/// through `c`, looked for within `reach` px across it at `per_diag` stations
/// along the frame's diagonal (at least 2 px apart), skipping `|tau| < skip`.
/// Returns the refined line.
#[allow(clippy::too_many_arguments)]
fn trace(
    f: &Frame,
    pattern: PatternKind,
    c: (f64, f64),
    d: (f64, f64),
    reach: f64,
    skip: f64,
    noise: f64,
    polarity: f64,
    per_diag: f64,
) -> Option<(LineEst, f64, f64)> {
    let n = (-d.1, d.0);
    let diag = ((f.width * f.width + f.height * f.height) as f64).sqrt();
    let step = (diag / per_diag).max(2.0);
    let ns = (diag / step) as isize + 1;
    let m = (2.0 * reach) as usize + 1;
    // The stations and their profiles, sampled in the order the frame is stored:
    // across a line that runs along the rows, one offset of every station at a
    // time (the samples of one pass lie along a row), else station by station.
    let stations: Vec<(f64, (f64, f64))> = (-ns..=ns)
        .map(|si| si as f64 * step)
        .filter(|tau| tau.abs() >= skip)
        .map(|tau| (tau, (c.0 + tau * d.0, c.1 + tau * d.1)))
        .collect();
    let mut grid = vec![0.0; stations.len() * m];
    let mut inside = vec![true; stations.len()];
    let at = |q: (f64, f64), j: usize| {
        let r = j as f64 - reach;
        f.bilinear(q.0 + r * n.0, q.1 + r * n.1)
    };
    if n.1.abs() > n.0.abs() {
        for j in 0..m {
            for (s, &(_, q)) in stations.iter().enumerate() {
                if inside[s] {
                    match at(q, j) {
                        Some(p) => grid[s * m + j] = p,
                        None => inside[s] = false,
                    }
                }
            }
        }
    } else {
        for (s, &(_, q)) in stations.iter().enumerate() {
            for j in 0..m {
                match at(q, j) {
                    Some(p) => grid[s * m + j] = p,
                    None => {
                        inside[s] = false;
                        break;
                    }
                }
            }
        }
    }
    let mut buf = Vec::with_capacity(m);
    // (tau, offset across, width, amplitude, level beside)
    let mut pts: Vec<(f64, f64, f64, f64, f64)> = Vec::new();
    let mut inside_taus: Vec<f64> = Vec::new();
    for (s, &(tau, _)) in stations.iter().enumerate() {
        if !inside[s] {
            continue;
        }
        let prof = &grid[s * m..(s + 1) * m];
        inside_taus.push(tau);
        let found = match pattern {
            PatternKind::Crosshair => line_across(prof, polarity, &mut buf),
            PatternKind::Checker => edge_across(prof, reach, &mut buf),
        };
        if let Some((off, width, amp, level)) = found {
            if amp.abs() > 4.0 * noise {
                pts.push((tau, off - reach, width, amp, level));
            }
        }
    }
    if pts.len() < 4 {
        return None;
    }
    // Keep the stations as strong as the line: a quarter of the median amplitude.
    let mut amps: Vec<f64> = pts.iter().map(|p| p.3.abs()).collect();
    let amp_med = median(&mut amps);
    pts.retain(|p| p.3.abs() > 0.25 * amp_med);
    // Robust straight line r = r0 + b tau, twice.
    let mut keep: Vec<bool> = vec![true; pts.len()];
    let (mut r0, mut b) = (0.0, 0.0);
    for pass in 0..3 {
        let sel: Vec<&(f64, f64, f64, f64, f64)> = pts
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| p)
            .collect();
        if sel.len() < 4 {
            return None;
        }
        let nn = sel.len() as f64;
        let (st, sr) = (
            sel.iter().map(|p| p.0).sum::<f64>() / nn,
            sel.iter().map(|p| p.1).sum::<f64>() / nn,
        );
        let stt: f64 = sel.iter().map(|p| (p.0 - st).powi(2)).sum();
        let str_: f64 = sel.iter().map(|p| (p.0 - st) * (p.1 - sr)).sum();
        b = if stt > 0.0 { str_ / stt } else { 0.0 };
        r0 = sr - b * st;
        if pass == 2 {
            break;
        }
        let mut res: Vec<f64> = pts.iter().map(|p| (p.1 - r0 - b * p.0).abs()).collect();
        let mut sel_res: Vec<f64> = res
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| k)
            .map(|(r, _)| *r)
            .collect();
        let mad = median(&mut sel_res).max(0.05);
        for (k, r) in keep.iter_mut().zip(res.iter_mut()) {
            *k = *r < 4.0 * 1.4826 * mad;
        }
    }
    let used: Vec<&(f64, f64, f64, f64, f64)> = pts
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(p, _)| p)
        .collect();
    let mut widths: Vec<f64> = used.iter().map(|p| p.2).collect();
    let mut amps: Vec<f64> = used
        .iter()
        .map(|p| match pattern {
            PatternKind::Crosshair => p.3,
            // The checker's edges change sign at the corner.
            PatternKind::Checker => p.3.abs(),
        })
        .collect();
    let mut levels: Vec<f64> = used.iter().map(|p| p.4).collect();
    // How far it runs: out from the centre on each side, up to the first two
    // stations in a row that do not see it at half its median strength (past a
    // finite arm's end, or a finite checker's border); a side seen up to its last
    // station inside the frame runs off the frame.
    let amp_mid = median(&mut amps.iter().map(|a| a.abs()).collect::<Vec<_>>());
    let good = |tau: f64| {
        used.iter()
            .any(|p| (p.0 - tau).abs() < 0.25 * step && p.3.abs() >= 0.5 * amp_mid)
    };
    let reach_side = |sign: f64| -> f64 {
        let mut side: Vec<f64> = inside_taus
            .iter()
            .copied()
            .filter(|t| t * sign > 0.0)
            .collect();
        side.sort_by(|a, b| (a * sign).total_cmp(&(b * sign)));
        let (mut last, mut misses) = (sign * skip, 0);
        for &t in &side {
            if good(t) {
                last = t;
                misses = 0;
            } else {
                misses += 1;
                if misses >= 2 {
                    return last;
                }
            }
        }
        if misses == 0 && !side.is_empty() {
            sign * diag
        } else {
            last
        }
    };
    let ext_lo = reach_side(-1.0);
    let ext_hi = reach_side(1.0);
    // The refined line: through c + r0 n, direction d + b n.
    let norm = (1.0 + b * b).sqrt();
    let dn = ((d.0 + b * n.0) / norm, (d.1 + b * n.1) / norm);
    let p = (c.0 + r0 * n.0, c.1 + r0 * n.1);
    Some((
        LineEst {
            p,
            d: dn,
            width: median(&mut widths),
            extent: (ext_lo, ext_hi),
            stations: used.len(),
        },
        median(&mut amps),
        median(&mut levels),
    ))
}

/// A line across a profile: (centre, FWHM, amplitude signed by `polarity`, level
/// beside), the centre from the half-maximum crossings around the extreme.
/// `buf` is scratch space.
fn line_across(prof: &[f64], polarity: f64, buf: &mut Vec<f64>) -> Option<(f64, f64, f64, f64)> {
    buf.clear();
    buf.extend_from_slice(prof);
    let bg = median(buf);
    buf.clear();
    buf.extend(prof.iter().map(|v| polarity * (v - bg)));
    let g = &buf[..];
    let (i, &top) = g.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    if top <= 0.0 {
        return None;
    }
    let half = 0.5 * top;
    let mut lo = i;
    while lo > 0 && g[lo - 1] > half {
        lo -= 1;
    }
    let mut hi = i;
    while hi + 1 < g.len() && g[hi + 1] > half {
        hi += 1;
    }
    if lo == 0 || hi + 1 == g.len() {
        return None;
    }
    let xl = lo as f64 - (g[lo] - half) / (g[lo] - g[lo - 1]);
    let xr = hi as f64 + (g[hi] - half) / (g[hi] - g[hi + 1]);
    Some((0.5 * (xl + xr), xr - xl, polarity * top, bg))
}

/// An edge across a profile: (position, 0, step right minus left, mean level), the
/// mid-level crossing nearest the middle.
/// `buf` is scratch space.
fn edge_across(prof: &[f64], reach: f64, buf: &mut Vec<f64>) -> Option<(f64, f64, f64, f64)> {
    let m = prof.len();
    let q = m / 4;
    buf.clear();
    buf.extend_from_slice(&prof[..q]);
    let l = median(buf);
    buf.clear();
    buf.extend_from_slice(&prof[m - q..]);
    let r = median(buf);
    let mid = 0.5 * (l + r);
    let sgn = (r - l).signum();
    let mut best: Option<f64> = None;
    for j in 0..m - 1 {
        let (a, b) = (sgn * (prof[j] - mid), sgn * (prof[j + 1] - mid));
        if a <= 0.0 && b > 0.0 {
            let x = j as f64 + a / (a - b);
            if best.is_none_or(|bx| (x - reach).abs() < (bx - reach).abs()) {
                best = Some(x);
            }
        }
    }
    best.map(|x| (x, 0.0, r - l, mid))
}

/// Intersection of two lines.
fn intersect(a: &LineEst, b: &LineEst) -> Option<(f64, f64)> {
    let det = a.d.0 * (-b.d.1) - a.d.1 * (-b.d.0);
    if det.abs() < 1e-6 {
        return None;
    }
    let (rx, ry) = (b.p.0 - a.p.0, b.p.1 - a.p.1);
    let t = (rx * (-b.d.1) - ry * (-b.d.0)) / det;
    Some((a.p.0 + t * a.d.0, a.p.1 + t * a.d.1))
}

/// Re-express a line's extent from a new origin.
fn reanchor(l: &mut LineEst, c: (f64, f64)) {
    let t = (c.0 - l.p.0) * l.d.0 + (c.1 - l.p.1) * l.d.1;
    l.p = (l.p.0 + t * l.d.0, l.p.1 + t * l.d.1);
    l.extent = (l.extent.0 - t, l.extent.1 - t);
}

/// Find a target of kind `pattern` in `f`.
pub fn detect(f: &Frame, pattern: PatternKind) -> Result<Detection, Miss> {
    if f.width < MIN_SIDE || f.height < MIN_SIDE {
        return Err(Miss::NotFound(format!(
            "the frame is {} x {} px: a target needs at least {MIN_SIDE} x {MIN_SIDE}",
            f.width, f.height
        )));
    }
    if f.width * f.height > MAX_PIXELS {
        return Err(Miss::NotFound(format!(
            "the frame is {} x {} px, more than the {MAX_PIXELS} px the locator takes",
            f.width, f.height
        )));
    }
    let (b, noise) = Binned::new(f);
    let noise = noise.max(0.3);
    let thr = b.threshold();
    let Some((angle, share, second, count)) = dominant_orientation(&b, thr) else {
        return Err(Miss::NotFound(
            "the frame is uniform: no edge anywhere".into(),
        ));
    };
    let min_count = (b.w.min(b.h) / 2).max(8);
    // Noise alone puts about 7 % of its gradient within 3 deg of its strongest
    // direction; 15-25 % is a target too faint to trace.
    if count >= min_count && (0.15..0.25).contains(&share) {
        return Err(Miss::LowContrast(format!(
            "a faint pair of perpendicular lines or edges ({:.0} % of the gradient within              3 deg of one direction): its contrast is too low against the noise",
            100.0 * share
        )));
    }
    if count < min_count || share < 0.25 {
        return Err(Miss::NotFound(format!(
            "no pair of perpendicular lines or edges: {count} edge pixels in the \
             {}x binned frame, {:.0} % of their gradient within 3 deg of one direction",
            b.k,
            100.0 * share
        )));
    }
    if second > 0.6 {
        return Err(Miss::Ambiguous(format!(
            "two targets at different rotations: a second orientation {:.0} % as strong",
            100.0 * second
        )));
    }
    // Normals: alpha (gradient of the vertical family is along x when theta = 0).
    let normals = [angle, angle + std::f64::consts::FRAC_PI_2];
    let kf = b.k as f64;
    let (cx, cy);
    let mut polarity = 1.0;
    match pattern {
        PatternKind::Crosshair => {
            let width = ((17.0 / kf) * 2.0) as usize + 3;
            let mut rho = [0.0; 2];
            for (j, &a) in normals.iter().enumerate() {
                let (prof, off) = projection(&b, thr, a);
                let (pos, strength, second) = strongest(&prof, off, width);
                if strength <= 0.0 {
                    return Err(Miss::NotFound(
                        "no line of the crosshair's second direction".into(),
                    ));
                }
                if second > 0.7 * strength {
                    return Err(Miss::Ambiguous(format!(
                        "two parallel lines of similar strength ({:.0} %): two targets?",
                        100.0 * second / strength
                    )));
                }
                rho[j] = pos;
            }
            // x cos a0 + y sin a0 = rho0, x cos a1 + y sin a1 = rho1.
            let (c0, s0, c1, s1) = (
                normals[0].cos(),
                normals[0].sin(),
                normals[1].cos(),
                normals[1].sin(),
            );
            let det = c0 * s1 - s0 * c1;
            let bx = (rho[0] * s1 - s0 * rho[1]) / det;
            let by = (c0 * rho[1] - rho[0] * c1) / det;
            (cx, cy) = (b.full(bx), b.full(by));
            // Polarity: the centre brighter or darker than the frame's median.
            let mut all: Vec<f64> = b.v.iter().step_by(3).map(|&v| v as f64).collect();
            let med = median(&mut all);
            let centre = f
                .bilinear(
                    cx.clamp(0.0, f.width as f64 - 2.0),
                    cy.clamp(0.0, f.height as f64 - 2.0),
                )
                .unwrap_or(med);
            polarity = if centre >= med { 1.0 } else { -1.0 };
        }
        PatternKind::Checker => {
            let Some(((bx, by), best, second)) = chess(&b) else {
                return Err(Miss::NotFound(
                    "the frame is too small for a checker".into(),
                ));
            };
            if best <= 0.0 {
                return Err(Miss::NotFound(
                    "no X-junction: edges, but no corner where four areas meet".into(),
                ));
            }
            if second > 0.7 * best {
                return Err(Miss::Ambiguous(format!(
                    "two checker corners of similar strength ({:.0} %)",
                    100.0 * second / best
                )));
            }
            (cx, cy) = (b.full(bx as f64), b.full(by as f64));
        }
    }
    // Refine each family at full resolution; twice, the second time from the
    // refined centre.
    let reach = 2.0 * kf + 22.0;
    let mut c = (cx, cy);
    let mut lines = [None, None];
    let mut stats = [(0.0, 0.0); 2];
    for round in 0..2 {
        for (j, &a) in normals.iter().enumerate() {
            // The family with normal a runs along (-sin a, cos a).
            let d = match &lines[j] {
                Some(l) if round > 0 => {
                    let l: &LineEst = l;
                    l.d
                }
                _ => (-a.sin(), a.cos()),
            };
            let other_w = match &lines[1 - j] {
                Some(l) => l.width,
                None => 16.0,
            };
            let skip = match pattern {
                PatternKind::Crosshair => 0.5 * other_w + 8.0 + kf,
                PatternKind::Checker => 6.0 + kf,
            };
            // The first round finds the line, at half the stations; the second
            // measures it (and how far it runs) at every station.
            let (r, per_diag) = if round == 0 {
                (reach, 50.0)
            } else {
                (22.0, 100.0)
            };
            match trace(f, pattern, c, d, r, skip, noise, polarity, per_diag) {
                Some((l, amp, level)) => {
                    lines[j] = Some(l);
                    stats[j] = (amp, level);
                }
                None if round == 0 => {
                    return Err(Miss::NotFound(format!(
                        "a {} direction at {:.1} deg, but too few points on its {} line",
                        match pattern {
                            PatternKind::Crosshair => "line",
                            PatternKind::Checker => "edge",
                        },
                        a.to_degrees(),
                        if j == 0 { "first" } else { "second" }
                    )))
                }
                None => {}
            }
        }
        let (Some(l0), Some(l1)) = (&lines[0], &lines[1]) else {
            unreachable!("both lines are set after the first round")
        };
        if let Some(p) = intersect(l0, l1) {
            c = p;
        }
    }
    let (Some(mut l0), Some(mut l1)) = (lines[0], lines[1]) else {
        unreachable!("both lines are set after the first round")
    };
    reanchor(&mut l0, c);
    reanchor(&mut l1, c);
    // Orient: "horizontal" is the one closer to the x axis, pointing right; the
    // vertical one points down.
    let (mut h, mut v) = if l0.d.0.abs() >= l1.d.0.abs() {
        (l0, l1)
    } else {
        (l1, l0)
    };
    let flip = |l: &mut LineEst| {
        l.d = (-l.d.0, -l.d.1);
        l.extent = (-l.extent.1, -l.extent.0);
    };
    if h.d.0 < 0.0 {
        flip(&mut h);
    }
    if v.d.1 < 0.0 {
        flip(&mut v);
    }
    let th = -h.d.1.atan2(h.d.0);
    let tv = v.d.0.atan2(v.d.1);
    let theta = 0.5 * (th + tv);
    let contrast = 0.5 * (stats[0].0 + stats[1].0);
    let background = 0.5 * (stats[0].1 + stats[1].1);
    if contrast.abs() < 3.0 * noise {
        return Err(Miss::LowContrast(format!(
            "the target's contrast is {:.1} DN against {noise:.1} DN of noise (3x needed)",
            contrast.abs()
        )));
    }
    if !(c.0 >= 0.0 && c.1 >= 0.0 && c.0 <= f.width as f64 - 1.0 && c.1 <= f.height as f64 - 1.0) {
        return Err(Miss::NotFound(format!(
            "the lines meet at ({:.1}, {:.1}), outside the frame",
            c.0, c.1
        )));
    }
    Ok(Detection {
        pattern,
        x: c.0,
        y: c.1,
        theta,
        lines: [h, v],
        noise_dn: noise,
        contrast_dn: contrast,
        background_dn: background,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pseudo-random sequence (a 64-bit LCG's high bits).
    fn lcg(seed: u64, n: usize, modulus: u64) -> Vec<u64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (x >> 33) % modulus
            })
            .collect()
    }

    #[test]
    fn the_counted_selection_is_the_sorted_value() {
        for (seed, n, modulus) in [(1, 1, 10), (2, 17, 3), (3, 1000, 65536), (4, 4097, 300)] {
            let v: Vec<u16> = lcg(seed, n, modulus).iter().map(|&x| x as u16).collect();
            let mut sorted = v.clone();
            sorted.sort();
            for k in [0, n / 3, n / 2, n - 1] {
                assert_eq!(nth_u16(&v, k), sorted[k], "seed {seed} k {k}");
            }
        }
    }

    #[test]
    fn the_noise_from_the_binning_pass_is_the_noise_of_the_frame() {
        for (w, h) in [(640, 480), (37, 29), (24, 5000)] {
            let px: Vec<u16> = lcg(w as u64, w * h, 4096)
                .iter()
                .map(|&x| 1000 + x as u16)
                .collect();
            let f = Frame::from_u16(px, w, h).unwrap();
            // The reference: every step-th pixel in row-major order, sorted.
            let step = ((w * h) / 16_384).max(1);
            let mut d: Vec<f64> = (0..w * h)
                .step_by(step)
                .filter(|i| i % w + 1 < w)
                .map(|i| (f.at(i % w + 1, i / w) - f.at(i % w, i / w)).abs())
                .collect();
            d.sort_by(f64::total_cmp);
            let reference = 1.4826 * d[d.len() / 2] / std::f64::consts::SQRT_2;
            assert_eq!(noise_dn(&f), reference, "{w} x {h}");
            assert_eq!(Binned::new(&f).1, reference, "{w} x {h}");
        }
    }
}
