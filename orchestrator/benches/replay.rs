//! Record and replay (issue 13): the default run recorded with its frames, then
//! each role replayed against the record; for each, whether every message on its
//! channels is bit-exact, how many were compared, and the replay's wall-clock time
//! against the recorded run's (measured in the same bench run).
//!
//! Run: `cargo bench -p pixelstage --bench replay` (about a minute; table.md and
//! results.json in target/bench-replay/). `REPLAY_SECONDS` sets the simulated
//! duration (10).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn json(p: &Path) -> serde_json::Value {
    let b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_slice(&b).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-replay");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("bench folder");
    let exe = env!("CARGO_BIN_EXE_pixelstage");
    let secs: f64 = std::env::var("REPLAY_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0_f64)
        .clamp(0.5, 600.0);
    // The same run without a record, for the cost of recording.
    let plain = root.join("not-recorded");
    let o = Command::new(exe)
        .args(["run", "--quiet", "--duration"])
        .arg(secs.to_string())
        .arg("--out")
        .arg(&plain)
        .output()
        .expect("start pixelstage");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plain_wall = json(&plain.join("summary.json"))["wall_s"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let rec = root.join("recorded");
    eprintln!("replay bench: recording the default run ({secs} s) with frames");
    let t0 = std::time::Instant::now();
    let o = Command::new(exe)
        .args(["run", "--quiet", "--record-frames", "--duration"])
        .arg(secs.to_string())
        .arg("--out")
        .arg(&rec)
        .output()
        .expect("start pixelstage");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec_cmd_s = t0.elapsed().as_secs_f64();
    let s = json(&rec.join("summary.json"));
    let rec_wall = s["wall_s"].as_f64().unwrap_or(f64::NAN);
    let mb = s["record"]["bytes"].as_f64().unwrap_or(0.0) / 1e6;
    let mut table = format!(
        "Recorded: the default run, {secs} s simulated, {rec_wall:.2} s wall ({rec_cmd_s:.2} s with start and reports), record {mb:.1} MB with frames; the same run not recorded: {plain_wall:.2} s wall (recording costs {:.2}x).\n\n| replayed | bit-exact | messages compared | first difference | replay wall | recorded wall / replay wall |\n|---|---|---|---|---|---|\n",
        rec_wall / plain_wall
    );
    let mut results = Vec::new();
    for roles in [
        "locator",
        "camera",
        "motion",
        "supervisor",
        "motion,supervisor",
        "motion,supervisor,camera,locator",
    ] {
        eprintln!("replay bench: --role {roles}");
        let out = root.join(format!("replay-{}", roles.replace(',', "-")));
        let o = Command::new(exe)
            .args(["replay", "--quiet", "--role", roles, "--out"])
            .arg(&out)
            .arg(&rec)
            .output()
            .expect("start pixelstage replay");
        if o.status.code() == Some(2) {
            panic!("{roles}: {}", String::from_utf8_lossy(&o.stderr));
        }
        let r = json(&out.join("replay.json"));
        let n: u64 = r["channels"]
            .as_array()
            .map(|c| c.iter().filter_map(|c| c["recorded"].as_u64()).sum())
            .unwrap_or(0);
        let wall = r["replay_wall_s"].as_f64().unwrap_or(f64::NAN);
        let first = r.get("first_difference").map_or("-".to_string(), |d| {
            format!("{} message {}: {}", d["channel"], d["message"], d["what"])
        });
        let _ = writeln!(
            table,
            "| {roles} | {} | {n} | {} | {wall:.2} s | {:.2} |",
            if r["bit_exact"] == true {
                "yes"
            } else {
                "**no**"
            },
            first.chars().take(120).collect::<String>(),
            rec_wall / wall
        );
        results.push(serde_json::json!({"roles": roles, "report": r}));
    }
    if !plain_wall.is_finite() {
        eprintln!("replay bench: the run without a record has no wall time");
    }
    print!("{table}");
    std::fs::write(root.join("table.md"), &table).expect("write table");
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("write results");
    eprintln!("replay bench: {}", root.join("table.md").display());
}
