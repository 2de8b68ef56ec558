//! `pixelstage status`: the runs going on this machine, read from their iceoryx2
//! domains from any terminal: each run's processes (its nodes, alive or dead, with
//! their pids; from each process's heartbeats its generation, restarts, tick rate
//! and the latency of what it received) and the servo loop's latest telemetry
//! (rate, counters, watchdog, tick lateness).

use std::time::{Duration, Instant};

use anyhow::{bail, Context as _, Result};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use pixelstage_interfaces::ipc;
use pixelstage_interfaces::msg::{from_field, series, Heartbeat, Telemetry};

/// Every file under /dev/shm and /tmp/iceoryx2 (where iceoryx2 keeps its domains).
pub fn domain_files() -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![
        std::path::PathBuf::from("/dev/shm"),
        std::path::PathBuf::from("/tmp/iceoryx2"),
    ];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                found.push(p);
            }
        }
    }
    found
}

/// Run ids with a live process, found by their iceoryx2 domains' files in /dev/shm
/// or /tmp/iceoryx2 (prefix `pxs_<id>_`). What is left of a domain with no live
/// node (a run whose last process died) is removed on the way.
pub fn runs() -> Vec<String> {
    domains()
        .into_iter()
        .filter(|id| {
            let alive = alive_nodes(id) > 0;
            if !alive {
                let _ = ipc::remove_domain_if_empty(id);
            }
            alive
        })
        .collect()
}

/// Whether run `id` still goes: a node of it that is alive and is not only
/// watching it (`top`, `status`, `echo` / `hz`, `swap`, or an unnamed one such as
/// a Python script's). An observer alone keeps a run's domain listed, not going.
pub fn going(id: &str) -> bool {
    processes(id).is_ok_and(|ps| {
        ps.iter()
            .any(|p| p.state == "alive" && !is_observer(&p.name))
    })
}

/// The node names of the tools that attach to a run to watch it.
pub fn is_observer(name: &str) -> bool {
    name.is_empty() || matches!(name, "top" | "status" | "swap-cli") || name.starts_with("echo-")
}

/// Live nodes in run `id`'s domain.
fn alive_nodes(id: &str) -> usize {
    let Ok(cfg) = ipc::run_config(id) else {
        return 0;
    };
    let mut n = 0;
    let _ = Node::<ipc::Svc>::list(&cfg, |state| {
        if matches!(state, NodeState::Alive(_)) {
            n += 1;
        }
        CallbackProgression::Continue
    });
    n
}

/// Run ids with files in /dev/shm or /tmp/iceoryx2.
fn domains() -> Vec<String> {
    let mut ids = std::collections::BTreeSet::new();
    for p in domain_files() {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(id) = name.strip_prefix("pxs_").and_then(|r| r.split('_').next()) {
            if !id.is_empty() && id.chars().all(|c| c.is_ascii_alphanumeric()) {
                ids.insert(id.to_string());
            }
        }
    }
    ids.into_iter().collect()
}

/// One process of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ProcessStatus {
    /// Its node name (the launch file's process name, or "orchestrator").
    pub name: String,
    /// alive | dead | inaccessible | remote (on another host: seen by its heartbeats)
    pub state: &'static str,
    /// Its pid.
    pub pid: i64,
    /// From its newest heartbeat while watching (none for the orchestrator, or a
    /// process that sent none).
    pub heartbeat: Option<BeatStatus>,
}

/// What a process's newest heartbeat said.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BeatStatus {
    /// Its generation (raised by each restart and swap).
    pub generation: u32,
    /// Times its restart policy restarted it.
    pub restarts: u32,
    /// Ticks handled per second.
    pub rate_hz: f64,
    /// Ticks handled since start.
    pub ticks: u64,
    /// How long ago the heartbeat was sent, ms.
    pub age_ms: f64,
    /// Latency of what it received over the heartbeat's interval, per series.
    pub latency: std::collections::BTreeMap<String, LatencyStatus>,
}

/// The latency of one series over a heartbeat's interval.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct LatencyStatus {
    /// Samples in the interval.
    pub samples: u64,
    /// Median, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

/// What `status` found of one run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunStatus {
    /// The run id.
    pub run_id: String,
    /// Its processes.
    pub processes: Vec<ProcessStatus>,
    /// Telemetry samples received per second while watching (servo ticks).
    pub telemetry_hz: f64,
    /// The newest telemetry: tick, measurements, rejected, missed ticks, watchdog
    /// state, models adopted, tick lateness (ns).
    pub latest: Option<serde_json::Value>,
}

/// The nodes of run `run_id`'s domain, alive or dead, with their pids (no heartbeats).
pub fn processes(run_id: &str) -> Result<Vec<ProcessStatus>> {
    let cfg = ipc::run_config(run_id)?;
    let mut processes = Vec::new();
    Node::<ipc::Svc>::list(&cfg, |state| {
        let (s, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => ("inaccessible", None),
        };
        if let Some(d) = details {
            processes.push(ProcessStatus {
                name: d.name().to_string(),
                state: s,
                pid: d.process_id().value() as i64,
                heartbeat: None,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("list the nodes of run {run_id}: {e:?}"))?;
    Ok(processes)
}

/// What heartbeat `h` says, `mono` being CLOCK_MONOTONIC now, ns.
pub fn beat_status(h: &Heartbeat, mono: u64) -> BeatStatus {
    BeatStatus {
        generation: h.stamp.generation,
        restarts: h.restarts,
        rate_hz: h.rate_hz,
        ticks: h.ticks,
        age_ms: mono.saturating_sub(h.stamp.pub_ns) as f64 * 1e-6,
        latency: h
            .latency
            .iter()
            .enumerate()
            .filter(|(_, l)| l.count > 0)
            .map(|(i, l)| {
                (
                    series::NAMES[i].to_string(),
                    LatencyStatus {
                        samples: l.count,
                        p50_us: l.p50_ns as f64 * 1e-3,
                        p99_us: l.p99_ns as f64 * 1e-3,
                        max_us: l.max_ns as f64 * 1e-3,
                    },
                )
            })
            .collect(),
    }
}

/// Read run `run_id` for `watch`.
pub fn read(run_id: &str, watch: Duration) -> Result<RunStatus> {
    let mut processes = processes(run_id)?;
    processes.retain(|p| p.name != "status");
    if processes.iter().all(|p| p.state != "alive") {
        return Ok(RunStatus {
            run_id: run_id.to_string(),
            processes,
            telemetry_hz: 0.0,
            latest: None,
        });
    }
    let node = ipc::node(run_id, "status")?;
    let sub = ipc::attach::<Telemetry>(&node, run_id)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscribe to the telemetry: {e:?}"))?;
    let beats = ipc::attach::<Heartbeat>(&node, run_id)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscribe to the heartbeats: {e:?}"))?;
    let mut newest: std::collections::BTreeMap<String, Heartbeat> = Default::default();
    let t0 = Instant::now();
    let (mut n, mut last) = (0u64, None);
    while t0.elapsed() < watch {
        while let Some(s) = sub
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            n += 1;
            last = Some(*s);
        }
        while let Some(h) = beats
            .receive()
            .map_err(|e| anyhow::anyhow!("receive heartbeat: {e:?}"))?
        {
            let key = format!("{}-{}", from_field(&h.name), h.stamp.generation);
            newest.insert(key, *h);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mono = pixelstage_interfaces::time::monotonic_ns();
    let beat = |h: &Heartbeat| beat_status(h, mono);
    for p in processes.iter_mut() {
        if let Some(h) = newest.remove(&p.name) {
            p.heartbeat = Some(beat(&h));
        }
    }
    // A run over hosts: the other hosts' processes are known here by the heartbeats
    // their bridges forward.
    for (name, h) in &newest {
        processes.push(ProcessStatus {
            name: name.clone(),
            state: "remote",
            pid: h.pid as i64,
            heartbeat: Some(beat(h)),
        });
    }
    let latest = last.map(|t: Telemetry| {
        serde_json::json!({
            "tick": t.stamp.seq, "t_s": t.stamp.t_ns as f64 * 1e-9,
            "measurements": t.measurements, "rejected": t.rejected,
            "missed_ticks": t.missed_ticks, "watchdog": t.watchdog,
            "models_adopted": t.models_adopted, "tick_late_ns": t.tick_late_ns,
            "generation": t.stamp.generation,
        })
    });
    Ok(RunStatus {
        run_id: run_id.to_string(),
        processes,
        telemetry_hz: n as f64 / t0.elapsed().as_secs_f64(),
        latest,
    })
}

/// `pixelstage status [--run-id ID] [--json]`. With `--run-id`, that run (an error
/// if it is not going; `--json`: one object); without, every run going (`--json`:
/// an array of them, `[]` when there is none).
pub fn status(run_id: Option<&str>, json: bool) -> Result<()> {
    let ids = match run_id {
        Some(id) => {
            if !runs().iter().any(|r| r == id) {
                bail!("no pixelstage run {id:?} is going on this machine");
            }
            vec![id.to_string()]
        }
        None => runs(),
    };
    ipc::quiet_logs();
    if json {
        let all = ids
            .iter()
            .map(|id| read(id, Duration::from_millis(300)))
            .collect::<Result<Vec<_>>>()?;
        let text = match (run_id, all.as_slice()) {
            (Some(_), [one]) => serde_json::to_string(one)?,
            _ => serde_json::to_string(&all)?,
        };
        println!("{text}");
        return Ok(());
    }
    if ids.is_empty() {
        println!("no pixelstage run is going on this machine");
        return Ok(());
    }
    for id in ids {
        let s = read(&id, Duration::from_millis(300))?;
        println!("run {}", s.run_id);
        for p in &s.processes {
            let Some(h) = &p.heartbeat else {
                println!("  {:<14} {:<6} pid {}", p.name, p.state, p.pid);
                continue;
            };
            let lat: Vec<String> = h
                .latency
                .iter()
                .map(|(k, v)| format!("{k} {:.0}/{:.0} us", v.p50_us, v.p99_us))
                .collect();
            println!(
                "  {:<14} {:<6} pid {:<7} generation {} restarts {} {:>6.0} ticks/s, heartbeat {:.0} ms ago{}",
                p.name,
                p.state,
                p.pid,
                h.generation,
                h.restarts,
                h.rate_hz,
                h.age_ms,
                if lat.is_empty() {
                    String::new()
                } else {
                    format!("; latency p50/p99: {}", lat.join(", "))
                }
            );
        }
        match &s.latest {
            Some(t) => println!(
                "  servo loop: {:.0} ticks/s, tick {}, measurements {} (rejected {}), missed ticks {}, watchdog {}, models adopted {}, last tick {:.1} us late",
                s.telemetry_hz,
                t["tick"],
                t["measurements"],
                t["rejected"],
                t["missed_ticks"],
                ["ok", "predicting", "holding"]
                    .get(t["watchdog"].as_u64().unwrap_or(0) as usize)
                    .unwrap_or(&"?"),
                t["models_adopted"],
                t["tick_late_ns"].as_f64().unwrap_or(0.0) * 1e-3
            ),
            None => println!("  no telemetry (the run is ending, or not started yet)"),
        }
    }
    Ok(())
}

/// What a swap replaces a process by.
#[derive(Debug, Clone)]
pub enum SwapTarget {
    /// A `[[standby]]` entry of the launch file.
    Entry(String),
    /// A program and its arguments (or "builtin").
    Program {
        /// Path, or "builtin".
        binary: String,
        /// Arguments.
        args: Vec<String>,
    },
}

/// The run to act on: `run_id`, or the only one going.
fn the_run(run_id: Option<&str>) -> Result<String> {
    let all = runs();
    match run_id {
        Some(id) if all.iter().any(|r| r == id) => Ok(id.to_string()),
        Some(id) => bail!("no pixelstage run {id:?} is going on this machine"),
        None => match all.as_slice() {
            [one] => Ok(one.clone()),
            [] => bail!("no pixelstage run is going on this machine"),
            many => bail!(
                "{} runs are going ({many:?}): name one with --run-id",
                many.len()
            ),
        },
    }
}

/// `pixelstage swap ROLE --with ENTRY [--run-id ID]`: ask the run's orchestrator to
/// replace the running process of ROLE by the standby entry ENTRY; prints the
/// outcome. Ok(true) if swapped.
pub fn swap(role: &str, target: &SwapTarget, run_id: Option<&str>) -> Result<bool> {
    use pixelstage_interfaces::msg::{from_field, to_field, SwapRequest};
    let (entry, binary, args) = match target {
        SwapTarget::Entry(e) => (e.clone(), String::new(), String::new()),
        SwapTarget::Program { binary, args } => {
            let b = if binary == pixelstage_interfaces::launch::BUILTIN {
                binary.clone()
            } else {
                let p = std::fs::canonicalize(binary)
                    .with_context(|| format!("--binary {binary}: no such file"))?;
                crate::procs::check_executable(&p).with_context(|| format!("--binary {binary}"))?;
                p.display().to_string()
            };
            let sep = SwapRequest::ARG_SEPARATOR.to_string();
            let a = args.join(&sep);
            if b.len() >= 256 || a.len() >= 512 || args.iter().any(|x| x.contains(&sep)) {
                bail!("--binary / --args: the path must be under 256 bytes and the arguments under 512 in all");
            }
            (String::new(), b, a)
        }
    };
    let run = the_run(run_id)?;
    ipc::quiet_logs();
    let node = ipc::node(&run, "swap-cli")?;
    let pixelstage_interfaces::protocol::supervision::Client { requests, replies } =
        pixelstage_interfaces::protocol::supervision::Client::attach(&node, &run)
            .map_err(|e| anyhow::anyhow!("run {run} takes no swap requests: {e}"))?;
    let id =
        (std::process::id() as u64) << 20 | (pixelstage_interfaces::time::monotonic_ns() & 0xFFFFF);
    let request = SwapRequest {
        id,
        role: to_field(role),
        entry: to_field(&entry),
        binary: to_field(&binary),
        args: to_field(&args),
    };
    let t0 = Instant::now();
    let mut sent = None::<Instant>;
    while t0.elapsed() < Duration::from_secs(20) {
        // (Re)send until answered: a request sent before the orchestrator's
        // subscriber has connected to this new publisher would be lost. The
        // orchestrator handles each id once.
        if sent.is_none_or(|t| t.elapsed() > Duration::from_millis(300)) {
            ipc::send(&requests, request)?;
            sent = Some(Instant::now());
        }
        while let Some(r) = replies
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            if r.id == id {
                let msg = from_field(&r.message);
                if r.ok == 1 {
                    println!("{msg}");
                } else {
                    eprintln!("error: {msg}");
                }
                return Ok(r.ok == 1);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    bail!("run {run}'s orchestrator did not answer within 20 s")
}
