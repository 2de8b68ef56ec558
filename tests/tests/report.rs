//! The run report (issue 16 item 3): written at the end of every run, one
//! self-contained file, rewritten by `pixelstage report RUN_DIR`, which names a
//! bad input file by its line and leaves the run's files as they were.

mod common;

use common::*;

#[test]
fn every_run_leaves_a_self_contained_report_with_frames_and_pixelstage_report_rewrites_it() {
    let _g = serial();
    let dir = scratch("report");
    let out = dir.join("out");
    let o = run(&["--duration", "4", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    // Self-contained: every image inlined, nothing fetched.
    let imgs = html.matches("<img ").count();
    assert!(imgs >= 8, "{imgs} images");
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), imgs);
    assert!(!html.contains("http://") && !html.contains("https://"));
    assert!(html.len() < 2 << 20, "{} bytes", html.len());
    for p in ["path.png", "contour.png", "error.png", "histogram.png"] {
        assert!(out.join(p).is_file(), "{p}");
    }
    // Four frames, each with the locator's measurement of it.
    let kept: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("frames/frames.json")).unwrap()).unwrap();
    let kept = kept.as_array().unwrap();
    assert_eq!(kept.len(), 4, "{kept:?}");
    let mut last_t = 0.0;
    for k in kept {
        assert!(out
            .join("frames")
            .join(k["file"].as_str().unwrap())
            .is_file());
        let m = &k["measurement"];
        assert_eq!(m["status"], "ok", "{k}");
        let (x, y) = (m["x_px"].as_f64().unwrap(), m["y_px"].as_f64().unwrap());
        assert!(
            (0.0..640.0).contains(&x) && (0.0..480.0).contains(&y),
            "{k}"
        );
        let t = k["t_s"].as_f64().unwrap();
        assert!(t > last_t, "{t} after {last_t}");
        last_t = t;
    }
    assert!(
        html.contains("located at ("),
        "the located target is drawn and named"
    );
    let s = summary(&out);
    let outputs: Vec<&str> = s["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(
        outputs.contains(&"report.html") && outputs.contains(&"frames/"),
        "{outputs:?}"
    );

    // `pixelstage report` makes it again from the folder alone.
    std::fs::remove_file(out.join("report.html")).unwrap();
    std::fs::remove_file(out.join("contour.png")).unwrap();
    let o = pixelstage().arg("report").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("report.html ("));
    let again = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(again.matches("<img ").count(), imgs);

    // A trace with a bad line: named by file, line and field; nothing rewritten.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines: Vec<String> = trace.lines().map(String::from).collect();
    lines[6] = "0.005,abc,0,0,0,,,0,0,0,0".to_string();
    std::fs::write(out.join("trace.csv"), lines.join("\n")).unwrap();
    let summary_before = std::fs::read(out.join("summary.json")).unwrap();
    let o = pixelstage().arg("report").arg(&out).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("trace.csv: line 7, field 2: \"abc\" is not a number"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("report.html")).unwrap(),
        again
    );
    assert_eq!(
        std::fs::read(out.join("summary.json")).unwrap(),
        summary_before
    );
    // Not a run folder at all.
    let o = pixelstage().arg("report").arg(&dir).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("is not a run folder (no summary.json)"),
        "{err}"
    );
}

#[test]
fn a_step_run_reports_its_step_response() {
    let _g = serial();
    let dir = scratch("report-step");
    let out = dir.join("out");
    let o = run(&[
        "--launch",
        "step-pi-100ms",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(summary(&out)["path"], "step");
    // The plot exists, is a real PNG of the size the others have, and is in the
    // report with its title.
    use image::GenericImageView as _;
    let png = image::open(out.join("step.png")).expect("step.png is a PNG");
    assert!(
        png.width() >= 600 && png.height() >= 300,
        "{:?}",
        png.dimensions()
    );
    // Not blank: the commanded and true curves draw in more than one colour.
    let rgb = png.to_rgb8();
    let mut colours = std::collections::BTreeSet::new();
    for p in rgb.pixels() {
        colours.insert(p.0);
    }
    assert!(colours.len() > 8, "{} colours", colours.len());
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let at = html
        .find("Step response")
        .expect("the report names the step response");
    assert!(
        html[at..].contains("src=\"data:image/png;base64,"),
        "with its image after the title"
    );
    // A run of another path has none.
    let plain = dir.join("plain");
    let o = run(&["--duration", "1", "--out", plain.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!plain.join("step.png").exists());
    assert!(!std::fs::read_to_string(plain.join("report.html"))
        .unwrap()
        .contains("Step response"));
}
