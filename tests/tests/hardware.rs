//! The hardware boundaries, built with `--features hardware` (`.ci/run` runs these):
//! the LCD as a real full-screen window on an X server (Xvfb), checked by a
//! screenshot taken by a separate X client, and the V4L2 camera's error when no
//! device is there.
//!
//! Xvfb must be installed (Debian's `xvfb`; `.ci/run` installs it).

#![cfg(feature = "hardware")]

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::*;
use pixelstage_vision::display::Framebuffer;
use pixelstage_vision::scene::Scene;
use x11rb::connection::Connection;
use x11rb::protocol::xproto::{ConnectionExt, ImageFormat};
use x11rb::rust_connection::RustConnection;

/// An X server of its own (Xvfb) for one test, stopped when dropped.
struct Xvfb {
    child: Child,
    display: String,
}

impl Xvfb {
    /// Start Xvfb with one `w` x `h` 24-bit screen on a free display number. Its
    /// root window has the classic stipple (`-retro`), not black: a window that
    /// leaves part of the screen uncovered shows in a screenshot.
    fn start(w: u32, h: u32) -> Self {
        let mut n = 300 + std::process::id() % 600;
        while Path::new(&format!("/tmp/.X11-unix/X{n}")).exists()
            || Path::new(&format!("/tmp/.X{n}-lock")).exists()
        {
            n += 1;
        }
        let display = format!(":{n}");
        let child = Command::new("Xvfb")
            .args([
                &display,
                "-screen",
                "0",
                &format!("{w}x{h}x24"),
                "-retro",
                "-nolisten",
                "tcp",
                "-noreset",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start Xvfb (Debian's package xvfb; .ci/run installs it)");
        let x = Self { child, display };
        assert!(
            wait_until(Duration::from_secs(10), || RustConnection::connect(Some(
                &x.display
            ))
            .is_ok()),
            "Xvfb {} did not come up",
            x.display
        );
        x
    }

    /// The whole screen, as 0x00RRGGBB per pixel, with its size.
    fn screenshot(&self) -> ((usize, usize), Vec<u32>) {
        let (conn, screen) = RustConnection::connect(Some(&self.display)).unwrap();
        let root = &conn.setup().roots[screen];
        let (w, h) = (root.width_in_pixels, root.height_in_pixels);
        let img = conn
            .get_image(ImageFormat::Z_PIXMAP, root.root, 0, 0, w, h, !0)
            .unwrap()
            .reply()
            .unwrap();
        assert_eq!(img.depth, 24);
        // 24-bit depth is 32 bits per pixel, B, G, R, pad (little-endian).
        let px = img
            .data
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], 0]))
            .collect::<Vec<_>>();
        assert_eq!(px.len(), w as usize * h as usize);
        ((w as usize, h as usize), px)
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What the screen must show for framebuffer window `fb`, pixel by pixel: LCD pixel
/// (i, j) is screen column w / 2 + i, row h / 2 - j; its stripes 3i, 3i + 1, 3i + 2
/// are R, G, B; every other pixel is black.
fn expected_screen(fb: &Framebuffer, (w, h): (usize, usize)) -> Vec<u32> {
    let mut e = Vec::with_capacity(w * h);
    for row in 0..h {
        for col in 0..w {
            let i = col as i64 - (w / 2) as i64;
            let j = (h / 2) as i64 - row as i64;
            let (r, g, b) = (fb.get(3 * i, j), fb.get(3 * i + 1, j), fb.get(3 * i + 2, j));
            e.push(((r as u32) << 16) | ((g as u32) << 8) | b as u32);
        }
    }
    e
}

/// The screen's centre, 96 x 64 pixels, each drawn 6 x 6, as an RGB PNG at `path`
/// (for a person to look at: docs/hardware.md shows them).
fn save_centre(shot: &[u32], (w, h): (usize, usize), path: &Path) {
    let (cw, ch, k) = (96, 64, 6);
    let img = image::RgbImage::from_fn((cw * k) as u32, (ch * k) as u32, |x, y| {
        let (col, row) = (
            w / 2 - cw / 2 + x as usize / k,
            h / 2 - ch / 2 + y as usize / k,
        );
        let p = shot[row * w + col];
        image::Rgb([(p >> 16) as u8, (p >> 8) as u8, p as u8])
    });
    img.save(path).unwrap();
    println!("{}", path.display());
}

/// Pixels where two screens differ, and the first of them.
fn differences(a: &[u32], b: &[u32], w: usize) -> (usize, Option<(usize, usize, u32, u32)>) {
    let mut first = None;
    let mut n = 0;
    for (idx, (x, y)) in a.iter().zip(b).enumerate() {
        if x != y {
            n += 1;
            first.get_or_insert((idx % w, idx / w, *x, *y));
        }
    }
    (n, first)
}

#[test]
fn the_lcd_window_shows_the_display_models_codes_pixel_for_pixel() {
    let x = Xvfb::start(1280, 800);
    let dir = scratch("lcd-window");
    // A crosshair at a sub-pixel position (codes between 0 and 255 on its edge
    // stripes), and a checker with its four grey levels off the centre.
    let cases = [
        ("crosshair", launch_text(&[]), (123.4, -56.7)),
        (
            "checker",
            launch_text(&[("pattern = \"crosshair\"", "pattern = \"checker\"")]),
            (-1000.5, 333.3),
        ),
    ];
    for (name, text, (x_um, y_um)) in cases {
        let launch = write_launch(&dir, &format!("{name}.toml"), &text);
        let mut lcd = pixelstage()
            .args(["lcd", "--seconds", "30"])
            .arg(format!("--x-um={x_um}"))
            .arg(format!("--y-um={y_um}"))
            .arg("--launch")
            .arg(&launch)
            .env("DISPLAY", &x.display)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // It prints `shown W x H` once the target is on the screen.
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(lcd.stdout.take().unwrap()),
            &mut line,
        )
        .unwrap();
        assert_eq!(line.trim(), "shown 1280 x 800", "{name}");
        let (size, shot) = x.screenshot();
        let _ = lcd.kill();
        let _ = lcd.wait();
        let fb = Scene::from_launch(&Launch::load(&launch).unwrap()).framebuffer(x_um, y_um);
        let want = expected_screen(&fb, size);
        let (n, first) = differences(&shot, &want, size.0);
        assert_eq!(
            n, 0,
            "{name}: {n} pixels differ; first (col, row, got, want): {first:x?}"
        );
        save_centre(&shot, size, &dir.join(format!("{name}-screen.png")));
        // The window is at the screen's native resolution: every pixel is the
        // window's, none the root's stipple; and the target is there, with codes
        // between the extremes (the sub-pixel intensity commands).
        let lit = shot.iter().filter(|&&p| p != 0).count();
        assert!(lit > 50, "{name}: only {lit} lit pixels");
        let mut codes: Vec<u32> = shot
            .iter()
            .flat_map(|p| [p >> 16, (p >> 8) & 0xFF, p & 0xFF])
            .collect();
        codes.sort_unstable();
        codes.dedup();
        assert!(codes.len() >= 3, "{name}: codes {codes:?}");
        if name == "crosshair" {
            assert!(
                codes.iter().any(|&c| c > 0 && c < 255),
                "a sub-pixel position must command intermediate codes: {codes:?}"
            );
        }
    }
}

#[test]
fn an_lcd_process_in_a_run_shows_the_supervisors_display_state() {
    let _g = serial();
    let x = Xvfb::start(1024, 768);
    let dir = scratch("lcd-run");
    let text = launch_text(&[]).replace(
        "[[process]]\nname = \"motion\"",
        "[[process]]\nname = \"lcd\"\nrole = \"lcd\"\nenv = { RUST_LOG = \"pixelstage_vision=debug\" }\n\n[[process]]\nname = \"motion\"",
    );
    assert!(text.contains("role = \"lcd\""), "the launch edit applies");
    let launch = write_launch(&dir, "lcd.toml", &text);
    let out = dir.join("run");
    let id = run_id("lcdrun");
    let run = pixelstage()
        .env("DISPLAY", &x.display)
        .args([
            "run",
            "--quiet",
            "--clock",
            "realtime",
            "--duration",
            "4",
            "--run-id",
            &id,
        ])
        .arg("--launch")
        .arg(&launch)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Mid-run, the window shows the target where the supervisor put it.
    let log = out.join("logs").join("lcd.log");
    assert!(
        wait_until(Duration::from_secs(10), || std::fs::read_to_string(&log)
            .is_ok_and(|t| t.matches("shown").count() > 20)),
        "the lcd process shows display states"
    );
    let (size, shot) = x.screenshot();
    let (o, text_out) = finish(run);
    assert!(o.status.success(), "{text_out}");
    // The screenshot is exactly the framebuffer of one display state the lcd
    // process logged as shown.
    let scene = Scene::from_launch(&Launch::load(&launch).unwrap());
    let log = std::fs::read_to_string(&log).unwrap();
    let field = |l: &str, key: &str| -> Option<f64> {
        let at = l.find(&format!("{key}="))? + key.len() + 1;
        l[at..].split_whitespace().next()?.parse().ok()
    };
    let shown: Vec<(f64, f64)> = log
        .lines()
        .filter(|l| l.contains("shown"))
        .filter_map(|l| Some((field(l, "x_um")?, field(l, "y_um")?)))
        .collect();
    assert!(shown.len() > 20, "{log}");
    // The target moves: the states differ (the square path).
    assert!(shown.iter().any(|s| *s != shown[0]));
    let matching = shown
        .iter()
        .filter(|(x_um, y_um)| {
            let want = expected_screen(&scene.framebuffer(*x_um, *y_um), size);
            differences(&shot, &want, size.0).0 == 0
        })
        .count();
    assert!(
        matching >= 1,
        "the screenshot matches none of the {} display states shown",
        shown.len()
    );
    let s = summary(&out);
    let procs = s["processes"].to_string();
    assert!(procs.contains("\"lcd\""), "{procs}");
}

#[test]
fn a_camera_device_that_is_not_there_is_named_and_nothing_runs_on() {
    let dir = scratch("v4l2-absent");
    let text = launch_text(&[
        ("clock = \"lockstep\"", "clock = \"realtime\""),
        (
            "[camera]\n",
            "[camera]\ndevice = \"/dev/video-pixelstage-absent\"\n",
        ),
    ]);
    let launch = write_launch(&dir, "absent.toml", &text);
    let out = dir.join("run");
    let id = run_id("v4l2absent");
    let t0 = std::time::Instant::now();
    let o = pixelstage()
        .args(["run", "--quiet", "--duration", "5", "--run-id", &id])
        .arg("--launch")
        .arg(&launch)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{text}");
    assert!(
        text.contains("camera.device = /dev/video-pixelstage-absent: no such device"),
        "{text}"
    );
    // The run stopped at the camera's error, long before its 5 s (no wall-clock
    // limit asserted: CI machines are loaded).
    eprintln!("stopped after {:?}", t0.elapsed());
    assert!(processes_of_run(&id).is_empty());
}
