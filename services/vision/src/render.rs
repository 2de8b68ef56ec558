//! The camera model: what a fixed camera sees of the LCD at a stage pose.
//!
//! - Geometry: thin lens of magnification m = f/Z; one camera pixel sees
//!   `pixel_um / m` um of the LCD. The LCD point p (um) is at `stage + R(theta) p` in
//!   the world (x right, y up); the world point w is imaged at
//!   `(cx + w_x / s, cy - w_y / s)` px with s = um per px and (cx, cy) the frame
//!   centre (the principal point). Pixel (0, 0)'s centre is the origin.
//! - Optics: a Gaussian lens PSF of sigma `psf_sigma_px`.
//! - Pixels: every stripe aperture is a uniformly emitting rectangle; its image is the
//!   rectangle blurred by the PSF and integrated over each pixel's area. With the LCD
//!   square to the camera (theta = 0) this is exact and separable: along x the pixel
//!   value of a box [e0, e1] is `sigma (G((e1-u+1/2)/sigma) - G((e1-u-1/2)/sigma) -
//!   G((e0-u+1/2)/sigma) + G((e0-u-1/2)/sigma))` with `G(z) = z Phi(z) + phi(z)`, and
//!   likewise along y. Rotated, the blurred rectangles are evaluated exactly at the
//!   nodes of an n x n Gauss-Legendre rule over each pixel (supersampling, never
//!   interpolation of a shifted image).
//! - Sensor (EMVA 1288): signal with photo-response non-uniformity (PRNU, a fixed
//!   per-pixel gain), dark level with dark-signal non-uniformity (DSNU, a fixed
//!   per-pixel offset), shot noise of the signal electrons (variance = signal /
//!   gain), read noise, then rounding to 8 bits. The fixed patterns are drawn once per
//!   camera from `fixed_pattern_seed`; the temporal noise per frame from its seed.
//! - Motion blur: the frame is the mean of the images at poses spread over the
//!   exposure.

use std::mem::MaybeUninit;

use pixelstage_interfaces::launch::Launch;

use crate::display::Emission;
use crate::noise::Gaussian;

/// The camera's geometry and sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Object-side pixel size, um/px.
    pub um_per_px: f64,
    /// Lens PSF sigma, px.
    pub psf_sigma_px: f64,
    /// Dark level, DN.
    pub black_dn: f64,
    /// Signal of a pixel wholly covered by emitting aperture at radiance 1, DN.
    pub signal_dn: f64,
    /// Electrons per DN.
    pub gain_e_per_dn: f64,
    /// Read noise, DN rms.
    pub read_noise_dn: f64,
    /// Photo-response non-uniformity, relative rms.
    pub prnu: f64,
    /// Dark-signal non-uniformity, DN rms.
    pub dsnu_dn: f64,
    /// Gauss-Legendre nodes per pixel side for rotated scenes (1 to 6).
    pub quadrature: usize,
    /// Seed of the fixed-pattern noise (the camera's "serial number").
    pub fixed_pattern_seed: u64,
    /// Frames of each kind (dark, flat) the camera averages at start for its
    /// in-camera flat-field correction; 0: none.
    pub flat_field_frames: u32,
}

impl Camera {
    /// From a launch file's `[camera]`.
    pub fn from_launch(l: &Launch) -> Self {
        let c = &l.camera;
        Self {
            width: c.width as usize,
            height: c.height as usize,
            um_per_px: c.um_per_px(),
            psf_sigma_px: c.psf_sigma_px,
            black_dn: c.black_dn,
            signal_dn: c.signal_dn,
            gain_e_per_dn: c.gain_e_per_dn,
            read_noise_dn: c.read_noise_dn,
            prnu: c.prnu,
            dsnu_dn: c.dsnu_dn,
            quadrature: c.quadrature as usize,
            fixed_pattern_seed: c.fixed_pattern_seed,
            flat_field_frames: c.flat_field_frames,
        }
    }

    /// The principal point, px: the centre of the frame.
    pub fn principal_point(&self) -> (f64, f64) {
        (
            (self.width as f64 - 1.0) / 2.0,
            (self.height as f64 - 1.0) / 2.0,
        )
    }

    /// Image position, px, of a world point, um.
    pub fn project(&self, x_um: f64, y_um: f64) -> (f64, f64) {
        let (cx, cy) = self.principal_point();
        (cx + x_um / self.um_per_px, cy - y_um / self.um_per_px)
    }

    /// World point, um, seen at image position (px).
    pub fn unproject(&self, u: f64, v: f64) -> (f64, f64) {
        self.unproject_at(u, v, self.um_per_px)
    }

    /// World point, um, seen at image position (px) with `um_per_px` in place of
    /// the model's magnification (one measured in the frame, from its reference
    /// elements).
    pub fn unproject_at(&self, u: f64, v: f64, um_per_px: f64) -> (f64, f64) {
        let (cx, cy) = self.principal_point();
        ((u - cx) * um_per_px, -(v - cy) * um_per_px)
    }

    /// Temporal noise variance of a pixel with `signal_dn` above dark, DN^2 (shot and
    /// read noise; quantisation adds 1/12).
    pub fn noise_var_dn2(&self, signal_dn: f64) -> f64 {
        self.read_noise_dn * self.read_noise_dn + signal_dn.max(0.0) / self.gain_e_per_dn
    }
}

/// The stage pose: where the LCD is.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    /// Position of the LCD's origin in the world, um.
    pub x_um: f64,
    /// Position of the LCD's origin in the world, um.
    pub y_um: f64,
    /// Rotation of the LCD about its origin, rad (counter-clockwise).
    pub theta_rad: f64,
}

impl Pose {
    /// The stage pose, rotated by `theta_rad`, that puts LCD point `lcd` (um) at
    /// world point `world` (um).
    pub fn placing(lcd: (f64, f64), world: (f64, f64), theta_rad: f64) -> Self {
        let (s, c) = theta_rad.sin_cos();
        Self {
            x_um: world.0 - (c * lcd.0 - s * lcd.1),
            y_um: world.1 - (s * lcd.0 + c * lcd.1),
            theta_rad,
        }
    }

    /// World position of LCD point (x, y) um.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.theta_rad.sin_cos();
        (self.x_um + c * x - s * y, self.y_um + s * x + c * y)
    }

    /// LCD point at world position (x, y) um.
    pub fn invert(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.theta_rad.sin_cos();
        let (dx, dy) = (x - self.x_um, y - self.y_um);
        (c * dx + s * dy, -s * dx + c * dy)
    }
}

/// Standard normal CDF.
#[inline]
fn phi_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// Antiderivative of the standard normal CDF: `z Phi(z) + phi(z)`.
#[inline]
fn g_int(z: f64) -> f64 {
    z * phi_cdf(z) + (-0.5 * z * z).exp() * 0.398_942_280_401_432_7
}

/// A box [e0, e1] (px) blurred by a Gaussian of sigma `s` and integrated over the
/// pixel centred at `u`.
#[inline]
pub fn pixel_box(u: f64, e0: f64, e1: f64, s: f64) -> f64 {
    let (a, b) = (u - 0.5, u + 0.5);
    if s <= 1e-9 {
        return (e1.min(b) - e0.max(a)).max(0.0);
    }
    s * (g_int((e1 - a) / s) - g_int((e1 - b) / s) - g_int((e0 - a) / s) + g_int((e0 - b) / s))
}

/// A box [e0, e1] blurred by a Gaussian of sigma `s`, evaluated at the point `x`.
#[inline]
fn point_box(x: f64, e0: f64, e1: f64, s: f64) -> f64 {
    if s <= 1e-9 {
        return if x >= e0 && x < e1 { 1.0 } else { 0.0 };
    }
    phi_cdf((e1 - x) / s) - phi_cdf((e0 - x) / s)
}

/// Gauss-Legendre nodes and weights on [-1/2, 1/2].
#[allow(clippy::excessive_precision)]
pub(crate) fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let raw: &[(f64, f64)] = match n {
        1 => &[(0.0, 2.0)],
        2 => &[
            (-0.577_350_269_189_625_8, 1.0),
            (0.577_350_269_189_625_8, 1.0),
        ],
        3 => &[
            (-0.774_596_669_241_483_4, 0.555_555_555_555_555_6),
            (0.0, 0.888_888_888_888_888_9),
            (0.774_596_669_241_483_4, 0.555_555_555_555_555_6),
        ],
        4 => &[
            (-0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
            (-0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
            (0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
            (0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
        ],
        5 => &[
            (-0.906_179_845_938_664, 0.236_926_885_056_189_1),
            (-0.538_469_310_105_683, 0.478_628_670_499_366_5),
            (0.0, 0.568_888_888_888_888_9),
            (0.538_469_310_105_683, 0.478_628_670_499_366_5),
            (0.906_179_845_938_664, 0.236_926_885_056_189_1),
        ],
        _ => &[
            (-0.932_469_514_203_152, 0.171_324_492_379_170_3),
            (-0.661_209_386_466_264_5, 0.360_761_573_048_138_6),
            (-0.238_619_186_083_196_9, 0.467_913_934_572_691),
            (0.238_619_186_083_196_9, 0.467_913_934_572_691),
            (0.661_209_386_466_264_5, 0.360_761_573_048_138_6),
            (0.932_469_514_203_152, 0.171_324_492_379_170_3),
        ],
    };
    raw.iter().map(|&(x, w)| (0.5 * x, 0.5 * w)).collect()
}

/// Renders frames: keeps the fixed-pattern maps and scratch buffers, so that a frame
/// in steady state allocates nothing.
#[derive(Debug, Clone)]
pub struct Renderer {
    /// The camera.
    pub cam: Camera,
    /// Per-pixel dark level (black level plus DSNU), DN.
    dark: Vec<f32>,
    /// Per-pixel photo-response gain (1 + PRNU).
    gain: Vec<f32>,
    /// Expected signal above dark, DN, per pixel (scratch).
    signal: Vec<f32>,
    /// Rows of `signal` that may be non-zero (first, one past last).
    dirty: (usize, usize),
    /// Separable-path scratch: x-profiles of recent emission rows (radiances, first
    /// and last pixel, profile), reused when a row repeats (a line's arm).
    profiles: Vec<(Vec<f64>, i64, i64, Vec<f64>)>,
    nodes: Vec<(f64, f64)>,
    /// In-camera flat-field correction, when calibrated: per pixel the measured dark
    /// level and the gain that maps the measured flat response to its mean.
    ffc: Option<(Vec<f32>, Vec<f32>)>,
}

impl Renderer {
    /// A renderer for this camera.
    pub fn new(cam: Camera) -> Self {
        let n = cam.width * cam.height;
        let mut g = Gaussian::new(cam.fixed_pattern_seed ^ 0x5EED_F1ED);
        let dark = (0..n)
            .map(|_| (cam.black_dn + cam.dsnu_dn * g.sample() as f64) as f32)
            .collect();
        let gain = (0..n)
            .map(|_| (1.0 + cam.prnu * g.sample() as f64) as f32)
            .collect();
        let mut r = Self {
            cam,
            dark,
            gain,
            signal: vec![0.0; n],
            dirty: (0, 0),
            profiles: Vec::new(),
            nodes: gauss_legendre(cam.quadrature.clamp(1, 6)),
            ffc: None,
        };
        if cam.flat_field_frames > 0 {
            r.calibrate_flat_field(cam.flat_field_frames);
        }
        r
    }

    /// The camera's flat-field calibration, as a lab does it (EMVA 1288 section 8):
    /// the mean of `frames` dark frames gives each pixel's dark level (black level
    /// and DSNU), the mean of `frames` frames of uniform light at 90 % of the signal
    /// range its response (PRNU); every later frame is corrected in the camera,
    /// `(raw - dark) * mean_response / response + black`, and quantised again. What
    /// remains of the fixed pattern is the calibration's own temporal noise, reduced
    /// by the square root of `frames`.
    pub fn calibrate_flat_field(&mut self, frames: u32) {
        let n = self.cam.width * self.cam.height;
        let mut buf: Vec<MaybeUninit<u8>> = vec![MaybeUninit::uninit(); n];
        self.ffc = None;
        let mut mean = |r: &mut Self, level: f32, base: u64| -> Vec<f32> {
            r.signal.iter_mut().for_each(|s| *s = level);
            r.dirty = (0, r.cam.height);
            let mut acc = vec![0f64; n];
            for k in 0..frames {
                r.expose(base + k as u64, &mut buf, r.cam.width);
                for (a, b) in acc.iter_mut().zip(&buf) {
                    // SAFETY: expose wrote every byte of the buffer.
                    *a += unsafe { b.assume_init() } as f64;
                }
            }
            acc.iter().map(|a| (a / frames as f64) as f32).collect()
        };
        let dark = mean(self, 0.0, 0xDA2C_0000_0000);
        let flat = mean(self, (0.9 * self.cam.signal_dn) as f32, 0xF1A7_0000_0000);
        self.signal.iter_mut().for_each(|s| *s = 0.0);
        let response: Vec<f32> = flat.iter().zip(&dark).map(|(f, d)| f - d).collect();
        let avg = response.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let scale = response
            .iter()
            .map(|&v| {
                if v > 0.0 {
                    (avg / v as f64) as f32
                } else {
                    1.0
                }
            })
            .collect();
        self.ffc = Some((dark, scale));
    }

    /// Expected signal above dark (DN, before PRNU) of `em` seen at the mean of
    /// `poses` (one pose: no motion blur), into the internal buffer; returns it.
    pub fn ideal(&mut self, em: &Emission, poses: &[Pose]) -> &[f32] {
        let (a, b) = self.dirty;
        let wd = self.cam.width;
        if a < b {
            self.signal[a * wd..b * wd]
                .iter_mut()
                .for_each(|v| *v = 0.0);
        }
        self.dirty = (self.cam.height, 0);
        let w = 1.0 / poses.len().max(1) as f64;
        for p in poses {
            // Profiles depend on the pose and the emission's columns.
            self.profiles.iter_mut().for_each(|p| p.0.clear());
            if p.theta_rad == 0.0 {
                self.add_separable(em, p, w);
            } else {
                self.add_rotated(em, p, w);
            }
        }
        &self.signal
    }

    /// Rows `a..b` of `signal` may be non-zero (clamped to the frame).
    fn mark_dirty(&mut self, a: usize, b: usize) {
        let b = b.min(self.cam.height);
        if a < b {
            self.dirty = (self.dirty.0.min(a), self.dirty.1.max(b));
        }
    }

    /// Exact separable rendering of an unrotated scene, scaled by `scale`.
    fn add_separable(&mut self, em: &Emission, pose: &Pose, scale: f64) {
        let c = self.cam;
        let s = c.psf_sigma_px;
        let upx = c.um_per_px;
        let (cx, cy) = c.principal_point();
        let hw = 0.5 * em.aperture_w_um / upx;
        let hh = 0.5 * em.aperture_h_um / upx;
        let reach = 6.0 * s + 1.0;
        let (w, h) = (c.width as i64, c.height as i64);
        let cols = em.cols();
        for (r, &ry) in em.row_y_um.iter().enumerate() {
            let rad = &em.radiance[r * cols..(r + 1) * cols];
            if rad.iter().all(|&v| v == 0.0) {
                continue;
            }
            // This row's image along x: sum of its stripes' pixel-integrated boxes,
            // computed once for each distinct row of radiances.
            let hit = self.profiles.iter().position(|(r, ..)| r.as_slice() == rad);
            let slot = match hit {
                Some(i) => i,
                None => {
                    let span = |ci: usize| {
                        let uc = cx + (pose.x_um + em.col_x_um[ci]) / upx;
                        let a = ((uc - hw - reach).floor() as i64).max(0);
                        let b = ((uc + hw + reach).ceil() as i64).min(w - 1);
                        (uc, a, b)
                    };
                    let (mut u_lo, mut u_hi) = (w, -1i64);
                    for (ci, _) in rad.iter().enumerate().filter(|(_, &v)| v != 0.0) {
                        let (_, a, b) = span(ci);
                        u_lo = u_lo.min(a);
                        u_hi = u_hi.max(b);
                    }
                    let slot = if self.profiles.len() < 4 {
                        self.profiles
                            .push((Vec::new(), 0, -1, vec![0.0; w as usize]));
                        self.profiles.len() - 1
                    } else {
                        // Reuse the least recently filled slot's buffers.
                        self.profiles.rotate_right(1);
                        0
                    };
                    let (key, lo, hi, buf) = &mut self.profiles[slot];
                    key.clear();
                    key.extend_from_slice(rad);
                    (*lo, *hi) = (u_lo, u_hi);
                    if u_lo <= u_hi {
                        buf[u_lo as usize..=u_hi as usize]
                            .iter_mut()
                            .for_each(|v| *v = 0.0);
                        for (ci, &rv) in rad.iter().enumerate().filter(|(_, &v)| v != 0.0) {
                            let (uc, a, b) = span(ci);
                            for u in a..=b {
                                buf[u as usize] += rv * pixel_box(u as f64, uc - hw, uc + hw, s);
                            }
                        }
                    }
                    slot
                }
            };
            let (_, u_lo, u_hi, _) = self.profiles[slot];
            if u_lo > u_hi {
                continue;
            }
            // Spread it over the image rows this emission row reaches.
            let vc = cy - (pose.y_um + ry) / upx;
            let a = ((vc - hh - reach).floor() as i64).max(0);
            let b = ((vc + hh + reach).ceil() as i64).min(h - 1);
            if a > b {
                // The row's image lies wholly above or below the frame (b < 0 would
                // wrap to a huge dirty range as usize).
                continue;
            }
            self.mark_dirty(a as usize, b as usize + 1);
            for v in a..=b {
                let fy = scale * c.signal_dn * pixel_box(v as f64, vc - hh, vc + hh, s);
                if fy == 0.0 {
                    continue;
                }
                let prof = &self.profiles[slot].3;
                let row = &mut self.signal[(v * w) as usize..((v + 1) * w) as usize];
                for u in u_lo..=u_hi {
                    row[u as usize] += (fy * prof[u as usize]) as f32;
                }
            }
        }
    }

    /// Rendering of a rotated scene: the blurred stripe rectangles evaluated exactly at
    /// Gauss-Legendre nodes over each pixel.
    fn add_rotated(&mut self, em: &Emission, pose: &Pose, scale: f64) {
        let c = self.cam;
        let upx = c.um_per_px;
        let s_um = c.psf_sigma_px * upx;
        let (hw, hh) = (0.5 * em.aperture_w_um, 0.5 * em.aperture_h_um);
        let (cols, rows) = (em.cols(), em.rows());
        if cols < 2 || rows < 2 {
            return;
        }
        let pitch_x = em.col_x_um[1] - em.col_x_um[0];
        let pitch_y = em.row_y_um[1] - em.row_y_um[0];
        let reach = 6.0 * s_um + hw.max(hh);
        // Bounding box in the image of the window and its blur.
        let (x0, x1) = (em.col_x_um[0] - reach, em.col_x_um[cols - 1] + reach);
        let (y0, y1) = (em.row_y_um[0] - reach, em.row_y_um[rows - 1] + reach);
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (x, y) in [(x0, y0), (x0, y1), (x1, y0), (x1, y1)] {
            let (wx, wy) = pose.apply(x, y);
            let (u, v) = c.project(wx, wy);
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let ua = (u0.floor() as i64).max(0);
        let ub = (u1.ceil() as i64).min(c.width as i64 - 1);
        let va = (v0.floor() as i64).max(0);
        let vb = (v1.ceil() as i64).min(c.height as i64 - 1);
        if va > vb {
            return;
        }
        self.mark_dirty(va as usize, vb as usize + 1);
        let pix_reach = reach + upx; // a pixel's nodes lie within this of its centre
        let nodes = self.nodes.clone();
        for v in va..=vb {
            for u in ua..=ub {
                let (wx, wy) = c.unproject(u as f64, v as f64);
                let (lx, ly) = pose.invert(wx, wy);
                let ca = (((lx - pix_reach - em.col_x_um[0]) / pitch_x).ceil() as i64).max(0);
                let cb = (((lx + pix_reach - em.col_x_um[0]) / pitch_x).floor() as i64)
                    .min(cols as i64 - 1);
                let ra = (((ly - pix_reach - em.row_y_um[0]) / pitch_y).ceil() as i64).max(0);
                let rb = (((ly + pix_reach - em.row_y_um[0]) / pitch_y).floor() as i64)
                    .min(rows as i64 - 1);
                if ca > cb || ra > rb {
                    continue;
                }
                let lit = (ra..=rb).any(|r| {
                    (ca..=cb).any(|ci| em.radiance[r as usize * cols + ci as usize] != 0.0)
                });
                if !lit {
                    continue;
                }
                let mut acc = 0.0;
                for &(du, wu) in &nodes {
                    for &(dv, wv) in &nodes {
                        let (nx, ny) = c.unproject(u as f64 + du, v as f64 + dv);
                        let (px, py) = pose.invert(nx, ny);
                        let mut val = 0.0;
                        for r in ra..=rb {
                            let gy = point_box(
                                py,
                                em.row_y_um[r as usize] - hh,
                                em.row_y_um[r as usize] + hh,
                                s_um,
                            );
                            if gy == 0.0 {
                                continue;
                            }
                            let rr = r as usize * cols;
                            let mut sx = 0.0;
                            for ci in ca..=cb {
                                let rad = em.radiance[rr + ci as usize];
                                if rad != 0.0 {
                                    let x = em.col_x_um[ci as usize];
                                    sx += rad * point_box(px, x - hw, x + hw, s_um);
                                }
                            }
                            val += gy * sx;
                        }
                        acc += wu * wv * val;
                    }
                }
                let i = (v as usize) * c.width + u as usize;
                self.signal[i] += (scale * c.signal_dn * acc) as f32;
            }
        }
    }

    /// Expose: the signal of the last [`Renderer::ideal`] call through the sensor
    /// (PRNU, DSNU, shot and read noise, 8 bits) into `out`, writing every byte once.
    pub fn expose(&self, seed: u64, out: &mut [MaybeUninit<u8>], stride: usize) {
        let c = &self.cam;
        assert!(
            stride >= c.width && out.len() >= stride * (c.height - 1) + c.width,
            "frame buffer too small"
        );
        let mut rng = Gaussian::new(seed);
        let read = c.read_noise_dn as f32;
        let read2 = read * read;
        let inv_k = (1.0 / c.gain_e_per_dn) as f32;
        let ffc = self.ffc.as_ref().map(|(d, g)| (d.as_slice(), g.as_slice()));
        let black = c.black_dn as f32;
        for row in 0..c.height {
            let o = row * c.width;
            let line = &mut out[row * stride..row * stride + c.width];
            let sig = &self.signal[o..o + c.width];
            let dark = &self.dark[o..o + c.width];
            let gain = &self.gain[o..o + c.width];
            for (x0, px4) in line.chunks_mut(4).enumerate() {
                let z = rng.sample4();
                for (j, px) in px4.iter_mut().enumerate() {
                    let x = 4 * x0 + j;
                    let s = sig[x];
                    let dn = if s == 0.0 {
                        dark[x] + read * z[j]
                    } else {
                        let sg = s * gain[x];
                        dark[x] + sg + (read2 + sg * inv_k).sqrt() * z[j]
                    };
                    // Round half up; the cast saturates to 0..=255 (and avoids a libm call).
                    let q = (dn + 0.5) as u8;
                    match ffc {
                        Some((d, g)) => {
                            let v = (q as f32 - d[o + x]) * g[o + x] + black;
                            px.write((v + 0.5) as u8);
                        }
                        None => {
                            px.write(q);
                        }
                    }
                }
            }
            if stride > c.width && row + 1 < c.height {
                for px in &mut out[row * stride + c.width..(row + 1) * stride] {
                    px.write(0);
                }
            }
        }
    }

    /// Render and expose into a new buffer (`stride = width`).
    pub fn render_vec(&mut self, em: &Emission, poses: &[Pose], seed: u64) -> Vec<u8> {
        self.ideal(em, poses);
        let n = self.cam.width * self.cam.height;
        let mut buf: Vec<MaybeUninit<u8>> = vec![MaybeUninit::uninit(); n];
        self.expose(seed, &mut buf, self.cam.width);
        // SAFETY: expose wrote every byte of the buffer.
        buf.into_iter()
            .map(|b| unsafe { b.assume_init() })
            .collect()
    }

    /// The noise-free 8-bit frame (dark level plus signal, no fixed pattern), rounded.
    pub fn noise_free_vec(&mut self, em: &Emission, poses: &[Pose]) -> Vec<u8> {
        let black = self.cam.black_dn as f32;
        self.ideal(em, poses)
            .iter()
            .map(|&s| (black + s).round().clamp(0.0, 255.0) as u8)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::display::{DisplayModel, Framebuffer};

    fn camera() -> Camera {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        Camera::from_launch(&l)
    }

    /// The default launch file with `key = ...` of `[section]` set to `value`.
    fn launch_with(section: &str, key: &str, value: &str) -> Launch {
        let mut current = "";
        let mut found = false;
        let text: Vec<String> = Launch::DEFAULT_TEXT
            .lines()
            .map(|line| {
                let t = line.trim_start();
                if let Some(rest) = t.strip_prefix('[') {
                    current = rest.split(']').next().unwrap_or("");
                } else if current == section && t.split('=').next().is_some_and(|k| k.trim() == key)
                {
                    found = true;
                    return format!("{key} = {value}");
                }
                line.to_string()
            })
            .collect();
        assert!(found, "no {section}.{key} in the default launch file");
        Launch::parse(&text.join("\n"), "sim.toml").expect("a launch-valid value")
    }

    /// Frames of launch `l`, built as the camera process builds them (renderer from
    /// `[camera]`, emission from `[display]`), the target shown at `at` (um on the
    /// LCD) and the stage at each of `poses` in turn.
    fn render_frames(l: &Launch, at: (f64, f64), poses: &[Pose]) {
        let mut r = Renderer::new(Camera::from_launch(l));
        let em = crate::scene::Scene::from_launch(l).emission(at.0, at.1);
        let (w, h) = (r.cam.width, r.cam.height);
        let mut buf = vec![MaybeUninit::<u8>::uninit(); w * h];
        for (k, p) in poses.iter().enumerate() {
            r.ideal(&em, std::slice::from_ref(p));
            r.expose(k as u64, &mut buf, w);
        }
        // Blurred over the exposure: the first two poses at once.
        let img = r.render_vec(&em, &poses[..2], 0);
        assert_eq!(img.len(), w * h);
    }

    /// Stage poses that put the target at the frame's centre, on each edge, far
    /// outside it, and rotated across an edge.
    fn hostile_poses(l: &Launch, at: (f64, f64)) -> Vec<Pose> {
        let cam = Camera::from_launch(l);
        let (fw, fh) = (
            cam.width as f64 * cam.um_per_px,
            cam.height as f64 * cam.um_per_px,
        );
        let mut v: Vec<Pose> = [
            (0.0, 0.0),
            (0.5, 0.0),
            (-0.5, 0.0),
            (0.0, 0.5),
            (0.0, -0.5),
            (0.45, -0.45),
            (3.0, 3.0),
            (-3.0, -3.0),
        ]
        .into_iter()
        .map(|(fx, fy)| Pose::placing(at, (fx * fw, fy * fh), 0.0))
        .collect();
        // Rotated (the quadrature path, about 0.1 s a frame): across an edge.
        v.push(Pose::placing(at, (0.0, 0.5 * fh), -0.02));
        v
    }

    /// Render the default launch file with each (section, key, value) edit alone.
    fn renders_with(edits: &[(&str, &str, &str)]) {
        for &(section, key, value) in edits {
            let l = launch_with(section, key, value);
            let at = (0.0, 0.0);
            render_frames(&l, at, &hostile_poses(&l, at));
        }
    }

    #[test]
    fn long_crosshair_arms_render_without_panicking() {
        // Regression: `[display] arm_px = 20` (and up) panicked in `ideal` ("range
        // end index 18446744073709547136 out of range"): an emission row wholly above
        // the frame made the dirty rows' end (-1 + 1) as usize wrap.
        renders_with(&[
            ("display", "arm_px", "20"),
            ("display", "arm_px", "64"),
            ("display", "ref_offset_px", "40"),
        ]);
    }

    #[test]
    fn short_and_narrow_frames_render_without_panicking() {
        // Regression: `[camera] height = 200` panicked like `arm_px = 20`.
        renders_with(&[
            ("camera", "height", "200"),
            ("camera", "height", "16"),
            ("camera", "width", "16"),
        ]);
        let mut l = launch_with("camera", "height", "200");
        l.display.pattern = pixelstage_interfaces::launch::PatternKind::Checker;
        let at = (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0);
        render_frames(&l, at, &hostile_poses(&l, at));
    }

    #[test]
    fn pixel_box_integrates_to_the_box_width_and_matches_quadrature() {
        let (e0, e1, s) = (3.3, 7.9, 1.2);
        let total: f64 = (-20..30).map(|u| pixel_box(u as f64, e0, e1, s)).sum();
        assert!((total - (e1 - e0)).abs() < 1e-12, "{total}");
        // Against brute-force integration of the point-blurred box over the pixel.
        let u = 7.0;
        let n = 20_000;
        let brute: f64 = (0..n)
            .map(|i| point_box(u - 0.5 + (i as f64 + 0.5) / n as f64, e0, e1, s))
            .sum::<f64>()
            / n as f64;
        assert!((pixel_box(u, e0, e1, s) - brute).abs() < 1e-9);
        // No blur: the overlap.
        assert!((pixel_box(3.0, 3.3, 7.9, 0.0) - 0.2).abs() < 1e-12);
    }

    fn one_pixel_scene() -> Emission {
        let d = DisplayModel::default();
        let mut fb = Framebuffer::black(-6, -2, 15, 5);
        fb.set_pixel(0, 0, 255);
        Emission::new(&d, &fb)
    }

    #[test]
    fn total_signal_is_the_emitting_area_times_the_signal() {
        let mut r = Renderer::new(camera());
        let em = one_pixel_scene();
        let sig: f64 = r
            .ideal(&em, &[Pose::default()])
            .iter()
            .map(|&v| v as f64)
            .sum();
        let upx = r.cam.um_per_px;
        let area_px = 3.0 * em.aperture_w_um * em.aperture_h_um / (upx * upx);
        assert!(
            (sig / r.cam.signal_dn - area_px).abs() < 1e-3 * area_px,
            "{sig}"
        );
    }

    #[test]
    fn image_centroid_is_the_emission_centroid() {
        let mut r = Renderer::new(camera());
        let em = one_pixel_scene();
        let pose = Pose {
            x_um: 37.7,
            y_um: -12.3,
            theta_rad: 0.0,
        };
        let img = r.ideal(&em, &[pose]).to_vec();
        let w = r.cam.width;
        let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
        for (i, &v) in img.iter().enumerate() {
            let v = v as f64;
            s += v;
            su += v * (i % w) as f64;
            sv += v * (i / w) as f64;
        }
        let (u, v) = r.cam.project(pose.x_um, pose.y_um);
        assert!(
            (su / s - u).abs() < 1e-4 && (sv / s - v).abs() < 1e-4,
            "({}, {}) vs ({u}, {v})",
            su / s,
            sv / s
        );
    }

    #[test]
    fn placing_puts_the_lcd_point_where_asked() {
        let p = Pose::placing((30.0, -40.0), (5.0, 6.0), 0.3);
        let (x, y) = p.apply(30.0, -40.0);
        assert!((x - 5.0).abs() < 1e-12 && (y - 6.0).abs() < 1e-12);
    }

    #[test]
    fn motion_blur_is_the_mean_over_the_exposure() {
        let mut r = Renderer::new(camera());
        let em = one_pixel_scene();
        let (a, b) = (
            Pose {
                x_um: 0.0,
                ..Pose::default()
            },
            Pose {
                x_um: 44.8,
                ..Pose::default()
            },
        );
        let blurred = r.ideal(&em, &[a, b]).to_vec();
        let ia = r.ideal(&em, &[a]).to_vec();
        let ib = r.ideal(&em, &[b]).to_vec();
        let worst = blurred
            .iter()
            .zip(ia.iter().zip(&ib))
            .map(|(m, (x, y))| (m - 0.5 * (x + y)).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{worst}");
    }

    #[test]
    fn rotated_path_agrees_with_the_exact_separable_one_at_small_angle() {
        let mut r = Renderer::new(camera());
        let em = one_pixel_scene();
        let a = r
            .ideal(
                &em,
                &[Pose {
                    x_um: 5.0,
                    y_um: 3.0,
                    theta_rad: 0.0,
                }],
            )
            .to_vec();
        let b = r
            .ideal(
                &em,
                &[Pose {
                    x_um: 5.0,
                    y_um: 3.0,
                    theta_rad: 1e-12,
                }],
            )
            .to_vec();
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-3 * r.cam.signal_dn as f32, "worst {worst} DN");
    }

    #[test]
    fn noise_matches_the_emva_model() {
        let mut cam = camera();
        cam.prnu = 0.0;
        cam.dsnu_dn = 0.0;
        let mut r = Renderer::new(cam);
        let em = Emission::new(&DisplayModel::default(), &Framebuffer::black(0, 0, 3, 3));
        let img = r.render_vec(&em, &[Pose::default()], 7);
        let n = img.len() as f64;
        let mean = img.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = img.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((mean - cam.black_dn).abs() < 0.02, "{mean}");
        assert!((var - (1.0 + 1.0 / 12.0)).abs() < 0.05, "{var}");
    }

    #[test]
    fn dsnu_is_fixed_from_frame_to_frame() {
        let mut cam = camera();
        cam.read_noise_dn = 0.0;
        cam.dsnu_dn = 2.0;
        let mut r = Renderer::new(cam);
        let em = Emission::new(&DisplayModel::default(), &Framebuffer::black(0, 0, 3, 3));
        let a = r.render_vec(&em, &[Pose::default()], 1);
        let b = r.render_vec(&em, &[Pose::default()], 2);
        assert_eq!(a, b);
        let n = a.len() as f64;
        let mean = a.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = a.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((var - 4.0 - 1.0 / 12.0).abs() < 0.2, "{var}");
    }

    #[test]
    fn same_seed_same_frame() {
        let mut r = Renderer::new(camera());
        let em = one_pixel_scene();
        let p = [Pose::default()];
        assert_eq!(r.render_vec(&em, &p, 3), r.render_vec(&em, &p, 3));
        assert_ne!(r.render_vec(&em, &p, 3), r.render_vec(&em, &p, 4));
    }

    #[test]
    fn flat_field_correction_removes_most_of_the_fixed_pattern() {
        // A strong fixed pattern (PRNU 3 %, DSNU 2 DN) on a lit crosshair: the mean of
        // many frames minus the noise-free frame is the fixed pattern (plus what is
        // left of the temporal noise). The camera's flat-field correction from 200
        // frames of each kind must remove most of it.
        let mut cam = camera();
        cam.width = 96;
        cam.height = 96;
        cam.prnu = 0.03;
        cam.dsnu_dn = 2.0;
        let d = DisplayModel::default();
        let mut fb = Framebuffer::black(-6, -2, 12, 4);
        for k in -6..6 {
            for j in -2..2 {
                fb.set(k, j, 200);
            }
        }
        let em = Emission::new(&d, &fb);
        let p = [Pose::default()];
        let pattern_rms = |r: &mut Renderer| {
            let truth: Vec<f64> = {
                let black = r.cam.black_dn;
                r.ideal(&em, &p).iter().map(|&s| black + s as f64).collect()
            };
            let frames = 200;
            let mut acc = vec![0.0; truth.len()];
            for k in 0..frames {
                for (a, v) in acc.iter_mut().zip(r.render_vec(&em, &p, 1000 + k)) {
                    *a += v as f64 / frames as f64;
                }
            }
            let e2: f64 = acc.iter().zip(&truth).map(|(a, t)| (a - t).powi(2)).sum();
            (e2 / truth.len() as f64).sqrt()
        };
        let raw = pattern_rms(&mut Renderer::new(cam));
        cam.flat_field_frames = 200;
        let corrected = pattern_rms(&mut Renderer::new(cam));
        assert!(raw > 1.5, "fixed pattern {raw} DN rms");
        assert!(
            corrected < raw / 3.0,
            "raw {raw} DN, corrected {corrected} DN"
        );
    }
}
