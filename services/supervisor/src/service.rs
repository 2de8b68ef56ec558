//! The supervisor process: at every display update it decides what the LCD shows
//! and publishes the matching setpoint. With the modified Smith predictor it also
//! identifies each axis's plant online from the motion telemetry (drive command and
//! encoder reading of every tick) and publishes the models worth adopting.
//!
//! The target sits on the camera's axis when the stage is where the path wants it,
//! so the LCD shows the target at minus the desired stage position.

use anyhow::Result;

use pixelstage_interfaces::launch::{ControllerKind, PlannerKind};
use pixelstage_interfaces::msg::{Display, Measurement, PlantModel, Setpoint, Telemetry};

use pixelstage_node::{Ctx, Inbox, Now, Outcome, Publisher, Worker};

use crate::identify::Identifier;
use crate::path::Trajectory;
use crate::planner::{Correction, PredictivePlanner};

/// The predictive planner with its measurements.
struct Planning {
    planner: PredictivePlanner,
    measurements: Inbox<Measurement>,
    /// Planner period, ticks.
    every: u64,
    /// Next planner update, tick.
    next: u64,
}

/// Online identification of both axes.
struct Identification {
    telemetry: Inbox<Telemetry>,
    axes: [Identifier; 2],
    models: Publisher<PlantModel>,
}

impl Identification {
    /// Feed the telemetry released to `now`; publish the models that are due, and
    /// return them.
    fn run(&mut self, ctx: &Ctx, now: &Now) -> Result<Vec<PlantModel>> {
        let mut due: [Option<(crate::sysid::AxisModel, u64)>; 2] = [None, None];
        let axes = &mut self.axes;
        self.telemetry.drain(now, |t| {
            for (i, (u, enc)) in [(t.u_x_v, t.enc_x_um), (t.u_y_v, t.enc_y_um)]
                .into_iter()
                .enumerate()
            {
                if let Some(m) = axes[i].observe(u, enc * 1e-3) {
                    due[i] = Some((m, t.stamp.t_ns));
                }
            }
        })?;
        let mut sent = Vec::new();
        for (i, d) in due.iter().enumerate() {
            if let Some((m, t_ns)) = d {
                tracing::debug!(
                    axis = i,
                    version = self.axes[i].version,
                    kv_mm_s_per_v = m.velocity_gain(),
                    tau_m_s = m.mechanical_time_constant().unwrap_or(f64::NAN),
                    "plant model published"
                );
                let model = PlantModel {
                    stamp: ctx.stamp(now, *t_ns, self.axes[i].version),
                    axis: i as u64,
                    b: m.b,
                    a: m.a,
                    kv_mm_s_per_v: m.velocity_gain(),
                    tau_m_s: m.mechanical_time_constant().unwrap_or(f64::NAN),
                };
                self.models.send(model)?;
                sent.push(model);
            }
        }
        Ok(sent)
    }
}

struct Supervisor<'a> {
    ctx: &'a Ctx,
    path: Trajectory,
    period: u64,
    tick_ns: u64,
    seq: u64,
    display: Publisher<Display>,
    setpoint: Publisher<Setpoint>,
    identification: Option<Identification>,
    planning: Option<Planning>,
    /// `planner = "model"`: the setpoint corrected on the model before the run (and
    /// again on the identified plants with the modified Smith predictor).
    precomp: Option<crate::precomp::ModelPlanner>,
    /// `planner = "held"`: the hold period (tau), s.
    hold_s: Option<f64>,
}

impl Supervisor<'_> {
    fn publish(&mut self, now: &Now) -> Result<()> {
        let desired = self.path.sample(now.t_ns as f64 * 1e-9);
        let end_ns = now.t_ns + self.period * self.tick_ns;
        let (t, t_end) = (now.t_ns as f64 * 1e-9, end_ns as f64 * 1e-9);
        // The setpoint: the path itself, or the planner's virtual intermittent
        // setpoints (the display always shows the desired path).
        let (s, e) = match &mut self.planning {
            None => match (&self.precomp, self.hold_s) {
                (Some(pc), _) => (pc.sample(t, &self.path), pc.sample(t_end, &self.path)),
                // The display held for tau: the point of the last update, at rest,
                // to the end of this display period (the next update is a step).
                (None, Some(h)) => {
                    let held = crate::path::State {
                        pos: self.path.sample((t / h + 1e-9).floor() * h).pos,
                        vel: [0.0; 2],
                        acc: [0.0; 2],
                    };
                    (held, held)
                }
                (None, None) => (desired, self.path.sample(t_end)),
            },
            Some(pl) => {
                let planner = &mut pl.planner;
                pl.measurements.drain(now, |m| {
                    if m.is_ok() && m.pos_x_um.is_finite() && m.pos_y_um.is_finite() {
                        planner.measured(m.stamp.t_ns as f64 * 1e-9, [m.pos_x_um, m.pos_y_um]);
                    }
                })?;
                if now.tick >= pl.next {
                    let path = &self.path;
                    pl.planner.update(t, |x| path.sample(x).pos);
                    pl.next = (now.tick / pl.every + 1) * pl.every;
                }
                let at = |x: f64| match pl.planner.vis(x) {
                    Some((pos, vel, acc)) => crate::path::State { pos, vel, acc },
                    None => self.path.sample(x),
                };
                (at(t), at(t_end))
            }
        };
        let s_display = desired;
        let stamp = self.ctx.stamp(now, now.t_ns, self.seq);
        self.display.send(Display {
            stamp,
            target_x_um: -s_display.pos[0],
            target_y_um: -s_display.pos[1],
        })?;
        self.setpoint.send(Setpoint {
            stamp,
            x_um: s.pos[0],
            y_um: s.pos[1],
            vx_um_s: s.vel[0],
            vy_um_s: s.vel[1],
            end_ns,
            end_x_um: e.pos[0],
            end_y_um: e.pos[1],
            end_vx_um_s: e.vel[0],
            end_vy_um_s: e.vel[1],
        })?;
        self.seq += 1;
        Ok(())
    }
}

impl Worker for Supervisor<'_> {
    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        self.publish(now)?;
        if let Some(id) = &mut self.identification {
            let models = id.run(self.ctx, now)?;
            if let Some(mp) = &mut self.precomp {
                for m in &models {
                    mp.offer(m.axis as usize, m.b, m.a, m.kv_mm_s_per_v, m.tau_m_s);
                }
                let t = now.t_ns as f64 * 1e-9;
                if mp.update(t, &self.ctx.spec, &self.path) {
                    tracing::info!(
                        t_s = t,
                        replans = mp.replans,
                        rms_um = ?mp.rms_um(),
                        "model planner: planned again on the identified plants"
                    );
                }
            }
        }
        Ok(Outcome::due((now.tick / self.period + 1) * self.period))
    }
}

/// Run the supervisor process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let path = crate::trajectory(&ctx.spec)?;
    let precomp = if ctx.spec.path.planner == PlannerKind::Model {
        let pc = crate::precomp::ModelPlanner::new(&ctx.spec, &path, 8)?;
        tracing::info!(
            "model planner: simulated RMS error per iteration {:.4?} um",
            pc.rms_um()
        );
        Some(pc)
    } else {
        None
    };
    let mut s = Supervisor {
        ctx,
        path,
        period: ctx.spec.display_ticks(),
        tick_ns: ctx.spec.tick_ns(),
        seq: 0,
        display: ctx.publisher()?,
        setpoint: ctx.publisher()?,
        identification: if ctx.spec.motion.controller == ControllerKind::Msp {
            Some(Identification {
                telemetry: Inbox::new(ctx, |t: &Telemetry| &t.stamp)?,
                axes: [Identifier::default(), Identifier::default()],
                models: ctx.publisher()?,
            })
        } else {
            None
        },
        precomp,
        hold_s: (ctx.spec.path.planner == PlannerKind::Held)
            .then(|| ctx.spec.tau_ticks().max(1) as f64 * ctx.spec.tick_ns() as f64 * 1e-9),
        planning: match ctx.spec.path.planner {
            PlannerKind::Plain | PlannerKind::Model | PlannerKind::Held => None,
            kind => {
                let l = &ctx.spec;
                let every = l.tau_ticks().max(1);
                Some(Planning {
                    planner: PredictivePlanner::new(
                        every as f64 * l.tick_ns() as f64 * 1e-9,
                        match kind {
                            PlannerKind::Smooth => Correction::Smooth,
                            PlannerKind::Consistent => Correction::Consistent,
                            _ => Correction::Instantaneous,
                        },
                        l.path.planner_step_um,
                    ),
                    measurements: Inbox::new(ctx, |m: &Measurement| &m.stamp)?,
                    every,
                    next: 0,
                })
            }
        },
    };
    // What the LCD shows at t = 0, before the first tick; a restarted supervisor
    // (generation > 0) joins a run under way, where t = 0 is long past (its
    // setpoint would send the stage back to the path's start).
    if ctx.generation == 0 {
        s.publish(&Now::START)?;
    }
    pixelstage_node::run(ctx, &mut s)
}
