//! The locator process: finds the target in each frame, in place in shared memory,
//! and releases the measurement tau after the frame's exposure.

use std::collections::VecDeque;

use anyhow::{anyhow, Result};
use iceoryx2::port::subscriber::Subscriber;
use pixelstage_interfaces::ipc::{self, Svc};
use pixelstage_interfaces::msg::{series, status, FrameHeader, Measurement};
use pixelstage_interfaces::names::Channel;
use pixelstage_node::{Ctx, Now, Outcome, Publisher, Worker};

use crate::locate::fit::{refine_multistart, Model};
use crate::locate::{ImageView, TargetLocator};
use crate::render::{Camera, Pose};
use crate::scene::Scene;

struct LocatorWorker<'a> {
    ctx: &'a Ctx,
    cam: Camera,
    locator: TargetLocator,
    frames: Subscriber<Svc, [u8], FrameHeader>,
    out: Publisher<Measurement>,
    /// Measurements waiting for their release time.
    pending: VecDeque<Measurement>,
    tau_ns: u64,
    tick_ns: u64,
    seq: u64,
    /// What the display showed in the previous frame, um.
    last_display: Option<(f64, f64)>,
    /// The model-fit refiner, when selected: the scene and the fit's buffers.
    fit: Option<(Scene, Model)>,
    order: FrameOrder,
}

/// The newest frame of each camera generation (sequence number, time): a frame that
/// does not follow its camera's last (a replay of an old one, a duplicate, a flood
/// of stale frames) is dropped, not measured.
#[derive(Debug, Default)]
pub struct FrameOrder(Vec<(u32, u64, u64)>);

impl FrameOrder {
    /// Why a frame stamped `st` must be dropped, if it must; otherwise it becomes its
    /// camera's last.
    pub fn reject(&mut self, st: &pixelstage_interfaces::msg::Stamp) -> Option<&'static str> {
        match self.0.iter_mut().find(|e| e.0 == st.generation) {
            Some(e) if st.seq <= e.1 => {
                Some("a frame whose sequence number is not above its camera's last")
            }
            Some(e) if st.t_ns < e.2 => Some("a frame earlier than its camera's last"),
            Some(e) => {
                (e.1, e.2) = (st.seq, st.t_ns);
                None
            }
            None => {
                // Two generations at most meet (a restart or a swap); a few kept.
                if self.0.len() >= 4 {
                    self.0.remove(0);
                }
                self.0.push((st.generation, st.seq, st.t_ns));
                None
            }
        }
    }
}

/// What is wrong with a frame's header against its payload of `len` bytes, if
/// anything: a frame that fails is counted and dropped, not measured.
pub fn frame_problem(hdr: &FrameHeader, len: usize) -> Option<&'static str> {
    use pixelstage_interfaces::msg::{check::MAX_POS_UM, pixel_format};
    if hdr.format != pixel_format::MONO8 {
        return Some("an unknown pixel format");
    }
    if hdr.width == 0 || hdr.height == 0 || hdr.stride < hdr.width {
        return Some("a size of zero or a stride shorter than a row");
    }
    let need = (hdr.stride as u64) * u64::from(hdr.height - 1) + u64::from(hdr.width);
    if need > len as u64 {
        return Some("more pixels than its payload holds");
    }
    if !(hdr.display_x_um.is_finite()
        && hdr.display_y_um.is_finite()
        && hdr.display_x_um.abs() <= MAX_POS_UM
        && hdr.display_y_um.abs() <= MAX_POS_UM)
    {
        return Some("a display position that is not finite or beyond 1 m");
    }
    None
}

impl LocatorWorker<'_> {
    fn measure(&mut self, now: &Now, hdr: &FrameHeader, pixels: &[u8]) -> Measurement {
        let mut m = Measurement {
            stamp: self.ctx.stamp(now, hdr.stamp.t_ns, self.seq),
            frame_seq: hdr.stamp.seq,
            release_ns: hdr.stamp.t_ns + self.tau_ns,
            um_per_px: self.cam.um_per_px,
            ..Measurement::default()
        };
        self.seq += 1;
        let Some(view) = ImageView::new(
            pixels,
            hdr.width as usize,
            hdr.height as usize,
            hdr.stride as usize,
        ) else {
            m.status = status::NOT_FOUND.code();
            return m;
        };
        // The locator tracks; where the display moved the target, move the track too.
        if let Some((x, y)) = self.last_display {
            let s = self.cam.um_per_px;
            self.locator
                .shift_track((hdr.display_x_um - x) / s, -(hdr.display_y_um - y) / s);
        }
        self.last_display = Some((hdr.display_x_um, hdr.display_y_um));
        let mut f = self.locator.locate(&view);
        if let (true, Some((scene, model))) = (f.ok(), self.fit.as_mut()) {
            // Refine the stage pose against the camera model of what the display
            // showed (the LCD square to the camera: the rotation is the paper's).
            let (wx, wy) = self.cam.unproject(f.x_px, f.y_px);
            let (dx, dy) = (hdr.display_x_um, hdr.display_y_um);
            let em = scene.emission(dx, dy);
            let init = Pose {
                x_um: wx - dx,
                y_um: wy - dy,
                theta_rad: 0.0,
            };
            let r = refine_multistart(&self.cam, &em, &view, init, model);
            // Only where the model explains the frame down to its noise.
            if r.explains_frame() {
                let (u, v) = self.cam.project(r.pose.x_um + dx, r.pose.y_um + dy);
                f.x_px = u;
                f.y_px = v;
                f.sigma_px = r.sigma_px;
                // The fit's rotation, not the paper's: the stage position is
                // computed with it, and the paper's checker method's angle can be
                // degrees off where the corner sits between stripes.
                f.theta_rad = r.pose.theta_rad;
            }
        }
        m.status = f.status.code();
        m.x_px = f.x_px;
        m.y_px = f.y_px;
        m.theta_rad = f.theta_rad;
        if f.ok() {
            // Where the target is in the world, and so where the stage is; with the
            // magnification measured from the reference elements where they are seen.
            if f.um_per_px.is_finite() {
                m.um_per_px = f.um_per_px;
            }
            let target = self.cam.unproject_at(f.x_px, f.y_px, m.um_per_px);
            let display = (hdr.display_x_um, hdr.display_y_um);
            [m.err_x_um, m.err_y_um] = [-target.0, -target.1];
            [m.pos_x_um, m.pos_y_um] = stage_position(target, f.theta_rad, display);
            let s = self.cam.um_per_px;
            m.cov_um2 = [
                (f.sigma_px[0] * s).powi(2),
                0.0,
                (f.sigma_px[1] * s).powi(2),
            ];
        }
        m
    }
}

impl Worker for LocatorWorker<'_> {
    fn wake_on(&self) -> u64 {
        Channel::Frames.bit()
    }

    fn first_due(&self) -> u64 {
        u64::MAX
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        while let Some(sample) = self
            .frames
            .receive()
            .map_err(|e| anyhow!("receive frame: {e:?}"))?
        {
            let hdr = *sample.user_header();
            if !now.lockstep {
                let lat = now.pub_ns().saturating_sub(hdr.stamp.pub_ns);
                pixelstage_node::latency::record_channel(Channel::Frames, lat);
            }
            if let Some(why) = frame_problem(&hdr, sample.payload().len())
                .or_else(|| self.order.reject(&hdr.stamp))
            {
                pixelstage_node::note_bad(Channel::Frames, &hdr.stamp, why);
                continue;
            }
            let m = self.measure(now, &hdr, sample.payload());
            if self.pending.len() == self.pending.capacity() {
                self.pending.pop_front();
            }
            self.pending.push_back(m);
        }
        // Publish on the tick before the release so the servo tick at the release
        // time acts on it.
        while let Some(m) = self.pending.front() {
            if m.release_ns > now.t_ns + self.tick_ns {
                break;
            }
            let mut m = self.pending.pop_front().expect("front exists");
            m.stamp.pub_ns = now.pub_ns();
            self.out.send(m)?;
            if !now.lockstep {
                pixelstage_node::latency::record(
                    series::EXPOSURE_TO_MEASUREMENT,
                    m.stamp.pub_ns.saturating_sub(m.stamp.t_ns),
                );
            }
        }
        let next_due = self.pending.front().map_or(u64::MAX, |m| {
            (m.release_ns / self.tick_ns).saturating_sub(1)
        });
        Ok(Outcome::due(next_due))
    }
}

/// Run the locator process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let l = &ctx.spec;
    let frames = ipc::frames(&ctx.node, &ctx.run_id)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("create frame subscriber: {e:?}"))?;
    let depth = (l.tau_ticks() / l.frame_ticks().max(1) + 4) as usize;
    let mut w = LocatorWorker {
        ctx,
        cam: Camera::from_launch(l),
        locator: TargetLocator::from_launch(l),
        frames,
        out: ctx.publisher()?,
        pending: VecDeque::with_capacity(depth),
        tau_ns: l.tau_ticks() * l.tick_ns(),
        tick_ns: l.tick_ns(),
        seq: 0,
        last_display: None,
        fit: l
            .vision
            .locator
            .fits(l.display.pattern)
            .then(|| (Scene::from_launch(l), Model::default())),
        order: FrameOrder::default(),
    };
    pixelstage_node::run(ctx, &mut w)
}

/// Where the stage is, um: the target seen at `target` in the world (um, from
/// [`Camera::unproject_at`]) with rotation `theta_rad`, where the display showed
/// it at `display` (um, in the LCD's own frame). The LCD carries the target, so
/// the stage is the target's world position less the display offset turned by
/// the LCD's rotation.
pub fn stage_position(target: (f64, f64), theta_rad: f64, display: (f64, f64)) -> [f64; 2] {
    let (sn, cs) = theta_rad.sin_cos();
    let (dx, dy) = display;
    [
        target.0 - (cs * dx - sn * dy),
        target.1 - (sn * dx + cs * dy),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stage_is_where_the_target_is_less_the_turned_display_offset() {
        let l = pixelstage_interfaces::launch::Launch::parse(
            pixelstage_interfaces::launch::Launch::DEFAULT_TEXT,
            "sim.toml",
        )
        .unwrap();
        let cam = Camera::from_launch(&l);
        // A stage at (120, -35) um showing the target at (400, 250) um on an LCD
        // turned by 0.01 rad: the target is at stage + R d in the world.
        let (stage, d, th) = ((120.0, -35.0), (400.0, 250.0), 0.01f64);
        let (sn, cs) = th.sin_cos();
        let world = (stage.0 + cs * d.0 - sn * d.1, stage.1 + sn * d.0 + cs * d.1);
        let (u, v) = cam.project(world.0, world.1);
        let target = cam.unproject_at(u, v, cam.um_per_px);
        assert_eq!(target, cam.unproject(u, v));
        let p = stage_position(target, th, d);
        assert!(
            (p[0] - stage.0).abs() < 1e-9 && (p[1] - stage.1).abs() < 1e-9,
            "{p:?}"
        );
        // A magnification measured 1 % high moves the world point out from the
        // principal point by 1 %.
        let far = cam.unproject_at(u, v, cam.um_per_px * 1.01);
        assert!((far.0 - 1.01 * target.0).abs() < 1e-9);
    }

    #[test]
    fn only_a_converged_fit_that_explains_the_frame_replaces_the_locators_pose() {
        use crate::locate::fit::Refined;
        let good = Refined {
            pose: Pose::default(),
            gain: 1.0,
            offset_dn: 0.0,
            sigma_px: [0.01; 2],
            iterations: 5,
            status: status::OK,
            chi2_per_px: 1.1,
        };
        assert!(good.explains_frame());
        let poor = Refined {
            chi2_per_px: Refined::CHI2_PER_PX_MAX,
            ..good
        };
        assert!(!poor.explains_frame());
        let failed = Refined {
            status: status::FIT_FAILED,
            ..good
        };
        assert!(!failed.explains_frame());
        let nan = Refined {
            chi2_per_px: f64::NAN,
            ..good
        };
        assert!(!nan.explains_frame());
    }

    #[test]
    fn frame_headers_that_disagree_with_their_payload_are_named() {
        let good = FrameHeader {
            width: 4,
            height: 3,
            stride: 5,
            ..FrameHeader::default()
        };
        assert_eq!(frame_problem(&good, 14), None);
        assert!(frame_problem(&good, 13).is_some(), "one byte short");
        for bad in [
            FrameHeader { format: 9, ..good },
            FrameHeader { stride: 3, ..good },
            FrameHeader { height: 0, ..good },
            FrameHeader {
                width: u32::MAX,
                stride: u32::MAX,
                height: u32::MAX,
                ..good
            },
            FrameHeader {
                display_x_um: f64::NAN,
                ..good
            },
        ] {
            assert!(frame_problem(&bad, 14).is_some(), "{bad:?}");
        }
    }

    #[test]
    fn frames_that_do_not_follow_their_cameras_last_are_dropped() {
        use pixelstage_interfaces::msg::Stamp;
        let st = |generation, seq, t_ns| Stamp {
            t_ns,
            seq,
            generation,
            ..Stamp::default()
        };
        let mut o = FrameOrder::default();
        assert_eq!(o.reject(&st(0, 0, 10)), None);
        assert_eq!(o.reject(&st(0, 1, 30)), None);
        assert!(o.reject(&st(0, 1, 30)).is_some(), "a duplicate");
        assert!(o.reject(&st(0, 0, 0)).is_some(), "a stale frame");
        assert!(o.reject(&st(0, 2, 20)).is_some(), "back in time");
        // A restarted camera starts over, in its own generation.
        assert_eq!(o.reject(&st(1, 0, 50)), None);
        assert_eq!(o.reject(&st(0, 2, 50)), None, "the old camera goes on");
        assert!(o.reject(&st(1, 0, 60)).is_some());
    }
}
