//! The one model of an axis: Eq. 12's form, as printed and corrected, its poles,
//! and the physical parameters behind it.
//!
//! Eq. 12 is a third-order discrete transfer function at Ts = 1 ms from drive
//! voltage (V) to axis position (mm):
//!
//! ```text
//!          1.3445e-6 z^2 + 4.7939e-6 z + 1.06079e-6
//! G(z) = --------------------------------------------
//!          z^3 - 2.6119 z^2 + 2.23397 z - 0.622284
//! ```
//!
//! As printed its poles are 1.01367, 0.95626 and 0.64198: one is outside the unit
//! circle, so the plant is unstable and every loop with the paper's gains
//! diverges. Its numerator is the zero-order-hold sampling zeros of an all-pole
//! third-order model, i.e. a DC motor driving a position: that plant has an
//! integrator. The correction moves the unstable pole onto z = 1 and keeps the
//! other two poles and the numerator: a motor with a mechanical time constant of
//! about 22 ms and an electrical one of about 2.3 ms. See docs/ARCHITECTURE.md.
//!
//! [`AxisModel`] is the discrete model (six coefficients, no state): the simulated
//! plant ([`crate::plant::Tf3`]) runs one, the Smith predictor and the
//! feed-forward invert one, the supervisor's identification estimates one and
//! publishes it. [`MotorModel`] is its continuous form, `kv / (s (tau_m s + 1)
//! (tau_e s + 1))`: what the feed-forward inverts and what the DC motor
//! ([`crate::dcmotor`]) is built to match. One set of root finders serves them
//! all: Newton's method on the cubic (the printed pole, and the polish of
//! [`AxisModel::poles`]) and the stable quadratic formula (the velocity poles).
//!
//! ```
//! use pixelstage_motion::model::{AxisModel, EQ12_TS_S};
//! let g = AxisModel::eq12_corrected();
//! assert!(g.integrator_residual().abs() < 1e-12); // an exact integrator
//! let m = g.motor(EQ12_TS_S).unwrap();
//! assert!((m.tau_mech_s - 22.358e-3).abs() < 1e-6);
//! assert!(!AxisModel::eq12_printed().is_plausible()); // a pole at 1.01367
//! ```

/// A complex number (a pole location).
pub type Complex = nalgebra::Complex<f64>;

/// Numerator of Eq. 12 (coefficients of z^2, z, 1), mm/V.
pub const EQ12_NUM: [f64; 3] = [1.3445e-6, 4.7939e-6, 1.06079e-6];
/// Denominator of Eq. 12 below the leading z^3 (coefficients of z^2, z, 1).
pub const EQ12_DEN: [f64; 3] = [-2.6119, 2.23397, -0.622284];
/// Eq. 12's sample time, s.
pub const EQ12_TS_S: f64 = 1e-3;

/// The Eq.-12-form third-order discrete model of one axis, drive voltage (V) in,
/// position (mm) out:
///
/// `y[k] = -a[0] y[k-1] - a[1] y[k-2] - a[2] y[k-3]
///         + b[0] u[k-1] + b[1] u[k-2] + b[2] u[k-3]`,
///
/// i.e. `(b0 z^2 + b1 z + b2) / (z^3 + a0 z^2 + a1 z + a2)`. The methods that give
/// physical parameters without a sample-time argument take it at Eq. 12's,
/// [`EQ12_TS_S`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisModel {
    /// Denominator coefficients below `z^3`: `A(z) = z^3 + a0 z^2 + a1 z + a2`.
    pub a: [f64; 3],
    /// Numerator coefficients (mm/V): `B(z) = b0 z^2 + b1 z + b2`.
    pub b: [f64; 3],
}

impl Default for AxisModel {
    /// [`AxisModel::eq12_corrected`].
    fn default() -> Self {
        Self::eq12_corrected()
    }
}

impl AxisModel {
    /// The model with numerator `b` and denominator `a` (below `z^3`).
    pub const fn new(b: [f64; 3], a: [f64; 3]) -> Self {
        Self { a, b }
    }

    /// Eq. 12 exactly as printed: not integrating (a pole at about 1.01367), so
    /// [`AxisModel::is_plausible`] rejects it.
    pub const fn eq12_printed() -> Self {
        Self::new(EQ12_NUM, EQ12_DEN)
    }

    /// Eq. 12 corrected: the printed pole at about 1.01367 replaced by exactly 1,
    /// the printed denominator deflated by it (so the two other poles, 0.956259..
    /// and 0.641975.., are kept), `b` as printed.
    pub fn eq12_corrected() -> Self {
        // The unstable pole: Newton's method from just beyond it.
        let r = newton(EQ12_DEN, 1.05);
        // A(z) = (z - r)(z^2 + c1 z + c0)
        let [a0, a1, _] = EQ12_DEN;
        let c1 = a0 + r;
        let c0 = a1 + r * c1;
        Self::from_velocity_denominator([c1, c0], EQ12_NUM)
    }

    /// The integrating model `(z - 1)(z - p1)(z - p2)` with numerator `b`.
    pub fn from_velocity_poles(p1: f64, p2: f64, b: [f64; 3]) -> Self {
        Self::from_velocity_denominator([-(p1 + p2), p1 * p2], b)
    }

    /// The integrating model `A(z) = (z - 1)(z^2 + c[0] z + c[1])` with
    /// numerator `b`.
    pub fn from_velocity_denominator(c: [f64; 2], b: [f64; 3]) -> Self {
        Self::new(b, [c[0] - 1.0, c[1] - c[0], -c[1]])
    }

    /// The zero-order-hold discretisation (period `ts`, s) of the DC-motor axis
    /// `kv / (s (tau_m s + 1)(tau_e s + 1))`: `kv` in mm/s/V, time constants in
    /// s. `None` for non-positive or non-finite arguments or `tau_m == tau_e`.
    /// Eq. 12 is this model with `kv` = 0.45971 mm/s/V, `tau_m` = 22.358 ms and
    /// `tau_e` = 2.2563 ms to within 0.35 % on `b`.
    pub fn from_continuous(kv: f64, tau_m: f64, tau_e: f64, ts: f64) -> Option<Self> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !(ok(kv) && ok(tau_m) && ok(tau_e) && ok(ts))
            || (tau_m - tau_e).abs() <= 1e-9 * tau_m.max(tau_e)
        {
            return None;
        }
        // Step response: kv (t + (tau_m^2 (e^{-t/tau_m} - 1) - tau_e^2 (e^{-t/tau_e} - 1)) / (tau_m - tau_e)).
        let step = |t: f64| {
            kv * (t
                + (tau_m * tau_m * (-t / tau_m).exp_m1() - tau_e * tau_e * (-t / tau_e).exp_m1())
                    / (tau_m - tau_e))
        };
        let s = [step(ts), step(2.0 * ts), step(3.0 * ts)];
        let h = [s[0], s[1] - s[0], s[2] - s[1]];
        let p1 = (-ts / tau_m).exp();
        let p2 = (-ts / tau_e).exp();
        let mut m = Self::from_velocity_poles(p1, p2, [0.0; 3]);
        // B = A * H truncated: b0 = h1, b1 = h2 + a0 h1, b2 = h3 + a0 h2 + a1 h1.
        m.b = [
            h[0],
            h[1] + m.a[0] * h[0],
            h[2] + m.a[0] * h[1] + m.a[1] * h[0],
        ];
        m.a.iter()
            .chain(m.b.iter())
            .all(|x| x.is_finite())
            .then_some(m)
    }

    /// The same model with its numerator (its gain) multiplied by `k`.
    pub fn with_gain(mut self, k: f64) -> Self {
        self.b = self.b.map(|v| v * k);
        self
    }

    /// One-step-ahead prediction of `y[k]` from `y_hist = [y[k-1], y[k-2],
    /// y[k-3]]` (mm) and `u_hist = [u[k-1], u[k-2], u[k-3]]` (V).
    pub fn predict(&self, y_hist: [f64; 3], u_hist: [f64; 3]) -> f64 {
        let [a0, a1, a2] = self.a;
        let [b0, b1, b2] = self.b;
        -a0 * y_hist[0] - a1 * y_hist[1] - a2 * y_hist[2]
            + b0 * u_hist[0]
            + b1 * u_hist[1]
            + b2 * u_hist[2]
    }

    /// `A(1) = 1 + a0 + a1 + a2`: zero for an integrating model.
    pub fn integrator_residual(&self) -> f64 {
        1.0 + self.a[0] + self.a[1] + self.a[2]
    }

    /// Whether the model integrates: `|A(1)| <= 1e-9 (1 + sum |a|)`.
    pub fn is_integrating(&self) -> bool {
        let scale = 1.0 + self.a.iter().map(|x| x.abs()).sum::<f64>();
        self.integrator_residual().abs() <= 1e-9 * scale
    }

    /// `B(1)`: the numerator's DC value.
    pub fn num_at_one(&self) -> f64 {
        self.b.iter().sum()
    }

    /// `[c0, c1]` of the quotient `A(z) / (z - 1) = z^2 + c0 z + c1` (the
    /// velocity model's denominator; exact when the model is integrating).
    pub fn velocity_denominator(&self) -> [f64; 2] {
        let c0 = self.a[0] + 1.0;
        [c0, self.a[1] + c0]
    }

    /// The two poles of the velocity model (roots of
    /// [`AxisModel::velocity_denominator`]), the larger modulus first.
    pub fn velocity_poles(&self) -> [Complex; 2] {
        let [c0, c1] = self.velocity_denominator();
        quadratic_roots(c0, c1)
    }

    /// The two velocity poles `(larger, smaller)` of an integrating model when
    /// both are real (wherever they lie), else None.
    pub fn motor_poles(&self) -> Option<(f64, f64)> {
        let [p, q] = self.velocity_poles();
        (self.is_integrating() && p.im == 0.0 && q.im == 0.0 && p.re.is_finite())
            .then_some((p.re, q.re))
    }

    /// All three poles (roots of `A(z)`), sorted by decreasing modulus. NaN for
    /// non-finite coefficients.
    pub fn poles(&self) -> [Complex; 3] {
        if !self.a.iter().all(|x| x.is_finite()) {
            return [Complex::new(f64::NAN, f64::NAN); 3];
        }
        let r = cubic_real_root(self.a);
        // Deflate: A(z) = (z - r)(z^2 + d0 z + d1).
        let d0 = self.a[0] + r;
        let d1 = self.a[1] + r * d0;
        let [q0, q1] = quadratic_roots(d0, d1);
        let mut p = [Complex::new(r, 0.0), q0, q1];
        p.sort_by(|x, y| y.norm().total_cmp(&x.norm()));
        p
    }

    /// Velocity gain `kv = B(1) / (A(z)/(z - 1))|_{z=1} / Ts` in mm/s per V at
    /// [`EQ12_TS_S`]: the steady velocity per volt of an integrating model. Not
    /// finite when the velocity model has a pole at 1.
    pub fn velocity_gain(&self) -> f64 {
        let [c0, c1] = self.velocity_denominator();
        self.num_at_one() / (1.0 + c0 + c1) / EQ12_TS_S
    }

    /// The mechanical pole: the larger velocity pole, if both are real and it
    /// lies in (0, 1).
    pub fn mechanical_pole(&self) -> Option<f64> {
        let [p, q] = self.velocity_poles();
        (p.im == 0.0 && q.im == 0.0 && p.re > 0.0 && p.re < 1.0).then_some(p.re)
    }

    /// The electrical pole: the smaller velocity pole, if both are real and it
    /// lies in (0, 1).
    pub fn electrical_pole(&self) -> Option<f64> {
        let [p, q] = self.velocity_poles();
        (p.im == 0.0 && q.im == 0.0 && q.re > 0.0 && q.re < 1.0).then_some(q.re)
    }

    /// Mechanical time constant `-Ts / ln(p1)` (s) at [`EQ12_TS_S`].
    pub fn mechanical_time_constant(&self) -> Option<f64> {
        self.mechanical_pole().map(|p| -EQ12_TS_S / p.ln())
    }

    /// Electrical time constant `-Ts / ln(p2)` (s) at [`EQ12_TS_S`].
    pub fn electrical_time_constant(&self) -> Option<f64> {
        self.electrical_pole().map(|p| -EQ12_TS_S / p.ln())
    }

    /// The continuous motor behind an integrating model sampled at `ts_s` (s):
    /// None unless both velocity poles are real and in (0, 1).
    pub fn motor(&self, ts_s: f64) -> Option<MotorModel> {
        let (p1, p2) = self.motor_poles()?;
        if !(p1 > 0.0 && p1 < 1.0 && p2 > 0.0 && p2 < 1.0) {
            return None;
        }
        let kv_per_tick = self.num_at_one() / ((1.0 - p1) * (1.0 - p2));
        let (t1, t2) = (-ts_s / p1.ln(), -ts_s / p2.ln());
        Some(MotorModel {
            kv_mm_s_per_v: kv_per_tick / ts_s,
            tau_mech_s: t1.max(t2),
            tau_elec_s: t1.min(t2),
        })
    }

    /// Sanity check for publishing: all coefficients finite, integrating
    /// ([`AxisModel::is_integrating`]), both velocity poles strictly inside the
    /// unit circle, and a finite positive velocity gain.
    pub fn is_plausible(&self) -> bool {
        if !self.a.iter().chain(self.b.iter()).all(|x| x.is_finite()) {
            return false;
        }
        if !self.is_integrating() {
            return false;
        }
        if !self.velocity_poles().iter().all(|p| p.norm() < 1.0) {
            return false;
        }
        let kv = self.velocity_gain();
        kv.is_finite() && kv > 0.0
    }
}

/// The continuous velocity model of an integrating axis:
/// `x(s) / u(s) = kv / (s (tau_m s + 1)(tau_e s + 1))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    /// Steady velocity per volt, mm/s per V.
    pub kv_mm_s_per_v: f64,
    /// Mechanical (slower) time constant, s.
    pub tau_mech_s: f64,
    /// Electrical (faster) time constant, s.
    pub tau_elec_s: f64,
}

impl MotorModel {
    /// The corrected Eq. 12's motor: about `kv = 0.45971 mm/s/V`,
    /// `tau_m = 22.358 ms`, `tau_e = 2.2563 ms`.
    pub fn eq12_corrected() -> Self {
        AxisModel::eq12_corrected()
            .motor(EQ12_TS_S)
            .expect("the corrected Eq. 12 has two real motor poles in (0, 1)")
    }

    /// The zero-order-hold sampling at `ts_s` ([`AxisModel::from_continuous`]).
    pub fn sampled(&self, ts_s: f64) -> Option<AxisModel> {
        AxisModel::from_continuous(self.kv_mm_s_per_v, self.tau_mech_s, self.tau_elec_s, ts_s)
    }

    /// The discrete poles `(exp(-Ts/tau_m), exp(-Ts/tau_e))` at sample time `ts_s`.
    pub fn discrete_poles(&self, ts_s: f64) -> (f64, f64) {
        (
            (-ts_s / self.tau_mech_s).exp(),
            (-ts_s / self.tau_elec_s).exp(),
        )
    }

    /// Drive voltage that makes the plant follow velocity `v` (mm/s) and
    /// acceleration `a` (mm/s^2): the inverse of `kv / ((tm s + 1)(te s + 1))`
    /// without the jerk term.
    pub fn feedforward_v(&self, v_mm_s: f64, a_mm_s2: f64) -> f64 {
        (v_mm_s + (self.tau_mech_s + self.tau_elec_s) * a_mm_s2) / self.kv_mm_s_per_v
    }
}

/// Roots of `z^2 + c0 z + c1`, the larger modulus first (the numerically stable
/// form for real roots).
fn quadratic_roots(c0: f64, c1: f64) -> [Complex; 2] {
    let disc = c0 * c0 - 4.0 * c1;
    if !disc.is_finite() {
        return [Complex::new(f64::NAN, f64::NAN); 2];
    }
    if disc >= 0.0 {
        // q = -(c0 + sign(c0) sqrt(disc)) / 2; the roots are q and c1 / q.
        let sq = disc.sqrt();
        let q = -0.5 * (c0 + if c0 >= 0.0 { sq } else { -sq });
        let (r1, r2) = if q == 0.0 { (0.0, 0.0) } else { (q, c1 / q) };
        let (hi, lo) = if r1.abs() >= r2.abs() {
            (r1, r2)
        } else {
            (r2, r1)
        };
        [Complex::new(hi, 0.0), Complex::new(lo, 0.0)]
    } else {
        let re = -0.5 * c0;
        let im = 0.5 * (-disc).sqrt();
        [Complex::new(re, im), Complex::new(re, -im)]
    }
}

/// `z^3 + a0 z^2 + a1 z + a2` at `z`.
fn cubic(a: [f64; 3], z: f64) -> f64 {
    ((z + a[0]) * z + a[1]) * z + a[2]
}

/// Newton's method on the cubic from `z`, until a step is below 1e-15 (at most
/// 100 steps; a zero slope or a step to a non-finite value stops it).
fn newton(a: [f64; 3], mut z: f64) -> f64 {
    for _ in 0..100 {
        let d = (3.0 * z + 2.0 * a[0]) * z + a[1];
        if d == 0.0 {
            break;
        }
        let dz = cubic(a, z) / d;
        if !(z - dz).is_finite() {
            break;
        }
        z -= dz;
        if dz.abs() < 1e-15 {
            break;
        }
    }
    z
}

/// One real root of the monic cubic `z^3 + a0 z^2 + a1 z + a2`: bisection to
/// full precision on a bracket that holds every root, then Newton's method.
fn cubic_real_root(a: [f64; 3]) -> f64 {
    let bound = 1.0 + a[0].abs().max(a[1].abs()).max(a[2].abs());
    let (mut lo, mut hi) = (-bound, bound);
    // cubic(lo) < 0 < cubic(hi).
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if cubic(a, mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    newton(a, 0.5 * (lo + hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printed_eq12_has_the_unstable_pole_the_analysis_found() {
        let printed = AxisModel::eq12_printed();
        let pp = printed.poles();
        assert!(
            (pp[0].re - 1.013_665_21).abs() < 1e-8 && pp[0].im == 0.0,
            "{pp:?}"
        );
        for p in pp {
            assert!(cubic(EQ12_DEN, p.re).abs() < 1e-12, "{p}");
        }
        assert!(!printed.is_plausible() && !printed.is_integrating());
        // No exact integrator: A(1) = -2.14e-4.
        assert!((printed.integrator_residual() + 2.14e-4).abs() < 1e-5);
        assert!(printed.motor(EQ12_TS_S).is_none());
    }

    #[test]
    fn corrected_eq12_keeps_the_printed_motor_poles_and_integrates_exactly() {
        let m = AxisModel::eq12_corrected();
        let (p1, p2) = m.motor_poles().unwrap();
        assert!((p1 - 0.956_259_42).abs() < 1e-8, "{p1}");
        assert!((p2 - 0.641_975_37).abs() < 1e-8, "{p2}");
        // They are roots of the printed cubic too.
        assert!(cubic(EQ12_DEN, p1).abs() < 1e-12 && cubic(EQ12_DEN, p2).abs() < 1e-12);
        assert!(m.integrator_residual().abs() < 1e-15);
        assert!(m.is_plausible());
        for (x, want) in m.a.iter().zip([-2.598_234_79, 2.212_129_79, -0.613_895_00]) {
            assert!((x - want).abs() < 1e-8, "a = {:?}", m.a);
        }
        let fp = m.poles();
        assert!((fp[0].re - 1.0).abs() < 1e-12 && (fp[1].re - p1).abs() < 1e-12);
        let motor = m.motor(EQ12_TS_S).unwrap();
        assert!((motor.kv_mm_s_per_v - 0.459_712).abs() < 1e-5);
        assert!((motor.tau_mech_s - 22.3583e-3).abs() < 1e-6);
        assert!((motor.tau_elec_s - 2.2563e-3).abs() < 1e-6);
        // B(1) over the velocity denominator at 1, or over (1 - p1)(1 - p2): the
        // same to rounding.
        assert!((motor.kv_mm_s_per_v / m.velocity_gain() - 1.0).abs() < 1e-12);
        assert_eq!(Some(motor.tau_mech_s), m.mechanical_time_constant());
        assert_eq!(Some(motor.tau_elec_s), m.electrical_time_constant());
    }

    #[test]
    fn the_sampled_motor_reproduces_eq12_and_refuses_what_is_not_a_motor() {
        let m = AxisModel::eq12_corrected();
        let motor = MotorModel::eq12_corrected();
        let z = motor.sampled(EQ12_TS_S).unwrap();
        for i in 0..3 {
            assert!((z.a[i] - m.a[i]).abs() < 1e-12);
            assert!((z.b[i] / m.b[i] - 1.0).abs() < 0.005, "b{i}");
        }
        let (q1, q2) = motor.discrete_poles(EQ12_TS_S);
        assert!((q1 - 0.956_259_42).abs() < 1e-8 && (q2 - 0.641_975_37).abs() < 1e-8);
        let (kv, tm) = (motor.kv_mm_s_per_v, motor.tau_mech_s);
        assert!(AxisModel::from_continuous(kv, tm, tm, EQ12_TS_S).is_none());
        assert!(AxisModel::from_continuous(f64::NAN, tm, 2e-3, EQ12_TS_S).is_none());
        assert!(AxisModel::from_continuous(kv, tm, 2e-3, 0.0).is_none());
        // An underdamped velocity model has no real time constants.
        let ringing = AxisModel::from_velocity_denominator([-1.8, 0.9], m.b);
        assert!(ringing.motor_poles().is_none() && ringing.motor(EQ12_TS_S).is_none());
        assert!(
            ringing.is_plausible(),
            "complex poles inside the circle still predict"
        );
    }

    #[test]
    fn predict_is_the_difference_equation_and_implausible_models_are_recognised() {
        let m = AxisModel::eq12_corrected();
        let (yh, uh) = ([3.0, 2.9, 2.7], [1.0, -2.0, 0.5]);
        let want =
            -m.a[0] * 3.0 - m.a[1] * 2.9 - m.a[2] * 2.7 + m.b[0] - 2.0 * m.b[1] + 0.5 * m.b[2];
        assert_eq!(m.predict(yh, uh), want);
        assert!((m.predict([5.0; 3], [0.0; 3]) - 5.0).abs() < 1e-14);
        assert!(!m.with_gain(-1.0).is_plausible());
        assert!((m.with_gain(1.27).velocity_gain() / m.velocity_gain() - 1.27).abs() < 1e-12);
        assert!(!AxisModel::from_velocity_poles(1.01, 0.6, m.b).is_plausible());
        let mut bad = m;
        bad.a[0] = f64::NAN;
        assert!(!bad.is_plausible());
        assert!(bad.poles().iter().all(|p| p.re.is_nan()));
    }

    #[test]
    fn every_root_of_a_cubic_with_three_real_roots_is_found() {
        // (z - 0.5)(z + 0.25)(z - 2)
        let (r1, r2, r3) = (0.5f64, -0.25f64, 2.0f64);
        let a = [
            -(r1 + r2 + r3),
            r1 * r2 + r1 * r3 + r2 * r3,
            -(r1 * r2 * r3),
        ];
        let p = AxisModel::new([0.0; 3], a).poles();
        let want = [2.0, 0.5, -0.25];
        for (got, w) in p.iter().zip(want) {
            assert!((got.re - w).abs() < 1e-12 && got.im == 0.0, "{p:?}");
        }
    }
}
