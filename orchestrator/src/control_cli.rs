//! `pixelstage step`: the paper's step-response simulations (Fig. 27-29), controller
//! and plant alone in this process.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pixelstage_motion::model::AxisModel;
use pixelstage_motion::step::{simulate, ControllerKind, ModelEstimator, StepConfig, StepMetrics};
use plotters::style::RGBColor;

use crate::report::{plot_series, Series};
use pixelstage_supervisor::identify::Identifier;

/// Arguments of `pixelstage step`.
#[derive(Debug, clap::Args)]
pub struct StepArgs {
    /// pi | smith | msp
    #[arg(long, default_value = "smith")]
    pub controller: String,
    /// Proportional gain, V per mm (Table 2: Smith 16 / 14, PI 4.2 / 2).
    #[arg(long, default_value_t = 16.0, allow_negative_numbers = true)]
    pub p: f64,
    /// Integral time, min, LabVIEW form (Table 2's I); 0: no integral action.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub i: f64,
    /// Delay in the feedback path, ms (a whole number of 1 ms ticks).
    #[arg(long, default_value_t = 100.0, allow_negative_numbers = true)]
    pub delay_ms: f64,
    /// corrected (Eq. 12 with its integrator) | printed (as printed, unstable).
    #[arg(long, default_value = "corrected")]
    pub plant: String,
    /// Simulated time, s.
    #[arg(long, default_value_t = 5.0)]
    pub duration: f64,
    /// The plant's gain relative to the controller's model, a ratio (1: a perfect
    /// model).
    #[arg(long, default_value_t = 1.0)]
    pub plant_gain: f64,
    /// A step added to the fed-back measurement, mm (with --disturbance-at);
    /// default: none.
    #[arg(long, allow_negative_numbers = true)]
    pub disturbance_mm: Option<f64>,
    /// When the disturbance starts, s.
    #[arg(long, default_value_t = 2.5)]
    pub disturbance_at: f64,
    /// Drive limit, V; default none (the paper's linear simulations).
    #[arg(long)]
    pub drive_limit_v: Option<f64>,
    /// Output folder for response.csv and response.png; default:
    /// out/step-<controller>.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

const TICK_S: f64 = 1e-3;

/// Build the experiment from the arguments, rejecting what cannot be simulated.
pub fn config(a: &StepArgs) -> Result<StepConfig> {
    let controller = ControllerKind::parse(&a.controller).with_context(|| {
        format!(
            "--controller {:?}: unknown controller (pi, smith, msp)",
            a.controller
        )
    })?;
    if controller == ControllerKind::Dual {
        bail!("--controller dual: the step simulation has no encoders, which the dual loop needs (pi, smith, msp)");
    }
    if !(a.p.is_finite() && a.p > 0.0) {
        bail!(
            "--p {}: the proportional gain must be a finite number > 0",
            a.p
        );
    }
    if !(a.i.is_finite() && a.i >= 0.0) {
        bail!(
            "--i {}: the integral time must be a finite number >= 0 (0: no integral action)",
            a.i
        );
    }
    let ticks = a.delay_ms / (TICK_S * 1e3);
    if !(a.delay_ms.is_finite() && a.delay_ms >= 0.0) || (ticks - ticks.round()).abs() > 1e-9 {
        bail!(
            "--delay-ms {}: the delay must be a whole number of {} ms ticks, >= 0",
            a.delay_ms,
            TICK_S * 1e3
        );
    }
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 600.0) {
        bail!("--duration {}: must be > 0 and at most 600 s", a.duration);
    }
    if ticks.round() >= a.duration / TICK_S {
        bail!(
            "--delay-ms {}: longer than the run (--duration {} s)",
            a.delay_ms,
            a.duration
        );
    }
    if !(a.plant_gain.is_finite() && a.plant_gain > 0.0) {
        bail!("--plant-gain {}: must be a finite number > 0", a.plant_gain);
    }
    let plant = match a.plant.as_str() {
        "corrected" => AxisModel::eq12_corrected(),
        "printed" => AxisModel::eq12_printed(),
        other => bail!("--plant {other:?}: unknown plant (corrected, printed)"),
    };
    let mut c = StepConfig::paper(controller, a.p, a.i, ticks.round() as usize);
    c.model = plant;
    c.plant = plant.with_gain(a.plant_gain);
    c.ticks = (a.duration / TICK_S).round() as usize;
    if a.i == 0.0 {
        c.i_min = f64::INFINITY;
    }
    if let Some(v) = a.drive_limit_v {
        if !(v.is_finite() && v > 0.0) {
            bail!("--drive-limit-v {v}: must be a finite number > 0");
        }
        c.drive_limit_v = v;
    }
    if let Some(d) = a.disturbance_mm {
        if !d.is_finite() {
            bail!("--disturbance-mm {d}: must be finite");
        }
        let at = a.disturbance_at / TICK_S;
        if !(at.is_finite() && at >= 0.0 && (at as usize) < c.ticks) {
            bail!(
                "--disturbance-at {}: must lie inside the run",
                a.disturbance_at
            );
        }
        c.disturbance = Some((at.round() as usize, d));
    }
    Ok(c)
}

/// The modified Smith predictor's estimator: the supervisor's online identifier.
pub struct Msp(pub Identifier);

impl ModelEstimator for Msp {
    fn observe(&mut self, u: f64, y: f64) -> Option<AxisModel> {
        self.0.observe(u, y)
    }
}

/// Run `pixelstage step`; prints the JSON summary. Returns false for an unstable loop.
pub fn step(a: &StepArgs) -> Result<bool> {
    let c = config(a)?;
    let mut msp = Msp(Identifier::default());
    let r = simulate(&c, Some(&mut msp));
    let m = StepMetrics::measure(&r.y, c.tick_s, 0.0, c.step_mm);
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/step-{}", c.controller.name())));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    write_csv(&out.join("response.csv"), &r.y, &r.u, &r.feedback, c.tick_s)?;
    let t = |v: &[f64]| -> Vec<(f64, f64)> {
        v.iter()
            .enumerate()
            .map(|(k, &y)| (k as f64 * c.tick_s, y.clamp(-1e3, 1e3)))
            .collect()
    };
    let title = format!(
        "{} P={} I={} min, delay {} ms ({} plant)",
        c.controller.name(),
        a.p,
        a.i,
        a.delay_ms,
        a.plant
    );
    plot_series(
        &out.join("response.png"),
        &title,
        "t (s)",
        "position (mm)",
        &[
            Series {
                label: "plant output (undelayed)",
                points: t(&r.y),
                color: RGBColor(31, 119, 180),
                markers: false,
            },
            Series {
                label: "what the controller saw",
                points: t(&r.feedback),
                color: RGBColor(255, 127, 14),
                markers: false,
            },
            Series {
                label: "reference",
                points: vec![(0.0, c.step_mm), (c.ticks as f64 * c.tick_s, c.step_mm)],
                color: RGBColor(120, 120, 120),
                markers: false,
            },
        ],
    )?;
    let mut json = serde_json::json!({
        "controller": c.controller.name(),
        "p": a.p,
        "i_min": a.i,
        "delay_ms": a.delay_ms,
        "plant": a.plant,
        "plant_gain": a.plant_gain,
        "stable": m.stable,
        "csv": out.join("response.csv"),
        "png": out.join("response.png"),
    });
    if m.stable {
        let o = json.as_object_mut().expect("object");
        o.insert("rise_s".into(), m.rise_s.into());
        o.insert("settling_2pct_s".into(), m.settling_2pct_s.into());
        o.insert("settling_5pct_s".into(), m.settling_5pct_s.into());
        o.insert("overshoot_pct".into(), m.overshoot_pct.into());
        o.insert(
            "steady_state_error_pct".into(),
            m.steady_state_error_pct.into(),
        );
        o.insert("crossings".into(), m.crossings.into());
        if let Some((at, size)) = c.disturbance {
            let before = r.y[at.saturating_sub(1)];
            let dm = StepMetrics::measure(&r.y[at..], c.tick_s, before, before - size);
            o.insert(
                "disturbance".into(),
                serde_json::json!({
                    "at_s": at as f64 * c.tick_s, "size_mm": size,
                    "reaction_rise_s": dm.rise_s, "overshoot_pct": dm.overshoot_pct,
                    "settling_5pct_s": dm.settling_5pct_s,
                }),
            );
        }
        if !r.adoptions.is_empty() {
            o.insert("models_adopted".into(), r.adoptions.len().into());
            o.insert(
                "final_model_velocity_gain_mm_s_per_v".into(),
                r.adoptions.last().map(|x| x.1).unwrap_or(f64::NAN).into(),
            );
        }
        if r.refused > 0 {
            o.insert("models_refused".into(), r.refused.into());
        }
    } else {
        json.as_object_mut().expect("object").insert(
            "unstable".into(),
            "the loop does not settle: the output grows or keeps oscillating (no figures)".into(),
        );
    }
    println!("{json}");
    Ok(m.stable)
}

fn write_csv(path: &Path, y: &[f64], u: &[f64], fb: &[f64], tick_s: f64) -> Result<()> {
    use std::io::Write;
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "t_s,y_mm,u_v,feedback_mm")?;
    for k in 0..y.len() {
        writeln!(w, "{:.3},{},{},{}", k as f64 * tick_s, y[k], u[k], fb[k])?;
    }
    w.flush()?;
    Ok(())
}
