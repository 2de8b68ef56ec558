//! The crosshair locator: intensity-weighted centroids across each line, then two
//! lines constrained perpendicular, fitted jointly by linear least squares, and
//! their intersection.
//!
//! With the vertical line written `x = a + b (y - y0)` and the horizontal one
//! `y = c - b (x - x0)`, the two are perpendicular for every `b` and the fit is linear
//! in `(a, b, c)`: one 3x3 solve, no iteration. `b = tan(theta)`.
//!
//! After the first frame the locator tracks: it starts from the previous result and
//! looks only near the lines, so its cost is set by the lines' length, not the frame.

use super::lines::fit_perpendicular_nr;
use super::{histogram_stats, Found, ImageView};
use pixelstage_interfaces::msg::status;

/// Where the four reference elements are (their spacing on the LCD) and roughly how
/// large the camera sees them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSpec {
    /// Spacing of the elements along x on the LCD, um.
    pub dx_um: f64,
    /// Spacing along y, um.
    pub dy_um: f64,
    /// Side of an element, um.
    pub size_um: f64,
    /// Nominal object-side pixel size, um/px (where to look).
    pub nominal_um_per_px: f64,
}

/// Tracking state and tuning of the crosshair locator.
#[derive(Debug, Clone, Default)]
pub struct CrosshairLocator {
    /// Reference elements to measure the magnification from, if shown.
    reference: Option<ReferenceSpec>,
    /// Previous result (x, y, b, line widths px) to start from.
    track: Option<(f64, f64, f64, Widths)>,
    /// Scratch: points on the vertical line (y, x).
    vpts: Vec<(f64, f64)>,
    /// Scratch: points on the horizontal line (x, y).
    hpts: Vec<(f64, f64)>,
}

impl CrosshairLocator {
    /// A locator with no track.
    pub fn new() -> Self {
        Self::default()
    }

    /// A locator that also measures the magnification from reference elements.
    pub fn with_reference(reference: ReferenceSpec) -> Self {
        Self {
            reference: Some(reference),
            ..Self::default()
        }
    }

    /// Centroids of the four reference elements around the centre (x, y) with slope
    /// b, and from their spacing the object-side pixel size (um/px).
    fn magnification(&self, img: &ImageView, x: f64, y: f64, b: f64, bg: f64) -> Option<f64> {
        let r = self.reference?;
        let (hx, hy) = (
            0.5 * r.dx_um / r.nominal_um_per_px,
            0.5 * r.dy_um / r.nominal_um_per_px,
        );
        let half = 0.5 * r.size_um / r.nominal_um_per_px + 5.0;
        let (c, s) = (1.0 / (1.0 + b * b).sqrt(), b / (1.0 + b * b).sqrt());
        let mut pts = [(0.0, 0.0); 4];
        for (n, (sx, sy)) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .into_iter()
            .enumerate()
        {
            // LCD (+x, +y) is image (+u, -v), rotated by theta (b = tan theta).
            let (du, dv) = (sx * hx, -sy * hy);
            let (mut u, mut v) = (x + c * du + s * dv, y - s * du + c * dv);
            // Centroid in a window, recentred on it (the nominal magnification only
            // says roughly where to look).
            for _ in 0..3 {
                let roi = img.clip(u - half, v - half, u + half, v + half);
                let (mut m, mut mu, mut mv) = (0.0, 0.0, 0.0);
                for yy in roi.y0..roi.y1 {
                    for (xx, &p) in img.row(yy)[roi.x0..roi.x1].iter().enumerate() {
                        let w = p as f64 - bg;
                        m += w;
                        mu += w * (roi.x0 + xx) as f64;
                        mv += w * yy as f64;
                    }
                }
                if m <= 0.0 || roi.x1 - roi.x0 < 4 || roi.y1 - roi.y0 < 4 {
                    return None;
                }
                (u, v) = (mu / m, mv / m);
            }
            pts[n] = (u, v);
        }
        let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
        // (-,-)-(+,-) and (-,+)-(+,+) along x; (-,-)-(-,+) and (+,-)-(+,+) along y.
        let sx = 0.5 * (dist(pts[0], pts[2]) + dist(pts[1], pts[3]));
        let sy = 0.5 * (dist(pts[0], pts[1]) + dist(pts[2], pts[3]));
        let k = 0.5 * (r.dx_um / sx + r.dy_um / sy);
        (k.is_finite() && (k / r.nominal_um_per_px - 1.0).abs() < 0.2).then_some(k)
    }

    /// Forget the track (next frame is searched whole).
    pub fn reset(&mut self) {
        self.track = None;
    }

    /// Move the track by (dx, dy) px: the target is known to have moved (the display
    /// changed what it shows) since the last frame.
    pub fn shift_track(&mut self, dx_px: f64, dy_px: f64) {
        if let Some(t) = &mut self.track {
            t.0 += dx_px;
            t.1 += dy_px;
        }
    }

    /// Whether the next frame is searched near the last result.
    pub fn tracking(&self) -> bool {
        self.track.is_some()
    }

    /// Locate the crosshair in `img`.
    pub fn locate(&mut self, img: &ImageView) -> Found {
        let start = match self.track {
            Some(t) => Some(t),
            None => coarse(img),
        };
        let Some((x0, y0, b0, w0)) = start else {
            return Found::failed(status::NOT_FOUND);
        };
        let r = self.refine(img, x0, y0, b0, w0);
        if r.status == status::OK {
            self.track = Some((r.x_px, r.y_px, r.theta_rad.tan(), w0));
        } else if self.track.is_some() {
            // Lost: search the whole frame once before giving up.
            self.track = None;
            if let Some((x0, y0, b0, w0)) = coarse(img) {
                let r = self.refine(img, x0, y0, b0, w0);
                if r.status == status::OK {
                    self.track = Some((r.x_px, r.y_px, r.theta_rad.tan(), w0));
                }
                return r;
            }
        }
        r
    }

    fn refine(&mut self, img: &ImageView, x0: f64, y0: f64, b0: f64, w: Widths) -> Found {
        // Background and contrast near the centre, where both lines cross a square of
        // about 5 line widths: a fifth of it is lit.
        let reach = 5.0 * w.vertical.max(w.horizontal) + 20.0;
        let roi = img.clip(x0 - reach, y0 - reach, x0 + reach, y0 + reach);
        let Some((bg, hi, noise)) = histogram_stats(img, roi) else {
            return Found::failed(status::NOT_FOUND);
        };
        let contrast = hi - bg;
        if contrast < (8.0 * noise).max(10.0) {
            return Found::failed(status::LOW_CONTRAST);
        }
        // Wide enough for a line with its side stripe or row lit (a sub-pixel command),
        // each line's own: Table 1's one-stripe line is a third of a row's height.
        // From a coarse start (no slope yet, the centre from smeared profiles) the
        // first pass takes the wider line's window for both, to catch a rotated line.
        let own = Widths {
            vertical: 1.5 * w.vertical + 6.0,
            horizontal: 1.5 * w.horizontal + 6.0,
        };
        let wide = own.vertical.max(own.horizontal);
        let (mut x, mut y, mut b) = (x0, y0, b0);
        let mut result = Found::failed(status::FIT_FAILED);
        // From a coarse start the windows need recentring twice; from a track, once.
        let coarse_start = self.track.is_none();
        let passes = if coarse_start { 3 } else { 2 };
        for pass in 0..passes {
            let half_win = if coarse_start && pass == 0 {
                Widths {
                    vertical: wide,
                    horizontal: wide,
                }
            } else {
                own
            };
            self.collect(img, x, y, b, w, half_win, bg, contrast);
            match fit_perpendicular_nr(&self.vpts, &self.hpts, x, y) {
                Some((f, _)) => {
                    x = f.x;
                    y = f.y;
                    b = f.b;
                    result = Found::from_fit(&f, self.vpts.len() + self.hpts.len(), contrast);
                }
                None => return Found::failed(status::FIT_FAILED),
            }
        }
        if let Some(k) = self.magnification(img, x, y, b, bg) {
            result.um_per_px = k;
        }
        result
    }

    /// Centroids across the vertical line (one per row) and the horizontal line (one
    /// per column), away from the intersection.
    #[allow(clippy::too_many_arguments)]
    fn collect(
        &mut self,
        img: &ImageView,
        x0: f64,
        y0: f64,
        b: f64,
        w: Widths,
        half_win: Widths,
        bg: f64,
        contrast: f64,
    ) {
        self.vpts.clear();
        self.hpts.clear();
        // A walk along one line starts clear of the other line with its side unit
        // lit.
        let keep_out_v = 0.5 * w.horizontal + half_win.horizontal + 2.0;
        let keep_out_h = 0.5 * w.vertical + half_win.vertical + 2.0;
        // Accept a cross-section if it carries at least half a line's signal and is a
        // transition, dark at both ends of the window (not the other line, which is
        // lit across the whole window).
        let (min_mass_v, min_mass_h) = (0.5 * w.vertical * contrast, 0.5 * w.horizontal * contrast);
        let dark = bg + 0.25 * contrast;
        let max_reach = img.width.max(img.height) as f64;
        // Vertical line: walk rows up and down from the centre until the line ends.
        for dir in [-1.0, 1.0] {
            let mut misses = 0;
            let mut d = keep_out_v.ceil();
            let hw = half_win.vertical;
            while d < max_reach && misses < MAX_MISSES {
                let yy = y0 + dir * d;
                let xc = x0 + b * (yy - y0);
                let y = yy.round() as isize;
                match img.centroid_row(y, xc - hw, xc + hw, bg) {
                    Some((c, m))
                        if m > min_mass_v && img.ends_dark_row(y, xc - hw, xc + hw, dark) =>
                    {
                        self.vpts.push((yy.round(), c));
                        misses = 0;
                    }
                    _ => misses += 1,
                }
                d += 1.0;
            }
        }
        // The paper's 15-degree rule: up to 15 degrees the horizontal line is read
        // across vertical transitions (columns); beyond, only horizontal transitions
        // (rows) are analysed, for both lines.
        let steep = b.atan().abs() > 15f64.to_radians();
        for dir in [-1.0, 1.0] {
            let mut misses = 0;
            let mut d = keep_out_h.ceil();
            let (half_win, w, min_mass) = (half_win.horizontal, w.horizontal, min_mass_h);
            while d < max_reach && misses < MAX_MISSES {
                let found = if steep {
                    // Along the row y, the line y = y0 - b (x - x0) is crossed at
                    // x = x0 + (y0 - y) / b, a section w / |sin theta| wide.
                    let hw = half_win / (b.atan().sin().abs()).max(0.2);
                    // Far enough out that the section cannot reach the other line.
                    let xx = x0 + dir * d.max(hw + w + 5.0);
                    let yy = y0 - b * (xx - x0);
                    let y = yy.round() as isize;
                    let xc = x0 + (y0 - y as f64) / b;
                    match img.centroid_row(y, xc - hw, xc + hw, bg) {
                        Some((c, m))
                            if m > min_mass / b.atan().sin().abs().max(0.2)
                                && img.ends_dark_row(y, xc - hw, xc + hw, dark) =>
                        {
                            Some((c, y as f64))
                        }
                        _ => None,
                    }
                } else {
                    let xx = x0 + dir * d;
                    let yc = y0 - b * (xx - x0);
                    let x = xx.round() as isize;
                    match img.centroid_col(x, yc - half_win, yc + half_win, bg) {
                        Some((c, m))
                            if m > min_mass
                                && img.ends_dark_col(x, yc - half_win, yc + half_win, dark) =>
                        {
                            Some((xx.round(), c))
                        }
                        _ => None,
                    }
                };
                match found {
                    Some(p) => {
                        self.hpts.push(p);
                        misses = 0;
                    }
                    None => misses += 1,
                }
                d += 1.0;
            }
        }
    }
}

/// Consecutive cross-sections a walk along a line may reject before it takes the
/// line to have ended: enough to bridge the black matrix between LCD rows, where a
/// narrow line (Table 1's one stripe) carries under half its signal for two or
/// three camera rows.
const MAX_MISSES: usize = 5;

/// The widths of a crosshair's two lines, px.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Widths {
    vertical: f64,
    horizontal: f64,
}

/// Coarse position, slope 0 and line widths from the row and column profiles of
/// the whole frame.
fn coarse(img: &ImageView) -> Option<(f64, f64, f64, Widths)> {
    let mut cols = vec![0.0f64; img.width];
    let mut rows = vec![0.0f64; img.height];
    for (y, row_sum) in rows.iter_mut().enumerate() {
        let mut s = 0.0;
        for (c, &v) in cols.iter_mut().zip(img.row(y)) {
            let v = v as f64;
            *c += v;
            s += v;
        }
        *row_sum = s;
    }
    let (xc, wx) = peak(&cols)?;
    let (yc, wy) = peak(&rows)?;
    // The profiles' widths are smeared by any rotation; each line's own width is the
    // median width of its sections near the centre (rows across the vertical line,
    // columns across the horizontal one).
    let median = |mut v: Vec<f64>, or: f64| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(or)
    };
    let offsets = [-45.0, -35.0, 35.0, 45.0];
    let rows_across: Vec<f64> = offsets
        .iter()
        .filter_map(|dy| {
            let y = (yc + dy).round();
            if y < 0.0 || y >= img.height as f64 {
                return None;
            }
            let (a, b) = (
                (xc - 80.0).max(0.0) as usize,
                (xc + 80.0).min(img.width as f64 - 1.0) as usize,
            );
            let sec: Vec<f64> = img.row(y as usize)[a..=b]
                .iter()
                .map(|&v| v as f64)
                .collect();
            peak(&sec).map(|p| p.1)
        })
        .collect();
    let cols_across: Vec<f64> = offsets
        .iter()
        .filter_map(|dx| {
            let x = (xc + dx).round();
            if x < 0.0 || x >= img.width as f64 {
                return None;
            }
            let (a, b) = (
                (yc - 80.0).max(0.0) as usize,
                (yc + 80.0).min(img.height as f64 - 1.0) as usize,
            );
            let sec: Vec<f64> = (a..=b).map(|y| img.row(y)[x as usize] as f64).collect();
            peak(&sec).map(|p| p.1)
        })
        .collect();
    let vertical = median(rows_across, 0.5 * (wx + wy));
    let horizontal = median(cols_across, vertical);
    Some((
        xc,
        yc,
        0.0,
        Widths {
            vertical,
            horizontal,
        },
    ))
}

/// Peak position and full width at half maximum of a profile above its median;
/// None if it has no clear peak.
fn peak(p: &[f64]) -> Option<(f64, f64)> {
    let mut sorted = p.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let (imax, &max) = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    // Noise of the profile from its neighbour differences (robust: the line's edges
    // are few), to tell a line from noise.
    let mut dev: Vec<f64> = p.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    if dev.is_empty() {
        return None;
    }
    dev.sort_by(f64::total_cmp);
    let mad = dev[dev.len() / 2].max(1.0);
    if max - median < 20.0 * mad {
        return None;
    }
    let half = median + 0.5 * (max - median);
    let mut lo = imax;
    while lo > 0 && p[lo - 1] > half {
        lo -= 1;
    }
    let mut hi = imax;
    while hi + 1 < p.len() && p[hi + 1] > half {
        hi += 1;
    }
    // Centroid of the part above half maximum.
    let (mut s, mut sx) = (0.0, 0.0);
    for (i, &v) in p.iter().enumerate().take(hi + 1).skip(lo) {
        s += v - half;
        sx += (v - half) * i as f64;
    }
    Some((sx / s, (hi - lo + 1) as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Camera, Pose, Renderer};
    use crate::scene::Scene;
    use pixelstage_interfaces::launch::Launch;

    struct Setup {
        r: Renderer,
        scene: Scene,
    }

    impl Setup {
        fn new() -> Self {
            let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
            Self {
                r: Renderer::new(Camera::from_launch(&l)),
                scene: Scene::from_launch(&l),
            }
        }

        /// A frame of the crosshair at the LCD origin with the stage at `pose`, and
        /// where its centre is in the image.
        fn frame(&mut self, pose: Pose, seed: Option<u64>) -> (Vec<u8>, (f64, f64)) {
            let em = self.scene.emission(0.0, 0.0);
            let img = match seed {
                Some(s) => self.r.render_vec(&em, &[pose], s),
                None => self.r.noise_free_vec(&em, &[pose]),
            };
            let (wx, wy) = pose.apply(0.0, 0.0);
            (img, self.r.cam.project(wx, wy))
        }

        fn view<'a>(&self, img: &'a [u8]) -> ImageView<'a> {
            ImageView::new(img, self.r.cam.width, self.r.cam.height, self.r.cam.width).unwrap()
        }
    }

    #[test]
    fn finds_noise_free_crosshair_to_a_few_hundredths_of_a_pixel() {
        let mut s = Setup::new();
        for (i, (x, y, th)) in [
            (0.0, 0.0, 0.0),
            (333.3, -120.7, 0.0),
            (-1500.0, 800.0, 0.05),
        ]
        .iter()
        .enumerate()
        {
            let (img, (u, v)) = s.frame(
                Pose {
                    x_um: *x,
                    y_um: *y,
                    theta_rad: *th,
                },
                None,
            );
            let f = CrosshairLocator::new().locate(&s.view(&img));
            assert_eq!(f.status, status::OK, "case {i}");
            assert!(
                (f.x_px - u).abs() < 0.03 && (f.y_px - v).abs() < 0.03,
                "case {i}: {f:?} vs ({u}, {v})"
            );
            assert!(
                (f.theta_rad - th).abs() < 2e-3,
                "case {i}: theta {}",
                f.theta_rad
            );
        }
    }

    #[test]
    fn table_1s_one_stripe_line_is_found_and_read_with_its_side_stripe_and_row() {
        // The paper's line (one stripe wide, a third of the horizontal line's
        // height): the windows of each line are its own, and a walk along the
        // narrow line bridges the black matrix between LCD rows. Commands between
        // basis states on both axes, fresh searches, noisy frames.
        let mut worst: f64 = 0.0;
        for basis in [
            pixelstage_interfaces::launch::BasisKind::Paper,
            pixelstage_interfaces::launch::BasisKind::Full,
        ] {
            let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
            l.display.line_stripes = 1;
            l.display.basis = basis;
            let mut r = Renderer::new(Camera::from_launch(&l));
            let scene = Scene::from_launch(&l);
            let cam = r.cam;
            for k in 0..60u64 {
                let (dx, dy) = (2.0 * (k % 12) as f64, -2.0 * (k % 7) as f64);
                let img = r.render_vec(&scene.emission(dx, dy), &[Pose::default()], 9000 + k);
                let view = ImageView::new(&img, cam.width, cam.height, cam.width).unwrap();
                let f = CrosshairLocator::new().locate(&view);
                assert_eq!(f.status, status::OK, "{basis:?}: command ({dx}, {dy}) um");
                if basis == pixelstage_interfaces::launch::BasisKind::Full {
                    let (wx, wy) = cam.unproject(f.x_px, f.y_px);
                    worst = worst.max((wx - dx).hypot(wy - dy));
                }
            }
        }
        // With every code the commands are read to well under a micrometre (the
        // vertical one through the side row, 13 px beyond the line's centre).
        assert!(worst < 0.5, "worst {worst} um");
    }

    #[test]
    fn noisy_frames_are_located_within_a_few_hundredths() {
        let mut s = Setup::new();
        let mut loc = CrosshairLocator::new();
        let mut worst: f64 = 0.0;
        for k in 0..20 {
            let pose = Pose {
                x_um: 7.3 * k as f64,
                y_um: -3.1 * k as f64,
                theta_rad: 0.0,
            };
            let (img, (u, v)) = s.frame(pose, Some(k));
            let f = loc.locate(&s.view(&img));
            assert_eq!(f.status, status::OK);
            worst = worst.max((f.x_px - u).hypot(f.y_px - v));
        }
        assert!(loc.tracking());
        assert!(worst < 0.05, "worst radial error {worst} px");
    }

    #[test]
    fn a_jump_of_a_line_width_is_found_not_mistaken_for_the_other_line() {
        let mut s = Setup::new();
        let mut loc = CrosshairLocator::new();
        let (img, _) = s.frame(Pose::default(), Some(1));
        assert!(loc.locate(&s.view(&img)).ok());
        // The target jumps by 21 px on both axes without the locator being told.
        let (img, (u, v)) = s.frame(
            Pose {
                x_um: -480.0,
                y_um: -480.0,
                theta_rad: 0.0,
            },
            Some(2),
        );
        let f = loc.locate(&s.view(&img));
        assert!(
            f.ok() && (f.x_px - u).abs() < 0.05 && (f.y_px - v).abs() < 0.05,
            "{f:?} vs ({u}, {v})"
        );
    }

    #[test]
    fn targets_moved_by_intensity_commands_are_tracked_everywhere() {
        // The display moves the target in 13 x 9 um steps (stripes and rows switched
        // and sub-pixel tones issued) while the stage follows; the locator tracks it.
        let mut s = Setup::new();
        let mut loc = CrosshairLocator::new();
        let mut worst: f64 = 0.0;
        for i in 0..60 {
            let (x, y) = (i as f64 * 13.0, -(i as f64) * 9.0);
            let em = s.scene.emission(x, y);
            let pose = Pose {
                x_um: -x + 3.0,
                y_um: -y - 2.0,
                theta_rad: 0.0,
            };
            let img = s.r.render_vec(&em, &[pose], i);
            let f = loc.locate(&s.view(&img));
            assert!(f.ok(), "step {i}: {f:?}");
            let (u, v) = s.r.cam.project(3.0, -2.0);
            worst = worst.max((f.x_px - u).abs().max((f.y_px - v).abs()));
        }
        assert!(worst < 0.03, "worst {worst} px");
    }

    #[test]
    fn magnification_is_measured_from_the_reference_elements() {
        let mut s = Setup::new();
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        for mag in [0.25, 0.24, 0.26] {
            // The camera at another distance than the nominal one.
            s.r = Renderer::new(Camera {
                um_per_px: 5.6 / mag,
                ..Camera::from_launch(&l)
            });
            let (img, _) = s.frame(
                Pose {
                    x_um: 33.0,
                    y_um: -21.0,
                    theta_rad: 0.0,
                },
                Some(4),
            );
            let mut loc = match crate::locate::TargetLocator::from_launch(&l) {
                crate::locate::TargetLocator::Crosshair(c) => c,
                _ => unreachable!(),
            };
            let f = loc.locate(&s.view(&img));
            assert!(f.ok());
            let k = 5.6 / mag;
            assert!(
                (f.um_per_px / k - 1.0).abs() < 2e-4,
                "mag {mag}: {} vs {k}",
                f.um_per_px
            );
        }
    }

    #[test]
    fn rotations_up_to_twelve_degrees_are_found() {
        let mut s = Setup::new();
        for deg in [-12.0f64, -7.0, 4.0, 12.0] {
            let pose = Pose {
                x_um: 20.0,
                y_um: -10.0,
                theta_rad: deg.to_radians(),
            };
            let (img, (u, v)) = s.frame(pose, Some(5));
            let f = CrosshairLocator::new().locate(&s.view(&img));
            assert!(f.ok(), "{deg} deg: {f:?}");
            assert!(
                (f.x_px - u).abs() < 0.05 && (f.y_px - v).abs() < 0.05,
                "{deg} deg: {f:?} vs ({u}, {v})"
            );
            assert!(
                (f.theta_rad.to_degrees() - deg).abs() < 0.05,
                "{deg} deg: {}",
                f.theta_rad.to_degrees()
            );
        }
    }

    #[test]
    fn beyond_fifteen_degrees_only_rows_are_read() {
        // The 15-degree rule's other branch: both lines from row sections.
        let mut s = Setup::new();
        for deg in [20.0f64, -25.0] {
            let pose = Pose {
                x_um: 0.0,
                y_um: 0.0,
                theta_rad: deg.to_radians(),
            };
            let (img, (u, v)) = s.frame(pose, Some(6));
            let mut loc = CrosshairLocator::new();
            // Start from a track with the right angle, as after earlier frames.
            loc.track = Some((
                u + 1.0,
                v - 1.0,
                deg.to_radians().tan(),
                Widths {
                    vertical: 13.0,
                    horizontal: 13.0,
                },
            ));
            let f = loc.locate(&s.view(&img));
            assert!(f.ok(), "{deg} deg: {f:?}");
            assert!(
                (f.x_px - u).abs() < 0.1 && (f.y_px - v).abs() < 0.1,
                "{deg} deg: {f:?} vs ({u}, {v})"
            );
        }
    }

    #[test]
    fn black_frame_is_not_found() {
        let img = vec![10u8; 640 * 480];
        let view = ImageView::new(&img, 640, 480, 640).unwrap();
        let f = CrosshairLocator::new().locate(&view);
        assert_eq!(f.status, status::NOT_FOUND);
    }
}
