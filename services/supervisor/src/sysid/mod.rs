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
//! exactly 1 is the integrator from velocity to position. [`AxisModel`] (the
//! motion crate's one model of an axis, shared by the plants, the controllers
//! and these estimators) holds the six coefficients;
//! [`AxisModel::eq12_corrected`] is the paper's model with its printed pole
//! 1.01367 replaced by 1.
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
//!    ([`AxisModel::from_continuous`]) gives the six coefficients: Eq. 12 is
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
//! construction (nalgebra stack matrices, at most 8 x 8).
//!
//! # Where things are
//!
//! * the model itself, its poles and physical parameters:
//!   `pixelstage_motion::model` ([`AxisModel`]);
//! * `config`: the estimators' settings ([`EstimatorConfig`]) and their
//!   sanitising;
//! * `params`: the map from the estimated parameters to the model's
//!   coefficients and its Jacobian;
//! * `filter`: the joint Kalman filter itself, on nalgebra stack matrices of
//!   the filter's dimension;
//! * `estimator`: the public face, [`OnlineArx`], [`KalmanArx`] and
//!   [`RlsArx`].

mod config;
mod estimator;
mod filter;
mod params;
#[cfg(test)]
mod tests;

pub use config::{EstimatorConfig, NoiseEstimate, Parameterisation, Structure};
pub use estimator::{Counters, KalmanArx, OnlineArx, RlsArx, Update, UpdateStatus};
pub use pixelstage_motion::model::{AxisModel, Complex};

/// Sample period of the Eq.-12 model, seconds.
pub const TS: f64 = pixelstage_motion::model::EQ12_TS_S;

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
