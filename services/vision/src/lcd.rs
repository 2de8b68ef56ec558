//! What the LCD shows: the [`Lcd`] boundary.
//!
//! The supervisor publishes the display state (the target position on the LCD,
//! `supervisor/display`); an [`Lcd`] turns it into what the screen emits, through
//! the launch file's [`Scene`] (display model, target, tone bases). Two of them:
//!
//! - [`SimLcd`]: the simulated display state, the emission the simulated camera
//!   images (used by `crate::source::SimSource`);
//! - `WindowLcd` (cargo feature `window`, module `window`): a real full-screen window
//!   at the screen's native resolution, each screen pixel's R, G and B sub-pixels
//!   set to the codes of the LCD pixel's three stripes ([`paint`]).
//!
//! The `lcd` role ([`run`]) hosts a window in a run; `pixelstage lcd` shows one
//! target position for setting up a bench.
//!
//! Screen placement: LCD pixel (0, 0), the origin of LCD coordinates, is screen pixel
//! (width / 2, height / 2) (columns from the left, rows from the top); LCD x runs
//! right and y up, so LCD pixel (i, j) is screen column width / 2 + i, row
//! height / 2 - j. Stripe k = 3 i + c is sub-pixel c (0 R, 1 G, 2 B) of LCD pixel i.
//! Every screen pixel outside the target's framebuffer window is black.

use anyhow::Result;
use pixelstage_interfaces::launch::Launch;

use crate::display::{Emission, Framebuffer};
use crate::scene::Scene;

#[cfg(feature = "window")]
pub mod window;

/// A display that shows the launch file's target at a position.
pub trait Lcd {
    /// A name for logs (`"simulated"`, `"window"`).
    fn kind(&self) -> &'static str;

    /// Show the target at (`x_um`, `y_um`) on the LCD (until the next call).
    fn show(&mut self, x_um: f64, y_um: f64) -> Result<()>;
}

/// The simulated LCD: the emission of what it shows, rebuilt only when the target
/// moves.
pub struct SimLcd {
    scene: Scene,
    shown: Option<((f64, f64), Emission)>,
}

impl SimLcd {
    /// The launch file's display and target, showing nothing yet.
    pub fn from_launch(l: &Launch) -> Self {
        Self {
            scene: Scene::from_launch(l),
            shown: None,
        }
    }

    /// The emission of what it shows (none before the first [`Lcd::show`]).
    pub fn emission(&self) -> Option<&Emission> {
        self.shown.as_ref().map(|(_, e)| e)
    }
}

impl Lcd for SimLcd {
    fn kind(&self) -> &'static str {
        "simulated"
    }

    fn show(&mut self, x_um: f64, y_um: f64) -> Result<()> {
        let key = (x_um, y_um);
        if self.shown.as_ref().is_none_or(|(k, _)| *k != key) {
            self.shown = Some((key, self.scene.emission(x_um, y_um)));
        }
        Ok(())
    }
}

/// The screen pixel (column, row) of LCD pixel (`i`, `j`) on a `size` (width,
/// height) screen, if it is on the screen.
pub fn screen_pixel(i: i64, j: i64, (w, h): (usize, usize)) -> Option<(usize, usize)> {
    let col = (w / 2) as i64 + i;
    let row = (h / 2) as i64 - j;
    ((0..w as i64).contains(&col) && (0..h as i64).contains(&row))
        .then_some((col as usize, row as usize))
}

/// A rectangle of the screen: first column, first row, columns, rows (never empty).
pub type ScreenRect = (usize, usize, usize, usize);

/// The part of a `size` screen that framebuffer window `fb` covers, if any.
pub fn screen_rect(fb: &Framebuffer, (w, h): (usize, usize)) -> Option<ScreenRect> {
    if fb.cols == 0 || fb.rows == 0 {
        return None;
    }
    let (i0, i1) = (
        fb.k0.div_euclid(3),
        (fb.k0 + fb.cols as i64 - 1).div_euclid(3),
    );
    let (j0, j1) = (fb.j0, fb.j0 + fb.rows as i64 - 1);
    let (c0, c1) = ((w / 2) as i64 + i0, (w / 2) as i64 + i1);
    let (r0, r1) = ((h / 2) as i64 - j1, (h / 2) as i64 - j0);
    let (c0, c1) = (c0.max(0), c1.min(w as i64 - 1));
    let (r0, r1) = (r0.max(0), r1.min(h as i64 - 1));
    (c0 <= c1 && r0 <= r1).then(|| {
        (
            c0 as usize,
            r0 as usize,
            (c1 - c0 + 1) as usize,
            (r1 - r0 + 1) as usize,
        )
    })
}

/// Paint `fb` on a `size` screen into `out` (`width * height` pixels, row-major,
/// 0x00RRGGBB): black, and each LCD pixel of the window with its three stripes'
/// codes as R, G and B. Parts of the window off the screen are left out.
pub fn paint(fb: &Framebuffer, size: (usize, usize), out: &mut [u32]) {
    out.iter_mut().for_each(|p| *p = 0);
    paint_cells(fb, size, out);
}

/// Turn a screen showing `old` (painted by [`paint`] or this) into one showing
/// `new`, touching only the two windows' rectangles; returns them (the damage).
pub fn repaint(
    old: &Framebuffer,
    new: &Framebuffer,
    size: (usize, usize),
    out: &mut [u32],
) -> Vec<ScreenRect> {
    let rects: Vec<ScreenRect> = [screen_rect(old, size), screen_rect(new, size)]
        .into_iter()
        .flatten()
        .collect();
    for &(c0, r0, cols, rows) in &rects {
        for row in r0..r0 + rows {
            out[row * size.0 + c0..row * size.0 + c0 + cols].fill(0);
        }
    }
    paint_cells(new, size, out);
    rects
}

/// OR each stripe's code into its sub-pixel (the window's pixels must be black).
fn paint_cells(fb: &Framebuffer, size: (usize, usize), out: &mut [u32]) {
    for r in 0..fb.rows as i64 {
        let j = fb.j0 + r;
        for c in 0..fb.cols as i64 {
            let k = fb.k0 + c;
            let (i, sub) = (k.div_euclid(3), k.rem_euclid(3));
            if let Some((col, row)) = screen_pixel(i, j, size) {
                let code = fb.get(k, j) as u32;
                out[row * size.0 + col] |= code << (8 * (2 - sub));
            }
        }
    }
}

/// The `lcd` role: show each display state the supervisor publishes in a real
/// window, until the run stops.
#[cfg(feature = "window")]
pub fn run(ctx: &pixelstage_node::Ctx) -> Result<()> {
    window::run(ctx)
}

/// The `lcd` role in a pixelstage built without the window.
#[cfg(not(feature = "window"))]
pub fn run(_ctx: &pixelstage_node::Ctx) -> Result<()> {
    Err(no_window())
}

/// `pixelstage lcd`: show the target at (`x_um`, `y_um`) in a real window for
/// `seconds` (or until the window is closed or the process interrupted).
#[cfg(feature = "window")]
pub fn show_for(l: &Launch, x_um: f64, y_um: f64, seconds: f64) -> Result<()> {
    window::show_for(l, x_um, y_um, seconds)
}

/// `pixelstage lcd` in a pixelstage built without the window.
#[cfg(not(feature = "window"))]
pub fn show_for(_l: &Launch, _x_um: f64, _y_um: f64, _seconds: f64) -> Result<()> {
    Err(no_window())
}

#[cfg(not(feature = "window"))]
fn no_window() -> anyhow::Error {
    anyhow::anyhow!(
        "this pixelstage was built without the LCD window (build it with `--features window`, docs/deploy.md)"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lcd_origin_is_the_screen_centre_with_y_up() {
        assert_eq!(screen_pixel(0, 0, (8, 6)), Some((4, 3)));
        assert_eq!(screen_pixel(1, 1, (8, 6)), Some((5, 2)));
        assert_eq!(screen_pixel(-4, -2, (8, 6)), Some((0, 5)));
        assert_eq!(screen_pixel(4, 0, (8, 6)), None);
        assert_eq!(screen_pixel(0, 4, (8, 6)), None);
    }

    #[test]
    fn each_stripe_code_is_one_sub_pixel_and_the_rest_is_black() {
        // LCD pixels -1 and 0 of row 0 and pixel 0 of row 1, stripes with distinct
        // codes; one stripe column off the screen's left edge.
        let mut fb = Framebuffer::black(-3, 0, 6, 2);
        for (n, k) in (-3..3).enumerate() {
            fb.set(k, 0, 10 + n as u8);
        }
        fb.set(1, 1, 200);
        let size = (4, 4);
        let mut out = vec![0xFFFF_FFFF; 16];
        paint(&fb, size, &mut out);
        let at = |out: &[u32], col: usize, row: usize| out[row * 4 + col];
        assert_eq!(at(&out, 1, 2), 0x000A_0B0C); // LCD (-1, 0): stripes -3, -2, -1
        assert_eq!(at(&out, 2, 2), 0x000D_0E0F); // LCD (0, 0): stripes 0, 1, 2
        assert_eq!(at(&out, 2, 1), 0x0000_C800); // LCD (0, 1): G only
        let lit = out.iter().filter(|&&p| p != 0).count();
        assert_eq!(lit, 3);
        // A window partly off the screen: what is on it is still painted.
        let fb = Framebuffer {
            k0: -9,
            j0: 0,
            cols: 6,
            rows: 1,
            codes: vec![255; 6],
        };
        paint(&fb, size, &mut out);
        assert_eq!(at(&out, 0, 2), 0x00FF_FFFF); // LCD (-2, 0); (-3, 0) is off
        assert_eq!(out.iter().filter(|&&p| p != 0).count(), 1);
    }

    #[test]
    fn repainting_only_the_two_windows_gives_the_full_paint() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let scene = Scene::from_launch(&l);
        let size = (160, 120);
        // Moves by sub-pixel steps, by many pixels, and partly off the screen.
        let at = [(0.0, 0.0), (33.3, -7.0), (5000.0, 2000.0), (-23_000.0, 0.0)];
        let mut screen = vec![0; size.0 * size.1];
        let mut shown = scene.framebuffer(at[0].0, at[0].1);
        paint(&shown, size, &mut screen);
        for (x, y) in &at[1..] {
            let next = scene.framebuffer(*x, *y);
            let damage = repaint(&shown, &next, size, &mut screen);
            let mut want = vec![0xDEAD; size.0 * size.1];
            paint(&next, size, &mut want);
            assert_eq!(screen, want, "at ({x}, {y})");
            assert!(!damage.is_empty() && damage.len() <= 2);
            for (c0, r0, cols, rows) in damage {
                assert!(c0 + cols <= size.0 && r0 + rows <= size.1);
            }
            shown = next;
        }
        assert_eq!(
            screen_rect(&scene.framebuffer(-1e6, 0.0), size),
            None,
            "a window off the screen covers nothing"
        );
    }

    #[test]
    fn the_simulated_lcd_rebuilds_its_emission_only_when_the_target_moves() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let mut lcd = SimLcd::from_launch(&l);
        assert!(lcd.emission().is_none());
        lcd.show(10.0, -5.0).unwrap();
        let first = lcd.emission().unwrap().clone();
        assert_eq!(first, Scene::from_launch(&l).emission(10.0, -5.0));
        lcd.show(10.0, -5.0).unwrap();
        assert_eq!(lcd.emission().unwrap(), &first);
        lcd.show(400.0, -5.0).unwrap();
        assert_ne!(lcd.emission().unwrap(), &first);
    }
}
