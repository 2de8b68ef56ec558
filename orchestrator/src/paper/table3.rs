//! Table 3 under every definition of rise and settling time (issue 17 item 4):
//! the paper's two step simulations (Fig. 27-28: the Smith predictor at P = 16 and
//! the PI at P = 4.2, I = 0.5 min, tau = 100 ms, a unit step, corrected Eq. 12),
//! measured under each of the 24 combinations of rise definition (10-90 %, 5-95 %,
//! origin to 100 %), settling band (2 %, 5 %), level (the target, the final
//! value) and time origin (the step, the end of the delay), one definition for
//! both controllers at a time, against Table 3's four numbers. Then, for the
//! definition closest to the paper, the plant's gain against the model swept to
//! see how much of the remaining difference a loop gain explains.
//!
//! Run: `cargo bench -p pixelstage --bench table3` (results in
//! target/bench-table3/results.md and results.json, the responses in
//! responses.png).

use std::fmt::Write as _;
use std::path::Path;

use super::{Experiment, Section, Verdict};

use crate::report::{plot_series, timed, Series, PALETTE};
use pixelstage_motion::model::AxisModel;
use pixelstage_motion::step::{simulate, ControllerKind, StepConfig, TimingDef};

/// Table 3: (controller, P, rise s, settling s).
const PAPER: [(&str, ControllerKind, f64, f64, f64); 2] = [
    ("Smith", ControllerKind::Smith, 16.0, 0.225, 0.295),
    ("PI", ControllerKind::Pi, 4.2, 0.741, 1.352),
];
const DELAY_S: f64 = 0.1;

fn responses(gain: f64) -> Vec<Vec<f64>> {
    PAPER
        .iter()
        .map(|(_, c, p, _, _)| {
            let mut cfg = StepConfig::paper(*c, *p, 0.5, 100);
            cfg.ticks = 6000;
            cfg.plant = AxisModel::eq12_corrected().with_gain(gain);
            simulate(&cfg, None).y
        })
        .collect()
}

/// The four differences from Table 3, % (Smith rise, Smith settling, PI rise, PI
/// settling), under `def`.
fn against(def: &TimingDef, ys: &[Vec<f64>]) -> [f64; 4] {
    let mut d = [0.0; 4];
    for (k, (y, (_, _, _, rise, settle))) in ys.iter().zip(PAPER).enumerate() {
        let (r, s) = def.measure(y, 1e-3, DELAY_S);
        d[2 * k] = (r / rise - 1.0) * 100.0;
        d[2 * k + 1] = (s / settle - 1.0) * 100.0;
    }
    d
}

fn worst(d: &[f64; 4]) -> f64 {
    d.iter()
        .map(|v| if v.is_nan() { f64::INFINITY } else { v.abs() })
        .fold(0.0, f64::max)
}

/// Measure it; plots and results in `root`.
pub fn run(root: &Path) -> anyhow::Result<Section> {
    std::fs::create_dir_all(root)?;
    let ys = responses(1.0);
    let mut rows: Vec<(TimingDef, [f64; 4], [f64; 4])> = TimingDef::all()
        .into_iter()
        .map(|def| {
            let d = against(&def, &ys);
            let mut v = [0.0; 4];
            for (k, y) in ys.iter().enumerate() {
                let (r, s) = def.measure(y, 1e-3, DELAY_S);
                v[2 * k] = r;
                v[2 * k + 1] = s;
            }
            (def, v, d)
        })
        .collect();
    rows.sort_by(|a, b| worst(&a.2).total_cmp(&worst(&b.2)));
    let mut md = String::from(
        "# Table 3 under every definition of rise and settling (one definition for both controllers)\n\n\
         Paper: Smith rise 0.225 s, settling 0.295 s; PI rise 0.741 s, settling 1.352 s.\n\n\
         | definition | Smith rise | Smith settling | PI rise | PI settling | differences from Table 3 | worst |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for (def, v, d) in &rows {
        let _ = writeln!(
            md,
            "| {} | {:.3} s | {:.3} s | {:.3} s | {:.3} s | {:+.1} / {:+.1} / {:+.1} / {:+.1} % | {:.1} % |",
            def.name(),
            v[0],
            v[1],
            v[2],
            v[3],
            d[0],
            d[1],
            d[2],
            d[3],
            worst(d)
        );
    }
    let best = rows[0].0;
    // The loop gain: the plant's gain against the (unchanged) model.
    let _ = writeln!(
        md,
        "\n## The plant's gain against the model, under \"{}\"\n\n\
         | plant gain | Smith rise | Smith settling | PI rise | PI settling | worst |\n|---|---|---|---|---|---|",
        best.name()
    );
    let mut sweep = Vec::new();
    let mut best_gain = (f64::INFINITY, 1.0, [0.0; 4]);
    // The gain that brings the three numbers other than the PI's settling closest.
    let mut best_three = (f64::INFINITY, 1.0, [0.0; 4]);
    for k in 0..=15 {
        let g = 0.95 + 0.01 * k as f64;
        let d = against(&best, &responses(g));
        let w = worst(&d);
        if w < best_gain.0 {
            best_gain = (w, g, d);
        }
        let w3 = d[0].abs().max(d[1].abs()).max(d[2].abs());
        if w3 < best_three.0 {
            best_three = (w3, g, d);
        }
        let _ = writeln!(
            md,
            "| {g:.2} | {:+.1} % | {:+.1} % | {:+.1} % | {:+.1} % | {w:.1} % |",
            d[0], d[1], d[2], d[3]
        );
        sweep.push(serde_json::json!({"gain": g, "differences_pct": d}));
    }
    let _ = writeln!(
        md,
        "\nClosest: \"{}\", worst difference {:.1} %; with the plant's gain at {:.2} of the model, {:.1} % ({:+.1} / {:+.1} / {:+.1} / {:+.1} %).",
        best.name(),
        worst(&rows[0].2),
        best_gain.1,
        best_gain.0,
        best_gain.2[0],
        best_gain.2[1],
        best_gain.2[2],
        best_gain.2[3]
    );
    // Each controller alone: the definitions that put its two numbers closest.
    let _ = writeln!(
        md,
        "\n## Each controller's closest definition, alone\n\n| controller | definition | rise | settling |\n|---|---|---|---|"
    );
    let mut own_best = Vec::new();
    for (k, (name, ..)) in PAPER.iter().enumerate() {
        let own = |d: &[f64; 4]| d[2 * k].abs().max(d[2 * k + 1].abs());
        let (def, _, d) = rows
            .iter()
            .min_by(|a, b| own(&a.2).total_cmp(&own(&b.2)))
            .ok_or_else(|| anyhow::anyhow!("no definitions"))?;
        let _ = writeln!(
            md,
            "| {name} | {} | {:+.1} % | {:+.1} % |",
            def.name(),
            d[2 * k],
            d[2 * k + 1]
        );
        own_best.push((def.name(), d[2 * k], d[2 * k + 1]));
    }
    let series: Vec<Series> = ys
        .iter()
        .zip(PAPER)
        .enumerate()
        .map(|(k, (y, (name, ..)))| Series {
            label: name,
            points: timed(y, 1e-3, 0, 5),
            color: PALETTE[k],
            markers: false,
        })
        .collect();
    plot_series(
        &root.join("responses.png"),
        "Unit steps, tau = 100 ms (Table 2 gains)",
        "t (s)",
        "output (mm)",
        &series,
    )?;
    let j = serde_json::json!({
        "definitions": rows.iter().map(|(def, v, d)| serde_json::json!({
            "definition": def, "name": def.name(), "values_s": v, "differences_pct": d, "worst_pct": worst(d)
        })).collect::<Vec<_>>(),
        "gain_sweep": sweep,
    });
    let (def, v, d) = &rows[0];
    let w = worst(d);
    let experiment = Experiment {
        name: "Table 3 (Figs. 27-28)".into(),
        paper: "Smith rise 0.225 s, settling 0.295 s; PI rise 0.741 s, settling 1.352 s".into(),
        ours: format!(
            "Smith rise {:.3} s, settling {:.3} s; PI rise {:.3} s, settling {:.3} s ({})",
            v[0], v[1], v[2], v[3], def.name()
        ),
        difference: format!("{:+.1} / {:+.1} / {:+.1} / {:+.1} %, worst {w:.1} %", d[0], d[1], d[2], d[3]),
        verdict: if w <= 10.0 { Verdict::Reproduced } else { Verdict::InKind },
        reason: format!(
            "{} the {} definitions of rise and settling puts all four within 10 % (closest: {w:.1} %); a plant {:.2} times the model brings the rises and the Smith settling within {:.1} % (the PI settling then {:+.1} %); each controller alone is closest under a definition of its own: Smith \"{}\" ({:+.1} / {:+.1} %), PI \"{}\" ({:+.1} / {:+.1} %)",
            if w <= 10.0 { "one of" } else { "no one of" },
            rows.len(),
            best_three.1,
            best_three.0,
            best_three.2[3],
            own_best[0].0,
            own_best[0].1,
            own_best[0].2,
            own_best[1].0,
            own_best[1].1,
            own_best[1].2
        ),
        plot: Some(root.join("responses.png")),
        described: "Figs. 27-28: the unit-step responses of the Smith predictor (P = 16) and the PI (P = 4.2), I = 0.5 min, 100 ms delay".into(),
        command: "pixelstage paper --only \"Table 3\"  (or cargo bench -p pixelstage --bench table3)".into(),
    };
    Ok(Section {
        markdown: md,
        json: j,
        experiments: vec![experiment],
    })
}
