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
use crate::{bridge, procs, report, secure, tap};

/// Arguments of `pixelstage run`.
#[derive(Debug, Default, clap::Args)]
pub struct RunArgs {
    /// Launch file (TOML); default: the built-in deploy/sim.toml.
    #[arg(long)]
    pub launch: Option<PathBuf>,
    /// Override run.duration_s, s; default: the launch file's.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output folder; default: out/<date>-<time>-<run id> (and out/latest points to it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override run.clock; default: the launch file's.
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    /// Run the launch file's experiment on this toolpath: G-code (.nc, .ngc, .gcode)
    /// or CSV (.csv: t_s,x_mm,y_mm or x_mm,y_mm at the path's feed rate); validated
    /// whole before any process starts; default: the launch file's [path].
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
    /// Start an agent for every [[host]] here (each in its own iceoryx2 domain,
    /// joined only by zenoh): for launch files whose hosts all have local endpoints.
    #[arg(long)]
    pub spawn_agents: bool,
    /// Override one field of the launch file: `section.key=value` (a TOML value;
    /// a bare word is taken as a string), repeatable, validated like the file. The
    /// run folder's launch.toml is the effective file.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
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

/// "YYYYmmdd-HHMMSS" of now in the machine's time zone (`TZ`, else
/// /etc/localtime; UTC when neither names one): the name of an output folder.
pub(crate) fn stamp_now() -> String {
    stamp_of(jiff::Timestamp::now(), &jiff::tz::TimeZone::system())
}

/// "YYYYmmdd-HHMMSS" of `t` in zone `tz`.
fn stamp_of(t: jiff::Timestamp, tz: &jiff::tz::TimeZone) -> String {
    t.to_zoned_datetime(tz.clone())
        .strftime("%Y%m%d-%H%M%S")
        .to_string()
}

/// The launch file `path`, or the built-in `builtin` (the text of `name`): the
/// launch, the file's own text (errors found later, a process's binary, name its
/// lines) and its name.
pub(crate) fn load_file_or(
    path: Option<&Path>,
    builtin: &str,
    name: &str,
) -> Result<(Launch, String, String)> {
    if let Some(b) = path.map(crate::builtin::resolve).transpose()?.flatten() {
        return Ok((b.launch()?, b.text.to_string(), b.label()));
    }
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

/// Most `--set` overrides on one command line.
pub const MAX_SETS: usize = 64;

/// `launch` with the `--set section.key=value` overrides: the new launch, validated
/// like a file, and its effective text. Errors name the override.
pub fn with_overrides(launch: &Launch, sets: &[String], name: &str) -> Result<(Launch, String)> {
    if sets.len() > MAX_SETS {
        bail!("{} --set overrides: at most {MAX_SETS}", sets.len());
    }
    let mut doc = toml::Table::try_from(launch).context("the launch file as TOML")?;
    for s in sets {
        let shown = pixelstage_supervisor::path::clip(s);
        let Some((key, value)) = s.split_once('=') else {
            bail!("--set {shown}: not section.key=value");
        };
        let Some((section, field)) = key.trim().split_once('.') else {
            bail!("--set {shown}: the key must be section.key (for example vision.tau_ms)");
        };
        let value = value.trim();
        // A TOML value (number, boolean, string in quotes, array, inline table);
        // anything else is a bare string (clock=realtime).
        let v = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        let Some(toml::Value::Table(t)) = doc.get_mut(section) else {
            bail!("--set {shown}: there is no section [{section}] to set a field of");
        };
        t.insert(field.to_string(), v);
    }
    let text = format!(
        "# {name} with --set {}\n{}",
        sets.join(" --set "),
        toml::to_string(&doc).context("the overridden launch file as TOML")?
    );
    let l = Launch::parse(&text, "the launch file with --set")
        .map_err(|e| anyhow::anyhow!("--set {}: {e}", sets.join(" --set ")))?;
    Ok((l, text))
}

pub(crate) fn load_launch(args: &RunArgs) -> Result<(Launch, String, String)> {
    let (mut launch, mut text, mut name) = load_file_or(
        args.launch.as_deref(),
        Launch::DEFAULT_TEXT,
        "deploy/sim.toml",
    )?;
    if !args.set.is_empty() {
        (launch, text) = with_overrides(&launch, &args.set, &name)?;
        // Later errors name lines of the effective text (the run folder's
        // launch.toml), not of the file.
        name = format!("{name} with --set {}", args.set.join(" --set "));
    }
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
pub fn check(file: PathBuf, toolpath: Option<PathBuf>, set: Vec<String>) -> Result<String> {
    let args = RunArgs {
        launch: Some(file),
        toolpath,
        set,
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
    let record = (args.record || args.record_frames).then_some(args.record_frames);
    let routes = if remote.is_empty() {
        if args.spawn_agents {
            bail!("{launch_name}: --spawn-agents: the launch file puts no process on a [[host]]");
        }
        None
    } else {
        if let Some(p) = launch.standby.iter().find(|p| p.host.is_some()) {
            bail!(
                "{launch_name}: [[standby]] {:?}: a standby on another host cannot be swapped in yet (issue 15); put it on the orchestrator's host",
                p.name
            );
        }
        if args.spawn_agents {
            for (h, e) in &remote {
                if !local_endpoint(e) {
                    bail!("{launch_name}: --spawn-agents: host {h}'s endpoint {e} is not on this machine (use 127.0.0.1, localhost or [::1])");
                }
            }
        }
        Some(bridge::Routes::of(&launch, record).with_context(|| launch_name.clone())?)
    };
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
    // Agents started elsewhere are reached before anything is written.
    let (routes, pending) = match routes {
        Some(r) if !args.spawn_agents => (
            None,
            Some(
                connect(&run_id, &remote, crate::agent::REACH_TIMEOUT, r)
                    .with_context(|| launch_name.clone())?,
            ),
        ),
        r => (r, None),
    };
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
        Some(p) if args.set.is_empty() && text.contains("extends") => {
            match crate::builtin::resolve(p)? {
                Some(_) => toml::to_string(&launch).context("the built-in launch file as TOML")?,
                None => Launch::load_with_text(p)?.1,
            }
        }
        _ => text.to_string(),
    };
    std::fs::write(out.join("launch.toml"), saved)?;

    ipc::quiet_logs();
    // --spawn-agents: the agents start here (their logs in the run's folder).
    let mut agents = Agents(Vec::new());
    let hosts = match (routes, pending) {
        (Some(routes), None) => {
            agents = spawn_agents(&remote, &out.join("logs"))?;
            Some(connect(&run_id, &remote, SPAWNED_REACH_TIMEOUT, routes)?)
        }
        (_, hosts) => hosts,
    };
    let r = Prepared {
        launch: &launch,
        plans,
        standby,
        run_id: run_id.clone(),
        out,
        launch_name,
        quiet: args.quiet,
        record,
        hosts,
    }
    .start();
    drop(agents);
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
    /// A run over hosts: their agents and the channels' routes.
    hosts: Option<Hosts>,
}

/// The hosts of a run split over hosts.
struct Hosts {
    client: std::sync::Arc<crate::agent::Client>,
    routes: bridge::Routes,
}

impl Hosts {
    /// The hub's bridge, then each host's (before any process starts, so that every
    /// channel has its subscribers).
    fn open(&self, launch: &Launch, run_id: &str) -> Result<bridge::Bridge> {
        let paths = |v: Vec<names::Channel>| v.into_iter().map(|c| c.path().to_string()).collect();
        let lockstep = launch.run.clock == ClockMode::Lockstep;
        // 16-bit frames at most.
        let frame_bytes = launch.camera.width as usize * launch.camera.height as usize * 2;
        let slots_of = |h: Option<&str>| -> Vec<(String, usize)> {
            launch
                .processes
                .iter()
                .enumerate()
                .filter(|(_, p)| match h {
                    Some(h) => p.host.as_deref() == Some(h),
                    None => p.host.is_some(),
                })
                .map(|(i, p)| (p.host.clone().unwrap_or_default(), i))
                .collect()
        };
        let hub = bridge::Side {
            run_id: run_id.to_string(),
            domain: run_id.to_string(),
            host: bridge::HUB.to_string(),
            lockstep,
            outs: paths(self.routes.outs(bridge::HUB)),
            ins: paths(self.routes.ins(bridge::HUB)),
            slots: slots_of(None),
            offset_ns: 0,
            offsets: self.client.offsets.clone(),
            frame_bytes,
        };
        let b = bridge::Bridge::start(self.client.session(), hub)?;
        for (h, off) in &self.client.offsets {
            let side = bridge::Side {
                run_id: run_id.to_string(),
                domain: format!("{run_id}-{h}"),
                host: h.clone(),
                lockstep,
                outs: paths(self.routes.outs(h)),
                ins: paths(self.routes.ins(h)),
                slots: slots_of(Some(h)),
                offset_ns: *off,
                offsets: Vec::new(),
                frame_bytes,
            };
            self.client
                .request(h, "open", serde_json::to_vec(&side)?)
                .with_context(|| format!("host {h}: cannot open the run's bridge"))?;
        }
        Ok(b)
    }
}

/// Reach the agents of `remote` for run `run_id`.
fn connect(
    run_id: &str,
    remote: &[(String, String)],
    within: Duration,
    routes: bridge::Routes,
) -> Result<Hosts> {
    Ok(Hosts {
        client: std::sync::Arc::new(crate::agent::Client::connect(run_id, remote, within)?),
        routes,
    })
}

/// How long `--spawn-agents` waits for the agents it started to answer.
const SPAWNED_REACH_TIMEOUT: Duration = Duration::from_secs(15);

/// An endpoint on this machine.
fn local_endpoint(e: &str) -> bool {
    let addr = e
        .split_once('/')
        .map(|(_, a)| a)
        .and_then(|a| a.rsplit_once(':'))
        .map(|(a, _)| a)
        .unwrap_or("");
    addr == "localhost"
        || addr == "[::1]"
        || addr
            .parse::<std::net::Ipv4Addr>()
            .is_ok_and(|a| a.is_loopback())
}

/// The agents `--spawn-agents` started: stopped (SIGTERM, then SIGKILL) when dropped.
struct Agents(Vec<std::process::Child>);

impl Drop for Agents {
    fn drop(&mut self) {
        for c in &self.0 {
            // SAFETY: kill has no memory preconditions; the pid is our child's.
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        }
        let t0 = Instant::now();
        for c in &mut self.0 {
            while matches!(c.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `--spawn-agents`: one agent per host, each listening on its endpoint, its log in
/// `logs`.
fn spawn_agents(hosts: &[(String, String)], logs: &Path) -> Result<Agents> {
    use std::os::unix::process::CommandExt;
    std::fs::create_dir_all(logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let me = std::env::current_exe().context("cannot find the pixelstage executable")?;
    let mut agents = Agents(Vec::new());
    for (h, e) in hosts {
        let log = logs.join(format!("agent-{h}.log"));
        let f = std::fs::File::create(&log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        let mut cmd = std::process::Command::new(&me);
        cmd.args(["agent", "--host", h, "--listen", e])
            .stdin(std::process::Stdio::null())
            .stdout(f.try_clone()?)
            .stderr(f);
        // SAFETY: the closure only makes async-signal-safe system calls.
        unsafe {
            cmd.pre_exec(|| {
                libc::setpgid(0, 0);
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        agents.0.push(
            cmd.spawn()
                .with_context(|| format!("cannot start the agent of host {h}"))?,
        );
    }
    Ok(agents)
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
            hosts,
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
        // A few frames for the report (not where the frames stay on another host).
        let frames_here = hosts.is_none() || launch.run.frames_cross_hosts;
        if frames_here {
            match crate::snapshot::Snapshots::new(master.node(), run_id, launch.run.duration_s) {
                Ok(s) => master.snapshots = Some(s),
                Err(e) => eprintln!("warning: the report will show no frames: {e:#}"),
            }
        }
        // The node management segment iceoryx2 made is everyone's; make it ours alone.
        secure::restrict_domain_files(&names::domain_prefix(run_id))?;
        // Over hosts: the bridges first, then the processes (some through agents).
        let hub_bridge = match &hosts {
            Some(h) => {
                let b = h.open(launch, run_id);
                if b.is_err() {
                    h.client.close_all();
                }
                crate::agent::install(Some(h.client.clone()));
                Some(b?)
            }
            None => None,
        };
        let close_hosts = |hub_bridge: Option<bridge::Bridge>| {
            if let Some(h) = &hosts {
                h.client.close_all();
            }
            if let Some(b) = hub_bridge {
                if let Err(e) = b.stop() {
                    eprintln!("warning: the orchestrator's bridge: {e:#}");
                }
            }
            crate::agent::install(None);
        };
        let mut procs = match procs::spawn_all(plans, run_id, &spec_json, &out.join("logs")) {
            Ok(p) => p,
            Err(e) => {
                close_hosts(hub_bridge);
                return Err(e);
            }
        };
        let mut rec = match Recorder::create(out, launch.total_ticks(), launch.run.duration_s)
            .and_then(|mut r| {
                r.run_label = (run_id.to_string(), launch_name.clone());
                r.write_partial()?;
                Ok(r)
            }) {
            Ok(r) => r,
            Err(e) => {
                procs::stop_all(&mut procs, Duration::from_secs(2));
                close_hosts(hub_bridge);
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
        tracing::debug!("stopping the processes");
        master.stop_workers(&mut procs);
        procs::stop_all(&mut procs, Duration::from_secs(5));
        tracing::debug!("processes stopped");
        let lost = hosts.as_ref().map(|h| h.client.lost()).unwrap_or_default();
        let host_info = hosts
            .as_ref()
            .map(|h| h.client.host_info())
            .unwrap_or_default();
        close_hosts(hub_bridge);
        tracing::debug!("hosts closed");
        // A link that went is the cause, whatever the clock saw of it.
        let result = match result {
            Err(e) if !lost.is_empty() => {
                Err(e.context(format!("the link to host(s) {} was lost", lost.join(", "))))
            }
            r => r,
        };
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
        let snapshots = master.snapshots.take();
        drop(master);
        if let Some(s) = snapshots {
            if let Err(e) = s.write(out) {
                eprintln!("warning: the report's frames: {e:#}");
            }
        }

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
            hosts: host_info,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_folders_are_named_in_local_time() {
        let t: jiff::Timestamp = "2026-12-17T23:30:05Z".parse().unwrap();
        let tokyo = jiff::tz::TimeZone::fixed(jiff::tz::offset(9));
        assert_eq!(stamp_of(t, &tokyo), "20261218-083005");
        assert_eq!(stamp_of(t, &jiff::tz::TimeZone::UTC), "20261217-233005");
        // A named zone from the system's database, across a date line.
        if let Ok(la) = jiff::tz::TimeZone::get("America/Los_Angeles") {
            assert_eq!(stamp_of(t, &la), "20261217-153005");
        }
    }
}
