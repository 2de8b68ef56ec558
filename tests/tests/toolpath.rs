//! End to end: `pixelstage run --toolpath FILE` with G-code and CSV toolpaths, and
//! bad toolpaths rejected before any process starts.

mod common;

use common::*;

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `pixelstage run --toolpath FILE --out OUT` plus `extra`; returns its output.
fn run_toolpath(
    file: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    let mut args = vec![
        "--toolpath",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn a_gcode_part_runs_under_vision_feedback() {
    let dir = scratch("gcode-part");
    let out = dir.join("out");
    let part = root().join("deploy/parts/bracket.nc");
    let o = run_toolpath(&part, &out, &["--duration", "4"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["path"], "gcode");
    assert_eq!(s["ticks_run"], 4000);
    let rms = s["tracking_error_um"]["radial"]["rms_um"].as_f64().unwrap();
    assert!(rms < 5.0, "tracking RMS {rms} um");
    // The part's first feed move goes along +x at y = 0 from x = 0.5 mm.
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let row = trace.lines().nth(2000).unwrap();
    let cmd_x: f64 = row.split(',').nth(1).unwrap().parse().unwrap();
    assert!(cmd_x > 500.0 && cmd_x < 2500.0, "{row}");
}

/// Run with a toolpath of `text` (file `name`); it must fail before anything starts
/// with stderr containing every one of `markers`.
fn rejected(name: &str, text: &str, markers: &[&str]) {
    let dir = scratch(&format!("bad-toolpath-{}", name.replace('.', "-")));
    let f = dir.join(name);
    std::fs::write(&f, text).unwrap();
    let out = dir.join("out");
    let o = run_toolpath(&f, &out, &[]);
    assert!(!o.status.success(), "{name} was accepted");
    let err = String::from_utf8_lossy(&o.stderr);
    for m in markers {
        assert!(err.contains(m), "{name}: {m:?} not in {err}");
    }
    // Nothing ran: no summary, no trace.
    assert!(!out.join("summary.json").exists() && !out.join("trace.csv").exists());
}

#[test]
fn bad_gcode_is_rejected_with_its_line_and_column() {
    rejected(
        "spindle.nc",
        "G21 G90\nG1 X1 F60\nG1 X2 S1000\n",
        &["spindle.nc:3:7", "unsupported word S1000"],
    );
    rejected(
        "radius.nc",
        "G1 X1 F60\nG2 X4 Y0 R0.5\n",
        &["radius.nc:2:10", "inconsistent"],
    );
    rejected(
        "nofeed.ngc",
        "G1 X1 Y1\n",
        &["nofeed.ngc:1:7", "missing feed"],
    );
    rejected(
        "far.gcode",
        "G1 X200 F600\n",
        &["beyond the display's travel"],
    );
}

#[test]
fn bad_csv_toolpaths_name_line_and_field() {
    rejected(
        "time.csv",
        "t_s,x_mm,y_mm\n0,0,0\n1,1,0\n0.5,2,0\n",
        &["time.csv:4", "t_s", "time must increase"],
    );
    rejected(
        "nan.csv",
        "x_mm,y_mm\n1,0\n1,NaN\n",
        &["nan.csv:3", "y_mm", "not finite"],
    );
    rejected("part.dxf", "0\nSECTION\n", &["unknown kind of toolpath"]);
}

#[test]
fn a_csv_of_points_runs_at_the_feed_rate() {
    let dir = scratch("csv-points");
    let f = dir.join("pts.csv");
    std::fs::write(&f, "x_mm,y_mm\n0.5,0\n0.5,0.5\n").unwrap();
    let out = dir.join("out");
    let o = run_toolpath(&f, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["path"], "csv");
    // Two 0.5 mm lines at 1 mm/s (0.55 s each with the 20 mm/s^2 ramps) after the
    // 0.2 s dwell, plus a second, rounded up: the default 10 s run.
    assert_eq!(s["ticks_run"], 10_000);
    let f = s["final_error_um"].as_array().unwrap();
    assert!(f.iter().all(|v| v.as_f64().unwrap().abs() < 1.0), "{f:?}");
}

/// (t_s, x, y) of the commanded and of the true position in a run's trace.
fn trace_positions(out: &std::path::Path) -> Vec<[f64; 5]> {
    std::fs::read_to_string(out.join("trace.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect();
            [f[0], f[1], f[2], f[3], f[4]]
        })
        .collect()
}

#[test]
fn the_model_planner_follows_the_square_closer_than_plain_display() {
    let dir = scratch("model-planner");
    let mut outs = Vec::new();
    for planner in ["plain", "model"] {
        let text = launch_text(&[("planner = \"plain\" ", &format!("planner = \"{planner}\" "))]);
        let launch = write_launch(&dir, &format!("{planner}.toml"), &text);
        let out = dir.join(planner);
        let o = run(&[
            "--launch",
            launch.to_str().unwrap(),
            "--duration",
            "4",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outs.push(trace_positions(&out));
    }
    // The error against the desired path: plain display's commands are the path.
    let rms = |run: &[[f64; 5]]| {
        let e2: f64 = outs[0]
            .iter()
            .zip(run)
            .map(|(d, r)| (d[1] - r[3]).powi(2) + (d[2] - r[4]).powi(2))
            .sum();
        (e2 / run.len() as f64).sqrt()
    };
    let (plain, model) = (rms(&outs[0]), rms(&outs[1]));
    assert!(
        model < 0.5 * plain,
        "plain {plain:.3} um, model {model:.3} um RMS"
    );
    // Its setpoint differs from the path: the correction is real, and small.
    let diff = outs[0]
        .iter()
        .zip(&outs[1])
        .map(|(d, m)| (d[1] - m[1]).hypot(d[2] - m[2]))
        .fold(0.0, f64::max);
    assert!(
        diff > 0.05 && diff < 20.0,
        "setpoint correction up to {diff} um"
    );
}
