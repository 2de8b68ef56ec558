//! Cost per frame against frame size (issue 18 item 5), single thread, the
//! crosshair of the default launch file: rendering (the camera model and sensor),
//! the paper's method's full-frame search and its tracking, at 640 x 480, 1024 x
//! 768, 1280 x 1024 and 2048 x 2048, medians, each as a ratio to 640 x 480 in the
//! same run. (Transport of the same sizes over the iceoryx2 frame channel:
//! `pixelstage bench latency`.)
//!
//! Run: `cargo bench -p pixelstage-vision --bench frame_size` (results also in
//! target/bench-frame-size/results.json).

use std::time::Instant;

use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_vision::locate::{ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let sizes = [(640u32, 480u32), (1024, 768), (1280, 1024), (2048, 2048)];
    let mut rows = Vec::new();
    for (w, h) in sizes {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("default launch");
        l.camera.width = w;
        l.camera.height = h;
        l.display.pattern = PatternKind::Crosshair;
        let cam = Camera::from_launch(&l);
        let mut r = Renderer::new(cam);
        let em = Scene::from_launch(&l).emission(0.0, 0.0);
        let n: u64 = if w * h > 2_000_000 { 40 } else { 100 };
        let pose = |k: u64| Pose {
            x_um: k as f64 * 0.37,
            y_um: -(k as f64) * 0.13,
            theta_rad: 0.0,
        };
        let mut t_render = Vec::new();
        let mut frames = Vec::new();
        for k in 0..n {
            let t0 = Instant::now();
            let f = r.render_vec(&em, &[pose(k)], k);
            t_render.push(t0.elapsed().as_secs_f64() * 1e6);
            frames.push(f);
        }
        let (mut t_full, mut t_track) = (Vec::new(), Vec::new());
        let mut tracker = TargetLocator::new(PatternKind::Crosshair);
        for (k, f) in frames.iter().enumerate() {
            let view = ImageView::new(f, cam.width, cam.height, cam.width).expect("frame");
            let mut fresh = TargetLocator::new(PatternKind::Crosshair);
            let t0 = Instant::now();
            let a = fresh.locate(&view);
            t_full.push(t0.elapsed().as_secs_f64() * 1e6);
            let t0 = Instant::now();
            let b = tracker.locate(&view);
            if k > 0 {
                t_track.push(t0.elapsed().as_secs_f64() * 1e6);
            }
            assert!(a.ok() && b.ok(), "{w}x{h} frame {k}: {a:?} {b:?}");
        }
        rows.push((w, h, median(t_render), median(t_full), median(t_track)));
    }
    let base = rows[0];
    println!("frame size   render              full-frame search   tracking");
    let mut json = Vec::new();
    for &(w, h, rd, full, track) in &rows {
        println!(
            "{:>4}x{:<5} {:>9.1} us ({:>5.2}x) {:>9.1} us ({:>5.2}x) {:>7.1} us ({:>5.2}x)",
            w,
            h,
            rd,
            rd / base.2,
            full,
            full / base.3,
            track,
            track / base.4
        );
        json.push(serde_json::json!({
            "width": w, "height": h,
            "render_us": rd, "search_us": full, "tracking_us": track,
            "render_ratio": rd / base.2, "search_ratio": full / base.3, "tracking_ratio": track / base.4,
        }));
    }
    let dir =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-frame-size");
    std::fs::create_dir_all(&dir).expect("bench folder");
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&json).expect("json"),
    )
    .expect("results.json");
}
