//! Python access to a live system (issue 16 item 4): examples/python/live.py, run
//! by the Python of a virtual environment with the iceoryx2 and numpy packages
//! (deploy/tool-tests.sh makes it and names it in PIXELSTAGE_PYTHON), against a
//! real realtime run, over the run's own iceoryx2 shared memory.
#![cfg(feature = "tools")]

mod common;

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use common::*;

fn python() -> Command {
    let py = std::env::var("PIXELSTAGE_PYTHON").expect(
        "PIXELSTAGE_PYTHON must name the Python of a venv with examples/python/requirements.txt \
         (deploy/tool-tests.sh makes one)",
    );
    let mut c = Command::new(py);
    c.arg(example());
    c
}

fn example() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/python/live.py")
}

#[test]
fn the_python_example_reads_telemetry_and_frames_of_a_running_run_without_copying() {
    let _g = serial();
    let dir = scratch("python");
    let id = run_id("python");
    let child = start_realtime(&id, "8", None, &dir.join("out"));
    assert!(wait_until(Duration::from_secs(10), || worker_pid(
        &id, "motion"
    )
    .is_some()));
    std::thread::sleep(Duration::from_millis(500));
    let o = python()
        .args(["--run-id", &id, "--telemetry", "300", "--frames", "5"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let of = |c: &str| -> Vec<&serde_json::Value> {
        lines.iter().filter(|l| l["channel"] == c).collect()
    };
    // 300 servo ticks in order, on the default square (2 mm half side).
    let tel = of("telemetry");
    assert_eq!(tel.len(), 300, "{text}");
    let seq: Vec<u64> = tel.iter().map(|l| l["seq"].as_u64().unwrap()).collect();
    assert!(seq.windows(2).all(|w| w[1] > w[0]), "{seq:?}");
    for l in &tel {
        let cmd: Vec<f64> = (0..2).map(|i| l["cmd_um"][i].as_f64().unwrap()).collect();
        assert!(cmd.iter().all(|c| c.abs() <= 2000.0 + 1e-6), "{l}");
        let e = l["error_um"].as_f64().expect("a finite tracking error");
        assert!(e < 200.0, "{l}");
    }
    // Frames through a numpy view of the shared-memory sample, with the target in.
    let frames = of("frames");
    assert_eq!(frames.len(), 5, "{text}");
    for f in &frames {
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(640), Some(480))
        );
        assert_eq!(f["zero_copy"], true, "{f}");
        assert!(
            f["max_dn"].as_u64().unwrap() > 100,
            "the target is seen: {f}"
        );
    }
    let fs: Vec<u64> = frames.iter().map(|l| l["seq"].as_u64().unwrap()).collect();
    assert!(fs.windows(2).all(|w| w[1] > w[0]), "{fs:?}");
    let last = lines.last().unwrap();
    assert_eq!(last["summary"], true);
    assert_eq!(last["frames_copied"], 0);
    let (o, text) = finish(child);
    assert!(o.status.success(), "{text}");
    // The run's summary is unaffected by the extra subscriber.
    let s = summary(&dir.join("out"));
    assert_eq!(s["status"], "completed");
}

#[test]
fn the_python_example_names_a_run_that_is_not_there() {
    let _g = serial();
    let o = python()
        .args(["--run-id", "nosuchrun0", "--timeout", "2"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot open motion/telemetry of run nosuchrun0"),
        "{err}"
    );
}
