//! `pixelstage sweep` (issue 18 item 2): the cross product of varied parameters as
//! real lockstep runs of the whole system, in parallel, each point's summary kept;
//! the table and the plots; a rerun resumes (points done are not run again); bad
//! input refused before anything runs.

mod common;

use common::*;

fn csv_rows(dir: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(dir.join("sweep.csv"))
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn a_sweep_runs_the_cross_product_in_parallel_and_resumes() {
    let _g = serial();
    let dir = scratch("sweep");
    let out = dir.join("s");
    let args = |out: &std::path::Path| {
        let mut c = pixelstage();
        c.args([
            "sweep",
            "--vary",
            "vision.tau_ms=50,200",
            "--vary",
            "motion.kp=2,8",
            "--duration",
            "1.5",
            "--jobs",
            "2",
            "--quiet",
            "--out",
        ])
        .arg(out);
        c
    };
    let o = args(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("4 runs (4 run now, 0 done before, 0 failed)"),
        "{text}"
    );
    let rows = csv_rows(&out);
    assert_eq!(rows[0][..3], ["vision.tau_ms", "motion.kp", "seed"]);
    assert_eq!(rows.len(), 5);
    let mut rms = Vec::new();
    for r in &rows[1..] {
        assert_eq!(r[3], "ok", "{r:?}");
        let v: f64 = r[4].parse().unwrap();
        assert!(v > 0.0 && v < 50.0, "{r:?}");
        rms.push(v);
        // Each point is a real run with its overrides in its effective launch file.
        let folder = std::path::PathBuf::from(&r[r.len() - 1]);
        let launch = std::fs::read_to_string(folder.join("launch.toml")).unwrap();
        assert!(launch.contains(&format!("tau_ms = {}", r[0])), "{launch}");
        assert!(launch.contains(&format!("kp = {}", r[1])), "{launch}");
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(folder.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["clock"], "lockstep");
        assert!(
            (s["simulated_s"].as_f64().unwrap() - 1.5).abs() < 0.01,
            "{s}"
        );
    }
    // The gain and the delay change the error.
    rms.sort_by(f64::total_cmp);
    assert!(rms[3] > rms[0] * 1.01, "{rms:?}");
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(j["runs"].as_array().unwrap().len(), 4);
    for key in ["vision.tau_ms", "motion.kp"] {
        let png = out.join(format!("sweep-{key}.png"));
        let img = image::open(&png).unwrap();
        assert!(img.width() > 500, "{}", png.display());
    }

    // Again: nothing to run. With one point's folder gone: that point only.
    let summary = std::path::PathBuf::from(&rows[1][rows[1].len() - 1]).join("summary.json");
    let before = std::fs::metadata(&summary).unwrap().modified().unwrap();
    let o = args(&out).output().unwrap();
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("(0 run now, 4 done before, 0 failed)"),
        "{text}"
    );
    assert_eq!(
        std::fs::metadata(&summary).unwrap().modified().unwrap(),
        before
    );
    std::fs::remove_dir_all(std::path::PathBuf::from(&rows[2][rows[2].len() - 1])).unwrap();
    let o = args(&out).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("(1 run now, 3 done before, 0 failed)"),
        "{text}"
    );
    // The table again, the rerun point's figures the same (the run is
    // deterministic); the wall time is known only for runs made now.
    let again = csv_rows(&out);
    assert_eq!(again.len(), rows.len());
    for (a, b) in rows.iter().zip(&again) {
        let pick = |r: &Vec<String>| {
            let mut v: Vec<String> = r[..8].to_vec();
            v.push(r[10].clone());
            v
        };
        assert_eq!(pick(a), pick(b));
    }
}

#[test]
fn seeds_are_runs_of_their_own_and_bad_sweeps_are_refused_before_anything_runs() {
    let _g = serial();
    let dir = scratch("sweep-seeds");
    let out = dir.join("s");
    let o = pixelstage()
        .args([
            "sweep",
            "--vary",
            "motion.kp=4.2",
            "--seeds",
            "2",
            "--duration",
            "1",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = csv_rows(&out);
    assert_eq!(rows.len(), 3);
    assert_ne!(rows[1][1], rows[2][1], "{rows:?}");
    assert_ne!(
        rows[1][3], rows[2][3],
        "two seeds, the same error: {rows:?}"
    );

    for (args, says) in [
        (vec!["--duration", "1"], "nothing to vary"),
        (vec!["--vary", "vision.tau_ms=50,-3"], "vision.tau_ms = -3"),
        (vec!["--vary", "vision.nosuch=1"], "nosuch"),
        (vec!["--vary", "vision.tau_ms=50,,100"], "empty value"),
        (
            vec!["--vary", "vision.tau_ms=50", "--jobs", "0"],
            "--jobs 0",
        ),
        (
            vec!["--vary", "vision.tau_ms=50", "--seeds", "1001"],
            "--seeds 1001",
        ),
    ] {
        let bad = dir.join("bad");
        let o = pixelstage()
            .arg("sweep")
            .args(&args)
            .arg("--out")
            .arg(&bad)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(says), "{args:?}: {e}");
        assert!(!bad.exists(), "{args:?}: a folder was made");
    }
}
