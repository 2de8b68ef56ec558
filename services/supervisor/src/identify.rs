//! Online identification for the modified Smith predictor: a Kalman filter
//! ([`crate::sysid::KalmanArx`]) on one axis's drive command and measured position,
//! and the rule for when its estimate is worth publishing as a new plant model.

use crate::sysid::{AxisModel, EstimatorConfig, KalmanArx, OnlineArx, UpdateStatus};

/// One axis's identifier.
#[derive(Debug, Clone)]
pub struct Identifier {
    kf: KalmanArx,
    published: AxisModel,
    every: u32,
    since: u32,
    min_change: f64,
    /// Versions published so far.
    pub version: u64,
    /// Samples the innovation gate kept out of the estimate.
    pub gated: u64,
}

impl Default for Identifier {
    fn default() -> Self {
        Self::new(50, 0.002)
    }
}

impl Identifier {
    /// An identifier that starts from the corrected Eq. 12, considers publishing
    /// every `every` samples, and publishes when the velocity gain or the mechanical
    /// time constant moved by more than `min_change` (relative) since the last.
    pub fn new(every: u32, min_change: f64) -> Self {
        Self {
            kf: KalmanArx::new(EstimatorConfig::default(), [1e-9; crate::sysid::NP]),
            published: AxisModel::eq12_corrected(),
            every: every.max(1),
            since: 0,
            min_change,
            version: 0,
            gated: 0,
        }
    }

    /// An identifier with the estimator configured by `config` (for example the
    /// innovation gate off), otherwise as [`Identifier::new`].
    pub fn with_config(config: EstimatorConfig, every: u32, min_change: f64) -> Self {
        Self {
            kf: KalmanArx::new(config, [1e-9; crate::sysid::NP]),
            ..Self::new(every, min_change)
        }
    }

    /// The current estimate.
    pub fn model(&self) -> AxisModel {
        self.kf.model()
    }

    /// One sample: drive command `u` (V) and the measured position `y` (mm) of the
    /// same tick. Returns a model to publish when one is due.
    pub fn observe(&mut self, u: f64, y_mm: f64) -> Option<AxisModel> {
        let up = self.kf.update(u, y_mm);
        if up.status == UpdateStatus::Gated {
            self.gated += 1;
        }
        self.since += 1;
        if self.since < self.every {
            return None;
        }
        self.since = 0;
        let m = self.kf.model();
        if !m.is_plausible() {
            return None;
        }
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        let moved = rel(m.velocity_gain(), self.published.velocity_gain()) > self.min_change
            || match (
                m.mechanical_time_constant(),
                self.published.mechanical_time_constant(),
            ) {
                (Some(a), Some(b)) => rel(a, b) > self.min_change,
                _ => false,
            };
        if !moved {
            return None;
        }
        self.published = m;
        self.version += 1;
        Some(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifies_a_plant_stronger_than_its_model_and_publishes_it() {
        // The plant's gain is 1.27 times Eq. 12's; a PRBS-like drive excites it.
        let truth = {
            let m = AxisModel::eq12_corrected();
            AxisModel {
                a: m.a,
                b: m.b.map(|v| 1.27 * v),
            }
        };
        let mut id = Identifier::default();
        let (mut y, mut u) = ([0.0; 3], [0.0; 3]);
        let mut last = None;
        let mut seed = 12345u64;
        for k in 0..5000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let drive =
                if (k / 40) % 2 == 0 { 1.0 } else { -1.0 } + ((seed % 100) as f64 - 50.0) * 0.01;
            let y_next = truth.predict(y, u);
            y = [y_next, y[0], y[1]];
            u = [drive, u[0], u[1]];
            if let Some(m) = id.observe(drive, y[0]) {
                last = Some(m);
            }
        }
        let m = last.expect("a model was published");
        let kv = m.velocity_gain() / AxisModel::eq12_corrected().velocity_gain();
        assert!((kv - 1.27).abs() < 0.01, "identified gain ratio {kv}");
        assert!(id.version >= 1);
    }
}
