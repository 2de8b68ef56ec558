//! `pixelstage render` and `pixelstage locate`: the vision library on files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_interfaces::msg::status;
use pixelstage_vision::locate::fit::{refine_multistart, Model};
use pixelstage_vision::locate::fit_rotated::refine_rotated;
use pixelstage_vision::locate::{ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

/// Where the target sits on the LCD in frames made by `render`: the crosshair's
/// centre on a pixel centre, the checker's corner on a stripe and row boundary, so
/// that no sub-pixel command is needed and the ground truth is exact.
fn target_on_lcd(l: &Launch) -> (f64, f64) {
    match l.display.pattern {
        PatternKind::Crosshair => (0.0, 0.0),
        PatternKind::Checker => (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0),
    }
}

/// The launch file whose `[display]` and `[camera]` describe the frames.
pub fn load(launch: Option<&Path>, pattern: PatternKind) -> Result<Launch> {
    let mut l = match launch {
        Some(p) => Launch::load(p)?,
        None => Launch::parse(Launch::DEFAULT_TEXT, "deploy/sim.toml (built in)")?,
    };
    l.display.pattern = pattern;
    Ok(l)
}

/// Render one frame to `out` (8-bit grayscale PNG); returns the ground truth as JSON.
pub fn render(
    l: &Launch,
    x_um: f64,
    y_um: f64,
    theta_deg: f64,
    seed: Option<u64>,
    out: &Path,
) -> Result<serde_json::Value> {
    for (name, v) in [
        ("--x-um", x_um),
        ("--y-um", y_um),
        ("--theta-deg", theta_deg),
    ] {
        if !v.is_finite() {
            bail!("{name} {v}: must be a finite number");
        }
    }
    let cam = Camera::from_launch(l);
    let scene = Scene::from_launch(l);
    let (tx, ty) = target_on_lcd(l);
    // Put the stage so that the target's centre is at (x, y) in the world.
    let pose = Pose::placing((tx, ty), (x_um, y_um), theta_deg.to_radians());
    let em = scene.emission(tx, ty);
    let mut r = Renderer::new(cam);
    let img = match seed {
        Some(s) => r.render_vec(&em, &[pose], s),
        None => r.noise_free_vec(&em, &[pose]),
    };
    image::GrayImage::from_raw(cam.width as u32, cam.height as u32, img)
        .context("frame buffer of the wrong size")?
        .save(out)
        .with_context(|| format!("cannot write {}", out.display()))?;
    let (u, v) = cam.project(x_um, y_um);
    Ok(serde_json::json!({
        "file": out.display().to_string(),
        "pattern": format!("{:?}", l.display.pattern).to_lowercase(),
        "x_px": u, "y_px": v, "theta_deg": theta_deg,
        "x_um": x_um, "y_um": y_um, "um_per_px": cam.um_per_px,
        "width": cam.width, "height": cam.height,
        "noise": seed.is_some(),
    }))
}

/// Largest weighted residual per pixel for which the model fit's result is taken.
const MAX_CHI2: f64 = 4.0;

fn read_png(path: &Path) -> Result<(Vec<u8>, usize, usize, u8)> {
    pixelstage_vision::png::read_gray(path)
}

fn status_name(s: u32) -> &'static str {
    match s {
        status::OK => "ok",
        status::NOT_FOUND => "not_found",
        status::LOW_CONTRAST => "low_contrast",
        _ => "fit_failed",
    }
}

/// Locate the target in each file, printing one JSON object per line. Returns false
/// if any file could not be read.
pub fn locate(l: &Launch, method_fit: bool, files: &[PathBuf]) -> Result<bool> {
    let scene = Scene::from_launch(l);
    let (tx, ty) = target_on_lcd(l);
    let em = scene.emission(tx, ty);
    let mut model = Model::default();
    let mut all_read = true;
    for f in files {
        let name = f.display().to_string();
        let line = match read_png(f) {
            Err(e) => {
                all_read = false;
                serde_json::json!({"file": name, "status": "unreadable", "error": format!("{e:#}")})
            }
            Ok((data, w, h, bits)) => {
                let view = ImageView::new(&data, w, h, w).context("frame")?;
                let p = TargetLocator::from_launch(l).locate(&view);
                let mut method = "paper";
                let (mut x, mut y, mut sig, mut theta) = (p.x_px, p.y_px, p.sigma_px, p.theta_rad);
                if p.ok() && method_fit {
                    // The model fit needs the frame's camera: the launch file's.
                    let mut cam = Camera::from_launch(l);
                    if (cam.width, cam.height) == (w, h) {
                        cam.fixed_pattern_seed = 0;
                        let (wx, wy) = cam.unproject(p.x_px, p.y_px);
                        // Unrotated: the separable model; rotated: rotation free too.
                        let th = p.theta_rad;
                        let r = if th.abs() < 1e-3 {
                            let init = Pose {
                                x_um: wx - tx,
                                y_um: wy - ty,
                                theta_rad: 0.0,
                            };
                            refine_multistart(&cam, &em, &view, init, &mut model)
                        } else {
                            let init = Pose::placing((tx, ty), (wx, wy), th);
                            refine_rotated(&cam, &em, |u, v| view.row(v)[u] as f64, init)
                        };
                        // A frame the model cannot explain down to its noise is not
                        // this display's: keep the paper's result.
                        if r.status == status::OK && r.chi2_per_px < MAX_CHI2 {
                            let (fx, fy) = r.pose.apply(tx, ty);
                            let (u, v) = cam.project(fx, fy);
                            (x, y, sig, theta) = (u, v, r.sigma_px, r.pose.theta_rad);
                            method = "fit";
                        }
                    }
                }
                let num = |v: f64| {
                    if v.is_finite() {
                        serde_json::json!(v)
                    } else {
                        serde_json::Value::Null
                    }
                };
                serde_json::json!({
                    "file": name, "x_px": num(x), "y_px": num(y),
                    "theta_deg": num(theta.to_degrees()),
                    "status": status_name(p.status), "method": method,
                    "sigma_px": [num(sig[0]), num(sig[1])], "bits": bits,
                    "um_per_px_from_reference": num(p.um_per_px),
                })
            }
        };
        println!("{line}");
    }
    Ok(all_read)
}
