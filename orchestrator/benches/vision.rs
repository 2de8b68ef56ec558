//! The vision figures, in one run: accuracy against the Cramer-Rao bound, bias,
//! static repeatability, and the paper's Fig. 25/26 experiment (2 um commands issued
//! by intensity). Frames come from the project's camera model with the default
//! launch file's display and camera.
//!
//! Run: `cargo bench -p pixelstage --bench vision`. Writes results.json, CSVs and
//! plots into target/bench-vision/.

use std::path::PathBuf;

use pixelstage::report::{plot_series, Series};
use pixelstage_interfaces::launch::{BasisKind, Launch};
use pixelstage_vision::crlb::position_bound;
use pixelstage_vision::locate::fit::{refine, refine_with, Model};
use pixelstage_vision::locate::fit_rotated::refine_rotated;
use pixelstage_vision::locate::ImageView;
use pixelstage_vision::locate::TargetLocator;
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;
use plotters::style::{BLACK, BLUE, RED};
use rand::{Rng, SeedableRng};

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn std_dev(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0)).sqrt()
}

use pixelstage::paper::commands::linear_fit;

struct Bench {
    r: Renderer,
    scene: Scene,
    cam: Camera,
    model: Model,
    fit_us: Vec<f64>,
    pattern: pixelstage_interfaces::launch::PatternKind,
}

/// What both methods measured: world position of the target (um) and image
/// position (px), for the paper's method and the model fit.
struct Measured {
    paper: ((f64, f64), (f64, f64)),
    fit: ((f64, f64), (f64, f64)),
}

impl Bench {
    fn new(l: &Launch) -> Self {
        let cam = Camera::from_launch(l);
        let pattern = l.display.pattern;
        Self {
            r: Renderer::new(cam),
            scene: Scene::from_launch(l),
            cam,
            model: Model::default(),
            fit_us: Vec::new(),
            pattern,
        }
    }

    /// Locate the crosshair shown at LCD (dx, dy) um with the stage at `pose` (fresh
    /// search, then the model fit from there).
    fn measure(&mut self, dx: f64, dy: f64, pose: Pose, seed: Option<u64>) -> Option<Measured> {
        self.measure_with_model(dx, dy, (dx, dy), pose, seed)
    }

    /// [`Bench::measure`] with the fit's model showing the target at `model_at`
    /// instead of where it is shown: a locator that does not know the command.
    fn measure_with_model(
        &mut self,
        dx: f64,
        dy: f64,
        model_at: (f64, f64),
        pose: Pose,
        seed: Option<u64>,
    ) -> Option<Measured> {
        let em = self.scene.emission(dx, dy);
        let img = match seed {
            Some(s) => self.r.render_vec(&em, &[pose], s),
            None => self.r.noise_free_vec(&em, &[pose]),
        };
        let view = ImageView::new(&img, self.cam.width, self.cam.height, self.cam.width)?;
        let f = TargetLocator::new(self.pattern).locate(&view);
        if !f.ok() {
            return None;
        }
        let (wx, wy) = self.cam.unproject(f.x_px, f.y_px);
        // The fit's unknown is the stage pose: start from the paper's result.
        let (mx, my) = model_at;
        let model_em = if model_at == (dx, dy) {
            em
        } else {
            self.scene.emission(mx, my)
        };
        let init = Pose {
            x_um: wx - mx,
            y_um: wy - my,
            theta_rad: 0.0,
        };
        let t0 = std::time::Instant::now();
        let rf = refine(&self.cam, &model_em, &view, init, &mut self.model);
        self.fit_us.push(t0.elapsed().as_secs_f64() * 1e6);
        if rf.status != pixelstage_interfaces::msg::status::OK {
            return None;
        }
        let (fx, fy) = (rf.pose.x_um + mx, rf.pose.y_um + my);
        Some(Measured {
            paper: ((wx, wy), (f.x_px, f.y_px)),
            fit: ((fx, fy), self.cam.project(fx, fy)),
        })
    }
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-vision");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("default launch");
    let mut b = Bench::new(&l);
    let upx = b.cam.um_per_px;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(42);

    // 1. Accuracy over random sub-pixel positions (LCD square to the camera).
    let n = 300;
    let (mut err, mut bound, mut err_fit) = (Vec::new(), Vec::new(), Vec::new());
    let mut phase_rows = Vec::new();
    for k in 0..n {
        let pose = Pose {
            x_um: rng.random_range(-2.0..2.0) * upx,
            y_um: rng.random_range(-2.0..2.0) * upx,
            theta_rad: 0.0,
        };
        let em = b.scene.emission(0.0, 0.0);
        let bd = position_bound(&mut b.r, &em, &pose).expect("bound");
        let (u, v) = b.cam.project(pose.x_um, pose.y_um);
        if let Some(m) = b.measure(0.0, 0.0, pose, Some(1000 + k)) {
            let (x, y) = m.paper.1;
            err.push((x - u).hypot(y - v));
            let (xf, yf) = m.fit.1;
            err_fit.push((xf - u).hypot(yf - v));
            bound.push(bd.radial_px);
            phase_rows.push((u - u.floor(), x - u, bd.sigma_px[0], xf - u));
        }
    }
    let found = err.len();
    let ratio_paper = rms(&err) / rms(&bound);
    let ratio_fit = rms(&err_fit) / rms(&bound);

    // 2. Bias: noise-free frames at sub-pixel phases.
    let (mut bias, mut bias_fit, mut bias_fit8) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..20 {
        let ph = k as f64 / 20.0;
        let pose = Pose {
            x_um: ph * upx,
            y_um: -ph * 0.7 * upx,
            theta_rad: 0.0,
        };
        let (u, v) = b.cam.project(pose.x_um, pose.y_um);
        if let Some(m) = b.measure(0.0, 0.0, pose, None) {
            let (x, y) = m.paper.1;
            bias.push((ph, (x - u).hypot(y - v)));
            let (x, y) = m.fit.1;
            bias_fit8.push((ph, (x - u).hypot(y - v)));
        }
        // The fit on the unquantised noise-free image: the method's own bias.
        let em = b.scene.emission(0.0, 0.0);
        let mu = b.r.ideal(&em, &[pose]).to_vec();
        let (w, black) = (b.cam.width, b.cam.black_dn);
        let init = Pose {
            x_um: pose.x_um + 3.0,
            y_um: pose.y_um - 2.0,
            theta_rad: 0.0,
        };
        let rf = refine_with(
            &b.cam,
            &em,
            |uu, vv| black + mu[vv * w + uu] as f64,
            init,
            &mut b.model,
        );
        let (x, y) = b.cam.project(rf.pose.x_um, rf.pose.y_um);
        bias_fit.push((ph, (x - u).hypot(y - v)));
    }
    let crlb_mean = bound.iter().sum::<f64>() / bound.len() as f64;
    let worst = |v: &Vec<(f64, f64)>| v.iter().map(|p| p.1).fold(0.0, f64::max);
    let worst_bias = worst(&bias);
    let (worst_fit, worst_fit8) = (worst(&bias_fit), worst(&bias_fit8));

    // 3. Static repeatability: 100 frames of a static target.
    let (mut xs, mut ys, mut xf, mut yf) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..100 {
        if let Some(m) = b.measure(0.0, 0.0, Pose::default(), Some(5000 + k)) {
            xs.push(m.paper.0 .0);
            ys.push(m.paper.0 .1);
            xf.push(m.fit.0 .0);
            yf.push(m.fit.0 .1);
        }
    }
    let (rep_x, rep_y) = (std_dev(&xs), std_dev(&ys));
    let (rep_fx, rep_fy) = (std_dev(&xf), std_dev(&yf));

    // 4. Fig. 25/26: 2 um commands issued by intensity, one frame each, stage still.
    let mut steps = serde_json::Map::new();
    let mut step_series = Vec::new();
    // The paper's bases, every code, and every code with the camera's flat-field
    // correction (100 dark and 100 flat frames).
    for (name, basis, ffc) in [
        ("paper", BasisKind::Paper, 0),
        ("full", BasisKind::Full, 0),
        ("full_ffc", BasisKind::Full, 100),
    ] {
        let mut lb = l.clone();
        lb.display.basis = basis;
        lb.camera.flat_field_frames = ffc;
        let mut bb = Bench::new(&lb);
        let name = name.to_string();
        // The sensor reading is the target's measured world position (the display
        // moves it; the stage is still) by the paper's centroid method, which does not
        // know the command. (The model fit knows what the display shows, so it would
        // read the command back rather than measure it.) `frames` frames per command.
        let frames = 10;
        let mut reading = |dx: f64, dy: f64, seed: u64| {
            let ms: Vec<(f64, f64)> = (0..frames)
                .map(|f| {
                    bb.measure(dx, dy, Pose::default(), Some(seed * 100 + f))
                        .expect("found")
                        .paper
                        .0
                })
                .collect();
            let single = ms[0];
            let n = ms.len() as f64;
            (
                single,
                (
                    ms.iter().map(|m| m.0).sum::<f64>() / n,
                    ms.iter().map(|m| m.1).sum::<f64>() / n,
                ),
            )
        };
        let (mut hx, mut vy, mut hx10, mut vy10) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..12 {
            let (one, avg) = reading(2.0 * k as f64, 0.0, 90 + k);
            hx.push((k as f64, one.0));
            hx10.push((k as f64, avg.0));
        }
        for k in 0..7 {
            let (one, avg) = reading(0.0, 2.0 * k as f64, 190 + k);
            vy.push((k as f64, one.1));
            vy10.push((k as f64, avg.1));
        }
        let (ha10, _, hr210) = linear_fit(&hx10);
        let (va10, _, vr210) = linear_fit(&vy10);
        let (ha, _, hr2) = linear_fit(&hx);
        let (va, _, vr2) = linear_fit(&vy);
        steps.insert(
            name.clone(),
            serde_json::json!({
                "horizontal_slope_um_per_command": ha, "horizontal_r2": hr2,
                "vertical_slope_um_per_command": va, "vertical_r2": vr2,
                "mean_of_10_frames": {
                    "horizontal_slope_um_per_command": ha10, "horizontal_r2": hr210,
                    "vertical_slope_um_per_command": va10, "vertical_r2": vr210,
                },
                "horizontal_um": hx.iter().map(|p| p.1).collect::<Vec<_>>(),
                "vertical_um": vy.iter().map(|p| p.1).collect::<Vec<_>>(),
            }),
        );
        println!(
            "  2 um commands, {name} basis, mean of 10 frames per command: horizontal slope {ha10:.4}, R^2 {hr210:.6}; vertical slope {va10:.4}, R^2 {vr210:.6}"
        );
        step_series.push((name, hx, vy, ha, hr2, va, vr2));
    }

    // 5. The checker: accuracy of both methods against the CRLB, the corner on a
    // stripe and row boundary (no sub-pixel command), stage at random sub-pixel
    // positions.
    let mut lc = l.clone();
    lc.display.pattern = pixelstage_interfaces::launch::PatternKind::Checker;
    let mut bc = Bench::new(&lc);
    let at = (-lc.display.pixel_w_um / 6.0, -lc.display.pixel_h_um / 2.0);
    let (mut cerr, mut cfit, mut cbound) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..150 {
        let (ox, oy) = (
            rng.random_range(-2.0..2.0) * upx,
            rng.random_range(-2.0..2.0) * upx,
        );
        let pose = Pose::placing(at, (ox, oy), 0.0);
        let em = bc.scene.emission(at.0, at.1);
        let bd = position_bound(&mut bc.r, &em, &pose).expect("bound");
        let (u, v) = bc.cam.project(ox, oy);
        if let Some(m) = bc.measure(at.0, at.1, pose, Some(20_000 + k)) {
            cerr.push((m.paper.1 .0 - u).hypot(m.paper.1 .1 - v));
            cfit.push((m.fit.1 .0 - u).hypot(m.fit.1 .1 - v));
            cbound.push(bd.radial_px);
        }
    }
    let (c_paper, c_fit) = (rms(&cerr) / rms(&cbound), rms(&cfit) / rms(&cbound));

    // 5b. Random angles: crosshair within +-12 degrees, checker within +-30, with the
    // rotation free in the fit (frames and bounds from the rotated camera model).
    let mut angled = serde_json::Map::new();
    for (pattern, max_deg, frames) in [
        (
            pixelstage_interfaces::launch::PatternKind::Crosshair,
            12.0f64,
            30u64,
        ),
        (
            pixelstage_interfaces::launch::PatternKind::Checker,
            30.0,
            15u64,
        ),
    ] {
        let mut la = l.clone();
        la.display.pattern = pattern;
        let mut ba = Bench::new(&la);
        let at = match pattern {
            pixelstage_interfaces::launch::PatternKind::Crosshair => (0.0, 0.0),
            _ => (-la.display.pixel_w_um / 6.0, -la.display.pixel_h_um / 2.0),
        };
        let em = ba.scene.emission(at.0, at.1);
        let (mut ep, mut ef, mut eb) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..frames {
            let th = rng.random_range(-max_deg..max_deg).to_radians();
            let (ox, oy) = (
                rng.random_range(-2.0..2.0) * upx,
                rng.random_range(-2.0..2.0) * upx,
            );
            let pose = Pose::placing(at, (ox, oy), th);
            let bd = position_bound(&mut ba.r, &em, &pose).expect("bound");
            let img = ba.r.render_vec(&em, &[pose], 40_000 + k);
            let view = ImageView::new(&img, ba.cam.width, ba.cam.height, ba.cam.width).unwrap();
            let f = TargetLocator::new(pattern).locate(&view);
            if !f.ok() {
                continue;
            }
            let (u, v) = ba.cam.project(ox, oy);
            let (wx, wy) = ba.cam.unproject(f.x_px, f.y_px);
            let init = Pose::placing(at, (wx, wy), f.theta_rad);
            let rf = refine_rotated(&ba.cam, &em, |uu, vv| view.row(vv)[uu] as f64, init);
            if rf.status != pixelstage_interfaces::msg::status::OK {
                continue;
            }
            let (fx, fy) = rf.pose.apply(at.0, at.1);
            let (fu, fv) = ba.cam.project(fx, fy);
            ep.push((f.x_px - u).hypot(f.y_px - v));
            ef.push((fu - u).hypot(fv - v));
            eb.push(bd.radial_px);
        }
        // Bias at angles: the rotation-free fit on unquantised noise-free frames.
        let mut worst_bias = 0.0f64;
        for deg in [-max_deg, -max_deg / 2.0, max_deg / 3.0, max_deg] {
            let th: f64 = deg.to_radians();
            let (ox, oy) = (0.37 * upx, -0.21 * upx);
            let pose = Pose::placing(at, (ox, oy), th);
            let mu = ba.r.ideal(&em, &[pose]).to_vec();
            let (w, black) = (ba.cam.width, ba.cam.black_dn);
            let init = Pose {
                x_um: pose.x_um + 5.0,
                y_um: pose.y_um - 4.0,
                theta_rad: th + 0.002,
            };
            let rf = refine_rotated(&ba.cam, &em, |uu, vv| black + mu[vv * w + uu] as f64, init);
            let (fx, fy) = rf.pose.apply(at.0, at.1);
            let (fu, fv) = ba.cam.project(fx, fy);
            let (u, v) = ba.cam.project(ox, oy);
            worst_bias = worst_bias.max((fu - u).hypot(fv - v));
        }
        let name = format!("{pattern:?}").to_lowercase();
        println!(
            "  {name}, noise-free bias of the rotation-free fit at 4 angles up to +-{max_deg} deg: worst {worst_bias:.2e} px = {:.4} x CRLB",
            worst_bias / rms(&eb)
        );
        println!(
            "  {name}, random angles within +-{max_deg} deg, {}/{frames} frames: CRLB {:.5} px; paper's method ratio {:.2}; model fit (rotation free) ratio {:.2}",
            ef.len(),
            rms(&eb),
            rms(&ep) / rms(&eb),
            rms(&ef) / rms(&eb)
        );
        angled.insert(
            name,
            serde_json::json!({
                "frames": frames, "fitted": ef.len(), "max_deg": max_deg,
                "crlb_radial_rms_px": rms(&eb),
                "paper_ratio_to_crlb": rms(&ep) / rms(&eb),
                "fit_ratio_to_crlb": rms(&ef) / rms(&eb),
            }),
        );
    }

    // 6. OpenCV's cornerSubPix on the same kind of checker frames (where it can be
    // installed: `pip install opencv-python-headless numpy`).
    let cv_dir = dir.join("opencv-frames");
    std::fs::create_dir_all(&cv_dir).unwrap();
    let mut truth = Vec::new();
    let mut cv_bound = Vec::new();
    for k in 0..100u64 {
        let (ox, oy) = (
            rng.random_range(-2.0..2.0) * upx,
            rng.random_range(-2.0..2.0) * upx,
        );
        let pose = Pose::placing(at, (ox, oy), 0.0);
        let em = bc.scene.emission(at.0, at.1);
        cv_bound.push(
            position_bound(&mut bc.r, &em, &pose)
                .expect("bound")
                .radial_px,
        );
        let img = bc.r.render_vec(&em, &[pose], 30_000 + k);
        let name = format!("c{k:03}.png");
        image::GrayImage::from_raw(bc.cam.width as u32, bc.cam.height as u32, img)
            .unwrap()
            .save(cv_dir.join(&name))
            .unwrap();
        let (u, v) = bc.cam.project(ox, oy);
        truth.push(serde_json::json!({"file": name, "x_px": u, "y_px": v}));
    }
    std::fs::write(
        cv_dir.join("truth.json"),
        serde_json::to_string(&truth).unwrap(),
    )
    .unwrap();
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/bench/opencv_cornersubpix.py");
    let opencv: Option<serde_json::Value> = std::process::Command::new("python3")
        .arg(&script)
        .arg(&cv_dir)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| serde_json::from_slice(&o.stdout).ok());

    println!("vision figures (640x480, 22.4 um/px, crosshair of the default launch file):");
    println!("  accuracy, {found}/{n} frames found, random sub-pixel positions, theta = 0:");
    println!(
        "    crosshair (paper's method): radial RMS {:.5} px = {:.3} um; CRLB {:.5} px; ratio {:.2}",
        rms(&err),
        rms(&err) * upx,
        rms(&bound),
        ratio_paper
    );
    println!(
        "    model fit (refiner):        radial RMS {:.5} px = {:.3} um; ratio {:.2}; {:.0} us per fit (median)",
        rms(&err_fit),
        rms(&err_fit) * upx,
        ratio_fit,
        {
            let mut t = b.fit_us.clone();
            t.sort_by(f64::total_cmp);
            t[t.len() / 2]
        }
    );
    println!(
        "  checker, {}/150 frames: CRLB {:.5} px; paper's method radial RMS {:.5} px, ratio {:.2}; model fit {:.5} px, ratio {:.2}",
        cerr.len(),
        rms(&cbound),
        rms(&cerr),
        c_paper,
        rms(&cfit),
        c_fit
    );
    match &opencv {
        Some(cv) => println!(
            "  OpenCV {} cornerSubPix on 100 checker frames: radial RMS {:.5} px = {:.2} x CRLB, {:.1} us per corner",
            cv["opencv"].as_str().unwrap_or("?"),
            cv["radial_rms_px"].as_f64().unwrap_or(f64::NAN),
            cv["radial_rms_px"].as_f64().unwrap_or(f64::NAN) / rms(&cv_bound),
            cv["median_us"].as_f64().unwrap_or(f64::NAN)
        ),
        None => println!("  OpenCV: not available (pip install opencv-python-headless numpy), comparison skipped"),
    }
    println!(
        "  bias, noise-free, 20 phases: paper's method worst {:.5} px = {:.2} x CRLB; fit {:.2e} px = {:.4} x CRLB (unquantised), {:.5} px = {:.2} x CRLB on the 8-bit frame",
        worst_bias,
        worst_bias / crlb_mean,
        worst_fit,
        worst_fit / crlb_mean,
        worst_fit8,
        worst_fit8 / crlb_mean
    );
    println!(
        "  static repeatability, 100 frames: paper's method std x {:.4} um, y {:.4} um; fit x {:.4} um, y {:.4} um (paper: 0.2 um)",
        rep_x, rep_y, rep_fx, rep_fy
    );
    for (name, _, _, ha, hr2, va, vr2) in &step_series {
        println!(
            "  2 um commands, {name} basis, one frame per command: horizontal slope {ha:.4} um/command, R^2 {hr2:.6}; vertical slope {va:.4}, R^2 {vr2:.6} (paper 1.8243 / 0.9931, 2.0304 / 0.9962)"
        );
    }

    let results = serde_json::json!({
        "accuracy": {
            "frames": n, "found": found,
            "paper_crosshair_radial_rms_px": rms(&err),
            "crlb_radial_rms_px": rms(&bound),
            "paper_crosshair_ratio_to_crlb": ratio_paper,
            "fit_radial_rms_px": rms(&err_fit),
            "fit_ratio_to_crlb": ratio_fit,
            "checker": {
                "found": cerr.len(), "crlb_radial_rms_px": rms(&cbound),
                "paper_radial_rms_px": rms(&cerr), "paper_ratio_to_crlb": c_paper,
                "fit_radial_rms_px": rms(&cfit), "fit_ratio_to_crlb": c_fit,
            },
        },
        "bias_noise_free": {
            "paper_worst_px": worst_bias, "paper_worst_over_crlb": worst_bias / crlb_mean,
            "fit_unquantised_worst_px": worst_fit, "fit_unquantised_worst_over_crlb": worst_fit / crlb_mean,
            "fit_8bit_worst_px": worst_fit8, "fit_8bit_worst_over_crlb": worst_fit8 / crlb_mean,
            "paper_by_phase": bias, "fit_by_phase": bias_fit,
        },
        "random_angles": angled,
        "opencv_cornersubpix": opencv.clone().map(|mut cv| {
            cv["ratio_to_crlb"] = serde_json::json!(cv["radial_rms_px"].as_f64().unwrap_or(f64::NAN) / rms(&cv_bound));
            cv
        }),
        "static_repeatability_um": { "paper_x": rep_x, "paper_y": rep_y, "fit_x": rep_fx, "fit_y": rep_fy, "frames": xs.len() },
        "commands_2um": steps,
    });
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).unwrap(),
    )
    .unwrap();

    let mut csv = String::from("phase_x,paper_err_x_px,crlb_x_px,fit_err_x_px\n");
    for (p, e, c, f) in &phase_rows {
        csv += &format!("{p:.4},{e:.6},{c:.6},{f:.6}\n");
    }
    std::fs::write(dir.join("error_vs_phase.csv"), csv).unwrap();
    plot_series(
        &dir.join("error_vs_phase.png"),
        "x error vs sub-pixel phase (crosshair)",
        "sub-pixel phase of x (px)",
        "error (px)",
        &[
            Series {
                label: "paper's method",
                points: phase_rows.iter().map(|r| (r.0, r.1)).collect(),
                color: BLUE,
                markers: true,
            },
            Series {
                label: "model fit",
                points: phase_rows.iter().map(|r| (r.0, r.3)).collect(),
                color: BLACK,
                markers: true,
            },
            Series {
                label: "+CRLB x",
                points: phase_rows.iter().map(|r| (r.0, r.2)).collect(),
                color: RED,
                markers: true,
            },
            Series {
                label: "-CRLB x",
                points: phase_rows.iter().map(|r| (r.0, -r.2)).collect(),
                color: RED,
                markers: true,
            },
        ],
    )
    .unwrap();
    for (name, hx, vy, ..) in &step_series {
        let fit = |p: &Vec<(f64, f64)>| {
            let (a, c, _) = linear_fit(p);
            p.iter().map(|q| (q.0, a * q.0 + c)).collect::<Vec<_>>()
        };
        plot_series(
            &dir.join(format!("commands_2um_{name}.png")),
            &format!("2 um commands by intensity ({name} basis)"),
            "command",
            "vision sensor (um)",
            &[
                Series {
                    label: "horizontal",
                    points: hx.clone(),
                    color: BLUE,
                    markers: true,
                },
                Series {
                    label: "horizontal fit",
                    points: fit(hx),
                    color: BLUE,
                    markers: false,
                },
                Series {
                    label: "vertical",
                    points: vy.clone(),
                    color: RED,
                    markers: true,
                },
                Series {
                    label: "vertical fit",
                    points: fit(vy),
                    color: BLACK,
                    markers: false,
                },
            ],
        )
        .unwrap();
    }
}
