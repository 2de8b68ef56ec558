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
use pixelstage_interfaces::launch::Launch;
use pixelstage_interfaces::msg::{Ack, Control, Stamp, Telemetry, Tick};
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
        let tq = ipc::Qos {
            history: 0,
            buffer: 4,
            max_publishers: 2,
            max_subscribers: 2,
        };
        let mut ticks = Vec::new();
        let mut wakes = Vec::new();
        for p in &launch.processes {
            let t = ipc::open_typed::<Tick>(&node, &names::tick_service(run_id, &p.name), tq)?
                .publisher_builder()
                .create()
                .map_err(err("create tick publisher"))?;
            ticks.push(t);
            let w = ipc::event(&node, &names::wake_event(run_id, &p.name))?
                .notifier_builder()
                .create()
                .map_err(err("create wake notifier"))?;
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
        let telemetry = ipc::pubsub::<Telemetry>(&node, run_id, Channel::Telemetry)?
            .subscriber_builder()
            .buffer_size(ipc::qos(Channel::Telemetry).buffer)
            .create()
            .map_err(err("create telemetry subscriber"))?;
        let n = launch.processes.len();
        Ok(Self {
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
        })
    }

    /// The master's node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Wait until every worker in `pending` (bit mask) acknowledged `tick`; returns
    /// the channels they published on.
    fn wait_acks(&mut self, tick: u64, mut pending: u64, procs: &mut [Running]) -> Result<u64> {
        let t0 = Instant::now();
        let mut published = 0;
        let mut checks = 0u32;
        loop {
            while let Some(a) = self.acks.receive().map_err(err("receive ack"))? {
                let w = a.worker as usize;
                if a.tick == tick && w < self.due.len() && pending & (1 << w) != 0 {
                    pending &= !(1 << w);
                    self.due[w] = a.next_due;
                    published |= a.published;
                    if tick == Ack::READY {
                        self.wake_on[w] = a.wake_on;
                    }
                }
            }
            if pending == 0 {
                return Ok(published);
            }
            if t0.elapsed() < self.spin {
                std::hint::spin_loop();
                continue;
            }
            ipc::wait_event(&self.ack_listener, Duration::from_millis(5))?;
            checks += 1;
            if checks.is_multiple_of(8) {
                if let Some(i) = procs::check_exited(procs) {
                    bail!("{}", procs::describe_exit(&procs[i]));
                }
                if pixelstage_node::termination_requested() {
                    bail!(Interrupted);
                }
            }
            if t0.elapsed() > self.ack_timeout {
                let names: Vec<&str> = (0..procs.len())
                    .filter(|w| pending & (1 << w) != 0)
                    .map(|w| procs[w].plan.entry.name.as_str())
                    .collect();
                let what = if tick == Ack::READY {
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

    /// Wait for every worker's ready acknowledgement.
    pub fn wait_ready(&mut self, procs: &mut [Running]) -> Result<()> {
        let all = (1u64 << procs.len()) - 1;
        self.wait_acks(Ack::READY, all, procs).map(|_| ())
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

    fn drain_telemetry(&self, rec: &mut Recorder) -> Result<()> {
        while let Some(s) = self.telemetry.receive().map_err(err("receive telemetry"))? {
            rec.add(&s)?;
        }
        Ok(())
    }

    /// Step the run through `total` ticks, recording every tick.
    pub fn run_lockstep(
        &mut self,
        launch: &Launch,
        procs: &mut [Running],
        rec: &mut Recorder,
        mut progress: impl FnMut(u64),
    ) -> Result<Stop> {
        let total = launch.total_ticks();
        let tick_ns = launch.tick_ns();
        let mut published = 0u64;
        for k in 0..total {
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
                match self.wait_acks(k, set, procs) {
                    Ok(p) => published = p,
                    Err(e) if e.is::<Interrupted>() => return Ok(Stop::Interrupted),
                    Err(e) => return Err(e),
                }
            }
            self.drain_telemetry(rec)?;
            if k % 100 == 0 {
                progress(k);
                if pixelstage_node::termination_requested() {
                    return Ok(Stop::Interrupted);
                }
            }
        }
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
        let alive: Vec<usize> = (0..procs.len())
            .filter(|&w| procs[w].exited.is_none())
            .collect();
        for &w in &alive {
            let _ = self.send_tick(w, u64::MAX - 1, 0, true);
        }
    }

    /// Start the workers on CLOCK_MONOTONIC and record until the duration has passed.
    /// A process that exits is restarted by its policy (`restart`, backoff, limit per
    /// window) through `respawn`; the others keep running.
    pub fn run_realtime(
        &mut self,
        launch: &Launch,
        procs: &mut [Running],
        rec: &mut Recorder,
        mut progress: impl FnMut(u64),
        mut respawn: impl FnMut(&Running) -> Result<Running>,
    ) -> Result<Stop> {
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
        loop {
            let now = monotonic_ns();
            if now >= end {
                break;
            }
            self.drain_telemetry(rec)?;
            if let Some(i) = procs::check_exited(procs) {
                let detected = monotonic_ns();
                if !may_restart(&procs[i], detected) {
                    bail!("{}", procs::describe_exit(&procs[i]));
                }
                let old = &procs[i];
                let e = &old.plan.entry;
                // Back off, doubling for each restart within the window.
                let recent = old.restarts.len() as u32;
                let backoff = e.restart_backoff_ms.saturating_mul(1u64 << recent.min(10));
                std::thread::sleep(Duration::from_millis(backoff));
                // The dead process's iceoryx2 resources go before its replacement starts.
                let _ = ipc::cleanup_dead_nodes(&self.run_id);
                let mut new = respawn(old)?;
                let restarted = monotonic_ns();
                new.restarts = old.restarts.clone();
                new.restarts.push(restarted);
                let exit = old.exited.map_or("running".to_string(), |s| s.to_string());
                eprintln!(
                    "pixelstage: process {:?} exited ({exit}); restarted as generation {} after {} ms",
                    e.name,
                    new.generation,
                    (restarted - detected) / 1_000_000
                );
                rec.restarts.push(crate::record::RestartEvent {
                    process: e.name.clone(),
                    exit,
                    generation: new.generation,
                    detected_mono_ns: detected,
                    restarted_mono_ns: restarted,
                    first_measurement_mono_ns: 0,
                    measurements_at_exit: rec.measurements,
                });
                procs[i] = new;
            }
            if !rec.restarts.is_empty() {
                // A restarted worker needs the start epoch: deliver the control
                // service's history to subscribers that attached since.
                use iceoryx2::port::update_connections::UpdateConnections;
                let _ = self.control.update_connections();
            }
            for r in rec.restarts.iter_mut() {
                if r.first_measurement_mono_ns == 0 && rec.measurements > r.measurements_at_exit {
                    r.first_measurement_mono_ns = monotonic_ns();
                }
            }
            if pixelstage_node::termination_requested() {
                return Ok(Stop::Interrupted);
            }
            progress(now.saturating_sub(epoch) / tick_ns);
            std::thread::sleep(Duration::from_millis(2));
        }
        // Let the last ticks' telemetry arrive.
        std::thread::sleep(Duration::from_millis(5));
        self.drain_telemetry(rec)?;
        progress(launch.total_ticks());
        Ok(Stop::Done)
    }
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
    let window = (e.restart_window_s * 1e9) as u64;
    let recent = p
        .restarts
        .iter()
        .filter(|&&t| now_ns.saturating_sub(t) < window)
        .count() as u32;
    allowed && recent < e.restart_limit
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
