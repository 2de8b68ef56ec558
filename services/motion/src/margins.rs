//! Stability margins of a vision loop: the discrete PI (trapezoidal integral, the
//! form `Pi` runs) on the Eq.-12-form plant, with the measurement delayed by whole
//! ticks, from the loop's frequency response on the unit circle.
//!
//! `L(z) = C(z) P(z) z^-d`, `C(z) = kp + ki T (z + 1) / (2 (z - 1))`. The gain margin
//! is `1 / |L|` where the (unwrapped) phase of `L` first crosses -180 deg, the phase
//! margin `180 deg + arg L` where `|L|` first falls through 1, the delay margin the
//! phase margin over the crossover frequency. For the Smith predictor with a perfect
//! model the loop's characteristic equation is the delay-free one, so its margins
//! are those of `d = 0`, and its delay margin is how much the real delay may exceed
//! the model's.

use nalgebra::Complex;

use crate::model::AxisModel;

/// Margins of one loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margins {
    /// Gain margin, dB (infinite if the phase never reaches -180 deg).
    pub gain_margin_db: f64,
    /// Phase margin, deg (NaN if the gain never falls through 1).
    pub phase_margin_deg: f64,
    /// Gain crossover, rad/s.
    pub crossover_rad_s: f64,
    /// Delay margin: the extra delay the loop tolerates, s.
    pub delay_margin_s: f64,
}

/// `L(e^{j w T})` of the PI `(kp, ki)` (V per mm, V per mm s) on `plant` (mm per V),
/// the measurement `delay_ticks` late, ticks of `tick_s`.
pub fn loop_response(
    plant: &AxisModel,
    kp: f64,
    ki: f64,
    tick_s: f64,
    delay_ticks: u32,
    w_rad_s: f64,
) -> Complex<f64> {
    let z = Complex::from_polar(1.0, w_rad_s * tick_s);
    let one = Complex::new(1.0, 0.0);
    let c = kp + (z + one) / (z - one) * (0.5 * ki * tick_s);
    let num = (z * plant.b[0] + plant.b[1]) * z + plant.b[2];
    let den = ((z + plant.a[0]) * z + plant.a[1]) * z + plant.a[2];
    c * num / den * z.powi(-(delay_ticks as i32))
}

/// The margins of [`loop_response`], from a logarithmic sweep of 20 000 points from
/// 0.001 rad/s to the Nyquist frequency.
pub fn margins(plant: &AxisModel, kp: f64, ki: f64, tick_s: f64, delay_ticks: u32) -> Margins {
    let n = 20_000;
    let (w0, w1) = (1e-3f64, std::f64::consts::PI / tick_s * 0.999);
    let mut prev: Option<(f64, f64, f64)> = None; // (w, |L|, unwrapped phase)
    let mut out = Margins {
        gain_margin_db: f64::INFINITY,
        phase_margin_deg: f64::NAN,
        crossover_rad_s: f64::NAN,
        delay_margin_s: f64::NAN,
    };
    for k in 0..n {
        let w = w0 * (w1 / w0).powf(k as f64 / (n - 1) as f64);
        let l = loop_response(plant, kp, ki, tick_s, delay_ticks, w);
        let mag = l.norm();
        let mut ph = l.arg();
        if let Some((_, _, p0)) = prev {
            // Unwrap: the nearest branch to the last phase.
            ph += (2.0 * std::f64::consts::PI) * ((p0 - ph) / (2.0 * std::f64::consts::PI)).round();
        }
        if let Some((wp, mp, pp)) = prev {
            if out.phase_margin_deg.is_nan() && mp >= 1.0 && mag < 1.0 {
                // Interpolate the crossing in log |L|.
                let f = mp.ln() / (mp.ln() - mag.ln());
                let (wc, pc) = (wp + f * (w - wp), pp + f * (ph - pp));
                out.crossover_rad_s = wc;
                out.phase_margin_deg = 180.0 + pc.to_degrees();
                out.delay_margin_s = out.phase_margin_deg.to_radians() / wc;
            }
            let pi = -std::f64::consts::PI;
            if out.gain_margin_db.is_infinite() && pp > pi && ph <= pi {
                let f = (pp - pi) / (pp - ph);
                let m = mp + f * (mag - mp);
                out.gain_margin_db = -20.0 * m.log10();
            }
        }
        prev = Some((w, mag, ph));
    }
    out
}

/// A PI tuned for a delay: the largest proportional gain (on a grid of 0.05 V/mm up
/// to 100) whose loop keeps `pm_deg` of phase margin and `gm_db` of gain margin with
/// the PI's zero at `zero_ratio` times the proportional loop's crossover (the
/// integral then costs about `atan(zero_ratio)` of phase). Returns (kp, ki, the
/// margins), or None if no gain qualifies.
pub fn tune_pi(
    plant: &AxisModel,
    tick_s: f64,
    delay_ticks: u32,
    pm_deg: f64,
    gm_db: f64,
    zero_ratio: f64,
) -> Option<(f64, f64, Margins)> {
    let mut best = None;
    for k in 1..=2000 {
        let kp = 0.05 * k as f64;
        let p_only = margins(plant, kp, 0.0, tick_s, delay_ticks);
        if !p_only.crossover_rad_s.is_finite() {
            continue;
        }
        let ki = kp * zero_ratio * p_only.crossover_rad_s;
        let m = margins(plant, kp, ki, tick_s, delay_ticks);
        if m.phase_margin_deg >= pm_deg && m.gain_margin_db >= gm_db {
            best = Some((kp, ki, m));
        } else if best.is_some() {
            // Margins fall with the gain: the first failure after a pass ends it.
            break;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_integrator_with_pure_gain_has_the_textbook_margins() {
        // P(z) = T / (z - 1) written in the Eq.-12 form with two poles at z = 0
        // (a pure integrator delayed by two ticks): (T z^0) / ((z - 1) z^2).
        let t = 1e-3;
        let p = AxisModel::new([0.0, 0.0, t], [-1.0, 0.0, 0.0]);
        // kp = 10 /s: crossover at 10 rad/s, phase -90 deg - (2 ticks) w T - w T / 2
        // (the integrator's own half tick): margin 90 - 2.5 * 0.573 deg.
        let m = margins(&p, 10.0, 0.0, t, 0);
        assert!((m.crossover_rad_s - 10.0).abs() < 0.05, "{m:?}");
        let expect = 90.0 - (2.5 * 10.0 * t).to_degrees();
        assert!(
            (m.phase_margin_deg - expect).abs() < 0.2,
            "{m:?} vs {expect}"
        );
        // 100 ticks more delay: 0.1 s at 10 rad/s takes 57.3 deg more.
        let d = margins(&p, 10.0, 0.0, t, 100);
        assert!(
            (m.phase_margin_deg - d.phase_margin_deg - 57.3).abs() < 0.3,
            "{d:?}"
        );
        // The delay margin is about what the extra delay used.
        assert!(
            (m.delay_margin_s - d.delay_margin_s - 0.1).abs() < 0.002,
            "{d:?}"
        );
        assert!(
            d.gain_margin_db.is_finite() && d.gain_margin_db > 0.0,
            "{d:?}"
        );
    }

    #[test]
    fn a_tuned_pi_sits_on_its_margins() {
        let p = AxisModel::eq12_corrected();
        for d in [110, 310] {
            let (kp, ki, m) = tune_pi(&p, 1e-3, d, 45.0, 6.0, 0.2).expect("a gain qualifies");
            assert!(
                m.phase_margin_deg >= 45.0 && m.gain_margin_db >= 6.0,
                "{m:?}"
            );
            // One grid step more and a margin is gone.
            let kp2 = kp + 0.05;
            let wc = margins(&p, kp2, 0.0, 1e-3, d).crossover_rad_s;
            let m2 = margins(&p, kp2, kp2 * 0.2 * wc, 1e-3, d);
            assert!(
                m2.phase_margin_deg < 45.0 || m2.gain_margin_db < 6.0,
                "{m2:?}"
            );
            assert!(ki > 0.0 && kp > 1.0, "{kp} {ki}");
        }
    }

    #[test]
    fn table_2_pi_is_well_damped_and_the_smith_gains_on_a_pi_are_not() {
        let p = AxisModel::eq12_corrected();
        let ki = |kp: f64, ti_min: f64| kp / (60.0 * ti_min);
        // PI at 100 ms (kp 4.2, 0.5 min), the measurement 110 ticks late (tau plus
        // half a 20 ms frame).
        let pi = margins(&p, 4.2, ki(4.2, 0.5), 1e-3, 110);
        assert!(
            pi.phase_margin_deg > 30.0 && pi.gain_margin_db > 3.0,
            "{pi:?}"
        );
        // The Smith predictor's P = 16 on a plain PI at the same delay: the loop
        // that rings in Fig. 29 (a third of the PI's phase margin); twice that gain,
        // the loop that diverges (step::tests::pi_with_the_smith_gains_oscillates).
        let sp = margins(&p, 16.0, ki(16.0, 0.5), 1e-3, 110);
        assert!(
            sp.phase_margin_deg < 0.5 * pi.phase_margin_deg,
            "{sp:?} vs {pi:?}"
        );
        let bad = margins(&p, 32.0, ki(32.0, 0.5), 1e-3, 110);
        assert!(
            bad.gain_margin_db < 0.0 || bad.phase_margin_deg < 0.0,
            "{bad:?}"
        );
    }
}
