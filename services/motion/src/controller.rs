//! Controllers of one axis.

/// PI controller in the LabVIEW PID form the paper's gains imply:
/// `u = kp * (e + 1/(60 ti_min) * integral(e dt))`, with trapezoidal integration and
/// conditional integration as anti-windup (the integral stops growing while the
/// output is saturated in the direction of the error).
#[derive(Debug, Clone, PartialEq)]
pub struct Pi {
    /// Proportional gain, output units per error unit.
    pub kp: f64,
    /// Integral time, minutes.
    pub ti_min: f64,
    /// Output limit (symmetric).
    pub limit: f64,
    integral: f64,
    prev_e: f64,
}

impl Pi {
    /// A PI at rest.
    pub fn new(kp: f64, ti_min: f64, limit: f64) -> Self {
        Self {
            kp,
            ti_min,
            limit,
            integral: 0.0,
            prev_e: 0.0,
        }
    }

    /// One sample of length `dt_s` with error `e` and an extra (feed-forward) term
    /// added before the limit; returns the saturated output.
    pub fn update(&mut self, e: f64, dt_s: f64, feedforward: f64) -> f64 {
        let ti_s = 60.0 * self.ti_min;
        let candidate = self.integral + 0.5 * (e + self.prev_e) * dt_s;
        let unsat = self.kp * (e + candidate / ti_s) + feedforward;
        let saturated = unsat.abs() > self.limit;
        if !saturated || unsat.signum() != e.signum() {
            self.integral = candidate;
        }
        self.prev_e = e;
        let u = self.kp * (e + self.integral / ti_s) + feedforward;
        u.clamp(-self.limit, self.limit)
    }

    /// The integral state, error units x s.
    pub fn integral(&self) -> f64 {
        self.integral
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
    fn saturation_stops_integration() {
        let mut pi = Pi::new(1.0, 0.01, 1.0);
        for _ in 0..10_000 {
            assert!(pi.update(10.0, 1e-3, 0.0) <= 1.0);
        }
        // The integral froze as soon as the output saturated.
        assert!(pi.integral() < 0.01, "{}", pi.integral());
    }
}
