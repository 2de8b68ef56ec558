//! Axis plants: the paper's identified model, Eq. 12, and its correction.
//!
//! Eq. 12 is a third-order discrete transfer function at Ts = 1 ms from drive voltage
//! (V) to axis position (taken here as mm):
//!
//! ```text
//!          1.3445e-6 z^2 + 4.7939e-6 z + 1.06079e-6
//! G(z) = --------------------------------------------
//!          z^3 - 2.6119 z^2 + 2.23397 z - 0.622284
//! ```
//!
//! As printed its poles are 1.01367, 0.95626 and 0.64198: one is outside the unit
//! circle, so the plant is unstable and every loop with the paper's gains diverges.
//! Its numerator is the zero-order-hold sampling zeros of an all-pole third-order
//! model, i.e. a DC motor driving a position: that plant has an integrator. The
//! correction moves the unstable pole onto z = 1 and keeps the other two poles and
//! the numerator: a motor with a mechanical time constant of about 22 ms and an
//! electrical one of about 2.3 ms. See docs/ARCHITECTURE.md.
//!
//! ```
//! use pixelstage_motion::plant::Tf3;
//! let g = Tf3::eq12_corrected();
//! assert!((g.den_at_one()).abs() < 1e-12); // an exact integrator
//! ```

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

/// Numerator of Eq. 12 (coefficients of z^2, z, 1).
pub const EQ12_NUM: [f64; 3] = [1.3445e-6, 4.7939e-6, 1.06079e-6];
/// Denominator of Eq. 12 below the leading z^3 (coefficients of z^2, z, 1).
pub const EQ12_DEN: [f64; 3] = [-2.6119, 2.23397, -0.622284];

/// A strictly proper third-order discrete transfer function
/// `(b0 z^2 + b1 z + b2) / (z^3 + a0 z^2 + a1 z + a2)` with its state.
#[derive(Debug, Clone, PartialEq)]
pub struct Tf3 {
    /// Numerator (z^2, z, 1).
    pub b: [f64; 3],
    /// Denominator below z^3 (z^2, z, 1).
    pub a: [f64; 3],
    /// y[k], y[k-1], y[k-2].
    y: [f64; 3],
    /// u[k-1], u[k-2].
    u: [f64; 2],
}

impl Tf3 {
    /// A plant at rest with the given coefficients.
    pub fn new(b: [f64; 3], a: [f64; 3]) -> Self {
        Self {
            b,
            a,
            y: [0.0; 3],
            u: [0.0; 2],
        }
    }

    /// Eq. 12 as printed (unstable).
    pub fn eq12_printed() -> Self {
        Self::new(EQ12_NUM, EQ12_DEN)
    }

    /// Eq. 12 with its unstable pole moved to z = 1.
    pub fn eq12_corrected() -> Self {
        let [a0, a1, a2] = EQ12_DEN;
        let r = unstable_root(EQ12_DEN);
        // A(z) = (z - r)(z^2 + c1 z + c0)
        let c1 = a0 + r;
        let c0 = a1 + r * c1;
        debug_assert!((a2 + r * c0).abs() < 1e-9);
        // (z - 1)(z^2 + c1 z + c0)
        Self::new(EQ12_NUM, [c1 - 1.0, c0 - c1, -c0])
    }

    /// The zero-order-hold sampling at `ts_s` of `kv / (s (t1 s + 1)(t2 s + 1))`
    /// (mm/s per V, s), at rest: its poles are 1, `exp(-ts/t1)`, `exp(-ts/t2)`, its
    /// numerator from the first three samples of the pulse response. `t1 != t2`
    /// (equal ones are separated by a part in 1e6).
    pub fn motor(kv: f64, t1: f64, t2: f64, ts_s: f64) -> Self {
        let t2 = if (t1 - t2).abs() < 1e-6 * t1.abs() {
            t2 * (1.0 - 1e-6)
        } else {
            t2
        };
        // The step response: kv (t - t1 - t2 + t1^2/(t1 - t2) e^(-t/t1)
        // - t2^2/(t1 - t2) e^(-t/t2)).
        let step = |t: f64| {
            kv * (t - t1 - t2 + (t1 * t1 * (-t / t1).exp() - t2 * t2 * (-t / t2).exp()) / (t1 - t2))
        };
        let h: [f64; 3] = std::array::from_fn(|k| {
            let k = k as f64 + 1.0;
            step(k * ts_s) - step((k - 1.0) * ts_s)
        });
        let (q1, q2) = ((-ts_s / t1).exp(), (-ts_s / t2).exp());
        let a = [-(1.0 + q1 + q2), q1 + q2 + q1 * q2, -q1 * q2];
        let b = [h[0], h[1] + a[0] * h[0], h[2] + a[0] * h[1] + a[1] * h[0]];
        Self::new(b, a)
    }

    /// A(1) = 1 + a0 + a1 + a2: zero for an exact integrator.
    pub fn den_at_one(&self) -> f64 {
        1.0 + self.a[0] + self.a[1] + self.a[2]
    }

    /// B(1): the numerator's DC value.
    pub fn num_at_one(&self) -> f64 {
        self.b.iter().sum()
    }

    /// The output y[k].
    pub fn output(&self) -> f64 {
        self.y[0]
    }

    /// Apply u[k] over one sample; returns y[k+1].
    pub fn step(&mut self, u: f64) -> f64 {
        let [b0, b1, b2] = self.b;
        let [a0, a1, a2] = self.a;
        let y_next = -a0 * self.y[0] - a1 * self.y[1] - a2 * self.y[2]
            + b0 * u
            + b1 * self.u[0]
            + b2 * self.u[1];
        self.y = [y_next, self.y[0], self.y[1]];
        self.u = [u, self.u[0]];
        y_next
    }

    /// Poles other than z = 1 of an integrating plant, as the two real roots of
    /// A(z) / (z - 1); None if the plant has no integrator or they are complex.
    pub fn motor_poles(&self) -> Option<(f64, f64)> {
        if self.den_at_one().abs() > 1e-9 {
            return None;
        }
        // A(z) = (z - 1)(z^2 + c1 z + c0)
        let c1 = self.a[0] + 1.0;
        let c0 = self.a[1] + c1;
        let disc = c1 * c1 - 4.0 * c0;
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        Some(((-c1 + s) / 2.0, (-c1 - s) / 2.0))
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
    /// electrical time constant kept, resampled by [`Tf3::motor`]; the input and
    /// output history carries over, so position and velocity are continuous.
    /// False (and unchanged) unless the plant is an integrator with two real
    /// time constants.
    fn scale_inertia(&mut self, factor: f64, dt_s: f64) -> bool {
        let Some(m) = MotorModel::from_tf(self, dt_s) else {
            return false;
        };
        if !(factor.is_finite() && factor > 0.0) {
            return false;
        }
        let g = Tf3::motor(m.kv_mm_s_per_v, m.tau_mech_s * factor, m.tau_elec_s, dt_s);
        self.b = g.b;
        self.a = g.a;
        true
    }
}

/// The real root of z^3 + a0 z^2 + a1 z + a2 with the largest magnitude near 1
/// (Newton's method from 1.05).
fn unstable_root(a: [f64; 3]) -> f64 {
    let mut z: f64 = 1.05;
    for _ in 0..100 {
        let f = ((z + a[0]) * z + a[1]) * z + a[2];
        let df = (3.0 * z + 2.0 * a[0]) * z + a[1];
        let dz = f / df;
        z -= dz;
        if dz.abs() < 1e-15 {
            break;
        }
    }
    z
}

/// Velocity model of an integrating plant: the gain and time constants the
/// feed-forward inverts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    /// Steady velocity per volt, mm/s/V.
    pub kv_mm_s_per_v: f64,
    /// Slower (mechanical) time constant, s.
    pub tau_mech_s: f64,
    /// Faster (electrical) time constant, s.
    pub tau_elec_s: f64,
}

impl MotorModel {
    /// Derive from an integrating [`Tf3`] at sample time `ts_s`.
    pub fn from_tf(g: &Tf3, ts_s: f64) -> Option<Self> {
        let (p1, p2) = g.motor_poles()?;
        if !(0.0..1.0).contains(&p1) || !(0.0..1.0).contains(&p2) {
            return None;
        }
        let kv_per_tick = g.num_at_one() / ((1.0 - p1) * (1.0 - p2));
        let t1 = -ts_s / p1.ln();
        let t2 = -ts_s / p2.ln();
        Some(Self {
            kv_mm_s_per_v: kv_per_tick / ts_s,
            tau_mech_s: t1.max(t2),
            tau_elec_s: t1.min(t2),
        })
    }

    /// Drive voltage that makes the plant follow velocity `v` (mm/s) and acceleration
    /// `a` (mm/s^2): the inverse of `kv / ((tm s + 1)(te s + 1))` without the jerk term.
    pub fn feedforward_v(&self, v_mm_s: f64, a_mm_s2: f64) -> f64 {
        (v_mm_s + (self.tau_mech_s + self.tau_elec_s) * a_mm_s2) / self.kv_mm_s_per_v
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

    fn eval(a: [f64; 3], z: f64) -> f64 {
        ((z + a[0]) * z + a[1]) * z + a[2]
    }

    #[test]
    fn a_sampled_motor_is_eq12_and_a_heavier_one_is_slower_from_the_same_state() {
        let g0 = Tf3::eq12_corrected();
        let m = MotorModel::from_tf(&g0, 1e-3).unwrap();
        let g = Tf3::motor(m.kv_mm_s_per_v, m.tau_mech_s, m.tau_elec_s, 1e-3);
        for k in 0..3 {
            assert!(
                (g.a[k] - g0.a[k]).abs() < 1e-9,
                "a{k}: {} vs {}",
                g.a[k],
                g0.a[k]
            );
        }
        // Eq. 12's printed numerator is the sampled motor's to a few percent.
        for k in 0..3 {
            assert!(
                (g.b[k] / g0.b[k] - 1.0).abs() < 0.05,
                "b{k}: {} vs {}",
                g.b[k],
                g0.b[k]
            );
        }
        assert!((g.num_at_one() / g0.num_at_one() - 1.0).abs() < 1e-3);
        // Twice the mass mid-motion: position and velocity continue, the velocity
        // gain is kept, and the response to a step of drive is slower.
        let (mut light, mut heavy) = (g0.clone(), g0.clone());
        for _ in 0..200 {
            light.step(1.0);
            heavy.step(1.0);
        }
        assert!(heavy.scale_inertia(2.0, 1e-3));
        let heavy_tau = MotorModel::from_tf(&heavy, 1e-3).unwrap().tau_mech_s;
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
    fn printed_model_has_the_unstable_pole_the_analysis_found() {
        let r = unstable_root(EQ12_DEN);
        assert!((r - 1.01367).abs() < 5e-5, "{r}");
        assert!(eval(EQ12_DEN, r).abs() < 1e-12);
        // No exact integrator: A(1) = -2.14e-4.
        let g = Tf3::eq12_printed();
        assert!(
            (g.den_at_one() + 2.14e-4).abs() < 1e-5,
            "{}",
            g.den_at_one()
        );
    }

    #[test]
    fn corrected_model_keeps_the_other_poles() {
        let g = Tf3::eq12_corrected();
        let (p1, p2) = g.motor_poles().unwrap();
        assert!((p1 - 0.95626).abs() < 5e-5, "{p1}");
        assert!((p2 - 0.64198).abs() < 5e-5, "{p2}");
        assert!(eval(EQ12_DEN, p1).abs() < 1e-9);
        assert!(eval(EQ12_DEN, p2).abs() < 1e-9);
    }

    #[test]
    fn corrected_plant_ramps_at_its_velocity_gain() {
        // Constant input: after the transients the position grows by kv*Ts per step.
        let mut g = Tf3::eq12_corrected();
        let m = MotorModel::from_tf(&g, 1e-3).unwrap();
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
