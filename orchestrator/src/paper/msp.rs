//! The paper's online-identification figures in its own setting (issue 17 item 6):
//!
//! - Figs. 31-35: the modified Smith predictor (Smith gains P = 16, I = 0.5 min,
//!   tau = 100 ms) on a unit step of the reference, the plant Eq. 12 (corrected),
//!   Gaussian noise injected into the fed-back signal after 2.5 s; the six
//!   Eq.-12-form coefficients of the online estimate traced every tick, beside the
//!   physical parameters they come from. With this project's innovation gate (the
//!   default) and without it (the paper's filter has none).
//! - Fig. 36: the MSP against the Smith predictor with a disturbance pulse on the
//!   fed-back signal (0.05 mm on at 1.5 s, off at 3.5 s: two events, the paper's
//!   near 1.8 s and 3.8 s), the plant off the model; both events measured.
//!
//! Run: `cargo bench -p pixelstage --bench paper_msp` (results in
//! target/bench-paper-msp/results.md and results.json, plots beside them).

use std::fmt::Write as _;
use std::path::Path;

use super::{Experiment, Section, Verdict};

use crate::report::{plot_series, timed, Series, PALETTE};
use pixelstage_motion::model::{AxisModel, MotorModel};
use pixelstage_motion::step::{simulate, ControllerKind, ModelEstimator, StepConfig, StepMetrics};
use pixelstage_supervisor::identify::Identifier;
use pixelstage_supervisor::sysid::EstimatorConfig;

/// An identifier whose estimate is recorded every tick.
struct Traced {
    id: Identifier,
    trace: Vec<AxisModel>,
}

impl ModelEstimator for Traced {
    fn observe(&mut self, u: f64, y: f64) -> Option<AxisModel> {
        let m = self.id.observe(u, y);
        self.trace.push(self.id.model());
        m
    }
}

const NOISE_AT: usize = 2500;
const NOISE_SD_MM: f64 = 0.01;
const DELAY: usize = 100;

fn coefficients(m: &AxisModel) -> [f64; 6] {
    [m.a[0], m.a[1], m.a[2], m.b[0], m.b[1], m.b[2]]
}

const NAMES: [&str; 6] = ["a0", "a1", "a2", "b0", "b1", "b2"];

/// Largest relative change of each coefficient from `reference` over `range` of
/// the trace, %.
fn drift(trace: &[AxisModel], range: std::ops::Range<usize>, reference: &AxisModel) -> [f64; 6] {
    let r = coefficients(reference);
    let mut d = [0.0f64; 6];
    for m in &trace[range.start.min(trace.len())..range.end.min(trace.len())] {
        for (k, v) in coefficients(m).iter().enumerate() {
            d[k] = d[k].max(((v - r[k]) / r[k]).abs() * 100.0);
        }
    }
    d
}

/// Measure them; plots and results in `root`.
pub fn run(root: &Path) -> anyhow::Result<Section> {
    std::fs::create_dir_all(root)?;
    let truth = AxisModel::eq12_corrected();
    let mut md = String::new();
    let mut json = serde_json::Map::new();

    // Figs. 31-35.
    let _ = writeln!(
        md,
        "# Figs. 31-35: online identification with noise injected at 2.5 s\n\n\
         MSP, Smith gains, tau = 100 ms, unit step at 0, plant = model = Eq. 12 (corrected), \
         Gaussian noise of {:.0} um RMS added to the fed-back signal from 2.5 s.\n\n\
         | estimator | largest coefficient change, 0.5-2.5 s | largest coefficient change, 2.5-5 s | kv, tau_m at 5 s (Eq. 12: 0.4597 mm/s/V, 22.36 ms) | samples gated after 2.5 s | models adopted | output RMS deviation from the noise-free run, 2.5-5 s |\n\
         |---|---|---|---|---|---|---|",
        NOISE_SD_MM * 1e3
    );
    let clean = {
        let mut c = StepConfig::paper(ControllerKind::Msp, 16.0, 0.5, DELAY);
        c.ticks = 5000;
        let mut t = Traced {
            id: Identifier::default(),
            trace: Vec::new(),
        };
        simulate(&c, Some(&mut t)).y
    };
    let mut coeff_plots = Vec::new();
    for (label, gate) in [
        ("gated (this project's default)", true),
        ("no gate (the paper's)", false),
    ] {
        let mut cfg = EstimatorConfig::default();
        if !gate {
            cfg.gate = None;
        }
        let mut t = Traced {
            id: Identifier::with_config(cfg, 50, 0.002),
            trace: Vec::new(),
        };
        let mut c = StepConfig::paper(ControllerKind::Msp, 16.0, 0.5, DELAY);
        c.ticks = 5000;
        c.feedback_noise = Some((NOISE_AT, NOISE_SD_MM, 31));
        let gated_before = t.id.gated;
        let r = simulate(&c, Some(&mut t));
        // The estimator sees tick k's sample d ticks late: trace index i is tick i + d.
        let at = |tick: usize| tick.saturating_sub(DELAY);
        let before = drift(&t.trace, at(500)..at(NOISE_AT), &truth);
        let after = drift(&t.trace, at(NOISE_AT)..t.trace.len(), &truth);
        let fmt = |d: &[f64; 6]| {
            let (k, v) = d
                .iter()
                .enumerate()
                .fold((0, 0.0f64), |a, (k, v)| if *v > a.1 { (k, *v) } else { a });
            format!("{v:.3} % ({})", NAMES[k])
        };
        let dev = (r.y[NOISE_AT..]
            .iter()
            .zip(&clean[NOISE_AT..])
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / (r.y.len() - NOISE_AT) as f64)
            .sqrt();
        let last = t.trace.last().copied().unwrap_or(truth);
        let physical = format!(
            "{:.4}, {}",
            last.velocity_gain(),
            last.mechanical_time_constant()
                .map_or("none (not a motor)".to_string(), |v| format!(
                    "{:.2} ms",
                    v * 1e3
                ))
        );
        let _ = writeln!(
            md,
            "| {label} | {} | {} | {physical} | {} | {} | {:.2} um |",
            fmt(&before),
            fmt(&after),
            t.id.gated - gated_before,
            r.adoptions.len(),
            dev * 1e3
        );
        json.insert(
            format!("figs31_35_{}", if gate { "gated" } else { "ungated" }),
            serde_json::json!({
                "coefficient_change_pct_before": before,
                "coefficient_change_pct_after": after,
                "gated": t.id.gated,
                "models_adopted": r.adoptions.len(),
                "output_rms_deviation_um": dev * 1e3,
            }),
        );
        // Fig. 31: the fed-back signal; Figs. 33-35: the coefficients against time.
        if !gate {
            let fb: Vec<(f64, f64)> = r
                .feedback
                .iter()
                .enumerate()
                .step_by(5)
                .map(|(k, v)| (k as f64 * 1e-3, *v))
                .collect();
            plot_series(
                &root.join("fig31-feedback.png"),
                "Fig. 31: the fed-back signal, noise injected after 2.5 s",
                "t (s)",
                "fed-back position (mm)",
                &[Series {
                    label: "fed back (delayed 100 ms, Smith prediction)",
                    points: fb,
                    color: PALETTE[0],
                    markers: false,
                }],
            )?;
        }
        coeff_plots.push((label, t.trace));
    }
    for (file, title, ks) in [
        (
            "fig33-denominator.png",
            "Figs. 33, 35: denominator coefficients, relative to Eq. 12",
            [0usize, 1, 2],
        ),
        (
            "fig34-numerator.png",
            "Fig. 34: numerator coefficients, relative to Eq. 12",
            [3, 4, 5],
        ),
    ] {
        let r = coefficients(&truth);
        let mut series = Vec::new();
        let labels: Vec<String> = coeff_plots
            .iter()
            .flat_map(|(l, _)| ks.iter().map(move |k| format!("{} {}", NAMES[*k], l)))
            .collect();
        for (p, (_, trace)) in coeff_plots.iter().enumerate() {
            for (j, k) in ks.iter().enumerate() {
                series.push((
                    p * 3 + j,
                    trace
                        .iter()
                        .enumerate()
                        .step_by(10)
                        .map(|(i, m)| {
                            (
                                (i + DELAY) as f64 * 1e-3,
                                (coefficients(m)[*k] / r[*k] - 1.0) * 100.0,
                            )
                        })
                        .collect::<Vec<_>>(),
                ));
            }
        }
        let s: Vec<Series> = series
            .into_iter()
            .map(|(i, pts)| Series {
                label: &labels[i],
                points: pts,
                color: PALETTE[i % PALETTE.len()],
                markers: false,
            })
            .collect();
        plot_series(
            &root.join(file),
            title,
            "t (s)",
            "change from Eq. 12 (%)",
            &s,
        )?;
    }

    // Fig. 36.
    let _ = writeln!(
        md,
        "\n# Fig. 36: MSP against SP, a 0.05 mm disturbance pulse on the fed-back signal (on at 1.5 s, off at 3.5 s)\n\n\
         Smith gains, tau = 100 ms, unit step at 0. Per event: the output's 10-90 % reaction, its settling into the 2 % band \
         (of the 0.05 mm move) and its overshoot beyond the new level.\n\n\
         | plant | event | SP reaction | MSP reaction | MSP faster by | SP overshoot | MSP overshoot | SP settling 2 % | MSP settling 2 % |\n\
         |---|---|---|---|---|---|---|---|---|"
    );
    let nominal = AxisModel::eq12_corrected();
    let mass2 = {
        let mut m = MotorModel::eq12_corrected();
        m.tau_mech_s *= 2.0;
        m.sampled(1e-3)
            .ok_or_else(|| anyhow::anyhow!("the doubled-mass motor has no discrete model"))?
    };
    let (on, off, size) = (1500usize, 3500usize, 0.05);
    let mut fig36 = Vec::new();
    let mut rows = Vec::new();
    for (name, plant) in [
        ("gain 1.27 x model", nominal.with_gain(1.27)),
        ("gain 0.8 x model", nominal.with_gain(0.8)),
        ("moving mass x 2", mass2),
    ] {
        let mut ys = Vec::new();
        for c in [ControllerKind::Smith, ControllerKind::Msp] {
            let mut cfg = StepConfig::paper(c, 16.0, 0.5, DELAY);
            cfg.plant = plant;
            cfg.ticks = 5500;
            cfg.disturbance = Some((on, size));
            cfg.disturbance_end = Some(off);
            let mut est = Traced {
                id: Identifier::default(),
                trace: Vec::new(),
            };
            ys.push(simulate(&cfg, Some(&mut est)).y);
        }
        for (event, at, end, dir) in [("on, 1.5 s", on, off, -1.0), ("off, 3.5 s", off, 5500, 1.0)]
        {
            let m: Vec<StepMetrics> = ys
                .iter()
                .map(|y| {
                    let before = y[at - 1];
                    StepMetrics::measure(&y[at..end], 1e-3, before, before + dir * size)
                })
                .collect();
            let faster_ms = (m[0].rise_s - m[1].rise_s) * 1e3;
            let _ = writeln!(
                md,
                "| {name} | {event} | {:.3} s | {:.3} s | {faster_ms:+.0} ms | {:.2} % | {:.2} % | {:.3} s | {:.3} s |",
                m[0].rise_s,
                m[1].rise_s,
                m[0].overshoot_pct,
                m[1].overshoot_pct,
                m[0].settling_2pct_s,
                m[1].settling_2pct_s
            );
            rows.push(serde_json::json!({"plant": name, "event": event, "smith": m[0], "msp": m[1], "msp_faster_ms": faster_ms}));
        }
        if name.starts_with("gain 1.27") {
            fig36 = ys;
        }
    }
    json.insert("fig36".into(), rows.into());
    let labels = ["SP (gain 1.27 x model)", "MSP (gain 1.27 x model)"];
    let s: Vec<Series> = fig36
        .iter()
        .enumerate()
        .map(|(k, y)| Series {
            label: labels[k],
            points: timed(y, 1e-3, 1000, 2),
            color: PALETTE[k],
            markers: false,
        })
        .collect();
    plot_series(
        &root.join("fig36.png"),
        "Fig. 36: disturbance pulse of 0.05 mm on the fed-back signal, 1.5-3.5 s",
        "t (s)",
        "output (mm)",
        &s,
    )?;
    let ungated = &json["figs31_35_ungated"];
    let gated = &json["figs31_35_gated"];
    let after = |v: &serde_json::Value| {
        v["coefficient_change_pct_after"]
            .as_array()
            .map_or(f64::NAN, |a| {
                a.iter().filter_map(|x| x.as_f64()).fold(0.0, f64::max)
            })
    };
    let before = |v: &serde_json::Value| {
        v["coefficient_change_pct_before"]
            .as_array()
            .map_or(f64::NAN, |a| {
                a.iter().filter_map(|x| x.as_f64()).fold(0.0, f64::max)
            })
    };
    let fig36_rows = json["fig36"].as_array().cloned().unwrap_or_default();
    let faster: Vec<String> = fig36_rows
        .iter()
        .map(|r| {
            format!(
                "{} {}: {:+.0} ms",
                r["plant"].as_str().unwrap_or("?"),
                r["event"].as_str().unwrap_or("?"),
                r["msp_faster_ms"].as_f64().unwrap_or(f64::NAN)
            )
        })
        .collect();
    let experiments = vec![
        Experiment {
            name: "Figs. 31-35".into(),
            paper: "coefficients constant and close to Eq. 12 before the noise (2.5 s), changing after it".into(),
            ours: format!(
                "largest coefficient change before the noise {:.2} %; after it {:.0} % without a gate (the paper's filter), {:.0} % with this project's gate",
                before(ungated),
                after(ungated),
                after(gated)
            ),
            difference: "the paper gives no numbers; the same behaviour".into(),
            verdict: Verdict::InKind,
            reason: "the paper's noise size is not printed (10 um RMS here); once the step has settled the samples carry noise and no excitation, and the ungated filter follows the noise as the paper's coefficients do".into(),
            plot: Some(root.join("fig33-denominator.png")),
            described: "Fig. 31: the fed-back signal with noise after 2.5 s; Fig. 32: the model's output; Figs. 33-35: the denominator and numerator coefficients against time".into(),
            command: "pixelstage paper --only \"Figs. 31-35\"  (or cargo bench -p pixelstage --bench paper_msp)".into(),
        },
        Experiment {
            name: "Fig. 36".into(),
            paper: "MSP reacts 68 ms faster than SP to a feedback disturbance, without the SP's overshoot (events near 1.8 s and 3.8 s)".into(),
            ours: format!("MSP faster by: {}", faster.join("; ")),
            difference: {
                // Per plant: the MSP's lead over both events, and whether it was
                // also the one with less overshoot on both.
                let mut per = Vec::new();
                for plant in ["gain 1.27 x model", "gain 0.8 x model", "moving mass x 2"] {
                    let rows: Vec<&serde_json::Value> =
                        fig36_rows.iter().filter(|r| r["plant"] == plant).collect();
                    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or(f64::NAN);
                    let lead: Vec<f64> = rows.iter().map(|r| f(r, "msp_faster_ms")).collect();
                    let both = rows.iter().all(|r| {
                        f(r, "msp_faster_ms") > 0.0
                            && r["msp"]["overshoot_pct"].as_f64() < r["smith"]["overshoot_pct"].as_f64()
                    });
                    let (lo, hi) = lead
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
                    per.push(format!(
                        "{plant}: {lo:+.0} to {hi:+.0} ms{}",
                        if both { ", faster and with less overshoot" } else { "" }
                    ));
                }
                format!("paper +68 ms; ours {}", per.join("; "))
            },
            verdict: Verdict::InKind,
            reason: "the paper does not say how its plant differed from its model; which of 'faster' and 'less overshoot' the MSP wins depends on that".into(),
            plot: Some(root.join("fig36.png")),
            described: "Fig. 36: the output of SP and MSP and the disturbance (a step into the fed-back signal)".into(),
            command: "pixelstage paper --only \"Fig. 36\"  (or cargo bench -p pixelstage --bench paper_msp)".into(),
        },
    ];
    Ok(Section {
        markdown: md,
        json: serde_json::Value::Object(json),
        experiments,
    })
}
