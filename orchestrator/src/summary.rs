//! The report of a run: `summary.json` and the lines printed at its end.

use std::path::Path;

use pixelstage_interfaces::launch::{ClockMode, Launch, Role};
use serde::Serialize;

use anyhow::Result;

use crate::record::{self, Recorder, Tracking};
use crate::{latency, procs, report};

/// What a run left behind when it ended, for its report.
pub(crate) struct RunEnd<'a> {
    pub(crate) launch: &'a Launch,
    pub(crate) run_id: &'a str,
    pub(crate) launch_name: String,
    pub(crate) out: &'a Path,
    pub(crate) rec: &'a Recorder,
    pub(crate) procs: &'a [procs::Running],
    pub(crate) wall_s: f64,
    /// completed | interrupted | failed.
    pub(crate) status: &'static str,
    /// Why a failed run stopped.
    pub(crate) cause: Option<String>,
    pub(crate) record: Option<RecordInfo>,
    /// A run over hosts: each host's agent and clock.
    pub(crate) hosts: Vec<HostInfo>,
}

/// One host of a run over hosts, as the summary reports it.
#[derive(Debug, Clone, Serialize)]
pub struct HostInfo {
    /// Its name.
    pub name: String,
    /// Its agent's pid there.
    pub agent_pid: u32,
    /// Its CLOCK_MONOTONIC minus the orchestrator's, ns (0: the same boot).
    pub clock_offset_ns: i64,
    /// The round trip the offset was estimated from, ns (0: the same boot, exact).
    pub clock_round_trip_ns: u64,
    /// Its link went during the run.
    pub link_lost: bool,
}

/// The report of a run that ended: path.png, error.png and latency.png when there
/// is something to plot, summary.json, and the summary printed.
pub(crate) fn report(e: &RunEnd) -> Result<Summary> {
    let (rec, out, launch) = (e.rec, e.out, e.launch);
    let mut outputs = vec!["trace.csv".to_string(), "summary.json".to_string()];
    if e.record.is_some() {
        outputs.push("record/".to_string());
    }
    if !rec.rows.is_empty() {
        report::plot_path(&rec.rows, &out.join("path.png"))?;
        report::plot_error(&rec.rows, &out.join("error.png"))?;
        outputs.extend(["path.png".to_string(), "error.png".to_string()]);
    }
    let hists = latency::collect(&out.join("logs"))?;
    if !hists.is_empty() {
        latency::plot(
            &out.join("latency.png"),
            "latency per channel and chain",
            &hists,
        )?;
        outputs.push("latency.png".to_string());
    }
    if !rec.rows.is_empty() {
        outputs.extend(["contour.png".to_string(), "histogram.png".to_string()]);
    }
    if out.join(crate::snapshot::DIR).join("frames.json").exists() {
        outputs.push(format!("{}/", crate::snapshot::DIR));
    }
    outputs.push("report.html".to_string());
    let simulated_s = rec.ticks as f64 * launch.tick_ns() as f64 * 1e-9;
    let cpu = cpu_times(&out.join("logs"));
    let summary = Summary {
        run_id: e.run_id.to_string(),
        launch: e.launch_name.clone(),
        status: e.status,
        cause: e.cause.clone(),
        clock: launch.run.clock,
        tick_us: launch.run.tick_us,
        duration_s: launch.run.duration_s,
        ticks_run: rec.ticks,
        simulated_s,
        wall_s: e.wall_s,
        sim_s_per_wall_s: simulated_s / e.wall_s,
        path: format!("{:?}", launch.path.kind).to_lowercase(),
        tau_ms: launch.vision.tau_ms,
        processes: e
            .procs
            .iter()
            .map(|p| ProcessInfo {
                name: p.plan.entry.name.clone(),
                role: p.plan.entry.role,
                pid: p.child.id(),
                program: p.plan.program.display().to_string(),
                exit: p.exited.map_or("running".to_string(), |s| s.to_string()),
                cpu_s: cpu.get(&p.plan.entry.name).copied(),
            })
            .collect(),
        orchestrator_cpu_s: pixelstage_node::cpu_times().map(|(u, s)| u + s),
        measurements_received: rec.measurements,
        measurements_rejected: rec.rejected,
        setpoints_dropped: rec.bad_setpoints,
        telemetry_dropped: rec.telemetry_dropped,
        bad_messages: {
            let mut b = bad_messages(&out.join("logs"));
            if rec.bad_telemetry > 0 {
                b.insert(
                    "orchestrator motion/telemetry".to_string(),
                    rec.bad_telemetry,
                );
            }
            b
        },
        missed_ticks: rec.missed_ticks,
        tick_jitter: record::Percentiles::of(&rec.tick_late),
        models_adopted: rec.models_adopted,
        restarts: rec.restarts.clone(),
        swaps: rec
            .swaps
            .iter()
            .map(|sw| record::SwapSummary::of(sw, rec, launch.tick_ns()))
            .collect(),
        tracking_error_um: rec.tracking,
        tracking_error_vs_path_um: error_vs_path(launch, &rec.rows),
        final_error_um: rec.rows.last().map_or([f64::NAN; 2], |r| {
            [r.cmd[0] - r.truth[0], r.cmd[1] - r.truth[1]]
        }),
        latency: hists
            .iter()
            .map(|(k, h)| (k.clone(), latency::Quantiles::of(h)))
            .collect(),
        record: e.record.clone(),
        hosts: e.hosts.clone(),
        outputs,
    };
    record::write_atomic(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    // The report of everything above; a run's figures stand without it.
    if let Err(e) = crate::report_html::write(out, Some(&rec.rows)) {
        eprintln!("warning: report.html: {e:#}");
    }
    print_summary(&summary, out);
    Ok(summary)
}

/// One process of the run, as the summary lists it.
#[derive(Serialize)]
pub(crate) struct ProcessInfo {
    pub(crate) name: String,
    pub(crate) role: Role,
    pub(crate) pid: u32,
    pub(crate) program: String,
    pub(crate) exit: String,
    /// CPU time it used (user + system, over its generations), s; none if it left
    /// no record (killed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) cpu_s: Option<f64>,
}

/// `summary.json`: what a run did, for people and for tools.
#[derive(Serialize)]
pub(crate) struct Summary {
    pub(crate) run_id: String,
    pub(crate) launch: String,
    pub(crate) status: &'static str,
    /// Why a failed run stopped (a child's exit, a protocol error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) cause: Option<String>,
    pub(crate) clock: ClockMode,
    pub(crate) tick_us: u64,
    pub(crate) duration_s: f64,
    pub(crate) ticks_run: u64,
    pub(crate) simulated_s: f64,
    pub(crate) wall_s: f64,
    pub(crate) sim_s_per_wall_s: f64,
    pub(crate) path: String,
    pub(crate) tau_ms: f64,
    pub(crate) processes: Vec<ProcessInfo>,
    /// CPU time of the orchestrator itself (the clock, the recorder), s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) orchestrator_cpu_s: Option<f64>,
    pub(crate) measurements_received: u64,
    pub(crate) measurements_rejected: u64,
    /// Setpoints the servo loop dropped (older than the one it held, not finite).
    pub(crate) setpoints_dropped: u64,
    /// Ticks the servo loop ran that are missing from trace.csv (the recorder's
    /// queue overflowed); 0 in a healthy run.
    pub(crate) telemetry_dropped: u64,
    /// Messages each process dropped, per channel ("motion supervisor/setpoint":
    /// count): they failed their checks or went back in sequence or time.
    pub(crate) bad_messages: std::collections::BTreeMap<String, u64>,
    pub(crate) missed_ticks: u64,
    /// Realtime mode: how late the servo loop woke for its ticks.
    pub(crate) tick_jitter: record::Percentiles,
    /// Identified plant models the servo loop adopted (controller = "msp").
    pub(crate) models_adopted: u64,
    /// Processes that exited and were restarted by their policy.
    pub(crate) restarts: Vec<record::RestartEvent>,
    /// Processes replaced by `pixelstage swap`, with the longest gap between the
    /// servo loop's measurements around each (from the request to 1 s after).
    pub(crate) swaps: Vec<record::SwapSummary>,
    pub(crate) tracking_error_um: Tracking,
    /// With a planner other than plain display the commands are the planner's, so
    /// this is the radial error against the desired path itself (true position).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) tracking_error_vs_path_um: Option<record::ErrStats>,
    pub(crate) final_error_um: [f64; 2],
    /// Realtime runs: latency per series and receiving process ("frames@locator":
    /// publish to receive of the frame channel at the locator; "exposure-to-drive":
    /// frame exposure to the drive command computed from it applied).
    pub(crate) latency: std::collections::BTreeMap<String, latency::Quantiles>,
    /// `--record`: what the record holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) record: Option<RecordInfo>,
    /// A run over hosts: its hosts, their clocks and links.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub(crate) hosts: Vec<HostInfo>,
    pub(crate) outputs: Vec<String>,
}

/// What a run's record holds (`--record`).
#[derive(Serialize, Clone)]
pub(crate) struct RecordInfo {
    /// Entries written (messages and per-tick channel masks).
    pub(crate) entries: u64,
    /// Size of messages.bin, bytes.
    pub(crate) bytes: u64,
    /// Messages missing (gaps in sequence numbers; 0 in lockstep).
    pub(crate) lost: u64,
    /// Frames included.
    pub(crate) frames: bool,
}

/// The radial error of the true position against the desired path, when a planner
/// other than plain display set the commands.
pub(crate) fn error_vs_path(launch: &Launch, rows: &[record::Row]) -> Option<record::ErrStats> {
    if launch.path.planner == pixelstage_interfaces::launch::PlannerKind::Plain {
        return None;
    }
    let path = pixelstage_supervisor::trajectory(launch).ok()?;
    let mut e = record::ErrStats::default();
    for r in rows {
        let d = path.sample(r.t_s).pos;
        e.add((d[0] - r.truth[0]).hypot(d[1] - r.truth[1]));
    }
    Some(e)
}

/// The `<prefix>-<process>-<generation>.json` files the processes leave in `logs`
/// at exit: each one's process name and its JSON (null if unreadable).
fn process_files(logs: &Path, prefix: &str) -> Vec<(String, serde_json::Value)> {
    let Ok(rd) = std::fs::read_dir(logs) else {
        return Vec::new();
    };
    rd.flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = name
                .strip_prefix(prefix)
                .and_then(|n| n.strip_prefix('-'))
                .and_then(|n| n.strip_suffix(".json"))?;
            let process = stem.rsplit_once('-').map_or(stem, |(p, _)| p).to_string();
            let j = std::fs::read(e.path())
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok())
                .unwrap_or_default();
            Some((process, j))
        })
        .collect()
}

/// The CPU time of each process (user + system, summed over its generations), s,
/// from the `cpu-<process>-<generation>.json` files.
pub(crate) fn cpu_times(logs: &Path) -> std::collections::BTreeMap<String, f64> {
    let mut out = std::collections::BTreeMap::new();
    for (process, j) in process_files(logs, "cpu") {
        if let (Some(u), Some(s)) = (j["user_s"].as_f64(), j["system_s"].as_f64()) {
            if u.is_finite() && s.is_finite() && u >= 0.0 && s >= 0.0 {
                *out.entry(process).or_insert(0.0) += u + s;
            }
        }
    }
    out
}

/// The messages each process dropped, from the `bad-<process>-<generation>.json`
/// files.
pub(crate) fn bad_messages(logs: &Path) -> std::collections::BTreeMap<String, u64> {
    let mut out = std::collections::BTreeMap::new();
    for (process, j) in process_files(logs, "bad") {
        let per: std::collections::BTreeMap<String, u64> =
            serde_json::from_value(j).unwrap_or_default();
        for (channel, n) in per {
            *out.entry(format!("{process} {channel}")).or_insert(0) += n;
        }
    }
    out
}

/// The summary as a few lines on stdout.
pub(crate) fn print_summary(s: &Summary, out: &Path) {
    let t = &s.tracking_error_um;
    println!(
        "pixelstage run {} {} ({:?} clock)",
        s.run_id, s.status, s.clock
    );
    println!(
        "  {} path, tau {} ms: {:.3} s simulated in {:.3} s wall ({:.1}x real time)",
        s.path, s.tau_ms, s.simulated_s, s.wall_s, s.sim_s_per_wall_s
    );
    println!(
        "  processes: {}",
        s.processes
            .iter()
            .map(|p| format!("{} (pid {})", p.name, p.pid))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if s.simulated_s > 0.0 && s.processes.iter().any(|p| p.cpu_s.is_some()) {
        let per = |c: f64| c / s.simulated_s;
        let mut parts: Vec<String> = s
            .processes
            .iter()
            .filter_map(|p| p.cpu_s.map(|c| format!("{} {:.3}", p.name, per(c))))
            .collect();
        if let Some(c) = s.orchestrator_cpu_s {
            parts.push(format!("orchestrator {:.3}", per(c)));
        }
        println!(
            "  CPU s per simulated s: {} (wall {:.3})",
            parts.join(", "),
            s.wall_s / s.simulated_s
        );
    }
    if !s.hosts.is_empty() {
        let hosts: Vec<String> = s
            .hosts
            .iter()
            .map(|h| {
                let clock = if h.clock_round_trip_ns == 0 {
                    "same clock".to_string()
                } else {
                    format!(
                        "clock {:+.1} us +- {:.1} us",
                        h.clock_offset_ns as f64 * 1e-3,
                        h.clock_round_trip_ns as f64 * 0.5e-3
                    )
                };
                let lost = if h.link_lost { ", link lost" } else { "" };
                format!("{} (agent pid {}, {clock}{lost})", h.name, h.agent_pid)
            })
            .collect();
        println!("  hosts: {}", hosts.join(", "));
    }
    println!(
        "  measurements: {} received, {} rejected; servo ticks missed: {}; telemetry rows lost: {}",
        s.measurements_received, s.measurements_rejected, s.missed_ticks, s.telemetry_dropped
    );
    if !s.bad_messages.is_empty() {
        println!(
            "  messages dropped: {}",
            s.bad_messages
                .iter()
                .map(|(k, n)| format!("{n} on {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    for w in &s.swaps {
        println!(
            "  swapped {} -> {} ({}): {:.1} ms; longest gap between measurements {:.1} ms, largest error {:.3} um",
            w.event.from, w.event.to, w.event.role, w.duration_ms, w.longest_measurement_gap_ms, w.max_error_um
        );
    }
    for r in &s.restarts {
        let ms = |a: u64, b: u64| a.saturating_sub(b) as f64 * 1e-6;
        println!(
            "  restarted {} (generation {}, exit {}): {:.1} ms from detection to restart{}",
            r.process,
            r.generation,
            r.exit,
            ms(r.restarted_mono_ns, r.detected_mono_ns),
            if r.first_measurement_mono_ns > 0 {
                format!(
                    ", first measurement {:.1} ms after detection",
                    ms(r.first_measurement_mono_ns, r.detected_mono_ns)
                )
            } else {
                String::new()
            }
        );
    }
    if s.models_adopted > 0 {
        println!(
            "  plant models identified online and adopted: {}",
            s.models_adopted
        );
    }
    if s.tick_jitter.n > 0 {
        let j = &s.tick_jitter;
        println!(
            "  servo tick wake-up lateness: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} ticks)",
            j.p50_us, j.p99_us, j.max_us, j.n
        );
    }
    for key in [
        "frames@locator",
        "measurement@motion",
        "exposure-to-drive@motion",
    ] {
        if let Some(q) = s.latency.get(key) {
            println!(
                "  latency {key}: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} messages)",
                q.p50_us, q.p99_us, q.max_us, q.n
            );
        }
    }
    println!(
        "  tracking error (commanded - true): RMS {:.3} um, max {:.3} um; last second RMS {:.3} um; final ({:.3}, {:.3}) um",
        t.radial.rms_um, t.radial.max_um, t.radial_last_second.rms_um, s.final_error_um[0], s.final_error_um[1]
    );
    if let Some(e) = &s.tracking_error_vs_path_um {
        println!(
            "  tracking error against the desired path (the commands are the planner's): RMS {:.3} um, max {:.3} um",
            e.rms_um, e.max_um
        );
    }
    println!("  outputs in {}: {}", out.display(), s.outputs.join(", "));
}
