//! Cost of one frame: rendering (camera model) and locating (crosshair, full-frame
//! search and tracking), 640x480 by default. Run: `cargo bench -p pixelstage-vision`.

use std::mem::MaybeUninit;
use std::time::Instant;

use pixelstage_interfaces::launch::Launch;
use pixelstage_vision::locate::crosshair::CrosshairLocator;
use pixelstage_vision::locate::ImageView;
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("default launch");
    let mut r = Renderer::new(Camera::from_launch(&l));
    let em = Scene::from_launch(&l).emission(0.0, 0.0);
    let (w, h) = (r.cam.width, r.cam.height);
    let mut buf = vec![MaybeUninit::<u8>::uninit(); w * h];
    let n = 200;
    let mut t_render = Vec::new();
    let mut t_ideal = Vec::new();
    for k in 0..n {
        let pose = Pose {
            x_um: k as f64 * 3.7,
            y_um: -(k as f64) * 1.3,
            theta_rad: 0.0,
        };
        let t0 = Instant::now();
        r.ideal(&em, &[pose]);
        t_ideal.push(t0.elapsed().as_secs_f64() * 1e6);
        r.expose(k, &mut buf, w);
        t_render.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let frames: Vec<Vec<u8>> = (0..n)
        .map(|k| {
            let pose = Pose {
                x_um: k as f64 * 3.7,
                y_um: -(k as f64) * 1.3,
                theta_rad: 0.0,
            };
            r.render_vec(&em, &[pose], k)
        })
        .collect();
    let _ = &buf;
    let mut t_full = Vec::new();
    let mut t_track = Vec::new();
    let mut tracker = CrosshairLocator::new();
    for f in &frames {
        let view = ImageView::new(f, w, h, w).expect("frame");
        let mut fresh = CrosshairLocator::new();
        let t0 = Instant::now();
        let a = fresh.locate(&view);
        t_full.push(t0.elapsed().as_secs_f64() * 1e6);
        let t0 = Instant::now();
        let b = tracker.locate(&view);
        t_track.push(t0.elapsed().as_secs_f64() * 1e6);
        assert!(a.ok() && b.ok());
    }
    println!("frame {w}x{h}, {n} frames, median per frame:");
    println!(
        "  render (camera model, noise): {:8.1} us",
        median(t_render)
    );
    println!(
        "    of which optics (noise-free signal): {:8.1} us",
        median(t_ideal)
    );
    println!("  locate crosshair, full frame: {:8.1} us", median(t_full));
    println!(
        "  locate crosshair, tracking:   {:8.1} us",
        median(t_track.split_off(1))
    );
}
