//! Sweep throughput (issue 18 item 2): `pixelstage sweep` of the default launch file
//! (lockstep, 2 s simulated per run) with 2, 4 and 8 points on one job, and 8 points
//! on two jobs, each from a fresh folder; runs per minute with 1 and 2 jobs and how
//! the wall time grows with the number of points (a line fitted to wall time
//! against points: seconds per point and the fixed cost).
//!
//! Run: `cargo bench -p pixelstage --bench sweep` (results in
//! target/bench-sweep/results.md and results.json).

use std::path::PathBuf;
use std::time::Instant;

fn sweep(root: &std::path::Path, tag: &str, points: usize, jobs: usize) -> f64 {
    let out = root.join(tag);
    let _ = std::fs::remove_dir_all(&out);
    let kps: Vec<String> = (0..points).map(|i| format!("{}", 2.0 + i as f64)).collect();
    let t0 = Instant::now();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pixelstage"))
        .args(["sweep", "--quiet", "--duration", "2", "--jobs"])
        .arg(jobs.to_string())
        .arg("--vary")
        .arg(format!("motion.kp={}", kps.join(",")))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("start pixelstage sweep");
    assert!(
        o.status.success(),
        "{tag}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    t0.elapsed().as_secs_f64()
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-sweep");
    std::fs::create_dir_all(&root).expect("bench folder");
    let mut by_points = Vec::new();
    for n in [2usize, 4, 8] {
        let w = sweep(&root, &format!("j1-n{n}"), n, 1);
        println!("  {n} points, 1 job: {w:.2} s");
        by_points.push((n as f64, w));
    }
    let w2 = sweep(&root, "j2-n8", 8, 2);
    println!("  8 points, 2 jobs: {w2:.2} s");
    let w1 = by_points[2].1;
    let per_min = |w: f64| 8.0 / w * 60.0;
    let (slope, _, _) = pixelstage::paper::commands::linear_fit(&by_points);
    let intercept = {
        let n = by_points.len() as f64;
        let mx = by_points.iter().map(|p| p.0).sum::<f64>() / n;
        let my = by_points.iter().map(|p| p.1).sum::<f64>() / n;
        my - slope * mx
    };
    let md = format!(
        "# Sweep throughput (`cargo bench -p pixelstage --bench sweep`)\n\n\
         Default launch file, lockstep, 2 s simulated per run, a point per value of motion.kp.\n\n\
         | | wall time | runs per minute |\n|---|---|---|\n\
         | 2 points, 1 job | {:.2} s | {:.1} |\n| 4 points, 1 job | {:.2} s | {:.1} |\n| 8 points, 1 job | {:.2} s | {:.1} |\n| 8 points, 2 jobs | {:.2} s | {:.1} |\n\n\
         2 jobs against 1 on 8 points: {:.2}x the runs per minute. Wall time against points (1 job): {:.3} s per point + {:.3} s.\n",
        by_points[0].1,
        by_points[0].0 / by_points[0].1 * 60.0,
        by_points[1].1,
        by_points[1].0 / by_points[1].1 * 60.0,
        w1,
        per_min(w1),
        w2,
        per_min(w2),
        w1 / w2,
        slope,
        intercept
    );
    print!("{md}");
    std::fs::write(root.join("results.md"), &md).expect("results.md");
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "wall_s_by_points_one_job": by_points,
            "wall_s_8_points_two_jobs": w2,
            "runs_per_minute": {"one_job": per_min(w1), "two_jobs": per_min(w2)},
            "two_over_one": w1 / w2,
            "s_per_point": slope,
            "fixed_s": intercept,
        }))
        .expect("json"),
    )
    .expect("results.json");
}
