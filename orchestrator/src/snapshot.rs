//! A few camera frames of a run kept for its report (frames/ in the run folder):
//! the first frame at or after 10, 35, 60 and 85 % of the run, each with the
//! measurement the locator made of it, so that the report can draw the located
//! target on the frame. Taken by the orchestrator from the frame channel like any
//! extra subscriber (the run's processes see nothing of it).

use std::path::Path;

use anyhow::{anyhow, Context as _, Result};
use iceoryx2::port::subscriber::Subscriber;
use pixelstage_interfaces::ipc::{self, Sub, Svc};
use pixelstage_interfaces::msg::{FrameHeader, Measurement};

/// When, as fractions of the run, a frame is kept.
pub const AT: [f64; 4] = [0.10, 0.35, 0.60, 0.85];

/// Where the kept frames go, below the run folder.
pub const DIR: &str = "frames";

/// One kept frame.
struct Shot {
    header: FrameHeader,
    image: image::GrayImage,
    measurement: Option<Measurement>,
}

/// The frame and measurement subscribers and the frames kept so far.
pub struct Snapshots {
    frames: Subscriber<Svc, [u8], FrameHeader>,
    measurements: Sub<Measurement>,
    at_ns: Vec<u64>,
    shots: Vec<Shot>,
}

impl Snapshots {
    /// Subscribe (before the processes start) for a run of `duration_s`.
    pub fn new(node: &iceoryx2::node::Node<Svc>, run_id: &str, duration_s: f64) -> Result<Self> {
        let frames = ipc::frames(node, run_id)?
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| anyhow!("create the report's subscriber on frames: {e:?}"))?;
        let measurements = ipc::subscriber::<Measurement>(node, run_id)?;
        Ok(Self {
            frames,
            measurements,
            at_ns: AT.iter().map(|f| (f * duration_s * 1e9) as u64).collect(),
            shots: Vec::new(),
        })
    }

    /// Take what arrived: the frames due, and the measurements of the frames kept.
    pub fn drain(&mut self) -> Result<()> {
        while let Some(s) = self
            .frames
            .receive()
            .map_err(|e| anyhow!("receive a frame: {e:?}"))?
        {
            let h = *s.user_header();
            let due = self
                .at_ns
                .get(self.shots.len())
                .is_some_and(|t| h.stamp.t_ns >= *t);
            if !due {
                continue;
            }
            // A frame that is not a plain MONO8 image is not kept (the report says
            // it has none there); the run goes on.
            if let Ok(image) = crate::echo::frame_image(&h, s.payload()) {
                self.shots.push(Shot {
                    header: h,
                    image,
                    measurement: None,
                });
            }
            // Past several due times at once (a late start): one frame for them.
            while self
                .at_ns
                .get(self.shots.len())
                .is_some_and(|t| h.stamp.t_ns >= *t)
            {
                self.at_ns.remove(self.shots.len());
            }
        }
        while let Some(m) = self
            .measurements
            .receive()
            .map_err(|e| anyhow!("receive a measurement: {e:?}"))?
        {
            for shot in self.shots.iter_mut().filter(|s| s.measurement.is_none()) {
                if shot.header.stamp.seq == m.frame_seq && shot.header.stamp.t_ns == m.stamp.t_ns {
                    shot.measurement = Some(*m);
                }
            }
        }
        Ok(())
    }

    /// Write the kept frames into `out/frames`: frame-SEQ.png each and frames.json.
    pub fn write(&self, out: &Path) -> Result<()> {
        if self.shots.is_empty() {
            return Ok(());
        }
        let dir = out.join(DIR);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut index = Vec::new();
        for s in &self.shots {
            let file = format!("frame-{:06}.png", s.header.stamp.seq);
            s.image
                .save(dir.join(&file))
                .with_context(|| format!("cannot write {}", dir.join(&file).display()))?;
            index.push(Kept {
                file,
                seq: s.header.stamp.seq,
                t_s: s.header.stamp.t_ns as f64 * 1e-9,
                display_um: [s.header.display_x_um, s.header.display_y_um],
                measurement: s.measurement.map(|m| KeptMeasurement {
                    status: m.status().map_or("unknown", |st| st.name()).to_string(),
                    x_px: m.x_px,
                    y_px: m.y_px,
                    theta_rad: m.theta_rad,
                    pos_um: [m.pos_x_um, m.pos_y_um],
                }),
            });
        }
        let json = serde_json::to_string_pretty(&index)?;
        crate::record::write_atomic(&dir.join("frames.json"), &json)
    }
}

/// One entry of frames/frames.json.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Kept {
    /// The PNG, in frames/.
    pub file: String,
    /// Frame number.
    pub seq: u64,
    /// Middle of its exposure, s.
    pub t_s: f64,
    /// Where the display showed the target, um.
    pub display_um: [f64; 2],
    /// What the locator made of it (none if it did not answer before the end).
    pub measurement: Option<KeptMeasurement>,
}

/// The locator's measurement of a kept frame.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct KeptMeasurement {
    /// ok | not_found | ...
    pub status: String,
    /// Target position in the image, px (origin at the centre of the top-left pixel).
    pub x_px: f64,
    /// See `x_px` (y down).
    pub y_px: f64,
    /// Target rotation, rad.
    pub theta_rad: f64,
    /// Measured stage position, um.
    pub pos_um: [f64; 2],
}
