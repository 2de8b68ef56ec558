//! The checkered-pattern locator, the paper's method (section 4.2): the Prewitt
//! gradient finds the edges coarsely; across each edge a 1D Gaussian fitted to the
//! gradient magnitude gives the fine edge point (its mean); two lines constrained
//! perpendicular are fitted to the two sets of points; the corner is their
//! intersection.
//!
//! The coarse corner is where the pattern is most saddle-like:
//! `|I(-d,-d) + I(+d,+d) - I(+d,-d) - I(-d,+d)|` at diagonal offsets d is largest at
//! the corner of a checker (whichever diagonal is bright).

use super::lines::fit_perpendicular_nr;
use super::{histogram_stats, Found, ImageView};

use pixelstage_interfaces::msg::status;

/// Tracking state of the checker locator.
#[derive(Debug, Clone, Default)]
pub struct CheckerLocator {
    track: Option<(f64, f64, f64)>,
    vpts: Vec<(f64, f64)>,
    hpts: Vec<(f64, f64)>,
}

/// Prewitt gradient along x at (x, y): (right column - left column) over three rows.
#[inline]
fn prewitt_x(img: &ImageView, x: usize, y: usize) -> f64 {
    let mut s = 0.0;
    for yy in y - 1..=y + 1 {
        let r = img.row(yy);
        s += r[x + 1] as f64 - r[x - 1] as f64;
    }
    s
}

/// Prewitt gradient along y at (x, y).
#[inline]
fn prewitt_y(img: &ImageView, x: usize, y: usize) -> f64 {
    let (a, b) = (img.row(y - 1), img.row(y + 1));
    let mut s = 0.0;
    for xx in x - 1..=x + 1 {
        s += b[xx] as f64 - a[xx] as f64;
    }
    s
}

/// Mean of a Gaussian through three samples at -1, 0, +1 (the log-parabola vertex);
/// None unless the middle one is a strict positive maximum.
fn gauss3(gm: f64, g0: f64, gp: f64) -> Option<f64> {
    if !(g0 > gm && g0 > gp && gm > 0.0 && gp > 0.0) {
        return None;
    }
    let (lm, l0, lp) = (gm.ln(), g0.ln(), gp.ln());
    let den = lm - 2.0 * l0 + lp;
    (den < 0.0).then(|| 0.5 * (lm - lp) / den)
}

impl CheckerLocator {
    /// A locator with no track.
    pub fn new() -> Self {
        Self::default()
    }

    /// Move the track by (dx, dy) px (the display moved the target).
    pub fn shift_track(&mut self, dx_px: f64, dy_px: f64) {
        if let Some(t) = &mut self.track {
            t.0 += dx_px;
            t.1 += dy_px;
        }
    }

    /// Locate the checker's corner in `img`.
    pub fn locate(&mut self, img: &ImageView) -> Found {
        let start = self.track.or_else(|| coarse(img).map(|(x, y)| (x, y, 0.0)));
        let Some((x0, y0, b0)) = start else {
            return Found::failed(status::NOT_FOUND);
        };
        let r = self.refine(img, x0, y0, b0);
        if r.ok() {
            self.track = Some((r.x_px, r.y_px, r.theta_rad.tan()));
        } else if self.track.take().is_some() {
            if let Some((x, y)) = coarse(img) {
                let r = self.refine(img, x, y, 0.0);
                if r.ok() {
                    self.track = Some((r.x_px, r.y_px, r.theta_rad.tan()));
                }
                return r;
            }
        }
        r
    }

    fn refine(&mut self, img: &ImageView, x0: f64, y0: f64, b0: f64) -> Found {
        let (mut x, mut y, mut b) = (x0, y0, b0);
        let mut out = Found::failed(status::FIT_FAILED);
        // Reach out progressively, so that the angle found close to the corner guides
        // the search further out (the checker may be rotated by up to 30 degrees).
        // The first pass searches widely: the coarse corner is only good to the
        // saddle offset's plateau.
        for (reach, search) in [(24.0, 12), (30.0, 4), (50.0, 4), (50.0, 4)] {
            self.collect(img, x, y, b, reach, search);
            let Some((f, _)) = fit_perpendicular_nr(&self.vpts, &self.hpts, x, y) else {
                return Found::failed(if self.vpts.len() + self.hpts.len() < 8 {
                    status::LOW_CONTRAST
                } else {
                    status::FIT_FAILED
                });
            };
            (x, y, b) = (f.x, f.y, f.b);
            out = Found::from_fit(&f, self.vpts.len() + self.hpts.len(), 0.0);
        }
        out
    }

    /// Fine edge points along rows (the vertical edge) and columns (the horizontal).
    /// A cross-section counts if its gradient peak is at least 40 % of the median peak
    /// (the stripes and the black matrix inside the areas make weaker ones).
    fn collect(&mut self, img: &ImageView, x0: f64, y0: f64, b: f64, reach: f64, search: isize) {
        self.vpts.clear();
        self.hpts.clear();
        let mut vpk: Vec<f64> = Vec::new();
        let mut hpk: Vec<f64> = Vec::new();
        let (w, h) = (img.width as f64, img.height as f64);
        // The corner itself (both edges there) and the coarse corner's uncertainty.
        let keep_out = 2.0 + search as f64;
        for d in (keep_out as i64)..(reach as i64) {
            for dir in [-1.0, 1.0] {
                let yy = y0 + dir * d as f64;
                let xc = x0 + b * (yy - y0);
                let (yi, xi) = (yy.round() as isize, xc.round() as isize);
                if yi < 2
                    || yi as f64 >= h - 2.0
                    || xi - search < 2
                    || (xi + search) as f64 >= w - 2.0
                {
                    continue;
                }
                let g = |x: isize| prewitt_x(img, x as usize, yi as usize).abs();
                if let Some((x, peak)) = edge_point(g, xi, search) {
                    self.vpts.push((yi as f64, x));
                    vpk.push(peak);
                }
            }
            for dir in [-1.0, 1.0] {
                let xx = x0 + dir * d as f64;
                let yc = y0 - b * (xx - x0);
                let (xi, yi) = (xx.round() as isize, yc.round() as isize);
                if xi < 2
                    || xi as f64 >= w - 2.0
                    || yi - search < 2
                    || (yi + search) as f64 >= h - 2.0
                {
                    continue;
                }
                let g = |y: isize| prewitt_y(img, xi as usize, y as usize).abs();
                if let Some((y, peak)) = edge_point(g, yi, search) {
                    self.hpts.push((xi as f64, y));
                    hpk.push(peak);
                }
            }
        }
        keep_strong(&mut self.vpts, &vpk);
        keep_strong(&mut self.hpts, &hpk);
    }
}

/// The fine edge point across one section: the strongest gradient `g` within
/// `search` of `centre`, refined by a Gaussian through it and its neighbours;
/// returns (position, peak gradient).
fn edge_point(g: impl Fn(isize) -> f64, centre: isize, search: isize) -> Option<(f64, f64)> {
    let p = (centre - search..=centre + search).max_by(|&a, &c| g(a).total_cmp(&g(c)))?;
    let peak = g(p);
    if peak <= 1.0 {
        return None;
    }
    gauss3(g(p - 1), peak, g(p + 1)).map(|d| (p as f64 + d, peak))
}

/// Keep the points whose peak is at least 40 % of the median peak.
fn keep_strong(pts: &mut Vec<(f64, f64)>, peaks: &[f64]) {
    if peaks.is_empty() {
        return;
    }
    let mut sorted = peaks.to_vec();
    sorted.sort_by(f64::total_cmp);
    let thr = 0.4 * sorted[sorted.len() / 2];
    let mut i = 0;
    pts.retain(|_| {
        let keep = peaks[i] >= thr;
        i += 1;
        keep
    });
}

/// The most saddle-like point of the frame (searched every 2 px with d = 16 px, then
/// every pixel around the best), or None if nothing stands out of the noise. The
/// offset reaches past the LCD pixel row and stripe column at the corner, whose
/// intermediate codes place the corner between pixels.
fn coarse(img: &ImageView) -> Option<(f64, f64)> {
    let d = 16usize;
    let (w, h) = (img.width, img.height);
    if w < 4 * d || h < 4 * d {
        return None;
    }
    let at = |x: usize, y: usize| img.row(y)[x] as f64;
    let saddle = |x: usize, y: usize| {
        (at(x - d, y - d) + at(x + d, y + d) - at(x + d, y - d) - at(x - d, y + d)).abs()
    };
    let mut best = (0.0, d, d);
    for y in (d..h - d).step_by(2) {
        for x in (d..w - d).step_by(2) {
            let s = saddle(x, y);
            if s > best.0 {
                best = (s, x, y);
            }
        }
    }
    // The response is flat over a plateau about the corner (the offset is larger
    // than the blur): take the centroid of the plateau.
    let (peak, bx, by) = best;
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in by.saturating_sub(d).max(d)..(by + d + 1).min(h - d) {
        for x in bx.saturating_sub(d).max(d)..(bx + d + 1).min(w - d) {
            let s = saddle(x, y);
            if s > 0.9 * peak {
                sw += s;
                sx += s * x as f64;
                sy += s * y as f64;
            }
        }
    }
    let fine = (peak, sx / sw, sy / sw);
    let roi = img.clip(0.0, 0.0, w as f64, h as f64);
    let (_, _, noise) = histogram_stats(img, roi)?;
    // Four pixels' noise: a saddle must exceed it many times over.
    (fine.0 > 20.0 * noise * 2.0 && sw > 0.0).then_some((fine.1, fine.2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Camera, Pose, Renderer};
    use crate::scene::Scene;
    use pixelstage_interfaces::launch::{Launch, PatternKind};

    fn setup() -> (Renderer, Scene, (f64, f64)) {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.display.pattern = PatternKind::Checker;
        // The corner on a stripe and row boundary.
        let at = (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0);
        (
            Renderer::new(Camera::from_launch(&l)),
            Scene::from_launch(&l),
            at,
        )
    }

    #[test]
    fn gaussian_through_three_points_finds_its_mean() {
        let g = |x: f64| (-(x - 0.3f64).powi(2) / 2.0).exp();
        let m = gauss3(g(-1.0), g(0.0), g(1.0)).unwrap();
        assert!((m - 0.3).abs() < 1e-12, "{m}");
    }

    #[test]
    fn finds_the_corner_of_rendered_checkers() {
        let (mut r, scene, at) = setup();
        let em = scene.emission(at.0, at.1);
        let mut worst: f64 = 0.0;
        for k in 0..10 {
            let pose = Pose {
                x_um: 3.1 * k as f64 - at.0,
                y_um: -1.7 * k as f64 - at.1,
                theta_rad: 0.0,
            };
            let img = r.render_vec(&em, &[pose], k);
            let view = ImageView::new(&img, r.cam.width, r.cam.height, r.cam.width).unwrap();
            let f = CheckerLocator::new().locate(&view);
            assert!(f.ok(), "frame {k}: {f:?}");
            let (u, v) = r.cam.project(3.1 * k as f64, -1.7 * k as f64);
            worst = worst.max((f.x_px - u).abs().max((f.y_px - v).abs()));
        }
        assert!(worst < 0.1, "worst {worst} px");
    }

    #[test]
    fn rotated_checker_gives_its_angle() {
        let (mut r, scene, at) = setup();
        let em = scene.emission(at.0, at.1);
        let th = 20f64.to_radians();
        let (s, c) = th.sin_cos();
        let pose = Pose {
            x_um: -(c * at.0 - s * at.1),
            y_um: -(s * at.0 + c * at.1),
            theta_rad: th,
        };
        let img = r.render_vec(&em, &[pose], 1);
        let view = ImageView::new(&img, r.cam.width, r.cam.height, r.cam.width).unwrap();
        let f = CheckerLocator::new().locate(&view);
        assert!(f.ok(), "{f:?}");
        let (u, v) = r.cam.project(0.0, 0.0);
        assert!(
            (f.x_px - u).abs() < 0.2 && (f.y_px - v).abs() < 0.2,
            "{f:?} vs ({u}, {v})"
        );
        assert!(
            (f.theta_rad - th).abs() < 5e-3,
            "theta {}",
            f.theta_rad.to_degrees()
        );
    }

    #[test]
    fn corner_between_lcd_pixels_is_found() {
        // Display target at (0, 0): the corner is mid-row and mid-stripe, issued by
        // intermediate codes in the boundary row and column.
        let (mut r, scene, _) = setup();
        let em = scene.emission(0.0, 0.0);
        let img = r.render_vec(&em, &[Pose::default()], 1);
        let view = ImageView::new(&img, r.cam.width, r.cam.height, r.cam.width).unwrap();
        let f = CheckerLocator::new().locate(&view);
        let (u, v) = r.cam.project(0.0, 0.0);
        // The paper's 3-point Gaussian takes one of the two half steps of the blended
        // row or column: within half an LCD pixel (6.5 px here); the model fit, which
        // knows the blend, then finds the corner.
        let half_lcd_px = 0.5 * 292.0 / r.cam.um_per_px + 0.5;
        assert!(
            f.ok() && (f.x_px - u).abs() < half_lcd_px && (f.y_px - v).abs() < half_lcd_px,
            "{f:?} vs ({u}, {v})"
        );
        let (wx, wy) = r.cam.unproject(f.x_px, f.y_px);
        let mut model = crate::locate::fit::Model::default();
        let init = Pose {
            x_um: wx,
            y_um: wy,
            theta_rad: 0.0,
        };
        let rf = crate::locate::fit::refine(&r.cam, &em, &view, init, &mut model);
        let (x, y) = r.cam.project(rf.pose.x_um, rf.pose.y_um);
        assert!(
            (x - u).abs() < 0.01 && (y - v).abs() < 0.01,
            "fit: ({x}, {y}) vs ({u}, {v}): {rf:?}"
        );
    }

    #[test]
    fn corners_placed_between_stripes_are_found_by_the_restarted_fit() {
        // The display moves the corner by intensity of the boundary stripe; the
        // paper's method may land a stripe off; the fit restarted a stripe either
        // side finds it.
        let (mut r, scene, _) = setup();
        let mut model = crate::locate::fit::Model::default();
        for x in [-23.0f64, -73.0, -173.0] {
            let em = scene.emission(x, 0.0);
            let pose = Pose {
                x_um: -x + 1.0,
                y_um: 0.5,
                theta_rad: 0.0,
            };
            let img = r.render_vec(&em, &[pose], 3);
            let view = ImageView::new(&img, r.cam.width, r.cam.height, r.cam.width).unwrap();
            let f = CheckerLocator::new().locate(&view);
            assert!(f.ok());
            let (wx, wy) = r.cam.unproject(f.x_px, f.y_px);
            let init = Pose {
                x_um: wx - x,
                y_um: wy,
                theta_rad: 0.0,
            };
            let rf = crate::locate::fit::refine_multistart(&r.cam, &em, &view, init, &mut model);
            assert!(rf.chi2_per_px < 2.0, "{rf:?}");
            assert!(
                (rf.pose.x_um - pose.x_um).abs() < 0.05 && (rf.pose.y_um - pose.y_um).abs() < 0.05,
                "{rf:?}"
            );
        }
    }

    #[test]
    fn flat_frame_is_not_found() {
        let img = vec![128u8; 640 * 480];
        let view = ImageView::new(&img, 640, 480, 640).unwrap();
        assert_eq!(
            CheckerLocator::new().locate(&view).status,
            status::NOT_FOUND
        );
    }
}
