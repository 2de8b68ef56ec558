//! The LCD as a real full-screen window (cargo feature `window`): winit for the
//! window, softbuffer to put the pixels on it, on X11 (libX11 and libxcb are loaded
//! at run time).
//!
//! The window covers the primary monitor at its native resolution, without
//! decorations. Each [`Lcd::show`] paints the target's framebuffer window
//! ([`super::paint`]) and presents it at once; the window's events are pumped
//! without blocking, so the caller keeps its own schedule. Escape or closing the
//! window ends it.

use std::num::NonZeroU32;
use std::rc::Rc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context as _, Result};
use pixelstage_interfaces::launch::Launch;
use pixelstage_interfaces::msg::Display;
use pixelstage_interfaces::names::Channel;
use pixelstage_node::{Ctx, Inbox, Now, Outcome, Worker};
use winit::application::ApplicationHandler;
use winit::dpi::{PhysicalPosition, PhysicalSize};
use winit::event::{ElementState, KeyEvent, WindowEvent};
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::platform::pump_events::{EventLoopExtPumpEvents, PumpStatus};
use winit::platform::x11::EventLoopBuilderExtX11;
use winit::window::{Fullscreen, Window, WindowId};

use super::{paint, repaint, Lcd};
use crate::display::Framebuffer;
use crate::scene::Scene;

type Surface = softbuffer::Surface<Rc<Window>, Rc<Window>>;

/// The window and what it shows.
struct App {
    scene: Scene,
    window: Option<(Rc<Window>, Surface)>,
    /// The target position shown and its framebuffer window.
    shown: Option<((f64, f64), Framebuffer)>,
    /// The framebuffer window the window's buffer holds.
    painted: Option<Framebuffer>,
    /// Repaint and send the whole screen at every update (the baseline of
    /// `cargo bench -p pixelstage-vision --features window --bench lcd`).
    full_repaint: bool,
    /// The window wants painting again (it was resized or exposed).
    dirty: bool,
    closed: bool,
    error: Option<anyhow::Error>,
}

impl App {
    /// Put what is shown on the screen. Only the rectangles of the old and the new
    /// target are repainted and sent to the X server when the buffer still holds the
    /// last frame (its age is 1) and `full` is false; otherwise the whole screen.
    fn draw(&mut self, full: bool) -> Result<()> {
        let (Some((win, surface)), Some((_, fb))) = (self.window.as_mut(), self.shown.as_ref())
        else {
            return Ok(());
        };
        let size = win.inner_size();
        let (Some(w), Some(h)) = (NonZeroU32::new(size.width), NonZeroU32::new(size.height)) else {
            return Ok(());
        };
        surface
            .resize(w, h)
            .map_err(|e| anyhow!("LCD window: resize to {w} x {h}: {e}"))?;
        let mut buf = surface
            .buffer_mut()
            .map_err(|e| anyhow!("LCD window: its buffer: {e}"))?;
        let screen = (w.get() as usize, h.get() as usize);
        let partial = !full && !self.full_repaint && buf.age() == 1;
        let presented = match (&self.painted, partial) {
            (Some(old), true) => {
                let damage: Vec<softbuffer::Rect> = repaint(old, fb, screen, &mut buf)
                    .into_iter()
                    .filter_map(|(x, y, cols, rows)| {
                        Some(softbuffer::Rect {
                            x: x as u32,
                            y: y as u32,
                            width: NonZeroU32::new(cols as u32)?,
                            height: NonZeroU32::new(rows as u32)?,
                        })
                    })
                    .collect();
                buf.present_with_damage(&damage)
            }
            _ => {
                paint(fb, screen, &mut buf);
                buf.present()
            }
        };
        presented.map_err(|e| anyhow!("LCD window: present: {e}"))?;
        self.painted = Some(fb.clone());
        self.dirty = false;
        Ok(())
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, el: &ActiveEventLoop) {
        if self.window.is_some() {
            return;
        }
        let created = (|| -> Result<(Rc<Window>, Surface)> {
            let monitor = el
                .primary_monitor()
                .or_else(|| el.available_monitors().next())
                .context("LCD window: the display server reports no monitor")?;
            let attrs = Window::default_attributes()
                .with_title("pixelstage LCD")
                .with_decorations(false)
                .with_inner_size(monitor.size())
                .with_position(monitor.position())
                .with_fullscreen(Some(Fullscreen::Borderless(Some(monitor.clone()))));
            let win = Rc::new(
                el.create_window(attrs)
                    .context("LCD window: cannot create it")?,
            );
            let ctx = softbuffer::Context::new(win.clone())
                .map_err(|e| anyhow!("LCD window: softbuffer context: {e}"))?;
            let surface = Surface::new(&ctx, win.clone())
                .map_err(|e| anyhow!("LCD window: softbuffer surface: {e}"))?;
            let PhysicalSize { width, height } = monitor.size();
            let PhysicalPosition { x, y } = monitor.position();
            tracing::info!(
                width,
                height,
                x,
                y,
                "LCD window at the monitor's native resolution"
            );
            Ok((win, surface))
        })();
        match created {
            Ok(w) => {
                self.window = Some(w);
                self.dirty = true;
            }
            Err(e) => {
                self.error = Some(e);
                el.exit();
            }
        }
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        match event {
            WindowEvent::CloseRequested
            | WindowEvent::KeyboardInput {
                event:
                    KeyEvent {
                        logical_key: Key::Named(NamedKey::Escape),
                        state: ElementState::Pressed,
                        ..
                    },
                ..
            } => {
                self.closed = true;
                el.exit();
            }
            WindowEvent::Resized(_) | WindowEvent::RedrawRequested => self.dirty = true,
            _ => {}
        }
    }
}

/// A full-screen window showing the launch file's target.
pub struct WindowLcd {
    event_loop: EventLoop<()>,
    app: App,
}

impl WindowLcd {
    /// Open the window on the display server of `DISPLAY`. Errors say what is
    /// missing (no display server, no monitor).
    pub fn open(l: &Launch) -> Result<Self> {
        if std::env::var_os("DISPLAY").is_none() {
            bail!("LCD window: DISPLAY is not set: no X display to open the window on (docs/deploy.md)");
        }
        let event_loop = EventLoop::builder()
            .with_any_thread(true)
            .build()
            .context("LCD window: cannot reach the X display")?;
        let mut lcd = Self {
            event_loop,
            app: App {
                scene: Scene::from_launch(l),
                window: None,
                shown: None,
                painted: None,
                full_repaint: false,
                dirty: false,
                closed: false,
                error: None,
            },
        };
        // The window is made when the event loop first resumes.
        let deadline = Instant::now() + Duration::from_secs(5);
        while lcd.app.window.is_none() {
            lcd.pump(Duration::from_millis(10))?;
            if Instant::now() > deadline {
                bail!("LCD window: not created within 5 s");
            }
        }
        Ok(lcd)
    }

    /// Handle the window's events for up to `wait`; repaint if it asked. Errors
    /// when the window was closed or failed.
    pub fn pump(&mut self, wait: Duration) -> Result<()> {
        let status = self.event_loop.pump_app_events(Some(wait), &mut self.app);
        if let Some(e) = self.app.error.take() {
            return Err(e);
        }
        if self.app.closed || matches!(status, PumpStatus::Exit(_)) {
            bail!("LCD window: closed");
        }
        if self.app.dirty {
            // Resized or exposed: the whole screen again.
            self.app.draw(true)?;
        }
        Ok(())
    }

    /// Repaint and send the whole screen at every update instead of the target's
    /// rectangles only (for measuring what the partial update saves).
    pub fn set_full_repaint(&mut self, on: bool) {
        self.app.full_repaint = on;
    }

    /// The window's size, px (the monitor's native resolution).
    pub fn size(&self) -> Option<(u32, u32)> {
        self.app.window.as_ref().map(|(w, _)| {
            let s = w.inner_size();
            (s.width, s.height)
        })
    }
}

impl Lcd for WindowLcd {
    fn kind(&self) -> &'static str {
        "window"
    }

    fn show(&mut self, x_um: f64, y_um: f64) -> Result<()> {
        let key = (x_um, y_um);
        if self.app.shown.as_ref().is_some_and(|(k, _)| *k == key) {
            return Ok(());
        }
        self.app.shown = Some((key, self.app.scene.framebuffer(x_um, y_um)));
        self.app.draw(false)
    }
}

/// The `lcd` role's worker: shows the newest display state, and pumps the window's
/// events every few milliseconds.
struct LcdWorker {
    lcd: WindowLcd,
    display: Inbox<Display>,
    pump_ticks: u64,
}

impl Worker for LcdWorker {
    fn wake_on(&self) -> u64 {
        Channel::Display.bit()
    }

    fn first_due(&self) -> u64 {
        self.pump_ticks
    }

    fn tick(&mut self, now: &Now) -> Result<Outcome> {
        if let Some(d) = self.display.latest(now)? {
            self.lcd.show(d.target_x_um, d.target_y_um)?;
            tracing::debug!(
                seq = d.stamp.seq,
                x_um = d.target_x_um,
                y_um = d.target_y_um,
                "shown"
            );
        }
        self.lcd.pump(Duration::ZERO)?;
        Ok(Outcome::due(now.tick + self.pump_ticks))
    }
}

/// Run the `lcd` role until the run stops.
pub fn run(ctx: &Ctx) -> Result<()> {
    let l = &ctx.spec;
    let mut w = LcdWorker {
        lcd: WindowLcd::open(l)?,
        display: Inbox::new(ctx, |m: &Display| &m.stamp)?,
        // Every 10 ms.
        pump_ticks: (10_000 / l.run.tick_us.max(1)).max(1),
    };
    pixelstage_node::run(ctx, &mut w)
}

/// Show the target at (`x_um`, `y_um`) for `seconds`, or until the window is
/// closed. Prints `shown WIDTH x HEIGHT` on stdout once it is on the screen.
pub fn show_for(l: &Launch, x_um: f64, y_um: f64, seconds: f64) -> Result<()> {
    let mut lcd = WindowLcd::open(l)?;
    lcd.show(x_um, y_um)?;
    lcd.pump(Duration::ZERO)?;
    let (w, h) = lcd.size().unwrap_or_default();
    println!("shown {w} x {h}");
    // Infinite (no --seconds): until the window is closed.
    let end = seconds
        .is_finite()
        .then(|| Instant::now() + Duration::from_secs_f64(seconds.max(0.0)));
    while end.is_none_or(|e| Instant::now() < e) {
        match lcd.pump(Duration::from_millis(20)) {
            Ok(()) => {}
            Err(e) if e.to_string() == "LCD window: closed" => return Ok(()),
            Err(e) => return Err(e),
        }
    }
    Ok(())
}
