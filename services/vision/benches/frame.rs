//! Cost of one 640x480 frame, single thread: rendering (the camera model) and each
//! locator, full-frame search and tracking; and of building the generic fit's edge
//! table (once per blur the fit tries), against the full-frame search of the same
//! run. Run: `cargo bench -p pixelstage-vision`.

use std::mem::MaybeUninit;
use std::time::Instant;

use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_vision::locate::edge::EdgeTable;
use pixelstage_vision::locate::fit::{refine, Model};
use pixelstage_vision::locate::{ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn us(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e6
}

fn main() {
    let n = 200;
    let mut search_us = Vec::new();
    for pattern in [PatternKind::Crosshair, PatternKind::Checker] {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("default launch");
        l.display.pattern = pattern;
        let cam = Camera::from_launch(&l);
        let mut r = Renderer::new(cam);
        let at = match pattern {
            PatternKind::Crosshair => (0.0, 0.0),
            PatternKind::Checker => (-l.display.pixel_w_um / 6.0, -l.display.pixel_h_um / 2.0),
        };
        let em = Scene::from_launch(&l).emission(at.0, at.1);
        let (w, h) = (cam.width, cam.height);
        let pose = |k: u64| Pose {
            x_um: k as f64 * 0.37 - at.0,
            y_um: -(k as f64) * 0.13 - at.1,
            theta_rad: 0.0,
        };
        let mut buf = vec![MaybeUninit::<u8>::uninit(); w * h];
        let (mut t_ideal, mut t_render) = (Vec::new(), Vec::new());
        for k in 0..n {
            let t0 = Instant::now();
            r.ideal(&em, &[pose(k)]);
            t_ideal.push(us(t0));
            r.expose(k, &mut buf, w);
            t_render.push(us(t0));
        }
        let frames: Vec<Vec<u8>> = (0..n).map(|k| r.render_vec(&em, &[pose(k)], k)).collect();
        let (mut t_full, mut t_track, mut t_fit) = (Vec::new(), Vec::new(), Vec::new());
        let mut tracker = TargetLocator::new(pattern);
        let mut model = Model::default();
        for (k, f) in frames.iter().enumerate() {
            let view = ImageView::new(f, w, h, w).expect("frame");
            let mut fresh = TargetLocator::new(pattern);
            let t0 = Instant::now();
            let a = fresh.locate(&view);
            t_full.push(us(t0));
            let t0 = Instant::now();
            let b = tracker.locate(&view);
            if k > 0 {
                t_track.push(us(t0));
            }
            assert!(a.ok() && b.ok(), "{pattern:?} frame {k}: {a:?} {b:?}");
            let (wx, wy) = cam.unproject(b.x_px, b.y_px);
            let init = Pose {
                x_um: wx - at.0,
                y_um: wy - at.1,
                theta_rad: 0.0,
            };
            let t0 = Instant::now();
            let rf = refine(&cam, &em, &view, init, &mut model);
            t_fit.push(us(t0));
            assert_eq!(rf.status, pixelstage_interfaces::msg::Status::Ok);
        }
        println!("{pattern:?}, frame {w}x{h}, {n} frames, median per frame:");
        println!(
            "  render (camera model and sensor): {:8.1} us (optics {:.1} us)",
            median(t_render),
            median(t_ideal)
        );
        search_us.push(median(t_full.clone()));
        println!(
            "  paper's method, full-frame search: {:8.1} us",
            median(t_full)
        );
        println!(
            "  paper's method, tracking:          {:8.1} us",
            median(t_track)
        );
        println!(
            "  model fit from the tracked result: {:8.1} us",
            median(t_fit)
        );
    }
    // The edge table for blurs the generic fit meets (sigma px, pillbox q px^2).
    let base = search_us.iter().sum::<f64>() / search_us.len() as f64;
    println!("edge table of the generic fit, median build (baseline: the full-frame search above, {base:.1} us):");
    for (sigma, q) in [(0.8, 0.5), (1.5, 0.5), (2.5, 0.0), (1.0, 0.01), (1.0, 2.0)] {
        let mut tab = EdgeTable::default();
        let t: Vec<f64> = (0..100)
            .map(|k| {
                let t0 = Instant::now();
                // A new blur each time (an unchanged one is not rebuilt).
                tab.set(sigma * (1.0 + 1e-9 * k as f64), 0.1, q);
                us(t0)
            })
            .collect();
        let m = median(t);
        println!(
            "  sigma {sigma:.1} px, pillbox q {q:.2} px^2: {m:7.1} us ({:.2}x the search)",
            m / base
        );
    }
}
