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
    let step = ((f.width * f.height) / 16_384).max(1);
    let mut d: Vec<f32> = Vec::with_capacity(17_000);
    let mut i = 0;
    while i < f.width * f.height {
        let (x, y) = (i % f.width, i / f.width);
        if x + 1 < f.width {
            d.push((f.at(x + 1, y) - f.at(x, y)).abs() as f32);
        }
        i += step;
    }
    if d.is_empty() {
        return 0.0;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * *m as f64 / std::f64::consts::SQRT_2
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
    fn new(f: &Frame) -> Self {
        let k = (f.width.max(f.height) / 160).max(1);
        let (v, w, h) = f.binned(k);
        let (mut gx, mut gy, mut mag) = (vec![0f32; w * h], vec![0f32; w * h], vec![0f32; w * h]);
        for y in 1..h.saturating_sub(1) {
            for x in 1..w - 1 {
                let p = |dx: isize, dy: isize| {
                    v[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
                };
                let sx = p(1, -1) + 2.0 * p(1, 0) + p(1, 1) - p(-1, -1) - 2.0 * p(-1, 0) - p(-1, 1);
                let sy = p(-1, 1) + 2.0 * p(0, 1) + p(1, 1) - p(-1, -1) - 2.0 * p(0, -1) - p(1, -1);
                let i = y * w + x;
                gx[i] = sx;
                gy[i] = sy;
                mag[i] = sx.hypot(sy);
            }
        }
        Self {
            k,
            w,
            h,
            v,
            gx,
            gy,
            mag,
        }
    }

    /// Full-resolution coordinate of binned coordinate `b`.
    fn full(&self, b: f64) -> f64 {
        b * self.k as f64 + 0.5 * (self.k as f64 - 1.0)
    }

    /// Gradients above the noise: max(4 x median, 3 % of the 99.9th percentile), the
    /// median over every pixel (on a noise-free frame, 0).
    fn threshold(&self) -> f32 {
        let mut m: Vec<f32> = self.mag.clone();
        if m.iter().all(|&v| v == 0.0) {
            return f32::INFINITY;
        }
        let mid = m.len() / 2;
        let med = *m.select_nth_unstable_by(mid, f32::total_cmp).1;
        let hi_i = ((m.len() as f64 * 0.999) as usize).min(m.len() - 1);
        let hi = *m.select_nth_unstable_by(hi_i, f32::total_cmp).1;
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
    for y in ri..b.h - ri {
        for x in ri..b.w - ri {
            let p = |dx: isize, dy: isize| {
                b.v[(y as isize + dy) as usize * b.w + (x as isize + dx) as usize] as f64
            };
            let mut s = [0.0; 16];
            for (k, &(dx, dy)) in ring.iter().enumerate() {
                s[k] = p(dx, dy);
            }
            let sr: f64 = (0..4)
                .map(|n| (s[n] + s[n + 8] - s[n + 4] - s[n + 12]).abs())
                .sum();
            let dr: f64 = (0..8).map(|n| (s[n] - s[n + 8]).abs()).sum();
            let ring_mean = s.iter().sum::<f64>() / 16.0;
            let local = (p(0, 0) + p(1, 0) + p(-1, 0) + p(0, 1) + p(0, -1)) / 5.0;
            resp[y * b.w + x] = sr - dr - 16.0 * (ring_mean - local).abs();
        }
    }
    let best = (0..resp.len()).max_by(|&a, &c| resp[a].total_cmp(&resp[c]))?;
    let (bx, by) = (best % b.w, best / b.w);
    let mut second = 0.0f64;
    for (i, &v) in resp.iter().enumerate() {
        let (x, y) = (i % b.w, i / b.w);
        if x.abs_diff(bx).max(y.abs_diff(by)) >= 8 {
            second = second.max(v);
        }
    }
    Some(((bx, by), resp[best], second))
}

/// Points along a line (or edge) at full resolution: the line of unit direction `d`
/// through `c`, looked for within `reach` px across it at stations every `step` px,
/// skipping `|tau| < skip`. Returns the refined line.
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
) -> Option<(LineEst, f64, f64)> {
    let n = (-d.1, d.0);
    let diag = ((f.width * f.width + f.height * f.height) as f64).sqrt();
    let step = (diag / 100.0).max(2.0);
    let ns = (diag / step) as isize + 1;
    let m = (2.0 * reach) as usize + 1;
    let mut prof = vec![0.0; m];
    // (tau, offset across, width, amplitude, level beside)
    let mut pts: Vec<(f64, f64, f64, f64, f64)> = Vec::new();
    let mut inside_taus: Vec<f64> = Vec::new();
    for si in -ns..=ns {
        let tau = si as f64 * step;
        if tau.abs() < skip {
            continue;
        }
        let q = (c.0 + tau * d.0, c.1 + tau * d.1);
        let mut ok = true;
        for (j, v) in prof.iter_mut().enumerate() {
            let r = j as f64 - reach;
            match f.bilinear(q.0 + r * n.0, q.1 + r * n.1) {
                Some(p) => *v = p,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        inside_taus.push(tau);
        let found = match pattern {
            PatternKind::Crosshair => line_across(&prof, polarity),
            PatternKind::Checker => edge_across(&prof, reach),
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
fn line_across(prof: &[f64], polarity: f64) -> Option<(f64, f64, f64, f64)> {
    let mut sorted = prof.to_vec();
    let bg = median(&mut sorted);
    let g: Vec<f64> = prof.iter().map(|v| polarity * (v - bg)).collect();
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
fn edge_across(prof: &[f64], reach: f64) -> Option<(f64, f64, f64, f64)> {
    let m = prof.len();
    let q = m / 4;
    let mut left = prof[..q].to_vec();
    let mut right = prof[m - q..].to_vec();
    let (l, r) = (median(&mut left), median(&mut right));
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
    let noise = noise_dn(f).max(0.3);
    let b = Binned::new(f);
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
            let r = if round == 0 { reach } else { 22.0 };
            match trace(f, pattern, c, d, r, skip, noise, polarity) {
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
