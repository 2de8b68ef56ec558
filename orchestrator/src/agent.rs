//! `pixelstage agent`: the process on each machine of a multi-host launch file that
//! the orchestrator reaches over zenoh (issue 15), and the orchestrator's side of
//! talking to it ([`Client`], [`RemoteProc`]).
//!
//! The agent opens a zenoh peer session (no multicast scouting: it is found only at
//! the endpoints named) and answers queries on `pixelstage/agent/HOST/VERB`:
//!
//! - `ping`: its host name, pid, version and how many processes it runs;
//! - `clock`: its CLOCK_MONOTONIC (the orchestrator measures the offset of the
//!   host's clock from it);
//! - `open`: a run's bridge in the host's own iceoryx2 domain ([`crate::bridge`]);
//! - `spawn`: start one of the run's processes there, exactly as the orchestrator
//!   starts its own ([`crate::procs::spawn_one`]), its exit reported on
//!   `pixelstage/run/RUN/exit/HOST`;
//! - `signal`: signal one of them (its process group);
//! - `close`: stop what is left of the run, its bridge, and remove its domain.
//!
//! The orchestrator holds a liveliness token for each run: when it goes (the
//! orchestrator died, or the link did), the agent stops the run's processes, so
//! nothing is left running anywhere. Each agent holds a token too, which the
//! orchestrator watches to name a host whose link went.

use std::collections::HashMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::bridge::{self, Bridge, Side};
use crate::procs::{self, Plan, Proc, Running};

/// Prefix of every agent key.
pub const KEY_PREFIX: &str = "pixelstage/agent";

/// How long the orchestrator waits for every agent's answer.
pub const REACH_TIMEOUT: Duration = Duration::from_secs(3);

/// How long one request to an agent may take.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a zenoh link may stay silent before it is lost, ms.
pub const LEASE_MS: u64 = 2000;

/// The endpoint an agent listens on when given none.
pub const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7447";

/// The key of `verb` at host `host`.
pub fn key(host: &str, verb: &str) -> String {
    format!("{KEY_PREFIX}/{host}/{verb}")
}

/// The liveliness key of the agent of `host`.
fn agent_token(host: &str) -> String {
    format!("{KEY_PREFIX}/{host}/alive")
}

/// The liveliness key of the orchestrator of run `run_id`.
fn orchestrator_token(run_id: &str) -> String {
    bridge::key(run_id, "orchestrator")
}

/// An agent's answer to `ping`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Hello {
    /// The host it serves.
    pub host: String,
    /// Its process id.
    pub pid: u32,
    /// The pixelstage version it runs.
    pub version: String,
    /// Processes it has started and that still run.
    pub running: usize,
}

/// `spawn`: start one process of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SpawnRequest {
    /// The run.
    pub run_id: String,
    /// What to start (its program as the orchestrator found it).
    pub plan: Plan,
    /// Its clock slot.
    pub index: usize,
    /// Its generation.
    pub generation: u64,
    /// Its restarts so far.
    pub restarts: usize,
    /// The run's launch as JSON.
    pub spec_json: String,
    /// The orchestrator's log folder (used when the agent can write there: one
    /// machine, or a shared file system).
    pub log_dir: PathBuf,
}

/// The answer to `spawn`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Spawned {
    /// Its pid on the host.
    pub pid: u32,
    /// Its log, on the host.
    pub log: PathBuf,
}

/// `signal` and exit reports: one process of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcRef {
    /// The run.
    pub run_id: String,
    /// Clock slot.
    pub index: usize,
    /// Generation.
    pub generation: u64,
    /// `signal`: the signal; an exit report: the raw wait status.
    pub value: i32,
}

/// A zenoh peer session listening on `listen` and connecting to `connect`, with
/// multicast scouting off.
pub fn session(listen: &[String], connect: &[String]) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh configuration {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(listen)?)?;
    set(&mut c, "connect/endpoints", serde_json::to_string(connect)?)?;
    // A link that stops answering is declared lost after LEASE_MS (zenoh's default
    // is 10 s): the orchestrator names it, and the agents stop the run's processes.
    set(&mut c, "transport/link/tx/lease", LEASE_MS.to_string())?;
    // Realtime messages a congested link cannot take are dropped at once (not after
    // 1 ms each, which stalls the messages to every other host behind them); a
    // lockstep message that cannot be sent within the lease closes the link.
    // Opening a link to a host that does not answer gives up within the lease (zenoh's
    // default, 10 s, held the messages to the other hosts up behind it).
    set(
        &mut c,
        "transport/unicast/open_timeout",
        LEASE_MS.to_string(),
    )?;
    set(
        &mut c,
        "transport/unicast/accept_timeout",
        LEASE_MS.to_string(),
    )?;
    // The deepest transmission queue zenoh allows (16 batches), so that a healthy
    // link under a burst drops nothing.
    set(&mut c, "transport/link/tx/queue/size/data", "16".into())?;
    set(
        &mut c,
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        "10".into(),
    )?;
    set(
        &mut c,
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        (LEASE_MS * 1000).to_string(),
    )?;
    zenoh::open(c).wait().map_err(|e| {
        anyhow::anyhow!("cannot open a zenoh session (listen {listen:?}, connect {connect:?}): {e}")
    })
}

/// A run as one agent serves it.
struct AgentRun {
    side: Side,
    bridge: Option<Bridge>,
    procs: Vec<Running>,
    exits: zenoh::pubsub::Publisher<'static>,
    orchestrator_gone: Arc<AtomicBool>,
    _watch: zenoh::pubsub::Subscriber<()>,
    _lock: crate::secure::RunLock,
    /// (slot, generation) of the exits reported.
    reported: Vec<(usize, u64)>,
}

impl AgentRun {
    /// Stop every process (SIGTERM, then SIGKILL), the bridge, and remove the domain.
    fn close(&mut self) -> usize {
        let alive = self.procs.iter().filter(|p| p.exited.is_none()).count();
        for p in self.procs.iter().filter(|p| p.exited.is_none()) {
            procs::signal_group(p, libc::SIGTERM);
        }
        procs::stop_all(&mut self.procs, Duration::from_secs(2));
        self.report_exits();
        if let Some(b) = self.bridge.take() {
            if let Err(e) = b.stop() {
                tracing::warn!("run {}: bridge: {e:#}", self.side.run_id);
            }
        }
        let _ = pixelstage_interfaces::ipc::remove_domain_if_empty(&self.side.domain);
        alive
    }

    /// Report every exit not reported yet.
    fn report_exits(&mut self) {
        for p in &mut self.procs {
            if self.reported.contains(&(p.index, p.generation)) {
                continue;
            }
            if p.exited.is_none() {
                if let Ok(Some(st)) = p.child.try_wait() {
                    p.exited = Some(st);
                }
            }
            if let Some(st) = p.exited {
                let r = ProcRef {
                    run_id: self.side.run_id.clone(),
                    index: p.index,
                    generation: p.generation,
                    value: st.into_raw(),
                };
                if let Ok(body) = serde_json::to_vec(&r) {
                    if let Err(e) = self.exits.put(body).wait() {
                        tracing::warn!("cannot report an exit: {e}");
                    }
                }
                self.reported.push((p.index, p.generation));
            }
        }
    }
}

/// `pixelstage agent`: serve host `host` until SIGINT or SIGTERM.
pub fn serve(host: &str, listen: Option<String>, connect: Option<String>) -> Result<()> {
    if !pixelstage_interfaces::launch::valid_name(host) {
        bail!("--host {host:?}: must be 1-32 letters, digits, '-' or '_'");
    }
    for (flag, e) in [("--listen", &listen), ("--connect", &connect)] {
        if let Some(e) = e {
            pixelstage_interfaces::launch::check_endpoint(e)
                .map_err(|m| anyhow::anyhow!("{flag} {e:?}: {m}"))?;
        }
    }
    let listen: Vec<String> = match (&listen, &connect) {
        (Some(l), _) => vec![l.clone()],
        (None, Some(_)) => Vec::new(),
        (None, None) => vec![DEFAULT_LISTEN.to_string()],
    };
    let connect: Vec<String> = connect.into_iter().collect();
    let s = session(&listen, &connect)?;
    let q = s
        .declare_queryable(format!("{KEY_PREFIX}/{host}/*"))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the agent's queryable: {e}"))?;
    let _token = s
        .liveliness()
        .declare_token(agent_token(host))
        .wait()
        .map_err(|e| anyhow!("cannot declare the agent's liveliness token: {e}"))?;
    pixelstage_interfaces::ipc::quiet_logs();
    eprintln!(
        "pixelstage agent: host {host}, listening on {listen:?}, connecting to {connect:?}, pid {}",
        std::process::id()
    );
    let mut runs: HashMap<String, AgentRun> = HashMap::new();
    while !pixelstage_node::termination_requested() {
        // Exits, and runs whose orchestrator went.
        for r in runs.values_mut() {
            r.report_exits();
        }
        let gone: Vec<String> = runs
            .iter()
            .filter(|(_, r)| r.orchestrator_gone.load(Ordering::Relaxed))
            .map(|(k, _)| k.clone())
            .collect();
        for id in gone {
            if let Some(mut r) = runs.remove(&id) {
                let n = r.close();
                eprintln!(
                    "pixelstage agent: host {host}: the orchestrator of run {id} is gone; stopped its {n} running process(es)"
                );
            }
        }
        let query = match q.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(query)) => query,
            Ok(None) => continue,
            Err(e) => bail!("the agent's queryable closed: {e}"),
        };
        let verb = query
            .key_expr()
            .as_str()
            .rsplit('/')
            .next()
            .unwrap_or("")
            .to_string();
        let body = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let t0 = Instant::now();
        let reply = answer(&s, host, &verb, &body, &mut runs);
        if verb != "ping" && verb != "clock" {
            tracing::info!(
                verb,
                ok = reply.is_ok(),
                ms = t0.elapsed().as_millis() as u64,
                "request"
            );
        }
        let sent = match reply {
            Ok(text) => query.reply(query.key_expr().clone(), text).wait(),
            Err(e) => query.reply_err(format!("host {host}: {e:#}")).wait(),
        };
        if let Err(e) = sent {
            tracing::warn!("cannot answer {verb:?}: {e}");
        }
    }
    for (id, mut r) in runs.drain() {
        let n = r.close();
        eprintln!("pixelstage agent: host {host}: stopped run {id} ({n} process(es) were running)");
    }
    eprintln!("pixelstage agent: host {host}: stopped");
    Ok(())
}

fn run_of<'a>(runs: &'a mut HashMap<String, AgentRun>, id: &str) -> Result<&'a mut AgentRun> {
    runs.get_mut(id)
        .ok_or_else(|| anyhow!("no run {id:?} is open here"))
}

/// The answer to one request.
fn answer(
    s: &zenoh::Session,
    host: &str,
    verb: &str,
    body: &[u8],
    runs: &mut HashMap<String, AgentRun>,
) -> Result<String> {
    Ok(match verb {
        "ping" => serde_json::to_string(&Hello {
            host: host.to_string(),
            pid: std::process::id(),
            // PIXELSTAGE_AGENT_VERSION: pretend to be another version (for tests).
            version: std::env::var("PIXELSTAGE_AGENT_VERSION")
                .unwrap_or_else(|_| env!("CARGO_PKG_VERSION").to_string()),
            running: runs
                .values()
                .flat_map(|r| &r.procs)
                .filter(|p| p.exited.is_none())
                .count(),
        })?,
        "clock" => format!(
            "{} {}",
            pixelstage_interfaces::time::monotonic_ns(),
            boot_id()
        ),
        "open" => {
            let side: Side = serde_json::from_slice(body).context("open: not a bridge side")?;
            if side.host != host {
                bail!("open: a bridge for host {:?}, but this is {host}", side.host);
            }
            if runs.contains_key(&side.run_id) {
                bail!("open: run {} is open here already", side.run_id);
            }
            let lock = crate::secure::RunLock::acquire(&side.domain)?;
            let prefix = pixelstage_interfaces::names::domain_prefix(&side.domain);
            crate::secure::check_domain_before(&prefix)?;
            let gone = Arc::new(AtomicBool::new(false));
            let g = gone.clone();
            let watch = s
                .liveliness()
                .declare_subscriber(orchestrator_token(&side.run_id))
                .callback(move |sample| {
                    if sample.kind() == zenoh::sample::SampleKind::Delete {
                        g.store(true, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(|e| anyhow!("cannot watch the orchestrator: {e}"))?;
            let exits = s
                .declare_publisher(bridge::key(&side.run_id, &format!("exit/{host}")))
                .wait()
                .map_err(|e| anyhow!("cannot declare the exit publisher: {e}"))?;
            let b = Bridge::start(s, side.clone())?;
            crate::secure::restrict_domain_files(&prefix)?;
            runs.insert(
                side.run_id.clone(),
                AgentRun {
                    side,
                    bridge: Some(b),
                    procs: Vec::new(),
                    exits,
                    orchestrator_gone: gone,
                    _watch: watch,
                    _lock: lock,
                    reported: Vec::new(),
                },
            );
            "ok".into()
        }
        "spawn" => {
            let req: SpawnRequest =
                serde_json::from_slice(body).context("spawn: not a spawn request")?;
            let r = run_of(runs, &req.run_id)?;
            if let Some(why) = r.bridge.as_ref().and_then(|b| b.failed.lock().ok()?.clone()) {
                bail!("spawn: the bridge of run {} failed: {why}", req.run_id);
            }
            let mut plan = req.plan;
            plan.entry.host = None;
            plan.program = local_program(&plan.program)?;
            let log_dir = if std::fs::create_dir_all(&req.log_dir).is_ok() {
                req.log_dir
            } else {
                let d = std::env::temp_dir()
                    .join(format!("pixelstage-agent-{host}"))
                    .join(&req.run_id);
                std::fs::create_dir_all(&d)
                    .with_context(|| format!("cannot create {}", d.display()))?;
                d
            };
            let p = procs::spawn_one(
                &plan,
                req.index,
                req.generation,
                req.restarts,
                &r.side.domain,
                &req.spec_json,
                &log_dir,
            )?;
            let out = Spawned {
                pid: p.child.id(),
                log: p.log.clone(),
            };
            r.procs.push(p);
            serde_json::to_string(&out)?
        }
        "signal" => {
            let req: ProcRef = serde_json::from_slice(body).context("signal: not a request")?;
            if !(1..=64).contains(&req.value) {
                bail!("signal: {} is not a signal", req.value);
            }
            let r = run_of(runs, &req.run_id)?;
            if let Some(p) = r
                .procs
                .iter()
                .find(|p| p.index == req.index && p.generation == req.generation)
            {
                if p.exited.is_none() {
                    procs::signal_group(p, req.value);
                }
            }
            "ok".into()
        }
        "close" => {
            let id: String = serde_json::from_slice(body).context("close: not a run id")?;
            match runs.remove(&id) {
                Some(mut r) => r.close().to_string(),
                None => "0".into(),
            }
        }
        other => bail!("unknown request {other:?} (this agent answers ping, clock, open, spawn, signal, close)"),
    })
}

/// The program `p` names, on this host: `p` itself, or the program of that name
/// beside this executable.
fn local_program(p: &Path) -> Result<PathBuf> {
    if procs::check_executable(p).is_ok() {
        return Ok(p.to_path_buf());
    }
    let me = std::env::current_exe().context("cannot find the pixelstage executable")?;
    if let (Some(dir), Some(name)) = (me.parent(), p.file_name()) {
        let q = dir.join(name);
        if procs::check_executable(&q).is_ok() {
            return Ok(q);
        }
    }
    bail!("program {} is not on this host", p.display())
}

/// Ping the agent of every `(host, endpoint)` within [`REACH_TIMEOUT`] in all:
/// their answers, in the order given, or an error naming every host that did not
/// answer and its endpoint.
pub fn reach(hosts: &[(String, String)]) -> Result<Vec<Hello>> {
    let connect: Vec<String> = hosts.iter().map(|(_, e)| e.clone()).collect();
    let s = session(&[], &connect)?;
    reach_on(&s, hosts, REACH_TIMEOUT)
}

fn reach_on(
    s: &zenoh::Session,
    hosts: &[(String, String)],
    within: Duration,
) -> Result<Vec<Hello>> {
    let deadline = Instant::now() + within;
    let mut hello: Vec<Option<Hello>> = vec![None; hosts.len()];
    // Connections are made in the background: ask again until each has answered.
    while Instant::now() < deadline && hello.iter().any(Option::is_none) {
        for (i, (h, _)) in hosts.iter().enumerate() {
            if hello[i].is_some() {
                continue;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = s
                .get(key(h, "ping"))
                .timeout(left.min(Duration::from_millis(500)))
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot ask host {h}: {e}"))?;
            while let Ok(r) = replies.recv() {
                if let Ok(sample) = r.result() {
                    let body = sample.payload().to_bytes();
                    let got: Hello = serde_json::from_slice(&body).with_context(|| {
                        format!("host {h}: the agent's answer is not a ping reply")
                    })?;
                    if got.host != *h {
                        bail!("host {h}: the agent there serves {:?}", got.host);
                    }
                    hello[i] = Some(got);
                    break;
                }
            }
        }
        if hello.iter().any(Option::is_none) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let missing: Vec<String> = hosts
        .iter()
        .zip(&hello)
        .filter(|(_, h)| h.is_none())
        .map(|((h, e), _)| format!("host {h} at {e}"))
        .collect();
    if !missing.is_empty() {
        bail!(
            "no pixelstage agent answered within {} s: {} (start `pixelstage agent --host NAME --listen ENDPOINT` there, or correct the [[host]] endpoint); nothing was started",
            within.as_secs(),
            missing.join(", ")
        );
    }
    let hello: Vec<Hello> = hello.into_iter().flatten().collect();
    let ours = env!("CARGO_PKG_VERSION");
    if let Some(h) = hello.iter().find(|h| h.version != ours) {
        bail!(
            "host {}: its agent (pid {}) runs pixelstage {}, this orchestrator {ours}: run the same version on every host; nothing was started",
            h.host,
            h.pid,
            h.version
        );
    }
    Ok(hello)
}

/// Exits the agents reported: (host, slot, generation) -> raw wait status.
type Exits = HashMap<(String, usize, u64), i32>;

/// The orchestrator's side of a run's agents: the zenoh session, the exits they
/// reported, and the hosts whose link went.
pub struct Client {
    z: zenoh::Session,
    run_id: String,
    exits: Arc<Mutex<Exits>>,
    lost: Arc<Mutex<Vec<String>>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
    /// The agents' answers to `ping`.
    pub hello: Vec<Hello>,
    /// Per host: its CLOCK_MONOTONIC minus ours, ns.
    pub offsets: Vec<(String, i64)>,
    /// Per host: the round trip its offset was estimated from, ns (0: same boot).
    pub round_trips: Vec<(String, u64)>,
}

impl Client {
    /// Reach the agents of `hosts` (name, endpoint) within `within` for run
    /// `run_id`, and measure each host's clock offset.
    pub fn connect(run_id: &str, hosts: &[(String, String)], within: Duration) -> Result<Client> {
        let connect: Vec<String> = hosts.iter().map(|(_, e)| e.clone()).collect();
        let z = session(&[], &connect)?;
        let hello = reach_on(&z, hosts, within)?;
        let exits = Arc::new(Mutex::new(HashMap::new()));
        let lost = Arc::new(Mutex::new(Vec::new()));
        let mut subs = Vec::new();
        let mut offsets = Vec::new();
        for (h, _) in hosts {
            let ex = exits.clone();
            let host = h.clone();
            subs.push(
                z.declare_subscriber(bridge::key(run_id, &format!("exit/{h}")))
                    .callback(move |s| {
                        if let Ok(r) = serde_json::from_slice::<ProcRef>(&s.payload().to_bytes()) {
                            if let Ok(mut m) = ex.lock() {
                                m.insert((host.clone(), r.index, r.generation), r.value);
                            }
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow!("cannot subscribe to host {h}'s exits: {e}"))?,
            );
            let lo = lost.clone();
            let host = h.clone();
            subs.push(
                z.liveliness()
                    .declare_subscriber(agent_token(h))
                    .callback(move |s| {
                        if s.kind() == zenoh::sample::SampleKind::Delete {
                            eprintln!("pixelstage: the link to host {host} (its agent) is lost");
                            if let Ok(mut l) = lo.lock() {
                                l.push(host.clone());
                            }
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow!("cannot watch host {h}'s agent: {e}"))?,
            );
        }
        let token = z
            .liveliness()
            .declare_token(orchestrator_token(run_id))
            .wait()
            .map_err(|e| anyhow!("cannot declare the orchestrator's liveliness token: {e}"))?;
        let mut c = Client {
            z,
            run_id: run_id.to_string(),
            exits,
            lost,
            _subs: subs,
            _token: token,
            hello,
            offsets: Vec::new(),
            round_trips: Vec::new(),
        };
        let mut trips = Vec::new();
        for (h, _) in hosts {
            let (off, rtt) = c.offset(h)?;
            offsets.push((h.clone(), off));
            trips.push((h.clone(), rtt));
        }
        c.offsets = offsets;
        c.round_trips = trips;
        Ok(c)
    }

    /// The zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.z
    }

    /// Host `h`'s CLOCK_MONOTONIC minus ours: 0 on this machine (the same boot),
    /// else the midpoint estimate of the shortest of five round trips.
    fn offset(&self, h: &str) -> Result<(i64, u64)> {
        let now = pixelstage_interfaces::time::monotonic_ns;
        let mut best = (u64::MAX, 0i64);
        for _ in 0..5 {
            let t0 = now();
            let answer = self.request(h, "clock", Vec::new())?;
            let (mono, boot) = answer.trim().split_once(' ').unwrap_or((answer.trim(), ""));
            if !boot.is_empty() && boot == boot_id() {
                return Ok((0, 0));
            }
            let theirs: u64 = mono
                .parse()
                .with_context(|| format!("host {h}: its clock reading {mono:?} is not a number"))?;
            let t1 = now();
            let mid = (t0 / 2 + t1 / 2) as i64;
            if t1 - t0 < best.0 {
                best = (t1 - t0, theirs as i64 - mid);
            }
        }
        Ok((best.1, best.0))
    }

    /// Ask host `h` `verb` with `body`: its answer, or its error.
    pub fn request(&self, h: &str, verb: &str, body: Vec<u8>) -> Result<String> {
        let replies = self
            .z
            .get(key(h, verb))
            .payload(body)
            .timeout(REQUEST_TIMEOUT)
            .wait()
            .map_err(|e| anyhow!("cannot ask host {h} to {verb}: {e}"))?;
        match replies.recv() {
            Ok(r) => match r.result() {
                Ok(s) => Ok(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned()),
                Err(e) => bail!("{}", String::from_utf8_lossy(&e.payload().to_bytes())),
            },
            Err(_) => bail!(
                "host {h}: its agent did not answer {verb} within {} s",
                REQUEST_TIMEOUT.as_secs()
            ),
        }
    }

    /// Each host as the summary reports it.
    pub fn host_info(&self) -> Vec<crate::summary::HostInfo> {
        let lost = self.lost();
        self.offsets
            .iter()
            .zip(&self.round_trips)
            .map(|((h, off), (_, rtt))| crate::summary::HostInfo {
                name: h.clone(),
                agent_pid: self
                    .hello
                    .iter()
                    .find(|x| x.host == *h)
                    .map_or(0, |x| x.pid),
                clock_offset_ns: *off,
                clock_round_trip_ns: *rtt,
                link_lost: lost.contains(h),
            })
            .collect()
    }

    /// Hosts whose link (agent) went during the run.
    pub fn lost(&self) -> Vec<String> {
        self.lost.lock().map(|l| l.clone()).unwrap_or_default()
    }

    /// Close the run at every host still reached: the processes left are stopped,
    /// the bridges too (a host whose link went has closed it itself).
    pub fn close_all(&self) {
        let lost = self.lost();
        for (h, _) in self.offsets.iter().filter(|(h, _)| !lost.contains(h)) {
            let body = serde_json::to_vec(&self.run_id).unwrap_or_default();
            if let Err(e) = self.request(h, "close", body) {
                eprintln!("warning: host {h}: cannot close run {}: {e:#}", self.run_id);
            }
        }
    }
}

/// This machine's boot id (one CLOCK_MONOTONIC per boot); empty if unknown.
/// PIXELSTAGE_AGENT_BOOT_ID pretends another (for tests: another machine's clock).
fn boot_id() -> String {
    if let Ok(b) = std::env::var("PIXELSTAGE_AGENT_BOOT_ID") {
        return b;
    }
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// The client of the run in progress (remote processes are started through it).
static CLIENT: Mutex<Option<Arc<Client>>> = Mutex::new(None);

/// Make `c` the client remote processes are started through (none: no remote run).
pub fn install(c: Option<Arc<Client>>) {
    if let Ok(mut g) = CLIENT.lock() {
        *g = c;
    }
}

fn client() -> Result<Arc<Client>> {
    CLIENT
        .lock()
        .ok()
        .and_then(|g| g.clone())
        .ok_or_else(|| anyhow!("no agents are connected for this run"))
}

/// The first host whose link went during the run in progress, if any.
pub fn lost_link() -> Option<String> {
    let c = CLIENT.lock().ok()?.clone()?;
    c.lost().into_iter().next()
}

/// A process an agent started.
pub struct RemoteProc {
    /// Its host.
    pub host: String,
    /// Its pid there.
    pub pid: u32,
    index: usize,
    generation: u64,
    client: Arc<Client>,
}

impl RemoteProc {
    /// Its exit status, once its agent reported it (or the link to its host went).
    pub fn try_wait(&self) -> Option<std::process::ExitStatus> {
        let k = (self.host.clone(), self.index, self.generation);
        if let Some(raw) = self.client.exits.lock().ok()?.get(&k) {
            return Some(std::process::ExitStatus::from_raw(*raw));
        }
        if self.client.lost().contains(&self.host) {
            // Its agent stops it when it sees the orchestrator go.
            return Some(std::process::ExitStatus::from_raw(libc::SIGHUP));
        }
        None
    }

    /// Wait at most `d` for its exit.
    pub fn wait(&self, d: Duration) -> std::io::Result<std::process::ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.try_wait() {
                return Ok(s);
            }
            if t0.elapsed() > d {
                return Err(std::io::Error::other(format!(
                    "host {}: no exit reported for pid {}",
                    self.host, self.pid
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Send `sig` to it (its process group) through its agent; nothing once its
    /// exit was reported (the agent cleans its group up) or its host's link went.
    pub fn signal(&self, sig: i32) {
        if self.try_wait().is_some() {
            return;
        }
        let r = ProcRef {
            run_id: self.client.run_id.clone(),
            index: self.index,
            generation: self.generation,
            value: sig,
        };
        let body = serde_json::to_vec(&r).unwrap_or_default();
        // Not waited for: a link that hangs must not hold the orchestrator up.
        let (host, pid) = (self.host.clone(), self.pid);
        let sent = self
            .client
            .z
            .get(key(&self.host, "signal"))
            .payload(body)
            .timeout(REQUEST_TIMEOUT)
            .callback(move |reply| {
                if let Err(e) = reply.result() {
                    let why = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                    tracing::warn!("host {host}: cannot signal pid {pid}: {why}");
                }
            })
            .wait();
        if let Err(e) = sent {
            tracing::warn!("host {}: cannot signal pid {}: {e}", self.host, self.pid);
        }
    }
}

/// Start `plan` (whose entry names its host) through that host's agent.
pub fn spawn_remote(
    plan: &Plan,
    index: usize,
    generation: u64,
    restarts: usize,
    run_id: &str,
    spec_json: &str,
    log_dir: &Path,
) -> Result<Running> {
    let c = client()?;
    let host = plan.entry.host.clone().unwrap_or_default();
    let log_dir = std::path::absolute(log_dir).unwrap_or_else(|_| log_dir.to_path_buf());
    let req = SpawnRequest {
        run_id: run_id.to_string(),
        plan: plan.clone(),
        index,
        generation,
        restarts,
        spec_json: plan
            .spec_json
            .clone()
            .unwrap_or_else(|| spec_json.to_string()),
        log_dir,
    };
    let answer = c
        .request(&host, "spawn", serde_json::to_vec(&req)?)
        .with_context(|| format!("cannot start process {:?} on host {host}", plan.entry.name))?;
    let s: Spawned = serde_json::from_str(&answer)
        .with_context(|| format!("host {host}: a spawn answer that is not one: {answer:?}"))?;
    Ok(Running {
        plan: plan.clone(),
        child: Proc::Remote(RemoteProc {
            host,
            pid: s.pid,
            index,
            generation,
            client: c,
        }),
        log: s.log,
        exited: None,
        generation,
        index,
        restarts: Vec::new(),
        hung: None,
    })
}
