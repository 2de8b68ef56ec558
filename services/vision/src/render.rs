//! What the camera sees of the displayed crosshair (first version).
//!
//! The crosshair is two perpendicular bright bars on a black LCD. Each bar's image is
//! its indicator function blurred by the lens PSF (Gaussian, sigma_psf) and
//! integrated over the pixel, approximated here by one Gaussian of
//! `s = sqrt(sigma_psf^2 + 1/12)` px (the pixel box's variance is 1/12): a bar of
//! width w at normal distance d contributes
//! `0.5 (erf((d + w/2) / (sqrt 2 s)) - erf((d - w/2) / (sqrt 2 s)))`, times the same
//! profile along the bar for its finite length. The two bars combine as a union,
//! `h + v - h v`. Sensor noise is Gaussian with shot (signal / gain) and read
//! variance, then the value is rounded to 8 bits.
//!
//! Every pixel is computed from the pose directly: never by shifting or
//! interpolating another image.

use std::mem::MaybeUninit;

use crate::noise::Gaussian;
use pixelstage_interfaces::launch::Launch;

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
    /// Signal of a lit line, DN above dark.
    pub signal_dn: f64,
    /// Electrons per DN.
    pub gain_e_per_dn: f64,
    /// Read noise, DN rms.
    pub read_noise_dn: f64,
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
        }
    }

    /// The principal point, px: the centre of the frame.
    pub fn principal_point(&self) -> (f64, f64) {
        (
            (self.width as f64 - 1.0) / 2.0,
            (self.height as f64 - 1.0) / 2.0,
        )
    }

    /// Image position, px, of a world point, um (x right, y up; the image's y is down).
    pub fn project(&self, x_um: f64, y_um: f64) -> (f64, f64) {
        let (cx, cy) = self.principal_point();
        (cx + x_um / self.um_per_px, cy - y_um / self.um_per_px)
    }

    /// World point, um, seen at image position (px).
    pub fn unproject(&self, u: f64, v: f64) -> (f64, f64) {
        let (cx, cy) = self.principal_point();
        ((u - cx) * self.um_per_px, -(v - cy) * self.um_per_px)
    }

    /// Effective blur of PSF and pixel integration, px.
    pub fn blur_px(&self) -> f64 {
        (self.psf_sigma_px * self.psf_sigma_px + 1.0 / 12.0).sqrt()
    }
}

/// The crosshair as displayed, um.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crosshair {
    /// Width of the vertical bar (along x), um.
    pub vbar_w_um: f64,
    /// Thickness of the horizontal bar (along y), um.
    pub hbar_w_um: f64,
    /// Half-length of each arm, um.
    pub arm_um: f64,
}

impl Crosshair {
    /// From a launch file's `[display]`.
    pub fn from_launch(l: &Launch) -> Self {
        let d = &l.display;
        Self {
            vbar_w_um: d.line_px as f64 * d.pixel_w_um,
            hbar_w_um: d.line_px as f64 * d.pixel_h_um,
            arm_um: d.arm_px as f64 * d.pixel_w_um,
        }
    }
}

/// Where the target is: its centre in world coordinates and its rotation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    /// Centre, um.
    pub x_um: f64,
    /// Centre, um.
    pub y_um: f64,
    /// Rotation about Z, rad (counter-clockwise seen from the camera's world frame).
    pub theta_rad: f64,
}

/// Blurred box of width `w` centred at 0, evaluated at `d` (all in px;
/// `k = 1 / (sqrt 2 s)` for blur `s`).
#[cfg(test)]
fn blurred_box(d: f64, w: f64, k: f64) -> f64 {
    0.5 * (libm::erf((d + 0.5 * w) * k) - libm::erf((d - 0.5 * w) * k))
}

/// The blurred edge `0.5 (1 + erf(d k))` tabulated every 1/512 px over +-7 s, with
/// linear interpolation between entries (the profile's curvature makes that
/// accurate to 1e-6 of the contrast); 0 and 1 beyond.
#[derive(Debug, Clone)]
struct EdgeTable {
    half: f64,
    step_inv: f64,
    values: Vec<f64>,
}

impl EdgeTable {
    fn new(s: f64) -> Self {
        let s = s.max(1e-3);
        let half = 7.0 * s;
        let step_inv = 512.0;
        let n = (2.0 * half * step_inv).ceil() as usize + 2;
        let k = 1.0 / (std::f64::consts::SQRT_2 * s);
        let values = (0..n)
            .map(|i| 0.5 * (1.0 + libm::erf((i as f64 / step_inv - half) * k)))
            .collect();
        Self {
            half,
            step_inv,
            values,
        }
    }

    #[inline]
    fn edge(&self, d: f64) -> f64 {
        let x = (d + self.half) * self.step_inv;
        if x <= 0.0 {
            return 0.0;
        }
        let i = x as usize;
        if i + 1 >= self.values.len() {
            return 1.0;
        }
        let f = x - i as f64;
        self.values[i] + f * (self.values[i + 1] - self.values[i])
    }

    /// Blurred box of width `w` at `d`.
    #[inline]
    fn boxed(&self, d: f64, w: f64) -> f64 {
        self.edge(d + 0.5 * w) - self.edge(d - 0.5 * w)
    }
}

/// Renders frames of a crosshair; keeps the pieces that do not change per frame.
#[derive(Debug, Clone)]
pub struct Renderer {
    /// The camera.
    pub cam: Camera,
    /// The target.
    pub target: Crosshair,
    edges: EdgeTable,
    /// Background pixel values for each of the noise table's 65 536 deviates.
    background: Vec<u8>,
}

impl Renderer {
    /// A renderer for this camera and target.
    pub fn new(cam: Camera, target: Crosshair) -> Self {
        let edges = EdgeTable::new(cam.blur_px());
        let background = Gaussian::table()
            .iter()
            .map(|&z| quantise(cam.black_dn + cam.read_noise_dn * z as f64))
            .collect();
        Self {
            cam,
            target,
            edges,
            background,
        }
    }

    /// Noise-free normalised intensity (0 = black, 1 = lit) at every pixel, row-major.
    pub fn ideal(&self, pose: &Pose) -> Vec<f64> {
        let mut out = vec![0.0; self.cam.width * self.cam.height];
        self.for_each_lit(pose, |i, v| out[i] = v);
        out
    }

    /// Call `f(index, intensity)` for every pixel whose intensity may be non-zero.
    fn for_each_lit(&self, pose: &Pose, mut f: impl FnMut(usize, f64)) {
        let c = &self.cam;
        let s = c.blur_px();
        let e = &self.edges;
        let (uc, vc) = c.project(pose.x_um, pose.y_um);
        let wv = self.target.vbar_w_um / c.um_per_px;
        let wh = self.target.hbar_w_um / c.um_per_px;
        let arm = self.target.arm_um / c.um_per_px;
        let (sn, cs) = pose.theta_rad.sin_cos();
        // Bounding box of the blurred crosshair.
        let reach = arm + wv.max(wh) + 5.0 * s + 2.0;
        let u0 = ((uc - reach).floor().max(0.0)) as usize;
        let u1 = ((uc + reach).ceil().min(c.width as f64 - 1.0)).max(0.0) as usize;
        let v0 = ((vc - reach).floor().max(0.0)) as usize;
        let v1 = ((vc + reach).ceil().min(c.height as f64 - 1.0)).max(0.0) as usize;
        if uc + reach < 0.0
            || vc + reach < 0.0
            || uc - reach > c.width as f64
            || vc - reach > c.height as f64
        {
            return;
        }
        let margin = 5.0 * s;
        for v in v0..=v1 {
            let dv = v as f64 - vc;
            for u in u0..=u1 {
                let du = u as f64 - uc;
                // Along the horizontal bar (image: right and up for theta > 0) and
                // across it.
                let along = du * cs - dv * sn;
                let across = du * sn + dv * cs;
                let h = if across.abs() < 0.5 * wh + margin && along.abs() < arm + margin {
                    e.boxed(across, wh) * e.boxed(along, 2.0 * arm)
                } else {
                    0.0
                };
                let vv = if along.abs() < 0.5 * wv + margin && across.abs() < arm + margin {
                    e.boxed(along, wv) * e.boxed(across, 2.0 * arm)
                } else {
                    0.0
                };
                let i = h + vv - h * vv;
                if i > 0.0 {
                    f(v * c.width + u, i);
                }
            }
        }
    }

    /// Render a noisy 8-bit frame into `out` (row-major, `stride` bytes a row), writing
    /// every byte once. The noise is drawn from `seed`.
    pub fn render(&self, pose: &Pose, seed: u64, out: &mut [MaybeUninit<u8>], stride: usize) {
        let c = &self.cam;
        assert!(
            stride >= c.width && out.len() >= stride * c.height,
            "frame buffer too small"
        );
        let mut rng = Gaussian::new(seed);
        // Background: dark level with read noise, one table look-up per pixel.
        for row in 0..c.height {
            for px in &mut out[row * stride..row * stride + c.width] {
                px.write(self.background[rng.next_index()]);
            }
            for px in &mut out[row * stride + c.width..(row + 1) * stride] {
                px.write(0);
            }
        }
        // Lit pixels: replace with signal plus shot and read noise.
        let read2 = c.read_noise_dn * c.read_noise_dn;
        self.for_each_lit(pose, |i, v| {
            let (row, col) = (i / c.width, i % c.width);
            let sig = c.signal_dn * v;
            let sigma = (read2 + sig / c.gain_e_per_dn).sqrt();
            let n = rng.sample() as f64;
            out[row * stride + col].write(quantise(c.black_dn + sig + sigma * n));
        });
    }

    /// [`Renderer::render`] into a new buffer (`stride = width`).
    pub fn render_vec(&self, pose: &Pose, seed: u64) -> Vec<u8> {
        let n = self.cam.width * self.cam.height;
        let mut buf: Vec<MaybeUninit<u8>> = Vec::with_capacity(n);
        buf.resize(n, MaybeUninit::uninit());
        self.render(pose, seed, &mut buf, self.cam.width);
        // SAFETY: render wrote every byte of the buffer.
        buf.into_iter()
            .map(|b| unsafe { b.assume_init() })
            .collect()
    }
}

/// Round to the nearest DN and clip to 8 bits.
#[inline]
fn quantise(dn: f64) -> u8 {
    dn.round().clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    fn renderer() -> Renderer {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        Renderer::new(Camera::from_launch(&l), Crosshair::from_launch(&l))
    }

    #[test]
    fn blurred_box_integrates_to_its_width() {
        // The integral over d of the blurred box is w, whatever the blur.
        let k = 1.0 / (std::f64::consts::SQRT_2 * 1.3);
        let sum: f64 = (-4000..4000)
            .map(|i| blurred_box(i as f64 * 0.01, 5.0, k) * 0.01)
            .sum();
        assert!((sum - 5.0).abs() < 1e-6, "{sum}");
        // Deep inside a wide bar the value is 1.
        assert!((blurred_box(0.0, 40.0, k) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn edge_table_matches_erf() {
        let k = 1.0 / (std::f64::consts::SQRT_2 * 1.04);
        let t = EdgeTable::new(1.04);
        for i in -2000..2000 {
            let d = i as f64 * 0.00731;
            let exact = blurred_box(d, 13.1, k);
            assert!((t.boxed(d, 13.1) - exact).abs() < 2e-6, "{d}");
        }
    }

    #[test]
    fn centroid_of_ideal_vertical_bar_is_its_centre() {
        let r = renderer();
        let pose = Pose {
            x_um: 123.4,
            y_um: -56.7,
            theta_rad: 0.0,
        };
        let img = r.ideal(&pose);
        let (uc, vc) = r.cam.project(pose.x_um, pose.y_um);
        // A row through the vertical arm, away from the horizontal bar.
        let row = (vc - 60.0).round() as usize;
        let w = r.cam.width;
        let (mut s, mut sx) = (0.0, 0.0);
        for u in 0..w {
            let v = img[row * w + u];
            s += v;
            sx += v * u as f64;
        }
        assert!((sx / s - uc).abs() < 1e-7, "{} vs {uc}", sx / s);
        // The row integral is the bar width in px.
        assert!(
            (s - r.target.vbar_w_um / r.cam.um_per_px).abs() < 1e-6,
            "{s}"
        );
    }

    #[test]
    fn noise_matches_the_sensor_model() {
        let r = renderer();
        // Far off-frame target: all background.
        let pose = Pose {
            x_um: 1e7,
            y_um: 0.0,
            theta_rad: 0.0,
        };
        let img = r.render_vec(&pose, 7);
        let n = img.len() as f64;
        let mean = img.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = img.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((mean - r.cam.black_dn).abs() < 0.02, "{mean}");
        // Read noise 1 DN plus quantisation (1/12 DN^2).
        assert!((var - (1.0 + 1.0 / 12.0)).abs() < 0.05, "{var}");
    }

    #[test]
    fn same_seed_same_frame() {
        let r = renderer();
        let p = Pose::default();
        assert_eq!(r.render_vec(&p, 3), r.render_vec(&p, 3));
        assert_ne!(r.render_vec(&p, 3), r.render_vec(&p, 4));
    }
}
