//! End to end, issue 13's regressions: a run id taken twice at once, iceoryx2 files
//! another user could read, replace or pre-create, a restarted supervisor sending
//! the stage back to the path's start, a program's own children left running, and a
//! run stopped by a child without its summary or the cause named.

mod common;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::time::Duration;

use common::*;

/// This process's effective user id.
fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

#[test]
fn the_same_run_id_twice_at_once_is_refused_and_the_first_run_is_untouched() {
    let _serial = serial();
    let dir = scratch("dup");
    let id = run_id("dup");
    let a = start_realtime(&id, "3", None, &dir.join("a"));
    assert!(
        wait_until(Duration::from_secs(10), || worker_pid(&id, "motion")
            .is_some()),
        "the first run never started"
    );
    let b = pixelstage()
        .args(["run", "--quiet", "--clock", "realtime", "--duration", "2"])
        .args(["--run-id", &id, "--out"])
        .arg(dir.join("b"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&b.stderr);
    assert!(
        !b.status.success(),
        "the second run was not refused: {text}"
    );
    assert!(
        text.contains("already running") && text.contains(&id),
        "{text}"
    );
    assert!(
        !dir.join("b").join("trace.csv").exists(),
        "the refused run recorded"
    );
    let (o, text) = finish(a);
    assert!(o.status.success(), "{text}");
    let s = summary(&dir.join("a"));
    assert_eq!(s["status"], "completed");
    // Its trace is its own: about 3000 ticks of one square, never beyond it.
    let max = s["tracking_error_um"]["radial"]["max_um"].as_f64().unwrap();
    assert!(max < 100.0, "largest error {max} um");
    assert!(processes_of_run(&id).is_empty() && shm_files_of_run(&id).is_empty());
    // The id is free again.
    let c_out = dir.join("c");
    let c = run(&[
        "--duration",
        "0.2",
        "--run-id",
        &id,
        "--out",
        c_out.to_str().unwrap(),
    ]);
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
}

#[test]
fn a_runs_iceoryx2_files_are_readable_and_writable_by_its_user_alone() {
    let _serial = serial();
    let dir = scratch("modes");
    let id = run_id("modes");
    let a = start_realtime(&id, "2", None, &dir.join("out"));
    assert!(
        wait_until(Duration::from_secs(10), || worker_pid(&id, "locator")
            .is_some()),
        "the run never started"
    );
    std::thread::sleep(Duration::from_millis(500));
    let files = shm_files_of_run(&id);
    assert!(files.len() > 10, "{files:?}");
    let open: Vec<String> = files
        .iter()
        .filter_map(|p| {
            let m = std::fs::symlink_metadata(p).ok()?;
            (m.is_file() && (m.mode() & 0o077 != 0 || m.uid() != euid()))
                .then(|| format!("{} {:o} uid {}", p.display(), m.mode() & 0o7777, m.uid()))
        })
        .collect();
    let (o, text) = finish(a);
    assert!(o.status.success(), "{text}");
    // Before: the node management segment was 0666, and another user who overwrote
    // it broke every later restart of the run.
    assert!(open.is_empty(), "files open to others: {open:?}");
}

#[test]
fn a_domain_file_made_before_the_run_by_another_user_is_refused_with_its_name() {
    if euid() != 0 {
        // Only root can make a file that belongs to another user.
        eprintln!("skipped: needs root to chown a file to another user");
        return;
    }
    let id = run_id("precr");
    let planted = std::path::PathBuf::from(format!(
        "/dev/shm/{}planted",
        pixelstage::domain_prefix(&id)
    ));
    std::fs::write(&planted, b"x").unwrap();
    std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o666)).unwrap();
    std::os::unix::fs::chown(&planted, Some(65534), Some(65534)).unwrap();
    let dir = scratch("precr");
    let o = run(&[
        "--duration",
        "0.2",
        "--run-id",
        &id,
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    let _ = std::fs::remove_file(&planted);
    let text = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{text}");
    assert!(
        text.contains(&planted.display().to_string()) && text.contains("uid 65534"),
        "{text}"
    );
    assert!(processes_of_run(&id).is_empty(), "processes started");
}

/// A 4 s realtime run with `role` restarted on failure, that process SIGKILLed
/// `after_ms` after it started; the run must complete. Returns the run id, its
/// output folder and its summary.
fn kill_in_a_realtime_run(
    tag: &str,
    role: &str,
    after_ms: u64,
) -> (String, std::path::PathBuf, serde_json::Value) {
    let dir = scratch(tag);
    let launch = launch_with_entry(&dir, "launch.toml", role, "restart = \"on-failure\"");
    let id = run_id(tag);
    let out = dir.join("out");
    let child = start_realtime(&id, "4", Some(&launch), &out);
    assert!(
        wait_until(Duration::from_secs(10), || worker_pid(&id, role).is_some()),
        "{role} never started"
    );
    std::thread::sleep(Duration::from_millis(after_ms));
    let pid = worker_pid(&id, role).expect("running");
    // SAFETY: kill sends a signal to a process of this test's run.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    let s = summary(&out);
    (id, out, s)
}

#[test]
fn a_restarted_supervisor_does_not_send_the_stage_back_to_the_paths_start() {
    let _serial = serial();
    // Mid-side of the square (1.6 mm from the start at 1.8 s).
    let (id, out, s) = kill_in_a_realtime_run("suprs", "supervisor", 1800);
    assert_eq!(s["restarts"].as_array().unwrap().len(), 1, "{s}");
    // Before: the replacement's start-up setpoint (the path at t = 0) commanded
    // (0, 0) until its first tick, and the error reached 1.6-1.8 mm.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut worst: f64 = 0.0;
    for row in trace.lines().skip(1) {
        let v: Vec<f64> = row
            .split(',')
            .take(5)
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        if v[0] > 0.5 && v[1].is_finite() {
            worst = worst.max((v[1] - v[3]).hypot(v[2] - v[4]));
        }
    }
    assert!(worst < 100.0, "largest error around the restart {worst} um");
    assert!(processes_of_run(&id).is_empty(), "processes left");
}

#[test]
fn a_programs_own_children_are_stopped_with_it() {
    let _serial = serial();
    let dir = scratch("pgrp");
    let pidfile = dir.join("grandchild.pid");
    let script = dir.join("locator.sh");
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nsleep 300 &\necho $! > {}\nexec {} service locator\n",
            pidfile.display(),
            env!("CARGO_BIN_EXE_pixelstage-under-test")
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let text = launch_text(&[(
        "name = \"locator\"\nrole = \"locator\"",
        &format!(
            "name = \"locator\"\nrole = \"locator\"\nbinary = \"{}\"",
            script.display()
        ),
    )]);
    // Outside the folder of pixelstage: refused unless the launch file allows it.
    let refused = write_launch(&dir, "refused.toml", &text);
    let o = run(&["--launch", refused.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    let line = text
        .lines()
        .position(|l| l.starts_with("binary = "))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!("refused.toml:{line}: process.binary = "))
            && err.contains("may not be started")
            && err.contains("allow_programs"),
        "{err}"
    );
    let allowed = text.replacen(
        "allow_programs = []",
        &format!("allow_programs = [{:?}]", script.display().to_string()),
        1,
    );
    assert_ne!(allowed, text);
    let s = run_text(
        &dir,
        "pgrp",
        &allowed.replace("duration_s = 10.0", "duration_s = 0.5"),
    );
    assert_eq!(s["status"], "completed");
    let pid: i32 = std::fs::read_to_string(&pidfile)
        .expect("the program started its child")
        .trim()
        .parse()
        .unwrap();
    // Before: the orchestrator stopped the program and not its group, and the
    // program's own `sleep 300` ran on.
    let gone = wait_until(Duration::from_secs(5), || {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|st| st.split(' ').nth(2) == Some("Z"))
            .unwrap_or(true)
    });
    assert!(gone, "the program's child {pid} is still running");
}

#[test]
fn a_run_stopped_by_a_childs_failure_writes_its_summary_and_names_the_restart_limit() {
    let _serial = serial();
    let dir = scratch("limit");
    let launch = launch_with_entry(
        &dir,
        "limit.toml",
        "locator",
        "restart = \"on-failure\"\nrestart_limit = 1",
    );
    let id = run_id("limit");
    let out = dir.join("out");
    let child = start_realtime(&id, "6", Some(&launch), &out);
    let kill = |what: &str| {
        let mut first = None;
        assert!(
            wait_until(Duration::from_secs(10), || {
                first = worker_pid(&id, "locator");
                first.is_some()
            }),
            "no locator to kill ({what})"
        );
        std::thread::sleep(Duration::from_millis(700));
        let pid = worker_pid(&id, "locator").expect("locator");
        // SAFETY: kill sends a signal to a process of this test's run.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        pid
    };
    let first = kill("first");
    assert!(
        wait_until(Duration::from_secs(5), || worker_pid(&id, "locator")
            .is_some_and(|p| p != first)),
        "the locator was not restarted"
    );
    kill("second");
    let (o, text) = finish(child);
    assert!(!o.status.success(), "{text}");
    assert!(text.contains("restart limit reached"), "{text}");
    // Before: a run stopped by a child's failure wrote no summary.json.
    let s = summary(&out);
    assert_eq!(s["status"], "failed", "{s}");
    let cause = s["cause"].as_str().unwrap();
    assert!(
        cause.contains("locator") && cause.contains("restart limit reached"),
        "{cause}"
    );
    assert_eq!(s["restarts"].as_array().unwrap().len(), 1, "{s}");
    assert!(processes_of_run(&id).is_empty() && shm_files_of_run(&id).is_empty());
}

#[test]
fn hostile_setpoints_from_another_process_are_counted_and_never_acted_on() {
    use pixelstage_interfaces::msg::{Setpoint, Stamp};
    let _serial = serial();
    let dir = scratch("hostile");
    let id = run_id("hostile");
    let out = dir.join("out");
    let child = start_realtime(&id, "3", None, &out);
    assert!(
        wait_until(Duration::from_secs(10), || worker_pid(&id, "motion")
            .is_some()),
        "the run never started"
    );
    std::thread::sleep(Duration::from_millis(500));
    // A process of the same user that joins the run's domain and publishes on the
    // setpoint channel: not finite, off any display, back in time.
    let node = pixelstage_interfaces::ipc::node(&id, "hostile").expect("node");
    let publisher =
        pixelstage_interfaces::ipc::publisher::<Setpoint>(&node, &id).expect("setpoint publisher");
    let mut sent = 0;
    for k in 0..150u64 {
        let stamp = Stamp {
            t_ns: 0,
            pub_ns: 0,
            seq: 0,
            generation: 0,
            reserved: 0,
        };
        let good = Setpoint {
            stamp,
            end_ns: 10_000_000,
            ..Setpoint::default()
        };
        let bad = match k % 3 {
            0 => Setpoint {
                x_um: f64::NAN,
                ..good
            },
            1 => Setpoint {
                end_x_um: 1e300,
                ..good
            },
            // Well-formed, but for t = 0: before what the supervisor has sent.
            _ => good,
        };
        pixelstage_interfaces::ipc::send(&publisher, bad).expect("send");
        sent += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(publisher);
    drop(node);
    // If the run ended first, this node was the last of the domain.
    let _ = pixelstage_interfaces::ipc::remove_domain_if_empty(&id);
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    let s = summary(&out);
    let dropped = s["bad_messages"]["motion supervisor/setpoint"]
        .as_u64()
        .unwrap_or(0);
    // Each hostile message is dropped once by motion (the servo loop's inbox); a
    // few may have been overwritten in its queue before it read them.
    assert!(
        dropped >= sent * 9 / 10 && dropped <= sent,
        "{dropped} of {sent} dropped: {s}"
    );
    let max = s["tracking_error_um"]["radial"]["max_um"].as_f64().unwrap();
    assert!(
        max < 100.0,
        "largest error {max} um: the stage acted on them"
    );
    assert!(processes_of_run(&id).is_empty() && shm_files_of_run(&id).is_empty());
}

#[test]
fn a_restarted_motion_process_finds_the_stage_where_the_old_one_left_it() {
    let _serial = serial();
    // 1.8 mm along the square's first side.
    let (id, _, s) = kill_in_a_realtime_run("motrs", "motion", 1800);
    let r = &s["restarts"][0];
    assert_eq!(r["process"], "motion", "{s}");
    // The new servo loop counts its own measurements: its first one is found.
    assert!(r["first_measurement_mono_ns"].as_u64().unwrap() > 0, "{r}");
    // Before: the replacement's simulated plant started at the origin, 1.6-1.8 mm
    // from where the stage was. Now the error is the path's run-ahead during the
    // 0.1 s outage and the recovery (about 0.1-0.2 mm).
    let max = s["tracking_error_um"]["radial"]["max_um"].as_f64().unwrap();
    assert!(max < 600.0, "largest error {max} um: the stage jumped");
    assert!(processes_of_run(&id).is_empty() && shm_files_of_run(&id).is_empty());
}
