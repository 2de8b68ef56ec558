//! Supervision: the restart policy with its backoff and window, and the heartbeat
//! watchdog. The decisions ([`Policy`], [`Heartbeats`]) are plain values, tested
//! here; [`Master::restart`] and [`Master::watch_heartbeats`] act on them.

use std::collections::HashMap;
use std::time::Duration;

use anyhow::{bail, Result};
use pixelstage_interfaces::ipc;
use pixelstage_interfaces::launch::{Launch, ProcessEntry, RestartPolicy, Role};
use pixelstage_interfaces::time::monotonic_ns;

use super::{err, Master};
use crate::procs::{self, Running};
use crate::record::{Recorder, RestartEvent};

/// A process's restart policy, from its launch entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    /// When it is restarted.
    pub restart: RestartPolicy,
    /// Restarts allowed within `window_ns`.
    pub limit: u32,
    /// The window, ns.
    pub window_ns: u64,
    /// The first restart's backoff, ms; doubled for each restart within the window.
    pub backoff_ms: u64,
}

impl Policy {
    /// The policy of launch entry `e`.
    pub fn of(e: &ProcessEntry) -> Self {
        Self {
            restart: e.restart,
            limit: e.restart_limit,
            window_ns: (e.restart_window_s * 1e9) as u64,
            backoff_ms: e.restart_backoff_ms,
        }
    }

    /// Restarts (CLOCK_MONOTONIC ns) within the window before `now`.
    pub fn recent(&self, restarts: &[u64], now: u64) -> u32 {
        restarts
            .iter()
            .filter(|&&t| now.saturating_sub(t) < self.window_ns)
            .count() as u32
    }

    /// Whether a process that exited (`failed`: not successfully) after `restarts`
    /// is restarted at `now`.
    pub fn may_restart(&self, failed: bool, restarts: &[u64], now: u64) -> bool {
        let allowed = match self.restart {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => failed,
            RestartPolicy::Always => true,
        };
        allowed && self.recent(restarts, now) < self.limit
    }

    /// How long to wait before restarting: the backoff, doubled for each restart
    /// within the window (at most 2^10 times).
    pub fn backoff(&self, restarts: &[u64], now: u64) -> Duration {
        let recent = self.recent(restarts, now).min(10);
        Duration::from_millis(self.backoff_ms.saturating_mul(1u64 << recent))
    }

    /// Why it is not restarted, as a sentence to append to its exit.
    pub fn why_not(&self, failed: bool, restarts: &[u64], now: u64, window_s: f64) -> String {
        match self.restart {
            RestartPolicy::Never => {
                "\n    not restarted: its restart policy is \"never\"".to_string()
            }
            RestartPolicy::OnFailure if !failed => {
                "\n    not restarted: it exited successfully and its restart policy is \"on-failure\""
                    .to_string()
            }
            _ => format!(
                "\n    not restarted: restart limit reached ({} restarts within {} s, restart_limit = {})",
                self.recent(restarts, now),
                window_s,
                self.limit
            ),
        }
    }
}

/// The heartbeat watchdog's memory: the newest heartbeat per (clock slot,
/// generation), CLOCK_MONOTONIC ns.
#[derive(Debug, Default)]
pub struct Heartbeats {
    last: HashMap<(u32, u32), u64>,
}

impl Heartbeats {
    /// Slot `worker`, generation `generation` sent a heartbeat at `at_ns`.
    pub fn beat(&mut self, worker: u32, generation: u32, at_ns: u64) {
        self.last.insert((worker, generation), at_ns);
    }

    /// How long slot `worker`, generation `generation` has been silent at `now`, if
    /// it has been longer than `timeout_ns` (0: never); a process that never sent a
    /// heartbeat is not judged.
    pub fn silent(&self, worker: u32, generation: u32, now: u64, timeout_ns: u64) -> Option<u64> {
        if timeout_ns == 0 {
            return None;
        }
        let last = *self.last.get(&(worker, generation))?;
        let silent = now.saturating_sub(last);
        (silent > timeout_ns).then_some(silent)
    }
}

impl Master {
    /// Take the heartbeats; a process that has sent some and then none for
    /// `run.heartbeat_timeout_ms` is hung: kill it (SIGKILL), so that the exit is
    /// seen and its restart policy applies.
    pub(super) fn watch_heartbeats(
        &mut self,
        launch: &Launch,
        procs: &mut [Running],
    ) -> Result<()> {
        while let Some(h) = self
            .heartbeats
            .receive()
            .map_err(err("receive heartbeat"))?
        {
            self.beats
                .beat(h.worker, h.stamp.generation, h.stamp.pub_ns);
        }
        let timeout = launch.run.heartbeat_timeout_ms.saturating_mul(1_000_000);
        let now = monotonic_ns();
        for p in procs
            .iter_mut()
            .filter(|p| p.exited.is_none() && p.hung.is_none())
        {
            // A remote process's heartbeats cross a link: it is judged only after the
            // link's lease, so that a link that went is named as such.
            let timeout = if p.plan.entry.host.is_some() && timeout > 0 {
                timeout.max((crate::agent::LEASE_MS + 1000) * 1_000_000)
            } else {
                timeout
            };
            let Some(silent) = self
                .beats
                .silent(p.index as u32, p.generation as u32, now, timeout)
            else {
                continue;
            };
            let why = format!(
                "no heartbeat for {} ms (run.heartbeat_timeout_ms = {}): killed as hung",
                silent / 1_000_000,
                launch.run.heartbeat_timeout_ms
            );
            tracing::warn!(process = %p.plan.entry.name, "{why}");
            eprintln!("pixelstage: process {:?}: {why}", p.plan.entry.name);
            procs::signal_group(p, libc::SIGKILL);
            p.hung = Some(why);
        }
        Ok(())
    }

    /// Restart process `i` by its policy (after the backoff; the dead process's
    /// iceoryx2 resources removed first), in its own clock slot. Lockstep (`k`: the
    /// tick it did not finish): the caller waits for its ready acknowledgement.
    pub(super) fn restart(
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
        let old = &procs[i];
        let e = &old.plan.entry;
        let policy = Policy::of(e);
        let failed = old.exited.is_some_and(|s| !s.success());
        if !policy.may_restart(failed, &old.restarts, detected) {
            bail!(
                "{}{}",
                procs::describe_exit(old),
                policy.why_not(failed, &old.restarts, detected, e.restart_window_s)
            );
        }
        std::thread::sleep(policy.backoff(&old.restarts, detected));
        let _ = ipc::cleanup_dead_nodes(&self.run_id);
        // A simulated stage does not jump when its servo process dies: the new
        // motion process starts with the axes where the old one's drive left them.
        let mut plan = old.plan.clone();
        if e.role == Role::Motion {
            self.seen.resume(&mut plan);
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
        tracing::warn!(process = %e.name, generation = new.generation, "exited ({exit}); restarted ({when})");
        eprintln!(
            "pixelstage: process {:?} exited ({exit}); restarted as generation {} ({when})",
            e.name, new.generation
        );
        rec.restarts.push(RestartEvent {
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
        self.restarted = true;
        procs[i] = new;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn policy(restart: RestartPolicy) -> Policy {
        Policy {
            restart,
            limit: 3,
            window_ns: 60 * S,
            backoff_ms: 100,
        }
    }

    #[test]
    fn the_policy_decides_by_kind_of_exit() {
        let none: &[u64] = &[];
        assert!(!policy(RestartPolicy::Never).may_restart(true, none, 0));
        assert!(policy(RestartPolicy::OnFailure).may_restart(true, none, 0));
        assert!(!policy(RestartPolicy::OnFailure).may_restart(false, none, 0));
        assert!(policy(RestartPolicy::Always).may_restart(false, none, 0));
        let why = policy(RestartPolicy::OnFailure).why_not(false, none, 0, 60.0);
        assert!(why.contains("exited successfully"), "{why}");
        let why = policy(RestartPolicy::Never).why_not(true, none, 0, 60.0);
        assert!(why.contains("\"never\""), "{why}");
    }

    #[test]
    fn the_limit_counts_restarts_within_the_window_only() {
        let p = policy(RestartPolicy::Always);
        let now = 100 * S;
        // Three restarts in the last minute: the limit is reached.
        let recent = [50 * S, 70 * S, 90 * S];
        assert_eq!(p.recent(&recent, now), 3);
        assert!(!p.may_restart(true, &recent, now));
        let why = p.why_not(true, &recent, now, 60.0);
        assert!(why.contains("3 restarts within 60 s"), "{why}");
        // The first fell out of the window 11 s later.
        assert!(p.may_restart(true, &recent, 111 * S));
    }

    #[test]
    fn the_backoff_doubles_per_recent_restart_and_is_bounded() {
        let p = Policy {
            limit: 100,
            ..policy(RestartPolicy::Always)
        };
        let now = 1000 * S;
        assert_eq!(p.backoff(&[], now), Duration::from_millis(100));
        assert_eq!(
            p.backoff(&[now - S, now - S], now),
            Duration::from_millis(400)
        );
        let many = vec![now - S; 40];
        assert_eq!(p.backoff(&many, now), Duration::from_millis(100 << 10));
        let huge = Policy {
            backoff_ms: u64::MAX,
            ..p
        };
        assert_eq!(huge.backoff(&many, now), Duration::from_millis(u64::MAX));
    }

    #[test]
    fn a_process_is_hung_only_after_it_beat_and_then_fell_silent() {
        let mut h = Heartbeats::default();
        // Never beat: not judged.
        assert_eq!(h.silent(0, 0, 10 * S, S), None);
        h.beat(0, 0, 5 * S);
        assert_eq!(h.silent(0, 0, 5 * S + S / 2, S), None);
        assert_eq!(h.silent(0, 0, 7 * S, S), Some(2 * S));
        // Its next generation is a different process; a zero timeout never trips.
        assert_eq!(h.silent(0, 1, 7 * S, S), None);
        assert_eq!(h.silent(0, 0, 7 * S, 0), None);
    }
}
