//! End to end: a process killed during a realtime run is detected, its iceoryx2
//! resources cleaned up, and it is restarted by its policy while the others keep
//! running; with no policy the run stops and says which process died.

mod common;

use std::time::Duration;

use common::*;

/// `pixelstage swap ROLE --with ENTRY` against run `id`, which must succeed.
fn swap_ok(id: &str, role: &str, entry: &str) {
    let o = pixelstage()
        .args(["swap", role, "--with", entry, "--run-id", id])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Start a 4 s realtime run with the locator's `restart` policy, SIGKILL the
/// locator 1.5 s in; returns (exit success, stdout + stderr, summary if any, the
/// kill's CLOCK_MONOTONIC time).
fn kill_locator(tag: &str, policy: &str) -> (bool, String, Option<serde_json::Value>, u64) {
    let dir = scratch(tag);
    let text = launch_text(&[(
        "name = \"locator\"\nrole = \"locator\"",
        &format!("name = \"locator\"\nrole = \"locator\"\nrestart = \"{policy}\""),
    )]);
    let launch = write_launch(&dir, "restart.toml", &text);
    let out = dir.join("out");
    let id = run_id(tag);
    let child = start_realtime(&id, "4", Some(&launch), &out);
    assert!(
        wait_until(Duration::from_secs(10), || worker_pid(&id, "locator")
            .is_some()),
        "the locator never started"
    );
    std::thread::sleep(Duration::from_millis(1500));
    let pid = worker_pid(&id, "locator").expect("locator running");
    let killed = pixelstage_interfaces::time::monotonic_ns();
    // SAFETY: kill sends a signal to a process of this test's run.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let (o, text) = finish(child);
    let summary = out.join("summary.json").exists().then(|| summary(&out));
    assert!(processes_of_run(&id).is_empty(), "processes left");
    assert!(shm_files_of_run(&id).is_empty(), "shared memory left");
    (o.status.success(), text, summary, killed)
}

#[test]
fn a_killed_locator_is_restarted_and_measurements_resume() {
    let _serial = serial();
    let (ok, text, s, killed) = kill_locator("restart", "on-failure");
    assert!(ok, "{text}");
    let s = s.expect("summary");
    let r = &s["restarts"][0];
    assert_eq!(r["process"], "locator", "{s}");
    assert_eq!(r["generation"], 1);
    assert!(r["exit"].as_str().unwrap().contains("SIGKILL"), "{r}");
    let detected = r["detected_mono_ns"].as_u64().unwrap();
    let restarted = r["restarted_mono_ns"].as_u64().unwrap();
    let first = r["first_measurement_mono_ns"].as_u64().unwrap();
    // Seen within a few poll periods, restarted after the 100 ms backoff, measuring
    // again after the vision delay.
    assert!(
        detected >= killed && detected - killed < 200_000_000,
        "detected {} ms after the kill",
        (detected - killed) / 1_000_000
    );
    assert!(restarted >= detected + 100_000_000, "{r}");
    assert!(first > restarted, "no measurement after the restart: {r}");
    // The others kept running: the motion process is still the first generation and
    // the run completed.
    assert_eq!(s["status"], "completed");
    assert!(text.contains("restarted locator"), "{text}");
}

#[test]
fn a_hung_locator_is_found_by_its_missing_heartbeats_and_restarted() {
    let _serial = serial();
    let dir = scratch("hung");
    let text = launch_text(&[
        (
            "name = \"locator\"\nrole = \"locator\"",
            "name = \"locator\"\nrole = \"locator\"\nrestart = \"on-failure\"",
        ),
        ("heartbeat_timeout_ms = 1000", "heartbeat_timeout_ms = 500"),
    ]);
    let launch = write_launch(&dir, "hung.toml", &text);
    let out = dir.join("out");
    let id = run_id("hung");
    let child = start_realtime(&id, "4", Some(&launch), &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "locator"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(1200));
    let pid = worker_pid(&id, "locator").expect("locator running");
    let stopped = pixelstage_interfaces::time::monotonic_ns();
    // SAFETY: kill sends a signal to a process of this test's run. SIGSTOP: the
    // process is still there, its iceoryx2 node alive, but it does nothing.
    unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    let s = summary(&out);
    let r = &s["restarts"][0];
    assert_eq!(r["process"], "locator", "{s}");
    assert!(r["exit"].as_str().unwrap().contains("no heartbeat"), "{r}");
    let detected = r["detected_mono_ns"].as_u64().unwrap();
    // Found 500 ms after its last heartbeat, not before. That heartbeat was sent
    // before the SIGSTOP by up to a heartbeat period (100 ms) plus the locator's
    // wake interval (it beats when it wakes, at least every frame period, 20 ms):
    // found at least 380 ms after the SIGSTOP (395 ms was seen in CI).
    let after_ms = (detected - stopped) / 1_000_000;
    assert!(
        (380..1500).contains(&after_ms),
        "detected {after_ms} ms after SIGSTOP"
    );
    assert!(
        r["first_measurement_mono_ns"].as_u64().unwrap() > detected,
        "{r}"
    );
    assert!(processes_of_run(&id).is_empty(), "processes left");
    assert!(shm_files_of_run(&id).is_empty(), "shared memory left");
}

#[test]
fn without_a_restart_policy_the_run_stops_and_names_the_process() {
    let _serial = serial();
    let (ok, text, _, _) = kill_locator("norestart", "never");
    assert!(!ok, "{text}");
    assert!(text.contains("locator"), "{text}");
}

#[test]
fn status_reads_a_running_run_from_outside_and_says_when_none_is_going() {
    let _serial = serial();
    let dir = scratch("status");
    let id = run_id("status");
    let child = start_realtime(&id, "3", None, &dir.join("out"));
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "motion"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(800));
    let o = pixelstage()
        .args(["status", "--json", "--run-id", &id])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["state"] == "alive")
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for want in [
        "orchestrator",
        "motion-0",
        "camera-0",
        "locator-0",
        "supervisor-0",
    ] {
        assert!(names.contains(&want), "{want} not in {names:?}");
    }
    // Every service process heartbeats: its generation, rate and the latency of what
    // it received (the motion process: measurements and setpoints; the locator: frames).
    let proc_of = |name: &str| {
        s["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .cloned()
            .unwrap()
    };
    let m = proc_of("motion-0");
    let hb = &m["heartbeat"];
    assert_eq!(hb["generation"], 0, "{m}");
    assert!(hb["rate_hz"].as_f64().unwrap() > 100.0, "{m}");
    assert!(hb["age_ms"].as_f64().unwrap() < 1000.0, "{m}");
    assert!(
        hb["latency"]["setpoint"]["samples"].as_u64().unwrap() >= 1,
        "{m}"
    );
    let l = proc_of("locator-0");
    let frames = &l["heartbeat"]["latency"]["frames"];
    assert!(frames["samples"].as_u64().unwrap() >= 1, "{l}");
    // p50 <= p99 <= max, all positive.
    let v: Vec<f64> = ["p50_us", "p99_us", "max_us"]
        .iter()
        .map(|k| frames[k].as_f64().unwrap())
        .collect();
    assert!(v[0] > 0.0 && v[0] <= v[1] && v[1] <= v[2], "{l}");
    assert!(proc_of("orchestrator")["heartbeat"].is_null());
    // The servo loop runs at 1 kHz in realtime; telemetry flows while we watch.
    assert!(s["telemetry_hz"].as_f64().unwrap() > 100.0, "{s}");
    assert!(s["latest"]["tick"].as_u64().unwrap() > 100, "{s}");
    assert!(child.wait_with_output().unwrap().status.success());
    // The whole run's latency histograms: standard HdrHistogram interval logs, merged
    // into the summary.
    let log = std::fs::read_to_string(dir.join("out/logs/latency-locator-0.hlog")).unwrap();
    assert!(
        log.starts_with("#pixelstage latency of process locator"),
        "{log}"
    );
    assert!(log.lines().any(|l| l.starts_with("Tag=frames,")), "{log}");
    let sum = summary(&dir.join("out"));
    assert!(sum["latency"]["frames@locator"].is_object(), "{sum}");
    let o = pixelstage()
        .args(["status", "--run-id", &id])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no pixelstage run"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // Without --run-id, --json lists the runs going (an array, empty when there is
    // none; other tests' runs may be going) and succeeds.
    let o = pixelstage().args(["status", "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let all: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let all = all.as_array().expect("an array of runs");
    assert!(all.iter().all(|r| r["run_id"] != id.as_str()), "{all:?}");
}

/// The default launch file with a standby locator of another method (the model
/// fit, by its own parameters), for swaps.
fn swap_launch(dir: &std::path::Path) -> std::path::PathBuf {
    let text = format!(
        "{}\n[[standby]]\nname = \"locator-b\"\nrole = \"locator\"\nset.vision = {{ locator = \"fit\" }}\n\n[[standby]]\nname = \"locator-dud\"\nrole = \"locator\"\nbinary = \"/bin/false\"\n\n[[standby]]\nname = \"camera-b\"\nrole = \"camera\"\nset.camera = {{ psf_sigma_px = 1.1 }}\n\n[[standby]]\nname = \"motion-b\"\nrole = \"motion\"\n",
        // /bin/false may run (the dud); nothing else outside the programs beside
        // pixelstage may.
        Launch::DEFAULT_TEXT.replacen("allow_programs = []", "allow_programs = [\"/bin/false\"]", 1)
    );
    write_launch(dir, "swap.toml", &text)
}

#[test]
fn a_locator_is_swapped_live_and_bad_swaps_are_refused() {
    let _serial = serial();
    let dir = scratch("swap");
    let id = run_id("swap");
    let launch = swap_launch(&dir);
    let out = dir.join("out");
    let child = start_realtime(&id, "4", Some(&launch), &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "locator"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(1000));
    let swap = |args: &[&str]| {
        pixelstage()
            .arg("swap")
            .args(args)
            .args(["--run-id", &id])
            .output()
            .unwrap()
    };
    // Unknown role, unknown entry, wrong role: refused, the old process runs on.
    for (args, marker) in [
        (vec!["locater", "--with", "locator-b"], "unknown role"),
        (vec!["locator", "--with", "nope"], "unknown standby entry"),
        (
            vec!["camera", "--with", "locator-b"],
            "is a locator process",
        ),
        (
            vec!["locator", "--with", "locator-dud"],
            "exited before it attached",
        ),
        (
            vec!["locator", "--binary", "/bin/false"],
            "exited before it attached",
        ),
        (
            vec!["locator", "--binary", "/no/such/program"],
            "no such file",
        ),
        // A program the launch file does not allow (issue 13).
        (
            vec!["locator", "--binary", "/bin/true"],
            "may not be started: only programs beside pixelstage",
        ),
    ] {
        let o = swap(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(marker), "{args:?}: {e}");
    }
    let before = worker_pid(&id, "locator").expect("old locator still running");
    let o = swap(&["locator", "--with", "locator-b"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("swapped locator -> locator-b"));
    let new = worker_pid(&id, "locator-b").expect("the replacement is not running");
    // It runs with its own parameters: the model-fit locator.
    let env = std::fs::read(format!("/proc/{new}/environ")).unwrap();
    let spec = env
        .split(|&b| b == 0)
        .find_map(|kv| kv.strip_prefix(b"PIXELSTAGE_SPEC="))
        .expect("spec in the environment");
    let spec: serde_json::Value = serde_json::from_slice(spec).unwrap();
    assert_eq!(spec["vision"]["locator"], "fit");
    // And once more, by naming a program instead of an entry: the builtin locator.
    let o = swap(&["locator", "--binary", "builtin"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("swapped locator-b -> locator-2"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(
        !std::path::Path::new(&format!("/proc/{before}")).exists()
            || worker_pid(&id, "locator").is_none(),
        "the old locator is still running"
    );
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    let w = &s["swaps"][0];
    assert_eq!(
        (w["from"].as_str(), w["to"].as_str()),
        (Some("locator"), Some("locator-b"))
    );
    // Measurements went on: no gap of more than a few frame periods.
    let gap = w["longest_measurement_gap_ms"].as_f64().unwrap();
    assert!(gap > 0.0 && gap < 500.0, "gap {gap} ms");
    assert_eq!(s["swaps"][1]["to"], "locator-2");
    assert_eq!(s["swaps"][1]["generation"], 2);
    // After the run: no run to swap in.
    let o = swap(&["locator", "--with", "locator-b"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no pixelstage run"));
}

#[test]
fn the_camera_is_swapped_for_a_replay_of_recorded_png_frames() {
    let _serial = serial();
    let dir = scratch("replay");
    let rec = dir.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    // Three recorded frames of the target 30 um right of the camera's axis.
    for k in 0..3 {
        let o = pixelstage()
            .args(["render", "--x-um", "30", "--seed", &k.to_string(), "--out"])
            .arg(rec.join(format!("f{k:03}.png")))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let text = format!(
        "{}\n[[standby]]\nname = \"replay\"\nrole = \"camera\"\nset.camera = {{ replay = \"rec\" }}\n",
        launch_text(&[("kind = \"square\"", "kind = \"step\""), ("x_mm = 0.5", "x_mm = 0.0"), ("y_mm = 0.5", "y_mm = 0.0")])
    );
    let launch = write_launch(&dir, "replay.toml", &text);
    let id = run_id("replay");
    let out = dir.join("out");
    let child = start_realtime(&id, "3", Some(&launch), &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "camera"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(1000));
    swap_ok(&id, "camera", "replay");
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    // The servo tick (1 ms) after which the old camera stopped: under load a swap
    // can take longer than the half second the check below leaves after it.
    let done_s = s["swaps"][0]["done_tick"].as_f64().unwrap() * 1e-3;
    // After the swap the locator measured the replayed frames: the stage at -30 um
    // from the target seen 30 um right (the display shows it at the LCD's centre).
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let head: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (ct, cx) = (col("t_s"), col("meas_x_um"));
    let late: Vec<f64> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[ct].parse::<f64>().unwrap() > done_s + 0.5)
        .filter_map(|f| f[cx].parse::<f64>().ok())
        .collect();
    assert!(late.len() > 100, "{} rows after the swap", late.len());
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    assert!(
        (mean.abs() - 30.0).abs() < 1.0,
        "measured x {mean} um after the swap"
    );
}

/// Start a lockstep run of `secs` simulated seconds as `id` with `launch` into `out`.
fn start_lockstep(
    id: &str,
    secs: &str,
    launch: &std::path::Path,
    out: &std::path::Path,
) -> std::process::Child {
    pixelstage()
        .args([
            "run",
            "--quiet",
            "--duration",
            secs,
            "--run-id",
            id,
            "--launch",
        ])
        .arg(launch)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn a_lockstep_run_swaps_between_ticks_without_missing_a_measurement() {
    let _serial = serial();
    let dir = scratch("swapls");
    let id = run_id("swapls");
    let launch = swap_launch(&dir);
    let out = dir.join("out");
    let child = start_lockstep(&id, "20", &launch, &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "locator"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(300));
    swap_ok(&id, "locator", "locator-b");
    // A camera too: it takes over between two ticks, the old one never ticks again.
    swap_ok(&id, "camera", "camera-b");
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    let c = &s["swaps"][1];
    assert_eq!(c["to"], "camera-b", "{c}");
    assert!(
        c["longest_measurement_gap_ms"].as_f64().unwrap() <= 41.0,
        "{c}"
    );
    let w = &s["swaps"][0];
    assert_eq!(w["to"], "locator-b", "{w}");
    assert!(w["done_tick"].as_u64().unwrap() > w["requested_tick"].as_u64().unwrap());
    // The new locator ran alongside the old one until the servo loop took its
    // measurements: in simulated time no gap longer than one frame period (20 ms).
    let gap = w["longest_measurement_gap_ms"].as_f64().unwrap();
    assert!(gap > 0.0 && gap <= 21.0, "gap {gap} ms: {w}");
    assert!(w["max_error_um"].as_f64().unwrap() < 5.0, "{w}");
    assert_eq!(s["status"], "completed");
    assert!(processes_of_run(&id).is_empty(), "processes left");
}

#[test]
fn a_motion_process_swapped_mid_path_finds_the_stage_where_it_was() {
    let _serial = serial();
    let dir = scratch("swapmotion");
    let id = run_id("swapmotion");
    let launch = swap_launch(&dir);
    let out = dir.join("out");
    let child = start_lockstep(&id, "10", &launch, &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "motion"
    )
    .is_some()));
    // About 2-3 s into the square (lockstep runs several times faster than real time).
    std::thread::sleep(Duration::from_millis(500));
    swap_ok(&id, "motion", "motion-b");
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    let w = &s["swaps"][0];
    assert_eq!(w["to"], "motion-b", "{w}");
    let at = w["done_tick"].as_u64().unwrap();
    assert!(
        at > 300,
        "swapped at tick {at}, before the stage moved: {w}"
    );
    // The plant goes on as it was (its whole state handed over), and the new loop
    // ignores the measurements exposed before it started (it has no command for
    // them): the swap does not show in the tracking (before: a jump of up to 2 mm;
    // with the axes only placed at rest, 26 um).
    let e = w["max_error_um"].as_f64().unwrap();
    assert!(e < 5.0, "largest error around the swap {e} um: {w}");
    assert_eq!(s["status"], "completed");
}

#[test]
fn a_process_killed_in_a_lockstep_run_is_restarted_and_the_clock_waits_for_it() {
    let _serial = serial();
    let dir = scratch("restartls");
    let text = launch_text(&[(
        "name = \"camera\"\nrole = \"camera\"",
        "name = \"camera\"\nrole = \"camera\"\nrestart = \"on-failure\"",
    )]);
    let launch = write_launch(&dir, "restart.toml", &text);
    let id = run_id("restartls");
    let out = dir.join("out");
    let child = start_lockstep(&id, "20", &launch, &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "camera"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(500));
    let pid = worker_pid(&id, "camera").expect("camera running");
    // SAFETY: kill sends a signal to a process of this test's run.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    let s = summary(&out);
    let r = &s["restarts"][0];
    assert_eq!(r["process"], "camera", "{s}");
    assert!(r["exit"].as_str().unwrap().contains("SIGKILL"), "{r}");
    // The run went on to the end, and the servo loop kept receiving measurements
    // from the restarted camera's frames.
    assert_eq!(s["status"], "completed");
    assert_eq!(s["ticks_run"], 20_000);
    let before = r["measurements_at_exit"].as_u64().unwrap();
    let total = s["measurements_received"].as_u64().unwrap();
    assert!(total > before + 100, "{before} -> {total}");
    assert!(processes_of_run(&id).is_empty(), "processes left");
}
