//! Servo loop cost per tick, single thread: the two-axis loop (the controller with
//! its predictor model, and through the `StageIo` seam the simulated stage:
//! plants, encoders, PWM, stage errors) against its own baseline measured in the
//! same run, the bare Eq. 12 difference equation of both axes.
//!
//!     cargo bench -p pixelstage-motion --bench servo

use std::hint::black_box;
use std::time::Instant;

use pixelstage_interfaces::launch::{ControllerKind, Launch, PlantKind};
use pixelstage_interfaces::msg::{status, Measurement, Stamp};
use pixelstage_motion::plant::Tf3;
use pixelstage_motion::servo::{Desired, ServoLoop};

const TICKS: u64 = 200_000;

/// Median over `reps` runs of the per-tick time of `f`, ns.
fn per_tick_ns(reps: usize, mut f: impl FnMut() -> f64) -> f64 {
    let mut v: Vec<f64> = (0..reps).map(|_| f()).collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn run_loop(l: &Launch) -> f64 {
    let mut s = ServoLoop::from_launch(l).expect("the servo loop of the launch");
    let frame = l.frame_ticks();
    let t0 = Instant::now();
    for k in 0..TICKS {
        if k % frame == 0 && k > 100 {
            let m = Measurement {
                stamp: Stamp {
                    t_ns: (k - 100) * 1_000_000,
                    ..Stamp::default()
                },
                pos_x_um: 1.0,
                pos_y_um: 2.0,
                status: status::OK.code(),
                ..Measurement::default()
            };
            s.accept(&m, k);
        }
        let d = Desired {
            x_um: (k as f64 * 1e-3).sin() * 1000.0,
            vx_um_s: (k as f64 * 1e-3).cos() * 1000.0,
            ..Desired::default()
        };
        black_box(s.tick(k, black_box(&d)));
    }
    t0.elapsed().as_nanos() as f64 / TICKS as f64
}

fn main() {
    let base = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("built-in launch file");
    let reps = 7;
    let baseline = per_tick_ns(reps, || {
        let mut g = [Tf3::eq12_corrected(), Tf3::eq12_corrected()];
        let t0 = Instant::now();
        for k in 0..TICKS {
            let u = black_box((k % 100) as f64 * 0.01);
            for a in &mut g {
                black_box(a.step(u));
            }
        }
        t0.elapsed().as_nanos() as f64 / TICKS as f64
    });
    println!("servo loop cost per 1 ms tick, both axes, median of {reps} runs of {TICKS} ticks:");
    println!("  baseline, Eq. 12 difference equation only:        {baseline:8.1} ns");
    let mut results = serde_json::Map::new();
    results.insert("baseline_ns".into(), baseline.into());
    let cases: [(&str, ControllerKind, PlantKind); 5] = [
        ("pi, Eq. 12 plant", ControllerKind::Pi, PlantKind::Corrected),
        (
            "smith, Eq. 12 plant",
            ControllerKind::Smith,
            PlantKind::Corrected,
        ),
        (
            "msp, Eq. 12 plant",
            ControllerKind::Msp,
            PlantKind::Corrected,
        ),
        (
            "dual, Eq. 12 plant",
            ControllerKind::Dual,
            PlantKind::Corrected,
        ),
        (
            "pi, DC-motor plant (RK4)",
            ControllerKind::Pi,
            PlantKind::Dcmotor,
        ),
    ];
    for (name, c, p) in cases {
        let mut l = base.clone();
        l.motion.controller = c;
        l.motion.plant = p;
        let ns = per_tick_ns(reps, || run_loop(&l));
        println!(
            "  {name:<48} {ns:8.1} ns  ({:.1}x baseline, {:.4} % of the tick)",
            ns / baseline,
            ns / 1e4
        );
        results.insert(
            name.into(),
            serde_json::json!({"ns": ns, "x_baseline": ns / baseline}),
        );
    }
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-servo");
    if std::fs::create_dir_all(&dir).is_ok() {
        let _ = std::fs::write(
            dir.join("results.json"),
            serde_json::to_string_pretty(&results).unwrap_or_default(),
        );
    }
}
