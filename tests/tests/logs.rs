//! Issue 14: every process writes real logs (tracing) into the run's logs/: a few
//! lines at the default level (attach, first tick, stop), the replacement of a
//! killed process and the servo loop's watchdog named, and `RUST_LOG` obeyed.

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;

fn log(out: &Path, name: &str) -> String {
    let p = out.join("logs").join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn every_process_logs_its_attach_first_tick_and_stop_and_rust_log_filters_them() {
    let dir = scratch("logs");
    let out = dir.join("default");
    let o = run(&["--duration", "0.3", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for p in ["motion", "supervisor", "camera", "locator"] {
        let l = log(&out, &format!("{p}.log"));
        for want in ["attached", &format!("worker={p}"), "first tick", "stopped"] {
            assert!(l.contains(want), "{p}.log has no {want:?}:\n{l}");
        }
        // A few lines, not one per tick.
        assert!(l.lines().count() <= 10, "{p}.log:\n{l}");
    }
    // RUST_LOG=warn: nothing at info.
    let quiet = dir.join("quiet");
    let o = pixelstage()
        .env("RUST_LOG", "warn")
        .args(["run", "--quiet", "--duration", "0.3", "--out"])
        .arg(&quiet)
        .output()
        .unwrap();
    assert!(o.status.success());
    for p in ["motion", "supervisor", "camera", "locator"] {
        let l = log(&quiet, &format!("{p}.log"));
        assert!(
            !l.contains("attached") && !l.contains("first tick"),
            "{p}.log:\n{l}"
        );
    }
    // RUST_LOG naming one crate: that crate's info only.
    let one = dir.join("one");
    let o = pixelstage()
        .env("RUST_LOG", "warn,pixelstage_node=info")
        .args(["run", "--quiet", "--duration", "0.3", "--out"])
        .arg(&one)
        .output()
        .unwrap();
    assert!(o.status.success());
    let l = log(&one, "motion.log");
    assert!(l.contains("attached"), "{l}");
}

#[test]
fn a_replacement_and_the_watchdog_are_named_in_the_logs() {
    let _serial = serial();
    let dir = scratch("logs-restart");
    let launch = launch_with_entry(&dir, "restart.toml", "locator", "restart = \"on-failure\"");
    let id = run_id("logsrs");
    let out = dir.join("out");
    let child = start_realtime(&id, "3", Some(&launch), &out);
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "locator"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(1200));
    let pid = worker_pid(&id, "locator").unwrap();
    // SAFETY: kill sends a signal to a process of this test's run.
    unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
    // Stopped long enough for the servo loop's watchdog (tau + 3 frames = 160 ms),
    // not for the heartbeat timeout (1 s); then killed.
    std::thread::sleep(Duration::from_millis(400));
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    let m = log(&out, "motion.log");
    assert!(m.contains("watchdog: no fresh measurement"), "{m}");
    assert!(m.contains("watchdog: fresh measurements again"), "{m}");
    let logs: Vec<String> = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("locator") && n.ends_with(".log"))
        .collect();
    let replacement = logs
        .iter()
        .map(|n| log(&out, n))
        .find(|l| l.contains("generation=1"))
        .unwrap_or_else(|| panic!("no log of the replacement among {logs:?}"));
    assert!(
        replacement.contains("a replacement") && replacement.contains("first tick"),
        "{replacement}"
    );
}
