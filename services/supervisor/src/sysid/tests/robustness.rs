//! Robustness: the innovation gate against a step in the vision output,
//! invalid and garbage input, low excitation, and no allocation in the
//! update.

use super::*;

#[test]
fn innovation_gate_keeps_a_vision_step_out_of_the_model() {
    // +50 um on the measured position from t = 3 s on, held. Each filter
    // runs twice on the same data, with and without the step; the
    // corruption is the worst relative difference of kv or tau_m between
    // the two runs over 3..6 s.
    let (k0, step) = (3000, 0.05);
    let d = EstimatorConfig::default();
    let ee = EstimatorConfig {
        structure: Structure::EquationError,
        ..d
    };
    let cfgs = [
        ("KF OE, gated", d),
        ("KF OE, gate off", EstimatorConfig { gate: None, ..d }),
        ("KF EE, gated", ee),
        ("KF EE, gate off", EstimatorConfig { gate: None, ..ee }),
    ];
    let mut glitched: Vec<KalmanArx> = cfgs
        .iter()
        .map(|c| KalmanArx::new(c.1, KalmanArx::DEFAULT_Q))
        .collect();
    let mut clean = glitched.clone();
    let mut corruption = [0.0f64; 4];
    let mut gated_from_step = [0u64; 4];
    let mut first = Vec::new();
    let mut err_truth = 0.0f64;
    let (kv0, tm0, _) = physical();
    let glitch = move |k: usize| if k >= k0 { step } else { 0.0 };
    open_loop(6000, 3.0, 5, None, glitch, |k, u, y| {
        for i in 0..4 {
            let upd = glitched[i].update(u, y);
            clean[i].update(u, y - glitch(k));
            if k == k0 - 1 {
                gated_from_step[i] = glitched[i].counters().gated;
            }
            if k >= k0 {
                let (g, c) = (glitched[i].model(), clean[i].model());
                let dk = (g.velocity_gain() / c.velocity_gain() - 1.0).abs();
                let dt = match (g.mechanical_time_constant(), c.mechanical_time_constant()) {
                    (Some(a), Some(b)) => (a / b - 1.0).abs(),
                    _ => f64::INFINITY,
                };
                corruption[i] = corruption[i].max(dk).max(dt);
                if i == 0 {
                    err_truth = err_truth
                        .max((g.velocity_gain() / kv0 - 1.0).abs())
                        .max((g.mechanical_time_constant().unwrap() / tm0 - 1.0).abs());
                    if k < k0 + 4 {
                        first.push(upd);
                    }
                }
            }
        }
    });
    for i in 0..4 {
        gated_from_step[i] = glitched[i].counters().gated - gated_from_step[i];
        let (kv, tau, _) = errors(&glitched[i].model(), &nominal());
        println!(
            "{:16} corruption by the step (worst over 3-6 s) {:8.4} % | gated samples from 3 s {:2} | at 6 s vs truth: kv {:.3} % tau_m {:.3} %",
            cfgs[i].0,
            pct(corruption[i]),
            gated_from_step[i],
            pct(kv),
            pct(tau)
        );
    }
    println!(
        "gated KF OE: worst error vs truth over 3-6 s {:.3} %",
        pct(err_truth)
    );
    println!("gated KF OE, first updates from the step: {first:?}");
    assert!(first[0].gated && first[0].nis > 1e4);
    assert!(!first[1].gated, "re-anchored after one gated sample");
    assert!(gated_from_step[0] <= 10, "{gated_from_step:?}");
    // Gated: the coefficients stay where they were.
    assert!(
        corruption[0] < 1e-3 && err_truth < 0.005,
        "{corruption:?} {err_truth}"
    );
    // Ungated: measurably corrupted, by far more than the gated filter.
    assert!(
        corruption[1] > 0.05 && corruption[1] > 100.0 * corruption[0],
        "{corruption:?}"
    );
    // Equation error: the step also enters the regressors (leverage: it
    // inflates S, so one of its three outliers passes the gate), yet the
    // gate still removes almost all of the damage.
    assert!(
        corruption[2] < 0.02 && corruption[3] > 20.0 * corruption[2],
        "{corruption:?}"
    );
    assert!(glitched.iter().all(|e| e.model().is_plausible()));
}

#[test]
fn invalid_inputs_are_skipped_and_counted() {
    let mut kf = KalmanArx::default();
    let mut rls = RlsArx::default();
    let mut ee = KalmanArx::new(
        EstimatorConfig {
            structure: Structure::EquationError,
            ..EstimatorConfig::default()
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut expected = 0u64;
    let mut last = None;
    open_loop(
        8000,
        3.0,
        13,
        None,
        |_| 0.0,
        |k, u, y| {
            let bad_y = k % 97 == 0 || (4000..4030).contains(&k);
            let bad_u = k % 251 == 0;
            let y = if bad_y { f64::NAN } else { y };
            let u = if bad_u { f64::INFINITY } else { u };
            if bad_y || bad_u {
                expected += 1;
            }
            for e in [&mut kf as &mut dyn OnlineArx, &mut rls, &mut ee] {
                let upd = e.update(u, y);
                if bad_y || bad_u {
                    assert_eq!(upd.status, UpdateStatus::InvalidInput);
                    assert!(upd.innovation.is_nan() && !upd.gated);
                }
            }
            if k == 7999 {
                last = Some(kf.model());
            }
        },
    );
    let m = last.unwrap();
    let (kv, tau, _) = errors(&m, &nominal());
    println!(
        "{} invalid ticks of 8000: KF {:?}; final kv {:.3} % tau_m {:.3} %",
        expected,
        kf.counters(),
        pct(kv),
        pct(tau)
    );
    for c in [kf.counters(), rls.counters(), ee.counters()] {
        assert_eq!(c.invalid_inputs, expected);
        assert_eq!(c.ticks, 8000);
    }
    assert!(m.is_plausible() && kv < 0.005 && tau < 0.005);
    assert!(rls.model().is_plausible() && ee.model().is_plausible());
}

#[test]
fn garbage_never_panics_and_the_model_stays_plausible() {
    let mut rng = Rng::new(99);
    let d = EstimatorConfig::default();
    let mut ests: Vec<Box<dyn OnlineArx>> = vec![
        Box::new(KalmanArx::default()),
        Box::new(KalmanArx::new(
            EstimatorConfig { gate: None, ..d },
            [1e-3; NP],
        )),
        Box::new(RlsArx::new(EstimatorConfig { gate: None, ..d }, 0.9)),
        Box::new(KalmanArx::new(
            EstimatorConfig {
                parameterisation: Parameterisation::Free,
                gate: None,
                ..d
            },
            [1e-3; NP],
        )),
        Box::new(RlsArx::new(
            EstimatorConfig {
                structure: Structure::EquationError,
                parameterisation: Parameterisation::Free,
                gate: None,
                ..d
            },
            0.95,
        )),
    ];
    let specials = [
        f64::NAN,
        f64::INFINITY,
        -f64::INFINITY,
        1e300,
        -1e300,
        1e8,
        0.0,
    ];
    let mut y = 0.0;
    for k in 0..20_000u32 {
        let pick = |r: &mut Rng| specials[(r.next_u64() % specials.len() as u64) as usize];
        let u = match rng.next_u64() % 10 {
            0 => pick(&mut rng),
            1..=3 => 1e5 * rng.gauss(),
            _ => 10.0 * rng.gauss(),
        };
        y += 1e-3 * rng.gauss();
        let ym = match rng.next_u64() % 10 {
            0 => pick(&mut rng),
            1 => y + 1e3 * rng.gauss(),
            _ => y,
        };
        for e in ests.iter_mut() {
            let upd = e.update(u, ym);
            assert!(!upd.s.is_infinite());
            if k % 97 == 0 {
                assert!(e.model().is_plausible(), "{:?}", e.model());
                assert!(e
                    .covariance_diag()
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0));
                assert!(e.meas_noise_var().is_finite() && e.meas_noise_var() > 0.0);
            }
        }
    }
    for e in &ests {
        println!("{:?}", e.counters());
        assert!(e.model().is_plausible());
    }
}

#[test]
fn low_excitation_freezes_the_covariance() {
    // 3 s of PRBS, then 5 s of standstill (u = 0), RLS with lambda 0.999.
    let d = EstimatorConfig::default();
    let mut frozen = RlsArx::new(d, 0.999);
    let mut winding = RlsArx::new(
        EstimatorConfig {
            min_excitation: 0.0,
            ..d
        },
        0.999,
    );
    let mut plant = Plant::new(nominal());
    let mut prbs = Prbs::new(3.0, 20);
    let mut rng = Rng::new(21);
    let mut at3 = ([0.0; NP], [0.0; NP]);
    for k in 0..8000 {
        let y = plant.y() + SIGMA * rng.gauss();
        let u = if k < 3000 { prbs.next() } else { 0.0 };
        frozen.update(u, y);
        winding.update(u, y);
        if k == 2999 {
            at3 = (frozen.covariance_diag(), winding.covariance_diag());
        }
        plant.apply(u);
    }
    let ratio = |a: [f64; NP], b: [f64; NP]| (0..3).map(|i| a[i] / b[i]).fold(0.0f64, f64::max);
    let (rf, rw) = (
        ratio(frozen.covariance_diag(), at3.0),
        ratio(winding.covariance_diag(), at3.1),
    );
    let (kv, tau, _) = errors(&frozen.model(), &nominal());
    println!(
        "5 s standstill: covariance growth x{rf:.3} with the excitation check ({} frozen ticks), x{rw:.1} without; model kv {:.3} % tau_m {:.3} %",
        frozen.counters().low_excitation,
        pct(kv),
        pct(tau)
    );
    assert!(rf < 1.5, "{rf}");
    assert!(rw > 50.0, "{rw}");
    assert!(frozen.counters().low_excitation > 4500);
    assert!(kv < 0.005 && tau < 0.005);
}

#[global_allocator]
static COUNTING: pixelstage_node::alloc_count::Counting = pixelstage_node::alloc_count::Counting;

use pixelstage_node::alloc_count;

#[test]
fn updates_do_not_allocate() {
    let d = EstimatorConfig::default();
    let mut kf = KalmanArx::default();
    let mut rls = RlsArx::default();
    let mut ee = KalmanArx::new(
        EstimatorConfig {
            structure: Structure::EquationError,
            parameterisation: Parameterisation::Free,
            ..d
        },
        KalmanArx::DEFAULT_Q,
    );
    let mut plant = Plant::new(nominal());
    let mut prbs = Prbs::new(3.0, 20);
    let mut rng = Rng::new(41);
    let before = alloc_count::count();
    for k in 0..3000 {
        let y = plant.y() + SIGMA * rng.gauss() + if k > 1500 { 0.05 } else { 0.0 };
        let u = prbs.next();
        let y = if k % 500 == 0 { f64::NAN } else { y };
        kf.update(u, y);
        rls.update(u, y);
        ee.update(u, y);
        let _ = (
            kf.model(),
            kf.covariance_diag(),
            rls.counters(),
            ee.meas_noise_var(),
        );
        plant.apply(u);
    }
    let n = alloc_count::count() - before;
    println!("allocations during 3 x 3000 updates: {n}");
    assert_eq!(n, 0);
}
