//! The run report (issue 16 item 3) as a person sees it: the report.html of a
//! real default run loaded in headless Chromium, every image in it loaded, and a
//! screenshot kept (target/report-screenshot.png). Needs Chromium
//! (deploy/tool-tests.sh installs it).
#![cfg(feature = "tools")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

fn chromium(profile: &Path) -> Command {
    let mut c = Command::new("chromium");
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--virtual-time-budget=5000",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

fn attr(dom: &str, name: &str) -> Option<u64> {
    let rest = dom.split(&format!("{name}=\"")).nth(1)?;
    rest.split('"').next()?.parse().ok()
}

#[test]
fn the_report_of_a_default_run_loads_whole_in_chromium() {
    let _g = serial();
    let dir = scratch("report-html");
    let out = dir.join("out");
    let o = run(&["--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = out.join("report.html");
    let url = format!("file://{}", report.display());
    let o = chromium(&dir.join("profile"))
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .expect("chromium");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dom = String::from_utf8_lossy(&o.stdout);
    let (images, loaded) = (attr(&dom, "data-images"), attr(&dom, "data-images-loaded"));
    // Path, contour error, error against time, histogram, and four frames.
    assert!(images.is_some_and(|n| n >= 8), "{images:?}");
    assert_eq!(loaded, images, "every image of the report loaded");
    for section in [
        "Summary",
        "Contour error along the path",
        "Camera frames",
        "Launch file",
    ] {
        assert!(dom.contains(section), "{section}");
    }
    assert!(
        dom.contains("located at ("),
        "a frame with its located target"
    );
    let shot = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/report-screenshot.png");
    let o = chromium(&dir.join("profile"))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1200,2400")
        .arg(&url)
        .output()
        .expect("chromium");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1200, 2400));
    // Not a blank page: the plots' colours are in it.
    let coloured = img
        .pixels()
        .filter(|p| {
            let [r, g, b] = p.0;
            r.max(g).max(b) - r.min(g).min(b) > 60
        })
        .count();
    assert!(coloured > 2000, "{coloured} coloured pixels");
}
