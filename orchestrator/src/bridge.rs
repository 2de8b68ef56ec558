//! The bridge between a host's iceoryx2 domain and zenoh (issue 15).
//!
//! A run split over hosts has one iceoryx2 domain per host: the orchestrator's own
//! (the hub: the clock master, the recorder, and the processes without a `host`),
//! and one per `[[host]]` that its agent runs. Each domain has one bridge, two
//! threads:
//!
//! - up: takes, in the local domain, what leaves the host (the data channels other
//!   hosts consume; at a host the acknowledgements and heartbeats, at the hub the
//!   ticks of the remote clock slots and the control messages) and puts it on
//!   zenoh, one zenoh message per iceoryx2 message, its bytes unchanged (the stamps
//!   travel inside);
//! - down: takes from zenoh what this host consumes and publishes it in the local
//!   domain.
//!
//! Lockstep across hosts. A worker publishes its data and then acknowledges; the up
//! thread of its host drains the data before the acknowledgement, and the
//! acknowledgement carries how many messages the host has put on each channel so
//! far. The hub keeps the totals, and every tick it forwards carries them; a host's
//! down thread holds a tick (and the hub's holds an acknowledgement) until it has
//! received that many messages of each channel it consumes. So a worker handles
//! tick k with exactly the messages published before tick k, whatever route each
//! took, and a run across hosts is the same run as on one host.
//!
//! Realtime: messages are forwarded as they come (the up thread waits on the
//! channels' publish events); each host keeps its own CLOCK_MONOTONIC, and the
//! epoch in the control messages (and the heartbeats' send times) are moved by the
//! offset measured when the host's bridge was opened.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use bytemuck::Pod;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use pixelstage_interfaces::contract::Message;
use pixelstage_interfaces::ipc::{self, Pub, Sub, Svc};
use pixelstage_interfaces::launch::{Launch, Role};
use pixelstage_interfaces::msg::{
    Ack, Control, Display, FrameHeader, Heartbeat, Measurement, PlantModel, Setpoint, StageTruth,
    Telemetry, Tick,
};
use pixelstage_interfaces::names::{self, Channel};
use serde::{Deserialize, Serialize};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Channels a role publishes.
pub fn publishes(role: Role) -> &'static [Channel] {
    match role {
        Role::Motion => &[Channel::Telemetry, Channel::StageTruth],
        Role::Camera => &[Channel::Frames],
        Role::Locator => &[Channel::Measurement],
        Role::Supervisor => &[Channel::Display, Channel::Setpoint, Channel::PlantModel],
        Role::Sink | Role::Lcd => &[],
    }
}

/// Channels a role subscribes to.
pub fn subscribes(role: Role) -> &'static [Channel] {
    match role {
        Role::Motion => &[Channel::Measurement, Channel::Setpoint, Channel::PlantModel],
        Role::Camera => &[Channel::Display, Channel::StageTruth],
        Role::Locator | Role::Sink => &[Channel::Frames],
        Role::Supervisor => &[Channel::Measurement, Channel::Telemetry],
        Role::Lcd => &[Channel::Display],
    }
}

/// The name the hub goes by in routes and messages.
pub const HUB: &str = "orchestrator";

/// Where each data channel is published and consumed, by host ([`HUB`]: the
/// orchestrator's own domain).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Routes {
    /// Per channel of [`Channel::ALL`]: the host of its publishers, if any.
    pub producer: [Option<String>; 7],
    /// Per channel: the hosts with a subscriber, each once.
    pub consumers: [Vec<String>; 7],
}

fn index(c: Channel) -> usize {
    c as usize
}

impl Routes {
    /// The routes of `launch` (its processes and standbys); `record`: the recorder
    /// (at the hub) takes every channel, with the frames if `Some(true)`. Errors:
    /// a channel published on two hosts, and frames that would cross hosts.
    pub fn of(launch: &Launch, record: Option<bool>) -> Result<Routes> {
        let mut r = Routes::default();
        let host_of = |h: &Option<String>| h.clone().unwrap_or_else(|| HUB.to_string());
        for p in launch.processes.iter().chain(&launch.standby) {
            let h = host_of(&p.host);
            for &c in publishes(p.role) {
                match &r.producer[index(c)] {
                    Some(other) if *other != h => bail!(
                        "process {:?} publishes {} on host {h}, but it is published on host {other} too: a channel's publishers must share one host",
                        p.name,
                        c.path()
                    ),
                    _ => r.producer[index(c)] = Some(h.clone()),
                }
            }
            for &c in subscribes(p.role) {
                r.consume(c, &h);
            }
        }
        // The master records the telemetry; `--record` takes everything.
        r.consume(Channel::Telemetry, HUB);
        if let Some(frames) = record {
            for c in Channel::ALL {
                if c != Channel::Frames || frames {
                    r.consume(c, HUB);
                }
            }
        }
        if let Some(p) = r.producer[index(Channel::Frames)]
            .as_ref()
            .filter(|_| !launch.run.frames_cross_hosts)
        {
            let away: Vec<&String> = r.consumers[index(Channel::Frames)]
                .iter()
                .filter(|h| *h != p)
                .collect();
            if !away.is_empty() {
                bail!(
                    "the frames are made on host {p} but would be read on {away:?}: frames do not cross hosts unless [run] frames_cross_hosts = true (or put the camera with its locator and sinks, and record frames only where they are made)"
                );
            }
        }
        Ok(r)
    }

    fn consume(&mut self, c: Channel, h: &str) {
        let v = &mut self.consumers[index(c)];
        if !v.iter().any(|x| x == h) {
            v.push(h.to_string());
        }
    }

    /// Channels published at `host` that another host consumes.
    pub fn outs(&self, host: &str) -> Vec<Channel> {
        Channel::ALL
            .into_iter()
            .filter(|&c| {
                self.producer[index(c)].as_deref() == Some(host)
                    && self.consumers[index(c)].iter().any(|h| h != host)
            })
            .collect()
    }

    /// Channels consumed at `host` that another host publishes.
    pub fn ins(&self, host: &str) -> Vec<Channel> {
        Channel::ALL
            .into_iter()
            .filter(|&c| {
                self.producer[index(c)]
                    .as_deref()
                    .is_some_and(|p| p != host)
                    && self.consumers[index(c)].iter().any(|h| h == host)
            })
            .collect()
    }
}

/// One side of a bridge, as the orchestrator tells it to an agent (and uses itself
/// for the hub).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Side {
    /// The run's id (the zenoh keys).
    pub run_id: String,
    /// The local iceoryx2 domain's run id.
    pub domain: String,
    /// This host ([`HUB`] at the orchestrator).
    pub host: String,
    /// Lockstep clock (else realtime).
    pub lockstep: bool,
    /// Channels put on zenoh (paths, as [`Channel::path`]).
    pub outs: Vec<String>,
    /// Channels taken from zenoh.
    pub ins: Vec<String>,
    /// Clock slots of the processes at this host (at the hub: of every remote host,
    /// with its name).
    pub slots: Vec<(String, usize)>,
    /// This host's CLOCK_MONOTONIC minus the orchestrator's, ns (at the hub: per
    /// remote host, in [`Side::offsets`]).
    pub offset_ns: i64,
    /// At the hub: every remote host and its offset.
    pub offsets: Vec<(String, i64)>,
    /// The largest frame that may cross, bytes (the frame publisher's slice).
    #[serde(default)]
    pub frame_bytes: usize,
}

fn channel_of(path: &str) -> Result<Channel> {
    Channel::ALL
        .into_iter()
        .find(|c| c.path() == path)
        .ok_or_else(|| anyhow!("unknown channel {path:?}"))
}

/// The zenoh key of `what` in run `run_id`.
pub fn key(run_id: &str, what: &str) -> String {
    format!("pixelstage/run/{run_id}/{what}")
}

fn data_key(run_id: &str, c: Channel) -> String {
    key(run_id, &format!("data/{}", c.path()))
}

/// A running bridge: dropping it stops both threads.
pub struct Bridge {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<Result<()>>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    /// Set by a thread that failed: why.
    pub failed: Arc<Mutex<Option<String>>>,
}

/// What the down thread receives from zenoh.
enum Incoming {
    Data(Channel, Vec<u8>),
    Tick(Vec<u8>),
    Control(Vec<u8>),
    Ack(Vec<u8>),
    Heartbeat(Vec<u8>),
}

/// Messages counted per channel.
type Counts = [u64; 7];

fn counts_to_bytes(c: &Counts, out: &mut Vec<u8>) {
    for v in c {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn counts_from(b: &[u8]) -> Result<Counts> {
    if b.len() != 56 {
        bail!("a count block of {} bytes (must be 56)", b.len());
    }
    let mut c = [0u64; 7];
    for (i, v) in c.iter_mut().enumerate() {
        *v = u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
    }
    Ok(c)
}

/// A message of type `T` from `b` (its exact size).
fn pod<T: Pod>(b: &[u8], what: &str) -> Result<T> {
    if b.len() != std::mem::size_of::<T>() {
        bail!(
            "{what}: {} bytes (a {} has {})",
            b.len(),
            std::any::type_name::<T>(),
            std::mem::size_of::<T>()
        );
    }
    Ok(bytemuck::pod_read_unaligned(b))
}

/// The local subscriber of a channel, as bytes.
trait Drain {
    fn drain(&self, f: &mut dyn FnMut(&[u8]) -> Result<()>) -> Result<()>;
}

impl<T: Message + Pod> Drain for Sub<T> {
    fn drain(&self, f: &mut dyn FnMut(&[u8]) -> Result<()>) -> Result<()> {
        while let Some(s) = self
            .receive()
            .map_err(|e| anyhow!("bridge: receive {}: {e:?}", std::any::type_name::<T>()))?
        {
            f(bytemuck::bytes_of(&*s))?;
        }
        Ok(())
    }
}

/// The local publisher of a channel, from bytes.
trait Publish {
    fn publish(&self, b: &[u8]) -> Result<()>;
}

impl<T: Message + Pod> Publish for Pub<T> {
    fn publish(&self, b: &[u8]) -> Result<()> {
        let v: T = pod(b, "a bridged message")?;
        Ok(ipc::send(self, v)?)
    }
}

fn sub_of(node: &Node<Svc>, run: &str, c: Channel) -> Result<Box<dyn Drain>> {
    Ok(match c {
        Channel::Display => Box::new(ipc::subscriber::<Display>(node, run)?),
        Channel::Measurement => Box::new(ipc::subscriber::<Measurement>(node, run)?),
        Channel::Setpoint => Box::new(ipc::subscriber::<Setpoint>(node, run)?),
        Channel::Telemetry => Box::new(ipc::subscriber::<Telemetry>(node, run)?),
        Channel::StageTruth => Box::new(ipc::subscriber::<StageTruth>(node, run)?),
        Channel::PlantModel => Box::new(ipc::subscriber::<PlantModel>(node, run)?),
        Channel::Frames => Box::new(FrameSub(
            ipc::frames(node, run)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow!("bridge: frame subscriber: {e:?}"))?,
        )),
    })
}

/// The frames' subscriber: a frame leaves as its header's bytes, then its pixels.
struct FrameSub(iceoryx2::port::subscriber::Subscriber<Svc, [u8], FrameHeader>);

impl Drain for FrameSub {
    fn drain(&self, f: &mut dyn FnMut(&[u8]) -> Result<()>) -> Result<()> {
        let mut buf = Vec::new();
        while let Some(s) = self
            .0
            .receive()
            .map_err(|e| anyhow!("bridge: receive a frame: {e:?}"))?
        {
            buf.clear();
            buf.extend_from_slice(bytemuck::bytes_of(s.user_header()));
            buf.extend_from_slice(s.payload());
            f(&buf)?;
        }
        Ok(())
    }
}

/// The frames' publisher, for frames of at most `max` bytes.
struct FramePub {
    port: iceoryx2::port::publisher::Publisher<Svc, [u8], FrameHeader>,
    max: usize,
}

impl Publish for FramePub {
    fn publish(&self, b: &[u8]) -> Result<()> {
        let hs = std::mem::size_of::<FrameHeader>();
        if b.len() < hs {
            bail!(
                "a bridged frame of {} bytes (its header alone has {hs})",
                b.len()
            );
        }
        let h: FrameHeader = pod(&b[..hs], "a frame header")?;
        let px = &b[hs..];
        if px.len() > self.max || px.len() != h.stride as usize * h.height as usize {
            bail!(
                "a bridged frame of {} pixel bytes ({} x {} rows of {}; at most {})",
                px.len(),
                h.width,
                h.height,
                h.stride,
                self.max
            );
        }
        let mut s = self
            .port
            .loan_slice_uninit(px.len())
            .map_err(|e| anyhow!("bridge: loan a frame: {e:?}"))?;
        *s.user_header_mut() = h;
        let s = s.write_from_slice(px);
        s.send()
            .map_err(|e| anyhow!("bridge: send a frame: {e:?}"))?;
        Ok(())
    }
}

fn pub_of(node: &Node<Svc>, run: &str, c: Channel, frame_bytes: usize) -> Result<Box<dyn Publish>> {
    Ok(match c {
        Channel::Display => Box::new(ipc::publisher::<Display>(node, run)?),
        Channel::Measurement => Box::new(ipc::publisher::<Measurement>(node, run)?),
        Channel::Setpoint => Box::new(ipc::publisher::<Setpoint>(node, run)?),
        Channel::Telemetry => Box::new(ipc::publisher::<Telemetry>(node, run)?),
        Channel::StageTruth => Box::new(ipc::publisher::<StageTruth>(node, run)?),
        Channel::PlantModel => Box::new(ipc::publisher::<PlantModel>(node, run)?),
        Channel::Frames => Box::new(FramePub {
            port: ipc::frames(node, run)?
                .publisher_builder()
                .initial_max_slice_len(frame_bytes.max(1))
                .create()
                .map_err(|e| anyhow!("bridge: frame publisher: {e:?}"))?,
            max: frame_bytes,
        }),
    })
}

fn listener(node: &Node<Svc>, name: &str) -> Result<Listener<Svc>> {
    ipc::event(node, name)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("bridge: listener on {name:?}: {e:?}"))
}

fn notifier(node: &Node<Svc>, name: &str) -> Result<Notifier<Svc>> {
    ipc::event(node, name)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("bridge: notifier on {name:?}: {e:?}"))
}

fn channel_listener(node: &Node<Svc>, run: &str, c: Channel) -> Result<Listener<Svc>> {
    ipc::channel_event(node, run, c)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("bridge: listener on {c:?}'s event: {e:?}"))
}

fn channel_notifier(node: &Node<Svc>, run: &str, c: Channel) -> Result<Notifier<Svc>> {
    ipc::channel_event(node, run, c)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("bridge: notifier on {c:?}'s event: {e:?}"))
}

type ZPub = zenoh::pubsub::Publisher<'static>;

/// A zenoh publisher on `k`. Lockstep: blocking when a link is congested (nothing
/// may be lost, or the counts would never be met). Realtime: dropping (each
/// message is the newest of its kind, and a link that went must not stall the
/// messages to the other hosts).
fn zpub(s: &zenoh::Session, k: String, lockstep: bool) -> Result<ZPub> {
    let cc = if lockstep {
        CongestionControl::Block
    } else {
        CongestionControl::Drop
    };
    s.declare_publisher(k.clone())
        .congestion_control(cc)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("bridge: zenoh publisher {k}: {e}"))
}

fn zput(p: &ZPub, b: Vec<u8>) -> Result<()> {
    p.put(b)
        .wait()
        .map_err(|e| anyhow!("bridge: zenoh put on {}: {e}", p.key_expr()))
}

/// Wait on `listeners` (all drained after) for at most `dt`.
fn wait_any(ws: &WaitSet<Svc>, listeners: &[Listener<Svc>], dt: Duration) -> Result<()> {
    let guards: Vec<_> = listeners
        .iter()
        .map(|l| ws.attach_notification(l))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("bridge: attach listener: {e:?}"))?;
    let r = ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, dt);
    drop(guards);
    r.map_err(|e| anyhow!("bridge: wait: {e:?}"))?;
    for l in listeners {
        l.try_wait(|_| {})
            .map_err(|e| anyhow!("bridge: take events: {e:?}"))?;
    }
    Ok(())
}

fn waitset() -> Result<WaitSet<Svc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| anyhow!("bridge: waitset: {e:?}"))
}

/// How long stopping a bridge waits for its threads.
const STOP_WAIT: Duration = Duration::from_secs(1);

/// How long a thread waits for anything before it looks at its stop flag.
const IDLE: Duration = Duration::from_millis(5);

impl Bridge {
    /// Start the bridge of `side` on zenoh session `z`: at the hub when `side.host`
    /// is [`HUB`], else at a host. Its iceoryx2 ports exist when this returns.
    pub fn start(z: &zenoh::Session, side: Side) -> Result<Bridge> {
        let stop = Arc::new(AtomicBool::new(false));
        let failed = Arc::new(Mutex::new(None));
        let hub = side.host == HUB;
        let (tx, rx) = mpsc::channel::<Incoming>();
        // Everything this side takes from zenoh, in the order the session delivers it.
        let mut subs = Vec::new();
        let mut listen =
            |k: String, f: Box<dyn Fn(Vec<u8>) -> Incoming + Send + Sync>| -> Result<()> {
                let tx = tx.clone();
                let s = z
                    .declare_subscriber(k.clone())
                    .callback(move |s| {
                        let _ = tx.send(f(s.payload().to_bytes().into_owned()));
                    })
                    .wait()
                    .map_err(|e| anyhow!("bridge: zenoh subscriber {k}: {e}"))?;
                subs.push(s);
                Ok(())
            };
        let ins: Vec<Channel> = side
            .ins
            .iter()
            .map(|p| channel_of(p))
            .collect::<Result<_>>()?;
        let outs: Vec<Channel> = side
            .outs
            .iter()
            .map(|p| channel_of(p))
            .collect::<Result<_>>()?;
        for &c in &ins {
            listen(
                data_key(&side.run_id, c),
                Box::new(move |b| Incoming::Data(c, b)),
            )?;
        }
        if hub {
            for (h, _) in &side.offsets {
                listen(
                    key(&side.run_id, &format!("ack/{h}")),
                    Box::new(Incoming::Ack),
                )?;
                listen(
                    key(&side.run_id, &format!("heartbeat/{h}")),
                    Box::new(Incoming::Heartbeat),
                )?;
            }
        } else {
            let h = &side.host;
            listen(
                key(&side.run_id, &format!("tick/{h}")),
                Box::new(Incoming::Tick),
            )?;
            listen(
                key(&side.run_id, &format!("control/{h}")),
                Box::new(Incoming::Control),
            )?;
        }
        drop(tx);
        // Hub: the totals of each channel the hosts have put, from their acknowledgements.
        let totals = Arc::new(Mutex::new([0u64; 7]));
        // Both threads create their ports before `start` returns.
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let mut threads = Vec::new();
        {
            let (z, side, stop, totals, ready, failed) = (
                z.clone(),
                side.clone(),
                stop.clone(),
                totals.clone(),
                ready_tx.clone(),
                failed.clone(),
            );
            let outs = outs.clone();
            threads.push(std::thread::spawn(move || {
                let r = up(&z, &side, &outs, &stop, &totals, &ready);
                note_failure(&failed, &r, "up");
                r
            }));
        }
        {
            let (side, stop, totals, ready, failed) = (
                side.clone(),
                stop.clone(),
                totals.clone(),
                ready_tx,
                failed.clone(),
            );
            threads.push(std::thread::spawn(move || {
                let r = down(&side, &ins, rx, &stop, &totals, &ready);
                note_failure(&failed, &r, "down");
                r
            }));
        }
        let b = Bridge {
            stop,
            threads,
            _subs: subs,
            failed,
        };
        for _ in 0..2 {
            match ready_rx.recv_timeout(Duration::from_secs(10)) {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e),
                Err(_) => bail!("the bridge's threads did not start within 10 s"),
            }
        }
        Ok(b)
    }

    /// Stop both threads; the first error either had, if any.
    pub fn stop(mut self) -> Result<()> {
        self.halt()
    }

    fn halt(&mut self) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let mut first = Ok(());
        // A thread blocked on a link that went is left to end when zenoh closes that
        // link; it holds nothing but its own ports.
        let t0 = std::time::Instant::now();
        for t in self.threads.drain(..) {
            while !t.is_finished() && t0.elapsed() < STOP_WAIT {
                std::thread::sleep(Duration::from_millis(2));
            }
            if !t.is_finished() {
                tracing::warn!("a bridge thread is blocked on a link; left to end with it");
                continue;
            }
            let r = t
                .join()
                .unwrap_or_else(|_| Err(anyhow!("a bridge thread panicked")));
            if first.is_ok() {
                first = r;
            }
        }
        first
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.halt();
    }
}

fn note_failure(failed: &Mutex<Option<String>>, r: &Result<()>, which: &str) {
    if let Err(e) = r {
        tracing::error!("bridge ({which}): {e:#}");
        if let Ok(mut f) = failed.lock() {
            f.get_or_insert_with(|| format!("{e:#}"));
        }
    }
}

/// The up thread: local domain -> zenoh.
fn up(
    z: &zenoh::Session,
    side: &Side,
    outs: &[Channel],
    stop: &AtomicBool,
    totals: &Mutex<Counts>,
    ready: &mpsc::Sender<Result<()>>,
) -> Result<()> {
    struct Ports {
        node: Node<Svc>,
        data: Vec<(Channel, Box<dyn Drain>, ZPub)>,
        listeners: Vec<Listener<Svc>>,
    }
    let run = &side.run_id;
    let hub = side.host == HUB;
    let open = || -> Result<Ports> {
        let node = ipc::node(&side.domain, "bridge-up")?;
        let mut data = Vec::new();
        let mut listeners = Vec::new();
        for &c in outs {
            data.push((
                c,
                sub_of(&node, &side.domain, c)?,
                zpub(z, data_key(run, c), side.lockstep)?,
            ));
            if !side.lockstep {
                listeners.push(channel_listener(&node, &side.domain, c)?);
            }
        }
        Ok(Ports {
            node,
            data,
            listeners,
        })
    };
    let mut ports = match open() {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let ws = waitset()?;
    let mut sent: Counts = [0; 7];
    let mut buf = Vec::with_capacity(256);
    let put_data = |ports: &Ports, sent: &mut Counts| -> Result<()> {
        for (c, sub, zp) in &ports.data {
            sub.drain(&mut |b| {
                sent[index(*c)] += 1;
                zput(zp, b.to_vec())
            })?;
        }
        Ok(())
    };
    if hub {
        // The ticks of every remote slot and the control messages, to their hosts.
        let node = &ports.node;
        let dom = &side.domain;
        let mut ticks = Vec::new();
        for (h, slot) in &side.slots {
            let t: Sub<Tick> = ipc::open_tick(node, dom, *slot)?
                .subscriber_builder()
                .buffer_size(<Tick as Message>::QOS.buffer)
                .create()
                .map_err(|e| anyhow!("bridge: tick subscriber of slot {slot}: {e:?}"))?;
            ticks.push((
                *slot,
                t,
                zpub(z, key(run, &format!("tick/{h}")), side.lockstep)?,
            ));
            ports
                .listeners
                .push(listener(node, &names::wake_event(dom, &slot.to_string()))?);
        }
        let control: Sub<Control> = ipc::subscriber(node, dom)?;
        let mut controls = Vec::new();
        for (h, off) in &side.offsets {
            controls.push((
                *off,
                zpub(z, key(run, &format!("control/{h}")), side.lockstep)?,
            ));
        }
        let _ = ready.send(Ok(()));
        while !stop.load(Ordering::Relaxed) {
            wait_any(&ws, &ports.listeners, IDLE)?;
            put_data(&ports, &mut sent)?;
            while let Some(c) = control
                .receive()
                .map_err(|e| anyhow!("bridge: control: {e:?}"))?
            {
                for (off, zp) in &controls {
                    tracing::debug!(key = %zp.key_expr(), stop = c.stop, "control out");
                    let mut m = *c;
                    if m.epoch_ns != 0 {
                        m.epoch_ns = m.epoch_ns.saturating_add_signed(*off);
                    }
                    zput(zp, bytemuck::bytes_of(&m).to_vec())?;
                }
            }
            for (slot, sub, zp) in &ticks {
                while let Some(t) = sub.receive().map_err(|e| anyhow!("bridge: tick: {e:?}"))? {
                    // What every channel holds so far: the hub's own, and the hosts'.
                    let mut need = *totals.lock().map_err(|_| anyhow!("bridge: totals"))?;
                    for c in outs {
                        need[index(*c)] = sent[index(*c)];
                    }
                    buf.clear();
                    buf.extend_from_slice(bytemuck::bytes_of(&*t));
                    buf.extend_from_slice(&(*slot as u64).to_le_bytes());
                    counts_to_bytes(&need, &mut buf);
                    zput(zp, buf.clone())?;
                }
            }
        }
    } else {
        let node = &ports.node;
        let dom = &side.domain;
        let acks: Sub<Ack> = ipc::subscriber(node, dom)?;
        ports
            .listeners
            .push(listener(node, &names::ack_event(dom))?);
        let beats: Sub<Heartbeat> = ipc::subscriber(node, dom)?;
        let zack = zpub(z, key(run, &format!("ack/{}", side.host)), side.lockstep)?;
        let zbeat = zpub(
            z,
            key(run, &format!("heartbeat/{}", side.host)),
            side.lockstep,
        )?;
        let _ = ready.send(Ok(()));
        while !stop.load(Ordering::Relaxed) {
            wait_any(&ws, &ports.listeners, IDLE)?;
            // Data first: an acknowledgement covers what its worker published.
            put_data(&ports, &mut sent)?;
            while let Some(a) = acks.receive().map_err(|e| anyhow!("bridge: ack: {e:?}"))? {
                buf.clear();
                buf.extend_from_slice(bytemuck::bytes_of(&*a));
                counts_to_bytes(&sent, &mut buf);
                zput(&zack, buf.clone())?;
            }
            while let Some(h) = beats
                .receive()
                .map_err(|e| anyhow!("bridge: heartbeat: {e:?}"))?
            {
                let mut m = *h;
                m.stamp.pub_ns = m.stamp.pub_ns.saturating_add_signed(-side.offset_ns);
                zput(&zbeat, bytemuck::bytes_of(&m).to_vec())?;
            }
        }
    }
    Ok(())
}

/// A channel taken from zenoh: its publisher, and in realtime its event.
type InPort = (Box<dyn Publish>, Option<Notifier<Svc>>);

/// The down thread: zenoh -> local domain.
fn down(
    side: &Side,
    ins: &[Channel],
    rx: mpsc::Receiver<Incoming>,
    stop: &AtomicBool,
    totals: &Mutex<Counts>,
    ready: &mpsc::Sender<Result<()>>,
) -> Result<()> {
    let dom = &side.domain;
    let hub = side.host == HUB;
    struct Ports {
        data: Vec<Option<InPort>>,
        ticks: Vec<(usize, Pub<Tick>, Notifier<Svc>)>,
        control: Option<Pub<Control>>,
        ack: Option<(Pub<Ack>, Notifier<Svc>)>,
        beat: Option<Pub<Heartbeat>>,
        _node: Node<Svc>,
    }
    let open = || -> Result<Ports> {
        let node = ipc::node(dom, "bridge-down")?;
        let mut data: Vec<Option<InPort>> = (0..7).map(|_| None).collect();
        for &c in ins {
            let n = if side.lockstep {
                None
            } else {
                Some(channel_notifier(&node, dom, c)?)
            };
            data[index(c)] = Some((pub_of(&node, dom, c, side.frame_bytes)?, n));
        }
        let mut ticks = Vec::new();
        let (mut control, mut ack, mut beat) = (None, None, None);
        if hub {
            ack = Some((
                ipc::publisher::<Ack>(&node, dom)?,
                notifier(&node, &names::ack_event(dom))?,
            ));
            beat = Some(ipc::publisher::<Heartbeat>(&node, dom)?);
        } else {
            for (_, slot) in &side.slots {
                let t = ipc::open_tick(&node, dom, *slot)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| anyhow!("bridge: tick publisher of slot {slot}: {e:?}"))?;
                let w = notifier(&node, &names::wake_event(dom, &slot.to_string()))?;
                ticks.push((*slot, t, w));
            }
            control = Some(ipc::publisher::<Control>(&node, dom)?);
        }
        Ok(Ports {
            data,
            ticks,
            control,
            ack,
            beat,
            _node: node,
        })
    };
    let ports = match open() {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let _ = ready.send(Ok(()));
    let mut got: Counts = [0; 7];
    // Ticks (host) or acknowledgements (hub) waiting for the data they cover.
    let mut held: VecDeque<(Counts, Vec<u8>)> = VecDeque::new();
    let covered =
        |need: &Counts, got: &Counts| ins.iter().all(|c| got[index(*c)] >= need[index(*c)]);
    let release = |b: &[u8], need: &Counts| -> Result<()> {
        if hub {
            let a: Ack = pod(b, "an acknowledgement")?;
            {
                let mut t = totals.lock().map_err(|_| anyhow!("bridge: totals"))?;
                for (x, n) in t.iter_mut().zip(need) {
                    *x = (*x).max(*n);
                }
            }
            let (p, n) = ports.ack.as_ref().expect("hub has an ack port");
            ipc::send(p, a)?;
            n.notify()
                .map_err(|e| anyhow!("bridge: notify ack: {e:?}"))?;
        } else {
            let sz = std::mem::size_of::<Tick>();
            let t: Tick = pod(&b[..sz], "a tick")?;
            let slot = u64::from_le_bytes(b[sz..sz + 8].try_into().expect("8 bytes")) as usize;
            let Some((_, p, w)) = ports.ticks.iter().find(|(s, _, _)| *s == slot) else {
                bail!(
                    "a tick for clock slot {slot}, which is not on host {}",
                    side.host
                );
            };
            ipc::send(p, t)?;
            w.notify()
                .map_err(|e| anyhow!("bridge: wake slot {slot}: {e:?}"))?;
        }
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) {
        let m = match rx.recv_timeout(IDLE) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match m {
            Incoming::Data(c, b) => {
                if let Some((p, n)) = &ports.data[index(c)] {
                    p.publish(&b)
                        .with_context(|| format!("bridge: channel {}", c.path()))?;
                    if let Some(n) = n {
                        n.notify()
                            .map_err(|e| anyhow!("bridge: notify {c:?}: {e:?}"))?;
                    }
                    got[index(c)] += 1;
                }
            }
            Incoming::Tick(b) | Incoming::Ack(b) => {
                let body = b.len().saturating_sub(56);
                let need = counts_from(&b[body..])?;
                held.push_back((need, b[..body].to_vec()));
            }
            Incoming::Control(b) => {
                let c: Control = pod(&b, "a control message")?;
                tracing::debug!(stop = c.stop, "control in");
                if let Some(p) = &ports.control {
                    ipc::send(p, c)?;
                }
            }
            Incoming::Heartbeat(b) => {
                let h: Heartbeat = pod(&b, "a heartbeat")?;
                if let Some(p) = &ports.beat {
                    ipc::send(p, h)?;
                }
            }
        }
        while let Some((need, _)) = held.front() {
            if !covered(need, &got) {
                break;
            }
            let (need, b) = held.pop_front().expect("front exists");
            release(&b, &need)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_split(record: Option<bool>) -> Result<Routes> {
        let mut l = Launch::parse_builtin(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        for p in &mut l.processes {
            p.host = Some(
                match p.role {
                    Role::Supervisor => "laptop",
                    Role::Camera | Role::Locator => "vision",
                    _ => "crio",
                }
                .into(),
            );
        }
        Routes::of(&l, record)
    }

    #[test]
    fn the_papers_split_forwards_exactly_the_channels_that_cross_hosts() {
        let r = paper_split(None).unwrap();
        use Channel::*;
        assert_eq!(r.outs("laptop"), [Display, Setpoint, PlantModel]);
        assert_eq!(r.ins("laptop"), [Measurement, Telemetry]);
        assert_eq!(r.outs("vision"), [Measurement]);
        assert_eq!(r.ins("vision"), [Display, StageTruth]);
        assert_eq!(r.outs("crio"), [Telemetry, StageTruth]);
        assert_eq!(r.ins("crio"), [Measurement, Setpoint, PlantModel]);
        // The hub records the telemetry; with --record it takes every other channel
        // too, but never the frames unless they are recorded.
        assert_eq!(r.ins(HUB), [Telemetry]);
        assert!(r.outs(HUB).is_empty());
        let all = paper_split(Some(false)).unwrap();
        assert_eq!(
            all.ins(HUB),
            [
                Display,
                Measurement,
                Setpoint,
                Telemetry,
                StageTruth,
                PlantModel
            ]
        );
        // Frames stay with the camera.
        assert!(!r.outs("vision").contains(&Frames));
        let e = paper_split(Some(true)).unwrap_err().to_string();
        assert!(
            e.contains(
                "the frames are made on host vision but would be read on [\"orchestrator\"]"
            ),
            "{e}"
        );
    }

    #[test]
    fn a_channel_published_on_two_hosts_is_refused() {
        let mut l = Launch::parse_builtin(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let mut second = l
            .processes
            .iter()
            .find(|p| p.role == Role::Locator)
            .unwrap()
            .clone();
        second.name = "locator2".into();
        second.host = Some("vision".into());
        l.standby.push(second);
        let e = Routes::of(&l, None).unwrap_err().to_string();
        assert!(e.contains("process \"locator2\" publishes vision/measurement on host vision, but it is published on host orchestrator too"), "{e}");
    }

    #[test]
    fn counts_and_messages_survive_their_bytes_and_a_wrong_size_is_an_error() {
        let c = [1, 2, 3, u64::MAX, 0, 7, 9];
        let mut b = Vec::new();
        counts_to_bytes(&c, &mut b);
        assert_eq!(counts_from(&b).unwrap(), c);
        assert!(counts_from(&b[..55]).is_err());
        let t = Tick {
            tick: 42,
            stop: 1,
            ..Tick::default()
        };
        assert_eq!(pod::<Tick>(bytemuck::bytes_of(&t), "t").unwrap(), t);
        let e = pod::<Tick>(&[0u8; 3], "a tick").unwrap_err().to_string();
        assert!(e.starts_with("a tick: 3 bytes"), "{e}");
    }
}
