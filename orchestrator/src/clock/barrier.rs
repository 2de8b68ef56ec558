//! The lockstep barrier: which clock slots are woken for tick k, and waiting until
//! every woken slot has acknowledged it.
//!
//! A slot is due at tick k when the schedule it returned with its last
//! acknowledgement says so, or when a channel it wakes on was published during tick
//! k-1. The barrier owns only that bookkeeping; what it needs from the world (send a
//! tick, take an acknowledgement, block for the acknowledgement event, look at the
//! processes) comes through [`BarrierPorts`], so that it can be driven by a fake.

use std::time::{Duration, Instant};

use pixelstage_interfaces::msg::Ack;

use super::RunError;

/// What the barrier needs from the world.
pub trait BarrierPorts {
    /// Wake clock slot `slot` for `tick` (a `stop` tick asks it to exit).
    fn send_tick(&mut self, slot: usize, tick: u64, t_ns: u64, stop: bool) -> Result<(), RunError>;
    /// The next acknowledgement that arrived, if any.
    fn next_ack(&mut self) -> Result<Option<Ack>, RunError>;
    /// Block until an acknowledgement may have arrived, at most `dt`.
    fn wait(&mut self, dt: Duration) -> Result<(), RunError>;
    /// Look at the processes: one of the run that exited is [`RunError::Exited`], a
    /// request to stop [`RunError::Interrupted`]. Otherwise the clock slots of
    /// processes not yet part of the run (a swap's replacement) that exited, as a
    /// bit mask.
    fn check(&mut self) -> Result<u64, RunError>;
}

/// One wait: the slots still owed an acknowledgement, and what the others said.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Round {
    /// The tick waited for ([`Ack::READY`] for attaching only).
    pub tick: u64,
    /// Slots that must acknowledge `tick`.
    pub pending: u64,
    /// Slots that must send their ready acknowledgement.
    pub ready: u64,
    /// Channels the slots that acknowledged `tick` published on.
    pub published: u64,
    /// Slots of replacements that exited meanwhile (their bits cleared).
    pub exited: u64,
}

impl Round {
    /// Waiting for the ready acknowledgements of the slots in `ready`.
    pub fn attach(ready: u64) -> Self {
        Self {
            tick: Ack::READY,
            ready,
            ..Self::default()
        }
    }

    /// Waiting for the slots in `pending` to acknowledge `tick`.
    pub fn tick(tick: u64, pending: u64) -> Self {
        Self {
            tick,
            pending,
            ..Self::default()
        }
    }

    /// Every slot has answered.
    pub fn done(&self) -> bool {
        self.pending == 0 && self.ready == 0
    }
}

/// The lockstep barrier: per clock slot, its next due tick and the channels that
/// wake it.
#[derive(Debug, Clone)]
pub struct Barrier {
    due: Vec<u64>,
    wake_on: Vec<u64>,
    spin: Duration,
    timeout: Duration,
}

/// Clock slots at most (the masks are 64 bits).
pub const MAX_SLOTS: usize = 64;

impl Barrier {
    /// `slots` clock slots, all due at tick 0 until they attached; spin for `spin`
    /// before blocking, give up after `timeout`.
    pub fn new(slots: usize, spin: Duration, timeout: Duration) -> Self {
        Self {
            due: vec![0; slots],
            wake_on: vec![0; slots],
            spin,
            timeout,
        }
    }

    /// Clock slots.
    pub fn slots(&self) -> usize {
        self.due.len()
    }

    /// The acknowledgement timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// A new slot (a swap's replacement), never due until it attached; `None` when
    /// all [`MAX_SLOTS`] are taken.
    pub fn add_slot(&mut self) -> Option<usize> {
        let slot = self.due.len();
        if slot >= MAX_SLOTS {
            return None;
        }
        self.due.push(u64::MAX);
        self.wake_on.push(0);
        Some(slot)
    }

    /// Never wake `slot` again.
    pub fn drop_slot(&mut self, slot: usize) {
        if slot < self.due.len() {
            self.due[slot] = u64::MAX;
            self.wake_on[slot] = 0;
        }
    }

    /// The slots due at tick `k`, given the channels `published` during tick k-1.
    pub fn due_at(&self, k: u64, published: u64) -> u64 {
        let mut set = 0u64;
        for w in 0..self.due.len() {
            if self.due[w] <= k || self.wake_on[w] & published != 0 {
                set |= 1 << w;
            }
        }
        set
    }

    /// Send tick `k` (at `t_ns`) to every slot in `set`.
    pub fn wake(
        &self,
        ports: &mut impl BarrierPorts,
        set: u64,
        k: u64,
        t_ns: u64,
    ) -> Result<(), RunError> {
        for w in 0..self.due.len() {
            if set & (1 << w) != 0 {
                ports.send_tick(w, k, t_ns, false)?;
            }
        }
        Ok(())
    }

    /// Take acknowledgement `a` into round `r`: a ready one owed sets the slot's
    /// schedule and wake channels, one of `r.tick` owed its next due tick and what it
    /// published. Others (stale, from a slot not owed, out of range) change nothing.
    pub fn take(&mut self, a: &Ack, r: &mut Round) {
        let w = a.worker as usize;
        if w >= self.due.len() {
            return;
        }
        let bit = 1u64 << w;
        if a.tick == Ack::READY && r.ready & bit != 0 {
            r.ready &= !bit;
            self.due[w] = a.next_due;
            self.wake_on[w] = a.wake_on;
        } else if a.tick == r.tick && r.pending & bit != 0 {
            r.pending &= !bit;
            self.due[w] = a.next_due;
            r.published |= a.published;
        }
    }

    /// Wait until every slot of round `r` answered. Progress is kept in `r` when it
    /// fails; a replacement that exits meanwhile has its bits cleared and is noted in
    /// `r.exited`. After the timeout: [`RunError::NoAck`] with the slots still owed.
    pub fn wait(&mut self, ports: &mut impl BarrierPorts, r: &mut Round) -> Result<(), RunError> {
        let t0 = Instant::now();
        let mut checks = 0u32;
        loop {
            while let Some(a) = ports.next_ack()? {
                self.take(&a, r);
            }
            if r.done() {
                return Ok(());
            }
            if t0.elapsed() < self.spin {
                std::hint::spin_loop();
                continue;
            }
            ports.wait(Duration::from_millis(5))?;
            checks += 1;
            if checks.is_multiple_of(8) {
                let gone = ports.check()?;
                if gone != 0 {
                    r.pending &= !gone;
                    r.ready &= !gone;
                    r.exited |= gone;
                }
            }
            if t0.elapsed() > self.timeout {
                return Err(RunError::NoAck {
                    slots: r.pending | r.ready,
                    attach: r.ready != 0,
                    tick: r.tick,
                    timeout_ms: self.timeout.as_millis() as u64,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// Workers simulated in the test: each answers a tick at once with its script.
    #[derive(Default)]
    struct Fake {
        /// Acks waiting to be taken.
        inbox: VecDeque<Ack>,
        /// Per slot: answers ticks (next due = tick + every, published bits).
        answers: Vec<Option<(u64, u64)>>,
        /// Ticks sent: (slot, tick).
        sent: Vec<(usize, u64)>,
        /// `check` results to hand out, in order; then `Ok(0)`.
        checks: VecDeque<Result<u64, RunError>>,
        waits: u32,
    }

    impl BarrierPorts for Fake {
        fn send_tick(&mut self, slot: usize, tick: u64, _: u64, _: bool) -> Result<(), RunError> {
            self.sent.push((slot, tick));
            if let Some(Some((every, published))) = self.answers.get(slot) {
                self.inbox
                    .push_back(ack(slot, tick, tick + every, *published));
            }
            Ok(())
        }
        fn next_ack(&mut self) -> Result<Option<Ack>, RunError> {
            Ok(self.inbox.pop_front())
        }
        fn wait(&mut self, _: Duration) -> Result<(), RunError> {
            self.waits += 1;
            Ok(())
        }
        fn check(&mut self) -> Result<u64, RunError> {
            self.checks.pop_front().unwrap_or(Ok(0))
        }
    }

    fn ack(worker: usize, tick: u64, next_due: u64, published: u64) -> Ack {
        Ack {
            worker: worker as u32,
            tick,
            next_due,
            published,
            ..Ack::default()
        }
    }

    fn barrier(n: usize) -> Barrier {
        Barrier::new(n, Duration::ZERO, Duration::from_millis(200))
    }

    #[test]
    fn ready_acks_set_the_schedule_and_wake_channels() {
        let mut b = barrier(2);
        let mut f = Fake::default();
        f.inbox.push_back(Ack {
            wake_on: 0b100,
            ..ack(0, Ack::READY, u64::MAX, 0)
        });
        f.inbox.push_back(ack(1, Ack::READY, 5, 0));
        let mut r = Round::attach(0b11);
        b.wait(&mut f, &mut r).unwrap();
        assert!(r.done());
        // Slot 0 runs only when channel 2 was published; slot 1 from tick 5.
        assert_eq!(b.due_at(4, 0), 0);
        assert_eq!(b.due_at(5, 0), 0b10);
        assert_eq!(b.due_at(4, 0b100), 0b01);
        assert_eq!(b.due_at(4, 0b010), 0);
    }

    #[test]
    fn a_round_collects_what_the_slots_published_and_their_next_due_ticks() {
        let mut b = barrier(3);
        let mut f = Fake {
            answers: vec![Some((1, 0b01)), Some((10, 0b10)), None],
            ..Fake::default()
        };
        let set = b.due_at(0, 0);
        assert_eq!(set, 0b111);
        // Slot 2 is not woken in this round.
        b.wake(&mut f, 0b011, 0, 0).unwrap();
        let mut r = Round::tick(0, 0b011);
        b.wait(&mut f, &mut r).unwrap();
        assert_eq!(r.published, 0b11);
        assert_eq!(f.sent, vec![(0, 0), (1, 0)]);
        assert_eq!(b.due_at(1, 0), 0b101, "slot 1 is next due at 10");
        assert_eq!(b.due_at(10, 0), 0b111);
    }

    #[test]
    fn stale_and_unowed_acks_change_nothing() {
        let mut b = barrier(2);
        let mut r = Round::tick(7, 0b01);
        // An ack of another tick, of a slot not owed, of a slot out of range.
        b.take(&ack(0, 6, 100, 0b1), &mut r);
        b.take(&ack(1, 7, 100, 0b1), &mut r);
        b.take(&ack(9, 7, 100, 0b1), &mut r);
        assert_eq!(r, Round::tick(7, 0b01));
        assert_eq!(b.due_at(0, 0), 0b11);
        b.take(&ack(0, 7, 100, 0b1), &mut r);
        assert!(r.done());
        assert_eq!(r.published, 1);
        assert_eq!(b.due_at(99, 0), 0b10);
    }

    #[test]
    fn a_silent_slot_times_out_naming_it_and_progress_is_kept() {
        let mut b = Barrier::new(3, Duration::ZERO, Duration::from_millis(30));
        let mut f = Fake {
            answers: vec![Some((1, 0)), None, Some((1, 0))],
            ..Fake::default()
        };
        b.wake(&mut f, 0b111, 3, 0).unwrap();
        let mut r = Round::tick(3, 0b111);
        match b.wait(&mut f, &mut r) {
            Err(RunError::NoAck {
                slots,
                attach,
                tick,
                timeout_ms,
            }) => {
                assert_eq!((slots, attach, tick, timeout_ms), (0b010, false, 3, 30));
            }
            other => panic!("expected a timeout, got {other:?}"),
        }
        assert_eq!(r.pending, 0b010);
        assert!(f.waits > 0);
        // The late ack completes the round on the next wait.
        f.inbox.push_back(ack(1, 3, 4, 0));
        b.wait(&mut f, &mut r).unwrap();
        assert!(r.done());
    }

    #[test]
    fn an_exited_process_and_an_interrupt_end_the_wait() {
        let mut b = barrier(2);
        let mut f = Fake {
            checks: VecDeque::from([Ok(0), Err(RunError::Exited(1))]),
            ..Fake::default()
        };
        let mut r = Round::tick(0, 0b11);
        assert!(matches!(b.wait(&mut f, &mut r), Err(RunError::Exited(1))));
        f.checks.push_back(Err(RunError::Interrupted));
        assert!(matches!(b.wait(&mut f, &mut r), Err(RunError::Interrupted)));
        assert_eq!(r.pending, 0b11, "nothing was acknowledged");
    }

    #[test]
    fn a_replacement_that_exits_is_cleared_from_the_round() {
        let mut b = barrier(3);
        let mut f = Fake {
            answers: vec![Some((1, 0)), None, None],
            checks: VecDeque::from([Ok(0b100)]),
            ..Fake::default()
        };
        b.wake(&mut f, 0b001, 0, 0).unwrap();
        let mut r = Round {
            ready: 0b100,
            ..Round::tick(0, 0b001)
        };
        b.wait(&mut f, &mut r).unwrap();
        assert!(r.done());
        assert_eq!(r.exited, 0b100);
    }

    #[test]
    fn slots_are_added_up_to_the_mask_width_and_dropped_slots_never_wake() {
        let mut b = barrier(2);
        assert_eq!(b.add_slot(), Some(2));
        assert_eq!(
            b.due_at(0, u64::MAX),
            0b011,
            "a new slot waits until it attached"
        );
        b.drop_slot(0);
        assert_eq!(b.due_at(0, u64::MAX), 0b010);
        b.drop_slot(99);
        while b.add_slot().is_some() {}
        assert_eq!(b.slots(), MAX_SLOTS);
    }
}
