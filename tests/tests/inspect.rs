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
    // Without --seconds or --count they follow the run to its end, and end with
    // it: two of them attached at once do not keep each other going.
    let quiet = || std::process::Stdio::null();
    let mut watchers: Vec<std::process::Child> = ["hz", "echo"]
        .iter()
        .map(|cmd| {
            pixelstage()
                .args([cmd, "measurement", "--run-id", &id])
                .stdout(quiet())
                .stderr(quiet())
                .spawn()
                .unwrap()
        })
        .collect();
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    for w in &mut watchers {
        assert!(
            wait_until(Duration::from_secs(10), || w.try_wait().unwrap().is_some()),
            "an hz or echo outlived the run it watched"
        );
        assert!(w.wait().unwrap().success());
    }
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

#[test]
fn built_in_launch_files_are_listed_shown_written_out_and_run_by_name() {
    let dir = scratch("launch-builtins");
    let o = pixelstage().args(["launch", "list"]).output().unwrap();
    assert!(o.status.success());
    let list = String::from_utf8_lossy(&o.stdout).to_string();
    for name in [
        "sim ",
        "step-pi-100ms",
        "msp-mismatch",
        "gcode-part",
        "three-hosts",
    ] {
        assert!(list.contains(name), "{name}: {list}");
    }
    let o = pixelstage()
        .args(["launch", "show", "sim"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let repo = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    assert_eq!(
        String::from_utf8_lossy(&o.stdout),
        std::fs::read_to_string(repo.join("deploy/sim.toml")).unwrap()
    );
    let o = pixelstage()
        .args(["launch", "show", "nope"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no built-in launch file \"nope\": the built-in ones are sim,"),
        "{err}"
    );
    // One that names a toolpath: written out whole, then checked and planned.
    let o = pixelstage()
        .args(["launch", "show", "paper-fig15-tau100", "--write"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let file = dir.join("paper-fig15-tau100.toml");
    assert!(dir.join("paths/fig15.csv").is_file() && dir.join("sim.toml").is_file());
    let o = pixelstage().arg("check").arg(&file).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // By name, where it needs no file of its own ...
    let out = dir.join("run");
    let o = pixelstage()
        .args([
            "run",
            "--quiet",
            "--launch",
            "step-pi-100ms",
            "--duration",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["launch"], "deploy/step-pi-100ms.toml (built in)");
    assert_eq!(s["path"], "step");
    let saved = std::fs::read_to_string(out.join("launch.toml")).unwrap();
    assert!(
        !saved.contains("extends"),
        "the effective file is saved whole"
    );
    Launch::parse(&saved, "launch.toml").unwrap();
    // ... and a clear word where it does.
    let o = pixelstage().args(["check", "gcode-part"]).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("launch show gcode-part --write DIR"), "{err}");
}

#[test]
fn plan_draws_a_toolpath_and_its_feed_profile_without_running_it() {
    let dir = scratch("plan");
    let nc = dir.join("offset.nc");
    std::fs::write(
        &nc,
        "%\nO1001 (a square in G55)\nG21 G90 G17 G61\nG10 L2 P2 X1 Y0.5\nG55 G0 X0 Y0\nG1 X1 F120\nY1\nG4 P0.25\nX0\nY0\nM30\n%\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = pixelstage()
        .arg("plan")
        .arg(&nc)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(line.contains("mm, top speed 3.300 mm/s"), "{line}");
    let img = image::open(out.join("plan.png")).unwrap();
    assert_eq!((img.width(), img.height()), (1500, 650));
    // The samples: the square is drawn in G55, offset by (1, 0.5) mm, at 2 mm/s.
    let csv = std::fs::read_to_string(out.join("plan.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let xmax = rows.iter().map(|r| r[1]).fold(f64::MIN, f64::max);
    let ymax = rows.iter().map(|r| r[2]).fold(f64::MIN, f64::max);
    assert!(
        (xmax - 2.0).abs() < 1e-6 && (ymax - 1.5).abs() < 1e-6,
        "{xmax} {ymax}"
    );
    let feed = rows
        .iter()
        .filter(|r| r[0] > 2.0 && r[0] < 2.3)
        .map(|r| r[5])
        .fold(0.0, f64::max);
    assert!((feed - 2.0).abs() < 1e-6, "the G1 feed: {feed}");
    // Nothing ran: no run folder, no iceoryx2 domain.
    assert!(!dir.join("out/summary.json").exists());
    // A program for another plane: refused by name and line.
    std::fs::write(&nc, "G21\nG18\nG1 X1 F60\n").unwrap();
    let o = pixelstage().arg("plan").arg(&nc).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("offset.nc:2:1: G18: the XZ plane"), "{err}");
}

#[test]
fn shell_completions_and_man_pages_come_from_the_command_line() {
    let dir = scratch("man");
    for (shell, mark) in [
        ("bash", "_pixelstage()"),
        ("zsh", "#compdef pixelstage"),
        ("fish", "complete -c pixelstage"),
    ] {
        let o = pixelstage().args(["completions", shell]).output().unwrap();
        assert!(o.status.success());
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(mark), "{shell}");
        assert!(text.contains("top") && text.contains("report"), "{shell}");
    }
    let o = pixelstage()
        .args(["man", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let main = std::fs::read_to_string(dir.join("pixelstage.1")).unwrap();
    assert!(
        main.starts_with(".ie \\n(.g .ds Aq") || main.contains(".TH pixelstage"),
        "{main}"
    );
    let run = std::fs::read_to_string(dir.join("pixelstage-run.1")).unwrap();
    assert!(run.contains("duration") && run.contains("default"), "{run}");
    assert!(dir.join("pixelstage-launch-show.1").is_file());
}
