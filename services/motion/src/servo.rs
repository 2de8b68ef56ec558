//! The two-axis servo loop, without IPC: one call per tick.
//!
//! Each tick the loop latches its inputs (the newest setpoint and any measurements
//! released to it), computes the drive commands, and applies them to the plant over
//! the next tick, like the FPGA loop of the paper: inputs latched at the tick,
//! outputs applied until the next. Nothing is allocated after construction.
//!
//! The error the controller acts on is time-consistent: the measured stage position
//! from a frame exposed at `t_exp` is compared with what was commanded for `t_exp`
//! (kept in a ring of recent commands), not with the current command. With velocity
//! feed-forward the loop then corrects only what the feed-forward missed.

use pixelstage_interfaces::launch::{Launch, PlantKind};
use pixelstage_interfaces::msg::{Measurement, Setpoint};

use crate::controller::Pi;
use crate::plant::{MotorModel, Tf3};

/// One axis: plant, controller, feed-forward model.
#[derive(Debug, Clone)]
pub struct Axis {
    /// The simulated plant (position in mm, input in V).
    pub plant: Tf3,
    /// The feedback controller (error in mm, output in V).
    pub pi: Pi,
    /// Feed-forward model (None: no feed-forward).
    pub ff: Option<MotorModel>,
}

/// Inputs latched at a tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Desired {
    /// Position, um.
    pub x_um: f64,
    /// Position, um.
    pub y_um: f64,
    /// Velocity, um/s.
    pub vx_um_s: f64,
    /// Velocity, um/s.
    pub vy_um_s: f64,
    /// Acceleration, um/s^2.
    pub ax_um_s2: f64,
    /// Acceleration, um/s^2.
    pub ay_um_s2: f64,
}

impl Desired {
    /// The setpoint segment evaluated at `t_ns`: its cubic Hermite interpolant inside
    /// it and up to one segment length beyond its end (the next segment is normally
    /// there by then), constant velocity from its end after that.
    pub fn from_setpoint(sp: &Setpoint, t_ns: u64) -> Self {
        let (t0, t1) = (sp.stamp.t_ns, sp.end_ns.max(sp.stamp.t_ns + 1));
        let h = (t1 - t0) as f64 * 1e-9;
        let axis = |p0: f64, v0: f64, p1: f64, v1: f64| -> (f64, f64, f64) {
            if t_ns > t1 + (t1 - t0) {
                let dt = (t_ns - t1) as f64 * 1e-9;
                return (p1 + v1 * dt, v1, 0.0);
            }
            let s = (t_ns.max(t0) - t0) as f64 * 1e-9 / h;
            let (s2, s3) = (s * s, s * s * s);
            let p = (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                + (s3 - 2.0 * s2 + s) * h * v0
                + (-2.0 * s3 + 3.0 * s2) * p1
                + (s3 - s2) * h * v1;
            let v = ((6.0 * s2 - 6.0 * s) * p0
                + (3.0 * s2 - 4.0 * s + 1.0) * h * v0
                + (-6.0 * s2 + 6.0 * s) * p1
                + (3.0 * s2 - 2.0 * s) * h * v1)
                / h;
            let a = ((12.0 * s - 6.0) * p0
                + (6.0 * s - 4.0) * h * v0
                + (-12.0 * s + 6.0) * p1
                + (6.0 * s - 2.0) * h * v1)
                / (h * h);
            (p, v, a)
        };
        let (x, vx, ax) = axis(sp.x_um, sp.vx_um_s, sp.end_x_um, sp.end_vx_um_s);
        let (y, vy, ay) = axis(sp.y_um, sp.vy_um_s, sp.end_y_um, sp.end_vy_um_s);
        Self {
            x_um: x,
            y_um: y,
            vx_um_s: vx,
            vy_um_s: vy,
            ax_um_s2: ax,
            ay_um_s2: ay,
        }
    }
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickOut {
    /// Commanded position, um.
    pub cmd: [f64; 2],
    /// True plant position at the tick, um.
    pub truth: [f64; 2],
    /// Error the controller acted on, um.
    pub ctrl_err: [f64; 2],
    /// Drive command, V.
    pub u: [f64; 2],
}

/// The servo loop of both axes.
#[derive(Debug, Clone)]
pub struct ServoLoop {
    /// X and Y.
    pub axes: [Axis; 2],
    tick_s: f64,
    tick_ns: u64,
    /// Commanded positions of recent ticks, um, indexed by tick % len.
    history: Vec<[f64; 2]>,
    /// Latest measured position, um, and its exposure time.
    meas: Option<([f64; 2], u64)>,
    /// Error held between measurements, um.
    held_err: [f64; 2],
    /// Valid measurements used.
    pub measurements: u64,
    /// Measurements rejected.
    pub rejected: u64,
    /// Ticks the loop missed (it was not run in time); the plant coasted through them.
    pub missed_ticks: u64,
    last_u: [f64; 2],
}

impl ServoLoop {
    /// The loop described by a launch file's `[motion]`.
    pub fn from_launch(l: &Launch) -> Self {
        let tick_s = l.tick_ns() as f64 * 1e-9;
        let plant = match l.motion.plant {
            PlantKind::Corrected => Tf3::eq12_corrected(),
            PlantKind::Printed => Tf3::eq12_printed(),
        };
        // The feed-forward always inverts the corrected model: the printed one has no
        // steady velocity gain.
        let ff = if l.motion.feedforward {
            MotorModel::from_tf(&Tf3::eq12_corrected(), tick_s)
        } else {
            None
        };
        let axis = Axis {
            plant,
            pi: Pi::new(l.motion.kp, l.motion.ti_min, l.motion.drive_limit_v),
            ff,
        };
        // Enough history to look back over the vision delay and a few frames more.
        let len = (l.tau_ticks() + 4 * l.frame_ticks() + 64) as usize;
        Self {
            axes: [axis.clone(), axis],
            tick_s,
            tick_ns: l.tick_ns(),
            history: vec![[0.0; 2]; len],
            meas: None,
            held_err: [0.0; 2],
            measurements: 0,
            rejected: 0,
            missed_ticks: 0,
            last_u: [0.0; 2],
        }
    }

    /// Latest measured position, um (None before the first).
    pub fn measured(&self) -> Option<[f64; 2]> {
        self.meas.map(|(p, _)| p)
    }

    /// Offer a measurement released to this tick (`tick` is the current tick).
    pub fn accept(&mut self, m: &Measurement, tick: u64) {
        let ok = m.status == pixelstage_interfaces::msg::status::OK
            && m.pos_x_um.is_finite()
            && m.pos_y_um.is_finite();
        let exp_tick = m.stamp.t_ns / self.tick_ns;
        let too_old = tick.saturating_sub(exp_tick) as usize >= self.history.len();
        if !ok || too_old || exp_tick > tick {
            self.rejected += 1;
            return;
        }
        let p = [m.pos_x_um, m.pos_y_um];
        let cmd_then = self.history[(exp_tick as usize) % self.history.len()];
        self.held_err = [cmd_then[0] - p[0], cmd_then[1] - p[1]];
        self.meas = Some((p, m.stamp.t_ns));
        self.measurements += 1;
    }

    /// Run tick `tick` with the desired motion `d`; applies the drive commands to the
    /// plants over the next tick.
    pub fn tick(&mut self, tick: u64, d: &Desired) -> TickOut {
        let cmd = [d.x_um, d.y_um];
        let len = self.history.len();
        self.history[(tick as usize) % len] = cmd;
        let vel = [d.vx_um_s, d.vy_um_s];
        let acc = [d.ax_um_s2, d.ay_um_s2];
        let mut out = TickOut {
            cmd,
            ctrl_err: self.held_err,
            ..TickOut::default()
        };
        for (i, axis) in self.axes.iter_mut().enumerate() {
            out.truth[i] = axis.plant.output() * 1000.0;
            let ff = axis
                .ff
                .map_or(0.0, |m| m.feedforward_v(vel[i] * 1e-3, acc[i] * 1e-3));
            let u = axis.pi.update(self.held_err[i] * 1e-3, self.tick_s, ff);
            out.u[i] = u;
            self.last_u[i] = u;
            axis.plant.step(u);
        }
        out
    }

    /// The loop was not run for `ticks` ticks (realtime mode, woken late): the plant
    /// moves on under the drive commands held from the last tick, as a real one would.
    pub fn coast(&mut self, ticks: u64) {
        for (axis, &u) in self.axes.iter_mut().zip(&self.last_u) {
            for _ in 0..ticks {
                axis.plant.step(u);
            }
        }
        self.missed_ticks += ticks;
    }

    /// True plant position after the last tick's step, um.
    pub fn truth_now(&self) -> [f64; 2] {
        [
            self.axes[0].plant.output() * 1000.0,
            self.axes[1].plant.output() * 1000.0,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pixelstage_interfaces::msg::{status, Stamp};

    /// Close the loop in process with an ideal sensor delayed by tau.
    fn step_run(l: &Launch, step_um: f64, secs: f64) -> Vec<TickOut> {
        let mut s = ServoLoop::from_launch(l);
        let tau = l.tau_ticks();
        let frame = l.frame_ticks();
        let n = (secs / 1e-3) as u64;
        let mut pending: std::collections::VecDeque<(u64, Measurement)> = Default::default();
        let mut out = Vec::new();
        for k in 0..n {
            while pending.front().is_some_and(|(r, _)| *r <= k) {
                let (_, m) = pending.pop_front().unwrap();
                s.accept(&m, k);
            }
            let d = Desired {
                x_um: step_um,
                ..Desired::default()
            };
            let o = s.tick(k, &d);
            if k % frame == 0 {
                let m = Measurement {
                    stamp: Stamp {
                        t_ns: k * 1_000_000,
                        ..Stamp::default()
                    },
                    pos_x_um: o.truth[0],
                    pos_y_um: o.truth[1],
                    status: status::OK,
                    ..Measurement::default()
                };
                pending.push_back((k + tau, m));
            }
            out.push(o);
        }
        out
    }

    fn launch() -> Launch {
        Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap()
    }

    #[test]
    fn pi_on_delayed_vision_converges_to_a_step() {
        let out = step_run(&launch(), 1000.0, 4.0);
        let last = out.last().unwrap();
        // The paper's tuning rule: inside the 2 % band after settling, < 5 % overshoot.
        let after_settling = &out[2000..];
        assert!(
            after_settling
                .iter()
                .all(|o| (o.truth[0] - 1000.0).abs() < 20.0),
            "{:?}",
            last.truth
        );
        let peak = out.iter().map(|o| o.truth[0]).fold(f64::MIN, f64::max);
        assert!(peak < 1050.0, "overshoot: peak {peak}");
    }

    #[test]
    fn printed_plant_in_the_same_loop_is_unstable() {
        let mut l = launch();
        l.motion.plant = PlantKind::Printed;
        let out = step_run(&l, 1000.0, 8.0);
        let worst = out.iter().map(|o| o.truth[0].abs()).fold(0.0, f64::max);
        assert!(
            worst > 5000.0 || out.last().unwrap().u[0].abs() >= 12.0,
            "{worst}"
        );
    }

    #[test]
    fn hermite_setpoint_reproduces_a_cubic_and_its_derivatives() {
        // p(t) = t^3 + 2t (um, s) over [1, 1.01] s.
        let p = |t: f64| t * t * t + 2.0 * t;
        let v = |t: f64| 3.0 * t * t + 2.0;
        let sp = Setpoint {
            stamp: Stamp {
                t_ns: 1_000_000_000,
                ..Stamp::default()
            },
            end_ns: 1_010_000_000,
            x_um: p(1.0),
            vx_um_s: v(1.0),
            end_x_um: p(1.01),
            end_vx_um_s: v(1.01),
            ..Setpoint::default()
        };
        let d = Desired::from_setpoint(&sp, 1_004_000_000);
        assert!((d.x_um - p(1.004)).abs() < 1e-9);
        assert!((d.vx_um_s - v(1.004)).abs() < 1e-6);
        assert!((d.ax_um_s2 - 6.0 * 1.004).abs() < 1e-3);
        // At its end the acceleration is still the cubic's, not zero.
        let d = Desired::from_setpoint(&sp, 1_010_000_000);
        assert!((d.ax_um_s2 - 6.0 * 1.01).abs() < 1e-3, "{}", d.ax_um_s2);
        // Long after the end: constant velocity.
        let d = Desired::from_setpoint(&sp, 1_030_000_000);
        assert!((d.x_um - (p(1.01) + v(1.01) * 0.02)).abs() < 1e-9);
    }

    #[test]
    fn stale_or_bad_measurements_are_rejected() {
        let mut s = ServoLoop::from_launch(&launch());
        let bad = Measurement {
            status: status::NOT_FOUND,
            ..Measurement::default()
        };
        s.accept(&bad, 10);
        let future = Measurement {
            stamp: Stamp {
                t_ns: 50_000_000,
                ..Stamp::default()
            },
            status: status::OK,
            ..Measurement::default()
        };
        s.accept(&future, 10);
        assert_eq!((s.measurements, s.rejected), (0, 2));
        assert!(s.measured().is_none());
    }
}
