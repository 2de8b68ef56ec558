//! One swap state machine for both clock modes: requested -> attached -> taken over,
//! or refused at any point with the reason.
//!
//! - Requested: the replacement was started. It is attached once it answered on the
//!   clock (lockstep: its ready acknowledgement, while the clock stands still) or,
//!   in realtime, once its iceoryx2 node is alive and 100 ms have passed.
//! - Attached: a locator has taken over once the servo loop acts on its
//!   measurements (old and new run side by side until then, so that no measurement
//!   is missed); any other role at once.
//! - Refused: the replacement exited, or did not get there within [`SWAP_LIMIT_NS`]
//!   of the request (simulated time in lockstep, CLOCK_MONOTONIC in realtime).
//!
//! The machine decides; the master acts on its verdict (promote the replacement,
//! or stop it and answer the request).

use anyhow::Result;
use pixelstage_interfaces::ipc;
use pixelstage_interfaces::launch::Role;
use pixelstage_interfaces::msg::{from_field, to_field, SwapReply, SwapRequest};
use pixelstage_interfaces::time::monotonic_ns;

use super::barrier::{Round, MAX_SLOTS};
use super::{err, node_alive, Master, RunError};
use crate::procs::{self, Running};
use crate::record::{Recorder, SwapEvent};

/// How long a replacement has to attach and take over, ns of the run's clock.
pub const SWAP_LIMIT_NS: u64 = 10_000_000_000;

/// Where a swap is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// The replacement was started.
    Requested,
    /// It answered; not yet acted on (a locator).
    Attached,
}

/// What the master has seen of the replacement since the last step.
#[derive(Debug, Clone, Copy, Default)]
pub struct Seen {
    /// ns of the run's clock since the request.
    pub elapsed_ns: u64,
    /// It attached (lockstep: ready acknowledgement; realtime: node alive).
    pub attached: bool,
    /// It exited.
    pub exited: bool,
    /// The generation of the vision process the servo loop acts on.
    pub meas_generation: u64,
}

/// The master's next action.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Nothing to do yet.
    Wait,
    /// The replacement takes the old process's place.
    TakeOver,
    /// The swap fails: why, as the end of "the replacement NAME ...".
    Refuse(String),
}

/// The state of one swap, apart from the processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwapState {
    /// Where it is.
    pub phase: Phase,
    /// The role swapped.
    pub role: Role,
    /// The replacement's generation.
    pub generation: u64,
}

impl SwapState {
    /// A replacement of `role`, generation `generation`, just started.
    pub fn new(role: Role, generation: u64) -> Self {
        Self {
            phase: Phase::Requested,
            role,
            generation,
        }
    }

    /// One step on what was `seen`.
    pub fn step(&mut self, seen: &Seen) -> Verdict {
        if self.phase == Phase::Requested {
            if seen.exited {
                return Verdict::Refuse("exited before it attached".into());
            }
            if !seen.attached {
                return self.within_limit(seen, "never attached");
            }
            self.phase = Phase::Attached;
        }
        if seen.exited {
            return Verdict::Refuse("exited before it took over".into());
        }
        if self.role == Role::Locator && seen.meas_generation < self.generation {
            return self.within_limit(seen, "got no measurement acted on by the servo loop");
        }
        Verdict::TakeOver
    }

    fn within_limit(&self, seen: &Seen, what: &str) -> Verdict {
        if seen.elapsed_ns > SWAP_LIMIT_NS {
            Verdict::Refuse(format!("{what} within {} s", SWAP_LIMIT_NS / 1_000_000_000))
        } else {
            Verdict::Wait
        }
    }
}

/// A swap under way.
pub struct Swapping {
    /// The request's id.
    pub id: u64,
    /// Index in the process list of the process being replaced.
    pub i: usize,
    /// The replacement.
    pub new: Running,
    /// The name of the process being replaced.
    pub from: String,
    /// CLOCK_MONOTONIC of the request and of the replacement's attaching.
    pub requested: u64,
    pub attached: u64,
    /// The tick at which the request was taken.
    pub requested_tick: u64,
    /// Whether the replacement has a clock slot of its own (lockstep), to drop
    /// when it is refused.
    pub own_slot: bool,
    /// Where it is.
    pub state: SwapState,
}

impl Master {
    /// Answer swap request `id`.
    fn reply(&self, id: u64, ok: bool, message: &str) {
        if !ok {
            tracing::warn!("swap refused: {message}");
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
                    if plan.entry.role == Role::Motion {
                        self.seen.resume(&mut plan);
                    }
                    return Ok(Some((r, i, plan)));
                }
                Err(why) => self.reply(r.id, false, &why),
            }
        }
        Ok(None)
    }

    /// Lockstep, between ticks: take a swap request, start the replacement on a
    /// clock slot of its own and wait until it attached (the clock stands still
    /// meanwhile). A process of the run that exits meanwhile is
    /// [`RunError::Exited`] (the swap is refused).
    pub(super) fn start_lockstep_swap(
        &mut self,
        k: u64,
        procs: &mut [Running],
        standby: &[procs::Plan],
        spawn: &mut impl FnMut(&procs::Plan, usize, u64, usize) -> Result<Running>,
    ) -> Result<Option<Swapping>, RunError> {
        let Some((r, i, plan)) = self.next_valid_swap(procs, standby)? else {
            return Ok(None);
        };
        let slot = self.barrier.slots();
        if slot >= MAX_SLOTS {
            self.reply(
                r.id,
                false,
                "too many swaps in one lockstep run (64 clock slots)",
            );
            return Ok(None);
        }
        self.io.add_slot(&self.node, &self.run_id)?;
        self.barrier.add_slot();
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
        tracing::info!(
            role = plan.entry.role.as_str(),
            tick = k,
            "swap: starting {:?} (generation {}) to replace {from:?}",
            plan.entry.name,
            new.generation
        );
        eprintln!(
            "pixelstage: swap {} at tick {k}: starting {:?} (generation {}) to replace {from:?}",
            plan.entry.role.as_str(),
            plan.entry.name,
            new.generation
        );
        let mut round = Round::attach(1u64 << slot);
        let attached = self.wait_round(&mut round, procs, Some(&mut new));
        let exited = round.exited != 0;
        if let Err(e) = attached {
            let other_exit = match e {
                RunError::Exited(i) => Some(i),
                _ => None,
            };
            let why = if exited {
                "it exited before it attached".to_string()
            } else {
                format!("{:#}", self.explain(e, procs, Some(&new)))
            };
            procs::terminate(&mut new);
            self.barrier.drop_slot(slot);
            self.reply(
                r.id,
                false,
                &format!(
                    "the replacement {:?} did not attach: {why}; {from} keeps running",
                    plan.entry.name
                ),
            );
            // Not the replacement: a process of the run exited meanwhile.
            return match other_exit {
                Some(i) => Err(RunError::Exited(i)),
                None => Ok(None),
            };
        }
        let state = SwapState::new(plan.entry.role, new.generation);
        let mut sw = Swapping {
            id: r.id,
            i,
            requested,
            requested_tick: k,
            attached: 0,
            from,
            own_slot: true,
            state,
            new,
        };
        if !exited {
            sw.attached = monotonic_ns();
        }
        Ok(Some(sw))
    }

    /// What lockstep tick `k` shows of swap `sw` (its replacement attached when it
    /// started; `exited` since).
    pub(super) fn lockstep_seen(&self, sw: &Swapping, k: u64, exited: bool) -> Seen {
        Seen {
            elapsed_ns: k
                .saturating_sub(sw.requested_tick)
                .saturating_mul(self.tick_ns),
            attached: sw.attached != 0,
            exited: exited || sw.new.exited.is_some(),
            meas_generation: self.seen.meas_generation,
        }
    }

    /// Step swap `sw` on what was `seen` and act on the verdict: the swap goes on,
    /// or the replacement takes over (after tick `done_tick`; realtime: `None`, the
    /// tick it happens at), or it is refused. Returns the swap if it goes on.
    pub(super) fn swap_step(
        &mut self,
        mut sw: Swapping,
        seen: Seen,
        done_tick: impl Into<Option<u64>>,
        procs: &mut [Running],
        rec: &mut Recorder,
    ) -> Option<Swapping> {
        let verdict = sw.state.step(&seen);
        if sw.state.phase == Phase::Attached && sw.attached == 0 {
            sw.attached = monotonic_ns();
        }
        match verdict {
            Verdict::Wait => Some(sw),
            Verdict::TakeOver => {
                self.promote(sw, done_tick.into(), procs, rec);
                None
            }
            Verdict::Refuse(what) => {
                self.refuse(sw, &what);
                None
            }
        }
    }

    /// The replacement takes the old process's place (after tick `done_tick`,
    /// realtime: now); the old one stops, or has stopped already.
    pub(super) fn promote(
        &mut self,
        sw: Swapping,
        done_tick: Option<u64>,
        procs: &mut [Running],
        rec: &mut Recorder,
    ) {
        let old_slot = procs[sw.i].index;
        let own_slot = sw.own_slot;
        let mut old = std::mem::replace(&mut procs[sw.i], sw.new);
        if own_slot {
            // The old process leaves between ticks: no tick for it any more.
            self.barrier.drop_slot(old_slot);
        }
        procs::terminate(&mut old);
        let _ = ipc::cleanup_dead_nodes(&self.run_id);
        let done = monotonic_ns();
        let done_tick = done_tick.unwrap_or_else(|| self.realtime_tick(done));
        self.record_swap(
            &sw.from,
            sw.id,
            sw.i,
            procs,
            rec,
            [sw.requested, sw.attached, done],
            [sw.requested_tick, done_tick],
        );
    }

    /// Stop a swap's replacement (and stop ticking its clock slot).
    fn stop_replacement(&mut self, sw: &mut Swapping) {
        procs::terminate(&mut sw.new);
        if sw.own_slot {
            self.barrier.drop_slot(sw.new.index);
        }
    }

    /// A swap whose replacement failed (`what` it did): stop the replacement, and tell
    /// the requester that the old process keeps running.
    fn refuse(&mut self, mut sw: Swapping, what: &str) {
        let status = sw.new.exited.map_or(String::new(), |st| format!(" ({st})"));
        self.stop_replacement(&mut sw);
        self.reply(
            sw.id,
            false,
            &format!(
                "the replacement {:?} {what}{status}; {} keeps running",
                sw.new.plan.entry.name, sw.from
            ),
        );
    }

    /// A swap under way that will not finish because the run does not go on: stop
    /// the replacement (the old process stays) and tell the requester why.
    pub(super) fn abandon_swap(&mut self, sw: Option<Swapping>, why: &str) {
        if let Some(mut sw) = sw {
            self.stop_replacement(&mut sw);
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

    /// Realtime: take swap requests, start replacements (on the old process's clock
    /// slot), and step the swap under way.
    pub(super) fn serve_swaps(
        &mut self,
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
            tracing::info!(
                role,
                "swap: starting {entry:?} (generation {}) to replace {:?}",
                new.generation,
                procs[i].plan.entry.name
            );
            eprintln!(
                "pixelstage: swap {role}: starting {entry:?} (generation {}) to replace {:?}",
                new.generation, procs[i].plan.entry.name
            );
            return Ok(Some(Swapping {
                id: r.id,
                i,
                requested,
                attached: 0,
                requested_tick: self.realtime_tick(requested),
                from: procs[i].plan.entry.name.clone(),
                own_slot: false,
                state: SwapState::new(plan.entry.role, new.generation),
                new,
            }));
        };
        let now = monotonic_ns();
        let exited = match sw.new.child.try_wait() {
            Ok(Some(st)) => {
                sw.new.exited = Some(st);
                true
            }
            _ => false,
        };
        let elapsed_ns = now.saturating_sub(sw.requested);
        // Attached once its iceoryx2 node is alive and 100 ms have passed.
        let attached = sw.state.phase == Phase::Attached
            || (!exited && elapsed_ns > 100_000_000 && node_alive(&self.run_id, &sw.new));
        let seen = Seen {
            elapsed_ns,
            attached,
            exited,
            meas_generation: self.seen.meas_generation,
        };
        Ok(self.swap_step(sw, seen, None, procs, rec))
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
        tracing::info!("{msg}");
        eprintln!("pixelstage: {msg}");
        rec.swaps.push(SwapEvent {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(elapsed_s: f64) -> Seen {
        Seen {
            elapsed_ns: (elapsed_s * 1e9) as u64,
            ..Seen::default()
        }
    }

    #[test]
    fn any_role_but_a_locator_takes_over_once_attached() {
        for role in [Role::Camera, Role::Motion, Role::Supervisor] {
            let mut s = SwapState::new(role, 1);
            assert_eq!(s.step(&seen(0.05)), Verdict::Wait);
            assert_eq!(s.phase, Phase::Requested);
            let v = s.step(&Seen {
                attached: true,
                ..seen(0.2)
            });
            assert_eq!(v, Verdict::TakeOver, "{role:?}");
        }
    }

    #[test]
    fn a_locator_takes_over_once_the_servo_loop_acts_on_its_measurements() {
        let mut s = SwapState::new(Role::Locator, 2);
        let attached = Seen {
            attached: true,
            meas_generation: 1,
            ..seen(0.1)
        };
        assert_eq!(s.step(&attached), Verdict::Wait);
        assert_eq!(s.phase, Phase::Attached);
        // Attached stays attached whatever the next observation says of attaching.
        let v = s.step(&Seen {
            meas_generation: 2,
            ..seen(0.3)
        });
        assert_eq!(v, Verdict::TakeOver);
    }

    #[test]
    fn a_replacement_that_exits_is_refused_saying_when() {
        let mut s = SwapState::new(Role::Locator, 1);
        let exited = Seen {
            exited: true,
            ..seen(0.1)
        };
        assert_eq!(
            s.clone().step(&exited),
            Verdict::Refuse("exited before it attached".into())
        );
        s.step(&Seen {
            attached: true,
            ..seen(0.1)
        });
        assert_eq!(
            s.step(&exited),
            Verdict::Refuse("exited before it took over".into())
        );
    }

    #[test]
    fn a_replacement_that_does_not_get_there_in_time_is_refused() {
        let mut s = SwapState::new(Role::Camera, 1);
        assert_eq!(s.step(&seen(9.9)), Verdict::Wait);
        assert_eq!(
            s.step(&seen(10.1)),
            Verdict::Refuse("never attached within 10 s".into())
        );
        let mut s = SwapState::new(Role::Locator, 1);
        let attached = Seen {
            attached: true,
            ..seen(1.0)
        };
        assert_eq!(s.step(&attached), Verdict::Wait);
        assert_eq!(
            s.step(&seen(10.5)),
            Verdict::Refuse("got no measurement acted on by the servo loop within 10 s".into())
        );
    }
}
