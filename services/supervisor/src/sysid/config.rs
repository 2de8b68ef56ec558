//! The estimators' settings: what is estimated, the noise structure assumed,
//! the robustness knobs, and the replacement of unusable settings.

use super::params::physical_of;
use super::AxisModel;
use super::CHI2_1DOF_999;

/// The parameter vector the filters estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Parameterisation {
    /// Default, grey box: `theta = ln([kv, tau_m, tau_e] / reference)`, the
    /// model being the ZOH of `kv / (s (tau_m s + 1)(tau_e s + 1))`
    /// ([`AxisModel::from_continuous`]). Three well-identified parameters;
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

/// Settings shared by [`KalmanArx`](super::KalmanArx) and [`RlsArx`](super::RlsArx).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// What is estimated.
    pub parameterisation: Parameterisation,
    /// Regressor structure.
    pub structure: Structure,
    /// Model the estimate starts from (forced integrating; replaced by the
    /// reference, then by Eq. 12, if not representable or admissible).
    pub initial: AxisModel,
    /// Model whose parameter magnitudes normalise the estimated parameters
    /// (replaced by Eq. 12 if not plausible, or, physical, without two real
    /// velocity poles in (0, 1)).
    pub reference: AxisModel,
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
            initial: AxisModel::eq12_corrected(),
            reference: AxisModel::eq12_corrected(),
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

/// Replace unusable settings by their defaults.
pub(super) fn sanitise(mut cfg: EstimatorConfig) -> EstimatorConfig {
    let d = EstimatorConfig::default();
    fn pos(x: f64) -> bool {
        x.is_finite() && x > 0.0
    }
    fn nonneg(x: f64) -> bool {
        x.is_finite() && x >= 0.0
    }
    /// `x` back to its default `d` unless `ok(x)`.
    fn keep(x: &mut f64, d: f64, ok: impl Fn(f64) -> bool) {
        if !ok(*x) {
            *x = d;
        }
    }
    keep(&mut cfg.position_scale, d.position_scale, pos);
    keep(&mut cfg.initial_variance, d.initial_variance, pos);
    keep(&mut cfg.meas_noise_var, d.meas_noise_var, pos);
    keep(&mut cfg.noise_memory, d.noise_memory, |x| pos(x) && x < 1.0);
    if cfg.gate.is_some_and(|g| !pos(g)) {
        cfg.gate = d.gate;
    }
    keep(&mut cfg.lockout_inflation, d.lockout_inflation, nonneg);
    keep(&mut cfg.min_excitation, d.min_excitation, nonneg);
    keep(&mut cfg.mismatch_threshold, d.mismatch_threshold, |x| {
        !(x.is_nan() || x <= 0.0)
    });
    keep(&mut cfg.mismatch_memory, d.mismatch_memory, |x| {
        pos(x) && x <= 1.0
    });
    keep(&mut cfg.fading, d.fading, |x| pos(x) && x <= 1.0);
    keep(&mut cfg.max_variance, d.max_variance, pos);
    keep(&mut cfg.position_noise_var, d.position_noise_var, nonneg);
    keep(&mut cfg.velocity_noise_var, d.velocity_noise_var, nonneg);
    let phys = cfg.parameterisation == Parameterisation::Physical;
    if !cfg.reference.is_plausible() || (phys && physical_of(&cfg.reference).is_none()) {
        cfg.reference = AxisModel::eq12_corrected();
    }
    cfg
}
