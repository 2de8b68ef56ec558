//! The model-fit refiner: Gauss-Newton on the physical image model.
//!
//! The model is the camera model itself ([`crate::render`]): the display's stripe
//! apertures as shown (the [`Emission`]), blurred by the PSF and integrated exactly
//! over each pixel, times an unknown gain plus an unknown dark offset. The parameters
//! are the stage translation (x, y), the gain and the offset; each step solves the
//! weighted normal equations with weights from the sensor's noise model (shot and
//! read noise, quantisation), so the estimate is the maximum-likelihood one and its
//! covariance reaches the Cramer-Rao bound (see [`crate::crlb`]).
//!
//! The derivatives are analytic: with the LCD square to the camera the image of each
//! stripe row is separable, and shifting a pixel-integrated blurred box by `c`
//! changes it by `Phi((e1-a)/s) - Phi((e1-b)/s) - Phi((e0-a)/s) + Phi((e0-b)/s)`.
//! The rotation is held at its starting value (the paper's method measures it).

use crate::display::Emission;
use crate::locate::ImageView;
use crate::render::{pixel_box, Camera, Pose};
use pixelstage_interfaces::msg::status;

/// Result of a refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Stage pose found.
    pub pose: Pose,
    /// Signal gain relative to the camera model's.
    pub gain: f64,
    /// Dark offset, DN.
    pub offset_dn: f64,
    /// Standard uncertainty of the target's image position (u, v), px, from the
    /// normal equations at the solution.
    pub sigma_px: [f64; 2],
    /// Iterations run.
    pub iterations: u32,
    /// [`status::OK`] or [`status::FIT_FAILED`].
    pub status: pixelstage_interfaces::msg::Status,
    /// Weighted residual per pixel at the solution (about 1 when the model explains
    /// the frame down to its noise; much more when it is not this model's frame).
    pub chi2_per_px: f64,
}

impl Refined {
    /// The largest [`Refined::chi2_per_px`] of a fit that explains the frame: above
    /// it the frame is not this model's (another target, a blur the model lacks).
    pub const CHI2_PER_PX_MAX: f64 = 4.0;

    /// Whether the fit converged and explains the frame down to its noise
    /// ([`Refined::CHI2_PER_PX_MAX`]): then its pose may replace the locator's.
    pub fn explains_frame(&self) -> bool {
        self.status == status::OK && self.chi2_per_px < Self::CHI2_PER_PX_MAX
    }
}

#[inline]
fn phi_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// Change of `pixel_box(u, c - hw, c + hw, s)` per unit shift of c.
#[inline]
fn pixel_box_shift(u: f64, e0: f64, e1: f64, s: f64) -> f64 {
    let (a, b) = (u - 0.5, u + 0.5);
    if s <= 1e-9 {
        let inside = |e: f64| if e > a && e < b { 1.0 } else { 0.0 };
        return inside(e1) - inside(e0);
    }
    phi_cdf((e1 - a) / s) - phi_cdf((e1 - b) / s) - phi_cdf((e0 - a) / s) + phi_cdf((e0 - b) / s)
}

/// Expected image and its derivatives over a region, for an unrotated scene.
#[derive(Debug, Default, Clone)]
pub struct Model {
    /// Region: columns u0..u1, rows v0..v1.
    pub roi: (usize, usize, usize, usize),
    /// Signal above dark, DN, row-major over the region.
    pub mu: Vec<f64>,
    /// d mu / d u (image motion of the target by +1 px along u).
    pub du: Vec<f64>,
    /// d mu / d v.
    pub dv: Vec<f64>,
    xs: Vec<f64>,
    xds: Vec<f64>,
}

impl Model {
    /// Evaluate the model of `em` at `pose` (theta must be 0) over the region that
    /// holds its light.
    pub fn eval(&mut self, cam: &Camera, em: &Emission, pose: &Pose) {
        let s = cam.psf_sigma_px;
        let upx = cam.um_per_px;
        let (cx, cy) = cam.principal_point();
        let hw = 0.5 * em.aperture_w_um / upx;
        let hh = 0.5 * em.aperture_h_um / upx;
        let reach = 6.0 * s + 1.0;
        let cols = em.cols();
        // Region: the lit window and its blur.
        let (mut xa, mut xb, mut ya, mut yb) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (r, &ry) in em.row_y_um.iter().enumerate() {
            for (c, &rx) in em.col_x_um.iter().enumerate() {
                if em.radiance[r * cols + c] != 0.0 {
                    xa = xa.min(rx);
                    xb = xb.max(rx);
                    ya = ya.min(ry);
                    yb = yb.max(ry);
                }
            }
        }
        let (u_lo, v_hi) = cam.project(pose.x_um + xa, pose.y_um + ya);
        let (u_hi, v_lo) = cam.project(pose.x_um + xb, pose.y_um + yb);
        let clip = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
        let u0 = clip((u_lo - hw - reach).floor(), cam.width);
        let u1 = clip((u_hi + hw + reach).ceil() + 1.0, cam.width);
        let v0 = clip((v_lo - hh - reach).floor(), cam.height);
        let v1 = clip((v_hi + hh + reach).ceil() + 1.0, cam.height);
        self.roi = (u0, v0, u1.max(u0), v1.max(v0));
        let (nu, nv) = (u1.saturating_sub(u0), v1.saturating_sub(v0));
        for buf in [&mut self.mu, &mut self.du, &mut self.dv] {
            buf.clear();
            buf.resize(nu * nv, 0.0);
        }
        self.xs.resize(nu, 0.0);
        self.xds.resize(nu, 0.0);
        for (r, &ry) in em.row_y_um.iter().enumerate() {
            let rad = &em.radiance[r * cols..(r + 1) * cols];
            if rad.iter().all(|&v| v == 0.0) {
                continue;
            }
            let vc = cy - (pose.y_um + ry) / upx;
            let va = ((vc - hh - reach).floor().max(v0 as f64)) as usize;
            let vb = ((vc + hh + reach).ceil().min(v1 as f64 - 1.0)).max(0.0) as usize;
            if va > vb || vb < v0 {
                continue;
            }
            // The row's x-profile and its shift derivative over the region.
            self.xs.iter_mut().for_each(|v| *v = 0.0);
            self.xds.iter_mut().for_each(|v| *v = 0.0);
            for (ci, &rv) in rad.iter().enumerate() {
                if rv == 0.0 {
                    continue;
                }
                let uc = cx + (pose.x_um + em.col_x_um[ci]) / upx;
                let a = ((uc - hw - reach).floor().max(u0 as f64)) as usize;
                let b = ((uc + hw + reach).ceil().min(u1 as f64 - 1.0)).max(0.0) as usize;
                for u in a..=b.max(a) {
                    if u >= u1 {
                        break;
                    }
                    let uf = u as f64;
                    self.xs[u - u0] += rv * pixel_box(uf, uc - hw, uc + hw, s);
                    self.xds[u - u0] += rv * pixel_box_shift(uf, uc - hw, uc + hw, s);
                }
            }
            for v in va..=vb {
                let vf = v as f64;
                let y = cam.signal_dn * pixel_box(vf, vc - hh, vc + hh, s);
                let yd = cam.signal_dn * pixel_box_shift(vf, vc - hh, vc + hh, s);
                let o = (v - v0) * nu;
                for i in 0..nu {
                    let (x, xd) = (self.xs[i], self.xds[i]);
                    if x == 0.0 && xd == 0.0 {
                        continue;
                    }
                    self.mu[o + i] += y * x;
                    // Moving the target by +1 px along u shifts every box by +1.
                    self.du[o + i] += y * xd;
                    self.dv[o + i] += yd * x;
                }
            }
        }
    }
}

/// Refine the stage pose from `init` so that the model of `em` best explains `img`.
pub fn refine(
    cam: &Camera,
    em: &Emission,
    img: &ImageView,
    init: Pose,
    model: &mut Model,
) -> Refined {
    refine_with(cam, em, |u, v| img.row(v)[u] as f64, init, model)
}

/// [`refine`] on any image given as `pixel(u, v)` in DN (e.g. an unquantised one).
pub fn refine_with(
    cam: &Camera,
    em: &Emission,
    pixel: impl Fn(usize, usize) -> f64,
    init: Pose,
    model: &mut Model,
) -> Refined {
    let mut pose = Pose {
        theta_rad: 0.0,
        ..init
    };
    let (mut gain, mut offset) = (1.0, cam.black_dn);
    let q = 1.0 / 12.0;
    let read2 = cam.read_noise_dn * cam.read_noise_dn;
    let mut fisher = [[0.0; 4]; 4];
    let mut chi2_px = f64::NAN;
    let mut it = 0;
    let mut ok = false;
    while it < 12 {
        it += 1;
        model.eval(cam, em, &pose);
        let (u0, v0, u1, _) = model.roi;
        let nu = u1 - u0;
        if model.mu.is_empty() {
            break;
        }
        let mut a = [[0.0f64; 4]; 4];
        let mut bvec = [0.0f64; 4];
        let (mut chi2, mut npx) = (0.0, 0.0);
        for (i, &m) in model.mu.iter().enumerate() {
            let (u, v) = (u0 + i % nu, v0 + i / nu);
            let d = pixel(u, v);
            let pred = offset + gain * m;
            let w = 1.0 / (read2 + (gain * m).max(0.0) / cam.gain_e_per_dn + q);
            let j = [gain * model.du[i], gain * model.dv[i], m, 1.0];
            let res = d - pred;
            chi2 += w * res * res;
            npx += 1.0;
            for p in 0..4 {
                bvec[p] += w * j[p] * res;
                for k in 0..4 {
                    a[p][k] += w * j[p] * j[k];
                }
            }
        }
        let Some(delta) = crate::linalg::solve(a, bvec) else {
            break;
        };
        fisher = a;
        chi2_px = chi2 / npx;
        if !delta.iter().all(|v| v.is_finite()) || delta[0].abs() > 5.0 || delta[1].abs() > 5.0 {
            break;
        }
        // +1 px along u is +um_per_px along world x; +1 px along v is -um_per_px in y.
        pose.x_um += delta[0] * cam.um_per_px;
        pose.y_um -= delta[1] * cam.um_per_px;
        gain += delta[2];
        offset += delta[3];
        if delta[0].abs() < 1e-7 && delta[1].abs() < 1e-7 {
            ok = true;
            break;
        }
    }
    let sigma = crate::linalg::inverse_diagonal::<4, 2>(fisher).map(|v| v.max(0.0).sqrt());
    Refined {
        pose,
        gain,
        offset_dn: offset,
        sigma_px: sigma,
        iterations: it,
        status: if ok { status::OK } else { status::FIT_FAILED },
        chi2_per_px: chi2_px,
    }
}

/// [`refine`], restarted where the first fit does not explain the frame: the
/// stripes and the black matrix make the error surface periodic, and the paper's
/// methods can start a stripe (or, where a blended row places the corner between
/// pixels, half a row) away from the truth. The other starts are the neighbouring
/// stripe and half-row offsets; the fit with the smallest residual wins.
pub fn refine_multistart(
    cam: &Camera,
    em: &Emission,
    img: &ImageView,
    init: Pose,
    model: &mut Model,
) -> Refined {
    let first = refine(cam, em, img, init, model);
    if first.explains_frame() {
        return first;
    }
    let px = if em.cols() > 1 {
        em.col_x_um[1] - em.col_x_um[0]
    } else {
        0.0
    };
    let py = if em.rows() > 1 {
        em.row_y_um[1] - em.row_y_um[0]
    } else {
        0.0
    };
    let mut best = first;
    for (sx, sy) in [
        (1.0, 0.0),
        (-1.0, 0.0),
        (0.0, 0.5),
        (0.0, -0.5),
        (1.0, 0.5),
        (1.0, -0.5),
        (-1.0, 0.5),
        (-1.0, -0.5),
    ] {
        let start = Pose {
            x_um: init.x_um + sx * px,
            y_um: init.y_um + sy * py,
            ..init
        };
        let r = refine(cam, em, img, start, model);
        let better = r.status == status::OK
            && (best.status != status::OK || r.chi2_per_px < best.chi2_per_px);
        if better {
            best = r;
            if best.chi2_per_px < Refined::CHI2_PER_PX_MAX {
                break;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Renderer;
    use crate::scene::Scene;
    use pixelstage_interfaces::launch::Launch;

    fn setup() -> (Renderer, Scene) {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        (
            Renderer::new(Camera::from_launch(&l)),
            Scene::from_launch(&l),
        )
    }

    #[test]
    fn model_matches_the_renderer_and_its_derivative_the_difference_quotient() {
        let (mut r, scene) = setup();
        let em = scene.emission(0.0, 0.0);
        let pose = Pose {
            x_um: 7.0,
            y_um: -3.0,
            theta_rad: 0.0,
        };
        let full = r.ideal(&em, &[pose]).to_vec();
        let mut m = Model::default();
        m.eval(&r.cam, &em, &pose);
        let (u0, v0, u1, _) = m.roi;
        let nu = u1 - u0;
        let w = r.cam.width;
        let mut worst = 0.0f64;
        for (i, &v) in m.mu.iter().enumerate() {
            let (u, vv) = (u0 + i % nu, v0 + i / nu);
            worst = worst.max((v - full[vv * w + u] as f64).abs());
        }
        assert!(worst < 1e-3, "model vs renderer: {worst} DN");
        // du by a difference quotient of the model itself.
        let h = 1e-4;
        let mut mp = Model::default();
        mp.eval(
            &r.cam,
            &em,
            &Pose {
                x_um: 7.0 + h * r.cam.um_per_px,
                ..pose
            },
        );
        let worst_d =
            m.du.iter()
                .zip(mp.mu.iter().zip(&m.mu))
                .map(|(d, (a, b))| (d - (a - b) / h).abs())
                .fold(0.0, f64::max);
        assert!(worst_d < 0.05, "du vs difference quotient: {worst_d}");
    }

    #[test]
    fn noise_free_frames_are_fitted_exactly() {
        let (mut r, scene) = setup();
        let em = scene.emission(0.0, 0.0);
        let mut m = Model::default();
        for &(x, y) in &[(0.0, 0.0), (5.3, -9.1), (11.2, 4.4)] {
            let truth = Pose {
                x_um: x,
                y_um: y,
                theta_rad: 0.0,
            };
            let img = r.noise_free_vec(&em, &[truth]);
            let view = ImageView::new(&img, r.cam.width, r.cam.height, r.cam.width).unwrap();
            let init = Pose {
                x_um: x + 4.0,
                y_um: y - 3.0,
                theta_rad: 0.0,
            };
            let f = refine(&r.cam, &em, &view, init, &mut m);
            assert_eq!(f.status, status::OK, "{f:?}");
            // Only the 8-bit rounding of the noise-free frame is left.
            assert!(
                (f.pose.x_um - x).abs() < 0.1 && (f.pose.y_um - y).abs() < 0.1,
                "{f:?}"
            );
            // Unquantised, the fit is exact.
            let mu = r.ideal(&em, &[truth]).to_vec();
            let w = r.cam.width;
            let black = r.cam.black_dn;
            let f = refine_with(
                &r.cam,
                &em,
                |u, v| black + mu[v * w + u] as f64,
                init,
                &mut m,
            );
            assert!(
                (f.pose.x_um - x).abs() < 1e-4 && (f.pose.y_um - y).abs() < 1e-4,
                "{f:?}"
            );
        }
    }
}
