//! The paper's step-response simulations (Fig. 27-29), in process: controller and
//! plant alone at a 1 ms tick, a unit step of the reference at t = 0 from rest, the
//! delay in the feedback path only (d = tau / Ts samples), and the metrics taken on
//! the undelayed plant output.
//!
//! Also the modified-Smith-predictor study: a step disturbance added to the fed-back
//! measurement, optionally with the plant's gain off the controller's model, and an
//! online estimator that gives the predictor new models as it runs.

use crate::controller::{Pi, SmithModel};
use crate::plant::Tf3;

/// Which controller closes the loop: the launch file's kinds, one type for the
/// motion process and these simulations. `Dual` needs encoders, which these
/// simulations do not have: it closes the loop like `Pi` here, and the `step`
/// command refuses it.
pub use pixelstage_interfaces::launch::ControllerKind;

/// A source of plant models for the modified Smith predictor: it observes the
/// aligned input and delayed measured output of each tick and may return new
/// coefficients `(b, a)` (Eq. 12 form).
pub trait ModelEstimator {
    /// One tick's drive command `u` (V) and the measured output `y` (mm) of the same
    /// tick (both as they reach the estimator, i.e. `d` ticks late).
    fn observe(&mut self, u: f64, y: f64) -> Option<([f64; 3], [f64; 3])>;
}

/// One step experiment.
#[derive(Debug, Clone)]
pub struct StepConfig {
    /// Controller.
    pub controller: ControllerKind,
    /// Proportional gain, V per mm.
    pub p: f64,
    /// Integral time, minutes (LabVIEW form, as Table 2's I).
    pub i_min: f64,
    /// Feedback delay, ticks.
    pub delay_ticks: usize,
    /// The plant.
    pub plant: Tf3,
    /// The Smith predictor's (initial) model.
    pub model: Tf3,
    /// Run length, ticks.
    pub ticks: usize,
    /// Tick, s.
    pub tick_s: f64,
    /// Step of the reference, mm (the paper: a unit step).
    pub step_mm: f64,
    /// Drive limit, V (infinite: the paper's linear simulations).
    pub drive_limit_v: f64,
    /// A step added to the fed-back measurement: (tick it starts, size in mm).
    pub disturbance: Option<(usize, f64)>,
}

impl StepConfig {
    /// The paper's setting for `controller` with gains `p`, `i_min` and a delay of
    /// `delay_ticks`: corrected Eq. 12 as plant and model, unit step, no limit.
    pub fn paper(controller: ControllerKind, p: f64, i_min: f64, delay_ticks: usize) -> Self {
        Self {
            controller,
            p,
            i_min,
            delay_ticks,
            plant: Tf3::eq12_corrected(),
            model: Tf3::eq12_corrected(),
            ticks: 5000,
            tick_s: 1e-3,
            step_mm: 1.0,
            drive_limit_v: f64::INFINITY,
            disturbance: None,
        }
    }
}

/// The recorded response.
#[derive(Debug, Clone, Default)]
pub struct StepResponse {
    /// Undelayed plant output each tick (before the tick's command acts), mm.
    pub y: Vec<f64>,
    /// Drive command each tick, V.
    pub u: Vec<f64>,
    /// What the controller took as the output each tick (delayed measurement, or the
    /// Smith prediction), mm.
    pub feedback: Vec<f64>,
    /// Models the predictor adopted: (tick, velocity gain of the model, mm/s/V).
    pub adoptions: Vec<(usize, f64)>,
}

/// Run one experiment. `estimator` feeds the modified Smith predictor (ignored for
/// the other controllers).
pub fn simulate(c: &StepConfig, mut estimator: Option<&mut dyn ModelEstimator>) -> StepResponse {
    let n = c.ticks;
    let d = c.delay_ticks;
    let mut plant = c.plant.clone();
    let mut pi = Pi::labview(c.p, c.i_min, c.drive_limit_v);
    let mut sm = SmithModel::new(c.model.clone(), d + 2);
    let mut r = StepResponse {
        y: Vec::with_capacity(n),
        u: Vec::with_capacity(n),
        feedback: Vec::with_capacity(n),
        adoptions: Vec::new(),
    };
    // The fed-back signal (plant output plus any disturbance) of every tick so far.
    let mut fed = Vec::with_capacity(n);
    for k in 0..n {
        let y = plant.output();
        let dist = match c.disturbance {
            Some((at, size)) if k >= at => size,
            _ => 0.0,
        };
        fed.push(y + dist);
        let (y_meas, k_meas) = if k >= d {
            (fed[k - d], k - d)
        } else {
            (0.0, 0)
        };
        let fb = match c.controller {
            ControllerKind::Pi | ControllerKind::Dual => y_meas,
            ControllerKind::Smith | ControllerKind::Msp => {
                if k >= d {
                    sm.predict(y_meas, k_meas as u64)
                } else {
                    // Nothing measured yet: the model alone.
                    sm.output()
                }
            }
        };
        let u = pi.update(c.step_mm - fb, c.tick_s, 0.0);
        if c.controller == ControllerKind::Msp && k >= d {
            if let Some(est) = estimator.as_deref_mut() {
                if let Some((b, a)) = est.observe(r.u.get(k - d).copied().unwrap_or(0.0), y_meas) {
                    let version = sm.version + 1;
                    sm.set_coefficients(b, a, version);
                    let kv = velocity_gain(b, a, c.tick_s);
                    r.adoptions.push((k, kv));
                }
            }
        }
        r.y.push(y);
        r.u.push(u);
        r.feedback.push(fb);
        plant.step(u);
        sm.step(u);
    }
    r
}

/// Steady velocity gain (mm/s per V) of an integrating model, NaN otherwise.
pub fn velocity_gain(b: [f64; 3], a: [f64; 3], tick_s: f64) -> f64 {
    // A(z) = (z - 1)(z^2 + c1 z + c0): the velocity gain is B(1) / (1 + c1 + c0) / Ts.
    let c1 = a[0] + 1.0;
    let c0 = a[1] + c1;
    let den = 1.0 + c1 + c0;
    if (1.0 + a[0] + a[1] + a[2]).abs() > 1e-6 || den.abs() < 1e-15 {
        return f64::NAN;
    }
    b.iter().sum::<f64>() / den / tick_s
}

/// Step-response metrics of `y` (sampled every `tick_s`) towards `target` from 0.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StepMetrics {
    /// 10-90 % rise time, s (NaN if never reached).
    pub rise_s: f64,
    /// First time after which the output stays within 2 % of the target, s.
    pub settling_2pct_s: f64,
    /// The same for 5 %.
    pub settling_5pct_s: f64,
    /// Peak beyond the target, % of the step (0 if none).
    pub overshoot_pct: f64,
    /// |final - target|, % of the step, the final value the mean of the last 5 %.
    pub steady_state_error_pct: f64,
    /// Times the output crosses the target (an oscillation crosses it repeatedly).
    pub crossings: u32,
    /// Bounded and settled by the end of the run.
    pub stable: bool,
}

impl StepMetrics {
    /// Measure `y` between `from` and its end, relative to a move from `start` to
    /// `target` (for a disturbance response: the levels before and after).
    pub fn measure(y: &[f64], tick_s: f64, start: f64, target: f64) -> Self {
        let step = target - start;
        let rel = |v: f64| (v - start) / step;
        let n = y.len();
        let first = |frac: f64| y.iter().position(|&v| rel(v) >= frac);
        let rise_s = match (first(0.1), first(0.9)) {
            (Some(a), Some(b)) => (b - a) as f64 * tick_s,
            _ => f64::NAN,
        };
        let settle = |band: f64| match y.iter().rposition(|&v| (rel(v) - 1.0).abs() > band) {
            None => 0.0,
            Some(k) if k + 1 < n => (k + 1) as f64 * tick_s,
            Some(_) => f64::NAN,
        };
        let peak = y.iter().map(|&v| rel(v)).fold(f64::MIN, f64::max);
        let tail = &y[n - (n / 20).max(1)..];
        let fin = tail.iter().sum::<f64>() / tail.len() as f64;
        let sse = (rel(fin) - 1.0).abs() * 100.0;
        // Stable: finite, and over the last fifth the output varies little (2 % of
        // the step) and not much more than over the fifth before (a growing
        // oscillation grows by far more), or less than 0.2 % at all (the slow tail
        // of a long integral time): it has come to rest, wherever a disturbance left
        // it.
        let range = |s: &[f64]| {
            let (lo, hi) = s.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &v| {
                (lo.min(rel(v)), hi.max(rel(v)))
            });
            hi - lo
        };
        let (a, b) = (&y[3 * n / 5..4 * n / 5], &y[4 * n / 5..]);
        let finite = y.iter().all(|v| v.is_finite());
        let (ra, rb) = (range(a), range(b));
        let stable = finite && (rb < 0.002 || (rb < 0.02 && rb <= 1.25 * ra));
        let crossings = y
            .windows(2)
            .filter(|w| (rel(w[0]) - 1.0).signum() != (rel(w[1]) - 1.0).signum())
            .count() as u32;
        Self {
            rise_s,
            crossings,
            settling_2pct_s: settle(0.02),
            settling_5pct_s: settle(0.05),
            overshoot_pct: ((peak - 1.0) * 100.0).max(0.0),
            steady_state_error_pct: sse,
            stable,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(c: &StepConfig) -> StepMetrics {
        let r = simulate(c, None);
        StepMetrics::measure(&r.y, c.tick_s, 0.0, c.step_mm)
    }

    #[test]
    fn metrics_of_a_first_order_response_are_its_closed_forms() {
        // y = 1 - exp(-t / T), T = 0.1 s: rise 10-90 % = T ln 9, 2 % settling T ln 50.
        let t = 0.1;
        let y: Vec<f64> = (0..5000)
            .map(|k| 1.0 - (-(k as f64) * 1e-3 / t).exp())
            .collect();
        let m = StepMetrics::measure(&y, 1e-3, 0.0, 1.0);
        assert!((m.rise_s - t * 9f64.ln()).abs() < 2e-3, "{}", m.rise_s);
        assert!((m.settling_2pct_s - t * 50f64.ln()).abs() < 2e-3);
        assert!((m.settling_5pct_s - t * 20f64.ln()).abs() < 2e-3);
        assert_eq!(m.overshoot_pct, 0.0);
        assert!(m.stable);
    }

    #[test]
    fn smith_predictor_with_a_perfect_model_is_the_undelayed_loop_delayed() {
        // With a perfect model the Smith loop's output is the delay-free loop's
        // output; only the measurement is late.
        let smith = simulate(
            &StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100),
            None,
        );
        let free = simulate(&StepConfig::paper(ControllerKind::Pi, 16.0, 0.5, 0), None);
        for (a, b) in smith.y.iter().zip(&free.y) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn pi_with_the_smith_gains_oscillates_at_100_ms() {
        // Fig. 29: the PI with P = 16 and the 100 ms delay rings about the target,
        // far beyond the 5 % overshoot rule; with its own gains it does not.
        let m = metrics(&StepConfig::paper(ControllerKind::Pi, 16.0, 0.5, 100));
        assert!(m.overshoot_pct > 20.0 && m.crossings >= 4, "{m:?}");
        let ok = metrics(&StepConfig::paper(ControllerKind::Pi, 4.2, 0.5, 100));
        assert!(ok.stable && ok.overshoot_pct < 5.0, "{ok:?}");
        // Twice that gain and the loop diverges.
        let bad = metrics(&StepConfig::paper(ControllerKind::Pi, 32.0, 0.5, 100));
        assert!(!bad.stable, "{bad:?}");
    }

    #[test]
    fn printed_plant_is_reported_unstable() {
        let mut c = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        c.plant = Tf3::eq12_printed();
        c.model = Tf3::eq12_printed();
        assert!(!metrics(&c).stable);
    }

    #[test]
    fn a_feedback_disturbance_moves_the_output_by_its_size_the_other_way() {
        let mut c = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        c.ticks = 8000;
        c.disturbance = Some((3000, 0.05));
        let r = simulate(&c, None);
        let end = *r.y.last().unwrap();
        // Within the integral's slow tail (Ti = 30 s leaves ~0.4 % of the step).
        assert!((end - 0.95).abs() < 6e-3, "{end}");
        assert!(r.y[2999] > 0.99, "{}", r.y[2999]);
    }

    #[test]
    fn velocity_gain_of_the_corrected_model() {
        let g = Tf3::eq12_corrected();
        let kv = velocity_gain(g.b, g.a, 1e-3);
        let m = crate::plant::MotorModel::from_tf(&g, 1e-3).unwrap();
        assert!((kv - m.kv_mm_s_per_v).abs() < 1e-9 * kv.abs());
        assert!(velocity_gain(Tf3::eq12_printed().b, Tf3::eq12_printed().a, 1e-3).is_nan());
    }
}
