//! `pixelstage render` and `pixelstage locate`: the vision library on files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_interfaces::msg::status;
use pixelstage_vision::display::Emission;
use pixelstage_vision::locate::fit::{refine_multistart, Model};
use pixelstage_vision::locate::fit_rotated::refine_rotated;
use pixelstage_vision::locate::frame::Frame;
use pixelstage_vision::locate::generic::GenericFit;
use pixelstage_vision::locate::{locate_generic, Found, ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

/// Where the target sits on the LCD in frames made by `render`: the crosshair's
/// centre on a pixel centre, the checker's corner on a stripe and row boundary, so
/// that no sub-pixel command is needed and the ground truth is exact.
pub fn target_on_lcd(l: &Launch) -> (f64, f64) {
    match l.display.pattern {
        PatternKind::Crosshair => (0.0, 0.0),
        PatternKind::Checker => (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0),
    }
}

/// The launch file whose `[display]` and `[camera]` describe the frames.
pub fn load(launch: Option<&Path>, pattern: PatternKind) -> Result<Launch> {
    let mut l = launch_or_builtin(launch)?;
    l.display.pattern = pattern;
    Ok(l)
}

/// The launch file at `launch`, or the built-in one.
pub fn launch_or_builtin(launch: Option<&Path>) -> Result<Launch> {
    if let Some(b) = launch.map(crate::builtin::resolve).transpose()?.flatten() {
        return b.launch();
    }
    Ok(match launch {
        Some(p) => Launch::load(p)?,
        None => Launch::parse(Launch::DEFAULT_TEXT, "deploy/sim.toml (built in)")?,
    })
}

/// `pixelstage lcd`: show the launch file's target at (`x_um`, `y_um`) on the LCD
/// window for `seconds` (default: until it is closed). Positions must lie on the
/// LCD's plausible extent (|x|, |y| <= 1 m), the time within 0.01 s to 1e6 s.
pub fn show_on_lcd(
    launch: Option<&Path>,
    x_um: f64,
    y_um: f64,
    seconds: Option<f64>,
) -> Result<()> {
    for (name, v) in [("--x-um", x_um), ("--y-um", y_um)] {
        if !(v.is_finite() && v.abs() <= 1e6) {
            bail!("{name} {v}: must be a finite position within 1e6 um (1 m) of the LCD's origin");
        }
    }
    if let Some(s) = seconds {
        if !(s.is_finite() && (0.01..=1e6).contains(&s)) {
            bail!("--seconds {s}: must be 0.01 to 1e6");
        }
    }
    let l = launch_or_builtin(launch)?;
    pixelstage_vision::lcd::show_for(&l, x_um, y_um, seconds.unwrap_or(f64::INFINITY))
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
    // A frame whose target centre is off the sensor has nothing to locate: refused
    // (no file written), with the field of view.
    let (u, v) = cam.project(x_um, y_um);
    if !((0.0..cam.width as f64).contains(&u) && (0.0..cam.height as f64).contains(&v)) {
        bail!(
            "--x-um {x_um} --y-um {y_um}: the target's centre would be at ({u:.1}, {v:.1}) px, outside the {} x {} px frame; the field of view is {:.0} x {:.0} um around the principal point",
            cam.width,
            cam.height,
            cam.width as f64 * cam.um_per_px,
            cam.height as f64 * cam.um_per_px
        );
    }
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
    Ok(serde_json::json!({
        "file": out.display().to_string(),
        "pattern": format!("{:?}", l.display.pattern).to_lowercase(),
        "x_px": u, "y_px": v, "theta_deg": theta_deg,
        "x_um": x_um, "y_um": y_um, "um_per_px": cam.um_per_px,
        "width": cam.width, "height": cam.height,
        "noise": seed.is_some(),
    }))
}

/// Largest weighted residual per pixel for which the display-aware fit's result is
/// taken.
const MAX_CHI2: f64 = 4.0;

/// Which locator `pixelstage locate` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The better-posed of the generic and the display-aware fit (the smaller
    /// residual per pixel).
    Fit,
    /// The generic model fit: nothing but the frame.
    Generic,
    /// The display-aware fit: the launch file's display and camera.
    Display,
    /// The paper's method.
    Paper,
}

fn status_name(s: pixelstage_interfaces::msg::Status) -> &'static str {
    s.name()
}

fn num(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// One located frame, as `locate` prints it.
struct Located {
    method: &'static str,
    x: f64,
    y: f64,
    theta: f64,
    sigma: [f64; 2],
    crlb: [f64; 2],
    chi2_per_px: f64,
    rms_dn: f64,
    extra: serde_json::Value,
}

impl Located {
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "status": "ok", "method": self.method,
            "x_px": num(self.x), "y_px": num(self.y),
            "theta_deg": num(self.theta.to_degrees()),
            "sigma_px": [num(self.sigma[0]), num(self.sigma[1])],
            "crlb_px": {"x": num(self.crlb[0]), "y": num(self.crlb[1]),
                        "radial": num(self.crlb[0].hypot(self.crlb[1]))},
            "residual": {"chi2_per_px": num(self.chi2_per_px), "rms_dn": num(self.rms_dn)},
            "model": self.extra,
        })
    }
}

fn generic_json(g: &GenericFit) -> serde_json::Value {
    let levels: Vec<_> = g.levels.iter().map(|&v| num(v)).collect();
    serde_json::json!({
        "blur_sigma_px": num(g.blur_sigma_px),
        "pillbox_radius_px": num(g.pillbox_radius_px),
        "line_width_px": [num(g.line_width_px[0]), num(g.line_width_px[1])],
        "levels_dn": levels,
        "gain_field": g.gain_field.iter().map(|&v| num(v)).collect::<Vec<_>>(),
        "noise": {"read_dn": num(g.noise.0.sqrt()), "shot_dn2_per_dn": num(g.noise.1)},
        "pixels": g.pixels, "masked": g.masked, "evaluations": g.iterations,
    })
}

/// The display-aware fit from the paper's result `p`, or why not.
fn display_fit(
    l: &Launch,
    em: &Emission,
    view: &ImageView,
    p: &Found,
    model: &mut Model,
) -> Result<Located, String> {
    if !p.ok() {
        return Err(format!(
            "the display-aware fit starts from the paper's method, which gave {}",
            status_name(p.status)
        ));
    }
    let (tx, ty) = target_on_lcd(l);
    let mut cam = Camera::from_launch(l);
    if (cam.width, cam.height) != (view.width, view.height) {
        return Err(format!(
            "the display-aware fit needs the launch file's camera ({} x {} px); the frame is {} x {}",
            cam.width, cam.height, view.width, view.height
        ));
    }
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
        refine_multistart(&cam, em, view, init, model)
    } else {
        let init = Pose::placing((tx, ty), (wx, wy), th);
        refine_rotated(&cam, em, |u, v| view.row(v)[u] as f64, init)
    };
    if r.status != status::OK {
        return Err("the display-aware fit did not converge".into());
    }
    let (fx, fy) = r.pose.apply(tx, ty);
    let (u, v) = cam.project(fx, fy);
    Ok(Located {
        method: "display",
        x: u,
        y: v,
        theta: r.pose.theta_rad,
        sigma: r.sigma_px,
        crlb: r.sigma_px,
        chi2_per_px: r.chi2_per_px,
        rms_dn: f64::NAN,
        extra: serde_json::json!({"gain": num(r.gain), "offset_dn": num(r.offset_dn)}),
    })
}

/// Locate the target in one frame by `method`.
pub fn locate_one(
    l: &Launch,
    em: &Emission,
    method: Method,
    frame: &Frame,
    model: &mut Model,
) -> serde_json::Value {
    let pattern = l.display.pattern;
    // The paper's method and the display-aware fit read 8 bits (16-bit frames: the
    // top 8); the generic fit alone needs no copy.
    let needs_paper = matches!(method, Method::Paper | Method::Display | Method::Fit);
    let eight: Vec<u8> = if needs_paper {
        (0..frame.height)
            .flat_map(|y| (0..frame.width).map(move |x| (x, y)))
            .map(|(x, y)| {
                let v = frame.at(x, y);
                if frame.bits == 8 {
                    v as u8
                } else {
                    (v as u32 >> 8) as u8
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    let view = ImageView::new(&eight, frame.width, frame.height, frame.width);
    let paper = match (needs_paper, view) {
        (true, Some(v)) => Some(TargetLocator::from_launch(l).locate(&v)),
        _ => None,
    };
    let fail = |status: pixelstage_interfaces::msg::Status, method: &str, reason: String| serde_json::json!({"status": status_name(status), "method": method, "reason": reason});
    let generic = || locate_generic(frame, pattern);
    let display = |model: &mut Model| match (view, &paper) {
        (Some(v), Some(p)) => display_fit(l, em, &v, p, model),
        _ => Err("the frame is empty".to_string()),
    };
    match method {
        Method::Paper => {
            let Some(p) = paper else {
                return fail(status::NOT_FOUND, "paper", "the frame is empty".into());
            };
            if !p.ok() {
                return serde_json::json!({"status": status_name(p.status), "method": "paper",
                    "reason": "the paper's method found no target"});
            }
            let mut j = Located {
                method: "paper",
                x: p.x_px,
                y: p.y_px,
                theta: p.theta_rad,
                sigma: p.sigma_px,
                crlb: [f64::NAN; 2],
                chi2_per_px: f64::NAN,
                rms_dn: f64::NAN,
                extra: serde_json::json!({}),
            }
            .json();
            j["um_per_px_from_reference"] = num(p.um_per_px);
            j
        }
        Method::Generic => match generic() {
            Ok(g) => generic_located(&g).json(),
            Err((s, why)) => fail(s, "generic", why),
        },
        Method::Display => match display(model) {
            Ok(d) => d.json(),
            Err(why) => fail(status::FIT_FAILED, "display", why),
        },
        Method::Fit => {
            let g = generic();
            let d = display(model);
            // The better-posed model: the one that explains the frame better, both
            // judged under the launch file's camera noise (the generic fit's own
            // noise estimate comes from its residuals and would absorb a misfit).
            let cam = Camera::from_launch(l);
            let cam_noise = (
                cam.read_noise_dn.powi(2) + 1.0 / 12.0,
                1.0 / cam.gain_e_per_dn,
            );
            match (g, d) {
                (Ok(g), Ok(d)) => {
                    let g_chi2 = g.chi2_under(frame, cam_noise);
                    if d.chi2_per_px < MAX_CHI2 && d.chi2_per_px < g_chi2 {
                        let mut j = d.json();
                        j["other"] = serde_json::json!({"method": "generic",
                            "chi2_per_px_camera_noise": num(g_chi2)});
                        j
                    } else {
                        let mut j = generic_located(&g).json();
                        j["other"] = serde_json::json!({"method": "display",
                            "chi2_per_px": num(d.chi2_per_px),
                            "generic_chi2_per_px_camera_noise": num(g_chi2)});
                        j
                    }
                }
                (Ok(g), Err(_)) => generic_located(&g).json(),
                (Err(_), Ok(d)) if d.chi2_per_px < MAX_CHI2 => d.json(),
                (Err((s, why)), Ok(d)) => fail(
                    s,
                    "fit",
                    format!(
                        "{why}; the display-aware fit leaves {:.1} per px of residual (the frame is not this display's)",
                        d.chi2_per_px
                    ),
                ),
                (Err((s, why)), Err(dwhy)) => fail(s, "fit", format!("{why}; {dwhy}")),
            }
        }
    }
}

fn generic_located(g: &GenericFit) -> Located {
    Located {
        method: "generic",
        x: g.x,
        y: g.y,
        theta: g.theta,
        sigma: g.sigma_px,
        crlb: g.crlb_px,
        chi2_per_px: g.chi2_per_px,
        rms_dn: g.rms_dn,
        extra: generic_json(g),
    }
}

/// Locate the target in each file, printing one JSON object per line. Returns false
/// if any file could not be read.
pub fn locate(patterns: &[Launch], method: Method, files: &[PathBuf]) -> Result<bool> {
    // Per pattern tried: its launch, the emission of its target, its fit's model.
    let mut tries: Vec<(&Launch, Emission, Model, String)> = patterns
        .iter()
        .map(|l| {
            let (tx, ty) = target_on_lcd(l);
            let em = Scene::from_launch(l).emission(tx, ty);
            let name = format!("{:?}", l.display.pattern).to_lowercase();
            (l, em, Model::default(), name)
        })
        .collect();
    let mut all_read = true;
    for f in files {
        let name = f.display().to_string();
        let line = match pixelstage_vision::png::read_frame(f) {
            Err(e) => {
                all_read = false;
                serde_json::json!({"file": name, "status": "unreadable", "error": format!("{e:#}")})
            }
            Ok(frame) => {
                // The first pattern found; when none is, the first's answer, with
                // what the others said.
                let mut first: Option<serde_json::Value> = None;
                let mut others = serde_json::Map::new();
                let mut found = None;
                for (l, em, model, pattern) in tries.iter_mut() {
                    let mut j = locate_one(l, em, method, &frame, model);
                    j["pattern"] = serde_json::json!(pattern);
                    if j["status"] == "ok" {
                        found = Some(j);
                        break;
                    }
                    if first.is_none() {
                        first = Some(j);
                    } else {
                        others.insert(pattern.clone(), j["reason"].clone());
                    }
                }
                let mut j = match found {
                    Some(j) => j,
                    None => {
                        let mut j = first.unwrap_or_default();
                        if !others.is_empty() {
                            j["also_tried"] = serde_json::Value::Object(others);
                        }
                        j
                    }
                };
                j["file"] = serde_json::json!(name);
                j["bits"] = serde_json::json!(frame.bits);
                j["width"] = serde_json::json!(frame.width);
                j["height"] = serde_json::json!(frame.height);
                j
            }
        };
        println!("{line}");
    }
    Ok(all_read)
}
