//! Offline identification (issue 17 item 3): `pixelstage run --launch identify`
//! records a run with a test signal on the drive, `pixelstage identify RUN_DIR`
//! recovers the simulated plant from it.

mod common;

use common::*;

fn identify(dir: &std::path::Path) -> (std::process::Output, serde_json::Value) {
    let o = pixelstage().arg("identify").arg(dir).output().unwrap();
    let j = std::fs::read(dir.join("identify.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(serde_json::Value::Null);
    (o, j)
}

fn worst(j: &serde_json::Value, model: &str) -> f64 {
    j["axes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a[model]["max_coefficient_error_pct"].as_f64().unwrap())
        .fold(0.0, f64::max)
}

#[test]
fn each_excitation_recovers_the_simulated_plant_within_one_percent() {
    let _g = serial();
    let dir = scratch("identify");
    for (name, sets, gain) in [
        ("prbs", vec![], 1.0),
        (
            "chirp-gain",
            vec!["motion.excitation=chirp", "motion.plant_gain=1.27"],
            1.27,
        ),
        (
            "step-light",
            vec!["motion.excitation=step", "motion.plant_gain=0.7"],
            0.7,
        ),
    ] {
        let out = dir.join(name);
        let mut args = vec![
            "--launch",
            "identify",
            "--duration",
            "5",
            "--out",
            out.to_str().unwrap(),
        ];
        for s in &sets {
            args.extend(["--set", s]);
        }
        let o = run(&args);
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (o, j) = identify(&out);
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            text.contains("axis x:") && text.contains("axis y:") && text.contains("poles"),
            "{text}"
        );
        assert!(out.join("identify.png").is_file());
        assert!(worst(&j, "with_integrator") < 1.0, "{name}: {text}");
        for a in j["axes"].as_array().unwrap() {
            let w = &a["with_integrator"];
            let kv = w["kv_mm_s_per_v"].as_f64().unwrap();
            assert!(
                (kv / (0.45971 * gain) - 1.0).abs() < 0.01,
                "{name}: kv {kv}"
            );
            // A free fit finds the same plant, its integrator pole on z = 1.
            let f = &a["free"];
            assert!(
                f["max_coefficient_error_pct"].as_f64().unwrap() < 1.0,
                "{text}"
            );
            let tm = w["tau_mech_ms"].as_f64().unwrap();
            assert!((tm / 22.358 - 1.0).abs() < 0.01, "{name}: tau_m {tm}");
            assert!(w["simulated_fit_pct"].as_f64().unwrap() > 95.0, "{text}");
        }
    }
}

#[test]
fn a_run_without_excitation_or_with_a_broken_trace_is_refused_by_name() {
    let _g = serial();
    let dir = scratch("identify-refused");
    // Held at the origin with nothing added to the drive: nothing to identify.
    let still = dir.join("still");
    let o = run(&[
        "--launch",
        "identify",
        "--duration",
        "2",
        "--set",
        "motion.excitation=none",
        "--out",
        still.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (o, _) = identify(&still);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("axis x") && err.contains("never changes"),
        "{err}"
    );
    assert!(!still.join("identify.json").exists());

    // A trace with a tick missing: named by its line; the run's files untouched.
    let gap = dir.join("gap");
    let o = run(&[
        "--launch",
        "identify",
        "--duration",
        "2",
        "--out",
        gap.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let trace = std::fs::read_to_string(gap.join("trace.csv")).unwrap();
    let mut lines: Vec<&str> = trace.lines().collect();
    lines.remove(1000);
    std::fs::write(gap.join("trace.csv"), lines.join("\n")).unwrap();
    let summary = std::fs::read(gap.join("summary.json")).unwrap();
    let (o, _) = identify(&gap);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("trace.csv: line 1001: t_s = 1.000 after 0.998"),
        "{err}"
    );
    assert_eq!(std::fs::read(gap.join("summary.json")).unwrap(), summary);
    // Eq. 12 as printed is unstable under this loop too: the run diverges, and
    // identify says so rather than fitting it.
    let diverged = dir.join("printed");
    let o = run(&[
        "--launch",
        "identify",
        "--duration",
        "3",
        "--set",
        "motion.plant=printed",
        "--out",
        diverged.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (o, _) = identify(&diverged);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("beyond any stage's travel: the run diverged"),
        "{err}"
    );
    // Not a run folder.
    let (o, _) = identify(&dir);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not a run folder"));
}
