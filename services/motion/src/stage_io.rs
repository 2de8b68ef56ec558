//! The seam between the servo loop and the stage it drives: drive commands out,
//! encoder readings and their time in (docs/stage-io.md).
//!
//! [`crate::servo::ServoLoop`] is the controller side only; every tick it calls
//! [`StageIo::sense`], computes the drive commands from that reading, and hands them
//! to [`StageIo::drive`]. [`SimStage`] is the one implementation there is: the
//! simulated plants, H-bridge, encoders and machine errors, and the true pose the
//! camera renders. A real drive would be a second implementation of [`StageIo`]; it
//! needs only [`StageIo::sense`] and [`StageIo::drive`] (none exists here).

use pixelstage_interfaces::launch::{Launch, PlantKind};

use crate::dcmotor::{DcMotor, DcMotorParams, Encoder, HBridge};
use crate::plant::{AxisPlant, PlantState, Tf3};
use crate::servo::DRIVE_WATCHDOG_TICKS;
use crate::stage::MachineErrors;

/// A pose of the LCD in the world (the camera's frame): x um, y um, theta rad.
pub type Pose = (f64, f64, f64);

/// What the stage reports at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// When the reading was latched, ns, on the run's time base.
    pub t_ns: u64,
    /// Each axis's position as its encoder reads it, um: the counter value times the
    /// length of one count (the exact position if the encoder is ideal).
    pub axes_um: [f64; 2],
}

/// The stage as the servo loop sees it. Per tick, in this order: [`Self::sense`],
/// then [`Self::drive`]. A real drive implements those two; the provided methods
/// are for a simulation and do nothing (or know nothing) for real hardware.
pub trait StageIo {
    /// Latch the inputs of tick `tick` of the loop's schedule (`t = tick * tick_ns`):
    /// each axis's encoder reading, um, and the time it was latched, ns.
    fn sense(&mut self, tick: u64) -> Sample;

    /// Put out the drive commands `u_v` (V per axis, as the controller computed
    /// them) and hold them until the next tick's. Returns the voltage the drive
    /// realises for each (its supply limit and PWM resolution applied), which the
    /// loop's predictor and observer take as the stage's input: a drive that
    /// realises the command exactly returns `u_v`.
    fn drive(&mut self, u_v: [f64; 2]) -> [f64; 2];

    /// The loop missed `ticks` ticks (woken late, or its process replaced). A real
    /// stage has moved on by itself meanwhile, its drive holding the last command
    /// for [`DRIVE_WATCHDOG_TICKS`] and then putting out 0 V: nothing to do here (the
    /// default). A simulation steps its plants through them.
    fn skipped(&mut self, ticks: u64) {
        let _ = ticks;
    }

    /// The true pose of the LCD at the last [`Self::sense`]: known only to a
    /// simulation (telemetry's `true_*` columns). None, the default, for a real
    /// stage: the camera is the only thing that sees the LCD.
    fn truth(&self) -> Option<Pose> {
        None
    }
}

/// One simulated axis.
#[derive(Debug)]
pub struct SimAxis {
    /// The plant (position in mm, input in V).
    pub plant: Box<dyn AxisPlant>,
}

/// The simulated stage: an [`AxisPlant`] per axis (Eq. 12 corrected or printed, or
/// the DC motor), the PWM H-bridge, the encoders, the machine errors between the
/// axes and the LCD, a change of the moving mass, and the true pose.
#[derive(Debug)]
pub struct SimStage {
    /// X and Y.
    pub axes: [SimAxis; 2],
    /// The plants against the controllers' model (`motion.plant_gain`).
    plant_gain: f64,
    errors: MachineErrors,
    bridge: Option<HBridge>,
    encoder: Option<Encoder>,
    tick_s: f64,
    tick_ns: u64,
    /// The tick at which the moving mass changes, and by what factor.
    inertia_step: Option<(u64, f64)>,
    /// The drive commands held since the last tick, V (what the bridge put out).
    held_v: [f64; 2],
    /// The tick of the last [`StageIo::sense`] (the plants' state belongs to it
    /// until [`StageIo::drive`] steps them to the next).
    now_tick: u64,
    /// The true pose at the last [`StageIo::sense`].
    sensed: Pose,
}

impl SimStage {
    /// The stage of a launch file's `[motion]` (plant, H-bridge, encoders, plant
    /// gain, inertia step) and `[stage]` (machine errors). A part that cannot be
    /// built as configured is an error naming its field, never replaced by an ideal
    /// one (`0` for `pwm_counts` and `encoder_counts_per_mm` asks for the ideal part).
    pub fn from_launch(l: &Launch) -> anyhow::Result<Self> {
        let tick_s = l.tick_ns() as f64 * 1e-9;
        let m = &l.motion;
        let dc = match m.plant {
            PlantKind::Dcmotor => Some(
                DcMotor::new(DcMotorParams::matching_eq12().with_default_friction())
                    .map_err(|e| anyhow::anyhow!("motion.plant = \"dcmotor\": {e}"))?,
            ),
            _ => None,
        };
        let plant = || -> Box<dyn AxisPlant> {
            match (m.plant, &dc) {
                (PlantKind::Printed, _) => Box::new(Tf3::eq12_printed()),
                (PlantKind::Dcmotor, Some(d)) => Box::new(d.clone()),
                _ => Box::new(Tf3::eq12_corrected()),
            }
        };
        let bridge = if m.pwm_counts > 0 {
            // Dithered over the PWM periods of a tick: that many more levels.
            let levels = m.pwm_counts.saturating_mul(m.pwm_periods_per_tick.max(1));
            Some(HBridge::new(m.drive_limit_v, levels).map_err(|e| {
                anyhow::anyhow!(
                    "motion.drive_limit_v = {}, pwm_counts = {}: no H-bridge: {e}",
                    m.drive_limit_v,
                    m.pwm_counts
                )
            })?)
        } else {
            None
        };
        // 0 is the ideal encoder; anything else (negative, NaN) must make one.
        let encoder = if m.encoder_counts_per_mm != 0.0 {
            Some(Encoder::new(m.encoder_counts_per_mm).map_err(|e| {
                anyhow::anyhow!(
                    "motion.encoder_counts_per_mm = {}: no encoder: {e}",
                    m.encoder_counts_per_mm
                )
            })?)
        } else {
            None
        };
        if !(m.plant_gain.is_finite() && m.plant_gain > 0.0) {
            anyhow::bail!(
                "motion.plant_gain = {}: the plant's gain must be finite and > 0",
                m.plant_gain
            );
        }
        let axes = [SimAxis { plant: plant() }, SimAxis { plant: plant() }];
        let inertia_step = if m.inertia_step_s != 0.0 {
            if !(m.inertia_step_s.is_finite() && m.inertia_step_s > 0.0) {
                anyhow::bail!(
                    "motion.inertia_step_s = {}: must be 0 (never) or a time > 0",
                    m.inertia_step_s
                );
            }
            // The change must be one the plant can make, or it would silently not
            // happen.
            if !plant().scale_inertia(m.inertia_factor, tick_s) {
                anyhow::bail!(
                    "motion.inertia_factor = {}, inertia_step_s = {}: the {:?} plant cannot \
                     change its moving mass by it",
                    m.inertia_factor,
                    m.inertia_step_s,
                    m.plant
                );
            }
            Some(((m.inertia_step_s / tick_s).round() as u64, m.inertia_factor))
        } else {
            None
        };
        let errors = Self::machine_errors(l)?;
        let mut s = Self {
            axes,
            plant_gain: m.plant_gain,
            errors,
            bridge,
            encoder,
            tick_s,
            tick_ns: l.tick_ns(),
            inertia_step,
            held_v: [0.0; 2],
            now_tick: 0,
            sensed: (0.0, 0.0, 0.0),
        };
        s.sensed = s.errors.pose(s.axis_um(), 0.0);
        Ok(s)
    }

    /// The machine errors of `[stage]`: finite, with a positive straightness period,
    /// or an error naming the field.
    fn machine_errors(l: &Launch) -> anyhow::Result<MachineErrors> {
        let st = &l.stage;
        for (k, v) in [
            ("squareness_urad", st.squareness_urad),
            ("straightness_x_um", st.straightness_x_um),
            ("straightness_y_um", st.straightness_y_um),
            ("scale_x_ppm", st.scale_x_ppm),
            ("scale_y_ppm", st.scale_y_ppm),
            ("thermal_um_per_s[0]", st.thermal_um_per_s[0]),
            ("thermal_um_per_s[1]", st.thermal_um_per_s[1]),
            ("yaw_urad_per_mm", st.yaw_urad_per_mm),
        ] {
            if !v.is_finite() {
                anyhow::bail!("stage.{k} = {v}: a machine error must be finite");
            }
        }
        if !(st.straightness_period_mm.is_finite() && st.straightness_period_mm > 0.0) {
            anyhow::bail!(
                "stage.straightness_period_mm = {}: must be finite and > 0",
                st.straightness_period_mm
            );
        }
        Ok(MachineErrors::from_section(st))
    }

    /// Axis positions now (the plants' true positions, not the encoders'), um.
    pub fn axis_um(&self) -> [f64; 2] {
        [
            self.axes[0].plant.position_mm() * 1000.0,
            self.axes[1].plant.position_mm() * 1000.0,
        ]
    }

    fn read_encoders(&self, q: [f64; 2]) -> [f64; 2] {
        match &self.encoder {
            Some(e) => q.map(|v| e.read(v * 1e-3) * 1e3),
            None => q,
        }
    }

    /// Encoder readings now (after the last tick's step), um.
    pub fn encoders_now(&self) -> [f64; 2] {
        self.read_encoders(self.axis_um())
    }

    /// True world pose of the LCD now, after the last tick's step (valid at the
    /// start of the next tick): what the camera renders.
    pub fn truth_now(&self) -> Pose {
        let t = (self.now_tick + 1) as f64 * self.tick_s;
        self.errors.pose(self.axis_um(), t)
    }

    /// The drive commands held since the last tick, V.
    pub fn held_v(&self) -> [f64; 2] {
        self.held_v
    }

    /// Each axis's plant state, for [`SimStage::resume_state`].
    pub fn plant_states(&self) -> [f64; 10] {
        let (a, b) = (self.axes[0].plant.state(), self.axes[1].plant.state());
        std::array::from_fn(|i| if i < 5 { a[i] } else { b[i - 5] })
    }

    /// Continue another simulation's motion: the plants from the states `s`
    /// ([`SimStage::plant_states`]) under the drive commands `u_v` it held last.
    /// False (nothing changed) if a value is not finite.
    pub fn resume_state(&mut self, s: [f64; 10], u_v: [f64; 2]) -> bool {
        if !(s.iter().chain(&u_v).all(|v| v.is_finite())) {
            return false;
        }
        for (i, axis) in self.axes.iter_mut().enumerate() {
            let st: PlantState = std::array::from_fn(|k| s[5 * i + k]);
            axis.plant.set_state(st);
        }
        self.held_v = u_v;
        true
    }

    /// The axes at rest at `axes_um` (where a drive holding them left them) instead
    /// of at the origin.
    pub fn resume_at(&mut self, axes_um: [f64; 2]) {
        for (axis, um) in self.axes.iter_mut().zip(axes_um) {
            axis.plant.place_at_rest(um * 1e-3);
        }
    }
}

impl StageIo for SimStage {
    fn sense(&mut self, tick: u64) -> Sample {
        self.now_tick = tick;
        if let Some((at, factor)) = self.inertia_step {
            if tick >= at {
                for axis in &mut self.axes {
                    axis.plant.scale_inertia(factor, self.tick_s);
                }
                self.inertia_step = None;
            }
        }
        let q = self.axis_um();
        self.sensed = self.errors.pose(q, tick as f64 * self.tick_s);
        Sample {
            t_ns: tick.saturating_mul(self.tick_ns),
            axes_um: self.read_encoders(q),
        }
    }

    fn drive(&mut self, u_v: [f64; 2]) -> [f64; 2] {
        let applied = u_v.map(|u| self.bridge.map_or(u, |b| b.apply(u)));
        for (axis, &u) in self.axes.iter_mut().zip(&applied) {
            axis.plant.step(u * self.plant_gain, self.tick_s);
        }
        self.held_v = applied;
        applied
    }

    fn skipped(&mut self, ticks: u64) {
        for (axis, &u) in self.axes.iter_mut().zip(&self.held_v) {
            for k in 0..ticks {
                let held = if k < DRIVE_WATCHDOG_TICKS { u } else { 0.0 };
                axis.plant.step(held * self.plant_gain, self.tick_s);
            }
        }
        if ticks > DRIVE_WATCHDOG_TICKS {
            self.held_v = [0.0; 2];
        }
    }

    fn truth(&self) -> Option<Pose> {
        Some(self.sensed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::{Desired, ServoLoop};
    use pixelstage_interfaces::launch::{ControllerKind, FeedbackKind};

    fn launch() -> Launch {
        Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap()
    }

    /// What the fake stage was asked, in order.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Call {
        /// The tick, and the reading given for it, um.
        Sense(u64, [f64; 2]),
        Drive([f64; 2]),
    }

    /// A stage that is only an integrator per axis (`dx/dt = K u`), read exactly,
    /// with a drive that clips at `limit_v` and a clock of its own offset from the
    /// loop's: the two methods a real drive provides, and nothing else.
    #[derive(Debug)]
    struct Integrator {
        x_mm: [f64; 2],
        limit_v: f64,
        t0_ns: u64,
        calls: Vec<Call>,
    }

    const K_MM_S_PER_V: f64 = 10.0;

    impl StageIo for Integrator {
        fn sense(&mut self, tick: u64) -> Sample {
            let axes_um = self.x_mm.map(|x| x * 1e3);
            self.calls.push(Call::Sense(tick, axes_um));
            Sample {
                t_ns: self.t0_ns + tick * 1_000_000,
                axes_um,
            }
        }

        fn drive(&mut self, u_v: [f64; 2]) -> [f64; 2] {
            self.calls.push(Call::Drive(u_v));
            let out = u_v.map(|u| u.clamp(-self.limit_v, self.limit_v));
            for (x, u) in self.x_mm.iter_mut().zip(out) {
                *x += K_MM_S_PER_V * u * 1e-3;
            }
            out
        }
    }

    #[test]
    fn the_seam_carries_the_drive_out_and_the_readings_and_their_time_in() {
        // The paper's PI on the encoders of a fake stage, a 200 um step in x.
        let mut l = launch();
        l.motion.feedback = FeedbackKind::Encoder;
        l.motion.controller = ControllerKind::Pi;
        l.motion.feedforward = false;
        l.motion.dob_hz = 0.0;
        let stage = Integrator {
            x_mm: [0.0, 0.05],
            limit_v: 0.5,
            t0_ns: 7_000,
            calls: Vec::new(),
        };
        let mut s = ServoLoop::with_stage(&l, stage);
        let d = Desired {
            x_um: 200.0,
            y_um: 50.0,
            ..Desired::default()
        };
        let n = 3000u64;
        let out: Vec<_> = (0..n).map(|k| s.tick(k, &d)).collect();
        let calls = &s.stage.calls;
        assert_eq!(calls.len() as u64, 2 * n);
        for (k, o) in out.iter().enumerate() {
            // Each tick senses once, then drives once.
            let (Call::Sense(tick, x), Call::Drive(u)) = (calls[2 * k], calls[2 * k + 1]) else {
                panic!("tick {k}: {:?}", &calls[2 * k..2 * k + 2]);
            };
            assert_eq!(tick, k as u64);
            // In: the reading and its time, as the stage gave them, and the error
            // the loop acted on is the command less that reading.
            assert_eq!(o.enc, x, "tick {k}");
            assert_eq!(o.t_ns, 7_000 + k as u64 * 1_000_000);
            assert_eq!(o.ctrl_err, [o.cmd[0] - x[0], o.cmd[1] - x[1]]);
            // Out: what the controller computed went to the drive; what the drive
            // realised is what the loop reports (and its predictor was fed).
            assert_eq!(o.u, u.map(|v| v.clamp(-0.5, 0.5)), "tick {k}");
            // No truth from a stage that is not a simulation.
            assert!(o.truth.iter().all(|v| v.is_nan()));
        }
        // The drive clipped at first (the command asked for more than 0.5 V)...
        let Call::Drive(first) = calls[1] else {
            unreachable!()
        };
        assert!(first[0] > 0.5 && out[0].u[0] == 0.5, "{first:?}");
        // ... and the loop closed through the seam onto the command.
        let end = out.last().unwrap().enc;
        assert!(
            (end[0] - 200.0).abs() < 1.0 && (end[1] - 50.0).abs() < 1.0,
            "{end:?}"
        );
        // Missed ticks: the real stage moved on by itself, the loop counts them.
        s.coast(5);
        assert_eq!(s.missed_ticks, 5);
        assert_eq!(s.stage.calls.len() as u64, 2 * n);
    }

    #[test]
    fn a_misconfigured_part_of_the_simulated_stage_is_an_error_naming_its_field() {
        // Values the launch validation refuses; built by hand, each must be an error
        // naming its field, never an ideal part in its place.
        type Edit = fn(&mut Launch);
        let cases: [(Edit, &str); 9] = [
            (
                |l| l.motion.drive_limit_v = -1.0,
                "motion.drive_limit_v = -1",
            ),
            (
                |l| l.motion.encoder_counts_per_mm = f64::INFINITY,
                "motion.encoder_counts_per_mm = inf",
            ),
            (
                |l| l.motion.encoder_counts_per_mm = -5.0,
                "motion.encoder_counts_per_mm = -5",
            ),
            (
                |l| l.motion.encoder_counts_per_mm = f64::NAN,
                "motion.encoder_counts_per_mm = NaN",
            ),
            (|l| l.motion.plant_gain = 0.0, "motion.plant_gain = 0"),
            (
                |l| l.motion.inertia_step_s = f64::NAN,
                "motion.inertia_step_s = NaN",
            ),
            (
                |l| {
                    l.motion.inertia_step_s = 1.0;
                    l.motion.inertia_factor = -2.0;
                },
                "motion.inertia_factor = -2",
            ),
            (
                |l| {
                    // The printed plant has no mass to change.
                    l.motion.plant = PlantKind::Printed;
                    l.motion.inertia_step_s = 1.0;
                },
                "motion.inertia_factor = 2",
            ),
            (
                |l| l.stage.thermal_um_per_s[1] = f64::NAN,
                "stage.thermal_um_per_s[1] = NaN",
            ),
        ];
        for (edit, field) in cases {
            let mut l = launch();
            edit(&mut l);
            let e = SimStage::from_launch(&l)
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{field}: {e}");
            // The servo loop on it passes the error on.
            let e = ServoLoop::from_launch(&l)
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
        // The ideal parts are asked for by 0, and are no error.
        let mut l = launch();
        l.motion.pwm_counts = 0;
        l.motion.encoder_counts_per_mm = 0.0;
        let mut s = SimStage::from_launch(&l).unwrap();
        assert_eq!(s.drive([0.123456789, -20.0]), [0.123456789, -20.0]);
        let q = s.axis_um();
        assert_eq!(s.sense(1).axes_um, q);
        for plant in [PlantKind::Corrected, PlantKind::Printed, PlantKind::Dcmotor] {
            let mut l = launch();
            l.motion.plant = plant;
            assert!(SimStage::from_launch(&l).is_ok(), "{plant:?}");
        }
    }

    #[test]
    fn the_simulated_stage_quantises_its_drive_and_encoders_and_holds_through_a_gap() {
        let l = launch();
        let mut s = SimStage::from_launch(&l).unwrap();
        // 2000 counts dithered over 20 periods on 12 V: steps of 0.3 mV, clipped at
        // 12 V.
        let lsb = 12.0 / 40_000.0;
        let u = s.drive([0.1001, 30.0]);
        assert!((u[0] / lsb - (u[0] / lsb).round()).abs() < 1e-9, "{u:?}");
        assert!((u[0] - 0.1001).abs() <= lsb / 2.0 && u[1] == 12.0, "{u:?}");
        assert_eq!(s.held_v(), u);
        // Encoders: whole counts of 1/56000 mm, floored.
        let r = s.sense(1);
        let q = s.axis_um();
        for (e, q) in r.axes_um.iter().zip(q) {
            let counts = e * 56.0;
            assert!((counts - counts.round()).abs() < 1e-6 && *e <= q && q - e < 1.0 / 56.0);
        }
        assert_eq!(r.t_ns, 1_000_000);
        assert_eq!(s.truth(), Some(s.errors.pose(q, 1e-3)));
        // A long gap: held 10 ticks, then 0 V.
        s.skipped(100);
        assert_eq!(s.held_v(), [0.0; 2]);
    }
}
