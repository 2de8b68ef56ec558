//! `pixelstage render` and `pixelstage locate` on real PNG files.

mod common;

use common::*;

fn json_lines(out: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(out)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn rendered_frames_are_located_at_their_ground_truth() {
    let dir = scratch("cli-roundtrip");
    let png = dir.join("f.png");
    let o = pixelstage()
        .args([
            "render", "--x-um", "123.4", "--y-um", "-56.7", "--seed", "3", "--out",
        ])
        .arg(&png)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let truth = &json_lines(&o.stdout)[0];
    for method in ["fit", "paper"] {
        let o = pixelstage()
            .args(["locate", "--method", method])
            .arg(&png)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let found = &json_lines(&o.stdout)[0];
        assert_eq!(found["status"], "ok");
        // The model fit picks the display-aware model on this project's frames:
        // it explains the LCD's stripes, which the generic one does not.
        let used = if method == "fit" { "display" } else { method };
        assert_eq!(found["method"], used, "{found}");
        let ex = found["x_px"].as_f64().unwrap() - truth["x_px"].as_f64().unwrap();
        let ey = found["y_px"].as_f64().unwrap() - truth["y_px"].as_f64().unwrap();
        let tol = if method == "fit" { 0.005 } else { 0.03 };
        assert!(
            ex.abs() < tol && ey.abs() < tol,
            "{method}: error ({ex}, {ey}) px"
        );
    }
}

#[test]
fn a_target_outside_the_field_of_view_is_refused_and_nothing_is_written() {
    let dir = scratch("cli-fov");
    let png = dir.join("f.png");
    let o = pixelstage()
        .args(["render", "--x-um", "5000000", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("outside the 640 x 480 px frame")
            && e.contains("field of view is 14336 x 10752 um"),
        "{e}"
    );
    assert!(!png.exists());
    // Just inside the frame's corner: rendered.
    let o = pixelstage()
        .args(["render", "--x-um=-7150", "--y-um=5350", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(png.exists());
}

#[test]
fn without_a_pattern_a_checker_is_found_as_a_checker_and_a_blank_frame_as_nothing() {
    let dir = scratch("cli-auto");
    let checker = dir.join("checker.png");
    let o = pixelstage()
        .args([
            "render",
            "--pattern",
            "checker",
            "--x-um",
            "300",
            "--seed",
            "5",
            "--out",
        ])
        .arg(&checker)
        .output()
        .unwrap();
    assert!(o.status.success());
    let truth = &json_lines(&o.stdout)[0];
    let blank = dir.join("blank.png");
    image::GrayImage::from_pixel(640, 480, image::Luma([12]))
        .save(&blank)
        .unwrap();
    let o = pixelstage()
        .arg("locate")
        .args([&checker, &blank])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let l = json_lines(&o.stdout);
    assert_eq!(
        (&l[0]["status"], &l[0]["pattern"]),
        (&"ok".into(), &"checker".into()),
        "{}",
        l[0]
    );
    let ex = l[0]["x_px"].as_f64().unwrap() - truth["x_px"].as_f64().unwrap();
    assert!(ex.abs() < 0.01, "{ex}");
    // Nothing in the blank frame, by either pattern, each with its reason.
    assert_ne!(l[1]["status"], "ok", "{}", l[1]);
    assert_eq!(l[1]["pattern"], "crosshair", "{}", l[1]);
    assert!(l[1]["also_tried"]["checker"].is_string(), "{}", l[1]);
    // Asked for a crosshair only, the checker frame is not one.
    let o = pixelstage()
        .args(["locate", "--pattern", "crosshair"])
        .arg(&checker)
        .output()
        .unwrap();
    assert_ne!(json_lines(&o.stdout)[0]["status"], "ok");
}

#[test]
fn bad_files_get_a_status_each_and_a_non_zero_exit() {
    let dir = scratch("cli-bad");
    let good = dir.join("good.png");
    let o = pixelstage()
        .args(["render", "--out"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(o.status.success());
    let text = dir.join("text.png");
    std::fs::write(&text, "not an image").unwrap();
    let trunc = dir.join("trunc.png");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&trunc, &bytes[..bytes.len() / 3]).unwrap();
    let black = dir.join("black.png");
    image_black(&black);
    let o = pixelstage()
        .arg("locate")
        .args([&good, &text, &trunc, &black])
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "unreadable files must fail the command"
    );
    let lines = json_lines(&o.stdout);
    let st: Vec<&str> = lines
        .iter()
        .map(|l| l["status"].as_str().unwrap())
        .collect();
    assert_eq!(st, ["ok", "unreadable", "unreadable", "not_found"]);
    assert!(lines[1]["error"].as_str().unwrap().len() > 5);
}

/// A frame with no target in it (`render` refuses a target off the frame): the
/// dark level and a little noise.
fn image_black(path: &std::path::Path) {
    let mut state = 1u32;
    image::GrayImage::from_fn(640, 480, |_, _| {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        image::Luma([10 + (state >> 30) as u8])
    })
    .save(path)
    .unwrap();
}

#[test]
fn sixteen_bit_frames_are_read() {
    let dir = scratch("cli-16");
    let png8 = dir.join("f8.png");
    let o = pixelstage()
        .args(["render", "--x-um", "40", "--seed", "1", "--out"])
        .arg(&png8)
        .output()
        .unwrap();
    assert!(o.status.success());
    let truth = &json_lines(&o.stdout)[0];
    let g = image::open(&png8).unwrap().to_luma8();
    let (w, h) = g.dimensions();
    let wide: Vec<u16> = g.into_raw().into_iter().map(|v| v as u16 * 257).collect();
    let png16 = dir.join("f16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, wide)
        .unwrap()
        .save(&png16)
        .unwrap();
    let o = pixelstage().arg("locate").arg(&png16).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let found = &json_lines(&o.stdout)[0];
    assert_eq!(found["bits"], 16);
    let ex = found["x_px"].as_f64().unwrap() - truth["x_px"].as_f64().unwrap();
    assert!(ex.abs() < 0.005, "{ex}");
}

/// A crosshair drawn by this test alone (not by the project's renderer): two bars of
/// a given width with smooth edges (a logistic profile), unequal grey levels, noise
/// from a simple generator, 8 bits.
fn foreign_crosshair(
    path: &std::path::Path,
    size: (u32, u32),
    cx: f64,
    cy: f64,
    width: f64,
    deg: f64,
) {
    let (w, h) = size;
    let (s, c) = deg.to_radians().sin_cos();
    let edge = |d: f64| 1.0 / (1.0 + (-(d) / 0.6).exp());
    let bar = |across: f64, along: f64| {
        (edge(across + width / 2.0) - edge(across - width / 2.0))
            * (edge(along + 150.0) - edge(along - 150.0))
    };
    let mut seed = 12345u64;
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        let (dx, dy) = (x as f64 - cx, y as f64 - cy);
        // The horizontal bar's right end goes up for deg > 0 (image y down).
        let along_h = dx * c - dy * s;
        let across_h = dx * s + dy * c;
        let hb = bar(across_h, along_h);
        let vb = bar(along_h, across_h);
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let noise = ((seed >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 4.0;
        let v = 20.0 + 170.0 * hb + 140.0 * vb - 120.0 * hb * vb + noise;
        image::Luma([v.round().clamp(0.0, 255.0) as u8])
    });
    img.save(path).unwrap();
}

#[test]
fn frames_not_rendered_by_this_project_are_located() {
    let dir = scratch("cli-foreign");
    // The last one has the default camera's size, so the display-aware fit is tried
    // too: it cannot explain the frame (no stripes, other profile), and the generic
    // fit is taken.
    let cases = [
        ((500, 400), 3.0, 0.0),
        ((500, 400), 8.0, 6.0),
        ((500, 400), 15.0, -11.0),
        ((640, 480), 13.0, 0.0),
    ];
    for (i, (size, width, deg)) in cases.iter().enumerate() {
        let png = dir.join(format!("foreign{i}.png"));
        let (cx, cy) = (251.37, 198.62);
        foreign_crosshair(&png, *size, cx, cy, *width, *deg);
        let o = pixelstage().arg("locate").arg(&png).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let f = &json_lines(&o.stdout)[0];
        assert_eq!(f["status"], "ok", "{f}");
        let ex = f["x_px"].as_f64().unwrap() - cx;
        let ey = f["y_px"].as_f64().unwrap() - cy;
        let eth = f["theta_deg"].as_f64().unwrap() - deg;
        assert!(
            ex.abs() < 0.05 && ey.abs() < 0.05,
            "width {width}, {deg} deg: error ({ex}, {ey}) px: {f}"
        );
        assert!(eth.abs() < 0.1, "width {width}: theta error {eth} deg");
        assert_eq!(f["method"], "generic", "{f}");
    }
}

/// The foreign frames shipped with the project (another renderer's, with truth).
fn foreign() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/frames-foreign")
}

#[test]
fn the_papers_method_finds_most_foreign_crosshairs_with_lines_of_unequal_width() {
    // The paper's method (not the default) on another renderer's crosshairs: lines
    // of 3-9 px, unequal between the two, rotated up to 12 deg, half without
    // reference elements. Each line windowed by its own width after a first pass
    // with the wider one: 20 of the 24 here (19 with one width for both, which
    // judged a 3 px line by a 9 px one's signal and read a one-stripe line's side
    // row through a window too narrow for it).
    let dir = foreign();
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().to_string();
            n.starts_with("cross_") && n.ends_with(".png")
        })
        .collect();
    files.sort();
    let o = pixelstage()
        .args(["locate", "--method", "paper", "--pattern", "crosshair"])
        .args(&files)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines = json_lines(&o.stdout);
    assert_eq!(lines.len(), 24);
    let ok = lines.iter().filter(|l| l["status"] == "ok").count();
    assert!(ok >= 20, "{ok} of 24");
    for l in &lines {
        assert_eq!(l["method"], "paper", "{l}");
        if l["status"] != "ok" {
            assert!(!l["reason"].as_str().unwrap_or("").is_empty(), "{l}");
        }
    }
}

#[test]
fn the_foreign_frames_are_located_by_the_command_at_the_bound() {
    let dir = foreign();
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    for (pattern, prefix) in [("crosshair", "cross_"), ("checker", "checker_")] {
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let n = p.file_name().unwrap().to_string_lossy().to_string();
                n.starts_with(prefix) && n.ends_with(".png")
            })
            .collect();
        files.sort();
        assert_eq!(files.len(), 24);
        // The default method, as a user runs it on frames of their own.
        let o = pixelstage()
            .args(["locate", "--pattern", pattern])
            .args(&files)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let lines = json_lines(&o.stdout);
        let (mut e2, mut c2) = (0.0, 0.0);
        for l in &lines {
            assert_eq!(l["status"], "ok", "{l}");
            // Not this project's display: the generic model is the one that fits.
            assert_eq!(l["method"], "generic", "{l}");
            let name = std::path::Path::new(l["file"].as_str().unwrap())
                .file_name()
                .unwrap()
                .to_string_lossy()
                .to_string();
            let t = &truth["frames"][&name];
            let ex = l["x_px"].as_f64().unwrap() - t["x_px"].as_f64().unwrap();
            let ey = l["y_px"].as_f64().unwrap() - t["y_px"].as_f64().unwrap();
            e2 += ex * ex + ey * ey;
            c2 += t["crlb_px"]["radial"].as_f64().unwrap().powi(2);
            // The frame's own bound, its sigma and residual are reported.
            let own = l["crlb_px"]["radial"].as_f64().unwrap();
            let tb = t["crlb_px"]["radial"].as_f64().unwrap();
            assert!(
                (0.9..1.2).contains(&(own / tb)),
                "{name}: bound {own} vs {tb}"
            );
            assert!(l["sigma_px"][0].as_f64().unwrap() >= l["crlb_px"]["x"].as_f64().unwrap());
            let chi2 = l["residual"]["chi2_per_px"].as_f64().unwrap();
            assert!((0.8..1.3).contains(&chi2), "{name}: chi2 {chi2}");
        }
        let ratio = (e2 / c2).sqrt();
        assert!(ratio <= 1.2, "{pattern}: RMS / CRLB {ratio:.3}");
    }
    // The display-aware fit cannot fit a frame that is not this display's: it says
    // so rather than reporting another method.
    let o = pixelstage()
        .args(["locate", "--pattern", "crosshair", "--method", "display"])
        .arg(dir.join("cross_00.png"))
        .output()
        .unwrap();
    let l = &json_lines(&o.stdout)[0];
    assert_eq!(l["method"], "display", "{l}");
    assert_eq!(l["status"], "fit_failed", "{l}");
    assert!(l["reason"].as_str().unwrap().len() > 10, "{l}");
}

/// A crosshair with 1-px linear edges, drawn directly: lines `w` px wide through
/// (cx, cy), levels `bg` and `fg` (16-bit).
fn drawn_crosshair16(w: u32, h: u32, cx: f64, cy: f64, lw: f64, bg: f64, fg: f64) -> Vec<u16> {
    let ramp = |d: f64| (0.5 * lw + 0.5 - d.abs()).clamp(0.0, 1.0);
    let mut px = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        let rv = ramp(y as f64 - cy);
        for x in 0..w {
            let a = ramp(x as f64 - cx);
            let lit = a + rv - a * rv;
            px.push((bg + (fg - bg) * lit).round().clamp(0.0, 65535.0) as u16);
        }
    }
    px
}

#[test]
fn huge_tiny_extreme_and_double_frames_get_a_status_each() {
    let dir = scratch("cli-extremes");
    // 1 x 1.
    let tiny = dir.join("tiny.png");
    image::GrayImage::from_pixel(1, 1, image::Luma([80]))
        .save(&tiny)
        .unwrap();
    // 10000 x 10000, 16-bit, a crosshair from 0 to full scale (clipped).
    let huge = dir.join("huge.png");
    let (cx, cy) = (5123.3, 4876.6);
    let px = drawn_crosshair16(10_000, 10_000, cx, cy, 9.0, 0.0, 65535.0);
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(10_000, 10_000, px)
        .unwrap()
        .save(&huge)
        .unwrap();
    // Two equal crosshairs side by side.
    let double = dir.join("double.png");
    let a = drawn_crosshair16(400, 300, 120.4, 150.2, 5.0, 3000.0, 50000.0);
    let b = drawn_crosshair16(400, 300, 290.7, 150.2, 5.0, 3000.0, 50000.0);
    let both: Vec<u16> = a.iter().zip(&b).map(|(&p, &q)| p.max(q)).collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(400, 300, both)
        .unwrap()
        .save(&double)
        .unwrap();
    let o = pixelstage()
        .args(["locate", "--method", "generic"])
        .args([&tiny, &huge, &double])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let l = json_lines(&o.stdout);
    assert_eq!(l[0]["status"], "not_found", "{}", l[0]);
    assert!(
        l[0]["reason"].as_str().unwrap().contains("1 x 1"),
        "{}",
        l[0]
    );
    assert_eq!(l[1]["status"], "ok", "{}", l[1]);
    assert_eq!(l[1]["bits"], 16);
    let e = (l[1]["x_px"].as_f64().unwrap() - cx).hypot(l[1]["y_px"].as_f64().unwrap() - cy);
    assert!(e < 0.02, "10000 x 10000: error {e} px: {}", l[1]);
    assert_eq!(l[2]["status"], "ambiguous", "{}", l[2]);
}
