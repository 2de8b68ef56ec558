//! The estimated parameters and the model they stand for.
//!
//! The filter estimates `theta` (physical: `ln([kv, tau_m, tau_e] /
//! reference)`; free: the normalised coefficients themselves). The velocity
//! model is written in the normalised coefficients `coef = [alpha1, alpha0,
//! b0, b1, b2] / scale` (positions in internal units); [`Params`] maps
//! `theta` to `coef`, checks admissibility, and keeps the coefficients and
//! the Jacobian `d coef / d theta` of the current estimate.

use nalgebra::{SMatrix, SVector};

use super::config::{EstimatorConfig, Parameterisation};
use super::AxisModel;
use super::{NP, TS};

/// A coefficient- or parameter-space vector (physical: first three used).
pub(super) type Vec5 = SVector<f64, NP>;
/// `d coef / d theta` (physical: first three columns used).
pub(super) type Mat5 = SMatrix<f64, NP, NP>;

/// Stability margin required of the velocity denominator's poles.
const SCHUR_MARGIN: f64 = 1e-9;
/// Smallest accepted `tau_m / tau_e` for the physical parameterisation (the
/// ZOH model is symmetric in the two time constants and singular where they
/// coincide).
const PHYS_TAU_RATIO: f64 = 1.05;
/// Log-parameter step of the numerical Jacobian.
const JAC_STEP: f64 = 1e-5;

/// Coefficient-space parameters `[alpha1, alpha0, b/ys]` of an integrating
/// model (internal units).
fn internal_params(m: &AxisModel, ys: f64) -> Vec5 {
    let [c0, c1] = m.velocity_denominator();
    Vec5::new(
        c0 + 2.0,
        1.0 + c0 + c1,
        m.b[0] / ys,
        m.b[1] / ys,
        m.b[2] / ys,
    )
}

/// `(kv, tau_m, tau_e)` of a model with two real velocity poles in (0, 1).
pub(super) fn physical_of(m: &AxisModel) -> Option<[f64; 3]> {
    let kv = m.velocity_gain();
    let tm = m.mechanical_time_constant()?;
    let te = m.electrical_time_constant()?;
    (kv.is_finite() && kv > 0.0 && tm > te * PHYS_TAU_RATIO).then_some([kv, tm, te])
}

/// The parameterisation and the current point of the estimate.
#[derive(Clone, Debug)]
pub(super) struct Params {
    parameterisation: Parameterisation,
    /// Internal position unit, mm ([`EstimatorConfig::position_scale`]).
    ys: f64,
    /// Number of estimated parameters (5 free, 3 physical).
    pub n: usize,
    /// Normalisation of the coefficient vector: internal coefficient =
    /// `coef * scale`.
    scale: Vec5,
    /// Physical parameterisation: reference `(kv, tau_m, tau_e)`.
    phys_ref: [f64; 3],
    /// Normalised coefficients `[alpha1, alpha0, b0, b1, b2] / scale` of the
    /// current parameters.
    pub coef: Vec5,
    /// `d coef_i / d theta_j` at the current parameters (first `n` columns
    /// used).
    pub jac: Mat5,
}

impl Params {
    /// The parameterisation of a (sanitised) configuration, at no point yet
    /// (`coef` all 1, `jac` 0).
    pub fn new(cfg: &EstimatorConfig) -> Self {
        let ys = cfg.position_scale;
        let rp = internal_params(&cfg.reference, ys);
        let bmax = rp[2].abs().max(rp[3].abs()).max(rp[4].abs());
        let scale = Vec5::new(
            rp[0].abs().max(1e-6),
            rp[1].abs().max(1e-9),
            rp[2].abs().max(1e-3 * bmax),
            rp[3].abs().max(1e-3 * bmax),
            rp[4].abs().max(1e-3 * bmax),
        );
        let n = match cfg.parameterisation {
            Parameterisation::Physical => 3,
            Parameterisation::Free => NP,
        };
        Self {
            parameterisation: cfg.parameterisation,
            ys,
            n,
            scale,
            phys_ref: physical_of(&cfg.reference).unwrap_or([1.0; 3]),
            coef: Vec5::repeat(1.0),
            jac: Mat5::zeros(),
        }
    }

    /// Parameter vector of an (integrating-forced) model, if representable.
    pub fn theta_of_model(&self, m: &AxisModel) -> Option<Vec5> {
        match self.parameterisation {
            Parameterisation::Free => Some(internal_params(m, self.ys).component_div(&self.scale)),
            Parameterisation::Physical => {
                let ph = physical_of(m)?;
                let mut th = Vec5::zeros();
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
        if !th.iter().take(self.n).all(|x| x.is_finite()) {
            return None;
        }
        let c = match self.parameterisation {
            Parameterisation::Free => *th,
            Parameterisation::Physical => {
                if th.iter().take(3).any(|x| x.abs() > 20.0) {
                    return None;
                }
                let kv = self.phys_ref[0] * th[0].exp();
                let tm = self.phys_ref[1] * th[1].exp();
                let te = self.phys_ref[2] * th[2].exp();
                if tm < te * PHYS_TAU_RATIO {
                    return None;
                }
                let m = AxisModel::from_continuous(kv, tm, te, TS)?;
                internal_params(&m, self.ys).component_div(&self.scale)
            }
        };
        self.coef_ok(&c).then_some(c)
    }

    /// Coefficients and Jacobian `d coef / d theta` of a parameter vector.
    pub fn map(&self, th: &Vec5) -> Option<(Vec5, Mat5)> {
        let c = self.coef_of(th)?;
        let j = match self.parameterisation {
            Parameterisation::Free => Mat5::identity(),
            Parameterisation::Physical => {
                let mut j = Mat5::zeros();
                for col in 0..3 {
                    let (mut hi, mut lo) = (*th, *th);
                    hi[col] += JAC_STEP;
                    lo[col] -= JAC_STEP;
                    let (ch, cl) = (self.coef_of(&hi)?, self.coef_of(&lo)?);
                    j.set_column(col, &((ch - cl) / (2.0 * JAC_STEP)));
                }
                j
            }
        };
        Some((c, j))
    }

    /// `(c0, c1)` of the velocity denominator for normalised coefficients `c`.
    pub fn velocity_den(&self, c: &Vec5) -> (f64, f64) {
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
    pub fn regression(&self, w1: f64, w2: f64, uh: &[f64; 3]) -> (Vec5, f64) {
        let s = &self.scale;
        let phi = Vec5::new(
            -(w1 - w2) * s[0],
            -w2 * s[1],
            uh[0] * s[2],
            uh[1] * s[3],
            uh[2] * s[4],
        );
        let pred = 2.0 * w1 - w2 + phi.dot(&self.coef);
        (phi, pred)
    }

    /// `J^T g`: a coefficient gradient mapped to the parameters (the first
    /// `n` entries; the rest 0).
    pub fn to_theta(&self, g: &Vec5) -> Vec5 {
        let mut h = self.jac.tr_mul(g);
        h.rows_mut(self.n, NP - self.n).fill(0.0);
        h
    }

    /// The coefficient-space parameters `[alpha1, alpha0, b0, b1, b2]` (`b`
    /// in mm/V) of the current point.
    pub fn parameters(&self) -> [f64; NP] {
        let mut t = self.coef.component_mul(&self.scale);
        t.rows_mut(2, NP - 2).scale_mut(self.ys);
        t.into()
    }

    /// The current point as an Eq.-12-form model.
    pub fn model(&self) -> AxisModel {
        let (c0, c1) = self.velocity_den(&self.coef);
        let t = self.parameters();
        AxisModel::from_velocity_denominator([c0, c1], [t[2], t[3], t[4]])
    }
}
