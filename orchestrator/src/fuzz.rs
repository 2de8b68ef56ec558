//! `pixelstage fuzz`: a mutation fuzzer that runs on stable Rust. It starts from the
//! project's own inputs (launch files, G-code, CSV paths, recorded PNG frames),
//! mutates them, and feeds them to the parsers, the PNG decoder and the locators,
//! and the message checks. Each input is run under `catch_unwind`. A panic is a
//! crash and its input is saved. An input that takes over a second is a hang and is
//! saved too. Runs are reproducible from `--seed`.
//!
//! Targets: `launch`, `gcode`, `csv`, `png` (decode, then the paper's locator),
//! `locate` (the locators on mutated pixels and shapes), `messages` (the checks of
//! every received message and of frame headers, on random bit patterns).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pixelstage_interfaces::launch::Launch;
use pixelstage_interfaces::msg::check::Check;
use pixelstage_interfaces::msg::{
    Display, FrameHeader, Measurement, PlantModel, Setpoint, StageTruth,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// What a fuzz target exercises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// The launch-file parser and validation, then the path it describes.
    Launch,
    /// The G-code parser and its path.
    Gcode,
    /// The CSV path parser.
    Csv,
    /// PNG decoding of a recorded frame, then the paper's locator on it.
    Png,
    /// The locators (paper and generic fit) on mutated pixels and frame shapes.
    Locate,
    /// The checks of every received message and of frame headers.
    Messages,
    /// A run's record (`run --record`) as `replay` reads and compares it.
    Record,
}

impl Target {
    /// Every target.
    pub const ALL: [Target; 7] = [
        Target::Launch,
        Target::Gcode,
        Target::Csv,
        Target::Png,
        Target::Locate,
        Target::Messages,
        Target::Record,
    ];
}

/// What one fuzzing session of a target found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    /// The target.
    pub target: Target,
    /// Inputs run.
    pub execs: u64,
    /// Inputs that panicked: (saved input, panic message).
    pub crashes: Vec<(PathBuf, String)>,
    /// Inputs that took longer than [`HANG`]: (saved input, seconds).
    pub hangs: Vec<(PathBuf, f64)>,
    /// The slowest input, s.
    pub slowest_s: f64,
    /// Wall-clock time of the session, s.
    pub wall_s: f64,
}

/// An input slower than this is reported as a hang.
pub const HANG: Duration = Duration::from_secs(1);

/// The repository's root (seeds are read from it).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Files in `dir` whose names end in `ext`, sorted.
fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.to_string_lossy().ends_with(ext))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// The starting inputs of `target`.
fn seeds(target: Target) -> Result<Vec<Vec<u8>>> {
    let r = root();
    let read = |ps: Vec<PathBuf>| -> Result<Vec<Vec<u8>>> {
        ps.iter()
            .map(|p| std::fs::read(p).with_context(|| format!("seed {}", p.display())))
            .collect()
    };
    let mut out = match target {
        Target::Launch => read(files(&r.join("deploy"), ".toml"))?,
        Target::Gcode => read(files(&r.join("deploy/parts"), ".nc"))?,
        Target::Csv => read(files(&r.join("deploy/paths"), ".csv"))?,
        Target::Png | Target::Locate => read(
            files(&r.join("tests/data/frames-foreign"), ".png")
                .into_iter()
                .step_by(12)
                .collect(),
        )?,
        Target::Messages => vec![vec![0u8; 256]],
        Target::Record => vec![seed_record()?],
    };
    match target {
        Target::Gcode => {
            out.push(b"G21 G90\nG0 X1 Y1\nG1 X2 Y0 F600\nG2 X3 Y1 I1 J0\nG4 P0.5\nM2\n".to_vec())
        }
        Target::Csv => out.push(b"t_s,x_mm,y_mm\n0,0,0\n1,1,0\n2,1,1\n".to_vec()),
        _ => {}
    }
    Ok(out)
}

/// A small record of every kind of entry (its messages.bin), written by the real
/// writer.
fn seed_record() -> Result<Vec<u8>> {
    use pixelstage_interfaces::names::Channel;
    use pixelstage_interfaces::recording::{Kind, Meta, Writer};
    let dir = std::env::temp_dir().join(format!("pxs-fuzz-seed-{}", std::process::id()));
    let meta = Meta::new("seed", serde_json::Value::Null, 1_000_000, true);
    let mut w = Writer::create(&dir, &meta)?;
    let hdr = FrameHeader {
        width: 4,
        height: 2,
        stride: 4,
        ..FrameHeader::default()
    };
    for k in 0..3u64 {
        let stamp = pixelstage_interfaces::msg::Stamp {
            t_ns: k * 1_000_000,
            pub_ns: k * 1_000_000,
            seq: k,
            ..Default::default()
        };
        let sp = Setpoint {
            stamp,
            ..Default::default()
        };
        let m = Measurement {
            stamp,
            ..Default::default()
        };
        w.write(
            k,
            Kind::Message(Channel::Setpoint),
            &[bytemuck::bytes_of(&sp)],
        )?;
        w.write(
            k,
            Kind::Message(Channel::Measurement),
            &[bytemuck::bytes_of(&m)],
        )?;
        w.write(
            k,
            Kind::Message(Channel::Frames),
            &[bytemuck::bytes_of(&FrameHeader { stamp, ..hdr }), &[7u8; 8]],
        )?;
        w.write(k, Kind::Published, &[&Channel::Frames.bit().to_le_bytes()])?;
    }
    w.flush()?;
    drop(w);
    let b = std::fs::read(dir.join("messages.bin"))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(b)
}

/// Tokens that break parsers: extremes, non-numbers, separators.
const INTERESTING: [&str; 24] = [
    "1e300",
    "-1e300",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "0",
    "-0",
    "1e-320",
    "18446744073709551616",
    "99999999999999999999999",
    "-1",
    "4294967296",
    "\"\"",
    "[",
    "]",
    "=",
    ",",
    "\n",
    "#",
    "G2",
    "G3 R0",
    "X",
    "\u{0}",
];

/// One mutation of `input`.
fn mutate(rng: &mut Xoshiro256PlusPlus, input: &[u8], seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut v = input.to_vec();
    let rounds = 1 + rng.random_range(0..4);
    for _ in 0..rounds {
        let len = v.len();
        match rng.random_range(0..8) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                v[i] ^= 1 << rng.random_range(0..8);
            }
            1 => {
                let i = rng.random_range(0..=len);
                v.insert(i, rng.random());
            }
            2 if len > 1 => {
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(1..=len.min(64))).min(len);
                v.drain(a..b);
            }
            3 => {
                // A number replaced by an interesting token.
                let t = INTERESTING[rng.random_range(0..INTERESTING.len())].as_bytes();
                let starts: Vec<usize> = (0..len)
                    .filter(|&i| {
                        v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_alphanumeric())
                    })
                    .collect();
                if let Some(&s) = starts.get(rng.random_range(0..starts.len().max(1))) {
                    let mut e = s;
                    while e < len && (v[e].is_ascii_digit() || v[e] == b'.') {
                        e += 1;
                    }
                    v.splice(s..e, t.iter().copied());
                }
            }
            4 => {
                let t = INTERESTING[rng.random_range(0..INTERESTING.len())].as_bytes();
                let i = rng.random_range(0..=len);
                v.splice(i..i, t.iter().copied());
            }
            5 if len > 0 => {
                // A piece repeated.
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(1..=len.min(256))).min(len);
                let piece = v[a..b].to_vec();
                let times = rng.random_range(1..8);
                for _ in 0..times {
                    v.splice(b..b, piece.iter().copied());
                }
            }
            6 if !seeds.is_empty() => {
                // Spliced with another seed.
                let other = &seeds[rng.random_range(0..seeds.len())];
                let cut = rng.random_range(0..=len);
                let from = rng.random_range(0..=other.len());
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            _ if len > 0 => {
                v.truncate(rng.random_range(0..len));
            }
            _ => {}
        }
    }
    // Bounded: a mutated input never grows past 4 MB.
    v.truncate(4 << 20);
    v
}

/// Run one input through `target`. Errors are the expected answer to bad input;
/// only a panic (or a hang) is a finding.
fn exec(target: Target, input: &[u8], scratch: &Path, rng: &mut Xoshiro256PlusPlus) {
    let text = String::from_utf8_lossy(input);
    match target {
        Target::Launch => {
            if let Ok(l) = Launch::parse(&text, "fuzz.toml") {
                if let Ok(t) = pixelstage_supervisor::trajectory(&l) {
                    let _ = pixelstage_supervisor::check_travel(&l, &t);
                    let _ = t.sample(t.duration_s() * 0.5);
                }
            }
        }
        Target::Gcode => {
            let limits = pixelstage_supervisor::path::Limits::display([300.0, 225.0]);
            if let Ok(t) =
                pixelstage_supervisor::gcode::trajectory(&text, "fuzz.nc", &limits, 2e4, 0.0)
            {
                let _ = t.sample(t.duration_s());
                let _ = t.bounds();
            }
        }
        Target::Csv => {
            let limits = pixelstage_supervisor::path::Limits::display([300.0, 225.0]);
            let feed = pixelstage_supervisor::path::Feed {
                speed_um_s: 1000.0,
                accel_um_s2: 2e4,
                start_s: 0.0,
            };
            if let Ok(t) = pixelstage_supervisor::path::parse_csv(&text, "fuzz.csv", feed, &limits)
            {
                let _ = t.sample(t.duration_s() * 0.3);
                let _ = t.bounds();
            }
        }
        Target::Png => {
            let p = scratch.join("fuzz.png");
            if std::fs::write(&p, input).is_ok() {
                if let Ok(frame) = pixelstage_vision::png::read_frame(&p) {
                    locate_frame(&frame, crate::vision_cli::Method::Paper);
                }
            }
        }
        Target::Locate => {
            // The seed's pixels, values mutated, cut to a random shape.
            let Ok(frame) = decode_seed(input, scratch) else {
                return;
            };
            let (w, h) = (frame.width, frame.height);
            let cw = rng.random_range(1..=w.min(400));
            let ch = rng.random_range(1..=h.min(300));
            let (x0, y0) = (rng.random_range(0..=w - cw), rng.random_range(0..=h - ch));
            let mut px: Vec<u8> = (y0..y0 + ch)
                .flat_map(|y| (x0..x0 + cw).map(move |x| (x, y)))
                .map(|(x, y)| (frame.at(x, y) as u32 >> if frame.bits == 16 { 8 } else { 0 }) as u8)
                .collect();
            match rng.random_range(0..4) {
                0 => px.iter_mut().for_each(|v| *v = 255 - *v),
                1 => px
                    .iter_mut()
                    .for_each(|v| *v = if *v > 128 { 255 } else { 0 }),
                2 => {
                    let c: u8 = rng.random();
                    px.iter_mut().for_each(|v| *v = c);
                }
                _ => {
                    for _ in 0..rng.random_range(0..1000) {
                        let i = rng.random_range(0..px.len());
                        px[i] = rng.random();
                    }
                }
            }
            if let Some(f) = pixelstage_vision::locate::frame::Frame::from_u8(&px, cw, ch, cw) {
                let method = if rng.random_range(0..4) == 0 {
                    crate::vision_cli::Method::Generic
                } else {
                    crate::vision_cli::Method::Paper
                };
                locate_frame(&f, method);
            }
        }
        Target::Record => {
            use pixelstage_interfaces::recording::{Kind, Meta, Reader};
            let dir = scratch.join("record");
            let meta = Meta::new("fuzz", serde_json::Value::Null, 1_000_000, true);
            if std::fs::create_dir_all(&dir).is_err()
                || std::fs::write(dir.join("messages.bin"), input).is_err()
                || std::fs::write(
                    dir.join("meta.json"),
                    serde_json::to_string(&meta).unwrap_or_default(),
                )
                .is_err()
            {
                return;
            }
            if let Ok(mut r) = Reader::open(&dir) {
                while let Ok(Some(e)) = r.next_entry() {
                    let _ = e.stamp();
                    let _ = e.mask();
                    if let Kind::Message(pixelstage_interfaces::names::Channel::Measurement) =
                        e.kind
                    {
                        let m: Measurement = bytemuck::pod_read_unaligned(&e.bytes);
                        let _ = m.problem();
                    }
                }
            }
            let _ = crate::replay::compare(&dir, &dir, u64::MAX);
        }
        Target::Messages => {
            let mut words = [0u64; 32];
            for w in &mut words {
                // Random bits, or the bits of an extreme number.
                *w = match rng.random_range(0..4) {
                    0 => rng.next_u64(),
                    1 => f64::NAN.to_bits(),
                    2 => [0.0f64, -0.0, 1e300, f64::INFINITY, f64::MIN_POSITIVE]
                        [rng.random_range(0..5)]
                    .to_bits(),
                    _ => rng.random_range(0..16),
                };
            }
            let f = |i: usize| f64::from_bits(words[i]);
            let stamp = pixelstage_interfaces::msg::Stamp {
                t_ns: words[0],
                pub_ns: words[1],
                seq: words[2],
                generation: words[3] as u32,
                reserved: 0,
            };
            let _ = Setpoint {
                stamp,
                end_ns: words[4],
                x_um: f(5),
                y_um: f(6),
                vx_um_s: f(7),
                vy_um_s: f(8),
                end_x_um: f(9),
                end_y_um: f(10),
                end_vx_um_s: f(11),
                end_vy_um_s: f(12),
            }
            .problem();
            let _ = Measurement {
                stamp,
                frame_seq: words[4],
                release_ns: words[5],
                err_x_um: f(6),
                err_y_um: f(7),
                pos_x_um: f(8),
                pos_y_um: f(9),
                x_px: f(10),
                y_px: f(11),
                theta_rad: f(12),
                um_per_px: f(13),
                cov_um2: [f(14), f(15), f(16)],
                status: words[17] as u32,
                reserved: 0,
            }
            .problem();
            let _ = PlantModel {
                stamp,
                axis: words[4],
                b: [f(5), f(6), f(7)],
                a: [f(8), f(9), f(10)],
                kv_mm_s_per_v: f(11),
                tau_m_s: f(12),
            }
            .problem();
            let _ = StageTruth {
                stamp,
                x_um: f(4),
                y_um: f(5),
                theta_rad: f(6),
            }
            .problem();
            let _ = Display {
                stamp,
                target_x_um: f(4),
                target_y_um: f(5),
            }
            .problem();
            let hdr = FrameHeader {
                stamp,
                exposure_ns: words[4],
                width: words[5] as u32,
                height: words[6] as u32,
                stride: words[7] as u32,
                format: words[8] as u32,
                display_x_um: f(9),
                display_y_um: f(10),
                display_seq: words[11],
            };
            let _ = pixelstage_vision::locator::frame_problem(&hdr, words[12] as usize);
        }
    }
}

/// Decode a seed PNG (the `locate` target's inputs are the seeds themselves).
fn decode_seed(input: &[u8], scratch: &Path) -> Result<pixelstage_vision::locate::frame::Frame> {
    let p = scratch.join("seed.png");
    std::fs::write(&p, input)?;
    pixelstage_vision::png::read_frame(&p)
}

/// The default launch file's locator by `method` on `frame`.
fn locate_frame(
    frame: &pixelstage_vision::locate::frame::Frame,
    method: crate::vision_cli::Method,
) {
    thread_local! {
        static SETUP: (Launch, pixelstage_vision::display::Emission) = {
            let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").expect("the default launch");
            let scene = pixelstage_vision::scene::Scene::from_launch(&l);
            let (tx, ty) = crate::vision_cli::target_on_lcd(&l);
            let em = scene.emission(tx, ty);
            (l, em)
        };
    }
    SETUP.with(|(l, em)| {
        let mut model = pixelstage_vision::locate::fit::Model::default();
        let _ = crate::vision_cli::locate_one(l, em, method, frame, &mut model);
    });
}

/// Fuzz `target` for `iters` inputs from `seed`; findings are saved in `out`.
pub fn run(target: Target, iters: u64, seed: u64, out: &Path) -> Result<Report> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let scratch = out.join(format!("scratch-{target:?}").to_lowercase());
    std::fs::create_dir_all(&scratch)?;
    let corpus = seeds(target)?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut report = Report {
        target,
        execs: 0,
        crashes: Vec::new(),
        hangs: Vec::new(),
        slowest_s: 0.0,
        wall_s: 0.0,
    };
    // Findings are reported through the caught payload; the default hook would
    // print each panic.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let t0 = Instant::now();
    for k in 0..iters {
        let base = &corpus[(k as usize) % corpus.len()];
        // The seeds themselves first, then mutations (the `locate` target mutates
        // pixels, not the PNG file).
        let input = if k < corpus.len() as u64 || target == Target::Locate {
            base.clone()
        } else {
            mutate(&mut rng, base, &corpus)
        };
        let mut exec_rng = Xoshiro256PlusPlus::seed_from_u64(rng.next_u64());
        let t = Instant::now();
        let r = catch_unwind(AssertUnwindSafe(|| {
            exec(target, &input, &scratch, &mut exec_rng)
        }));
        let dt = t.elapsed();
        report.execs += 1;
        report.slowest_s = report.slowest_s.max(dt.as_secs_f64());
        let save = |kind: &str| {
            let p = out.join(format!("{kind}-{target:?}-{seed}-{k}.bin").to_lowercase());
            let _ = std::fs::write(&p, &input);
            p
        };
        if let Err(payload) = r {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "panic".to_string());
            report.crashes.push((save("crash"), msg));
        } else if dt > HANG {
            report.hangs.push((save("hang"), dt.as_secs_f64()));
        }
    }
    std::panic::set_hook(hook);
    report.wall_s = t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CI smoke run: every target, a few hundred inputs, no crash and no hang.
    #[test]
    fn a_short_fuzzing_run_of_every_target_finds_no_crash() {
        let out = std::env::temp_dir().join(format!("pxs-fuzz-{}", std::process::id()));
        for t in Target::ALL {
            let iters = match t {
                Target::Png | Target::Locate => 60,
                _ => 400,
            };
            let r = run(t, iters, 1, &out).expect("fuzz");
            assert_eq!(r.execs, iters);
            assert!(r.crashes.is_empty(), "{t:?}: {:?}", r.crashes);
            assert!(r.hangs.is_empty(), "{t:?}: {:?}", r.hangs);
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn mutations_are_reproducible_and_bounded() {
        let seeds = vec![b"x = 1.5\ny = 2\n".to_vec()];
        let run = |s| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(s);
            (0..200)
                .map(|_| mutate(&mut rng, &seeds[0], &seeds))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
        assert!(run(3).iter().all(|m| m.len() <= 4 << 20));
    }
}
