//! The cost of running over hosts (issue 15): the default simulation on one host
//! (deploy/sim.toml) against the same experiment split over the paper's three hosts
//! (deploy/three-hosts.toml, each host an agent in its own iceoryx2 domain, joined
//! only by zenoh over loopback: a floor for a real network), measured in one run,
//! interleaved so that the machine's drift affects both alike:
//!
//! - lockstep speed (simulated s per wall s), and that both traces are identical;
//! - realtime: the tracking error of the default square, and per channel the
//!   publish-to-receive latency p50 / p99, with the added latency of each channel
//!   that crosses hosts.
//!
//! Run: `cargo bench -p pixelstage --bench hosts` (results also in
//! target/bench-hosts/results.json).

use std::path::{Path, PathBuf};
use std::process::Command;

/// One run of `launch` (none: the default, on one host; else with its agents).
fn run(
    dir: &Path,
    name: &str,
    launch: Option<&Path>,
    args: &[&str],
) -> (serde_json::Value, Vec<u8>) {
    let out = dir.join(name);
    let _ = std::fs::remove_dir_all(&out);
    let mut c = Command::new(env!("CARGO_BIN_EXE_pixelstage"));
    c.args(["run", "--quiet", "--out"]).arg(&out).args(args);
    if let Some(l) = launch {
        c.arg("--launch").arg(l).arg("--spawn-agents");
    }
    let o = c.output().expect("start pixelstage");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let trace = std::fs::read(out.join("trace.csv")).expect("trace.csv");
    (serde_json::from_str(&text).expect("summary is JSON"), trace)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The host of the role a latency series is measured at or published by, in the
/// three-host split.
fn host_of(role: &str) -> &'static str {
    match role {
        "supervisor" => "laptop",
        "camera" | "locator" => "vision",
        _ => "crio",
    }
}

/// The publishing role of a channel's series name.
fn producer(channel: &str) -> Option<&'static str> {
    Some(match channel {
        "display" | "setpoint" | "plant-model" => "supervisor",
        "stage-truth" | "telemetry" => "motion",
        "measurement" => "locator",
        "frames" => "camera",
        _ => return None,
    })
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-hosts");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let reps = 3;
    let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    let three_hosts = deploy.join("three-hosts.toml");
    // The same split with the locator on crio: the frames cross from vision.
    let frames_cross = dir.join("frames-cross.toml");
    let text = std::fs::read_to_string(&three_hosts).expect("deploy/three-hosts.toml");
    let text =
        text.replace(
            "extends = \"sim.toml\"",
            &format!(
                "extends = {:?}",
                deploy.join("sim.toml").display().to_string()
            ),
        )
        .replace(
            "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
            "name = \"locator\"\nrole = \"locator\"\nhost = \"crio\"",
        ) + "\n[run]\nframes_cross_hosts = true\n";
    std::fs::write(&frames_cross, text).expect("write launch");
    // Lockstep speed.
    let (mut one, mut three, mut framed) = (Vec::new(), Vec::new(), Vec::new());
    let mut identical = true;
    for i in 0..reps {
        let (s1, t1) = run(&dir, &format!("ls-one-{i}"), None, &[]);
        let (s3, t3) = run(&dir, &format!("ls-three-{i}"), Some(&three_hosts), &[]);
        let (sf, tf) = run(&dir, &format!("ls-frames-{i}"), Some(&frames_cross), &[]);
        one.push(s1["sim_s_per_wall_s"].as_f64().unwrap());
        three.push(s3["sim_s_per_wall_s"].as_f64().unwrap());
        framed.push(sf["sim_s_per_wall_s"].as_f64().unwrap());
        identical &= t1 == t3 && t1 == tf;
    }
    let (o, t, f) = (
        median(one.clone()),
        median(three.clone()),
        median(framed.clone()),
    );
    println!("lockstep, default run (10 s simulated), {reps} runs each, interleaved:");
    println!("  one host:                 {o:5.2} simulated s per wall s ({one:.2?})");
    println!("  three hosts:              {t:5.2} simulated s per wall s ({three:.2?})");
    println!("  three hosts, frames cross: {f:5.2} simulated s per wall s ({framed:.2?})");
    println!(
        "  three / one: {:.2}; frames crossing / three: {:.2}",
        t / o,
        f / t
    );
    println!("  traces identical byte for byte (all three): {identical}");
    // Realtime: tracking and latency.
    let mut rt: [Vec<serde_json::Value>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let launches = [
        None,
        Some(three_hosts.as_path()),
        Some(frames_cross.as_path()),
    ];
    for i in 0..reps {
        for (k, l) in launches.iter().enumerate() {
            let name = format!("rt-{k}-{i}");
            let (s, _) = run(&dir, &name, *l, &["--clock", "realtime", "--duration", "6"]);
            rt[k].push(s);
        }
    }
    let rms = |v: &[serde_json::Value]| -> Vec<f64> {
        v.iter()
            .map(|s| s["tracking_error_um"]["radial"]["rms_um"].as_f64().unwrap())
            .collect()
    };
    let maxe = |v: &[serde_json::Value]| -> Vec<f64> {
        v.iter()
            .map(|s| s["tracking_error_um"]["radial"]["max_um"].as_f64().unwrap())
            .collect()
    };
    let (r1, r3) = (rms(&rt[0]), rms(&rt[1]));
    let (m1, m3) = (maxe(&rt[0]), maxe(&rt[1]));
    println!("realtime, default square, 6 s, {reps} runs each, interleaved:");
    println!(
        "  tracking RMS / max, one host:    {:.3} / {:.3} um (RMS {r1:.3?})",
        median(r1.clone()),
        median(m1.clone())
    );
    println!(
        "  tracking RMS / max, three hosts: {:.3} / {:.3} um (RMS {r3:.3?})",
        median(r3.clone()),
        median(m3.clone())
    );
    let missed = |v: &[serde_json::Value]| -> Vec<u64> {
        v.iter()
            .map(|s| s["missed_ticks"].as_u64().unwrap_or(0))
            .collect()
    };
    println!(
        "  servo ticks missed, one host {:?}, three hosts {:?}",
        missed(&rt[0]),
        missed(&rt[1])
    );
    // Latency per series: the median over the runs of each run's p50 and p99.
    let mut series: Vec<String> = rt[1][0]["latency"]
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    series.sort();
    let pick = |v: &[serde_json::Value], name: &str, q: &str| -> Option<f64> {
        let xs: Vec<f64> = v
            .iter()
            .filter_map(|s| s["latency"][name][q].as_f64())
            .collect();
        (!xs.is_empty()).then(|| median(xs))
    };
    println!("  latency per series (publish to receive), us: one host p50 / p99 -> three hosts p50 / p99 (added p50 / p99)");
    let mut table = Vec::new();
    for name in &series {
        let (channel, at) = name.split_once('@').unwrap_or((name, ""));
        let crosses = producer(channel).is_some_and(|p| host_of(p) != host_of(at));
        let (a50, a99) = (pick(&rt[0], name, "p50_us"), pick(&rt[0], name, "p99_us"));
        let (b50, b99) = (pick(&rt[1], name, "p50_us"), pick(&rt[1], name, "p99_us"));
        let (Some(a50), Some(a99), Some(b50), Some(b99)) = (a50, a99, b50, b99) else {
            continue;
        };
        println!(
            "    {name:34} {a50:9.1} / {a99:9.1} -> {b50:9.1} / {b99:9.1}  ({:+.1} / {:+.1}){}",
            b50 - a50,
            b99 - a99,
            if crosses { "  crosses hosts" } else { "" }
        );
        table.push(serde_json::json!({
            "series": name, "crosses_hosts": crosses,
            "one_host_p50_us": a50, "one_host_p99_us": a99,
            "three_hosts_p50_us": b50, "three_hosts_p99_us": b99,
            "added_p50_us": b50 - a50, "added_p99_us": b99 - a99,
        }));
    }
    let fr = |k: usize, q: &str| pick(&rt[k], "frames@locator", q).unwrap_or(f64::NAN);
    println!(
        "  frames (640 x 480, 8 bit) crossing vision -> crio, frames@locator p50 / p99: {:.1} / {:.1} us (within vision: {:.1} / {:.1} us); tracking RMS {:.3?} um",
        fr(2, "p50_us"),
        fr(2, "p99_us"),
        fr(1, "p50_us"),
        fr(1, "p99_us"),
        rms(&rt[2])
    );
    let results = serde_json::json!({
        "lockstep_frames_cross_sim_s_per_wall_s": framed,
        "realtime_frames_cross": {
            "frames_at_locator_p50_us": fr(2, "p50_us"), "frames_at_locator_p99_us": fr(2, "p99_us"),
            "within_vision_p50_us": fr(1, "p50_us"), "within_vision_p99_us": fr(1, "p99_us"),
            "tracking_rms_um": rms(&rt[2]),
        },
        "lockstep_one_host_sim_s_per_wall_s": one,
        "lockstep_three_hosts_sim_s_per_wall_s": three,
        "lockstep_three_over_one": t / o,
        "lockstep_traces_identical": identical,
        "realtime_tracking_rms_um": {"one_host": r1, "three_hosts": r3},
        "realtime_tracking_max_um": {"one_host": m1, "three_hosts": m3},
        "realtime_missed_ticks": {"one_host": missed(&rt[0]), "three_hosts": missed(&rt[1])},
        "latency": table,
    });
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).unwrap(),
    )
    .expect("write results");
}
