//! The run's own protocols, split by direction: each side of each protocol is a
//! type holding just the ports that side uses, opened through the contract
//! ([`crate::contract`]).
//!
//! - [`clock`]: the lockstep clock. The master publishes each slot's ticks and
//!   wakes it; a worker acknowledges and wakes the master.
//! - [`supervision`]: control (start epoch, stop) from the orchestrator to every
//!   worker, heartbeats from every worker to the orchestrator, swap requests from a
//!   client (`pixelstage swap`) and the orchestrator's replies.

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use crate::ipc::{self, ctx, IpcError, Pub, Sub, Svc};
use crate::msg::{Ack, Stamp, Tick};
use crate::names;

/// The lockstep clock.
pub mod clock {
    use super::*;

    /// The master's side: per clock slot a tick publisher and a wake notifier;
    /// the acknowledgements in, with the event that wakes the master.
    pub struct Master {
        ticks: Vec<Pub<Tick>>,
        wakes: Vec<Notifier<Svc>>,
        acks: Sub<Ack>,
        ack_event: Listener<Svc>,
    }

    impl Master {
        /// The master's ports for `slots` clock slots.
        pub fn open(node: &Node<Svc>, run_id: &str, slots: usize) -> Result<Self, IpcError> {
            let acks = ipc::subscriber::<Ack>(node, run_id)?;
            let ack_event = ctx(
                ipc::event(node, &names::ack_event(run_id))?
                    .listener_builder()
                    .create(),
                || "create ack listener".to_string(),
            )?;
            let mut m = Self {
                ticks: Vec::new(),
                wakes: Vec::new(),
                acks,
                ack_event,
            };
            for _ in 0..slots {
                m.add_slot(node, run_id)?;
            }
            Ok(m)
        }

        /// Clock slots.
        pub fn slots(&self) -> usize {
            self.ticks.len()
        }

        /// One more clock slot (a lockstep swap's replacement): its index.
        pub fn add_slot(&mut self, node: &Node<Svc>, run_id: &str) -> Result<usize, IpcError> {
            let slot = self.ticks.len();
            let t = ctx(
                ipc::open_tick(node, run_id, slot)?
                    .publisher_builder()
                    .create(),
                || format!("create tick publisher of slot {slot}"),
            )?;
            let w = ctx(
                ipc::event(node, &names::wake_event(run_id, &slot.to_string()))?
                    .notifier_builder()
                    .create(),
                || format!("create wake notifier of slot {slot}"),
            )?;
            self.ticks.push(t);
            self.wakes.push(w);
            Ok(slot)
        }

        /// Send `tick` (at `t_ns`; `stop`: the last) to slot `slot` and wake it.
        pub fn send_tick(
            &self,
            slot: usize,
            tick: u64,
            t_ns: u64,
            stop: bool,
        ) -> Result<(), IpcError> {
            ipc::send(
                &self.ticks[slot],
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
            ctx(self.wakes[slot].notify(), || format!("wake slot {slot}"))?;
            Ok(())
        }

        /// The next acknowledgement that arrived, if any.
        pub fn next_ack(&self) -> Result<Option<Ack>, IpcError> {
            Ok(ctx(self.acks.receive(), || "receive ack".to_string())?.map(|a| *a))
        }

        /// Block until an acknowledgement may have arrived, at most `dt`.
        pub fn wait(&self, dt: Duration) -> Result<(), IpcError> {
            ipc::wait_event(&self.ack_event, dt)
        }
    }

    /// A worker's side: its slot's ticks in (with the event that wakes it); its
    /// acknowledgements out, with the event that wakes the master.
    pub struct Worker {
        ack: Pub<Ack>,
        ack_event: Notifier<Svc>,
        ticks: Sub<Tick>,
        wake: Listener<Svc>,
    }

    impl Worker {
        /// The ports of clock slot `slot`.
        pub fn open(node: &Node<Svc>, run_id: &str, slot: usize) -> Result<Self, IpcError> {
            let ack = ipc::publisher::<Ack>(node, run_id)?;
            let ack_event = ctx(
                ipc::event(node, &names::ack_event(run_id))?
                    .notifier_builder()
                    .create(),
                || "create ack notifier".to_string(),
            )?;
            let ticks = ctx(
                ipc::open_tick(node, run_id, slot)?
                    .subscriber_builder()
                    .buffer_size(<Tick as crate::contract::Message>::QOS.buffer)
                    .create(),
                || format!("create tick subscriber of slot {slot}"),
            )?;
            let wake = ctx(
                ipc::event(node, &names::wake_event(run_id, &slot.to_string()))?
                    .listener_builder()
                    .create(),
                || format!("create wake listener of slot {slot}"),
            )?;
            Ok(Self {
                ack,
                ack_event,
                ticks,
                wake,
            })
        }

        /// Acknowledge, and wake the master.
        pub fn send_ack(&self, ack: Ack) -> Result<(), IpcError> {
            ipc::send(&self.ack, ack)?;
            ctx(self.ack_event.notify(), || "notify ack".to_string())?;
            Ok(())
        }

        /// The next tick that arrived, if any.
        pub fn next_tick(&self) -> Result<Option<Tick>, IpcError> {
            Ok(ctx(self.ticks.receive(), || "receive tick".to_string())?.map(|t| *t))
        }

        /// Block until a tick may have arrived, at most `dt`.
        pub fn wait(&self, dt: Duration) -> Result<(), IpcError> {
            ipc::wait_event(&self.wake, dt)
        }
    }
}

/// Control, heartbeats and swaps.
pub mod supervision {
    use super::*;
    use crate::msg::{Control, Heartbeat, SwapReply, SwapRequest};

    /// The orchestrator's side: control out, heartbeats in, swap requests in and
    /// replies out.
    pub struct Orchestrator {
        /// Start (epoch) and stop, to every worker.
        pub control: Pub<Control>,
        /// Every worker's heartbeats.
        pub heartbeats: Sub<Heartbeat>,
        /// Swap requests.
        pub requests: Sub<SwapRequest>,
        /// Swap replies.
        pub replies: Pub<SwapReply>,
    }

    impl Orchestrator {
        /// Open the orchestrator's side (before the workers start).
        pub fn open(node: &Node<Svc>, run_id: &str) -> Result<Self, IpcError> {
            Ok(Self {
                control: ipc::publisher(node, run_id)?,
                heartbeats: ipc::subscriber(node, run_id)?,
                requests: ipc::subscriber(node, run_id)?,
                replies: ipc::publisher(node, run_id)?,
            })
        }
    }

    /// A worker's side: control in, heartbeats out.
    pub struct Worker {
        /// Start and stop.
        pub control: Sub<Control>,
        /// Its heartbeats.
        pub heartbeat: Pub<Heartbeat>,
    }

    impl Worker {
        /// Open a worker's side.
        pub fn open(node: &Node<Svc>, run_id: &str) -> Result<Self, IpcError> {
            Ok(Self {
                control: ctx(
                    ipc::open::<Control>(node, run_id)?
                        .subscriber_builder()
                        .create(),
                    || "create control subscriber".to_string(),
                )?,
                heartbeat: ipc::publisher(node, run_id)?,
            })
        }
    }

    /// A client's side (`pixelstage swap`): requests out, replies in. The run must
    /// exist: a client creates nothing.
    pub struct Client {
        /// Swap requests.
        pub requests: Pub<SwapRequest>,
        /// The orchestrator's replies.
        pub replies: Sub<SwapReply>,
    }

    impl Client {
        /// Attach to run `run_id`'s swap services.
        pub fn attach(node: &Node<Svc>, run_id: &str) -> Result<Self, IpcError> {
            Ok(Self {
                requests: ctx(
                    ipc::attach::<SwapRequest>(node, run_id)?
                        .publisher_builder()
                        .create(),
                    || "create swap request publisher".to_string(),
                )?,
                replies: ctx(
                    ipc::attach::<SwapReply>(node, run_id)?
                        .subscriber_builder()
                        .create(),
                    || "create swap reply subscriber".to_string(),
                )?,
            })
        }
    }
}
