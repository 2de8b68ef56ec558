//! The estimators' tests on a simulated axis (an Eq.-12-form plant driven by
//! a PRBS, its position measured with white noise): `tracking` (convergence,
//! plant changes, a change of the noise, large positions, closed loop),
//! `robustness` (the innovation gate, invalid and garbage input, low
//! excitation, no allocation) and `tuning` (ignored: the tuning table behind
//! the defaults and the cost per update).

use super::*;

mod robustness;
mod tracking;
mod tuning;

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
    m: AxisModel,
    y: [f64; 3],
    u: [f64; 3],
}

impl Plant {
    fn new(m: AxisModel) -> Self {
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

pub(super) fn nominal() -> AxisModel {
    AxisModel::eq12_corrected()
}

/// (kv, tau_m, tau_e) of Eq. 12.
pub(super) fn physical() -> (f64, f64, f64) {
    let m = nominal();
    (
        m.velocity_gain(),
        m.mechanical_time_constant().unwrap(),
        m.electrical_time_constant().unwrap(),
    )
}

/// A deliberately wrong starting model: kv x1.5, tau_m x0.5, tau_e x2.
fn wrong_start() -> AxisModel {
    let (kv, tm, te) = physical();
    AxisModel::from_continuous(1.5 * kv, 0.5 * tm, 2.0 * te, TS).unwrap()
}

/// Relative errors (kv, tau_m, mechanical pole) of `m` against `truth`.
fn errors(m: &AxisModel, truth: &AxisModel) -> (f64, f64, f64) {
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
    after: Option<(usize, AxisModel)>,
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

/// Run `n` ticks of `scenario`, feeding every estimator, and return per
/// estimator the trace `(t, kv_err, tau_err)` against the plant in force.
fn traces(
    n: usize,
    seed: u64,
    after: Option<(usize, AxisModel)>,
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

fn doubled_mass() -> AxisModel {
    let (kv, tm, te) = physical();
    AxisModel::from_continuous(kv, 2.0 * tm, te, TS).unwrap()
}
