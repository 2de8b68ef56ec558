//! Starting, watching and stopping the service processes.
//!
//! Each child gets its own process group (so a Ctrl-C in the terminal reaches only the
//! orchestrator, which then stops the children in order) and a parent-death signal
//! (so that if the orchestrator is killed outright, the children get SIGTERM, exit
//! cleanly and remove what the orchestrator left in shared memory).

use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::{find_line, Launch, ProcessEntry, Role, BUILTIN};
use pixelstage_interfaces::names;

/// How to start one process (sent as JSON to the agent of its host).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Plan {
    /// Its launch entry.
    pub entry: ProcessEntry,
    /// The program.
    pub program: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
    /// The launch as it sees it (with its `set` tables), as JSON; none: the run's.
    pub spec_json: Option<String>,
}

/// Resolve every process's program before anything starts; a missing binary is an
/// error naming the launch file's line.
pub fn plan(launch: &Launch, launch_text: &str, launch_name: &str) -> Result<Vec<Plan>> {
    plan_table(
        launch,
        &launch.processes,
        "process",
        launch_text,
        launch_name,
    )
}

/// Resolve the `[[standby]]` entries' programs (before anything starts).
pub fn plan_standby(launch: &Launch, launch_text: &str, launch_name: &str) -> Result<Vec<Plan>> {
    plan_table(launch, &launch.standby, "standby", launch_text, launch_name)
}

fn plan_table(
    launch: &Launch,
    entries: &[ProcessEntry],
    table: &str,
    launch_text: &str,
    launch_name: &str,
) -> Result<Vec<Plan>> {
    let me = std::env::current_exe().context("cannot find the pixelstage executable")?;
    let mut plans = Vec::new();
    for (i, p) in entries.iter().enumerate() {
        let (program, mut args) = if p.binary == BUILTIN {
            (
                me.clone(),
                vec!["service".to_string(), p.role.as_str().to_string()],
            )
        } else {
            match resolve_binary(&p.binary) {
                Some(path) => {
                    if let Some(why) = not_allowed(&path, &launch.run.allow_programs) {
                        let line = nth_table_line(launch_text, table, i, "binary");
                        bail!(
                            "{launch_name}:{line}: {table}.binary = {:?} (process {:?}): {why}",
                            p.binary,
                            p.name
                        );
                    }
                    (path, Vec::new())
                }
                None => {
                    let line = nth_table_line(launch_text, table, i, "binary");
                    bail!(
                        "{launch_name}:{line}: {table}.binary = {:?} (process {:?}): no such executable file",
                        p.binary,
                        p.name
                    );
                }
            }
        };
        args.extend(p.args.iter().cloned());
        let own = launch.for_process(p).map_err(|e| {
            let line = nth_table_line(launch_text, table, i, "set");
            anyhow::anyhow!("{launch_name}:{line}: {table} {:?}: {e}", p.name)
        })?;
        if let (Role::Camera, Some(dir)) = (p.role, &own.camera.replay) {
            // The recording is read whole before anything starts.
            let c = &own.camera;
            pixelstage_vision::png::read_recording(dir, c.width as usize, c.height as usize)
                .with_context(|| format!("{launch_name}: {table} {:?}", p.name))?;
        }
        let spec_json = if p.set.is_empty() {
            None
        } else {
            Some(serde_json::to_string(&own)?)
        };
        plans.push(Plan {
            entry: p.clone(),
            program,
            args,
            spec_json,
        });
    }
    Ok(plans)
}

/// Line of `key` in the `i`-th `[[process]]` table (0 if not found).
fn nth_table_line(text: &str, table: &str, i: usize, key: &str) -> usize {
    let mut seen = 0;
    let mut start = 0;
    let header = format!("[[{table}]]");
    for (n, l) in text.lines().enumerate() {
        if l.trim() == header {
            if seen == i {
                start = n;
                break;
            }
            seen += 1;
        }
    }
    let tail: String = text.lines().skip(start).collect::<Vec<_>>().join("\n");
    let rel = find_line(&tail, table, key);
    if rel == 0 {
        0
    } else {
        start + rel
    }
}

/// An error unless `p` is an executable file.
pub fn check_executable(p: &Path) -> Result<()> {
    if is_executable(p) {
        Ok(())
    } else {
        bail!("{} is not an executable file", p.display())
    }
}

/// The plan of an ad-hoc replacement for `like` (a running process's plan): the
/// program `binary` ("builtin" or an absolute path) with `args`, named `name`, with
/// the running process's launch entry and parameters otherwise.
pub fn ad_hoc(
    like: &Plan,
    name: &str,
    binary: &str,
    args: Vec<String>,
    allow: &[String],
) -> Result<Plan> {
    let mut entry = like.entry.clone();
    entry.name = name.to_string();
    entry.binary = binary.to_string();
    entry.args = args.clone();
    let (program, mut all) = if binary == BUILTIN {
        (
            std::env::current_exe().context("cannot find the pixelstage executable")?,
            vec!["service".to_string(), entry.role.as_str().to_string()],
        )
    } else {
        let p = PathBuf::from(binary);
        check_executable(&p)?;
        if let Some(why) = not_allowed(&p, allow) {
            bail!("{why}");
        }
        (p, Vec::new())
    };
    all.extend(args);
    Ok(Plan {
        entry,
        program,
        args: all,
        spec_json: like.spec_json.clone(),
    })
}

/// Why `program` may not be started, if it may not: only programs in the folder of
/// the pixelstage executable, or those `allow` (a launch file's
/// `[run] allow_programs`: programs, or folders ending in `/`) names, may run.
/// Paths are compared after resolving links, so a link beside pixelstage to a
/// program elsewhere is refused too.
pub fn not_allowed(program: &Path, allow: &[String]) -> Option<String> {
    let real = match std::fs::canonicalize(program) {
        Ok(r) => r,
        Err(e) => return Some(format!("cannot resolve {}: {e}", program.display())),
    };
    let beside = std::env::current_exe()
        .ok()
        .and_then(|me| std::fs::canonicalize(me).ok())
        .and_then(|me| me.parent().map(Path::to_path_buf));
    if beside.as_deref() == real.parent() {
        return None;
    }
    for a in allow {
        let Ok(ra) = std::fs::canonicalize(a) else {
            continue;
        };
        if ra == real || (a.ends_with('/') && ra.is_dir() && real.parent() == Some(&ra)) {
            return None;
        }
    }
    Some(format!(
        "{} may not be started: only programs beside pixelstage ({}) or listed in [run] allow_programs may run",
        real.display(),
        beside.map_or("?".to_string(), |b| b.display().to_string())
    ))
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    p.metadata()
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// A path with a '/' is taken as it is; a bare name is looked up on PATH.
fn resolve_binary(b: &str) -> Option<PathBuf> {
    if b.contains('/') {
        let p = PathBuf::from(b);
        return is_executable(&p).then_some(p);
    }
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(b))
        .find(|p| is_executable(p))
}

/// A process: a child of this one, or one an agent started on its host.
pub enum Proc {
    /// Started here.
    Local(Child),
    /// Started by the agent of its host.
    Remote(crate::agent::RemoteProc),
}

impl Proc {
    /// Its pid (on its host).
    pub fn id(&self) -> u32 {
        match self {
            Proc::Local(c) => c.id(),
            Proc::Remote(r) => r.pid,
        }
    }

    /// Its exit status, if it has exited.
    pub fn try_wait(&mut self) -> std::io::Result<Option<std::process::ExitStatus>> {
        match self {
            Proc::Local(c) => c.try_wait(),
            Proc::Remote(r) => Ok(r.try_wait()),
        }
    }

    /// SIGKILL it.
    pub fn kill(&mut self) -> std::io::Result<()> {
        match self {
            Proc::Local(c) => c.kill(),
            Proc::Remote(r) => {
                r.signal(libc::SIGKILL);
                Ok(())
            }
        }
    }

    /// Wait for its exit (a remote one: at most 5 s).
    pub fn wait(&mut self) -> std::io::Result<std::process::ExitStatus> {
        match self {
            Proc::Local(c) => c.wait(),
            Proc::Remote(r) => r.wait(Duration::from_secs(5)),
        }
    }
}

/// A running child.
pub struct Running {
    /// What it is.
    pub plan: Plan,
    /// The process.
    pub child: Proc,
    /// Where its stdout and stderr go.
    pub log: PathBuf,
    /// Its exit status once it exited.
    pub exited: Option<std::process::ExitStatus>,
    /// Generation: 0 for the first start, +1 for each restart.
    pub generation: u64,
    /// Its clock slot: its position in the launch file, or (a lockstep swap's
    /// replacement) a slot of its own; passed to it as `PIXELSTAGE_WORKER_INDEX`.
    pub index: usize,
    /// When it was restarted (CLOCK_MONOTONIC ns), for the policy's window.
    pub restarts: Vec<u64>,
    /// Set when the orchestrator killed it for not sending heartbeats: why.
    pub hung: Option<String>,
}

/// Start one planned process (`index` in the launch file) as `generation`.
#[allow(clippy::too_many_arguments)]
pub fn spawn_one(
    plan: &Plan,
    index: usize,
    generation: u64,
    restarts: usize,
    run_id: &str,
    spec_json: &str,
    log_dir: &Path,
) -> Result<Running> {
    if plan.entry.host.is_some() {
        return crate::agent::spawn_remote(
            plan, index, generation, restarts, run_id, spec_json, log_dir,
        );
    }
    // SAFETY: getpid has no preconditions.
    let parent = unsafe { libc::getpid() };
    let name = if generation == 0 {
        format!("{}.log", plan.entry.name)
    } else {
        format!("{}.{generation}.log", plan.entry.name)
    };
    let log = log_dir.join(name);
    let f = File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let f2 = f.try_clone()?;
    let mut cmd = Command::new(&plan.program);
    cmd.args(&plan.args)
        .env(names::ENV_RUN_ID, run_id)
        .env(names::ENV_WORKER, &plan.entry.name)
        .env(names::ENV_WORKER_INDEX, index.to_string())
        .env(names::ENV_GENERATION, generation.to_string())
        .env(
            names::ENV_SPEC,
            plan.spec_json.as_deref().unwrap_or(spec_json),
        )
        .env(names::ENV_LOG_DIR, log_dir)
        .env(names::ENV_RESTARTS, restarts.to_string())
        .envs(&plan.entry.env)
        .stdin(Stdio::null())
        .stdout(f)
        .stderr(f2);
    // SAFETY: the closure runs in the child between fork and exec and only makes
    // async-signal-safe system calls.
    unsafe {
        cmd.pre_exec(move || {
            libc::setpgid(0, 0);
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The parent may have died before prctl took effect.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let child = cmd.spawn().with_context(|| {
        format!(
            "cannot start process {:?} ({})",
            plan.entry.name,
            plan.program.display()
        )
    })?;
    for w in apply_scheduling(child.id() as libc::pid_t, &plan.entry) {
        eprintln!("warning: {w}");
    }
    Ok(Running {
        plan: plan.clone(),
        child: Proc::Local(child),
        log,
        exited: None,
        generation,
        index,
        restarts: Vec::new(),
        hung: None,
    })
}

/// Start every planned process, in order.
pub fn spawn_all(
    plans: &[Plan],
    run_id: &str,
    spec_json: &str,
    log_dir: &Path,
) -> Result<Vec<Running>> {
    std::fs::create_dir_all(log_dir)
        .with_context(|| format!("cannot create {}", log_dir.display()))?;
    let mut out: Vec<Running> = Vec::new();
    for (i, plan) in plans.iter().enumerate() {
        match spawn_one(plan, i, 0, 0, run_id, spec_json, log_dir) {
            Ok(r) => out.push(r),
            Err(e) => {
                stop_all(&mut out, Duration::from_secs(2));
                return Err(e);
            }
        }
    }
    Ok(out)
}

/// Apply a process entry's CPU affinity and realtime priority to `pid`; returns a
/// warning for each that could not be applied (the process runs on without it).
pub fn apply_scheduling(
    pid: libc::pid_t,
    e: &pixelstage_interfaces::launch::ProcessEntry,
) -> Vec<String> {
    let mut warnings = Vec::new();
    if !e.cpus.is_empty() {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes within it.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &c in &e.cpus {
            unsafe { libc::CPU_SET(c, &mut set) };
        }
        // SAFETY: set is a valid cpu_set_t of the size given.
        let r =
            unsafe { libc::sched_setaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &set) };
        if r != 0 {
            warnings.push(format!(
                "process {:?}: cannot set CPU affinity {:?}: {}; it runs on any CPU",
                e.name,
                e.cpus,
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(pr) = e.rt_priority {
        let param = libc::sched_param {
            sched_priority: pr as i32,
        };
        // SAFETY: param is a valid sched_param.
        let r = unsafe { libc::sched_setscheduler(pid, libc::SCHED_FIFO, &param) };
        if r != 0 {
            warnings.push(format!(
                "process {:?}: cannot set realtime priority {pr} (SCHED_FIFO): {} (needs root or CAP_SYS_NICE, and an RLIMIT_RTPRIO of at least {pr}); it runs at normal priority",
                e.name,
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
}

/// The first child that has exited since the last check, if any.
pub fn check_exited(procs: &mut [Running]) -> Option<usize> {
    for (i, p) in procs.iter_mut().enumerate() {
        if p.exited.is_none() {
            if let Ok(Some(st)) = p.child.try_wait() {
                p.exited = Some(st);
                return Some(i);
            }
        }
    }
    None
}

/// Describe a child's exit with the tail of its log.
pub fn describe_exit(p: &Running) -> String {
    let tail = log_tail(&p.log)
        .map(|s| {
            let lines: Vec<&str> = s.lines().collect();
            lines[lines.len().saturating_sub(8)..].join("\n    ")
        })
        .unwrap_or_default();
    format!(
        "process {:?} (pid {}) {}; its log {}:\n    {}",
        p.plan.entry.name,
        p.child.id(),
        exit_text(p),
        p.log.display(),
        tail
    )
}

/// The last 64 kB of a log, however long the log grew.
fn log_tail(path: &Path) -> std::io::Result<String> {
    use std::io::{Read, Seek, SeekFrom};
    const TAIL: u64 = 64 * 1024;
    let mut f = File::open(path)?;
    let len = f.metadata()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(TAIL)))?;
    let mut buf = Vec::with_capacity(TAIL as usize);
    f.take(TAIL).read_to_end(&mut buf)?;
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

/// How a child ended, in words: its exit status, and why it was killed if it was.
pub fn exit_text(p: &Running) -> String {
    let st = p.exited.map_or("is still running".to_string(), |s| {
        format!("exited with {s}")
    });
    match &p.hung {
        Some(why) => format!("{st} ({why})"),
        None => st,
    }
}

/// Send `sig` to the process group of child `p` (each child leads its own group,
/// `setpgid(0, 0)` before exec), so that what a launched program started itself
/// gets it too. After the child was reaped its group may still hold such
/// grandchildren; the group id is not reused while it does.
pub fn signal_group(p: &Running, sig: libc::c_int) {
    if let Proc::Remote(r) = &p.child {
        r.signal(sig);
        return;
    }
    let pgid = p.child.id() as libc::pid_t;
    if pgid > 1 {
        // SAFETY: kill has no memory preconditions; the group is one we created.
        unsafe { libc::kill(-pgid, sig) };
    }
}

/// Stop one process now: SIGTERM, then SIGKILL after 2 s.
pub fn terminate(p: &mut Running) {
    if p.exited.is_none() {
        signal_group(p, libc::SIGTERM);
    }
    stop_all(std::slice::from_mut(p), Duration::from_secs(2));
}

/// Wait up to `grace` for every child to exit, then SIGTERM, then SIGKILL. No child
/// is left running when this returns.
pub fn stop_all(procs: &mut [Running], grace: Duration) {
    let wait_all = |procs: &mut [Running], d: Duration| {
        let t0 = Instant::now();
        loop {
            let mut alive = 0;
            for p in procs.iter_mut() {
                if p.exited.is_none() {
                    match p.child.try_wait() {
                        Ok(Some(st)) => p.exited = Some(st),
                        _ => alive += 1,
                    }
                }
            }
            if alive == 0 || t0.elapsed() > d {
                return alive;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let kill_leftovers = |procs: &[Running]| {
        // Whatever a child left behind in its group.
        for p in procs {
            signal_group(p, libc::SIGKILL);
        }
    };
    if wait_all(procs, grace) == 0 {
        kill_leftovers(procs);
        return;
    }
    for p in procs.iter().filter(|p| p.exited.is_none()) {
        signal_group(p, libc::SIGTERM);
    }
    if wait_all(procs, Duration::from_secs(2)) == 0 {
        kill_leftovers(procs);
        return;
    }
    for p in procs.iter_mut().filter(|p| p.exited.is_none()) {
        signal_group(p, libc::SIGKILL);
        let _ = p.child.kill();
        if let Ok(st) = p.child.wait() {
            p.exited = Some(st);
        }
    }
    kill_leftovers(procs);
}
