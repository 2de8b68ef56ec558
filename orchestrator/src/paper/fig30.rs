//! Fig. 30: the prototype's Smith predictor on a square-wave reference, the delay
//! imposed on its encoder feedback, 4.5 % overshoot. The same loop here: the
//! servo loop on the plant alone ([`pixelstage_motion::step`]), the measurement
//! the plant's output every tick delayed by tau = 100 ms (an encoder read late),
//! Table 2's Smith gains; a square wave of +-0.5 mm and 4 s period (its edges are
//! 1 mm steps, each settled before the next), measured per edge. On the nominal
//! plant, with the 12 V drive limit, and with the plant's gain swept to find the
//! one that gives the hardware's overshoot.

use std::fmt::Write as _;
use std::path::Path;

use pixelstage_motion::model::AxisModel;
use pixelstage_motion::step::{simulate, ControllerKind, StepConfig, StepMetrics};

use super::{Experiment, Section, Verdict};
use crate::report::{plot_series, timed, Series, PALETTE};

/// The hardware's overshoot, %.
const PAPER_OVERSHOOT_PCT: f64 = 4.5;
/// A square-wave edge: 1 mm (from -0.5 to +0.5 mm), settled within a half period.
const EDGE_MM: f64 = 1.0;
const HALF_PERIOD_TICKS: usize = 2000;

/// One edge of the square wave (the loop is linear below the drive limit and
/// settled at each edge, so each edge is this step); its output and overshoot.
fn edge(controller: ControllerKind, p: f64, gain: f64, limit_v: f64) -> (Vec<f64>, StepMetrics) {
    let mut c = StepConfig::paper(controller, p, 0.5, 100);
    c.ticks = HALF_PERIOD_TICKS;
    c.step_mm = EDGE_MM;
    c.drive_limit_v = limit_v;
    c.plant = AxisModel::eq12_corrected().with_gain(gain);
    let r = simulate(&c, None);
    let m = StepMetrics::measure(&r.y, 1e-3, 0.0, EDGE_MM);
    (r.y, m)
}

/// Measure it; the plot in `root`.
pub fn run(root: &Path) -> anyhow::Result<Section> {
    std::fs::create_dir_all(root)?;
    let mut md = String::from(
        "# Fig. 30: the Smith predictor on a square wave, the delay on the encoder feedback\n\n\
         Table 2's Smith gains (P = 16, I = 0.5 min), tau = 100 ms imposed on a measurement of the plant every tick, \
         square wave +-0.5 mm, 4 s period (each edge a 1 mm step from rest; the plotted wave is alternating copies of one edge). Hardware: 4.5 % overshoot.\n\n\
         | plant | drive | Smith overshoot | PI (P = 4.2) overshoot | Smith settling 2 % | PI settling 2 % |\n|---|---|---|---|---|---|\n",
    );
    let mut rows = Vec::new();
    for (label, gain, limit) in [
        ("Eq. 12 corrected", 1.0, f64::INFINITY),
        ("Eq. 12 corrected", 1.0, 12.0),
    ] {
        let (_, s) = edge(ControllerKind::Smith, 16.0, gain, limit);
        let (_, p) = edge(ControllerKind::Pi, 4.2, gain, limit);
        let drive = if limit.is_finite() {
            format!("{limit} V limit")
        } else {
            "unlimited".to_string()
        };
        let _ = writeln!(
            md,
            "| {label} | {drive} | {:.2} % | {:.2} % | {:.3} s | {:.3} s |",
            s.overshoot_pct, p.overshoot_pct, s.settling_2pct_s, p.settling_2pct_s
        );
        rows.push(serde_json::json!({"plant": label, "drive_limit_v": limit, "smith": s, "pi": p}));
    }
    // The plant gain that gives the hardware's overshoot (12 V limit).
    let mut sweep = Vec::new();
    let mut best = (f64::INFINITY, 1.0, 0.0);
    for k in 0..=60 {
        let g = 1.0 + 0.01 * k as f64;
        let (_, s) = edge(ControllerKind::Smith, 16.0, g, 12.0);
        sweep.push(serde_json::json!({"gain": g, "overshoot_pct": s.overshoot_pct}));
        let d = (s.overshoot_pct - PAPER_OVERSHOOT_PCT).abs();
        if d < best.0 {
            best = (d, g, s.overshoot_pct);
        }
    }
    let (_, s_fit) = edge(ControllerKind::Smith, 16.0, best.1, 12.0);
    let (_, p_fit) = edge(ControllerKind::Pi, 4.2, best.1, 12.0);
    let _ = writeln!(
        md,
        "| {:.2} x Eq. 12 (fitted to the overshoot) | 12 V limit | {:.2} % | {:.2} % | {:.3} s | {:.3} s |",
        best.1, s_fit.overshoot_pct, p_fit.overshoot_pct, s_fit.settling_2pct_s, p_fit.settling_2pct_s
    );
    let nominal = rows[1]["smith"]["overshoot_pct"]
        .as_f64()
        .unwrap_or(f64::NAN);
    // The square wave itself, for the plot: edges alternate sign.
    let wave = |controller, p, g| -> Vec<f64> {
        let (y, _) = edge(controller, p, g, 12.0);
        let mut out = Vec::new();
        for e in 0..4 {
            let sign = if e % 2 == 0 { 1.0 } else { -1.0 };
            out.extend(y.iter().map(|v| sign * (v - 0.5)));
        }
        out
    };
    let curves = [
        (
            "Smith, plant fitted",
            wave(ControllerKind::Smith, 16.0, best.1),
        ),
        ("PI, plant fitted", wave(ControllerKind::Pi, 4.2, best.1)),
        ("Smith, Eq. 12", wave(ControllerKind::Smith, 16.0, 1.0)),
    ];
    let series: Vec<Series> = curves
        .iter()
        .enumerate()
        .map(|(k, (label, y))| Series {
            label,
            points: timed(y, 1e-3, 0, 4),
            color: PALETTE[k],
            markers: false,
        })
        .collect();
    plot_series(
        &root.join("fig30.png"),
        "Fig. 30: square wave +-0.5 mm, tau = 100 ms on the encoder feedback",
        "t (s)",
        "position (mm)",
        &series,
    )?;
    let experiment = Experiment {
        name: "Fig. 30 (hardware square wave, delay on the encoder feedback)".into(),
        paper: format!("the Smith predictor overshoots {PAPER_OVERSHOOT_PCT} % on the prototype; better tracking than the PI"),
        ours: format!(
            "{nominal:.2} % on the corrected Eq. 12 (12 V drive); {:.2} % with the plant {:.2} times the model; the PI overshoots {:.2} % and settles in {:.3} s against the Smith's {:.3} s",
            best.2, best.1, p_fit.overshoot_pct, p_fit.settling_2pct_s, s_fit.settling_2pct_s
        ),
        difference: format!(
            "{:+.2} points on the model; matched only by fitting the plant's gain ({:.2})",
            nominal - PAPER_OVERSHOOT_PCT,
            best.1
        ),
        verdict: Verdict::NotReproducible,
        reason: "a hardware experiment: the prototype's plant is not Eq. 12 (the model predicts a tenth of its overshoot), so the figure is only matched by fitting a plant gain to it, not predicted; the Smith predictor's better tracking than the PI is reproduced".into(),
        plot: Some(root.join("fig30.png")),
        described: "Fig. 30: the prototype's response to a square-wave reference, Smith predictor (broken line) and PI (dotted)".into(),
        command: "pixelstage paper --only \"Fig. 30\"".into(),
    };
    Ok(Section {
        markdown: md,
        json: serde_json::json!({"rows": rows, "gain_sweep": sweep, "fitted_gain": best.1}),
        experiments: vec![experiment],
    })
}
