//! The clock master (lockstep mode) and the run monitor (realtime mode).
//!
//! Lockstep: for tick k the master wakes only the workers that are due (by the
//! schedule each returned with its last acknowledgement, or because a channel they
//! wake on was published during tick k-1), waits until all of them acknowledge, then
//! records the tick's telemetry. A worker handles tick k only from messages published
//! before tick k, so the run is the same whatever the machine's load.
//!
//! The concerns live apart: [`barrier`] (due, wake, acknowledge: a state machine
//! behind [`barrier::BarrierPorts`]), [`supervise`] (restart policy, backoff,
//! heartbeats), [`swap`] (one swap state machine for both clock modes). This module
//! holds the master's ports and runs the two loops; [`RunError`] says why a wait
//! ended early. The recorder only records: what the master steers by (the vision
//! generation the servo loop acts on, where the simulated stage is) it keeps in
//! [`Seen`].

pub mod barrier;
pub mod supervise;
pub mod swap;

use std::time::Duration;

use anyhow::{anyhow, Result};
use iceoryx2::prelude::*;
use pixelstage_interfaces::ipc::{self, IpcError, Pub, Sub, Svc};
use pixelstage_interfaces::launch::Launch;
use pixelstage_interfaces::msg::{Ack, Control, Heartbeat, SwapReply, SwapRequest, Telemetry};
use pixelstage_interfaces::names;
use pixelstage_interfaces::protocol;
use pixelstage_interfaces::time::monotonic_ns;

use crate::procs::{self, Running};
use crate::record::Recorder;
use barrier::{Barrier, BarrierPorts, Round};
use swap::Swapping;

/// Why a run ended early.
#[derive(Debug)]
pub enum Stop {
    /// Ran to the end.
    Done,
    /// SIGINT / SIGTERM.
    Interrupted,
}

/// Why a wait of the clock ended early.
#[derive(Debug)]
pub enum RunError {
    /// A process of the run exited: its index in the process list.
    Exited(usize),
    /// The orchestrator was asked to stop (SIGINT / SIGTERM).
    Interrupted,
    /// Clock slots (bit mask) did not attach (`attach`) or acknowledge `tick`
    /// within the timeout.
    NoAck {
        slots: u64,
        attach: bool,
        tick: u64,
        timeout_ms: u64,
    },
    /// Anything else: an IPC failure, a restart the policy refused.
    Failed(anyhow::Error),
}

impl RunError {
    /// As an error for the user, naming clock slots by `name_of`.
    fn named(self, name_of: impl Fn(usize) -> String) -> anyhow::Error {
        match self {
            RunError::NoAck {
                slots,
                attach,
                tick,
                timeout_ms,
            } => {
                let names: Vec<String> = (0..64)
                    .filter(|w| slots & (1u64 << w) != 0)
                    .map(name_of)
                    .collect();
                let what = if attach {
                    "attach".to_string()
                } else {
                    format!("acknowledge tick {tick}")
                };
                anyhow!(
                    "process(es) {names:?} did not {what} within {timeout_ms} ms (run.ack_timeout_ms)"
                )
            }
            RunError::Failed(e) => e,
            other => anyhow!("{other}"),
        }
    }
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Exited(i) => write!(f, "process {i} exited"),
            RunError::Interrupted => write!(f, "interrupted"),
            RunError::NoAck { slots, .. } => {
                write!(f, "clock slots {slots:#b} did not answer in time")
            }
            RunError::Failed(e) => write!(f, "{e:#}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<anyhow::Error> for RunError {
    fn from(e: anyhow::Error) -> Self {
        RunError::Failed(e)
    }
}

impl From<IpcError> for RunError {
    fn from(e: IpcError) -> Self {
        RunError::Failed(e.into())
    }
}

/// What the master steers by, taken from the telemetry the recorder accepted.
#[derive(Debug, Default, Clone, Copy)]
pub struct Seen {
    /// The generation of the vision process the servo loop acts on.
    pub meas_generation: u64,
    /// Where the newest telemetry had the axes (encoders), um: a motion process
    /// swapped in or restarted starts with them there.
    pub axes_um: Option<[f64; 2]>,
    /// And its tick, drive commands and plant states: where it continues the
    /// simulated motion from.
    pub plant: Option<(u64, [f64; 2], [f64; 10])>,
}

impl Seen {
    /// Take in one tick's telemetry.
    pub fn observe(&mut self, t: &Telemetry) {
        self.meas_generation = t.meas_generation;
        if t.enc_x_um.is_finite() && t.enc_y_um.is_finite() {
            self.axes_um = Some([t.enc_x_um, t.enc_y_um]);
        }
        if t.plant_state
            .iter()
            .chain(&[t.u_x_v, t.u_y_v])
            .all(|v| v.is_finite())
        {
            self.plant = Some((t.stamp.seq, [t.u_x_v, t.u_y_v], t.plant_state));
        }
    }

    /// Start the motion process of `plan` where the one it replaces left the
    /// simulated stage: its plants continuing from their last states, or at least
    /// the axes at rest where they were.
    pub fn resume(&self, plan: &mut procs::Plan) {
        if let Some(axes) = self.axes_um {
            resume_at(plan, axes, self.plant);
        }
    }
}

/// The barrier's ports in a real run: the clock's iceoryx2 ports, and the processes
/// (with a swap's replacement, not yet one of them) to watch while waiting.
struct Live<'a> {
    io: &'a protocol::clock::Master,
    procs: &'a mut [Running],
    shadow: Option<&'a mut Running>,
}

impl BarrierPorts for Live<'_> {
    fn send_tick(&mut self, slot: usize, tick: u64, t_ns: u64, stop: bool) -> Result<(), RunError> {
        Ok(self.io.send_tick(slot, tick, t_ns, stop)?)
    }

    fn next_ack(&mut self) -> Result<Option<Ack>, RunError> {
        Ok(self.io.next_ack()?)
    }

    fn wait(&mut self, dt: Duration) -> Result<(), RunError> {
        Ok(self.io.wait(dt)?)
    }

    fn check(&mut self) -> Result<u64, RunError> {
        link_check()?;
        if let Some(i) = procs::check_exited(self.procs) {
            return Err(RunError::Exited(i));
        }
        let mut gone = 0;
        if let Some(sh) = self.shadow.as_deref_mut() {
            if let Ok(Some(st)) = sh.child.try_wait() {
                sh.exited = Some(st);
                gone |= 1u64 << sh.index;
            }
        }
        if pixelstage_node::termination_requested() {
            return Err(RunError::Interrupted);
        }
        Ok(gone)
    }
}

/// The orchestrator's ports and the state of the run it steers.
pub struct Master {
    node: Node<Svc>,
    io: protocol::clock::Master,
    barrier: Barrier,
    control: Pub<Control>,
    telemetry: Sub<Telemetry>,
    run_id: String,
    swap_requests: Sub<SwapRequest>,
    swap_replies: Pub<SwapReply>,
    /// Ids of the swap requests already taken (the CLI resends until answered).
    swap_ids: std::cell::RefCell<std::collections::VecDeque<u64>>,
    tick_ns: u64,
    heartbeats: Sub<Heartbeat>,
    beats: supervise::Heartbeats,
    /// `run --record`: the subscribers that write the run's record.
    pub tap: Option<crate::tap::Tap>,
    /// The few frames the run's report shows, with their measurements.
    pub snapshots: Option<crate::snapshot::Snapshots>,
    /// `[run] allow_programs`: what `swap --binary` may start besides the programs
    /// beside pixelstage.
    allow: Vec<String>,
    /// What the master steers by, from the telemetry.
    seen: Seen,
    /// A process was restarted during the run.
    restarted: bool,
    /// Realtime: CLOCK_MONOTONIC of t = 0, ns.
    epoch_ns: u64,
}

pub(crate) fn err<E: core::fmt::Debug>(what: &str) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("{what}: {e:?}")
}

impl Master {
    /// Create the master's ports (before the workers start, so that their services exist).
    pub fn new(run_id: &str, launch: &Launch) -> Result<Self> {
        let node = ipc::node(run_id, "orchestrator")?;
        let io = protocol::clock::Master::open(&node, run_id, launch.processes.len())?;
        let sup = protocol::supervision::Orchestrator::open(&node, run_id)?;
        let telemetry = ipc::subscriber::<Telemetry>(&node, run_id)?;
        Ok(Self {
            tick_ns: launch.tick_ns(),
            heartbeats: sup.heartbeats,
            beats: Default::default(),
            node,
            io,
            barrier: Barrier::new(
                launch.processes.len(),
                launch.lockstep_spin(),
                Duration::from_millis(launch.run.ack_timeout_ms),
            ),
            control: sup.control,
            telemetry,
            run_id: run_id.to_string(),
            swap_requests: sup.requests,
            swap_replies: sup.replies,
            swap_ids: Default::default(),
            tap: None,
            snapshots: None,
            allow: launch.run.allow_programs.clone(),
            seen: Seen::default(),
            restarted: false,
            epoch_ns: 0,
        })
    }

    /// The master's node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Wait for round `r` of the barrier, watching `procs` and a swap's replacement.
    fn wait_round(
        &mut self,
        r: &mut Round,
        procs: &mut [Running],
        shadow: Option<&mut Running>,
    ) -> Result<(), RunError> {
        let mut ports = Live {
            io: &self.io,
            procs,
            shadow,
        };
        self.barrier.wait(&mut ports, r)
    }

    /// `e` for the user, naming the processes of clock slots.
    fn explain(&self, e: RunError, procs: &[Running], shadow: Option<&Running>) -> anyhow::Error {
        e.named(|w| {
            procs
                .iter()
                .chain(shadow)
                .find(|p| p.index == w)
                .map_or(format!("slot {w}"), |p| p.plan.entry.name.clone())
        })
    }

    /// Wait for the ready acknowledgements of the clock slots in `ready`.
    fn wait_attached(&mut self, ready: u64, procs: &mut [Running]) -> Result<(), RunError> {
        self.wait_round(&mut Round::attach(ready), procs, None)
    }

    /// Wait for every worker's ready acknowledgement.
    pub fn wait_ready(&mut self, procs: &mut [Running]) -> Result<()> {
        let ready = procs.iter().fold(0u64, |m, p| m | 1u64 << p.index);
        self.wait_attached(ready, procs).map_err(|e| match e {
            RunError::Exited(i) => anyhow!("{}", procs::describe_exit(&procs[i])),
            e => self.explain(e, procs, None),
        })
    }

    /// Record the telemetry, and with `--record` every message: those of lockstep
    /// tick `tick` (with the channels its processes `published` on), or in realtime
    /// (`None`) whatever arrived since the last call.
    fn drain_telemetry(
        &mut self,
        rec: &mut Recorder,
        tick: Option<u64>,
        published: u64,
    ) -> Result<()> {
        while let Some(s) = self.telemetry.receive().map_err(err("receive telemetry"))? {
            if rec.add(&s)? {
                self.seen.observe(&s);
            }
        }
        if let Some(tap) = &mut self.tap {
            tap.drain(tick, published)?;
        }
        if let Some(s) = &mut self.snapshots {
            s.drain()?;
        }
        Ok(())
    }

    /// Step the run through `total` ticks, recording every tick. Between ticks it
    /// takes swap requests (the replacement attaches while the clock waits, then
    /// runs alongside the old process, on its own clock slot, until it has taken
    /// over); a process that exits is restarted by its policy and handles the tick
    /// its predecessor did not finish.
    pub fn run_lockstep(
        &mut self,
        launch: &Launch,
        procs: &mut [Running],
        rec: &mut Recorder,
        mut progress: impl FnMut(u64),
        standby: &[procs::Plan],
        mut spawn: impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<Stop> {
        let total = launch.total_ticks();
        let tick_ns = launch.tick_ns();
        let mut published = 0u64;
        let mut shadow: Option<Swapping> = None;
        for k in 0..total {
            if shadow.is_none() && k % 10 == 0 {
                match self.start_lockstep_swap(k, procs, standby, &mut spawn) {
                    // Anything but a locator takes over before tick k, so that old
                    // and new never both handle a tick.
                    Ok(Some(sw)) => {
                        let seen = self.lockstep_seen(&sw, k, false);
                        shadow = self.swap_step(sw, seen, k.saturating_sub(1), procs, rec);
                    }
                    Ok(None) => {}
                    // A process exited while the replacement attached: restart it
                    // by its policy (the clock waits for it), then go on.
                    Err(RunError::Exited(i)) => {
                        self.restart(i, Some(k), procs, rec, &mut spawn)?;
                        self.wait_attached(1u64 << procs[i].index, procs)
                            .map_err(|e| self.explain(e, procs, None))?;
                    }
                    Err(e) => return Err(self.explain(e, procs, None)),
                }
            }
            let mut set = self.barrier.due_at(k, published);
            published = 0;
            if set != 0 {
                self.barrier.wake(
                    &mut Live {
                        io: &self.io,
                        procs,
                        shadow: None,
                    },
                    set,
                    k,
                    k * tick_ns,
                )?;
                let mut ready = 0u64;
                // Restarted during this tick: the tick goes to them once they attached.
                let mut resend = 0u64;
                loop {
                    let mut round = Round {
                        tick: k,
                        pending: set,
                        ready,
                        published,
                        exited: 0,
                    };
                    let r = self.wait_round(&mut round, procs, shadow.as_mut().map(|s| &mut s.new));
                    (set, ready, published) = (round.pending, round.ready, round.published);
                    if round.exited != 0 {
                        if let Some(sw) = shadow.take() {
                            let seen = self.lockstep_seen(&sw, k, true);
                            shadow = self.swap_step(sw, seen, k, procs, rec);
                        }
                    }
                    match r {
                        Ok(()) => {
                            if resend == 0 {
                                break;
                            }
                            let mut ports = Live {
                                io: &self.io,
                                procs,
                                shadow: None,
                            };
                            self.barrier.wake(&mut ports, resend, k, k * tick_ns)?;
                            set = resend;
                            resend = 0;
                        }
                        Err(RunError::Interrupted) => {
                            self.abandon_swap(shadow.take(), "the run was interrupted");
                            return Ok(Stop::Interrupted);
                        }
                        Err(RunError::Exited(i)) => {
                            if let Some(sw) = shadow.take_if(|sw| sw.i == i) {
                                // The process being replaced died: its replacement,
                                // running already, takes over now.
                                let bit = 1u64 << procs[i].index;
                                set &= !bit;
                                resend &= !bit;
                                self.promote(sw, Some(k), procs, rec);
                                continue;
                            }
                            if let Err(e) = self.restart(i, Some(k), procs, rec, &mut spawn) {
                                self.abandon_swap(shadow.take(), "the run failed");
                                return Err(e);
                            }
                            // The replacement handles the tick its predecessor did
                            // not finish, once it attached.
                            let bit = 1u64 << procs[i].index;
                            ready |= bit;
                            resend |= set & bit;
                            set &= !bit;
                        }
                        Err(e) => {
                            let e = self.explain(e, procs, shadow.as_ref().map(|s| &s.new));
                            self.abandon_swap(shadow.take(), "the run failed");
                            return Err(e);
                        }
                    }
                }
            }
            self.drain_telemetry(rec, Some(k), published)?;
            if let Some(sw) = shadow.take() {
                let seen = self.lockstep_seen(&sw, k, false);
                shadow = self.swap_step(sw, seen, k, procs, rec);
            }
            if k % 100 == 0 {
                progress(k);
                if pixelstage_node::termination_requested() {
                    self.abandon_swap(shadow.take(), "the run was interrupted");
                    return Ok(Stop::Interrupted);
                }
            }
        }
        self.abandon_swap(shadow.take(), "the run ended");
        progress(total);
        Ok(Stop::Done)
    }

    /// Ask every worker to stop (lockstep: a stop tick; realtime: a stop message).
    pub fn stop_workers(&mut self, procs: &mut [Running]) {
        let _ = ipc::send(
            &self.control,
            Control {
                stop: 1,
                ..Control::default()
            },
        );
        for p in procs.iter().filter(|p| p.exited.is_none()) {
            let _ = self.io.send_tick(p.index, u64::MAX - 1, 0, true);
        }
    }

    /// Realtime: the tick of CLOCK_MONOTONIC `mono`.
    fn realtime_tick(&self, mono: u64) -> u64 {
        mono.saturating_sub(self.epoch_ns) / self.tick_ns
    }

    /// Start the workers on CLOCK_MONOTONIC and record until the duration has passed.
    /// A process that exits is restarted by its policy (`restart`, backoff, limit per
    /// window) through `spawn`; the others keep running.
    pub fn run_realtime(
        &mut self,
        launch: &Launch,
        procs: &mut [Running],
        rec: &mut Recorder,
        mut progress: impl FnMut(u64),
        standby: &[procs::Plan],
        mut spawn: impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<Stop> {
        let mut swapping: Option<Swapping> = None;
        let epoch = monotonic_ns() + 50_000_000;
        ipc::send(
            &self.control,
            Control {
                epoch_ns: epoch,
                ..Control::default()
            },
        )?;
        let end = epoch + (launch.run.duration_s * 1e9) as u64;
        let tick_ns = launch.tick_ns();
        self.epoch_ns = epoch;
        loop {
            let now = monotonic_ns();
            if now >= end {
                break;
            }
            self.drain_telemetry(rec, None, 0)?;
            self.watch_heartbeats(launch, procs)?;
            link_check()?;
            if let Some(i) = procs::check_exited(procs) {
                match swapping.take_if(|sw| sw.i == i) {
                    // The process being replaced died: its replacement takes over.
                    Some(sw) => {
                        let k = self.realtime_tick(monotonic_ns());
                        let attached = monotonic_ns();
                        self.promote(Swapping { attached, ..sw }, Some(k), procs, rec);
                    }
                    None => self.restart(i, None, procs, rec, &mut spawn)?,
                }
            }
            if self.restarted || swapping.is_some() {
                // A restarted or swapped-in worker needs the start epoch: deliver the
                // control service's history to subscribers that attached since.
                use iceoryx2::port::update_connections::UpdateConnections;
                let _ = self.control.update_connections();
            }
            swapping = self.serve_swaps(swapping, procs, rec, standby, &mut spawn)?;
            if pixelstage_node::termination_requested() {
                self.abandon_swap(swapping.take(), "the run was interrupted");
                return Ok(Stop::Interrupted);
            }
            progress(now.saturating_sub(epoch) / tick_ns);
            std::thread::sleep(Duration::from_millis(2));
        }
        self.abandon_swap(swapping.take(), "the run ended");
        // Let the last ticks' telemetry arrive.
        std::thread::sleep(Duration::from_millis(5));
        self.drain_telemetry(rec, None, 0)?;
        progress(launch.total_ticks());
        Ok(Stop::Done)
    }
}

/// A run over hosts whose link to a host went stops: the agent there has stopped
/// (or is stopping) that host's processes, which no restart policy can bring back.
fn link_check() -> Result<(), RunError> {
    match crate::agent::lost_link() {
        Some(h) => Err(RunError::Failed(anyhow!(
            "the link to host {h} was lost (its agent did not answer over zenoh for {} ms); the run stops",
            crate::agent::LEASE_MS
        ))),
        None => Ok(()),
    }
}

/// Start the motion process of `plan` where the one it replaces left the simulated
/// stage: its plants continuing from their last states (`plant`: tick, drive
/// commands, states), or at least the axes at rest at `axes` (um).
fn resume_at(plan: &mut procs::Plan, [x, y]: [f64; 2], plant: Option<(u64, [f64; 2], [f64; 10])>) {
    plan.entry
        .env
        .insert(names::ENV_RESUME_AXES_UM.to_string(), format!("{x},{y}"));
    if let Some((tick, u, s)) = plant {
        let s: Vec<String> = s.iter().map(|v| format!("{v:e}")).collect();
        plan.entry.env.insert(
            names::ENV_RESUME_PLANT.to_string(),
            format!("{tick};{:e},{:e};{}", u[0], u[1], s.join(",")),
        );
    }
}

/// Whether `p`'s iceoryx2 node is alive in run `run_id`.
fn node_alive(run_id: &str, p: &Running) -> bool {
    use iceoryx2::node::NodeView;
    let Ok(cfg) = ipc::run_config(run_id) else {
        return false;
    };
    let want = format!("{}-{}", p.plan.entry.name, p.generation);
    let mut found = false;
    let _ = Node::<Svc>::list(&cfg, |state| {
        if let NodeState::Alive(v) = &state {
            if v.details()
                .as_ref()
                .is_some_and(|d| d.name().to_string() == want)
            {
                found = true;
            }
        }
        CallbackProgression::Continue
    });
    found
}
