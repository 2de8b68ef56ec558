//! Online identification figures: a stage axis under a stabilising P loop with a
//! PRBS dither, measured with 0.1 um noise every 1 ms; at t = 5 s the moving mass
//! doubles (the mechanical time constant doubles, the velocity gain stays). The
//! Kalman filter and RLS (forgetting 0.999) estimate the plant; reported: the error
//! of the velocity gain and of the mechanical time constant over time, the one-step
//! model-output error, and the time to re-converge within 5 % and 2 %.
//!
//! Run: `cargo bench -p pixelstage --bench sysid` (results and plots in
//! target/bench-sysid/).

use std::path::PathBuf;

use pixelstage::report::{plot_series, Series};
use pixelstage_supervisor::sysid::{AxisModel, EstimatorConfig, KalmanArx, OnlineArx, RlsArx};
use plotters::style::RGBColor;

/// A deterministic Gaussian source (xorshift + Box-Muller).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

struct Trace {
    t: Vec<f64>,
    kv_err: Vec<f64>,
    tm_err: Vec<f64>,
    out_err: Vec<f64>,
}

fn run(est: &mut dyn OnlineArx) -> Trace {
    let nominal = AxisModel::eq12_corrected();
    let kv = nominal.velocity_gain();
    let tm = nominal.mechanical_time_constant().expect("tau_m");
    let te = nominal.electrical_time_constant().expect("tau_e");
    let heavy = AxisModel::from_continuous(kv, 2.0 * tm, te, 1e-3).expect("model");
    let mut noise = Noise(0x5EED_1234);
    let (mut y, mut u) = ([0.0f64; 3], [0.0f64; 3]);
    let mut tr = Trace {
        t: Vec::new(),
        kv_err: Vec::new(),
        tm_err: Vec::new(),
        out_err: Vec::new(),
    };
    let mut window = (0.0, 0usize);
    for k in 0..15_000 {
        let plant = if k < 5000 { nominal } else { heavy };
        let y_next = plant.predict(y, u);
        y = [y_next, y[0], y[1]];
        let meas = y[0] + 1e-4 * noise.gauss();
        // P control towards a slow square wave, with a PRBS dither of 1 V.
        let r = if (k / 1000) % 2 == 0 { 0.2 } else { -0.2 };
        let dither = if noise.uniform() < 0.5 { 1.0 } else { -1.0 };
        let drive = (20.0 * (r - meas) + dither).clamp(-12.0, 12.0);
        u = [drive, u[0], u[1]];
        let up = est.update(drive, meas);
        if up.innovation.is_finite() {
            window.0 += up.innovation * up.innovation;
            window.1 += 1;
        }
        if k % 10 == 9 {
            let m = est.model();
            let truth = plant;
            let rel = |a: f64, b: f64| (a - b).abs() / b * 100.0;
            tr.t.push((k + 1) as f64 * 1e-3);
            tr.kv_err
                .push(rel(m.velocity_gain(), truth.velocity_gain()));
            tr.tm_err.push(rel(
                m.mechanical_time_constant().unwrap_or(f64::NAN),
                truth.mechanical_time_constant().expect("tau_m"),
            ));
            tr.out_err
                .push((window.0 / window.1.max(1) as f64).sqrt() * 1e3);
            window = (0.0, 0);
        }
    }
    tr
}

/// Time after 5 s from which both errors stay under `pct`.
fn reconverge(tr: &Trace, pct: f64) -> Option<f64> {
    let last_bad =
        tr.t.iter()
            .zip(tr.kv_err.iter().zip(&tr.tm_err))
            .filter(|(t, (a, b))| **t >= 5.0 && !(**a < pct && **b < pct))
            .map(|(t, _)| *t)
            .fold(None, |_, t| Some(t));
    match last_bad {
        Some(t) if t >= *tr.t.last()? => None,
        Some(t) => Some(t + 0.01 - 5.0),
        None => Some(0.0),
    }
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-sysid");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let mut kf = KalmanArx::new(EstimatorConfig::default(), KalmanArx::DEFAULT_Q);
    let mut rls = RlsArx::new(EstimatorConfig::default(), 0.999);
    let traces = [
        ("Kalman filter", run(&mut kf)),
        ("RLS, forgetting 0.999", run(&mut rls)),
    ];
    let mut results = serde_json::Map::new();
    println!("online identification, mass doubling at 5 s (tau_m 22.4 -> 44.7 ms), 0.1 um noise:");
    for (name, tr) in &traces {
        let at = |t: f64| tr.t.iter().position(|&x| x >= t).unwrap_or(0);
        let (i4, i6, i15) = (at(4.99), at(6.0), tr.t.len() - 1);
        println!(
            "  {name:<22} before: kv {:.3} %, tau_m {:.3} %; re-converged to 5 % after {} s, to 2 % after {} s; at 6 s kv {:.3} % tau_m {:.3} %; at 15 s kv {:.3} % tau_m {:.3} %; one-step output error {:.3} um (last 10 ms)",
            tr.kv_err[i4], tr.tm_err[i4],
            reconverge(tr, 5.0).map_or("never".to_string(), |t| format!("{t:.2}")),
            reconverge(tr, 2.0).map_or("never".to_string(), |t| format!("{t:.2}")),
            tr.kv_err[i6], tr.tm_err[i6], tr.kv_err[i15], tr.tm_err[i15], tr.out_err[i15]
        );
        results.insert(
            (*name).into(),
            serde_json::json!({
                "reconverge_5pct_s": reconverge(tr, 5.0), "reconverge_2pct_s": reconverge(tr, 2.0),
                "before_change": {"kv_pct": tr.kv_err[i4], "tau_m_pct": tr.tm_err[i4]},
                "at_15s": {"kv_pct": tr.kv_err[i15], "tau_m_pct": tr.tm_err[i15]},
                "output_error_um_end": tr.out_err[i15],
            }),
        );
    }
    let colors = [RGBColor(31, 119, 180), RGBColor(214, 39, 40)];
    let mut series = Vec::new();
    let labels: Vec<String> = traces
        .iter()
        .flat_map(|(n, _)| [format!("{n}: tau_m"), format!("{n}: kv")])
        .collect();
    for (k, (_, tr)) in traces.iter().enumerate() {
        for (j, v) in [&tr.tm_err, &tr.kv_err].into_iter().enumerate() {
            series.push(Series {
                label: &labels[2 * k + j],
                points: tr
                    .t
                    .iter()
                    .zip(v)
                    .filter(|(t, _)| **t >= 4.5 && **t <= 7.0)
                    .map(|(t, e)| (*t, e.min(60.0)))
                    .collect(),
                color: colors[k],
                markers: j == 1,
            });
        }
    }
    plot_series(
        &dir.join("reconvergence.png"),
        "Identification error after the moving mass doubles at 5 s",
        "t (s)",
        "|estimate - truth| (%)",
        &series,
    )
    .expect("plot");
    let out: Vec<Series> = traces
        .iter()
        .enumerate()
        .map(|(k, (n, tr))| Series {
            label: n,
            points: tr
                .t
                .iter()
                .copied()
                .zip(tr.out_err.iter().map(|e| e.min(5.0)))
                .collect(),
            color: colors[k],
            markers: false,
        })
        .collect();
    plot_series(
        &dir.join("output_error.png"),
        "One-step model-output error (RMS over 10 ms)",
        "t (s)",
        "um",
        &out,
    )
    .expect("plot");
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("write results");
}
