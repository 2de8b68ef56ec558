//! `pixelstage run --record`: the orchestrator's own subscriber of every data
//! channel, writing each message into the run's record
//! ([`pixelstage_interfaces::recording`]) as it was in shared memory.
//!
//! In lockstep the tap is drained after every tick's acknowledgements, so a tick's
//! entries are exactly what was published during it, with the channels the
//! processes reported publishing on (what wakes their subscribers). In realtime it
//! is drained every few milliseconds, each message filed under the tick of its
//! publication time; messages the tap could not keep up with show as gaps in
//! their publishers' sequence numbers ([`Tap::lost`]).

use anyhow::{anyhow, Result};
use iceoryx2::port::subscriber::Subscriber;
use pixelstage_interfaces::contract::Data;
use pixelstage_interfaces::ipc::{self, Sub, Svc};
use pixelstage_interfaces::msg::{
    Display, FrameHeader, Measurement, PlantModel, Setpoint, StageTruth, Stamp, Telemetry,
};
use pixelstage_interfaces::names::Channel;
use pixelstage_interfaces::recording::{Kind, Meta, Writer};

/// Subscribers of every data channel and the record they fill.
pub struct Tap {
    display: Sub<Display>,
    setpoint: Sub<Setpoint>,
    measurement: Sub<Measurement>,
    telemetry: Sub<Telemetry>,
    truth: Sub<StageTruth>,
    model: Sub<PlantModel>,
    frames: Option<Subscriber<Svc, [u8], FrameHeader>>,
    writer: Writer,
    tick_ns: u64,
    /// Newest sequence number per (channel, generation), for [`Tap::lost`].
    last_seq: Vec<(u8, u32, u64)>,
    /// Messages missing from the record: gaps in the sequence numbers of the
    /// channels whose publishers number every message (display, setpoint,
    /// measurement, frames; motion numbers its messages by tick, which skips in a
    /// realtime run's missed ticks, and plant models are numbered by version).
    pub lost: u64,
    ticks_since_flush: u32,
}

fn sub<T: Data>(node: &iceoryx2::node::Node<Svc>, run_id: &str) -> Result<Sub<T>> {
    ipc::subscriber::<T>(node, run_id)
        .map_err(|e| anyhow!("create record subscriber on {:?}: {e}", T::CHANNEL))
}

impl Tap {
    /// Subscribe to every channel (before any process starts, so nothing published
    /// is missed) and create `dir` with the record's description.
    pub fn new(
        node: &iceoryx2::node::Node<Svc>,
        run_id: &str,
        dir: &std::path::Path,
        meta: &Meta,
    ) -> Result<Tap> {
        let frames = if meta.frames {
            Some(
                ipc::frames(node, run_id)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow!("create record subscriber on frames: {e:?}"))?,
            )
        } else {
            None
        };
        Ok(Tap {
            display: sub(node, run_id)?,
            setpoint: sub(node, run_id)?,
            measurement: sub(node, run_id)?,
            telemetry: sub(node, run_id)?,
            truth: sub(node, run_id)?,
            model: sub(node, run_id)?,
            frames,
            writer: Writer::create(dir, meta)?,
            tick_ns: meta.tick_ns.max(1),
            last_seq: Vec::new(),
            lost: 0,
            ticks_since_flush: 0,
        })
    }

    /// Entries and bytes written so far.
    pub fn written(&self) -> (u64, u64) {
        (self.writer.entries, self.writer.bytes)
    }

    /// Write everything published since the last drain. `tick`: the lockstep tick
    /// just finished, with the channels its processes reported (`published`); `None`
    /// in realtime, where each message goes under the tick of its publication.
    pub fn drain(&mut self, tick: Option<u64>, published: u64) -> Result<()> {
        let tick_ns = self.tick_ns;
        let at = |s: &Stamp| tick.unwrap_or(s.pub_ns / tick_ns);
        macro_rules! take {
            ($sub:expr, $chan:expr, $numbered:expr) => {
                while let Some(s) = $sub
                    .receive()
                    .map_err(|e| anyhow!("record: receive: {e:?}"))?
                {
                    let m = *s;
                    drop(s);
                    if $numbered {
                        note_seq(&mut self.last_seq, &mut self.lost, $chan, &m.stamp);
                    }
                    self.writer.write(
                        at(&m.stamp),
                        Kind::Message($chan),
                        &[bytemuck::bytes_of(&m)],
                    )?;
                }
            };
        }
        take!(self.display, Channel::Display, true);
        take!(self.setpoint, Channel::Setpoint, true);
        take!(self.measurement, Channel::Measurement, true);
        take!(self.telemetry, Channel::Telemetry, false);
        take!(self.truth, Channel::StageTruth, false);
        take!(self.model, Channel::PlantModel, false);
        if let Some(f) = &self.frames {
            let (writer, last, lost) = (&mut self.writer, &mut self.last_seq, &mut self.lost);
            while let Some(s) = f
                .receive()
                .map_err(|e| anyhow!("record: receive frame: {e:?}"))?
            {
                let h = *s.user_header();
                writer.write(
                    at(&h.stamp),
                    Kind::Message(Channel::Frames),
                    &[bytemuck::bytes_of(&h), s.payload()],
                )?;
                drop(s);
                note_seq(last, lost, Channel::Frames, &h.stamp);
            }
        }
        if let (Some(k), true) = (tick, published != 0) {
            self.writer
                .write(k, Kind::Published, &[&published.to_le_bytes()])?;
        }
        self.ticks_since_flush += 1;
        if self.ticks_since_flush >= 100 {
            self.flush()?;
        }
        Ok(())
    }

    /// Push the buffered entries to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.ticks_since_flush = 0;
        Ok(self.writer.flush()?)
    }
}

/// Count the gap before `st` in its publisher's numbering (`last`: the newest
/// number per channel and generation).
fn note_seq(last: &mut Vec<(u8, u32, u64)>, lost: &mut u64, c: Channel, st: &Stamp) {
    let ci = c as u8;
    match last.iter_mut().find(|e| (e.0, e.1) == (ci, st.generation)) {
        Some(e) => {
            *lost += st.seq.saturating_sub(e.2 + 1);
            e.2 = e.2.max(st.seq);
        }
        None => {
            if last.len() >= 64 {
                last.remove(0);
            }
            last.push((ci, st.generation, st.seq));
        }
    }
}
