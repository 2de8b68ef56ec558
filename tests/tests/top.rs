//! `pixelstage top` driven as a person would (issue 16 item 1): in a real
//! terminal (tmux), against real runs, with keys sent to it and the screen read
//! back. Needs tmux (deploy/tool-tests.sh installs it).
#![cfg(feature = "tools")]

mod common;

use std::process::Command;
use std::time::Duration;

use common::*;

/// A tmux server of its own with one session running a command.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(socket: &str, command: &str) -> Self {
        let t = Tmux {
            socket: socket.to_string(),
        };
        let o = t
            .cmd()
            .args([
                "new-session",
                "-d",
                "-s",
                "top",
                "-x",
                "160",
                "-y",
                "48",
                command,
            ])
            .output()
            .expect("tmux");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        t
    }

    fn cmd(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.socket]);
        c
    }

    fn screen(&self) -> String {
        let o = self
            .cmd()
            .args(["capture-pane", "-p", "-t", "top"])
            .output()
            .expect("tmux capture-pane");
        String::from_utf8_lossy(&o.stdout).to_string()
    }

    fn keys(&self, k: &str) {
        let o = self
            .cmd()
            .args(["send-keys", "-t", "top", k])
            .output()
            .expect("tmux send-keys");
        assert!(o.status.success());
    }

    fn alive(&self) -> bool {
        self.cmd()
            .args(["has-session", "-t", "top"])
            .output()
            .is_ok_and(|o| o.status.success())
    }

    /// Wait until the screen satisfies `f`; the last screen either way.
    fn wait(&self, secs: u64, f: impl Fn(&str) -> bool) -> (bool, String) {
        let mut last = String::new();
        let ok = wait_until(Duration::from_secs(secs), || {
            last = self.screen();
            f(&last)
        });
        (ok, last)
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd().arg("kill-server").output();
    }
}

/// The simulated time top shows ("t = 1.234 s").
fn shown_time(screen: &str) -> Option<f64> {
    let rest = screen.split("t = ").nth(1)?;
    rest.split_whitespace().next()?.parse().ok()
}

#[test]
fn top_shows_a_running_run_live_pauses_switches_runs_and_quits() {
    let _g = serial();
    let dir = scratch("top");
    let (a, b) = (run_id("topa"), run_id("topb"));
    let run_a = start_realtime(&a, "25", None, &dir.join("a"));
    let run_b = start_realtime(&b, "25", None, &dir.join("b"));
    for id in [&a, &b] {
        assert!(wait_until(Duration::from_secs(15), || worker_pid(
            id, "motion"
        )
        .is_some()));
    }
    let stats = dir.join("top-stats.json");
    let exe = env!("CARGO_BIN_EXE_pixelstage-under-test");
    let tmux = Tmux::start(
        &format!("pxs-top-{}", std::process::id()),
        &format!("{exe} top --run-id {a} --stats {}", stats.display()),
    );
    // The run's processes, the servo loop and both plots, live.
    let (ok, screen) = tmux.wait(20, |s| {
        s.contains(&format!("run {a}"))
            && ["motion", "camera", "locator", "supervisor"]
                .iter()
                .all(|p| s.contains(p))
            && s.contains("watchdog: acting on measurements")
            && s.contains("latency")
            && shown_time(s).is_some()
    });
    assert!(ok, "{screen}");
    assert!(
        screen.contains("tracking error (commanded - true)"),
        "{screen}"
    );
    assert!(screen.contains("position, um"), "{screen}");
    // The runs are not realtime scheduled, and top says so.
    assert!(
        screen.contains("servo loop under ordinary scheduling (other)"),
        "{screen}"
    );
    assert!(screen.contains("alive"), "{screen}");
    assert!(!screen.contains("PAUSED"), "{screen}");
    // The time moves on ...
    let t0 = shown_time(&screen).unwrap();
    let (ok, screen) = tmux.wait(10, |s| shown_time(s).is_some_and(|t| t > t0 + 0.2));
    assert!(ok, "the view is live: {screen}");
    // ... until p pauses the view, and again after p.
    tmux.keys("p");
    let (ok, paused) = tmux.wait(5, |s| s.contains("PAUSED"));
    assert!(ok, "{paused}");
    let t_paused = shown_time(&paused).unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let still = tmux.screen();
    assert_eq!(shown_time(&still), Some(t_paused), "paused: {still}");
    tmux.keys("p");
    let (ok, screen) = tmux.wait(5, |s| {
        !s.contains("PAUSED") && shown_time(s).is_some_and(|t| t > t_paused)
    });
    assert!(ok, "resumed: {screen}");
    // n: the other run.
    tmux.keys("n");
    let (ok, screen) = tmux.wait(10, |s| {
        s.contains(&format!("run {b}")) && s.contains("watchdog: acting on measurements")
    });
    assert!(ok, "switched to run {b}: {screen}");
    // q: it ends, and leaves the terminal as it was.
    tmux.keys("q");
    assert!(
        wait_until(Duration::from_secs(10), || !tmux.alive()),
        "{}",
        tmux.screen()
    );
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    assert!(s["frames"].as_u64().unwrap() > 10, "{s}");
    assert_eq!(s["runs_seen"], serde_json::json!([a, b]));
    // The runs went on undisturbed.
    for child in [run_a, run_b] {
        let (o, text) = finish(child);
        assert!(o.status.success(), "{text}");
    }
    for d in ["a", "b"] {
        assert_eq!(summary(&dir.join(d))["status"], "completed");
    }
}

#[test]
fn top_names_a_run_that_is_not_there_before_taking_the_terminal() {
    let o = pixelstage()
        .args(["top", "--run-id", "nosuchrun1"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no run \"nosuchrun1\" is going"), "{err}");
    let o = pixelstage().args(["top", "--hz", "500"]).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("must be within 1 to 60 Hz"), "{err}");
}
