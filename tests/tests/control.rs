//! End to end: the control experiments of the motion issue, through the real
//! `pixelstage` program (its processes talk over iceoryx2 shared memory).

mod common;

use common::*;

/// Peak of the true x position in a run's trace, um.
fn peak_x(out: &std::path::Path) -> f64 {
    let text = std::fs::read_to_string(out.join("trace.csv")).expect("trace.csv");
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(3)?.parse::<f64>().ok())
        .fold(f64::MIN, f64::max)
}

#[test]
fn modified_smith_predictor_adopts_identified_models_and_removes_the_overshoot() {
    // The plant's gain is 1.27 times the controllers' model. The Smith predictor
    // overshoots the 0.5 mm step; the supervisor identifies the plant from the
    // telemetry, the motion process adopts the models, and the MSP does not.
    let dir = scratch("msp");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // The merged document (the file extends sim.toml): every field, to edit.
    let (_, msp_text) = Launch::load_with_text(&root.join("deploy/msp-mismatch.toml")).unwrap();
    let sp_text = msp_text.replacen("controller = \"msp\"", "controller = \"smith\"", 1);
    assert_ne!(msp_text, sp_text);
    let mut peaks = Vec::new();
    for (name, text) in [("msp", &msp_text), ("smith", &sp_text)] {
        let launch = write_launch(&dir, &format!("{name}.toml"), text);
        let out = dir.join(name);
        let o = run(&[
            "--launch",
            launch.to_str().unwrap(),
            "--duration",
            "2",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s = summary(&out);
        let adopted = s["models_adopted"].as_u64().unwrap();
        if name == "msp" {
            assert!(adopted >= 2, "models adopted: {adopted}");
        } else {
            assert_eq!(adopted, 0);
        }
        peaks.push(peak_x(&out));
    }
    let overshoot = |p: f64| (p - 500.0) / 5.0;
    assert!(
        overshoot(peaks[1]) > 3.0,
        "Smith overshoot {} %",
        overshoot(peaks[1])
    );
    assert!(
        overshoot(peaks[0]) < 1.5,
        "MSP overshoot {} %",
        overshoot(peaks[0])
    );
}

#[test]
fn identified_models_drive_the_feed_forward_on_a_plant_that_is_not_the_model() {
    // The default square with the plant 1.27 times the controllers' model. The PI's
    // feed-forward inverts the nominal model and lags by about 90 um on every side;
    // the modified Smith predictor's identified models now reach the feed-forward
    // too, which leaves the transient before the first models and well under a
    // micrometre after. (Without the default's disturbance observer, which makes
    // the plant the model instead.)
    let dir = scratch("ff-msp");
    let mut figures = Vec::new();
    for c in ["pi", "msp"] {
        let text = launch_text(&[
            ("plant_gain = 1.0 ", "plant_gain = 1.27 "),
            ("controller = \"pi\"", &format!("controller = \"{c}\"")),
            ("dob_hz = 40.0 ", "dob_hz = 0.0 "),
        ]);
        let s = run_text(&dir, c, &text);
        let e = &s["tracking_error_um"];
        figures.push((
            e["radial"]["rms_um"].as_f64().unwrap(),
            e["radial_last_second"]["rms_um"].as_f64().unwrap(),
            s["models_adopted"].as_u64().unwrap(),
        ));
    }
    let (pi, msp) = (figures[0], figures[1]);
    assert!(pi.0 > 50.0, "PI on the mismatched plant: {pi:?}");
    assert!(msp.2 >= 4, "models adopted: {msp:?}");
    assert!(msp.0 < pi.0 / 4.0, "MSP {msp:?} against PI {pi:?}");
    assert!(msp.1 < 2.0, "MSP's last second: {msp:?}");
}

#[test]
fn the_disturbance_observer_tracks_plants_unlike_the_model_like_the_model_itself() {
    // Through the full system (real processes, vision in the loop): the default
    // square with the paper's PI and the default's 40 Hz disturbance observer, on
    // the plant 1.27 times the model, on the DC motor with friction, and with the
    // moving mass doubled at 5 s. Each tracks within a micrometre RMS over the
    // whole run (the PI alone: some 90, 17 and 7 um).
    let dir = scratch("dob");
    for (name, plant) in [
        ("gain", ("plant_gain = 1.0 ", "plant_gain = 1.27 ")),
        ("dcmotor", ("plant = \"corrected\"", "plant = \"dcmotor\"")),
        ("mass", ("inertia_step_s = 0.0 ", "inertia_step_s = 5.0 ")),
    ] {
        let text = launch_text(&[plant]);
        let s = run_text(&dir, name, &text);
        let e = &s["tracking_error_um"]["radial"];
        let (rms, max) = (e["rms_um"].as_f64().unwrap(), e["max_um"].as_f64().unwrap());
        assert!(rms < 1.0 && max < 3.0, "{name}: RMS {rms} um, max {max} um");
    }
    // The observer with the modified Smith predictor (which identifies the plant
    // instead) is refused with the field named.
    let text = launch_text(&[("controller = \"pi\"", "controller = \"msp\"")]);
    let bad = dir.join("dob-msp.toml");
    std::fs::write(&bad, text).unwrap();
    let o = pixelstage()
        .args(["run", "--launch"])
        .arg(&bad)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("motion.dob_hz"),
        "{err}"
    );
}

#[test]
fn the_model_planner_plans_again_on_the_identified_plant() {
    // The modified Smith predictor with the model planner on the plant 1.27 times
    // the model: the supervisor makes the plan again as the identified models
    // move (logged at info), and the run converges as with the plain path.
    let dir = scratch("msp-model");
    let text = launch_text(&[
        ("plant_gain = 1.0 ", "plant_gain = 1.27 "),
        ("controller = \"pi\"", "controller = \"msp\""),
        ("dob_hz = 40.0 ", "dob_hz = 0.0 "),
        ("planner = \"plain\"", "planner = \"model\""),
    ]);
    let launch = write_launch(&dir, "msp-model.toml", &text);
    let out = dir.join("out");
    let o = pixelstage()
        .env("RUST_LOG", "info")
        .args(["run", "--quiet", "--launch"])
        .arg(&launch)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(out.join("logs/supervisor.log")).unwrap();
    let replans = log
        .matches("planned again on the identified plants")
        .count();
    assert!(replans >= 2, "{replans} plans made again:\n{log}");
    // A log file is plain text, without a terminal's colour codes.
    assert!(!log.contains('\u{1b}'), "escape codes in the log:\n{log}");
    let s = summary(&out);
    let last = s["tracking_error_um"]["radial_last_second"]["rms_um"]
        .as_f64()
        .unwrap();
    assert!(last < 2.0, "last second RMS {last} um");
}

#[test]
fn compare_feedback_shows_vision_feedback_removing_machine_errors() {
    let dir = scratch("compare");
    let out = dir.join("out");
    let o = pixelstage()
        .args(["compare-feedback", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let enc = c["encoder"]["rms_um"].as_f64().unwrap();
    let vis = c["vision"]["rms_um"].as_f64().unwrap();
    assert!(enc > 5.0, "encoder feedback RMS {enc} um");
    assert!(vis < enc / 3.0, "vision {vis} um against encoder {enc} um");
    assert!(out.join("compare.png").exists());
}

#[test]
fn step_reproduces_the_smith_predictor_and_reports_an_unstable_pi() {
    let dir = scratch("step-cli");
    let o = pixelstage()
        .args(["step", "--controller", "smith", "--p", "16", "--i", "0.5"])
        .args(["--delay-ms", "100", "--out"])
        .arg(dir.join("smith"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rise = j["rise_s"].as_f64().unwrap();
    // Table 3: 0.225 s.
    assert!((rise - 0.225).abs() < 0.0225, "rise {rise} s");
    assert!(j["overshoot_pct"].as_f64().unwrap() < 5.0);
    assert!(dir.join("smith/response.csv").exists() && dir.join("smith/response.png").exists());
    // Twice the PI gain that oscillates in Fig. 29: unstable, said so, no figures.
    let o = pixelstage()
        .args(["step", "--controller", "pi", "--p", "32", "--out"])
        .arg(dir.join("pi"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["stable"], false);
    assert!(j.get("rise_s").is_none());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unstable"));
}

#[test]
fn step_rejects_bad_gains_and_delays_with_a_clear_message() {
    for (args, marker) in [
        (vec!["--p", "-1"], "--p -1"),
        (vec!["--p", "NaN"], "--p NaN"),
        (vec!["--i", "-0.5"], "--i -0.5"),
        (vec!["--i", "inf"], "--i inf"),
        (vec!["--delay-ms", "100.5"], "whole number of 1 ms ticks"),
        (vec!["--controller", "pid"], "unknown controller"),
        (vec!["--controller", "dual"], "has no encoders"),
        (vec!["--plant", "linear"], "unknown plant"),
    ] {
        let o = pixelstage().arg("step").args(&args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(marker), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?}: figures printed");
    }
}
