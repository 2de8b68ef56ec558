//! `pixelstage plan FILE`: the path a toolpath (G-code or CSV) would command,
//! planned as `run --toolpath FILE` would plan it, without running anything: the
//! path and its feed profile as a plot (plan.png), the samples (plan.csv), and a
//! line of figures.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context as _, Result};
use plotters::prelude::*;

use crate::report::{self, PALETTE};
use crate::run::RunArgs;

/// Most samples of a plan (evenly spaced in time).
pub const MAX_SAMPLES: usize = 200_000;

/// What [`plan`] found.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Duration of the path, s.
    pub duration_s: f64,
    /// Its length, mm.
    pub length_mm: f64,
    /// Its top speed, mm/s.
    pub top_speed_mm_s: f64,
    /// Time it stands still (dwells, and the stops between moves), s.
    pub still_s: f64,
    /// Where plan.png and plan.csv went.
    pub out: PathBuf,
}

/// Plan `file` with `launch` (or the built-in default) and the `--set` overrides.
pub fn plan(
    file: &Path,
    launch: Option<PathBuf>,
    set: Vec<String>,
    out: Option<PathBuf>,
) -> Result<Plan> {
    let args = RunArgs {
        launch,
        toolpath: Some(file.to_path_buf()),
        set,
        ..RunArgs::default()
    };
    let (launch, _, name) = crate::run::load_launch(&args)?;
    let path = pixelstage_supervisor::trajectory(&launch)?;
    pixelstage_supervisor::check_travel(&launch, &path)
        .with_context(|| format!("{name}: [path]"))?;
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "toolpath".into());
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("plan-{stem}")));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let t_end = path.duration_s();
    let n = ((t_end / 1e-3).ceil() as usize).clamp(2, MAX_SAMPLES);
    let dt = t_end / (n - 1) as f64;
    let mut csv = String::from("t_s,x_mm,y_mm,vx_mm_s,vy_mm_s,speed_mm_s\n");
    let mut pts = Vec::with_capacity(n);
    let (mut length, mut top, mut still) = (0.0, 0.0f64, 0.0);
    let mut last: Option<[f64; 2]> = None;
    for k in 0..n {
        let t = k as f64 * dt;
        let s = path.sample(t);
        let speed = s.vel[0].hypot(s.vel[1]) / 1000.0;
        if let Some(p) = last {
            length += (s.pos[0] - p[0]).hypot(s.pos[1] - p[1]) / 1000.0;
        }
        if speed < 1e-9 && k > 0 {
            still += dt;
        }
        last = Some(s.pos);
        top = top.max(speed);
        let _ = writeln!(
            csv,
            "{t:.6},{:.6},{:.6},{:.6},{:.6},{speed:.6}",
            s.pos[0] / 1000.0,
            s.pos[1] / 1000.0,
            s.vel[0] / 1000.0,
            s.vel[1] / 1000.0
        );
        pts.push((t, s.pos[0] / 1000.0, s.pos[1] / 1000.0, speed));
    }
    crate::record::write_atomic(&out.join("plan.csv"), &csv)?;
    draw(
        &out.join("plan.png"),
        &format!("{} ({name})", file.display()),
        &pts,
    )?;
    Ok(Plan {
        duration_s: t_end,
        length_mm: length,
        top_speed_mm_s: top,
        still_s: still,
        out,
    })
}

fn e<T>(r: Result<T, impl std::fmt::Display>) -> Result<T> {
    r.map_err(|e| anyhow!("{e}"))
}

/// The path in the XY plane (left) and its speed against time (right).
fn draw(file: &Path, name: &str, pts: &[(f64, f64, f64, f64)]) -> Result<()> {
    report::register_font();
    report::save_png(file, (1500, 650), |root| {
        e(root.fill(&WHITE))?;
        let title = format!(
            "Planned toolpath: {}",
            pixelstage_supervisor::path::clip(name)
        );
        let root = e(root.titled(&title, ("sans-serif", 24)))?;
        let (left, right) = root.split_horizontally(650);
        let lim = |f: fn(&(f64, f64, f64, f64)) -> f64| {
            let (lo, hi) = pts
                .iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |a, v| {
                    (a.0.min(v), a.1.max(v))
                });
            (lo, hi)
        };
        let (x0, x1) = lim(|p| p.1);
        let (y0, y1) = lim(|p| p.2);
        let span = ((x1 - x0).max(y1 - y0) * 1.1).max(1e-3);
        let (xc, yc) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut xy = e(ChartBuilder::on(&left)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .caption("path (mm)", ("sans-serif", 18))
            .build_cartesian_2d(
                xc - span / 2.0..xc + span / 2.0,
                yc - span / 2.0..yc + span / 2.0,
            ))?;
        e(xy.configure_mesh()
            .x_desc("x (mm)")
            .y_desc("y (mm)")
            .label_style(("sans-serif", 14))
            .draw())?;
        e(xy.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.1, p.2)),
            PALETTE[0].stroke_width(2),
        )))?;
        if let (Some(a), Some(b)) = (pts.first(), pts.last()) {
            e(xy.draw_series([
                Circle::new((a.1, a.2), 6, PALETTE[2].filled()),
                Circle::new((b.1, b.2), 6, PALETTE[1].filled()),
            ]))?;
        }
        let t1 = pts.last().map_or(1.0, |p| p.0).max(1e-6);
        let vmax = pts.iter().map(|p| p.3).fold(0.0, f64::max).max(1e-6) * 1.1;
        let mut sp = e(ChartBuilder::on(&right)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .caption("feed profile (green: start, red: end)", ("sans-serif", 18))
            .build_cartesian_2d(0.0..t1, 0.0..vmax))?;
        e(sp.configure_mesh()
            .x_desc("t (s)")
            .y_desc("speed along the path (mm/s)")
            .label_style(("sans-serif", 14))
            .draw())?;
        e(sp.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.3)),
            PALETTE[1].stroke_width(2),
        )))?;
        Ok(())
    })
}
