//! The generic model-fit refiner: a parametric image of the target, fitted to the
//! frame alone by Levenberg-Marquardt with every nuisance parameter free.
//!
//! The model (14 parameters):
//! - geometry: centre (cx, cy), rotation theta (the two families perpendicular);
//! - blur: an isotropic Gaussian PSF of sigma convolved with a pillbox (defocus) of
//!   radius R, integrated exactly over each square pixel ([`super::edge`]);
//! - crosshair: the widths of the horizontal and the vertical line, the background
//!   B and the line's step A (either sign: bright or dark lines); the two lines'
//!   union, `P = H + V - H V`, is exact for a separable blur;
//!   checker: the four areas' levels, keyed by quadrant (TL, TR, BL, BR);
//! - illumination: a quadratic gain field `G = 1 + g1 X + g2 Y + g3 X^2 + g4 XY +
//!   g5 Y^2` over the frame (X, Y in half-frame units), for gradients and vignetting.
//!
//! The fit reads the pixels of a band around each line (or edge) over the whole
//! length seen, which holds all the positional information. The weights come from
//! a noise model `var = a + b mu` (read and shot noise) estimated from the
//! residuals, so the estimate is the maximum-likelihood one; the inverse of the
//! Fisher information at the solution is the frame's Cramer-Rao bound. Pixels the
//! model cannot explain (reference marks, dust, a second object) are masked and
//! the fit repeated.
//!
//! Speed: pixels far from every edge (past the edge table's reach), where the model
//! is one level times the gain field, are merged in cells of 8 x 8 px and taken by
//! their mean, which loses nothing of the geometry; phase 2 starts on a quarter of
//! the entries; the noise model is re-estimated from the residuals of each pass
//! rather than by passes of its own; `J^T W J` is summed with AVX2 over blocks of
//! entries.

use nalgebra::{SMatrix, SVector};
use pixelstage_interfaces::launch::PatternKind;

use super::detect::{Detection, LineEst};
use super::edge::EdgeTable;
use super::frame::Frame;

/// Number of model parameters.
pub const NP: usize = 14;
type Mat = SMatrix<f64, NP, NP>;
type Vec13 = SVector<f64, NP>;
/// The squared radius of the PSF's pillbox part, px^2.
const QQ: usize = 13;

const CX: usize = 0;
const CY: usize = 1;
const TH: usize = 2;
const SG: usize = 3;
const GAIN0: usize = 8;
/// Weak priors (precision, about zero): the gain field's coefficients (a standard
/// deviation of 1) keep directions the bands cannot see (e.g. XY on an unrotated
/// cross) at zero; the pillbox's squared radius (2 px^2) settles the blur's shape
/// where the data cannot tell a Gaussian from a disc.
fn prior(k: usize) -> f64 {
    match k {
        GAIN0..QQ => 1.0,
        QQ => 0.25,
        _ => 0.0,
    }
}

/// The priors' share of chi2 at `p`.
fn prior_chi2(p: &Vec13) -> f64 {
    (GAIN0..NP).map(|k| prior(k) * p[k] * p[k]).sum()
}

/// What the generic fit found.
#[derive(Debug, Clone, PartialEq)]
pub struct GenericFit {
    /// Pattern fitted.
    pub pattern: PatternKind,
    /// Centre, px.
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// Rotation, rad.
    pub theta: f64,
    /// Standard uncertainty of (x, y), px: the bound, inflated by the residual where
    /// the model explains the frame less well than its noise.
    pub sigma_px: [f64; 2],
    /// The Cramer-Rao bound of (x, y) for this frame under the fitted model and the
    /// estimated noise, px.
    pub crlb_px: [f64; 2],
    /// Gaussian blur, px.
    pub blur_sigma_px: f64,
    /// Radius of the PSF's pillbox (defocus) part, px.
    pub pillbox_radius_px: f64,
    /// Line widths (horizontal, vertical), px; crosshair only (NaN for a checker).
    pub line_width_px: [f64; 2],
    /// Crosshair: background and line level, DN; checker: TL, TR, BL, BR levels.
    pub levels: Vec<f64>,
    /// Gain field coefficients g1..g5.
    pub gain_field: [f64; 5],
    /// Noise model: read variance (DN^2) and shot-noise slope (DN^2 per DN).
    pub noise: (f64, f64),
    /// Weighted squared residual per pixel (about 1 when the model explains the
    /// frame down to its noise).
    pub chi2_per_px: f64,
    /// RMS residual, DN.
    pub rms_dn: f64,
    /// Pixels fitted.
    pub pixels: usize,
    /// Pixels masked as not the model's.
    pub masked: usize,
    /// Model evaluations.
    pub iterations: u32,
    /// Whether the fit converged.
    pub converged: bool,
    /// The parameter vector at the solution.
    pub params: [f64; NP],
    /// The detection it started from (its lines set the region fitted).
    pub detection: Detection,
}

impl GenericFit {
    /// Weighted squared residual per pixel of this fit under another noise model
    /// `var = a + b mu` (e.g. a camera's known one): how well the model explains the
    /// frame, comparable with another model's under the same noise.
    pub fn chi2_under(&self, f: &Frame, noise: (f64, f64)) -> f64 {
        let p = Vec13::from_column_slice(&self.params);
        let mut scratch = Scratch::take();
        let px = fit_region(f, &self.detection, &p, &mut scratch);
        let mask = vec![false; px.len()];
        let n = Problem::new(self.pattern, &px, &mut scratch).normal(&p, noise, &mask, false);
        let chi2 = (n.chi2 - prior_chi2(&p)) / px.len().max(1) as f64;
        scratch.give(px);
        scratch.put();
        chi2
    }
}

/// One entry of the fit region: a pixel, or a block of pixels far from every edge
/// (where the model is one level times the gain field) taken by their mean.
#[derive(Debug, Clone, Copy)]
struct Px {
    /// Position, px (a block's centroid).
    x: f64,
    /// See `x`.
    y: f64,
    /// Value, DN (a block's mean).
    v: f64,
    /// Pixels it holds.
    n: f64,
    /// The gain field's basis `X, Y, X^2, XY, Y^2` there (a block's mean, which
    /// makes its mean model exact for the quadratic field).
    basis: [f64; 5],
}

/// The frame's centre and inverse half-size: the gain field's coordinates.
#[derive(Debug, Clone, Copy)]
struct FieldFrame {
    cx: f64,
    cy: f64,
    inv: f64,
}

impl FieldFrame {
    fn of(f: &Frame) -> FieldFrame {
        FieldFrame {
            cx: 0.5 * (f.width as f64 - 1.0),
            cy: 0.5 * (f.height as f64 - 1.0),
            inv: 2.0 / f.width.max(f.height) as f64,
        }
    }

    /// Pixel (x, y) of `f` as a fit entry.
    #[inline]
    fn pixel(&self, f: &Frame, x: usize, y: usize) -> Px {
        let (xf, yf) = (x as f64, y as f64);
        let xx = (xf - self.cx) * self.inv;
        let yy = (yf - self.cy) * self.inv;
        Px {
            x: xf,
            y: yf,
            v: f.at(x, y),
            n: 1.0,
            basis: [xx, yy, xx * xx, xx * yy, yy * yy],
        }
    }
}

/// What a fit reuses from pass to pass, and a thread's fits from frame to frame:
/// the edge table, the residual vectors, the regions' entries and the cell index
/// (a fresh allocation the size of a region costs a few hundred page faults, which
/// took a third of a fit's time).
#[derive(Default)]
struct Scratch {
    tab: EdgeTable,
    spare: Vec<Vec<(f64, f64)>>,
    spare_jac: Vec<Vec<[f32; NP]>>,
    regions: Vec<Vec<Px>>,
    index: Vec<u32>,
}

/// Largest buffer a thread keeps between fits, entries (a few MB: a region of a
/// large frame is allocated afresh rather than held on to).
const KEEP: usize = 1 << 18;

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

impl Scratch {
    /// This thread's scratch (taken: a fit in progress holds it).
    fn take() -> Scratch {
        SCRATCH.with(|s| std::mem::take(&mut *s.borrow_mut()))
    }

    /// Hand this thread's scratch back, without buffers over [`KEEP`].
    fn put(mut self) {
        self.spare.retain(|v| v.capacity() <= KEEP);
        self.spare_jac.retain(|v| v.capacity() <= KEEP);
        self.regions.retain(|v| v.capacity() <= KEEP);
        if self.index.capacity() > 16 * KEEP {
            self.index = Vec::new();
        }
        SCRATCH.with(|s| *s.borrow_mut() = self);
    }

    /// An empty buffer for a region's entries.
    fn region_buf(&mut self) -> Vec<Px> {
        let mut v = self.regions.pop().unwrap_or_default();
        v.clear();
        v
    }

    /// Keep the residual and Jacobian vectors of normal equations no longer needed.
    fn recycle(&mut self, n: Normal) {
        if self.spare.len() < 4 && n.res.capacity() > 0 {
            self.spare.push(n.res);
        }
        if self.spare_jac.len() < 4 && n.jac.capacity() > 0 {
            self.spare_jac.push(n.jac);
        }
    }

    /// Keep a region's buffer for the next one.
    fn give(&mut self, v: Vec<Px>) {
        if self.regions.len() < 4 {
            self.regions.push(v);
        }
    }
}

/// The fit problem.
struct Problem<'a> {
    pattern: PatternKind,
    px: &'a [Px],
    s: &'a mut Scratch,
}

impl<'a> Problem<'a> {
    fn new(pattern: PatternKind, px: &'a [Px], s: &'a mut Scratch) -> Self {
        Problem { pattern, px, s }
    }

    /// Keep the residual and Jacobian vectors of normal equations no longer needed.
    fn recycle(&mut self, n: Normal) {
        self.s.recycle(n);
    }
}

/// Sum of the normal equations over a set of pixels.
struct Normal {
    a: Mat,
    b: Vec13,
    chi2: f64,
    /// Per entry (when asked for): the residual scaled to one pixel's variance
    /// (`(v - mu) sqrt(n)`, DN) and the model value.
    res: Vec<(f64, f64)>,
    /// Per entry (with `res`): the model's Jacobian, single precision (what
    /// `J^T W J` is summed from), so that the information under another noise model
    /// is summed without evaluating the model again ([`fisher_under`]).
    jac: Vec<[f32; NP]>,
}

/// Entries whose Jacobians are gathered before their products are summed.
const BLOCK: usize = 256;
// The AVX2 kernel reads whole blocks of eight lanes within BLOCK.
const _: () = assert!(BLOCK.is_multiple_of(8));

impl Problem<'_> {
    /// Model value and Jacobian at pixel `q`; `sc` is (sin, cos) of theta.
    #[inline(always)]
    fn model(&self, p: &Vec13, sc: (f64, f64), q: &Px, j: &mut [f64; NP]) -> f64 {
        let (s, c) = sc;
        let (dx, dy) = (q.x - p[CX], q.y - p[CY]);
        let u = dx * c - dy * s;
        let v = dx * s + dy * c;
        let sig = p[SG];
        let basis = &q.basis;
        let g = 1.0
            + p[GAIN0] * basis[0]
            + p[GAIN0 + 1] * basis[1]
            + p[GAIN0 + 2] * basis[2]
            + p[GAIN0 + 3] * basis[3]
            + p[GAIN0 + 4] * basis[4];
        // dM/du, dM/dv, dM/dsigma, M, and the level derivatives.
        let (m, mu, mv, ms, mq);
        match self.pattern {
            PatternKind::Crosshair => {
                let (wh, wv, bg, amp) = (p[4], p[5], p[6], p[7]);
                let (hp, hm) = (self.s.tab.at(v + 0.5 * wh), self.s.tab.at(v - 0.5 * wh));
                let (vp, vm) = (self.s.tab.at(u + 0.5 * wv), self.s.tab.at(u - 0.5 * wv));
                let h = hp.s - hm.s;
                let vv = vp.s - vm.s;
                let pp = h + vv - h * vv;
                let (hv, hw, hs) = (hp.d1 - hm.d1, 0.5 * (hp.d1 + hm.d1), sig * (hp.d2 - hm.d2));
                let (vu, vw, vs) = (vp.d1 - vm.d1, 0.5 * (vp.d1 + vm.d1), sig * (vp.d2 - vm.d2));
                m = bg + amp * pp;
                mv = amp * (1.0 - vv) * hv;
                mu = amp * (1.0 - h) * vu;
                ms = amp * ((1.0 - vv) * hs + (1.0 - h) * vs);
                mq = amp * ((1.0 - vv) * (hp.dq - hm.dq) + (1.0 - h) * (vp.dq - vm.dq));
                j[4] = g * amp * (1.0 - vv) * hw;
                j[5] = g * amp * (1.0 - h) * vw;
                j[6] = g;
                j[7] = g * pp;
            }
            PatternKind::Checker => {
                let (eu, ev) = (self.s.tab.at(u), self.s.tab.at(v));
                let (l0, l1, l2, l3) = (p[4], p[5], p[6], p[7]);
                let q = [
                    (1.0 - eu.s) * (1.0 - ev.s),
                    eu.s * (1.0 - ev.s),
                    (1.0 - eu.s) * ev.s,
                    eu.s * ev.s,
                ];
                m = l0 * q[0] + l1 * q[1] + l2 * q[2] + l3 * q[3];
                let ku = (l1 - l0) * (1.0 - ev.s) + (l3 - l2) * ev.s;
                let kv = (l2 - l0) * (1.0 - eu.s) + (l3 - l1) * eu.s;
                mu = eu.d1 * ku;
                mv = ev.d1 * kv;
                ms = sig * (eu.d2 * ku + ev.d2 * kv);
                mq = eu.dq * ku + ev.dq * kv;
                for k in 0..4 {
                    j[4 + k] = g * q[k];
                }
            }
        }
        // u = dx c - dy s, v = dx s + dy c.
        j[CX] = g * (-c * mu - s * mv);
        j[CY] = g * (s * mu - c * mv);
        j[TH] = g * (-v * mu + u * mv);
        j[SG] = g * ms;
        j[QQ] = g * mq;
        for k in 0..5 {
            j[GAIN0 + k] = basis[k] * m;
        }
        g * m
    }

    /// Normal equations over the unmasked entries with noise model `(a, b)`; with
    /// `want_res` the residuals of every entry too.
    fn normal(&mut self, p: &Vec13, noise: (f64, f64), mask: &[bool], want_res: bool) -> Normal {
        self.s.tab.set(p[SG], p[TH], p[QQ]);
        let mut res = match want_res {
            true => self.s.spare.pop().unwrap_or_default(),
            false => Vec::new(),
        };
        res.clear();
        let mut jac = match want_res {
            true => self.s.spare_jac.pop().unwrap_or_default(),
            false => Vec::new(),
        };
        jac.clear();
        if want_res {
            // At least one, so that an empty region's residuals are asked for too.
            res.reserve(self.px.len().max(1));
            jac.reserve(self.px.len().max(1));
        }
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            return unsafe { self.normal_avx2(p, noise, mask, res, jac) };
        }
        self.normal_body(p, noise, mask, res, jac)
    }

    /// [`Self::normal_body`] compiled for AVX2 and FMA.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA ([`has_avx2_fma`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn normal_avx2(
        &self,
        p: &Vec13,
        noise: (f64, f64),
        mask: &[bool],
        res: Vec<(f64, f64)>,
        jac: Vec<[f32; NP]>,
    ) -> Normal {
        self.normal_body(p, noise, mask, res, jac)
    }

    /// [`Self::normal`] with the edge table set; the residuals pushed to `res`
    /// and the Jacobians to `jac` where `res` has room reserved (asked for), else
    /// none.
    #[inline(always)]
    fn normal_body(
        &self,
        p: &Vec13,
        noise: (f64, f64),
        mask: &[bool],
        mut res: Vec<(f64, f64)>,
        mut jac: Vec<[f32; NP]>,
    ) -> Normal {
        let want_res = res.capacity() > 0;
        // J^T W J in single precision over blocks of entries (the Jacobians gathered
        // by parameter, their products summed eight lanes at a time), added up in
        // double; J^T W r and chi2 in double.
        let mut a = [[0.0f64; NP]; NP];
        let mut jt = [[0.0f32; BLOCK]; NP];
        let mut wt = [0.0f32; BLOCK];
        let mut nb = 0;
        let mut bv = [0.0f64; NP];
        let mut chi2 = 0.0;
        let mut j = [0.0; NP];
        let sc = p[TH].sin_cos();
        let avx = has_avx2_fma();
        for (i, q) in self.px.iter().enumerate() {
            let mu = self.model(p, sc, q, &mut j);
            let r = q.v - mu;
            let jf: [f32; NP] = std::array::from_fn(|k| j[k] as f32);
            if want_res {
                res.push((r * q.n.sqrt(), mu));
                jac.push(jf);
            }
            if mask[i] {
                continue;
            }
            let w = q.n / (noise.0 + noise.1 * mu.max(0.0));
            chi2 += w * r * r;
            for k in 0..NP {
                bv[k] += w * j[k] * r;
                jt[k][nb] = jf[k];
            }
            wt[nb] = w as f32;
            nb += 1;
            if nb == BLOCK {
                gram(&jt, &mut wt, nb, &mut a, avx);
                nb = 0;
            }
        }
        gram(&jt, &mut wt, nb, &mut a, avx);
        let mut am = Mat::zeros();
        for k in 0..NP {
            for l in k..NP {
                am[(k, l)] = a[k][l];
                am[(l, k)] = a[k][l];
            }
        }
        let mut b = Vec13::from_column_slice(&bv);
        for k in GAIN0..NP {
            am[(k, k)] += prior(k);
            b[k] -= prior(k) * p[k];
        }
        chi2 += prior_chi2(p);
        Normal {
            a: am,
            b,
            chi2,
            res,
            jac,
        }
    }
}

/// The Fisher information of the unmasked entries of `px` under noise model
/// `noise`, from the model values and Jacobians kept in `n` (no prior); None when
/// `n` kept none.
fn fisher_under(px: &[Px], n: &Normal, mask: &[bool], noise: (f64, f64)) -> Option<Mat> {
    if n.jac.len() != px.len() || n.res.len() != px.len() {
        return None;
    }
    let avx = has_avx2_fma();
    let mut a = [[0.0f64; NP]; NP];
    let mut jt = [[0.0f32; BLOCK]; NP];
    let mut wt = [0.0f32; BLOCK];
    let mut nb = 0;
    for (((q, &(_, mu)), jf), &m) in px.iter().zip(&n.res).zip(&n.jac).zip(mask) {
        if m {
            continue;
        }
        wt[nb] = (q.n / (noise.0 + noise.1 * mu.max(0.0))) as f32;
        for k in 0..NP {
            jt[k][nb] = jf[k];
        }
        nb += 1;
        if nb == BLOCK {
            gram(&jt, &mut wt, nb, &mut a, avx);
            nb = 0;
        }
    }
    gram(&jt, &mut wt, nb, &mut a, avx);
    Some(Mat::from_fn(|k, l| a[k.min(l)][k.max(l)]))
}

/// Weighted squared residual of `res` (as [`Normal::res`]) under `noise`, masked
/// entries left out.
fn chi2_of(res: &[(f64, f64)], mask: &[bool], noise: (f64, f64)) -> f64 {
    res.iter()
        .zip(mask)
        .filter(|(_, &m)| !m)
        .map(|(&(r, mu), _)| r * r / (noise.0 + noise.1 * mu.max(0.0)))
        .sum()
}

/// Whether this CPU has AVX2 and FMA (checked once).
fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *HAS.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `a += J^T W J` over the first `n` entries of a block (`jt` by parameter, `wt`
/// the weights; the tail of `wt` up to a multiple of eight is zeroed), portably:
/// the path for CPUs without AVX2 and FMA.
fn gram_portable(
    jt: &[[f32; BLOCK]; NP],
    wt: &mut [f32; BLOCK],
    n: usize,
    a: &mut [[f64; NP]; NP],
) {
    let len = n.div_ceil(8) * 8;
    wt[n..len].fill(0.0);
    let mut wj = [0.0f32; BLOCK];
    for k in 0..NP {
        for ((o, &w), &x) in wj[..len].iter_mut().zip(&wt[..len]).zip(&jt[k][..len]) {
            *o = w * x;
        }
        for l in k..NP {
            let mut acc = [0.0f32; 8];
            for (x, y) in wj[..len].chunks_exact(8).zip(jt[l][..len].chunks_exact(8)) {
                for t in 0..8 {
                    acc[t] += x[t] * y[t];
                }
            }
            a[k][l] += acc.iter().map(|&v| v as f64).sum::<f64>();
        }
    }
}

/// [`gram_portable`] with AVX2 and FMA intrinsics: four entries of a row of `a` at a
/// time share the load of `w j_k`; the lanes are added in double per block.
///
/// # Safety
/// The CPU must have AVX2 and FMA ([`has_avx2_fma`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gram_avx2(
    jt: &[[f32; BLOCK]; NP],
    wt: &mut [f32; BLOCK],
    n: usize,
    a: &mut [[f64; NP]; NP],
) {
    use std::arch::x86_64::*;
    let chunks = n.div_ceil(8);
    wt[n..chunks * 8].fill(0.0);
    // Eight lanes to one double: the two halves widened and added, then reduced.
    let lanes = |v: __m256| -> f64 {
        let lo = _mm256_cvtps_pd(_mm256_castps256_ps128(v));
        let hi = _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(v));
        let s = _mm256_add_pd(lo, hi);
        let h = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd::<1>(s));
        _mm_cvtsd_f64(_mm_add_sd(h, _mm_unpackhi_pd(h, h)))
    };
    let mut wj = [0.0f32; BLOCK];
    let wp = wt.as_ptr();
    for k in 0..NP {
        let jk = jt[k].as_ptr();
        for c in 0..chunks {
            // SAFETY: c * 8 + 8 <= BLOCK (chunks <= BLOCK / 8).
            let v = _mm256_mul_ps(
                _mm256_loadu_ps(wp.add(8 * c)),
                _mm256_loadu_ps(jk.add(8 * c)),
            );
            _mm256_storeu_ps(wj.as_mut_ptr().add(8 * c), v);
        }
        let mut l = k;
        while l < NP {
            let take = (NP - l).min(4);
            let rows: [*const f32; 4] = std::array::from_fn(|t| jt[l + t.min(take - 1)].as_ptr());
            let mut acc = [_mm256_setzero_ps(); 4];
            for c in 0..chunks {
                let x = _mm256_loadu_ps(wj.as_ptr().add(8 * c));
                for t in 0..4 {
                    acc[t] = _mm256_fmadd_ps(x, _mm256_loadu_ps(rows[t].add(8 * c)), acc[t]);
                }
            }
            for t in 0..take {
                a[k][l + t] += lanes(acc[t]);
            }
            l += take;
        }
    }
}

/// `a += J^T W J` over a block, with AVX2 and FMA where the CPU has them.
fn gram(
    jt: &[[f32; BLOCK]; NP],
    wt: &mut [f32; BLOCK],
    n: usize,
    a: &mut [[f64; NP]; NP],
    avx: bool,
) {
    if n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if avx {
        // SAFETY: `avx` is has_avx2_fma(): the CPU has both.
        unsafe { gram_avx2(jt, wt, n, a) };
        return;
    }
    let _ = avx;
    gram_portable(jt, wt, n, a);
}

/// Keep parameters physical: blur and widths positive and bounded.
fn clamp(p: &mut Vec13, pattern: PatternKind) {
    p[SG] = p[SG].clamp(0.08, 8.0);
    if pattern == PatternKind::Crosshair {
        p[4] = p[4].clamp(0.3, 80.0);
        p[5] = p[5].clamp(0.3, 80.0);
    }
    for k in GAIN0..QQ {
        p[k] = p[k].clamp(-3.0, 3.0);
    }
    p[QQ] = p[QQ].clamp(0.0, 36.0);
}

/// The chi2 drop per entry under which a Gauss-Newton step is taken unconfirmed:
/// the noise model, a mean of squared residuals, then moves by under a percent. (The
/// step from the quarter's solution to the whole region's promises a drop of
/// about three times the parameters' number, 20-80 on 20 000 entries: at 2e-3 an
/// entry half the fits took a pass to confirm it.)
const PREDICTED_DROP: f64 = 1e-2;

/// Levenberg-Marquardt from `p` until the centre moves less than `tol` px. With
/// `adapt` (the variance floor) the noise model is re-estimated from the residuals
/// at each accepted point, so the weights converge with the fit (iteratively
/// reweighted: the maximum-likelihood weights at the solution) at no extra pass,
/// and `noise` is left at the model the returned normal equations were summed under.
/// Returns the evaluations, whether it converged, and the normal equations at `p`.
fn lm(
    prob: &mut Problem,
    p: &mut Vec13,
    noise: &mut (f64, f64),
    adapt: Option<f64>,
    mask: &[bool],
    tol: f64,
    max_evals: u32,
) -> (u32, bool, Normal) {
    // Phase 1 starts far from the optimum; the later ones near it, where the
    // damping would only slow the correlated directions (blur against pillbox).
    let mut lambda = if adapt.is_some() { 1e-7 } else { 1e-3 };
    let mut cur = prob.normal(p, *noise, mask, adapt.is_some());
    let mut evals = 1;
    // The noise for the next step from the residuals at `p`; chi2 at `p` restated
    // under it, so that the next point is compared under the same weights.
    let reweigh = |cur: &mut Normal, noise: &mut (f64, f64), p: &Vec13| {
        if let Some(floor) = adapt {
            let nn = noise_model_refined(&cur.res, mask, floor);
            if nn != *noise {
                *noise = nn;
                cur.chi2 = chi2_of(&cur.res, mask, nn) + prior_chi2(p);
            }
        }
    };
    let mut step_noise = *noise;
    reweigh(&mut cur, &mut step_noise, p);
    while evals < max_evals {
        let mut m = cur.a;
        for k in 0..NP {
            m[(k, k)] *= 1.0 + lambda;
        }
        let Some(chol) = m.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e8 {
                return (evals, false, cur);
            }
            continue;
        };
        let mut d = chol.solve(&cur.b);
        // The Gauss-Newton step, undamped (damping shortens it most along the
        // correlated directions, blur against pillbox). What is left after a step
        // of `s` is of order `s^2 / L`, `L` the scale on which the model bends
        // (measured on the foreign frames: a pass to confirm a step of 3e-3 px moved
        // the centre by about 1e-6 px, so L is some 10 px; 1 px to be safe), so a
        // step under `sqrt(tol)` lands within `tol`; and where it would lower chi2
        // by under `PREDICTED_DROP` an entry, the residuals (the noise model, the
        // outliers) are those of the solution. Then it is taken without a pass to
        // confirm it.
        let gn = adapt
            .and_then(|_| cur.a.cholesky())
            .map(|c| c.solve(&cur.b))
            .map(|g| (g, g.dot(&cur.b), g[CX].abs().max(g[CY].abs())));
        let close = (PREDICTED_DROP * prob.px.len() as f64).max(1e-2);
        if let Some((g, _, _)) = gn.filter(|&(_, drop, c)| drop < close && c < tol.sqrt()) {
            *p += g;
            clamp(p, prob.pattern);
            return (evals, true, cur);
        }
        // Trust region on the geometry.
        let scale = (d[CX].abs().max(d[CY].abs()) / 3.0)
            .max(d[TH].abs() / 0.05)
            .max(1.0);
        d /= scale;
        let mut np = *p + d;
        clamp(&mut np, prob.pattern);
        let next = prob.normal(&np, step_noise, mask, adapt.is_some());
        evals += 1;
        if next.chi2.is_finite() && next.chi2 <= cur.chi2 {
            let moved = (np[CX] - p[CX]).abs().max((np[CY] - p[CY]).abs());
            let drop = cur.chi2 - next.chi2;
            *p = np;
            let old = std::mem::replace(&mut cur, next);
            prob.recycle(old);
            *noise = step_noise;
            lambda = (lambda / 3.0).max(1e-9);
            // Gauss-Newton converges quadratically: what is left after a step of
            // `tol` is of order tol^2. Or chi2 no longer falls (a noise-free frame
            // the model does not describe exactly).
            if moved < tol || (moved < 100.0 * tol && drop <= 1e-10 * cur.chi2) {
                return (evals, true, cur);
            }
            reweigh(&mut cur, &mut step_noise, p);
        } else {
            prob.recycle(next);
            // Rejected, though the full step would move the centre by under `tol`
            // and chi2 by under one: at the minimum to the precision of the sums
            // (`J^T W J` is summed in single precision).
            if gn.is_some_and(|(_, drop, c)| drop < 1.0 && c < tol) {
                return (evals, true, cur);
            }
            // A rejected near-undamped step falls back to the usual damping at once.
            lambda = (lambda * 4.0).max(1e-3);
            if lambda > 1e8 {
                // No step lowers chi2: at the minimum to the precision of the sums.
                return (evals, true, cur);
            }
        }
    }
    (evals, false, cur)
}

/// [`noise_model`] refined: the plain mean of `r^2` against the model value (a
/// least-squares line), over the pixels within 5 robust sigma. The robust scale of
/// a quantised residual is biased where the noise is near 1 DN; the mean square is
/// not.
fn noise_model_refined(res: &[(f64, f64)], mask: &[bool], floor: f64) -> (f64, f64) {
    let robust = noise_model(res, mask, floor);
    let mut sums = LineSums::default();
    for (&(r, mu), &m) in res.iter().zip(mask) {
        let (mu, r2) = (mu.max(0.0), r * r);
        if m || r2 > 25.0 * (robust.0 + robust.1 * mu) {
            continue;
        }
        sums.add(mu, r2, 1.0);
    }
    if sums.w < 50.0 {
        return robust;
    }
    sums.variance_line(robust.1 > 0.0, floor)
}

/// Weighted sums for a least-squares straight line `y = a + b x`.
#[derive(Debug, Default, Clone, Copy)]
struct LineSums {
    w: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
}

impl LineSums {
    fn add(&mut self, x: f64, y: f64, w: f64) {
        self.w += w;
        self.x += w * x;
        self.y += w * y;
        self.xx += w * x * x;
        self.xy += w * x * y;
    }

    /// The noise line `var = a + b level` through the sums (`b` only where
    /// `slope` and it is positive), with `a` at least `floor` (the fitted variance
    /// at the mean level kept).
    fn variance_line(&self, slope: bool, floor: f64) -> (f64, f64) {
        let det = self.w * self.xx - self.x * self.x;
        let flat = (self.y / self.w, 0.0);
        let (mut a, mut b) = if slope && det > 1e-9 * self.w * self.xx.max(1e-300) {
            (
                (self.y * self.xx - self.x * self.xy) / det,
                (self.w * self.xy - self.x * self.y) / det,
            )
        } else {
            flat
        };
        if b < 0.0 {
            (a, b) = flat;
        }
        if a < floor {
            let mean = self.x / self.w;
            b = ((a + b * mean - floor) / mean.max(1e-9)).max(0.0);
            a = floor;
        }
        (a, b)
    }
}

/// Noise model `var = a + b mu` from the residuals of a fit: a robust variance
/// (1.4826 MAD) per bin of the model value, so that marks, dust or a misfit of a
/// minority of pixels do not count, and a weighted straight-line fit; `a` at least
/// `floor`.
fn noise_model(res: &[(f64, f64)], mask: &[bool], floor: f64) -> (f64, f64) {
    const BINS: usize = 12;
    let (lo, hi) = res
        .iter()
        .zip(mask)
        .filter(|(_, &m)| !m)
        .fold((f64::MAX, f64::MIN), |(a, z), (r, _)| {
            (a.min(r.1), z.max(r.1))
        });
    if hi.is_nan() || hi <= lo {
        return (floor.max(1.0), 0.0);
    }
    // The medians from some 4 000 to 8 000 entries, evenly spread.
    let every = (res.len() / 4096).max(1);
    let mut bins: Vec<Vec<f64>> = (0..BINS)
        .map(|_| Vec::with_capacity(res.len() / every / 4))
        .collect();
    for (&(r, mu), &m) in res.iter().zip(mask).step_by(every) {
        if !m {
            let b = (((mu - lo) / (hi - lo) * BINS as f64) as usize).min(BINS - 1);
            bins[b].push(r.abs());
        }
    }
    let mut pts = Vec::new();
    for (k, v) in bins.iter_mut().enumerate() {
        if v.len() < 50 {
            continue;
        }
        let mid = v.len() / 2;
        let mad = *v.select_nth_unstable_by(mid, f64::total_cmp).1;
        let level = lo + (k as f64 + 0.5) / BINS as f64 * (hi - lo);
        pts.push((level.max(0.0), (mad / 0.674_49).powi(2), v.len() as f64));
    }
    if pts.is_empty() {
        return (floor.max(1.0), 0.0);
    }
    let mut sums = LineSums::default();
    for &(x, y, w) in &pts {
        sums.add(x, y, w);
    }
    sums.variance_line(pts.len() >= 2, floor)
}

/// The outliers (indices into `px`) that form compact clusters: grouped on a grid
/// of `cell` px (neighbouring cells join), a cluster whose extent is under `max` px
/// in both directions is compact.
fn compact_clusters(px: &[Px], outliers: &[usize], cell: f64, max: f64) -> Vec<usize> {
    use std::collections::HashMap;
    let key = |i: usize| {
        (
            (px[i].x / cell).floor() as i64,
            (px[i].y / cell).floor() as i64,
        )
    };
    let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for &i in outliers {
        cells.entry(key(i)).or_default().push(i);
    }
    let mut seen: HashMap<(i64, i64), bool> = HashMap::new();
    let mut out = Vec::new();
    let keys: Vec<(i64, i64)> = cells.keys().copied().collect();
    for k in keys {
        if seen.contains_key(&k) {
            continue;
        }
        // Flood fill over the 8-neighbourhood of occupied cells.
        let mut stack = vec![k];
        let mut members = Vec::new();
        seen.insert(k, true);
        while let Some(c) = stack.pop() {
            members.push(c);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let n = (c.0 + dx, c.1 + dy);
                    if cells.contains_key(&n) && !seen.contains_key(&n) {
                        seen.insert(n, true);
                        stack.push(n);
                    }
                }
            }
        }
        let (x0, x1, y0, y1) = members.iter().fold(
            (i64::MAX, i64::MIN, i64::MAX, i64::MIN),
            |(a, b, c, d), m| (a.min(m.0), b.max(m.0), c.min(m.1), d.max(m.1)),
        );
        let extent = ((x1 - x0 + 1).max(y1 - y0 + 1)) as f64 * cell;
        if extent <= max {
            for m in &members {
                out.extend_from_slice(&cells[m]);
            }
        }
    }
    out
}

/// Where along `l` its band runs, px from `l.p`: `margin` in from ends inside the
/// frame; past the frame where it runs off.
fn along_range(f: &Frame, l: &LineEst, margin: f64) -> (f64, f64) {
    let diag = ((f.width * f.width + f.height * f.height) as f64).sqrt();
    let lo = if l.extent.0 <= -diag {
        -2.0 * diag
    } else {
        l.extent.0 + margin
    };
    let hi = if l.extent.1 >= diag {
        2.0 * diag
    } else {
        l.extent.1 - margin
    };
    (lo, hi)
}

/// The band of pixels around a line (half-width `half` across, `margin` px in from
/// ends that are in the frame), skipping pixels `skip` says are taken; of those,
/// the whole profiles across the line at every `every`-th column (row) along it.
fn band(
    f: &Frame,
    l: &LineEst,
    half: f64,
    margin: f64,
    skip: impl Fn(f64, f64) -> bool,
    every: usize,
    out: &mut Vec<Px>,
) {
    let field = FieldFrame::of(f);
    let (lo, hi) = along_range(f, l, margin);
    if hi <= lo {
        return;
    }
    let n = (-l.d.1, l.d.0);
    let along_x = l.d.0.abs() >= l.d.1.abs();
    let (outer, inner) = if along_x {
        (f.width, f.height)
    } else {
        (f.height, f.width)
    };
    let mut seen = 0usize;
    for o in 0..outer {
        let of = o as f64;
        // Position along the line where it crosses this column (row).
        let (d_o, d_i, p_o, p_i) = if along_x {
            (l.d.0, l.d.1, l.p.0, l.p.1)
        } else {
            (l.d.1, l.d.0, l.p.1, l.p.0)
        };
        let t = (of - p_o) / d_o;
        if t < lo - half || t > hi + half {
            continue;
        }
        let centre = p_i + t * d_i;
        let w = half / d_o.abs();
        let a = (centre - w).ceil().max(0.0) as usize;
        let z = ((centre + w).floor() as isize).min(inner as isize - 1);
        if z < a as isize {
            continue;
        }
        for i in a..=z as usize {
            let (x, y) = if along_x {
                (of, i as f64)
            } else {
                (i as f64, of)
            };
            let (rx, ry) = (x - l.p.0, y - l.p.1);
            let along = rx * l.d.0 + ry * l.d.1;
            let across = rx * n.0 + ry * n.1;
            if along < lo || along > hi || across.abs() > half || skip(x, y) {
                continue;
            }
            seen += 1;
            if seen.is_multiple_of(every) {
                out.push(field.pixel(f, x as usize, y as usize));
            }
        }
    }
}

/// Whether (x, y) lies in the band of `l` (as [`band`] takes it): a test built
/// once per band.
fn in_band(f: &Frame, l: &LineEst, half: f64, margin: f64) -> impl Fn(f64, f64) -> bool {
    let (lo, hi) = along_range(f, l, margin);
    let (p, d) = (l.p, l.d);
    move |x, y| {
        let (rx, ry) = (x - p.0, y - p.1);
        let along = rx * d.0 + ry * d.1;
        let across = -rx * d.1 + ry * d.0;
        along >= lo && along <= hi && across.abs() <= half
    }
}

/// The fit region for a target with blur `sigma` (every `every`-th pixel of it).
fn region(
    f: &Frame,
    det: &Detection,
    sigma: f64,
    radius: f64,
    widths: [f64; 2],
    every: usize,
    s: &mut Scratch,
) -> Vec<Px> {
    let mut px = s.region_buf();
    let reach = 4.0 * sigma + radius + 2.5;
    let halves = match det.pattern {
        PatternKind::Crosshair => [0.5 * widths[0] + reach, 0.5 * widths[1] + reach],
        // An edge's position correlates with the mean of its two levels (both
        // even about it), which the flat parts beside the edge pin down: a wider
        // band (bench: the fit's own bound 1.12x the full-frame one at +1 px, 1.05x
        // at +10, 1.03x at +20).
        PatternKind::Checker => [reach + 12.0, reach + 12.0],
    };
    let margin = reach + 6.0;
    let [h, v] = det.lines;
    // The checker's corner: there the model's product of two edge images is exact
    // for a Gaussian PSF but not for a pillbox or the pixel's square; a disc of
    // pixels around it is left out (a few dozen of some 40 000, holding little of
    // the position).
    let corner = match det.pattern {
        PatternKind::Checker => 2.0 * radius + 2.0 * sigma + 2.0,
        PatternKind::Crosshair => 0.0,
    };
    let near_corner = |x: f64, y: f64| (x - det.x).powi(2) + (y - det.y).powi(2) < corner * corner;
    band(f, &h, halves[0], margin, near_corner, every, &mut px);
    let in_h = in_band(f, &h, halves[0], margin);
    band(
        f,
        &v,
        halves[1],
        margin,
        |x, y| near_corner(x, y) || in_h(x, y),
        every,
        &mut px,
    );
    px
}

/// Fewest entries a quarter of the region may hold for phase 2 to start on it.
const MIN_QUARTER: usize = 2000;

/// The side of the square cells far pixels are merged in, px.
const CELL: f64 = 8.0;

/// `px` with the pixels far from every edge of the model at `p` (beyond the edge
/// table's reach plus a margin for the parameters still to move) merged, per cell of
/// [`CELL`] px and region, into one entry each: there the model is one level times
/// the gain field, so a block's mean carries what its pixels say of the levels and
/// the field, and nothing of the geometry is lost.
fn aggregate(f: &Frame, px: Vec<Px>, p: &Vec13, pattern: PatternKind, sc: &mut Scratch) -> Vec<Px> {
    let reach = EdgeTable::reach_for(p[SG], p[TH], p[QQ]);
    let far = reach + 1.0 + 0.5 * p[SG] + 0.5 * p[QQ].max(0.0).sqrt();
    let (s, c) = p[TH].sin_cos();
    let mut out = sc.region_buf();
    // Sums per (cell, region): n, x, y, v, basis, in the order the cells are first
    // met; `index` maps a cell and one of 16 regions to its sums (all unset between
    // calls: the slots used are reset at the end).
    let gx = f.width.div_ceil(CELL as usize);
    let gy = f.height.div_ceil(CELL as usize);
    let mut index = std::mem::take(&mut sc.index);
    if index.len() < gx * gy * 16 {
        index.resize(gx * gy * 16, u32::MAX);
    }
    let mut blocks: Vec<[f64; 9]> = Vec::new();
    let mut slots: Vec<usize> = Vec::new();
    for &q in &px {
        let (dx, dy) = (q.x - p[CX], q.y - p[CY]);
        let u = dx * c - dy * s;
        let v = dx * s + dy * c;
        let side = u8::from(u > 0.0) | (u8::from(v > 0.0) << 1);
        let (region, is_far) = match pattern {
            PatternKind::Crosshair => {
                let (hw, vw) = (0.5 * p[4], 0.5 * p[5]);
                let inside = (u8::from(v.abs() < hw) << 2) | (u8::from(u.abs() < vw) << 3);
                (
                    side | inside,
                    (v.abs() - hw).abs() > far && (u.abs() - vw).abs() > far,
                )
            }
            PatternKind::Checker => (side, u.abs() > far && v.abs() > far),
        };
        if !is_far {
            out.push(q);
            continue;
        }
        let cell = (q.y / CELL) as usize * gx + (q.x / CELL) as usize;
        let slot = &mut index[cell * 16 + region as usize];
        if *slot == u32::MAX {
            *slot = blocks.len() as u32;
            blocks.push([0.0; 9]);
            slots.push(cell * 16 + region as usize);
        }
        let at = *slot as usize;
        for (acc, x) in blocks[at]
            .iter_mut()
            .zip([1.0, q.x, q.y, q.v].into_iter().chain(q.basis))
        {
            *acc += x;
        }
    }
    out.extend(blocks.into_iter().map(|b| {
        let n = b[0];
        Px {
            x: b[1] / n,
            y: b[2] / n,
            v: b[3] / n,
            n,
            basis: std::array::from_fn(|k| b[4 + k] / n),
        }
    }));
    for k in slots {
        index[k] = u32::MAX;
    }
    sc.index = index;
    sc.give(px);
    out
}

/// Mask the entries of `px` in and around the compact clusters of the outliers
/// `out` (indices into `px`): every entry within 3 px + 3 blur of a cluster's member
/// (a mark, dust, a hot pixel, a second small object). Outliers spread along the edges are the model
/// missing the profile; masking them would only make the fit lopsided. Returns
/// whether anything new was masked; over a tenth of the pixels is not a few marks,
/// and then the mask is left as it was and false returned.
fn mask_marks(px: &[Px], out: &[usize], p: &Vec13, mask: &mut [bool]) -> bool {
    let blobs = compact_clusters(px, out, 8.0, 48.0);
    if blobs.is_empty() {
        return false;
    }
    let rad = (3.0 + 3.0 * p[SG] + p[QQ].max(0.0).sqrt()).ceil() as i64;
    let marks: std::collections::HashSet<(i64, i64)> = blobs
        .iter()
        .flat_map(|&i| {
            let (x, y) = (px[i].x as i64, px[i].y as i64);
            (-rad..=rad).flat_map(move |dy| (-rad..=rad).map(move |dx| (x + dx, y + dy)))
        })
        .collect();
    let new: Vec<usize> = (0..px.len())
        .filter(|&i| !mask[i] && marks.contains(&(px[i].x as i64, px[i].y as i64)))
        .collect();
    let masked: f64 = px
        .iter()
        .zip(mask.iter())
        .filter(|(_, &m)| m)
        .map(|(q, _)| q.n)
        .chain(new.iter().map(|&i| px[i].n))
        .sum();
    if new.is_empty() || masked * 10.0 > px.iter().map(|q| q.n).sum::<f64>() {
        return false;
    }
    for i in new {
        mask[i] = true;
    }
    true
}

/// The region fitted for the model at `p`: the bands for its blur, far pixels
/// merged.
fn fit_region(f: &Frame, det: &Detection, p: &Vec13, s: &mut Scratch) -> Vec<Px> {
    let px = region(f, det, p[SG], p[QQ].max(0.0).sqrt(), [p[4], p[5]], 1, s);
    aggregate(f, px, p, det.pattern, s)
}

/// Starting parameters from a detection.
fn start(f: &Frame, det: &Detection) -> Vec13 {
    let mut p = Vec13::zeros();
    p[CX] = det.x;
    p[CY] = det.y;
    p[TH] = det.theta;
    p[SG] = 0.8;
    p[QQ] = 0.5;
    match det.pattern {
        PatternKind::Crosshair => {
            p[4] = det.lines[0].width.clamp(1.0, 60.0);
            p[5] = det.lines[1].width.clamp(1.0, 60.0);
            p[6] = det.background_dn;
            p[7] = det.contrast_dn;
        }
        PatternKind::Checker => {
            let (h, v) = (det.lines[0].d, det.lines[1].d);
            let dist = 10.0;
            for (k, (su, sv)) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
                .into_iter()
                .enumerate()
            {
                let (x, y) = (
                    det.x + dist * (su * h.0 + sv * v.0),
                    det.y + dist * (su * h.1 + sv * v.1),
                );
                let mut acc = 0.0;
                let mut n = 0.0;
                for (ox, oy) in [(0.0, 0.0), (2.0, 0.0), (-2.0, 0.0), (0.0, 2.0), (0.0, -2.0)] {
                    if let Some(val) = f.bilinear(x + ox, y + oy) {
                        acc += val;
                        n += 1.0;
                    }
                }
                p[4 + k] = if n > 0.0 { acc / n } else { det.background_dn };
            }
        }
    }
    p
}

/// Fit the model to `f` from detection `det`.
pub fn fit(f: &Frame, det: &Detection) -> GenericFit {
    let mut p = start(f, det);
    let floor = 1.0 / 12.0;
    let mut noise = ((det.noise_dn * det.noise_dn).max(floor), 0.0);
    let mut evals = 0;
    let mut scratch = Scratch::take();
    // Phase 1: a wide band (blur unknown), an eighth of its pixels, uniform weights.
    {
        let px = region(f, det, 2.5, 0.0, [p[4], p[5]], 8, &mut scratch);
        let mask = vec![false; px.len()];
        let mut prob = Problem::new(det.pattern, &px, &mut scratch);
        let (e, _, n) = lm(&mut prob, &mut p, &mut noise, None, &mask, 1e-2, 40);
        prob.recycle(n);
        evals += e;
        scratch.give(px);
    }
    // Phase 2: the band for the blur found, every pixel (far ones merged), weighted
    // by the noise model re-estimated as the fit goes, outliers masked. It starts
    // with a quarter of the entries (to within their own scatter of the optimum),
    // then goes on with all of them, which leaves one or two steps to take.
    let mut px = fit_region(f, det, &p, &mut scratch);
    let mut mask = vec![false; px.len()];
    let refine =
        |s: &mut Scratch, px: &[Px], p: &mut Vec13, noise: &mut (f64, f64), mask: &[bool], tol| {
            lm(
                &mut Problem::new(det.pattern, px, s),
                p,
                noise,
                Some(floor),
                mask,
                tol,
                30,
            )
        };
    let outliers_of = |res: &[(f64, f64)], mask: &[bool], noise: (f64, f64)| -> Vec<usize> {
        res.iter()
            .enumerate()
            .filter(|(i, &(r, mu))| !mask[*i] && r * r > 25.0 * (noise.0 + noise.1 * mu.max(0.0)))
            .map(|(i, _)| i)
            .collect()
    };
    if px.len() >= 4 * MIN_QUARTER {
        let mut quarter = scratch.region_buf();
        quarter.extend(px.iter().step_by(4));
        let qmask = vec![false; quarter.len()];
        let (mut qp, mut qnoise) = (p, noise);
        let (e, c, qfin) = refine(&mut scratch, &quarter, &mut qp, &mut qnoise, &qmask, 1e-3);
        evals += e;
        if c {
            (p, noise) = (qp, qnoise);
        }
        scratch.recycle(qfin);
        scratch.give(quarter);
    }
    let (e, mut converged, mut fin) = refine(&mut scratch, &px, &mut p, &mut noise, &mask, 1e-4);
    evals += e;
    for _round in 0..2 {
        let out = outliers_of(&fin.res, &mask, noise);
        if compact_clusters(&px, &out, 8.0, 48.0)
            .iter()
            .any(|&i| px[i].n > 1.0)
        {
            // Marks among the merged pixels: from here on pixel by pixel, so that
            // what is masked is the marks' own area.
            scratch.give(std::mem::take(&mut px));
            px = region(
                f,
                det,
                p[SG],
                p[QQ].max(0.0).sqrt(),
                [p[4], p[5]],
                1,
                &mut scratch,
            );
            mask = vec![false; px.len()];
            let n = Problem::new(det.pattern, &px, &mut scratch).normal(&p, noise, &mask, true);
            scratch.recycle(std::mem::replace(&mut fin, n));
            evals += 1;
        }
        let out = outliers_of(&fin.res, &mask, noise);
        if !mask_marks(&px, &out, &p, &mut mask) {
            break;
        }
        let (e, c, n) = refine(&mut scratch, &px, &mut p, &mut noise, &mask, 1e-4);
        evals += e;
        converged = c;
        fin = n;
    }
    // The bound under the noise model of the final residuals: the last normal
    // equations were summed under the model of the residuals before them, which
    // differs from it by about its own scatter (or more, where a pass stopped on its
    // first Gauss-Newton step); the information is summed again from the model's
    // values and Jacobians kept with them.
    let final_noise = noise_model_refined(&fin.res, &mask, floor);
    let kept = fisher_under(&px, &fin, &mask, final_noise);
    if kept.is_none() {
        fin = Problem::new(det.pattern, &px, &mut scratch).normal(&p, final_noise, &mask, true);
        evals += 1;
    }
    noise = final_noise;
    let entries = mask.iter().filter(|&&m| !m).count();
    let used: f64 = px
        .iter()
        .zip(&mask)
        .filter(|(_, &m)| !m)
        .map(|(q, _)| q.n)
        .sum();
    let masked = (px.iter().map(|q| q.n).sum::<f64>() - used).round() as usize;
    let chi2_px = chi2_of(&fin.res, &mask, noise) / entries.max(1) as f64;
    let rms = (fin
        .res
        .iter()
        .zip(&mask)
        .filter(|(_, &m)| !m)
        .map(|(r, _)| r.0 * r.0)
        .sum::<f64>()
        / entries.max(1) as f64)
        .sqrt();
    // The prior is not information from the frame: the bound is the frame's alone.
    let mut fisher = kept.unwrap_or_else(|| {
        let mut a = fin.a;
        for k in GAIN0..NP {
            a[(k, k)] -= prior(k);
        }
        a
    });
    for k in GAIN0..NP {
        fisher[(k, k)] += 1e-9 * fisher[(k, k)].abs() + 1e-12;
    }
    let cov = fisher.try_inverse();
    let crlb = match cov {
        Some(c) => [c[(CX, CX)].max(0.0).sqrt(), c[(CY, CY)].max(0.0).sqrt()],
        None => [f64::NAN; 2],
    };
    let inflate = chi2_px.max(1.0).sqrt();
    let pattern = det.pattern;
    scratch.recycle(fin);
    scratch.give(px);
    scratch.put();
    GenericFit {
        pattern,
        x: p[CX],
        y: p[CY],
        theta: p[TH],
        sigma_px: [crlb[0] * inflate, crlb[1] * inflate],
        crlb_px: crlb,
        blur_sigma_px: p[SG],
        pillbox_radius_px: p[QQ].max(0.0).sqrt(),
        line_width_px: match pattern {
            PatternKind::Crosshair => [p[4], p[5]],
            PatternKind::Checker => [f64::NAN; 2],
        },
        levels: match pattern {
            PatternKind::Crosshair => vec![p[6], p[6] + p[7]],
            PatternKind::Checker => vec![p[4], p[5], p[6], p[7]],
        },
        gain_field: [p[8], p[9], p[10], p[11], p[12]],
        noise,
        chi2_per_px: chi2_px,
        rms_dn: rms,
        pixels: used.round() as usize,
        masked,
        iterations: evals,
        converged: converged && crlb[0].is_finite(),
        params: std::array::from_fn(|k| p[k]),
        detection: det.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_avx2_and_the_portable_sums_of_a_block_agree() {
        // A partial block (not a multiple of eight) of deterministic Jacobians.
        let n = 203;
        let mut jt = [[0.0f32; BLOCK]; NP];
        let mut wt = [0.0f32; BLOCK];
        for i in 0..n {
            wt[i] = 0.5 + (i % 7) as f32 * 0.25;
            for (k, row) in jt.iter_mut().enumerate() {
                row[i] = ((i * 31 + k * 17) % 23) as f32 / 11.0 - 1.0;
            }
        }
        let mut portable = [[0.0f64; NP]; NP];
        gram_portable(&jt, &mut wt.clone(), n, &mut portable);
        // By hand in double for the reference.
        for k in 0..NP {
            for l in k..NP {
                let exact: f64 = (0..n)
                    .map(|i| wt[i] as f64 * jt[k][i] as f64 * jt[l][i] as f64)
                    .sum();
                assert!((portable[k][l] - exact).abs() < 1e-4 * (1.0 + exact.abs()));
            }
        }
        if has_avx2_fma() {
            let mut avx = [[0.0f64; NP]; NP];
            // SAFETY: checked just above.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                gram_avx2(&jt, &mut wt.clone(), n, &mut avx)
            };
            for k in 0..NP {
                for l in k..NP {
                    let d = (avx[k][l] - portable[k][l]).abs();
                    assert!(d < 1e-4 * (1.0 + portable[k][l].abs()), "{k} {l}: {d}");
                }
            }
        }
    }
}
