//! `pixelstage bench latency`: the running system's latency per channel and end to
//! end, in realtime mode, under the conditions a user cares about (idle, a CPU load
//! on every core with and without realtime priority, extra subscribers on the frame
//! channel, frame sizes from 640 x 480 to 2048 x 2048, each waiting strategy), and
//! in the same run the raw floor of the frame channel (an iceoryx2 ping-pong of the
//! same payload), the same payload over a copying Unix socket, and a two-stage
//! pipeline (frame out, measurement back) over each.
//!
//! Every scenario is a real run: the default square under the default loop, started
//! by the orchestrator as separate processes over iceoryx2, with `vision.tau_ms = 0`
//! so that the chain's delays are only what the work and the transport really take.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use hdrhistogram::Histogram;
use pixelstage_interfaces::launch::{ClockMode, Launch, ProcessEntry, Role, WaitKind};

use crate::floor;
use crate::latency::{self, Quantiles};

/// Arguments of `pixelstage bench latency`.
#[derive(Debug, clap::Args)]
pub struct BenchLatencyArgs {
    /// Duration of each system run, s.
    #[arg(long, default_value_t = 6.0)]
    pub duration: f64,
    /// Output folder; default: out/bench-latency-<date>-<time>.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fewer scenarios and messages (for a smoke test): 640 x 480 only, 2 s runs.
    #[arg(long)]
    pub quick: bool,
}

/// One system run of the benchmark.
#[derive(Debug, Clone)]
struct Scenario {
    name: String,
    size: (u32, u32),
    wait: WaitKind,
    load: bool,
    rt: bool,
    sinks: usize,
}

impl Scenario {
    fn new(size: (u32, u32)) -> Self {
        Self {
            name: String::new(),
            size,
            wait: WaitKind::Event,
            load: false,
            rt: false,
            sinks: 0,
        }
        .named()
    }

    fn named(mut self) -> Self {
        let mut n = format!("{}x{}-{:?}", self.size.0, self.size.1, self.wait).to_lowercase();
        if self.load {
            n += "-load";
        }
        if self.rt {
            n += "-rt";
        }
        if self.sinks > 0 {
            n += &format!("-{}sinks", self.sinks);
        }
        self.name = n;
        self
    }

    /// The launch file of this scenario.
    fn launch(&self, duration_s: f64) -> Result<(Launch, String)> {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "deploy/sim.toml")?;
        l.run.clock = ClockMode::Realtime;
        l.run.duration_s = duration_s;
        l.run.wait = self.wait;
        l.run.spin_us = 200;
        l.vision.tau_ms = 0.0;
        l.camera.width = self.size.0;
        l.camera.height = self.size.1;
        if self.rt {
            for p in &mut l.processes {
                p.rt_priority = match p.role {
                    Role::Motion => Some(80),
                    Role::Camera | Role::Locator => Some(70),
                    _ => None,
                };
            }
        }
        for k in 0..self.sinks {
            l.processes.push(ProcessEntry {
                name: format!("sink{k}"),
                role: Role::Sink,
                ..l.processes[0].clone()
            });
            if let Some(p) = l.processes.last_mut() {
                p.rt_priority = None;
                p.cpus.clear();
            }
        }
        let text = toml::to_string(&l).context("write the scenario's launch file")?;
        let name = format!("bench-latency/{}.toml", self.name);
        // Parse back: the scenario is validated like any launch file.
        let l = Launch::parse(&text, &name)?;
        Ok((l, text))
    }
}

/// The scenarios, in order.
fn scenarios(quick: bool) -> Vec<Scenario> {
    let small = (640, 480);
    let mut v = Vec::new();
    let sizes: &[(u32, u32)] = if quick {
        &[small]
    } else {
        &[small, (1024, 768), (2048, 2048)]
    };
    for &s in sizes {
        v.push(Scenario::new(s));
    }
    for wait in [WaitKind::Spin, WaitKind::Poll] {
        v.push(
            Scenario {
                wait,
                ..Scenario::new(small)
            }
            .named(),
        );
    }
    if !quick {
        v.push(
            Scenario {
                wait: WaitKind::Spin,
                ..Scenario::new((2048, 2048))
            }
            .named(),
        );
        v.push(
            Scenario {
                sinks: 3,
                ..Scenario::new(small)
            }
            .named(),
        );
        v.push(
            Scenario {
                sinks: 3,
                ..Scenario::new((2048, 2048))
            }
            .named(),
        );
    }
    for rt in [false, true] {
        v.push(
            Scenario {
                load: true,
                rt,
                ..Scenario::new(small)
            }
            .named(),
        );
    }
    v
}

/// What one system run measured.
#[derive(Debug, Clone, serde::Serialize)]
struct ScenarioResult {
    name: String,
    width: u32,
    height: u32,
    wait: String,
    load: bool,
    realtime_priority: bool,
    extra_subscribers: usize,
    /// Per "series@process".
    latency: BTreeMap<String, Quantiles>,
    /// The servo tick's wake-up lateness, us.
    tick_late: Quantiles,
    measurements: u64,
    missed_ticks: u64,
    tracking_rms_um: f64,
}

/// One floor measurement.
#[derive(Debug, Clone, serde::Serialize)]
struct FloorResult {
    load: bool,
    width: u32,
    height: u32,
    transport: String,
    /// One hop: the frame, sent to received.
    latency: Quantiles,
    /// The pipeline: the frame sent, located (read) by the receiver, its 96-byte
    /// measurement received back by the sender (camera -> locator -> motion).
    chain: Quantiles,
}

fn hist(values: &[u64]) -> Histogram<u64> {
    let mut h = Histogram::<u64>::new_with_bounds(1, pixelstage_node::latency::MAX_NS, 3)
        .expect("valid bounds");
    for &v in values {
        h.saturating_record(v.max(1));
    }
    h
}

/// Run the benchmark; `exe` is the `pixelstage` executable (for the floor's receiver
/// and the CPU load).
pub fn run(exe: &Path, args: &BenchLatencyArgs) -> Result<()> {
    let helper = floor::helper(exe);
    if !helper.is_file() {
        anyhow::bail!(
            "{} not found: the bench's helper processes (the floor's receiver, the CPU load) are that program beside pixelstage; build it with `cargo build --release -p pixelstage --bins`",
            helper.display()
        );
    }
    let out = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("out").join(format!("bench-latency-{}", crate::run::stamp_now())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let duration = if args.quick {
        2.0
    } else {
        args.duration.max(2.0)
    };
    let list = scenarios(args.quick);
    let mut results = Vec::new();
    let mut frames_curves: Vec<(String, Histogram<u64>)> = Vec::new();
    for (i, sc) in list.iter().enumerate() {
        eprintln!(
            "pixelstage bench latency: [{}/{}] system run {} ({duration} s)",
            i + 1,
            list.len(),
            sc.name
        );
        let (launch, text) = sc.launch(duration)?;
        let dir = out.join(&sc.name);
        let _burn = sc.load.then(|| floor::Burners::start(exe)).transpose()?;
        let run_args = crate::RunArgs {
            out: Some(dir.clone()),
            quiet: true,
            ..crate::RunArgs::default()
        };
        crate::run::run_launch(&launch, &text, format!("{}.toml", sc.name), &run_args)
            .with_context(|| format!("scenario {}", sc.name))?;
        drop(_burn);
        let hists = latency::collect(&dir.join("logs"))?;
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json"))?)?;
        let tick_late = summary["tick_jitter"].clone();
        if let Some(h) = hists.get("frames@locator") {
            frames_curves.push((sc.name.clone(), h.clone()));
        }
        results.push(ScenarioResult {
            name: sc.name.clone(),
            width: sc.size.0,
            height: sc.size.1,
            wait: format!("{:?}", sc.wait).to_lowercase(),
            load: sc.load,
            realtime_priority: sc.rt,
            extra_subscribers: sc.sinks,
            latency: hists
                .iter()
                .map(|(k, h)| (k.clone(), Quantiles::of(h)))
                .collect(),
            tick_late: Quantiles {
                n: tick_late["n"].as_u64().unwrap_or(0),
                p50_us: tick_late["p50_us"].as_f64().unwrap_or(f64::NAN),
                p99_us: tick_late["p99_us"].as_f64().unwrap_or(f64::NAN),
                max_us: tick_late["max_us"].as_f64().unwrap_or(f64::NAN),
                p90_us: f64::NAN,
                p999_us: f64::NAN,
            },
            measurements: summary["measurements_received"].as_u64().unwrap_or(0),
            missed_ticks: summary["missed_ticks"].as_u64().unwrap_or(0),
            tracking_rms_um: summary["tracking_error_um"]["radial"]["rms_um"]
                .as_f64()
                .unwrap_or(f64::NAN),
        });
    }

    // The floor and the Unix socket, same payloads, same run of the benchmark.
    let sizes: Vec<(u32, u32)> = {
        let mut s: Vec<(u32, u32)> = list.iter().map(|s| s.size).collect();
        s.sort();
        s.dedup();
        s
    };
    let mut floors = Vec::new();
    let mut floor_curves: Vec<(String, Histogram<u64>)> = Vec::new();
    for load in [false, true] {
        let _burn = load.then(|| floor::Burners::start(exe)).transpose()?;
        for &(w, h) in &sizes {
            let size = (w * h) as usize;
            for transport in [
                "ipc-event",
                "ipc-spin",
                "uds",
                "ipc-event-paced",
                "uds-paced",
            ] {
                let n = match (args.quick, size > 2_000_000, transport.ends_with("-paced")) {
                    (true, _, true) => 50,
                    (true, _, false) => 200,
                    (false, _, true) => 250,
                    (false, true, false) => 300,
                    (false, false, false) => 1500,
                };
                eprintln!(
                    "pixelstage bench latency: floor {transport} {w}x{h}{}",
                    if load { " under load" } else { "" }
                );
                let tag = format!("{}{w}{}", &transport[..3], load as u8);
                let (v, chain) = floor::measure(exe, transport, size, n, &tag)
                    .with_context(|| format!("floor {transport} {w}x{h}"))?;
                let hg = hist(&v);
                if !load && (w, h) == *sizes.last().expect("a size") {
                    floor_curves.push((format!("{transport} {w}x{h}"), hg.clone()));
                }
                floors.push(FloorResult {
                    load,
                    width: w,
                    height: h,
                    transport: transport.to_string(),
                    latency: Quantiles::of(&hg),
                    chain: Quantiles::of(&hist(&chain)),
                });
            }
        }
    }

    let table = report_table(&results, &floors);
    print!("{table}");
    std::fs::write(out.join("results.md"), &table)?;
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "scenarios": results,
            "floor": floors,
        }))?,
    )?;
    latency::plot(
        &out.join("frames-per-scenario.png"),
        "frame channel, publish to receive at the locator",
        frames_curves.iter().map(|(k, h)| (k, h)),
    )?;
    latency::plot(
        &out.join("floor.png"),
        "raw floor and Unix socket, idle",
        floor_curves.iter().map(|(k, h)| (k, h)),
    )?;
    println!(
        "results in {}: results.md, results.json, frames-per-scenario.png, floor.png, and one folder per run (summary.json, latency.png)",
        out.display()
    );
    Ok(())
}

/// A table of the floor measurements, one figure of each (`pick`).
fn floor_table(
    s: &mut String,
    title: &str,
    floors: &[FloorResult],
    pick: impl Fn(&FloorResult) -> &Quantiles,
) {
    let _ = writeln!(s, "\n## {title}\n");
    let _ = writeln!(
        s,
        "| load | frame | transport | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|"
    );
    for f in floors {
        let _ = writeln!(
            s,
            "| {} | {}x{} | {} | {} |",
            if f.load { "busy" } else { "idle" },
            f.width,
            f.height,
            f.transport,
            q_row(pick(f))
        );
    }
}

fn q_row(q: &Quantiles) -> String {
    format!(
        "{:.1} | {:.1} | {:.1} | {:.1} | {:.1}",
        q.p50_us, q.p90_us, q.p99_us, q.p999_us, q.max_us
    )
}

/// The report: every scenario's series, the floor, and the ratios the issue asks for.
fn report_table(results: &[ScenarioResult], floors: &[FloorResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## System runs (realtime, tau = 0), us\n");
    let _ = writeln!(
        s,
        "| scenario | series | n | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|"
    );
    let keys = [
        "frames@locator",
        "frames@sink0",
        "measurement@motion",
        "exposure-to-measurement@locator",
        "exposure-to-drive@motion",
    ];
    for r in results {
        for k in keys {
            if let Some(q) = r.latency.get(k) {
                let _ = writeln!(s, "| {} | {k} | {} | {} |", r.name, q.n, q_row(q));
            }
        }
        let t = &r.tick_late;
        let _ = writeln!(
            s,
            "| {} | servo tick lateness | {} | {:.1} | | {:.1} | | {:.1} |",
            r.name, t.n, t.p50_us, t.p99_us, t.max_us
        );
    }
    floor_table(
        &mut s,
        "Floor: one hop of the same payload, us",
        floors,
        |f| &f.latency,
    );
    floor_table(
        &mut s,
        "The pipeline over each transport: frame sent to its measurement received back, us",
        floors,
        |f| &f.chain,
    );
    let _ = writeln!(s, "\n## Ratios at the median\n");
    for f in floors.iter().filter(|f| f.transport.starts_with("uds")) {
        let ipc = if f.transport.ends_with("-paced") {
            "ipc-event-paced"
        } else {
            "ipc-event"
        };
        if let Some(i) = floors.iter().find(|g| {
            g.transport == ipc && g.width == f.width && g.height == f.height && g.load == f.load
        }) {
            let _ = writeln!(
                s,
                "- pipeline, {} {}x{}: Unix socket ({}) {:.1} us = {:.1}x iceoryx2 ({ipc}) {:.1} us",
                if f.load { "busy" } else { "idle" },
                f.width,
                f.height,
                f.transport,
                f.chain.p50_us,
                f.chain.p50_us / i.chain.p50_us,
                i.chain.p50_us
            );
        }
    }
    let floor_of = |w: u32, h: u32, t: &str, load: bool| {
        floors
            .iter()
            .find(|f| f.width == w && f.height == h && f.transport == t && f.load == load)
            .map(|f| f.latency.p50_us)
    };
    for r in results.iter().filter(|r| r.extra_subscribers == 0) {
        let Some(sys) = r.latency.get("frames@locator") else {
            continue;
        };
        let floors_here: &[(&str, &str)] = match r.wait.as_str() {
            "spin" => &[("ipc-spin", "iceoryx2 spinning floor")],
            _ => &[
                (
                    "ipc-event-paced",
                    "iceoryx2 event floor paced at the frame period",
                ),
                ("ipc-event", "iceoryx2 event floor back to back"),
            ],
        };
        for (floor_t, what) in floors_here {
            if let Some(f) = floor_of(r.width, r.height, floor_t, r.load) {
                let _ = writeln!(
                    s,
                    "- {}: frame channel {:.1} us = {:.2}x the {what} ({f:.1} us)",
                    r.name,
                    sys.p50_us,
                    sys.p50_us / f
                );
            }
        }
        for uds in ["uds-paced", "uds"] {
            if let Some(u) = floor_of(r.width, r.height, uds, r.load) {
                let _ = writeln!(
                    s,
                    "- {}: Unix socket ({uds}) {u:.1} us = {:.1}x the frame channel",
                    r.name,
                    u / sys.p50_us
                );
            }
        }
    }
    s
}
