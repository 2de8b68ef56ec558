//! The run pipeline: load and validate a launch file, start its processes, drive
//! the clock, record, and leave the report (`summary`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::{ClockMode, FeedbackKind, Launch, PathKind};
use pixelstage_interfaces::{ipc, names};

use crate::clock::{Master, Stop};
use crate::record::{self, Recorder};
use crate::summary::{self, RecordInfo};
use crate::{procs, report, secure, tap};

/// Arguments of `pixelstage run`.
#[derive(Debug, Default, clap::Args)]
pub struct RunArgs {
    /// Launch file (TOML); default: the built-in deploy/sim.toml.
    #[arg(long)]
    pub launch: Option<PathBuf>,
    /// Override run.duration_s, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output folder; default: out/<date>-<time>-<run id> (and out/latest points to it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override run.clock.
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    /// Run the launch file's experiment on this toolpath: G-code (.nc, .ngc, .gcode)
    /// or CSV (.csv: t_s,x_mm,y_mm or x_mm,y_mm at the path's feed rate); validated
    /// whole before any process starts.
    #[arg(long)]
    pub toolpath: Option<PathBuf>,
    /// Run id (prefix of every service name and of the iceoryx2 domain); default: random.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
    /// Record every message of every channel but the frames in OUT/record (see
    /// `pixelstage replay` and docs/replay.md).
    #[arg(long)]
    pub record: bool,
    /// Record the frames too (about 15 MB per simulated second of the default run).
    #[arg(long)]
    pub record_frames: bool,
}

/// `run --clock`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ClockArg {
    /// Reproducible: the orchestrator's barrier is the clock.
    Lockstep,
    /// CLOCK_MONOTONIC.
    Realtime,
}

/// How `run` ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It ran to its end (or it failed and said so).
    Completed,
    /// Ctrl-C or a termination signal stopped it.
    Interrupted,
}

fn new_run_id() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let x = (std::process::id() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ t;
    format!("{:08x}", (x ^ (x >> 32)) as u32)
}

/// "YYYYmmdd-HHMMSS" of now, UTC: the name of an output folder.
pub(crate) fn stamp_now() -> String {
    jiff::Timestamp::now().strftime("%Y%m%d-%H%M%S").to_string()
}

/// The launch file `path`, or the built-in `builtin` (the text of `name`): the
/// launch, the file's own text (errors found later, a process's binary, name its
/// lines) and its name.
pub(crate) fn load_file_or(
    path: Option<&Path>,
    builtin: &str,
    name: &str,
) -> Result<(Launch, String, String)> {
    Ok(match path {
        Some(p) => (
            Launch::load(p)?,
            Launch::read_text(p)?,
            p.display().to_string(),
        ),
        None => {
            let name = format!("{name} (built in)");
            (
                Launch::parse_builtin(builtin, &name)?,
                builtin.to_string(),
                name,
            )
        }
    })
}

fn load_launch(args: &RunArgs) -> Result<(Launch, String, String)> {
    let (mut launch, text, name) = load_file_or(
        args.launch.as_deref(),
        Launch::DEFAULT_TEXT,
        "deploy/sim.toml",
    )?;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            bail!("--duration {d}: must be a number of seconds > 0 and <= 86400");
        }
        launch.run.duration_s = d;
    }
    if let Some(tp) = &args.toolpath {
        let ext = tp
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .unwrap_or_default();
        launch.path.kind = match ext.as_str() {
            "nc" | "ngc" | "gcode" => PathKind::Gcode,
            "csv" => PathKind::Csv,
            _ => bail!(
                "--toolpath {}: unknown kind of toolpath (G-code: .nc, .ngc, .gcode; CSV: .csv)",
                tp.display()
            ),
        };
        let abs = std::fs::canonicalize(tp)
            .with_context(|| format!("--toolpath {}: cannot open", tp.display()))?;
        launch.path.file = Some(abs);
        // Duration: the launch file's, or long enough for the toolpath and a second.
        let t = pixelstage_supervisor::trajectory(&launch)?;
        if args.duration.is_none() {
            launch.run.duration_s = launch.run.duration_s.max((t.duration_s() + 1.0).ceil());
        }
    }
    match args.clock {
        Some(ClockArg::Lockstep) => launch.run.clock = ClockMode::Lockstep,
        Some(ClockArg::Realtime) => launch.run.clock = ClockMode::Realtime,
        None => {}
    }
    Ok((launch, text, name))
}

/// `pixelstage check`: everything `run` validates before it starts a process.
pub fn check(file: PathBuf, toolpath: Option<PathBuf>) -> Result<String> {
    let args = RunArgs {
        launch: Some(file),
        toolpath,
        ..RunArgs::default()
    };
    let (launch, text, name) = load_launch(&args)?;
    let path = pixelstage_supervisor::trajectory(&launch)?;
    pixelstage_supervisor::check_travel(&launch, &path)
        .with_context(|| format!("{name}: [path]"))?;
    let plans = procs::plan(&launch, &text, &name)?;
    let standby = procs::plan_standby(&launch, &text, &name)?;
    let names: Vec<String> = plans
        .iter()
        .map(|p| format!("{} ({})", p.entry.name, p.entry.role.as_str()))
        .collect();
    Ok(format!(
        "{name}: ok: {:?} clock, {} s; {:?} path of {:.3} s; tau {} ms; processes {}{}",
        launch.run.clock,
        launch.run.duration_s,
        launch.path.kind,
        path.duration_s(),
        launch.vision.tau_ms,
        names.join(", "),
        if standby.is_empty() {
            String::new()
        } else {
            format!("; {} standby", standby.len())
        }
    ))
}

/// `pixelstage run`.
pub fn run(args: RunArgs) -> Result<Outcome> {
    let (launch, text, launch_name) = load_launch(&args)?;
    run_launch(&launch, &text, launch_name, &args).map(|r| r.0)
}

/// Run an experiment already loaded; returns how it ended and the recorded rows.
pub(crate) fn run_launch(
    launch: &Launch,
    text: &str,
    launch_name: String,
    args: &RunArgs,
) -> Result<(Outcome, Vec<record::Row>)> {
    let launch = launch.clone();
    // Validate the whole experiment before anything starts.
    let remote = remote_hosts(&launch);
    if !remote.is_empty() {
        // Every agent must answer before anything starts anywhere.
        let hello = crate::agent::reach(&remote).with_context(|| launch_name.clone())?;
        let names: Vec<String> = launch
            .processes
            .iter()
            .chain(&launch.standby)
            .filter(|p| p.host.is_some())
            .map(|p| format!("{} on {}", p.name, p.host.as_deref().unwrap_or_default()))
            .collect();
        bail!(
            "{launch_name}: the agents of {} answered, but this build cannot yet start processes on them: {} need the agents to start them and a bridge for the channels that cross hosts (issue 15); nothing was started",
            hello
                .iter()
                .map(|h| format!("{} (pid {})", h.host, h.pid))
                .collect::<Vec<_>>()
                .join(", "),
            names.join(", ")
        );
    }
    let path = pixelstage_supervisor::trajectory(&launch)?;
    pixelstage_supervisor::check_travel(&launch, &path)
        .with_context(|| format!("{launch_name}: [path]"))?;
    let plans = procs::plan(&launch, text, &launch_name)?;
    let standby = procs::plan_standby(&launch, text, &launch_name)?;

    let run_id = match &args.run_id {
        Some(id) => {
            if id.is_empty() || id.len() > 16 || !id.chars().all(|c| c.is_ascii_alphanumeric()) {
                bail!("--run-id {id:?}: must be 1-16 letters or digits");
            }
            id.clone()
        }
        None => new_run_id(),
    };
    // One run per id at a time: a second would share the first's iceoryx2 domain.
    let _lock = secure::RunLock::acquire(&run_id)?;
    secure::check_domain_before(&names::domain_prefix(&run_id))?;
    let out = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("out").join(format!("{}-{run_id}", stamp_now())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if args.out.is_none() {
        let latest = Path::new("out/latest");
        let _ = std::fs::remove_file(latest);
        let _ = std::os::unix::fs::symlink(out.file_name().unwrap_or_default(), latest);
    }
    // The launch file, or with `extends` the merged document (self-contained).
    let saved = match &args.launch {
        Some(p) if text.contains("extends") => Launch::load_with_text(p)?.1,
        _ => text.to_string(),
    };
    std::fs::write(out.join("launch.toml"), saved)?;

    ipc::quiet_logs();
    let r = Prepared {
        launch: &launch,
        plans,
        standby,
        run_id: run_id.clone(),
        out,
        launch_name,
        quiet: args.quiet,
        record: (args.record || args.record_frames).then_some(args.record_frames),
    }
    .start();
    // Whatever happened, the run's iceoryx2 domain goes with it.
    if !matches!(ipc::remove_domain_if_empty(&run_id), Ok(true)) {
        eprintln!("warning: iceoryx2 domain of run {run_id} is not empty after the run");
    }
    r
}

/// The hosts other than the orchestrator's that a launch file puts a process on,
/// each once with the endpoint to reach its agent at (`connect`, else `listen`), in
/// the order of the [[host]] table.
fn remote_hosts(launch: &Launch) -> Vec<(String, String)> {
    launch
        .hosts
        .iter()
        .filter(|h| {
            launch
                .processes
                .iter()
                .chain(&launch.standby)
                .any(|p| p.host.as_deref() == Some(h.name.as_str()))
        })
        .map(|h| (h.name.clone(), h.endpoint().to_string()))
        .collect()
}

/// Progress of a run on stderr: a bar on a terminal, a line every 25 % otherwise,
/// nothing with `--quiet`.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    show: bool,
    total: u64,
    last_pct: u64,
}

impl Progress {
    fn new(total: u64, quiet: bool) -> Self {
        let show = !quiet;
        let bar = (show && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} ticks ({per_sec}, eta {eta})",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        Self {
            bar,
            show,
            total,
            last_pct: 0,
        }
    }

    /// Tick `k` of the run is done.
    fn tick(&mut self, k: u64) {
        if let Some(b) = &self.bar {
            b.set_position(k);
        } else if self.show && self.total > 0 {
            let pct = k * 100 / self.total;
            if pct >= self.last_pct + 25 {
                self.last_pct = pct - pct % 25;
                eprintln!("pixelstage: {pct}% ({k}/{} ticks)", self.total);
            }
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// A run validated and ready to start: its processes, id and output folder.
struct Prepared<'a> {
    launch: &'a Launch,
    plans: Vec<procs::Plan>,
    standby: Vec<procs::Plan>,
    run_id: String,
    out: PathBuf,
    launch_name: String,
    quiet: bool,
    /// `--record` (Some), with the frames (Some(true)).
    record: Option<bool>,
}

impl Prepared<'_> {
    /// The part of a run from the first iceoryx2 resource on: start the processes,
    /// drive the clock, record, and report.
    fn start(self) -> Result<(Outcome, Vec<record::Row>)> {
        let Prepared {
            launch,
            plans,
            standby,
            run_id,
            out,
            launch_name,
            quiet,
            record,
        } = self;
        let (run_id, out) = (run_id.as_str(), out.as_path());
        let (plans, standby) = (plans.as_slice(), standby.as_slice());
        let spec_json = serde_json::to_string(launch)?;
        let mut master = Master::new(run_id, launch)?;
        if let Some(frames) = record {
            // Subscribed before any process starts, so that nothing is missed.
            let meta = pixelstage_interfaces::recording::Meta::new(
                run_id,
                serde_json::to_value(launch)?,
                launch.tick_ns(),
                frames,
            );
            master.tap = Some(tap::Tap::new(
                master.node(),
                run_id,
                &out.join("record"),
                &meta,
            )?);
        }
        // The node management segment iceoryx2 made is everyone's; make it ours alone.
        secure::restrict_domain_files(&names::domain_prefix(run_id))?;
        let mut procs = procs::spawn_all(plans, run_id, &spec_json, &out.join("logs"))?;
        let mut rec = match Recorder::create(out, launch.total_ticks(), launch.run.duration_s)
            .and_then(|mut r| {
                r.run_label = (run_id.to_string(), launch_name.clone());
                r.write_partial()?;
                Ok(r)
            }) {
            Ok(r) => r,
            Err(e) => {
                procs::stop_all(&mut procs, Duration::from_secs(2));
                return Err(e);
            }
        };

        let mut progress = Progress::new(launch.total_ticks(), quiet);
        let mut on_tick = |k: u64| progress.tick(k);

        let wall0 = Instant::now();
        let logs = out.join("logs");
        let spawn = |plan: &procs::Plan, index, generation, restarts| {
            procs::spawn_one(plan, index, generation, restarts, run_id, &spec_json, &logs)
        };
        let result = master
            .wait_ready(&mut procs)
            .and_then(|_| match launch.run.clock {
                ClockMode::Lockstep => {
                    master.run_lockstep(launch, &mut procs, &mut rec, &mut on_tick, standby, spawn)
                }
                ClockMode::Realtime => {
                    master.run_realtime(launch, &mut procs, &mut rec, &mut on_tick, standby, spawn)
                }
            });
        let wall_s = wall0.elapsed().as_secs_f64();
        progress.finish();
        master.stop_workers(&mut procs);
        procs::stop_all(&mut procs, Duration::from_secs(5));
        rec.finish()?;
        let recorded = match master.tap.as_mut() {
            Some(t) => {
                t.flush()?;
                let (entries, bytes) = t.written();
                Some(RecordInfo {
                    entries,
                    bytes,
                    lost: t.lost,
                    frames: record == Some(true),
                })
            }
            None => None,
        };
        drop(master);

        // A run that failed still leaves its summary, naming the cause.
        let (status, cause, failure) = match result {
            Ok(Stop::Done) => ("completed", None, None),
            Ok(Stop::Interrupted) => ("interrupted", None, None),
            Err(e) => ("failed", Some(format!("{e:#}")), Some(e)),
        };
        summary::report(&summary::RunEnd {
            launch,
            run_id,
            launch_name,
            out,
            rec: &rec,
            procs: &procs,
            wall_s,
            status,
            cause,
            record: recorded,
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        let outcome = if status == "interrupted" {
            Outcome::Interrupted
        } else {
            Outcome::Completed
        };
        Ok((outcome, std::mem::take(&mut rec.rows)))
    }
}

/// `pixelstage compare-feedback`: the launch file's path on its machine errors, once
/// under encoder feedback and once under vision feedback; errors side by side.
pub fn compare_feedback(
    launch_path: Option<PathBuf>,
    out: Option<PathBuf>,
    quiet: bool,
) -> Result<Outcome> {
    let (base, text, name) = load_file_or(
        launch_path.as_deref(),
        COMPARE_FEEDBACK_TEXT,
        "deploy/compare-feedback.toml",
    )?;
    let out = out
        .unwrap_or_else(|| PathBuf::from("out").join(format!("compare-feedback-{}", stamp_now())));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut results = Vec::new();
    for fb in [FeedbackKind::Encoder, FeedbackKind::Vision] {
        let mut l = base.clone();
        l.motion.feedback = fb;
        let label = format!("{fb:?}").to_lowercase();
        let args = RunArgs {
            out: Some(out.join(&label)),
            quiet,
            ..RunArgs::default()
        };
        eprintln!("pixelstage compare-feedback: {label} feedback");
        let (outcome, rows) = run_launch(&l, &text, name.clone(), &args)?;
        if outcome == Outcome::Interrupted {
            return Ok(outcome);
        }
        results.push((label, rows));
    }
    let stats = |rows: &[record::Row]| {
        let e: Vec<f64> = rows
            .iter()
            .map(|r| (r.cmd[0] - r.truth[0]).hypot(r.cmd[1] - r.truth[1]))
            .collect();
        let rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len().max(1) as f64).sqrt();
        (rms, e.iter().copied().fold(0.0, f64::max))
    };
    let mut json = serde_json::Map::new();
    let mut series = Vec::new();
    let colors = [
        plotters::style::RGBColor(214, 39, 40),
        plotters::style::RGBColor(31, 119, 180),
    ];
    for (k, (label, rows)) in results.iter().enumerate() {
        let (rms, max) = stats(rows);
        println!("  {label} feedback: positioning error RMS {rms:.3} um, max {max:.3} um");
        json.insert(
            label.clone(),
            serde_json::json!({"rms_um": rms, "max_um": max}),
        );
        series.push(report::Series {
            label: if k == 0 {
                "encoder feedback"
            } else {
                "vision feedback"
            },
            points: rows
                .iter()
                .map(|r| (r.t_s, (r.cmd[0] - r.truth[0]).hypot(r.cmd[1] - r.truth[1])))
                .collect(),
            color: colors[k],
            markers: false,
        });
    }
    let st = &base.stage;
    json.insert("machine".into(), serde_json::to_value(st)?);
    std::fs::write(
        out.join("compare.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    report::plot_series(
        &out.join("compare.png"),
        &format!(
            "positioning error: squareness {} urad, straightness {} / {} um, drift {:?} um/s",
            st.squareness_urad, st.straightness_x_um, st.straightness_y_um, st.thermal_um_per_s
        ),
        "t (s)",
        "|desired - true LCD position| (um)",
        &series,
    )?;
    println!(
        "  outputs in {}: compare.json, compare.png, encoder/, vision/",
        out.display()
    );
    Ok(Outcome::Completed)
}

/// The built-in launch file of `compare-feedback`.
pub const COMPARE_FEEDBACK_TEXT: &str = include_str!("../../deploy/compare-feedback.toml");
