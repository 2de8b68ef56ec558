//! The camera process (acquisition): renders what the simulated camera sees of the
//! displayed target at the true stage pose and publishes it as a zero-copy frame.
//!
//! The frame's bytes are written once, straight into the loaned shared-memory
//! sample, and read in place by every subscriber.

use anyhow::{anyhow, Result};

use pixelstage_interfaces::msg::{pixel_format, Display, FrameHeader, StageTruth};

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
    /// Recent true poses, oldest first (for motion blur over the exposure).
    history: std::collections::VecDeque<StageTruth>,
    last_display: Display,
    frames: pixelstage_node::FramePublisher,
    /// Scratch: the poses over the exposure.
    poses: Vec<Pose>,
    period: u64,
    seq: u64,
    /// `camera.replay`: the recorded frames and the next one to send.
    replay: Option<(Vec<Vec<u8>>, usize)>,
}

impl Worker for CameraWorker<'_> {
    fn first_due(&self) -> u64 {
        self.period
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        if self.replay.is_some() {
            return self.replay_frame(now);
        }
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
        if self.history.is_empty() {
            // No stage pose yet (a camera just started or restarted): nothing to
            // render the target at; try again next tick.
            return Ok(Outcome {
                next_due: now.tick + 1,
                published: 0,
            });
        }
        let d = self.last_display;
        // The exposure ends at the newest pose; motion blur is the mean of the
        // images at poses spread evenly over it, one per 0.1 px of motion (at least
        // the two ends; a stage at rest gives one pose).
        let t_end = self.history.back().map_or(now.t_ns, |t| t.stamp.t_ns);
        let exposure_ns = (self.ctx.spec.camera.exposure_us * 1e3) as u64;
        let t_start = t_end.saturating_sub(exposure_ns) as f64;
        let (p0, p1) = (
            pose_at(&self.history, t_start),
            pose_at(&self.history, t_end as f64),
        );
        let motion_px = (p1.x_um - p0.x_um).hypot(p1.y_um - p0.y_um) / self.renderer.cam.um_per_px;
        let n = if p0 == p1 {
            1
        } else {
            (2 + (motion_px / 0.1) as usize).min(16)
        };
        self.poses.clear();
        for i in 0..n {
            let f = if n == 1 {
                1.0
            } else {
                i as f64 / (n - 1) as f64
            };
            self.poses
                .push(pose_at(&self.history, t_start + f * exposure_ns as f64));
        }
        // What the LCD shows: rebuilt only when the display state changes.
        let key = (d.target_x_um, d.target_y_um);
        if self.emission.as_ref().is_none_or(|(k, _)| *k != key) {
            self.emission = Some((key, self.scene.emission(key.0, key.1)));
        }
        let em = &self.emission.as_ref().expect("set above").1;
        self.renderer.ideal(em, &self.poses);
        let cam = &self.renderer.cam;
        let (w, h) = (cam.width, cam.height);
        let mut sample = self
            .frames
            .port
            .loan_slice_uninit(w * h)
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let seed = self.ctx.spec.run.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ self.seq;
        self.renderer.expose(seed, sample.payload_mut(), w);
        // The frame's time is the middle of its exposure.
        let stamp = self
            .ctx
            .stamp(now, t_end.saturating_sub(exposure_ns / 2), self.seq);
        *sample.user_header_mut() = header(
            stamp,
            exposure_ns,
            (w, h),
            (d.target_x_um, d.target_y_um),
            d.stamp.seq,
        );
        // SAFETY: render wrote every byte of the payload.
        let sample = unsafe { sample.assume_init() };
        self.frames.send(sample)?;
        Ok(self.sent(now))
    }
}

impl CameraWorker<'_> {
    /// Send the next recorded frame (its bytes copied once, into the loaned sample):
    /// a frame of the target at the LCD's centre, exposed now.
    fn replay_frame(&mut self, now: &Now) -> Result<Outcome> {
        if let Some(d) = self.display.latest(now)? {
            self.last_display = d;
        }
        self.truth.drain(now, |_| {})?;
        let Some((rec, next)) = self.replay.as_mut() else {
            return Ok(Outcome::default());
        };
        let frame = &rec[*next % rec.len()];
        *next += 1;
        let cam = &self.renderer.cam;
        let (w, h) = (cam.width, cam.height);
        let sample = self
            .frames
            .port
            .loan_slice_uninit(w * h)
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let mut sample = sample.write_from_slice(frame);
        let exposure_ns = (self.ctx.spec.camera.exposure_us * 1e3) as u64;
        let stamp = self
            .ctx
            .stamp(now, now.t_ns.saturating_sub(exposure_ns / 2), self.seq);
        *sample.user_header_mut() = header(
            stamp,
            exposure_ns,
            (w, h),
            (0.0, 0.0),
            self.last_display.stamp.seq,
        );
        self.frames.send(sample)?;
        Ok(self.sent(now))
    }

    /// After a frame was sent: count it, and come back a frame period later.
    fn sent(&mut self, now: &Now) -> Outcome {
        self.seq += 1;
        Outcome::due(now.tick + self.period)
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

/// The pose at time `t` (ns), linear between the recorded ones (the first or last
/// outside them; the origin before any).
fn pose_at(h: &std::collections::VecDeque<StageTruth>, t: f64) -> Pose {
    let p = |s: &StageTruth| Pose {
        x_um: s.x_um,
        y_um: s.y_um,
        theta_rad: s.theta_rad,
    };
    let Some(first) = h.front() else {
        return Pose::default();
    };
    if t <= first.stamp.t_ns as f64 {
        return p(first);
    }
    for w in h.iter().zip(h.iter().skip(1)) {
        let (a, b) = w;
        let (ta, tb) = (a.stamp.t_ns as f64, b.stamp.t_ns as f64);
        if t <= tb && tb > ta {
            let f = (t - ta) / (tb - ta);
            return Pose {
                x_um: a.x_um + f * (b.x_um - a.x_um),
                y_um: a.y_um + f * (b.y_um - a.y_um),
                theta_rad: a.theta_rad + f * (b.theta_rad - a.theta_rad),
            };
        }
    }
    p(h.back().expect("not empty"))
}

/// Run the camera process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let l = &ctx.spec;
    let renderer = Renderer::new(Camera::from_launch(l));
    let frames = ctx.frame_publisher(renderer.cam.width * renderer.cam.height)?;
    let mut w = CameraWorker {
        ctx,
        renderer,
        scene: Scene::from_launch(l),
        emission: None,
        truth: Inbox::new(ctx, |m: &StageTruth| &m.stamp)?,
        display: Inbox::new(ctx, |m: &Display| &m.stamp)?,
        history: std::collections::VecDeque::with_capacity(64),
        poses: Vec::with_capacity(16),
        last_display: Display::default(),
        frames,
        period: l.frame_ticks(),
        seq: 0,
        replay: match &l.camera.replay {
            Some(dir) => Some((
                crate::png::read_recording(dir, l.camera.width as usize, l.camera.height as usize)?,
                0,
            )),
            None => None,
        },
    };
    pixelstage_node::run(ctx, &mut w)
}
