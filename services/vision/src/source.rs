//! Where the camera process's frames come from: the [`FrameSource`] boundary.
//!
//! The camera process (`crate::camera`) owns the frame channel; every frame period
//! it hands a source the inputs a simulation needs (the stage's recent true poses
//! and the display state) and a loaned shared-memory buffer, and the source fills
//! the buffer with one MONO8 frame. Three sources:
//!
//! - [`SimSource`]: the simulated camera, rendering the displayed target at the true
//!   stage pose with motion blur over the exposure and the sensor's noise;
//! - [`ReplaySource`]: recorded PNGs (`camera.replay`), sent in name order;
//! - `V4l2Source` (cargo feature `v4l2`, module `v4l2`): a Video4Linux2 camera
//!   (`camera.device`), through the `v4l` crate.
//!
//! A real source ignores the simulation's inputs; the frame's stamp is then the
//! middle of an exposure that ends when the frame is handed over.

use std::collections::VecDeque;
use std::mem::MaybeUninit;

use anyhow::Result;
use pixelstage_interfaces::launch::Launch;
use pixelstage_interfaces::msg::{Display, StageTruth};

use crate::lcd::{Lcd, SimLcd};
use crate::render::{Camera, Pose, Renderer};

#[cfg(feature = "v4l2")]
pub mod v4l2;

pub mod convert;

/// What a source is given for one frame.
pub struct Exposure<'a> {
    /// The stage's recent true poses, oldest first (simulation only).
    pub history: &'a VecDeque<StageTruth>,
    /// The display state last received.
    pub display: &'a Display,
    /// The tick's time, ns.
    pub now_ns: u64,
    /// The frame's number in this run (seeds the simulated noise).
    pub seq: u64,
}

/// What a source did with the buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Captured {
    /// A frame was written to every byte of the buffer.
    Frame {
        /// The end of its exposure, ns on the run's time base.
        t_end_ns: u64,
        /// The target position on the LCD that the frame shows, um (the display
        /// state it was rendered from; the LCD's centre for a replay).
        display_um: (f64, f64),
    },
    /// Nothing to send this time (the simulation has no stage pose yet).
    Nothing,
}

/// A camera: fills a width x height MONO8 buffer per frame.
pub trait FrameSource {
    /// A name for logs and errors (`"simulated"`, `"replay"`, `"v4l2"`).
    fn kind(&self) -> &'static str;

    /// Frame width and height, px.
    fn size(&self) -> (usize, usize);

    /// Write one frame into `out` (`width * height` bytes, row-major, no padding).
    /// Every byte is written when [`Captured::Frame`] is returned.
    fn capture(&mut self, x: &Exposure<'_>, out: &mut [MaybeUninit<u8>]) -> Result<Captured>;
}

/// The source a launch file asks for: `camera.device` (a V4L2 camera),
/// `camera.replay` (recorded PNGs) or the simulated camera. Errors name the field.
pub fn from_launch(l: &Launch) -> Result<Box<dyn FrameSource>> {
    let c = &l.camera;
    match (&c.device, &c.replay) {
        (Some(_), Some(_)) => anyhow::bail!(
            "camera.device and camera.replay are both set: a camera takes its frames from one source"
        ),
        (Some(dev), None) => open_device(dev, l),
        (None, Some(dir)) => Ok(Box::new(ReplaySource::open(
            dir,
            c.width as usize,
            c.height as usize,
        )?)),
        (None, None) => Ok(Box::new(SimSource::from_launch(l))),
    }
}

#[cfg(feature = "v4l2")]
fn open_device(dev: &std::path::Path, l: &Launch) -> Result<Box<dyn FrameSource>> {
    Ok(Box::new(v4l2::V4l2Source::open(dev, l)?))
}

#[cfg(not(feature = "v4l2"))]
fn open_device(dev: &std::path::Path, _l: &Launch) -> Result<Box<dyn FrameSource>> {
    anyhow::bail!(
        "camera.device = {}: this pixelstage was built without Video4Linux2 support (build it with `--features v4l2`, docs/deploy.md)",
        dev.display()
    )
}

/// The simulated camera: what it sees of the displayed target at the true stage
/// pose, with motion blur and sensor noise.
pub struct SimSource {
    renderer: Renderer,
    /// What the simulated LCD shows.
    lcd: SimLcd,
    /// Scratch: the poses over the exposure.
    poses: Vec<Pose>,
    exposure_ns: u64,
    seed: u64,
}

impl SimSource {
    /// From the launch file's `[camera]`, `[display]` and run seed.
    pub fn from_launch(l: &Launch) -> Self {
        Self {
            renderer: Renderer::new(Camera::from_launch(l)),
            lcd: SimLcd::from_launch(l),
            poses: Vec::with_capacity(16),
            exposure_ns: (l.camera.exposure_us * 1e3) as u64,
            seed: l.run.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        }
    }
}

impl FrameSource for SimSource {
    fn kind(&self) -> &'static str {
        "simulated"
    }

    fn size(&self) -> (usize, usize) {
        (self.renderer.cam.width, self.renderer.cam.height)
    }

    fn capture(&mut self, x: &Exposure<'_>, out: &mut [MaybeUninit<u8>]) -> Result<Captured> {
        let Some(newest) = x.history.back() else {
            // No stage pose yet (a camera just started or restarted): nothing to
            // render the target at.
            return Ok(Captured::Nothing);
        };
        // The exposure ends at the newest pose; motion blur is the mean of the
        // images at poses spread evenly over it, one per 0.1 px of motion (at least
        // the two ends; a stage at rest gives one pose).
        let t_end = newest.stamp.t_ns;
        let t_start = t_end.saturating_sub(self.exposure_ns) as f64;
        let (p0, p1) = (
            pose_at(x.history, t_start),
            pose_at(x.history, t_end as f64),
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
                .push(pose_at(x.history, t_start + f * self.exposure_ns as f64));
        }
        let key = (x.display.target_x_um, x.display.target_y_um);
        self.lcd.show(key.0, key.1)?;
        let em = self.lcd.emission().expect("shown above");
        self.renderer.ideal(em, &self.poses);
        let w = self.renderer.cam.width;
        self.renderer.expose(self.seed ^ x.seq, out, w);
        Ok(Captured::Frame {
            t_end_ns: t_end,
            display_um: key,
        })
    }
}

/// The pose at time `t` (ns), linear between the recorded ones (the first or last
/// outside them; the origin before any).
fn pose_at(h: &VecDeque<StageTruth>, t: f64) -> Pose {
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
    for (a, b) in h.iter().zip(h.iter().skip(1)) {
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

/// Recorded frames (`camera.replay`): every PNG of a folder, in name order, over
/// and over, each a frame of the target at the LCD's centre exposed now.
pub struct ReplaySource {
    frames: Vec<Vec<u8>>,
    next: usize,
    size: (usize, usize),
}

impl ReplaySource {
    /// Read the folder's frames (each `width` x `height`; errors name the file).
    pub fn open(dir: &std::path::Path, width: usize, height: usize) -> Result<Self> {
        Ok(Self {
            frames: crate::png::read_recording(dir, width, height)?,
            next: 0,
            size: (width, height),
        })
    }
}

impl FrameSource for ReplaySource {
    fn kind(&self) -> &'static str {
        "replay"
    }

    fn size(&self) -> (usize, usize) {
        self.size
    }

    fn capture(&mut self, x: &Exposure<'_>, out: &mut [MaybeUninit<u8>]) -> Result<Captured> {
        let frame = &self.frames[self.next % self.frames.len()];
        self.next += 1;
        convert::copy_into(frame, out);
        Ok(Captured::Frame {
            t_end_ns: x.now_ns,
            display_um: (0.0, 0.0),
        })
    }
}
