//! The LCD carried by the stage: its pixel grid, stripes and black matrix, the
//! code-to-luminance curve, and the targets it shows.
//!
//! Each LCD pixel (294 x 292 um by default) has three vertical stripes (R, G, B) of
//! one third of its width (98 um pitch). Only the aperture of each stripe emits; the
//! black matrix around it does not. A monochrome camera weighs the three colours by
//! its spectral response (`stripe_weight`).
//!
//! LCD coordinates are in um, x to the right and y up, with the centre of LCD pixel
//! (column 0, row 0) at the origin: pixel (i, j) is centred at (i pw, j ph) and its
//! stripe c (0, 1, 2) at x = i pw + (c - 1) pw / 3.
//!
//! What the LCD shows near the target is a [`Framebuffer`] window: an 8-bit code per
//! stripe. [`Emission`] turns it into radiances per stripe aperture, which the camera
//! model images.
//!
//! ```
//! use pixelstage_vision::display::DisplayModel;
//! let d = DisplayModel::default();
//! assert!((d.stripe_pitch_um() - 98.0).abs() < 1e-12);
//! // Table 1: the centroid shift of two adjacent stripes at codes (255, 127).
//! assert!((d.two_stripe_shift_um(255, 127) - 32.58).abs() < 0.01);
//! ```

use serde::{Deserialize, Serialize};

/// Code-to-luminance curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Response {
    /// Luminance proportional to the code.
    Linear,
    /// Luminance = (code / 255) ^ gamma.
    Gamma {
        /// Exponent.
        gamma: f64,
    },
}

/// Geometry and response of the LCD.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisplayModel {
    /// Pixel pitch along x, um.
    pub pixel_w_um: f64,
    /// Pixel pitch along y, um.
    pub pixel_h_um: f64,
    /// Emitting fraction of each stripe's width (the rest is black matrix).
    pub fill_x: f64,
    /// Emitting fraction of each pixel's height.
    pub fill_y: f64,
    /// Code-to-luminance curve.
    pub response: Response,
    /// Weight of the R, G, B stripes in the monochrome camera's signal.
    pub stripe_weight: [f64; 3],
}

impl Default for DisplayModel {
    /// The launch file's default display (one place for the defaults).
    fn default() -> Self {
        Self::from_section(&pixelstage_interfaces::launch::DisplaySection::default())
    }
}

impl DisplayModel {
    /// From a launch file's `[display]`.
    pub fn from_section(d: &pixelstage_interfaces::launch::DisplaySection) -> Self {
        Self {
            pixel_w_um: d.pixel_w_um,
            pixel_h_um: d.pixel_h_um,
            fill_x: d.fill_x,
            fill_y: d.fill_y,
            response: if d.gamma == 1.0 {
                Response::Linear
            } else {
                Response::Gamma { gamma: d.gamma }
            },
            stripe_weight: d.stripe_weight,
        }
    }

    /// Stripe pitch, um.
    pub fn stripe_pitch_um(&self) -> f64 {
        self.pixel_w_um / 3.0
    }

    /// Relative luminance (0..1) of a code.
    pub fn luminance(&self, code: u8) -> f64 {
        let v = code as f64 / 255.0;
        match self.response {
            Response::Linear => v,
            Response::Gamma { gamma } => v.powf(gamma),
        }
    }

    /// x of the centre of stripe column `k` (k = 3 i + c), um.
    pub fn stripe_x_um(&self, k: i64) -> f64 {
        let p = self.stripe_pitch_um();
        // Stripe 1 (G) of pixel i is at i * pw.
        (k - 1) as f64 * p
    }

    /// y of the centre of pixel row `j`, um.
    pub fn row_y_um(&self, j: i64) -> f64 {
        j as f64 * self.pixel_h_um
    }

    /// Centroid shift, um, of two adjacent equal-weight stripes at codes (i0, i1)
    /// from the first one's centre: `pitch * L(i1) / (L(i0) + L(i1))` (Table 1).
    pub fn two_stripe_shift_um(&self, i0: u8, i1: u8) -> f64 {
        let (l0, l1) = (self.luminance(i0), self.luminance(i1));
        if l0 + l1 == 0.0 {
            return 0.0;
        }
        self.stripe_pitch_um() * l1 / (l0 + l1)
    }
}

/// A window of the LCD's framebuffer: one code per stripe, stripe columns
/// `k0 .. k0 + cols` (k = 3 i + c) and pixel rows `j0 .. j0 + rows`.
#[derive(Debug, Clone, PartialEq)]
pub struct Framebuffer {
    /// First stripe column.
    pub k0: i64,
    /// First pixel row.
    pub j0: i64,
    /// Stripe columns.
    pub cols: usize,
    /// Pixel rows.
    pub rows: usize,
    /// Codes, row-major (`rows * cols`).
    pub codes: Vec<u8>,
}

impl Framebuffer {
    /// An all-black window.
    pub fn black(k0: i64, j0: i64, cols: usize, rows: usize) -> Self {
        Self {
            k0,
            j0,
            cols,
            rows,
            codes: vec![0; cols * rows],
        }
    }

    /// Code of stripe column `k`, pixel row `j` (0 outside the window).
    pub fn get(&self, k: i64, j: i64) -> u8 {
        let (c, r) = (k - self.k0, j - self.j0);
        if c < 0 || r < 0 || c as usize >= self.cols || r as usize >= self.rows {
            return 0;
        }
        self.codes[r as usize * self.cols + c as usize]
    }

    /// Set the code of stripe column `k`, pixel row `j` (ignored outside the window).
    pub fn set(&mut self, k: i64, j: i64, code: u8) {
        let (c, r) = (k - self.k0, j - self.j0);
        if c < 0 || r < 0 || c as usize >= self.cols || r as usize >= self.rows {
            return;
        }
        self.codes[r as usize * self.cols + c as usize] = code;
    }

    /// Set every stripe of LCD pixel (i, j) to `code`.
    pub fn set_pixel(&mut self, i: i64, j: i64, code: u8) {
        for c in 0..3 {
            self.set(3 * i + c, j, code);
        }
    }
}

/// Radiance of every stripe aperture of a framebuffer window, with the geometry the
/// camera model needs. Radiance 1 is a stripe of weight 1 at code 255.
#[derive(Debug, Clone, PartialEq)]
pub struct Emission {
    /// Centres of the stripe columns, um.
    pub col_x_um: Vec<f64>,
    /// Centres of the pixel rows, um.
    pub row_y_um: Vec<f64>,
    /// Emitting width of a stripe, um.
    pub aperture_w_um: f64,
    /// Emitting height of a pixel row, um.
    pub aperture_h_um: f64,
    /// Radiances, row-major (`row_y_um.len() * col_x_um.len()`).
    pub radiance: Vec<f64>,
}

impl Emission {
    /// The emission of `fb` on display `d`.
    pub fn new(d: &DisplayModel, fb: &Framebuffer) -> Self {
        let col_x_um = (0..fb.cols as i64)
            .map(|c| d.stripe_x_um(fb.k0 + c))
            .collect();
        let row_y_um = (0..fb.rows as i64).map(|r| d.row_y_um(fb.j0 + r)).collect();
        let mut radiance = Vec::with_capacity(fb.codes.len());
        for r in 0..fb.rows {
            for c in 0..fb.cols {
                let k = fb.k0 + c as i64;
                let colour = k.rem_euclid(3) as usize;
                let code = fb.codes[r * fb.cols + c];
                radiance.push(d.stripe_weight[colour] * d.luminance(code));
            }
        }
        Self {
            col_x_um,
            row_y_um,
            aperture_w_um: d.fill_x * d.stripe_pitch_um(),
            aperture_h_um: d.fill_y * d.pixel_h_um,
            radiance,
        }
    }

    /// Number of stripe columns.
    pub fn cols(&self) -> usize {
        self.col_x_um.len()
    }

    /// Number of pixel rows.
    pub fn rows(&self) -> usize {
        self.row_y_um.len()
    }

    /// Radiance-weighted centroid of the whole window, um.
    pub fn centroid_um(&self) -> (f64, f64) {
        let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (r, &y) in self.row_y_um.iter().enumerate() {
            for (c, &x) in self.col_x_um.iter().enumerate() {
                let v = self.radiance[r * self.cols() + c];
                s += v;
                sx += v * x;
                sy += v * y;
            }
        }
        (sx / s, sy / s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_1_is_reproduced_by_a_linear_display() {
        let d = DisplayModel::default();
        let shifts: Vec<f64> = [0u8, 127, 255]
            .iter()
            .map(|&i| d.two_stripe_shift_um(255, i))
            .collect();
        assert!((shifts[0] - 0.0).abs() < 1e-12);
        assert!((shifts[1] - 32.58).abs() < 0.005, "{}", shifts[1]);
        assert!((shifts[2] - 49.00).abs() < 1e-12);
    }

    #[test]
    fn gamma_display_darkens_mid_codes() {
        let d = DisplayModel {
            response: Response::Gamma { gamma: 2.2 },
            ..DisplayModel::default()
        };
        assert!((d.luminance(128) - (128.0f64 / 255.0).powf(2.2)).abs() < 1e-12);
        assert!(d.two_stripe_shift_um(255, 127) < 32.0);
    }

    #[test]
    fn stripe_layout_and_centroid() {
        let d = DisplayModel::default();
        assert_eq!(d.stripe_x_um(1), 0.0); // G of pixel 0
        assert_eq!(d.stripe_x_um(3), 196.0); // R of pixel 1
        let mut fb = Framebuffer::black(-3, -1, 9, 3);
        fb.set_pixel(0, 0, 255);
        let e = Emission::new(&d, &fb);
        let (cx, cy) = e.centroid_um();
        assert!(cx.abs() < 1e-12 && cy.abs() < 1e-12, "({cx}, {cy})");
        // A fourth stripe at full code: the centroid of stripes at -98, 0, 98, 196.
        fb.set(3, 0, 255);
        let (cx, _) = Emission::new(&d, &fb).centroid_um();
        assert!(
            (cx - (-98.0 + 0.0 + 98.0 + 196.0) / 4.0).abs() < 1e-12,
            "{cx}"
        );
    }
}
