//! Helpers of the end-to-end tests: start the real `pixelstage` program, find the
//! processes and shared memory a run left behind.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

pub use pixelstage_interfaces::launch::Launch;

/// The pixelstage program (all roles in one executable), as built for these tests.
pub fn pixelstage() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pixelstage-under-test"));
    c.env_remove("RUST_LOG");
    c
}

/// A fresh folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir()
        .join("pixelstage-tests")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create scratch folder");
    d
}

/// The default launch file with `edits` (from, to) applied; each `from` must occur.
pub fn launch_text(edits: &[(&str, &str)]) -> String {
    let mut t = Launch::DEFAULT_TEXT.to_string();
    for (from, to) in edits {
        assert!(t.contains(from), "launch edit {from:?} does not apply");
        t = t.replacen(from, to, 1);
    }
    t
}

/// The default launch file with `extra` lines (`restart = "on-failure"`, ...)
/// added to the `[[process]]` entry of `role`, written as `dir/name`.
pub fn launch_with_entry(dir: &Path, name: &str, role: &str, extra: &str) -> PathBuf {
    let entry = format!("name = \"{role}\"\nrole = \"{role}\"");
    let text = launch_text(&[(&entry, &format!("{entry}\n{extra}"))]);
    write_launch(dir, name, &text)
}

/// Write a launch file into `dir`.
pub fn write_launch(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write launch file");
    p
}

/// Run `pixelstage run` with `args` and return its output.
pub fn run(args: &[&str]) -> Output {
    pixelstage()
        .arg("run")
        .arg("--quiet")
        .args(args)
        .output()
        .expect("start pixelstage")
}

/// Run the launch file `text` (written as `dir/name.toml`, output in `dir/name`) to
/// completion and return its summary.
pub fn run_text(dir: &Path, name: &str, text: &str) -> serde_json::Value {
    let launch = write_launch(dir, &format!("{name}.toml"), text);
    let out = dir.join(name);
    let o = run(&[
        "--launch",
        launch.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    summary(&out)
}

/// Parse `summary.json` of a run.
pub fn summary(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// Pids of live processes whose environment names run `run_id`.
pub fn processes_of_run(run_id: &str) -> Vec<u32> {
    pixelstage::faults::processes_of_run(run_id)
        .into_iter()
        .map(|(pid, _)| pid)
        .collect()
}

/// Files of run `run_id`'s iceoryx2 domain in /dev/shm and /tmp/iceoryx2.
pub fn shm_files_of_run(run_id: &str) -> Vec<PathBuf> {
    let prefix = pixelstage::domain_prefix(run_id);
    pixelstage::status::domain_files()
        .into_iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
        })
        .collect()
}

/// Wait for a run to end; its output and its stdout and stderr as text.
pub fn finish(child: std::process::Child) -> (std::process::Output, String) {
    let o = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o, text)
}

/// The pid of run `run_id`'s process `worker`.
pub fn worker_pid(run_id: &str, worker: &str) -> Option<u32> {
    pixelstage::faults::worker_pid(run_id, worker)
}

/// Start a realtime run of `secs` as `id` (with `launch` if given) into `out`.
pub fn start_realtime(
    id: &str,
    secs: &str,
    launch: Option<&std::path::Path>,
    out: &std::path::Path,
) -> std::process::Child {
    let mut c = pixelstage();
    c.args([
        "run",
        "--quiet",
        "--clock",
        "realtime",
        "--duration",
        secs,
        "--run-id",
        id,
    ]);
    if let Some(l) = launch {
        c.arg("--launch").arg(l);
    }
    c.arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Poll `f` until it is true or `timeout` passes.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// A run id unique to this test process and `tag`.
pub fn run_id(tag: &str) -> String {
    format!("{tag}{:x}", std::process::id())
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(16)
        .collect()
}

/// Tests that time real processes (realtime runs) take this lock, so that the tests
/// of one test binary do not load the two cores for each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Hold [`SERIAL`] for the rest of the test.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}
