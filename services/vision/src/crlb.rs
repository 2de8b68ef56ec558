//! The Cramer-Rao lower bound of target localisation: the smallest covariance any
//! unbiased estimator of the target's position can have on a given frame.
//!
//! For independent Gaussian pixel noise of variance `var_i` around the expected image
//! `mu_i(p)`, the Fisher information of parameters p is
//! `F = sum_i (d mu_i / dp)(d mu_i / dp)^T / var_i`, and `cov >= F^-1`. The parameters
//! are the position (x, y) with the signal gain and the dark offset as nuisance
//! parameters (unknown to the estimator, so they are in F too). The derivatives come
//! from the camera model itself (central differences of the exact rendering), and the
//! variance from its noise model (shot, read, and 1/12 DN^2 of quantisation).
//!
//! For a straight edge this reduces to the closed form of `../shared/REFERENCE.md`:
//! `sigma = (sigma_n / C) sqrt(2 sqrt(pi) s / N)`; the tests check that.

use crate::display::Emission;
use crate::render::{Pose, Renderer};

/// The bound for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// Standard deviation bound of x and y, px.
    pub sigma_px: [f64; 2],
    /// Radial bound `sqrt(var_x + var_y)`, px.
    pub radial_px: f64,
}

/// The bound on the position of `em` seen at `pose` by `r`'s camera. `step_um` is the
/// finite-difference step (0.01 px is plenty for blurred images).
pub fn position_bound(r: &mut Renderer, em: &Emission, pose: &Pose) -> Option<Bound> {
    let cam = r.cam;
    let h = 0.01 * cam.um_per_px;
    let mu = r.ideal(em, &[*pose]).to_vec();
    let shifted = |r: &mut Renderer, dx: f64, dy: f64| {
        let p = Pose {
            x_um: pose.x_um + dx,
            y_um: pose.y_um + dy,
            ..*pose
        };
        r.ideal(em, &[p]).to_vec()
    };
    let (xp, xm) = (shifted(r, h, 0.0), shifted(r, -h, 0.0));
    let (yp, ym) = (shifted(r, 0.0, h), shifted(r, 0.0, -h));
    // Derivatives per px of image motion: world +x is image +u, world +y is image -v.
    let k = cam.um_per_px / (2.0 * h);
    let mut f = [[0.0f64; 4]; 4];
    let q = 1.0 / 12.0;
    for i in 0..mu.len() {
        let m = mu[i] as f64;
        let gu = (xp[i] - xm[i]) as f64 * k;
        let gv = -(yp[i] - ym[i]) as f64 * k;
        if gu == 0.0 && gv == 0.0 && m == 0.0 {
            // A dark pixel still informs the offset.
            let w = 1.0 / (cam.read_noise_dn.powi(2) + q);
            f[3][3] += w;
            continue;
        }
        let var = cam.noise_var_dn2(m) + q;
        // d mu / d gain = mu (relative gain), d mu / d offset = 1.
        let g = [gu, gv, m, 1.0];
        for a in 0..4 {
            for b in 0..4 {
                f[a][b] += g[a] * g[b] / var;
            }
        }
    }
    let [vx, vy] = crate::linalg::inverse_diagonal::<4, 2>(f);
    if !(vx.is_finite() && vy.is_finite()) {
        return None;
    }
    Some(Bound {
        sigma_px: [vx.sqrt(), vy.sqrt()],
        radial_px: (vx + vy).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::display::{DisplayModel, Framebuffer};
    use crate::render::Camera;
    use pixelstage_interfaces::launch::Launch;

    #[test]
    fn straight_edge_matches_the_closed_form() {
        // A long vertical edge: half the window lit. Read noise only (no shot noise),
        // no quantisation term in the closed form, so compare without it.
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let mut cam = Camera::from_launch(&l);
        cam.gain_e_per_dn = 1e12; // no shot noise
        cam.read_noise_dn = 2.0;
        cam.prnu = 0.0;
        cam.dsnu_dn = 0.0;
        let d = DisplayModel {
            fill_x: 1.0,
            fill_y: 1.0,
            ..DisplayModel::default()
        };
        // 40 rows x 30 stripes lit from x = -49 um: a bright band with two long
        // vertical edges (and two short horizontal ones, which inform y only).
        let mut fb = Framebuffer::black(-30, -20, 60, 40);
        for j in -20..20 {
            for k in 0..30 {
                fb.set(k, j, 255);
            }
        }
        let em = Emission::new(&d, &fb);
        let mut r = Renderer::new(cam);
        let b = position_bound(&mut r, &em, &Pose::default()).unwrap();
        // Closed form for x: sigma_n / C * sqrt(2 sqrt(pi) s / N), N = edge length px.
        let c = cam.signal_dn;
        let s = (cam.psf_sigma_px.powi(2) + 1.0 / 12.0).sqrt();
        let n = 2.0 * 40.0 * d.pixel_h_um / cam.um_per_px;
        let sigma_n = (4.0f64 + 1.0 / 12.0).sqrt();
        let closed = sigma_n / c * (2.0 * std::f64::consts::PI.sqrt() * s / n).sqrt();
        let ratio = b.sigma_px[0] / closed;
        // The nuisance parameters and the edge's ends cost a little information.
        assert!(
            (0.95..1.15).contains(&ratio),
            "bound {} vs closed form {closed}",
            b.sigma_px[0]
        );
    }
}
