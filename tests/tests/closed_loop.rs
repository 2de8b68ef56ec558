//! The whole loop, with every role a real process over real iceoryx2 shared memory.

mod common;

use common::*;

#[test]
fn stage_converges_to_a_step_setpoint_under_vision_feedback() {
    let _serial = serial();
    let dir = scratch("step");
    let text = launch_text(&[
        ("kind = \"square\"", "kind = \"step\""),
        ("duration_s = 10.0", "duration_s = 4.0"),
    ]);
    let launch = write_launch(&dir, "step.toml", &text);
    let out = dir.join("out");
    let o = run(&[
        "--launch",
        launch.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["status"], "completed");
    assert_eq!(s["ticks_run"], 4000);
    // Every process was its own process.
    let pids: Vec<u64> = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["pid"].as_u64().unwrap())
        .collect();
    assert_eq!(pids.len(), 4);
    let mut uniq = pids.clone();
    uniq.sort();
    uniq.dedup();
    assert_eq!(uniq.len(), 4, "{pids:?}");
    // Each left the CPU time it used (the run's profile by process); with the
    // orchestrator's, no more than the machine's cores' worth of the wall time.
    let wall = s["wall_s"].as_f64().unwrap();
    let mut total = s["orchestrator_cpu_s"].as_f64().unwrap();
    for p in s["processes"].as_array().unwrap() {
        let c = p["cpu_s"]
            .as_f64()
            .unwrap_or_else(|| panic!("no cpu_s: {p}"));
        assert!(c > 0.0 && c < wall * 1.5, "{p}");
        total += c;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    assert!(
        total > 0.0 && total < wall * cores * 1.1,
        "{total} s CPU in {wall} s"
    );
    // A frame every 20 ms from t = 20 ms, each released 100 ms after exposure.
    let m = s["measurements_received"].as_u64().unwrap();
    assert!((190..=200).contains(&m), "measurements {m}");
    // The 0.5 mm x 0.5 mm step under the paper's PI (Table 2, tau = 100 ms): less
    // than 5 % overshoot, and inside the 2 % band (10 um) from 2.2 s on.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let rows: Vec<Vec<f64>> = trace
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    assert_eq!(rows.len(), 4000);
    for r in rows.iter().filter(|r| r[0] >= 2.2) {
        let (ex, ey) = (r[7], r[8]);
        assert!(
            ex.abs() < 10.0 && ey.abs() < 10.0,
            "t = {}: error ({ex}, {ey}) um",
            r[0]
        );
    }
    let peak = rows.iter().map(|r| r[3].max(r[4])).fold(f64::MIN, f64::max);
    assert!(peak < 525.0, "overshoot: peak {peak} um");
    // The measured position agrees with the truth to well under a micrometre once
    // settled (the vision sensor works).
    let settled: Vec<&Vec<f64>> = rows.iter().filter(|r| r[0] > 3.0).collect();
    let worst = settled
        .iter()
        .map(|r| (r[5] - r[3]).abs().max((r[6] - r[4]).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "measured vs true: {worst} um");
    for f in ["path.png", "error.png", "launch.toml", "trace.csv"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn two_lockstep_runs_give_identical_traces() {
    let _serial = serial();
    let dir = scratch("determinism");
    let mut traces = Vec::new();
    for i in 0..2 {
        let out = dir.join(format!("run{i}"));
        let o = run(&["--duration", "2", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        traces.push(std::fs::read(out.join("trace.csv")).unwrap());
    }
    assert!(traces[0].len() > 100_000, "trace too short");
    assert!(traces[0] == traces[1], "the two traces differ");
}

#[test]
fn default_square_tracks_to_a_few_micrometres() {
    let _serial = serial();
    let dir = scratch("square");
    let out = dir.join("out");
    let o = run(&["--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("tracking error"), "{stdout}");
    let s = summary(&out);
    assert_eq!(s["ticks_run"], 10_000);
    let rms = s["tracking_error_um"]["radial"]["rms_um"].as_f64().unwrap();
    let max = s["tracking_error_um"]["radial"]["max_um"].as_f64().unwrap();
    let last = s["tracking_error_um"]["radial_last_second"]["rms_um"]
        .as_f64()
        .unwrap();
    assert!(
        rms < 2.0 && max < 10.0 && last < 0.5,
        "rms {rms} max {max} last {last}"
    );
}

#[test]
fn realtime_clock_runs_the_same_launch_file() {
    let _serial = serial();
    let dir = scratch("realtime");
    let out = dir.join("out");
    let o = run(&[
        "--clock",
        "realtime",
        "--duration",
        "1.5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["clock"], "realtime");
    assert_eq!(s["status"], "completed");
    // Wall-clock periods: about 1500 ticks in 1.5 s, some perhaps missed.
    let ticks = s["ticks_run"].as_u64().unwrap() + s["missed_ticks"].as_u64().unwrap();
    assert!((1300..=1600).contains(&ticks), "ticks {ticks}");
    // Measurements flow (about 70 in 1.5 s at 50 frames/s after tau). Under load some
    // arrive later than the watchdog's age limit and are rejected, not acted on:
    // count what arrived.
    let arrived =
        s["measurements_received"].as_u64().unwrap() + s["measurements_rejected"].as_u64().unwrap();
    assert!(arrived > 40, "measurements arrived: {arrived}");
    let wall = s["wall_s"].as_f64().unwrap();
    assert!(
        wall > 1.4,
        "a realtime run cannot be faster than the clock: {wall} s"
    );
}

#[test]
fn the_checker_target_converges_on_the_square_like_the_crosshair() {
    let _serial = serial();
    let mut errs = Vec::new();
    for pattern in ["crosshair", "checker"] {
        let dir = scratch(&format!("square-{pattern}"));
        let text = launch_text(&[
            (
                "pattern = \"crosshair\"",
                &format!("pattern = \"{pattern}\""),
            ),
            ("duration_s = 10.0", "duration_s = 3.0"),
        ]);
        let s = run_text(&dir, "square", &text);
        assert_eq!(s["measurements_rejected"], 0, "{pattern}");
        let e = &s["tracking_error_um"];
        errs.push((
            e["radial"]["rms_um"].as_f64().unwrap(),
            e["radial"]["max_um"].as_f64().unwrap(),
        ));
    }
    let (cross, checker) = (errs[0], errs[1]);
    // The default locator for a checker refines the paper's estimate with the model
    // fit: the loop follows the square as closely as with the crosshair (0.35 um
    // RMS, corners 1.7 um), where the paper's checker method alone is off by up to a
    // stripe (100 um) whenever the corner sits between stripes.
    assert!(
        checker.0 < 1.5 * cross.0 + 0.1 && checker.1 < 1.5 * cross.1 + 0.5,
        "checker {checker:?} against crosshair {cross:?} (RMS, max um)"
    );
}
