//! The paper's predictive path planner (section 6.1), per axis, in um and s.
//!
//! 1. The a-priori path is cut into sections of `Tm = 4 tau` (Eq. 13), sampled at
//!    the planner's period tau.
//! 2. Pixelation (Eq. 14): `x_Dis = C (x_apr + x_of)`, here with `C = 1` (the
//!    display is addressed in um through sub-pixel command issuing), `x_of = 0`
//!    (the stage starts at the display's origin), rounded to the display's command
//!    step.
//! 3. Previous errors (Eq. 15): `e_c(t - n tau) = x_Dis(t - n tau) - x_v(t - n tau)`
//!    from the vision positions measured for the exposures at those times (zero
//!    until the first arrives).
//! 4. The current position by the second-order predictor (Eq. 16-17):
//!    `x^_v(t) = 3 x_v(t - tau) - 3 x_v(t - 2 tau) + x_v(t - 3 tau)`, and the
//!    predicted error `e^_c(t) = x_Dis(t) - x^_v(t)` (Eq. 18).
//! 5. Four correcting points (Eq. 19-22): `x_c(t - 2 tau) = x_Dis - e_c` and
//!    `x_c(t - tau)` the same (the measured positions), `x^_c(t) = x^_v(t)` (smooth
//!    correction) or `x^_v(t) - e^_c(t)` (instantaneous, as printed; its
//!    sign-consistent reading `x^_v(t) + e^_c(t) = x_Dis(t)` is
//!    [`Correction::Consistent`]), and `x_c(t + tau) = x_Dis(t + tau)`.
//! 6. The virtual intermittent setpoints (Eq. 23-24): a natural cubic spline through
//!    the four points, from t to t + tau.
//! 7. Repeat from step 3 at t + tau.

/// How the planner corrects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Correction {
    /// Through the predicted current position.
    Smooth,
    /// Through the predicted position moved back by the predicted error, as
    /// printed (`x^_v - e^_c`: twice as far from the display as the prediction).
    Instantaneous,
    /// Through the predicted position moved by the predicted error
    /// (`x^_v + e^_c = x_Dis(t)`: the sign-consistent reading).
    Consistent,
}

/// The second-order predictor (Eq. 16): the next value of a sequence from its last
/// three, `3 y_n - 3 y_n-1 + y_n-2`.
pub fn predict2(y_n: f64, y_n1: f64, y_n2: f64) -> f64 {
    3.0 * y_n - 3.0 * y_n1 + y_n2
}

/// Round `x` to the display's command step `step` (0: no rounding).
pub fn pixelate(x: f64, step: f64) -> f64 {
    if step > 0.0 {
        (x / step).round() * step
    } else {
        x
    }
}

/// A natural cubic spline through four points (Eq. 24), with its first and second
/// derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spline4 {
    t: [f64; 4],
    y: [f64; 4],
    /// Second derivatives at the knots (zero at the ends).
    m: [f64; 4],
}

impl Spline4 {
    /// Through `(t[i], y[i])`, `t` strictly increasing.
    pub fn new(t: [f64; 4], y: [f64; 4]) -> Self {
        // Natural spline: solve the 2x2 system for the inner second derivatives.
        let h = [t[1] - t[0], t[2] - t[1], t[3] - t[2]];
        let r = [
            6.0 * ((y[2] - y[1]) / h[1] - (y[1] - y[0]) / h[0]),
            6.0 * ((y[3] - y[2]) / h[2] - (y[2] - y[1]) / h[1]),
        ];
        let (a11, a12, a21, a22) = (2.0 * (h[0] + h[1]), h[1], h[1], 2.0 * (h[1] + h[2]));
        let det = a11 * a22 - a12 * a21;
        let m1 = (r[0] * a22 - a12 * r[1]) / det;
        let m2 = (a11 * r[1] - a21 * r[0]) / det;
        Self {
            t,
            y,
            m: [0.0, m1, m2, 0.0],
        }
    }

    /// Position, velocity and acceleration at `s` (extrapolated by the end cubic
    /// outside the knots).
    pub fn eval(&self, s: f64) -> (f64, f64, f64) {
        let i = if s < self.t[1] {
            0
        } else if s < self.t[2] {
            1
        } else {
            2
        };
        let (t0, t1) = (self.t[i], self.t[i + 1]);
        let h = t1 - t0;
        let a = (t1 - s) / h;
        let b = (s - t0) / h;
        let (y0, y1, m0, m1) = (self.y[i], self.y[i + 1], self.m[i], self.m[i + 1]);
        let p = a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
        let v =
            (y1 - y0) / h - (3.0 * a * a - 1.0) * h / 6.0 * m0 + (3.0 * b * b - 1.0) * h / 6.0 * m1;
        let acc = a * m0 + b * m1;
        (p, v, acc)
    }
}

/// How far the correction moves the VIS's first point from the prediction, in
/// units of the predicted error: 1 smooth (the VIS starts at the prediction
/// `x^_v`), 2 instantaneous as printed (`x^_v - e^_c`), 0 sign-consistent
/// (`x^_v + e^_c`, on the display).
fn reach(c: Correction) -> f64 {
    match c {
        Correction::Smooth => 1.0,
        Correction::Instantaneous => 2.0,
        Correction::Consistent => 0.0,
    }
}

/// The planner's error recursion on a servo that leaves a fraction `a` of a step's
/// error after one planner period (a first-order lag of time constant `T_s`:
/// `a = exp(-tau / T_s)`). The stage ends each period at `x[k+1] = s[k+1] + a (x[k]
/// - s[k])` with `s` the VIS's ends, so the error `e = x_Dis - x` obeys
/// `e[k+1] = a (e[k] - m (3 e[k-1] - 3 e[k-2] + e[k-3]))` (plus the path's third
/// difference), `m` 1 for the smooth correction, 2 for the printed instantaneous
/// one and 0 for the sign-consistent one (`e[k+1] = a e[k]`). Its spectral radius:
/// the largest root of `z^4 - a z^3 + 3 m a z^2 - 3 m a z + m a`.
pub fn spectral_radius(c: Correction, a: f64) -> f64 {
    let m = reach(c);
    // The companion matrix of the characteristic polynomial.
    let coeffs = [-a, 3.0 * m * a, -3.0 * m * a, m * a];
    let mut cm = nalgebra::Matrix4::<f64>::zeros();
    for (j, c) in coeffs.iter().enumerate() {
        cm[(0, j)] = -c;
    }
    for i in 1..4 {
        cm[(i, i - 1)] = 1.0;
    }
    cm.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// The range of `a` (the servo's error left after one planner period; negative
/// when it overshoots) over which the planner's error recursion is stable
/// (`spectral_radius < 1`), from bisection on each side of 0; an end at -1 or 1
/// means stable up to any servo that converges at all.
pub fn stable_range(c: Correction) -> (f64, f64) {
    let edge = |far: f64| {
        if spectral_radius(c, far * (1.0 - 1e-12)) < 1.0 {
            return far;
        }
        let (mut inside, mut outside) = (0.0, far);
        for _ in 0..60 {
            let mid = 0.5 * (inside + outside);
            if spectral_radius(c, mid) < 1.0 {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside
    };
    (edge(-1.0), edge(1.0))
}

/// The largest `a` at which the planner's error recursion is stable (the upper
/// end of [`stable_range`]).
pub fn critical_a(c: Correction) -> f64 {
    stable_range(c).1
}

/// The planner of one run: both axes.
#[derive(Debug, Clone)]
pub struct PredictivePlanner {
    /// Planner period (the vision delay), s.
    pub tau_s: f64,
    /// Correction option.
    pub correction: Correction,
    /// Display command step, um.
    pub step_um: f64,
    /// Measured positions (exposure time s, um), oldest first, a bounded history.
    measured: Vec<(f64, [f64; 2])>,
    /// The current VIS segment: start time and a spline per axis.
    segment: Option<(f64, [Spline4; 2])>,
}

impl PredictivePlanner {
    /// A planner at period `tau_s` with a display command step `step_um`.
    pub fn new(tau_s: f64, correction: Correction, step_um: f64) -> Self {
        Self {
            tau_s,
            correction,
            step_um,
            measured: Vec::with_capacity(256),
            segment: None,
        }
    }

    /// Step 1: the section boundaries of a path lasting `duration_s` from `t0`
    /// (`Tm = 4 tau`), and the planner's sample times within them (every tau).
    pub fn sections(&self, t0: f64, duration_s: f64) -> Vec<Vec<f64>> {
        let tm = 4.0 * self.tau_s;
        let n = (duration_s / tm).ceil().max(1.0) as usize;
        (0..n)
            .map(|k| {
                (0..4)
                    .map(|j| t0 + k as f64 * tm + j as f64 * self.tau_s)
                    .collect()
            })
            .collect()
    }

    /// A vision measurement of the stage position for the exposure at `t_exp` s.
    pub fn measured(&mut self, t_exp: f64, pos: [f64; 2]) {
        if self.measured.len() == self.measured.capacity() {
            self.measured.remove(0);
        }
        self.measured.push((t_exp, pos));
    }

    /// The measured position nearest `t` (within half a planner period).
    fn x_v(&self, t: f64) -> Option<[f64; 2]> {
        self.measured
            .iter()
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .filter(|m| (m.0 - t).abs() <= 0.5 * self.tau_s)
            .map(|m| m.1)
    }

    /// Steps 3-6 at planner time `t`, with `apr(t)` the a-priori path: the VIS for
    /// `[t, t + tau]`, kept until the next update. Before three past measurements
    /// exist the errors count as zero and the VIS is the pixelated path itself.
    pub fn update(&mut self, t: f64, apr: impl Fn(f64) -> [f64; 2]) {
        let tau = self.tau_s;
        let dis = |s: f64| apr(s).map(|v| pixelate(v, self.step_um));
        let knots = [t - 2.0 * tau, t - tau, t, t + tau];
        let (v1, v2, v3) = (
            self.x_v(t - tau),
            self.x_v(t - 2.0 * tau),
            self.x_v(t - 3.0 * tau),
        );
        let mut splines = [Spline4::new(knots, [0.0; 4]); 2];
        for (i, sp) in splines.iter_mut().enumerate() {
            let d = |s: f64| dis(s)[i];
            let pts = match (v1, v2, v3) {
                (Some(a), Some(b), Some(c)) => {
                    // Step 3: previous errors; step 4: the current position.
                    let e2 = d(t - 2.0 * tau) - b[i];
                    let e1 = d(t - tau) - a[i];
                    let xv = predict2(a[i], b[i], c[i]);
                    let e0 = d(t) - xv;
                    // Step 5: the correcting points.
                    let xc0 = match self.correction {
                        Correction::Smooth => xv,
                        Correction::Instantaneous => xv - e0,
                        Correction::Consistent => xv + e0,
                    };
                    [d(t - 2.0 * tau) - e2, d(t - tau) - e1, xc0, d(t + tau)]
                }
                _ => [d(knots[0]), d(knots[1]), d(knots[2]), d(knots[3])],
            };
            // Step 6: the spline.
            *sp = Spline4::new(knots, pts);
        }
        self.segment = Some((t, splines));
    }

    /// The VIS at time `s` (position, velocity, acceleration per axis), None before
    /// the first update.
    pub fn vis(&self, s: f64) -> Option<([f64; 2], [f64; 2], [f64; 2])> {
        let (_, sp) = self.segment.as_ref()?;
        let (a, b) = (sp[0].eval(s), sp[1].eval(s));
        Some(([a.0, b.0], [a.1, b.1], [a.2, b.2]))
    }

    /// Start time of the current VIS segment.
    pub fn segment_start(&self) -> Option<f64> {
        self.segment.as_ref().map(|s| s.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_order_predictor_is_exact_on_quadratics_and_has_the_cubic_error() {
        let q = |k: f64| 2.0 * k * k - 3.0 * k + 1.0;
        assert!((predict2(q(2.0), q(1.0), q(0.0)) - q(3.0)).abs() < 1e-12);
        // Its error transfer is (1 - z^-1)^3: on a cubic it misses by 6 a (a = 1).
        let c = |k: f64| k * k * k;
        assert!((c(3.0) - predict2(c(2.0), c(1.0), c(0.0)) - 6.0).abs() < 1e-12);
    }

    #[test]
    fn natural_spline_interpolates_and_is_linear_on_lines() {
        let t = [0.0, 0.1, 0.2, 0.3];
        let s = Spline4::new(t, [1.0, 3.0, 2.0, 5.0]);
        for (k, y) in [1.0, 3.0, 2.0, 5.0].iter().enumerate() {
            assert!((s.eval(t[k]).0 - y).abs() < 1e-12);
        }
        // Continuous first derivative at the inner knots.
        let e = 1e-9;
        let (l, r) = (s.eval(0.1 - e).1, s.eval(0.1 + e).1);
        assert!((l - r).abs() < 1e-4, "{l} {r}");
        let line = Spline4::new(t, [0.0, 1.0, 2.0, 3.0]);
        let (p, v, a) = line.eval(0.25);
        assert!((p - 2.5).abs() < 1e-12 && (v - 10.0).abs() < 1e-9 && a.abs() < 1e-9);
    }

    #[test]
    fn sections_are_four_tau_long() {
        let p = PredictivePlanner::new(0.1, Correction::Smooth, 0.0);
        let s = p.sections(0.2, 1.0);
        assert_eq!(s.len(), 3);
        assert!((s[1][0] - 0.6).abs() < 1e-12 && (s[1][3] - 0.9).abs() < 1e-12);
    }

    #[test]
    fn a_stage_lagging_the_path_gets_a_correction_towards_it() {
        // The path moves at 1000 um/s; the stage was measured 50 um behind it at
        // every past planner time. Smooth: the VIS starts at the predicted position
        // (behind) and ends on the path at t + tau; instantaneous starts further
        // back (the paper's x^_v - e^_c); its sign-consistent reading starts on the
        // display point.
        let apr = |s: f64| [1000.0 * s, 0.0];
        for (corr, start) in [
            (Correction::Smooth, 950.0),
            (Correction::Instantaneous, 900.0),
            (Correction::Consistent, 1000.0),
        ] {
            let mut p = PredictivePlanner::new(0.1, corr, 0.0);
            for k in 0..=9 {
                let t = k as f64 * 0.1;
                p.measured(t, [1000.0 * t - 50.0, 0.0]);
            }
            p.update(1.0, apr);
            let (x0, _, _) = p.vis(1.0).unwrap();
            let (x1, _, _) = p.vis(1.1).unwrap();
            assert!((x0[0] - start).abs() < 1e-9, "{corr:?}: {}", x0[0]);
            assert!((x1[0] - 1100.0).abs() < 1e-9, "{corr:?}: {}", x1[0]);
        }
        // No measurements yet: the VIS is the (pixelated) path.
        let mut p = PredictivePlanner::new(0.1, Correction::Smooth, 0.25);
        p.update(0.3, apr);
        let (x, _, _) = p.vis(0.35).unwrap();
        assert!((x[0] - 350.0).abs() < 1e-6, "{}", x[0]);
    }

    #[test]
    fn the_error_recursion_is_stable_below_the_critical_servo_speed_only() {
        // Iterate e[k+1] = a (e[k] - m (3 e[k-1] - 3 e[k-2] + e[k-3])) from a unit
        // error: it decays just below the critical a and grows just above it.
        let run = |m: f64, a: f64| {
            let mut e = [0.0, 0.0, 0.0, 1.0f64];
            for _ in 0..4000 {
                let n = a * (e[3] - m * (3.0 * e[2] - 3.0 * e[1] + e[0]));
                e = [e[1], e[2], e[3], n];
            }
            e.iter().fold(0.0f64, |x, v| x.max(v.abs()))
        };
        for (c, m) in [(Correction::Smooth, 1.0), (Correction::Instantaneous, 2.0)] {
            let a = critical_a(c);
            assert!(a > 0.01 && a < 0.99, "{c:?}: {a}");
            assert!(run(m, 0.97 * a) < 1e-3, "{c:?} below {a}");
            assert!(run(m, 1.03 * a) > 1e3, "{c:?} above {a}");
        }
        // A servo that overshoots within the period (a < 0) is allowed less.
        let (lo, hi) = stable_range(Correction::Smooth);
        assert!(lo < 0.0 && -lo < hi, "{lo} {hi}");
        assert!(
            run(1.0, 0.97 * lo) < 1e-3 && run(1.0, 1.03 * lo) > 1e3,
            "{lo}"
        );
        // The printed instantaneous correction needs a faster servo than the smooth.
        assert!(critical_a(Correction::Instantaneous) < critical_a(Correction::Smooth));
        // The sign-consistent reading: e[k+1] = a e[k], stable for every a < 1.
        assert_eq!(stable_range(Correction::Consistent), (-1.0, 1.0));
        assert!((spectral_radius(Correction::Consistent, 0.6) - 0.6).abs() < 1e-9);
    }
}
