//! Bad input: a clear message naming the place, a non-zero exit, nothing left running.

mod common;

use common::*;

/// Run with `args`, expect failure, and return stderr; checks nothing of run `id`
/// is left.
fn fails(args: &[&str], id: &str) -> String {
    let mut a = vec!["--run-id", id];
    a.extend_from_slice(args);
    let o = run(&a);
    assert!(!o.status.success(), "expected failure, got {}", o.status);
    assert!(processes_of_run(id).is_empty(), "processes left");
    assert!(shm_files_of_run(id).is_empty(), "shared memory left");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Apply `edit` to the default launch file, run it, expect failure; returns stderr
/// and the 1-based line holding `marker` in the edited file.
fn fails_with_edit(tag: &str, edit: (&str, &str), marker: &str) -> (String, usize) {
    let dir = scratch(tag);
    let text = launch_text(&[edit]);
    let f = write_launch(&dir, "bad.toml", &text);
    let line = text.lines().position(|l| l.contains(marker)).unwrap() + 1;
    (
        fails(&["--launch", f.to_str().unwrap()], &run_id(tag)),
        line,
    )
}

#[test]
fn missing_launch_file_is_named() {
    let e = fails(&["--launch", "/nonexistent/x.toml"], &run_id("miss"));
    assert!(
        e.contains("/nonexistent/x.toml") && e.contains("cannot read"),
        "{e}"
    );
}

#[test]
fn malformed_launch_file_names_line_and_column() {
    let (e, line) = fails_with_edit("malf", ("duration_s = 10.0", "duration_s = = 10"), "= = 10");
    assert!(e.contains(&format!("bad.toml:{line}:")), "{e}");
}

#[test]
fn unknown_field_is_named_with_its_line() {
    let edit = ("tau_ms = 100.0", "tau_ms = 100.0\ntaux_ms = 3");
    let (e, line) = fails_with_edit("fld", edit, "taux_ms");
    assert!(
        e.contains(&format!("bad.toml:{line}:")) && e.contains("taux_ms"),
        "{e}"
    );
}

#[test]
fn unknown_process_role_is_named() {
    let edit = ("role = \"locator\"", "role = \"locater\"");
    let (e, line) = fails_with_edit("role", edit, "locater");
    assert!(
        e.contains(&format!("bad.toml:{line}:")) && e.contains("locater"),
        "{e}"
    );
}

#[test]
fn out_of_range_value_names_field_and_value() {
    let (e, line) = fails_with_edit("rng", ("kp = 4.2", "kp = -4.2"), "kp = -4.2");
    assert!(
        e.contains(&format!("bad.toml:{line}: motion.kp = -4.2")),
        "{e}"
    );
}

#[test]
fn missing_binary_is_named_and_nothing_starts() {
    let edit = (
        "name = \"camera\"\nrole = \"camera\"",
        "name = \"camera\"\nrole = \"camera\"\nbinary = \"./no/such/camera\"",
    );
    let (e, line) = fails_with_edit("bin", edit, "no/such/camera");
    assert!(
        e.contains(&format!(
            "bad.toml:{line}: process.binary = \"./no/such/camera\""
        )),
        "{e}"
    );
}

#[test]
fn path_beyond_the_display_is_rejected_before_the_run() {
    let (e, _) = fails_with_edit("trv", ("size_mm = 2.0", "size_mm = 400.0"), "size_mm = 400");
    assert!(e.contains("beyond the display's travel"), "{e}");
}

#[test]
fn csv_path_with_a_bad_line_names_file_line_and_field() {
    let dir = scratch("csv");
    std::fs::write(
        dir.join("p.csv"),
        "t_s,x_mm,y_mm\n0,0,0\n0.5,0.1,0.1\n1.0,zero,0.2\n",
    )
    .unwrap();
    let text = launch_text(&[
        ("kind = \"square\"", "kind = \"csv\""),
        ("# file = \"path.csv\"", "file = \"p.csv\""),
    ]);
    let f = write_launch(&dir, "csv.toml", &text);
    let e = fails(&["--launch", f.to_str().unwrap()], &run_id("csv"));
    assert!(
        e.contains("p.csv:4: field x_mm (column 2) = \"zero\""),
        "{e}"
    );
}

#[test]
fn csv_path_is_followed_when_valid() {
    let dir = scratch("csv-ok");
    std::fs::write(
        dir.join("p.csv"),
        "t_s,x_mm,y_mm\n0,0,0\n0.5,0,0\n1.0,0.2,0.1\n",
    )
    .unwrap();
    let text = launch_text(&[
        ("kind = \"square\"", "kind = \"csv\""),
        ("# file = \"path.csv\"", "file = \"p.csv\""),
        ("duration_s = 10.0", "duration_s = 3.0"),
    ]);
    let f = write_launch(&dir, "csv.toml", &text);
    let out = dir.join("out");
    let o = run(&[
        "--launch",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    let fin = s["final_error_um"].as_array().unwrap();
    assert!(
        fin.iter().all(|v| v.as_f64().unwrap().abs() < 2.0),
        "{fin:?}"
    );
}

#[test]
fn bad_duration_is_rejected() {
    let e = fails(&["--duration=-1"], &run_id("dur"));
    assert!(e.contains("--duration -1"), "{e}");
}

#[test]
fn scheduling_fields_out_of_range_are_named() {
    let edit = (
        "name = \"motion\"\nrole = \"motion\"",
        "name = \"motion\"\nrole = \"motion\"\nrt_priority = 120",
    );
    let (e, _) = fails_with_edit("rtprio", edit, "rt_priority");
    assert!(
        e.contains("rt_priority = 120") && e.contains("1 to 99"),
        "{e}"
    );
    let edit = (
        "name = \"motion\"\nrole = \"motion\"",
        "name = \"motion\"\nrole = \"motion\"\ncpus = [4096]",
    );
    let (e, _) = fails_with_edit("cpus", edit, "cpus");
    assert!(
        e.contains("cpus = 4096") && e.contains("this machine has CPUs"),
        "{e}"
    );
}

#[test]
fn gains_that_cannot_be_simulated_are_named() {
    for (edit, marker) in [
        (("kp = 4.2", "kp = nan"), "motion.kp = NaN"),
        (
            ("plant_gain = 1.0", "plant_gain = 0.0"),
            "motion.plant_gain = 0",
        ),
        (
            ("watchdog_max_err_um = 2000.0", "watchdog_max_err_um = -1.0"),
            "motion.watchdog_max_err_um = -1",
        ),
    ] {
        let (e, _) = fails_with_edit("gains", edit, edit.1);
        assert!(e.contains(marker), "{marker}: {e}");
    }
}

#[test]
fn a_process_parameter_that_is_unknown_or_not_its_own_is_named() {
    for (tag, set, marker) in [
        (
            "setfield",
            "set.vision = { locatr = \"fit\" }",
            "unknown field `locatr`",
        ),
        (
            "setrun",
            "set.run = { duration_s = 1.0 }",
            "a process may set only",
        ),
        (
            "setvalue",
            "set.vision = { tau_ms = -1.0 }",
            "vision.tau_ms = -1",
        ),
    ] {
        let edit = (
            "name = \"locator\"\nrole = \"locator\"",
            &*format!("name = \"locator\"\nrole = \"locator\"\n{set}"),
        );
        let (e, line) = fails_with_edit(tag, edit, set);
        assert!(
            e.contains(&format!("bad.toml:{line}: process \"locator\": set")),
            "{e}"
        );
        assert!(e.contains(marker), "{e}");
    }
}

#[test]
fn a_replay_recording_that_cannot_be_read_is_named_before_the_run() {
    let dir = scratch("replaybad");
    let rec = dir.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let run_with = |tag: &str| {
        let text = launch_text(&[(
            "name = \"camera\"\nrole = \"camera\"",
            "name = \"camera\"\nrole = \"camera\"\nset.camera = { replay = \"rec\" }",
        )]);
        let f = write_launch(&dir, "bad.toml", &text);
        fails(&["--launch", f.to_str().unwrap()], &run_id(tag))
    };
    let e = run_with("replayempty");
    assert!(e.contains("no .png file"), "{e}");
    std::fs::write(rec.join("a.png"), b"not a png").unwrap();
    let e = run_with("replaygarbage");
    assert!(e.contains("a.png") && e.contains("PNG"), "{e}");
    // A frame of the wrong size.
    let img = image::GrayImage::new(64, 48);
    img.save(rec.join("a.png")).unwrap();
    let e = run_with("replaysize");
    assert!(
        e.contains("64 x 48 pixels, but the camera is 640 x 480"),
        "{e}"
    );
}

#[test]
fn check_validates_every_deploy_file_and_names_the_place_of_an_error_without_running() {
    let deploy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
    let mut n = 0;
    for e in std::fs::read_dir(&deploy).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        // From the repository's root, as the relative binaries of sim-binaries.toml
        // are written.
        let o = pixelstage()
            .arg("check")
            .arg(&p)
            .current_dir(deploy.join(".."))
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        // sim-binaries.toml starts the separate service binaries, which a fresh
        // clone has only after `cargo build --release --workspace`: without them,
        // the check names the first one missing.
        let built = deploy.join("../target/release/pixelstage-motion").exists();
        if p.ends_with("sim-binaries.toml") && !built {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(
                o.status.code() == Some(1) && err.contains("no such executable file"),
                "{err}"
            );
            n += 1;
            continue;
        }
        assert!(
            o.status.success() && out.contains(": ok: ") && out.contains("processes motion"),
            "{}: {out}{}",
            p.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        n += 1;
    }
    assert!(n >= 10);
    // A binary missing: named at its line of the file itself, not of the merged
    // document.
    let o = pixelstage()
        .arg("check")
        .arg(deploy.join("sim-binaries.toml"))
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let own = std::fs::read_to_string(deploy.join("sim-binaries.toml")).unwrap();
    let line = own
        .lines()
        .position(|l| l.contains("pixelstage-motion\""))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!("sim-binaries.toml:{line}: process.binary")),
        "{err}"
    );
    // A file extending sim.toml, its error on its own line; and a toolpath off the
    // display, checked with it, as `run --toolpath` would run it.
    let dir = scratch("check");
    let f = write_launch(
        &dir,
        "mine.toml",
        &format!(
            "extends = {:?}\n\n[motion]\nkp = 0.0\n",
            deploy.join("sim.toml").display().to_string()
        ),
    );
    let o = pixelstage().arg("check").arg(&f).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("mine.toml:4: motion.kp = 0"), "{err}");
    let ok = write_launch(
        &dir,
        "ok.toml",
        &format!(
            "extends = {:?}\n",
            deploy.join("sim.toml").display().to_string()
        ),
    );
    let far = dir.join("far.nc");
    std::fs::write(&far, "G21 G90\nG1 X900 Y0 F600\n").unwrap();
    let o = pixelstage()
        .arg("check")
        .arg(&ok)
        .arg("--toolpath")
        .arg(&far)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("far.nc:2"), "{err}");
    assert!(!dir.join("out").exists() && !dir.join("trace.csv").exists());
}

#[test]
fn hosts_are_validated_and_a_process_on_another_host_is_refused_before_anything_starts() {
    // An unknown host name: the line of the process's `host`.
    let edit = (
        "name = \"camera\"\nrole = \"camera\"",
        "name = \"camera\"\nrole = \"camera\"\nhost = \"vision\"",
    );
    let (e, line) = fails_with_edit("hst1", edit, "host = \"vision\"");
    assert!(
        e.contains(&format!("bad.toml:{line}: process.host = \"vision\"")),
        "{e}"
    );
    // A known one with no agent at its endpoint (no network here): the host and the
    // endpoint named, nothing started, no output folder made.
    let dir = scratch("hst2");
    let locator = (
        "name = \"locator\"\nrole = \"locator\"",
        "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
    );
    let text = launch_text(&[edit, locator])
        + "\n[[host]]\nname = \"vision\"\nconnect = \"tcp/192.168.1.20:7447\"\n";
    let f = write_launch(&dir, "split.toml", &text);
    let out = dir.join("out");
    let e = fails(
        &[
            "--launch",
            f.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &run_id("hst2"),
    );
    assert!(
        e.contains("no pixelstage agent answered within 3 s: host vision at tcp/192.168.1.20:7447")
            && e.contains("nothing was started"),
        "{e}"
    );
    assert!(!out.exists(), "nothing is written for a refused run");
}

#[test]
fn set_overrides_a_field_validated_like_the_file_and_the_run_keeps_the_effective_file() {
    let dir = scratch("set");
    let out = dir.join("run");
    let o = pixelstage()
        .args([
            "run",
            "--quiet",
            "--duration",
            "1",
            "--set",
            "vision.tau_ms=300",
            "--set",
            "motion.kp=2.5",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let saved = Launch::load(&out.join("launch.toml")).unwrap();
    assert_eq!(saved.vision.tau_ms, 300.0);
    assert_eq!(saved.motion.kp, 2.5);
    assert!(std::fs::read_to_string(out.join("launch.toml"))
        .unwrap()
        .starts_with(
            "# deploy/sim.toml (built in) with --set vision.tau_ms=300 --set motion.kp=2.5"
        ));
    for (set, want) in [
        ("vision.tau_ms=-5", "vision.tau_ms = -5: must be > 0"),
        ("bogus.x=1", "there is no section [bogus]"),
        ("vision.nope=1", "unknown field `nope`"),
        ("vision", "not section.key=value"),
        ("tau_ms=3", "the key must be section.key"),
    ] {
        let o = pixelstage()
            .args(["check", "deploy/sim.toml", "--set", set])
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{set}");
        assert!(
            e.contains(&format!("--set {set}")) && e.contains(want),
            "{set}: {e}"
        );
    }
}
