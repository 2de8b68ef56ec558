//! The two-axis servo loop, without IPC: one call per tick.
//!
//! Each tick the loop latches its inputs (the newest setpoint, any measurements
//! released to it, and the stage's encoder readings through [`StageIo::sense`]),
//! computes the drive commands, and hands them to the stage through
//! [`StageIo::drive`], which holds them until the next tick, like the FPGA loop of
//! the paper: inputs latched at the tick, outputs applied until the next. The loop
//! is the controller side only; the stage is a [`StageIo`], the simulated
//! [`SimStage`] unless another is given ([`ServoLoop::with_stage`]). Nothing is
//! allocated after construction.
//!
//! The error the controller acts on is time-consistent: the measured stage position
//! from a frame exposed at `t_exp` is compared with what was commanded for `t_exp`
//! (kept in a ring of recent commands), not with the current command. With velocity
//! feed-forward the loop then corrects only what the feed-forward missed.

use pixelstage_interfaces::launch::{ControllerKind, FeedbackKind, Launch, PiFormKind};
use pixelstage_interfaces::msg::{Measurement, Setpoint};

use crate::controller::{Pi, SmithModel};
use crate::model::{AxisModel, MotorModel};
use crate::stage_io::{Pose, SimStage, StageIo};

/// One axis's controller: feedback controller, feed-forward, predictor model,
/// disturbance observer (the plant is the stage's).
#[derive(Debug)]
pub struct AxisControl {
    /// The feedback controller (error in mm, output in V).
    pub pi: Pi,
    /// Feed-forward (None: no feed-forward).
    pub ff: Option<Feedforward>,
    /// The Smith predictor's model, driven by the applied drive commands (plus
    /// the disturbance observer's cancellation, with which the plant is the model);
    /// it also carries the loop through a watchdog's prediction phase.
    pub model: SmithModel,
    /// The disturbance observer on this axis's encoder (None: off).
    pub dob: Option<Dob>,
}

/// A disturbance observer on one axis's encoder: with the nominal model
/// `A(q) y = B(q) (u + d)`, each tick's encoder reading and the drive applied
/// before it give `B(q) d` exactly; divided by `B(1)` (the disturbance varies
/// little over the model's three-tick numerator, whose zero outside the unit
/// circle rules out dividing by `B(q)` itself), low-passed by
/// `Q = (4 T s + 1) / (T s + 1)^4` and carried forward over its lag, it is the
/// input disturbance the drive then cancels. `Q`'s relative degree of three
/// matches `A(q)`'s growth above the motor's corners (the encoder's quantisation
/// reaches the drive about a hundred times weaker than with a second-order `Q`),
/// and `1 - Q = O(s^2)` leaves no steady error under a ramp of disturbance. A
/// plant gain or inertia unlike the model, friction and loads all appear as such
/// a disturbance, so the loop around it sees the nominal plant below the
/// observer's bandwidth.
/// Encoder noise `n` reaches the position only as `Q n` (the observer's low-pass
/// of it), and the drive as `Q B(1)^-1 A(q) n`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dob {
    b: [f64; 3],
    a: [f64; 3],
    b_one: f64,
    /// y[k], y[k-1], y[k-2], y[k-3], mm.
    y: [f64; 4],
    /// Drive applied over ticks k-1, k-2, k-3, V.
    u: [f64; 3],
    /// Readings taken since the history was last (re)started.
    filled: u8,
    alpha: f64,
    stage: [f64; STAGES],
    /// The filtered estimate's change over the last tick, V.
    slope: f64,
    /// How many ticks the raw estimate lags the disturbance it cancels: one from
    /// reading it after the tick it acted in, and the numerator's mean delay.
    lag_ticks: f64,
    limit_v: f64,
}

/// First-order low-pass stages of the observer's filter.
const STAGES: usize = 4;

impl Dob {
    /// An observer of the nominal plant `model` with each of its four low-pass
    /// stages at `hz`, its estimate bounded by `limit_v`.
    pub fn new(model: &AxisModel, hz: f64, tick_s: f64, limit_v: f64) -> Self {
        Self {
            b: model.b,
            a: model.a,
            b_one: model.num_at_one(),
            y: [0.0; 4],
            u: [0.0; 3],
            filled: 0,
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * hz * tick_s).exp(),
            stage: [0.0; STAGES],
            slope: 0.0,
            lag_ticks: 1.0 + (model.b[1] + 2.0 * model.b[2]) / model.num_at_one(),
            limit_v: limit_v.abs(),
        }
    }

    /// Take this tick's encoder reading (mm; the drive of the tick before it given
    /// by [`Self::applied`]) and return the disturbance estimate, V (held while the
    /// history refills).
    pub fn update(&mut self, y_mm: f64) -> f64 {
        self.y = [y_mm, self.y[0], self.y[1], self.y[2]];
        if self.filled < 4 {
            self.filled += 1;
            return self.estimate();
        }
        let [y0, y1, y2, y3] = self.y;
        let [u1, u2, u3] = self.u;
        let e = y0 + self.a[0] * y1 + self.a[1] * y2 + self.a[2] * y3
            - (self.b[0] * u1 + self.b[1] * u2 + self.b[2] * u3);
        let raw = e / self.b_one;
        if !raw.is_finite() {
            return self.estimate();
        }
        let lim = self.limit_v;
        let before = self.filtered();
        let mut input = raw;
        for st in &mut self.stage {
            *st = (*st + self.alpha * (input - *st)).clamp(-lim, lim);
            input = *st;
        }
        self.slope = self.filtered() - before;
        self.estimate()
    }

    /// `Q = (4 T s + 1) / (T s + 1)^4` of the raw estimate: with `H = 1/(T s + 1)`
    /// and `T s H = 1 - H`, `Q = 4 H^3 - 3 H^4`, four times the third stage less
    /// three times the fourth.
    fn filtered(&self) -> f64 {
        4.0 * self.stage[2] - 3.0 * self.stage[3]
    }

    /// The drive applied over this tick, V.
    pub fn applied(&mut self, u_v: f64) {
        self.u = [u_v, self.u[0], self.u[1]];
    }

    /// Ticks went by unobserved: the history starts again (the estimate is kept).
    pub fn restart_history(&mut self) {
        self.filled = 0;
    }

    /// The disturbance estimate now, V: the filtered one carried forward over the
    /// raw one's lag.
    pub fn estimate(&self) -> f64 {
        (self.filtered() + self.lag_ticks * self.slope).clamp(-self.limit_v, self.limit_v)
    }
}

/// How long a new model's feed-forward takes to replace the old one's, s.
pub const FF_BLEND_S: f64 = 0.25;

/// Velocity and acceleration feed-forward, `u = cv v + ca a` (V per mm/s and per
/// mm/s^2): the inverse of a [`MotorModel`] without its jerk term. A new model's
/// gains are blended in linearly over [`FF_BLEND_S`] from wherever the gains are at
/// that tick, so adopting a model puts no step in the drive command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedforward {
    from: [f64; 2],
    to: [f64; 2],
    since: u64,
    blend_ticks: u64,
}

impl Feedforward {
    /// The feed-forward of `m`, at rest (no blend), blending over `blend_ticks`.
    pub fn new(m: &MotorModel, blend_ticks: u64) -> Self {
        let g = Self::gains_of(m);
        Self {
            from: g,
            to: g,
            since: 0,
            blend_ticks: blend_ticks.max(1),
        }
    }

    fn gains_of(m: &MotorModel) -> [f64; 2] {
        [
            1.0 / m.kv_mm_s_per_v,
            (m.tau_mech_s + m.tau_elec_s) / m.kv_mm_s_per_v,
        ]
    }

    /// The gains (cv, ca) in force at `tick`.
    pub fn gains(&self, tick: u64) -> [f64; 2] {
        let done = tick.saturating_sub(self.since);
        if done >= self.blend_ticks {
            return self.to;
        }
        let a = done as f64 / self.blend_ticks as f64;
        [
            self.from[0] + a * (self.to[0] - self.from[0]),
            self.from[1] + a * (self.to[1] - self.from[1]),
        ]
    }

    /// Move to the gains of `m`, starting from those in force at `tick`.
    pub fn retarget(&mut self, m: &MotorModel, tick: u64) {
        self.from = self.gains(tick);
        self.to = Self::gains_of(m);
        self.since = tick;
    }

    /// The drive for velocity `v` (mm/s) and acceleration `a` (mm/s^2) at `tick`.
    pub fn drive_v(&self, tick: u64, v_mm_s: f64, a_mm_s2: f64) -> f64 {
        let g = self.gains(tick);
        g[0] * v_mm_s + g[1] * a_mm_s2
    }
}

/// Why an identified model was not adopted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelRefusal {
    /// The controller does not use identified models (not `msp`), or no such axis.
    NotUsed,
    /// A coefficient is NaN or infinite.
    NotFinite,
    /// The steady gain is zero or negative.
    NoGain,
    /// A pole other than the integrator's is on or outside the unit circle, or
    /// complex.
    Unstable,
    /// The velocity gain is more than [`KV_RANGE`] times off the nominal model's.
    GainOutOfRange,
    /// The mechanical time constant is more than [`TAU_RANGE`] times off the
    /// nominal model's (an identification drifting away, as friction can make it).
    TimeConstantOutOfRange,
}

impl std::fmt::Display for ModelRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::NotUsed => "the controller does not use identified models",
            Self::NotFinite => "a coefficient is not finite",
            Self::NoGain => "the steady gain is not positive",
            Self::Unstable => "a pole is complex or not inside the unit circle",
            Self::GainOutOfRange => "the velocity gain is implausibly far from the nominal one",
            Self::TimeConstantOutOfRange => {
                "the mechanical time constant is implausibly far from the nominal one"
            }
        })
    }
}

/// An identified velocity gain is accepted within this factor of the nominal one.
pub const KV_RANGE: f64 = 4.0;

/// An identified mechanical time constant is accepted within this factor of the
/// nominal one.
pub const TAU_RANGE: f64 = 4.0;

/// The watchdog's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watch {
    /// Acting on fresh measurements (or encoders, in encoder feedback).
    Ok = 0,
    /// No fresh measurement: running on the predictor.
    Predicting = 1,
    /// Predicted too long: holding position on the encoders.
    Holding = 2,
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

/// Ticks a drive holds its last command without a new one (the H-bridge's
/// watchdog, 10 ms at 1 ms ticks); after that it puts out 0 V.
pub const DRIVE_WATCHDOG_TICKS: u64 = 10;

/// How long past its segment's end a setpoint is extrapolated before the servo
/// loop holds its end point, s: longer than a supervisor's restart (about 0.12 s),
/// so that a restart goes on smoothly, and short enough that a hung supervisor
/// moves the stage at most this far along a stale direction.
pub const SETPOINT_COAST_S: f64 = 0.2;

impl Desired {
    /// The setpoint segment evaluated at `t_ns`: its cubic Hermite interpolant inside
    /// it and up to one segment length beyond its end (the next segment is normally
    /// there by then), constant velocity from its end after that for at most
    /// [`SETPOINT_COAST_S`], then held: a supervisor that stopped sending (hung,
    /// restarting) never drives the stage along a stale direction for long.
    pub fn from_setpoint(sp: &Setpoint, t_ns: u64) -> Self {
        let (t0, t1) = (sp.stamp.t_ns, sp.end_ns.max(sp.stamp.t_ns + 1));
        let h = (t1 - t0) as f64 * 1e-9;
        let axis = |p0: f64, v0: f64, p1: f64, v1: f64| -> (f64, f64, f64) {
            if t_ns > t1 + (t1 - t0) {
                let dt = (t_ns - t1) as f64 * 1e-9;
                if dt >= SETPOINT_COAST_S {
                    return (p1 + v1 * SETPOINT_COAST_S, 0.0, 0.0);
                }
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
    /// True world position of the LCD origin at the tick (what the camera sees), um.
    pub truth: [f64; 2],
    /// Encoder reading of each axis at the tick, um.
    pub enc: [f64; 2],
    /// When the stage latched that reading, ns (the stage's [`crate::stage_io::Sample`]).
    pub t_ns: u64,
    /// Error the controller acted on, um.
    pub ctrl_err: [f64; 2],
    /// Drive command applied, V.
    pub u: [f64; 2],
    /// Watchdog state (see [`Watch`]).
    pub watch: u32,
}

/// Measurements over which the dual loop fits the machine error's trend.
const MACHINE_ERR_N: usize = 8;

/// The servo loop of both axes: the controller side, driving the stage `S`
/// through [`StageIo`].
#[derive(Debug)]
pub struct ServoLoop<S: StageIo = SimStage> {
    /// X and Y.
    pub control: [AxisControl; 2],
    /// The stage the loop drives.
    pub stage: S,
    controller: ControllerKind,
    feedback: FeedbackKind,
    tick_s: f64,
    tick_ns: u64,
    /// Commanded positions of recent ticks, um, indexed by tick % len.
    history: Vec<[f64; 2]>,
    /// Encoder readings of recent ticks, um, indexed like `history`.
    enc_history: Vec<[f64; 2]>,
    /// Machine errors (measured world position minus the encoders at exposure) of
    /// the last measurements: (exposure time s, error um), a ring.
    machine_err: [(f64, [f64; 2]); MACHINE_ERR_N],
    machine_err_len: usize,
    /// Latest accepted measurement: position, um, and its exposure tick.
    meas: Option<([f64; 2], u64)>,
    /// Time-consistent error of the latest measurement, um.
    held_err: [f64; 2],
    /// Valid measurements used.
    pub measurements: u64,
    /// Measurements rejected.
    pub rejected: u64,
    /// Ticks the loop missed (it was not run in time); the plant coasted through them.
    pub missed_ticks: u64,
    /// Ticks spent predicting or holding for want of measurements.
    pub watchdog_ticks: u64,
    /// Identified plant models adopted (modified Smith predictor).
    pub models_adopted: u64,
    /// Identified plant models refused as implausible.
    pub rejected_models: u64,
    /// Generation of the vision process the loop listens to.
    pub meas_generation: u64,
    /// Measurements dropped as from an older generation.
    pub stale_generation: u64,
    /// The drive commands the stage realised at the last tick, V.
    last_u: [f64; 2],
    max_age_ticks: u64,
    max_err_um: f64,
    predict_ticks: u64,
    watch: Watch,
    hold: [f64; 2],
    /// The current tick.
    now_tick: u64,
    /// The first tick this loop ran (or was offered a measurement at): it has no
    /// command for the times before it.
    started_at: Option<u64>,
    /// The test signal added to the drive (identification runs).
    excite: crate::excite::Excitation,
}

impl ServoLoop<SimStage> {
    /// The loop described by a launch file's `[motion]` and `[stage]`, on the
    /// simulated stage ([`SimStage::from_launch`]). A part of the simulated stage
    /// that cannot be built from them (the DC motor, the H-bridge, the encoders) is
    /// an error naming its field, never replaced by an ideal one.
    pub fn from_launch(l: &Launch) -> anyhow::Result<Self> {
        Ok(Self::with_stage(l, SimStage::from_launch(l)?))
    }

    /// True world pose of the LCD after the last tick's step (um, um, rad).
    pub fn truth_now(&self) -> Pose {
        self.stage.truth_now()
    }

    /// Encoder readings after the last tick's step, um.
    pub fn encoders_now(&self) -> [f64; 2] {
        self.stage.encoders_now()
    }

    /// Each axis's plant state (simulation), for [`ServoLoop::resume_state`].
    pub fn plant_states(&self) -> [f64; 10] {
        self.stage.plant_states()
    }

    /// A servo loop replacing another (simulation): its plants continue from the
    /// states `s` ([`ServoLoop::plant_states`]) under the drive commands `u_v` the
    /// old one applied last. False (nothing changed) if a value is not finite.
    pub fn resume_state(&mut self, s: [f64; 10], u_v: [f64; 2]) -> bool {
        if !self.stage.resume_state(s, u_v) {
            return false;
        }
        self.last_u = u_v;
        true
    }

    /// A restarted servo loop (simulation): the axes at rest at `axes_um`, where the
    /// drive of the process it replaces left them, instead of at the origin.
    pub fn resume_at(&mut self, axes_um: [f64; 2]) {
        self.stage.resume_at(axes_um);
    }
}

/// The simulated stage's parts reached through the loop that drives it:
/// `servo.axes[i].plant` is the stage's plant (the model planner puts an
/// identified model in its place).
impl<S: StageIo> ServoLoop<S> {
    /// The controller of a launch file's `[motion]` on the stage `stage`.
    pub fn with_stage(l: &Launch, stage: S) -> Self {
        let tick_s = l.tick_ns() as f64 * 1e-9;
        let m = &l.motion;
        // The feed-forward always inverts the corrected model: the printed one has no
        // steady velocity gain.
        let blend_ticks = (FF_BLEND_S / tick_s).round() as u64;
        let ff = if m.feedforward {
            AxisModel::eq12_corrected()
                .motor(tick_s)
                .map(|m| Feedforward::new(&m, blend_ticks))
        } else {
            None
        };
        // Enough history to look back over the vision delay and a few frames more.
        let len = (l.tau_ticks() + 4 * l.frame_ticks() + 64) as usize;
        let pi = || match m.pi_form {
            PiFormKind::Labview => Pi::labview(m.kp, m.ti_min, m.drive_limit_v),
            PiFormKind::Parallel => Pi::parallel(m.kp, m.ki_per_s, m.drive_limit_v),
        };
        let axis = || AxisControl {
            pi: pi(),
            ff,
            model: SmithModel::new(AxisModel::eq12_corrected().into(), len),
            dob: (m.dob_hz > 0.0).then(|| {
                Dob::new(
                    &AxisModel::eq12_corrected(),
                    m.dob_hz,
                    tick_s,
                    m.drive_limit_v,
                )
            }),
        };
        let max_age_ticks = if m.watchdog_age_ms > 0.0 {
            (m.watchdog_age_ms * 1e6 / l.tick_ns() as f64).round() as u64
        } else {
            l.tau_ticks() + 3 * l.frame_ticks()
        };
        Self {
            control: [axis(), axis()],
            stage,
            controller: m.controller,
            feedback: m.feedback,
            tick_s,
            tick_ns: l.tick_ns(),
            history: vec![[0.0; 2]; len.max(max_age_ticks as usize + 2)],
            enc_history: vec![[0.0; 2]; len.max(max_age_ticks as usize + 2)],
            machine_err: [(0.0, [0.0; 2]); MACHINE_ERR_N],
            machine_err_len: 0,
            meas: None,
            held_err: [0.0; 2],
            measurements: 0,
            rejected: 0,
            missed_ticks: 0,
            watchdog_ticks: 0,
            models_adopted: 0,
            rejected_models: 0,
            meas_generation: 0,
            stale_generation: 0,
            last_u: [0.0; 2],
            max_age_ticks,
            max_err_um: m.watchdog_max_err_um,
            predict_ticks: (m.watchdog_predict_ms * 1e6 / l.tick_ns() as f64).round() as u64,
            watch: Watch::Ok,
            hold: [0.0; 2],
            now_tick: 0,
            started_at: None,
            excite: crate::excite::Excitation::from_motion(m, tick_s),
        }
    }

    /// Latest measured position, um (None before the first).
    pub fn measured(&self) -> Option<[f64; 2]> {
        self.meas.map(|(p, _)| p)
    }

    /// The watchdog's state after the last tick.
    pub fn watch(&self) -> Watch {
        self.watch
    }

    /// Offer a measurement released to this tick (`tick` is the current tick). It is
    /// not acted on if flagged bad, not finite, from the future, older than the
    /// watchdog's age, or further than its range from what was commanded then.
    pub fn accept(&mut self, m: &Measurement, tick: u64) {
        let ok = m.is_ok() && m.pos_x_um.is_finite() && m.pos_y_um.is_finite();
        // A replaced vision process's late messages: once a newer generation has
        // spoken, the older one is not listened to.
        let g = m.stamp.generation as u64;
        if g < self.meas_generation {
            self.stale_generation += 1;
            return;
        }
        let exp_tick = m.stamp.t_ns / self.tick_ns;
        let age = tick.saturating_sub(exp_tick);
        let too_old = age > self.max_age_ticks || age as usize >= self.history.len();
        // Exposed before this loop started (a replacement's first measurements):
        // what was commanded then is not known here, so the error is not either.
        let before_start = exp_tick < *self.started_at.get_or_insert(tick);
        if !ok || too_old || before_start || exp_tick > tick {
            self.rejected += 1;
            return;
        }
        let p = [m.pos_x_um, m.pos_y_um];
        let cmd_then = self.history[(exp_tick as usize) % self.history.len()];
        let err = [cmd_then[0] - p[0], cmd_then[1] - p[1]];
        if err[0].hypot(err[1]) > self.max_err_um {
            self.rejected += 1;
            return;
        }
        self.held_err = err;
        self.meas = Some((p, exp_tick));
        self.measurements += 1;
        self.meas_generation = g;
        let enc = self.enc_history[(exp_tick as usize) % self.enc_history.len()];
        self.machine_err.rotate_right(1);
        self.machine_err[0] = (
            exp_tick as f64 * self.tick_s,
            [p[0] - enc[0], p[1] - enc[1]],
        );
        self.machine_err_len = (self.machine_err_len + 1).min(MACHINE_ERR_N);
    }

    /// The machine error (world minus axis), um, at time `t_s`: the least-squares
    /// line through the last measurements' errors, evaluated at `t_s` (the newest
    /// error alone while there are fewer than three).
    fn machine_error_at(&self, t_s: f64) -> [f64; 2] {
        let pts = &self.machine_err[..self.machine_err_len];
        if pts.len() < 3 {
            return pts.first().map_or([0.0; 2], |p| p.1);
        }
        let n = pts.len() as f64;
        let mt = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let stt: f64 = pts.iter().map(|p| (p.0 - mt).powi(2)).sum();
        let mut out = [0.0; 2];
        for (i, o) in out.iter_mut().enumerate() {
            let me = pts.iter().map(|p| p.1[i]).sum::<f64>() / n;
            let ste: f64 = pts.iter().map(|p| (p.0 - mt) * (p.1[i] - me)).sum();
            let slope = if stt > 0.0 { ste / stt } else { 0.0 };
            *o = me + slope * (t_s - mt);
        }
        out
    }

    /// Run tick `tick` with the desired motion `d`: read the stage
    /// ([`StageIo::sense`]), compute the drive commands, and hand them to the stage
    /// ([`StageIo::drive`]), which holds them over the next tick.
    pub fn tick(&mut self, tick: u64, d: &Desired) -> TickOut {
        self.now_tick = tick;
        self.started_at.get_or_insert(tick);
        let sample = self.stage.sense(tick);
        let enc = sample.axes_um;
        let cmd = [d.x_um, d.y_um];
        let len = self.history.len();
        self.history[(tick as usize) % len] = cmd;
        let vel = [d.vx_um_s, d.vy_um_s];
        let acc = [d.ax_um_s2, d.ay_um_s2];
        self.enc_history[(tick as usize) % len] = enc;
        let truth = self.stage.truth().map_or([f64::NAN; 2], |p| [p.0, p.1]);
        // The watchdog: how old is the newest measurement?
        let prev = self.watch;
        self.watch = match (self.feedback, self.meas) {
            (FeedbackKind::Encoder, _) | (_, None) => Watch::Ok,
            (FeedbackKind::Vision, Some((_, k))) => {
                let age = tick.saturating_sub(k);
                if age <= self.max_age_ticks {
                    Watch::Ok
                } else if age <= self.max_age_ticks + self.predict_ticks {
                    Watch::Predicting
                } else {
                    Watch::Holding
                }
            }
        };
        if self.watch == Watch::Holding && prev != Watch::Holding {
            self.hold = enc;
        }
        if self.watch != Watch::Ok {
            self.watchdog_ticks += 1;
        }
        // The dual loop's machine error: extrapolated while measurements are fresh,
        // the newest one held while the watchdog predicts.
        let machine = match (self.controller, self.watch) {
            (ControllerKind::Dual, Watch::Ok) => self.machine_error_at(tick as f64 * self.tick_s),
            (ControllerKind::Dual, _) => self.machine_err[0].1,
            _ => [0.0; 2],
        };
        let mut out = TickOut {
            cmd,
            truth,
            enc,
            t_ns: sample.t_ns,
            watch: self.watch as u32,
            ..TickOut::default()
        };
        let mut drive = [0.0; 2];
        let mut dist = [0.0; 2];
        for i in 0..2 {
            let axis = &mut self.control[i];
            let predicted = |axis: &AxisControl| match self.meas {
                Some((p, k)) => p[i] + 1e3 * (axis.model.output() - axis.model.output_at(k)),
                None => axis.model.output() * 1e3,
            };
            let err = match (self.feedback, self.watch) {
                (FeedbackKind::Encoder, _) => cmd[i] - enc[i],
                (FeedbackKind::Vision, Watch::Holding) => self.hold[i] - enc[i],
                (FeedbackKind::Vision, _) if self.controller == ControllerKind::Dual => {
                    cmd[i] - (enc[i] + machine[i])
                }
                (FeedbackKind::Vision, Watch::Ok) if self.controller == ControllerKind::Pi => {
                    self.held_err[i]
                }
                (FeedbackKind::Vision, _) if self.meas.is_none() => 0.0,
                (FeedbackKind::Vision, _) => cmd[i] - predicted(axis),
            };
            let ff = match (self.watch, axis.ff) {
                (Watch::Holding, _) | (_, None) => 0.0,
                (_, Some(f)) => f.drive_v(tick, vel[i] * 1e-3, acc[i] * 1e-3),
            };
            // The observer's cancellation joins the feed-forward inside the PI's
            // limit, so that its integral does not wind up when the drive
            // saturates.
            dist[i] = axis.dob.as_mut().map_or(0.0, |o| o.update(enc[i] * 1e-3));
            drive[i] = axis.pi.update(err * 1e-3, self.tick_s, ff - dist[i]);
            out.ctrl_err[i] = err;
        }
        // The test signal, on top of what the controller asks for while the loop
        // acts (not while it holds on the encoders).
        if self.excite.is_on() && self.watch != Watch::Holding {
            for (i, d) in drive.iter_mut().enumerate() {
                *d += self.excite.at(i, tick);
            }
        }
        // Out to the stage; what its drive realised is what the loop goes on from.
        let applied = self.stage.drive(drive);
        for (i, axis) in self.control.iter_mut().enumerate() {
            out.u[i] = applied[i];
            self.last_u[i] = applied[i];
            if let Some(o) = axis.dob.as_mut() {
                o.applied(applied[i]);
            }
            // What the nominal plant receives: the drive and the disturbance the
            // observer cancels.
            axis.model.step(applied[i] + dist[i]);
        }
        out
    }

    /// Adopt the identified model `m` for axis `i` (the modified Smith predictor):
    /// its predictor (which also carries the watchdog's prediction) and, when its
    /// poles are a motor's two real time constants, its feed-forward, blended in
    /// over [`FF_BLEND_S`]. Refused (and counted in `rejected_models`) unless the
    /// controller is `msp` and the model a stable integrating one: finite, a
    /// positive gain within [`KV_RANGE`] of the nominal, its other poles inside the
    /// unit circle, its mechanical time constant within [`TAU_RANGE`] of the
    /// nominal. A refused model changes nothing.
    pub fn adopt_model(
        &mut self,
        i: usize,
        m: AxisModel,
        version: u64,
    ) -> Result<(), ModelRefusal> {
        if self.controller != ControllerKind::Msp || i > 1 {
            return Err(ModelRefusal::NotUsed);
        }
        let motor = match Self::plausible(&m, self.tick_s) {
            Ok(m) => m,
            Err(r) => {
                self.rejected_models += 1;
                return Err(r);
            }
        };
        let axis = &mut self.control[i];
        axis.model.set_model(m, version);
        if let (Some(ff), Some(m)) = (axis.ff.as_mut(), motor) {
            ff.retarget(&m, self.now_tick);
        }
        self.models_adopted += 1;
        Ok(())
    }

    /// Whether an identified model is plausible, and the motor it describes when
    /// its poles are those of two real time constants (then it drives the
    /// feed-forward too).
    fn plausible(m: &AxisModel, tick_s: f64) -> Result<Option<MotorModel>, ModelRefusal> {
        if !m.b.iter().chain(&m.a).all(|v| v.is_finite()) {
            return Err(ModelRefusal::NotFinite);
        }
        if m.num_at_one() <= 0.0 {
            return Err(ModelRefusal::NoGain);
        }
        let Some((p1, p2)) = m
            .motor_poles()
            .filter(|(p1, p2)| p1.abs() < 1.0 && p2.abs() < 1.0)
        else {
            return Err(ModelRefusal::Unstable);
        };
        // The steady velocity gain against the nominal model's.
        let kv = m.num_at_one() / ((1.0 - p1) * (1.0 - p2));
        let nominal = AxisModel::eq12_corrected();
        let kv0 = nominal.motor_poles().map_or(kv, |(q1, q2)| {
            nominal.num_at_one() / ((1.0 - q1) * (1.0 - q2))
        });
        if !(kv0 / KV_RANGE..=kv0 * KV_RANGE).contains(&kv) {
            return Err(ModelRefusal::GainOutOfRange);
        }
        let motor = m.motor(tick_s);
        if let (Some(m), Some(m0)) = (motor, nominal.motor(tick_s)) {
            let t0 = m0.tau_mech_s;
            if !(t0 / TAU_RANGE..=t0 * TAU_RANGE).contains(&m.tau_mech_s) {
                return Err(ModelRefusal::TimeConstantOutOfRange);
            }
        }
        Ok(motor)
    }

    /// The loop was not run for `ticks` ticks (realtime mode, woken late, or the
    /// process stopped): the stage moves on under the drive commands held from the
    /// last tick, as a real one would, for at most [`DRIVE_WATCHDOG_TICKS`]; then
    /// the drive's own watchdog zeroes its command and the axis brakes to rest
    /// ([`StageIo::skipped`]). The predictor models follow the same drive.
    pub fn coast(&mut self, ticks: u64) {
        for (axis, &u) in self.control.iter_mut().zip(&self.last_u) {
            let dist = axis.dob.as_mut().map_or(0.0, |o| {
                o.restart_history();
                o.estimate()
            });
            for k in 0..ticks {
                let held = if k < DRIVE_WATCHDOG_TICKS { u } else { 0.0 };
                axis.model
                    .step(held + if k < DRIVE_WATCHDOG_TICKS { dist } else { 0.0 });
            }
        }
        self.stage.skipped(ticks);
        if ticks > DRIVE_WATCHDOG_TICKS {
            self.last_u = [0.0; 2];
        }
        self.missed_ticks += ticks;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pixelstage_interfaces::launch::PlantKind;
    use pixelstage_interfaces::msg::{status, Stamp};

    /// Close the loop in process with an ideal sensor delayed by tau.
    fn step_run(l: &Launch, step_um: f64, secs: f64) -> Vec<TickOut> {
        step_run_until(l, step_um, secs, u64::MAX)
    }

    /// [`step_run`] with the sensor going silent from tick `silent_from`.
    fn step_run_until(l: &Launch, step_um: f64, secs: f64, silent_from: u64) -> Vec<TickOut> {
        let d = Desired {
            x_um: step_um,
            ..Desired::default()
        };
        run_to(l, d, secs, silent_from)
    }

    /// Hold the desired position `d` from t = 0 for `secs`; the sensor (the true
    /// world position, delayed by tau, every frame) goes silent from `silent_from`.
    fn run_to(l: &Launch, d: Desired, secs: f64, silent_from: u64) -> Vec<TickOut> {
        run_path(l, |_| d, secs, silent_from)
    }

    /// [`run_to`] along the desired motion `path(tick)`.
    fn run_path(
        l: &Launch,
        path: impl Fn(u64) -> Desired,
        secs: f64,
        silent_from: u64,
    ) -> Vec<TickOut> {
        let mut s = ServoLoop::from_launch(l).unwrap();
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
            let o = s.tick(k, &path(k));
            if k % frame == 0 && k < silent_from {
                let m = Measurement {
                    stamp: Stamp {
                        t_ns: k * 1_000_000,
                        ..Stamp::default()
                    },
                    pos_x_um: o.truth[0],
                    pos_y_um: o.truth[1],
                    status: status::OK.code(),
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

    fn msp_loop() -> ServoLoop {
        let mut l = launch();
        l.motion.controller = ControllerKind::Msp;
        l.motion.dob_hz = 0.0;
        ServoLoop::from_launch(&l).unwrap()
    }

    /// The largest radial error |command - truth| over ticks `from..` of a 1 mm/s
    /// ramp along x, and of a 0.5 Hz sine of 0.5 mm along y (feed-forward on), um.
    fn path_error(l: &Launch, secs: f64, from: u64) -> f64 {
        scaled_path_error(l, secs, from, 1.0)
    }

    /// [`path_error`] with the path's size and speeds scaled by `s`.
    fn scaled_path_error(l: &Launch, secs: f64, from: u64, s: f64) -> f64 {
        let w = std::f64::consts::PI;
        let path = |k: u64| {
            let t = k as f64 * 1e-3;
            Desired {
                x_um: s * 1000.0 * t,
                vx_um_s: s * 1000.0,
                y_um: s * 500.0 * (w * t).sin(),
                vy_um_s: s * 500.0 * w * (w * t).cos(),
                ay_um_s2: -s * 500.0 * w * w * (w * t).sin(),
                ..Desired::default()
            }
        };
        run_path(l, path, secs, u64::MAX)
            .iter()
            .skip(from as usize)
            .map(|o| (o.cmd[0] - o.truth[0]).hypot(o.cmd[1] - o.truth[1]))
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_disturbance_observer_makes_plants_unlike_the_model_track_like_it() {
        type Edit = fn(&mut Launch);
        let cases: [(&str, Edit); 5] = [
            ("nominal", |_| {}),
            ("gain 0.7", |l| l.motion.plant_gain = 0.7),
            ("gain 1.4", |l| l.motion.plant_gain = 1.4),
            ("dc motor with friction", |l| {
                l.motion.plant = PlantKind::Dcmotor
            }),
            ("mass doubled at 1.5 s", |l| l.motion.inertia_step_s = 1.5),
        ];
        // Like the nominal plant: within half a micrometre of its error, and a
        // fifth or less of the error without the observer.
        let mut nominal = f64::NAN;
        for (name, set) in cases {
            let mut l = launch();
            set(&mut l);
            l.motion.dob_hz = 0.0;
            let without = path_error(&l, 3.0, 2000);
            l.motion.dob_hz = 40.0;
            let with = path_error(&l, 3.0, 2000);
            eprintln!("{name}: {without:.3} um without the observer, {with:.3} um with it");
            if name == "nominal" {
                nominal = without;
                assert!(with < without + 0.1, "{with} vs {without} um");
                continue;
            }
            assert!(with < nominal + 0.5, "{name}: {with} um, nominal {nominal}");
            assert!(with < 0.2 * without, "{name}: {with} vs {without} um");
        }
    }

    #[test]
    fn the_observer_keeps_the_loop_stable_far_beyond_the_plants_of_the_bench() {
        // The 40 Hz observer with the paper's PI on the sine-and-ramp path at a
        // fifth of its size (so that a weak plant's drive stays off its limit):
        // plant gains from a quarter to five times the model's and moving masses
        // from a quarter to four times (the bench spans 0.7-1.4 and 2) track
        // within 1.5 um (the nominal plant: 0.3 um; a quarter of its gain, the
        // slowest to cancel: 1.3 um). At six times the mass the inner loop rings.
        let run = |gain: f64, mass: f64| {
            let mut l = launch();
            l.motion.dob_hz = 40.0;
            l.motion.plant_gain = gain;
            l.motion.inertia_step_s = 1e-3;
            l.motion.inertia_factor = mass;
            scaled_path_error(&l, 3.0, 2000, 0.2)
        };
        for (g, m) in [
            (0.25, 1.0),
            (0.5, 1.0),
            (2.0, 1.0),
            (3.0, 1.0),
            (5.0, 1.0),
            (1.0, 0.25),
            (1.0, 0.5),
            (1.0, 2.0),
            (1.0, 4.0),
        ] {
            let e = run(g, m);
            assert!(e < 1.5, "gain {g}, mass x{m}: {e} um");
        }
    }

    #[test]
    fn the_default_removes_a_constant_velocity_error_within_a_fraction_of_a_second() {
        // A ramp to 1 mm/s (20 mm/s^2, the default path's acceleration, for 50 ms)
        // on the plant 0.7 times the model (the default launch file: the paper's PI
        // and the 40 Hz observer): the error is under a micrometre for good within
        // 0.3 s. Without the observer the PI's integral (0.5 min) leaves a lag of
        // about 0.2 mm for the whole run.
        let ramp = |k: u64| {
            let t = k as f64 * 1e-3;
            let (acc, t1) = (20_000.0, 0.05);
            if t < t1 {
                Desired {
                    x_um: 0.5 * acc * t * t,
                    vx_um_s: acc * t,
                    ax_um_s2: acc,
                    ..Desired::default()
                }
            } else {
                Desired {
                    x_um: 0.5 * acc * t1 * t1 + acc * t1 * (t - t1),
                    vx_um_s: acc * t1,
                    ..Desired::default()
                }
            }
        };
        let settle = |dob: f64| {
            let mut l = launch();
            assert_eq!(l.motion.dob_hz, 40.0, "the default");
            l.motion.dob_hz = dob;
            l.motion.plant_gain = 0.7;
            let out = run_path(&l, ramp, 3.0, u64::MAX);
            let err = |o: &TickOut| (o.cmd[0] - o.truth[0]).hypot(o.cmd[1] - o.truth[1]);
            let last_over = out.iter().rposition(|o| err(o) >= 1.0);
            (
                last_over.map_or(0.0, |k| (k + 1) as f64 * 1e-3),
                err(out.last().unwrap()),
            )
        };
        let (with, end) = settle(40.0);
        assert!(
            with < 0.3 && end < 1.0,
            "settled after {with} s, {end} um at the end"
        );
        let (_, lag) = settle(0.0);
        assert!(lag > 100.0, "without the observer: {lag} um at the end");
    }

    #[test]
    fn a_servo_loop_stopped_for_long_leaves_its_axis_braked_not_driven() {
        // Full drive, then the loop is not run for a second (SIGSTOP): the drive's
        // watchdog zeroes the command after 10 ms and the axis stops near where it
        // was, instead of running on under 12 V for the whole second.
        let l = launch();
        let mut s = ServoLoop::from_launch(&l).unwrap();
        let at_rest = s.plant_states();
        assert!(s.resume_state(at_rest, [12.0, 0.0]));
        let x0 = s.stage.axis_um()[0];
        s.coast(1000);
        let moved = s.stage.axis_um()[0] - x0;
        assert!(moved > 0.0 && moved < 300.0, "moved {moved} um");
        assert_eq!(s.last_u, [0.0; 2]);
        assert_eq!(s.stage.held_v(), [0.0; 2]);
        let v = s.stage.axes[0].plant.velocity_mm_s();
        assert!(v.abs() < 1e-3, "still moving at {v} mm/s");
        assert_eq!(s.missed_ticks, 1000);
    }

    #[test]
    fn a_stale_setpoint_is_extrapolated_briefly_then_held() {
        let sp = Setpoint {
            end_ns: 10_000_000,
            x_um: 0.0,
            vx_um_s: 1000.0,
            end_x_um: 10.0,
            end_vx_um_s: 1000.0,
            ..Setpoint::default()
        };
        // Past twice the segment: constant velocity from its end...
        let d = Desired::from_setpoint(&sp, 50_000_000);
        assert!((d.x_um - 50.0).abs() < 1e-9 && d.vx_um_s == 1000.0, "{d:?}");
        // ... for SETPOINT_COAST_S, then held where that left it.
        for t in [210_000_000, 1_000_000_000, u64::MAX / 2] {
            let d = Desired::from_setpoint(&sp, t);
            assert!(
                (d.x_um - 210.0).abs() < 1e-9 && d.vx_um_s == 0.0,
                "{t}: {d:?}"
            );
        }
    }

    #[test]
    fn the_observer_sees_a_known_input_disturbance_and_survives_bad_readings() {
        // The nominal plant with 0.5 V added to its input: the estimate converges to
        // it; a NaN reading leaves the estimate as it was.
        let g = AxisModel::eq12_corrected();
        let mut plant = crate::plant::Tf3::from(g);
        let mut o = Dob::new(&g, 20.0, 1e-3, 12.0);
        for k in 0..400 {
            let est = o.update(plant.output());
            let u = 0.3 * (k as f64 * 0.01).sin();
            o.applied(u);
            plant.step(u + 0.5);
            if k > 300 {
                assert!((est - 0.5).abs() < 1e-3, "tick {k}: {est}");
            }
        }
        let before = o.estimate();
        o.update(f64::NAN);
        assert_eq!(o.estimate(), before);
        // Bounded by the drive limit whatever the readings say.
        let mut o = Dob::new(&g, 20.0, 1e-3, 12.0);
        for k in 0..100 {
            o.update(k as f64 * 1e3);
            o.applied(0.0);
        }
        assert!(o.estimate().abs() <= 12.0);
    }

    #[test]
    fn an_adopted_model_moves_the_feed_forward_without_a_step() {
        let mut s = msp_loop();
        let nominal = AxisModel::eq12_corrected();
        let before = s.control[0].ff.unwrap();
        // The plant is 1.27 times the model: its identified numerator is.
        s.now_tick = 1000;
        assert_eq!(s.adopt_model(0, nominal.with_gain(1.27), 1), Ok(()));
        let ff = s.control[0].ff.unwrap();
        let (g0, g1) = (before.gains(0), ff.gains(u64::MAX));
        // The new velocity gain is the old over 1.27; the other axis is untouched.
        assert!(
            (g1[0] * 1.27 / g0[0] - 1.0).abs() < 1e-9,
            "{g0:?} -> {g1:?}"
        );
        assert_eq!(s.control[1].ff.unwrap().gains(5000), g0);
        // At 1 mm/s, no tick's feed-forward differs from the last by more than the
        // change spread evenly over the blend, and the blend ends at the new gain.
        let blend = (FF_BLEND_S / 1e-3).round() as u64;
        let step = (g0[0] - g1[0]).abs() / blend as f64;
        let drive = |k: u64| ff.drive_v(k, 1.0, 0.0);
        assert_eq!(drive(999), g0[0]);
        for k in 1000..1000 + blend + 10 {
            assert!(
                (drive(k + 1) - drive(k)).abs() <= step * (1.0 + 1e-9),
                "tick {k}"
            );
        }
        assert_eq!(drive(1000 + blend), g1[0]);
        // A second model mid-blend starts from where the gains are: still no step.
        s.now_tick = 1000 + blend / 2;
        let mid = s.control[0].ff.unwrap().drive_v(s.now_tick, 1.0, 0.0);
        assert_eq!(s.adopt_model(0, nominal, 2), Ok(()));
        let again = s.control[0].ff.unwrap().drive_v(s.now_tick, 1.0, 0.0);
        assert_eq!(mid, again);
        assert_eq!(s.models_adopted, 2);
    }

    #[test]
    fn implausible_models_are_refused_with_their_reason_and_change_nothing() {
        let nominal = AxisModel::eq12_corrected();
        let (b, a) = (nominal.b, nominal.a);
        let mut nan = b;
        nan[1] = f64::NAN;
        // A pole at z = 1.05 beside the integrator: (z - 1)(z - 1.05)(z - 0.5).
        let unstable_a = [-2.55, 2.075, -0.525];
        // A mechanical pole at z = 0.999 (a 1 s time constant; nominal 23 ms):
        // (z - 1)(z - 0.999)(z - 0.5).
        let slow_a = [-2.499, 1.9985, -0.4995];
        let cases: [([f64; 3], [f64; 3], ModelRefusal); 6] = [
            (nan, a, ModelRefusal::NotFinite),
            ([0.0; 3], a, ModelRefusal::NoGain),
            (b.map(|v| -v), a, ModelRefusal::NoGain),
            (b, unstable_a, ModelRefusal::Unstable),
            (b.map(|v| v * 10.0), a, ModelRefusal::GainOutOfRange),
            (
                b.map(|v| v * 0.04),
                slow_a,
                ModelRefusal::TimeConstantOutOfRange,
            ),
        ];
        for (b, a, why) in cases {
            let mut s = msp_loop();
            let (ff, out) = (s.control[0].ff, s.control[0].model.output());
            assert_eq!(
                s.adopt_model(0, AxisModel::new(b, a), 1),
                Err(why),
                "{b:?} {a:?}"
            );
            assert_eq!((s.models_adopted, s.rejected_models), (0, 1));
            assert_eq!(s.control[0].ff, ff);
            assert_eq!(s.control[0].model.version, 0);
            assert_eq!(s.control[0].model.output(), out);
        }
        // Only the modified Smith predictor takes models, and not for a third axis.
        let mut pi = ServoLoop::from_launch(&launch()).unwrap();
        assert_eq!(pi.adopt_model(0, nominal, 1), Err(ModelRefusal::NotUsed));
        assert_eq!(
            msp_loop().adopt_model(2, nominal, 1),
            Err(ModelRefusal::NotUsed)
        );
        assert_eq!(pi.rejected_models, 0);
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
        let mut s = ServoLoop::from_launch(&launch()).unwrap();
        let bad = Measurement {
            status: status::NOT_FOUND.code(),
            ..Measurement::default()
        };
        s.accept(&bad, 10);
        let future = Measurement {
            stamp: Stamp {
                t_ns: 50_000_000,
                ..Stamp::default()
            },
            status: status::OK.code(),
            ..Measurement::default()
        };
        s.accept(&future, 10);
        assert_eq!((s.measurements, s.rejected), (0, 2));
        assert!(s.measured().is_none());
    }

    #[test]
    fn vision_feedback_removes_the_machine_errors_encoder_feedback_leaves() {
        // A 1 mm move in y on a machine with 100 urad squareness, 5 um straightness
        // and 1 um/s thermal drift: the encoders put the axes where commanded and the
        // LCD is off by the machine errors; the camera sees the LCD, and the loop puts
        // it where commanded.
        let mut l = launch();
        l.stage.squareness_urad = 100.0;
        l.stage.straightness_y_um = 5.0;
        l.stage.thermal_um_per_s = [1.0, 0.5];
        let run = |l: &Launch| {
            let d = Desired {
                y_um: 1000.0,
                ..Desired::default()
            };
            *run_to(l, d, 6.0, u64::MAX).last().unwrap()
        };
        let v = run(&l);
        let v0 = run(&launch());
        l.motion.feedback = FeedbackKind::Encoder;
        let e = run(&l);
        let err = |o: &TickOut| (o.truth[0] - o.cmd[0]).hypot(o.truth[1] - o.cmd[1]);
        // Encoder: 0.1 um of squareness + 5 sin(2 pi 1000/4000) um of straightness
        // + 6 um and 3 um of drift.
        assert!(err(&e) > 8.0, "encoder feedback error {} um", err(&e));
        // Vision: where the same loop on a perfect machine is (the PI's slow integral
        // tail is the same in both), within a micrometre.
        let d = (v.truth[0] - v0.truth[0]).hypot(v.truth[1] - v0.truth[1]);
        assert!(
            d < 1.0,
            "vision feedback: {d} um from the perfect machine's run"
        );
        // The dual loop (encoders inside, the camera's machine error added) with a
        // stiff gain ends on the command itself.
        l.motion.feedback = FeedbackKind::Vision;
        l.motion.controller = ControllerKind::Dual;
        l.motion.kp = 50.0;
        let dual = run(&l);
        assert!(err(&dual) < 0.3, "dual loop error {} um", err(&dual));
    }

    #[test]
    fn watchdog_predicts_then_holds_when_measurements_stop() {
        let mut l = launch();
        l.motion.controller = ControllerKind::Smith;
        l.motion.kp = 16.0;
        // The sensor goes silent at 3 s while the command moves on.
        let out = step_run_until(&l, 1000.0, 4.0, 3000);
        let watch = |k: usize| out[k].watch;
        assert_eq!(watch(2900), Watch::Ok as u32);
        // Age limit: tau (100 ms) + 3 frames (60 ms) after the last measurement
        // (exposed at 2980 ms, released at 3080 ms), then 200 ms on the predictor.
        assert_eq!(watch(3200), Watch::Predicting as u32);
        assert_eq!(watch(3500), Watch::Holding as u32);
        // Holding: the axes stay where they were.
        let held = out[3500].enc;
        let end = out.last().unwrap().enc;
        assert!((held[0] - end[0]).abs() < 1.0, "{held:?} -> {end:?}");
    }

    #[test]
    fn out_of_range_measurements_are_not_acted_on() {
        let mut s = ServoLoop::from_launch(&launch()).unwrap();
        s.tick(0, &Desired::default());
        let far = Measurement {
            stamp: Stamp::default(),
            pos_x_um: 5000.0,
            status: status::OK.code(),
            ..Measurement::default()
        };
        s.accept(&far, 1);
        assert_eq!((s.measurements, s.rejected), (0, 1));
    }

    #[test]
    fn smith_predictor_in_the_loop_settles_faster_than_the_pi() {
        let mut l = launch();
        l.motion.feedforward = false;
        let settle = |out: &[TickOut]| {
            out.iter()
                .rposition(|o| (o.truth[0] - 1000.0).abs() > 50.0)
                .unwrap_or(0)
        };
        let pi = step_run(&l, 1000.0, 4.0);
        l.motion.controller = ControllerKind::Smith;
        l.motion.kp = 16.0;
        let sp = step_run(&l, 1000.0, 4.0);
        assert!(
            settle(&sp) * 2 < settle(&pi),
            "Smith {} ms, PI {} ms to the 5 % band",
            settle(&sp),
            settle(&pi)
        );
    }

    #[test]
    fn dc_motor_plant_closes_the_same_loop() {
        let mut l = launch();
        l.motion.plant = PlantKind::Dcmotor;
        let out = step_run(&l, 1000.0, 4.0);
        let end = out.last().unwrap().truth[0];
        assert!((end - 1000.0).abs() < 20.0, "{end}");
    }

    #[global_allocator]
    static COUNTING: pixelstage_node::alloc_count::Counting =
        pixelstage_node::alloc_count::Counting;

    #[test]
    fn ticks_do_not_allocate() {
        for controller in [
            ControllerKind::Pi,
            ControllerKind::Smith,
            ControllerKind::Msp,
            ControllerKind::Dual,
        ] {
            let mut l = launch();
            l.motion.controller = controller;
            l.motion.plant = PlantKind::Dcmotor;
            let mut s = ServoLoop::from_launch(&l).unwrap();
            let m = Measurement {
                status: status::OK.code(),
                ..Measurement::default()
            };
            let before = pixelstage_node::alloc_count::count();
            for k in 0..5000u64 {
                if k % 20 == 0 {
                    s.accept(&m, k);
                }
                let d = Desired {
                    x_um: k as f64,
                    vx_um_s: 1000.0,
                    ..Desired::default()
                };
                s.tick(k, &d);
            }
            s.coast(3);
            let _ = s.adopt_model(0, AxisModel::eq12_corrected(), 1);
            let after = pixelstage_node::alloc_count::count();
            assert_eq!(after - before, 0, "{controller:?}: allocations in the loop");
        }
    }

    #[test]
    fn a_part_of_the_stage_that_cannot_be_built_is_an_error_naming_its_field() {
        // Values the launch validation refuses; built by hand, they must not give
        // an ideal part in its place.
        let err = |l: &Launch| match ServoLoop::from_launch(l) {
            Ok(_) => String::new(),
            Err(e) => e.to_string(),
        };
        let mut l = launch();
        l.motion.drive_limit_v = -1.0;
        assert!(err(&l).contains("motion.drive_limit_v = -1"), "{}", err(&l));
        let mut l = launch();
        l.motion.encoder_counts_per_mm = f64::INFINITY;
        assert!(
            err(&l).contains("motion.encoder_counts_per_mm = inf"),
            "{}",
            err(&l)
        );
        assert!(ServoLoop::from_launch(&launch()).is_ok());
    }
}
