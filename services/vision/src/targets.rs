//! The targets the LCD shows, and command issuing: placing a target to a fraction of
//! an LCD pixel by intensity (section 4.1.5 of the paper).
//!
//! A crosshair's vertical line is `line_stripes` full stripes; moving it by less than
//! a stripe pitch `p` lights the stripe next to it on the side of the move with a
//! code from the horizontal tone basis. A line of n stripes with a side stripe of
//! luminance l has its centroid moved by `p l (n + 1) / 2 / (n + l)` (for n = 1,
//! `p l / (1 + l)`: Table 1). Between two basis states, a fraction of the pixels along
//! the line take the one and the rest the other ("fractional commands"). Moves of
//! more than half a pitch take the next stripe as the reference. The horizontal line
//! moves the same way by whole-pixel rows with the vertical tone basis.
//!
//! ```
//! use pixelstage_vision::display::DisplayModel;
//! use pixelstage_vision::targets::Basis;
//! let d = DisplayModel::default();
//! let b = Basis::paper_horizontal(&d, 1);
//! let shifts: Vec<f64> = b.shifts_um.iter().map(|s| (s * 100.0).round() / 100.0).collect();
//! assert_eq!(shifts, vec![0.0, 32.58, 49.0]);
//! ```

use crate::display::{DisplayModel, Framebuffer};

/// A tone basis: codes of the side stripe (or row) and the centroid shift each gives,
/// ascending.
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    /// Codes, ascending shift.
    pub codes: Vec<u8>,
    /// Shift of each code, um.
    pub shifts_um: Vec<f64>,
}

/// Shift, in pitches, of a line of `n` full units with a side unit of luminance `l`.
pub fn side_shift(n: u32, l: f64) -> f64 {
    let n = n as f64;
    l * (n + 1.0) / 2.0 / (n + l)
}

impl Basis {
    /// The model's shifts for `codes` on a line of `n` units of pitch `pitch_um`.
    pub fn from_model(d: &DisplayModel, codes: &[u8], n: u32, pitch_um: f64) -> Self {
        let mut pairs: Vec<(u8, f64)> = codes
            .iter()
            .map(|&c| (c, pitch_um * side_shift(n, d.luminance(c))))
            .collect();
        pairs.sort_by(|a, b| a.1.total_cmp(&b.1));
        pairs.dedup_by(|a, b| a.1 == b.1);
        Self {
            codes: pairs.iter().map(|p| p.0).collect(),
            shifts_um: pairs.iter().map(|p| p.1).collect(),
        }
    }

    /// The paper's horizontal basis {0, 127, 255} for a line of `n` stripes.
    pub fn paper_horizontal(d: &DisplayModel, n: u32) -> Self {
        Self::from_model(d, &[0, 127, 255], n, d.stripe_pitch_um())
    }

    /// The paper's vertical basis {0, 80, 130, 180, 255} for a line of `n` rows.
    pub fn paper_vertical(d: &DisplayModel, n: u32) -> Self {
        Self::from_model(d, &[0, 80, 130, 180, 255], n, d.pixel_h_um)
    }

    /// Every code 0..=255 (the finest basis an 8-bit display offers).
    pub fn full(d: &DisplayModel, n: u32, pitch_um: f64) -> Self {
        let codes: Vec<u8> = (0..=255).collect();
        Self::from_model(d, &codes, n, pitch_um)
    }

    /// Largest shift the basis reaches, um.
    pub fn max_um(&self) -> f64 {
        *self.shifts_um.last().unwrap_or(&0.0)
    }

    /// Codes for `n_pixels` pixels along a line so that their mean shift is `s_um`
    /// (clamped to the basis' range): the two bracketing basis states, the upper one
    /// on `round(f n)` pixels spread evenly along the line.
    pub fn mix(&self, s_um: f64, n_pixels: usize) -> Vec<u8> {
        if self.codes.len() < 2 {
            // A basis of one state (or none) can only show that state.
            return vec![self.codes.first().copied().unwrap_or(0); n_pixels];
        }
        let s = s_um.clamp(0.0, self.max_um());
        let i = self
            .shifts_um
            .partition_point(|&v| v <= s)
            .clamp(1, self.shifts_um.len() - 1);
        let (a, b) = (self.shifts_um[i - 1], self.shifts_um[i]);
        let f = if b > a { (s - a) / (b - a) } else { 0.0 };
        // An even count, spread evenly (Bresenham) over the first half and mirrored
        // onto the second: the pattern is symmetric about the line's middle (the
        // crossing) and does not tilt the fitted line.
        let half = n_pixels / 2;
        let k = 2 * (f * half as f64).round() as usize;
        let spread = |m: usize, k: usize, n: usize| (m + 1) * k / n.max(1) > m * k / n.max(1);
        let mut upper = vec![false; n_pixels];
        for m in 0..half {
            if spread(m, k / 2, half) {
                upper[m] = true;
                upper[n_pixels - 1 - m] = true;
            }
        }
        upper
            .into_iter()
            .map(|u| if u { self.codes[i] } else { self.codes[i - 1] })
            .collect()
    }

    /// The basis code whose shift is nearest `s_um`.
    pub fn nearest(&self, s_um: f64) -> u8 {
        self.codes
            .iter()
            .zip(&self.shifts_um)
            .min_by(|a, b| (a.1 - s_um).abs().total_cmp(&(b.1 - s_um).abs()))
            .map_or(0, |(c, _)| *c)
    }

    /// Codes for the pixels `along` a line (their offsets from the crossing, in LCD
    /// pixels): those within `near` of the crossing, which a locator cannot read
    /// apart from the other line, take the nearest basis state; the fraction is
    /// mixed over the others, so that what a locator sees averages to `s_um`.
    pub fn mix_along(&self, s_um: f64, along: &[i64], near: i64) -> Vec<u8> {
        let far: Vec<usize> = (0..along.len())
            .filter(|&i| along[i].abs() > near)
            .collect();
        let mixed = self.mix(s_um, far.len());
        let mut out = vec![self.nearest(s_um); along.len()];
        for (i, c) in far.into_iter().zip(mixed) {
            out[i] = c;
        }
        out
    }

    /// Mean shift the codes of [`Basis::mix`] give, um.
    pub fn mean_shift_um(&self, codes: &[u8]) -> f64 {
        let sum: f64 = codes
            .iter()
            .map(|c| {
                let i = self.codes.iter().position(|x| x == c).unwrap_or(0);
                self.shifts_um[i]
            })
            .sum();
        sum / codes.len().max(1) as f64
    }
}

/// Layout of the crosshair target, in LCD pixels and stripes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrosshairSpec {
    /// Width of the vertical line, stripes (3 = one LCD pixel).
    pub line_stripes: u32,
    /// Thickness of the horizontal line, pixel rows.
    pub line_rows: u32,
    /// Half-length of each arm, LCD pixels.
    pub arm_px: u32,
    /// Show the four reference elements.
    pub reference_elements: bool,
    /// Offset of each reference element from the centre along x and y, LCD pixels.
    pub ref_offset_px: u32,
    /// Side of each reference element, LCD pixels.
    pub ref_size_px: u32,
}

impl Default for CrosshairSpec {
    fn default() -> Self {
        Self {
            line_stripes: 3,
            line_rows: 1,
            arm_px: 10,
            reference_elements: true,
            ref_offset_px: 5,
            ref_size_px: 1,
        }
    }
}

/// The tone bases used to place a crosshair.
#[derive(Debug, Clone, PartialEq)]
pub struct Bases {
    /// Side-stripe basis (horizontal moves).
    pub horizontal: Basis,
    /// Side-row basis (vertical moves).
    pub vertical: Basis,
}

impl Bases {
    /// The paper's bases for a crosshair of this layout.
    pub fn paper(d: &DisplayModel, spec: &CrosshairSpec) -> Self {
        Self {
            horizontal: Basis::paper_horizontal(d, spec.line_stripes),
            vertical: Basis::paper_vertical(d, spec.line_rows),
        }
    }

    /// Every code as a basis state.
    pub fn full(d: &DisplayModel, spec: &CrosshairSpec) -> Self {
        Self {
            horizontal: Basis::full(d, spec.line_stripes, d.stripe_pitch_um()),
            vertical: Basis::full(d, spec.line_rows, d.pixel_h_um),
        }
    }
}

/// Where a line of `n` units of pitch `p` goes for a centre at `x`: the first unit's
/// index and the residual shift (-p/2..=p/2) the side unit must give.
fn place(x: f64, n: u32, p: f64, first_centre: impl Fn(i64) -> f64) -> (i64, f64) {
    // Centre of a line whose first unit is k: first_centre(k) + (n - 1) p / 2.
    let half = (n as f64 - 1.0) * p / 2.0;
    let k = ((x - half - first_centre(0)) / p).round() as i64;
    (k, x - (first_centre(k) + half))
}

/// Framebuffer window showing the crosshair centred at (`x_um`, `y_um`) on the LCD.
pub fn crosshair(
    d: &DisplayModel,
    spec: &CrosshairSpec,
    bases: &Bases,
    x_um: f64,
    y_um: f64,
) -> Framebuffer {
    let p = d.stripe_pitch_um();
    let (k, rx) = place(x_um, spec.line_stripes, p, |k| d.stripe_x_um(k));
    let (j, ry) = place(y_um, spec.line_rows, d.pixel_h_um, |j| d.row_y_um(j));
    let n_s = spec.line_stripes as i64;
    let n_r = spec.line_rows as i64;
    // The LCD pixel holding the line's middle stripe, and the arms' extent.
    let i_mid = (k + n_s / 2).div_euclid(3);
    let j_mid = j + n_r / 2;
    let arm = spec.arm_px as i64;
    let margin = 2 + if spec.reference_elements {
        (spec.ref_offset_px + spec.ref_size_px) as i64
    } else {
        0
    };
    let reach = arm.max(margin) + 2;
    let mut fb = Framebuffer::black(
        3 * (i_mid - reach),
        j_mid - reach,
        (3 * (2 * reach + 1)) as usize,
        (2 * reach + 1) as usize,
    );
    // Horizontal line: whole pixels along x.
    let (i0, i1) = (i_mid - arm, i_mid + arm);
    for jj in j..j + n_r {
        for ii in i0..=i1 {
            fb.set_pixel(ii, jj, 255);
        }
    }
    // Vertical line: stripes along y.
    let (j0, j1) = (j_mid - arm, j_mid + arm);
    for jj in j0..=j1 {
        for kk in k..k + n_s {
            fb.set(kk, jj, 255);
        }
    }
    // Side stripe of the vertical line, on the rows of its arms (not the crossing).
    let v_rows: Vec<i64> = (j0..=j1).filter(|jj| *jj < j || *jj >= j + n_r).collect();
    let side_k = if rx >= 0.0 { k + n_s } else { k - 1 };
    // Pixels within three LCD pixels of the crossing are not mixed (see mix_along).
    const NEAR: i64 = 2;
    let along: Vec<i64> = v_rows.iter().map(|jj| jj - j_mid).collect();
    for (jj, code) in v_rows
        .iter()
        .zip(bases.horizontal.mix_along(rx.abs(), &along, NEAR))
    {
        fb.set(side_k, *jj, code);
    }
    // Side row of the horizontal line, on the pixels of its arms.
    let h_cols: Vec<i64> = (i0..=i1)
        .filter(|ii| {
            let (a, b) = (3 * ii, 3 * ii + 2);
            b < k || a >= k + n_s
        })
        .collect();
    let side_j = if ry >= 0.0 { j + n_r } else { j - 1 };
    let along: Vec<i64> = h_cols.iter().map(|ii| ii - i_mid).collect();
    for (ii, code) in h_cols
        .iter()
        .zip(bases.vertical.mix_along(ry.abs(), &along, NEAR))
    {
        fb.set_pixel(*ii, side_j, code);
    }
    if spec.reference_elements {
        let o = spec.ref_offset_px as i64;
        let sz = spec.ref_size_px as i64;
        for (sx, sy) in [(-1, -1), (-1, 1), (1, -1), (1, 1)] {
            // A square of sz x sz pixels centred o pixels out along both axes.
            let (ci, cj) = (i_mid + sx * o, j_mid + sy * o);
            for di in 0..sz {
                for dj in 0..sz {
                    fb.set_pixel(ci - sz / 2 + di, cj - sz / 2 + dj, 255);
                }
            }
        }
    }
    fb
}

/// Where the reference elements of a crosshair at (`x_um`, `y_um`) are, um, in the
/// order (-,-), (-,+), (+,-), (+,+); their spacing gives the magnification.
pub fn reference_elements_um(
    d: &DisplayModel,
    spec: &CrosshairSpec,
    x_um: f64,
    y_um: f64,
) -> [(f64, f64); 4] {
    let p = d.stripe_pitch_um();
    let (k, _) = place(x_um, spec.line_stripes, p, |k| d.stripe_x_um(k));
    let (j, _) = place(y_um, spec.line_rows, d.pixel_h_um, |j| d.row_y_um(j));
    let i_mid = (k + spec.line_stripes as i64 / 2).div_euclid(3);
    let j_mid = j + spec.line_rows as i64 / 2;
    let o = spec.ref_offset_px as i64;
    let sz = spec.ref_size_px as i64;
    // Centre of an sz-pixel square starting at ci - sz/2.
    let off = |c: i64| c - sz / 2 + (sz - 1) / 2;
    let mut out = [(0.0, 0.0); 4];
    for (n, (sx, sy)) in [(-1, -1), (-1, 1), (1, -1), (1, 1)].into_iter().enumerate() {
        let ci = off(i_mid + sx * o) as f64 + if sz % 2 == 0 { 0.5 } else { 0.0 };
        let cj = off(j_mid + sy * o) as f64 + if sz % 2 == 0 { 0.5 } else { 0.0 };
        out[n] = (ci * d.pixel_w_um, cj * d.pixel_h_um);
    }
    out
}

/// Layout of the checkered target: four grey areas meeting at the centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckerSpec {
    /// Codes of the four areas: top-left, top-right, bottom-left, bottom-right.
    pub greys: [u8; 4],
    /// Half-size of the pattern, LCD pixels.
    pub half_px: u32,
}

impl Default for CheckerSpec {
    fn default() -> Self {
        Self {
            greys: [230, 40, 40, 230],
            half_px: 10,
        }
    }
}

/// Code whose luminance is closest to `l` (0..1).
fn code_for(d: &DisplayModel, l: f64) -> u8 {
    (0..=255u8)
        .min_by(|&a, &b| {
            (d.luminance(a) - l)
                .abs()
                .total_cmp(&(d.luminance(b) - l).abs())
        })
        .unwrap_or(0)
}

/// Framebuffer window showing the checker with its corner at (`x_um`, `y_um`). The
/// corner lies on a stripe boundary and a row boundary; the remainder is issued by
/// the intensity of the stripe column and the pixel row at the boundary, which take
/// the luminance between their two neighbours that moves the edge by the remainder.
pub fn checker(d: &DisplayModel, spec: &CheckerSpec, x_um: f64, y_um: f64) -> Framebuffer {
    let p = d.stripe_pitch_um();
    let ph = d.pixel_h_um;
    // Boundary between stripe columns kb - 1 and kb is at stripe_x(kb) - p/2.
    let kb = ((x_um + p / 2.0 - d.stripe_x_um(0)) / p).floor() as i64;
    let fx = (x_um - (d.stripe_x_um(kb) - p / 2.0)) / p; // 0..1 into stripe kb
    let jb = ((y_um + ph / 2.0) / ph).floor() as i64;
    let fy = (y_um - (d.row_y_um(jb) - ph / 2.0)) / ph; // 0..1 into row jb
    let h = spec.half_px as i64;
    let (kmin, kmax) = (kb - 3 * h, kb + 3 * h - 1);
    let (jmin, jmax) = (jb - h, jb + h - 1);
    let mut fb = Framebuffer::black(
        kmin - 3,
        jmin - 2,
        (kmax - kmin + 7) as usize,
        (jmax - jmin + 5) as usize,
    );
    let [tl, tr, bl, br] = spec.greys.map(|g| d.luminance(g));
    for jj in jmin..=jmax {
        // Rows at or above jb belong to the top half (y up); row jb is the boundary
        // row: a fraction (1 - fy) of it is top, fy bottom.
        let (left, right) = if jj > jb {
            (tl, tr)
        } else if jj < jb {
            (bl, br)
        } else {
            (tl * (1.0 - fy) + bl * fy, tr * (1.0 - fy) + br * fy)
        };
        for kk in kmin..=kmax {
            let l = if kk < kb {
                left
            } else if kk > kb {
                right
            } else {
                // Stripe kb: a fraction fx of it is left, (1 - fx) right.
                left * fx + right * (1.0 - fx)
            };
            // The camera's stripe weight scales both neighbours alike, so the
            // fraction is the same in radiance.
            fb.set(kk, jj, code_for(d, l));
        }
    }
    fb
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::display::Emission;

    #[test]
    fn table_1_and_the_fractional_command_of_the_paper() {
        let d = DisplayModel::default();
        let b = Basis::paper_horizontal(&d, 1);
        assert!((b.shifts_um[1] - 32.58).abs() < 0.005);
        // 34 um over 100 pixels: about 9 % at 49.00, the rest at 32.58 (the paper
        // rounds to 12 % / 88 %); an even count, placed symmetrically.
        let codes = b.mix(34.0, 100);
        let high = codes.iter().filter(|&&c| c == 255).count();
        assert_eq!(high, 8);
        assert!(codes.iter().eq(codes.iter().rev()));
        assert!((b.mean_shift_um(&codes) - 34.0).abs() < 0.2);
    }

    #[test]
    fn crosshair_centroid_follows_the_command_to_the_mixing_resolution() {
        let d = DisplayModel::default();
        let spec = CrosshairSpec {
            reference_elements: false,
            ..CrosshairSpec::default()
        };
        let bases = Bases::full(&d, &spec);
        for &(x, y) in &[(0.0, 0.0), (12.0, -7.0), (60.0, 140.0), (-333.0, 1001.0)] {
            let fb = crosshair(&d, &spec, &bases, x, y);
            let e = Emission::new(&d, &fb);
            // Centroid of the vertical line alone (rows away from the crossing) and of
            // the horizontal line alone.
            let (mut s, mut sx) = (0.0, 0.0);
            let (mut t, mut ty) = (0.0, 0.0);
            for (r, &ry) in e.row_y_um.iter().enumerate() {
                for (c, &cx) in e.col_x_um.iter().enumerate() {
                    let v = e.radiance[r * e.cols() + c];
                    if (ry - y).abs() > 600.0 && (cx - x).abs() < 300.0 {
                        s += v;
                        sx += v * cx;
                    }
                    if (cx - x).abs() > 600.0 && (ry - y).abs() < 600.0 {
                        t += v;
                        ty += v * ry;
                    }
                }
            }
            // 18 rows of mixing on the vertical line with the full basis: well under 1 um.
            assert!((sx / s - x).abs() < 1.0, "x {x}: {}", sx / s);
            assert!((ty / t - y).abs() < 2.0, "y {y}: {}", ty / t);
        }
    }

    #[test]
    fn checker_edge_moves_with_the_command() {
        let d = DisplayModel::default();
        let spec = CheckerSpec::default();
        // Along a row in the top half, the luminance step from left to right sits at
        // x: the integral of (l - l_left) over the row equals (x_end - x) (l_r - l_l).
        for &x in &[0.0, 10.0, 49.0, 97.0, -150.0] {
            let fb = checker(&d, &spec, x, 0.0);
            let e = Emission::new(&d, &fb);
            let r = e.rows() - 4; // a top row
            let [tl, tr, ..] = spec.greys.map(|g| d.luminance(g));
            let x_end = e.col_x_um[e.cols() - 4] + d.stripe_pitch_um() / 2.0;
            let mut area = 0.0;
            for c in 3..e.cols() - 3 {
                let l = e.radiance[r * e.cols() + c];
                area += (l - tl) * d.stripe_pitch_um();
            }
            let edge = x_end - area / (tr - tl);
            assert!((edge - x).abs() < 0.5, "x {x}: edge {edge}");
        }
    }
}
