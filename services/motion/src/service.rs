//! The motion process: the servo loop on iceoryx2.
//!
//! Every tick: take the measurements released to it and the newest setpoint, run the
//! loop, publish telemetry and (simulation) the true stage pose for the camera.

use anyhow::Result;

use pixelstage_interfaces::msg::{Measurement, PlantModel, Setpoint, StageTruth, Telemetry};

use pixelstage_node::{Ctx, Inbox, Now, Outcome, Publisher, Worker};

use crate::servo::{Desired, ModelRefusal, ServoLoop};

struct Motion<'a> {
    ctx: &'a Ctx,
    servo: ServoLoop,
    measurements: Inbox<Measurement>,
    setpoints: Inbox<Setpoint>,
    models: Inbox<PlantModel>,
    setpoint: Option<Setpoint>,
    /// Setpoints dropped (older than the one held, not finite).
    bad_setpoints: u64,
    last_tick: Option<u64>,
    /// A replacement: the tick after which the plant state it resumed is valid.
    resume_after: Option<u64>,
    /// The watchdog state and the rejected measurements at the last tick (logged
    /// when they change).
    last_watch: u32,
    last_rejected: u64,
    telemetry: Publisher<Telemetry>,
    truth: Publisher<StageTruth>,
}

impl Worker for Motion<'_> {
    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        if let Some(after) = self.resume_after.take() {
            // The drive of the process replaced held its last command 10 ms, then
            // 0 V, from the tick after its last until this one.
            if now.tick > after + 1 {
                self.servo.coast(now.tick - after - 1);
            }
        }
        if let Some(last) = self.last_tick {
            if now.tick > last + 1 {
                self.servo.coast(now.tick - last - 1);
            }
        }
        self.last_tick = Some(now.tick);
        let servo = &mut self.servo;
        let tick = now.tick;
        // Exposure time of the newest measurement the loop took this tick.
        let before = servo.measurements;
        let mut exposed = None;
        self.measurements.drain(now, |m| {
            let n = servo.measurements;
            servo.accept(&m, tick);
            if servo.measurements > n {
                exposed = Some(m.stamp.t_ns);
            }
        })?;
        let took = servo.measurements > before;
        self.models.drain(now, |m| {
            let model = crate::model::AxisModel::new(m.b, m.a);
            match servo.adopt_model(m.axis as usize, model, m.stamp.seq) {
                Ok(()) | Err(ModelRefusal::NotUsed) => {}
                Err(why) => tracing::warn!(
                    axis = m.axis,
                    version = m.stamp.seq,
                    b = ?m.b,
                    a = ?m.a,
                    "identified model refused, the last good one kept: {why}"
                ),
            }
        })?;
        if let Some(sp) = self.setpoints.latest(now)? {
            // A setpoint for a time before the one held (a replacement supervisor's
            // start-up, a replayed or hostile message) or not finite is never acted
            // on: the one held goes on.
            let older = self
                .setpoint
                .is_some_and(|held| sp.stamp.t_ns < held.stamp.t_ns);
            let finite = [
                sp.x_um,
                sp.y_um,
                sp.vx_um_s,
                sp.vy_um_s,
                sp.end_x_um,
                sp.end_y_um,
                sp.end_vx_um_s,
                sp.end_vy_um_s,
            ]
            .iter()
            .all(|v| v.is_finite());
            if older || !finite || sp.end_ns < sp.stamp.t_ns {
                self.bad_setpoints += 1;
                tracing::warn!(
                    t_ns = sp.stamp.t_ns,
                    generation = sp.stamp.generation,
                    "setpoint dropped: {}",
                    if older {
                        "older than the one held"
                    } else {
                        "not finite or ends before it starts"
                    }
                );
            } else {
                self.setpoint = Some(sp);
            }
        }
        // No setpoint yet (a restarted motion process before the supervisor's next
        // one reaches it): hold the axes where they are, never command the origin.
        let d = self.setpoint.map_or_else(
            || {
                let [x_um, y_um] = self.servo.encoders_now();
                Desired {
                    x_um,
                    y_um,
                    ..Desired::default()
                }
            },
            |sp| Desired::from_setpoint(&sp, now.t_ns),
        );
        let o = self.servo.tick(now.tick, &d);
        if o.watch != self.last_watch {
            const PREDICTING: u32 = crate::servo::Watch::Predicting as u32;
            const HOLDING: u32 = crate::servo::Watch::Holding as u32;
            match o.watch {
                PREDICTING => tracing::warn!(
                    tick = now.tick,
                    "watchdog: no fresh measurement, running on the predictor"
                ),
                HOLDING => tracing::warn!(
                    tick = now.tick,
                    "watchdog: predicted too long, holding position on the encoders"
                ),
                _ => tracing::info!(tick = now.tick, "watchdog: fresh measurements again"),
            }
            self.last_watch = o.watch;
        }
        let rejected = self.servo.rejected;
        if rejected > self.last_rejected {
            // The first few, then every hundredth.
            if self.last_rejected < 5 || rejected / 100 > self.last_rejected / 100 {
                tracing::warn!(
                    tick = now.tick,
                    rejected,
                    "measurement rejected (stale, too far from the command, or not ok)"
                );
            }
            self.last_rejected = rejected;
        }
        if let (false, true, Some(t)) = (now.lockstep, took, exposed) {
            // The drive command computed from it is applied now.
            pixelstage_node::latency::record(
                pixelstage_interfaces::msg::series::EXPOSURE_TO_DRIVE,
                now.pub_ns().saturating_sub(t),
            );
        }
        let meas = self.servo.measured().unwrap_or([f64::NAN; 2]);
        self.telemetry.send(Telemetry {
            stamp: self.ctx.stamp(now, now.t_ns, now.tick),
            cmd_x_um: o.cmd[0],
            cmd_y_um: o.cmd[1],
            true_x_um: o.truth[0],
            true_y_um: o.truth[1],
            meas_x_um: meas[0],
            meas_y_um: meas[1],
            enc_x_um: o.enc[0],
            enc_y_um: o.enc[1],
            ctrl_err_x_um: o.ctrl_err[0],
            ctrl_err_y_um: o.ctrl_err[1],
            u_x_v: o.u[0],
            u_y_v: o.u[1],
            measurements: self.servo.measurements,
            rejected: self.servo.rejected,
            missed_ticks: self.servo.missed_ticks,
            watchdog: o.watch as u64,
            watchdog_ticks: self.servo.watchdog_ticks,
            tick_late_ns: now.late_ns,
            models_adopted: self.servo.models_adopted,
            meas_generation: self.servo.meas_generation,
            stale_generation: self.servo.stale_generation,
            bad_setpoints: self.bad_setpoints,
            plant_state: self.servo.plant_states(),
        })?;
        let t_next = now.t_ns + self.ctx.spec.tick_ns();
        self.send_truth(now, t_next, now.tick + 1)?;
        Ok(Outcome::due(now.tick + 1))
    }
}

impl Motion<'_> {
    fn send_truth(&self, now: &Now, t_ns: u64, seq: u64) -> Result<()> {
        let p = self.servo.truth_now();
        self.truth.send(StageTruth {
            stamp: self.ctx.stamp(now, t_ns, seq),
            x_um: p.0,
            y_um: p.1,
            theta_rad: p.2,
        })?;
        Ok(())
    }
}

/// Where a restarted motion process finds its axes (`PIXELSTAGE_RESUME_AXES_UM`),
/// um; None when not set. Two finite numbers within 1 m, or an error naming it.
pub fn resume_axes(text: Option<&str>) -> Result<Option<[f64; 2]>> {
    use pixelstage_interfaces::msg::check::MAX_POS_UM;
    let Some(text) = text else { return Ok(None) };
    let name = pixelstage_interfaces::names::ENV_RESUME_AXES_UM;
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{name}={text:?}: {e}"))?;
    match v[..] {
        [x, y]
            if [x, y]
                .iter()
                .all(|v| v.is_finite() && v.abs() <= MAX_POS_UM) =>
        {
            Ok(Some([x, y]))
        }
        _ => anyhow::bail!("{name}={text:?}: expected x_um,y_um, each finite and within 1 m"),
    }
}

/// What a replacement motion process resumes from: the tick the state is valid
/// after, the drive commands (V), each axis's plant state.
pub type PlantResume = (u64, [f64; 2], [f64; 10]);

/// The plant state a motion process resumes (`PIXELSTAGE_RESUME_PLANT`): the tick
/// it is valid after, the drive commands, the plant states; None when not set.
/// Finite numbers (states within 1e12 of zero, drives within 1 kV), or an error
/// naming it.
pub fn resume_plant(text: Option<&str>) -> Result<Option<PlantResume>> {
    let Some(text) = text else { return Ok(None) };
    let name = pixelstage_interfaces::names::ENV_RESUME_PLANT;
    let bad = || {
        anyhow::anyhow!(
            "{name}={:?}: expected tick;u_x,u_y;s0,...,s9 (finite)",
            text.chars().take(80).collect::<String>()
        )
    };
    let parts: Vec<&str> = text.split(';').collect();
    let [tick, u, s] = parts[..] else {
        return Err(bad());
    };
    let nums = |p: &str, n: usize, max: f64| -> Result<Vec<f64>> {
        let v: Vec<f64> = p
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        if v.len() != n || !v.iter().all(|x| x.is_finite() && x.abs() <= max) {
            return Err(bad());
        }
        Ok(v)
    };
    let tick: u64 = tick.trim().parse().map_err(|_| bad())?;
    let u = nums(u, 2, 1e3)?;
    let s = nums(s, 10, 1e12)?;
    Ok(Some((tick, [u[0], u[1]], std::array::from_fn(|i| s[i]))))
}

/// Run the motion process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let mut servo = ServoLoop::from_launch(&ctx.spec)?;
    let resume = std::env::var(pixelstage_interfaces::names::ENV_RESUME_AXES_UM).ok();
    let plant = std::env::var(pixelstage_interfaces::names::ENV_RESUME_PLANT).ok();
    let mut resume_after = None;
    if let Some((after, u, s)) = resume_plant(plant.as_deref())? {
        if servo.resume_state(s, u) {
            tracing::info!(
                after,
                "resuming the plant's motion where the last motion process left it"
            );
            resume_after = Some(after);
        }
    } else if let Some(axes) = resume_axes(resume.as_deref())? {
        tracing::info!(
            ?axes,
            "resuming with the axes where the last motion process left them"
        );
        servo.resume_at(axes);
    }
    let mut m = Motion {
        ctx,
        servo,
        measurements: Inbox::new(ctx, |m: &Measurement| &m.stamp)?,
        setpoints: Inbox::new(ctx, |s: &Setpoint| &s.stamp)?,
        models: Inbox::new(ctx, |m: &PlantModel| &m.stamp)?,
        setpoint: None,
        bad_setpoints: 0,
        last_tick: None,
        resume_after,
        last_watch: crate::servo::Watch::Ok as u32,
        last_rejected: 0,
        telemetry: ctx.publisher()?,
        truth: ctx.publisher()?,
    };
    // The pose at t = 0, before the first tick.
    m.send_truth(&Now::START, 0, 0)?;
    pixelstage_node::run(ctx, &mut m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_resume_plant_state_is_bounded_and_named_when_wrong() {
        assert_eq!(resume_plant(None).unwrap(), None);
        let ok = "7;1.5,-2;1,2,3,4,5,6,7,8,9,10";
        let (t, u, s) = resume_plant(Some(ok)).unwrap().unwrap();
        assert_eq!((t, u, s[9]), (7, [1.5, -2.0], 10.0));
        for bad in [
            "7;1.5;1,2,3,4,5,6,7,8,9,10",
            "x;1,2;1,2,3,4,5,6,7,8,9,10",
            "7;1,2;1,2,3,4,5,6,7,8,9",
            "7;1,2;1,2,3,4,5,6,7,8,9,nan",
            "7;1e9,2;1,2,3,4,5,6,7,8,9,10",
            "7;1,2;1,2,3,4,5,6,7,8,9,10;extra",
        ] {
            let e = resume_plant(Some(bad)).unwrap_err().to_string();
            assert!(e.contains("PIXELSTAGE_RESUME_PLANT"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_resume_position_is_two_finite_numbers_within_a_metre() {
        assert_eq!(resume_axes(None).unwrap(), None);
        assert_eq!(
            resume_axes(Some("1500.5, -2")).unwrap(),
            Some([1500.5, -2.0])
        );
        for bad in ["1", "1,2,3", "nan,0", "1e300,0", "x,y", ""] {
            let e = resume_axes(Some(bad)).unwrap_err();
            assert!(
                format!("{e:#}").contains("PIXELSTAGE_RESUME_AXES_UM"),
                "{e:#}"
            );
        }
    }
}
