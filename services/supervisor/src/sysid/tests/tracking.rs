//! Convergence and tracking: the nominal plant from a wrong start, a doubling
//! of the moving mass, a doubling of the gain, large positions, a change of
//! the vision noise, closed-loop data.

use super::*;

#[test]
fn kalman_converges_on_the_nominal_plant() {
    let truth = nominal();
    let n = 10_000;
    let cfg = EstimatorConfig {
        initial: wrong_start(),
        ..EstimatorConfig::default()
    };
    let mut kf = KalmanArx::new(cfg, KalmanArx::DEFAULT_Q);
    let mut rls = RlsArx::new(cfg, RlsArx::DEFAULT_LAMBDA);
    let mut free = KalmanArx::new(
        EstimatorConfig {
            parameterisation: Parameterisation::Free,
            ..cfg
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut ee = KalmanArx::new(
        EstimatorConfig {
            structure: Structure::EquationError,
            ..cfg
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut ee_rls = RlsArx::new(
        EstimatorConfig {
            structure: Structure::EquationError,
            ..cfg
        },
        RlsArx::DEFAULT_LAMBDA,
    );
    let m0 = kf.model();
    println!(
        "start: kv {:+.0} %, tau_m {:+.0} %, tau_e {:+.0} % off",
        pct(m0.velocity_gain() / truth.velocity_gain() - 1.0),
        pct(
            m0.mechanical_time_constant().unwrap() / truth.mechanical_time_constant().unwrap()
                - 1.0
        ),
        pct(
            m0.electrical_time_constant().unwrap() / truth.electrical_time_constant().unwrap()
                - 1.0
        )
    );

    let mut tr = [vec![], vec![], vec![], vec![], vec![]];
    let (mut innov2, mut n_innov) = (0.0, 0);
    // One-step-ahead Eq.-12 predictor on the measured history.
    let (mut pe_est, mut pe_true) = (0.0, 0.0);
    let (mut yh, mut uh) = ([0.0; 3], [0.0; 3]);
    open_loop(
        n,
        3.0,
        1,
        None,
        |_| 0.0,
        |k, u, y| {
            let upd = kf.update(u, y);
            rls.update(u, y);
            free.update(u, y);
            ee.update(u, y);
            ee_rls.update(u, y);
            if k >= 5000 {
                if upd.innovation.is_finite() {
                    innov2 += upd.innovation * upd.innovation;
                    n_innov += 1;
                }
                pe_est += (y - kf.model().predict(yh, uh)).powi(2);
                pe_true += (y - truth.predict(yh, uh)).powi(2);
            }
            yh = [y, yh[0], yh[1]];
            uh = [u, uh[0], uh[1]];
            let t = k as f64 * TS;
            let ests: [&dyn OnlineArx; 5] = [&kf, &rls, &free, &ee, &ee_rls];
            for (e, tr) in ests.iter().zip(tr.iter_mut()) {
                let (kv, tau, _) = errors(&e.model(), &truth);
                tr.push((t, kv, tau));
            }
        },
    );
    let names = [
        "KF (physical, OE)",
        "RLS 0.999 (physical, OE)",
        "KF (free, OE)",
        "KF (physical, EE)",
        "RLS 0.999 (physical, EE)",
    ];
    for (name, tr) in names.iter().zip(tr.iter()) {
        let (_, kv, tau) = tr[n - 1];
        let at1 = tr[999];
        println!(
            "{name:26} t=1 s: kv {:.3} % tau_m {:.3} % | t=10 s: kv {:.4} % tau_m {:.4} % | within 2 % from {}, 0.5 % from {}",
            pct(at1.1),
            pct(at1.2),
            pct(kv),
            pct(tau),
            fmt_t(settle_time(tr, 0.02)),
            fmt_t(settle_time(tr, 0.005))
        );
    }
    let (kv, tau, pole) = errors(&kf.model(), &truth);
    let innov_rms = (innov2 / n_innov as f64).sqrt();
    let pe_ratio = (pe_est / pe_true).sqrt();
    let c = kf.counters();
    println!(
        "KF: p1 rel err {:.2e}; innovation RMS (5-10 s) {:.4} um = {:.3} sigma; Eq.-12 one-step RMS, estimated / true model = {:.5}; sigma_hat {:.4} um; sd(ln kv, ln tau_m, ln tau_e) = {:.2e} {:.2e} {:.2e}",
        pole,
        innov_rms * 1e3,
        innov_rms / SIGMA,
        pe_ratio,
        kf.meas_noise_var().sqrt() * 1e3,
        kf.covariance_diag()[0].sqrt(),
        kf.covariance_diag()[1].sqrt(),
        kf.covariance_diag()[2].sqrt()
    );
    println!("KF counters {c:?}");
    assert!(kf.model().is_plausible());
    let t2 = settle_time(&tr[0], 0.02);
    assert!(
        t2.is_some_and(|t| t < 1.0),
        "KF not within 2 % by 1 s: {t2:?}"
    );
    assert!(
        kv < 0.003 && tau < 0.003 && pole < 1e-4,
        "KF final {kv} {tau} {pole}"
    );
    let (_, kv_r, tau_r) = tr[1][n - 1];
    assert!(kv_r < 0.003 && tau_r < 0.003, "RLS final {kv_r} {tau_r}");
    let (_, kv_f, tau_f) = tr[2][n - 1];
    assert!(kv_f < 0.01 && tau_f < 0.02, "free final {kv_f} {tau_f}");
    // Floor: sigma, plus the (small) predicted position uncertainty.
    assert!(
        (0.97..1.08).contains(&(innov_rms / SIGMA)),
        "innovation RMS {innov_rms}"
    );
    assert!(pe_ratio < 1.002, "one-step predictor ratio {pe_ratio}");
    assert!((kf.meas_noise_var().sqrt() / SIGMA - 1.0).abs() < 0.10);
    assert!(
        (c.gated as f64) < 0.005 * c.ticks as f64,
        "gated {}",
        c.gated
    );
    // The classical equation-error regression is biased by the noise.
    let (_, _, tau_e) = tr[3][n - 1];
    let (_, _, tau_er) = tr[4][n - 1];
    assert!(
        tau_e > 0.10 && tau_er > 0.10,
        "EE tau_m bias {tau_e} {tau_er}"
    );
}

#[test]
fn tracks_a_doubling_of_the_moving_mass() {
    // J doubles: tau_m = J R / (kt ke) doubles, kv = 1 / ke stays; ZOH of
    // kv / (s (tau_m s + 1)(tau_e s + 1)) gives the new Eq.-12 model.
    let after = doubled_mass();
    let (kv0, tm0, te0) = physical();
    println!(
        "after: kv {:.5} (was {kv0:.5}) mm/s/V, tau_m {:.3} (was {:.3}) ms, tau_e {:.4} ms, p1 {:.6}, b {:?}",
        after.velocity_gain(),
        after.mechanical_time_constant().unwrap() * 1e3,
        tm0 * 1e3,
        te0 * 1e3,
        after.mechanical_pole().unwrap(),
        after.b
    );
    let ks = 5000;
    let d = EstimatorConfig::default();
    let mut kf = KalmanArx::default();
    let mut rls = RlsArx::default();
    let mut rls_slow = RlsArx::new(d, 0.9998);
    let mut kf_nofade = KalmanArx::new(
        EstimatorConfig {
            mismatch_threshold: f64::INFINITY,
            ..d
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut kf_q = KalmanArx::new(
        EstimatorConfig {
            mismatch_threshold: f64::INFINITY,
            ..d
        },
        [1e-7; NP],
    );
    let tr = traces(
        15_000,
        3,
        Some((ks, after)),
        |_| 0.0,
        &mut [&mut kf, &mut rls, &mut rls_slow, &mut kf_nofade, &mut kf_q],
    );
    let names = [
        "KF q=1e-9 + fading",
        "RLS 0.999 + fading",
        "RLS 0.9998 + fading",
        "KF q=1e-9, no fading",
        "KF q=1e-7, no fading",
    ];
    let mut reconv = vec![];
    for (name, tr) in names.iter().zip(tr.iter()) {
        let before = tr[ks - 1];
        let post: Vec<_> = tr[ks..]
            .iter()
            .map(|&(t, a, b)| (t - ks as f64 * TS, a, b))
            .collect();
        let (t5, t2) = (settle_time(&post, 0.05), settle_time(&post, 0.02));
        let end = tr[tr.len() - 1];
        println!(
            "{name:22} at 5 s: kv {:.3} % tau_m {:.3} % | re-converged to 5 % after {}, 2 % after {} | at 15 s: kv {:.3} % tau_m {:.3} %",
            pct(before.1),
            pct(before.2),
            fmt_t(t5),
            fmt_t(t2),
            pct(end.1),
            pct(end.2)
        );
        reconv.push((before, t5, end));
    }
    println!(
        "KF counters {:?}; smoothed NIS at 15 s {:.2}",
        kf.counters(),
        kf.smoothed_nis()
    );
    assert!(kf.counters().faded > 0 && kf.smoothed_nis() < 1.5);
    for (i, limit) in [(0, 1.5), (1, 2.0)] {
        let (before, t5, end) = reconv[i];
        assert!(
            before.1 < 0.005 && before.2 < 0.005,
            "{} before {before:?}",
            names[i]
        );
        assert!(
            t5.is_some_and(|t| t < limit),
            "{} re-convergence {t5:?}",
            names[i]
        );
        assert!(end.1 < 0.01 && end.2 < 0.01, "{} end {end:?}", names[i]);
    }
    assert!(kf.model().is_plausible() && rls.model().is_plausible());
}

#[test]
fn the_gate_does_not_lock_out_a_genuine_gain_change() {
    // The amplifier gain doubles at 3 s: kv x2 (a large, abrupt change
    // whose first innovations all fail the gate).
    let (kv, tm, te) = physical();
    let after = AxisModel::from_continuous(2.0 * kv, tm, te, TS).unwrap();
    let mut kf = KalmanArx::default();
    let tr = traces(8000, 9, Some((3000, after)), |_| 0.0, &mut [&mut kf]);
    let post: Vec<_> = tr[0][3000..]
        .iter()
        .map(|&(t, a, b)| (t - 3.0, a, b))
        .collect();
    let t5 = settle_time(&post, 0.05);
    let c = kf.counters();
    println!(
        "kv x2: re-converged to 5 % after {}; counters {c:?}",
        fmt_t(t5)
    );
    assert!(t5.is_some_and(|t| t < 1.5), "{t5:?}");
    let (_, a, b) = post[post.len() - 1];
    assert!(a < 0.01 && b < 0.01);
}

#[test]
fn large_positions_do_not_cost_accuracy() {
    // The same run with the axis 100 mm (1e5 um) away from the origin.
    let d = EstimatorConfig::default();
    let ee = EstimatorConfig {
        structure: Structure::EquationError,
        ..d
    };
    let mut near = [
        KalmanArx::default(),
        KalmanArx::new(ee, KalmanArx::DEFAULT_Q),
    ];
    let mut far = near.clone();
    open_loop(
        5000,
        3.0,
        17,
        None,
        |_| 0.0,
        |_, u, y| {
            for (a, b) in near.iter_mut().zip(far.iter_mut()) {
                a.update(u, y);
                b.update(u, y + 100.0);
            }
        },
    );
    for (a, b) in near.iter().zip(far.iter()) {
        let (ma, mb) = (a.model(), b.model());
        let dk = (ma.velocity_gain() / mb.velocity_gain() - 1.0).abs();
        let dt = (ma.mechanical_time_constant().unwrap() / mb.mechanical_time_constant().unwrap()
            - 1.0)
            .abs();
        println!(
            "{:?}: 0 mm vs 100 mm offset: kv differs by {dk:.1e}, tau_m by {dt:.1e} (relative)",
            a.config().structure
        );
        assert!(dk < 1e-6 && dt < 1e-6);
    }
}

#[test]
fn tracks_a_change_of_the_vision_noise() {
    // sigma goes from 0.1 um to 0.3 um at t = 4 s.
    let d = EstimatorConfig::default();
    let mut hf = KalmanArx::default();
    let mut inn = KalmanArx::new(
        EstimatorConfig {
            noise_estimate: NoiseEstimate::Innovations,
            ..d
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut fixed = KalmanArx::new(
        EstimatorConfig {
            noise_estimate: NoiseEstimate::Fixed,
            ..d
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut plant = Plant::new(nominal());
    let mut prbs = Prbs::new(3.0, 20);
    let mut rng = Rng::new(61);
    let mut at4 = [0u64; 3];
    let mut sigma_at_5 = [0.0; 2];
    for k in 0..10_000 {
        let sd = if k < 4000 { SIGMA } else { 3.0 * SIGMA };
        let y = plant.y() + sd * rng.gauss();
        let u = prbs.next();
        for (i, e) in [&mut hf, &mut inn, &mut fixed].into_iter().enumerate() {
            e.update(u, y);
            if k == 3999 {
                at4[i] = e.counters().gated;
            }
            if k == 4999 && i < 2 {
                sigma_at_5[i] = e.meas_noise_var().sqrt();
            }
        }
        plant.apply(u);
    }
    let names = ["HighFrequency", "Innovations", "Fixed (0.1 um)"];
    let mut res = vec![];
    for (i, e) in [&hf, &inn, &fixed].into_iter().enumerate() {
        let (kv, tau, _) = errors(&e.model(), &nominal());
        let gated = e.counters().gated - at4[i];
        println!(
            "noise estimate {:15}: sigma_hat at 5 s {:.4} um, at 10 s {:.4} um (true 0.3 um); gated from 4 s {gated} of 6000; kv {:.3} % tau_m {:.3} %",
            names[i],
            if i < 2 { sigma_at_5[i] * 1e3 } else { f64::NAN },
            e.meas_noise_var().sqrt() * 1e3,
            pct(kv),
            pct(tau)
        );
        res.push((kv, tau, gated));
    }
    assert!((hf.meas_noise_var().sqrt() / (3.0 * SIGMA) - 1.0).abs() < 0.10);
    assert!((inn.meas_noise_var().sqrt() / (3.0 * SIGMA) - 1.0).abs() < 0.10);
    for (kv, tau, gated) in &res[..2] {
        assert!(*kv < 0.005 && *tau < 0.005 && *gated < 300, "{res:?}");
    }
    // Without tracking, the gate throws away much of the data.
    assert!(res[2].2 > 5 * res[0].2, "{res:?}");
}

#[test]
fn closed_loop_identification() {
    // P position control plus a PRBS dither: u = -kp y_meas + d.
    for kp in [20.0, 100.0] {
        let mut kf = KalmanArx::new(
            EstimatorConfig {
                initial: wrong_start(),
                ..EstimatorConfig::default()
            },
            KalmanArx::DEFAULT_Q,
        );
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(3.0, 20);
        let mut rng = Rng::new(31);
        let (mut umax, mut ymax) = (0.0f64, 0.0f64);
        for _ in 0..10_000 {
            let y = plant.y() + SIGMA * rng.gauss();
            let u = -kp * y + prbs.next();
            kf.update(u, y);
            umax = umax.max(u.abs());
            ymax = ymax.max(plant.y().abs());
            plant.apply(u);
        }
        let (kv, tau, _) = errors(&kf.model(), &nominal());
        println!(
            "closed loop kp = {kp} V/mm (noise fed back {:.3} V RMS, |u| <= {umax:.1} V, |y| <= {:.1} um): kv {:.3} % tau_m {:.3} %",
            kp * SIGMA,
            ymax * 1e3,
            pct(kv),
            pct(tau)
        );
        assert!(kv < 0.01 && tau < 0.01, "kp {kp}: {kv} {tau}");
    }
}
