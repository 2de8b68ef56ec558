//! The locator on frames from the real world (issue 11), in one run:
//! - the foreign frames (another renderer's, `tests/data/frames-foreign/`): status,
//!   radial RMS / CRLB per pattern, bias, the fit's own bound against the true one,
//!   and the paper's method on the same frames;
//! - the independent renderer's frames (pillbox and Gaussian PSFs, gradients,
//!   vignetting, 8 and 16 bits, finite and infinite targets, marks);
//! - this project's own rendered frames through `pixelstage locate`'s default
//!   method (which of the two model fits it picks, RMS / CRLB);
//! - the bias of the generic fit on noise-free frames, over phases, angles, PSFs;
//! - speed per 640x480 frame, one thread: detection and generic fit, against the
//!   paper's full-frame search on the same frames (the baseline of the run);
//! - the closed loop: the default square with the crosshair and with the checker.
//!
//! Run: `cargo bench -p pixelstage --bench locate` (about 3 minutes). Writes
//! results.json and plots into target/bench-locate/.

use std::path::PathBuf;
use std::time::Instant;

use pixelstage::locate_eval::{
    foreign_dir, load_truth, score_folder, score_synth, summarise, synth_frames, Scored, Summary,
};
use pixelstage::report::{plot_series, Series};
use pixelstage::vision_cli::{locate_one, Method};
use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_vision::crlb::position_bound;
use pixelstage_vision::locate::fit::Model;
use pixelstage_vision::locate::frame::Frame;
use pixelstage_vision::locate::{locate_generic, ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;
use pixelstage_vision::synth::{self, Noise, Synth};
use plotters::style::{BLUE, RED};
use rand::{Rng, SeedableRng};

const PATTERNS: [PatternKind; 2] = [PatternKind::Crosshair, PatternKind::Checker];

fn name(p: PatternKind) -> &'static str {
    match p {
        PatternKind::Crosshair => "crosshair",
        PatternKind::Checker => "checker",
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn summary_json(s: &Summary) -> serde_json::Value {
    serde_json::json!({
        "located": s.located, "total": s.total, "rms_px": s.rms, "crlb_rms_px": s.crlb,
        "ratio": s.ratio, "bias_px": s.bias, "own_bound_over_true": s.own_bound_ratio,
    })
}

fn print_summary(set: &str, p: PatternKind, s: &Summary) {
    println!(
        "  {set:<12} {:<9}  {:>2}/{:<2} ok   RMS {:.5} px   CRLB {:.5} px   RMS/CRLB {:.3}   bias ({:+.5}, {:+.5}) px   own bound / true {:.3}",
        name(p),
        s.located,
        s.total,
        s.rms,
        s.crlb,
        s.ratio,
        s.bias[0],
        s.bias[1],
        s.own_bound_ratio
    );
}

/// Errors normalised by the bound, for the scatter plot.
fn normalised(rows: &[Scored], p: PatternKind) -> Vec<(f64, f64)> {
    rows.iter()
        .filter(|r| r.pattern == p)
        .filter_map(|r| r.err.map(|e| (e[0] / r.crlb[0], e[1] / r.crlb[1])))
        .collect()
}

/// The paper's method on the foreign frames: (located, RMS / CRLB).
fn paper_on_foreign() -> Vec<(PatternKind, usize, usize, f64)> {
    let dir = foreign_dir();
    let truth = load_truth(&dir).expect("truth.json");
    PATTERNS
        .iter()
        .map(|&p| {
            let (mut ok, mut n, mut e2, mut c2) = (0, 0, 0.0, 0.0);
            for t in truth.iter().filter(|t| t.pattern == p) {
                n += 1;
                c2 += t.crlb[0].powi(2) + t.crlb[1].powi(2);
                let (px, w, h, _) =
                    pixelstage_vision::png::read_gray(&dir.join(&t.file)).expect("frame");
                let view = ImageView::new(&px, w, h, w).expect("view");
                let f = TargetLocator::new(p).locate(&view);
                if f.ok() {
                    ok += 1;
                    e2 += (f.x_px - t.x).powi(2) + (f.y_px - t.y).powi(2);
                }
            }
            let ratio = if ok > 0 {
                (e2 / ok as f64).sqrt() / (c2 / n as f64).sqrt()
            } else {
                f64::NAN
            };
            (p, ok, n, ratio)
        })
        .collect()
}

/// Speed, one thread, per foreign frame: the paper's full-frame search (a fresh
/// locator each time) as the run's baseline, the generic detection and fit.
fn speed() -> serde_json::Value {
    let dir = foreign_dir();
    let truth = load_truth(&dir).expect("truth.json");
    let mut out = serde_json::Map::new();
    for p in PATTERNS {
        let (mut paper, mut det, mut fit, mut track) = (vec![], vec![], vec![], vec![]);
        for t in truth.iter().filter(|t| t.pattern == p) {
            let frame = pixelstage_vision::png::read_frame(&dir.join(&t.file)).expect("frame");
            let (px, w, h, _) =
                pixelstage_vision::png::read_gray(&dir.join(&t.file)).expect("frame");
            let view = ImageView::new(&px, w, h, w).expect("view");
            for _ in 0..3 {
                let t0 = Instant::now();
                let mut loc = TargetLocator::new(p);
                let _ = loc.locate(&view);
                paper.push(t0.elapsed().as_secs_f64() * 1e6);
                // Tracking: the paper's method from its previous result.
                let t1 = Instant::now();
                let _ = loc.locate(&view);
                track.push(t1.elapsed().as_secs_f64() * 1e6);
                let t2 = Instant::now();
                let d = pixelstage_vision::locate::detect::detect(&frame, p);
                det.push(t2.elapsed().as_secs_f64() * 1e6);
                if let Ok(d) = d {
                    let t3 = Instant::now();
                    let _ = pixelstage_vision::locate::generic::fit(&frame, &d);
                    fit.push(t3.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
        let (pm, dm, fm, tm) = (median(paper), median(det), median(fit), median(track));
        println!(
            "  {:<9}  paper full-frame search {pm:>7.0} us (baseline)   paper tracking {tm:>5.0} us   detection {dm:>6.0} us ({:.2}x baseline)   generic fit {fm:>7.0} us ({:.1}x baseline)",
            name(p),
            dm / pm,
            fm / pm
        );
        out.insert(
            name(p).into(),
            serde_json::json!({"paper_search_us": pm, "paper_tracking_us": tm,
                "detect_us": dm, "fit_us": fm,
                "detect_over_paper_search": dm / pm, "fit_over_paper_search": fm / pm}),
        );
    }
    serde_json::Value::Object(out)
}

/// This project's frames (default launch file's display and camera) at random
/// sub-pixel positions through `locate`'s default method: RMS / CRLB and which
/// model it picked.
fn own_frames(n: usize) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for p in PATTERNS {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("launch");
        l.display.pattern = p;
        let cam = Camera::from_launch(&l);
        let scene = Scene::from_launch(&l);
        // Where `render` puts the target on the LCD.
        let (tx, ty) = match p {
            PatternKind::Crosshair => (0.0, 0.0),
            PatternKind::Checker => (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0),
        };
        let em = scene.emission(tx, ty);
        let mut r = Renderer::new(cam);
        let mut model = Model::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (mut e2, mut c2, mut picked) = (0.0, 0.0, std::collections::BTreeMap::new());
        for i in 0..n {
            let (x, y) = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
            let pose = Pose::placing((tx, ty), (x, y), 0.0);
            let img = r.render_vec(&em, &[pose], 500 + i as u64);
            let frame = Frame::from_u8(&img, cam.width, cam.height, cam.width).expect("frame");
            let j = locate_one(&l, &em, Method::Fit, &frame, &mut model);
            let (u, v) = cam.project(x, y);
            let b = position_bound(&mut r, &em, &pose).expect("bound");
            c2 += b.radial_px.powi(2);
            *picked
                .entry(j["method"].as_str().unwrap_or("?").to_string())
                .or_insert(0) += 1;
            if j["status"] == "ok" {
                let (fx, fy) = (j["x_px"].as_f64().unwrap(), j["y_px"].as_f64().unwrap());
                e2 += (fx - u).powi(2) + (fy - v).powi(2);
            }
        }
        let ratio = (e2 / c2).sqrt();
        println!(
            "  {:<9}  {n} frames, RMS/CRLB {ratio:.3}, method picked {picked:?}",
            name(p)
        );
        out.insert(
            name(p).into(),
            serde_json::json!({"frames": n, "ratio": ratio, "picked": picked}),
        );
    }
    serde_json::Value::Object(out)
}

/// The generic fit's bias on noise-free 16-bit frames of the independent renderer:
/// the largest |error| / CRLB (the bound with 2 DN, 8-bit scale, of read noise).
fn bias() -> serde_json::Value {
    let quiet = Noise {
        read_dn: 0.0,
        shot_dn2_per_dn: 0.0,
        bits: 16,
    };
    let noisy = Noise {
        read_dn: 512.0,
        ..quiet
    };
    let mut out = serde_json::Map::new();
    for p in PATTERNS {
        let angles: &[f64] = match p {
            PatternKind::Crosshair => &[0.0, 3.0, 7.0, -12.0],
            PatternKind::Checker => &[0.0, 9.0, 17.0, -30.0],
        };
        let mut worst = 0.0f64;
        let mut cases = 0;
        for &deg in angles {
            for (psf_sigma, psf_radius) in [(1.0, 0.0), (0.4, 1.6), (2.0, 0.0)] {
                let base = Synth {
                    pattern: p,
                    width: 320,
                    height: 240,
                    cx: 160.0,
                    cy: 120.0,
                    theta: deg.to_radians(),
                    line_w: [5.0, 7.0],
                    half_len: None,
                    dots: None,
                    levels: match p {
                        PatternKind::Crosshair => [5120.0, 51200.0, 0.0, 0.0, 0.0],
                        PatternKind::Checker => [10240.0, 53760.0, 46080.0, 6400.0, 0.0],
                    },
                    psf_sigma,
                    psf_radius,
                    gradient: (0.05, -0.04),
                    vignetting: 0.1,
                    supersample: 4,
                };
                let b = synth::crlb(&base, noisy);
                for phase in [
                    (0.0, 0.0),
                    (0.25, 0.5),
                    (0.5, 0.75),
                    (0.75, 0.25),
                    (0.1, 0.9),
                ] {
                    let s = Synth {
                        cx: base.cx + phase.0,
                        cy: base.cy + phase.1,
                        ..base.clone()
                    };
                    let f = s.expose(&s.ideal(), quiet, 1);
                    cases += 1;
                    match locate_generic(&f, p) {
                        Ok(g) => {
                            worst = worst
                                .max(((g.x - s.cx) / b[0]).abs())
                                .max(((g.y - s.cy) / b[1]).abs());
                        }
                        Err(e) => println!("  bias case {deg} deg {phase:?}: {e:?}"),
                    }
                }
            }
        }
        println!(
            "  {:<9}  {cases} noise-free frames (phases x angles x PSFs): largest |bias| {worst:.3} x CRLB",
            name(p)
        );
        out.insert(
            name(p).into(),
            serde_json::json!({"cases": cases, "max_bias_over_crlb": worst}),
        );
    }
    serde_json::Value::Object(out)
}

/// The default 10 s square with each pattern, through the real processes.
fn closed_loop(dir: &std::path::Path) -> serde_json::Value {
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let mut out = serde_json::Map::new();
    for p in PATTERNS {
        let text = Launch::DEFAULT_TEXT.replacen(
            "pattern = \"crosshair\"",
            &format!("pattern = \"{}\"", name(p)),
            1,
        );
        let launch = dir.join(format!("square-{}.toml", name(p)));
        std::fs::write(&launch, text).expect("launch file");
        let run_dir = dir.join(format!("run-{}", name(p)));
        let o = std::process::Command::new(exe)
            .args(["run", "--quiet", "--launch"])
            .arg(&launch)
            .arg("--out")
            .arg(&run_dir)
            .output()
            .expect("pixelstage run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run_dir.join("summary.json")).expect("summary"),
        )
        .expect("summary json");
        let e = &s["tracking_error_um"]["radial"];
        let (rms, max) = (e["rms_um"].as_f64().unwrap(), e["max_um"].as_f64().unwrap());
        println!(
            "  {:<9}  RMS {rms:.3} um   max {max:.3} um   ({:.1}x real time; run in {})",
            name(p),
            s["sim_s_per_wall_s"].as_f64().unwrap_or(f64::NAN),
            run_dir.display()
        );
        out.insert(
            name(p).into(),
            serde_json::json!({"rms_um": rms, "max_um": max,
                "sim_s_per_wall_s": s["sim_s_per_wall_s"]}),
        );
    }
    serde_json::Value::Object(out)
}

fn main() {
    let out = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-locate");
    std::fs::create_dir_all(&out).expect("output folder");
    let mut results = serde_json::Map::new();

    println!("foreign frames ({}):", foreign_dir().display());
    let rows = score_folder(&foreign_dir()).expect("foreign frames");
    let mut foreign = serde_json::Map::new();
    for p in PATTERNS {
        let s = summarise(&rows, p);
        print_summary("generic fit", p, &s);
        foreign.insert(name(p).into(), summary_json(&s));
    }
    for r in rows.iter().filter(|r| r.err.is_none()) {
        println!("    {}: {}", r.name, r.status);
    }
    for (p, ok, n, ratio) in paper_on_foreign() {
        println!(
            "  {:<12} {:<9}  {ok:>2}/{n:<2} ok   RMS/CRLB {ratio:.2}",
            "paper",
            name(p)
        );
        foreign.insert(
            format!("{}_paper", name(p)),
            serde_json::json!({"located": ok, "total": n, "ratio": ratio}),
        );
    }
    results.insert("foreign".into(), serde_json::Value::Object(foreign));

    let n = 12;
    println!("independent renderer ({n} frames a pattern, 320x240, seeds 1000..):");
    let mut indep = serde_json::Map::new();
    let mut synth_rows = Vec::new();
    for p in PATTERNS {
        let frames = synth_frames(p, n, 1000, 320, 240);
        let r = score_synth(&frames);
        let s = summarise(&r, p);
        print_summary("independent", p, &s);
        indep.insert(name(p).into(), summary_json(&s));
        synth_rows.extend(r);
    }
    results.insert("independent".into(), serde_json::Value::Object(indep));

    println!("this project's frames, `locate` default method:");
    results.insert("own".into(), own_frames(16));

    println!("bias on noise-free frames (generic fit):");
    results.insert("bias".into(), bias());

    println!("speed per 640x480 frame, one thread (medians over the foreign frames):");
    results.insert("speed".into(), speed());

    println!("closed loop, default 10 s square, tau 100 ms:");
    results.insert("closed_loop".into(), closed_loop(&out));

    // Errors over the bound, every located frame.
    for (label, set) in [("foreign", &rows), ("independent", &synth_rows)] {
        let series: Vec<Series> = PATTERNS
            .iter()
            .zip([BLUE, RED])
            .map(|(&p, color)| Series {
                label: name(p),
                points: normalised(set, p),
                color,
                markers: true,
            })
            .collect();
        let file = out.join(format!("errors-{label}.png"));
        plot_series(
            &file,
            &format!("generic fit on the {label} frames: error / CRLB per frame"),
            "x error / CRLB_x",
            "y error / CRLB_y",
            &series,
        )
        .expect("plot");
    }
    let file = out.join("results.json");
    std::fs::write(
        &file,
        serde_json::to_string_pretty(&serde_json::Value::Object(results)).expect("json"),
    )
    .expect("results.json");
    println!("written: {}", out.display());
}
