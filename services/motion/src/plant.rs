//! Axis plants: the simulated axes a servo loop drives. [`Tf3`] runs an
//! [`AxisModel`] (Eq. 12 and its correction, see [`crate::model`]);
//! [`crate::dcmotor::DcMotor`] is a motor with friction.
//!
//! ```
//! use pixelstage_motion::plant::Tf3;
//! let mut g = Tf3::eq12_corrected();
//! assert!(g.model.integrator_residual().abs() < 1e-12); // an exact integrator
//! assert_eq!(g.step(1.0), 1.3445e-6); // b0 u
//! ```

pub use crate::model::{AxisModel, MotorModel, EQ12_DEN, EQ12_NUM};

/// An axis plant: drive voltage in, axis position out, advanced one control tick at a
/// time.
pub trait AxisPlant: Send + std::fmt::Debug {
    /// Apply drive voltage `u_v` (V, as commanded) over one tick of `dt_s`; returns the axis position after it, mm.
    fn step(&mut self, u_v: f64, dt_s: f64) -> f64;
    /// Axis position now, mm.
    fn position_mm(&self) -> f64;
    /// Axis velocity now, mm/s.
    fn velocity_mm_s(&self) -> f64;
    /// Multiply the moving mass (the inertia the drive accelerates) by `factor`
    /// from now on, the motion continuing from its present state (a load picked
    /// up). `dt_s` is the tick. False if this plant cannot (it has no mass).
    fn scale_inertia(&mut self, factor: f64, dt_s: f64) -> bool;
    /// Put the axis at rest at `position_mm` (no drive history, no velocity): where
    /// a restarted servo loop finds a stage whose drive held it (a non-finite
    /// position is ignored).
    fn place_at_rest(&mut self, position_mm: f64);
    /// The plant's whole state (its meaning is the plant's own; unused entries 0):
    /// what a restarted servo process needs to continue the same motion.
    fn state(&self) -> PlantState;
    /// Continue from `s`, a state of the same kind of plant ([`AxisPlant::state`]).
    /// False (and unchanged) when an entry is not finite.
    fn set_state(&mut self, s: PlantState) -> bool;
}

/// The state of one axis's plant, as [`AxisPlant::state`] gives it.
pub type PlantState = [f64; 5];

/// A plant running an [`AxisModel`]: the model with its input and output
/// history, one sample per tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Tf3 {
    /// The coefficients.
    pub model: AxisModel,
    /// y[k], y[k-1], y[k-2].
    y: [f64; 3],
    /// u[k-1], u[k-2].
    u: [f64; 2],
}

impl From<AxisModel> for Tf3 {
    /// The plant at rest.
    fn from(model: AxisModel) -> Self {
        Self {
            model,
            y: [0.0; 3],
            u: [0.0; 2],
        }
    }
}

impl Tf3 {
    /// A plant at rest with numerator `b` and denominator `a` ([`AxisModel::new`]).
    pub fn new(b: [f64; 3], a: [f64; 3]) -> Self {
        AxisModel::new(b, a).into()
    }

    /// Eq. 12 as printed (unstable).
    pub fn eq12_printed() -> Self {
        AxisModel::eq12_printed().into()
    }

    /// Eq. 12 with its unstable pole moved to z = 1 ([`AxisModel::eq12_corrected`]).
    pub fn eq12_corrected() -> Self {
        AxisModel::eq12_corrected().into()
    }

    /// The output y[k].
    pub fn output(&self) -> f64 {
        self.y[0]
    }

    /// Apply u[k] over one sample; returns y[k+1].
    pub fn step(&mut self, u: f64) -> f64 {
        let [b0, b1, b2] = self.model.b;
        let [a0, a1, a2] = self.model.a;
        let y_next = -a0 * self.y[0] - a1 * self.y[1] - a2 * self.y[2]
            + b0 * u
            + b1 * self.u[0]
            + b2 * self.u[1];
        self.y = [y_next, self.y[0], self.y[1]];
        self.u = [u, self.u[0]];
        y_next
    }
}

impl AxisPlant for Tf3 {
    /// One sample of the discrete model (its own sample time; `dt_s` must be it).
    fn step(&mut self, u_v: f64, _dt_s: f64) -> f64 {
        Tf3::step(self, u_v)
    }

    fn position_mm(&self) -> f64 {
        self.output()
    }

    fn velocity_mm_s(&self) -> f64 {
        (self.y[0] - self.y[1]) / 1e-3
    }

    fn place_at_rest(&mut self, position_mm: f64) {
        if position_mm.is_finite() {
            self.y = [position_mm; 3];
            self.u = [0.0; 2];
        }
    }

    /// y[k], y[k-1], y[k-2], u[k-1], u[k-2].
    fn state(&self) -> PlantState {
        [self.y[0], self.y[1], self.y[2], self.u[0], self.u[1]]
    }

    fn set_state(&mut self, s: PlantState) -> bool {
        if !s.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.y = [s[0], s[1], s[2]];
        self.u = [s[3], s[4]];
        true
    }

    /// The mechanical time constant scaled by `factor` (it is `J R / (Kt Ke)` for a
    /// motor whose electrical one is much shorter), the velocity gain and the
    /// electrical time constant kept, resampled ([`MotorModel::sampled`]); the
    /// input and output history carries over, so position and velocity are
    /// continuous. False (and unchanged) unless the plant is an integrator with two
    /// real time constants and the scaled ones still differ.
    fn scale_inertia(&mut self, factor: f64, dt_s: f64) -> bool {
        let Some(mut m) = self.model.motor(dt_s) else {
            return false;
        };
        if !(factor.is_finite() && factor > 0.0) {
            return false;
        }
        m.tau_mech_s *= factor;
        match m.sampled(dt_s) {
            Some(g) => {
                self.model = g;
                true
            }
            None => false,
        }
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_plant_placed_at_rest_stays_there_without_drive() {
        let mut plants: Vec<Box<dyn AxisPlant>> = vec![
            Box::new(Tf3::eq12_corrected()),
            Box::new(
                crate::dcmotor::DcMotor::new(
                    crate::dcmotor::DcMotorParams::matching_eq12().with_default_friction(),
                )
                .unwrap(),
            ),
        ];
        for p in &mut plants {
            for _ in 0..200 {
                p.step(3.0, 1e-3);
            }
            assert!(p.velocity_mm_s() > 0.1, "{p:?}");
            p.place_at_rest(1.75);
            p.place_at_rest(f64::NAN);
            for _ in 0..100 {
                p.step(0.0, 1e-3);
            }
            assert!((p.position_mm() - 1.75).abs() < 1e-9, "{p:?}");
            assert!(p.velocity_mm_s().abs() < 1e-9, "{p:?}");
        }
    }

    use super::*;

    #[test]
    fn a_sampled_motor_is_eq12_and_a_heavier_one_is_slower_from_the_same_state() {
        let g0 = Tf3::eq12_corrected();
        let m = g0.model.motor(1e-3).unwrap();
        let g = m.sampled(1e-3).unwrap();
        for k in 0..3 {
            assert!(
                (g.a[k] - g0.model.a[k]).abs() < 1e-9,
                "a{k}: {} vs {}",
                g.a[k],
                g0.model.a[k]
            );
        }
        // Eq. 12's printed numerator is the sampled motor's to a few percent.
        for k in 0..3 {
            assert!(
                (g.b[k] / g0.model.b[k] - 1.0).abs() < 0.05,
                "b{k}: {} vs {}",
                g.b[k],
                g0.model.b[k]
            );
        }
        assert!((g.num_at_one() / g0.model.num_at_one() - 1.0).abs() < 1e-3);
        // Twice the mass mid-motion: position and velocity continue, the velocity
        // gain is kept, and the response to a step of drive is slower.
        let (mut light, mut heavy) = (g0.clone(), g0.clone());
        for _ in 0..200 {
            light.step(1.0);
            heavy.step(1.0);
        }
        assert!(heavy.scale_inertia(2.0, 1e-3));
        let heavy_tau = heavy.model.motor(1e-3).unwrap().tau_mech_s;
        assert!((heavy_tau / m.tau_mech_s - 2.0).abs() < 1e-6, "{heavy_tau}");
        let (v0, p0) = (light.velocity_mm_s(), light.output());
        light.step(3.0);
        heavy.step(3.0);
        assert!((heavy.output() - p0).abs() < 2.0 * (v0 * 1e-3).abs() + 1e-9);
        for _ in 0..30 {
            light.step(3.0);
            heavy.step(3.0);
        }
        assert!(heavy.velocity_mm_s() < light.velocity_mm_s());
        for _ in 0..2000 {
            light.step(3.0);
            heavy.step(3.0);
        }
        let (vl, vh) = (light.velocity_mm_s(), heavy.velocity_mm_s());
        assert!((vh / vl - 1.0).abs() < 1e-3, "steady {vh} vs {vl}");
        // A plant without a mass cannot.
        assert!(!Tf3::eq12_printed().scale_inertia(2.0, 1e-3));
    }

    #[test]
    fn corrected_plant_ramps_at_its_velocity_gain() {
        // Constant input: after the transients the position grows by kv*Ts per step.
        let mut g = Tf3::eq12_corrected();
        let m = g.model.motor(1e-3).unwrap();
        let mut prev = 0.0;
        let mut y = 0.0;
        for _ in 0..2000 {
            prev = y;
            y = g.step(1.0);
        }
        let v = (y - prev) / 1e-3;
        assert!(
            (v - m.kv_mm_s_per_v).abs() < 1e-9 * m.kv_mm_s_per_v.max(1.0),
            "{v}"
        );
        assert!((m.tau_mech_s - 0.0223).abs() < 5e-4, "{}", m.tau_mech_s);
        assert!((m.tau_elec_s - 0.00225).abs() < 5e-5, "{}", m.tau_elec_s);
        // In steady motion the position lags the integral of kv*u by the two time
        // constants, which is what the feed-forward's acceleration term makes up for.
        let lag = 2000.0 * 1e-3 - y / m.kv_mm_s_per_v;
        assert!((lag - m.tau_mech_s - m.tau_elec_s).abs() < 1e-5, "{lag}");
    }

    #[test]
    fn printed_plant_diverges_under_constant_input() {
        let mut g = Tf3::eq12_printed();
        let mut y = 0.0;
        for _ in 0..5000 {
            y = g.step(0.0) + 0.0;
        }
        assert_eq!(y, 0.0); // at rest it stays at rest
        let mut g = Tf3::eq12_printed();
        g.step(1.0);
        for _ in 0..5000 {
            y = g.step(0.0);
        }
        // An impulse makes a stable integrating plant settle; the printed one grows.
        assert!(y.abs() > 1.0, "{y}");
    }

    #[test]
    fn step_matches_difference_equation_by_hand() {
        let mut g = Tf3::new([1.0, 2.0, 3.0], [0.5, 0.25, 0.125]);
        assert_eq!(g.step(1.0), 1.0); // b0*u0
                                      // y2 = -0.5*1 + 1*0 + 2*1 = 1.5
        assert_eq!(g.step(0.0), 1.5);
        // y3 = -0.5*1.5 - 0.25*1 + 3*1 = 2.0
        assert_eq!(g.step(0.0), 2.0);
    }
}
