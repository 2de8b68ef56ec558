//! The Eq.-12-form ARX model of one axis: coefficients, poles, and the
//! physical parameters (velocity gain, time constants) behind them.

use super::TS;

/// A complex number, used for pole locations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Complex {
    /// Real part.
    pub re: f64,
    /// Imaginary part.
    pub im: f64,
}

impl Complex {
    /// The modulus `|z|`.
    pub fn norm(self) -> f64 {
        self.re.hypot(self.im)
    }
}

/// Roots of `z^2 + c0 z + c1`, the larger modulus first.
fn quadratic_roots(c0: f64, c1: f64) -> [Complex; 2] {
    let disc = c0 * c0 - 4.0 * c1;
    if !disc.is_finite() {
        let nan = Complex {
            re: f64::NAN,
            im: f64::NAN,
        };
        return [nan, nan];
    }
    if disc >= 0.0 {
        // Numerically stable form: q = -(c0 + sign(c0) sqrt(disc)) / 2.
        let sq = disc.sqrt();
        let q = -0.5 * (c0 + if c0 >= 0.0 { sq } else { -sq });
        let (r1, r2) = if q == 0.0 { (0.0, 0.0) } else { (q, c1 / q) };
        let (hi, lo) = if r1.abs() >= r2.abs() {
            (r1, r2)
        } else {
            (r2, r1)
        };
        [Complex { re: hi, im: 0.0 }, Complex { re: lo, im: 0.0 }]
    } else {
        let re = -0.5 * c0;
        let im = 0.5 * (-disc).sqrt();
        [Complex { re, im }, Complex { re, im: -im }]
    }
}

/// One real root of the monic cubic `z^3 + a0 z^2 + a1 z + a2`.
fn cubic_real_root(a: [f64; 3]) -> f64 {
    let f = |z: f64| ((z + a[0]) * z + a[1]) * z + a[2];
    let bound = 1.0 + a[0].abs().max(a[1].abs()).max(a[2].abs());
    let (mut lo, mut hi) = (-bound, bound);
    // f(lo) < 0 < f(hi): bisect to full precision.
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if f(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let mut z = 0.5 * (lo + hi);
    // Two guarded Newton steps polish the last bits.
    for _ in 0..2 {
        let d = (3.0 * z + 2.0 * a[0]) * z + a[1];
        if d != 0.0 {
            let zn = z - f(z) / d;
            if zn.is_finite() && f(zn).abs() <= f(z).abs() {
                z = zn;
            }
        }
    }
    z
}

/// The Eq.-12-form third-order ARX model of one axis (u in V, y in mm,
/// `Ts` = [`TS`]).
///
/// `y[k] = -a[0] y[k-1] - a[1] y[k-2] - a[2] y[k-3]
///         + b[0] u[k-1] + b[1] u[k-2] + b[2] u[k-3]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArxModel {
    /// Denominator coefficients below `z^3`: `A(z) = z^3 + a0 z^2 + a1 z + a2`.
    pub a: [f64; 3],
    /// Numerator coefficients (mm/V): `B(z) = b0 z^2 + b1 z + b2`.
    pub b: [f64; 3],
}

impl ArxModel {
    /// The denominator printed in the paper's Eq. 12 (with its pole 1.01367).
    pub const EQ12_DENOMINATOR: [f64; 3] = [-2.6119, 2.23397, -0.622284];
    /// The numerator printed in the paper's Eq. 12 (mm/V).
    pub const EQ12_NUMERATOR: [f64; 3] = [1.3445e-6, 4.7939e-6, 1.06079e-6];

    /// Eq. 12 exactly as printed: not integrating (a pole at about 1.01367),
    /// so [`ArxModel::is_plausible`] rejects it.
    pub fn eq12_as_printed() -> Self {
        Self {
            a: Self::EQ12_DENOMINATOR,
            b: Self::EQ12_NUMERATOR,
        }
    }

    /// Eq. 12 corrected: the printed pole at about 1.01367 replaced by exactly
    /// 1, the two other real roots of the printed denominator (0.956259..,
    /// 0.641975..) kept, `b` as printed.
    pub fn eq12_corrected() -> Self {
        let r = Self::eq12_as_printed().poles();
        // Sorted by modulus: r[0] is 1.01367.., r[1] and r[2] the motor poles.
        Self::from_velocity_poles(r[1].re, r[2].re, Self::EQ12_NUMERATOR)
    }

    /// The integrating model `(z - 1)(z - p1)(z - p2)` with numerator `b`.
    pub fn from_velocity_poles(p1: f64, p2: f64, b: [f64; 3]) -> Self {
        Self::from_velocity_denominator([-(p1 + p2), p1 * p2], b)
    }

    /// The integrating model `A(z) = (z - 1)(z^2 + c[0] z + c[1])` with
    /// numerator `b`.
    pub fn from_velocity_denominator(c: [f64; 2], b: [f64; 3]) -> Self {
        Self {
            a: [c[0] - 1.0, c[1] - c[0], -c[1]],
            b,
        }
    }

    /// The zero-order-hold discretisation (period `ts`, s) of the DC-motor
    /// axis `kv / (s (tau_m s + 1)(tau_e s + 1))`: `kv` in mm/s/V, time
    /// constants in s. `None` for non-positive or non-finite arguments or
    /// `tau_m == tau_e`. Eq. 12 is this model with `kv` = 0.45971 mm/s/V,
    /// `tau_m` = 22.358 ms and `tau_e` = 2.2563 ms to within 0.35 % on `b`.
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
        if m.a.iter().chain(m.b.iter()).all(|x| x.is_finite()) {
            Some(m)
        } else {
            None
        }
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

    /// `[c0, c1]` of the quotient `A(z) / (z - 1) = z^2 + c0 z + c1` (the
    /// velocity model's denominator; exact when the model is integrating).
    pub fn velocity_denominator(&self) -> [f64; 2] {
        let c0 = self.a[0] + 1.0;
        [c0, self.a[1] + c0]
    }

    /// The two poles of the velocity model (roots of
    /// [`ArxModel::velocity_denominator`]), the larger modulus first.
    pub fn velocity_poles(&self) -> [Complex; 2] {
        let [c0, c1] = self.velocity_denominator();
        quadratic_roots(c0, c1)
    }

    /// All three poles (roots of `A(z)`), sorted by decreasing modulus. NaN
    /// for non-finite coefficients.
    pub fn poles(&self) -> [Complex; 3] {
        if !self.a.iter().all(|x| x.is_finite()) {
            let nan = Complex {
                re: f64::NAN,
                im: f64::NAN,
            };
            return [nan; 3];
        }
        let r = cubic_real_root(self.a);
        // Deflate: A(z) = (z - r)(z^2 + d0 z + d1).
        let d0 = self.a[0] + r;
        let d1 = self.a[1] + r * d0;
        let [q0, q1] = quadratic_roots(d0, d1);
        let mut p = [Complex { re: r, im: 0.0 }, q0, q1];
        p.sort_by(|x, y| y.norm().total_cmp(&x.norm()));
        p
    }

    /// Velocity gain `kv = B(1) / (A(z)/(z - 1))|_{z=1} / Ts` in mm/s per V:
    /// the steady velocity per volt of an integrating model. Not finite when
    /// the velocity model has a pole at 1.
    pub fn velocity_gain(&self) -> f64 {
        let [c0, c1] = self.velocity_denominator();
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + c0 + c1) / TS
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

    /// Mechanical time constant `-Ts / ln(p1)` (s).
    pub fn mechanical_time_constant(&self) -> Option<f64> {
        self.mechanical_pole().map(|p| -TS / p.ln())
    }

    /// Electrical time constant `-Ts / ln(p2)` (s).
    pub fn electrical_time_constant(&self) -> Option<f64> {
        self.electrical_pole().map(|p| -TS / p.ln())
    }

    /// Sanity check for publishing: all coefficients finite, integrating
    /// (`|A(1)| <= 1e-9 (1 + sum |a|)`), both velocity poles strictly inside
    /// the unit circle, and a finite positive velocity gain.
    pub fn is_plausible(&self) -> bool {
        if !self.a.iter().chain(self.b.iter()).all(|x| x.is_finite()) {
            return false;
        }
        let scale = 1.0 + self.a.iter().map(|x| x.abs()).sum::<f64>();
        if self.integrator_residual().abs() > 1e-9 * scale {
            return false;
        }
        if !self.velocity_poles().iter().all(|p| p.norm() < 1.0) {
            return false;
        }
        let kv = self.velocity_gain();
        kv.is_finite() && kv > 0.0
    }
}

impl Default for ArxModel {
    /// [`ArxModel::eq12_corrected`].
    fn default() -> Self {
        Self::eq12_corrected()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::sysid::tests::{nominal, physical};

    #[test]
    fn eq12_corrected_has_the_printed_motor_poles_and_an_exact_integrator() {
        let printed = ArxModel::eq12_as_printed();
        let pp = printed.poles();
        println!("printed Eq. 12 poles: {pp:?}");
        assert!((pp[0].re - 1.013_665_21).abs() < 1e-8 && pp[0].im == 0.0);
        assert!(!printed.is_plausible(), "printed model has a pole > 1");

        let m = nominal();
        let [p1, p2] = m.velocity_poles();
        println!(
            "corrected a = {:?}, p1 = {:.10}, p2 = {:.10}",
            m.a, p1.re, p2.re
        );
        assert!((p1.re - 0.956_259_42).abs() < 1e-8);
        assert!((p2.re - 0.641_975_37).abs() < 1e-8);
        assert!(m.integrator_residual().abs() < 1e-15);
        assert!(m.is_plausible());
        for (x, want) in m.a.iter().zip([-2.598_234_79, 2.212_129_79, -0.613_895_00]) {
            assert!((x - want).abs() < 1e-8, "a = {:?}", m.a);
        }
        // The printed pole set less the 1.01367 pole, as full poles too.
        let fp = m.poles();
        assert!((fp[0].re - 1.0).abs() < 1e-12 && (fp[1].re - p1.re).abs() < 1e-12);

        let (kv, tm, te) = physical();
        println!(
            "kv = {kv:.6} mm/s/V, tau_m = {:.4} ms, tau_e = {:.4} ms",
            tm * 1e3,
            te * 1e3
        );
        assert!((kv - 0.459_712).abs() < 1e-5);
        assert!((tm - 22.3583e-3).abs() < 1e-6 && (te - 2.2563e-3).abs() < 1e-6);

        // The ZOH of kv / (s (tau_m s + 1)(tau_e s + 1)) reproduces Eq. 12.
        let z = ArxModel::from_continuous(kv, tm, te, TS).unwrap();
        for i in 0..3 {
            assert!((z.a[i] - m.a[i]).abs() < 1e-12);
            let rel = z.b[i] / m.b[i] - 1.0;
            println!("ZOH b{i} / Eq.12 b{i} - 1 = {rel:+.5}");
            assert!(rel.abs() < 0.005);
        }
        assert!(ArxModel::from_continuous(kv, tm, tm, TS).is_none());
        assert!(ArxModel::from_continuous(f64::NAN, tm, te, TS).is_none());

        // predict() is the difference equation.
        let (yh, uh) = ([3.0, 2.9, 2.7], [1.0, -2.0, 0.5]);
        let want =
            -m.a[0] * 3.0 - m.a[1] * 2.9 - m.a[2] * 2.7 + m.b[0] - 2.0 * m.b[1] + 0.5 * m.b[2];
        assert_eq!(m.predict(yh, uh), want);
        // A constant position with zero input stays put (integrator).
        assert!((m.predict([5.0; 3], [0.0; 3]) - 5.0).abs() < 1e-14);
        // Implausible models are recognised.
        let mut bad = m;
        bad.b = [-1e-6, -1e-6, -1e-6];
        assert!(!bad.is_plausible());
        let unstable = ArxModel::from_velocity_poles(1.01, 0.6, m.b);
        assert!(!unstable.is_plausible());
        bad.a[0] = f64::NAN;
        assert!(!bad.is_plausible());
    }
}
