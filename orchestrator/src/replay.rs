//! `pixelstage replay RUN_DIR --role ROLE[,ROLE]`: run some of a recorded run's
//! processes again against the recorded outputs of the others, and check that they
//! publish what they published then, bit for bit.
//!
//! The replayed processes are started as in the recorded run, from its resolved
//! launch (in `record/meta.json`), on the lockstep clock. In place of the others a
//! feeder process (the hidden `service replay-feeder`) publishes the recorded
//! messages of their channels, each in the tick it was published in, and reports the
//! channels they reported, so that every process is woken on the same ticks with
//! the same inputs as before. The replay records its own run; its replayed
//! processes' channels are then compared with the original record message by
//! message, and the first difference is named (channel, message, tick, field).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::publisher::Publisher;
use pixelstage_interfaces::contract::Data;
use pixelstage_interfaces::ipc::{self, Svc};
use pixelstage_interfaces::launch::{ClockMode, Launch, ProcessEntry, RestartPolicy, Role};
use pixelstage_interfaces::msg::{
    Display, FrameHeader, Measurement, PlantModel, Setpoint, StageTruth, Telemetry,
};
use pixelstage_interfaces::names::Channel;
use pixelstage_interfaces::recording::{message_size, Entry, Kind, Meta, Reader, RecordError};
use pixelstage_node::{Ctx, Now, Outcome, Worker};
use serde::Serialize;

/// Environment of the feeder: the record folder to read.
pub const ENV_RECORD: &str = "PIXELSTAGE_REPLAY_RECORD";
/// Environment of the feeder: the channel mask it publishes.
pub const ENV_FEED: &str = "PIXELSTAGE_REPLAY_FEED";
/// The feeder's process name.
pub const FEEDER: &str = "replay-feeder";

/// A role `replay` can run again (every role but the sink).
fn parse_role(s: &str) -> Result<Role, String> {
    match s.parse::<Role>()? {
        Role::Sink | Role::Lcd => Err(format!(
            "the {s} publishes nothing to replay (motion, supervisor, camera, locator)"
        )),
        r => Ok(r),
    }
}

/// Arguments of `pixelstage replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Output folder of a run made with `--record` (or `--record-frames`).
    pub run_dir: PathBuf,
    /// The process role(s) to run again; the others' messages come from the record:
    /// motion, supervisor, camera (needs a record of its display and stage inputs
    /// only), locator (needs a record made with frames).
    #[arg(long, value_parser = parse_role, value_delimiter = ',', required = true)]
    pub role: Vec<Role>,
    /// Output folder of the replay; default: RUN_DIR/replay-<roles>.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One channel of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelResult {
    /// The channel's path.
    pub channel: String,
    /// Messages in the original record.
    pub recorded: u64,
    /// Messages the replay published.
    pub replayed: u64,
    /// Messages identical, in order, from the first.
    pub identical: u64,
}

/// Where the replay first differs from the record.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    /// The channel's path.
    pub channel: String,
    /// The message's index on its channel, from 0.
    pub message: u64,
    /// The tick it was published in, recorded and replayed (none: missing).
    pub tick_recorded: Option<u64>,
    /// See `tick_recorded`.
    pub tick_replayed: Option<u64>,
    /// What differs.
    pub what: String,
}

/// `replay.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// The recorded run's folder.
    pub recorded_run: String,
    /// The roles run again.
    pub roles: Vec<String>,
    /// Every message on the replayed roles' channels identical, and as many.
    pub bit_exact: bool,
    /// Per channel.
    pub channels: Vec<ChannelResult>,
    /// The first difference.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_difference: Option<Difference>,
    /// Wall-clock time of the recorded run and of the replay, s.
    pub recorded_wall_s: Option<f64>,
    /// See `recorded_wall_s`.
    pub replay_wall_s: Option<f64>,
}

// ---- the feeder process ----

struct Feeder<'a> {
    ctx: &'a Ctx,
    reader: Reader,
    /// The next entry to act on.
    next: Option<Entry>,
    feed: u64,
    display: Option<pixelstage_node::Publisher<Display>>,
    setpoint: Option<pixelstage_node::Publisher<Setpoint>>,
    measurement: Option<pixelstage_node::Publisher<Measurement>>,
    telemetry: Option<pixelstage_node::Publisher<Telemetry>>,
    truth: Option<pixelstage_node::Publisher<StageTruth>>,
    model: Option<pixelstage_node::Publisher<PlantModel>>,
    frames: Option<Publisher<Svc, [u8], FrameHeader>>,
    frame_bytes: usize,
}

fn maybe_pub<T: Data>(ctx: &Ctx, feed: u64) -> Result<Option<pixelstage_node::Publisher<T>>> {
    if feed & T::CHANNEL.bit() == 0 {
        return Ok(None);
    }
    Ok(Some(ctx.publisher::<T>()?))
}

fn send_as<T: Data + bytemuck::Pod>(
    p: &Option<pixelstage_node::Publisher<T>>,
    bytes: &[u8],
) -> Result<()> {
    if let Some(p) = p {
        p.send(bytemuck::pod_read_unaligned::<T>(bytes))?;
    }
    Ok(())
}

impl Feeder<'_> {
    /// Move to the next entry the feeder acts on.
    fn advance(&mut self) -> Result<()> {
        self.next = None;
        while let Some(e) = whole_entry(&mut self.reader)? {
            let mine = match e.kind {
                Kind::Published => e.mask() & self.feed != 0,
                Kind::Message(c) => self.feed & c.bit() != 0,
            };
            if mine {
                self.next = Some(e);
                break;
            }
        }
        Ok(())
    }

    fn publish(&self, c: Channel, bytes: &[u8]) -> Result<()> {
        match c {
            Channel::Display => send_as(&self.display, bytes),
            Channel::Setpoint => send_as(&self.setpoint, bytes),
            Channel::Measurement => send_as(&self.measurement, bytes),
            Channel::Telemetry => send_as(&self.telemetry, bytes),
            Channel::StageTruth => send_as(&self.truth, bytes),
            Channel::PlantModel => send_as(&self.model, bytes),
            Channel::Frames => {
                let Some(p) = &self.frames else {
                    return Ok(());
                };
                let n = message_size(Channel::Frames);
                let hdr: FrameHeader = bytemuck::pod_read_unaligned(&bytes[..n]);
                let px = &bytes[n..];
                if px.len() > self.frame_bytes {
                    bail!(
                        "recorded frame {} has {} bytes, more than the camera's {}",
                        hdr.stamp.seq,
                        px.len(),
                        self.frame_bytes
                    );
                }
                let s = p
                    .loan_slice_uninit(px.len())
                    .map_err(|e| anyhow!("loan frame: {e:?}"))?;
                let mut s = s.write_from_slice(px);
                *s.user_header_mut() = hdr;
                s.send().map_err(|e| anyhow!("send frame: {e:?}"))?;
                Ok(())
            }
        }
    }
}

impl Worker for Feeder<'_> {
    fn first_due(&self) -> u64 {
        self.next.as_ref().map_or(u64::MAX, |e| e.tick)
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        let mut published = 0;
        while let Some(e) = self.next.take_if(|e| e.tick <= now.tick) {
            if e.tick < now.tick {
                bail!(
                    "{}: an entry of tick {} reached only at tick {} (the replay fell out of step)",
                    self.ctx.worker,
                    e.tick,
                    now.tick
                );
            }
            match e.kind {
                Kind::Published => published |= e.mask() & self.feed,
                Kind::Message(c) => self.publish(c, &e.bytes)?,
            }
            self.advance()?;
        }
        Ok(Outcome {
            next_due: self.next.as_ref().map_or(u64::MAX, |e| e.tick),
            published,
        })
    }
}

/// The feeder process (`service replay-feeder`): publish the record's messages of
/// the channels in `PIXELSTAGE_REPLAY_FEED`, each in its tick.
pub fn feeder_main(ctx: &Ctx) -> Result<()> {
    let dir = PathBuf::from(
        std::env::var_os(ENV_RECORD).with_context(|| format!("{ENV_RECORD} is not set"))?,
    );
    let feed: u64 = std::env::var(ENV_FEED)
        .with_context(|| format!("{ENV_FEED} is not set"))?
        .parse()
        .with_context(|| format!("{ENV_FEED} is not a channel mask"))?;
    let c = &ctx.spec.camera;
    let frame_bytes = c.width as usize * c.height as usize;
    let frames = if feed & Channel::Frames.bit() != 0 {
        Some(
            ipc::frames(&ctx.node, &ctx.run_id)?
                .publisher_builder()
                .initial_max_slice_len(frame_bytes)
                .create()
                .map_err(|e| anyhow!("create frame publisher: {e:?}"))?,
        )
    } else {
        None
    };
    let mut f = Feeder {
        ctx,
        reader: Reader::open(&dir)?,
        next: None,
        feed,
        display: maybe_pub(ctx, feed)?,
        setpoint: maybe_pub(ctx, feed)?,
        measurement: maybe_pub(ctx, feed)?,
        telemetry: maybe_pub(ctx, feed)?,
        truth: maybe_pub(ctx, feed)?,
        model: maybe_pub(ctx, feed)?,
        frames,
        frame_bytes,
    };
    f.advance()?;
    pixelstage_node::run(ctx, &mut f)
}

// ---- the command ----

/// The launch of a replay: the recorded run's, with only the processes of `roles`
/// (never restarted: a replay that fails stops) and the feeder.
fn replay_launch(meta: &Meta, roles: &[Role], record: &Path, feed: u64) -> Result<Launch> {
    let meta_file = format!("{}/meta.json", record.display());
    let raw: Launch = serde_json::from_value(meta.launch.clone())
        .with_context(|| format!("{meta_file}: its launch is not a launch this build reads"))?;
    // Validated like a launch file (a record is input too: every bound holds).
    let text = toml::to_string(&raw)
        .with_context(|| format!("{meta_file}: its launch cannot be written as TOML"))?;
    let mut launch = Launch::parse(&text, &format!("{meta_file} (its launch)"))?;
    if launch.run.clock != ClockMode::Lockstep {
        bail!(
            "{}: the run was recorded on the realtime clock; replay reproduces lockstep runs (record one with --clock lockstep)",
            record.display()
        );
    }
    let mut entries: Vec<ProcessEntry> = launch
        .processes
        .iter()
        .filter(|p| roles.contains(&p.role))
        .cloned()
        .collect();
    for r in roles {
        if !entries.iter().any(|p| p.role == *r) {
            bail!(
                "{}: the recorded run has no {} process",
                record.display(),
                r.as_str()
            );
        }
    }
    for p in &mut entries {
        p.restart = RestartPolicy::Never;
    }
    let me = std::env::current_exe().context("cannot find the pixelstage executable")?;
    let mut feeder: ProcessEntry = toml::from_str(&format!("name = {FEEDER:?}\nrole = \"sink\""))
        .context("the feeder's entry")?;
    feeder.binary = me.display().to_string();
    feeder.args = vec!["service".to_string(), FEEDER.to_string()];
    feeder
        .env
        .insert(ENV_RECORD.to_string(), record.display().to_string());
    feeder.env.insert(ENV_FEED.to_string(), feed.to_string());
    entries.push(feeder);
    launch.processes = entries;
    launch.standby.clear();
    Ok(launch)
}

/// A message's field at byte `offset` of its type, for naming a difference.
fn field_at(c: Channel, a: &[u8], b: &[u8]) -> String {
    let off = a.iter().zip(b).position(|(x, y)| x != y).unwrap_or(0);
    let n = message_size(c);
    let decode = |x: &[u8]| -> String {
        match c {
            Channel::Display => format!("{:?}", bytemuck::pod_read_unaligned::<Display>(x)),
            Channel::Setpoint => format!("{:?}", bytemuck::pod_read_unaligned::<Setpoint>(x)),
            Channel::Measurement => {
                format!("{:?}", bytemuck::pod_read_unaligned::<Measurement>(x))
            }
            Channel::Telemetry => format!("{:?}", bytemuck::pod_read_unaligned::<Telemetry>(x)),
            Channel::StageTruth => {
                format!("{:?}", bytemuck::pod_read_unaligned::<StageTruth>(x))
            }
            Channel::PlantModel => {
                format!("{:?}", bytemuck::pod_read_unaligned::<PlantModel>(x))
            }
            Channel::Frames => format!("{:?}", bytemuck::pod_read_unaligned::<FrameHeader>(x)),
        }
    };
    if a.len() < n || b.len() < n {
        return format!("sizes {} and {} bytes", a.len(), b.len());
    }
    if off >= n {
        let h: FrameHeader = bytemuck::pod_read_unaligned(&a[..n]);
        let px = off - n;
        let w = (h.stride as usize).max(1);
        return format!(
            "pixel ({}, {}): {} recorded, {} replayed{}",
            px % w,
            px / w,
            a[off],
            b[off],
            if a.len() != b.len() {
                format!(" (sizes {} and {} bytes)", a.len(), b.len())
            } else {
                String::new()
            }
        );
    }
    let (da, db) = (decode(&a[..n]), decode(&b[..n]));
    format!(
        "{} (byte {off} of its {n}); recorded {da}, replayed {db}",
        first_field_diff(&da, &db)
    )
}

/// The first field that differs between two `Debug` renderings of one type:
/// `"cmd_x_um: 700.1 recorded, 1234.5 replayed"`.
fn first_field_diff(a: &str, b: &str) -> String {
    let mut name = "";
    for (x, y) in a.split(", ").zip(b.split(", ")) {
        let (x, y) = (
            x.rsplit("{ ").next().unwrap_or(x),
            y.rsplit("{ ").next().unwrap_or(y),
        );
        let (nx, vx) = x.split_once(": ").unwrap_or((name, x));
        let vy = y.split_once(": ").map_or(y, |p| p.1);
        name = nx;
        if vx != vy {
            return format!("{name}: {vx} recorded, {vy} replayed");
        }
    }
    "a field".to_string()
}

/// The next entry of `r`; a record cut short (its run was killed) ends at its last
/// whole entry.
fn whole_entry(r: &mut Reader) -> Result<Option<Entry>> {
    match r.next_entry() {
        Err(RecordError::Truncated { .. }) => Ok(None),
        other => Ok(other?),
    }
}

/// The next message entry of `r` on a channel of `mask`, up to tick `until`.
fn next_of(r: &mut Reader, mask: u64, until: u64) -> Result<Option<(Channel, u64, Vec<u8>)>> {
    while let Some(e) = whole_entry(r)? {
        if e.tick > until {
            return Ok(None);
        }
        if let Kind::Message(c) = e.kind {
            if mask & c.bit() != 0 {
                return Ok(Some((c, e.tick, e.bytes)));
            }
        }
    }
    Ok(None)
}

/// The last tick a record holds whole: its last, or the one before when the record
/// was cut short (the cut tick may miss some of its messages).
fn last_whole_tick(dir: &Path) -> Result<u64> {
    let mut r = Reader::open(dir)?;
    let mut last = 0;
    loop {
        match r.next_entry() {
            Ok(Some(e)) => last = e.tick,
            Ok(None) => return Ok(last),
            Err(RecordError::Truncated { .. }) => return Ok(last.saturating_sub(1)),
            Err(e) => return Err(e.into()),
        }
    }
}

/// Compare the channels of `mask` in two records, message by message per channel,
/// reading both in step (memory stays bounded by how far they drift apart before
/// the first difference). The replay's messages after the recorded run's last whole
/// tick are left out (the recorded run may have stopped early, or been killed).
pub fn compare(
    recorded: &Path,
    replayed: &Path,
    mask: u64,
) -> Result<(Vec<ChannelResult>, Option<Difference>)> {
    type Msg = (Channel, u64, Vec<u8>);
    let until = last_whole_tick(recorded)?;
    let (mut ra, mut rb) = (Reader::open(recorded)?, Reader::open(replayed)?);
    let chans: Vec<Channel> = Channel::ALL
        .into_iter()
        .filter(|c| mask & c.bit() != 0)
        .collect();
    let slot = |c: Channel| chans.iter().position(|&x| x == c).unwrap_or(0);
    let mut results: Vec<ChannelResult> = chans
        .iter()
        .map(|c| ChannelResult {
            channel: c.path().to_string(),
            recorded: 0,
            replayed: 0,
            identical: 0,
        })
        .collect();
    // Per channel: messages of one side not yet matched by the other's.
    let mut wait_a: Vec<std::collections::VecDeque<Msg>> = vec![Default::default(); chans.len()];
    let mut wait_b = wait_a.clone();
    let mut first: Option<Difference> = None;
    let diff = |c: Channel, n: u64, p: Option<&Msg>, q: Option<&Msg>| Difference {
        channel: c.path().to_string(),
        message: n,
        tick_recorded: p.map(|m| m.1),
        tick_replayed: q.map(|m| m.1),
        what: match (p, q) {
            (Some(p), Some(q)) if p.1 != q.1 => {
                format!("published in tick {} then, in tick {} now", p.1, q.1)
            }
            (Some(p), Some(q)) => field_at(c, &p.2, &q.2),
            (Some(_), None) => "missing from the replay".to_string(),
            _ => "not in the record".to_string(),
        },
    };
    let (mut a, mut b) = (
        next_of(&mut ra, mask, until)?,
        next_of(&mut rb, mask, until)?,
    );
    loop {
        // Take the earlier of the two (the recorded one on a tie).
        let take_a = match (&a, &b) {
            (None, None) => break,
            (Some(x), Some(y)) => x.1 <= y.1,
            (Some(_), None) => true,
            (None, Some(_)) => false,
        };
        let m = if take_a {
            std::mem::replace(&mut a, next_of(&mut ra, mask, until)?)
        } else {
            std::mem::replace(&mut b, next_of(&mut rb, mask, until)?)
        }
        .expect("chosen side has a message");
        let i = slot(m.0);
        if take_a {
            results[i].recorded += 1;
        } else {
            results[i].replayed += 1;
        }
        if first.is_some() {
            continue; // diverged: count only
        }
        let (mine, other) = if take_a {
            (&mut wait_a[i], &mut wait_b[i])
        } else {
            (&mut wait_b[i], &mut wait_a[i])
        };
        match other.pop_front() {
            None => mine.push_back(m),
            Some(o) => {
                let (p, q) = if take_a { (&m, &o) } else { (&o, &m) };
                if p.1 == q.1 && p.2 == q.2 {
                    results[i].identical += 1;
                } else {
                    first = Some(diff(m.0, results[i].identical, Some(p), Some(q)));
                }
            }
        }
    }
    if first.is_none() {
        for (i, &c) in chans.iter().enumerate() {
            let n = results[i].identical;
            if let Some(p) = wait_a[i].front() {
                first = Some(diff(c, n, Some(p), None));
            } else if let Some(q) = wait_b[i].front() {
                first = Some(diff(c, n, None, Some(q)));
            }
            if first.is_some() {
                break;
            }
        }
    }
    Ok((results, first))
}

fn wall_s(summary: &Path) -> Option<f64> {
    let text = std::fs::read(summary).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&text).ok()?;
    v.get("wall_s")?.as_f64()
}

/// Run `pixelstage replay`: `run` runs the replay's launch (its text, for messages,
/// and the output folder); the report says whether it was bit-exact.
pub fn replay(
    args: &ReplayArgs,
    run: impl FnOnce(&Launch, &str, &Path) -> Result<()>,
) -> Result<ReplayReport> {
    let record = args.run_dir.join("record");
    let meta = Meta::read(&record).with_context(|| {
        format!(
            "{}: not a recorded run (record one with `pixelstage run --record`)",
            args.run_dir.display()
        )
    })?;
    let mut roles: Vec<Role> = args.role.clone();
    roles.sort_by_key(|r| Role::ALL.iter().position(|x| x == r));
    roles.dedup();
    let outputs = roles.iter().fold(0, |m, r| m | r.outputs());
    let feed = Role::ALL
        .iter()
        .filter(|r| !roles.contains(r))
        .fold(0, |m, r| m | r.outputs());
    if feed & Channel::Frames.bit() != 0 && roles.contains(&Role::Locator) && !meta.frames {
        bail!(
            "{}: recorded without frames, which the locator needs (record with --record-frames, or replay the camera too)",
            record.display()
        );
    }
    if outputs & Channel::Frames.bit() != 0 && !meta.frames {
        bail!(
            "{}: recorded without frames, the camera's output to compare (record with --record-frames)",
            record.display()
        );
    }
    let record_abs = std::fs::canonicalize(&record)
        .with_context(|| format!("cannot open {}", record.display()))?;
    let launch = replay_launch(&meta, &roles, &record_abs, feed)?;
    let names: Vec<String> = roles.iter().map(|r| r.as_str().to_string()).collect();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.run_dir.join(format!("replay-{}", names.join("-"))));
    // Read through the launch-file cap; only for locating errors in messages.
    let text = Launch::read_text(&args.run_dir.join("launch.toml")).unwrap_or_default();
    run(&launch, &text, &out)?;
    let (channels, first) = compare(&record, &out.join("record"), outputs)?;
    let report = ReplayReport {
        recorded_run: args.run_dir.display().to_string(),
        roles: names,
        bit_exact: first.is_none(),
        channels,
        first_difference: first,
        recorded_wall_s: wall_s(&args.run_dir.join("summary.json")),
        replay_wall_s: wall_s(&out.join("summary.json")),
    };
    std::fs::write(
        out.join("replay.json"),
        serde_json::to_string_pretty(&report)?,
    )
    .with_context(|| format!("cannot write {}", out.join("replay.json").display()))?;
    Ok(report)
}

/// Print a replay's result.
pub fn print(r: &ReplayReport, out: &Path) {
    println!(
        "pixelstage replay of {} ({}): {}",
        r.recorded_run,
        r.roles.join(", "),
        if r.bit_exact { "bit-exact" } else { "DIVERGED" }
    );
    for c in &r.channels {
        println!(
            "  {}: {} recorded, {} replayed, {} identical",
            c.channel, c.recorded, c.replayed, c.identical
        );
    }
    if let Some(d) = &r.first_difference {
        println!(
            "  first difference: {} message {} (tick {} recorded, {} replayed): {}",
            d.channel,
            d.message,
            d.tick_recorded.map_or("-".to_string(), |t| t.to_string()),
            d.tick_replayed.map_or("-".to_string(), |t| t.to_string()),
            d.what
        );
    }
    if let (Some(a), Some(b)) = (r.recorded_wall_s, r.replay_wall_s) {
        println!(
            "  wall time: recorded run {a:.2} s, replay {b:.2} s ({:.2}x)",
            a / b.max(1e-9)
        );
    }
    println!("  outputs in {}: replay.json, record/", out.display());
}
