//! Ignored by default: the tuning table behind the defaults and the cost per
//! update (`cargo test --release -p pixelstage-supervisor -- --ignored
//! --nocapture tuning_sweep` / `update_cost`).

use super::*;

/// Tuning table behind the defaults: `cargo test --release -- --ignored
/// --nocapture tuning_sweep`.
#[test]
#[ignore]
fn tuning_sweep() {
    let after = doubled_mass();
    let d = EstimatorConfig::default();
    let no_fade = EstimatorConfig {
        mismatch_threshold: f64::INFINITY,
        ..d
    };
    let cases: [(&str, EstimatorConfig, [f64; NP], f64); 10] = [
        ("KF default", d, KalmanArx::DEFAULT_Q, 0.0),
        ("KF no fading", no_fade, KalmanArx::DEFAULT_Q, 0.0),
        ("KF q=1e-8", d, [1e-8; NP], 0.0),
        ("KF q=1e-7", d, [1e-7; NP], 0.0),
        (
            "KF fading 0.99",
            EstimatorConfig { fading: 0.99, ..d },
            KalmanArx::DEFAULT_Q,
            0.0,
        ),
        (
            "KF threshold 2",
            EstimatorConfig {
                mismatch_threshold: 2.0,
                ..d
            },
            KalmanArx::DEFAULT_Q,
            0.0,
        ),
        (
            "KF free",
            EstimatorConfig {
                parameterisation: Parameterisation::Free,
                ..d
            },
            KalmanArx::DEFAULT_Q,
            0.0,
        ),
        ("RLS 0.999", d, [0.0; NP], 0.999),
        ("RLS 0.9995", d, [0.0; NP], 0.9995),
        ("RLS 0.999 no fading", no_fade, [0.0; NP], 0.999),
    ];
    for (name, base, q, lam) in cases {
        for seed in [7u64, 11, 15] {
            let mk = |cfg: EstimatorConfig| -> Box<dyn OnlineArx> {
                if lam > 0.0 {
                    Box::new(RlsArx::new(cfg, lam))
                } else {
                    Box::new(KalmanArx::new(cfg, q))
                }
            };
            let mut a = mk(EstimatorConfig {
                initial: wrong_start(),
                ..base
            });
            let mut b = mk(base);
            let tr = traces(15_000, seed, None, |_| 0.0, &mut [a.as_mut()]);
            let steady = tr[0][5000..]
                .iter()
                .fold((0.0f64, 0.0f64), |(x, y), &(_, p, q)| (x.max(p), y.max(q)));
            let tr2 = traces(
                15_000,
                seed + 1,
                Some((5000, after)),
                |_| 0.0,
                &mut [b.as_mut()],
            );
            let post: Vec<_> = tr2[0][5000..]
                .iter()
                .map(|&(t, p, q)| (t - 5.0, p, q))
                .collect();
            println!(
                "{name:20} seed {seed:2}: from -50 %: 2 % at {:>9}, 0.5 % at {:>9}; 5-15 s worst kv {:.3} % tau_m {:.3} % | mass x2: 5 % after {:>9}, 2 % after {:>9}",
                fmt_t(settle_time(&tr[0], 0.02)),
                fmt_t(settle_time(&tr[0], 0.005)),
                pct(steady.0),
                pct(steady.1),
                fmt_t(settle_time(&post, 0.05)),
                fmt_t(settle_time(&post, 0.02))
            );
        }
    }
}

/// Cost per update: `cargo test --release -- --ignored --nocapture
/// update_cost`.
#[test]
#[ignore]
fn update_cost() {
    let d = EstimatorConfig::default();
    let free = EstimatorConfig {
        parameterisation: Parameterisation::Free,
        ..d
    };
    let ee = EstimatorConfig {
        structure: Structure::EquationError,
        ..d
    };
    let cases = [
        ("KF physical OE", d),
        ("KF free OE", free),
        ("KF physical EE", ee),
    ];
    for (name, cfg) in cases {
        let mut kf = KalmanArx::new(cfg, KalmanArx::DEFAULT_Q);
        let mut plant = Plant::new(nominal());
        let mut prbs = Prbs::new(3.0, 20);
        let mut rng = Rng::new(51);
        let n = 100_000;
        let (mut data, mut acc) = (Vec::with_capacity(n), 0.0);
        for _ in 0..n {
            let u = prbs.next();
            data.push((u, plant.y() + SIGMA * rng.gauss()));
            plant.apply(u);
        }
        let t0 = std::time::Instant::now();
        for &(u, y) in &data {
            let nis = kf.update(u, y).nis;
            if nis.is_finite() {
                acc += nis;
            }
        }
        let dt = t0.elapsed().as_secs_f64() / n as f64;
        println!(
            "{name:16}: {:.2} us per update (checksum {acc:.3})",
            dt * 1e6
        );
    }
}
