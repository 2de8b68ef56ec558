//! Locators: find the displayed target in a frame to a fraction of a pixel.
//!
//! Pixel coordinates have their origin at the centre of the top-left pixel, x to the
//! right, y down.

pub mod checker;
pub mod crosshair;
pub mod detect;
pub mod edge;
pub mod fit;
pub mod fit_rotated;
pub mod frame;
pub mod generic;
pub mod lines;

/// Detect and fit a target of kind `pattern` in `f` knowing nothing but the frame:
/// [`detect::detect`], then [`generic::fit`]. A fit that does not converge, or whose
/// centre leaves the detection by more than 3 px, is a [`detect::Miss`] too.
pub fn locate_generic(
    f: &frame::Frame,
    pattern: PatternKind,
) -> Result<generic::GenericFit, (pixelstage_interfaces::msg::Status, String)> {
    let det = detect::detect(f, pattern).map_err(|m| {
        let s = match m {
            detect::Miss::NotFound(_) => status::NOT_FOUND,
            detect::Miss::LowContrast(_) => status::LOW_CONTRAST,
            detect::Miss::Ambiguous(_) => status::AMBIGUOUS,
        };
        (s, m.reason().to_string())
    })?;
    accept(&det, generic::fit(f, &det))
}

/// A generic fit from detection `det` as [`locate_generic`] takes it: converged, and
/// within 3 px of the detection.
pub fn accept(
    det: &detect::Detection,
    g: generic::GenericFit,
) -> Result<generic::GenericFit, (pixelstage_interfaces::msg::Status, String)> {
    let moved = (g.x - det.x).hypot(g.y - det.y);
    if !g.converged {
        return Err((
            status::FIT_FAILED,
            format!(
                "the model fit did not converge in {} evaluations (chi2 {:.2} per px)",
                g.iterations, g.chi2_per_px
            ),
        ));
    }
    if moved > 3.0 || !(g.x.is_finite() && g.y.is_finite()) {
        return Err((
            status::FIT_FAILED,
            format!("the model fit moved {moved:.1} px from the detection"),
        ));
    }
    Ok(g)
}

use pixelstage_interfaces::launch::PatternKind;
use pixelstage_interfaces::msg::status;

/// The paper's locator for the pattern shown, with its tracking state.
#[derive(Debug, Clone)]
pub enum TargetLocator {
    /// Crosshair: centroids across the lines, perpendicular fit.
    Crosshair(crosshair::CrosshairLocator),
    /// Checker: Prewitt, 1D Gaussian fits, perpendicular fit.
    Checker(checker::CheckerLocator),
}

impl TargetLocator {
    /// A fresh locator for `pattern`.
    pub fn new(pattern: PatternKind) -> Self {
        match pattern {
            PatternKind::Crosshair => Self::Crosshair(crosshair::CrosshairLocator::new()),
            PatternKind::Checker => Self::Checker(checker::CheckerLocator::new()),
        }
    }

    /// The locator for what a launch file's display shows, with the crosshair's
    /// reference elements where it has them (for the magnification).
    pub fn from_launch(l: &pixelstage_interfaces::launch::Launch) -> Self {
        let d = &l.display;
        match d.pattern {
            PatternKind::Crosshair if d.reference_elements => Self::Crosshair(
                crosshair::CrosshairLocator::with_reference(crosshair::ReferenceSpec {
                    dx_um: 2.0 * d.ref_offset_px as f64 * d.pixel_w_um,
                    dy_um: 2.0 * d.ref_offset_px as f64 * d.pixel_h_um,
                    size_um: d.ref_size_px as f64 * d.pixel_w_um,
                    nominal_um_per_px: l.camera.um_per_px(),
                }),
            ),
            p => Self::new(p),
        }
    }

    /// Locate the target in `img`.
    pub fn locate(&mut self, img: &ImageView) -> Found {
        match self {
            Self::Crosshair(l) => l.locate(img),
            Self::Checker(l) => l.locate(img),
        }
    }

    /// Move the track by a known image motion, px.
    pub fn shift_track(&mut self, dx_px: f64, dy_px: f64) {
        match self {
            Self::Crosshair(l) => l.shift_track(dx_px, dy_px),
            Self::Checker(l) => l.shift_track(dx_px, dy_px),
        }
    }
}

/// A borrowed 8-bit grayscale frame.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    data: &'a [u8],
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Bytes from one row to the next.
    pub stride: usize,
}

/// A rectangle of pixels: x0..x1, y0..y1 (exclusive ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// One past the last column.
    pub x1: usize,
    /// One past the last row.
    pub y1: usize,
}

impl<'a> ImageView<'a> {
    /// View `data` as a frame; None if it is too small for the given shape.
    pub fn new(data: &'a [u8], width: usize, height: usize, stride: usize) -> Option<Self> {
        if width == 0 || height == 0 || stride < width || data.len() < stride * (height - 1) + width
        {
            return None;
        }
        Some(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// Row `y`.
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }

    /// The rectangle between two points, clipped to the frame.
    pub fn clip(&self, x0: f64, y0: f64, x1: f64, y1: f64) -> Roi {
        let cx = |v: f64| v.clamp(0.0, self.width as f64) as usize;
        let cy = |v: f64| v.clamp(0.0, self.height as f64) as usize;
        Roi {
            x0: cx(x0.floor()),
            y0: cy(y0.floor()),
            x1: cx(x1.ceil()),
            y1: cy(y1.ceil()),
        }
    }

    /// Intensity-weighted centroid (x) of row `y` over the window `x_lo..x_hi` (pixel
    /// `x` covers `x - 0.5..x + 0.5`; the end pixels count by the part of them inside
    /// the window, so that the window is exactly symmetric about its centre and a
    /// background error does not pull the centroid) after subtracting `bg`; returns
    /// (centroid, mass). None if the window leaves the frame.
    pub fn centroid_row(&self, y: isize, x_lo: f64, x_hi: f64, bg: f64) -> Option<(f64, f64)> {
        if y < 0 || y as usize >= self.height {
            return None;
        }
        let row = self.row(y as usize);
        window_centroid(|x| row[x], self.width, x_lo, x_hi, bg)
    }

    /// True if the two pixels at each end of row `y`'s window `x_lo..=x_hi` are below
    /// `dark` on average.
    pub fn ends_dark_row(&self, y: isize, x_lo: f64, x_hi: f64, dark: f64) -> bool {
        let (a, b) = (x_lo.ceil() as usize, x_hi.floor() as usize);
        let row = self.row(y as usize);
        let lo = (row[a] as f64 + row[a + 1] as f64) / 2.0;
        let hi = (row[b] as f64 + row[b - 1] as f64) / 2.0;
        lo < dark && hi < dark
    }

    /// True if the two pixels at each end of column `x`'s window are below `dark`.
    pub fn ends_dark_col(&self, x: isize, y_lo: f64, y_hi: f64, dark: f64) -> bool {
        let (a, b) = (y_lo.ceil() as usize, y_hi.floor() as usize);
        let at = |y: usize| self.data[y * self.stride + x as usize] as f64;
        (at(a) + at(a + 1)) / 2.0 < dark && (at(b) + at(b - 1)) / 2.0 < dark
    }

    /// [`ImageView::centroid_row`] down column `x` (centroid in y).
    pub fn centroid_col(&self, x: isize, y_lo: f64, y_hi: f64, bg: f64) -> Option<(f64, f64)> {
        if x < 0 || x as usize >= self.width {
            return None;
        }
        let x = x as usize;
        window_centroid(
            |y| self.data[y * self.stride + x],
            self.height,
            y_lo,
            y_hi,
            bg,
        )
    }
}

/// Centroid of `value(0..len)` over the window `lo..hi` with fractional end pixels.
fn window_centroid(
    value: impl Fn(usize) -> u8,
    len: usize,
    lo: f64,
    hi: f64,
    bg: f64,
) -> Option<(f64, f64)> {
    let (a, b) = ((lo + 0.5).floor(), (hi - 0.5).ceil());
    if !(a >= 0.0 && b < len as f64 && hi > lo) {
        return None;
    }
    let (a, b) = (a as usize, b as usize);
    // Interior pixels count whole; the two end pixels by their part inside.
    let (mut m, mut mc) = (0.0, 0.0);
    for p in a + 1..b {
        let v = value(p) as f64 - bg;
        m += v;
        mc += v * p as f64;
    }
    let end = |p: usize| {
        let c = p as f64;
        (hi.min(c + 0.5) - lo.max(c - 0.5)).max(0.0) * (value(p) as f64 - bg)
    };
    let va = end(a);
    m += va;
    mc += va * a as f64;
    if b > a {
        let vb = end(b);
        m += vb;
        mc += vb * b as f64;
    }
    (m > 0.0).then(|| (mc / m, m))
}

/// Background (median), bright level (99.9th percentile) and noise (1.4826 x MAD
/// about the median) of the pixels in `roi` (of every other row and column when it
/// holds more than 16384); None for an empty rectangle.
pub fn histogram_stats(img: &ImageView, roi: Roi) -> Option<(f64, f64, f64)> {
    let mut hist = [0u32; 256];
    let mut n = 0u32;
    // A large rectangle is sampled on every other row and column: a quarter of its
    // pixels still pin the levels down to a small fraction of a DN.
    let step = if (roi.x1 - roi.x0) * (roi.y1 - roi.y0) > 16_384 {
        2
    } else {
        1
    };
    for y in (roi.y0..roi.y1).step_by(step) {
        for &v in img.row(y)[roi.x0..roi.x1].iter().step_by(step) {
            hist[v as usize] += 1;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let quantile = |q: f64| {
        let target = (q * n as f64).ceil().max(1.0) as u32;
        let mut acc = 0;
        for (v, &c) in hist.iter().enumerate() {
            acc += c;
            if acc >= target {
                return v as f64;
            }
        }
        255.0
    };
    let hi = quantile(0.999);
    // The median, interpolated within its bin (values spread evenly over v - 0.5 ..
    // v + 0.5): a background to a small fraction of a DN, not rounded to a whole one.
    let median = {
        let half = n as f64 / 2.0;
        let mut acc = 0.0;
        let mut m = 255.0;
        for (v, &c) in hist.iter().enumerate() {
            if c > 0 && acc + c as f64 >= half {
                m = v as f64 - 0.5 + (half - acc) / c as f64;
                break;
            }
            acc += c as f64;
        }
        m
    };
    let mut dev = [0u32; 256];
    for (v, &c) in hist.iter().enumerate() {
        dev[((v as f64 - median).abs().round() as usize).min(255)] += c;
    }
    let mut acc = 0;
    let mut mad = 0.0;
    for (d, &c) in dev.iter().enumerate() {
        acc += c;
        if acc * 2 >= n {
            mad = d as f64;
            break;
        }
    }
    Some((median, hi, (1.4826 * mad).max(0.5)))
}

/// What a locator found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Found {
    /// Target centre, px.
    pub x_px: f64,
    /// Target centre, px.
    pub y_px: f64,
    /// Rotation, rad (positive: the horizontal line's right end goes up).
    pub theta_rad: f64,
    /// Standard uncertainty of x and y, px.
    pub sigma_px: [f64; 2],
    /// Edge points used.
    pub points: usize,
    /// What was found.
    pub status: pixelstage_interfaces::msg::Status,
    /// Contrast of the target above the background, DN.
    pub contrast_dn: f64,
    /// Object-side pixel size measured from the reference elements, um/px (NaN
    /// where the target has none or they were not found).
    pub um_per_px: f64,
}

impl Found {
    /// A failed result with `status`.
    pub fn failed(status: pixelstage_interfaces::msg::Status) -> Self {
        Self {
            x_px: f64::NAN,
            y_px: f64::NAN,
            theta_rad: f64::NAN,
            sigma_px: [f64::NAN; 2],
            points: 0,
            status,
            contrast_dn: 0.0,
            um_per_px: f64::NAN,
        }
    }

    /// A found target from a perpendicular line fit over `points` edge points.
    pub fn from_fit(f: &lines::Fit, points: usize, contrast_dn: f64) -> Self {
        Self {
            x_px: f.x,
            y_px: f.y,
            theta_rad: f.b.atan(),
            sigma_px: [f.sigma_a, f.sigma_c],
            points,
            status: status::OK,
            contrast_dn,
            um_per_px: f64::NAN,
        }
    }

    /// True if the target was found.
    pub fn ok(&self) -> bool {
        self.status == status::OK
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroid_of_symmetric_profile_is_its_middle() {
        let mut img = vec![0u8; 20];
        img[8] = 50;
        img[9] = 100;
        img[10] = 50;
        let v = ImageView::new(&img, 20, 1, 20).unwrap();
        let (c, m) = v.centroid_row(0, 5.0, 13.0, 0.0).unwrap();
        assert_eq!((c, m), (9.0, 200.0));
        assert!(v.centroid_row(0, -1.0, 5.0, 0.0).is_none());
    }

    #[test]
    fn stats_of_known_histogram() {
        let mut img = vec![10u8; 1000];
        for v in img.iter_mut().take(10) {
            *v = 200;
        }
        let view = ImageView::new(&img, 100, 10, 100).unwrap();
        let all = view.clip(0.0, 0.0, 100.0, 10.0);
        let (bg, hi, _) = histogram_stats(&view, all).unwrap();
        // The median interpolated in its bin: 500 of the 990 values of 10 below it.
        assert!((bg - (9.5 + 500.0 / 990.0)).abs() < 1e-12, "{bg}");
        assert_eq!(hi, 200.0);
    }

    #[test]
    fn background_error_pulls_the_centroid_only_towards_the_window_centre() {
        // A profile centred on 9 in a window centred on 9.3 (5.3..13.3) with the
        // background under-estimated by 1 DN: the flat excess, 8 DN px, sits at the
        // window's centre exactly (the end pixels count by their part inside).
        let mut img = vec![0u8; 20];
        img[8] = 50;
        img[9] = 100;
        img[10] = 50;
        let v = ImageView::new(&img, 20, 1, 20).unwrap();
        let (c, m) = v.centroid_row(0, 5.3, 13.3, -1.0).unwrap();
        assert!((m - 208.0).abs() < 1e-9, "{m}");
        assert!((c - (200.0 * 9.0 + 8.0 * 9.3) / 208.0).abs() < 1e-9, "{c}");
    }
}
