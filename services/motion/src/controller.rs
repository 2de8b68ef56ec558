//! Controllers of one axis: the PI in the LabVIEW form the paper's gains imply and in
//! the parallel form, and the Smith predictor whose internal model can be replaced
//! while it runs (the modified Smith predictor adopts online-identified models).

use crate::model::AxisModel;
use crate::plant::Tf3;

/// How a PI's gains are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PiForm {
    /// LabVIEW PID: `u = kp (e + 1/(60 ti_min) integral(e dt))`, the integral time in
    /// minutes (the paper's Table 2 "I").
    LabView,
    /// Parallel (independent) gains: `u = kp e + ki integral(e dt)`, ki per second.
    Parallel,
}

/// PI controller with trapezoidal integration and conditional integration as
/// anti-windup (the integral stops growing while the output is saturated in the
/// direction of the error). Both forms compute `u = kp e + ki integral(e dt) + ff`;
/// they differ in how `ki` is given.
#[derive(Debug, Clone, PartialEq)]
pub struct Pi {
    /// Proportional gain, output units per error unit.
    pub kp: f64,
    /// Integral gain, output units per error unit and second.
    pub ki: f64,
    /// The form the gains were given in.
    pub form: PiForm,
    /// Output limit (symmetric).
    pub limit: f64,
    integral: f64,
    prev_e: f64,
}

impl Pi {
    /// A LabVIEW-form PI at rest (`ti_min`: integral time, minutes).
    pub fn new(kp: f64, ti_min: f64, limit: f64) -> Self {
        Self::labview(kp, ti_min, limit)
    }

    /// LabVIEW form: `ki = kp / (60 ti_min)` per second.
    pub fn labview(kp: f64, ti_min: f64, limit: f64) -> Self {
        Self::with(kp, kp / (60.0 * ti_min), PiForm::LabView, limit)
    }

    /// Parallel form with `ki` per second.
    pub fn parallel(kp: f64, ki_per_s: f64, limit: f64) -> Self {
        Self::with(kp, ki_per_s, PiForm::Parallel, limit)
    }

    fn with(kp: f64, ki: f64, form: PiForm, limit: f64) -> Self {
        Self {
            kp,
            ki,
            form,
            limit,
            integral: 0.0,
            prev_e: 0.0,
        }
    }

    /// One sample of length `dt_s` with error `e` and an extra (feed-forward) term
    /// added before the limit; returns the saturated output.
    pub fn update(&mut self, e: f64, dt_s: f64, feedforward: f64) -> f64 {
        let candidate = self.integral + 0.5 * (e + self.prev_e) * dt_s;
        let unsat = self.kp * e + self.ki * candidate + feedforward;
        let saturated = unsat.abs() > self.limit;
        if !saturated || unsat.signum() != e.signum() {
            self.integral = candidate;
        }
        self.prev_e = e;
        let u = self.kp * e + self.ki * self.integral + feedforward;
        u.clamp(-self.limit, self.limit)
    }

    /// The integral state, error units x s.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.prev_e = 0.0;
    }
}

/// The Smith predictor's model half: an internal plant model driven by the same
/// drive commands as the plant, and a ring of its past outputs. With a measurement
/// `y_meas` of the plant output at an earlier tick `k_m`, the predicted output now is
/// `y_meas + (y_model[now] - y_model[k_m])`: the delay-free model output corrected by
/// what the delayed measurement says the model misses. With a perfect model the
/// controller sees the undelayed plant. Nothing is allocated after construction.
#[derive(Debug, Clone)]
pub struct SmithModel {
    model: Tf3,
    /// Model outputs of the last `ring.len()` ticks, indexed by tick % len.
    ring: Vec<f64>,
    /// Tick the model output `model.output()` belongs to.
    tick: u64,
    /// Model version (0: the initial one).
    pub version: u64,
}

impl SmithModel {
    /// A model at rest at tick 0 that can look back `history` ticks.
    pub fn new(model: Tf3, history: usize) -> Self {
        Self {
            model,
            ring: vec![0.0; history.max(2)],
            tick: 0,
            version: 0,
        }
    }

    /// The model output at tick `tick` (now or up to the ring's length back; older
    /// ticks give the oldest kept).
    pub fn output_at(&self, tick: u64) -> f64 {
        let len = self.ring.len() as u64;
        let t = tick.clamp(self.tick.saturating_sub(len - 1), self.tick);
        if t == self.tick {
            self.model.output()
        } else {
            self.ring[(t % len) as usize]
        }
    }

    /// Predicted plant output now from a measurement `y_meas` of tick `k_meas`.
    pub fn predict(&self, y_meas: f64, k_meas: u64) -> f64 {
        y_meas + self.model.output() - self.output_at(k_meas)
    }

    /// The model output now.
    pub fn output(&self) -> f64 {
        self.model.output()
    }

    /// Apply the drive command of this tick; the model moves to the next tick.
    pub fn step(&mut self, u: f64) {
        let len = self.ring.len() as u64;
        self.ring[(self.tick % len) as usize] = self.model.output();
        self.model.step(u);
        self.tick += 1;
    }

    /// Replace the model (the modified Smith predictor adopting an identified
    /// one); its state (past outputs and inputs) carries over.
    pub fn set_model(&mut self, m: AxisModel, version: u64) {
        self.model.model = m;
        self.version = version;
    }

    /// The current model.
    pub fn model(&self) -> AxisModel {
        self.model.model
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proportional_part_is_kp_times_error() {
        let mut pi = Pi::new(4.2, 0.5, 100.0);
        // First sample: integral = 0.5*(1+0)*dt.
        let u = pi.update(1.0, 1e-3, 0.0);
        let expected = 4.2 * (1.0 + 0.5e-3 / 30.0);
        assert!((u - expected).abs() < 1e-12, "{u} vs {expected}");
    }

    #[test]
    fn integral_of_constant_error_grows_as_kp_over_ti() {
        let mut pi = Pi::new(2.0, 0.5, 1e9);
        let mut u = 0.0;
        for _ in 0..30_000 {
            u = pi.update(1.0, 1e-3, 0.0);
        }
        // After 30 s of e = 1: integral ~ 30 (less half a sample), u = 2*(1 + 30/30).
        assert!((u - 4.0).abs() < 1e-3, "{u}");
    }

    #[test]
    fn parallel_and_labview_forms_agree_when_their_gains_do() {
        let mut a = Pi::labview(4.2, 0.5, 100.0);
        let mut b = Pi::parallel(4.2, 4.2 / 30.0, 100.0);
        for k in 0..1000 {
            let e = (k as f64 * 0.01).sin();
            assert!((a.update(e, 1e-3, 0.1) - b.update(e, 1e-3, 0.1)).abs() < 1e-12);
        }
        assert_eq!((a.form, b.form), (PiForm::LabView, PiForm::Parallel));
    }

    #[test]
    fn smith_model_predicts_the_undelayed_output_with_a_perfect_model() {
        // Plant and model identical; the measurement is 100 ticks old: the prediction
        // is the plant's output now.
        let mut plant = Tf3::eq12_corrected();
        let mut sm = SmithModel::new(Tf3::eq12_corrected(), 256);
        let mut outputs = Vec::new();
        for k in 0..1000u64 {
            outputs.push(plant.output());
            if k >= 100 {
                let p = sm.predict(outputs[(k - 100) as usize], k - 100);
                assert!((p - plant.output()).abs() < 1e-12, "tick {k}");
            }
            let u = ((k / 50) % 2) as f64 - 0.5;
            plant.step(u);
            sm.step(u);
        }
    }

    #[test]
    fn smith_model_coefficients_can_be_replaced_in_flight() {
        let mut sm = SmithModel::new(Tf3::eq12_corrected(), 16);
        for _ in 0..10 {
            sm.step(1.0);
        }
        let before = sm.output();
        let m = sm.model();
        sm.set_model(m.with_gain(2.0), 7);
        assert_eq!(sm.version, 7);
        assert_eq!(sm.output(), before); // state carried over
        sm.step(1.0);
        let mut reference = Tf3::eq12_corrected();
        for _ in 0..11 {
            reference.step(1.0);
        }
        // The doubled gain moves it further on the next step than the old model would.
        assert!(sm.output() - before > reference.output() - before);
    }

    #[test]
    fn saturation_stops_integration() {
        let mut pi = Pi::new(1.0, 0.01, 1.0);
        for _ in 0..10_000 {
            assert!(pi.update(10.0, 1e-3, 0.0) <= 1.0);
        }
        // The integral froze as soon as the output saturated.
        assert!(pi.integral() < 0.01, "{}", pi.integral());
    }
}
