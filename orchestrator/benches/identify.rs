//! Offline identification figures (issue 17 item 3, the paper's Fig. 13): runs of
//! `deploy/identify.toml` (lockstep, 10 s, the stage held on its encoders with a
//! test signal on the drive) for each excitation and several plants, each
//! identified by `pixelstage identify`; per case the coefficient error against the
//! simulated plant with and without an imposed integrator, the fitted continuous
//! parameters and the simulated-output fit. (Eq. 12 as printed is unstable under
//! this loop too: such a run diverges, and `identify` says so.)
//!
//! Run: `cargo bench -p pixelstage --bench identify` (results in
//! target/bench-identify/results.md, results.json and each case's identify.png).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::Command;

/// A number of a fit, to `d` decimals ("-" where there is none).
fn num(f: &serde_json::Value, k: &str, d: usize) -> String {
    f[k].as_f64()
        .map_or("-".to_string(), |v| format!("{v:.d$}"))
}

/// A fit's kv, tau_m, tau_e, largest pole modulus (`pd` decimals) and simulated
/// fit, as table cells.
fn cells(f: &serde_json::Value, pd: usize) -> String {
    let pole = f["poles"]
        .as_array()
        .map(|ps| {
            ps.iter()
                .map(|p| {
                    p[0].as_f64()
                        .unwrap_or(f64::NAN)
                        .hypot(p[1].as_f64().unwrap_or(f64::NAN))
                })
                .fold(0.0, f64::max)
        })
        .unwrap_or(f64::NAN);
    format!(
        "{} | {} | {} | {pole:.pd$} | {} %",
        num(f, "kv_mm_s_per_v", 4),
        num(f, "tau_mech_ms", 3),
        num(f, "tau_elec_ms", 3),
        num(f, "simulated_fit_pct", 2)
    )
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-identify");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("bench folder");
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let cases: &[(&str, &[&str])] = &[
        ("prbs, Eq. 12 corrected", &[]),
        ("chirp 0.5-100 Hz", &["motion.excitation=chirp"]),
        ("step 1 V", &["motion.excitation=step"]),
        ("prbs, plant gain 1.27", &["motion.plant_gain=1.27"]),
        ("prbs, plant gain 0.7", &["motion.plant_gain=0.7"]),
        ("prbs, DC motor with friction", &["motion.plant=dcmotor"]),
        (
            "prbs, ideal H-bridge and encoders",
            &["motion.pwm_counts=0", "motion.encoder_counts_per_mm=0"],
        ),
    ];
    let mut md = String::from(
        "# Offline identification (`pixelstage identify`) on runs of deploy/identify.toml, 10 s lockstep\n\n\
         | case | model | largest coefficient error | kv (mm/s/V) | tau_m (ms) | tau_e (ms) | largest pole modulus | simulated fit | one-step residual |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let mut all = Vec::new();
    for (k, (name, sets)) in cases.iter().enumerate() {
        eprintln!("identify bench: case {} of {}: {name}", k + 1, cases.len());
        let out = root.join(format!("case{k}"));
        let mut c = Command::new(exe);
        c.args(["run", "--quiet", "--launch", "identify", "--out"])
            .arg(&out);
        for s in *sets {
            c.args(["--set", s]);
        }
        let o = c.output().expect("start pixelstage");
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let o = Command::new(exe)
            .arg("identify")
            .arg(&out)
            .output()
            .expect("identify");
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("identify.json")).unwrap()).unwrap();
        let x = &j["axes"][0];
        for (label, key) in [("integrator", "with_integrator"), ("free", "free")] {
            let f = &x[key];
            let err = f["max_coefficient_error_pct"]
                .as_f64()
                .map_or("- (nonlinear plant)".to_string(), |v| format!("{v:.3} %"));
            let _ = writeln!(
                md,
                "| {name} | {label} | {err} | {} | {} nm |",
                cells(f, 5),
                num(f, "residual_rms_nm", 3),
            );
        }
        all.push(serde_json::json!({"case": name, "set": sets, "identify": j}));
    }
    // The first case's run again, its position rounded as a coarser sensor
    // would give it.
    let _ = writeln!(
        md,
        "\n## The PRBS run's position rounded to a sensor's resolution (`--quantize-nm`)\n\n\
         | position step | model | largest coefficient error | kv (mm/s/V) | tau_m (ms) | tau_e (ms) | largest pole modulus | simulated fit |\n\
         |---|---|---|---|---|---|---|---|"
    );
    for q in ["0.1", "1", "17.857", "100"] {
        let dest = root.join(format!("quantized-{q}"));
        let o = Command::new(exe)
            .arg("identify")
            .arg(root.join("case0"))
            .args(["--axis", "x", "--quantize-nm", q, "--out"])
            .arg(&dest)
            .output()
            .expect("identify");
        if !o.status.success() {
            let _ = writeln!(
                md,
                "| {q} nm | - | refused: {} | | | | | |",
                String::from_utf8_lossy(&o.stderr).trim().replace('|', "/")
            );
            continue;
        }
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dest.join("identify.json")).unwrap()).unwrap();
        for (label, key) in [("integrator", "with_integrator"), ("free", "free")] {
            let f = &j["axes"][0][key];
            let _ = writeln!(
                md,
                "| {q} nm | {label} | {} % | {} |",
                num(f, "max_coefficient_error_pct", 2),
                cells(f, 6),
            );
        }
        all.push(serde_json::json!({"quantize_nm": q, "identify": j}));
    }
    let _ = writeln!(
        md,
        "\nThe x axis of each run (y is alike). Simulated plant: Eq. 12 corrected, kv = 0.45971 mm/s/V, tau_m = 22.358 ms, tau_e = 2.256 ms, unless the case says otherwise."
    );
    print!("{md}");
    std::fs::write(root.join("results.md"), &md).expect("results.md");
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&all).unwrap(),
    )
    .expect("results.json");
}
