//! An extra subscriber of the frame channel: reads each frame where it lies in
//! shared memory (its header and a byte of every page) and records the frame's
//! publish-to-receive latency. For measuring the channel with more subscribers.

use anyhow::{anyhow, Result};
use iceoryx2::port::subscriber::Subscriber;
use pixelstage_interfaces::ipc::{self, Svc};
use pixelstage_interfaces::msg::FrameHeader;
use pixelstage_interfaces::names::Channel;
use pixelstage_node::{Ctx, Now, Outcome, Worker};

struct Sink {
    frames: Subscriber<Svc, [u8], FrameHeader>,
    checksum: u64,
}

impl Worker for Sink {
    fn wake_on(&self) -> u64 {
        Channel::Frames.bit()
    }

    fn first_due(&self) -> u64 {
        u64::MAX
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        while let Some(s) = self
            .frames
            .receive()
            .map_err(|e| anyhow!("receive frame: {e:?}"))?
        {
            if !now.lockstep {
                let lat = now.pub_ns().saturating_sub(s.user_header().stamp.pub_ns);
                pixelstage_node::latency::record_channel(Channel::Frames, lat);
            }
            let p = s.payload();
            self.checksum = p
                .iter()
                .step_by(4096)
                .fold(self.checksum, |a, &b| a.wrapping_add(b as u64));
        }
        std::hint::black_box(self.checksum);
        Ok(Outcome {
            next_due: u64::MAX,
            published: 0,
        })
    }
}

/// Run a frame sink until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let frames = ipc::frames(&ctx.node, &ctx.run_id)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("create frame subscriber: {e:?}"))?;
    let mut w = Sink {
        frames,
        checksum: 0,
    };
    pixelstage_node::run(ctx, &mut w)
}
