//! Scoring the generic locator on frames with known truth: the foreign frames (made
//! by another renderer, `tests/data/frames-foreign/`) and the independent renderer's
//! ([`pixelstage_vision::synth`]). Shared by the tests and `cargo bench -p pixelstage
//! --bench locate`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use pixelstage_interfaces::launch::PatternKind;
use pixelstage_vision::locate::accept;
use pixelstage_vision::locate::detect::detect;
use pixelstage_vision::locate::frame::Frame;
use pixelstage_vision::locate::generic::fit;
use pixelstage_vision::synth::{self, Noise, Synth};

/// The foreign frames shipped with the project.
pub fn foreign_dir() -> PathBuf {
    match std::env::var_os("PIXELSTAGE_FOREIGN_FRAMES") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/frames-foreign"),
    }
}

/// One frame with its truth.
#[derive(Debug, Clone)]
pub struct Truth {
    /// File name.
    pub file: String,
    /// Pattern.
    pub pattern: PatternKind,
    /// True centre, px.
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// True rotation, deg.
    pub theta_deg: f64,
    /// Cramer-Rao bound of x and y, px.
    pub crlb: [f64; 2],
}

/// Read `truth.json` of a folder of frames.
pub fn load_truth(dir: &Path) -> Result<Vec<Truth>> {
    let p = dir.join("truth.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("{}", p.display()))?;
    let j: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}", p.display()))?;
    let Some(frames) = j["frames"].as_object() else {
        bail!("{}: no `frames` object", p.display());
    };
    let mut out = Vec::new();
    for (name, f) in frames {
        let num = |v: &serde_json::Value, what: &str| {
            v.as_f64()
                .with_context(|| format!("{}: frames.{name}.{what} is not a number", p.display()))
        };
        let pattern = match f["pattern"].as_str() {
            Some("crosshair") => PatternKind::Crosshair,
            Some("checker") => PatternKind::Checker,
            other => bail!("{}: frames.{name}.pattern = {other:?}", p.display()),
        };
        out.push(Truth {
            file: name.clone(),
            pattern,
            x: num(&f["x_px"], "x_px")?,
            y: num(&f["y_px"], "y_px")?,
            theta_deg: num(&f["theta_deg"], "theta_deg")?,
            crlb: [
                num(&f["crlb_px"]["x"], "crlb_px.x")?,
                num(&f["crlb_px"]["y"], "crlb_px.y")?,
            ],
        });
    }
    out.sort_by(|a, b| a.file.cmp(&b.file));
    Ok(out)
}

/// What the locator made of one frame.
#[derive(Debug, Clone)]
pub struct Scored {
    /// Frame name.
    pub name: String,
    /// Pattern.
    pub pattern: PatternKind,
    /// Error (x, y), px; None if not located.
    pub err: Option<[f64; 2]>,
    /// Status or failure reason.
    pub status: String,
    /// The true bound, px.
    pub crlb: [f64; 2],
    /// The fit's own bound for the frame, px.
    pub fit_crlb: [f64; 2],
    /// Rotation error, deg.
    pub theta_err_deg: f64,
    /// Detection and fit times, us.
    pub detect_us: f64,
    /// See `detect_us`.
    pub fit_us: f64,
    /// Weighted residual per pixel.
    pub chi2: f64,
}

/// Locate one frame and score it against its truth.
pub fn score(
    name: &str,
    frame: &Frame,
    pattern: PatternKind,
    truth: (f64, f64, f64),
    crlb: [f64; 2],
) -> Scored {
    let t0 = Instant::now();
    let det = detect(frame, pattern);
    let detect_us = t0.elapsed().as_secs_f64() * 1e6;
    let mut fit_us = f64::NAN;
    let r = match det {
        Ok(d) => {
            let t1 = Instant::now();
            let g = fit(frame, &d);
            fit_us = t1.elapsed().as_secs_f64() * 1e6;
            accept(&d, g)
        }
        Err(m) => Err((
            pixelstage_interfaces::msg::Status::NotFound,
            m.reason().to_string(),
        )),
    };
    let wrap = |d: f64| (d + 45.0).rem_euclid(90.0) - 45.0;
    match r {
        Ok(g) => Scored {
            name: name.to_string(),
            pattern,
            err: Some([g.x - truth.0, g.y - truth.1]),
            status: "ok".into(),
            crlb,
            fit_crlb: g.crlb_px,
            theta_err_deg: wrap(g.theta.to_degrees() - truth.2),
            detect_us,
            fit_us,
            chi2: g.chi2_per_px,
        },
        Err((_, why)) => Scored {
            name: name.to_string(),
            pattern,
            err: None,
            status: why,
            crlb,
            fit_crlb: [f64::NAN; 2],
            theta_err_deg: f64::NAN,
            detect_us,
            fit_us,
            chi2: f64::NAN,
        },
    }
}

/// Score every frame of a folder with `truth.json`.
pub fn score_folder(dir: &Path) -> Result<Vec<Scored>> {
    let truth = load_truth(dir)?;
    let mut out = Vec::new();
    for t in &truth {
        let path = dir.join(&t.file);
        let frame = pixelstage_vision::png::read_frame(&path)
            .with_context(|| format!("{}", path.display()))?;
        out.push(score(
            &t.file,
            &frame,
            t.pattern,
            (t.x, t.y, t.theta_deg),
            t.crlb,
        ));
    }
    Ok(out)
}

/// A frame of the independent renderer, its truth and its bound.
pub struct SynthFrame {
    /// The scene.
    pub scene: Synth,
    /// Its noise.
    pub noise: Noise,
    /// The exposure.
    pub frame: Frame,
    /// The renderer's own full-parameter bound, px.
    pub crlb: [f64; 2],
}

/// `n` random frames of `pattern` from the independent renderer, seeds `seed0..`.
pub fn synth_frames(
    pattern: PatternKind,
    n: usize,
    seed0: u64,
    width: usize,
    height: usize,
) -> Vec<SynthFrame> {
    (0..n as u64)
        .map(|i| {
            let (scene, noise) = synth::random_scene(pattern, width, height, seed0 + i);
            let mu = scene.ideal();
            let frame = scene.expose(&mu, noise, 7919 * (seed0 + i) + 1);
            let crlb = synth::crlb(&scene, noise);
            SynthFrame {
                scene,
                noise,
                frame,
                crlb,
            }
        })
        .collect()
}

/// Score frames of the independent renderer.
pub fn score_synth(frames: &[SynthFrame]) -> Vec<Scored> {
    frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            score(
                &format!("synth_{i:02}"),
                &f.frame,
                f.scene.pattern,
                (f.scene.cx, f.scene.cy, f.scene.theta.to_degrees()),
                f.crlb,
            )
        })
        .collect()
}

/// Summary of a set: (located, total, radial RMS error, RMS radial bound, ratio,
/// mean error x, mean error y).
#[derive(Debug, Clone, Copy)]
pub struct Summary {
    /// Frames located.
    pub located: usize,
    /// Frames in the set.
    pub total: usize,
    /// Radial RMS error, px.
    pub rms: f64,
    /// RMS of the radial bound, px.
    pub crlb: f64,
    /// rms / crlb.
    pub ratio: f64,
    /// Mean error (x, y), px.
    pub bias: [f64; 2],
    /// Mean of the fit's own radial bound over the true one.
    pub own_bound_ratio: f64,
}

/// Summarise the frames of `pattern` in `rows`.
pub fn summarise(rows: &[Scored], pattern: PatternKind) -> Summary {
    let sel: Vec<&Scored> = rows.iter().filter(|r| r.pattern == pattern).collect();
    let ok: Vec<&&Scored> = sel.iter().filter(|r| r.err.is_some()).collect();
    let n = ok.len().max(1) as f64;
    let e2: f64 = ok
        .iter()
        .map(|r| {
            let e = r.err.unwrap_or([0.0; 2]);
            e[0] * e[0] + e[1] * e[1]
        })
        .sum();
    let c2: f64 = sel
        .iter()
        .map(|r| r.crlb[0].powi(2) + r.crlb[1].powi(2))
        .sum::<f64>()
        / sel.len().max(1) as f64;
    let rms = (e2 / n).sqrt();
    let crlb = c2.sqrt();
    let bias = [
        ok.iter().map(|r| r.err.unwrap_or([0.0; 2])[0]).sum::<f64>() / n,
        ok.iter().map(|r| r.err.unwrap_or([0.0; 2])[1]).sum::<f64>() / n,
    ];
    let own = ok
        .iter()
        .map(|r| r.fit_crlb[0].hypot(r.fit_crlb[1]) / r.crlb[0].hypot(r.crlb[1]))
        .sum::<f64>()
        / n;
    Summary {
        located: ok.len(),
        total: sel.len(),
        rms,
        crlb,
        ratio: rms / crlb,
        bias,
        own_bound_ratio: own,
    }
}
