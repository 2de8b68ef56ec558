//! Path planning figures: tracking error (true position against the desired path)
//! on the default square and a 2 mm circle at tau = 100 ms and 300 ms, for plain
//! display of the path, the paper's predictive planner (smooth and instantaneous
//! correction) and the model planner (the setpoint corrected on a simulation of the
//! loop on the nominal plant before the run), through the full system; and the
//! model planner on plants it does not know (gain 1.27x its model; the DC motor
//! with friction). The error is taken against the desired path (not the planners'
//! setpoints).
//!
//! Run: `cargo bench -p pixelstage --bench planning` (results in
//! target/bench-planning/results.json).

use std::path::{Path, PathBuf};

/// RMS and max of |desired - true| from a run's trace, with the desired path taken
/// from the plain run's commands (the same path, sampled the same way).
fn errors(trace: &Path, desired: &[(f64, f64)]) -> (f64, f64) {
    let text = std::fs::read_to_string(trace).expect("trace.csv");
    let (mut s2, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for (k, line) in text.lines().skip(1).enumerate() {
        let f: Vec<f64> = line
            .split(',')
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect();
        let Some(&(dx, dy)) = desired.get(k) else {
            break;
        };
        let e = (dx - f[3]).hypot(dy - f[4]);
        if e.is_finite() {
            s2 += e * e;
            max = max.max(e);
            n += 1;
        }
    }
    ((s2 / n.max(1) as f64).sqrt(), max)
}

fn commands(trace: &Path) -> Vec<(f64, f64)> {
    std::fs::read_to_string(trace)
        .expect("trace.csv")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect();
            (f[1], f[2])
        })
        .collect()
}

/// Run `text` (a launch file; written into `launch_dir` so that relative paths in it
/// resolve) with each planner; returns the printed line's figures and the JSON row.
fn compare(
    tag: &str,
    text: &str,
    launch_dir: &Path,
    out_dir: &Path,
    planners: &[&str],
) -> (String, serde_json::Map<String, serde_json::Value>) {
    let mut row = serde_json::Map::new();
    let mut line = String::new();
    let mut desired = Vec::new();
    for &planner in planners {
        let t = pixelstage::report::set_launch_key(text, "planner", &format!("\"{planner}\""));
        let name = format!("{tag}-{planner}");
        let launch = launch_dir.join(format!(".bench-{name}.toml"));
        std::fs::write(&launch, t).expect("write launch");
        let out = out_dir.join(&name);
        pixelstage::report::run_launch_or_fail(
            env!("CARGO_BIN_EXE_pixelstage"),
            &launch,
            &out,
            &name,
        );
        let _ = std::fs::remove_file(&launch);
        let trace = out.join("trace.csv");
        if planner == "plain" {
            desired = commands(&trace);
        }
        let (rms, max) = errors(&trace, &desired);
        line.push_str(&format!("{rms:9.3} / {max:9.3}  "));
        row.insert(
            planner.into(),
            serde_json::json!({"rms_um": rms, "max_um": max}),
        );
    }
    (line, row)
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-planning");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let base = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT;
    let mut results = serde_json::Map::new();
    println!("tracking error |desired - true|, RMS / max um (full system, lockstep, 10 s):");
    println!("   path    tau     plain              smooth             instantaneous      model");
    let all = ["plain", "smooth", "instantaneous", "model"];
    for kind in ["square", "circle"] {
        for tau in [100, 300] {
            let text = base
                .replacen("kind = \"square\" ", &format!("kind = \"{kind}\"  "), 1)
                .replacen("tau_ms = 100.0", &format!("tau_ms = {tau}.0"), 1);
            let (line, row) = compare(&format!("{kind}-{tau}"), &text, &dir, &dir, &all);
            println!("   {kind:<7} {tau} ms {line}");
            results.insert(format!("{kind}-{tau}ms"), row.into());
        }
    }
    // The paper's Fig. 15-22 path (deploy/paper-fig15-tau*.toml), run from deploy/
    // so that its CSV path resolves.
    let deploy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    for tau in [100, 300] {
        // The merged document (the file extends sim.toml): every field, to edit.
        let text = pixelstage_interfaces::launch::Launch::load_with_text(
            &deploy.join(format!("paper-fig15-tau{tau}.toml")),
        )
        .expect("launch file")
        .1;
        let (line, row) = compare(&format!("fig15-{tau}"), &text, &deploy, &dir, &all);
        println!("   {:<7} {tau} ms {line}", "fig15");
        results.insert(format!("fig15-{tau}ms"), row.into());
    }
    // The model planner on plants its model does not know.
    println!("square, tau 100 ms, plants the model planner does not know:   plain / model");
    for (tag, from, to) in [
        ("gain127", "plant_gain = 1.0 ", "plant_gain = 1.27"),
        (
            "dcmotor",
            "plant = \"corrected\" ",
            "plant = \"dcmotor\"   ",
        ),
    ] {
        let text = base.replacen(from, to, 1);
        assert_ne!(text, base, "edit {from:?} does not apply");
        let (line, row) = compare(
            &format!("square-100-{tag}"),
            &text,
            &dir,
            &dir,
            &["plain", "model"],
        );
        println!("   {tag:<10} {line}");
        results.insert(format!("square-100ms-{tag}"), row.into());
    }
    // The error along the square, plain against the model planner.
    let desired = commands(&dir.join("square-100-plain/trace.csv"));
    let series = |name: &str| -> Vec<(f64, f64)> {
        let text = std::fs::read_to_string(dir.join(name).join("trace.csv")).expect("trace");
        text.lines()
            .skip(1)
            .zip(&desired)
            .map(|(l, d)| {
                let f: Vec<f64> = l
                    .split(',')
                    .map(|v| v.parse().unwrap_or(f64::NAN))
                    .collect();
                (f[0], (d.0 - f[3]).hypot(d.1 - f[4]))
            })
            .collect()
    };
    use pixelstage::report::{plot_series, Series, PALETTE};
    plot_series(
        &dir.join("square_error.png"),
        "square, tau = 100 ms: |desired - true|",
        "t, s",
        "error, um",
        &[
            Series {
                label: "plain display",
                points: series("square-100-plain"),
                color: PALETTE[0],
                markers: false,
            },
            Series {
                label: "model planner",
                points: series("square-100-model"),
                color: PALETTE[1],
                markers: false,
            },
        ],
    )
    .expect("plot");
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("write results");
}
