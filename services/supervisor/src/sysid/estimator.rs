//! The estimators' public face: what an update reports, the event counters,
//! the [`OnlineArx`] interface, and its two implementations, [`KalmanArx`]
//! (random-walk parameters) and [`RlsArx`] (forgetting).

use super::config::EstimatorConfig;
use super::filter::{Algo, Filter};
use super::AxisModel;
use super::NP;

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
    pub(super) fn skipped(status: UpdateStatus) -> Self {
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
    fn model(&self) -> AxisModel;
    /// Variances of the estimated parameters: physical, the first three are
    /// those of `ln kv`, `ln tau_m`, `ln tau_e`
    /// ([`PHYSICAL_NAMES`](super::PHYSICAL_NAMES); the rest 0); free, those
    /// of the five coefficients normalised by the reference
    /// ([`COEF_NAMES`](super::COEF_NAMES)). Either way `sqrt` is a relative
    /// standard deviation.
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
/// Kalman-filter estimator of the Eq.-12 coefficients: random-walk
/// parameters `theta[k+1] = theta[k] + w`, `w ~ N(0, diag(q))` (variance per
/// tick of each parameter, relative: `ln` or normalised units), scalar
/// measurement with noise variance from [`EstimatorConfig::meas_noise_var`]
/// (optionally tracked), innovation gate, mismatch fading, Joseph-form
/// covariance update, admissibility projection. See the module docs.
#[derive(Clone, Debug)]
pub struct KalmanArx {
    core: Filter,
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
            core: Filter::new(config, Algo::Kalman { q }),
        }
    }

    /// The settings in force (after sanitising).
    pub fn config(&self) -> &EstimatorConfig {
        self.core.cfg()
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
/// projection (for comparison). On
/// [`Structure::EquationError`](super::Structure::EquationError) this is
/// textbook RLS with forgetting.
#[derive(Clone, Debug)]
pub struct RlsArx {
    core: Filter,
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
            core: Filter::new(config, Algo::Rls { lambda }),
        }
    }

    /// The settings in force (after sanitising).
    pub fn config(&self) -> &EstimatorConfig {
        self.core.cfg()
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
            fn model(&self) -> AxisModel {
                self.core.model()
            }
            fn covariance_diag(&self) -> [f64; NP] {
                self.core.covariance_diag()
            }
            fn parameters(&self) -> [f64; NP] {
                self.core.parameters()
            }
            fn counters(&self) -> Counters {
                self.core.counters()
            }
            fn meas_noise_var(&self) -> f64 {
                self.core.meas_noise_var()
            }
            fn inflate_covariance(&mut self, rel_var: f64) {
                self.core.inflate(rel_var)
            }
            fn smoothed_nis(&self) -> f64 {
                self.core.smoothed_nis()
            }
        }
    };
}

impl_online_arx!(KalmanArx);
impl_online_arx!(RlsArx);
