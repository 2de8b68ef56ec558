//! The disturbance observer's bandwidth (`[motion] dob_hz`, `servo::Dob`): the
//! default square (tau = 100 ms, the paper's PI) through the full system on the
//! plants of the robustness bench that need it most (gain 0.7 and 1.4, the DC motor
//! with friction, the moving mass doubled at 5 s) at 5-80 Hz, against the observer
//! off. Per case the radial error |command - true| (RMS and max over the run) and
//! the drive's noise (RMS of its change from one tick to the next, V). Then, per
//! bandwidth, the largest plant gain of 1.5-6 that the loop still tracks within
//! 10 um (where the observer's inner loop gives up). Last, the nominal plant with
//! the model planner, the observer off and at 40 Hz, over six noise seeds.
//!
//! Run: `cargo bench -p pixelstage --bench dob` (about 4 minutes; table.md,
//! results.json and dob.png in target/bench-dob/).

use std::fmt::Write as _;
use std::path::PathBuf;

use pixelstage::report::{
    plot_series, run_launch_or_fail, set_launch_key, trace_figures, Series, PALETTE,
};

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join("target/bench-dob");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("output folder");
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let base = std::fs::read_to_string(root.join("deploy/sim.toml")).expect("sim.toml");
    let run = |tag: &str, edits: &[(&str, String)]| {
        let mut text = base.clone();
        for (k, v) in edits {
            text = set_launch_key(&text, k, v);
        }
        let launch = dir.join(format!("{tag}.toml"));
        std::fs::write(&launch, &text).expect("launch");
        let out = dir.join(tag);
        run_launch_or_fail(exe, &launch, &out, tag);
        trace_figures(&out.join("trace.csv"), 5.0, 12.0)
    };
    let bandwidths: [f64; 6] = [0.0, 5.0, 10.0, 20.0, 40.0, 80.0];
    let plants: [(&str, (&str, &str)); 5] = [
        ("nominal", ("plant_gain", "1.0")),
        ("gain 0.7", ("plant_gain", "0.7")),
        ("gain 1.4", ("plant_gain", "1.4")),
        ("dc motor", ("plant", "\"dcmotor\"")),
        ("mass x2 at 5 s", ("inertia_step_s", "5.0")),
    ];
    let mut table = String::from("| plant |");
    for b in bandwidths {
        if b == 0.0 {
            table.push_str(" off |");
        } else {
            let _ = write!(table, " {b} Hz |");
        }
    }
    table.push('\n');
    table.push_str(&"|---".repeat(bandwidths.len() + 1));
    table.push_str("|\n");
    let mut results = Vec::new();
    let mut points: Vec<Vec<(f64, f64)>> = vec![Vec::new(); plants.len()];
    for (pi, (name, (key, value))) in plants.iter().enumerate() {
        let mut line = format!("| {name} |");
        for b in bandwidths {
            let tag = format!("{}-{b}", name.replace(' ', ""));
            let f = run(
                &tag,
                &[(key, value.to_string()), ("dob_hz", format!("{b:.1}"))],
            );
            let _ = write!(
                line,
                " {:.2} / {:.1} um, {:.3} V |",
                f.rms_um, f.max_um, f.drive_step_rms_v
            );
            if b > 0.0 {
                points[pi].push((b.log10(), f.rms_um.max(1e-3).log10()));
            }
            results.push(
                serde_json::json!({"plant": name, "dob_hz": b, "rms_um": f.rms_um,
                "max_um": f.max_um, "drive_step_rms_v": f.drive_step_rms_v,
                "saturated_share": f.saturated}),
            );
        }
        println!("{line}");
        let _ = writeln!(table, "{line}");
    }
    // Where the inner loop gives up: the largest plant gain tracked within 10 um.
    let gains = [1.5, 2.0, 3.0, 4.0, 6.0];
    let mut edges = String::from(
        "| bandwidth | largest plant gain (of 1.5, 2, 3, 4, 6) tracked within 10 um |\n|---|---|\n",
    );
    for b in &bandwidths[1..] {
        let mut best = None;
        for g in gains {
            let f = run(
                &format!("edge-{b}-{g}"),
                &[("plant_gain", g.to_string()), ("dob_hz", format!("{b:.1}"))],
            );
            if f.max_um < 10.0 {
                best = Some(g);
            } else {
                break;
            }
        }
        let cell = best.map_or("none".to_string(), |g| g.to_string());
        println!("  {b} Hz: largest gain tracked {cell}");
        let _ = writeln!(edges, "| {b} Hz | {cell} |");
        results.push(serde_json::json!({"dob_hz": b, "largest_gain_tracked": best}));
    }
    // The nominal plant with the model planner, the default against the observer
    // off, over six sensor-noise seeds (one seed's figure is within the spread).
    let mut seeds = String::from(
        "| observer | RMS against the desired path per seed 1-6, um | mean | standard deviation |\n|---|---|---|---|\n",
    );
    for b in [0.0, 40.0] {
        let rms: Vec<f64> = (1..=6)
            .map(|seed| {
                let tag = format!("model-{b}-{seed}");
                let text = [
                    ("planner", "\"model\"".to_string()),
                    ("dob_hz", format!("{b:.1}")),
                    ("seed", seed.to_string()),
                ]
                .iter()
                .fold(base.clone(), |t, (k, v)| set_launch_key(&t, k, v));
                let launch = dir.join(format!("{tag}.toml"));
                std::fs::write(&launch, &text).expect("launch");
                let out = dir.join(&tag);
                run_launch_or_fail(exe, &launch, &out, &tag);
                let s: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(out.join("summary.json")).expect("summary"),
                )
                .expect("summary.json");
                s["tracking_error_vs_path_um"]["rms_um"]
                    .as_f64()
                    .expect("error against the desired path")
            })
            .collect();
        let mean = rms.iter().sum::<f64>() / rms.len() as f64;
        let sd =
            (rms.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (rms.len() - 1) as f64).sqrt();
        let cells: Vec<String> = rms.iter().map(|r| format!("{r:.4}")).collect();
        let line = format!(
            "| {} | {} | {mean:.4} | {sd:.4} |",
            if b == 0.0 {
                "off".to_string()
            } else {
                format!("{b} Hz")
            },
            cells.join(", ")
        );
        println!("model planner, nominal plant: {line}");
        let _ = writeln!(seeds, "{line}");
        results.push(
            serde_json::json!({"model_planner_dob_hz": b, "rms_um_per_seed": rms,
            "mean_um": mean, "sd_um": sd}),
        );
    }
    let series: Vec<Series> = plants
        .iter()
        .enumerate()
        .map(|(i, (name, _))| Series {
            label: name,
            points: points[i].clone(),
            color: PALETTE[i],
            markers: true,
        })
        .collect();
    plot_series(
        &dir.join("dob.png"),
        "square, tau 100 ms, paper's PI: error against the observer's bandwidth",
        "log10 bandwidth, Hz",
        "log10 RMS error, um",
        &series,
    )
    .expect("plot");
    std::fs::write(dir.join("table.md"), format!("{table}\n{edges}\n{seeds}")).expect("table");
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("results");
    println!("{edges}written: {}", dir.display());
}
