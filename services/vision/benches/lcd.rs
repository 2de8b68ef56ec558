//! Cost of one update of the LCD window at a full-HD screen's native resolution,
//! under Xvfb: painting the whole screen alone (the CPU baseline), an update that
//! repaints and sends the whole screen, and the window's update, which repaints
//! and sends only the old and new target's rectangles; against the display update
//! period (`display.update_ms`). Needs Xvfb (Debian's `xvfb`).
//! Run: `cargo bench -p pixelstage-vision --features window --bench lcd`.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pixelstage_interfaces::launch::Launch;
use pixelstage_vision::lcd::window::WindowLcd;
use pixelstage_vision::lcd::{paint, Lcd};
use pixelstage_vision::scene::Scene;

const W: usize = 1920;
const H: usize = 1080;
const N: usize = 400;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[(v.len() * 99) / 100])
}

/// The target's positions over `N` updates: the default square's 2 mm/s for
/// 10 ms per update, i.e. 20 um (a fraction of an LCD pixel) per step.
fn position(k: usize) -> (f64, f64) {
    (20.0 * k as f64 - 4000.0, 0.37 * k as f64)
}

fn main() {
    let mut n = 300 + std::process::id() % 600;
    while Path::new(&format!("/tmp/.X11-unix/X{n}")).exists() {
        n += 1;
    }
    let display = format!(":{n}");
    let mut xvfb = Command::new("Xvfb")
        .args([
            &display,
            "-screen",
            "0",
            &format!("{W}x{H}x24"),
            "-nolisten",
            "tcp",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start Xvfb (Debian's package xvfb)");
    let t0 = Instant::now();
    while !Path::new(&format!("/tmp/.X11-unix/X{n}")).exists() && t0.elapsed().as_secs() < 10 {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::env::set_var("DISPLAY", &display);
    let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("default launch");
    let scene = Scene::from_launch(&l);

    let mut screen = vec![0u32; W * H];
    let paint_ms: Vec<f64> = (0..N)
        .map(|k| {
            let (x, y) = position(k);
            let fb = scene.framebuffer(x, y);
            let t = Instant::now();
            paint(&fb, (W, H), &mut screen);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();

    let mut lcd = WindowLcd::open(&l).expect("open the LCD window");
    assert_eq!(lcd.size(), Some((W as u32, H as u32)), "native resolution");
    let mut run = |full: bool| -> Vec<f64> {
        lcd.set_full_repaint(full);
        (0..N)
            .map(|k| {
                let (x, y) = position(k);
                let t = Instant::now();
                lcd.show(x, y + if full { 0.5 } else { 0.0 }).expect("show");
                lcd.pump(Duration::ZERO).expect("pump");
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect()
    };
    let full = stats(run(true));
    let partial = stats(run(false));
    drop(lcd);
    let _ = xvfb.kill();
    let _ = xvfb.wait();

    let paint = stats(paint_ms);
    let period = l.display.update_ms;
    println!("LCD window update, {W} x {H} under Xvfb, {N} updates each (ms, median / p99):");
    println!(
        "  paint the whole screen (CPU only, baseline)      {:7.3} / {:7.3}",
        paint.0, paint.1
    );
    println!(
        "  update: whole screen painted and sent            {:7.3} / {:7.3}  ({:.2}x the paint)",
        full.0,
        full.1,
        full.0 / paint.0
    );
    println!(
        "  update: the target's rectangles only (the window) {:7.3} / {:7.3}  ({:.3}x the whole-screen update)",
        partial.0,
        partial.1,
        partial.0 / full.0
    );
    println!(
        "  display update period {period} ms: the window's p99 is {:.1} % of it, the whole-screen update's {:.0} %",
        100.0 * partial.1 / period,
        100.0 * full.1 / period
    );
}
