//! Robustness of the control on plants that are not the controllers' model: the
//! default square, a 2 mm circle and the G-code part (deploy/gcode-part.toml) under
//! plant gains 0.7-1.4, the DC motor with friction and the moving mass doubled at
//! 5 s, at tau = 100 and 300 ms, for the PI, the Smith predictor and the modified
//! Smith predictor (online identification feeding its predictor and its
//! feed-forward), each with the paper's Table 2 gains for its delay, the PI tuned
//! for the delay (`margins::tune_pi`: the largest gain with 45 deg / 6 dB of margin,
//! the integral's zero at a fifth of the crossover), and the PI and the Smith
//! predictor with the disturbance observer on the encoders (`servo::Dob`, 40 Hz).
//! Through the full system (all processes, vision in the loop, lockstep).
//!
//! Per case: the radial tracking error |command - true| over the whole run and
//! after 5 s (once the identification has settled), RMS and max, and the best
//! controller after 5 s; a case is unstable if its error ever exceeds 1 mm; the
//! share of ticks with the drive at its 12 V limit is shown where there are any.
//! For the mass change: the error over the 2 s after it, against the same run
//! without it, and how long the error takes to be back within 1.5x that run's.
//!
//! First the gain and phase margins of each Table 2 setting at both delays
//! (`pixelstage_motion::margins`).
//!
//! Run: `cargo bench -p pixelstage --bench robustness` (about 20 minutes; table.md,
//! mass.md, margins.md, results.json and robustness.png in target/bench-robustness/).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use pixelstage::report::{
    plot_series, run_launch_or_fail, set_launch_key as set, trace_figures, trace_ticks, Series,
    PALETTE,
};

/// The paper's Table 2 gains (kp, ti_min) for a controller and delay.
fn table2(controller: &str, tau_ms: u32) -> (f64, f64) {
    match (controller, tau_ms) {
        ("pi", 100) => (4.2, 0.5),
        ("pi", _) => (2.0, 0.5),
        (_, 100) => (16.0, 0.5),
        (_, _) => (14.0, 0.6),
    }
}

/// The tuned PI for a delay (kp, ki per s): the largest gain keeping 45 deg of phase
/// margin and 6 dB of gain margin with the integral's zero at a fifth of the
/// crossover, the measurement tau plus half a 20 ms frame late.
fn tuned(tau_ms: u32) -> (f64, f64) {
    let p = pixelstage_motion::model::AxisModel::eq12_corrected();
    let (kp, ki, _) = pixelstage_motion::margins::tune_pi(&p, 1e-3, tau_ms + 10, 45.0, 6.0, 0.2)
        .expect("a PI meets the margins");
    (kp, ki)
}

/// When the mass-doubling case doubles the moving mass, s.
const MASS_STEP_S: f64 = 5.0;

/// The disturbance observer's bandwidth in the `-dob` cases, Hz.
const DOB_HZ: f64 = 40.0;

/// The radial error |cmd - true| of a trace, (t, e) per tick.
fn radial(trace: &Path) -> Vec<(f64, f64)> {
    trace_ticks(trace)
        .iter()
        .map(|t| (t.t_s, t.err_um))
        .collect()
}

/// A change of the plant at `at_s` against the same run without it (`reference`):
/// the max and RMS of |cmd - true| over the 2 s after it in both, um, and how long
/// after it every 100 ms window's RMS is back within 1.5 times (plus 0.1 um) the
/// reference's in the same window, for the rest of the run, s (NaN: not within
/// the run).
fn mass_change(trace: &Path, reference: &Path, at_s: f64) -> [f64; 5] {
    let (run, refr) = (radial(trace), radial(reference));
    let stats = |pts: &[(f64, f64)], lo: f64, hi: f64| {
        let (mut s2, mut mx, mut n) = (0.0, 0.0f64, 0usize);
        for &(_, e) in pts.iter().filter(|(t, _)| *t >= lo && *t < hi) {
            s2 += e * e;
            mx = mx.max(e);
            n += 1;
        }
        ((s2 / n.max(1) as f64).sqrt(), mx)
    };
    let (rms_a, max_a) = stats(&run, at_s, at_s + 2.0);
    let (rms_r, max_r) = stats(&refr, at_s, at_s + 2.0);
    let end = run.last().map_or(at_s, |p| p.0);
    let mut last_out = None;
    let mut k = 0;
    loop {
        let t = at_s + 0.1 * k as f64;
        if t + 0.1 > end {
            break;
        }
        let band = 1.5 * stats(&refr, t, t + 0.1).0 + 0.1;
        if stats(&run, t, t + 0.1).0 > band {
            last_out = Some(t + 0.1);
        }
        k += 1;
    }
    let back = match last_out {
        None => 0.0,
        Some(t) if t + 0.1 > end => f64::NAN,
        Some(t) => t - at_s,
    };
    [max_a, max_r, rms_a, rms_r, back]
}

/// Gain and phase margins of the Table 2 settings: the PI with its measurement tau
/// plus half a 20 ms frame late, the Smith predictor's loop delay-free (its
/// characteristic equation with a perfect model), and its delay margin.
fn margins_table() -> String {
    use pixelstage_motion::margins::margins;
    use pixelstage_motion::model::AxisModel;
    let p = AxisModel::eq12_corrected();
    let mut t = String::from(
        "| setting | kp, ti | delay in the loop | gain margin | phase margin | crossover | delay margin |\n|---|---|---|---|---|---|---|\n",
    );
    for tau in [100u32, 300] {
        for c in ["pi", "pi-tuned", "smith"] {
            let (kp, ki, gains) = if c == "pi-tuned" {
                let (kp, ki) = tuned(tau);
                (kp, ki, format!("{kp:.2} V/mm, ki {ki:.2} V/mm s"))
            } else {
                let (kp, ti) = table2(c, tau);
                (kp, kp / (60.0 * ti), format!("{kp} V/mm, {ti} min"))
            };
            let d = if c == "smith" { 0 } else { tau + 10 };
            let m = margins(&p, kp, ki, 1e-3, d);
            let _ = writeln!(
                t,
                "| {c} at {tau} ms | {gains} | {d} ms | {:.1} dB | {:.1} deg | {:.2} rad/s | {:.0} ms |",
                m.gain_margin_db,
                m.phase_margin_deg,
                m.crossover_rad_s,
                1e3 * m.delay_margin_s
            );
        }
    }
    t
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join("target/bench-robustness");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("output folder");
    let margins = margins_table();
    println!("margins of the Table 2 settings (Eq. 12 corrected):\n{margins}");
    std::fs::write(dir.join("margins.md"), &margins).expect("margins");
    let square = std::fs::read_to_string(root.join("deploy/sim.toml")).expect("sim.toml");
    // The merged document (the file extends sim.toml): every field, to edit.
    let part =
        pixelstage_interfaces::launch::Launch::load_with_text(&root.join("deploy/gcode-part.toml"))
            .expect("gcode-part.toml")
            .1
            .replacen(
                "file = \"parts/bracket.nc\"",
                &format!(
                    "file = {:?}",
                    root.join("deploy/parts/bracket.nc").display().to_string()
                ),
                1,
            );
    let paths: [(&str, String); 3] = [
        ("square", square.clone()),
        ("circle", set(&square, "kind", "\"circle\"")),
        ("part", part),
    ];
    let gains = [0.7, 0.8, 0.9, 1.0, 1.1, 1.27, 1.4];
    let mut plants: Vec<(String, (&str, String))> = gains
        .iter()
        .map(|g| (format!("gain {g}"), ("plant_gain", g.to_string())))
        .collect();
    plants.push(("dc motor".into(), ("plant", "\"dcmotor\"".into())));
    plants.push((
        format!("mass x2 at {MASS_STEP_S} s"),
        ("inertia_step_s", format!("{MASS_STEP_S:.1}")),
    ));
    let controllers = ["pi", "pi-tuned", "smith", "msp", "pi-dob", "smith-dob"];
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let mut table = String::from(
        "| path | tau | plant | pi RMS / max | pi tuned | smith | msp | msp after 5 s | pi + dob | smith + dob | best after 5 s |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut mass = String::from(
        "| path | tau | controller | max error in the 2 s after (without the change) | RMS in the 2 s after (without) | back within 1.5x the error without it after |\n|---|---|---|---|---|---|\n",
    );
    let mut results = Vec::new();
    let mut points: Vec<Vec<(f64, f64)>> = vec![Vec::new(); controllers.len()];
    let mut case = 0;
    let total = paths.len() * 2 * plants.len();
    for (path, base) in &paths {
        for tau in [100u32, 300] {
            for (plant, (pkey, pval)) in &plants {
                case += 1;
                let mut row = serde_json::Map::new();
                let mut cells = Vec::new();
                let mut msp_late = [f64::NAN; 2];
                let mut best_late = (f64::INFINITY, f64::NAN, "");
                for (ci, c) in controllers.iter().enumerate() {
                    let (kind, dob) = match c.strip_suffix("-dob") {
                        Some(k) => (k, DOB_HZ),
                        None => (*c, 0.0),
                    };
                    let (kp, ti) = table2(kind, tau);
                    let mut text = set(base, pkey, pval);
                    text = set(&text, "dob_hz", &format!("{dob:.1}"));
                    let gains: [(&str, String); 5] = if *c == "pi-tuned" {
                        let (kp, ki) = tuned(tau);
                        [
                            ("controller", "\"pi\"".into()),
                            ("pi_form", "\"parallel\"".into()),
                            ("kp", kp.to_string()),
                            ("ki_per_s", ki.to_string()),
                            ("tau_ms", format!("{tau}.0")),
                        ]
                    } else {
                        [
                            ("controller", format!("\"{kind}\"")),
                            ("pi_form", "\"labview\"".into()),
                            ("kp", kp.to_string()),
                            ("ti_min", ti.to_string()),
                            ("tau_ms", format!("{tau}.0")),
                        ]
                    };
                    for (k, v) in gains {
                        text = set(&text, k, &v);
                    }
                    let tag = format!("{path}-{tau}-{}-{c}", plant.replace(' ', ""));
                    let launch = dir.join(format!("{tag}.toml"));
                    std::fs::write(&launch, &text).expect("launch");
                    let out = dir.join(&tag);
                    run_launch_or_fail(exe, &launch, &out, &tag);
                    let f = trace_figures(&out.join("trace.csv"), 5.0, 12.0);
                    let e = [
                        f.rms_um,
                        f.max_um,
                        f.settled_rms_um,
                        f.settled_max_um,
                        f.saturated,
                    ];
                    let stable = e[1] < 1000.0;
                    // A share of ticks at the drive limit marks a move the plant
                    // cannot follow (a weak plant on the part's final rapid).
                    let sat = if e[4] > 0.0 {
                        format!(" (sat. {:.1} %)", 100.0 * e[4])
                    } else {
                        String::new()
                    };
                    cells.push(if stable {
                        format!("{:.2} / {:.1}{sat}", e[0], e[1])
                    } else {
                        format!("unstable ({:.0})", e[1])
                    });
                    if *c == "msp" {
                        msp_late = [e[2], e[3]];
                    }
                    if stable && e[2] < best_late.0 {
                        best_late = (e[2], e[3], c);
                    }
                    if *pkey == "inertia_step_s" {
                        // The nominal plant's run of this path, delay and
                        // controller, without the change.
                        let reference = dir
                            .join(format!("{path}-{tau}-gain1-{c}"))
                            .join("trace.csv");
                        let m = mass_change(&out.join("trace.csv"), &reference, MASS_STEP_S);
                        let _ = writeln!(
                            mass,
                            "| {path} | {tau} ms | {c} | {:.2} um ({:.2}) | {:.2} um ({:.2}) | {} |",
                            m[0],
                            m[1],
                            m[2],
                            m[3],
                            if m[4].is_nan() {
                                "not within the run".to_string()
                            } else {
                                format!("{:.2} s", m[4])
                            }
                        );
                        row.insert(
                            format!("{c}_mass_change"),
                            serde_json::json!({"max_after_um": m[0], "max_after_without_um": m[1],
                                "rms_after_um": m[2], "rms_after_without_um": m[3],
                                "reconverge_s": m[4]}),
                        );
                    }
                    points[ci].push((case as f64, e[0].max(1e-3).log10()));
                    row.insert(
                        c.to_string(),
                        serde_json::json!({"kp": kp, "ti_min": ti, "rms_um": e[0], "max_um": e[1],
                            "settled_rms_um": e[2], "settled_max_um": e[3], "stable": stable,
                            "drive_saturated_share": e[4]}),
                    );
                }
                let line = format!(
                    "| {path} | {tau} ms | {plant} | {} | {} | {} | {} | {:.2} / {:.1} | {} | {} | {:.2} / {:.1} ({}) |",
                    cells[0],
                    cells[1],
                    cells[2],
                    cells[3],
                    msp_late[0],
                    msp_late[1],
                    cells[4],
                    cells[5],
                    best_late.0,
                    best_late.1,
                    best_late.2
                );
                println!("[{case:>2}/{total}] {line}");
                let _ = writeln!(table, "{line}");
                results.push(
                    serde_json::json!({"path": path, "tau_ms": tau, "plant": plant,
                    "results": row}),
                );
            }
        }
    }
    let series: Vec<Series> = controllers
        .iter()
        .enumerate()
        .map(|(i, c)| Series {
            label: c,
            points: points[i].clone(),
            color: PALETTE[i],
            markers: true,
        })
        .collect();
    plot_series(
        &dir.join("robustness.png"),
        "tracking error per case (paths x tau x plants, see table.md)",
        "case",
        "log10 RMS error, um",
        &series,
    )
    .expect("plot");
    std::fs::write(dir.join("table.md"), &table).expect("table");
    println!("the moving mass doubled at {MASS_STEP_S} s:\n{mass}");
    std::fs::write(dir.join("mass.md"), &mass).expect("mass table");
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("results");
    println!("written: {}", dir.display());
}
