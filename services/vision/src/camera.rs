//! The camera process (acquisition): takes one frame per frame period from its
//! [`FrameSource`] (the simulated camera, a PNG replay or a V4L2 camera) and
//! publishes it as a zero-copy frame.
//!
//! The frame's bytes are written once, straight into the loaned shared-memory
//! sample, and read in place by every subscriber.

use std::collections::VecDeque;

use anyhow::{anyhow, Result};

use pixelstage_interfaces::msg::{pixel_format, Display, FrameHeader, StageTruth};

use pixelstage_node::{Ctx, Inbox, Now, Outcome, Worker};

use crate::source::{self, Captured, Exposure, FrameSource};

struct CameraWorker<'a> {
    ctx: &'a Ctx,
    source: Box<dyn FrameSource>,
    truth: Inbox<StageTruth>,
    display: Inbox<Display>,
    /// Recent true poses, oldest first (for motion blur over the exposure).
    history: VecDeque<StageTruth>,
    last_display: Display,
    frames: pixelstage_node::FramePublisher,
    period: u64,
    exposure_ns: u64,
    seq: u64,
}

impl Worker for CameraWorker<'_> {
    fn first_due(&self) -> u64 {
        self.period
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        let hist = &mut self.history;
        self.truth.drain(now, |t| {
            if hist.len() == hist.capacity() {
                hist.pop_front();
            }
            hist.push_back(t);
        })?;
        if let Some(d) = self.display.latest(now)? {
            self.last_display = d;
        }
        let (w, h) = self.source.size();
        let mut sample = self
            .frames
            .port
            .loan_slice_uninit(w * h)
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let exposure = Exposure {
            history: &self.history,
            display: &self.last_display,
            now_ns: now.t_ns,
            seq: self.seq,
        };
        let Captured::Frame {
            t_end_ns,
            display_um,
        } = self.source.capture(&exposure, sample.payload_mut())?
        else {
            // Nothing to send (a simulated camera with no stage pose yet, just
            // started or restarted): try again next tick.
            return Ok(Outcome {
                next_due: now.tick + 1,
                published: 0,
            });
        };
        // The frame's time is the middle of its exposure.
        let stamp = self
            .ctx
            .stamp(now, t_end_ns.saturating_sub(self.exposure_ns / 2), self.seq);
        *sample.user_header_mut() = header(
            stamp,
            self.exposure_ns,
            (w, h),
            display_um,
            self.last_display.stamp.seq,
        );
        // SAFETY: the source wrote every byte of the payload (`Captured::Frame`).
        let sample = unsafe { sample.assume_init() };
        self.frames.send(sample)?;
        self.seq += 1;
        Ok(Outcome::due(now.tick + self.period))
    }
}

/// The header of a MONO8 frame of `size` (width, height) showing the target at
/// `display` (um on the LCD).
fn header(
    stamp: pixelstage_interfaces::msg::Stamp,
    exposure_ns: u64,
    size: (usize, usize),
    display: (f64, f64),
    display_seq: u64,
) -> FrameHeader {
    FrameHeader {
        stamp,
        exposure_ns,
        width: size.0 as u32,
        height: size.1 as u32,
        stride: size.0 as u32,
        format: pixel_format::MONO8,
        display_x_um: display.0,
        display_y_um: display.1,
        display_seq,
    }
}

/// Run the camera process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let l = &ctx.spec;
    let source = source::from_launch(l)?;
    let (w, h) = source.size();
    let frames = ctx.frame_publisher(w * h)?;
    tracing::info!(source = source.kind(), width = w, height = h, "camera");
    let mut w = CameraWorker {
        ctx,
        source,
        truth: Inbox::new(ctx, |m: &StageTruth| &m.stamp)?,
        display: Inbox::new(ctx, |m: &Display| &m.stamp)?,
        history: VecDeque::with_capacity(64),
        last_display: Display::default(),
        frames,
        period: l.frame_ticks(),
        exposure_ns: (l.camera.exposure_us * 1e3) as u64,
        seq: 0,
    };
    pixelstage_node::run(ctx, &mut w)
}
