//! End to end, issue 13's record and replay: a run recorded with `--record-frames`
//! replays bit for bit for every role (real processes, the recorded ones fed by the
//! replay feeder over real iceoryx2), a tampered record is caught at the first
//! differing message, a record cut short by SIGKILL replays up to the cut, and what
//! cannot be replayed is refused by name.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

use common::*;
use pixelstage_interfaces::msg::{Measurement, Telemetry};
use pixelstage_interfaces::names::Channel;
use pixelstage_interfaces::recording::{Kind, Reader};

fn deploy(name: &str) -> String {
    format!("{}/../deploy/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn replay(dir: &Path, roles: &str, out: &Path) -> Output {
    pixelstage()
        .args(["replay", "--quiet", "--role", roles, "--out"])
        .arg(out)
        .arg(dir)
        .output()
        .expect("start pixelstage replay")
}

fn report(out: &Path) -> serde_json::Value {
    let p = out.join("replay.json");
    serde_json::from_slice(&std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

/// Record `launch` for `secs` simulated seconds, with frames, into `dir`.
fn record(launch: &str, secs: &str, dir: &Path) {
    let o = run(&[
        "--launch",
        launch,
        "--duration",
        secs,
        "--record-frames",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Byte offset in messages.bin of the payload of the `n`-th message of `channel`,
/// and the tick it was published in.
fn payload_offset(record: &Path, channel: Channel, n: usize) -> (u64, u64) {
    let mut r = Reader::open(record).unwrap();
    let (mut off, mut seen) = (16u64, 0);
    while let Some(e) = r.next_entry().unwrap() {
        if e.kind == Kind::Message(channel) {
            if seen == n {
                return (off + 16, e.tick);
            }
            seen += 1;
        }
        off += 16 + e.bytes.len() as u64;
    }
    panic!("{channel:?} has only {seen} messages");
}

/// Overwrite 8 bytes of messages.bin at `at` with `v`.
fn patch(record: &Path, at: u64, v: f64) {
    use std::io::{Seek, SeekFrom, Write};
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open(record.join("messages.bin"))
        .unwrap();
    f.seek(SeekFrom::Start(at)).unwrap();
    f.write_all(&v.to_le_bytes()).unwrap();
}

fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("record")).unwrap();
    for f in [
        "launch.toml",
        "summary.json",
        "record/meta.json",
        "record/messages.bin",
    ] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

#[test]
fn every_role_replays_bit_exact_against_a_recorded_run() {
    let _serial = serial();
    let dir = scratch("replay-roles");
    // The modified Smith predictor on a mismatched plant: every channel carries
    // messages, plant models included.
    let rec = dir.join("rec");
    record(&deploy("msp-mismatch.toml"), "2", &rec);
    let trace = std::fs::read(rec.join("trace.csv")).unwrap();
    for roles in [
        "locator",
        "camera",
        "motion",
        "supervisor",
        "motion,supervisor",
    ] {
        let out = dir.join(format!("replay-{roles}"));
        let o = replay(&rec, roles, &out);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{roles}: {text}{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let r = report(&out);
        assert_eq!(r["bit_exact"], true, "{roles}: {r}");
        let chans = r["channels"].as_array().unwrap();
        for c in chans {
            let n = c["recorded"].as_u64().unwrap();
            assert!(n > 0, "{roles}: nothing recorded on {c}");
            assert_eq!(c["replayed"].as_u64(), Some(n), "{roles}: {c}");
            assert_eq!(c["identical"].as_u64(), Some(n), "{roles}: {c}");
        }
        let want = match roles {
            "locator" | "camera" => 1,
            "motion" => 2,
            "supervisor" => 3,
            _ => 5,
        };
        assert_eq!(chans.len(), want, "{roles}: {r}");
        // The replay's own trace (the telemetry, recorded or replayed) is the same file.
        assert!(
            std::fs::read(out.join("trace.csv")).unwrap() == trace,
            "{roles}: trace.csv differs"
        );
    }
}

#[test]
fn a_tampered_record_is_caught_at_the_first_differing_message() {
    let _serial = serial();
    let dir = scratch("replay-diverge");
    let rec = dir.join("rec");
    record(&deploy("sim.toml"), "1.5", &rec);

    // An output changed: the replayed motion's 700th telemetry differs there, in
    // its cmd_x_um field, and nowhere before.
    let out_changed = dir.join("out-changed");
    copy_run(&rec, &out_changed);
    let cmd_x = std::mem::offset_of!(Telemetry, cmd_x_um) as u64;
    let (at, tick) = payload_offset(&out_changed.join("record"), Channel::Telemetry, 700);
    patch(&out_changed.join("record"), at + cmd_x, 1234.5);
    let o = replay(&out_changed, "motion", &dir.join("r1"));
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let r = report(&dir.join("r1"));
    assert_eq!(r["bit_exact"], false);
    let d = &r["first_difference"];
    assert_eq!(d["channel"], "motion/telemetry", "{r}");
    assert_eq!(d["message"], 700, "{r}");
    assert_eq!(d["tick_recorded"].as_u64(), Some(tick), "{r}");
    let what = d["what"].as_str().unwrap();
    assert!(what.starts_with("cmd_x_um: 1234.5 recorded, "), "{what}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("DIVERGED") && stdout.contains("message 700"),
        "{stdout}"
    );

    // An input changed: a measurement 30 um off reaches motion, whose outputs then
    // differ from the first tick it acted on it, not before.
    let in_changed = dir.join("in-changed");
    copy_run(&rec, &in_changed);
    let pos_x = std::mem::offset_of!(Measurement, pos_x_um) as u64;
    let (at, mtick) = payload_offset(&in_changed.join("record"), Channel::Measurement, 40);
    let old = {
        let b = std::fs::read(in_changed.join("record/messages.bin")).unwrap();
        f64::from_le_bytes(b[(at + pos_x) as usize..][..8].try_into().unwrap())
    };
    patch(&in_changed.join("record"), at + pos_x, old + 30.0);
    let o = replay(&in_changed, "motion", &dir.join("r2"));
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let r = report(&dir.join("r2"));
    let d = &r["first_difference"];
    let t = d["tick_recorded"].as_u64().unwrap();
    assert!(
        t > mtick,
        "difference at tick {t}, the measurement was published at {mtick}: {r}"
    );
    assert!(
        t <= mtick + 2,
        "difference at tick {t}, long after {mtick}: {r}"
    );
    let identical = r["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["channel"] == d["channel"])
        .unwrap()["identical"]
        .as_u64()
        .unwrap();
    assert_eq!(identical, d["message"].as_u64().unwrap());
}

#[test]
fn a_record_cut_short_by_sigkill_replays_up_to_the_cut() {
    let _serial = serial();
    let dir = scratch("replay-killed");
    let rec = dir.join("rec");
    let mut child = pixelstage()
        .args(["run", "--quiet", "--duration", "20", "--record", "--out"])
        .arg(&rec)
        .spawn()
        .unwrap();
    // Wait until a few hundred kB are recorded, then kill the orchestrator outright.
    let bin = rec.join("record/messages.bin");
    assert!(
        wait_until(Duration::from_secs(30), || std::fs::metadata(&bin)
            .is_ok_and(|m| m.len() > 500_000)),
        "nothing recorded"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let o = replay(&rec, "motion,supervisor", &dir.join("r"));
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let r = report(&dir.join("r"));
    assert_eq!(r["bit_exact"], true, "{r}");
    let telemetry = r["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["channel"] == "motion/telemetry")
        .unwrap()["identical"]
        .as_u64()
        .unwrap();
    assert!(
        (500..20_000).contains(&telemetry),
        "{telemetry} ticks compared of a run killed early"
    );
}

#[test]
fn what_cannot_be_replayed_is_refused_by_name() {
    let _serial = serial();
    let dir = scratch("replay-refused");
    let no_frames = dir.join("no-frames");
    let o = run(&[
        "--duration",
        "0.5",
        "--record",
        "--out",
        no_frames.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let realtime = dir.join("realtime");
    let o = run(&[
        "--duration",
        "0.5",
        "--clock",
        "realtime",
        "--record",
        "--out",
        realtime.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let plain = dir.join("plain");
    assert!(
        run(&["--duration", "0.3", "--out", plain.to_str().unwrap()])
            .status
            .success()
    );
    // A record is input too: a launch in its meta.json beyond the bounds is refused
    // like a launch file would be.
    let hostile = dir.join("hostile");
    copy_run(&no_frames, &hostile);
    let mp = hostile.join("record/meta.json");
    let mut meta: serde_json::Value = serde_json::from_slice(&std::fs::read(&mp).unwrap()).unwrap();
    meta["launch"]["camera"]["width"] = serde_json::json!(1_000_000_000u64);
    std::fs::write(&mp, serde_json::to_string(&meta).unwrap()).unwrap();
    let cases: [(&PathBuf, &str, &str); 5] = [
        (&no_frames, "locator", "--record-frames"),
        (&no_frames, "camera", "--record-frames"),
        (&realtime, "motion", "realtime clock"),
        (&plain, "motion", "not a recorded run"),
        (&hostile, "motion", "meta.json (its launch):"),
    ];
    for (run_dir, role, want) in cases {
        let o = replay(run_dir, role, &dir.join(format!("r-{role}")));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{role}: {err}");
        assert!(err.contains(want), "{role}: {err}");
        assert!(err.contains(run_dir.to_str().unwrap()), "{err}");
    }
}
