//! What a run leaves for a person: PNG plots and a readable summary.

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use crate::record::Row;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The colours of the plots' series, in order (matplotlib's "tab10").
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
];

/// Make the embedded font available to the plots (once).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Draw a `size` (width, height) RGB picture with `draw` and write it to `file` as
/// a PNG (plotters draws into memory; the PNG is encoded by the `image` crate, the
/// one image stack of the workspace).
pub fn save_png(
    file: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    image::RgbImage::from_raw(size.0, size.1, rgb)
        .ok_or_else(|| anyhow!("a {} x {} picture of the wrong size", size.0, size.1))?
        .save(file)
        .map_err(|e| anyhow!("cannot write {}: {e}", file.display()))
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

/// The magnification that shows errors of up to `emax_um` as 4 % of a path
/// `span_um` across: a 1-2-5 step, at least 1.
pub fn error_magnification(emax_um: f64, span_um: f64) -> f64 {
    if !(emax_um > 0.0 && span_um > 0.0) {
        return 1.0;
    }
    let want = 0.04 * span_um / emax_um;
    if want <= 1.0 {
        return 1.0;
    }
    let decade = 10f64.powf(want.log10().floor());
    let step = [5.0, 2.0, 1.0]
        .into_iter()
        .find(|m| m * decade <= want)
        .unwrap_or(1.0);
    step * decade
}

/// Commanded path and the true one with its error magnified (ballbar style: the
/// true point drawn at commanded + k (true - commanded)) in the XY plane, mm.
pub fn plot_path(rows: &[Row], file: &Path) -> Result<()> {
    register_font();
    save_png(file, (900, 800), |root| {
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let (x0, x1) = range(rows.iter().map(|r| r.cmd[0] / 1000.0));
        let (y0, y1) = range(rows.iter().map(|r| r.cmd[1] / 1000.0));
        let emax = rows
            .iter()
            .map(|r| (r.truth[0] - r.cmd[0]).hypot(r.truth[1] - r.cmd[1]))
            .filter(|e| e.is_finite())
            .fold(0.0, f64::max);
        let k = error_magnification(emax, 1000.0 * (x1 - x0).max(y1 - y0));
        let shown = |r: &Row, i: usize| (r.cmd[i] + k * (r.truth[i] - r.cmd[i])) / 1000.0;
        let (x0, x1) = range(rows.iter().flat_map(|r| [r.cmd[0] / 1000.0, shown(r, 0)]));
        let (y0, y1) = range(rows.iter().flat_map(|r| [r.cmd[1] / 1000.0, shown(r, 1)]));
        // Equal scales on both axes, and room in the corners for the legend.
        let span = 1.3 * (x1 - x0).max(y1 - y0);
        let (xc, yc) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let caption = if k > 1.0 {
            format!("Stage path: commanded and true, error x{k}")
        } else {
            "Stage path: commanded and true".to_string()
        };
        let mut chart = ChartBuilder::on(root)
            .caption(caption, ("sans-serif", 26))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(
                xc - span / 2.0..xc + span / 2.0,
                yc - span / 2.0..yc + span / 2.0,
            )
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("x (mm)")
            .y_desc("y (mm)")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.cmd[0] / 1000.0, r.cmd[1] / 1000.0)),
                BLUE.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label("commanded")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (shown(r, 0), shown(r, 1))),
                RED.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label(if k > 1.0 {
                format!("true, error x{k} (largest {emax:.2} um)")
            } else {
                format!("true (largest error {emax:.2} um)")
            })
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

/// Tracking error (commanded - true) of each axis against time, um.
pub fn plot_error(rows: &[Row], file: &Path) -> Result<()> {
    register_font();
    save_png(file, (1100, 600), |root| {
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let err = |r: &Row, i: usize| r.cmd[i] - r.truth[i];
        let (t0, t1) = range(rows.iter().map(|r| r.t_s));
        let (e0, e1) = range(rows.iter().flat_map(|r| [err(r, 0), err(r, 1)]));
        let mut chart = ChartBuilder::on(root)
            .caption("Tracking error (commanded - true)", ("sans-serif", 26))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, e0..e1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc("error (um)")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (i, (name, color)) in [("x", BLUE), ("y", RED)].into_iter().enumerate() {
            chart
                .draw_series(LineSeries::new(
                    rows.iter().map(|r| (r.t_s, err(r, i))),
                    color,
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

/// One series of a line or scatter plot.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
    /// Draw markers instead of a line.
    pub markers: bool,
}

/// A signal sampled every `tick_s` as plot points: every `every`-th sample from
/// index `from` on, against its time.
pub fn timed(y: &[f64], tick_s: f64, from: usize, every: usize) -> Vec<(f64, f64)> {
    y.iter()
        .enumerate()
        .skip(from)
        .step_by(every.max(1))
        .map(|(i, v)| (i as f64 * tick_s, *v))
        .collect()
}

/// A simple x-y plot of several series into a PNG.
pub fn plot_series(
    file: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
) -> Result<()> {
    register_font();
    save_png(file, (1000, 620), |root| {
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let (x0, x1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
        let (y0, y1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for s in series {
            let color = s.color;
            let legend = move |(x, y): (i32, i32)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            };
            if s.markers {
                chart
                    .draw_series(s.points.iter().map(|&p| Circle::new(p, 4, color.filled())))
                    .map_err(|e| anyhow!("{e}"))?
                    .label(s.label)
                    .legend(legend);
            } else {
                chart
                    .draw_series(LineSeries::new(
                        s.points.iter().copied(),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| anyhow!("{e}"))?
                    .label(s.label)
                    .legend(legend);
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

/// Run `exe run --quiet --launch LAUNCH --out OUT` (a benchmark's run of the whole
/// system) and fail with its stderr, named by `tag`, if it does not succeed.
pub fn run_launch_or_fail(exe: &str, launch: &Path, out: &Path, tag: &str) {
    let o = std::process::Command::new(exe)
        .args(["run", "--quiet", "--launch"])
        .arg(launch)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap_or_else(|e| panic!("{tag}: cannot start {exe}: {e}"));
    assert!(
        o.status.success(),
        "{tag}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `text` (a launch file) with `key = value` on the first line that starts with
/// `key =` (its comment dropped); panics if the key is not there (a benchmark's
/// edit of its launch file).
pub fn set_launch_key(text: &str, key: &str, value: &str) -> String {
    let prefix = format!("{key} =");
    let mut done = false;
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if !done && l.starts_with(&prefix) {
                done = true;
                format!("{key} = {value}")
            } else {
                l.to_string()
            }
        })
        .collect();
    assert!(done, "launch key {key} not found");
    out.join("\n") + "\n"
}

/// What a benchmark reads from a run's trace.csv: the radial error |cmd - true|
/// over the run and from `settle_s` on, the drive's saturation and its noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceFigures {
    /// RMS over the run, um.
    pub rms_um: f64,
    /// Max over the run, um.
    pub max_um: f64,
    /// RMS from `settle_s` on, um.
    pub settled_rms_um: f64,
    /// Max from `settle_s` on, um.
    pub settled_max_um: f64,
    /// Share of ticks with a drive command at its limit.
    pub saturated: f64,
    /// RMS of the drive's change from one tick to the next, V (both axes).
    pub drive_step_rms_v: f64,
}

/// One tick of a run's trace.csv as a benchmark reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceTick {
    /// Time, s.
    pub t_s: f64,
    /// Radial error |cmd - true|, um.
    pub err_um: f64,
    /// Drive commands (x, y), V.
    pub u_v: [f64; 2],
}

/// The ticks of `trace` with a finite error.
pub fn trace_ticks(trace: &Path) -> Vec<TraceTick> {
    let text = std::fs::read_to_string(trace).expect("trace.csv");
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<f64> = line
                .split(',')
                .take(11)
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect();
            if f.len() < 11 {
                return None;
            }
            let e = (f[1] - f[3]).hypot(f[2] - f[4]);
            e.is_finite().then_some(TraceTick {
                t_s: f[0],
                err_um: e,
                u_v: [f[9], f[10]],
            })
        })
        .collect()
}

/// The [`TraceFigures`] of `trace` (a drive at `limit_v` or beyond counts as
/// saturated).
pub fn trace_figures(trace: &Path, settle_s: f64, limit_v: f64) -> TraceFigures {
    let ticks = trace_ticks(trace);
    let (mut all, mut late) = ((0.0, 0.0f64, 0usize), (0.0, 0.0f64, 0usize));
    let (mut saturated, mut steps, mut nsteps) = (0usize, 0.0, 0usize);
    for (k, tk) in ticks.iter().enumerate() {
        let (e, u) = (tk.err_um, tk.u_v);
        if u[0].abs().max(u[1].abs()) >= limit_v - 1e-6 {
            saturated += 1;
        }
        if let Some(p) = k.checked_sub(1).map(|j| ticks[j].u_v) {
            steps += (u[0] - p[0]).powi(2) + (u[1] - p[1]).powi(2);
            nsteps += 2;
        }
        for (acc, take) in [(&mut all, true), (&mut late, tk.t_s >= settle_s)] {
            if take {
                acc.0 += e * e;
                acc.1 = acc.1.max(e);
                acc.2 += 1;
            }
        }
    }
    let rms = |a: (f64, f64, usize)| (a.0 / a.2.max(1) as f64).sqrt();
    TraceFigures {
        rms_um: rms(all),
        max_um: all.1,
        settled_rms_um: rms(late),
        settled_max_um: late.1,
        saturated: saturated as f64 / all.2.max(1) as f64,
        drive_step_rms_v: (steps / nsteps.max(1) as f64).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_errors_are_magnified_to_a_few_percent_of_the_path_by_1_2_5_steps() {
        // 1.75 um on a 2 mm square: 80 um wanted, x 45.7, so x 20.
        assert_eq!(error_magnification(1.75, 2000.0), 20.0);
        assert_eq!(error_magnification(0.35, 2000.0), 200.0);
        assert_eq!(error_magnification(8.0, 2000.0), 10.0);
        assert_eq!(error_magnification(1.0, 2_000_000.0), 50_000.0);
        // Errors already visible, or none: no magnification.
        assert_eq!(error_magnification(500.0, 2000.0), 1.0);
        assert_eq!(error_magnification(0.0, 2000.0), 1.0);
        assert_eq!(error_magnification(f64::NAN, 2000.0), 1.0);
    }
}
