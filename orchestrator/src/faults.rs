//! The fault matrix: one real run per (clock, process, fault), the fault made for
//! real (a signal, or `PIXELSTAGE_FAULT` inside the process, or another process
//! flooding a channel), and what became of the run: recovered by the restart policy
//! or stopped with its cause named, the largest position error, telemetry rows
//! lost, and whatever was left behind. The bench `faults` prints the whole table;
//! tests/tests/faults.rs runs a few cells.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::msg::{Setpoint, StageTruth, Stamp, Telemetry};

/// The processes of the matrix (the launch file's names; `orchestrator` is the
/// `pixelstage run` process itself).
pub const PROCESSES: [&str; 6] = [
    "motion",
    "supervisor",
    "camera",
    "locator",
    "sink",
    "orchestrator",
];

/// A fault done to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fault {
    /// SIGKILL.
    Kill,
    /// SIGSTOP, then SIGCONT after `stop_ms`.
    Stop,
    /// It stops returning from its tick (`PIXELSTAGE_FAULT=hang@TICK`).
    Hang,
    /// Another process floods the channel it receives at 100 times its rate.
    Flood,
    /// It exits with status 0 long before the run ends.
    ExitEarly,
    /// SIGKILL, and its replacement dies at once (exit 1 at its first tick).
    DiesAgain,
}

impl Fault {
    /// Every fault.
    pub const ALL: [Fault; 6] = [
        Fault::Kill,
        Fault::Stop,
        Fault::Hang,
        Fault::Flood,
        Fault::ExitEarly,
        Fault::DiesAgain,
    ];

    /// Whether the fault applies to `process` (the orchestrator is only signalled;
    /// the sink, which only times frames, is not flooded).
    pub fn applies(self, process: &str) -> bool {
        match self {
            Fault::Kill | Fault::Stop => true,
            Fault::Flood => matches!(process, "motion" | "supervisor" | "camera" | "locator"),
            _ => process != "orchestrator",
        }
    }
}

/// One cell of the matrix.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Cell {
    /// `lockstep` or `realtime`.
    pub clock: &'static str,
    /// The process.
    pub process: &'static str,
    /// The fault.
    pub fault: Fault,
    /// When: the tick for faults from inside, the wall-clock delay after start for
    /// signals and floods, ms.
    pub at: u64,
    /// SIGSTOP: how long the process stays stopped, ms.
    pub stop_ms: u64,
}

/// What became of a cell's run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CellResult {
    /// The cell.
    #[serde(flatten)]
    pub cell: Cell,
    /// `recovered` (the run completed), `stopped` (it failed with its cause named),
    /// `killed` (the orchestrator was killed; its children stopped), or `bad`
    /// (anything else: no summary, no cause, a hang).
    pub outcome: String,
    /// The cause the run named when it stopped (first line), or the restarts.
    pub detail: String,
    /// Restarts of the run.
    pub restarts: usize,
    /// Detection to the replacement started, ms (the last restart), if any.
    pub recover_ms: Option<f64>,
    /// The largest radial error |command - true| of the run, um (a stage that
    /// holds while the path runs on counts here).
    pub max_error_um: f64,
    /// How far the stage went outside the box of every position it was commanded
    /// to in the run, um: the safe envelope is 0.
    pub excursion_um: f64,
    /// Ticks the servo loop ran that are missing from the trace.
    pub ticks_lost: u64,
    /// Messages dropped by the receivers' checks.
    pub bad_messages: u64,
    /// Processes and iceoryx2 files of the run left after it ended.
    pub leftovers: usize,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
}

/// Pids of the live processes of run `run_id` with their worker names (read from
/// /proc: the orchestrator sets `PIXELSTAGE_RUN_ID` and `PIXELSTAGE_WORKER`).
pub fn processes_of_run(run_id: &str) -> Vec<(u32, String)> {
    let run = format!("PIXELSTAGE_RUN_ID={run_id}");
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(env) = std::fs::read(e.path().join("environ")) else {
            continue;
        };
        let vars: Vec<&[u8]> = env.split(|&b| b == 0).collect();
        if vars.contains(&run.as_bytes()) {
            let worker = vars
                .iter()
                .find_map(|kv| kv.strip_prefix(b"PIXELSTAGE_WORKER="))
                .map(|w| String::from_utf8_lossy(w).into_owned())
                .unwrap_or_default();
            out.push((pid, worker));
        }
    }
    out
}

/// The pid of run `run_id`'s process `worker`, if it is running.
pub fn worker_pid(run_id: &str, worker: &str) -> Option<u32> {
    processes_of_run(run_id)
        .into_iter()
        .find_map(|(p, w)| (w == worker).then_some(p))
}

/// The launch file of the matrix: the default one with a sink, every process
/// restarted on failure, and `env` (a TOML inline table's body) for `process`.
fn launch_text(process: &str, env: &str) -> String {
    let mut t = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT.to_string();
    // A lockstep hang is found by the acknowledgement timeout: 3 s, not 10.
    t = t.replacen("ack_timeout_ms = 10000", "ack_timeout_ms = 3000", 1);
    t.push_str("\n[[process]]\nname = \"sink\"\nrole = \"sink\"\n");
    for p in &PROCESSES[..5] {
        let entry = format!("name = \"{p}\"\nrole = \"{p}\"");
        let mut extra = "\nrestart = \"on-failure\"".to_string();
        if *p == process && !env.is_empty() {
            extra.push_str(&format!("\nenv = {{ {env} }}"));
        }
        t = t.replacen(&entry, &format!("{entry}{extra}"), 1);
    }
    t
}

/// Publish stale copies of what `process` receives, 100 times its rate, for `secs`
/// from a process of our own in run `run_id`'s domain; returns how many were sent.
fn flood(run_id: &str, process: &str, secs: f64) -> Result<u64> {
    use pixelstage_interfaces::ipc;
    let node = ipc::node(run_id, "flood")?;
    let stamp = Stamp::default();
    let t0 = Instant::now();
    let mut sent = 0u64;
    // Rates: setpoints every 10 ms display update, telemetry and stage truth every
    // 1 ms tick.
    macro_rules! run_flood {
        ($t:ty, $msg:expr, $period:expr) => {{
            let p = ipc::publisher::<$t>(&node, run_id)?;
            let every = Duration::from_secs_f64($period / 100.0);
            while t0.elapsed().as_secs_f64() < secs {
                ipc::send(&p, $msg)?;
                sent += 1;
                std::thread::sleep(every);
            }
        }};
    }
    match process {
        "motion" => run_flood!(
            Setpoint,
            Setpoint {
                stamp,
                end_ns: 10_000_000,
                ..Setpoint::default()
            },
            0.01
        ),
        "supervisor" => run_flood!(
            Telemetry,
            Telemetry {
                stamp,
                ..Telemetry::default()
            },
            0.001
        ),
        "camera" => run_flood!(
            StageTruth,
            StageTruth {
                stamp,
                ..StageTruth::default()
            },
            0.001
        ),
        "locator" => {
            // Stale frames (sequence 0, time 0), 100 times the camera's 50 frames/s.
            let (w, h) = (640usize, 480usize);
            let p = ipc::frames(&node, run_id)?
                .publisher_builder()
                .initial_max_slice_len(w * h)
                .create()
                .map_err(|e| anyhow::anyhow!("flood frame publisher: {e:?}"))?;
            let every = Duration::from_secs_f64(0.02 / 100.0);
            while t0.elapsed().as_secs_f64() < secs {
                let s = p
                    .loan_slice_uninit(w * h)
                    .map_err(|e| anyhow::anyhow!("loan frame: {e:?}"))?;
                let mut s = s.write_from_fn(|_| 0u8);
                *s.user_header_mut() = pixelstage_interfaces::msg::FrameHeader {
                    stamp,
                    width: w as u32,
                    height: h as u32,
                    stride: w as u32,
                    format: pixelstage_interfaces::msg::pixel_format::MONO8,
                    ..Default::default()
                };
                s.send().map_err(|e| anyhow::anyhow!("send frame: {e:?}"))?;
                sent += 1;
                std::thread::sleep(every);
            }
        }
        p => bail!("no flood for {p}"),
    }
    // The run may have ended during the flood: then this node was the last of its
    // domain, and what the run could not remove is this node's to remove.
    drop(node);
    let _ = ipc::remove_domain_if_empty(run_id);
    Ok(sent)
}

fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill has no memory preconditions; the pid is one of the run's.
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

/// Run one cell with the pixelstage executable `exe`, output in `dir`.
pub fn run_cell(exe: &Path, cell: &Cell, dir: &Path, tag: &str) -> Result<CellResult> {
    let run_id: String = format!("f{tag}{:x}", std::process::id())
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .take(16)
        .collect();
    let env = match cell.fault {
        Fault::Hang => format!("PIXELSTAGE_FAULT = \"hang@{}\"", cell.at),
        Fault::ExitEarly => format!("PIXELSTAGE_FAULT = \"exit0@{}\"", cell.at),
        Fault::DiesAgain => "PIXELSTAGE_FAULT = \"exit1@0/gen1\"".to_string(),
        _ => String::new(),
    };
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let launch = dir.join("launch.toml");
    std::fs::write(&launch, launch_text(cell.process, &env))?;
    let out = dir.join("out");
    let duration = if cell.clock == "lockstep" { "8" } else { "4" };
    let wall0 = Instant::now();
    let mut child = Command::new(exe)
        .args([
            "run",
            "--quiet",
            "--clock",
            cell.clock,
            "--duration",
            duration,
        ])
        .args(["--run-id", &run_id, "--launch"])
        .arg(&launch)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("start pixelstage")?;
    let up = Instant::now();
    while worker_pid(&run_id, "locator").is_none() && up.elapsed() < Duration::from_secs(15) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let external = matches!(
        cell.fault,
        Fault::Kill | Fault::Stop | Fault::Flood | Fault::DiesAgain
    );
    if external {
        std::thread::sleep(Duration::from_millis(cell.at));
        let pid = if cell.process == "orchestrator" {
            Some(child.id())
        } else {
            worker_pid(&run_id, cell.process)
        };
        match (cell.fault, pid) {
            (Fault::Kill | Fault::DiesAgain, Some(p)) => signal(p, libc::SIGKILL),
            (Fault::Stop, Some(p)) => {
                signal(p, libc::SIGSTOP);
                std::thread::sleep(Duration::from_millis(cell.stop_ms));
                signal(p, libc::SIGCONT);
            }
            (Fault::Flood, Some(_)) => {
                flood(&run_id, cell.process, 1.0)?;
            }
            _ => {}
        }
    }
    // The run ends by itself (or stops); at most a minute.
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break Some(st);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read as _;
        let _ = e.read_to_string(&mut stderr);
    }
    let wall_s = wall0.elapsed().as_secs_f64();
    // Leftovers: processes and files of the run, once they had 5 s to go.
    let gone = Instant::now();
    let prefix = crate::domain_prefix(&run_id);
    let left = || {
        processes_of_run(&run_id).len()
            + crate::status::domain_files()
                .iter()
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
                })
                .count()
    };
    while left() > 0 && gone.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let leftovers = left();
    let s: Option<serde_json::Value> = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let (max_error_um, excursion_um) = errors(&out.join("trace.csv"));
    let (outcome, detail) = match (&s, status) {
        (None, _) => ("bad".to_string(), "no readable summary.json".to_string()),
        (_, None) => (
            "bad".to_string(),
            "the run did not end within a minute".to_string(),
        ),
        (Some(s), Some(_)) if cell.process == "orchestrator" && cell.fault == Fault::Kill => (
            if s["partial"] == true {
                "killed"
            } else {
                "bad"
            }
            .to_string(),
            "the children stopped; summary.json is the partial one".to_string(),
        ),
        (Some(s), Some(st)) => match s["status"].as_str() {
            Some("completed") if st.success() => (
                "recovered".to_string(),
                s["restarts"]
                    .as_array()
                    .map(|r| {
                        r.iter()
                            .map(|e| format!("{} {}", e["process"], e["exit"]))
                            .collect::<Vec<_>>()
                            .join("; ")
                    })
                    .unwrap_or_default(),
            ),
            Some("failed") if !st.success() => {
                let cause = s["cause"].as_str().unwrap_or("");
                let first = cause.lines().next().unwrap_or("").to_string();
                let why = cause
                    .lines()
                    .find(|l| l.contains("not restarted") || l.contains("did not"))
                    .unwrap_or("")
                    .trim();
                (
                    if cause.is_empty() { "bad" } else { "stopped" }.to_string(),
                    format!("{first} {why}").trim().to_string(),
                )
            }
            other => (
                "bad".to_string(),
                format!("status {other:?}, exit {st}: {stderr}"),
            ),
        },
    };
    let restarts = s
        .as_ref()
        .and_then(|s| s["restarts"].as_array().map(Vec::len))
        .unwrap_or(0);
    let recover_ms = s.as_ref().and_then(|s| {
        let r = s["restarts"].as_array()?.last()?;
        let (d, n) = (
            r["detected_mono_ns"].as_u64()?,
            r["restarted_mono_ns"].as_u64()?,
        );
        Some(n.saturating_sub(d) as f64 * 1e-6)
    });
    let num = |k: &str| s.as_ref().and_then(|s| s[k].as_u64()).unwrap_or(0);
    let bad_messages = s
        .as_ref()
        .and_then(|s| {
            s["bad_messages"]
                .as_object()
                .map(|o| o.values().filter_map(|v| v.as_u64()).sum())
        })
        .unwrap_or(0);
    Ok(CellResult {
        cell: cell.clone(),
        outcome,
        detail,
        restarts,
        recover_ms,
        max_error_um,
        excursion_um,
        ticks_lost: num("telemetry_dropped"),
        bad_messages,
        leftovers,
        wall_s,
    })
}

/// The largest radial error |command - true| in a trace, and how far the true
/// position went outside the box of the commanded ones, um (0 without a trace).
fn errors(trace: &Path) -> (f64, f64) {
    let Ok(text) = std::fs::read_to_string(trace) else {
        return (0.0, 0.0);
    };
    let rows: Vec<[f64; 4]> = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .take(5)
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            (v.len() == 5 && v[1..].iter().all(|x| x.is_finite())).then(|| [v[1], v[2], v[3], v[4]])
        })
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for r in &rows {
        for i in 0..2 {
            lo[i] = lo[i].min(r[i]);
            hi[i] = hi[i].max(r[i]);
        }
    }
    let mut err: f64 = 0.0;
    let mut out: f64 = 0.0;
    for r in &rows {
        err = err.max((r[0] - r[2]).hypot(r[1] - r[3]));
        let d = |i: usize| (lo[i] - r[2 + i]).max(r[2 + i] - hi[i]).max(0.0);
        out = out.max(d(0).hypot(d(1)));
    }
    (err, out)
}

/// The folder of a cell's run under `root`.
pub fn cell_dir(root: &Path, cell: &Cell, rep: usize) -> PathBuf {
    root.join(format!(
        "{}-{}-{:?}-{rep}",
        cell.clock, cell.process, cell.fault
    ))
}
