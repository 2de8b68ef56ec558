//! The participant side of the clock protocol, shared by every service process.
//!
//! A service implements [`Worker`]: what to do on a tick. [`run`] wires it to the
//! orchestrator: in lockstep mode it waits for each tick the master sends it, calls
//! the worker, and acknowledges with the next tick the worker needs and the channels
//! it published on (so the master wakes only the processes that are due); in
//! realtime mode it runs the worker on CLOCK_MONOTONIC at the ticks it asks for.
//!
//! Determinism: a worker handling tick k must act only on messages published before
//! tick k. [`Inbox`] enforces it: in lockstep mode it holds back any message whose
//! publication stamp is not earlier than the tick being handled.

pub mod alloc_count;
pub mod latency;

use std::collections::VecDeque;
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _, Result};
use iceoryx2::prelude::*;
use pixelstage_interfaces::contract::Data;
use pixelstage_interfaces::ipc::{self, Pub, Sub};
use pixelstage_interfaces::launch::{ClockMode, Launch, WaitKind};
use pixelstage_interfaces::msg::check::Check;
use pixelstage_interfaces::msg::{Ack, Control, Heartbeat, Stamp, Tick};
use pixelstage_interfaces::names::{self, Channel};
use pixelstage_interfaces::time::monotonic_ns;

static TERMINATE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_terminate(_sig: libc::c_int) {
    TERMINATE.store(true, Ordering::SeqCst);
}

/// Install SIGTERM / SIGINT handlers that ask the loop to stop cleanly (so that the
/// process drops its iceoryx2 resources instead of dying with them).
pub fn install_termination_handler() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGTERM,
            on_terminate as *const () as libc::sighandler_t,
        );
        libc::signal(
            libc::SIGINT,
            on_terminate as *const () as libc::sighandler_t,
        );
    }
}

/// True once SIGTERM or SIGINT was received.
pub fn termination_requested() -> bool {
    TERMINATE.load(Ordering::SeqCst)
}

/// Send tracing output to stderr, filtered by RUST_LOG (default: warnings), with
/// colours only when stderr is a terminal (a run's logs/*.log files get plain
/// text).
pub fn init_logging() {
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG)),
        )
        .try_init();
}

/// The log filter when `RUST_LOG` is not set: this project's events from info up
/// (a few lines per process: attach, first tick, restarts, watchdog, stop), other
/// crates' warnings (zenoh's errors only: the agent and `run` name what went wrong).
pub const DEFAULT_LOG: &str = "warn,pixelstage=info,pixelstage_node=info,pixelstage_motion=info,pixelstage_vision=info,pixelstage_supervisor=info,zenoh=error,zenoh_transport=error,zenoh_link_tcp=error,zenoh_config=error";

/// Everything a service process learns from the orchestrator at start.
pub struct Ctx {
    /// Run id: the prefix of every service name and of the iceoryx2 domain.
    pub run_id: String,
    /// This process's name in the launch file.
    pub worker: String,
    /// Its index in the launch file's process list.
    pub worker_index: u32,
    /// Its generation (0 at first start).
    pub generation: u32,
    /// The resolved launch file.
    pub spec: Launch,
    /// Its iceoryx2 node.
    pub node: Node<ipc::Svc>,
    /// How often it was restarted by its policy before this generation.
    pub restarts: u32,
    /// The run's log folder, where it leaves its latency histograms.
    pub log_dir: Option<std::path::PathBuf>,
    /// Channels published on during the tick being handled: set by every
    /// [`Publisher`] and [`FramePublisher`] of this context as it sends, taken by
    /// the runtime into the tick's acknowledgement.
    published: std::sync::Arc<AtomicU64>,
}

/// A publisher of a data channel through the node runtime: sending marks the
/// channel in the tick's acknowledgement, so that the clock wakes its subscribers.
pub struct Publisher<M: Data> {
    port: Pub<M>,
    published: std::sync::Arc<AtomicU64>,
}

impl<M: Data> Publisher<M> {
    /// Publish `value` (copied into a loaned sample).
    pub fn send(&self, value: M) -> Result<()> {
        ipc::send(&self.port, value)?;
        self.published.fetch_or(M::CHANNEL.bit(), Ordering::Relaxed);
        Ok(())
    }
}

/// A frame in shared memory, written and ready to send.
pub type FrameSample =
    iceoryx2::sample_mut::SampleMut<ipc::Svc, [u8], pixelstage_interfaces::msg::FrameHeader>;

/// The frame publisher through the node runtime: like [`Publisher`], sending marks
/// the frame channel in the tick's acknowledgement.
pub struct FramePublisher {
    /// The iceoryx2 port, to loan samples from.
    pub port: iceoryx2::port::publisher::Publisher<
        ipc::Svc,
        [u8],
        pixelstage_interfaces::msg::FrameHeader,
    >,
    published: std::sync::Arc<AtomicU64>,
}

impl FramePublisher {
    /// Send a frame written into a loaned sample.
    pub fn send(&self, sample: FrameSample) -> Result<()> {
        sample
            .send()
            .map_err(|e| anyhow::anyhow!("send frame: {e:?}"))?;
        self.published
            .fetch_or(Channel::Frames.bit(), Ordering::Relaxed);
        Ok(())
    }
}

fn env(name: &str) -> Result<String> {
    std::env::var(name).with_context(|| {
        format!("environment variable {name} is not set: service processes are started by `pixelstage run`")
    })
}

impl Ctx {
    /// Read the context the orchestrator passes in the environment and create the node.
    pub fn from_env() -> Result<Ctx> {
        let run_id = env(names::ENV_RUN_ID)?;
        let worker = env(names::ENV_WORKER)?;
        let worker_index: u32 = env(names::ENV_WORKER_INDEX)?
            .parse()
            .context("PIXELSTAGE_WORKER_INDEX is not a number")?;
        let generation: u32 = env(names::ENV_GENERATION)?
            .parse()
            .context("PIXELSTAGE_GENERATION is not a number")?;
        let spec: Launch = serde_json::from_str(&env(names::ENV_SPEC)?)
            .context("PIXELSTAGE_SPEC is not a valid launch spec")?;
        ipc::quiet_logs();
        let node = ipc::node(&run_id, &format!("{worker}-{generation}"))?;
        let restarts = std::env::var(names::ENV_RESTARTS)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let log_dir = std::env::var_os(names::ENV_LOG_DIR).map(std::path::PathBuf::from);
        Ok(Ctx {
            run_id,
            worker,
            worker_index,
            generation,
            spec,
            node,
            restarts,
            log_dir,
            published: Default::default(),
        })
    }

    /// The channels published on since the last call (the runtime's, after each
    /// tick).
    fn take_published(&self) -> u64 {
        self.published.swap(0, Ordering::Relaxed)
    }

    /// Publisher of a data channel: its channel and settings come with its type.
    pub fn publisher<M: Data>(&self) -> Result<Publisher<M>> {
        Ok(Publisher {
            port: ipc::publisher::<M>(&self.node, &self.run_id)?,
            published: self.published.clone(),
        })
    }

    /// Subscriber of a data channel.
    pub fn subscriber<M: Data>(&self) -> Result<Sub<M>> {
        Ok(ipc::subscriber::<M>(&self.node, &self.run_id)?)
    }

    /// The frame publisher, for frames of `frame_bytes`.
    pub fn frame_publisher(&self, frame_bytes: usize) -> Result<FramePublisher> {
        let port = ipc::frames(&self.node, &self.run_id)?
            .publisher_builder()
            .initial_max_slice_len(frame_bytes)
            .create()
            .map_err(|e| anyhow::anyhow!("create frame publisher: {e:?}"))?;
        Ok(FramePublisher {
            port,
            published: self.published.clone(),
        })
    }

    /// A stamp for a message valid at `t_ns`, published now.
    pub fn stamp(&self, now: &Now, t_ns: u64, seq: u64) -> Stamp {
        Stamp {
            t_ns,
            pub_ns: now.pub_ns(),
            seq,
            generation: self.generation,
            reserved: 0,
        }
    }
}

/// The tick being handled.
#[derive(Debug, Clone, Copy)]
pub struct Now {
    /// Tick index.
    pub tick: u64,
    /// Time of the tick, ns.
    pub t_ns: u64,
    /// Lockstep (simulated time) or realtime.
    pub lockstep: bool,
    /// CLOCK_MONOTONIC of t = 0 (realtime mode).
    pub epoch_ns: u64,
    /// Realtime mode: how late the worker woke for this tick, ns (0 in lockstep).
    pub late_ns: u64,
}

impl Now {
    /// The moment before the first tick (t = 0, stamped as in lockstep), for what a
    /// worker publishes before its loop starts.
    pub const START: Now = Now {
        tick: 0,
        t_ns: 0,
        lockstep: true,
        epoch_ns: 0,
        late_ns: 0,
    };

    /// Publication stamp for a message written now: the tick time in lockstep mode,
    /// the current run time in realtime mode.
    pub fn pub_ns(&self) -> u64 {
        if self.lockstep {
            self.t_ns
        } else {
            monotonic_ns().saturating_sub(self.epoch_ns)
        }
    }

    /// May a message with this stamp be acted on during this tick?
    pub fn may_use(&self, stamp: &Stamp) -> bool {
        !self.lockstep || stamp.pub_ns < self.t_ns
    }
}

/// What a worker tells the clock after a tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Outcome {
    /// Next tick it must run on its own schedule (`u64::MAX`: only when woken by data).
    pub next_due: u64,
    /// Channels it published on besides those its [`Publisher`]s and
    /// [`FramePublisher`] mark themselves (a feeder of raw recorded bytes).
    pub published: u64,
}

impl Outcome {
    /// Due again at tick `next_due`; the channels published are the ones its
    /// publishers marked.
    pub fn due(next_due: u64) -> Self {
        Self {
            next_due,
            published: 0,
        }
    }
}

/// A service's behaviour, one tick at a time.
pub trait Worker {
    /// Mask of channels whose publication must wake this worker on the next tick.
    fn wake_on(&self) -> u64 {
        0
    }
    /// First tick it must run.
    fn first_due(&self) -> u64 {
        0
    }
    /// Handle one tick.
    fn tick(&mut self, now: &Now) -> Result<Outcome>;
}

/// Messages this process dropped per channel (in [`Channel::ALL`]'s order): they
/// failed their [`Check`] or went back in sequence or time.
static BAD: [AtomicU64; Channel::ALL.len()] = [const { AtomicU64::new(0) }; Channel::ALL.len()];

/// The messages this process dropped so far, per channel in [`Channel::ALL`]'s order.
pub fn bad_messages() -> [u64; Channel::ALL.len()] {
    std::array::from_fn(|i| BAD[i].load(Ordering::Relaxed))
}

/// Count a message of `channel` (stamped `stamp`) dropped for `why`; the first few
/// of each channel are logged, then every thousandth.
pub fn note_bad(channel: Channel, stamp: &Stamp, why: &str) {
    let i = Channel::ALL.iter().position(|c| *c == channel).unwrap_or(0);
    let n = BAD[i].fetch_add(1, Ordering::Relaxed);
    if n < 5 || n.is_multiple_of(1000) {
        tracing::warn!(
            ?channel,
            ?stamp,
            "message dropped ({} so far): {why}",
            n + 1
        );
    }
}

/// Where each stream of a channel stands: (generation, stream, sequence, time).
/// A few streams at most (two generations during a swap, two plant-model axes).
const STREAMS: usize = 8;

/// Messages of one channel, received in order and released to the worker only when
/// it may act on them (see [`Now::may_use`]). A message that fails its [`Check`], or
/// whose sequence number or time is below the last of its stream (the same
/// publisher generation and [`Check::stream`]), is dropped and counted
/// ([`bad_messages`]), never handed to the worker.
pub struct Inbox<T: Data + Check> {
    sub: Sub<T>,
    held: VecDeque<T>,
    stamp_of: fn(&T) -> &Stamp,
    channel: Channel,
    streams: Vec<(u32, u64, u64, u64)>,
}

impl<T: Data + Check> Inbox<T> {
    /// Subscribe to `T`'s channel; `stamp_of` finds a message's stamp.
    pub fn new(ctx: &Ctx, stamp_of: fn(&T) -> &Stamp) -> Result<Self> {
        let channel = T::CHANNEL;
        Ok(Self {
            sub: ctx.subscriber()?,
            held: VecDeque::with_capacity(ipc::qos(channel).buffer),
            stamp_of,
            channel,
            streams: Vec::with_capacity(STREAMS),
        })
    }

    /// Why `m` must be dropped, if it must; otherwise its stream moves on to it.
    fn reject(&mut self, m: &T) -> Option<&'static str> {
        if let Some(why) = m.problem() {
            return Some(why);
        }
        let st = (self.stamp_of)(m);
        let key = (st.generation, m.stream());
        match self.streams.iter_mut().find(|s| (s.0, s.1) == key) {
            Some(s) if st.seq < s.2 => return Some("a sequence number below its stream's last"),
            Some(s) if st.t_ns < s.3 => return Some("a time before its stream's last"),
            Some(s) => (s.2, s.3) = (st.seq, st.t_ns),
            None => {
                if self.streams.len() == STREAMS {
                    self.streams.remove(0);
                }
                self.streams.push((key.0, key.1, st.seq, st.t_ns));
            }
        }
        None
    }

    /// Call `f` on every message that may be used at `now`, oldest first. In a
    /// realtime run each message's publish-to-receive latency is recorded.
    pub fn drain(&mut self, now: &Now, mut f: impl FnMut(T)) -> Result<()> {
        while let Some(s) = self
            .sub
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            if !now.lockstep {
                let pub_ns = (self.stamp_of)(&s).pub_ns;
                latency::record_channel(self.channel, now.pub_ns().saturating_sub(pub_ns));
            }
            let m = *s;
            drop(s);
            if let Some(why) = self.reject(&m) {
                note_bad(self.channel, (self.stamp_of)(&m), why);
                continue;
            }
            self.held.push_back(m);
        }
        while let Some(front) = self.held.front() {
            if !now.may_use((self.stamp_of)(front)) {
                break;
            }
            let v = self.held.pop_front().expect("front exists");
            f(v);
        }
        Ok(())
    }

    /// The newest message that may be used at `now` (older ones are consumed).
    pub fn latest(&mut self, now: &Now) -> Result<Option<T>> {
        let mut last = None;
        self.drain(now, |v| last = Some(v))?;
        Ok(last)
    }
}

/// Ports of the clock protocol on the worker side, and the control it obeys.
struct ClockPorts {
    clock: pixelstage_interfaces::protocol::clock::Worker,
    control: Sub<Control>,
}

impl ClockPorts {
    fn new(ctx: &Ctx, control: Sub<Control>) -> Result<Self> {
        // The clock addresses a process by its slot (its index; a swap's replacement
        // in lockstep has one of its own).
        let clock = pixelstage_interfaces::protocol::clock::Worker::open(
            &ctx.node,
            &ctx.run_id,
            ctx.worker_index as usize,
        )?;
        Ok(Self { clock, control })
    }

    fn send_ack(&self, ctx: &Ctx, tick: u64, out: Outcome, wake_on: u64) -> Result<()> {
        self.clock.send_ack(Ack {
            stamp: Stamp {
                generation: ctx.generation,
                ..Stamp::default()
            },
            worker: ctx.worker_index,
            reserved: 0,
            tick,
            next_due: out.next_due,
            published: out.published,
            wake_on,
        })?;
        Ok(())
    }

    /// Wait for the next tick message: spin `spin` first, then block on the event.
    fn next_tick(
        &self,
        spin: Duration,
        mut idle: impl FnMut() -> Result<()>,
    ) -> Result<Option<Tick>> {
        let start = Instant::now();
        loop {
            if let Some(t) = self.clock.next_tick()? {
                return Ok(Some(t));
            }
            if termination_requested() || orphaned() {
                return Ok(None);
            }
            if start.elapsed() < spin {
                std::hint::spin_loop();
                continue;
            }
            idle()?;
            self.clock.wait(Duration::from_millis(50))?;
        }
    }
}

static PARENT: std::sync::OnceLock<libc::pid_t> = std::sync::OnceLock::new();

/// True when the process that started us is gone (we were re-parented).
fn orphaned() -> bool {
    // SAFETY: getppid has no preconditions.
    let now = unsafe { libc::getppid() };
    *PARENT.get_or_init(|| now) != now
}

/// Run `worker` under the clock of the run until the run stops.
pub fn run<W: Worker>(ctx: &Ctx, worker: &mut W) -> Result<()> {
    let _ = orphaned(); // remember the parent
    let sup = pixelstage_interfaces::protocol::supervision::Worker::open(&ctx.node, &ctx.run_id)?;
    let ports = ClockPorts::new(ctx, sup.control)?;
    let mut beat = Beat::new(ctx, sup.heartbeat);
    let spin = ctx.spec.lockstep_spin();
    let ready = Outcome {
        next_due: worker.first_due(),
        published: 0,
    };
    let fault = Fault::from_env(ctx.generation)?;
    ports.send_ack(ctx, Ack::READY, ready, worker.wake_on())?;
    tracing::info!(
        run = %ctx.run_id,
        worker = %ctx.worker,
        generation = ctx.generation,
        restarts = ctx.restarts,
        clock = ?ctx.spec.run.clock,
        "attached{}",
        if ctx.generation > 0 {
            " (a replacement: restarted or swapped in)"
        } else {
            ""
        }
    );
    let r = run_clock(ctx, &ports, &mut beat, worker, fault, spin);
    match &r {
        Ok(()) => tracing::info!(ticks = beat.ticks, "stopped"),
        Err(e) => tracing::error!(ticks = beat.ticks, "stopped on an error: {e:#}"),
    }
    r
}

fn run_clock<W: Worker>(
    ctx: &Ctx,
    ports: &ClockPorts,
    beat: &mut Beat,
    worker: &mut W,
    fault: Option<Fault>,
    spin: Duration,
) -> Result<()> {
    match ctx.spec.run.clock {
        ClockMode::Lockstep => {
            let tick_ns = ctx.spec.tick_ns();
            while let Some(t) = ports.next_tick(spin, || beat.maybe_send(ctx))? {
                beat.ticks += 1;
                if t.stop != 0 {
                    ports.send_ack(ctx, t.tick, Outcome::default(), 0)?;
                    break;
                }
                let now = Now {
                    tick: t.tick,
                    t_ns: t.tick * tick_ns,
                    lockstep: true,
                    epoch_ns: 0,
                    late_ns: 0,
                };
                Fault::strike(fault, t.tick);
                if beat.ticks == 1 {
                    tracing::info!(tick = t.tick, "first tick");
                }
                let mut out = worker
                    .tick(&now)
                    .with_context(|| format!("{} at tick {}", ctx.worker, t.tick))?;
                out.published |= ctx.take_published();
                ports.send_ack(ctx, t.tick, out, 0)?;
            }
            Ok(())
        }
        ClockMode::Realtime => run_realtime(ctx, ports, beat, worker, fault),
    }
}

/// A fault to inject (`PIXELSTAGE_FAULT`, set per process in a launch file's
/// `env`): the fault matrix's hangs and early exits, from inside the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Stop returning from the tick (heartbeats stop too): a deadlock.
    Hang,
    /// Exit with status 0 as if done, long before the run ends.
    Exit0,
    /// Exit with status 1 (a crash).
    Exit1,
}

/// A fault and the tick from which it strikes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// What happens.
    pub kind: FaultKind,
    /// From which tick.
    pub at_tick: u64,
}

impl Fault {
    /// Parse `kind@tick[/genN]`; None for no fault, or one meant for another
    /// generation than `generation`. A malformed value is an error naming it.
    pub fn parse(text: &str, generation: u32) -> Result<Option<Fault>> {
        let text = text.trim();
        if text.is_empty() {
            return Ok(None);
        }
        let (spec, only) = match text.split_once('/') {
            Some((s, g)) => {
                let g: u32 = g
                    .strip_prefix("gen")
                    .and_then(|g| g.parse().ok())
                    .with_context(|| format!("{}={text:?}: expected /genN", names::ENV_FAULT))?;
                (s, Some(g))
            }
            None => (text, None),
        };
        if only.is_some_and(|g| g != generation) || (only.is_none() && generation != 0) {
            return Ok(None);
        }
        let (kind, at) = spec
            .split_once('@')
            .with_context(|| format!("{}={text:?}: expected kind@tick", names::ENV_FAULT))?;
        let kind = match kind {
            "hang" => FaultKind::Hang,
            "exit0" => FaultKind::Exit0,
            "exit1" => FaultKind::Exit1,
            k => bail!(
                "{}={text:?}: unknown fault {k:?} (hang, exit0, exit1)",
                names::ENV_FAULT
            ),
        };
        let at_tick = at
            .parse()
            .with_context(|| format!("{}={text:?}: the tick is not a number", names::ENV_FAULT))?;
        Ok(Some(Fault { kind, at_tick }))
    }

    /// The fault of this process, from its environment.
    fn from_env(generation: u32) -> Result<Option<Fault>> {
        Fault::parse(
            &std::env::var(names::ENV_FAULT).unwrap_or_default(),
            generation,
        )
    }

    /// Strike if tick `tick` is due.
    fn strike(fault: Option<Fault>, tick: u64) {
        let Some(f) = fault else { return };
        if tick < f.at_tick {
            return;
        }
        tracing::warn!(?f, tick, "injected fault");
        match f.kind {
            FaultKind::Hang => loop {
                std::thread::sleep(Duration::from_secs(3600));
            },
            FaultKind::Exit0 => std::process::exit(0),
            FaultKind::Exit1 => std::process::exit(1),
        }
    }
}

/// Heartbeats of this process: sent every `run.heartbeat_ms` of wall-clock time from
/// its main loop, with its tick rate and the latencies of the last interval.
struct Beat {
    publisher: Pub<Heartbeat>,
    period_ns: u64,
    last_ns: u64,
    ticks: u64,
    ticks_at_last: u64,
    late_ns: u64,
    seq: u64,
}

impl Beat {
    fn new(ctx: &Ctx, publisher: Pub<Heartbeat>) -> Self {
        Self {
            publisher,
            period_ns: ctx.spec.run.heartbeat_ms * 1_000_000,
            last_ns: 0,
            ticks: 0,
            ticks_at_last: 0,
            late_ns: 0,
            seq: 0,
        }
    }

    /// Send a heartbeat if one is due.
    fn maybe_send(&mut self, ctx: &Ctx) -> Result<()> {
        let now = monotonic_ns();
        if self.last_ns != 0 && now - self.last_ns < self.period_ns {
            return Ok(());
        }
        let dt = now.saturating_sub(self.last_ns);
        let rate_hz = if self.last_ns == 0 || dt == 0 {
            0.0
        } else {
            (self.ticks - self.ticks_at_last) as f64 * 1e9 / dt as f64
        };
        self.last_ns = now;
        self.ticks_at_last = self.ticks;
        ipc::send(
            &self.publisher,
            Heartbeat {
                stamp: Stamp {
                    t_ns: now,
                    pub_ns: now,
                    seq: self.seq,
                    generation: ctx.generation,
                    reserved: 0,
                },
                worker: ctx.worker_index,
                pid: std::process::id(),
                restarts: ctx.restarts,
                reserved: 0,
                ticks: self.ticks,
                rate_hz,
                late_ns: self.late_ns,
                latency: latency::interval(),
                bad_messages: bad_messages(),
                name: pixelstage_interfaces::msg::to_field(&ctx.worker),
            },
        )?;
        self.seq += 1;
        Ok(())
    }
}

/// The event services a realtime worker notifies after publishing, created on first use.
struct Notifiers {
    on: bool,
    ports: Vec<Option<iceoryx2::port::notifier::Notifier<ipc::Svc>>>,
}

impl Notifiers {
    fn notify(&mut self, ctx: &Ctx, published: u64) -> Result<()> {
        if !self.on {
            return Ok(());
        }
        for (i, c) in Channel::ALL.iter().enumerate() {
            if published & c.bit() == 0 {
                continue;
            }
            if self.ports[i].is_none() {
                let n = ipc::channel_event(&ctx.node, &ctx.run_id, *c)?
                    .notifier_builder()
                    .create()
                    .map_err(|e| anyhow::anyhow!("create {c:?} notifier: {e:?}"))?;
                self.ports[i] = Some(n);
            }
            if let Some(n) = &self.ports[i] {
                n.notify()
                    .map_err(|e| anyhow::anyhow!("notify {c:?}: {e:?}"))?;
            }
        }
        Ok(())
    }
}

fn run_realtime<W: Worker>(
    ctx: &Ctx,
    ports: &ClockPorts,
    beat: &mut Beat,
    worker: &mut W,
    fault: Option<Fault>,
) -> Result<()> {
    let tick_ns = ctx.spec.tick_ns();
    // Wait for the start message with the epoch.
    let epoch_ns = loop {
        if termination_requested() || orphaned() {
            return Ok(());
        }
        beat.maybe_send(ctx)?;
        if let Some(c) = ports
            .control
            .receive()
            .map_err(|e| anyhow::anyhow!("receive control: {e:?}"))?
        {
            if c.stop != 0 {
                return Ok(());
            }
            break c.epoch_ns;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let wake_on = worker.wake_on();
    let wait = ctx.spec.run.wait;
    // Poll: a worker woken by data looks for it every tick. Event and spin: it blocks
    // on the events its channels' publishers notify.
    let polls = wake_on != 0 && wait == WaitKind::Poll;
    let mut listeners = Vec::new();
    if wake_on != 0 && wait != WaitKind::Poll {
        for c in Channel::ALL.iter().filter(|c| wake_on & c.bit() != 0) {
            listeners.push(
                ipc::channel_event(&ctx.node, &ctx.run_id, *c)?
                    .listener_builder()
                    .create()
                    .map_err(|e| anyhow::anyhow!("create {c:?} listener: {e:?}"))?,
            );
        }
    }
    let mut waiter = DataWait::new(
        &listeners,
        Duration::from_micros(ctx.spec.run.spin_us),
        wait,
    )?;
    let mut notifiers = Notifiers {
        on: wait != WaitKind::Poll,
        ports: (0..Channel::ALL.len()).map(|_| None).collect(),
    };
    let mut due = worker.first_due();
    if polls {
        due = due.min(1);
    }
    if ctx.generation > 0 {
        // A restarted or swapped-in process joins a run under way: its first tick is
        // the next one, not the run's first (which would count the whole run so far
        // as lateness).
        let next = monotonic_ns().saturating_sub(epoch_ns) / tick_ns + 1;
        due = due.max(next);
    }
    let mut last_tick: Option<u64> = None;
    loop {
        if termination_requested() || orphaned() {
            return Ok(());
        }
        while let Some(c) = ports
            .control
            .receive()
            .map_err(|e| anyhow::anyhow!("receive control: {e:?}"))?
        {
            if c.stop != 0 {
                return Ok(());
            }
        }
        beat.maybe_send(ctx)?;
        let target = epoch_ns.saturating_add(due.saturating_mul(tick_ns));
        let woken_by_data = if listeners.is_empty() {
            // At most half a heartbeat period at a time, so that a worker with a long
            // period keeps beating.
            let limit = monotonic_ns() + beat.period_ns / 2;
            sleep_until(target.min(limit));
            false
        } else {
            // Until data arrives or the worker's own next tick; at most a heartbeat
            // period, so that the loop keeps beating and sees a stop.
            let limit = monotonic_ns() + beat.period_ns / 2;
            waiter.wait(target.min(limit))?
        };
        let woke = monotonic_ns();
        if !woken_by_data && woke < target {
            continue;
        }
        let t = woke.saturating_sub(epoch_ns);
        let tick = (t / tick_ns).max(last_tick.map_or(0, |k| k + 1));
        let now = Now {
            tick,
            t_ns: tick * tick_ns,
            lockstep: false,
            epoch_ns,
            // Late against the scheduled wake-up (more than a tick: ticks were missed).
            late_ns: if woken_by_data {
                0
            } else {
                woke.saturating_sub(target)
            },
        };
        Fault::strike(fault, tick);
        if last_tick.is_none() {
            tracing::info!(tick, late_us = now.late_ns / 1000, "first tick");
        }
        let mut out = worker
            .tick(&now)
            .with_context(|| format!("{} at tick {tick}", ctx.worker))?;
        out.published |= ctx.take_published();
        notifiers.notify(ctx, out.published)?;
        beat.ticks += 1;
        beat.late_ns = now.late_ns;
        last_tick = Some(tick);
        due = if polls {
            out.next_due.min(tick + 1)
        } else {
            out.next_due
        };
        if due == u64::MAX && listeners.is_empty() {
            bail!(
                "{}: worker asked never to run again in realtime mode",
                ctx.worker
            );
        }
        due = due.max(tick + 1);
    }
}

/// How a worker woken by data waits for it (event or spin-then-wait).
struct DataWait<'a> {
    listeners: &'a [iceoryx2::port::listener::Listener<ipc::Svc>],
    waitset: WaitSet<ipc::Svc>,
    spin: bool,
    spin_ns: u64,
    /// When data last arrived, and the estimated period between arrivals and its
    /// mean deviation, ns.
    last_arrival: u64,
    period_ns: f64,
    dev_ns: f64,
}

impl<'a> DataWait<'a> {
    fn new(
        listeners: &'a [iceoryx2::port::listener::Listener<ipc::Svc>],
        spin: Duration,
        kind: WaitKind,
    ) -> Result<Self> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Svc>()
            .map_err(|e| anyhow::anyhow!("create waitset: {e:?}"))?;
        Ok(Self {
            listeners,
            waitset,
            spin: kind == WaitKind::Spin,
            spin_ns: spin.as_nanos() as u64,
            last_arrival: 0,
            period_ns: 0.0,
            dev_ns: 0.0,
        })
    }

    /// Take every pending event; true if there was any.
    fn take(&self) -> Result<bool> {
        let mut got = false;
        for l in self.listeners {
            let n = l
                .try_wait(|_| {})
                .map_err(|e| anyhow::anyhow!("take events: {e:?}"))?;
            got |= n > 0;
        }
        Ok(got)
    }

    /// Block on the WaitSet until an event or `until_ns`.
    fn block(&self, until_ns: u64) -> Result<bool> {
        let now = monotonic_ns();
        if now >= until_ns {
            return Ok(false);
        }
        let guards: Vec<_> = self
            .listeners
            .iter()
            .map(|l| self.waitset.attach_notification(l))
            .collect::<Result<_, _>>()
            .map_err(|e| anyhow::anyhow!("attach listener: {e:?}"))?;
        let r = self.waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Stop,
            Duration::from_nanos(until_ns - now),
        );
        drop(guards);
        match r {
            Ok(_) => self.take(),
            Err(e) => Err(anyhow::anyhow!("wait for data: {e:?}")),
        }
    }

    /// Wait for data until `until_ns`; true if data arrived. Spin-then-wait blocks
    /// until shortly before the next arrival it expects (from the arrivals so far),
    /// busy-polls from there, then blocks again. The busy window is `spin_us` plus
    /// four mean deviations of the arrivals on each side of the expected one, at
    /// most a quarter of the period in all.
    fn wait(&mut self, until_ns: u64) -> Result<bool> {
        let got = if self.take()? {
            true
        } else if self.spin && self.period_ns > 0.0 {
            let expect = self.last_arrival + self.period_ns as u64;
            let half = (self.spin_ns as f64 + 4.0 * self.dev_ns).min(self.period_ns / 8.0) as u64;
            let spin_from = expect.saturating_sub(half).min(until_ns);
            if self.block(spin_from)? {
                true
            } else {
                let spin_to = (expect + half).min(until_ns);
                let mut got = false;
                while monotonic_ns() < spin_to {
                    if self.take()? {
                        got = true;
                        break;
                    }
                    std::hint::spin_loop();
                }
                got || self.block(until_ns)?
            }
        } else {
            self.block(until_ns)?
        };
        if got {
            let now = monotonic_ns();
            if self.last_arrival != 0 {
                let dt = (now - self.last_arrival) as f64;
                // A robust running estimate: outliers (a missed frame) move it little.
                if self.period_ns == 0.0 {
                    self.period_ns = dt;
                } else {
                    let d = dt.min(2.0 * self.period_ns) - self.period_ns;
                    self.period_ns += 0.1 * d;
                    self.dev_ns += 0.1 * (d.abs() - self.dev_ns);
                }
            }
            self.last_arrival = now;
        }
        Ok(got)
    }
}

/// Sleep until CLOCK_MONOTONIC reaches `t_ns`, spinning the last 100 us.
fn sleep_until(t_ns: u64) {
    loop {
        let now = monotonic_ns();
        if now >= t_ns {
            return;
        }
        let left = t_ns - now;
        if left > 150_000 {
            std::thread::sleep(Duration::from_nanos(left - 100_000).min(Duration::from_millis(20)));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// User and system CPU time this process has used so far, s (getrusage).
pub fn cpu_times() -> Option<(f64, f64)> {
    // SAFETY: getrusage writes one rusage into the zeroed struct it is given.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } != 0 {
        return None;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some((s(ru.ru_utime), s(ru.ru_stime)))
}

/// The standard `main` of a service process: logging, signals, context, then `f`.
/// Exits non-zero with the error chain on failure.
pub fn service_main(f: impl FnOnce(&Ctx) -> Result<()>) -> std::process::ExitCode {
    init_logging();
    install_termination_handler();
    let result = Ctx::from_env().and_then(|ctx| {
        let r = f(&ctx);
        if let Some(dir) = &ctx.log_dir {
            let p = dir.join(format!("latency-{}-{}.hlog", ctx.worker, ctx.generation));
            if let Err(e) = latency::write(&p, &ctx.worker, ctx.generation) {
                eprintln!("warning: cannot write {}: {e}", p.display());
            }
            // The CPU this process used (the run's profile by process).
            if let Some((user, system)) = cpu_times() {
                let p = dir.join(format!("cpu-{}-{}.json", ctx.worker, ctx.generation));
                let j = serde_json::json!({"user_s": user, "system_s": system});
                if let Err(e) = std::fs::write(&p, j.to_string()) {
                    eprintln!("warning: cannot write {}: {e}", p.display());
                }
            }
            let bad = bad_messages();
            if bad.iter().any(|&n| n > 0) {
                let p = dir.join(format!("bad-{}-{}.json", ctx.worker, ctx.generation));
                let per: std::collections::BTreeMap<&str, u64> = Channel::ALL
                    .iter()
                    .zip(bad)
                    .filter(|(_, n)| *n > 0)
                    .map(|(c, n)| (c.path(), n))
                    .collect();
                if let Err(e) = serde_json::to_vec(&per)
                    .map_err(std::io::Error::other)
                    .and_then(|b| std::fs::write(&p, b))
                {
                    eprintln!("warning: cannot write {}: {e}", p.display());
                }
            }
        }
        let run = ctx.run_id.clone();
        drop(ctx);
        // If the orchestrator died, its node is dead: remove what it left behind (and
        // the domain itself if this was the last process of the run).
        let _ = ipc::remove_domain_if_empty(&run);
        r
    });
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pixelstage_interfaces::msg::Setpoint;

    fn lockstep_at(tick: u64) -> Now {
        Now {
            tick,
            t_ns: tick * 1_000_000,
            lockstep: true,
            epoch_ns: 0,
            late_ns: 0,
        }
    }

    #[test]
    fn in_lockstep_a_message_may_be_used_only_on_a_tick_after_it_was_published() {
        let at = |pub_ns| Stamp {
            pub_ns,
            ..Stamp::default()
        };
        let now = lockstep_at(5);
        assert!(now.may_use(&at(4_999_999)));
        assert!(!now.may_use(&at(5_000_000)), "published during this tick");
        assert!(!now.may_use(&at(6_000_000)));
        // Realtime: whatever has arrived.
        let rt = Now {
            lockstep: false,
            ..now
        };
        assert!(rt.may_use(&at(6_000_000)));
        assert_eq!(Now::START.pub_ns(), 0);
        assert_eq!(now.pub_ns(), 5_000_000);
        let o = Outcome::due(7);
        assert_eq!((o.next_due, o.published), (7, 0));
    }

    /// A context on its own run's domain, as a service process has (no spec file).
    fn test_ctx(run: &str) -> Ctx {
        Ctx {
            run_id: run.to_string(),
            worker: "test".to_string(),
            worker_index: 0,
            generation: 0,
            spec: Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("built-in launch"),
            node: ipc::node(run, "test").expect("node"),
            restarts: 0,
            log_dir: None,
            published: Default::default(),
        }
    }

    #[test]
    fn an_inbox_holds_each_message_to_a_later_tick_and_drops_what_goes_back() {
        let run = format!("nodet{}", std::process::id());
        let ctx = test_ctx(&run);
        let out = ctx.publisher::<Setpoint>().expect("publisher");
        let mut inbox = Inbox::<Setpoint>::new(&ctx, |m| &m.stamp).expect("inbox");
        let sp = |generation, seq, t_ms: u64, pub_ms: u64| Setpoint {
            stamp: Stamp {
                generation,
                seq,
                t_ns: t_ms * 1_000_000,
                pub_ns: pub_ms * 1_000_000,
                ..Stamp::default()
            },
            end_ns: (t_ms + 10) * 1_000_000,
            x_um: seq as f64,
            ..Setpoint::default()
        };
        let drained = |inbox: &mut Inbox<Setpoint>, now: &Now| {
            let mut got = Vec::new();
            inbox.drain(now, |m| got.push(m.stamp.seq)).expect("drain");
            got
        };
        // Sending marks the channel for the tick's acknowledgement.
        out.send(sp(0, 1, 5, 5)).unwrap();
        assert_eq!(ctx.take_published(), Channel::Setpoint.bit());
        assert_eq!(ctx.take_published(), 0);
        // Published during tick 5: held through it, released on tick 6.
        assert!(drained(&mut inbox, &lockstep_at(5)).is_empty());
        assert_eq!(drained(&mut inbox, &lockstep_at(6)), vec![1]);
        let bad_before = bad_messages()[Channel::ALL
            .iter()
            .position(|c| *c == Channel::Setpoint)
            .unwrap()];
        // A sequence number and a time that go back within the stream, and a
        // message that fails its check: dropped. Another generation is another
        // stream. The rest come out in order.
        out.send(sp(0, 2, 6, 6)).unwrap();
        out.send(sp(0, 1, 7, 6)).unwrap();
        out.send(sp(0, 3, 5, 6)).unwrap();
        let mut nan = sp(0, 4, 8, 6);
        nan.x_um = f64::NAN;
        out.send(nan).unwrap();
        out.send(sp(1, 1, 2, 6)).unwrap();
        out.send(sp(0, 5, 9, 7)).unwrap();
        assert_eq!(drained(&mut inbox, &lockstep_at(7)), vec![2, 1]);
        let latest = inbox.latest(&lockstep_at(8)).unwrap().map(|m| m.stamp.seq);
        assert_eq!(latest, Some(5));
        let bad_after = bad_messages()[Channel::ALL
            .iter()
            .position(|c| *c == Channel::Setpoint)
            .unwrap()];
        assert_eq!(bad_after - bad_before, 3);
        drop((out, inbox, ctx));
        assert!(ipc::remove_domain_if_empty(&run).unwrap());
    }

    #[test]
    fn faults_parse_for_their_generation_and_bad_ones_are_named() {
        let f = Fault::parse("hang@1500", 0).unwrap().unwrap();
        assert_eq!((f.kind, f.at_tick), (FaultKind::Hang, 1500));
        // A plain fault strikes the first generation only (not its replacement).
        assert_eq!(Fault::parse("hang@1500", 1).unwrap(), None);
        assert_eq!(Fault::parse("exit1@0/gen1", 0).unwrap(), None);
        let g = Fault::parse("exit1@0/gen1", 1).unwrap().unwrap();
        assert_eq!((g.kind, g.at_tick), (FaultKind::Exit1, 0));
        assert_eq!(Fault::parse("", 0).unwrap(), None);
        for bad in ["hang", "boom@3", "exit0@x", "exit0@1/g2"] {
            let e = Fault::parse(bad, 0).unwrap_err();
            assert!(format!("{e:#}").contains(bad), "{e:#}");
        }
    }
}
