//! The clock master (lockstep mode) and the run monitor (realtime mode).
//!
//! Lockstep: for tick k the master wakes only the workers that are due (by the
//! schedule each returned with its last acknowledgement, or because a channel they
//! wake on was published during tick k-1), waits until all of them acknowledge, then
//! records the tick's telemetry. A worker handles tick k only from messages published
//! before tick k, so the run is the same whatever the machine's load.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use pixelstage_interfaces::ipc::{self, Pub, Sub, Svc};
use pixelstage_interfaces::launch::{Launch, Role};
use pixelstage_interfaces::msg::{
    from_field, to_field, Ack, Control, Heartbeat, Stamp, SwapReply, SwapRequest, Telemetry, Tick,
};
use pixelstage_interfaces::names::{self, Channel};
use pixelstage_interfaces::time::monotonic_ns;

use crate::procs::{self, Running};
use crate::record::Recorder;

/// The orchestrator's ports.
pub struct Master {
    node: Node<Svc>,
    ticks: Vec<Pub<Tick>>,
    wakes: Vec<Notifier<Svc>>,
    acks: Sub<Ack>,
    ack_listener: Listener<Svc>,
    control: Pub<Control>,
    telemetry: Sub<Telemetry>,
    /// Per worker: next tick due.
    due: Vec<u64>,
    /// Per worker: channels that wake it.
    wake_on: Vec<u64>,
    spin: Duration,
    ack_timeout: Duration,
    run_id: String,
    swap_requests: Sub<SwapRequest>,
    swap_replies: Pub<SwapReply>,
    /// Ids of the swap requests already taken (the CLI resends until answered).
    swap_ids: std::cell::RefCell<std::collections::VecDeque<u64>>,
    tick_ns: u64,
    heartbeats: Sub<Heartbeat>,
    /// Newest heartbeat per (process index, generation): CLOCK_MONOTONIC ns.
    last_beat: std::collections::HashMap<(u32, u32), u64>,
    /// `run --record`: the subscribers that write the run's record.
    pub tap: Option<crate::tap::Tap>,
    /// `[run] allow_programs`: what `swap --binary` may start besides the programs
    /// beside pixelstage.
    allow: Vec<String>,
    /// Where the newest telemetry had the axes (encoders), um: a motion process
    /// swapped in starts with them there.
    last_axes_um: Option<[f64; 2]>,
    /// And its tick, drive commands and plant states (`Recorder::last_plant`).
    last_plant: Option<(u64, [f64; 2], [f64; 10])>,
}

/// Lockstep: ticks a replacement locator has to get its measurements acted on.
const LOCKSTEP_SWAP_TICKS: u64 = 10_000;

/// The quality of service of the swap request and reply services.
pub const SWAP_QOS: ipc::Qos = ipc::Qos {
    history: 0,
    buffer: 4,
    max_publishers: 4,
    max_subscribers: 4,
};

/// A swap under way: the replacement started, waiting for it to attach.
struct Swapping {
    id: u64,
    /// Index in the process list of the process being replaced.
    i: usize,
    new: Running,
    /// CLOCK_MONOTONIC of the request, and of the replacement's attaching (lockstep).
    requested: u64,
    attached: u64,
    /// Lockstep: the tick at which the request was taken.
    requested_tick: u64,
    from: String,
}

/// Why a run ended early.
#[derive(Debug)]
pub enum Stop {
    /// Ran to the end.
    Done,
    /// SIGINT / SIGTERM.
    Interrupted,
}

fn err<E: core::fmt::Debug>(what: &str) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("{what}: {e:?}")
}

impl Master {
    /// Create the master's ports (before the workers start, so that their services exist).
    pub fn new(run_id: &str, launch: &Launch) -> Result<Self> {
        let node = ipc::node(run_id, "orchestrator")?;
        let q = ipc::Qos {
            history: 0,
            buffer: 16,
            max_publishers: 16,
            max_subscribers: 4,
        };
        let acks = ipc::open_typed::<Ack>(&node, &names::ack_service(run_id), q)?
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .map_err(err("create ack subscriber"))?;
        let ack_listener = ipc::event(&node, &names::ack_event(run_id))?
            .listener_builder()
            .create()
            .map_err(err("create ack listener"))?;
        let mut ticks = Vec::new();
        let mut wakes = Vec::new();
        for slot in 0..launch.processes.len() {
            let (t, w) = clock_slot(&node, run_id, slot)?;
            ticks.push(t);
            wakes.push(w);
        }
        let cq = ipc::Qos {
            history: 1,
            buffer: 4,
            max_publishers: 2,
            max_subscribers: 16,
        };
        let control = ipc::open_typed::<Control>(&node, &names::control_service(run_id), cq)?
            .publisher_builder()
            .create()
            .map_err(err("create control publisher"))?;
        let swap_requests =
            ipc::open_typed::<SwapRequest>(&node, &names::swap_request_service(run_id), SWAP_QOS)?
                .subscriber_builder()
                .create()
                .map_err(err("create swap request subscriber"))?;
        let swap_replies =
            ipc::open_typed::<SwapReply>(&node, &names::swap_reply_service(run_id), SWAP_QOS)?
                .publisher_builder()
                .create()
                .map_err(err("create swap reply publisher"))?;
        let telemetry = ipc::pubsub::<Telemetry>(&node, run_id, Channel::Telemetry)?
            .subscriber_builder()
            .buffer_size(ipc::qos(Channel::Telemetry).buffer)
            .create()
            .map_err(err("create telemetry subscriber"))?;
        let heartbeats = ipc::open_typed::<Heartbeat>(
            &node,
            &names::heartbeat_service(run_id),
            pixelstage_node::HEARTBEAT_QOS,
        )?
        .subscriber_builder()
        .create()
        .map_err(err("create heartbeat subscriber"))?;
        let n = launch.processes.len();
        Ok(Self {
            tick_ns: launch.tick_ns(),
            heartbeats,
            last_beat: Default::default(),
            node,
            ticks,
            wakes,
            acks,
            ack_listener,
            control,
            telemetry,
            due: vec![0; n],
            wake_on: vec![0; n],
            spin: Duration::from_micros(launch.run.spin_us),
            ack_timeout: Duration::from_millis(launch.run.ack_timeout_ms),
            run_id: run_id.to_string(),
            swap_requests,
            swap_replies,
            swap_ids: Default::default(),
            tap: None,
            allow: launch.run.allow_programs.clone(),
            last_axes_um: None,
            last_plant: None,
        })
    }

    /// The master's node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Wait until every slot in `pending` (bit mask) acknowledged `tick` and every
    /// slot in `ready` sent its ready acknowledgement; returns the channels they
    /// published on. Progress is kept in the masks when it fails; a process of
    /// `procs` that exits meanwhile is reported as [`Exited`], the replacement of a
    /// swap under way (`shadow`) by clearing its bits and `shadow_exited`.
    #[allow(clippy::too_many_arguments)]
    fn wait_acks(
        &mut self,
        tick: u64,
        pending: &mut u64,
        ready: &mut u64,
        published: &mut u64,
        procs: &mut [Running],
        mut shadow: Option<&mut Running>,
        shadow_exited: &mut bool,
    ) -> Result<()> {
        let t0 = Instant::now();
        let mut checks = 0u32;
        loop {
            while let Some(a) = self.acks.receive().map_err(err("receive ack"))? {
                let w = a.worker as usize;
                if w >= self.due.len() {
                    continue;
                }
                let bit = 1u64 << w;
                if a.tick == Ack::READY && *ready & bit != 0 {
                    *ready &= !bit;
                    self.due[w] = a.next_due;
                    self.wake_on[w] = a.wake_on;
                } else if a.tick == tick && *pending & bit != 0 {
                    *pending &= !bit;
                    self.due[w] = a.next_due;
                    *published |= a.published;
                }
            }
            if *pending == 0 && *ready == 0 {
                return Ok(());
            }
            if t0.elapsed() < self.spin {
                std::hint::spin_loop();
                continue;
            }
            ipc::wait_event(&self.ack_listener, Duration::from_millis(5))?;
            checks += 1;
            if checks.is_multiple_of(8) {
                if let Some(i) = procs::check_exited(procs) {
                    bail!(Exited(i));
                }
                if let Some(sh) = shadow.as_deref_mut() {
                    if let Ok(Some(st)) = sh.child.try_wait() {
                        sh.exited = Some(st);
                        let bit = 1u64 << sh.index;
                        *pending &= !bit;
                        *ready &= !bit;
                        *shadow_exited = true;
                    }
                }
                if pixelstage_node::termination_requested() {
                    bail!(Interrupted);
                }
            }
            if t0.elapsed() > self.ack_timeout {
                let names: Vec<String> = (0..self.due.len())
                    .filter(|w| (*pending | *ready) & (1 << w) != 0)
                    .map(|w| {
                        procs
                            .iter()
                            .chain(shadow.as_deref())
                            .find(|p| p.index == w)
                            .map_or(format!("slot {w}"), |p| p.plan.entry.name.clone())
                    })
                    .collect();
                let what = if *ready != 0 {
                    "attach".to_string()
                } else {
                    format!("acknowledge tick {tick}")
                };
                bail!(
                    "process(es) {names:?} did not {what} within {} ms (run.ack_timeout_ms)",
                    self.ack_timeout.as_millis()
                );
            }
        }
    }

    /// Wait for the ready acknowledgements of the clock slots in `ready`.
    fn wait_attached(&mut self, mut ready: u64, procs: &mut [Running]) -> Result<()> {
        let mut none = false;
        self.wait_acks(
            Ack::READY,
            &mut 0,
            &mut ready,
            &mut 0,
            procs,
            None,
            &mut none,
        )
    }

    /// Wait for every worker's ready acknowledgement.
    pub fn wait_ready(&mut self, procs: &mut [Running]) -> Result<()> {
        let ready = procs.iter().fold(0u64, |m, p| m | 1u64 << p.index);
        self.wait_attached(ready, procs)
            .map_err(|e| match e.downcast_ref::<Exited>() {
                Some(&Exited(i)) => anyhow!("{}", procs::describe_exit(&procs[i])),
                None => e,
            })
    }

    fn send_tick(&self, w: usize, tick: u64, t_ns: u64, stop: bool) -> Result<()> {
        ipc::send(
            &self.ticks[w],
            Tick {
                stamp: Stamp {
                    t_ns,
                    pub_ns: t_ns,
                    seq: tick,
                    ..Stamp::default()
                },
                tick,
                stop: stop as u32,
                reserved: 0,
            },
        )?;
        self.wakes[w].notify().map_err(err("notify worker"))?;
        Ok(())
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
            rec.add(&s)?;
        }
        self.last_axes_um = rec.last_axes_um;
        self.last_plant = rec.last_plant;
        if let Some(tap) = &mut self.tap {
            tap.drain(tick, published)?;
        }
        Ok(())
    }

    /// Step the run through `total` ticks, recording every tick. Between ticks it
    /// takes swap requests (the replacement attaches while the clock waits, then
    /// runs alongside the old process, on its own clock slot, until it has taken
    /// over); a process that exits is restarted by its policy and handles the tick
    /// its predecessor did not finish.
    #[allow(clippy::too_many_arguments)]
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
                    Ok(Some(sw)) if sw.new.plan.entry.role != Role::Locator => {
                        self.finish_lockstep_swap(sw, k.saturating_sub(1), procs, rec)?;
                    }
                    Ok(sw) => shadow = sw,
                    Err(e) => match e.downcast_ref::<Exited>() {
                        // A process exited while the replacement attached: restart it
                        // by its policy (the clock waits for it), then go on.
                        Some(&Exited(i)) => {
                            self.restart(i, Some(k), procs, rec, &mut spawn)?;
                            self.wait_attached(1u64 << procs[i].index, procs)?;
                        }
                        None => return Err(e),
                    },
                }
            }
            let mut set = 0u64;
            for w in 0..self.due.len() {
                if self.due[w] <= k || self.wake_on[w] & published != 0 {
                    set |= 1 << w;
                }
            }
            published = 0;
            if set != 0 {
                for w in 0..self.due.len() {
                    if set & (1 << w) != 0 {
                        self.send_tick(w, k, k * tick_ns, false)?;
                    }
                }
                let mut ready = 0u64;
                // Restarted during this tick: the tick goes to them once they attached.
                let mut resend = 0u64;
                loop {
                    let mut shadow_exited = false;
                    let r = self.wait_acks(
                        k,
                        &mut set,
                        &mut ready,
                        &mut published,
                        procs,
                        shadow.as_mut().map(|s| &mut s.new),
                        &mut shadow_exited,
                    );
                    if shadow_exited {
                        if let Some(sw) = shadow.take() {
                            self.drop_slot(sw.new.index);
                            self.reply(
                                sw.id,
                                false,
                                &format!(
                                    "the replacement {:?} exited before it took over; {} keeps running",
                                    sw.new.plan.entry.name, sw.from
                                ),
                            );
                        }
                    }
                    match r {
                        Ok(()) => {
                            if resend == 0 {
                                break;
                            }
                            for w in 0..self.due.len() {
                                if resend & (1 << w) != 0 {
                                    self.send_tick(w, k, k * tick_ns, false)?;
                                }
                            }
                            set = resend;
                            resend = 0;
                        }
                        Err(e) if e.is::<Interrupted>() => {
                            self.abandon_swap(shadow.take(), "the run was interrupted");
                            return Ok(Stop::Interrupted);
                        }
                        Err(e) => {
                            let Some(&Exited(i)) = e.downcast_ref::<Exited>() else {
                                self.abandon_swap(shadow.take(), "the run failed");
                                return Err(e);
                            };
                            if let Some(sw) = shadow.take_if(|sw| sw.i == i) {
                                // The process being replaced died: its replacement,
                                // running already, takes over now.
                                let bit = 1u64 << procs[i].index;
                                set &= !bit;
                                resend &= !bit;
                                self.promote(sw, k, procs, rec);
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
                    }
                }
            }
            self.drain_telemetry(rec, Some(k), published)?;
            if let Some(sw) = shadow.take() {
                shadow = self.finish_lockstep_swap(sw, k, procs, rec)?;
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

    /// A realtime swap's replacement that failed (`what` it did): stop it, and tell the
    /// requester that the old process keeps running.
    fn refuse_swap(&self, mut sw: Swapping, what: &str) {
        procs::terminate(&mut sw.new);
        self.reply(
            sw.id,
            false,
            &format!(
                "the replacement {:?} {what}; {} keeps running",
                sw.new.plan.entry.name, sw.from
            ),
        );
    }

    /// A swap under way that will not finish: stop the replacement (the old process
    /// stays) and tell the requester why.
    fn abandon_swap(&mut self, sw: Option<Swapping>, why: &str) {
        if let Some(mut sw) = sw {
            procs::terminate(&mut sw.new);
            self.drop_slot(sw.new.index);
            self.reply(
                sw.id,
                false,
                &format!(
                    "{why} before the swap finished; {} was not replaced",
                    sw.from
                ),
            );
        }
    }

    /// Stop ticking clock slot `slot`.
    fn drop_slot(&mut self, slot: usize) {
        if slot < self.due.len() {
            self.due[slot] = u64::MAX;
            self.wake_on[slot] = 0;
        }
    }

    /// Restart process `i` by its policy (after the backoff, doubled for each restart
    /// within the window; the dead process's iceoryx2 resources removed first), in
    /// its own clock slot. Lockstep (`k`: the tick it did not finish): the caller
    /// waits for its ready acknowledgement.
    fn restart(
        &mut self,
        i: usize,
        k: Option<u64>,
        procs: &mut [Running],
        rec: &mut Recorder,
        spawn: &mut impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<()> {
        let detected = monotonic_ns();
        // Anything the dead process started goes with it.
        procs::signal_group(&procs[i], libc::SIGKILL);
        if !may_restart(&procs[i], detected) {
            bail!(
                "{}{}",
                procs::describe_exit(&procs[i]),
                not_restarted_because(&procs[i], detected)
            );
        }
        let old = &procs[i];
        let e = &old.plan.entry;
        // Back off, doubling for each restart within the policy's window.
        let recent = recent_restarts(old, detected);
        std::thread::sleep(Duration::from_millis(
            e.restart_backoff_ms.saturating_mul(1u64 << recent.min(10)),
        ));
        let _ = ipc::cleanup_dead_nodes(&self.run_id);
        // A simulated stage does not jump when its servo process dies: the new
        // motion process starts with the axes where the old one's drive left them.
        let mut plan = old.plan.clone();
        if let (Role::Motion, Some(axes)) = (e.role, rec.last_axes_um) {
            resume_at(&mut plan, axes, rec.last_plant);
        }
        let mut new = spawn(&plan, old.index, old.generation + 1, old.restarts.len() + 1)?;
        let restarted = monotonic_ns();
        new.restarts = old.restarts.clone();
        new.restarts.push(restarted);
        let exit = procs::exit_text(old);
        let when = match k {
            Some(k) => format!("at tick {k}; the clock waits for its replacement"),
            None => format!("{} ms to restart", (restarted - detected) / 1_000_000),
        };
        eprintln!(
            "pixelstage: process {:?} exited ({exit}); restarted as generation {} ({when})",
            e.name, new.generation
        );
        rec.restarts.push(crate::record::RestartEvent {
            process: e.name.clone(),
            exit,
            generation: new.generation,
            detected_mono_ns: detected,
            restarted_mono_ns: restarted,
            first_measurement_mono_ns: 0,
            // A new servo loop counts its measurements from zero.
            measurements_at_exit: if e.role == Role::Motion {
                0
            } else {
                rec.measurements
            },
        });
        procs[i] = new;
        Ok(())
    }

    /// Between ticks: take a swap request, start the replacement on a clock slot of
    /// its own and wait until it attached (the clock stands still meanwhile).
    fn start_lockstep_swap(
        &mut self,
        k: u64,
        procs: &mut [Running],
        standby: &[procs::Plan],
        spawn: &mut impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<Option<Swapping>> {
        let Some((r, i, plan)) = self.next_valid_swap(procs, standby)? else {
            return Ok(None);
        };
        let slot = self.due.len();
        if slot >= 64 {
            self.reply(
                r.id,
                false,
                "too many swaps in one lockstep run (64 clock slots)",
            );
            return Ok(None);
        }
        let (t, w) = clock_slot(&self.node, &self.run_id, slot)?;
        self.ticks.push(t);
        self.wakes.push(w);
        self.due.push(u64::MAX);
        self.wake_on.push(0);
        let requested = monotonic_ns();
        let from = procs[i].plan.entry.name.clone();
        let mut new = match spawn(&plan, slot, procs[i].generation + 1, 0) {
            Ok(n) => n,
            Err(e) => {
                self.reply(
                    r.id,
                    false,
                    &format!("the replacement did not start: {e:#}; {from} keeps running"),
                );
                return Ok(None);
            }
        };
        eprintln!(
            "pixelstage: swap {} at tick {k}: starting {:?} (generation {}) to replace {from:?}",
            plan.entry.role.as_str(),
            plan.entry.name,
            new.generation
        );
        let mut ready = 1u64 << slot;
        let mut exited = false;
        let attached = self.wait_acks(
            Ack::READY,
            &mut 0,
            &mut ready,
            &mut 0,
            procs,
            Some(&mut new),
            &mut exited,
        );
        let other_exit = attached
            .as_ref()
            .err()
            .and_then(|e| e.downcast_ref::<Exited>().map(|x| x.0));
        if exited || attached.is_err() {
            procs::terminate(&mut new);
            self.drop_slot(slot);
            let why = match attached {
                Err(e) if !exited => format!("{e:#}"),
                _ => "it exited before it attached".to_string(),
            };
            self.reply(
                r.id,
                false,
                &format!(
                    "the replacement {:?} did not attach: {why}; {from} keeps running",
                    plan.entry.name
                ),
            );
            if let Some(i) = other_exit {
                // Not the replacement: a process of the run exited meanwhile.
                bail!(Exited(i));
            }
            return Ok(None);
        }
        Ok(Some(Swapping {
            id: r.id,
            i,
            requested,
            requested_tick: k,
            attached: monotonic_ns(),
            from,
            new,
        }))
    }

    /// After tick `k`: has the replacement taken over? A locator once the servo loop
    /// acts on its measurements (both run until then, so no measurement is missed);
    /// any other role at once. Then the old process stops.
    fn finish_lockstep_swap(
        &mut self,
        sw: Swapping,
        k: u64,
        procs: &mut [Running],
        rec: &mut Recorder,
    ) -> Result<Option<Swapping>> {
        let locator = sw.new.plan.entry.role == Role::Locator;
        if locator && rec.meas_generation < sw.new.generation {
            if k.saturating_sub(sw.requested_tick) > LOCKSTEP_SWAP_TICKS {
                let why = format!(
                    "the servo loop took no measurement from the replacement {:?} within {LOCKSTEP_SWAP_TICKS} ticks",
                    sw.new.plan.entry.name
                );
                self.abandon_swap(Some(sw), &why);
                return Ok(None);
            }
            return Ok(Some(sw));
        }
        self.promote(sw, k, procs, rec);
        Ok(None)
    }

    /// The replacement takes the old process's place (after tick `k`); the old one
    /// stops, or has stopped already.
    fn promote(&mut self, sw: Swapping, k: u64, procs: &mut [Running], rec: &mut Recorder) {
        let old_slot = procs[sw.i].index;
        let mut old = std::mem::replace(&mut procs[sw.i], sw.new);
        // The old process leaves between ticks: no tick for it any more.
        self.drop_slot(old_slot);
        procs::terminate(&mut old);
        let _ = ipc::cleanup_dead_nodes(&self.run_id);
        let done = monotonic_ns();
        self.record_swap(
            &sw.from,
            sw.id,
            sw.i,
            procs,
            rec,
            [sw.requested, sw.attached, done],
            [sw.requested_tick, k],
        );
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
        let slots: Vec<usize> = procs
            .iter()
            .filter(|p| p.exited.is_none())
            .map(|p| p.index)
            .collect();
        for slot in slots {
            let _ = self.send_tick(slot, u64::MAX - 1, 0, true);
        }
    }

    /// Start the workers on CLOCK_MONOTONIC and record until the duration has passed.
    fn reply(&self, id: u64, ok: bool, message: &str) {
        if !ok {
            eprintln!("pixelstage: swap refused: {message}");
        }
        let _ = ipc::send(
            &self.swap_replies,
            SwapReply {
                id,
                ok: ok as u64,
                message: to_field(message),
            },
        );
    }

    /// The next swap request not taken before.
    fn next_swap_request(&self) -> Result<Option<SwapRequest>> {
        while let Some(r) = self
            .swap_requests
            .receive()
            .map_err(err("receive swap request"))?
        {
            let mut ids = self.swap_ids.borrow_mut();
            if ids.contains(&r.id) {
                continue;
            }
            if ids.len() == 32 {
                ids.pop_front();
            }
            ids.push_back(r.id);
            return Ok(Some(*r));
        }
        Ok(None)
    }

    /// The next swap request that names a role of the run and a standby entry of that
    /// role (others are answered with the reason): the request, the index of the
    /// process to replace, and the entry.
    fn next_valid_swap(
        &self,
        procs: &[Running],
        standby: &[procs::Plan],
    ) -> Result<Option<(SwapRequest, usize, procs::Plan)>> {
        while let Some(r) = self.next_swap_request()? {
            match resolve_swap(&r, procs, standby, &self.allow) {
                Ok((i, mut plan)) => {
                    // Like a restarted one, a motion process swapped in finds the
                    // simulated stage where the old one's drive has it.
                    if let (Role::Motion, Some(axes)) = (plan.entry.role, self.last_axes_um) {
                        resume_at(&mut plan, axes, self.last_plant);
                    }
                    return Ok(Some((r, i, plan)));
                }
                Err(why) => self.reply(r.id, false, &why),
            }
        }
        Ok(None)
    }

    /// A process that exits is restarted by its policy (`restart`, backoff, limit per
    /// window) through `respawn`; the others keep running.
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
        rec.epoch_mono_ns = epoch;
        loop {
            let now = monotonic_ns();
            if now >= end {
                break;
            }
            self.drain_telemetry(rec, None, 0)?;
            self.watch_heartbeats(launch, procs)?;
            if let Some(i) = procs::check_exited(procs) {
                match swapping.take_if(|sw| sw.i == i) {
                    // The process being replaced died: its replacement takes over.
                    Some(sw) => {
                        let tick = |m: u64| m.saturating_sub(rec.epoch_mono_ns) / self.tick_ns;
                        let k = tick(monotonic_ns());
                        let attached = monotonic_ns();
                        self.promote(
                            Swapping {
                                attached,
                                requested_tick: tick(sw.requested),
                                ..sw
                            },
                            k,
                            procs,
                            rec,
                        );
                    }
                    None => self.restart(i, None, procs, rec, &mut spawn)?,
                }
            }
            if !rec.restarts.is_empty() || swapping.is_some() {
                // A restarted or swapped-in worker needs the start epoch: deliver the
                // control service's history to subscribers that attached since.
                use iceoryx2::port::update_connections::UpdateConnections;
                let _ = self.control.update_connections();
            }
            for r in rec.restarts.iter_mut() {
                if r.first_measurement_mono_ns == 0 && rec.measurements > r.measurements_at_exit {
                    r.first_measurement_mono_ns = monotonic_ns();
                }
            }
            swapping = self.serve_swaps(swapping, procs, rec, standby, &mut spawn)?;
            if pixelstage_node::termination_requested() {
                if let Some(mut sw) = swapping.take() {
                    procs::terminate(&mut sw.new);
                }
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

impl Master {
    /// Take the heartbeats; a process that has sent some and then none for
    /// `run.heartbeat_timeout_ms` is hung: kill it (SIGKILL), so that the exit is
    /// seen and its restart policy applies.
    fn watch_heartbeats(&mut self, launch: &Launch, procs: &mut [Running]) -> Result<()> {
        while let Some(h) = self
            .heartbeats
            .receive()
            .map_err(err("receive heartbeat"))?
        {
            self.last_beat
                .insert((h.worker, h.stamp.generation), h.stamp.pub_ns);
        }
        let timeout = launch.run.heartbeat_timeout_ms.saturating_mul(1_000_000);
        if timeout == 0 {
            return Ok(());
        }
        let now = monotonic_ns();
        for p in procs
            .iter_mut()
            .filter(|p| p.exited.is_none() && p.hung.is_none())
        {
            let key = (p.index as u32, p.generation as u32);
            let Some(&last) = self.last_beat.get(&key) else {
                continue;
            };
            let silent = now.saturating_sub(last);
            if silent > timeout {
                let why = format!(
                    "no heartbeat for {} ms (run.heartbeat_timeout_ms = {}): killed as hung",
                    silent / 1_000_000,
                    launch.run.heartbeat_timeout_ms
                );
                eprintln!("pixelstage: process {:?}: {why}", p.plan.entry.name);
                procs::signal_group(p, libc::SIGKILL);
                p.hung = Some(why);
            }
        }
        Ok(())
    }

    /// Take swap requests, start replacements, hand over once they attached.
    fn serve_swaps(
        &self,
        swapping: Option<Swapping>,
        procs: &mut [Running],
        rec: &mut Recorder,
        standby: &[procs::Plan],
        spawn: &mut impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<Option<Swapping>> {
        let Some(mut sw) = swapping else {
            let Some((r, i, plan)) = self.next_valid_swap(procs, standby)? else {
                return Ok(None);
            };
            let role = plan.entry.role.as_str();
            let entry = plan.entry.name.as_str();
            let requested = monotonic_ns();
            let new = match spawn(&plan, procs[i].index, procs[i].generation + 1, 0) {
                Ok(n) => n,
                Err(e) => {
                    self.reply(
                        r.id,
                        false,
                        &format!(
                            "the replacement did not start: {e:#}; {} keeps running",
                            procs[i].plan.entry.name
                        ),
                    );
                    return Ok(None);
                }
            };
            eprintln!(
                "pixelstage: swap {role}: starting {entry:?} (generation {}) to replace {:?}",
                new.generation, procs[i].plan.entry.name
            );
            return Ok(Some(Swapping {
                id: r.id,
                i,
                requested,
                attached: 0,
                requested_tick: 0,
                from: procs[i].plan.entry.name.clone(),
                new,
            }));
        };
        let now = monotonic_ns();
        if let Ok(Some(st)) = sw.new.child.try_wait() {
            self.refuse_swap(sw, &format!("exited before it attached ({st})"));
            return Ok(None);
        }
        // Attached: a locator once the servo loop acts on its measurements; any
        // other role once its iceoryx2 node is alive and 100 ms have passed.
        let attached = if sw.new.plan.entry.role == pixelstage_interfaces::launch::Role::Locator {
            rec.meas_generation >= sw.new.generation
        } else {
            now - sw.requested > 100_000_000 && node_alive(&self.run_id, &sw.new)
        };
        if !attached {
            if now - sw.requested > 10_000_000_000 {
                self.refuse_swap(sw, "never attached within 10 s");
                return Ok(None);
            }
            return Ok(Some(sw));
        }
        let attached_at = now;
        let mut old = std::mem::replace(&mut procs[sw.i], sw.new);
        procs::terminate(&mut old);
        let _ = ipc::cleanup_dead_nodes(&self.run_id);
        let done = monotonic_ns();
        let tick = |mono: u64| mono.saturating_sub(rec.epoch_mono_ns) / self.tick_ns;
        let ticks = [tick(sw.requested), tick(done)];
        self.record_swap(
            &sw.from,
            sw.id,
            sw.i,
            procs,
            rec,
            [sw.requested, attached_at, done],
            ticks,
        );
        Ok(None)
    }

    /// Record a finished swap, tell the user, answer the request.
    #[allow(clippy::too_many_arguments)]
    fn record_swap(
        &self,
        from: &str,
        id: u64,
        i: usize,
        procs: &[Running],
        rec: &mut Recorder,
        [requested, attached, done]: [u64; 3],
        [requested_tick, done_tick]: [u64; 2],
    ) {
        let to = procs[i].plan.entry.name.clone();
        let msg = format!(
            "swapped {from} -> {to} (generation {}): attached {:.1} ms after the request, old one stopped {:.1} ms later",
            procs[i].generation,
            attached.saturating_sub(requested) as f64 * 1e-6,
            done.saturating_sub(attached) as f64 * 1e-6
        );
        eprintln!("pixelstage: {msg}");
        rec.swaps.push(crate::record::SwapEvent {
            role: procs[i].plan.entry.role.as_str().to_string(),
            from: from.to_string(),
            to,
            generation: procs[i].generation,
            requested_mono_ns: requested,
            attached_mono_ns: attached,
            done_mono_ns: done,
            requested_tick,
            done_tick,
        });
        self.reply(id, true, &msg);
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

/// Check a swap request against the run: the index of the process it replaces and
/// the plan of its replacement (a standby entry, or the program the request names),
/// or why not.
fn resolve_swap(
    r: &SwapRequest,
    procs: &[Running],
    standby: &[procs::Plan],
    allow: &[String],
) -> Result<(usize, procs::Plan), String> {
    let (role, entry) = (from_field(&r.role), from_field(&r.entry));
    let Some(i) = procs
        .iter()
        .position(|p| p.plan.entry.role.as_str() == role)
    else {
        let roles: Vec<&str> = procs.iter().map(|p| p.plan.entry.role.as_str()).collect();
        return Err(format!("unknown role {role:?} (this run has {roles:?})"));
    };
    let binary = from_field(&r.binary);
    if !binary.is_empty() {
        let args: Vec<String> = from_field(&r.args)
            .split(SwapRequest::ARG_SEPARATOR)
            .filter(|a| !a.is_empty())
            .map(str::to_string)
            .collect();
        let name = format!("{role}-{}", procs[i].generation + 1);
        return procs::ad_hoc(&procs[i].plan, &name, &binary, args, allow)
            .map(|p| (i, p))
            .map_err(|e| format!("{e:#}"));
    }
    let Some(plan) = standby.iter().find(|p| p.entry.name == entry) else {
        let names: Vec<&str> = standby.iter().map(|p| p.entry.name.as_str()).collect();
        return Err(format!(
            "unknown standby entry {entry:?} (the launch file's [[standby]]: {names:?})"
        ));
    };
    if plan.entry.role.as_str() != role {
        return Err(format!(
            "standby entry {entry:?} is a {} process, not a {role}",
            plan.entry.role.as_str()
        ));
    }
    Ok((i, plan.clone()))
}

/// The tick publisher and wake notifier of clock slot `slot` (a process's index in
/// the launch file; a lockstep swap's replacement gets a slot of its own).
fn clock_slot(node: &Node<Svc>, run_id: &str, slot: usize) -> Result<(Pub<Tick>, Notifier<Svc>)> {
    let tq = ipc::Qos {
        history: 0,
        buffer: 4,
        max_publishers: 2,
        max_subscribers: 2,
    };
    let name = slot.to_string();
    let t = ipc::open_typed::<Tick>(node, &names::tick_service(run_id, &name), tq)?
        .publisher_builder()
        .create()
        .map_err(err("create tick publisher"))?;
    let w = ipc::event(node, &names::wake_event(run_id, &name))?
        .notifier_builder()
        .create()
        .map_err(err("create wake notifier"))?;
    Ok((t, w))
}

/// A process exited during a lockstep tick: its index in the process list.
#[derive(Debug)]
struct Exited(usize);

impl std::fmt::Display for Exited {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "process {} exited", self.0)
    }
}

impl std::error::Error for Exited {}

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

/// Whether the policy of the exited process `p` allows a restart at `now_ns`.
fn may_restart(p: &Running, now_ns: u64) -> bool {
    use pixelstage_interfaces::launch::RestartPolicy;
    let e = &p.plan.entry;
    let failed = p.exited.is_some_and(|s| !s.success());
    let allowed = match e.restart {
        RestartPolicy::Never => false,
        RestartPolicy::OnFailure => failed,
        RestartPolicy::Always => true,
    };
    allowed && recent_restarts(p, now_ns) < e.restart_limit
}

/// Why the exited process `p` is not restarted at `now_ns`, as a sentence to append
/// to its exit (empty when its policy does not restart it at all).
fn not_restarted_because(p: &Running, now_ns: u64) -> String {
    use pixelstage_interfaces::launch::RestartPolicy;
    let e = &p.plan.entry;
    let failed = p.exited.is_some_and(|s| !s.success());
    match e.restart {
        RestartPolicy::Never => "\n    not restarted: its restart policy is \"never\"".to_string(),
        RestartPolicy::OnFailure if !failed => {
            "\n    not restarted: it exited successfully and its restart policy is \"on-failure\""
                .to_string()
        }
        _ => format!(
            "\n    not restarted: restart limit reached ({} restarts within {} s, restart_limit = {})",
            recent_restarts(p, now_ns),
            e.restart_window_s,
            e.restart_limit
        ),
    }
}

/// How often `p`'s process was restarted within its policy's window before `now_ns`.
fn recent_restarts(p: &Running, now_ns: u64) -> u32 {
    let window = (p.plan.entry.restart_window_s * 1e9) as u64;
    p.restarts
        .iter()
        .filter(|&&t| now_ns.saturating_sub(t) < window)
        .count() as u32
}

/// Marker error: the orchestrator was asked to stop.
#[derive(Debug)]
struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted")
    }
}

impl std::error::Error for Interrupted {}
