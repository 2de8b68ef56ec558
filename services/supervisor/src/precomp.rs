//! A model-predictive planner: before the run, the path is played through a
//! simulation of the servo loop on the nominal plant model (the corrected Eq. 12,
//! with the run's controller, feed-forward, drive, encoders, frame period and
//! vision delay, but none of the machine's unknowns: no gain mismatch, no friction,
//! no machine errors), and the setpoint is corrected until the simulated stage
//! follows the path: iterative learning control on the model,
//! `r_{j+1} = r_j + gain * Q(x_d - y_j)` on the display grid, Q a zero-phase
//! smoothing over three grid points. The display still shows the desired path; the
//! servo loop gets the corrected setpoint. The prediction is of the loop's own
//! deterministic error (its lag at accelerations, the feed-forward's missing jerk
//! term), which plain display leaves. With the modified Smith predictor the plan
//! is made again on the identified plants as their models move ([`ModelPlanner`]).

use std::collections::VecDeque;

use pixelstage_interfaces::launch::{Launch, PlantKind};
use pixelstage_interfaces::msg::{status, Measurement, Setpoint, Stamp};
use pixelstage_motion::model::AxisModel;
use pixelstage_motion::plant::Tf3;
use pixelstage_motion::servo::{Desired, ServoLoop};

use crate::path::{State, Trajectory};

/// The corrected setpoint on the display grid.
#[derive(Debug, Clone)]
pub struct Precompensated {
    /// Grid step, s (the display period).
    h: f64,
    /// Setpoint positions at the grid points, um.
    pos: Vec<[f64; 2]>,
    /// The desired positions there, um.
    desired: Vec<[f64; 2]>,
    /// RMS of the simulated tracking error before each iteration and after the last, um.
    pub rms_um: Vec<f64>,
}

/// Learning gain of each iteration.
const GAIN: f64 = 0.8;

/// An identified plant per axis, `(b, a)` of its [`Tf3`] (None: the nominal one).
pub type AxisModels = [Option<AxisModel>; 2];

impl Precompensated {
    /// Plan the corrected setpoint of `path` for run `l` with `iterations` passes,
    /// on the nominal plant.
    pub fn plan(l: &Launch, path: &Trajectory, iterations: usize) -> anyhow::Result<Self> {
        Self::plan_on(l, path, iterations, &[None, None])
    }

    /// [`Self::plan`] on identified plants: an axis with a model `(b, a)` that the
    /// run's servo loop would adopt (the modified Smith predictor's plausibility
    /// checks) is simulated with that model as its plant, and as its predictor's
    /// and feed-forward's model, as the real loop has it once adopted.
    pub fn plan_on(
        l: &Launch,
        path: &Trajectory,
        iterations: usize,
        models: &AxisModels,
    ) -> anyhow::Result<Self> {
        let period = l.display_ticks().max(1);
        let h = period as f64 * l.tick_ns() as f64 * 1e-9;
        let span = (path.duration_s() + 1.0).min(l.run.duration_s);
        let n = (span / h).ceil() as usize + 2;
        let desired: Vec<[f64; 2]> = (0..n).map(|k| path.sample(k as f64 * h).pos).collect();
        let model = nominal(l);
        let mut me = Self {
            h,
            pos: desired.clone(),
            desired,
            rms_um: Vec::new(),
        };
        for it in 0..=iterations {
            let y = me.simulate(&model, n, models)?;
            let e: Vec<[f64; 2]> = me
                .desired
                .iter()
                .zip(&y)
                .map(|(d, y)| [d[0] - y[0], d[1] - y[1]])
                .collect();
            let rms = (e.iter().map(|e| e[0] * e[0] + e[1] * e[1]).sum::<f64>()
                / e.len().max(1) as f64)
                .sqrt();
            me.rms_um.push(rms);
            if it == iterations {
                break;
            }
            for (k, p) in me.pos.iter_mut().enumerate() {
                let (a, b) = (e[k.saturating_sub(1)], e[(k + 1).min(n - 1)]);
                for (ax, v) in p.iter_mut().enumerate() {
                    *v += GAIN * (0.25 * a[ax] + 0.5 * e[k][ax] + 0.25 * b[ax]);
                }
            }
        }
        Ok(me)
    }

    /// The corrected setpoint at time `t` s: position and velocity, linear between
    /// the grid points (the supervisor samples it at them).
    pub fn sample(&self, t: f64, path: &Trajectory) -> State {
        let d = path.sample(t);
        let n = self.pos.len();
        let x = (t / self.h).max(0.0);
        let k = (x.floor() as usize).min(n - 1);
        let f = (x - k as f64).min(1.0);
        let corr = |k: usize| {
            let k = k.min(n - 1);
            [
                self.pos[k][0] - self.desired[k][0],
                self.pos[k][1] - self.desired[k][1],
            ]
        };
        let (c0, c1) = (corr(k), corr(k + 1));
        let c = [c0[0] + f * (c1[0] - c0[0]), c0[1] + f * (c1[1] - c0[1])];
        // Velocity of the correction: central difference on the grid.
        let (cm, cp) = (corr(k.saturating_sub(1)), corr(k + 1));
        let dv = [
            (cp[0] - cm[0]) / (2.0 * self.h),
            (cp[1] - cm[1]) / (2.0 * self.h),
        ];
        State {
            pos: [d.pos[0] + c[0], d.pos[1] + c[1]],
            vel: [d.vel[0] + dv[0], d.vel[1] + dv[1]],
            acc: d.acc,
        }
    }

    /// The simulated stage positions at the grid points under the current setpoint,
    /// the axes with an adoptable model in `models` on it.
    fn simulate(&self, l: &Launch, n: usize, models: &AxisModels) -> anyhow::Result<Vec<[f64; 2]>> {
        let tick_ns = l.tick_ns();
        let period = l.display_ticks().max(1);
        let frame = l.frame_ticks().max(1);
        let tau_ns = l.tau_ticks() * tick_ns;
        let exposure_ns = (l.camera.exposure_us * 1e3) as u64;
        let mut servo = ServoLoop::from_launch(l)?;
        for (i, m) in models.iter().enumerate() {
            if let Some(m) = *m {
                if servo.adopt_model(i, m, 0).is_ok() {
                    servo.stage.axes[i].plant = Box::new(Tf3::from(m));
                }
            }
        }
        let mut pending: VecDeque<(u64, Measurement)> = VecDeque::new();
        let mut out = Vec::with_capacity(n);
        let mut sp = Setpoint::default();
        // Pose at t_k (before tick k) and at t_{k-1}.
        let mut pose = servo.truth_now();
        let mut prev = pose;
        let total = (n as u64 - 1) * period;
        for k in 0..=total {
            let t_ns = k * tick_ns;
            if k % period == 0 {
                let g = (k / period) as usize;
                out.push([pose.0, pose.1]);
                sp = self.segment(g, t_ns, period * tick_ns);
            }
            if k % frame == 0 && k > 0 {
                // A frame exposed until t_k, stamped at the middle of its exposure.
                let t_exp = t_ns.saturating_sub(exposure_ns / 2);
                let f = 1.0 - (exposure_ns / 2) as f64 / tick_ns as f64;
                let m = Measurement {
                    stamp: Stamp {
                        t_ns: t_exp,
                        ..Stamp::default()
                    },
                    pos_x_um: prev.0 + f.clamp(0.0, 1.0) * (pose.0 - prev.0),
                    pos_y_um: prev.1 + f.clamp(0.0, 1.0) * (pose.1 - prev.1),
                    status: status::OK.code(),
                    ..Measurement::default()
                };
                pending.push_back((t_exp + tau_ns, m));
            }
            while pending.front().is_some_and(|(r, _)| *r <= t_ns) {
                if let Some((_, m)) = pending.pop_front() {
                    servo.accept(&m, k);
                }
            }
            let d = Desired::from_setpoint(&sp, t_ns);
            servo.tick(k, &d);
            prev = pose;
            pose = servo.truth_now();
        }
        out.truncate(n);
        while out.len() < n {
            out.push([pose.0, pose.1]);
        }
        Ok(out)
    }

    /// The setpoint segment from grid point `g` (time `t_ns`) to the next.
    fn segment(&self, g: usize, t_ns: u64, len_ns: u64) -> Setpoint {
        let n = self.pos.len();
        let at = |k: usize| self.pos[k.min(n - 1)];
        let vel = |k: usize| {
            let (a, b) = (at(k.saturating_sub(1)), at(k + 1));
            let dt = if k == 0 { self.h } else { 2.0 * self.h };
            [(b[0] - a[0]) / dt, (b[1] - a[1]) / dt]
        };
        let (p0, p1, v0, v1) = (at(g), at(g + 1), vel(g), vel(g + 1));
        Setpoint {
            stamp: Stamp {
                t_ns,
                pub_ns: t_ns,
                ..Stamp::default()
            },
            end_ns: t_ns + len_ns,
            x_um: p0[0],
            y_um: p0[1],
            vx_um_s: v0[0],
            vy_um_s: v0[1],
            end_x_um: p1[0],
            end_y_um: p1[1],
            end_vx_um_s: v1[0],
            end_vy_um_s: v1[1],
        }
    }
}

/// How far (relative) an identified velocity gain or mechanical time constant
/// must be from the one the plan was made on for the plan to be made again.
pub const REPLAN_CHANGE: f64 = 0.02;

/// Least time between two plans made during the run, s.
pub const REPLAN_EVERY_S: f64 = 1.0;

/// How long a new plan's correction takes to replace the old one's, s (shorter
/// than [`REPLAN_EVERY_S`], so that blends do not overlap).
pub const REPLAN_BLEND_S: f64 = 0.5;

/// An identified model of an axis: its `Tf3` coefficients, velocity gain (mm/s
/// per V) and mechanical time constant (s).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Identified {
    b: [f64; 3],
    a: [f64; 3],
    kv: f64,
    tau_m: f64,
}

/// The model planner of a run: the plan made before it on the nominal plant, made
/// again on the identified plants when the modified Smith predictor's models move
/// far enough from those it was made on ([`REPLAN_CHANGE`], at most every
/// [`REPLAN_EVERY_S`]); a new plan's correction is blended in linearly over
/// [`REPLAN_BLEND_S`] from the old one's, so the setpoint has no step.
#[derive(Debug, Clone)]
pub struct ModelPlanner {
    plan: Precompensated,
    previous: Option<(Precompensated, f64)>,
    iterations: usize,
    /// The models the plan was made on.
    planned: [Option<Identified>; 2],
    /// The newest identified models.
    latest: [Option<Identified>; 2],
    last_t: f64,
    /// Plans made during the run, on identified plants.
    pub replans: u32,
}

impl ModelPlanner {
    /// The plan of `path` for run `l` on the nominal plant.
    pub fn new(l: &Launch, path: &Trajectory, iterations: usize) -> anyhow::Result<Self> {
        Ok(Self {
            plan: Precompensated::plan(l, path, iterations)?,
            previous: None,
            iterations,
            planned: [None; 2],
            latest: [None; 2],
            last_t: f64::NEG_INFINITY,
            replans: 0,
        })
    }

    /// The simulated RMS error per iteration of the plan in force, um.
    pub fn rms_um(&self) -> &[f64] {
        &self.plan.rms_um
    }

    /// An identified model of `axis`: `(b, a)`, its velocity gain (mm/s/V) and
    /// mechanical time constant (s). Ignored unless both are finite and positive.
    pub fn offer(&mut self, axis: usize, b: [f64; 3], a: [f64; 3], kv: f64, tau_m: f64) {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if axis < 2 && ok(kv) && ok(tau_m) {
            self.latest[axis] = Some(Identified { b, a, kv, tau_m });
        }
    }

    /// At time `t` s: make the plan again on the newest models if they moved far
    /// enough from those of the plan in force and the last plan is old enough.
    /// True if it did.
    pub fn update(&mut self, t: f64, l: &Launch, path: &Trajectory) -> bool {
        if t - self.last_t < REPLAN_EVERY_S {
            return false;
        }
        let off = |x: f64, x0: f64| (x / x0 - 1.0).abs() > REPLAN_CHANGE;
        let changed = self
            .latest
            .iter()
            .zip(&self.planned)
            .any(|pair| match pair {
                (Some(_), None) => true,
                (Some(m), Some(m0)) => off(m.kv, m0.kv) || off(m.tau_m, m0.tau_m),
                _ => false,
            });
        if !changed {
            return false;
        }
        let models = self.latest.map(|m| m.map(|m| AxisModel::new(m.b, m.a)));
        let plan = match Precompensated::plan_on(l, path, self.iterations, &models) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!("model planner: no new plan on the identified models: {e:#}");
                self.last_t = t;
                return false;
            }
        };
        self.previous = Some((std::mem::replace(&mut self.plan, plan), t));
        self.planned = self.latest;
        self.last_t = t;
        self.replans += 1;
        true
    }

    /// The setpoint at `t` s: the plan in force, blended from the one it replaced.
    pub fn sample(&self, t: f64, path: &Trajectory) -> State {
        let s = self.plan.sample(t, path);
        match &self.previous {
            Some((old, t0)) if t < t0 + REPLAN_BLEND_S => {
                let w = ((t - t0) / REPLAN_BLEND_S).clamp(0.0, 1.0);
                let o = old.sample(t, path);
                let mix =
                    |a: [f64; 2], b: [f64; 2]| [a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])];
                State {
                    pos: mix(o.pos, s.pos),
                    vel: mix(o.vel, s.vel),
                    acc: s.acc,
                }
            }
            _ => s,
        }
    }
}

/// The run as the planner's model sees it: the nominal plant, no change of mass,
/// no machine errors.
fn nominal(l: &Launch) -> Launch {
    let mut m = l.clone();
    m.motion.plant = PlantKind::Corrected;
    m.motion.plant_gain = 1.0;
    m.motion.inertia_step_s = 0.0;
    m.stage = Default::default();
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_made_again_on_the_identified_plant_follows_it_and_blends_in() {
        // The square on a plant 1.27 times the model with the modified Smith
        // predictor: the nominal plan simulated on the real plant leaves the lag
        // the loop has before it adopts a model; made again on the identified
        // (here: the true) plant, the simulated error is the nominal plan's on
        // the nominal plant. The switch blends, without a step in the setpoint.
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.motion.controller = pixelstage_interfaces::launch::ControllerKind::Msp;
        l.motion.dob_hz = 0.0;
        let path = crate::trajectory(&l).unwrap();
        let g = AxisModel::eq12_corrected();
        let real = g.with_gain(1.27);
        let models: AxisModels = [Some(real), Some(real)];
        let on_real = Precompensated::plan_on(&l, &path, 6, &models).unwrap();
        let nominal = Precompensated::plan(&l, &path, 6).unwrap();
        let last = |p: &Precompensated| *p.rms_um.last().unwrap();
        assert!(
            last(&on_real) < 2.0 * last(&nominal) + 0.01,
            "{:?} vs {:?}",
            on_real.rms_um,
            nominal.rms_um
        );
        // An implausible model (no gain) is not planned on: the nominal plan.
        let bad: AxisModels = [Some(AxisModel::new([0.0; 3], g.a)), None];
        let p = Precompensated::plan_on(&l, &path, 6, &bad).unwrap();
        assert_eq!(p.pos, nominal.pos);

        let mm = real.motor(1e-3).unwrap();
        let m = (mm.kv_mm_s_per_v, mm.tau_mech_s);
        let mut mp = ModelPlanner::new(&l, &path, 6).unwrap();
        assert!(!mp.update(1.0, &l, &path), "nothing identified yet");
        mp.offer(0, real.b, real.a, m.0, m.1);
        mp.offer(1, real.b, real.a, m.0, m.1);
        let before = mp.sample(2.0, &path);
        assert!(mp.update(2.0, &l, &path));
        assert_eq!(mp.replans, 1);
        let at = mp.sample(2.0, &path);
        assert!(
            (at.pos[0] - before.pos[0]).abs() < 1e-9 && (at.pos[1] - before.pos[1]).abs() < 1e-9
        );
        // Within the next second, and for a change under 2 %, no plan again.
        mp.offer(0, real.b, real.a, m.0 * 1.01, m.1);
        assert!(!mp.update(2.5, &l, &path));
        assert!(!mp.update(3.5, &l, &path));
        mp.offer(0, real.b, real.a, m.0 * 1.05, m.1);
        assert!(mp.update(3.6, &l, &path));
        // Bad figures are not taken.
        mp.offer(1, real.b, real.a, f64::NAN, m.1);
        mp.offer(5, real.b, real.a, m.0, m.1);
        assert!(!mp.update(10.0, &l, &path));
    }

    #[test]
    fn learning_reduces_the_simulated_error_of_the_square() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let path = crate::trajectory(&l).unwrap();
        let p = Precompensated::plan(&l, &path, 6).unwrap();
        let (first, last) = (p.rms_um[0], *p.rms_um.last().unwrap());
        eprintln!("rms per iteration {:?}", p.rms_um);
        assert!(last < 0.5 * first, "rms per iteration {:?}", p.rms_um);
        // The correction stays small next to the path.
        let worst = p
            .pos
            .iter()
            .zip(&p.desired)
            .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
            .fold(0.0, f64::max);
        assert!(worst < 20.0, "correction up to {worst} um");
    }
}
