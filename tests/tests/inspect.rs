//! `pixelstage echo`, `hz` and `graph` against a real run, from outside it.

mod common;

use std::time::Duration;

use common::*;

#[test]
fn echo_and_hz_read_the_channels_of_a_running_run() {
    let _g = serial();
    let dir = scratch("inspect");
    let id = run_id("inspect");
    let child = start_realtime(&id, "4", None, &dir.join("out"));
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "motion"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(500));
    // Three display states, each a JSON line, in order.
    let o = pixelstage()
        .args(["echo", "display", "--count", "3", "--run-id", &id])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    let seq: Vec<u64> = lines
        .iter()
        .map(|l| l["stamp"]["seq"].as_u64().unwrap())
        .collect();
    assert!(seq[0] < seq[1] && seq[1] < seq[2], "{seq:?}");
    assert!(lines[0]["target_x_um"].is_number());
    // A frame: its header, and the PNG of its pixels.
    let saved = dir.join("frames");
    let o = pixelstage()
        .args(["echo", "frames", "--count", "1", "--run-id", &id, "--save"])
        .arg(&saved)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let h: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    assert_eq!(
        (h["width"].as_u64(), h["height"].as_u64()),
        (Some(640), Some(480))
    );
    let png = saved.join(format!(
        "frame-{:06}.png",
        h["stamp"]["seq"].as_u64().unwrap()
    ));
    let img = image::open(&png).unwrap().to_luma8();
    assert_eq!(img.dimensions(), (640, 480));
    assert!(
        img.pixels().any(|p| p.0[0] > 100),
        "the target is in the saved frame"
    );
    // The servo loop's telemetry at about 1 kHz, the frames at about 50 Hz.
    for (channel, lo, hi) in [("telemetry", 500.0, 1500.0), ("frames", 30.0, 70.0)] {
        let o = pixelstage()
            .args(["hz", channel, "--seconds", "1", "--run-id", &id])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        let rate: f64 = text
            .lines()
            .last()
            .and_then(|l| l.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{text}"));
        assert!((lo..hi).contains(&rate), "{channel}: {text}");
        assert!(text.contains("interval mean"), "{text}");
    }
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    // No run: a clear error.
    let o = pixelstage()
        .args(["echo", "display", "--run-id", &id])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no pixelstage run"));
}

#[test]
fn graph_prints_the_processes_and_channels_of_a_launch_file() {
    let deploy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    let o = pixelstage()
        .args(["graph", "--launch"])
        .arg(deploy.join("three-hosts.toml"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = String::from_utf8_lossy(&o.stdout);
    assert!(t.contains("host crio:\n    motion (motion)"), "{t}");
    assert!(
        t.contains("vision/measurement       locator -> motion, supervisor  (crosses hosts)"),
        "{t}"
    );
    let o = pixelstage().args(["graph", "--mermaid"]).output().unwrap();
    let m = String::from_utf8_lossy(&o.stdout);
    assert!(
        m.starts_with("flowchart LR\n") && m.contains("-- \"vision/frames\" -->"),
        "{m}"
    );
}
