//! The camera process (acquisition): renders what the simulated camera sees of the
//! displayed target at the true stage pose and publishes it as a zero-copy frame.
//!
//! The frame's bytes are written once, straight into the loaned shared-memory
//! sample, and read in place by every subscriber.

use anyhow::{anyhow, Result};
use iceoryx2::port::publisher::Publisher;
use pixelstage_interfaces::ipc::{self, Svc};
use pixelstage_interfaces::msg::{pixel_format, Display, FrameHeader, StageTruth};
use pixelstage_interfaces::names::Channel;
use pixelstage_node::{Ctx, Inbox, Now, Outcome, Worker};

use crate::display::Emission;
use crate::render::{Camera, Pose, Renderer};
use crate::scene::Scene;

struct CameraWorker<'a> {
    ctx: &'a Ctx,
    renderer: Renderer,
    scene: Scene,
    /// The emission of the display state last rendered, with the target position it
    /// shows (rebuilt when that changes).
    emission: Option<((f64, f64), Emission)>,
    truth: Inbox<StageTruth>,
    display: Inbox<Display>,
    last_truth: StageTruth,
    last_display: Display,
    frames: Publisher<Svc, [u8], FrameHeader>,
    period: u64,
    seq: u64,
}

impl Worker for CameraWorker<'_> {
    fn first_due(&self) -> u64 {
        self.period
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        if let Some(t) = self.truth.latest(now)? {
            self.last_truth = t;
        }
        if let Some(d) = self.display.latest(now)? {
            self.last_display = d;
        }
        let (t, d) = (self.last_truth, self.last_display);
        let pose = Pose {
            x_um: t.x_um,
            y_um: t.y_um,
            theta_rad: t.theta_rad,
        };
        // What the LCD shows: rebuilt only when the display state changes.
        let key = (d.target_x_um, d.target_y_um);
        if self.emission.as_ref().is_none_or(|(k, _)| *k != key) {
            self.emission = Some((key, self.scene.emission(key.0, key.1)));
        }
        let em = &self.emission.as_ref().expect("set above").1;
        self.renderer.ideal(em, &[pose]);
        let cam = &self.renderer.cam;
        let (w, h) = (cam.width, cam.height);
        let mut sample = self
            .frames
            .loan_slice_uninit(w * h)
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let seed = self.ctx.spec.run.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ self.seq;
        self.renderer.expose(seed, sample.payload_mut(), w);
        // The exposure is centred on the pose's time of validity.
        let stamp = self.ctx.stamp(now, t.stamp.t_ns.max(now.t_ns), self.seq);
        *sample.user_header_mut() = FrameHeader {
            stamp,
            exposure_ns: (self.ctx.spec.camera.exposure_us * 1e3) as u64,
            width: w as u32,
            height: h as u32,
            stride: w as u32,
            format: pixel_format::MONO8,
            display_x_um: d.target_x_um,
            display_y_um: d.target_y_um,
            display_seq: d.stamp.seq,
        };
        // SAFETY: render wrote every byte of the payload.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send frame: {e:?}"))?;
        self.seq += 1;
        Ok(Outcome {
            next_due: now.tick + self.period,
            published: Channel::Frames.bit(),
        })
    }
}

/// Run the camera process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let l = &ctx.spec;
    let renderer = Renderer::new(Camera::from_launch(l));
    let frames = ipc::frames(&ctx.node, &ctx.run_id)?
        .publisher_builder()
        .initial_max_slice_len(renderer.cam.width * renderer.cam.height)
        .create()
        .map_err(|e| anyhow!("create frame publisher: {e:?}"))?;
    let mut w = CameraWorker {
        ctx,
        renderer,
        scene: Scene::from_launch(l),
        emission: None,
        truth: Inbox::new(ctx, Channel::StageTruth, |m: &StageTruth| &m.stamp)?,
        display: Inbox::new(ctx, Channel::Display, |m: &Display| &m.stamp)?,
        last_truth: StageTruth::default(),
        last_display: Display::default(),
        frames,
        period: l.frame_ticks(),
        seq: 0,
    };
    pixelstage_node::run(ctx, &mut w)
}
