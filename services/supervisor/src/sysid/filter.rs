//! The shared estimator machinery: one Kalman filter of fixed dimension `D`
//! on nalgebra stack matrices ([`Core`]), and the four dimensions the
//! configurations need ([`Filter`]).
//!
//! Output error: a joint extended Kalman filter on `z = [y, w, w_prev,
//! theta]` (position, velocity, previous velocity of the noise-free axis,
//! parameters) with the measurement `y_meas = y + v`: `D` = 3 + 3 physical,
//! 3 + 5 free. Equation error: a Kalman filter on `z = theta` with the
//! regression measurement: `D` = 3 or 5. Nothing allocates.

use nalgebra::{SMatrix, SVector};

use super::config::{sanitise, EstimatorConfig, NoiseEstimate, Parameterisation, Structure};
use super::estimator::{Counters, Update, UpdateStatus};
use super::params::{Params, Vec5};
use super::AxisModel;
use super::{CHI2_1DOF_999, NP};

/// Drive voltages beyond this magnitude are treated as invalid input (V).
const U_LIMIT: f64 = 1e6;
/// Positions beyond this magnitude are treated as invalid input (mm).
const Y_LIMIT: f64 = 1e9;
/// Output-error states: position, velocity, previous velocity.
const NS: usize = 3;
/// Output error: initial velocity variance after a (re)start, internal units
/// ((10 um/tick)^2, i.e. 10 mm/s RMS).
const VEL_VAR0: f64 = 100.0;

/// Random walk (Kalman) or forgetting (RLS) of the parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Algo {
    Kalman { q: [f64; NP] },
    Rls { lambda: f64 },
}

/// The filter for each configuration: its dimension is fixed by the structure
/// and the parameterisation, so every matrix is a stack matrix of exactly
/// that size.
// The variants differ in size by their covariance (at most 8 x 8 f64): kept
// inline on purpose, an estimator is one value with no heap behind it.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub(super) enum Filter {
    /// Equation error, physical: `theta` (3).
    Ee3(Core<3>),
    /// Equation error, free: `theta` (5).
    Ee5(Core<5>),
    /// Output error, physical: three states and `theta` (3).
    Oe6(Core<6>),
    /// Output error, free: three states and `theta` (5).
    Oe8(Core<8>),
}

/// `$body` with `$c` bound to the filter of whichever dimension `$f` holds.
macro_rules! each {
    ($f:expr, $c:ident => $body:expr) => {
        match $f {
            Filter::Ee3($c) => $body,
            Filter::Ee5($c) => $body,
            Filter::Oe6($c) => $body,
            Filter::Oe8($c) => $body,
        }
    };
}

impl Filter {
    /// The filter for `cfg` (sanitised first).
    pub fn new(cfg: EstimatorConfig, algo: Algo) -> Self {
        let cfg = sanitise(cfg);
        match (cfg.structure, cfg.parameterisation) {
            (Structure::EquationError, Parameterisation::Physical) => {
                Self::Ee3(Core::new(cfg, algo))
            }
            (Structure::EquationError, Parameterisation::Free) => Self::Ee5(Core::new(cfg, algo)),
            (Structure::OutputError, Parameterisation::Physical) => Self::Oe6(Core::new(cfg, algo)),
            (Structure::OutputError, Parameterisation::Free) => Self::Oe8(Core::new(cfg, algo)),
        }
    }

    pub fn cfg(&self) -> &EstimatorConfig {
        each!(self, c => &c.cfg)
    }

    pub fn step(&mut self, u: f64, y: f64) -> Update {
        each!(self, c => c.step(u, y))
    }

    pub fn model(&self) -> AxisModel {
        each!(self, c => c.par.model())
    }

    pub fn parameters(&self) -> [f64; NP] {
        each!(self, c => c.par.parameters())
    }

    pub fn covariance_diag(&self) -> [f64; NP] {
        each!(self, c => c.covariance_diag())
    }

    pub fn counters(&self) -> Counters {
        each!(self, c => c.counters)
    }

    pub fn meas_noise_var(&self) -> f64 {
        each!(self, c => c.meas_noise_var())
    }

    pub fn inflate(&mut self, rel_var: f64) {
        each!(self, c => c.inflate(rel_var))
    }

    pub fn smoothed_nis(&self) -> f64 {
        each!(self, c => c.nis_avg)
    }
}

/// One filter of dimension `D` (`off` states, then `par.n` parameters);
/// `algo` selects Kalman or RLS.
#[derive(Clone, Debug)]
pub(super) struct Core<const D: usize> {
    cfg: EstimatorConfig,
    algo: Algo,
    /// The parameterisation and the current coefficients and Jacobian.
    par: Params,
    /// Index of the first parameter in `z` (3 output error, 0 equation error).
    off: usize,
    /// Filter state: output-error states (internal units) then parameters:
    /// the normalised coefficients (free) or `ln(x / x_ref)` of
    /// `(kv, tau_m, tau_e)` (physical).
    z: SVector<f64, D>,
    /// Covariance of `z`.
    p: SMatrix<f64, D, D>,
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

/// Rescale rows/columns `from..` of a covariance so that none of their
/// diagonals exceeds `max` (a congruence, so positive semi-definiteness is
/// kept).
fn cap_diag<const D: usize>(p: &mut SMatrix<f64, D, D>, from: usize, max: f64) {
    for i in from..D {
        if p[(i, i)] > max {
            let f = (max / p[(i, i)]).sqrt();
            p.row_mut(i).scale_mut(f);
            p.column_mut(i).scale_mut(f);
        }
    }
}

/// `a p a^T`, symmetrised (the upper triangle mirrored).
fn congruence<const D: usize>(
    a: &SMatrix<f64, D, D>,
    p: &SMatrix<f64, D, D>,
) -> SMatrix<f64, D, D> {
    let mut out = a * p * a.transpose();
    out.fill_lower_triangle_with_upper_triangle();
    out
}

impl<const D: usize> Core<D> {
    /// A filter on the sanitised `cfg`, whose structure and parameterisation
    /// must give dimension `D`.
    fn new(cfg: EstimatorConfig, algo: Algo) -> Self {
        let ys = cfg.position_scale;
        let (off, noise_factor) = match cfg.structure {
            Structure::OutputError => (NS, 1.0),
            Structure::EquationError => {
                (0, 1.0 + cfg.reference.a.iter().map(|a| a * a).sum::<f64>())
            }
        };
        let sigma2 = cfg.meas_noise_var / (ys * ys);
        let par = Params::new(&cfg);
        let n = par.n;
        debug_assert_eq!(off + n, D, "filter dimension");
        let mut core = Self {
            cfg,
            algo,
            par,
            off,
            z: SVector::zeros(),
            p: SMatrix::zeros(),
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
        let start = [cfg.initial, cfg.reference, AxisModel::eq12_corrected()]
            .into_iter()
            .filter_map(|m| {
                let th = core.par.theta_of_model(&m)?;
                let (c, j) = core.par.map(&th)?;
                Some((th, c, j))
            })
            .next();
        if let Some((th, c, j)) = start {
            core.z.rows_mut(off, n).copy_from(&th.rows(0, n));
            core.par.coef = c;
            core.par.jac = j;
        }
        for i in off..D {
            core.p[(i, i)] = cfg.initial_variance;
        }
        core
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
        let mut h = SVector::<f64, D>::zeros();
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
        let reset = if fresh { NS } else { 1 };
        self.p.rows_mut(0, reset).fill(0.0);
        self.p.columns_mut(0, reset).fill(0.0);
        self.z[0] = yi;
        self.p[(0, 0)] = self.r;
        if fresh {
            self.z[1] = 0.0;
            self.z[2] = 0.0;
            self.p[(1, 1)] = VEL_VAR0;
            self.p[(2, 2)] = VEL_VAR0;
            self.anchored = true;
            self.age = 0;
        }
    }

    /// Output error: propagate `[y, w, w_prev, theta]` one tick with input
    /// `u` (the voltage applied from this tick on).
    fn propagate_oe(&mut self, u: f64) {
        let n = self.par.n;
        let (w, wp) = (self.z[1], self.z[2]);
        let uh = [u, self.u_hist[0], self.u_hist[1]];
        let (phi, w_next) = self.par.regression(w, wp, &uh);
        let (c0, c1) = self.par.velocity_den(&self.par.coef);
        let g = self.par.to_theta(&phi);
        // w+ = -c0 w - c1 w_prev + b . u ; y+ = y + w+ ; w_prev+ = w.
        let mut f = SMatrix::<f64, D, D>::identity();
        f.row_mut(1).fill(0.0);
        f[(1, 1)] = -c0;
        f[(1, 2)] = -c1;
        f.view_mut((1, NS), (1, n)).tr_copy_from(&g.rows(0, n));
        let row1 = f.row(1).into_owned();
        f.set_row(0, &row1);
        f[(0, 0)] = 1.0;
        f.row_mut(2).fill(0.0);
        f[(2, 1)] = 1.0;
        let mut p = congruence(&f, &self.p);
        let ys2 = self.cfg.position_scale * self.cfg.position_scale;
        p[(0, 0)] += self.cfg.position_noise_var / ys2;
        p[(1, 1)] += self.cfg.velocity_noise_var / ys2;
        p[(0, 0)] += self.cfg.velocity_noise_var / ys2;
        p[(0, 1)] += self.cfg.velocity_noise_var / ys2;
        p[(1, 0)] += self.cfg.velocity_noise_var / ys2;
        let y_next = self.z[0] + w_next;
        if !(p.as_slice().iter().all(|x| x.is_finite())
            && w_next.is_finite()
            && y_next.abs() < 1e15)
        {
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
        self.propagate_theta(g.dot(&g));
    }

    /// Time update of the parameter block: random walk (Kalman) or
    /// forgetting (RLS), covariance fading on a detected mismatch, all only
    /// when the parameters are excited (`excitation`: squared gradient of the
    /// prediction w.r.t. the parameters).
    fn propagate_theta(&mut self, excitation: f64) {
        let (off, n) = (self.off, self.par.n);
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
            // The parameter block scales by `scale`, its cross-covariance
            // with the states by `sqrt(scale)`.
            let f = scale.sqrt();
            self.p.rows_mut(off, n).scale_mut(f);
            self.p.columns_mut(off, n).scale_mut(f);
        }
        if let Algo::Kalman { q } = self.algo {
            for (i, qi) in q.iter().enumerate().take(n) {
                self.p[(off + i, off + i)] += qi;
            }
        }
        cap_diag(&mut self.p, off, self.cfg.max_variance);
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
        let (phi, pred) = self
            .par
            .regression(self.dy_hist[0], self.dy_hist[1], &self.u_hist);
        let g = self.par.to_theta(&phi);
        let h = SVector::<f64, D>::from_fn(|i, _| if i < self.par.n { g[i] } else { 0.0 });
        let mut out = self.measurement_update(&h, dy - pred, false);
        out.innovation *= self.cfg.position_scale;
        out.s *= self.cfg.position_scale * self.cfg.position_scale;
        (out, Some(g.dot(&g)))
    }

    /// Scalar measurement update `e = h . (z_true - z) + noise`: gate,
    /// Joseph update, admissibility of the new parameters. `freeze` keeps
    /// the parameters (states only). Innovation and `s` in internal units.
    fn measurement_update(&mut self, h: &SVector<f64, D>, e: f64, freeze: bool) -> Update {
        let (off, n) = (self.off, self.par.n);
        let r = self.r;
        let ph = self.p * h;
        let hph = h.dot(&ph).max(0.0);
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
                for i in off..D {
                    self.p[(i, i)] += self.cfg.lockout_inflation;
                }
                cap_diag(&mut self.p, off, self.cfg.max_variance);
                self.consecutive_gated = 0;
                self.counters.lockouts += 1;
            }
            out.status = UpdateStatus::Gated;
            return out;
        }
        self.consecutive_gated = 0;

        let mut k = ph / s;
        let mut rejected = false;
        loop {
            if freeze || rejected {
                k.rows_mut(off, n).fill(0.0);
            }
            // Joseph form: (I - k h^T) P (I - k h^T)^T + r k k^T.
            let mut m = SMatrix::<f64, D, D>::identity();
            m.ger(-1.0, &k, h, 1.0);
            let mut pn = congruence(&m, &self.p);
            pn.ger(1.0, &(k * r), &k, 1.0);
            cap_diag(&mut pn, off, self.cfg.max_variance);
            let z = self.z + k * e;
            // (Over the storage slice: nalgebra's element iterator is several
            // times slower here.)
            let finite = pn.as_slice().iter().all(|x| x.is_finite())
                && pn.diagonal().iter().all(|&x| x >= 0.0);
            let mapped = if freeze || rejected {
                Some((self.par.coef, self.par.jac))
            } else {
                let mut th = Vec5::zeros();
                th.rows_mut(0, n).copy_from(&z.rows(off, n));
                self.par.map(&th)
            };
            match mapped {
                Some((c, j)) if finite => {
                    self.z = z;
                    self.p = pn;
                    self.par.coef = c;
                    self.par.jac = j;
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

    fn covariance_diag(&self) -> [f64; NP] {
        let mut d = [0.0; NP];
        for (i, di) in d.iter_mut().enumerate().take(self.par.n) {
            *di = self.p[(self.off + i, self.off + i)];
        }
        d
    }

    fn meas_noise_var(&self) -> f64 {
        let ys = self.cfg.position_scale;
        self.sigma2 * ys * ys
    }

    fn inflate(&mut self, rel_var: f64) {
        if rel_var.is_finite() && rel_var > 0.0 {
            for i in self.off..D {
                self.p[(i, i)] += rel_var;
            }
            cap_diag(&mut self.p, self.off, self.cfg.max_variance);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_configuration_gets_a_filter_of_its_dimension() {
        let d = EstimatorConfig::default();
        let algo = Algo::Kalman { q: [1e-9; NP] };
        let with = |structure, parameterisation| {
            Filter::new(
                EstimatorConfig {
                    structure,
                    parameterisation,
                    ..d
                },
                algo,
            )
        };
        use Parameterisation::{Free, Physical};
        use Structure::{EquationError, OutputError};
        assert!(matches!(with(EquationError, Physical), Filter::Ee3(_)));
        assert!(matches!(with(EquationError, Free), Filter::Ee5(_)));
        assert!(matches!(with(OutputError, Physical), Filter::Oe6(_)));
        assert!(matches!(with(OutputError, Free), Filter::Oe8(_)));
        // The parameters start on the initial model, their variances on the
        // configured value.
        let f = with(OutputError, Physical);
        assert_eq!(
            f.covariance_diag(),
            [
                d.initial_variance,
                d.initial_variance,
                d.initial_variance,
                0.0,
                0.0
            ]
        );
        let (m, want) = (f.model(), d.initial);
        for i in 0..3 {
            assert!((m.a[i] - want.a[i]).abs() < 1e-12);
            assert!((m.b[i] / want.b[i] - 1.0).abs() < 0.005, "{m:?}");
        }
    }
}
