//! Online identification of a stage axis' plant model: the paper's Eq. 12
//! (corrected), for the modified Smith predictor's internal model.
//!
//! # The model
//!
//! Each axis is a discrete third-order ARX model at `Ts = 1 ms` from the
//! drive voltage `u` (V) to the position `y` (mm):
//!
//! ```text
//! y[k] = -a0 y[k-1] - a1 y[k-2] - a2 y[k-3] + b0 u[k-1] + b1 u[k-2] + b2 u[k-3]
//! A(z) = z^3 + a0 z^2 + a1 z + a2 = (z - 1)(z - p1)(z - p2)
//! ```
//!
//! `p1` (about 0.956, `tau_m` about 22.4 ms) is the mechanical pole, `p2`
//! (about 0.642, `tau_e` about 2.26 ms) the electrical one, and the pole at
//! exactly 1 is the integrator from velocity to position. [`ArxModel`] holds
//! the six coefficients; [`ArxModel::eq12_corrected`] is the paper's model
//! with its printed pole 1.01367 replaced by 1.
//!
//! # What the estimators estimate
//!
//! Estimating the six coefficients directly is badly conditioned: `y` is
//! 1..100 mm, `a` is O(1), `b` is O(1e-6), and with the integrator the
//! regressors `y[k-1..k-3]` are almost collinear. The estimators instead
//!
//! 1. keep the integrator exact: the model is always
//!    `A(z) = (z - 1)(z^2 + c0 z + c1)`, so a published model integrates;
//! 2. describe the velocity part `w[k] = y[k] - y[k-1]`, a second-order ARX
//!    with the two motor poles and the same `b`, in delta form
//!    `z^2 + c0 z + c1 = (z - 1)^2 + alpha1 (z - 1) + alpha0`
//!    (`alpha0 = (1 - p1)(1 - p2)`, `alpha1 = 2 - p1 - p2`, velocity gain
//!    `kv = sum(b) / alpha0 / Ts`), with positions in um inside and every
//!    coefficient normalised by the same coefficient of a reference model;
//! 3. by default ([`Parameterisation::Physical`]) estimate only
//!    `theta = ln([kv, tau_m, tau_e] / reference)` of the DC-motor axis
//!    `kv / (s (tau_m s + 1)(tau_e s + 1))`, whose ZOH discretisation
//!    ([`ArxModel::from_continuous`]) gives the six coefficients: Eq. 12 is
//!    this model to 0.35 % on `b`. Three well-identified, O(1), physically
//!    meaningful parameters (the mass doubling is `ln tau_m += ln 2`), and
//!    `Q` is a relative random walk. [`Parameterisation::Free`] estimates the
//!    five normalised coefficients `[alpha1, alpha0, b0, b1, b2]` instead.
//!
//! # Why a joint (output-error) Kalman filter
//!
//! With 0.1 um of vision noise and a few volts of drive, the classical ARX
//! regression ([`Structure::EquationError`]: measured positions in the
//! regressor, `y = phi^T theta + v`) is useless for `tau_m`: the one-tick
//! acceleration that carries the pole information is smaller than the
//! `sqrt(6) sigma` of noise it is measured with, so least squares and a
//! Kalman filter on that regression converge to a biased model (the tests
//! measure `tau_m` some 20-40 % too long after 10 s; more data does not
//! help). The default, [`Structure::OutputError`], is a joint extended
//! Kalman filter on `z = [y, w, w_prev, theta]`: the noise-free position and
//! the last two velocities of the axis, driven by the measured input, plus
//! the random-walk parameters. Its measurement is the textbook
//! `y_meas[k] = y[k] + v[k]` with white `v`, so the noise never enters a
//! regressor, the estimate is consistent, and the innovation is the
//! one-step-ahead position prediction error. Parameter uncertainty reaches
//! the innovation variance through the state/parameter cross-covariance.
//!
//! Robustness:
//! * innovation gate on `e^2 / S` (chi-square 1 dof, 99.9 %): a gated sample
//!   does not touch the parameters and re-anchors the position state on the
//!   measurement, so a held step in the vision output (a glitch) costs one
//!   gated sample and no corruption;
//! * mismatch detector: when the smoothed NIS exceeds 1.5, the parameter
//!   covariance is faded (2 % per tick) until the innovations are explained
//!   again; this is what re-converges the filter in under a second after an
//!   abrupt plant change while `Q` stays small for a quiet steady state;
//!   after 25 consecutive gated samples the covariance is inflated, so the
//!   gate cannot lock a genuine change out;
//! * the measurement-noise variance is tracked from the third difference of
//!   the measured position (model-free), or from the innovations;
//! * low excitation (the parameters barely affect the prediction, e.g. at
//!   standstill) freezes the parameter covariance: no wind-up;
//! * an update that would leave the admissible region (unstable velocity
//!   model, non-positive gain, `tau_m < 1.05 tau_e`) keeps the parameters
//!   and only corrects the states; it is counted.
//!
//! [`RlsArx`] is the same filter with exponential forgetting `lambda` of the
//! parameter covariance instead of the random walk: on the equation-error
//! structure this is exactly RLS with forgetting, on the output-error one
//! the recursive prediction-error method.
//!
//! Output error assumes the input is not driven by the measurement noise
//! (open loop, or closed loop where the noise fed back is small against the
//! excitation); see the closed-loop test.
//!
//! # Update timing
//!
//! `update(u, y)` is called once per tick with `y`, the position measured at
//! this tick, and `u`, the voltage applied from this tick on (it first
//! affects the position of the next tick). Non-finite or absurd inputs are
//! skipped and counted; the estimators never panic and never allocate after
//! construction (fixed-size arrays, at most 8 x 8).

// Small fixed-size matrix algebra reads best with index loops.
#![allow(clippy::needless_range_loop)]

/// Sample period of the Eq.-12 model, seconds.
pub const TS: f64 = 1e-3;

/// Size of the parameter arrays: the five coefficient-space parameters
/// `[alpha1, alpha0, b0, b1, b2]`.
pub const NP: usize = 5;

/// Names of the coefficient-space parameters ([`OnlineArx::parameters`],
/// and [`OnlineArx::covariance_diag`] with [`Parameterisation::Free`]).
pub const COEF_NAMES: [&str; NP] = ["alpha1", "alpha0", "b0", "b1", "b2"];

/// Names of the parameters of [`Parameterisation::Physical`] (the first
/// three entries of [`OnlineArx::covariance_diag`]).
pub const PHYSICAL_NAMES: [&str; 3] = ["ln kv", "ln tau_m", "ln tau_e"];

/// The chi-square 1-degree-of-freedom 99.9 % quantile: the default gate on
/// the normalised innovation squared.
pub const CHI2_1DOF_999: f64 = 10.828;

/// Drive voltages beyond this magnitude are treated as invalid input (V).
const U_LIMIT: f64 = 1e6;
/// Positions beyond this magnitude are treated as invalid input (mm).
const Y_LIMIT: f64 = 1e9;
/// Stability margin required of the velocity denominator's poles.
const SCHUR_MARGIN: f64 = 1e-9;

type Vec5 = [f64; NP];
type Mat5 = [[f64; NP]; NP];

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

/// The parameter vector the filters estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Parameterisation {
    /// Default, grey box: `theta = ln([kv, tau_m, tau_e] / reference)`, the
    /// model being the ZOH of `kv / (s (tau_m s + 1)(tau_e s + 1))`
    /// ([`ArxModel::from_continuous`]). Three well-identified parameters;
    /// `tau_m >= 1.05 tau_e` is enforced.
    Physical,
    /// Black box: the five normalised coefficients `[alpha1, alpha0, b0, b1,
    /// b2] / reference` (any stable integrating model with positive gain).
    /// With slow excitation the split of `sum(b)` over `b0..b2` is barely
    /// observable (sub-millisecond effects against 0.1 um of noise), so those
    /// directions stay uncertain and `tau_m` is somewhat noisier than with
    /// [`Parameterisation::Physical`].
    Free,
}

/// The noise structure the filter assumes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Structure {
    /// Output error (default): joint extended Kalman filter on the
    /// noise-free axis states and the parameters, measurement
    /// `y_meas = y + v`. Consistent under white position noise.
    OutputError,
    /// Equation error (classical ARX): Kalman filter / RLS on the regression
    /// of the measured velocity on measured past velocities and inputs.
    /// Biased under position noise; kept for comparison.
    EquationError,
}

/// Online estimation of the position measurement-noise variance `R`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseEstimate {
    /// Keep [`EstimatorConfig::meas_noise_var`].
    Fixed,
    /// Covariance matching on the innovations: `R <- (1 - m) R + m (e^2 -
    /// h^T P h)` (each `e^2` clipped at the gate). Also absorbs model
    /// mismatch into `R`, which blunts the gate and the mismatch detector
    /// after a plant change.
    Innovations,
    /// Default: from the third difference of the measured position,
    /// `sigma^2 = E[(y[k] - 3y[k-1] + 3y[k-2] - y[k-3])^2] / 20`, each sample
    /// clipped at the gate. Model-free: at 1 kHz the plant's own third
    /// difference (jerk) is some 0.01 um against 0.45 um of differenced
    /// noise, so model errors do not leak into `R`. Assumes white noise.
    HighFrequency,
}

/// Settings shared by [`KalmanArx`] and [`RlsArx`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// What is estimated.
    pub parameterisation: Parameterisation,
    /// Regressor structure.
    pub structure: Structure,
    /// Model the estimate starts from (forced integrating; replaced by the
    /// reference, then by Eq. 12, if not representable or admissible).
    pub initial: ArxModel,
    /// Model whose parameter magnitudes normalise the estimated parameters
    /// (replaced by Eq. 12 if not plausible, or, physical, without two real
    /// velocity poles in (0, 1)).
    pub reference: ArxModel,
    /// Initial variance of each estimated parameter (relative variance:
    /// 0.1 is a 32 % standard deviation).
    pub initial_variance: f64,
    /// Variance of the position measurement noise, mm^2 (1e-8 is 0.1 um RMS):
    /// fixed, or the starting value of the online estimate.
    pub meas_noise_var: f64,
    /// How the measurement-noise variance is tracked online.
    pub noise_estimate: NoiseEstimate,
    /// Weight of the newest sample in the noise estimate (exponential
    /// forgetting, per tick; 1e-3 is a memory of about 1 s).
    pub noise_memory: f64,
    /// Innovation gate: a sample whose normalised innovation squared exceeds
    /// this does not update the estimate. `None` disables the gate.
    pub gate: Option<f64>,
    /// After this many consecutive gated samples the estimator assumes the
    /// plant, not the sensor, changed: it inflates the covariance by
    /// `lockout_inflation` so that the gate opens again. 0 disables.
    pub max_consecutive_gated: u32,
    /// Relative variance added to every parameter on a gate lockout.
    pub lockout_inflation: f64,
    /// Low-excitation threshold: on ticks where the squared gradient of the
    /// prediction w.r.t. the parameters is below `min_excitation` times the
    /// measurement-noise variance (e.g. at standstill) the parameter
    /// covariance gets no random walk, forgetting or fading (no wind-up).
    pub min_excitation: f64,
    /// Model-mismatch detector: when the exponentially smoothed normalised
    /// innovation squared (each sample clipped at the gate) exceeds this, the
    /// parameter covariance is faded (divided by `fading`) every tick until
    /// the innovations are explained again. About 1 on a matching model;
    /// `f64::INFINITY` disables.
    pub mismatch_threshold: f64,
    /// Weight of the newest sample in the smoothed NIS (0.01: about 100 ticks).
    pub mismatch_memory: f64,
    /// Covariance fading factor per mismatched tick (0.98: +2 % per tick).
    pub fading: f64,
    /// Upper bound on each parameter variance.
    pub max_variance: f64,
    /// Output error: ticks after a (re)start during which only the states
    /// are updated (the velocity is not yet known).
    pub settle_ticks: u32,
    /// Output error: random-walk variance per tick of the position state
    /// (mm^2): unmodelled drift the filter lets the measurement correct.
    pub position_noise_var: f64,
    /// Output error: random-walk variance per tick of the velocity state
    /// ((mm/tick)^2): unmodelled force disturbances.
    pub velocity_noise_var: f64,
    /// Internal position unit in mm (1e-3: work in um). Only conditioning.
    pub position_scale: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            parameterisation: Parameterisation::Physical,
            structure: Structure::OutputError,
            initial: ArxModel::eq12_corrected(),
            reference: ArxModel::eq12_corrected(),
            initial_variance: 0.1,
            meas_noise_var: 1e-8,
            noise_estimate: NoiseEstimate::HighFrequency,
            noise_memory: 1e-3,
            gate: Some(CHI2_1DOF_999),
            max_consecutive_gated: 25,
            lockout_inflation: 1e-2,
            min_excitation: 1e-2,
            mismatch_threshold: 1.5,
            mismatch_memory: 1e-2,
            fading: 0.98,
            max_variance: 0.1,
            settle_ticks: 50,
            position_noise_var: 1e-12,
            velocity_noise_var: 1e-14,
            position_scale: 1e-3,
        }
    }
}

/// What an update did with its sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateStatus {
    /// The estimate was updated.
    Updated,
    /// The innovation failed the gate; the estimate was not updated.
    Gated,
    /// The update would have left the admissible region (unstable velocity
    /// model, non-positive gain, `tau_m < 1.05 tau_e`): the parameters were
    /// kept (output error: only the states were corrected).
    Rejected,
    /// Start-up or restart after invalid input: the history or the states
    /// are being (re)built; the parameters were not updated.
    Warmup,
    /// `u` or `y` was not finite (or absurdly large); the sample was skipped.
    InvalidInput,
}

/// The result of one [`OnlineArx::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Update {
    /// One-step-ahead position prediction error `y - y_hat` (mm); NaN when no
    /// prediction was made (warm-up, invalid input).
    pub innovation: f64,
    /// Predicted variance of the innovation (mm^2); NaN when no prediction.
    pub s: f64,
    /// Normalised innovation squared `innovation^2 / s`.
    pub nis: f64,
    /// The innovation gate rejected this sample.
    pub gated: bool,
    /// What happened.
    pub status: UpdateStatus,
}

impl Update {
    fn skipped(status: UpdateStatus) -> Self {
        Self {
            innovation: f64::NAN,
            s: f64::NAN,
            nis: f64::NAN,
            gated: false,
            status,
        }
    }
}

/// Event counters of an estimator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Calls to `update`.
    pub ticks: u64,
    /// Samples that updated the estimate.
    pub updates: u64,
    /// Samples rejected by the innovation gate.
    pub gated: u64,
    /// Ticks on which low excitation froze the parameter covariance.
    pub low_excitation: u64,
    /// Samples with a non-finite (or absurd) `u` or `y`.
    pub invalid_inputs: u64,
    /// Samples spent (re)building the history or the states.
    pub warmup: u64,
    /// Parameter updates discarded because they left the admissible region
    /// (or numerical trouble).
    pub rejected: u64,
    /// Gate lockouts resolved by inflating the covariance.
    pub lockouts: u64,
    /// Ticks on which the mismatch detector faded the covariance.
    pub faded: u64,
}

/// The interface shared by [`KalmanArx`] and [`RlsArx`].
pub trait OnlineArx {
    /// Process one tick: `u` the voltage applied from this tick on, `y` the
    /// position measured at this tick (mm).
    fn update(&mut self, u: f64, y: f64) -> Update;
    /// The current estimate in Eq.-12 form (always integrating and, by the
    /// stability projection, plausible).
    fn model(&self) -> ArxModel;
    /// Variances of the estimated parameters: physical, the first three are
    /// those of `ln kv`, `ln tau_m`, `ln tau_e` ([`PHYSICAL_NAMES`]; the rest
    /// 0); free, those of the five coefficients normalised by the reference
    /// ([`COEF_NAMES`]). Either way `sqrt` is a relative standard deviation.
    fn covariance_diag(&self) -> [f64; NP];
    /// The coefficient-space parameters `[alpha1, alpha0, b0, b1, b2]` of the
    /// estimate (`b` in mm/V).
    fn parameters(&self) -> [f64; NP];
    /// Event counters.
    fn counters(&self) -> Counters;
    /// Current (estimated) position measurement-noise variance, mm^2.
    fn meas_noise_var(&self) -> f64;
    /// Add `rel_var` to every estimated parameter variance (for a plant
    /// change known to the caller, e.g. a payload swap). Ignored unless
    /// finite and positive.
    fn inflate_covariance(&mut self, rel_var: f64);
    /// The smoothed (clipped) normalised innovation squared: about 1 while
    /// the model explains the data, above
    /// [`EstimatorConfig::mismatch_threshold`] while the filter is fading its
    /// covariance to re-converge (a reason not to publish the model yet).
    fn smoothed_nis(&self) -> f64;
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Algo {
    Kalman { q: Vec5 },
    Rls { lambda: f64 },
}

/// Largest filter dimension: three output-error states plus five parameters.
const MAXD: usize = 8;
/// Output-error states: position, velocity, previous velocity.
const NS: usize = 3;
type VecD = [f64; MAXD];
type MatD = [[f64; MAXD]; MAXD];

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y.iter()).map(|(a, b)| a * b).sum()
}

fn mat_vec(m: &MatD, x: &VecD) -> VecD {
    let mut out = [0.0; MAXD];
    for (o, row) in out.iter_mut().zip(m.iter()) {
        *o = dot(row, x);
    }
    out
}

/// `a b` for square matrices of active size `d`.
fn mat_mul(a: &MatD, b: &MatD, d: usize) -> MatD {
    let mut out = [[0.0; MAXD]; MAXD];
    for i in 0..d {
        for j in 0..d {
            out[i][j] = (0..d).map(|l| a[i][l] * b[l][j]).sum();
        }
    }
    out
}

/// `a p a^T`, symmetrised, for active size `d`.
fn congruence(a: &MatD, p: &MatD, d: usize) -> MatD {
    let ap = mat_mul(a, p, d);
    let mut out = [[0.0; MAXD]; MAXD];
    for i in 0..d {
        for j in i..d {
            let v: f64 = (0..d).map(|l| ap[i][l] * a[j][l]).sum();
            out[i][j] = v;
            out[j][i] = v;
        }
    }
    out
}

/// Joseph-form covariance update for a scalar measurement with row `h`,
/// gain `k` and noise variance `r`: `(I - k h^T) P (I - k h^T)^T + r k k^T`.
fn joseph(p: &MatD, k: &VecD, h: &VecD, r: f64, d: usize) -> MatD {
    let mut m = [[0.0; MAXD]; MAXD];
    for i in 0..d {
        for j in 0..d {
            m[i][j] = if i == j { 1.0 } else { 0.0 } - k[i] * h[j];
        }
    }
    let mut out = congruence(&m, p, d);
    for i in 0..d {
        for j in 0..d {
            out[i][j] += r * k[i] * k[j];
        }
    }
    out
}

/// Rescale rows/columns `from..d` of a covariance so that none of their
/// diagonals exceeds `max` (a congruence, so positive semi-definiteness is
/// kept).
fn cap_diag(p: &mut MatD, from: usize, d: usize, max: f64) {
    for i in from..d {
        if p[i][i] > max {
            let f = (max / p[i][i]).sqrt();
            for j in 0..d {
                p[i][j] *= f;
                p[j][i] *= f;
            }
        }
    }
}

fn all_finite(p: &MatD) -> bool {
    p.iter().flatten().all(|x| x.is_finite())
}

/// Coefficient-space parameters `[alpha1, alpha0, b/ys]` of an integrating
/// model (internal units).
fn internal_params(m: &ArxModel, ys: f64) -> Vec5 {
    let [c0, c1] = m.velocity_denominator();
    [
        c0 + 2.0,
        1.0 + c0 + c1,
        m.b[0] / ys,
        m.b[1] / ys,
        m.b[2] / ys,
    ]
}

/// `(kv, tau_m, tau_e)` of a model with two real velocity poles in (0, 1).
fn physical_of(m: &ArxModel) -> Option<[f64; 3]> {
    let kv = m.velocity_gain();
    let tm = m.mechanical_time_constant()?;
    let te = m.electrical_time_constant()?;
    (kv.is_finite() && kv > 0.0 && tm > te * PHYS_TAU_RATIO).then_some([kv, tm, te])
}

/// Smallest accepted `tau_m / tau_e` for the physical parameterisation (the
/// ZOH model is symmetric in the two time constants and singular where they
/// coincide).
const PHYS_TAU_RATIO: f64 = 1.05;
/// Log-parameter step of the numerical Jacobian.
const JAC_STEP: f64 = 1e-5;
/// Output error: initial velocity variance after a (re)start, internal units
/// ((10 um/tick)^2, i.e. 10 mm/s RMS).
const VEL_VAR0: f64 = 100.0;

/// The shared estimator machinery; `algo` selects Kalman or RLS.
///
/// Output error: a joint extended Kalman filter on `z = [y, w, w_prev,
/// theta]` (position, velocity, previous velocity of the noise-free axis,
/// parameters) with the measurement `y_meas = y + v`. Equation error: a
/// Kalman filter on `z = theta` with the regression measurement.
#[derive(Clone, Debug)]
struct Core {
    cfg: EstimatorConfig,
    algo: Algo,
    /// Number of estimated parameters (5 free, 3 physical).
    n: usize,
    /// Index of the first parameter in `z` (3 output error, 0 equation error).
    off: usize,
    /// Normalisation of the coefficient vector: internal coefficient =
    /// `coef * scale`.
    scale: Vec5,
    /// Physical parameterisation: reference `(kv, tau_m, tau_e)`.
    phys_ref: [f64; 3],
    /// Filter state: output-error states (internal units) then parameters:
    /// the normalised coefficients (free) or `ln(x / x_ref)` of
    /// `(kv, tau_m, tau_e)` (physical).
    z: VecD,
    /// Covariance of `z`.
    p: MatD,
    /// Normalised coefficients `[alpha1, alpha0, b0, b1, b2] / scale` of the
    /// current parameters.
    coef: Vec5,
    /// `d coef_i / d theta_j` (first `n` columns used).
    jac: Mat5,
    /// Measurement-noise variance of the filter's scalar measurement,
    /// internal units: `noise_factor * sigma2`.
    r: f64,
    /// Position measurement-noise variance, internal units (um^2).
    sigma2: f64,
    sigma2_floor: f64,
    /// Measurement-noise variance per unit position-noise variance.
    noise_factor: f64,
    /// `[u[k-1], u[k-2], u[k-3]]`.
    u_hist: [f64; 3],
    /// Consecutive valid inputs in `u_hist` (saturating).
    u_valid: u32,
    /// `[y[k-1], y[k-2], y[k-3]]` (mm).
    y_hist: [f64; 3],
    /// Consecutive valid positions up to the last tick (saturating).
    y_valid: u32,
    /// Equation error: measured `[dy[k-1], dy[k-2]]` (internal units).
    dy_hist: [f64; 2],
    /// Output error: the states are anchored to a measurement and valid.
    anchored: bool,
    /// Output error: ticks since the states were anchored.
    age: u32,
    consecutive_gated: u32,
    /// Smoothed, clipped normalised innovation squared.
    nis_avg: f64,
    counters: Counters,
}

impl Core {
    fn new(cfg: EstimatorConfig, algo: Algo) -> Self {
        let cfg = sanitise(cfg);
        let ys = cfg.position_scale;
        let rp = internal_params(&cfg.reference, ys);
        let bmax = rp[2].abs().max(rp[3].abs()).max(rp[4].abs());
        let scale = [
            rp[0].abs().max(1e-6),
            rp[1].abs().max(1e-9),
            rp[2].abs().max(1e-3 * bmax),
            rp[3].abs().max(1e-3 * bmax),
            rp[4].abs().max(1e-3 * bmax),
        ];
        let (off, noise_factor) = match cfg.structure {
            Structure::OutputError => (NS, 1.0),
            Structure::EquationError => {
                (0, 1.0 + cfg.reference.a.iter().map(|a| a * a).sum::<f64>())
            }
        };
        let sigma2 = cfg.meas_noise_var / (ys * ys);
        let n = match cfg.parameterisation {
            Parameterisation::Physical => 3,
            Parameterisation::Free => NP,
        };
        let mut core = Self {
            cfg,
            algo,
            n,
            off,
            scale,
            phys_ref: physical_of(&cfg.reference).unwrap_or([1.0; 3]),
            z: [0.0; MAXD],
            p: [[0.0; MAXD]; MAXD],
            coef: [1.0; NP],
            jac: [[0.0; NP]; NP],
            r: noise_factor * sigma2,
            sigma2,
            sigma2_floor: 1e-4 * sigma2,
            noise_factor,
            u_hist: [0.0; 3],
            u_valid: 0,
            y_hist: [0.0; 3],
            y_valid: 0,
            dy_hist: [0.0; 2],
            anchored: false,
            age: 0,
            consecutive_gated: 0,
            nis_avg: 1.0,
            counters: Counters::default(),
        };
        let start = [cfg.initial, cfg.reference, ArxModel::eq12_corrected()]
            .into_iter()
            .filter_map(|m| {
                let th = core.theta_of_model(&m)?;
                let (c, j) = core.map(&th)?;
                Some((th, c, j))
            })
            .next();
        if let Some((th, c, j)) = start {
            core.z[off..off + n].copy_from_slice(&th[..n]);
            core.coef = c;
            core.jac = j;
        }
        for i in off..off + n {
            core.p[i][i] = cfg.initial_variance;
        }
        core
    }

    fn dim(&self) -> usize {
        self.off + self.n
    }

    /// Parameter vector of an (integrating-forced) model, if representable.
    fn theta_of_model(&self, m: &ArxModel) -> Option<Vec5> {
        match self.cfg.parameterisation {
            Parameterisation::Free => {
                let t = internal_params(m, self.cfg.position_scale);
                let mut c = [0.0; NP];
                for i in 0..NP {
                    c[i] = t[i] / self.scale[i];
                }
                Some(c)
            }
            Parameterisation::Physical => {
                let ph = physical_of(m)?;
                let mut th = [0.0; NP];
                for i in 0..3 {
                    th[i] = (ph[i] / self.phys_ref[i]).ln();
                }
                Some(th)
            }
        }
    }

    /// Normalised coefficients of a parameter vector, if it is admissible:
    /// finite, stable velocity model with positive gain (and, physical,
    /// `tau_m / tau_e >= 1.05`).
    fn coef_of(&self, th: &Vec5) -> Option<Vec5> {
        if !th[..self.n].iter().all(|x| x.is_finite()) {
            return None;
        }
        let c = match self.cfg.parameterisation {
            Parameterisation::Free => *th,
            Parameterisation::Physical => {
                if th[..3].iter().any(|x| x.abs() > 20.0) {
                    return None;
                }
                let kv = self.phys_ref[0] * th[0].exp();
                let tm = self.phys_ref[1] * th[1].exp();
                let te = self.phys_ref[2] * th[2].exp();
                if tm < te * PHYS_TAU_RATIO {
                    return None;
                }
                let m = ArxModel::from_continuous(kv, tm, te, TS)?;
                let t = internal_params(&m, self.cfg.position_scale);
                let mut c = [0.0; NP];
                for i in 0..NP {
                    c[i] = t[i] / self.scale[i];
                }
                c
            }
        };
        self.coef_ok(&c).then_some(c)
    }

    /// Coefficients and Jacobian `d coef / d theta` of a parameter vector.
    fn map(&self, th: &Vec5) -> Option<(Vec5, Mat5)> {
        let c = self.coef_of(th)?;
        let mut j = [[0.0; NP]; NP];
        match self.cfg.parameterisation {
            Parameterisation::Free => {
                for (i, row) in j.iter_mut().enumerate() {
                    row[i] = 1.0;
                }
            }
            Parameterisation::Physical => {
                for col in 0..3 {
                    let (mut hi, mut lo) = (*th, *th);
                    hi[col] += JAC_STEP;
                    lo[col] -= JAC_STEP;
                    let (ch, cl) = (self.coef_of(&hi)?, self.coef_of(&lo)?);
                    for i in 0..NP {
                        j[i][col] = (ch[i] - cl[i]) / (2.0 * JAC_STEP);
                    }
                }
            }
        }
        Some((c, j))
    }

    /// `(c0, c1)` of the velocity denominator for normalised coefficients `c`.
    fn velocity_den(&self, c: &Vec5) -> (f64, f64) {
        let a1 = c[0] * self.scale[0];
        let a0 = c[1] * self.scale[1];
        (a1 - 2.0, a0 - a1 + 1.0)
    }

    /// Finite, velocity model Schur-stable, positive gain.
    fn coef_ok(&self, c: &Vec5) -> bool {
        if !c.iter().all(|x| x.is_finite()) {
            return false;
        }
        let (c0, c1) = self.velocity_den(c);
        let stable = c1.abs() < 1.0 - SCHUR_MARGIN && c0.abs() < 1.0 + c1 - SCHUR_MARGIN;
        let bsum: f64 = (2..NP).map(|i| c[i] * self.scale[i]).sum();
        stable && bsum > 0.0
    }

    /// Normalised regressor `d w / d coef` and the velocity prediction
    /// `w = 2 w1 - w2 + phi . coef` for velocity history `(w1, w2)` and input
    /// history `uh = [u[k-1], u[k-2], u[k-3]]`.
    fn regression(&self, w1: f64, w2: f64, uh: &[f64; 3]) -> (Vec5, f64) {
        let s = &self.scale;
        let phi = [
            -(w1 - w2) * s[0],
            -w2 * s[1],
            uh[0] * s[2],
            uh[1] * s[3],
            uh[2] * s[4],
        ];
        let pred = 2.0 * w1 - w2 + dot(&phi, &self.coef);
        (phi, pred)
    }

    /// `J^T g`: a coefficient gradient mapped to the parameters.
    fn to_theta(&self, g: &Vec5) -> Vec5 {
        let mut h = [0.0; NP];
        for (j, hj) in h.iter_mut().enumerate().take(self.n) {
            *hj = (0..NP).map(|i| self.jac[i][j] * g[i]).sum();
        }
        h
    }

    fn step(&mut self, u: f64, y: f64) -> Update {
        self.counters.ticks += 1;
        let u_ok = u.is_finite() && u.abs() <= U_LIMIT;
        let y_ok = y.is_finite() && y.abs() <= Y_LIMIT;
        if !(u_ok && y_ok) {
            self.counters.invalid_inputs += 1;
        }
        let ys = self.cfg.position_scale;
        let dy = (y_ok && self.y_valid >= 1).then(|| (y - self.y_hist[0]) / ys);
        if self.cfg.noise_estimate == NoiseEstimate::HighFrequency && y_ok && self.y_valid >= 3 {
            let h = &self.y_hist;
            let d3 = (y - 3.0 * h[0] + 3.0 * h[1] - h[2]) / ys;
            let clip = self.cfg.gate.unwrap_or(CHI2_1DOF_999) * self.sigma2;
            self.track_sigma2((d3 * d3 / 20.0).min(clip));
        }

        let oe = self.cfg.structure == Structure::OutputError;
        let mut excitation = None;
        let out = if !(u_ok && y_ok) {
            Update::skipped(UpdateStatus::InvalidInput)
        } else if oe {
            self.measure_oe(y / ys)
        } else {
            let (o, x) = self.measure_ee(dy);
            excitation = x;
            o
        };

        // Time update with this tick's input.
        if oe {
            if u_ok && self.u_valid >= 2 && self.anchored {
                self.propagate_oe(u);
            } else {
                // Missing input: restart the states from the next measurement.
                self.anchored = false;
            }
        } else {
            if let Some(x) = excitation {
                self.propagate_theta(x);
            }
            if let Some(dy) = dy {
                self.dy_hist = [dy, self.dy_hist[0]];
            }
        }

        self.u_hist = [if u_ok { u } else { 0.0 }, self.u_hist[0], self.u_hist[1]];
        self.u_valid = if u_ok {
            self.u_valid.saturating_add(1)
        } else {
            0
        };
        if y_ok {
            self.y_hist = [y, self.y_hist[0], self.y_hist[1]];
            self.y_valid = self.y_valid.saturating_add(1);
        } else {
            self.y_valid = 0;
        }
        out
    }

    /// Output error: measurement update with the position `yi` (internal
    /// units).
    fn measure_oe(&mut self, yi: f64) -> Update {
        if !self.anchored {
            self.anchor(yi, true);
            self.counters.warmup += 1;
            return Update::skipped(UpdateStatus::Warmup);
        }
        let mut h = [0.0; MAXD];
        h[0] = 1.0;
        let e = yi - self.z[0];
        let settling = self.age < self.cfg.settle_ticks;
        let mut out = self.measurement_update(&h, e, settling);
        if out.gated {
            // A held step in the measurement costs one gated sample.
            self.anchor(yi, false);
        }
        if settling && out.status == UpdateStatus::Updated {
            self.counters.warmup += 1;
            out.status = UpdateStatus::Warmup;
        }
        out.innovation *= self.cfg.position_scale;
        out.s *= self.cfg.position_scale * self.cfg.position_scale;
        out
    }

    /// Output error: set the position state to the measurement `yi`,
    /// uncorrelated with the rest; `fresh` also restarts the velocity states.
    fn anchor(&mut self, yi: f64, fresh: bool) {
        let d = self.dim();
        let reset = if fresh { NS } else { 1 };
        for i in 0..reset {
            for j in 0..d {
                self.p[i][j] = 0.0;
                self.p[j][i] = 0.0;
            }
        }
        self.z[0] = yi;
        self.p[0][0] = self.r;
        if fresh {
            self.z[1] = 0.0;
            self.z[2] = 0.0;
            self.p[1][1] = VEL_VAR0;
            self.p[2][2] = VEL_VAR0;
            self.anchored = true;
            self.age = 0;
        }
    }

    /// Output error: propagate `[y, w, w_prev, theta]` one tick with input
    /// `u` (the voltage applied from this tick on).
    fn propagate_oe(&mut self, u: f64) {
        let d = self.dim();
        let (w, wp) = (self.z[1], self.z[2]);
        let uh = [u, self.u_hist[0], self.u_hist[1]];
        let (phi, w_next) = self.regression(w, wp, &uh);
        let (c0, c1) = self.velocity_den(&self.coef);
        let g = self.to_theta(&phi);
        let mut f = [[0.0; MAXD]; MAXD];
        for (i, row) in f.iter_mut().enumerate().take(d) {
            row[i] = 1.0;
        }
        // w+ = -c0 w - c1 w_prev + b . u ; y+ = y + w+ ; w_prev+ = w.
        f[1] = [0.0; MAXD];
        f[1][1] = -c0;
        f[1][2] = -c1;
        f[1][NS..NS + self.n].copy_from_slice(&g[..self.n]);
        f[0] = f[1];
        f[0][0] = 1.0;
        f[2] = [0.0; MAXD];
        f[2][1] = 1.0;
        let mut p = congruence(&f, &self.p, d);
        let ys2 = self.cfg.position_scale * self.cfg.position_scale;
        p[0][0] += self.cfg.position_noise_var / ys2;
        p[1][1] += self.cfg.velocity_noise_var / ys2;
        p[0][0] += self.cfg.velocity_noise_var / ys2;
        p[0][1] += self.cfg.velocity_noise_var / ys2;
        p[1][0] += self.cfg.velocity_noise_var / ys2;
        let y_next = self.z[0] + w_next;
        if !(all_finite(&p) && w_next.is_finite() && y_next.abs() < 1e15) {
            // Numerical trouble: restart the states from the next measurement.
            self.counters.rejected += 1;
            self.anchored = false;
            return;
        }
        self.p = p;
        self.z[0] = y_next;
        self.z[2] = w;
        self.z[1] = w_next;
        self.age = self.age.saturating_add(1);
        self.propagate_theta(dot(&g, &g));
    }

    /// Time update of the parameter block: random walk (Kalman) or
    /// forgetting (RLS), covariance fading on a detected mismatch, all only
    /// when the parameters are excited (`excitation`: squared gradient of the
    /// prediction w.r.t. the parameters).
    fn propagate_theta(&mut self, excitation: f64) {
        let (off, d) = (self.off, self.dim());
        let low = excitation.is_nan() || excitation < self.cfg.min_excitation * self.r;
        if low {
            self.counters.low_excitation += 1;
            return;
        }
        let mut scale = 1.0;
        if let Algo::Rls { lambda } = self.algo {
            scale /= lambda;
        }
        if self.nis_avg > self.cfg.mismatch_threshold {
            scale /= self.cfg.fading;
            self.counters.faded += 1;
        }
        if scale != 1.0 {
            let f = scale.sqrt();
            for i in off..d {
                for j in 0..d {
                    self.p[i][j] *= f;
                    self.p[j][i] *= f;
                }
            }
        }
        if let Algo::Kalman { q } = self.algo {
            for i in 0..self.n {
                self.p[off + i][off + i] += q[i];
            }
        }
        cap_diag(&mut self.p, off, d, self.cfg.max_variance);
    }

    /// Equation error: regression measurement update from the measured
    /// velocity `dy`. Returns the report and, if a regression was made, the
    /// excitation measure for the time update.
    fn measure_ee(&mut self, dy: Option<f64>) -> (Update, Option<f64>) {
        let ready = self.u_valid >= 3 && self.y_valid >= 3;
        let Some(dy) = dy.filter(|_| ready) else {
            self.counters.warmup += 1;
            return (Update::skipped(UpdateStatus::Warmup), None);
        };
        let (phi, pred) = self.regression(self.dy_hist[0], self.dy_hist[1], &self.u_hist);
        let g = self.to_theta(&phi);
        let mut h = [0.0; MAXD];
        h[..self.n].copy_from_slice(&g[..self.n]);
        let mut out = self.measurement_update(&h, dy - pred, false);
        out.innovation *= self.cfg.position_scale;
        out.s *= self.cfg.position_scale * self.cfg.position_scale;
        (out, Some(dot(&g, &g)))
    }

    /// Scalar measurement update `e = h . (z_true - z) + noise`: gate,
    /// Joseph update, admissibility of the new parameters. `freeze` keeps
    /// the parameters (states only). Innovation and `s` in internal units.
    fn measurement_update(&mut self, h: &VecD, e: f64, freeze: bool) -> Update {
        let (off, d) = (self.off, self.dim());
        let r = self.r;
        let ph = mat_vec(&self.p, h);
        let hph = dot(h, &ph).max(0.0);
        let s = hph + r;
        let nis = e * e / s;
        let gated = self.cfg.gate.is_some_and(|g| nis.is_nan() || nis > g);
        let mut out = Update {
            innovation: e,
            s,
            nis,
            gated,
            status: UpdateStatus::Updated,
        };
        if !e.is_finite() {
            out.status = UpdateStatus::Rejected;
            self.counters.rejected += 1;
            return out;
        }
        if !freeze {
            let clip = self.cfg.gate.unwrap_or(CHI2_1DOF_999);
            let m = self.cfg.mismatch_memory;
            self.nis_avg = (1.0 - m) * self.nis_avg + m * nis.min(clip);
        }
        if self.cfg.noise_estimate == NoiseEstimate::Innovations {
            let e2 = match self.cfg.gate {
                Some(g) => (e * e).min(g * s),
                None => e * e,
            };
            self.track_sigma2((e2 - hph) / self.noise_factor);
        }
        if gated {
            self.counters.gated += 1;
            self.consecutive_gated += 1;
            let max = self.cfg.max_consecutive_gated;
            if max > 0 && self.consecutive_gated >= max {
                for i in off..d {
                    self.p[i][i] += self.cfg.lockout_inflation;
                }
                cap_diag(&mut self.p, off, d, self.cfg.max_variance);
                self.consecutive_gated = 0;
                self.counters.lockouts += 1;
            }
            out.status = UpdateStatus::Gated;
            return out;
        }
        self.consecutive_gated = 0;

        let mut k = [0.0; MAXD];
        for i in 0..d {
            k[i] = ph[i] / s;
        }
        let mut rejected = false;
        loop {
            if freeze || rejected {
                for ki in k.iter_mut().take(d).skip(off) {
                    *ki = 0.0;
                }
            }
            let mut pn = joseph(&self.p, &k, h, r, d);
            cap_diag(&mut pn, off, d, self.cfg.max_variance);
            let mut z = self.z;
            for i in 0..d {
                z[i] += k[i] * e;
            }
            let finite = all_finite(&pn) && (0..d).all(|i| pn[i][i] >= 0.0);
            let mapped = if freeze || rejected {
                Some((self.coef, self.jac))
            } else {
                let mut th = [0.0; NP];
                th[..self.n].copy_from_slice(&z[off..d]);
                self.map(&th)
            };
            match mapped {
                Some((c, j)) if finite => {
                    self.z = z;
                    self.p = pn;
                    self.coef = c;
                    self.jac = j;
                    break;
                }
                _ if !(freeze || rejected) && off > 0 => {
                    // Keep the parameters, still correct the states.
                    rejected = true;
                }
                _ => {
                    rejected = true;
                    break;
                }
            }
        }
        if rejected {
            self.counters.rejected += 1;
            out.status = UpdateStatus::Rejected;
        } else if !freeze {
            self.counters.updates += 1;
        }
        out
    }

    /// Exponentially weighted update of the position-noise variance.
    fn track_sigma2(&mut self, sample: f64) {
        let m = self.cfg.noise_memory;
        let s2 = (1.0 - m) * self.sigma2 + m * sample;
        if s2.is_finite() {
            self.sigma2 = s2.max(self.sigma2_floor);
            self.r = self.noise_factor * self.sigma2;
        }
    }

    fn parameters(&self) -> Vec5 {
        let mut t = [0.0; NP];
        for i in 0..NP {
            t[i] = self.coef[i] * self.scale[i];
        }
        let ys = self.cfg.position_scale;
        for x in t.iter_mut().skip(2) {
            *x *= ys;
        }
        t
    }

    fn model(&self) -> ArxModel {
        let (c0, c1) = self.velocity_den(&self.coef);
        let t = self.parameters();
        ArxModel::from_velocity_denominator([c0, c1], [t[2], t[3], t[4]])
    }

    fn covariance_diag(&self) -> Vec5 {
        let mut d = [0.0; NP];
        for (i, di) in d.iter_mut().enumerate().take(self.n) {
            *di = self.p[self.off + i][self.off + i];
        }
        d
    }

    fn meas_noise_var(&self) -> f64 {
        let ys = self.cfg.position_scale;
        self.sigma2 * ys * ys
    }

    fn inflate(&mut self, rel_var: f64) {
        if rel_var.is_finite() && rel_var > 0.0 {
            let (off, d) = (self.off, self.dim());
            for i in off..d {
                self.p[i][i] += rel_var;
            }
            cap_diag(&mut self.p, off, d, self.cfg.max_variance);
        }
    }
}

/// Replace unusable settings by their defaults.
fn sanitise(mut cfg: EstimatorConfig) -> EstimatorConfig {
    let d = EstimatorConfig::default();
    let pos = |x: f64| x.is_finite() && x > 0.0;
    let nonneg = |x: f64| x.is_finite() && x >= 0.0;
    if !pos(cfg.position_scale) {
        cfg.position_scale = d.position_scale;
    }
    if !pos(cfg.initial_variance) {
        cfg.initial_variance = d.initial_variance;
    }
    if !pos(cfg.meas_noise_var) {
        cfg.meas_noise_var = d.meas_noise_var;
    }
    if !(pos(cfg.noise_memory) && cfg.noise_memory < 1.0) {
        cfg.noise_memory = d.noise_memory;
    }
    if cfg.gate.is_some_and(|g| !pos(g)) {
        cfg.gate = d.gate;
    }
    if !nonneg(cfg.lockout_inflation) {
        cfg.lockout_inflation = d.lockout_inflation;
    }
    if !nonneg(cfg.min_excitation) {
        cfg.min_excitation = d.min_excitation;
    }
    if cfg.mismatch_threshold.is_nan() || cfg.mismatch_threshold <= 0.0 {
        cfg.mismatch_threshold = d.mismatch_threshold;
    }
    if !(pos(cfg.mismatch_memory) && cfg.mismatch_memory <= 1.0) {
        cfg.mismatch_memory = d.mismatch_memory;
    }
    if !(pos(cfg.fading) && cfg.fading <= 1.0) {
        cfg.fading = d.fading;
    }
    if !pos(cfg.max_variance) {
        cfg.max_variance = d.max_variance;
    }
    if !nonneg(cfg.position_noise_var) {
        cfg.position_noise_var = d.position_noise_var;
    }
    if !nonneg(cfg.velocity_noise_var) {
        cfg.velocity_noise_var = d.velocity_noise_var;
    }
    let phys = cfg.parameterisation == Parameterisation::Physical;
    if !cfg.reference.is_plausible() || (phys && physical_of(&cfg.reference).is_none()) {
        cfg.reference = ArxModel::eq12_corrected();
    }
    cfg
}

/// Kalman-filter estimator of the Eq.-12 coefficients: random-walk
/// parameters `theta[k+1] = theta[k] + w`, `w ~ N(0, diag(q))` (variance per
/// tick of each parameter, relative: `ln` or normalised units), scalar
/// measurement with noise variance from [`EstimatorConfig::meas_noise_var`]
/// (optionally tracked), innovation gate, mismatch fading, Joseph-form
/// covariance update, admissibility projection. See the module docs.
#[derive(Clone, Debug)]
pub struct KalmanArx {
    core: Core,
}

// update, model, covariance_diag and counters: see the OnlineArx impl below.

impl KalmanArx {
    /// Default process noise: variance per tick of each parameter (1e-9 per
    /// tick is a 0.1 % per sqrt(s) relative random walk). Abrupt changes are
    /// left to the mismatch detector's covariance fading.
    pub const DEFAULT_Q: [f64; NP] = [1e-9; NP];

    /// A Kalman estimator with settings `config` and process-noise variances
    /// `q` per tick (physical: the first three, for `ln kv`, `ln tau_m`,
    /// `ln tau_e`; non-finite or negative entries become 0).
    pub fn new(config: EstimatorConfig, q: [f64; NP]) -> Self {
        let q = q.map(|x| if x.is_finite() && x > 0.0 { x } else { 0.0 });
        Self {
            core: Core::new(config, Algo::Kalman { q }),
        }
    }

    /// The settings in force (after sanitising).
    pub fn config(&self) -> &EstimatorConfig {
        &self.core.cfg
    }
}

impl Default for KalmanArx {
    fn default() -> Self {
        Self::new(EstimatorConfig::default(), Self::DEFAULT_Q)
    }
}

/// Recursive least squares with exponential forgetting `lambda` of the
/// parameter covariance (instead of a random walk), otherwise the same filter
/// as [`KalmanArx`]: same parameterisation, structure, gate, fading and
/// projection (for comparison). On [`Structure::EquationError`] this is
/// textbook RLS with forgetting.
#[derive(Clone, Debug)]
pub struct RlsArx {
    core: Core,
}

impl RlsArx {
    /// Default forgetting factor (a memory of about 1000 ticks = 1 s).
    pub const DEFAULT_LAMBDA: f64 = 0.999;

    /// An RLS estimator with settings `config` and forgetting factor
    /// `lambda` (clamped to [0.9, 1]; non-finite becomes the default).
    pub fn new(config: EstimatorConfig, lambda: f64) -> Self {
        let lambda = if lambda.is_finite() {
            lambda.clamp(0.9, 1.0)
        } else {
            Self::DEFAULT_LAMBDA
        };
        Self {
            core: Core::new(config, Algo::Rls { lambda }),
        }
    }

    /// The settings in force (after sanitising).
    pub fn config(&self) -> &EstimatorConfig {
        &self.core.cfg
    }
}

impl Default for RlsArx {
    fn default() -> Self {
        Self::new(EstimatorConfig::default(), Self::DEFAULT_LAMBDA)
    }
}

macro_rules! impl_online_arx {
    ($t:ty) => {
        impl OnlineArx for $t {
            fn update(&mut self, u: f64, y: f64) -> Update {
                self.core.step(u, y)
            }
            fn model(&self) -> ArxModel {
                self.core.model()
            }
            fn covariance_diag(&self) -> [f64; NP] {
                self.core.covariance_diag()
            }
            fn parameters(&self) -> [f64; NP] {
                self.core.parameters()
            }
            fn counters(&self) -> Counters {
                self.core.counters
            }
            fn meas_noise_var(&self) -> f64 {
                self.core.meas_noise_var()
            }
            fn inflate_covariance(&mut self, rel_var: f64) {
                self.core.inflate(rel_var)
            }
            fn smoothed_nis(&self) -> f64 {
                self.core.nis_avg
            }
        }
    };
}

impl_online_arx!(KalmanArx);
impl_online_arx!(RlsArx);

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64* with Box-Muller: deterministic noise.
    struct Rng(u64);

    impl Rng {
        fn new(seed: u64) -> Self {
            Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }
        fn next_u64(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.0 = x;
            x.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        /// Uniform in (0, 1].
        fn uniform(&mut self) -> f64 {
            ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// Maximal-length 9-bit PRBS (x^9 + x^5 + 1), +-amp, one bit per `hold` ticks.
    struct Prbs {
        lfsr: u16,
        hold: u32,
        count: u32,
        level: f64,
        amp: f64,
    }

    impl Prbs {
        fn new(amp: f64, hold: u32) -> Self {
            Self {
                lfsr: 0x1ff,
                hold,
                count: 0,
                level: amp,
                amp,
            }
        }
        fn next(&mut self) -> f64 {
            if self.count == 0 {
                let bit = ((self.lfsr >> 8) ^ (self.lfsr >> 4)) & 1;
                self.lfsr = ((self.lfsr << 1) | bit) & 0x1ff;
                self.level = if bit == 1 { self.amp } else { -self.amp };
            }
            self.count = (self.count + 1) % self.hold;
            self.level
        }
    }

    /// The true axis: an Eq.-12-form model with its own state.
    struct Plant {
        m: ArxModel,
        y: [f64; 3],
        u: [f64; 3],
    }

    impl Plant {
        fn new(m: ArxModel) -> Self {
            Self {
                m,
                y: [0.0; 3],
                u: [0.0; 3],
            }
        }
        /// Position at this tick (mm).
        fn y(&self) -> f64 {
            self.y[0]
        }
        /// Apply `u` from this tick on and advance one tick.
        fn apply(&mut self, u: f64) {
            self.u = [u, self.u[0], self.u[1]];
            let yn = self.m.predict(self.y, self.u);
            self.y = [yn, self.y[0], self.y[1]];
        }
    }

    const SIGMA: f64 = 1e-4; // 0.1 um position noise, mm

    fn nominal() -> ArxModel {
        ArxModel::eq12_corrected()
    }

    /// (kv, tau_m, tau_e) of Eq. 12.
    fn physical() -> (f64, f64, f64) {
        let m = nominal();
        (
            m.velocity_gain(),
            m.mechanical_time_constant().unwrap(),
            m.electrical_time_constant().unwrap(),
        )
    }

    /// A deliberately wrong starting model: kv x1.5, tau_m x0.5, tau_e x2.
    fn wrong_start() -> ArxModel {
        let (kv, tm, te) = physical();
        ArxModel::from_continuous(1.5 * kv, 0.5 * tm, 2.0 * te, TS).unwrap()
    }

    /// Relative errors (kv, tau_m, mechanical pole) of `m` against `truth`.
    fn errors(m: &ArxModel, truth: &ArxModel) -> (f64, f64, f64) {
        let kv = (m.velocity_gain() / truth.velocity_gain() - 1.0).abs();
        let tau = match (
            m.mechanical_time_constant(),
            truth.mechanical_time_constant(),
        ) {
            (Some(a), Some(b)) => (a / b - 1.0).abs(),
            _ => f64::INFINITY,
        };
        let pole = match (m.mechanical_pole(), truth.mechanical_pole()) {
            (Some(a), Some(b)) => (a / b - 1.0).abs(),
            _ => f64::INFINITY,
        };
        (kv, tau, pole)
    }

    /// Open-loop PRBS run: returns per tick (u, y_measured, y_true). The plant
    /// switches to `after` at tick `switch`; `glitch(k)` is added to the
    /// measurement.
    fn open_loop(
        n: usize,
        amp: f64,
        seed: u64,
        after: Option<(usize, ArxModel)>,
        glitch: impl Fn(usize) -> f64,
        mut tick: impl FnMut(usize, f64, f64),
    ) {
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(amp, 20);
        let mut rng = Rng::new(seed);
        for k in 0..n {
            if let Some((ks, m)) = after {
                if k == ks {
                    plant.m = m;
                }
            }
            let y = plant.y() + SIGMA * rng.gauss() + glitch(k);
            let u = prbs.next();
            tick(k, u, y);
            plant.apply(u);
        }
    }

    /// First time (s) from which both kv and tau_m errors stay below `tol`
    /// until the end of the trace `(t, kv_err, tau_err)`.
    fn settle_time(trace: &[(f64, f64, f64)], tol: f64) -> Option<f64> {
        let mut t_in = None;
        for &(t, kv, tau) in trace {
            if kv < tol && tau < tol {
                t_in.get_or_insert(t);
            } else {
                t_in = None;
            }
        }
        t_in
    }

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

    /// Run `n` ticks of `scenario`, feeding every estimator, and return per
    /// estimator the trace `(t, kv_err, tau_err)` against the plant in force.
    fn traces(
        n: usize,
        seed: u64,
        after: Option<(usize, ArxModel)>,
        glitch: impl Fn(usize) -> f64,
        ests: &mut [&mut dyn OnlineArx],
    ) -> Vec<Vec<(f64, f64, f64)>> {
        let mut out = vec![Vec::with_capacity(n); ests.len()];
        open_loop(n, 3.0, seed, after, glitch, |k, u, y| {
            let truth = match after {
                Some((ks, m)) if k >= ks => m,
                _ => nominal(),
            };
            for (e, tr) in ests.iter_mut().zip(out.iter_mut()) {
                e.update(u, y);
                let (kv, tau, _) = errors(&e.model(), &truth);
                tr.push((k as f64 * TS, kv, tau));
            }
        });
        out
    }

    fn pct(x: f64) -> f64 {
        100.0 * x
    }

    fn fmt_t(t: Option<f64>) -> String {
        t.map_or_else(|| "never".to_string(), |t| format!("{t:.3} s"))
    }

    #[test]
    fn kalman_converges_on_the_nominal_plant() {
        let truth = nominal();
        let n = 10_000;
        let cfg = EstimatorConfig {
            initial: wrong_start(),
            ..EstimatorConfig::default()
        };
        let mut kf = KalmanArx::new(cfg, KalmanArx::DEFAULT_Q);
        let mut rls = RlsArx::new(cfg, RlsArx::DEFAULT_LAMBDA);
        let mut free = KalmanArx::new(
            EstimatorConfig {
                parameterisation: Parameterisation::Free,
                ..cfg
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut ee = KalmanArx::new(
            EstimatorConfig {
                structure: Structure::EquationError,
                ..cfg
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut ee_rls = RlsArx::new(
            EstimatorConfig {
                structure: Structure::EquationError,
                ..cfg
            },
            RlsArx::DEFAULT_LAMBDA,
        );
        let m0 = kf.model();
        println!(
            "start: kv {:+.0} %, tau_m {:+.0} %, tau_e {:+.0} % off",
            pct(m0.velocity_gain() / truth.velocity_gain() - 1.0),
            pct(
                m0.mechanical_time_constant().unwrap() / truth.mechanical_time_constant().unwrap()
                    - 1.0
            ),
            pct(
                m0.electrical_time_constant().unwrap() / truth.electrical_time_constant().unwrap()
                    - 1.0
            )
        );

        let mut tr = [vec![], vec![], vec![], vec![], vec![]];
        let (mut innov2, mut n_innov) = (0.0, 0);
        // One-step-ahead Eq.-12 predictor on the measured history.
        let (mut pe_est, mut pe_true) = (0.0, 0.0);
        let (mut yh, mut uh) = ([0.0; 3], [0.0; 3]);
        open_loop(
            n,
            3.0,
            1,
            None,
            |_| 0.0,
            |k, u, y| {
                let upd = kf.update(u, y);
                rls.update(u, y);
                free.update(u, y);
                ee.update(u, y);
                ee_rls.update(u, y);
                if k >= 5000 {
                    if upd.innovation.is_finite() {
                        innov2 += upd.innovation * upd.innovation;
                        n_innov += 1;
                    }
                    pe_est += (y - kf.model().predict(yh, uh)).powi(2);
                    pe_true += (y - truth.predict(yh, uh)).powi(2);
                }
                yh = [y, yh[0], yh[1]];
                uh = [u, uh[0], uh[1]];
                let t = k as f64 * TS;
                let ests: [&dyn OnlineArx; 5] = [&kf, &rls, &free, &ee, &ee_rls];
                for (e, tr) in ests.iter().zip(tr.iter_mut()) {
                    let (kv, tau, _) = errors(&e.model(), &truth);
                    tr.push((t, kv, tau));
                }
            },
        );
        let names = [
            "KF (physical, OE)",
            "RLS 0.999 (physical, OE)",
            "KF (free, OE)",
            "KF (physical, EE)",
            "RLS 0.999 (physical, EE)",
        ];
        for (name, tr) in names.iter().zip(tr.iter()) {
            let (_, kv, tau) = tr[n - 1];
            let at1 = tr[999];
            println!(
                "{name:26} t=1 s: kv {:.3} % tau_m {:.3} % | t=10 s: kv {:.4} % tau_m {:.4} % | within 2 % from {}, 0.5 % from {}",
                pct(at1.1),
                pct(at1.2),
                pct(kv),
                pct(tau),
                fmt_t(settle_time(tr, 0.02)),
                fmt_t(settle_time(tr, 0.005))
            );
        }
        let (kv, tau, pole) = errors(&kf.model(), &truth);
        let innov_rms = (innov2 / n_innov as f64).sqrt();
        let pe_ratio = (pe_est / pe_true).sqrt();
        let c = kf.counters();
        println!(
            "KF: p1 rel err {:.2e}; innovation RMS (5-10 s) {:.4} um = {:.3} sigma; Eq.-12 one-step RMS, estimated / true model = {:.5}; sigma_hat {:.4} um; sd(ln kv, ln tau_m, ln tau_e) = {:.2e} {:.2e} {:.2e}",
            pole,
            innov_rms * 1e3,
            innov_rms / SIGMA,
            pe_ratio,
            kf.meas_noise_var().sqrt() * 1e3,
            kf.covariance_diag()[0].sqrt(),
            kf.covariance_diag()[1].sqrt(),
            kf.covariance_diag()[2].sqrt()
        );
        println!("KF counters {c:?}");
        assert!(kf.model().is_plausible());
        let t2 = settle_time(&tr[0], 0.02);
        assert!(
            t2.is_some_and(|t| t < 1.0),
            "KF not within 2 % by 1 s: {t2:?}"
        );
        assert!(
            kv < 0.003 && tau < 0.003 && pole < 1e-4,
            "KF final {kv} {tau} {pole}"
        );
        let (_, kv_r, tau_r) = tr[1][n - 1];
        assert!(kv_r < 0.003 && tau_r < 0.003, "RLS final {kv_r} {tau_r}");
        let (_, kv_f, tau_f) = tr[2][n - 1];
        assert!(kv_f < 0.01 && tau_f < 0.02, "free final {kv_f} {tau_f}");
        // Floor: sigma, plus the (small) predicted position uncertainty.
        assert!(
            (0.97..1.08).contains(&(innov_rms / SIGMA)),
            "innovation RMS {innov_rms}"
        );
        assert!(pe_ratio < 1.002, "one-step predictor ratio {pe_ratio}");
        assert!((kf.meas_noise_var().sqrt() / SIGMA - 1.0).abs() < 0.10);
        assert!(
            (c.gated as f64) < 0.005 * c.ticks as f64,
            "gated {}",
            c.gated
        );
        // The classical equation-error regression is biased by the noise.
        let (_, _, tau_e) = tr[3][n - 1];
        let (_, _, tau_er) = tr[4][n - 1];
        assert!(
            tau_e > 0.10 && tau_er > 0.10,
            "EE tau_m bias {tau_e} {tau_er}"
        );
    }

    fn doubled_mass() -> ArxModel {
        let (kv, tm, te) = physical();
        ArxModel::from_continuous(kv, 2.0 * tm, te, TS).unwrap()
    }

    #[test]
    fn tracks_a_doubling_of_the_moving_mass() {
        // J doubles: tau_m = J R / (kt ke) doubles, kv = 1 / ke stays; ZOH of
        // kv / (s (tau_m s + 1)(tau_e s + 1)) gives the new Eq.-12 model.
        let after = doubled_mass();
        let (kv0, tm0, te0) = physical();
        println!(
            "after: kv {:.5} (was {kv0:.5}) mm/s/V, tau_m {:.3} (was {:.3}) ms, tau_e {:.4} ms, p1 {:.6}, b {:?}",
            after.velocity_gain(),
            after.mechanical_time_constant().unwrap() * 1e3,
            tm0 * 1e3,
            te0 * 1e3,
            after.mechanical_pole().unwrap(),
            after.b
        );
        let ks = 5000;
        let d = EstimatorConfig::default();
        let mut kf = KalmanArx::default();
        let mut rls = RlsArx::default();
        let mut rls_slow = RlsArx::new(d, 0.9998);
        let mut kf_nofade = KalmanArx::new(
            EstimatorConfig {
                mismatch_threshold: f64::INFINITY,
                ..d
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut kf_q = KalmanArx::new(
            EstimatorConfig {
                mismatch_threshold: f64::INFINITY,
                ..d
            },
            [1e-7; NP],
        );
        let tr = traces(
            15_000,
            3,
            Some((ks, after)),
            |_| 0.0,
            &mut [&mut kf, &mut rls, &mut rls_slow, &mut kf_nofade, &mut kf_q],
        );
        let names = [
            "KF q=1e-9 + fading",
            "RLS 0.999 + fading",
            "RLS 0.9998 + fading",
            "KF q=1e-9, no fading",
            "KF q=1e-7, no fading",
        ];
        let mut reconv = vec![];
        for (name, tr) in names.iter().zip(tr.iter()) {
            let before = tr[ks - 1];
            let post: Vec<_> = tr[ks..]
                .iter()
                .map(|&(t, a, b)| (t - ks as f64 * TS, a, b))
                .collect();
            let (t5, t2) = (settle_time(&post, 0.05), settle_time(&post, 0.02));
            let end = tr[tr.len() - 1];
            println!(
                "{name:22} at 5 s: kv {:.3} % tau_m {:.3} % | re-converged to 5 % after {}, 2 % after {} | at 15 s: kv {:.3} % tau_m {:.3} %",
                pct(before.1),
                pct(before.2),
                fmt_t(t5),
                fmt_t(t2),
                pct(end.1),
                pct(end.2)
            );
            reconv.push((before, t5, end));
        }
        println!(
            "KF counters {:?}; smoothed NIS at 15 s {:.2}",
            kf.counters(),
            kf.smoothed_nis()
        );
        assert!(kf.counters().faded > 0 && kf.smoothed_nis() < 1.5);
        for (i, limit) in [(0, 1.5), (1, 2.0)] {
            let (before, t5, end) = reconv[i];
            assert!(
                before.1 < 0.005 && before.2 < 0.005,
                "{} before {before:?}",
                names[i]
            );
            assert!(
                t5.is_some_and(|t| t < limit),
                "{} re-convergence {t5:?}",
                names[i]
            );
            assert!(end.1 < 0.01 && end.2 < 0.01, "{} end {end:?}", names[i]);
        }
        assert!(kf.model().is_plausible() && rls.model().is_plausible());
    }

    #[test]
    fn innovation_gate_keeps_a_vision_step_out_of_the_model() {
        // +50 um on the measured position from t = 3 s on, held. Each filter
        // runs twice on the same data, with and without the step; the
        // corruption is the worst relative difference of kv or tau_m between
        // the two runs over 3..6 s.
        let (k0, step) = (3000, 0.05);
        let d = EstimatorConfig::default();
        let ee = EstimatorConfig {
            structure: Structure::EquationError,
            ..d
        };
        let cfgs = [
            ("KF OE, gated", d),
            ("KF OE, gate off", EstimatorConfig { gate: None, ..d }),
            ("KF EE, gated", ee),
            ("KF EE, gate off", EstimatorConfig { gate: None, ..ee }),
        ];
        let mut glitched: Vec<KalmanArx> = cfgs
            .iter()
            .map(|c| KalmanArx::new(c.1, KalmanArx::DEFAULT_Q))
            .collect();
        let mut clean = glitched.clone();
        let mut corruption = [0.0f64; 4];
        let mut gated_from_step = [0u64; 4];
        let mut first = Vec::new();
        let mut err_truth = 0.0f64;
        let (kv0, tm0, _) = physical();
        let glitch = move |k: usize| if k >= k0 { step } else { 0.0 };
        open_loop(6000, 3.0, 5, None, glitch, |k, u, y| {
            for i in 0..4 {
                let upd = glitched[i].update(u, y);
                clean[i].update(u, y - glitch(k));
                if k == k0 - 1 {
                    gated_from_step[i] = glitched[i].counters().gated;
                }
                if k >= k0 {
                    let (g, c) = (glitched[i].model(), clean[i].model());
                    let dk = (g.velocity_gain() / c.velocity_gain() - 1.0).abs();
                    let dt = match (g.mechanical_time_constant(), c.mechanical_time_constant()) {
                        (Some(a), Some(b)) => (a / b - 1.0).abs(),
                        _ => f64::INFINITY,
                    };
                    corruption[i] = corruption[i].max(dk).max(dt);
                    if i == 0 {
                        err_truth = err_truth
                            .max((g.velocity_gain() / kv0 - 1.0).abs())
                            .max((g.mechanical_time_constant().unwrap() / tm0 - 1.0).abs());
                        if k < k0 + 4 {
                            first.push(upd);
                        }
                    }
                }
            }
        });
        for i in 0..4 {
            gated_from_step[i] = glitched[i].counters().gated - gated_from_step[i];
            let (kv, tau, _) = errors(&glitched[i].model(), &nominal());
            println!(
                "{:16} corruption by the step (worst over 3-6 s) {:8.4} % | gated samples from 3 s {:2} | at 6 s vs truth: kv {:.3} % tau_m {:.3} %",
                cfgs[i].0,
                pct(corruption[i]),
                gated_from_step[i],
                pct(kv),
                pct(tau)
            );
        }
        println!(
            "gated KF OE: worst error vs truth over 3-6 s {:.3} %",
            pct(err_truth)
        );
        println!("gated KF OE, first updates from the step: {first:?}");
        assert!(first[0].gated && first[0].nis > 1e4);
        assert!(!first[1].gated, "re-anchored after one gated sample");
        assert!(gated_from_step[0] <= 10, "{gated_from_step:?}");
        // Gated: the coefficients stay where they were.
        assert!(
            corruption[0] < 1e-3 && err_truth < 0.005,
            "{corruption:?} {err_truth}"
        );
        // Ungated: measurably corrupted, by far more than the gated filter.
        assert!(
            corruption[1] > 0.05 && corruption[1] > 100.0 * corruption[0],
            "{corruption:?}"
        );
        // Equation error: the step also enters the regressors (leverage: it
        // inflates S, so one of its three outliers passes the gate), yet the
        // gate still removes almost all of the damage.
        assert!(
            corruption[2] < 0.02 && corruption[3] > 20.0 * corruption[2],
            "{corruption:?}"
        );
        assert!(glitched.iter().all(|e| e.model().is_plausible()));
    }

    #[test]
    fn the_gate_does_not_lock_out_a_genuine_gain_change() {
        // The amplifier gain doubles at 3 s: kv x2 (a large, abrupt change
        // whose first innovations all fail the gate).
        let (kv, tm, te) = physical();
        let after = ArxModel::from_continuous(2.0 * kv, tm, te, TS).unwrap();
        let mut kf = KalmanArx::default();
        let tr = traces(8000, 9, Some((3000, after)), |_| 0.0, &mut [&mut kf]);
        let post: Vec<_> = tr[0][3000..]
            .iter()
            .map(|&(t, a, b)| (t - 3.0, a, b))
            .collect();
        let t5 = settle_time(&post, 0.05);
        let c = kf.counters();
        println!(
            "kv x2: re-converged to 5 % after {}; counters {c:?}",
            fmt_t(t5)
        );
        assert!(t5.is_some_and(|t| t < 1.5), "{t5:?}");
        let (_, a, b) = post[post.len() - 1];
        assert!(a < 0.01 && b < 0.01);
    }

    #[test]
    fn large_positions_do_not_cost_accuracy() {
        // The same run with the axis 100 mm (1e5 um) away from the origin.
        let d = EstimatorConfig::default();
        let ee = EstimatorConfig {
            structure: Structure::EquationError,
            ..d
        };
        let mut near = [
            KalmanArx::default(),
            KalmanArx::new(ee, KalmanArx::DEFAULT_Q),
        ];
        let mut far = near.clone();
        open_loop(
            5000,
            3.0,
            17,
            None,
            |_| 0.0,
            |_, u, y| {
                for (a, b) in near.iter_mut().zip(far.iter_mut()) {
                    a.update(u, y);
                    b.update(u, y + 100.0);
                }
            },
        );
        for (a, b) in near.iter().zip(far.iter()) {
            let (ma, mb) = (a.model(), b.model());
            let dk = (ma.velocity_gain() / mb.velocity_gain() - 1.0).abs();
            let dt = (ma.mechanical_time_constant().unwrap()
                / mb.mechanical_time_constant().unwrap()
                - 1.0)
                .abs();
            println!(
                "{:?}: 0 mm vs 100 mm offset: kv differs by {dk:.1e}, tau_m by {dt:.1e} (relative)",
                a.config().structure
            );
            assert!(dk < 1e-6 && dt < 1e-6);
        }
    }

    #[test]
    fn tracks_a_change_of_the_vision_noise() {
        // sigma goes from 0.1 um to 0.3 um at t = 4 s.
        let d = EstimatorConfig::default();
        let mut hf = KalmanArx::default();
        let mut inn = KalmanArx::new(
            EstimatorConfig {
                noise_estimate: NoiseEstimate::Innovations,
                ..d
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut fixed = KalmanArx::new(
            EstimatorConfig {
                noise_estimate: NoiseEstimate::Fixed,
                ..d
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(3.0, 20);
        let mut rng = Rng::new(61);
        let mut at4 = [0u64; 3];
        let mut sigma_at_5 = [0.0; 2];
        for k in 0..10_000 {
            let sd = if k < 4000 { SIGMA } else { 3.0 * SIGMA };
            let y = plant.y() + sd * rng.gauss();
            let u = prbs.next();
            for (i, e) in [&mut hf, &mut inn, &mut fixed].into_iter().enumerate() {
                e.update(u, y);
                if k == 3999 {
                    at4[i] = e.counters().gated;
                }
                if k == 4999 && i < 2 {
                    sigma_at_5[i] = e.meas_noise_var().sqrt();
                }
            }
            plant.apply(u);
        }
        let names = ["HighFrequency", "Innovations", "Fixed (0.1 um)"];
        let mut res = vec![];
        for (i, e) in [&hf, &inn, &fixed].into_iter().enumerate() {
            let (kv, tau, _) = errors(&e.model(), &nominal());
            let gated = e.counters().gated - at4[i];
            println!(
                "noise estimate {:15}: sigma_hat at 5 s {:.4} um, at 10 s {:.4} um (true 0.3 um); gated from 4 s {gated} of 6000; kv {:.3} % tau_m {:.3} %",
                names[i],
                if i < 2 { sigma_at_5[i] * 1e3 } else { f64::NAN },
                e.meas_noise_var().sqrt() * 1e3,
                pct(kv),
                pct(tau)
            );
            res.push((kv, tau, gated));
        }
        assert!((hf.meas_noise_var().sqrt() / (3.0 * SIGMA) - 1.0).abs() < 0.10);
        assert!((inn.meas_noise_var().sqrt() / (3.0 * SIGMA) - 1.0).abs() < 0.10);
        for (kv, tau, gated) in &res[..2] {
            assert!(*kv < 0.005 && *tau < 0.005 && *gated < 300, "{res:?}");
        }
        // Without tracking, the gate throws away much of the data.
        assert!(res[2].2 > 5 * res[0].2, "{res:?}");
    }

    #[test]
    fn invalid_inputs_are_skipped_and_counted() {
        let mut kf = KalmanArx::default();
        let mut rls = RlsArx::default();
        let mut ee = KalmanArx::new(
            EstimatorConfig {
                structure: Structure::EquationError,
                ..EstimatorConfig::default()
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut expected = 0u64;
        let mut last = None;
        open_loop(
            8000,
            3.0,
            13,
            None,
            |_| 0.0,
            |k, u, y| {
                let bad_y = k % 97 == 0 || (4000..4030).contains(&k);
                let bad_u = k % 251 == 0;
                let y = if bad_y { f64::NAN } else { y };
                let u = if bad_u { f64::INFINITY } else { u };
                if bad_y || bad_u {
                    expected += 1;
                }
                for e in [&mut kf as &mut dyn OnlineArx, &mut rls, &mut ee] {
                    let upd = e.update(u, y);
                    if bad_y || bad_u {
                        assert_eq!(upd.status, UpdateStatus::InvalidInput);
                        assert!(upd.innovation.is_nan() && !upd.gated);
                    }
                }
                if k == 7999 {
                    last = Some(kf.model());
                }
            },
        );
        let m = last.unwrap();
        let (kv, tau, _) = errors(&m, &nominal());
        println!(
            "{} invalid ticks of 8000: KF {:?}; final kv {:.3} % tau_m {:.3} %",
            expected,
            kf.counters(),
            pct(kv),
            pct(tau)
        );
        for c in [kf.counters(), rls.counters(), ee.counters()] {
            assert_eq!(c.invalid_inputs, expected);
            assert_eq!(c.ticks, 8000);
        }
        assert!(m.is_plausible() && kv < 0.005 && tau < 0.005);
        assert!(rls.model().is_plausible() && ee.model().is_plausible());
    }

    #[test]
    fn garbage_never_panics_and_the_model_stays_plausible() {
        let mut rng = Rng::new(99);
        let d = EstimatorConfig::default();
        let mut ests: Vec<Box<dyn OnlineArx>> = vec![
            Box::new(KalmanArx::default()),
            Box::new(KalmanArx::new(
                EstimatorConfig { gate: None, ..d },
                [1e-3; NP],
            )),
            Box::new(RlsArx::new(EstimatorConfig { gate: None, ..d }, 0.9)),
            Box::new(KalmanArx::new(
                EstimatorConfig {
                    parameterisation: Parameterisation::Free,
                    gate: None,
                    ..d
                },
                [1e-3; NP],
            )),
            Box::new(RlsArx::new(
                EstimatorConfig {
                    structure: Structure::EquationError,
                    parameterisation: Parameterisation::Free,
                    gate: None,
                    ..d
                },
                0.95,
            )),
        ];
        let specials = [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            1e300,
            -1e300,
            1e8,
            0.0,
        ];
        let mut y = 0.0;
        for k in 0..20_000u32 {
            let pick = |r: &mut Rng| specials[(r.next_u64() % specials.len() as u64) as usize];
            let u = match rng.next_u64() % 10 {
                0 => pick(&mut rng),
                1..=3 => 1e5 * rng.gauss(),
                _ => 10.0 * rng.gauss(),
            };
            y += 1e-3 * rng.gauss();
            let ym = match rng.next_u64() % 10 {
                0 => pick(&mut rng),
                1 => y + 1e3 * rng.gauss(),
                _ => y,
            };
            for e in ests.iter_mut() {
                let upd = e.update(u, ym);
                assert!(!upd.s.is_infinite());
                if k % 97 == 0 {
                    assert!(e.model().is_plausible(), "{:?}", e.model());
                    assert!(e
                        .covariance_diag()
                        .iter()
                        .all(|v| v.is_finite() && *v >= 0.0));
                    assert!(e.meas_noise_var().is_finite() && e.meas_noise_var() > 0.0);
                }
            }
        }
        for e in &ests {
            println!("{:?}", e.counters());
            assert!(e.model().is_plausible());
        }
    }

    #[test]
    fn low_excitation_freezes_the_covariance() {
        // 3 s of PRBS, then 5 s of standstill (u = 0), RLS with lambda 0.999.
        let d = EstimatorConfig::default();
        let mut frozen = RlsArx::new(d, 0.999);
        let mut winding = RlsArx::new(
            EstimatorConfig {
                min_excitation: 0.0,
                ..d
            },
            0.999,
        );
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(3.0, 20);
        let mut rng = Rng::new(21);
        let mut at3 = ([0.0; NP], [0.0; NP]);
        for k in 0..8000 {
            let y = plant.y() + SIGMA * rng.gauss();
            let u = if k < 3000 { prbs.next() } else { 0.0 };
            frozen.update(u, y);
            winding.update(u, y);
            if k == 2999 {
                at3 = (frozen.covariance_diag(), winding.covariance_diag());
            }
            plant.apply(u);
        }
        let ratio = |a: [f64; NP], b: [f64; NP]| (0..3).map(|i| a[i] / b[i]).fold(0.0f64, f64::max);
        let (rf, rw) = (
            ratio(frozen.covariance_diag(), at3.0),
            ratio(winding.covariance_diag(), at3.1),
        );
        let (kv, tau, _) = errors(&frozen.model(), &nominal());
        println!(
            "5 s standstill: covariance growth x{rf:.3} with the excitation check ({} frozen ticks), x{rw:.1} without; model kv {:.3} % tau_m {:.3} %",
            frozen.counters().low_excitation,
            pct(kv),
            pct(tau)
        );
        assert!(rf < 1.5, "{rf}");
        assert!(rw > 50.0, "{rw}");
        assert!(frozen.counters().low_excitation > 4500);
        assert!(kv < 0.005 && tau < 0.005);
    }

    #[test]
    fn closed_loop_identification() {
        // P position control plus a PRBS dither: u = -kp y_meas + d.
        for kp in [20.0, 100.0] {
            let mut kf = KalmanArx::new(
                EstimatorConfig {
                    initial: wrong_start(),
                    ..EstimatorConfig::default()
                },
                KalmanArx::DEFAULT_Q,
            );
            let mut plant = Plant::new(nominal());
            let mut prbs = Prbs::new(3.0, 20);
            let mut rng = Rng::new(31);
            let (mut umax, mut ymax) = (0.0f64, 0.0f64);
            for _ in 0..10_000 {
                let y = plant.y() + SIGMA * rng.gauss();
                let u = -kp * y + prbs.next();
                kf.update(u, y);
                umax = umax.max(u.abs());
                ymax = ymax.max(plant.y().abs());
                plant.apply(u);
            }
            let (kv, tau, _) = errors(&kf.model(), &nominal());
            println!(
                "closed loop kp = {kp} V/mm (noise fed back {:.3} V RMS, |u| <= {umax:.1} V, |y| <= {:.1} um): kv {:.3} % tau_m {:.3} %",
                kp * SIGMA,
                ymax * 1e3,
                pct(kv),
                pct(tau)
            );
            assert!(kv < 0.01 && tau < 0.01, "kp {kp}: {kv} {tau}");
        }
    }

    #[global_allocator]
    static COUNTING: pixelstage_node::alloc_count::Counting =
        pixelstage_node::alloc_count::Counting;

    use pixelstage_node::alloc_count;

    #[test]
    fn updates_do_not_allocate() {
        let d = EstimatorConfig::default();
        let mut kf = KalmanArx::default();
        let mut rls = RlsArx::default();
        let mut ee = KalmanArx::new(
            EstimatorConfig {
                structure: Structure::EquationError,
                parameterisation: Parameterisation::Free,
                ..d
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(3.0, 20);
        let mut rng = Rng::new(41);
        let before = alloc_count::count();
        for k in 0..3000 {
            let y = plant.y() + SIGMA * rng.gauss() + if k > 1500 { 0.05 } else { 0.0 };
            let u = prbs.next();
            let y = if k % 500 == 0 { f64::NAN } else { y };
            kf.update(u, y);
            rls.update(u, y);
            ee.update(u, y);
            let _ = (
                kf.model(),
                kf.covariance_diag(),
                rls.counters(),
                ee.meas_noise_var(),
            );
            plant.apply(u);
        }
        let n = alloc_count::count() - before;
        println!("allocations during 3 x 3000 updates: {n}");
        assert_eq!(n, 0);
    }

    /// Tuning table behind the defaults: `cargo test --release -- --ignored
    /// --nocapture tuning_sweep`.
    #[test]
    #[ignore]
    fn tuning_sweep() {
        let after = doubled_mass();
        let d = EstimatorConfig::default();
        let no_fade = EstimatorConfig {
            mismatch_threshold: f64::INFINITY,
            ..d
        };
        let cases: [(&str, EstimatorConfig, [f64; NP], f64); 10] = [
            ("KF default", d, KalmanArx::DEFAULT_Q, 0.0),
            ("KF no fading", no_fade, KalmanArx::DEFAULT_Q, 0.0),
            ("KF q=1e-8", d, [1e-8; NP], 0.0),
            ("KF q=1e-7", d, [1e-7; NP], 0.0),
            (
                "KF fading 0.99",
                EstimatorConfig { fading: 0.99, ..d },
                KalmanArx::DEFAULT_Q,
                0.0,
            ),
            (
                "KF threshold 2",
                EstimatorConfig {
                    mismatch_threshold: 2.0,
                    ..d
                },
                KalmanArx::DEFAULT_Q,
                0.0,
            ),
            (
                "KF free",
                EstimatorConfig {
                    parameterisation: Parameterisation::Free,
                    ..d
                },
                KalmanArx::DEFAULT_Q,
                0.0,
            ),
            ("RLS 0.999", d, [0.0; NP], 0.999),
            ("RLS 0.9995", d, [0.0; NP], 0.9995),
            ("RLS 0.999 no fading", no_fade, [0.0; NP], 0.999),
        ];
        for (name, base, q, lam) in cases {
            for seed in [7u64, 11, 15] {
                let mk = |cfg: EstimatorConfig| -> Box<dyn OnlineArx> {
                    if lam > 0.0 {
                        Box::new(RlsArx::new(cfg, lam))
                    } else {
                        Box::new(KalmanArx::new(cfg, q))
                    }
                };
                let mut a = mk(EstimatorConfig {
                    initial: wrong_start(),
                    ..base
                });
                let mut b = mk(base);
                let tr = traces(15_000, seed, None, |_| 0.0, &mut [a.as_mut()]);
                let steady = tr[0][5000..]
                    .iter()
                    .fold((0.0f64, 0.0f64), |(x, y), &(_, p, q)| (x.max(p), y.max(q)));
                let tr2 = traces(
                    15_000,
                    seed + 1,
                    Some((5000, after)),
                    |_| 0.0,
                    &mut [b.as_mut()],
                );
                let post: Vec<_> = tr2[0][5000..]
                    .iter()
                    .map(|&(t, p, q)| (t - 5.0, p, q))
                    .collect();
                println!(
                    "{name:20} seed {seed:2}: from -50 %: 2 % at {:>9}, 0.5 % at {:>9}; 5-15 s worst kv {:.3} % tau_m {:.3} % | mass x2: 5 % after {:>9}, 2 % after {:>9}",
                    fmt_t(settle_time(&tr[0], 0.02)),
                    fmt_t(settle_time(&tr[0], 0.005)),
                    pct(steady.0),
                    pct(steady.1),
                    fmt_t(settle_time(&post, 0.05)),
                    fmt_t(settle_time(&post, 0.02))
                );
            }
        }
    }

    /// Cost per update: `cargo test --release -- --ignored --nocapture
    /// update_cost`.
    #[test]
    #[ignore]
    fn update_cost() {
        let d = EstimatorConfig::default();
        let free = EstimatorConfig {
            parameterisation: Parameterisation::Free,
            ..d
        };
        let ee = EstimatorConfig {
            structure: Structure::EquationError,
            ..d
        };
        let cases = [
            ("KF physical OE", d),
            ("KF free OE", free),
            ("KF physical EE", ee),
        ];
        for (name, cfg) in cases {
            let mut kf = KalmanArx::new(cfg, KalmanArx::DEFAULT_Q);
            let mut plant = Plant::new(nominal());
            let mut prbs = Prbs::new(3.0, 20);
            let mut rng = Rng::new(51);
            let n = 100_000;
            let (mut data, mut acc) = (Vec::with_capacity(n), 0.0);
            for _ in 0..n {
                let u = prbs.next();
                data.push((u, plant.y() + SIGMA * rng.gauss()));
                plant.apply(u);
            }
            let t0 = std::time::Instant::now();
            for &(u, y) in &data {
                let nis = kf.update(u, y).nis;
                if nis.is_finite() {
                    acc += nis;
                }
            }
            let dt = t0.elapsed().as_secs_f64() / n as f64;
            println!(
                "{name:16}: {:.2} us per update (checksum {acc:.3})",
                dt * 1e6
            );
        }
    }
}
