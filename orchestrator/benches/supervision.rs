//! A killed process, measured: the locator of a realtime run is SIGKILLed 1.5 s in,
//! five times; reported are the times from the kill to its detection, from the
//! detection to the replacement's start (the policy's 100 ms backoff included), and
//! from the detection to the servo loop's first measurement from the replacement,
//! and the largest position excursion of the stage meanwhile.
//!
//! Also: live swaps of the locator in realtime and in lockstep runs (gap between
//! measurements, excursion), and a hung (SIGSTOPped) locator found by its missing
//! heartbeats.
//!
//! Run: `cargo bench -p pixelstage --bench supervision` (results in
//! target/bench-supervision/results.json).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Pid of the process whose environment holds both `run` and `worker`.
fn find(run: &str, worker: &str) -> Option<i32> {
    let (a, b) = (
        format!("PIXELSTAGE_RUN_ID={run}"),
        format!("PIXELSTAGE_WORKER={worker}"),
    );
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_string_lossy().parse().ok()?;
        let env = std::fs::read(e.path().join("environ")).ok()?;
        let has = |s: &str| env.split(|&c| c == 0).any(|kv| kv == s.as_bytes());
        (has(&a) && has(&b)).then_some(pid)
    })
}

/// Start a 4 s realtime run `run` of `launch` into `out`; returns once its locator
/// is up and 1.5 s have passed.
fn start(run: &str, launch: &std::path::Path, out: &std::path::Path) -> std::process::Child {
    start_with(run, launch, out, "--clock realtime --duration 4", 1500)
}

/// Start run `run` of `launch` with `args`; returns once its locator is up and
/// `after_ms` have passed.
fn start_with(
    run: &str,
    launch: &std::path::Path,
    out: &std::path::Path,
    args: &str,
    after_ms: u64,
) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_pixelstage"))
        .args(format!("run --quiet {args} --run-id {run}").split(' '))
        .arg("--launch")
        .arg(launch)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start pixelstage");
    let t0 = Instant::now();
    while find(run, "locator").is_none() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(after_ms));
    child
}

fn summary(out: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
        .expect("json")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-supervision");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let text = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT.replacen(
        "name = \"locator\"\nrole = \"locator\"",
        "name = \"locator\"\nrole = \"locator\"\nrestart = \"on-failure\"",
        1,
    );
    let launch = dir.join("restart.toml");
    std::fs::write(&launch, text).expect("write launch");
    let (mut detect, mut restart, mut first, mut excursion) = (vec![], vec![], vec![], vec![]);
    for k in 0..5 {
        let run = format!("sup{}x{k}", std::process::id());
        let out = dir.join(format!("run{k}"));
        let mut child = start(&run, &launch, &out);
        let pid = find(&run, "locator").expect("locator running");
        let killed = pixelstage_interfaces::time::monotonic_ns();
        // SAFETY: kill signals the benchmark's own run's process.
        unsafe { libc::kill(pid, libc::SIGKILL) };
        assert!(child.wait().expect("wait").success(), "run {k} failed");
        let s = summary(&out);
        let r = &s["restarts"][0];
        let ms = |a: &str, b: u64| (r[a].as_u64().unwrap_or(0).saturating_sub(b)) as f64 * 1e-6;
        let det = r["detected_mono_ns"].as_u64().unwrap_or(0);
        detect.push(ms("detected_mono_ns", killed));
        restart.push(ms("restarted_mono_ns", det));
        first.push(ms("first_measurement_mono_ns", det));
        excursion.push(
            s["tracking_error_um"]["radial"]["max_um"]
                .as_f64()
                .unwrap_or(f64::NAN),
        );
    }
    println!("a killed locator (realtime run, restart on failure, 100 ms backoff), 5 kills:");
    println!(
        "  kill -> detected:                 median {:7.1} ms (runs {detect:.1?})",
        median(detect.clone())
    );
    println!(
        "  detected -> replacement started:  median {:7.1} ms (runs {restart:.1?})",
        median(restart.clone())
    );
    println!(
        "  detected -> first new measurement: median {:7.1} ms (runs {first:.1?})",
        median(first.clone())
    );
    println!(
        "  largest tracking error in the run: median {:7.2} um (runs {excursion:.2?})",
        median(excursion.clone())
    );
    // Live swaps: the locator replaced by a standby locator 1.5 s into the run.
    let text = format!(
        "{}\n[[standby]]\nname = \"locator-b\"\nrole = \"locator\"\n",
        pixelstage_interfaces::launch::Launch::DEFAULT_TEXT
    );
    let swap_launch = dir.join("swap.toml");
    std::fs::write(&swap_launch, text).expect("write launch");
    let rt = swaps(&dir, "realtime run, 20 ms frames", |run, out| {
        start(run, &swap_launch, out)
    });
    let ls = swaps(&dir, "lockstep run, between ticks", |run, out| {
        start_with(run, &swap_launch, out, "--duration 20", 300)
    });
    // A hung locator (SIGSTOP): found by its missing heartbeats (timeout 500 ms).
    let text = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT
        .replacen(
            "name = \"locator\"\nrole = \"locator\"",
            "name = \"locator\"\nrole = \"locator\"\nrestart = \"on-failure\"",
            1,
        )
        .replacen(
            "heartbeat_timeout_ms = 1000",
            "heartbeat_timeout_ms = 500",
            1,
        );
    let hung_launch = dir.join("hung.toml");
    std::fs::write(&hung_launch, text).expect("write launch");
    let (mut hung_detect, mut hung_first) = (vec![], vec![]);
    for k in 0..5 {
        let run = format!("hng{}x{k}", std::process::id());
        let out = dir.join(format!("hung{k}"));
        let mut child = start(&run, &hung_launch, &out);
        let pid = find(&run, "locator").expect("locator running");
        let stopped = pixelstage_interfaces::time::monotonic_ns();
        // SAFETY: kill signals the benchmark's own run's process.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        assert!(child.wait().expect("wait").success(), "run {k} failed");
        let s = summary(&out);
        let r = &s["restarts"][0];
        let det = r["detected_mono_ns"].as_u64().unwrap_or(0);
        hung_detect.push(det.saturating_sub(stopped) as f64 * 1e-6);
        hung_first.push(
            r["first_measurement_mono_ns"]
                .as_u64()
                .unwrap_or(0)
                .saturating_sub(det) as f64
                * 1e-6,
        );
    }
    println!("a hung locator (SIGSTOP; heartbeat timeout 500 ms, restart on failure), 5 runs:");
    println!(
        "  stop -> detected and killed:       median {:7.1} ms (runs {hung_detect:.1?})",
        median(hung_detect.clone())
    );
    println!(
        "  detected -> first new measurement: median {:7.1} ms (runs {hung_first:.1?})",
        median(hung_first.clone())
    );
    let results = serde_json::json!({
        "swap_realtime": rt, "swap_lockstep": ls,
        "hung_stop_to_detect_ms": hung_detect, "hung_detect_to_first_measurement_ms": hung_first,
        "kill_to_detect_ms": detect, "detect_to_restart_ms": restart,
        "detect_to_first_measurement_ms": first, "max_tracking_error_um": excursion,
    });
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("write results");
}

/// Five swaps of the locator for a standby one, each in a run started by `start`;
/// prints and returns the figures.
fn swaps(
    dir: &std::path::Path,
    what: &str,
    start: impl Fn(&str, &std::path::Path) -> std::process::Child,
) -> serde_json::Value {
    let (mut dur, mut gap, mut err, mut base) = (vec![], vec![], vec![], vec![]);
    let tag: String = what
        .chars()
        .filter(|c| c.is_ascii_alphabetic())
        .take(3)
        .collect();
    for k in 0..5 {
        let run = format!("s{tag}{}x{k}", std::process::id());
        let out = dir.join(format!("swap-{tag}{k}"));
        let mut child = start(&run, &out);
        let o = Command::new(env!("CARGO_BIN_EXE_pixelstage"))
            .args(["swap", "locator", "--with", "locator-b", "--run-id", &run])
            .output()
            .expect("swap");
        assert!(
            o.status.success(),
            "swap {k}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(child.wait().expect("wait").success(), "run {k} failed");
        let s = summary(&out);
        let w = &s["swaps"][0];
        dur.push(w["duration_ms"].as_f64().unwrap_or(f64::NAN));
        gap.push(w["longest_measurement_gap_ms"].as_f64().unwrap_or(f64::NAN));
        err.push(w["max_error_um"].as_f64().unwrap_or(f64::NAN));
        base.push(w["longest_gap_outside_ms"].as_f64().unwrap_or(f64::NAN));
    }
    println!("a live swap of the locator ({what}), 5 swaps:");
    println!(
        "  request -> old one stopped (wall): median {:7.1} ms (runs {dur:.1?})",
        median(dur.clone())
    );
    println!(
        "  longest gap between measurements:  median {:7.1} ms (runs {gap:.1?})",
        median(gap.clone())
    );
    println!(
        "  largest tracking error meanwhile:  median {:7.2} um (runs {err:.2?})",
        median(err.clone())
    );
    println!(
        "  baseline, the same runs outside the swap window: longest gap median {:7.1} ms (runs {base:.1?})",
        median(base.clone())
    );
    serde_json::json!({
        "duration_ms": dur, "longest_measurement_gap_ms": gap, "max_error_um": err,
        "gap_outside_swap_ms": base,
    })
}
