//! Calibration of the tone bases through the camera, as the paper did: show the
//! crosshair with the side stripe (or side row) of the whole line at each basis
//! code, locate it with the paper's method (which knows nothing of the command), and
//! take the shift from the code-0 frame as that state's displacement.
//!
//! The paper's vertical basis (58.26, 82.40, 101.00, 122.00 um) "does not fit a
//! linear two-row model"; it is a property of their display and camera. This routine
//! measures ours the same way, so command issuing can use measured shifts.

use crate::display::{DisplayModel, Emission};
use crate::locate::crosshair::CrosshairLocator;
use crate::locate::ImageView;
use crate::render::{Pose, Renderer};
use crate::targets::{crosshair, Bases, Basis, CrosshairSpec};

/// Which line a basis moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// The vertical line, by its side stripe (horizontal moves).
    Horizontal,
    /// The horizontal line, by its side row (vertical moves).
    Vertical,
}

/// Measure the displacement of each of `codes` through `r`'s camera, averaging
/// `frames` noisy frames per code (0: one noise-free frame). Returns the basis with
/// measured shifts, um, sorted by shift.
pub fn measure_basis(
    r: &mut Renderer,
    d: &DisplayModel,
    spec: &CrosshairSpec,
    axis: Axis,
    codes: &[u8],
    frames: u64,
) -> Option<Basis> {
    // A fully lit side row of the paper's largest state marks where the side unit is;
    // the framebuffer of a plain crosshair is the starting point.
    let plain = Bases {
        horizontal: Basis {
            codes: vec![0],
            shifts_um: vec![0.0],
        },
        vertical: Basis {
            codes: vec![0],
            shifts_um: vec![0.0],
        },
    };
    let base = crosshair(d, spec, &plain, 0.0, 0.0);
    let (w, h) = (r.cam.width, r.cam.height);
    let mut read = |fb: &crate::display::Framebuffer| -> Option<(f64, f64)> {
        let em = Emission::new(d, fb);
        let n = frames.max(1);
        let (mut sx, mut sy) = (0.0, 0.0);
        for k in 0..n {
            let img = if frames == 0 {
                r.noise_free_vec(&em, &[Pose::default()])
            } else {
                r.render_vec(&em, &[Pose::default()], 77 + k)
            };
            let view = ImageView::new(&img, w, h, w)?;
            let f = CrosshairLocator::new().locate(&view);
            if !f.ok() {
                return None;
            }
            let (x, y) = r.cam.unproject(f.x_px, f.y_px);
            sx += x;
            sy += y;
        }
        Some((sx / n as f64, sy / n as f64))
    };
    let reference = read(&base)?;
    let n_s = spec.line_stripes as i64;
    let n_r = spec.line_rows as i64;
    // The line's first stripe and row for a target at the origin (see targets::place).
    let k0 = ((-(n_s as f64 - 1.0) * d.stripe_pitch_um() / 2.0 - d.stripe_x_um(0))
        / d.stripe_pitch_um())
    .round() as i64;
    let j0 = ((-(n_r as f64 - 1.0) * d.pixel_h_um / 2.0) / d.pixel_h_um).round() as i64;
    let mut pairs = Vec::new();
    for &c in codes {
        let mut fb = base.clone();
        match axis {
            Axis::Horizontal => {
                // The side stripe on every row of the vertical line except the crossing.
                for j in fb.j0..fb.j0 + fb.rows as i64 {
                    if base.get(k0, j) == 255 && (j < j0 || j >= j0 + n_r) {
                        fb.set(k0 + n_s, j, c);
                    }
                }
            }
            Axis::Vertical => {
                let first = fb.k0.div_euclid(3);
                for i in first..first + (fb.cols / 3) as i64 {
                    let lit = base.get(3 * i, j0) == 255;
                    let crossing = 3 * i + 2 >= k0 && 3 * i < k0 + n_s;
                    if lit && !crossing {
                        fb.set_pixel(i, j0 + n_r, c);
                    }
                }
            }
        }
        let (x, y) = read(&fb)?;
        let s = match axis {
            Axis::Horizontal => x - reference.0,
            Axis::Vertical => y - reference.1,
        };
        pairs.push((c, s));
    }
    pairs.sort_by(|a, b| a.1.total_cmp(&b.1));
    Some(Basis {
        codes: pairs.iter().map(|p| p.0).collect(),
        shifts_um: pairs.iter().map(|p| p.1).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Camera;
    use pixelstage_interfaces::launch::Launch;

    #[test]
    fn measured_basis_agrees_with_the_display_model_on_a_linear_display() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let mut r = Renderer::new(Camera::from_launch(&l));
        let d = DisplayModel::default();
        let spec = CrosshairSpec {
            reference_elements: false,
            ..CrosshairSpec::default()
        };
        let b = measure_basis(&mut r, &d, &spec, Axis::Horizontal, &[0, 127, 255], 0).unwrap();
        let model = Basis::paper_horizontal(&d, spec.line_stripes);
        for (m, e) in b.shifts_um.iter().zip(&model.shifts_um) {
            // The camera sees the emission's centroid to a small fraction of a micrometre.
            assert!((m - e).abs() < 0.3, "measured {m} um vs model {e} um");
        }
        let v = measure_basis(
            &mut r,
            &d,
            &spec,
            Axis::Vertical,
            &[0, 80, 130, 180, 255],
            0,
        )
        .unwrap();
        let model = Basis::paper_vertical(&d, spec.line_rows);
        for (m, e) in v.shifts_um.iter().zip(&model.shifts_um) {
            assert!((m - e).abs() < 1.0, "measured {m} um vs model {e} um");
        }
    }
}
