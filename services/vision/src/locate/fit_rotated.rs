//! The model-fit refiner with the rotation free: Gauss-Newton on the camera model
//! of a rotated scene, fitting translation, rotation, gain and dark offset.
//!
//! The model evaluates the PSF-blurred stripe rectangles exactly at the same
//! Gauss-Legendre nodes per pixel as the renderer's rotated path, with analytic
//! derivatives: at an LCD point p the blurred box is `Phi((e1 - p)/s) - Phi((e0 - p)/s)`,
//! its slope `-(phi((e1 - p)/s) - phi((e0 - p)/s)) / s`; `p = R(-theta)(w - t)` moves
//! by `-R(-theta)` with the stage translation t and by `(p_y, -p_x)` with theta.
//! Phi and phi are tabulated (every 1/256, linear in between: below 1e-6).

use crate::display::Emission;
use crate::linalg::{inverse_diagonal, solve};
use crate::locate::fit::Refined;
use crate::render::{gauss_legendre, Camera, Pose};
use pixelstage_interfaces::msg::status;

/// Phi and phi tabulated on [-9, 9].
struct Tables {
    phi_cdf: Vec<f64>,
    phi_pdf: Vec<f64>,
}

const Z_MAX: f64 = 9.0;
const STEPS: f64 = 256.0;

fn tables() -> &'static Tables {
    static T: std::sync::OnceLock<Tables> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let n = (2.0 * Z_MAX * STEPS) as usize + 2;
        let z = |i: usize| i as f64 / STEPS - Z_MAX;
        Tables {
            phi_cdf: (0..n)
                .map(|i| 0.5 * libm::erfc(-z(i) * std::f64::consts::FRAC_1_SQRT_2))
                .collect(),
            phi_pdf: (0..n)
                .map(|i| (-0.5 * z(i) * z(i)).exp() * 0.398_942_280_401_432_7)
                .collect(),
        }
    })
}

/// (Phi(z), phi(z)).
#[inline]
fn phis(t: &Tables, z: f64) -> (f64, f64) {
    let x = (z + Z_MAX) * STEPS;
    if x <= 0.0 {
        return (0.0, 0.0);
    }
    let i = x as usize;
    if i + 1 >= t.phi_cdf.len() {
        return (1.0, 0.0);
    }
    let f = x - i as f64;
    (
        t.phi_cdf[i] + f * (t.phi_cdf[i + 1] - t.phi_cdf[i]),
        t.phi_pdf[i] + f * (t.phi_pdf[i + 1] - t.phi_pdf[i]),
    )
}

/// Blurred box [c - h, c + h] (sigma s) at p: (value, d value / d p).
#[inline]
fn boxed(t: &Tables, p: f64, c: f64, h: f64, s: f64) -> (f64, f64) {
    let (a1, b1) = phis(t, (c + h - p) / s);
    let (a0, b0) = phis(t, (c - h - p) / s);
    (a1 - a0, -(b1 - b0) / s)
}

/// Refine translation and rotation from `init` so that the model of `em` best
/// explains the image `pixel(u, v)`.
pub fn refine_rotated(
    cam: &Camera,
    em: &Emission,
    pixel: impl Fn(usize, usize) -> f64,
    init: Pose,
) -> Refined {
    let t = tables();
    let nodes = gauss_legendre(cam.quadrature.clamp(1, 6));
    let upx = cam.um_per_px;
    let s = cam.psf_sigma_px * upx;
    let (hw, hh) = (0.5 * em.aperture_w_um, 0.5 * em.aperture_h_um);
    let (cols, rows) = (em.cols(), em.rows());
    let failed = Refined {
        pose: init,
        gain: f64::NAN,
        offset_dn: f64::NAN,
        sigma_px: [f64::NAN; 2],
        iterations: 0,
        status: status::FIT_FAILED,
        chi2_per_px: f64::NAN,
    };
    if cols < 2 || rows < 2 {
        return failed;
    }
    let (px0, py0) = (em.col_x_um[0], em.row_y_um[0]);
    let (pitch_x, pitch_y) = (em.col_x_um[1] - px0, em.row_y_um[1] - py0);
    let reach = 6.0 * s + hw.max(hh);
    let q = 1.0 / 12.0;
    let read2 = cam.read_noise_dn * cam.read_noise_dn;
    let (mut pose, mut gain, mut offset) = (init, 1.0, cam.black_dn);
    let mut last;
    for it in 1..=15 {
        let (sn, cs) = pose.theta_rad.sin_cos();
        // Image region of the window.
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (x, y) in [
            (px0 - reach, py0 - reach),
            (px0 - reach, em.row_y_um[rows - 1] + reach),
            (em.col_x_um[cols - 1] + reach, py0 - reach),
            (em.col_x_um[cols - 1] + reach, em.row_y_um[rows - 1] + reach),
        ] {
            let (wx, wy) = pose.apply(x, y);
            let (u, v) = cam.project(wx, wy);
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
        }
        let ua = u0.floor().max(0.0) as usize;
        let ub = (u1.ceil() as usize).min(cam.width - 1);
        let va = v0.floor().max(0.0) as usize;
        let vb = (v1.ceil() as usize).min(cam.height - 1);
        let mut a = [[0.0f64; 5]; 5];
        let mut bv = [0.0f64; 5];
        let (mut chi2, mut npx) = (0.0, 0.0);
        for v in va..=vb {
            for u in ua..=ub {
                let (wx, wy) = cam.unproject(u as f64, v as f64);
                let (lx, ly) = pose.invert(wx, wy);
                let pr = reach + upx;
                let ca = (((lx - pr - px0) / pitch_x).ceil() as i64).max(0);
                let cb = (((lx + pr - px0) / pitch_x).floor() as i64).min(cols as i64 - 1);
                let ra = (((ly - pr - py0) / pitch_y).ceil() as i64).max(0);
                let rb = (((ly + pr - py0) / pitch_y).floor() as i64).min(rows as i64 - 1);
                let mut mu = [0.0f64; 4]; // value, d/dtx, d/dty, d/dtheta (per um, rad)
                if ca <= cb && ra <= rb {
                    for &(du, wu) in &nodes {
                        for &(dv, wv) in &nodes {
                            let (nx, ny) = cam.unproject(u as f64 + du, v as f64 + dv);
                            let (p_x, p_y) = pose.invert(nx, ny);
                            let (mut g, mut gx, mut gy) = (0.0, 0.0, 0.0);
                            for r in ra..=rb {
                                let (by, dby) = boxed(t, p_y, em.row_y_um[r as usize], hh, s);
                                if by == 0.0 && dby == 0.0 {
                                    continue;
                                }
                                let base = r as usize * cols;
                                let (mut sx, mut dsx) = (0.0, 0.0);
                                for c in ca..=cb {
                                    let rad = em.radiance[base + c as usize];
                                    if rad != 0.0 {
                                        let (bx, dbx) =
                                            boxed(t, p_x, em.col_x_um[c as usize], hw, s);
                                        sx += rad * bx;
                                        dsx += rad * dbx;
                                    }
                                }
                                g += by * sx;
                                gx += by * dsx;
                                gy += dby * sx;
                            }
                            let w = wu * wv;
                            // dp/dt = -R(-theta): columns (-c, s) and (-s, -c).
                            mu[0] += w * g;
                            mu[1] += w * (gx * -cs + gy * sn);
                            mu[2] += w * (gx * -sn + gy * -cs);
                            mu[3] += w * (gx * p_y - gy * p_x);
                        }
                    }
                }
                let m = cam.signal_dn * mu[0];
                let pred = offset + gain * m;
                let d = pixel(u, v);
                let wgt = 1.0 / (read2 + (gain * m).max(0.0) / cam.gain_e_per_dn + q);
                // Parameters: image motion du, dv (px), theta (rad), gain, offset.
                let k = gain * cam.signal_dn;
                let j = [k * mu[1] * upx, -k * mu[2] * upx, k * mu[3], m, 1.0];
                let res = d - pred;
                chi2 += wgt * res * res;
                npx += 1.0;
                for p in 0..5 {
                    bv[p] += wgt * j[p] * res;
                    for qq in 0..5 {
                        a[p][qq] += wgt * j[p] * j[qq];
                    }
                }
            }
        }
        last = a;
        let Some(delta) = solve(a, bv) else {
            return failed;
        };

        if !delta.iter().all(|x| x.is_finite())
            || delta[0].abs() > 5.0
            || delta[1].abs() > 5.0
            || delta[2].abs() > 0.05
        {
            return failed;
        }
        pose.x_um += delta[0] * upx;
        pose.y_um -= delta[1] * upx;
        pose.theta_rad += delta[2];
        gain += delta[3];
        offset += delta[4];
        if delta[0].abs() < 1e-6 && delta[1].abs() < 1e-6 && delta[2].abs() < 1e-8 {
            let sig = inverse_diagonal::<5, 2>(last).map(|v| v.max(0.0).sqrt());
            return Refined {
                pose,
                gain,
                offset_dn: offset,
                sigma_px: sig,
                iterations: it,
                status: status::OK,
                chi2_per_px: chi2 / npx,
            };
        }
    }
    failed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Renderer;
    use crate::scene::Scene;
    use pixelstage_interfaces::launch::Launch;

    #[test]
    fn rotated_noise_free_frame_is_fitted_exactly() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let mut r = Renderer::new(Camera::from_launch(&l));
        let em = Scene::from_launch(&l).emission(0.0, 0.0);
        let truth = Pose {
            x_um: 12.3,
            y_um: -4.5,
            theta_rad: 7f64.to_radians(),
        };
        let mu = r.ideal(&em, &[truth]).to_vec();
        let (w, black) = (r.cam.width, r.cam.black_dn);
        let init = Pose {
            x_um: 12.3 + 15.0,
            y_um: -4.5 - 10.0,
            theta_rad: truth.theta_rad + 0.003,
        };
        let f = refine_rotated(&r.cam, &em, |u, v| black + mu[v * w + u] as f64, init);
        assert_eq!(f.status, status::OK, "{f:?}");
        assert!(
            (f.pose.x_um - truth.x_um).abs() < 2e-3 && (f.pose.y_um - truth.y_um).abs() < 2e-3,
            "{f:?}"
        );
        assert!((f.pose.theta_rad - truth.theta_rad).abs() < 1e-6, "{f:?}");
    }
}
