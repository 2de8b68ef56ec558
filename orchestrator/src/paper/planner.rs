//! Figs. 15-22: the paper's predictive planner (section 6) in its own setting,
//! through the full system (lockstep) on the Fig. 15 path.
//!
//! - The baseline is the paper's: the display updated once every tau and held in
//!   between (Step 2, Fig. 17), `planner = "held"`.
//! - The planner's error recursion on a servo that leaves a fraction `a =
//!   exp(-tau / T_s)` of a step's error after one planner period is stable only
//!   below a critical `a` ([`critical_a`]): the servo must be fast against tau. The
//!   servo's `T_s` is measured here on its step response (63.2 %), for the
//!   project's PI and for the Smith predictor at a range of gains; the boundary is
//!   swept through the full system (servo speed against tau) and plotted next to
//!   the analytic one.
//! - The servo for the planner is chosen by that condition: Table 2's Smith
//!   predictor (P = 16) where it meets it with margin, else the smallest swept
//!   gain that does.
//! - On that servo: the held display, the smooth correction, the instantaneous
//!   correction as printed and in its sign-consistent reading, and what this
//!   project added (the continuous display with feed-forward, the model planner,
//!   the model planner learning on the plant identified online), on one table.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use pixelstage_motion::step::{simulate, ControllerKind, StepConfig};
use pixelstage_supervisor::planner::{critical_a, spectral_radius, stable_range, Correction};

use super::{Experiment, Section, Verdict};
use crate::report::{plot_series, Series, PALETTE};

/// The delays of the paper's figures, ms.
const TAUS: [u32; 2] = [100, 300];
/// The delays of the stability sweep, ms.
const SWEEP_TAUS: [u32; 3] = [100, 200, 300];
/// The Smith predictor's gains of the sweep, V/mm (16 is Table 2's).
const SWEEP_P: [f64; 9] = [6.0, 10.0, 16.0, 20.0, 25.0, 30.0, 40.0, 50.0, 80.0];
/// Table 2's gains: the PI's P and the Smith predictor's.
const PI_P: f64 = 4.2;
const SMITH_P: f64 = 16.0;
/// The margin the chosen servo keeps inside the boundary: its `a` within this
/// share of the stable range.
const MARGIN: f64 = 0.6;
/// A run counts as stable when its error over its last second (the stage at rest
/// 1-2 s after the path ends) is under this, um.
const AT_REST_UM: f64 = 5.0;
/// The target: the planner's error at most this share of the held display's.
const TARGET_RATIO: f64 = 10.0;

/// A servo setting: controller and gain.
#[derive(Debug, Clone, Copy)]
struct Servo {
    controller: ControllerKind,
    p: f64,
}

impl Servo {
    fn name(&self) -> String {
        match self.controller {
            ControllerKind::Pi => format!("PI P = {}", self.p),
            ControllerKind::Smith => format!("Smith P = {}", self.p),
            ControllerKind::Msp => format!("MSP P = {}", self.p),
            ControllerKind::Dual => format!("dual P = {}", self.p),
        }
    }

    fn key(&self) -> &'static str {
        match self.controller {
            ControllerKind::Pi => "pi",
            ControllerKind::Smith => "smith",
            ControllerKind::Msp => "msp",
            ControllerKind::Dual => "dual",
        }
    }
}

/// A servo's speed at delay `tau_ms`, from its response to a 1 mm step (the loop
/// of Table 3, Table 2's integral time, feedback `tau_ms` late): its closed-loop
/// time constant `T_s` (the time its true position takes to reach 63.2 %, ms;
/// infinite if it never does in 3 s) and `a`, the share of the step's error left
/// after one planner period (`1 - y(tau)`; `exp(-tau / T_s)` for a first-order
/// lag).
pub fn servo_speed(controller: ControllerKind, p: f64, tau_ms: u32) -> (f64, f64) {
    let mut c = StepConfig::paper(controller, p, 0.5, tau_ms as usize);
    c.ticks = 3000.max(tau_ms as usize + 1);
    let r = simulate(&c, None);
    let t_s =
        r.y.iter()
            .position(|&v| v >= 1.0 - (-1.0f64).exp())
            .map_or(f64::INFINITY, |k| k as f64 * c.tick_s * 1e3);
    let at = ((tau_ms as f64 * 1e-3 / c.tick_s).round() as usize).min(r.y.len() - 1);
    (t_s, 1.0 - r.y[at])
}

/// The largest stable `T_s` at delay `tau` for `correction`, in units of tau
/// (`a = exp(-tau / T_s)` at its critical value); infinite if every converging
/// servo is stable.
pub fn boundary_ts_over_tau(correction: Correction) -> f64 {
    let a = critical_a(correction);
    if a >= 1.0 {
        f64::INFINITY
    } else {
        -1.0 / a.ln()
    }
}

/// One run's error against the desired path.
#[derive(Debug, Clone, serde::Serialize)]
struct Errors {
    rms_um: f64,
    max_um: f64,
    /// RMS over the last second (at rest).
    at_rest_rms_um: f64,
    #[serde(skip)]
    series: Vec<(f64, f64)>,
}

impl Errors {
    fn stable(&self) -> bool {
        self.at_rest_rms_um < AT_REST_UM
    }

    /// RMS / max, and for a planner's run whether it diverged.
    fn cell(&self, planner: bool) -> String {
        if self.stable() || !planner {
            format!("{} / {}", um(self.rms_um), um(self.max_um))
        } else {
            format!("{} / {} (diverges)", um(self.rms_um), um(self.max_um))
        }
    }
}

fn um(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0} um")
    } else if v >= 1.0 {
        format!("{v:.2} um")
    } else {
        format!("{v:.3} um")
    }
}

/// Time and position (x, y) of each tick of a run's trace.csv, from its named
/// columns.
fn trace_columns(trace: &Path, names: [&str; 3]) -> Result<Vec<[f64; 3]>> {
    let text = std::fs::read_to_string(trace)
        .with_context(|| format!("cannot read {}", trace.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .with_context(|| format!("{}: no column {n}", trace.display()))
    };
    let idx = [col(names[0])?, col(names[1])?, col(names[2])?];
    let mut out = Vec::new();
    for (k, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let mut v = [0.0; 3];
        for (j, &i) in idx.iter().enumerate() {
            v[j] = f.get(i).and_then(|s| s.parse().ok()).with_context(|| {
                format!("{} line {}: column {}", trace.display(), k + 2, names[j])
            })?;
        }
        out.push(v);
    }
    Ok(out)
}

/// The runs of this experiment, and the desired path they are measured against.
struct Runner {
    root: PathBuf,
    exe: PathBuf,
    /// The launch file (the built-in paper-fig15-tau100 and its path, written out).
    launch: PathBuf,
    /// The desired path at each tick (x, y), um: the commands of a plain run.
    desired: Vec<[f64; 2]>,
    runs: usize,
}

impl Runner {
    fn new(root: &Path, exe: &Path) -> Result<Self> {
        let dir = root.join("launch");
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot clear {}", dir.display()))?;
        }
        let launch = crate::builtin::Builtin::find("paper-fig15-tau100")
            .context("the built-in launch file paper-fig15-tau100")?
            .write(&dir)?;
        let mut r = Runner {
            root: root.to_path_buf(),
            exe: exe.to_path_buf(),
            launch,
            desired: Vec::new(),
            runs: 0,
        };
        let plain = r.launch(
            100,
            Servo {
                controller: ControllerKind::Smith,
                p: SMITH_P,
            },
            "plain",
        )?;
        r.desired = trace_columns(&plain.join("trace.csv"), ["t_s", "cmd_x_um", "cmd_y_um"])?
            .into_iter()
            .map(|v| [v[1], v[2]])
            .collect();
        Ok(r)
    }

    /// Run the Fig. 15 path at `tau_ms` on `servo` with `planner`; its folder.
    fn launch(&mut self, tau_ms: u32, servo: Servo, planner: &str) -> Result<PathBuf> {
        let name = format!("tau{tau_ms}-{}{}-{planner}", servo.key(), servo.p);
        let out = self.root.join("runs").join(&name);
        let o = std::process::Command::new(&self.exe)
            .args(["run", "--quiet", "--launch"])
            .arg(&self.launch)
            .arg("--out")
            .arg(&out)
            .args(["--set", &format!("vision.tau_ms={tau_ms}")])
            .args(["--set", &format!("motion.controller=\"{}\"", servo.key())])
            .args(["--set", &format!("motion.kp={}", servo.p)])
            .args(["--set", &format!("path.planner=\"{planner}\"")])
            .output()
            .context("start pixelstage run")?;
        if !o.status.success() {
            bail!("run {name} failed: {}", String::from_utf8_lossy(&o.stderr));
        }
        self.runs += 1;
        Ok(out)
    }

    /// Run and measure against the desired path.
    fn errors(&mut self, tau_ms: u32, servo: Servo, planner: &str) -> Result<Errors> {
        let out = self.launch(tau_ms, servo, planner)?;
        let t = trace_columns(&out.join("trace.csv"), ["t_s", "true_x_um", "true_y_um"])?;
        let end = t.last().map_or(0.0, |v| v[0]);
        let (mut s2, mut max, mut n, mut r2, mut rn) = (0.0, 0.0f64, 0usize, 0.0, 0usize);
        let mut series = Vec::new();
        for (k, (v, d)) in t.iter().zip(&self.desired).enumerate() {
            let e = (d[0] - v[1]).hypot(d[1] - v[2]);
            s2 += e * e;
            max = max.max(e);
            n += 1;
            if v[0] > end - 1.0 {
                r2 += e * e;
                rn += 1;
            }
            if k % 10 == 0 {
                series.push((v[0], e));
            }
        }
        if n == 0 {
            bail!("{}: an empty trace", out.display());
        }
        Ok(Errors {
            rms_um: (s2 / n as f64).sqrt(),
            max_um: max,
            at_rest_rms_um: (r2 / rn.max(1) as f64).sqrt(),
            series,
        })
    }
}

/// Measure it; plots and results in `root` (`pixelstage paper`: the runs by this
/// executable).
pub fn run(root: &Path) -> Result<Section> {
    run_with(
        root,
        &std::env::current_exe().context("the pixelstage executable")?,
    )
}

/// [`run`] with the runs made by the pixelstage executable `exe` (a bench's).
pub fn run_with(root: &Path, exe: &Path) -> Result<Section> {
    std::fs::create_dir_all(root)?;
    let mut md = String::new();
    let mut json = serde_json::Map::new();

    // The analytic boundary.
    let corrections = [
        ("smooth", Correction::Smooth),
        ("instantaneous (printed)", Correction::Instantaneous),
        ("instantaneous (sign-consistent)", Correction::Consistent),
    ];
    let _ = writeln!(
        md,
        "# Figs. 15-22: the predictive planner in the paper's setting\n\n\
         ## The stability condition\n\n\
         A servo that leaves a fraction a = exp(-tau / T_s) of a step's error after one planner period \
         gives the planner's error the recursion e[k+1] = a (e[k] - m (3 e[k-1] - 3 e[k-2] + e[k-3])), \
         m = 1 for the smooth correction, 2 for the instantaneous one as printed (x^_v - e^_c) and 0 for \
         its sign-consistent reading (x^_v + e^_c, e[k+1] = a e[k]). The range of a over which it is stable \
         (a < 0: the servo overshoots within the period), and the largest stable T_s of a first-order servo:\n\n\
         | correction | stable a | largest stable T_s (first-order servo) |\n|---|---|---|"
    );
    let mut bounds = serde_json::Map::new();
    for (label, c) in corrections {
        let (lo, hi) = stable_range(c);
        let k = boundary_ts_over_tau(c);
        let _ = writeln!(
            md,
            "| {label} | {lo:.4} < a < {hi:.4} | {} |",
            if k.is_finite() {
                format!("{k:.3} tau")
            } else {
                "any".into()
            }
        );
        bounds.insert(
            label.into(),
            serde_json::json!({"stable_a": [lo, hi], "ts_over_tau": if k.is_finite() { k } else { -1.0 }}),
        );
    }
    json.insert("boundary".into(), bounds.into());

    // The servo's speed.
    let mut servos = vec![Servo {
        controller: ControllerKind::Pi,
        p: PI_P,
    }];
    servos.extend(SWEEP_P.iter().map(|&p| Servo {
        controller: ControllerKind::Smith,
        p,
    }));
    let speed: Vec<Vec<(f64, f64)>> = servos
        .iter()
        .map(|s| {
            SWEEP_TAUS
                .iter()
                .map(|&tau| servo_speed(s.controller, s.p, tau))
                .collect()
        })
        .collect();

    // The sweep through the full system.
    let mut runner = Runner::new(root, exe)?;
    let k_smooth = boundary_ts_over_tau(Correction::Smooth);
    let k_instant = boundary_ts_over_tau(Correction::Instantaneous);
    let _ = writeln!(
        md,
        "\n## The boundary, swept through the full system\n\n\
         Fig. 15 path, lockstep, Table 2's I; T_s (63.2 %) and a (the error left after tau) measured on the loop's \
         response to a step. Predicted: the recursion's spectral radius at the measured a under 1. Measured stable: \
         the error over the last second (at rest) under {AT_REST_UM} um.\n\n\
         | servo | tau | T_s | a | smooth: RMS / max (predicted) | printed instantaneous: RMS / max (predicted) | sign-consistent instantaneous: RMS / max (predicted) |\n|---|---|---|---|---|---|---|"
    );
    let mut sweep = Vec::new();
    let mut agree = (0usize, 0usize);
    let mut points: [Vec<(f64, f64)>; 6] = Default::default();
    for (si, s) in servos.iter().enumerate() {
        for (ti, &tau) in SWEEP_TAUS.iter().enumerate() {
            let (t_s, a) = speed[si][ti];
            let mut cells = Vec::new();
            let mut row = serde_json::Map::new();
            for (ci, (planner, c)) in [
                ("smooth", Correction::Smooth),
                ("instantaneous", Correction::Instantaneous),
                ("consistent", Correction::Consistent),
            ]
            .into_iter()
            .enumerate()
            {
                eprintln!(
                    "paper: planner sweep: {} tau = {tau} ms, {planner}",
                    s.name()
                );
                let e = runner.errors(tau, *s, planner)?;
                let predicted = spectral_radius(c, a) < 1.0;
                agree.1 += 1;
                if predicted == e.stable() {
                    agree.0 += 1;
                }
                // Plot: x the delay (the two corrections side by side), y a.
                let x = tau as f64 + 8.0 * (ci as f64 - 1.0);
                points[2 * ci + usize::from(!e.stable())].push((x, a));
                cells.push(format!(
                    "{} ({})",
                    e.cell(true),
                    if predicted { "stable" } else { "unstable" }
                ));
                row.insert(
                    planner.into(),
                    serde_json::json!({"errors": e, "stable": e.stable(), "predicted_stable": predicted}),
                );
            }
            let _ = writeln!(
                md,
                "| {} | {tau} ms | {t_s:.0} ms | {a:.3} | {} | {} | {} |",
                s.name(),
                cells[0],
                cells[1],
                cells[2]
            );
            row.insert("servo".into(), s.name().into());
            row.insert("tau_ms".into(), tau.into());
            row.insert("ts_ms".into(), t_s.into());
            row.insert("a".into(), a.into());
            sweep.push(serde_json::Value::Object(row));
        }
    }
    json.insert("sweep".into(), sweep.into());
    let _ = writeln!(
        md,
        "\nThe measured stability agrees with the predicted in {} of {} runs.",
        agree.0, agree.1
    );
    let boundary_png = root.join("planner-boundary.png");
    {
        // The bands run to the right, past the points, to leave the legend room.
        let band = |(lo, hi): (f64, f64)| -> Vec<(f64, f64)> {
            vec![(80.0, hi), (560.0, hi), (560.0, lo), (80.0, lo)]
        };
        let labels = [
            "smooth: stable",
            "smooth: diverged",
            "printed instantaneous: stable",
            "printed instantaneous: diverged",
            "sign-consistent: stable",
            "sign-consistent: diverged",
        ];
        let colors = [
            PALETTE[2], PALETTE[3], PALETTE[0], PALETTE[1], PALETTE[4], PALETTE[5],
        ];
        let mut series: Vec<Series> = points
            .iter()
            .zip(labels.iter().zip(colors))
            .map(|(p, (l, c))| Series {
                label: l,
                points: p.clone(),
                color: c,
                markers: true,
            })
            .collect();
        for (label, c, color) in [
            (
                "analytic stable band, smooth",
                Correction::Smooth,
                PALETTE[2],
            ),
            (
                "analytic stable band, printed instantaneous",
                Correction::Instantaneous,
                PALETTE[0],
            ),
        ] {
            series.push(Series {
                label,
                points: band(stable_range(c)),
                color,
                markers: false,
            });
        }
        plot_series(
            &boundary_png,
            "Predictive planner: the servo's error left after one period tau (stable between the lines)",
            "tau (ms)",
            "a = 1 - y(tau) of a unit step",
            &series,
        )?;
    }

    // The servo for the planner, chosen by the condition at each tau.
    let chosen: Vec<Servo> = TAUS
        .iter()
        .map(|&tau| {
            let ti = SWEEP_TAUS.iter().position(|&t| t == tau).unwrap_or(0);
            let fits = |s: &Servo| {
                let si = servos
                    .iter()
                    .position(|x| x.controller == s.controller && x.p == s.p)
                    .unwrap_or(0);
                let a = speed[si][ti].1;
                let (lo, hi) = stable_range(Correction::Smooth);
                a < MARGIN * hi && a > MARGIN * lo
            };
            let table2 = Servo {
                controller: ControllerKind::Smith,
                p: SMITH_P,
            };
            if fits(&table2) {
                table2
            } else {
                servos
                    .iter()
                    .filter(|s| s.controller == ControllerKind::Smith)
                    .find(|s| fits(s))
                    .copied()
                    .unwrap_or(Servo {
                        controller: ControllerKind::Smith,
                        p: SWEEP_P[SWEEP_P.len() - 1],
                    })
            }
        })
        .collect();

    let _ = writeln!(
        md,
        "\n## On one table: the paper's planner and what this project added\n\n\
         The Fig. 15 path; the servo chosen by the condition (its a within {MARGIN} of the smooth correction's stable range, \
         Table 2's Smith P = 16 where it qualifies); |desired - true|, RMS / max over the run.\n\n\
         | setting | tau = {} ms ({}) | tau = {} ms ({}) |\n|---|---|---|",
        TAUS[0],
        chosen[0].name(),
        TAUS[1],
        chosen[1].name()
    );
    let cases: [(&str, &str, bool); 9] = [
        (
            "display held for tau (the paper's baseline, Fig. 17)",
            "held",
            false,
        ),
        ("predictive planner, smooth correction", "smooth", false),
        (
            "predictive planner, instantaneous as printed",
            "instantaneous",
            false,
        ),
        (
            "predictive planner, instantaneous sign-consistent",
            "consistent",
            false,
        ),
        (
            "continuous display with feed-forward (this project)",
            "plain",
            false,
        ),
        ("model planner (this project)", "model", false),
        (
            "model planner learning on the plant identified online (MSP)",
            "model",
            true,
        ),
        (
            "predictive planner, smooth, on the MSP (the plant identified online)",
            "smooth",
            true,
        ),
        (
            "predictive planner, sign-consistent, on the MSP",
            "consistent",
            true,
        ),
    ];
    let mut table = Vec::new();
    let mut by_case: Vec<Vec<Errors>> = vec![Vec::new(); cases.len()];
    for (ti, &tau) in TAUS.iter().enumerate() {
        for (ci, (label, planner, msp)) in cases.iter().enumerate() {
            let mut s = chosen[ti];
            if *msp {
                s.controller = ControllerKind::Msp;
            }
            eprintln!("paper: planner table: tau = {tau} ms, {label}");
            by_case[ci].push(runner.errors(tau, s, planner)?);
        }
    }
    for (ci, (label, _, _)) in cases.iter().enumerate() {
        let planner = cases[ci].1 != "held" && cases[ci].1 != "plain" && cases[ci].1 != "model";
        let _ = writeln!(
            md,
            "| {label} | {} | {} |",
            by_case[ci][0].cell(planner),
            by_case[ci][1].cell(planner)
        );
        table.push(serde_json::json!({"setting": label, "tau_ms": TAUS, "errors": by_case[ci]}));
    }
    // The default PI (the project's servo) under the planner.
    let pi_idx = 0;
    let pi_rows: Vec<String> = TAUS
        .iter()
        .map(|&tau| {
            let ti = SWEEP_TAUS.iter().position(|&t| t == tau).unwrap_or(0);
            let (t_s, a) = speed[pi_idx][ti];
            format!("T_s = {t_s:.0} ms, a = {a:.2} at tau = {tau} ms")
        })
        .collect();
    let ratios: Vec<f64> = (0..TAUS.len())
        .map(|ti| by_case[0][ti].rms_um / by_case[1][ti].rms_um)
        .collect();
    let consistent_ratios: Vec<f64> = (0..TAUS.len())
        .map(|ti| by_case[0][ti].rms_um / by_case[3][ti].rms_um)
        .collect();
    let _ = writeln!(
        md,
        "\nHeld display over smooth planner (RMS): {:.1}x at tau = {} ms, {:.1}x at {} ms (target {TARGET_RATIO}x); \
         over the sign-consistent instantaneous: {:.1}x, {:.1}x. The project's PI (P = {PI_P}) has {}: too slow for the condition, \
         the planner diverges on it (the sweep's first rows).\n",
        ratios[0],
        TAUS[0],
        ratios[1],
        TAUS[1],
        consistent_ratios[0],
        consistent_ratios[1],
        pi_rows.join(", ")
    );
    json.insert("table".into(), table.into());
    json.insert("held_over_smooth".into(), serde_json::json!(ratios));
    json.insert(
        "held_over_consistent".into(),
        serde_json::json!(consistent_ratios),
    );
    json.insert("runs".into(), runner.runs.into());

    // Fig. 22-style: the errors against time at tau = 300 ms.
    let error_png = root.join("planner-errors.png");
    {
        let names = [
            "held display",
            "smooth",
            "instantaneous (printed)",
            "instantaneous (sign-consistent)",
        ];
        let series: Vec<Series> = (0..4)
            .map(|ci| Series {
                label: names[ci],
                points: by_case[ci][1].series.clone(),
                color: PALETTE[ci],
                markers: false,
            })
            .collect();
        plot_series(
            &error_png,
            &format!(
                "Fig. 15 path, tau = {} ms, {}: |desired - true|",
                TAUS[1],
                chosen[1].name()
            ),
            "t (s)",
            "error (um)",
            &series,
        )?;
    }

    let worst = ratios.iter().copied().fold(f64::INFINITY, f64::min);
    let experiments = vec![
        Experiment {
            name: "Figs. 15-22 (predictive planner)".into(),
            paper: "the VIS from the predicted position corrects the held display's error (Figs. 15-22 show the steps; no figures are given)".into(),
            ours: format!(
                "smooth planner {} / {} RMS against the held display's {} / {} at tau = {} / {} ms ({}, {}); sign-consistent instantaneous {} / {}",
                um(by_case[1][0].rms_um),
                um(by_case[1][1].rms_um),
                um(by_case[0][0].rms_um),
                um(by_case[0][1].rms_um),
                TAUS[0],
                TAUS[1],
                chosen[0].name(),
                chosen[1].name(),
                um(by_case[3][0].rms_um),
                um(by_case[3][1].rms_um),
            ),
            difference: format!(
                "{:.1}x / {:.1}x better than the held display (target {TARGET_RATIO}x)",
                ratios[0], ratios[1]
            ),
            verdict: if worst >= TARGET_RATIO && by_case[1].iter().all(|e| e.stable()) {
                Verdict::InKind
            } else {
                Verdict::NotReproducible
            },
            reason: format!(
                "stable only on a servo that leaves under {:.3} of an error after tau (T_s < {k_smooth:.2} tau for a first-order one; the paper does not say which servo it ran on); \
                 the project's vision PI is too slow ({}), Table 2's Smith predictor or a faster one qualifies; \
                 the measured boundary agrees with the analytic one in {} of {} runs",
                critical_a(Correction::Smooth),
                pi_rows.join(", "),
                agree.0,
                agree.1
            ),
            plot: Some(error_png),
            described: "Figs. 15-22: the path, the display held for tau, the previous errors, the predicted position and error, the correcting points and the VIS (schematics of one planner step)".into(),
            command: "pixelstage paper --only \"Figs. 15-22\"".into(),
        },
        Experiment {
            name: "Figs. 15-22: stability boundary".into(),
            paper: "(not in the paper)".into(),
            ours: {
                let (a, b) = stable_range(Correction::Smooth);
                let (c, d) = stable_range(Correction::Instantaneous);
                format!(
                    "smooth stable for {a:.3} < a < {b:.3} (T_s < {k_smooth:.3} tau first-order), printed instantaneous for {c:.3} < a < {d:.3} (T_s < {k_instant:.3} tau), sign-consistent for every converging servo"
                )
            },
            difference: format!("measured stability agrees with the analytic in {} of {} runs", agree.0, agree.1),
            verdict: Verdict::InKind,
            reason: "the paper gives no stability analysis; the swept boundary is this project's".into(),
            plot: Some(boundary_png),
            described: "(no figure in the paper)".into(),
            command: "pixelstage paper --only \"Figs. 15-22\"".into(),
        },
    ];
    Ok(Section {
        markdown: md,
        json: json.into(),
        experiments,
    })
}
