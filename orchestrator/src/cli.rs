//! The `pixelstage` command line: its subcommands and their arguments, each
//! handed to the module that does the work.

use std::cell::RefCell;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use pixelstage_interfaces::launch::Role;

use crate::{agent, bench_latency, control_cli, fuzz, replay, run, status, vision_cli};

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
        /// Seed of the mutations (any number; a run is reproducible from it).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Folder for crashing or hanging inputs.
        #[arg(long, default_value = "out/fuzz")]
        out: PathBuf,
    },
    /// Run an experiment: start every process of the launch file, drive the clock,
    /// record trace.csv, summary.json and plots into the output folder.
    Run(run::RunArgs),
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
        /// Target rotation, deg.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        theta_deg: f64,
        /// Noise seed (any number); default: none, a noise-free frame.
        #[arg(long)]
        seed: Option<u64>,
        /// Launch file for [display] and [camera]; default: the built-in one.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Show the launch file's target at one position on the real LCD: a full-screen
    /// window at the screen's native resolution (for setting up a bench; a
    /// pixelstage built with `--features window`). Esc or closing it ends it.
    Lcd {
        /// Target position on the LCD, um (LCD pixel (0, 0) is the screen's centre).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        x_um: f64,
        /// Target position on the LCD, um (y up).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        y_um: f64,
        /// How long to show it, s (0.01 to 1e6); default: until it is closed.
        #[arg(long)]
        seconds: Option<f64>,
        /// Launch file for [display]; default: the built-in one.
        #[arg(long)]
        launch: Option<PathBuf>,
    },
    /// Locate the target in PNG frames; one JSON object per line per file. A frame
    /// without a target is a status of its line (`not_found`, `low_contrast`, ...);
    /// the exit status is 1 only when a file cannot be read.
    Locate {
        /// Target pattern: auto (a crosshair, else a checker: the first that is
        /// found), crosshair or checker.
        #[arg(long, value_enum, default_value = "auto")]
        pattern: LocatePatternArg,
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
        /// Output folder; default: out/compare-feedback-<date>-<time>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print no progress.
        #[arg(long, short)]
        quiet: bool,
    },
    /// The runs going on this machine: their processes and the servo loop's latest
    /// telemetry, read from their iceoryx2 services (works from any terminal).
    Status {
        /// Only this run; default: every run going.
        #[arg(long)]
        run_id: Option<String>,
        /// One JSON object per run.
        #[arg(long)]
        json: bool,
    },
    /// Replace the running process of ROLE by a `[[standby]]` entry of the launch
    /// file, without stopping the rest (in both clocks; in lockstep between two
    /// ticks): start it, let it attach, hand over, stop the old one.
    Swap {
        /// motion | camera | locator | supervisor
        role: String,
        /// The standby entry's name (required unless --binary is given).
        #[arg(
            long = "with",
            required_unless_present = "binary",
            conflicts_with = "binary"
        )]
        with: Option<String>,
        /// Instead of a standby entry: this program (or "builtin"), with the running
        /// process's launch entry otherwise (required unless --with is given).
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
    /// A live view of a running run in the terminal: its processes (generation,
    /// restarts, rate, latency), the servo loop's counters and watchdog, and plots
    /// of the tracking error and the positions. Keys: p pause, n next run, q quit.
    Top(crate::top::TopArgs),
    /// Identify each axis's plant from a recorded run (the paper's Fig. 13): fits
    /// Eq. 12's third-order form to the drive and the position of every tick, with
    /// and without an imposed integrator; prints the coefficients, poles,
    /// continuous parameters and fit, writes identify.json and identify.png. Record
    /// such a run with `pixelstage run --launch identify`.
    Identify(crate::identify::IdentifyArgs),
    /// Run the paper's experiments in the paper's own settings (lockstep and
    /// in-process, a few minutes) and write a reproduction report: for each table
    /// and figure the paper's value, ours, the difference, the plot, the command and
    /// a verdict (report.html, report.json, report.md).
    Paper(crate::paper::PaperArgs),
    /// A parameter study: the cross product of `--vary section.key=v1,v2,...` (and
    /// `--seeds K`) as lockstep runs, `--jobs N` at a time, each point's summary kept
    /// in OUT/points, a table (sweep.csv, sweep.json) and plots of the tracking
    /// error against each varied parameter; resumes a sweep left unfinished in OUT.
    Sweep(crate::sweep::SweepArgs),
    /// Print a shell's completion script for pixelstage (to source, or to put in
    /// the shell's completion folder).
    Completions {
        /// bash | zsh | fish | elvish | powershell
        shell: clap_complete::Shell,
    },
    /// Write the man pages of pixelstage and of each subcommand (troff) into DIR.
    Man {
        /// Output folder (created).
        #[arg(long, default_value = "target/man")]
        out: PathBuf,
    },
    /// Print each message of a channel of a running run as a JSON line (frames:
    /// their header; --save DIR writes them as PNGs).
    Echo(crate::echo::ChannelArgs),
    /// Print the rate of a channel of a running run and the spread of the intervals
    /// between its messages, once a second.
    Hz(crate::echo::ChannelArgs),
    /// Print the processes of a launch file by host and the channels between them
    /// (publisher -> subscribers, marked where they cross hosts); `--mermaid`: a
    /// Mermaid flowchart for docs.
    Graph {
        /// The launch file; default: the built-in one.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// Print a Mermaid flowchart instead of text.
        #[arg(long)]
        mermaid: bool,
    },
    /// The launch files built into pixelstage: `launch list`, `launch show NAME`
    /// (`--write DIR`: the file and the toolpaths it names, to edit and run). Every
    /// `--launch` also takes a built-in's NAME.
    #[command(subcommand)]
    Launch(LaunchCommand),
    /// Write RUN_DIR/report.html: one self-contained page (every image inlined) with
    /// the run's summary, its plots, a few camera frames with the located target
    /// drawn on them, and its launch file. Every run writes it at its end.
    Report {
        /// The run's folder (out/latest for the newest).
        run_dir: PathBuf,
    },
    /// Plan a toolpath (G-code .nc/.ngc/.gcode or CSV) as `run --toolpath` would,
    /// without running: writes the path and its feed profile as plan.png, the
    /// samples as plan.csv, and prints its duration, length and top speed.
    Plan {
        /// The toolpath.
        file: PathBuf,
        /// Launch file whose [path] settings (acceleration, display travel) apply;
        /// default: the built-in one.
        #[arg(long)]
        launch: Option<PathBuf>,
        /// Override a field, as `run --set section.key=value` (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        set: Vec<String>,
        /// Output folder; default: out/plan-<file stem>.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Validate a launch file without running it: its fields, its path (or
    /// --toolpath), its programs and frame folders; prints what it would run.
    Check {
        /// The launch file.
        file: PathBuf,
        /// A toolpath to check with it, as `run --toolpath` would run it; default:
        /// the launch file's [path].
        #[arg(long)]
        toolpath: Option<PathBuf>,
        /// Override a field, as `run --set section.key=value` (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        set: Vec<String>,
    },
    /// Run some of a recorded run's processes again against the recorded messages
    /// of the others (lockstep) and check they publish the same, bit for bit: prints
    /// each channel and the first difference, exits 1 when the replay diverged.
    Replay(replay::ReplayArgs),
    /// Serve a host of a multi-host launch file until Ctrl-C or SIGTERM: start and
    /// stop the host's processes for the orchestrator, in the host's own iceoryx2
    /// domain, and bridge the channels that cross hosts over zenoh.
    Agent {
        /// The host's name, as the launch file's [[host]] table names it.
        #[arg(long)]
        host: String,
        /// zenoh endpoint to listen on (default tcp/0.0.0.0:7447 when --connect is
        /// not given either).
        #[arg(long)]
        listen: Option<String>,
        /// zenoh endpoint to connect to (the orchestrator's or another agent's);
        /// default: none, only listen.
        #[arg(long)]
        connect: Option<String>,
    },
    /// Run one service in this process (used by `run` for builtin processes).
    #[command(hide = true)]
    Service {
        /// motion | camera | locator | supervisor | sink | lcd | replay-feeder
        #[arg(value_parser = parse_service)]
        role: Service,
    },
}

/// `pixelstage launch ...`.
#[derive(Debug, Subcommand)]
enum LaunchCommand {
    /// Each built-in launch file's name and what it runs.
    List,
    /// Print a built-in launch file (or write it out).
    Show {
        /// Its name (`launch list`).
        name: String,
        /// Write it, and the toolpath files it names, into this folder instead
        /// (nothing is overwritten); default: print it.
        #[arg(long, value_name = "DIR")]
        write: Option<PathBuf>,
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

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum LocatePatternArg {
    Auto,
    Crosshair,
    Checker,
}

impl LocatePatternArg {
    /// The patterns to try, in order.
    fn kinds(self) -> Vec<pixelstage_interfaces::launch::PatternKind> {
        use pixelstage_interfaces::launch::PatternKind;
        match self {
            Self::Auto => vec![PatternKind::Crosshair, PatternKind::Checker],
            Self::Crosshair => vec![PatternKind::Crosshair],
            Self::Checker => vec![PatternKind::Checker],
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

/// What `service` runs: a role's service, or the replay's feeder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Service {
    /// The service of a launch-file role.
    Role(Role),
    /// The feeder of `pixelstage replay` (publishes the recorded messages).
    ReplayFeeder,
}

fn parse_service(s: &str) -> Result<Service, String> {
    if s == replay::FEEDER {
        return Ok(Service::ReplayFeeder);
    }
    s.parse::<Role>().map(Service::Role)
}

/// Write pixelstage.1 and pixelstage-SUB.1 for each visible subcommand (and their
/// subcommands) into `out`; returns how many.
fn write_man(out: &std::path::Path) -> anyhow::Result<usize> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let cmd = <Cli as clap::CommandFactory>::command();
    let mut stack = vec![(String::from("pixelstage"), cmd)];
    let mut n = 0;
    while let Some((name, c)) = stack.pop() {
        let c = c.name(name.clone());
        for sub in c.get_subcommands().filter(|s| !s.is_hide_set()) {
            stack.push((format!("{name}-{}", sub.get_name()), sub.clone()));
        }
        let mut page = Vec::new();
        clap_mangen::Man::new(c)
            .render(&mut page)
            .with_context(|| format!("render the man page of {name}"))?;
        let file = out.join(format!("{name}.1"));
        std::fs::write(&file, page).with_context(|| format!("cannot write {}", file.display()))?;
        n += 1;
    }
    Ok(n)
}

/// Entry point of the `pixelstage` executable.
pub fn main_entry() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Service { role } => {
            let f = match role {
                Service::Role(Role::Motion) => pixelstage_motion::service::run,
                Service::Role(Role::Camera) => pixelstage_vision::camera::run,
                Service::Role(Role::Locator) => pixelstage_vision::locator::run,
                Service::Role(Role::Supervisor) => pixelstage_supervisor::service::run,
                Service::Role(Role::Sink) => pixelstage_vision::sink::run,
                Service::Role(Role::Lcd) => pixelstage_vision::lcd::run,
                Service::ReplayFeeder => replay::feeder_main,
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
        Command::Lcd {
            x_um,
            y_um,
            seconds,
            launch,
        } => match vision_cli::show_on_lcd(launch.as_deref(), x_um, y_um, seconds) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Locate {
            pattern,
            method,
            launch,
            files,
        } => {
            let r = pattern
                .kinds()
                .into_iter()
                .map(|k| vision_cli::load(launch.as_deref(), k))
                .collect::<anyhow::Result<Vec<_>>>()
                .and_then(|ls| vision_cli::locate(&ls, method.method(), &files));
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
            match run::compare_feedback(launch, out, quiet) {
                Ok(run::Outcome::Completed) => ExitCode::SUCCESS,
                Ok(run::Outcome::Interrupted) => ExitCode::from(130),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Identify(a) => match crate::identify::identify(&a) {
            Ok((res, dest)) => {
                print!("{}", crate::identify::describe(&res));
                println!(
                    "wrote {0}/identify.json and {0}/identify.png",
                    dest.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Sweep(a) => match crate::sweep::sweep(&a) {
            Ok((dir, figs)) => {
                print!("{}", crate::sweep::describe(&a.vary, &figs));
                let failed = figs.iter().filter(|f| f.status != "ok").count();
                let ran = figs.iter().filter(|f| f.ran).count();
                println!(
                    "{} runs ({ran} run now, {} done before, {failed} failed); wrote {}/sweep.csv, sweep.json, the plots and points/",
                    figs.len(),
                    figs.len() - ran,
                    dir.display()
                );
                if failed == 0 {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                }
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Paper(a) => match crate::paper::paper(&a) {
            Ok((ex, dir)) => {
                for e in &ex {
                    println!("{:<48} {}", e.name, e.difference);
                }
                println!(
                    "wrote {0}/report.html, report.json, report.md",
                    dir.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Top(a) => match crate::top::top(&a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Completions { shell } => {
            let mut cmd = <Cli as clap::CommandFactory>::command();
            clap_complete::generate(shell, &mut cmd, "pixelstage", &mut std::io::stdout());
            ExitCode::SUCCESS
        }
        Command::Man { out } => match write_man(&out) {
            Ok(n) => {
                println!("wrote {n} man pages into {}", out.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Echo(a) => match crate::echo::echo(&a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Hz(a) => match crate::echo::hz(&a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Graph { launch, mermaid } => {
            match vision_cli::launch_or_builtin(launch.as_deref()) {
                Ok(l) => {
                    print!(
                        "{}",
                        if mermaid {
                            crate::graph::mermaid(&l)
                        } else {
                            crate::graph::text(&l)
                        }
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Launch(LaunchCommand::List) => {
            print!("{}", crate::builtin::list());
            ExitCode::SUCCESS
        }
        Command::Launch(LaunchCommand::Show { name, write }) => {
            match crate::builtin::show(&name, write.as_deref()) {
                Ok(text) => {
                    print!("{text}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Plan {
            file,
            launch,
            set,
            out,
        } => match crate::plan_cli::plan(&file, launch, set, out) {
            Ok(p) => {
                println!(
                    "{}: {:.3} s, {:.3} mm, top speed {:.3} mm/s, still {:.3} s; wrote {}/plan.png and plan.csv",
                    file.display(),
                    p.duration_s,
                    p.length_mm,
                    p.top_speed_mm_s,
                    p.still_s,
                    p.out.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Report { run_dir } => match crate::report_html::write(&run_dir, None) {
            Ok(m) => {
                println!(
                    "wrote {} ({} images, {:.0} kB)",
                    m.file.display(),
                    m.images,
                    m.bytes as f64 / 1024.0
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Check {
            file,
            toolpath,
            set,
        } => match run::check(file, toolpath, set) {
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
            let out = RefCell::new(PathBuf::new());
            let r = replay::replay(&args, |launch, text, dir| {
                *out.borrow_mut() = dir.to_path_buf();
                let a = run::RunArgs {
                    out: Some(dir.to_path_buf()),
                    quiet: args.quiet,
                    record: true,
                    // A replayed camera's frames are its output, compared too.
                    record_frames: args.role.contains(&Role::Camera),
                    ..run::RunArgs::default()
                };
                let name = format!("{} (replay)", args.run_dir.join("launch.toml").display());
                match run::run_launch(launch, text, name, &a)?.0 {
                    run::Outcome::Completed => Ok(()),
                    run::Outcome::Interrupted => bail!("the replay was interrupted"),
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
        Command::Agent {
            host,
            listen,
            connect,
        } => {
            pixelstage_node::init_logging();
            pixelstage_node::install_termination_handler();
            match agent::serve(&host, listen, connect) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Run(args) => {
            pixelstage_node::init_logging();
            pixelstage_node::install_termination_handler();
            match run::run(args) {
                Ok(run::Outcome::Completed) => ExitCode::SUCCESS,
                Ok(run::Outcome::Interrupted) => ExitCode::from(130),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::builder::ValueParser;
    use clap::CommandFactory;

    /// Units an option's help may name (a word of its own, or in parentheses).
    const UNITS: &[&str] = &[
        "s", "ms", "us", "ns", "um", "mm", "Hz", "deg", "px", "V", "%", "bytes", "kB", "MB",
        "inputs", "runs", "messages", "frames", "samples", "seconds", "count", "rad", "min",
        "ratio", "number", "nm", "pm",
    ];

    fn numeric(p: &ValueParser) -> bool {
        use std::any::TypeId;
        let id = p.type_id();
        [
            TypeId::of::<f64>(),
            TypeId::of::<u64>(),
            TypeId::of::<u32>(),
            TypeId::of::<usize>(),
            TypeId::of::<i64>(),
        ]
        .iter()
        .any(|t| id == *t)
    }

    fn names_a_unit(help: &str) -> bool {
        let words: Vec<&str> = help
            .split(|c: char| c.is_whitespace() || matches!(c, '(' | ')' | ',' | ';' | '.' | ':'))
            .filter(|w| !w.is_empty())
            .collect();
        UNITS.iter().any(|u| words.contains(u)) || help.contains("um/s") || help.contains("per ")
    }

    #[test]
    fn every_option_gives_its_default_and_every_number_its_unit() {
        let mut missing = Vec::new();
        let mut stack = vec![("pixelstage".to_string(), Cli::command())];
        while let Some((name, c)) = stack.pop() {
            for sub in c.get_subcommands().filter(|s| !s.is_hide_set()) {
                stack.push((format!("{name} {}", sub.get_name()), sub.clone()));
            }
            for a in c.get_arguments() {
                let id = a.get_id().as_str();
                let flag = matches!(
                    a.get_action(),
                    clap::ArgAction::SetTrue
                        | clap::ArgAction::SetFalse
                        | clap::ArgAction::Count
                        | clap::ArgAction::Help
                        | clap::ArgAction::Version
                );
                if flag {
                    continue;
                }
                let help = a.get_help().map(|h| h.to_string()).unwrap_or_default();
                let optional = !a.is_required_set() && !a.is_positional();
                let many = matches!(a.get_action(), clap::ArgAction::Append);
                let has_default = !a.get_default_values().is_empty()
                    || help.contains("default")
                    || help.contains("Default")
                    || help.contains("required unless");
                if optional && !many && !has_default && !a.is_positional() {
                    missing.push(format!("{name} --{id}: no default given: {help:?}"));
                }
                if numeric(a.get_value_parser()) && !names_a_unit(&help) {
                    missing.push(format!(
                        "{name} --{id}: a number without its unit: {help:?}"
                    ));
                }
            }
        }
        assert!(
            missing.is_empty(),
            "{} options:\n{}",
            missing.len(),
            missing.join("\n")
        );
    }
}
