//! The supervisor process: at every display update it decides what the LCD shows
//! and publishes the matching setpoint.
//!
//! The target sits on the camera's axis when the stage is where the path wants it,
//! so the LCD shows the target at minus the desired stage position.

use anyhow::Result;
use pixelstage_interfaces::ipc::{self, Pub};
use pixelstage_interfaces::msg::{pattern, Display, Setpoint};
use pixelstage_interfaces::names::Channel;
use pixelstage_node::{Ctx, Now, Outcome, Worker};

use crate::path::Trajectory;

struct Supervisor<'a> {
    ctx: &'a Ctx,
    path: Trajectory,
    period: u64,
    tick_ns: u64,
    seq: u64,
    display: Pub<Display>,
    setpoint: Pub<Setpoint>,
}

impl Supervisor<'_> {
    fn publish(&mut self, now: &Now) -> Result<()> {
        let s = self.path.sample(now.t_ns as f64 * 1e-9);
        let end_ns = now.t_ns + self.period * self.tick_ns;
        let e = self.path.sample(end_ns as f64 * 1e-9);
        let stamp = self.ctx.stamp(now, now.t_ns, self.seq);
        ipc::send(
            &self.display,
            Display {
                stamp,
                target_x_um: -s.pos[0],
                target_y_um: -s.pos[1],
                pattern: pattern::CROSSHAIR,
                reserved: 0,
            },
        )?;
        ipc::send(
            &self.setpoint,
            Setpoint {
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
            },
        )?;
        self.seq += 1;
        Ok(())
    }
}

impl Worker for Supervisor<'_> {
    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        self.publish(now)?;
        Ok(Outcome {
            next_due: (now.tick / self.period + 1) * self.period,
            published: Channel::Display.bit() | Channel::Setpoint.bit(),
        })
    }
}

/// Run the supervisor process until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let path = crate::trajectory(&ctx.spec)?;
    let mut s = Supervisor {
        ctx,
        path,
        period: ctx.spec.display_ticks(),
        tick_ns: ctx.spec.tick_ns(),
        seq: 0,
        display: ctx.publisher(Channel::Display)?,
        setpoint: ctx.publisher(Channel::Setpoint)?,
    };
    // What the LCD shows at t = 0, before the first tick.
    let start = Now {
        tick: 0,
        t_ns: 0,
        lockstep: true,
        epoch_ns: 0,
        late_ns: 0,
    };
    s.publish(&start)?;
    pixelstage_node::run(ctx, &mut s)
}
