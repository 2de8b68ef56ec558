//! `pixelstage report RUN_DIR`, also written at the end of every run: one
//! self-contained `report.html` (every image inlined) with the summary, the
//! plots, a few camera frames with the located target drawn on them, and the
//! launch file. The plots are PNGs in the run folder too.
//!
//! Every input is a file a person may have edited or truncated: each is read
//! with a size bound, a bad one is named with its line, and the run's own files
//! are never rewritten except the derived plots and the report itself.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context as _, Result};
use base64::Engine as _;
use plotters::prelude::*;

use crate::record::Row;
use crate::report::{self, Series, PALETTE};
use crate::snapshot;

/// Largest summary.json read, bytes.
pub const MAX_SUMMARY_BYTES: u64 = 16 << 20;
/// Largest trace.csv read, bytes (about 12 hours of 1 ms ticks).
pub const MAX_TRACE_BYTES: u64 = 4 << 30;
/// Rows of the trace kept for the plots at most (evenly spaced).
pub const MAX_ROWS: usize = 200_000;
/// Largest frame PNG read, bytes.
pub const MAX_FRAME_BYTES: u64 = 64 << 20;
/// Half side of the frame crop shown around the located target, px.
const CROP: u32 = 80;

/// The rows of `dir/trace.csv`, evenly thinned to at most [`MAX_ROWS`].
pub fn read_trace(file: &Path) -> Result<Vec<Row>> {
    let size = size_within(file, MAX_TRACE_BYTES)?;
    // About 70 bytes a row: keep every k-th so that at most MAX_ROWS remain.
    let every = (size / 70 / MAX_ROWS as u64 + 1) as usize;
    read_trace_rows(file, every, usize::MAX)
}

/// Every `every`-th row of a trace, the first `max_rows` of them at most.
pub fn read_trace_rows(file: &Path, every: usize, max_rows: usize) -> Result<Vec<Row>> {
    size_within(file, MAX_TRACE_BYTES)?;
    let every = every.max(1);
    let f = std::fs::File::open(file).with_context(|| format!("cannot read {}", file.display()))?;
    let mut rows = Vec::new();
    use std::io::BufRead as _;
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.with_context(|| format!("{}: line {}", file.display(), i + 1))?;
        if i == 0 {
            if !line.starts_with("t_s,cmd_x_um,cmd_y_um,true_x_um,true_y_um,meas_x_um,meas_y_um") {
                bail!(
                    "{}: line 1: not the header of a pixelstage trace: {:?}",
                    file.display(),
                    pixelstage_supervisor::path::clip(&line)
                );
            }
            continue;
        }
        if (i - 1) % every != 0 {
            continue;
        }
        if rows.len() >= max_rows {
            break;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 11 {
            bail!(
                "{}: line {}: {} fields, a trace row has 11",
                file.display(),
                i + 1,
                f.len()
            );
        }
        let num = |k: usize| -> Result<f64> {
            if f[k].is_empty() {
                return Ok(f64::NAN);
            }
            f[k].parse::<f64>().map_err(|_| {
                anyhow!(
                    "{}: line {}, field {}: {:?} is not a number",
                    file.display(),
                    i + 1,
                    k + 1,
                    pixelstage_supervisor::path::clip(f[k])
                )
            })
        };
        rows.push(Row {
            t_s: num(0)?,
            cmd: [num(1)?, num(2)?],
            truth: [num(3)?, num(4)?],
            meas: [num(5)?, num(6)?],
            u: [num(9)?, num(10)?],
        });
    }
    Ok(rows)
}

/// The contour error of each row: the signed distance of the true position from
/// the commanded path (the nearest point of the commanded polyline within a window
/// of rows around it; positive to the left of the direction of travel), um, with
/// the path length at that point, mm.
pub fn contour_errors(rows: &[Row]) -> Vec<(f64, f64)> {
    const WINDOW: usize = 300;
    let mut s = vec![0.0; rows.len()];
    for k in 1..rows.len() {
        let d = (rows[k].cmd[0] - rows[k - 1].cmd[0]).hypot(rows[k].cmd[1] - rows[k - 1].cmd[1]);
        s[k] = s[k - 1] + if d.is_finite() { d } else { 0.0 };
    }
    let mut out = Vec::with_capacity(rows.len());
    for (k, r) in rows.iter().enumerate() {
        let p = r.truth;
        if !(p[0].is_finite() && p[1].is_finite()) {
            continue;
        }
        let (lo, hi) = (k.saturating_sub(WINDOW), (k + WINDOW).min(rows.len() - 1));
        // (distance², signed distance, path length) of the nearest point so far.
        let mut best: Option<(f64, f64, f64)> = None;
        for j in lo..hi.max(lo + 1).min(rows.len()) {
            let a = rows[j].cmd;
            let b = rows[(j + 1).min(rows.len() - 1)].cmd;
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 1e-18 {
                (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (qx, qy) = (a[0] + t * dx, a[1] + t * dy);
            let d2 = (p[0] - qx).powi(2) + (p[1] - qy).powi(2);
            if !d2.is_finite() {
                continue;
            }
            if best.is_none_or(|b| d2 < b.0) {
                let side = if len2 > 1e-18 {
                    (dx * (p[1] - a[1]) - dy * (p[0] - a[0])).signum()
                } else {
                    1.0
                };
                let sj = s[j] + t * len2.sqrt();
                best = Some((d2, side * d2.sqrt(), sj));
            }
        }
        if let Some((_, e, sj)) = best {
            out.push((sj / 1000.0, e));
        }
    }
    out
}

fn draw_err<T>(r: Result<T, impl std::fmt::Display>) -> Result<T> {
    r.map_err(|e| anyhow!("{e}"))
}

/// Contour error against path length.
pub fn plot_contour(rows: &[Row], file: &Path) -> Result<()> {
    let pts = contour_errors(rows);
    report::plot_series(
        file,
        "Contour error (true position's distance from the commanded path)",
        "path length (mm)",
        "contour error (um, + left of travel)",
        &[Series {
            label: "contour error",
            points: pts,
            color: PALETTE[0],
            markers: false,
        }],
    )
}

/// Histogram of the radial tracking error |commanded - true|, with its RMS and
/// 99th percentile marked.
pub fn plot_histogram(rows: &[Row], file: &Path) -> Result<()> {
    let mut e: Vec<f64> = rows
        .iter()
        .map(|r| (r.cmd[0] - r.truth[0]).hypot(r.cmd[1] - r.truth[1]))
        .filter(|e| e.is_finite())
        .collect();
    e.sort_by(f64::total_cmp);
    let max = e.last().copied().unwrap_or(1.0).max(1e-9);
    let rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len().max(1) as f64).sqrt();
    let p99 = e
        .get((e.len() * 99 / 100).min(e.len().saturating_sub(1)))
        .copied()
        .unwrap_or(0.0);
    const BINS: usize = 60;
    let width = max / BINS as f64;
    let mut counts = [0u64; BINS];
    for v in &e {
        counts[((v / width) as usize).min(BINS - 1)] += 1;
    }
    let share: Vec<f64> = counts
        .iter()
        .map(|c| 100.0 * *c as f64 / e.len().max(1) as f64)
        .collect();
    let top = share.iter().copied().fold(0.0, f64::max).max(1e-9) * 1.1;
    report::register_font();
    report::save_png(file, (1000, 600), |root| {
        draw_err(root.fill(&WHITE))?;
        let mut chart = draw_err(
            ChartBuilder::on(root)
                .caption(
                    "Radial tracking error |commanded - true|",
                    ("sans-serif", 24),
                )
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..max * 1.02, 0.0..top),
        )?;
        draw_err(
            chart
                .configure_mesh()
                .x_desc("error (um)")
                .y_desc("share of ticks (%)")
                .label_style(("sans-serif", 15))
                .draw(),
        )?;
        draw_err(chart.draw_series(share.iter().enumerate().map(|(i, h)| {
            let x = i as f64 * width;
            Rectangle::new([(x, 0.0), (x + width, *h)], PALETTE[0].mix(0.7).filled())
        })))?
        .label(format!("{} ticks", e.len()))
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], PALETTE[0].filled()));
        for (name, v, c) in [("RMS", rms, PALETTE[1]), ("p99", p99, PALETTE[2])] {
            draw_err(chart.draw_series(LineSeries::new([(v, 0.0), (v, top)], c.stroke_width(2))))?
                .label(format!("{name} {v:.3} um"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        draw_err(
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw(),
        )?;
        Ok(())
    })
}

/// Commanded and true position of each axis against time (a step response).
pub fn plot_step(rows: &[Row], file: &Path) -> Result<()> {
    let mut series = Vec::new();
    for (i, axis) in ["x", "y"].into_iter().enumerate() {
        let moves = rows
            .iter()
            .any(|r| (r.cmd[i] - rows[0].cmd[i]).abs() > 1e-6);
        if !moves {
            continue;
        }
        series.push((format!("commanded {axis}"), i, false));
        series.push((format!("true {axis}"), i, true));
    }
    let s: Vec<Series> = series
        .iter()
        .enumerate()
        .map(|(k, (label, i, truth))| Series {
            label,
            points: rows
                .iter()
                .map(|r| (r.t_s, if *truth { r.truth[*i] } else { r.cmd[*i] }))
                .collect(),
            color: PALETTE[k % PALETTE.len()],
            markers: false,
        })
        .collect();
    report::plot_series(file, "Step response", "t (s)", "position (um)", &s)
}

/// One figure of the report.
struct Figure {
    title: &'static str,
    file: &'static str,
    note: String,
}

pub(crate) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

pub(crate) fn data_uri(png: &[u8]) -> String {
    format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

/// The size of `file`, which must be at most `max` bytes.
fn size_within(file: &Path, max: u64) -> Result<u64> {
    let size = std::fs::metadata(file)
        .with_context(|| format!("cannot read {}", file.display()))?
        .len();
    if size > max {
        bail!(
            "{}: {size} bytes, more than the {max} allowed",
            file.display()
        );
    }
    Ok(size)
}

fn read_bounded(file: &Path, max: u64) -> Result<Vec<u8>> {
    size_within(file, max)?;
    std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))
}

/// The kept frames of the run, each cropped around the located target and
/// encoded as a PNG, with the SVG marks of the located target.
fn frames_html(dir: &Path, html: &mut String) -> Result<usize> {
    let index = dir.join(snapshot::DIR).join("frames.json");
    if !index.exists() {
        html.push_str("<p>No camera frames were kept for this run.</p>\n");
        return Ok(0);
    }
    let kept: Vec<snapshot::Kept> = serde_json::from_slice(&read_bounded(&index, 1 << 20)?)
        .with_context(|| format!("{}: not a list of kept frames", index.display()))?;
    html.push_str("<div class=\"frames\">\n");
    let mut n = 0;
    for k in kept.iter().take(16) {
        if k.file.contains('/') || k.file.contains("..") {
            bail!(
                "{}: frame file {:?} is not in frames/",
                index.display(),
                k.file
            );
        }
        let file = dir.join(snapshot::DIR).join(&k.file);
        let img = image::load_from_memory(&read_bounded(&file, MAX_FRAME_BYTES)?)
            .with_context(|| format!("{}: not a PNG", file.display()))?
            .to_luma8();
        let (w, h) = img.dimensions();
        let m = k.measurement.as_ref();
        let located = m.filter(|m| m.status == "ok" && m.x_px.is_finite() && m.y_px.is_finite());
        let (cx, cy) = located.map_or((w as f64 / 2.0, h as f64 / 2.0), |m| (m.x_px, m.y_px));
        let side = (2 * CROP).min(w).min(h);
        let x0 = (cx.round() as i64 - CROP as i64).clamp(0, (w - side) as i64) as u32;
        let y0 = (cy.round() as i64 - CROP as i64).clamp(0, (h - side) as i64) as u32;
        let crop = image::imageops::crop_imm(&img, x0, y0, side, side).to_image();
        let mut png = Vec::new();
        crop.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .context("encode a frame crop")?;
        let scale = 2.0;
        let shown = side as f64 * scale;
        let marks = match located {
            Some(m) => {
                let (x, y) = (
                    (m.x_px - x0 as f64 + 0.5) * scale,
                    (m.y_px - y0 as f64 + 0.5) * scale,
                );
                let (c, s) = (m.theta_rad.cos(), m.theta_rad.sin());
                let r = 18.0;
                format!(
                    "<circle cx=\"{x:.2}\" cy=\"{y:.2}\" r=\"6\" fill=\"none\" stroke=\"#d62728\" stroke-width=\"1.5\"/>\
                     <line x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\" stroke=\"#d62728\" stroke-width=\"1\"/>\
                     <line x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\" stroke=\"#d62728\" stroke-width=\"1\"/>",
                    x - r * c, y + r * s, x + r * c, y - r * s,
                    x - r * s, y - r * c, x + r * s, y + r * c,
                )
            }
            None => String::new(),
        };
        let caption = match m {
            Some(m) if located.is_some() => format!(
                "frame {} at {:.3} s: located at ({:.3}, {:.3}) px, {:.3} deg; stage ({:.2}, {:.2}) um",
                k.seq,
                k.t_s,
                m.x_px,
                m.y_px,
                m.theta_rad.to_degrees(),
                m.pos_um[0],
                m.pos_um[1]
            ),
            Some(m) => format!("frame {} at {:.3} s: {}", k.seq, k.t_s, esc(&m.status)),
            None => format!("frame {} at {:.3} s: no measurement of it", k.seq, k.t_s),
        };
        let _ = writeln!(
            html,
            "<figure class=\"frame\"><div class=\"stack\" style=\"width:{shown}px;height:{shown}px\">\
             <img alt=\"frame {seq}\" width=\"{shown}\" height=\"{shown}\" src=\"{uri}\">\
             <svg width=\"{shown}\" height=\"{shown}\">{marks}</svg></div>\
             <figcaption>{caption}<br><span class=\"dim\">{side} x {side} px of {w} x {h} from ({x0}, {y0}), shown x2; \
             red: the located target</span></figcaption></figure>",
            seq = k.seq,
            uri = data_uri(&png),
        );
        n += 1;
    }
    html.push_str("</div>\n");
    Ok(n)
}

fn num(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    let mut v = v;
    for p in path {
        v = v.get(p)?;
    }
    v.as_f64()
}

fn figures_table(s: &serde_json::Value) -> String {
    let mut t = String::from("<table class=\"figures\">\n");
    let mut row = |k: &str, v: String| {
        let _ = writeln!(t, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    };
    let text = |k: &str| s.get(k).and_then(|v| v.as_str()).unwrap_or("-").to_string();
    row("run", text("run_id"));
    row("launch file", text("launch"));
    row("status", text("status"));
    if let Some(c) = s.get("cause").and_then(|v| v.as_str()) {
        row("cause", c.to_string());
    }
    row("clock", text("clock"));
    row("path", text("path"));
    if let Some(v) = num(s, &["tau_ms"]) {
        row("vision delay tau", format!("{v} ms"));
    }
    if let (Some(sim), Some(wall)) = (num(s, &["simulated_s"]), num(s, &["wall_s"])) {
        row(
            "simulated / wall time",
            format!(
                "{sim:.3} s / {wall:.3} s ({:.2}x real time)",
                sim / wall.max(1e-9)
            ),
        );
    }
    for (label, key) in [
        ("tracking error, radial", "radial"),
        ("tracking error, x", "x"),
        ("tracking error, y", "y"),
        ("tracking error, last second", "radial_last_second"),
    ] {
        if let (Some(r), Some(m)) = (
            num(s, &["tracking_error_um", key, "rms_um"]),
            num(s, &["tracking_error_um", key, "max_um"]),
        ) {
            row(label, format!("RMS {r:.4} um, max {m:.4} um"));
        }
    }
    for k in [
        "measurements_received",
        "measurements_rejected",
        "missed_ticks",
        "models_adopted",
        "telemetry_dropped",
    ] {
        if let Some(v) = s.get(k).and_then(|v| v.as_u64()) {
            row(&k.replace('_', " "), v.to_string());
        }
    }
    if let Some(l) = s.get("latency").and_then(|v| v.as_object()) {
        for (k, q) in l.iter().take(32) {
            if let (Some(p50), Some(p99)) = (num(q, &["p50_us"]), num(q, &["p99_us"])) {
                row(
                    &format!("latency {k}"),
                    format!("p50 {p50:.1} us, p99 {p99:.1} us"),
                );
            }
        }
    }
    t.push_str("</table>\n");
    t
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}\
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:1.6em;border-bottom:1px solid #ccc}\
table.figures{border-collapse:collapse}table.figures th{text-align:left;padding:2px 12px 2px 0;font-weight:normal;color:#555}\
table.figures td{padding:2px 0;font-family:monospace}img.plot{max-width:100%;border:1px solid #ddd}\
.frames{display:flex;flex-wrap:wrap;gap:16px}.frame{margin:0;max-width:340px}.stack{position:relative}\
.stack img,.stack svg{position:absolute;left:0;top:0;image-rendering:pixelated}\
figcaption{font-size:.85em}.dim{color:#777}pre{background:#f6f6f6;padding:10px;overflow:auto;font-size:.85em}";

/// What [`write`] made.
#[derive(Debug, Clone)]
pub struct Made {
    /// The report.
    pub file: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Images in it.
    pub images: usize,
}

/// Write `dir/report.html` (and the plots it shows) for the run in `dir`. `rows`:
/// the run's rows when the caller has them, else trace.csv is read.
pub fn write(dir: &Path, rows: Option<&[Row]>) -> Result<Made> {
    let summary_file = dir.join("summary.json");
    let summary: serde_json::Value = serde_json::from_slice(
        &read_bounded(&summary_file, MAX_SUMMARY_BYTES)
            .with_context(|| format!("{} is not a run folder (no summary.json)", dir.display()))?,
    )
    .with_context(|| format!("{}: not JSON", summary_file.display()))?;
    if !summary.is_object() || summary.get("run_id").is_none() {
        bail!(
            "{}: not a pixelstage summary (no run_id)",
            summary_file.display()
        );
    }
    let read;
    let rows = match rows {
        Some(r) => r,
        None => {
            let trace = dir.join("trace.csv");
            read = if trace.exists() {
                read_trace(&trace)?
            } else {
                Vec::new()
            };
            &read
        }
    };
    let mut figures = Vec::new();
    if !rows.is_empty() {
        if rows.len() > 1 && !dir.join("path.png").exists() {
            report::plot_path(rows, &dir.join("path.png"))?;
        }
        if !dir.join("error.png").exists() {
            report::plot_error(rows, &dir.join("error.png"))?;
        }
        plot_contour(rows, &dir.join("contour.png"))?;
        plot_histogram(rows, &dir.join("histogram.png"))?;
        figures.push(Figure {
            title: "Path, error magnified normal to the path",
            file: "path.png",
            note:
                "The commanded path and the true one, its error from the commanded point magnified \
                   (ballbar style) so that micrometre errors show on a millimetre path."
                    .into(),
        });
        figures.push(Figure {
            title: "Contour error along the path",
            file: "contour.png",
            note: "The true position's distance from the commanded path, against path length."
                .into(),
        });
        figures.push(Figure {
            title: "Tracking error against time",
            file: "error.png",
            note: String::new(),
        });
        figures.push(Figure {
            title: "Error histogram",
            file: "histogram.png",
            note: String::new(),
        });
        if summary.get("path").and_then(|v| v.as_str()) == Some("step") {
            plot_step(rows, &dir.join("step.png"))?;
            figures.push(Figure {
                title: "Step response",
                file: "step.png",
                note: String::new(),
            });
        }
    }
    if !dir.join("latency.png").exists() {
        let hists = crate::latency::collect(&dir.join("logs"))?;
        if !hists.is_empty() {
            crate::latency::plot(
                &dir.join("latency.png"),
                "latency per channel and chain",
                &hists,
            )?;
        }
    }
    if dir.join("latency.png").exists() {
        figures.push(Figure {
            title: "Latency percentiles",
            file: "latency.png",
            note:
                "Per channel at its receiver and end to end (realtime runs), from the processes' \
                   HdrHistogram logs in logs/."
                    .into(),
        });
    }

    let run_id = summary
        .get("run_id")
        .and_then(|v| v.as_str())
        .unwrap_or("?");
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>pixelstage run {id}</title><style>{STYLE}</style></head><body>\n\
         <h1>pixelstage run {id}</h1>\n<h2>Summary</h2>\n{table}",
        id = esc(run_id),
        table = figures_table(&summary),
    );
    let mut images = 0;
    for f in &figures {
        let png = read_bounded(&dir.join(f.file), 32 << 20)?;
        let _ = write!(
            html,
            "<h2>{}</h2>\n<p>{} <span class=\"dim\">({})</span></p>\n<img class=\"plot\" alt=\"{}\" src=\"{}\">\n",
            esc(f.title),
            esc(&f.note),
            f.file,
            esc(f.title),
            data_uri(&png)
        );
        images += 1;
    }
    html.push_str("<h2>Camera frames</h2>\n");
    images += frames_html(dir, &mut html)?;
    html.push_str("<h2>Launch file</h2>\n");
    match read_bounded(&dir.join("launch.toml"), 1 << 20) {
        Ok(t) => {
            let _ = writeln!(html, "<pre>{}</pre>", esc(&String::from_utf8_lossy(&t)));
        }
        Err(e) => {
            let _ = writeln!(html, "<p>{}</p>", esc(&format!("{e:#}")));
        }
    }
    let _ = write!(
        html,
        "<h2>summary.json</h2>\n<details><summary>the whole summary</summary><pre>{}</pre></details>\n\
         <script>window.addEventListener('load',function(){{var i=Array.prototype.slice.call(document.images);\
         document.body.setAttribute('data-images',i.length);\
         document.body.setAttribute('data-images-loaded',i.filter(function(x){{return x.complete&&x.naturalWidth>0}}).length);}});</script>\n\
         </body></html>\n",
        esc(&serde_json::to_string_pretty(&summary)?)
    );
    let file = dir.join("report.html");
    crate::record::write_atomic(&file, &html)?;
    Ok(Made {
        file,
        bytes: html.len() as u64,
        images,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64, cmd: [f64; 2], truth: [f64; 2]) -> Row {
        Row {
            t_s: t,
            cmd,
            truth,
            meas: [f64::NAN; 2],
            u: [0.0; 2],
        }
    }

    #[test]
    fn the_contour_error_is_the_distance_normal_to_the_path_not_the_lag_along_it() {
        // Along +x at 1 um a row; the true point lags 5 um and sits 0.3 um to the left.
        let rows: Vec<Row> = (0..100)
            .map(|k| {
                let x = k as f64;
                row(k as f64 * 1e-3, [x, 0.0], [x - 5.0, 0.3])
            })
            .collect();
        let c = contour_errors(&rows);
        for (s, e) in &c[10..] {
            assert!((e - 0.3).abs() < 1e-9, "{s} {e}");
        }
        // To the right: negative.
        let rows: Vec<Row> = rows
            .iter()
            .map(|r| row(r.t_s, r.cmd, [r.truth[0], -0.3]))
            .collect();
        assert!(contour_errors(&rows)[20].1 < -0.29);
    }

    #[test]
    fn html_escapes_what_a_launch_file_may_hold() {
        assert_eq!(esc("<script>&\"'"), "&lt;script&gt;&amp;&quot;&#39;");
    }
}
