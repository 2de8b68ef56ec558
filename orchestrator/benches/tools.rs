//! The tools a lab looks at a run with (issue 16's figures), measured in one run:
//!
//! - `pixelstage top` attached (in a tmux terminal) to a lockstep run and to a
//!   realtime run, against the same runs without it: the lockstep run's speed
//!   (simulated s per wall s), the realtime run's servo tick lateness and latency
//!   percentiles, and how often top refreshed its screen.
//! - The report of a default run: how long `pixelstage report RUN_DIR` takes and
//!   how much report.html weighs.
//!
//! Run: `cargo bench -p pixelstage --bench tools` (about four minutes; needs tmux, and Chromium for the report's load time).
//! Writes target/bench-tools/results.md and results.json. `TOOLS_ROUNDS` sets how
//! many times each pair of runs is repeated (3; the medians are reported).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn json(p: &Path) -> serde_json::Value {
    let b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_slice(&b).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Seconds headless Chromium takes to load `url` and print its DOM (None without
/// Chromium).
fn chromium_load(url: &str, profile: &Path) -> Option<f64> {
    let t0 = Instant::now();
    let o = Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .stderr(Stdio::null())
        .output()
        .ok()?;
    let s = t0.elapsed().as_secs_f64();
    (o.status.success()
        && String::from_utf8_lossy(&o.stdout).contains("data-images-loaded")
            == url.ends_with("report.html"))
    .then_some(s)
}

fn start_run(exe: &str, id: &str, clock: &str, secs: f64, out: &Path) -> Child {
    // "fifo": the realtime launch file with SCHED_FIFO priorities.
    let launch = if clock == "fifo" {
        "realtime-supervised"
    } else {
        "sim"
    };
    let clock = if clock == "fifo" { "realtime" } else { clock };
    Command::new(exe)
        .args([
            "run",
            "--quiet",
            "--launch",
            launch,
            "--clock",
            clock,
            "--run-id",
            id,
            "--duration",
        ])
        .arg(secs.to_string())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start pixelstage")
}

/// Wait until run `id`'s motion process has a node in its domain.
fn wait_going(id: &str) {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) {
        if pixelstage::faults::worker_pid(id, "motion").is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("run {id} did not start");
}

/// `top --run-id ID --stats FILE` in a tmux server of its own; quit with q.
struct Top {
    socket: String,
    stats: PathBuf,
}

impl Top {
    fn attach(exe: &str, id: &str, stats: &Path) -> Self {
        let socket = format!("pxs-bench-{id}");
        let cmd = format!("{exe} top --run-id {id} --stats {}", stats.display());
        let st = Command::new("tmux")
            .args([
                "-L",
                &socket,
                "new-session",
                "-d",
                "-s",
                "top",
                "-x",
                "160",
                "-y",
                "48",
                &cmd,
            ])
            .status()
            .expect("tmux (install it: apt-get install tmux)");
        assert!(st.success(), "tmux new-session");
        Top {
            socket,
            stats: stats.to_path_buf(),
        }
    }

    /// Quit it; its refresh rate, Hz, and the bytes it wrote per refresh.
    fn quit(self) -> (f64, f64) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "send-keys", "-t", "top", "q"])
            .status();
        let t0 = Instant::now();
        while !self.stats.exists() && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .stderr(Stdio::null())
            .status();
        let j = json(&self.stats);
        let f = |k: &str| j[k].as_f64().unwrap_or(f64::NAN);
        (f("refresh_hz"), f("bytes_per_refresh"))
    }
}

/// One run, with or without top; its summary and top's refresh rate.
fn one(
    exe: &str,
    root: &Path,
    tag: &str,
    clock: &str,
    secs: f64,
    with_top: bool,
) -> (serde_json::Value, (f64, f64)) {
    let id: String = format!("b{tag}{}", std::process::id())
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .take(16)
        .collect();
    let out = root.join(tag);
    let mut run = start_run(exe, &id, clock, secs, &out);
    let top = with_top.then(|| {
        wait_going(&id);
        Top::attach(exe, &id, &root.join(format!("{tag}-top.json")))
    });
    // top stays until the run has ended (it shows "ENDED"), then quits.
    let st = run.wait().expect("wait");
    let hz = top.map_or((f64::NAN, f64::NAN), Top::quit);
    if !st.success() {
        let mut err = String::new();
        if let Some(mut e) = run.stderr.take() {
            use std::io::Read as _;
            let _ = e.read_to_string(&mut err);
        }
        panic!("{tag}: {st}: {err}");
    }
    (json(&out.join("summary.json")), hz)
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-tools");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("bench folder");
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let rounds: usize = std::env::var("TOOLS_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3usize)
        .clamp(1, 20);

    // Lockstep: 60 s simulated, alternately without and with top.
    let (mut speed, mut hz_ls) = ([Vec::new(), Vec::new()], Vec::new());
    let mut bytes = Vec::new();
    // Realtime: 8 s, the same.
    let (mut late_f, mut lat_f) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    let (mut late, mut lat, mut hz_rt) = (
        [Vec::new(), Vec::new()],
        [Vec::new(), Vec::new()],
        Vec::new(),
    );
    for r in 0..rounds {
        for with in [false, true] {
            let w = with as usize;
            eprintln!(
                "tools bench: round {} of {rounds}, lockstep, top {}",
                r + 1,
                if with { "attached" } else { "not attached" }
            );
            let (s, hz) = one(exe, &root, &format!("ls{r}{w}"), "lockstep", 60.0, with);
            speed[w].push(s["sim_s_per_wall_s"].as_f64().unwrap_or(f64::NAN));
            if with {
                hz_ls.push(hz.0);
                bytes.push(hz.1);
            }
            eprintln!(
                "tools bench: round {} of {rounds}, realtime, top {}",
                r + 1,
                if with { "attached" } else { "not attached" }
            );
            let (s, hz) = one(exe, &root, &format!("rt{r}{w}"), "realtime", 8.0, with);
            late[w].push(s["tick_jitter"]["p99_us"].as_f64().unwrap_or(f64::NAN));
            lat[w].push(
                s["latency"]["measurement@motion"]["p99_us"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
            );
            if with {
                hz_rt.push(hz.0);
                bytes.push(hz.1);
            }
            eprintln!(
                "tools bench: round {} of {rounds}, realtime with SCHED_FIFO, top {}",
                r + 1,
                if with { "attached" } else { "not attached" }
            );
            let (s, _) = one(exe, &root, &format!("rf{r}{w}"), "fifo", 8.0, with);
            late_f[w].push(s["tick_jitter"]["p99_us"].as_f64().unwrap_or(f64::NAN));
            lat_f[w].push(
                s["latency"]["measurement@motion"]["p99_us"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
            );
        }
    }
    // The report of a default run.
    eprintln!("tools bench: the report of a default run");
    let dflt = root.join("default");
    let o = Command::new(exe)
        .args(["run", "--quiet", "--out"])
        .arg(&dflt)
        .output()
        .expect("start pixelstage");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run_wall = json(&dflt.join("summary.json"))["wall_s"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let mut report_s = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        let o = Command::new(exe)
            .arg("report")
            .arg(&dflt)
            .output()
            .expect("report");
        report_s.push(t0.elapsed().as_secs_f64());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let report_bytes = std::fs::metadata(dflt.join("report.html"))
        .map(|m| m.len())
        .unwrap_or(0);
    // Chromium loading it, against Chromium loading an empty page (its start).
    let blank = root.join("blank.html");
    std::fs::write(&blank, "<!DOCTYPE html><html><body></body></html>").expect("blank page");
    let (mut load, mut load_blank) = (Vec::new(), Vec::new());
    for k in 0..5 {
        let profile = root.join(format!("chromium-{k}"));
        let url = |p: &Path| format!("file://{}", p.canonicalize().unwrap().display());
        load_blank.extend(chromium_load(&url(&blank), &profile));
        load.extend(chromium_load(&url(&dflt.join("report.html")), &profile));
    }

    let (s0, s1) = (median(speed[0].clone()), median(speed[1].clone()));
    let (l0, l1) = (median(late[0].clone()), median(late[1].clone()));
    let (q0, q1) = (median(lat[0].clone()), median(lat[1].clone()));
    let (lf0, lf1) = (median(late_f[0].clone()), median(late_f[1].clone()));
    let (qf0, qf1) = (median(lat_f[0].clone()), median(lat_f[1].clone()));
    let (hls, hrt) = (median(hz_ls.clone()), median(hz_rt.clone()));
    let per_refresh = median(bytes.clone());
    // Each realtime figure with its spread over the rounds: under ordinary
    // scheduling it moves with everything else the machine does.
    let range = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        format!("{lo:.1}-{hi:.1}")
    };
    let rep = median(report_s.clone());
    let (ld, lb) = (median(load.clone()), median(load_blank.clone()));
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# pixelstage top and the run report: {rounds} round(s), medians\n"
    );
    let _ = writeln!(
        md,
        "| | without top | with top | with / without |\n|---|---|---|---|"
    );
    let _ = writeln!(
        md,
        "| lockstep, 60 s simulated: simulated s per wall s | {s0:.2} | {s1:.2} | {:.3} |",
        s1 / s0
    );
    let _ = writeln!(
        md,
        "| realtime, 8 s: servo tick lateness p99 | {l0:.1} us ({}) | {l1:.1} us ({}) | {:.2} |",
        range(&late[0]),
        range(&late[1]),
        l1 / l0
    );
    let _ = writeln!(
        md,
        "| realtime, 8 s: measurement latency at motion p99 | {q0:.1} us ({}) | {q1:.1} us ({}) | {:.2} |",
        range(&lat[0]),
        range(&lat[1]),
        q1 / q0
    );
    let _ = writeln!(md, "| realtime with SCHED_FIFO (launch realtime-supervised), 8 s: servo tick lateness p99 | {lf0:.1} us | {lf1:.1} us | {:.2} |", lf1 / lf0);
    let _ = writeln!(md, "| realtime with SCHED_FIFO, 8 s: measurement latency at motion p99 | {qf0:.1} us | {qf1:.1} us | {:.2} |", qf1 / qf0);
    let _ = writeln!(md, "\ntop refreshed its screen at {hls:.2} Hz attached to the lockstep runs and {hrt:.2} Hz attached to the realtime runs (asked for 10 Hz), writing {per_refresh:.0} bytes to the terminal per refresh (median).\n");
    let _ = writeln!(
        md,
        "The report of the default run (10 s lockstep, {run_wall:.2} s wall): `pixelstage report` took {rep:.3} s (median of 5, the whole command; {:.2}x the run's own wall time), report.html weighs {:.0} kB.",
        rep / run_wall,
        report_bytes as f64 / 1024.0
    );
    let _ = writeln!(
        md,
        "\nHeadless Chromium loading it and printing its DOM once every image had loaded: {ld:.3} s, against {lb:.3} s for an empty page (Chromium's own start): the report costs {:.3} s more ({} loads each, medians).",
        ld - lb,
        load.len()
    );
    print!("{md}");
    std::fs::write(root.join("results.md"), &md).expect("write results.md");
    let j = serde_json::json!({
        "rounds": rounds,
        "top_bytes_per_refresh": bytes,
        "lockstep_sim_s_per_wall_s": {"without_top": speed[0], "with_top": speed[1]},
        "realtime_tick_late_p99_us": {"without_top": late[0], "with_top": late[1]},
        "realtime_measurement_latency_p99_us": {"without_top": lat[0], "with_top": lat[1]},
        "fifo_tick_late_p99_us": {"without_top": late_f[0], "with_top": late_f[1]},
        "fifo_measurement_latency_p99_us": {"without_top": lat_f[0], "with_top": lat_f[1]},
        "top_refresh_hz": {"lockstep": hz_ls, "realtime": hz_rt},
        "report_s": report_s,
        "report_bytes": report_bytes,
        "chromium_load_s": {"report": load, "empty_page": load_blank},
        "default_run_wall_s": run_wall,
    });
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&j).unwrap(),
    )
    .expect("write results.json");
}
