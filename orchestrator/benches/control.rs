//! The control figures of issue 4, in one run:
//! 1. Table 3 reproduced (the paper's Fig. 27-29 simulations, in process), the
//!    300 ms case and the PI with the Smith gains;
//! 2. the modified Smith predictor against the Smith predictor under a step
//!    disturbance in the feedback with a plant/model mismatch;
//! 3. the step experiment through the full system (all processes, vision in the loop);
//! 4. encoder against vision feedback on a machine with errors (compare-feedback);
//! 5. the servo tick's wake-up jitter in realtime mode.
//!
//! Run: `cargo bench -p pixelstage --bench control` (results and plots in
//! target/bench-control/).

use std::path::{Path, PathBuf};
use std::process::Command;

use pixelstage::report::{plot_series, Series, PALETTE};
use pixelstage_motion::model::{AxisModel, MotorModel};
use pixelstage_motion::step::{simulate, ControllerKind, StepConfig, StepMetrics};
use pixelstage_supervisor::identify::Identifier;
use plotters::style::RGBColor;

const COLORS: [RGBColor; 5] = [PALETTE[0], PALETTE[1], PALETTE[2], PALETTE[3], PALETTE[4]];

fn pct(ours: f64, paper: f64) -> f64 {
    (ours - paper) / paper * 100.0
}

fn series(y: &[f64], every: usize) -> Vec<(f64, f64)> {
    y.iter()
        .enumerate()
        .step_by(every)
        .map(|(k, &v)| (k as f64 * 1e-3, v))
        .collect()
}

/// Plot named point lists, one colour each.
fn plot_named(file: &Path, title: &str, axes: (&str, &str), named: &[(String, Vec<(f64, f64)>)]) {
    let s: Vec<Series> = named
        .iter()
        .enumerate()
        .map(|(k, (n, p))| Series {
            label: n,
            points: p.clone(),
            color: COLORS[k % COLORS.len()],
            markers: false,
        })
        .collect();
    plot_series(file, title, axes.0, axes.1, &s).expect("plot");
}

fn pixelstage(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_pixelstage"))
        .args(args)
        .output()
        .expect("start pixelstage");
    assert!(
        o.status.success(),
        "pixelstage {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `pixelstage run` of a launch file into `out`.
fn run_launch(launch: &Path, out: &Path) {
    pixelstage(&[
        "run",
        "--quiet",
        "--launch",
        launch.to_str().expect("path"),
        "--out",
        out.to_str().expect("path"),
    ]);
}

/// Step metrics of a full-system run's x axis from its trace (the step starts at
/// `t0` s and goes to `target` um).
fn trace_metrics(dir: &Path, t0: f64, target: f64) -> (StepMetrics, Vec<(f64, f64)>) {
    let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace.csv");
    let mut y = Vec::new();
    let mut pts = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let t: f64 = f[0].parse().expect("t");
        let x: f64 = f[3].parse().unwrap_or(f64::NAN);
        if t >= t0 {
            y.push(x);
            pts.push((t - t0, x / target));
        }
    }
    (StepMetrics::measure(&y, 1e-3, 0.0, target), pts)
}

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-control");
    std::fs::create_dir_all(&dir).expect("bench folder");
    let mut results = serde_json::Map::new();

    // 1. Table 3 and the 300 ms case.
    println!("1. Step responses (unit step, 1 ms tick, delay in the feedback path, corrected Eq. 12, no drive limit):");
    println!("   case                         rise (10-90%)  settling 2% / 5%   overshoot  paper rise / settling");
    /// Name, controller, P, I (min), delay (ticks), the paper's rise and settling.
    type Case = (
        &'static str,
        ControllerKind,
        f64,
        f64,
        usize,
        Option<(f64, f64)>,
    );
    let cases: [Case; 5] = [
        (
            "Smith P=16 I=0.5, 100 ms",
            ControllerKind::Smith,
            16.0,
            0.5,
            100,
            Some((0.225, 0.295)),
        ),
        (
            "PI P=4.2 I=0.5, 100 ms",
            ControllerKind::Pi,
            4.2,
            0.5,
            100,
            Some((0.741, 1.352)),
        ),
        (
            "PI P=16 I=0.5, 100 ms (Fig. 29)",
            ControllerKind::Pi,
            16.0,
            0.5,
            100,
            None,
        ),
        (
            "Smith P=14 I=0.6, 300 ms",
            ControllerKind::Smith,
            14.0,
            0.6,
            300,
            None,
        ),
        (
            "PI P=2 I=0.5, 300 ms",
            ControllerKind::Pi,
            2.0,
            0.5,
            300,
            None,
        ),
    ];
    let mut table = Vec::new();
    let mut plots: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (name, c, p, i, d, paper) in cases {
        let mut cfg = StepConfig::paper(c, p, i, d);
        cfg.ticks = 6000;
        let r = simulate(&cfg, None);
        let m = StepMetrics::measure(&r.y, 1e-3, 0.0, 1.0);
        let paper_s = paper.map_or("-".to_string(), |(a, b)| format!("{a} / {b} s"));
        println!(
            "   {name:<30} {:>6.3} s     {:>6.3} / {:>6.3} s    {:>6.2} %   {paper_s}{}",
            m.rise_s,
            m.settling_2pct_s,
            m.settling_5pct_s,
            m.overshoot_pct,
            if m.stable { "" } else { "  UNSTABLE" }
        );
        if let Some((pr, ps)) = paper {
            println!(
                "   {:<30} rise {:+.1} %, settling 2 % band {:+.1} %, 5 % band {:+.1} % against the paper",
                "",
                pct(m.rise_s, pr),
                pct(m.settling_2pct_s, ps),
                pct(m.settling_5pct_s, ps)
            );
        }
        table.push(serde_json::json!({"case": name, "metrics": m, "paper_rise_settling_s": paper}));
        plots.push((name.to_string(), series(&r.y, 5)));
    }
    results.insert("table3".into(), table.into());
    for (tag, filter) in [("100ms", "100 ms"), ("300ms", "300 ms")] {
        let s: Vec<Series> = plots
            .iter()
            .filter(|(n, _)| n.contains(filter))
            .enumerate()
            .map(|(k, (n, p))| Series {
                label: n,
                points: p.iter().copied().filter(|q| q.0 <= 3.0).collect(),
                color: COLORS[k],
                markers: false,
            })
            .collect();
        plot_series(
            &dir.join(format!("step_{tag}.png")),
            &format!("Unit step, {filter} feedback delay (undelayed plant output)"),
            "t (s)",
            "position (mm)",
            &s,
        )
        .expect("plot");
    }

    // 2. MSP against SP: a 0.05 mm step added to the fed-back measurement at 2.5 s,
    // the plant off the controllers' model.
    println!("2. Disturbance of 0.05 mm in the feedback at 2.5 s, Smith gains, 100 ms delay:");
    let nominal = AxisModel::eq12_corrected();
    let mass2 = {
        let mut m = MotorModel::eq12_corrected();
        m.tau_mech_s *= 2.0;
        m.sampled(1e-3).expect("model")
    };
    let plants: [(&str, AxisModel); 3] = [
        ("plant gain 1.27 x model", nominal.with_gain(1.27)),
        ("plant gain 0.8 x model", nominal.with_gain(0.8)),
        ("moving mass doubled (tau_m x 2)", mass2),
    ];
    let mut msp_rows = Vec::new();
    let mut msp_plot = Vec::new();
    for (name, plant) in plants {
        let mut row = serde_json::Map::new();
        for c in [ControllerKind::Smith, ControllerKind::Msp] {
            let mut cfg = StepConfig::paper(c, 16.0, 0.5, 100);
            cfg.plant = plant;
            cfg.ticks = 5000;
            cfg.disturbance = Some((2500, 0.05));
            let mut est = pixelstage::control_cli::Msp(Identifier::default());
            let r = simulate(&cfg, Some(&mut est));
            let before = r.y[2499];
            let step_m = StepMetrics::measure(&r.y[..2500], 1e-3, 0.0, 1.0);
            let dm = StepMetrics::measure(&r.y[2500..], 1e-3, before, before - 0.05);
            println!(
                "   {name:<33} {:<5}: step overshoot {:5.2} %; disturbance: reaction (10-90 %) {:.3} s, settling 5 % {:.3} s, 2 % {:.3} s, overshoot {:5.2} %{}",
                c.name(),
                step_m.overshoot_pct,
                dm.rise_s,
                dm.settling_5pct_s,
                dm.settling_2pct_s,
                dm.overshoot_pct,
                if r.adoptions.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; {} models adopted, last kv {:.4} mm/s/V",
                        r.adoptions.len(),
                        r.adoptions.last().map_or(f64::NAN, |a| a.1)
                    )
                }
            );
            row.insert(
                c.name().into(),
                serde_json::json!({"step": step_m, "disturbance": dm, "models_adopted": r.adoptions.len()}),
            );
            if name.starts_with("plant gain 1.27") {
                msp_plot.push((
                    format!("{} ({name})", c.name()),
                    series(&r.y[2300..3500], 2)
                        .into_iter()
                        .map(|(t, v)| (t + 2.3, v))
                        .collect::<Vec<_>>(),
                ));
            }
        }
        msp_rows.push(serde_json::json!({"plant": name, "results": row}));
    }
    results.insert("msp_vs_sp".into(), msp_rows.into());
    plot_named(
        &dir.join("msp_vs_sp.png"),
        "Step disturbance of 0.05 mm in the feedback at 2.5 s (plant gain 1.27 x model)",
        ("t (s)", "plant output (mm)"),
        &msp_plot,
    );

    // 3. The step experiment through the full system.
    println!(
        "3. Step of 0.5 mm through the full system (all processes, vision in the loop, lockstep):"
    );
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut full = Vec::new();
    let mut full_plot = Vec::new();
    for name in ["step-smith-100ms", "step-pi-100ms"] {
        let out = dir.join(name);
        let launch = root.join(format!("deploy/{name}.toml"));
        run_launch(&launch, &out);
        let (m, pts) = trace_metrics(&out, 0.2, 500.0);
        println!(
            "   {name:<18} rise {:.3} s, settling 2 % {:.3} s / 5 % {:.3} s, overshoot {:.2} %",
            m.rise_s, m.settling_2pct_s, m.settling_5pct_s, m.overshoot_pct
        );
        full.push(serde_json::json!({"launch": name, "metrics": m}));
        full_plot.push((name.to_string(), pts));
    }
    results.insert("full_system_steps".into(), full.into());
    plot_named(
        &dir.join("step_full_system.png"),
        "0.5 mm step through the full system (true LCD position / step)",
        ("t after the step (s)", "position / step"),
        &full_plot,
    );

    // 3b. The modified Smith predictor through the full system, identification in
    // the supervisor, on a plant 1.27 times stronger than the model.
    println!(
        "   MSP against SP through the full system (deploy/msp-mismatch.toml, plant gain 1.27):"
    );
    // The merged document (the file extends sim.toml): every field, to edit.
    let (_, msp_text) = pixelstage_interfaces::launch::Launch::load_with_text(
        &root.join("deploy/msp-mismatch.toml"),
    )
    .expect("launch");
    let sp_text = msp_text.replacen("controller = \"msp\"", "controller = \"smith\"", 1);
    let mut full_msp = serde_json::Map::new();
    for (name, text) in [("msp", msp_text), ("smith", sp_text)] {
        let launch = dir.join(format!("full-{name}.toml"));
        std::fs::write(&launch, text).expect("write launch");
        let out = dir.join(format!("full-{name}"));
        run_launch(&launch, &out);
        let (m, _) = trace_metrics(&out, 0.2, 500.0);
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("summary.json")).expect("summary"),
        )
        .expect("json");
        println!(
            "   {name:<18} rise {:.3} s, settling 2 % {:.3} s, overshoot {:.2} %, models adopted {}",
            m.rise_s, m.settling_2pct_s, m.overshoot_pct, s["models_adopted"]
        );
        full_msp.insert(
            name.into(),
            serde_json::json!({"metrics": m, "models_adopted": s["models_adopted"]}),
        );
    }
    results.insert("full_system_msp_vs_sp".into(), full_msp.into());

    // 4. Encoder against vision feedback.
    println!("4. Encoder against vision feedback (deploy/compare-feedback.toml):");
    let out = dir.join("compare-feedback");
    print!(
        "{}",
        pixelstage(&[
            "compare-feedback",
            "--quiet",
            "--out",
            out.to_str().expect("path")
        ])
        .lines()
        .filter(|l| l.contains("feedback:"))
        .map(|l| format!("   {}\n", l.trim()))
        .collect::<String>()
    );
    let cmp: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("compare.json")).expect("compare.json"),
    )
    .expect("json");
    results.insert("compare_feedback".into(), cmp);

    // 5. Realtime tick jitter: normal priority and the motion process at SCHED_FIFO
    // 80 on CPU 1, idle and with a busy loop on every core.
    println!("5. Servo tick wake-up lateness in realtime mode (default simulation, 5 s):");
    let rt_text = pixelstage_interfaces::launch::Launch::DEFAULT_TEXT.replacen(
        "name = \"motion\"\nrole = \"motion\"",
        "name = \"motion\"\nrole = \"motion\"\nrt_priority = 80\ncpus = [1]",
        1,
    );
    let rt_launch = dir.join("realtime-fifo.toml");
    std::fs::write(&rt_launch, rt_text).expect("write launch");
    let mut jitter = serde_json::Map::new();
    for load in [false, true] {
        let mut burners: Vec<std::process::Child> = if load {
            let n = std::thread::available_parallelism().map_or(2, |n| n.get());
            (0..n)
                .filter_map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .spawn()
                        .ok()
                })
                .collect()
        } else {
            Vec::new()
        };
        for (name, launch) in [
            ("normal priority", None),
            ("SCHED_FIFO 80, CPU 1", Some(&rt_launch)),
        ] {
            let out = dir.join(format!(
                "realtime-{}-{}",
                load as u8,
                launch.is_some() as u8
            ));
            let mut args = vec!["run", "--quiet", "--clock", "realtime", "--duration", "5"];
            let lp;
            if let Some(l) = launch {
                lp = l.to_str().expect("path").to_string();
                args.extend(["--launch", lp.as_str()]);
            }
            args.extend(["--out", out.to_str().expect("path")]);
            pixelstage(&args);
            let summary: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
            )
            .expect("json");
            let j = &summary["tick_jitter"];
            let label = format!(
                "{}, {name}",
                if load {
                    "busy loop on every core"
                } else {
                    "idle"
                }
            );
            println!(
                "   {label:<48} p50 {:8.1} us, p99 {:8.1} us, max {:9.1} us over {} ticks; {} missed",
                j["p50_us"].as_f64().unwrap_or(f64::NAN),
                j["p99_us"].as_f64().unwrap_or(f64::NAN),
                j["max_us"].as_f64().unwrap_or(f64::NAN),
                j["n"],
                summary["missed_ticks"]
            );
            jitter.insert(
                label,
                serde_json::json!({"jitter": j, "missed_ticks": summary["missed_ticks"]}),
            );
        }
        for b in &mut burners {
            let _ = b.kill();
            let _ = b.wait();
        }
    }
    results.insert("realtime_tick_jitter".into(), jitter.into());
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("write results");
    println!("results and plots in {}", dir.display());
}
