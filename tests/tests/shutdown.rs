//! Stopping a run, however it is stopped, leaves no process and no shared memory.

mod common;

use std::process::{Child, Stdio};
use std::time::Duration;

use common::*;

/// Start a long run and wait until all four service processes and the run's shared
/// memory exist.
fn start_long_run(tag: &str) -> (Child, String) {
    let (child, id, _) = start_long_run_in(tag);
    (child, id)
}

/// [`start_long_run`], also returning the run's output folder.
fn start_long_run_in(tag: &str) -> (Child, String, std::path::PathBuf) {
    let id = run_id(tag);
    let dir = scratch(tag);
    let child = pixelstage()
        .args([
            "run",
            "--quiet",
            "--duration",
            "600",
            "--run-id",
            &id,
            "--out",
        ])
        .arg(dir.join("out"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start pixelstage");
    let up = wait_until(Duration::from_secs(20), || {
        processes_of_run(&id).len() == 4 && !shm_files_of_run(&id).is_empty()
    });
    assert!(up, "run {id} did not come up: {:?}", processes_of_run(&id));
    // Let it run a little.
    std::thread::sleep(Duration::from_millis(300));
    (child, id, dir.join("out"))
}

fn assert_nothing_left(id: &str) {
    let gone = wait_until(Duration::from_secs(10), || {
        processes_of_run(id).is_empty() && shm_files_of_run(id).is_empty()
    });
    assert!(
        gone,
        "left behind: processes {:?}, files {:?}",
        processes_of_run(id),
        shm_files_of_run(id)
    );
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill with the pid of our own child.
    let r = unsafe { libc::kill(child.id() as libc::pid_t, sig) };
    assert_eq!(r, 0);
}

/// Send `sig` to a running orchestrator: it stops the run cleanly, with exit 130.
fn graceful_stop_leaves_nothing(tag: &str, sig: i32) {
    let (mut child, id) = start_long_run(tag);
    signal(&child, sig);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    assert_nothing_left(&id);
}

#[test]
fn sigterm_to_the_orchestrator_stops_every_process_and_frees_shared_memory() {
    graceful_stop_leaves_nothing("term", libc::SIGTERM);
}

#[test]
fn ctrl_c_to_the_orchestrator_stops_every_process_and_frees_shared_memory() {
    graceful_stop_leaves_nothing("int", libc::SIGINT);
}

#[test]
fn sigkill_of_the_orchestrator_leaves_no_child_no_shared_memory_and_readable_records() {
    let (mut child, id, out) = start_long_run_in("kill");
    // Long enough for a partial summary to be rewritten (every second).
    std::thread::sleep(Duration::from_millis(1500));
    signal(&child, libc::SIGKILL);
    let _ = child.wait();
    // The children get SIGTERM from the kernel when their parent dies, exit, and
    // the last one removes what the orchestrator left.
    assert_nothing_left(&id);
    // What was recorded up to the kill is there in whole rows (flushed every 100
    // ticks; before, a SIGKILL left trace.csv at 0 bytes).
    let trace = std::fs::read_to_string(out.join("trace.csv")).expect("trace.csv");
    let lines: Vec<&str> = trace.lines().collect();
    assert!(lines.len() > 100, "{} lines", lines.len());
    assert!(trace.ends_with('\n'), "the last row is cut");
    let fields = lines[0].split(',').count();
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l.split(',').count(), fields, "row {i}: {l:?}");
    }
    // The summary is valid JSON, marked partial.
    let s = summary(&out);
    assert_eq!(s["partial"], true, "{s}");
    assert_eq!(s["status"], "running", "{s}");
    assert!(s["ticks_run"].as_u64().unwrap() > 0, "{s}");
}

#[test]
fn an_interrupted_run_still_writes_its_summary() {
    let (mut child, id, out) = start_long_run_in("summ");
    signal(&child, libc::SIGTERM);
    child.wait().unwrap();
    let s = summary(&out);
    assert_eq!(s["status"], "interrupted");
    assert!(s["ticks_run"].as_u64().unwrap() > 0);
    assert_nothing_left(&id);
}
