//! `pixelstage identify RUN_DIR`: offline identification of each axis's plant
//! from a recorded run (the paper's Fig. 13 and Eq. 12), by least squares on the
//! drive command and the position of every tick in trace.csv.
//!
//! Two models of Eq. 12's form, `(b0 z^2 + b1 z + b2) / (z^3 + a0 z^2 + a1 z + a2)`:
//! - with an imposed integrator, `A(z) = (z - 1)(z^2 + c0 z + c1)`: the velocity
//!   `v[k] = y[k] - y[k-1]` regressed on `v[k-1], v[k-2], u[k-1], u[k-2], u[k-3]`
//!   (five parameters; the motor's position is the integral of its velocity);
//! - free, all six coefficients from `y[k-1..3], u[k-1..3]`: what a generic
//!   identification tool does, and how a fit can put the integrator's pole a
//!   little outside the unit circle, as the printed Eq. 12 has it (1.01367).
//!
//! The columns are scaled to unit norm and the system solved by SVD (nalgebra),
//! so the conditioning is known: a drive without enough excitation is refused with
//! its condition number, not fitted. The input delay (0 to 2 ticks beyond the
//! model's one) is the one with the smallest residual. Each fit is also run
//! free from the recorded drive alone (simulated output against the recorded
//! position, as the paper's Fig. 13 plots them) and, for a simulated run whose
//! plant is linear, compared coefficient by coefficient with that plant.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use nalgebra::{DMatrix, DVector};
use pixelstage_interfaces::launch::{ExcitationKind, Launch, PlantKind};
use pixelstage_motion::model::{AxisModel, MotorModel};
use serde::Serialize;

use crate::record::Row;
use crate::report::{self, Series, PALETTE};

/// Ticks read at most (about 20 minutes at 1 kHz): the fit needs every tick, so the
/// trace is not thinned; a longer one is fitted on its first this many.
pub const MAX_TICKS: usize = 1_200_000;
/// A position beyond this, mm (a metre), is a run that diverged.
const MAX_TRAVEL_MM: f64 = 1e3;
/// Fewest ticks fitted.
const MIN_TICKS: usize = 200;
/// Largest condition number of the scaled regressors accepted.
const MAX_CONDITION: f64 = 1e11;
/// The extra input delays tried, ticks.
const DELAYS: [usize; 3] = [0, 1, 2];

/// `pixelstage identify`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct IdentifyArgs {
    /// The run's folder (with trace.csv and launch.toml).
    pub run_dir: PathBuf,
    /// The axis: x, y or both.
    #[arg(long, default_value = "both", value_parser = ["x", "y", "both"])]
    pub axis: String,
    /// Where identify.json and identify.png go; default: the run's folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fit on the position rounded to this step, nm (0.001 to 1e6; an encoder's
    /// resolution, e.g. 17.857 for the simulated 56000 counts/mm): what a
    /// coarser position sensor costs each model; default: the trace's 1 pm.
    #[arg(long, value_name = "NM", value_parser = parse_quantum)]
    pub quantize_nm: Option<f64>,
}

fn parse_quantum(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(1e-3..=1e6).contains(&v) {
        return Err(format!("{v} nm: must be within 0.001 to 1e6 nm"));
    }
    Ok(v)
}

/// One fitted model.
#[derive(Debug, Clone, Serialize)]
pub struct Fit {
    /// `A(z)` forced to have a pole at z = 1.
    pub integrator: bool,
    /// Numerator, mm/V.
    pub b: [f64; 3],
    /// Denominator below z^3.
    pub a: [f64; 3],
    /// Extra input delay found, ticks (0: the drive of tick k-1 acts at k).
    pub delay_ticks: usize,
    /// Poles (re, im).
    pub poles: Vec<[f64; 2]>,
    /// Continuous parameters `kv / (s (tau_m s + 1)(tau_e s + 1))`, where the fit
    /// is such a motor.
    pub kv_mm_s_per_v: Option<f64>,
    pub tau_mech_ms: Option<f64>,
    pub tau_elec_ms: Option<f64>,
    /// RMS of the one-step residual, nm (of the position: with an integrator, of
    /// the velocity times one tick).
    pub residual_rms_nm: f64,
    /// The model run from the recorded drive alone against the recorded
    /// position: 100 (1 - |y - y_sim| / |y - mean y|), %.
    pub simulated_fit_pct: f64,
    /// Condition number of the scaled regressors.
    pub condition: f64,
    /// Largest relative difference of a coefficient from the simulated plant's, %.
    pub max_coefficient_error_pct: Option<f64>,
    #[serde(skip)]
    pub model: AxisModel,
}

/// One axis's identification.
#[derive(Debug, Clone, Serialize)]
pub struct AxisResult {
    pub axis: &'static str,
    pub ticks: usize,
    pub with_integrator: Fit,
    pub free: Fit,
    /// The simulated plant's coefficients, when the run's plant is linear.
    pub plant: Option<PlantCoefficients>,
}

/// A linear simulated plant's coefficients.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PlantCoefficients {
    pub b: [f64; 3],
    pub a: [f64; 3],
}

/// Fit one model to the drive `u` (V) and the position `y` (mm) of consecutive
/// ticks of `tick_s`.
pub fn fit(u: &[f64], y: &[f64], tick_s: f64, integrator: bool) -> Result<Fit> {
    let n = u.len().min(y.len());
    if n < MIN_TICKS {
        bail!("{n} ticks: at least {MIN_TICKS} are needed");
    }
    let mut best: Option<(f64, Fit)> = None;
    for d in DELAYS {
        let f = fit_delay(&u[..n], &y[..n], tick_s, integrator, d)?;
        if best.as_ref().is_none_or(|(r, _)| f.residual_rms_nm < *r) {
            best = Some((f.residual_rms_nm, f));
        }
    }
    Ok(best.expect("three delays tried").1)
}

fn fit_delay(u: &[f64], y: &[f64], tick_s: f64, integrator: bool, d: usize) -> Result<Fit> {
    let n = u.len();
    let first = 4 + d;
    let rows = n - first;
    let p = if integrator { 5 } else { 6 };
    let v = |k: usize| y[k] - y[k - 1];
    let regressor = |k: usize, c: usize| -> f64 {
        if integrator {
            match c {
                0 => -v(k - 1),
                1 => -v(k - 2),
                _ => u[k - 1 - d - (c - 2)],
            }
        } else {
            match c {
                0..=2 => -y[k - 1 - c],
                _ => u[k - 1 - d - (c - 3)],
            }
        }
    };
    let target = |k: usize| if integrator { v(k) } else { y[k] };
    let mut phi = DMatrix::from_fn(rows, p, |r, c| regressor(r + first, c));
    let rhs = DVector::from_fn(rows, |r, _| target(r + first));
    if !phi.iter().chain(rhs.iter()).all(|x| x.is_finite()) {
        bail!("a drive or position that is not a number");
    }
    let scale: Vec<f64> = (0..p).map(|c| phi.column(c).norm()).collect();
    if scale.contains(&0.0) {
        bail!("the drive or the position never changes: nothing to identify");
    }
    for (c, s) in scale.iter().enumerate() {
        phi.column_mut(c).scale_mut(1.0 / s);
    }
    let svd = phi.clone().svd(true, true);
    let sv = &svd.singular_values;
    let condition = sv.max() / sv.min().max(f64::MIN_POSITIVE);
    if condition.is_nan() || condition > MAX_CONDITION {
        bail!(
            "the drive does not excite the plant enough to identify it (condition number {condition:.3e}, at most {MAX_CONDITION:.0e}): record a run with an excitation (`pixelstage run --launch identify`)"
        );
    }
    let theta = svd
        .solve(&rhs, 0.0)
        .map_err(|e| anyhow::anyhow!("least squares: {e}"))?;
    let theta: Vec<f64> = theta.iter().zip(&scale).map(|(t, s)| t / s).collect();
    let residual =
        (&phi * DVector::from_iterator(p, theta.iter().zip(&scale).map(|(t, s)| t * s))) - &rhs;
    let residual_rms_nm = residual.norm() / (rows as f64).sqrt() * 1e6;
    let model = if integrator {
        AxisModel::from_velocity_denominator([theta[0], theta[1]], [theta[2], theta[3], theta[4]])
    } else {
        AxisModel::new(
            [theta[3], theta[4], theta[5]],
            [theta[0], theta[1], theta[2]],
        )
    };
    let sim = simulate(&model, u, y, d);
    let mean = y.iter().sum::<f64>() / n as f64;
    let (mut e2, mut s2) = (0.0, 0.0);
    for k in 0..n {
        e2 += (y[k] - sim[k]).powi(2);
        s2 += (y[k] - mean).powi(2);
    }
    let simulated_fit_pct = 100.0 * (1.0 - (e2 / s2.max(f64::MIN_POSITIVE)).sqrt());
    let motor: Option<MotorModel> = model.motor(tick_s);
    Ok(Fit {
        integrator,
        b: model.b,
        a: model.a,
        delay_ticks: d,
        poles: model.poles().iter().map(|z| [z.re, z.im]).collect(),
        kv_mm_s_per_v: motor.map(|m| m.kv_mm_s_per_v),
        tau_mech_ms: motor.map(|m| m.tau_mech_s * 1e3),
        tau_elec_ms: motor.map(|m| m.tau_elec_s * 1e3),
        residual_rms_nm,
        simulated_fit_pct,
        condition,
        max_coefficient_error_pct: None,
        model,
    })
}

/// The model's output from the drive alone, started on the first recorded
/// positions (mm).
pub fn simulate(m: &AxisModel, u: &[f64], y: &[f64], d: usize) -> Vec<f64> {
    let n = u.len().min(y.len());
    let first = (4 + d).min(n);
    let mut s: Vec<f64> = y[..first].to_vec();
    for k in first..n {
        let yk = m.predict(
            [s[k - 1], s[k - 2], s[k - 3]],
            [u[k - 1 - d], u[k - 2 - d], u[k - 3 - d]],
        );
        // A diverging model: held at a bound rather than overflowing.
        s.push(yk.clamp(-1e6, 1e6));
    }
    s
}

fn max_rel_err(fit: &Fit, p: &PlantCoefficients) -> f64 {
    fit.b
        .iter()
        .zip(&p.b)
        .chain(fit.a.iter().zip(&p.a))
        .map(|(x, t)| ((x - t) / t).abs() * 100.0)
        .fold(0.0, f64::max)
}

/// The simulated plant of a run, where it is linear and constant.
pub fn plant_of(l: &Launch) -> Option<PlantCoefficients> {
    if l.motion.inertia_step_s != 0.0 {
        return None;
    }
    let base = match l.motion.plant {
        PlantKind::Corrected => AxisModel::eq12_corrected(),
        PlantKind::Printed => AxisModel::eq12_printed(),
        PlantKind::Dcmotor => return None,
    };
    let m = base.with_gain(l.motion.plant_gain);
    Some(PlantCoefficients { b: m.b, a: m.a })
}

/// Identify the axes of the run in `args.run_dir`; writes identify.json and
/// identify.png and returns the results.
pub fn identify(args: &IdentifyArgs) -> Result<(Vec<AxisResult>, PathBuf)> {
    let dir = &args.run_dir;
    let trace = dir.join("trace.csv");
    if !trace.is_file() {
        bail!("{} is not a run folder (no trace.csv)", dir.display());
    }
    let launch_file = dir.join("launch.toml");
    let launch = Launch::load(&launch_file).ok();
    let tick_s = launch.as_ref().map_or(1e-3, |l| l.tick_ns() as f64 * 1e-9);
    let rows = crate::report_html::read_trace_rows(&trace, 1, MAX_TICKS)?;
    check_ticks(&rows, tick_s, &trace)?;
    let plant = launch.as_ref().and_then(plant_of);
    let axes: Vec<(usize, &'static str)> = match args.axis.as_str() {
        "x" => vec![(0, "x")],
        "y" => vec![(1, "y")],
        _ => vec![(0, "x"), (1, "y")],
    };
    let mut out = Vec::new();
    for (i, name) in axes {
        let u: Vec<f64> = rows.iter().map(|r| r.u[i]).collect();
        let q = args.quantize_nm.map(|q| q * 1e-6);
        let y: Vec<f64> = rows
            .iter()
            .map(|r| {
                let v = r.truth[i] * 1e-3;
                q.map_or(v, |q| (v / q).round() * q)
            })
            .collect();
        if let Some(k) = y.iter().position(|v| v.abs() > MAX_TRAVEL_MM) {
            bail!(
                "{}: line {}: true {name} position {:.3e} um, beyond any stage's travel: the run diverged (an unstable plant under its loop); nothing to identify",
                trace.display(),
                k + 2,
                y[k] * 1e3
            );
        }
        if let Some(k) = y.iter().position(|v| !v.is_finite()) {
            bail!(
                "{}: line {}: no true {name} position (a hardware run records none; identify needs the position of every tick)",
                trace.display(),
                k + 2
            );
        }
        let what = |e: anyhow::Error| e.context(format!("{}: axis {name}", trace.display()));
        let mut with = fit(&u, &y, tick_s, true).map_err(what)?;
        let mut free = fit(&u, &y, tick_s, false).map_err(what)?;
        if let Some(p) = &plant {
            with.max_coefficient_error_pct = Some(max_rel_err(&with, p));
            free.max_coefficient_error_pct = Some(max_rel_err(&free, p));
        }
        out.push(AxisResult {
            axis: name,
            ticks: rows.len(),
            with_integrator: with,
            free,
            plant,
        });
    }
    let dest = args.out.clone().unwrap_or_else(|| dir.clone());
    std::fs::create_dir_all(&dest).with_context(|| format!("cannot create {}", dest.display()))?;
    let excitation = launch.as_ref().map(|l| l.motion.excitation);
    let json = serde_json::json!({
        "run": dir.display().to_string(),
        "tick_s": tick_s,
        "excitation": excitation,
        "position_quantum_nm": args.quantize_nm,
        "axes": out,
    });
    crate::record::write_atomic(
        &dest.join("identify.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    plot(&rows, &out, tick_s, excitation, &dest.join("identify.png"))?;
    Ok((out, dest))
}

/// Every row one tick after the one before: the fit needs consecutive ticks.
fn check_ticks(rows: &[Row], tick_s: f64, file: &Path) -> Result<()> {
    for (k, w) in rows.windows(2).enumerate() {
        let dt = w[1].t_s - w[0].t_s;
        // The trace prints t_s to the millisecond.
        let off = (dt - tick_s).abs();
        if off.is_nan() || off > 0.6e-3_f64.max(tick_s * 0.01) {
            bail!(
                "{}: line {}: t_s = {:.3} after {:.3}: the fit needs every tick of {} ms",
                file.display(),
                k + 3,
                w[1].t_s,
                w[0].t_s,
                tick_s * 1e3
            );
        }
    }
    Ok(())
}

/// Recorded and simulated position of each axis (the paper's Fig. 13): the
/// first two seconds after the excitation starts.
fn plot(
    rows: &[Row],
    res: &[AxisResult],
    tick_s: f64,
    excitation: Option<ExcitationKind>,
    file: &Path,
) -> Result<()> {
    let Some(first) = res.first() else {
        return Ok(());
    };
    let i = usize::from(first.axis == "y");
    let u: Vec<f64> = rows.iter().map(|r| r.u[i]).collect();
    let y: Vec<f64> = rows.iter().map(|r| r.truth[i] * 1e-3).collect();
    let fitted = &first.with_integrator;
    let sim = simulate(&fitted.model, &u, &y, fitted.delay_ticks);
    let free = simulate(&first.free.model, &u, &y, first.free.delay_ticks);
    let start = rows
        .iter()
        .position(|r| r.u[i].abs() > 1e-9)
        .unwrap_or(0)
        .saturating_sub((0.1 / tick_s) as usize);
    let end = (start + (2.0 / tick_s) as usize).min(rows.len());
    let pts = |v: &[f64]| -> Vec<(f64, f64)> {
        (start..end).map(|k| (rows[k].t_s, v[k] * 1e3)).collect()
    };
    let series = [
        Series {
            label: "recorded (true position), every 10th tick",
            points: pts(&y).into_iter().step_by(10).collect(),
            color: PALETTE[0],
            markers: true,
        },
        Series {
            label: "simulated, with integrator",
            points: pts(&sim),
            color: PALETTE[1],
            markers: false,
        },
        Series {
            label: "simulated, free third order",
            points: pts(&free),
            color: PALETTE[2],
            markers: false,
        },
    ];
    let kind = excitation.map_or("?".to_string(), |e| format!("{e:?}").to_lowercase());
    report::plot_series(
        file,
        &format!(
            "{} axis: recorded and simulated output (excitation {kind})",
            first.axis
        ),
        "t (s)",
        "position (um)",
        &series,
    )
}

fn fmt_pole(p: &[f64; 2]) -> String {
    if p[1].abs() < 1e-12 {
        format!("{:.6}", p[0])
    } else {
        format!("{:.6}{:+.6}i", p[0], p[1])
    }
}

/// The results as text.
pub fn describe(res: &[AxisResult]) -> String {
    let mut s = String::new();
    let opt = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |v| format!("{v:.d$}"));
    for r in res {
        s += &format!(
            "axis {}: {} ticks of drive and true position\n",
            r.axis, r.ticks
        );
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "", "with an integrator", "free third order"
        );
        let (w, f) = (&r.with_integrator, &r.free);
        let coef = |v: &[f64; 3]| format!("{:.6e} {:.6e} {:.6e}", v[0], v[1], v[2]);
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "b0 b1 b2 (mm/V)",
            coef(&w.b),
            coef(&f.b)
        );
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "a0 a1 a2",
            coef(&w.a),
            coef(&f.a)
        );
        let poles = |f: &Fit| f.poles.iter().map(fmt_pole).collect::<Vec<_>>().join(" ");
        s += &format!("  {:<28} {:>40} {:>40}\n", "poles", poles(w), poles(f));
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "kv (mm/s/V)",
            opt(w.kv_mm_s_per_v, 5),
            opt(f.kv_mm_s_per_v, 5)
        );
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "tau_m, tau_e (ms)",
            format!("{} {}", opt(w.tau_mech_ms, 3), opt(w.tau_elec_ms, 3)),
            format!("{} {}", opt(f.tau_mech_ms, 3), opt(f.tau_elec_ms, 3))
        );
        s += &format!(
            "  {:<28} {:>40} {:>40}\n",
            "extra input delay (ticks)", w.delay_ticks, f.delay_ticks
        );
        s += &format!(
            "  {:<28} {:>40.3} {:>40.3}\n",
            "one-step residual RMS (nm)", w.residual_rms_nm, f.residual_rms_nm
        );
        s += &format!(
            "  {:<28} {:>40.3} {:>40.3}\n",
            "simulated output fit (%)", w.simulated_fit_pct, f.simulated_fit_pct
        );
        s += &format!(
            "  {:<28} {:>40.2e} {:>40.2e}\n",
            "condition number", w.condition, f.condition
        );
        if let Some(p) = &r.plant {
            s += &format!(
                "  {:<28} {:>40} {:>40}\n",
                "simulated plant b, a",
                coef(&p.b),
                coef(&p.a)
            );
            s += &format!(
                "  {:<28} {:>40} {:>40}\n",
                "largest coefficient error (%)",
                opt(w.max_coefficient_error_pct, 4),
                opt(f.max_coefficient_error_pct, 4)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plant driven by a PRBS-like drive, with the trace's rounding.
    fn record(m: &AxisModel, n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut s: u32 = 0x1234;
        let mut u = vec![0.0; n];
        for (k, x) in u.iter_mut().enumerate() {
            if k % 20 == 0 {
                s = s.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            }
            *x = if k < 100 {
                0.0
            } else if (s >> 16) & 1 == 1 {
                1.0
            } else {
                -1.0
            };
        }
        let mut y = vec![0.0; n];
        for k in 3..n {
            y[k] = m.predict(
                [y[k - 1], y[k - 2], y[k - 3]],
                [u[k - 1], u[k - 2], u[k - 3]],
            );
        }
        // trace.csv: the true position to 1 pm.
        let y = y.iter().map(|v| (v * 1e9).round() * 1e-9).collect();
        (u, y)
    }

    #[test]
    fn a_plant_is_recovered_with_and_without_its_integrator() {
        let truth = AxisModel::eq12_corrected().with_gain(1.27);
        let (u, y) = record(&truth, 10_000);
        let p = PlantCoefficients {
            b: truth.b,
            a: truth.a,
        };
        let w = fit(&u, &y, 1e-3, true).unwrap();
        assert_eq!(w.delay_ticks, 0);
        assert!(max_rel_err(&w, &p) < 0.1, "{w:?}");
        assert!(w.simulated_fit_pct > 99.0, "{w:?}");
        let m = w.model.motor(1e-3).unwrap();
        assert!(
            (m.kv_mm_s_per_v / (0.45971 * 1.27) - 1.0).abs() < 0.01,
            "{m:?}"
        );
        let f = fit(&u, &y, 1e-3, false).unwrap();
        assert!(max_rel_err(&f, &p) < 1.0, "{f:?}");
        // A drive recorded a tick before it acts is found as a tick of delay,
        // with the same coefficients.
        let n = u.len();
        let g = fit(&u[1..], &y[..n - 1], 1e-3, true).unwrap();
        assert_eq!(g.delay_ticks, 1);
        assert!(max_rel_err(&g, &p) < 0.1, "{g:?}");
    }

    #[test]
    fn the_printed_eq12_is_found_by_the_free_fit_only() {
        // Unstable (a pole at 1.01367): one second of it, open loop.
        let truth = AxisModel::eq12_printed();
        let (u, y) = record(&truth, 1000);
        let p = PlantCoefficients {
            b: truth.b,
            a: truth.a,
        };
        let f = fit(&u, &y, 1e-3, false).unwrap();
        assert!(max_rel_err(&f, &p) < 0.1, "{f:?}");
        let top = f.poles.iter().map(|z| z[0].hypot(z[1])).fold(0.0, f64::max);
        assert!((top - 1.01367).abs() < 1e-4, "{top}");
        assert!(f.kv_mm_s_per_v.is_none(), "not a motor: {f:?}");
        let w = fit(&u, &y, 1e-3, true).unwrap();
        assert!(max_rel_err(&w, &p) > 1.0, "{w:?}");
        assert!(w.simulated_fit_pct < f.simulated_fit_pct);
    }

    #[test]
    fn a_drive_that_does_not_excite_the_plant_is_refused_by_name() {
        let n = 2000;
        let e = fit(&vec![0.0; n], &vec![0.0; n], 1e-3, true).unwrap_err();
        assert!(e.to_string().contains("never changes"), "{e}");
        // A constant drive: a ramp of the position, nothing to tell the poles by.
        let u = vec![1.0; n];
        let y: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
        let e = fit(&u, &y, 1e-3, true).unwrap_err();
        assert!(e.to_string().contains("does not excite"), "{e}");
        let e = fit(&u[..10], &y[..10], 1e-3, true).unwrap_err();
        assert!(e.to_string().contains("at least 200"), "{e}");
        let mut bad = y.clone();
        bad[500] = f64::NAN;
        assert!(fit(&u, &bad, 1e-3, false).is_err());
    }
}
