//! The `pixelstage` command: starts a run from a launch file, is its clock master in
//! lockstep mode, records it and reports on it.
//!
//! `pixelstage run` with no arguments runs the default simulation (deploy/sim.toml,
//! compiled in). The service processes it starts are this same executable with the
//! hidden `service ROLE` subcommand, or any program a launch file names.

pub mod bench_latency;
pub mod clock;
pub mod control_cli;
pub mod faults;
pub mod floor;
pub mod fuzz;
pub mod latency;
pub mod locate_eval;
pub mod procs;
pub mod record;
pub mod replay;
pub mod report;
pub mod secure;
pub mod status;
pub mod tap;
pub mod vision_cli;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use pixelstage_interfaces::launch::{ClockMode, FeedbackKind, Launch, PathKind, Role};
use pixelstage_interfaces::{ipc, names};
use serde::Serialize;

use crate::clock::{Master, Stop};
use crate::record::{Recorder, Tracking};

/// Vision-feedback positioning of a two-axis stage.
#[derive(Debug, Parser)]
#[command(name = "pixelstage", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fuzz a parser, the PNG decoder and locators, or the message checks with
    /// mutated inputs (stable Rust; findings saved in --out): prints what it ran and
    /// found, exits 1 on a crash or hang.
    Fuzz {
        /// What to fuzz (all: every target in turn).
        #[arg(value_enum)]
        target: Option<fuzz::Target>,
        /// Inputs per target.
        #[arg(long, default_value_t = 10_000)]
        iters: u64,
        /// Seed of the mutations (a run is reproducible from it).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Folder for crashing or hanging inputs.
        #[arg(long, default_value = "out/fuzz")]
        out: PathBuf,
    },
    /// Run an experiment: start every process of the launch file, drive the clock,
    /// record trace.csv, summary.json and plots into the output folder.
    Run(RunArgs),
    /// Render what the camera sees of a target into a PNG and print its ground truth
    /// as JSON (display and camera from the launch file).
    Render {
        /// Target pattern.
        #[arg(long, value_enum, default_value = "crosshair")]
        pattern: PatternArg,
        /// Target centre in the world (camera frame), um.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        x_um: f64,
        /// Target centre in the world, um.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        y_um: f64,
        /// Target rotation, degrees.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        theta_deg: f64,
        /// Noise seed; without it the frame is noise-free.
        #[arg(long)]
        seed: Option<u64>,
        /// Launch file for [display] and [camera]; default: the built-in one.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Locate the target in PNG frames; one JSON object per line per file.
    Locate {
        /// Target pattern.
        #[arg(long, value_enum, default_value = "crosshair")]
        pattern: PatternArg,
        /// fit (the better-posed of the two model fits: generic, needing only the
        /// frame, and display, needing the launch file's display and camera),
        /// generic, display, or paper (the paper's method).
        #[arg(long, value_enum, default_value = "fit")]
        method: MethodArg,
        /// Launch file for [display] and [camera] (the fit's model); default: built in.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// PNG files (8- or 16-bit grayscale).
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Simulate controller and plant alone (the paper's Fig. 27-29): unit step at
    /// t = 0, 1 ms tick, delay in the feedback path; prints the metrics as JSON and
    /// writes response.csv and response.png.
    Step(control_cli::StepArgs),
    /// The same path on the same machine errors under encoder feedback and under
    /// vision feedback: errors side by side (compare.json, compare.png).
    CompareFeedback {
        /// Launch file; default: the built-in deploy/compare-feedback.toml.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print no progress.
        #[arg(long, short)]
        quiet: bool,
    },
    /// The runs going on this machine: their processes and the servo loop's latest
    /// telemetry, read from their iceoryx2 services (works from any terminal).
    Status {
        /// Only this run.
        #[arg(long)]
        run_id: Option<String>,
        /// One JSON object per run.
        #[arg(long)]
        json: bool,
    },
    /// Replace the running process of ROLE by a `[[standby]]` entry of the launch
    /// file, without stopping the rest (realtime runs): start it, let it attach,
    /// hand over, stop the old one.
    Swap {
        /// motion | camera | locator | supervisor
        role: String,
        /// The standby entry's name.
        #[arg(
            long = "with",
            required_unless_present = "binary",
            conflicts_with = "binary"
        )]
        with: Option<String>,
        /// Instead of a standby entry: this program (or "builtin"), with the running
        /// process's launch entry otherwise.
        #[arg(long)]
        binary: Option<String>,
        /// The program's arguments (with --binary; everything after --args).
        #[arg(long, num_args = 0.., allow_hyphen_values = true, requires = "binary")]
        args: Vec<String>,
        /// The run; default: the only one going.
        #[arg(long)]
        run_id: Option<String>,
    },
    /// Benchmarks of the running system.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The receiving side of the transport floor (started by `bench latency`).
    #[command(hide = true)]
    FloorReceiver {
        transport: String,
        size: usize,
        n: usize,
        run: String,
        sock: String,
    },
    /// A busy loop for at most SECONDS (the CPU load of `bench latency`).
    #[command(hide = true)]
    Burn {
        #[arg(default_value_t = 600.0)]
        seconds: f64,
    },
    /// Validate a launch file without running it: its fields, its path (or
    /// --toolpath), its programs and frame folders; prints what it would run.
    Check {
        /// The launch file.
        file: PathBuf,
        /// A toolpath to check with it, as `run --toolpath` would run it.
        #[arg(long)]
        toolpath: Option<PathBuf>,
    },
    /// Run some of a recorded run's processes again against the recorded messages
    /// of the others (lockstep) and check they publish the same, bit for bit: prints
    /// each channel and the first difference, exits 1 when the replay diverged.
    Replay(replay::ReplayArgs),
    /// Run one service in this process (used by `run` for builtin processes).
    #[command(hide = true)]
    Service {
        /// motion | camera | locator | supervisor
        role: String,
    },
}

/// `pixelstage bench ...`.
#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Latency per channel and end to end of the system in realtime mode: idle, under
    /// a CPU load on every core with and without realtime priority, with extra frame
    /// subscribers, at frame sizes from 640 x 480 to 2048 x 2048, per waiting
    /// strategy; against the iceoryx2 floor and a Unix socket measured in the same
    /// run. Table (results.md), JSON and percentile plots.
    Latency(bench_latency::BenchLatencyArgs),
}

/// Arguments of `pixelstage run`.
#[derive(Debug, Default, clap::Args)]
pub struct RunArgs {
    /// Launch file (TOML); default: the built-in deploy/sim.toml.
    #[arg(long)]
    launch: Option<PathBuf>,
    /// Override run.duration_s, s.
    #[arg(long)]
    duration: Option<f64>,
    /// Output folder; default: out/<date>-<time>-<run id> (and out/latest points to it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override run.clock.
    #[arg(long, value_enum)]
    clock: Option<ClockArg>,
    /// Run the launch file's experiment on this toolpath: G-code (.nc, .ngc, .gcode)
    /// or CSV (.csv: t_s,x_mm,y_mm or x_mm,y_mm at the path's feed rate); validated
    /// whole before any process starts.
    #[arg(long)]
    toolpath: Option<PathBuf>,
    /// Run id (prefix of every service name and of the iceoryx2 domain); default: random.
    #[arg(long)]
    run_id: Option<String>,
    /// Print no progress.
    #[arg(long, short)]
    quiet: bool,
    /// Record every message of every channel but the frames in OUT/record (see
    /// `pixelstage replay` and docs/replay.md).
    #[arg(long)]
    record: bool,
    /// Record the frames too (about 15 MB per simulated second of the default run).
    #[arg(long)]
    record_frames: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PatternArg {
    Crosshair,
    Checker,
}

impl PatternArg {
    fn kind(self) -> pixelstage_interfaces::launch::PatternKind {
        match self {
            PatternArg::Crosshair => pixelstage_interfaces::launch::PatternKind::Crosshair,
            PatternArg::Checker => pixelstage_interfaces::launch::PatternKind::Checker,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, clap::ValueEnum)]
enum MethodArg {
    Fit,
    Generic,
    Display,
    Paper,
}

impl MethodArg {
    fn method(self) -> vision_cli::Method {
        match self {
            Self::Fit => vision_cli::Method::Fit,
            Self::Generic => vision_cli::Method::Generic,
            Self::Display => vision_cli::Method::Display,
            Self::Paper => vision_cli::Method::Paper,
        }
    }
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ClockArg {
    Lockstep,
    Realtime,
}

/// Entry point of the `pixelstage` executable.
pub fn main_entry() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Service { role } => {
            let f = match role.as_str() {
                "motion" => pixelstage_motion::service::run,
                "camera" => pixelstage_vision::camera::run,
                "locator" => pixelstage_vision::locator::run,
                "supervisor" => pixelstage_supervisor::service::run,
                "sink" => pixelstage_vision::sink::run,
                replay::FEEDER => replay::feeder_main,
                other => {
                    eprintln!("error: unknown service role {other:?} (motion, camera, locator, supervisor, sink)");
                    return ExitCode::from(2);
                }
            };
            pixelstage_node::service_main(f)
        }
        Command::Bench(BenchCommand::Latency(a)) => {
            let r = std::env::current_exe()
                .context("cannot find the pixelstage executable")
                .and_then(|exe| bench_latency::run(&exe, &a));
            match r {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::FloorReceiver {
            transport,
            size,
            n,
            run,
            sock,
        } => {
            ipc::quiet_logs();
            match floor::receiver(&transport, size, n, &run, &sock) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Fuzz {
            target,
            iters,
            seed,
            out,
        } => {
            let targets = target.map_or(fuzz::Target::ALL.to_vec(), |t| vec![t]);
            let mut found = false;
            for t in targets {
                match fuzz::run(t, iters.min(100_000_000), seed, &out) {
                    Ok(r) => {
                        println!(
                            "fuzz {:?}: {} inputs in {:.1} s ({:.0}/s), slowest {:.3} s, {} crashes, {} hangs",
                            r.target,
                            r.execs,
                            r.wall_s,
                            r.execs as f64 / r.wall_s.max(1e-9),
                            r.slowest_s,
                            r.crashes.len(),
                            r.hangs.len()
                        );
                        for (p, msg) in &r.crashes {
                            println!("  crash {}: {msg}", p.display());
                        }
                        for (p, s) in &r.hangs {
                            println!("  hang {}: {s:.2} s", p.display());
                        }
                        found |= !r.crashes.is_empty() || !r.hangs.is_empty();
                    }
                    Err(e) => {
                        eprintln!("error: {e:#}");
                        return ExitCode::FAILURE;
                    }
                }
            }
            if found {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            }
        }
        Command::Burn { seconds } => {
            floor::burn(seconds);
            ExitCode::SUCCESS
        }
        Command::Render {
            pattern,
            x_um,
            y_um,
            theta_deg,
            seed,
            launch,
            out,
        } => {
            let r = vision_cli::load(launch.as_deref(), pattern.kind())
                .and_then(|l| vision_cli::render(&l, x_um, y_um, theta_deg, seed, &out));
            match r {
                Ok(truth) => {
                    println!("{truth}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Locate {
            pattern,
            method,
            launch,
            files,
        } => {
            let r = vision_cli::load(launch.as_deref(), pattern.kind())
                .and_then(|l| vision_cli::locate(&l, method.method(), &files));
            match r {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::FAILURE,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Step(args) => match control_cli::step(&args) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => {
                eprintln!("error: the loop is unstable with these gains and this delay");
                ExitCode::FAILURE
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Swap {
            role,
            with,
            binary,
            args,
            run_id,
        } => {
            let target = match (with, binary) {
                (Some(entry), _) => status::SwapTarget::Entry(entry),
                (None, Some(binary)) => status::SwapTarget::Program { binary, args },
                (None, None) => unreachable!("clap requires one"),
            };
            match status::swap(&role, &target, run_id.as_deref()) {
                Ok(true) => ExitCode::SUCCESS,
                Ok(false) => ExitCode::FAILURE,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Status { run_id, json } => match status::status(run_id.as_deref(), json) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::CompareFeedback { launch, out, quiet } => {
            pixelstage_node::init_logging();
            pixelstage_node::install_termination_handler();
            match compare_feedback(launch, out, quiet) {
                Ok(Outcome::Completed) => ExitCode::SUCCESS,
                Ok(Outcome::Interrupted) => ExitCode::from(130),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Check { file, toolpath } => match check(file, toolpath) {
            Ok(line) => {
                println!("{line}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Replay(args) => {
            pixelstage_node::init_logging();
            pixelstage_node::install_termination_handler();
            let out = std::cell::RefCell::new(PathBuf::new());
            let r = replay::replay(&args, |launch, text, dir| {
                *out.borrow_mut() = dir.to_path_buf();
                let a = RunArgs {
                    out: Some(dir.to_path_buf()),
                    quiet: args.quiet,
                    record: true,
                    // A replayed camera's frames are its output, compared too.
                    record_frames: args.role.contains(&replay::RoleArg::Camera),
                    ..RunArgs::default()
                };
                let name = format!("{} (replay)", args.run_dir.join("launch.toml").display());
                match run_launch(launch, text, name, &a)?.0 {
                    Outcome::Completed => Ok(()),
                    Outcome::Interrupted => bail!("the replay was interrupted"),
                }
            });
            match r {
                Ok(report) => {
                    replay::print(&report, &out.borrow());
                    if report.bit_exact {
                        ExitCode::SUCCESS
                    } else {
                        ExitCode::FAILURE
                    }
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Run(args) => {
            pixelstage_node::init_logging();
            pixelstage_node::install_termination_handler();
            match run(args) {
                Ok(Outcome::Completed) => ExitCode::SUCCESS,
                Ok(Outcome::Interrupted) => ExitCode::from(130),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

/// How `run` ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Completed,
    Interrupted,
}

#[derive(Serialize)]
struct ProcessInfo {
    name: String,
    role: Role,
    pid: u32,
    program: String,
    exit: String,
}

#[derive(Serialize)]
struct Summary {
    run_id: String,
    launch: String,
    status: &'static str,
    /// Why a failed run stopped (a child's exit, a protocol error).
    #[serde(skip_serializing_if = "Option::is_none")]
    cause: Option<String>,
    clock: ClockMode,
    tick_us: u64,
    duration_s: f64,
    ticks_run: u64,
    simulated_s: f64,
    wall_s: f64,
    sim_s_per_wall_s: f64,
    path: String,
    tau_ms: f64,
    processes: Vec<ProcessInfo>,
    measurements_received: u64,
    measurements_rejected: u64,
    /// Setpoints the servo loop dropped (older than the one it held, not finite).
    setpoints_dropped: u64,
    /// Ticks the servo loop ran that are missing from trace.csv (the recorder's
    /// queue overflowed); 0 in a healthy run.
    telemetry_dropped: u64,
    /// Messages each process dropped, per channel ("motion supervisor/setpoint":
    /// count): they failed their checks or went back in sequence or time.
    bad_messages: std::collections::BTreeMap<String, u64>,
    missed_ticks: u64,
    /// Realtime mode: how late the servo loop woke for its ticks.
    tick_jitter: record::Percentiles,
    /// Identified plant models the servo loop adopted (controller = "msp").
    models_adopted: u64,
    /// Processes that exited and were restarted by their policy.
    restarts: Vec<record::RestartEvent>,
    /// Processes replaced by `pixelstage swap`, with the longest gap between the
    /// servo loop's measurements around each (from the request to 1 s after).
    swaps: Vec<record::SwapSummary>,
    tracking_error_um: Tracking,
    /// With a planner other than plain display the commands are the planner's, so
    /// this is the radial error against the desired path itself (true position).
    #[serde(skip_serializing_if = "Option::is_none")]
    tracking_error_vs_path_um: Option<record::ErrStats>,
    final_error_um: [f64; 2],
    /// Realtime runs: latency per series and receiving process ("frames@locator":
    /// publish to receive of the frame channel at the locator; "exposure-to-drive":
    /// frame exposure to the drive command computed from it applied).
    latency: std::collections::BTreeMap<String, latency::Quantiles>,
    /// `--record`: what the record holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    record: Option<RecordInfo>,
    outputs: Vec<String>,
}

/// What a run's record holds (`--record`).
#[derive(Serialize)]
struct RecordInfo {
    /// Entries written (messages and per-tick channel masks).
    entries: u64,
    /// Size of messages.bin, bytes.
    bytes: u64,
    /// Messages missing (gaps in sequence numbers; 0 in lockstep).
    lost: u64,
    /// Frames included.
    frames: bool,
}

fn new_run_id() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let x = (std::process::id() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ t;
    format!("{:08x}", (x ^ (x >> 32)) as u32)
}

/// UTC "YYYYmmdd-HHMMSS" of now.
fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// The launch file `path`, or the built-in `builtin` (the text of `name`): the
/// launch, the file's own text (errors found later, a process's binary, name its
/// lines) and its name.
fn load_file_or(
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
fn check(file: PathBuf, toolpath: Option<PathBuf>) -> Result<String> {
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

fn run(args: RunArgs) -> Result<Outcome> {
    let (launch, text, launch_name) = load_launch(&args)?;
    run_launch(&launch, &text, launch_name, &args).map(|r| r.0)
}

/// Run an experiment already loaded; returns how it ended and the recorded rows.
fn run_launch(
    launch: &Launch,
    text: &str,
    launch_name: String,
    args: &RunArgs,
) -> Result<(Outcome, Vec<record::Row>)> {
    let launch = launch.clone();
    // Validate the whole experiment before anything starts.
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
        None => PathBuf::from("out").join(format!("{}-{run_id}", utc_stamp())),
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
    let record = (args.record || args.record_frames).then_some(args.record_frames);
    let r = run_started(
        &launch,
        &plans,
        &standby,
        &run_id,
        &out,
        launch_name,
        args.quiet,
        record,
    );
    // Whatever happened, the run's iceoryx2 domain goes with it.
    if !matches!(ipc::remove_domain_if_empty(&run_id), Ok(true)) {
        eprintln!("warning: iceoryx2 domain of run {run_id} is not empty after the run");
    }
    r
}

/// The part of a run from the first iceoryx2 resource on.
#[allow(clippy::too_many_arguments)]
fn run_started(
    launch: &Launch,
    plans: &[procs::Plan],
    standby: &[procs::Plan],
    run_id: &str,
    out: &Path,
    launch_name: String,
    quiet: bool,
    record: Option<bool>,
) -> Result<(Outcome, Vec<record::Row>)> {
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
    let mut rec = match Recorder::create(out, launch.total_ticks(), launch.run.duration_s).and_then(
        |mut r| {
            r.run_label = (run_id.to_string(), launch_name.clone());
            r.write_partial()?;
            Ok(r)
        },
    ) {
        Ok(r) => r,
        Err(e) => {
            procs::stop_all(&mut procs, Duration::from_secs(2));
            return Err(e);
        }
    };

    let total = launch.total_ticks();
    let show = !quiet;
    let bar = if show && std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} ticks ({per_sec}, eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(b)
    } else {
        None
    };
    let mut last_pct = 0;
    let mut progress = |k: u64| {
        if let Some(b) = &bar {
            b.set_position(k);
        } else if show && total > 0 {
            let pct = k * 100 / total;
            if pct >= last_pct + 25 {
                last_pct = pct - pct % 25;
                eprintln!("pixelstage: {pct}% ({k}/{total} ticks)");
            }
        }
    };

    let wall0 = Instant::now();
    let logs = out.join("logs");
    let spawn = |plan: &procs::Plan, index, generation, restarts| {
        procs::spawn_one(plan, index, generation, restarts, run_id, &spec_json, &logs)
    };
    let result = master
        .wait_ready(&mut procs)
        .and_then(|_| match launch.run.clock {
            ClockMode::Lockstep => {
                master.run_lockstep(launch, &mut procs, &mut rec, &mut progress, standby, spawn)
            }
            ClockMode::Realtime => {
                master.run_realtime(launch, &mut procs, &mut rec, &mut progress, standby, spawn)
            }
        });
    let wall_s = wall0.elapsed().as_secs_f64();
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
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
    let mut outputs = vec!["trace.csv".to_string(), "summary.json".to_string()];
    if recorded.is_some() {
        outputs.push("record/".to_string());
    }
    if !rec.rows.is_empty() {
        report::plot_path(&rec.rows, &out.join("path.png"))?;
        report::plot_error(&rec.rows, &out.join("error.png"))?;
        outputs.extend(["path.png".to_string(), "error.png".to_string()]);
    }
    let hists = latency::collect(&out.join("logs"))?;
    if !hists.is_empty() {
        let curves: Vec<(&str, &hdrhistogram::Histogram<u64>)> =
            hists.iter().map(|(k, h)| (k.as_str(), h)).collect();
        latency::plot(
            &out.join("latency.png"),
            "latency per channel and chain",
            &curves,
        )?;
        outputs.push("latency.png".to_string());
    }
    let last = rec.rows.last();
    let summary = Summary {
        run_id: run_id.to_string(),
        launch: launch_name,
        status,
        cause,
        clock: launch.run.clock,
        tick_us: launch.run.tick_us,
        duration_s: launch.run.duration_s,
        ticks_run: rec.ticks,
        simulated_s: rec.ticks as f64 * launch.tick_ns() as f64 * 1e-9,
        wall_s,
        sim_s_per_wall_s: rec.ticks as f64 * launch.tick_ns() as f64 * 1e-9 / wall_s,
        path: format!("{:?}", launch.path.kind).to_lowercase(),
        tau_ms: launch.vision.tau_ms,
        processes: procs
            .iter()
            .map(|p| ProcessInfo {
                name: p.plan.entry.name.clone(),
                role: p.plan.entry.role,
                pid: p.child.id(),
                program: p.plan.program.display().to_string(),
                exit: p.exited.map_or("running".to_string(), |s| s.to_string()),
            })
            .collect(),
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
            .map(|sw| record::SwapSummary::of(sw, &rec, launch.tick_ns()))
            .collect(),
        tracking_error_um: rec.tracking,
        tracking_error_vs_path_um: error_vs_path(launch, &rec.rows),
        final_error_um: last.map_or([f64::NAN; 2], |r| {
            [r.cmd[0] - r.truth[0], r.cmd[1] - r.truth[1]]
        }),
        latency: hists
            .iter()
            .map(|(k, h)| (k.clone(), latency::Quantiles::of(h)))
            .collect(),
        record: recorded,
        outputs,
    };
    record::write_atomic(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    print_summary(&summary, out);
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

/// `pixelstage compare-feedback`: the launch file's path on its machine errors, once
/// under encoder feedback and once under vision feedback; errors side by side.
fn compare_feedback(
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
        .unwrap_or_else(|| PathBuf::from("out").join(format!("compare-feedback-{}", utc_stamp())));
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

/// The radial error of the true position against the desired path, when a planner
/// other than plain display set the commands.
fn error_vs_path(launch: &Launch, rows: &[record::Row]) -> Option<record::ErrStats> {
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

/// The messages each process dropped, from the `bad-<process>-<generation>.json`
/// files they leave in `logs` at exit.
fn bad_messages(logs: &Path) -> std::collections::BTreeMap<String, u64> {
    let mut out = std::collections::BTreeMap::new();
    let Ok(rd) = std::fs::read_dir(logs) else {
        return out;
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name
            .strip_prefix("bad-")
            .and_then(|n| n.strip_suffix(".json"))
        else {
            continue;
        };
        let process = stem.rsplit_once('-').map_or(stem, |(p, _)| p).to_string();
        let per: std::collections::BTreeMap<String, u64> = std::fs::read(e.path())
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default();
        for (channel, n) in per {
            *out.entry(format!("{process} {channel}")).or_insert(0) += n;
        }
    }
    out
}

fn print_summary(s: &Summary, out: &Path) {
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

/// The iceoryx2 file prefix of a run (for tools and tests that check for leftovers).
pub fn domain_prefix(run_id: &str) -> String {
    names::domain_prefix(run_id)
}
