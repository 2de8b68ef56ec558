//! Figs. 25-26: 2 um displacement commands issued by intensity (section 4.1.5),
//! the stage still, the display moving the target; 11 horizontal steps (12
//! positions) and 6 vertical ones (7 positions), each read from one camera frame
//! (and from the mean of ten) by the paper's centroid method, which does not know
//! the command; a straight line fitted to the readings, its slope and R^2.
//!
//! The paper's setting: Table 1's one-stripe line (`line_stripes = 1`) with the
//! paper's bases ({0, 127, 255} on the stripes, {0, 80, 130, 180, 255} on the
//! rows); beside it this project's default line (three stripes, whole pixels) and
//! the full basis (every code).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, Result};
use pixelstage_interfaces::launch::{BasisKind, Launch};
use pixelstage_vision::locate::{ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;

use super::{Experiment, Section, Verdict};
use crate::report::{plot_series, Series, PALETTE};

/// The paper's figures: (slope um/command, R^2), horizontal then vertical.
const PAPER: [(f64, f64); 2] = [(1.8243, 0.9931), (2.0304, 0.9962)];
/// The command step, um.
const STEP_UM: f64 = 2.0;
/// Positions read: 11 horizontal steps, 6 vertical.
const H_POSITIONS: usize = 12;
const V_POSITIONS: usize = 7;
/// Frames per command for the averaged reading.
const FRAMES: u64 = 10;

/// A straight line `y = a x + b` fitted to `(command, reading)` by least squares:
/// (a, b, R^2).
pub fn linear_fit(p: &[(f64, f64)]) -> (f64, f64, f64) {
    let n = p.len() as f64;
    let mx = p.iter().map(|q| q.0).sum::<f64>() / n;
    let my = p.iter().map(|q| q.1).sum::<f64>() / n;
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    let a = sxy / sxx;
    let b = my - a * mx;
    let res: f64 = p.iter().map(|q| (q.1 - (a * q.0 + b)).powi(2)).sum();
    let tot: f64 = p.iter().map(|q| (q.1 - my).powi(2)).sum();
    (a, b, 1.0 - res / tot)
}

/// Slope and R^2 of [`linear_fit`].
fn slope_r2(p: &[(f64, f64)]) -> (f64, f64) {
    let (a, _, r2) = linear_fit(p);
    (a, r2)
}

/// Readings (command index, um) from single frames and from means of ten.
type Series2 = (Vec<(f64, f64)>, Vec<(f64, f64)>);

/// One setting's readings.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Readings {
    pub setting: String,
    pub line_stripes: u32,
    pub basis: String,
    /// Single frames: (slope, R^2) horizontal, vertical.
    pub single: [(f64, f64); 2],
    /// Mean of ten frames per command.
    pub mean_of_10: [(f64, f64); 2],
    /// Single-frame readings, um (horizontal, vertical), from the first command's.
    pub horizontal_um: Vec<f64>,
    pub vertical_um: Vec<f64>,
}

/// Read the target shown at (`dx`, `dy`) um on the LCD, stage still, from frame
/// `seed` by the paper's method: its world position, um.
fn read(
    scene: &Scene,
    r: &mut Renderer,
    cam: &Camera,
    dx: f64,
    dy: f64,
    seed: u64,
) -> Result<(f64, f64)> {
    let em = scene.emission(dx, dy);
    let img = r.render_vec(&em, &[Pose::default()], seed);
    let view =
        ImageView::new(&img, cam.width, cam.height, cam.width).context("a frame of no pixels")?;
    let f = TargetLocator::new(pixelstage_interfaces::launch::PatternKind::Crosshair).locate(&view);
    anyhow::ensure!(
        f.ok(),
        "the crosshair shown at ({dx}, {dy}) um was not found"
    );
    Ok(cam.unproject(f.x_px, f.y_px))
}

/// Issue the commands on the display of `l` and read them.
pub fn readings(setting: &str, l: &Launch) -> Result<Readings> {
    let cam = Camera::from_launch(l);
    let mut r = Renderer::new(cam);
    let scene = Scene::from_launch(l);
    let mut measure = |axis: usize, n: usize, seed0: u64| -> Result<Series2> {
        let (mut one, mut avg) = (Vec::new(), Vec::new());
        for k in 0..n {
            let s = STEP_UM * k as f64;
            let (dx, dy) = if axis == 0 { (s, 0.0) } else { (0.0, s) };
            let mut sum = 0.0;
            for f in 0..FRAMES {
                let w = read(&scene, &mut r, &cam, dx, dy, (seed0 + k as u64) * 100 + f)?;
                let v = if axis == 0 { w.0 } else { w.1 };
                if f == 0 {
                    one.push((k as f64, v));
                }
                sum += v;
            }
            avg.push((k as f64, sum / FRAMES as f64));
        }
        Ok((one, avg))
    };
    let (h1, h10) = measure(0, H_POSITIONS, 90)?;
    let (v1, v10) = measure(1, V_POSITIONS, 190)?;
    let from0 = |p: &[(f64, f64)]| p.iter().map(|q| q.1 - p[0].1).collect::<Vec<_>>();
    Ok(Readings {
        setting: setting.into(),
        line_stripes: l.display.line_stripes,
        basis: format!("{:?}", l.display.basis).to_lowercase(),
        single: [slope_r2(&h1), slope_r2(&v1)],
        mean_of_10: [slope_r2(&h10), slope_r2(&v10)],
        horizontal_um: from0(&h1),
        vertical_um: from0(&v1),
    })
}

/// Measure them; plots and results in `root`.
pub fn run(root: &Path) -> Result<Section> {
    std::fs::create_dir_all(root)?;
    let base = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").context("the default launch")?;
    let settings = [
        (
            "Table 1's one-stripe line, the paper's bases (the paper's setting)",
            1,
            BasisKind::Paper,
        ),
        ("Table 1's one-stripe line, every code", 1, BasisKind::Full),
        (
            "this project's line (3 stripes), the paper's bases",
            0,
            BasisKind::Paper,
        ),
        (
            "this project's line (3 stripes), every code",
            0,
            BasisKind::Full,
        ),
    ];
    let mut all = Vec::new();
    for (name, stripes, basis) in settings {
        eprintln!("paper: Figs. 25-26: {name}");
        let mut l = base.clone();
        l.display.line_stripes = stripes;
        l.display.basis = basis;
        all.push(readings(name, &l)?);
    }
    let mut md = String::from(
        "# Figs. 25-26: 2 um commands by intensity\n\n\
         Stage still, the display moves the target by 2 um steps (11 horizontal, 6 vertical), \
         read by the paper's centroid method (it does not know the command); slope of the fitted line (um per command) and R^2.\n\n\
         | setting | horizontal, one frame | vertical, one frame | horizontal, mean of 10 | vertical, mean of 10 |\n|---|---|---|---|---|\n",
    );
    let c = |v: (f64, f64)| format!("{:.4}, R^2 {:.5}", v.0, v.1);
    for r in &all {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            r.setting,
            c(r.single[0]),
            c(r.single[1]),
            c(r.mean_of_10[0]),
            c(r.mean_of_10[1])
        );
    }
    let _ = writeln!(
        md,
        "| the paper (its hardware) | {} | {} | | |",
        c(PAPER[0]),
        c(PAPER[1])
    );

    let plot = root.join("commands-2um.png");
    {
        let mut series = Vec::new();
        let labels: Vec<String> = all
            .iter()
            .take(2)
            .flat_map(|r| {
                [
                    format!("horizontal, {}", short(&r.basis)),
                    format!("vertical, {}", short(&r.basis)),
                ]
            })
            .collect();
        for (i, r) in all.iter().take(2).enumerate() {
            for (j, v) in [&r.horizontal_um, &r.vertical_um].into_iter().enumerate() {
                series.push(Series {
                    label: &labels[2 * i + j],
                    points: v.iter().enumerate().map(|(k, y)| (k as f64, *y)).collect(),
                    color: PALETTE[2 * i + j],
                    markers: true,
                });
            }
        }
        let ideal: Vec<(f64, f64)> = (0..H_POSITIONS)
            .map(|k| (k as f64, STEP_UM * k as f64))
            .collect();
        series.push(Series {
            label: "2 um per command",
            points: ideal,
            color: PALETTE[7],
            markers: false,
        });
        plot_series(
            &plot,
            "Figs. 25-26: 2 um commands on Table 1's one-stripe line, one frame each",
            "command",
            "measured displacement (um)",
            &series,
        )?;
    }

    let paper_setting = &all[0];
    let full = &all[1];
    let diff = |ours: f64, paper: f64| (ours - paper) / paper * 100.0;
    let experiments = vec![Experiment {
        name: "Figs. 25-26 (2 um commands)".into(),
        paper: format!(
            "horizontal {:.4} um/command, R^2 {}; vertical {:.4}, R^2 {}",
            PAPER[0].0, PAPER[0].1, PAPER[1].0, PAPER[1].1
        ),
        ours: format!(
            "on Table 1's one-stripe line with the paper's bases: horizontal {:.4}, R^2 {:.4}; vertical {:.4}, R^2 {:.4}; every code: R^2 {:.5} / {:.5} (one frame), {:.5} / {:.5} (mean of 10)",
            paper_setting.single[0].0,
            paper_setting.single[0].1,
            paper_setting.single[1].0,
            paper_setting.single[1].1,
            full.single[0].1,
            full.single[1].1,
            full.mean_of_10[0].1,
            full.mean_of_10[1].1,
        ),
        difference: format!(
            "slopes {:+.1} / {:+.1} %, R^2 {:+.4} / {:+.4} (paper's bases)",
            diff(paper_setting.single[0].0, PAPER[0].0),
            diff(paper_setting.single[1].0, PAPER[1].0),
            paper_setting.single[0].1 - PAPER[0].1,
            paper_setting.single[1].1 - PAPER[1].1,
        ),
        verdict: if (0..2).all(|a| (diff(paper_setting.single[a].0, PAPER[a].0)).abs() <= 10.0)
        {
            Verdict::Reproduced
        } else {
            Verdict::InKind
        },
        reason: format!(
            "the paper's bases as printed have states 32.6 um (stripes, Table 1) and 69 um (rows) apart; mixed evenly over the arms' pixels they make steps of about 4 um, a staircase, so their R^2 falls short of the paper's (its hardware's states are not published; its vertical basis is a measured property of its display); every code reads {:.3} / {:.3} um per command, R^2 {:.5} / {:.5} from single frames{}",
            full.single[0].0,
            full.single[1].0,
            full.single[0].1,
            full.single[1].1,
            if full.single[1].1 < 0.9999 {
                ", the vertical one short of 0.9999 by the centroid's noise"
            } else {
                ""
            }
        ),
        plot: Some(plot),
        described: "Figs. 25-26: the measured displacement of 11 horizontal and 6 vertical 2 um commands with the fitted line (slopes 1.8243 and 2.0304 um/command, R^2 0.9931 and 0.9962)".into(),
        command: "pixelstage paper --only \"Figs. 25-26\"".into(),
    }];
    Ok(Section {
        markdown: md,
        json: serde_json::to_value(&all)?,
        experiments,
    })
}

fn short(basis: &str) -> &'static str {
    if basis == "paper" {
        "the paper's bases"
    } else {
        "every code"
    }
}
