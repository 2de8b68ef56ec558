//! Lockstep speed of the default simulation: simulated seconds per wall-clock second,
//! for the full default run and, as the baseline measured in the same run, the same
//! launch file with the camera slowed to one frame per run (so the clock barrier and
//! the servo loop alone set the speed). Also the default run's tracking error.
//!
//! Run: `cargo bench -p pixelstage --bench lockstep` (results also in
//! target/bench-lockstep/results.json).

use std::path::{Path, PathBuf};
use std::process::Command;

fn run(launch: Option<&Path>, out: &Path) -> serde_json::Value {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pixelstage"));
    c.args(["run", "--quiet", "--out"]).arg(out);
    if let Some(l) = launch {
        c.arg("--launch").arg(l);
    }
    let o = c.output().expect("start pixelstage");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary is JSON")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-lockstep");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let base_launch = dir.join("barrier-only.toml");
    let text = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT
        .replace("frame_period_ms = 20.0", "frame_period_ms = 10000.0");
    std::fs::write(&base_launch, text).expect("write launch");
    let reps = 5;
    let (mut full, mut base) = (Vec::new(), Vec::new());
    let mut last = serde_json::Value::Null;
    for i in 0..reps {
        // Interleave so that drift in the machine's speed affects both alike.
        let s = run(None, &dir.join(format!("full-{i}")));
        full.push(s["sim_s_per_wall_s"].as_f64().unwrap());
        last = s;
        let s = run(Some(&base_launch), &dir.join(format!("base-{i}")));
        base.push(s["sim_s_per_wall_s"].as_f64().unwrap());
    }
    let (f, b) = (median(full.clone()), median(base.clone()));
    let t = &last["tracking_error_um"]["radial"];
    println!("default simulation (square, tau 100 ms, 10 s simulated), {reps} runs:");
    println!("  full run:      {f:6.1} simulated s per wall s (runs: {full:.1?})");
    println!("  barrier only:  {b:6.1} simulated s per wall s (camera 1 frame per run)");
    println!("  full / barrier-only: {:.2}", f / b);
    println!(
        "  tracking error: RMS {:.3} um, max {:.3} um, measurements {}",
        t["rms_um"].as_f64().unwrap(),
        t["max_um"].as_f64().unwrap(),
        last["measurements_received"]
    );
    let results = serde_json::json!({
        "full_sim_s_per_wall_s": f,
        "barrier_only_sim_s_per_wall_s": b,
        "full_runs": full,
        "barrier_only_runs": base,
        "tracking_error_um": last["tracking_error_um"],
    });
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).unwrap(),
    )
    .expect("write results");
}
