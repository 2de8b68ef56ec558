//! `pixelstage echo CHANNEL` and `pixelstage hz CHANNEL`: a channel of a running
//! run, from outside it. `echo` prints each message as a JSON line (frames: their
//! header; `--save DIR` writes them as PNGs too); `hz` prints the rate and the
//! spread of the intervals between messages, once a second.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pixelstage_interfaces::ipc;
use pixelstage_interfaces::msg::{
    pixel_format, Display, FrameHeader, Measurement, PlantModel, Setpoint, StageTruth, Telemetry,
};
use pixelstage_interfaces::names::Channel;

/// Most frames `echo --save` writes (`--count` bounds it further).
pub const MAX_SAVED_FRAMES: u64 = 10_000;

/// Arguments of `echo` and `hz`.
#[derive(Debug, clap::Args)]
pub struct ChannelArgs {
    /// The channel: display, frames, measurement, setpoint, telemetry, stage-truth,
    /// plant-model (or its full path, `vision/frames`).
    #[arg(value_parser = parse_channel)]
    pub channel: Channel,
    /// The run; default: the only one going.
    #[arg(long)]
    pub run_id: Option<String>,
    /// echo: stop after this many messages; default: until the run ends or Ctrl-C.
    #[arg(long)]
    pub count: Option<u64>,
    /// hz: stop after this many seconds (1 to 86400); default: until the run ends
    /// or Ctrl-C.
    #[arg(long)]
    pub seconds: Option<u64>,
    /// echo of frames: also write each frame as DIR/frame-SEQ.png (at most
    /// 10000; --count bounds it); default: none written.
    #[arg(long)]
    pub save: Option<PathBuf>,
}

/// A channel by its name (`frames`) or path (`vision/frames`).
pub fn parse_channel(s: &str) -> Result<Channel, String> {
    Channel::ALL
        .into_iter()
        .find(|c| c.path() == s || c.path().rsplit('/').next() == Some(s))
        .ok_or_else(|| {
            let names: Vec<&str> = Channel::ALL
                .iter()
                .map(|c| c.path().rsplit('/').next().unwrap_or(""))
                .collect();
            format!("unknown channel {s:?}: one of {}", names.join(", "))
        })
}

/// The run to attach to: `id`, which must be going, or the only one going.
fn the_run(id: Option<&str>) -> Result<String> {
    let runs = crate::status::runs();
    match id {
        Some(id) if runs.iter().any(|r| r == id) => Ok(id.to_string()),
        Some(id) => bail!("no pixelstage run {id:?} is going on this machine"),
        None => match runs.as_slice() {
            [one] => Ok(one.clone()),
            [] => bail!("no pixelstage run is going on this machine"),
            many => bail!(
                "{} runs are going ({}): choose one with --run-id",
                many.len(),
                many.join(", ")
            ),
        },
    }
}

/// What to do with each message: its JSON, and for frames its pixels.
trait Sink {
    fn message(
        &mut self,
        json: serde_json::Value,
        pixels: Option<(&FrameHeader, &[u8])>,
    ) -> Result<bool>;
}

/// Receive the messages of `args.channel` in `run` until `sink` says stop, the run
/// ends, or (hz) the time is up.
fn each(run: &str, channel: Channel, sink: &mut dyn Sink) -> Result<()> {
    ipc::quiet_logs();
    let node = ipc::node(run, &format!("echo-{}", std::process::id()))?;
    let mut alive_check = Instant::now();
    macro_rules! typed {
        ($t:ty) => {{
            let sub = ipc::attach::<$t>(&node, run)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow!("subscribe to {}: {e:?}", channel.path()))?;
            loop {
                while let Some(m) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                    if !sink.message(serde_json::to_value(*m)?, None)? {
                        return Ok(());
                    }
                }
                if !wait(run, &mut alive_check, sink)? {
                    return Ok(());
                }
            }
        }};
    }
    match channel {
        Channel::Display => typed!(Display),
        Channel::Setpoint => typed!(Setpoint),
        Channel::Measurement => typed!(Measurement),
        Channel::Telemetry => typed!(Telemetry),
        Channel::StageTruth => typed!(StageTruth),
        Channel::PlantModel => typed!(PlantModel),
        Channel::Frames => {
            let sub = ipc::frames(&node, run)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow!("subscribe to the frames: {e:?}"))?;
            loop {
                while let Some(s) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                    let h = *s.user_header();
                    if !sink.message(serde_json::to_value(h)?, Some((&h, s.payload())))? {
                        return Ok(());
                    }
                }
                if !wait(run, &mut alive_check, sink)? {
                    return Ok(());
                }
            }
        }
    }
}

/// Between polls: a millisecond's sleep; once a second, whether the run still goes
/// and whether the sink wants more (an empty message, `Null`).
fn wait(run: &str, at: &mut Instant, sink: &mut dyn Sink) -> Result<bool> {
    std::thread::sleep(Duration::from_millis(1));
    if at.elapsed() < Duration::from_secs(1) {
        return Ok(true);
    }
    *at = Instant::now();
    if !sink.message(serde_json::Value::Null, None)? {
        return Ok(false);
    }
    Ok(crate::status::going(run))
}

/// The pixels of a MONO8 frame as an image (its rows without their stride's padding).
pub fn frame_image(h: &FrameHeader, px: &[u8]) -> Result<image::GrayImage> {
    let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
    if h.format != pixel_format::MONO8
        || w == 0
        || ht == 0
        || w > MAX_FRAME_SIDE
        || ht > MAX_FRAME_SIDE
        || stride < w
        || px.len() < stride * (ht - 1) + w
    {
        bail!(
            "frame {}: {w} x {ht} (format {}) with stride {stride} in {} bytes",
            h.stamp.seq,
            h.format,
            px.len()
        );
    }
    let mut img = Vec::with_capacity(w * ht);
    for r in 0..ht {
        img.extend_from_slice(&px[r * stride..r * stride + w]);
    }
    image::GrayImage::from_raw(w as u32, ht as u32, img).context("frame of the wrong size")
}

/// The widest and tallest frame taken as an image, px.
pub const MAX_FRAME_SIDE: usize = 16_384;

struct Echo {
    left: Option<u64>,
    save: Option<PathBuf>,
}

impl Sink for Echo {
    fn message(
        &mut self,
        json: serde_json::Value,
        pixels: Option<(&FrameHeader, &[u8])>,
    ) -> Result<bool> {
        if json.is_null() {
            return Ok(true);
        }
        println!("{json}");
        if let (Some(dir), Some((h, px))) = (&self.save, pixels) {
            let file = dir.join(format!("frame-{:06}.png", h.stamp.seq));
            frame_image(h, px)?
                .save(&file)
                .with_context(|| format!("cannot write {}", file.display()))?;
        }
        if let Some(n) = self.left.as_mut() {
            *n -= 1;
            return Ok(*n > 0);
        }
        Ok(true)
    }
}

/// `pixelstage echo CHANNEL`.
pub fn echo(args: &ChannelArgs) -> Result<()> {
    let run = the_run(args.run_id.as_deref())?;
    let mut left = args.count;
    if let Some(dir) = &args.save {
        if args.channel != Channel::Frames {
            bail!(
                "--save writes frames: the channel is {}",
                args.channel.path()
            );
        }
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        left = Some(left.unwrap_or(MAX_SAVED_FRAMES).min(MAX_SAVED_FRAMES));
    }
    if left == Some(0) {
        return Ok(());
    }
    each(
        &run,
        args.channel,
        &mut Echo {
            left,
            save: args.save.clone(),
        },
    )
}

/// Interval statistics of one second of messages.
#[derive(Debug, Default)]
struct Rate {
    last: Option<Instant>,
    intervals_ms: Vec<f64>,
    since: Option<Instant>,
    end: Option<Instant>,
}

impl Rate {
    /// One line: messages, rate, and the intervals' mean, standard deviation,
    /// min and max, ms.
    fn line(&mut self) -> String {
        let v = std::mem::take(&mut self.intervals_ms);
        let secs = self
            .since
            .map_or(1.0, |s| s.elapsed().as_secs_f64())
            .max(1e-3);
        self.since = Some(Instant::now());
        if v.is_empty() {
            return "no messages".to_string();
        }
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
        format!(
            "{:.1} msg/s over {secs:.1} s; interval mean {mean:.3} ms, std {sd:.3}, min {lo:.3}, max {hi:.3}",
            v.len() as f64 / secs
        )
    }
}

impl Sink for Rate {
    fn message(
        &mut self,
        json: serde_json::Value,
        _: Option<(&FrameHeader, &[u8])>,
    ) -> Result<bool> {
        let now = Instant::now();
        if json.is_null() {
            println!("{}", self.line());
            return Ok(self.end.is_none_or(|e| now < e));
        }
        if let Some(t) = self.last.replace(now) {
            self.intervals_ms.push((now - t).as_secs_f64() * 1e3);
        }
        Ok(true)
    }
}

/// `pixelstage hz CHANNEL`: with `--count S`, for S seconds.
pub fn hz(args: &ChannelArgs) -> Result<()> {
    let run = the_run(args.run_id.as_deref())?;
    if args.save.is_some() {
        bail!("--save is for echo");
    }
    if let Some(s) = args.seconds {
        if !(1..=86_400).contains(&s) {
            bail!("--seconds {s}: must be 1 to 86400");
        }
    }
    let end = args
        .seconds
        .map(|s| Instant::now() + Duration::from_secs(s));
    let mut r = Rate {
        since: Some(Instant::now()),
        end,
        ..Rate::default()
    };
    each(&run, args.channel, &mut r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_are_named_by_their_last_part_or_their_path() {
        assert_eq!(parse_channel("frames"), Ok(Channel::Frames));
        assert_eq!(parse_channel("vision/frames"), Ok(Channel::Frames));
        assert_eq!(parse_channel("stage-truth"), Ok(Channel::StageTruth));
        let e = parse_channel("frame").unwrap_err();
        assert!(e.contains("one of display, frames, measurement"), "{e}");
    }
}
