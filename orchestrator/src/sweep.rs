//! `pixelstage sweep`: a parameter study. The cross product of `--vary
//! section.key=v1,v2,...` (times `--seeds K` noise seeds) is run as lockstep runs of
//! the whole system, `--jobs N` at a time, each with its own run id and folder;
//! every point's summary is kept, and a table (sweep.csv, sweep.json) and plots of
//! the key figures against each varied parameter are written. Points already done
//! (their folder holds a summary of the same overrides) are not run again, so an
//! interrupted sweep resumes where it stopped.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Context as _, Result};
use serde::Serialize;

use crate::report::{plot_series, Series, PALETTE};

/// Most parameters varied at once.
pub const MAX_VARY: usize = 8;
/// Most values of one parameter.
pub const MAX_VALUES: usize = 100;
/// Most runs in one sweep (points x seeds).
pub const MAX_RUNS: usize = 10_000;
/// Most runs at once.
pub const MAX_JOBS: usize = 64;
/// Most seeds per point.
pub const MAX_SEEDS: u64 = 1000;

/// `pixelstage sweep`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Launch file, or the name of a built-in one; default: the built-in sim.
    #[arg(long)]
    pub launch: Option<PathBuf>,
    /// A parameter and its values, `section.key=v1,v2,...` (TOML values; repeatable,
    /// at most 8, 100 values each): the cross product of all is run.
    #[arg(long, value_name = "SECTION.KEY=V1,V2,...")]
    pub vary: Vec<String>,
    /// An override for every point, `section.key=value` (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
    /// Simulated seconds per run; default: the launch file's run.duration_s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Runs at once (separate processes and run ids), 1 to 64 runs.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Noise seeds per point (run.seed, then +1, +2, ...), 1 to 1000.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Output folder; default: out/sweep-<date>-<time>. Run again with the same
    /// folder to resume.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One varied parameter.
#[derive(Debug, Clone, Serialize)]
pub struct Vary {
    /// `section.key`.
    pub key: String,
    /// Its values, as written (TOML).
    pub values: Vec<String>,
}

/// Parse `--vary section.key=v1,v2,...` (values split at commas outside brackets
/// and quotes).
pub fn parse_vary(s: &str) -> Result<Vary> {
    let shown = pixelstage_supervisor::path::clip(s);
    let Some((key, values)) = s.split_once('=') else {
        bail!("--vary {shown}: not section.key=v1,v2,...");
    };
    let key = key.trim();
    if key
        .split_once('.')
        .is_none_or(|(a, b)| a.is_empty() || b.is_empty())
    {
        bail!("--vary {shown}: the key must be section.key (for example vision.tau_ms)");
    }
    let mut out = Vec::new();
    let (mut depth, mut quote, mut cur) = (0i32, false, String::new());
    for ch in values.chars() {
        match ch {
            '"' => quote = !quote,
            '[' | '{' if !quote => depth += 1,
            ']' | '}' if !quote => depth -= 1,
            ',' if !quote && depth == 0 => {
                out.push(std::mem::take(&mut cur).trim().to_string());
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    out.push(cur.trim().to_string());
    if out.iter().any(|v| v.is_empty()) {
        bail!("--vary {shown}: an empty value");
    }
    if out.len() > MAX_VALUES {
        bail!("--vary {key}: {} values, at most {MAX_VALUES}", out.len());
    }
    let mut seen = std::collections::BTreeSet::new();
    for v in &out {
        if !seen.insert(v) {
            bail!("--vary {key}: the value {v} twice");
        }
    }
    Ok(Vary {
        key: key.to_string(),
        values: out,
    })
}

/// One run of the sweep.
#[derive(Debug, Clone)]
struct Point {
    /// Index of each varied parameter's value.
    at: Vec<usize>,
    seed: Option<u64>,
    /// The overrides: the fixed ones, then the varied ones, then the seed.
    sets: Vec<String>,
    /// Folder name (from the values: the same point has the same folder in every
    /// sweep, which is how a sweep resumes).
    name: String,
}

/// The figures of one run.
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    /// The varied parameters' values, as written.
    pub values: Vec<String>,
    pub seed: Option<u64>,
    /// ok, or failed (with `error`).
    pub status: String,
    pub error: Option<String>,
    /// Radial tracking error |cmd - true|: RMS, max, RMS of the last second, um.
    pub rms_um: f64,
    pub max_um: f64,
    pub last_second_rms_um: f64,
    /// Against the desired path (planners other than plain display), RMS, um.
    pub vs_path_rms_um: Option<f64>,
    /// Wall time of the run, s, and simulated s per wall s (NaN if resumed).
    pub wall_s: f64,
    pub speed: f64,
    /// Run again (false: its summary was there from an earlier sweep).
    pub ran: bool,
    pub folder: String,
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-=+".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn points(vary: &[Vary], fixed: &[String], seeds: u64, seed0: u64) -> Vec<Point> {
    let mut out = Vec::new();
    let n: usize = vary.iter().map(|v| v.values.len()).product();
    for i in 0..n {
        let mut at = Vec::with_capacity(vary.len());
        let mut r = i;
        for v in vary.iter().rev() {
            at.push(r % v.values.len());
            r /= v.values.len();
        }
        at.reverse();
        for s in 0..seeds {
            let seed = (seeds > 1).then(|| seed0.wrapping_add(s));
            let mut sets = fixed.to_vec();
            let mut parts = Vec::new();
            for (v, &k) in vary.iter().zip(&at) {
                sets.push(format!("{}={}", v.key, v.values[k]));
                parts.push(format!("{}={}", v.key, v.values[k]));
            }
            if let Some(sd) = seed {
                sets.push(format!("run.seed={sd}"));
                parts.push(format!("seed={sd}"));
            }
            let mut name = sanitize(&parts.join("__"));
            if name.len() > 180 {
                // Long values: keep the folder name bounded, unique by a hash.
                use std::hash::{Hash, Hasher};
                let mut h = std::collections::hash_map::DefaultHasher::new();
                parts.hash(&mut h);
                name = format!("{}-{:016x}", &name[..120], h.finish());
            }
            out.push(Point {
                at: at.clone(),
                seed,
                sets,
                name,
            });
        }
    }
    out
}

/// The figures in a run folder's summary.json.
fn read_summary(dir: &Path) -> Result<(f64, f64, f64, Option<f64>, f64)> {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .with_context(|| format!("{}: no summary", dir.display()))?;
    let j: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}/summary.json", dir.display()))?;
    let r = &j["tracking_error_um"]["radial"];
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    Ok((
        f(&r["rms_um"]),
        f(&r["max_um"]),
        f(&j["tracking_error_um"]["radial_last_second"]["rms_um"]),
        j["tracking_error_vs_path_um"]["rms_um"].as_f64(),
        f(&j["simulated_s"]),
    ))
}

/// Run the sweep; its folder and the figures of every run.
pub fn sweep(args: &SweepArgs) -> Result<(PathBuf, Vec<Figures>)> {
    if args.vary.is_empty() {
        bail!("nothing to vary: give --vary section.key=v1,v2,... (for example --vary vision.tau_ms=50,100,200)");
    }
    if args.vary.len() > MAX_VARY {
        bail!("{} --vary: at most {MAX_VARY}", args.vary.len());
    }
    if !(1..=MAX_JOBS).contains(&args.jobs) {
        bail!("--jobs {}: must be 1 to {MAX_JOBS}", args.jobs);
    }
    if !(1..=MAX_SEEDS).contains(&args.seeds) {
        bail!("--seeds {}: must be 1 to {MAX_SEEDS}", args.seeds);
    }
    let vary: Vec<Vary> = args
        .vary
        .iter()
        .map(|v| parse_vary(v))
        .collect::<Result<_>>()?;
    for (i, a) in vary.iter().enumerate() {
        if vary[..i].iter().any(|b| b.key == a.key) {
            bail!("--vary {}: given twice", a.key);
        }
    }
    let n_points: usize = vary.iter().map(|v| v.values.len()).product();
    let runs = n_points.saturating_mul(args.seeds as usize);
    if runs > MAX_RUNS {
        bail!(
            "{n_points} points x {} seeds = {runs} runs: at most {MAX_RUNS}",
            args.seeds
        );
    }
    let (launch, _, name) = crate::run::load_file_or(
        args.launch.as_deref(),
        pixelstage_interfaces::launch::Launch::DEFAULT_TEXT,
        "deploy/sim.toml",
    )?;
    let mut fixed = args.set.clone();
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            bail!("--duration {d}: must be a number of seconds > 0 and <= 86400");
        }
        fixed.push(format!("run.duration_s={d}"));
    }
    fixed.push("run.clock=\"lockstep\"".to_string());
    let pts = points(&vary, &fixed, args.seeds, launch.run.seed);
    // Every point validated before any runs: an error names the override.
    for p in &pts {
        crate::run::with_overrides(&launch, &p.sets, &name)
            .with_context(|| format!("point {}", p.name))?;
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/sweep-{}", crate::run::stamp_now())));
    let dir = out.join("points");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let exe = std::env::current_exe().context("the pixelstage executable")?;
    let launch_arg = args.launch.clone();

    let bar = (!args.quiet).then(|| {
        let b = indicatif::ProgressBar::new(pts.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "sweep [{bar:30}] {pos}/{len} runs, {elapsed} ({eta} left) {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b
    });
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Figures>>> = Mutex::new(vec![None; pts.len()]);
    let salt = std::process::id();
    std::thread::scope(|s| {
        for _ in 0..args.jobs.min(pts.len()) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(p) = pts.get(i) else { break };
                let f = run_point(&exe, launch_arg.as_deref(), &dir, p, &vary, salt, i);
                if let Some(b) = &bar {
                    b.set_message(format!("{}: {}", p.name, f.status));
                    b.inc(1);
                }
                if let Ok(mut r) = results.lock() {
                    r[i] = Some(f);
                }
            });
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let figures: Vec<Figures> = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a sweep worker panicked"))?
        .into_iter()
        .flatten()
        .collect();
    write_outputs(&out, &vary, &pts, &figures)?;
    Ok((out, figures))
}

fn run_point(
    exe: &Path,
    launch: Option<&Path>,
    dir: &Path,
    p: &Point,
    vary: &[Vary],
    salt: u32,
    i: usize,
) -> Figures {
    let folder = dir.join(&p.name);
    let values: Vec<String> = vary
        .iter()
        .zip(&p.at)
        .map(|(v, &k)| v.values[k].clone())
        .collect();
    let mut fig = Figures {
        values,
        seed: p.seed,
        status: "ok".into(),
        error: None,
        rms_um: f64::NAN,
        max_um: f64::NAN,
        last_second_rms_um: f64::NAN,
        vs_path_rms_um: None,
        wall_s: f64::NAN,
        speed: f64::NAN,
        ran: false,
        folder: folder.display().to_string(),
    };
    // Done already: the same overrides and a summary.
    let point_file = folder.join("point.json");
    let sets_json = serde_json::to_string(&p.sets).unwrap_or_default();
    let done = std::fs::read_to_string(&point_file).is_ok_and(|t| t == sets_json)
        && folder.join("summary.json").is_file();
    if !done {
        let _ = std::fs::remove_dir_all(&folder);
        let t0 = std::time::Instant::now();
        let mut c = std::process::Command::new(exe);
        c.args(["run", "--quiet", "--out"]).arg(&folder);
        if let Some(l) = launch {
            c.arg("--launch").arg(l);
        }
        c.args([
            "--run-id",
            &format!("sw{:06x}{:04x}", salt & 0xff_ffff, i & 0xffff),
        ]);
        for s in &p.sets {
            c.args(["--set", s]);
        }
        let o = match c.output() {
            Ok(o) => o,
            Err(e) => {
                fig.status = "failed".into();
                fig.error = Some(format!("cannot start {}: {e}", exe.display()));
                return fig;
            }
        };
        fig.wall_s = t0.elapsed().as_secs_f64();
        fig.ran = true;
        if !o.status.success() {
            fig.status = "failed".into();
            let err = String::from_utf8_lossy(&o.stderr);
            fig.error = Some(err.lines().last().unwrap_or("").to_string());
            return fig;
        }
        let _ = std::fs::write(&point_file, &sets_json);
    }
    match read_summary(&folder) {
        Ok((rms, max, last, vs, dur)) => {
            fig.rms_um = rms;
            fig.max_um = max;
            fig.last_second_rms_um = last;
            fig.vs_path_rms_um = vs;
            fig.speed = dur / fig.wall_s;
        }
        Err(e) => {
            fig.status = "failed".into();
            fig.error = Some(format!("{e:#}"));
        }
    }
    fig
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn write_outputs(out: &Path, vary: &[Vary], pts: &[Point], figs: &[Figures]) -> Result<()> {
    let num = |v: f64| {
        if v.is_finite() {
            format!("{v:.6}")
        } else {
            String::new()
        }
    };
    let mut csv = vary
        .iter()
        .map(|v| csv_cell(&v.key))
        .collect::<Vec<_>>()
        .join(",");
    csv += ",seed,status,rms_um,max_um,last_second_rms_um,vs_path_rms_um,wall_s,sim_s_per_wall_s,folder\n";
    for f in figs {
        let mut row: Vec<String> = f.values.iter().map(|v| csv_cell(v)).collect();
        row.push(f.seed.map(|s| s.to_string()).unwrap_or_default());
        row.push(f.status.clone());
        row.push(num(f.rms_um));
        row.push(num(f.max_um));
        row.push(num(f.last_second_rms_um));
        row.push(f.vs_path_rms_um.map(num).unwrap_or_default());
        row.push(num(f.wall_s));
        row.push(num(f.speed));
        row.push(csv_cell(&f.folder));
        csv += &row.join(",");
        csv.push('\n');
    }
    crate::record::write_atomic(&out.join("sweep.csv"), &csv)?;
    crate::record::write_atomic(
        &out.join("sweep.json"),
        &serde_json::to_string_pretty(&serde_json::json!({"vary": vary, "runs": figs}))?,
    )?;
    // Plots: the RMS error against each numeric parameter, a series per value of
    // the others (the mean over seeds), at most ten series.
    for (k, v) in vary.iter().enumerate() {
        let xs: Option<Vec<f64>> = v.values.iter().map(|s| s.parse::<f64>().ok()).collect();
        let Some(xs) = xs else { continue };
        let mut groups: std::collections::BTreeMap<Vec<usize>, Vec<(f64, f64, usize)>> =
            Default::default();
        for (p, f) in pts.iter().zip(figs) {
            if f.status != "ok" || !f.rms_um.is_finite() {
                continue;
            }
            let mut other = p.at.clone();
            other.remove(k);
            let g = groups.entry(other).or_default();
            let x = xs[p.at[k]];
            match g.iter_mut().find(|e| e.0 == x) {
                Some(e) => {
                    e.1 += f.rms_um;
                    e.2 += 1;
                }
                None => g.push((x, f.rms_um, 1)),
            }
        }
        let labels: Vec<String> = groups
            .keys()
            .map(|other| {
                let parts: Vec<String> = vary
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .zip(other)
                    .map(|((_, w), &i)| format!("{}={}", w.key, w.values[i]))
                    .collect();
                if parts.is_empty() {
                    "RMS error".to_string()
                } else {
                    parts.join(", ")
                }
            })
            .collect();
        let series: Vec<Series> = groups
            .values()
            .zip(&labels)
            .take(PALETTE.len())
            .enumerate()
            .map(|(i, (g, l))| {
                let mut pts: Vec<(f64, f64)> = g.iter().map(|e| (e.0, e.1 / e.2 as f64)).collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                Series {
                    label: l,
                    points: pts,
                    color: PALETTE[i],
                    markers: false,
                }
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        let file = out.join(format!("sweep-{}.png", sanitize(&v.key)));
        plot_series(
            &file,
            &format!("Radial tracking error RMS against {}", v.key),
            &v.key,
            "RMS error (um)",
            &series,
        )?;
    }
    Ok(())
}

/// The table a person reads: one line per run.
pub fn describe(vary: &[String], figs: &[Figures]) -> String {
    let keys: Vec<String> = vary
        .iter()
        .map(|v| {
            v.split_once('=')
                .map_or(v.as_str(), |p| p.0)
                .trim()
                .to_string()
        })
        .collect();
    let widths: Vec<usize> = keys
        .iter()
        .enumerate()
        .map(|(k, key)| {
            figs.iter()
                .filter_map(|f| f.values.get(k).map(|v| v.len()))
                .fold(key.len(), usize::max)
        })
        .collect();
    let cols = |vals: &[String]| {
        vals.iter()
            .zip(&widths)
            .map(|(v, w)| format!("{v:<w$}"))
            .collect::<Vec<_>>()
            .join("  ")
    };
    let mut s = format!(
        "{}  seed  status    RMS um    max um  last s RMS  sim s/wall s\n",
        cols(&keys)
    );
    for f in figs {
        s += &format!(
            "{}  {:<4}  {:<7} {:>9.3} {:>9.3} {:>11.3} {:>13.2}{}\n",
            cols(&f.values),
            f.seed.map_or("-".to_string(), |x| x.to_string()),
            f.status,
            f.rms_um,
            f.max_um,
            f.last_second_rms_um,
            f.speed,
            if f.ran { "" } else { "  (done before)" }
        );
        if let Some(e) = &f.error {
            s += &format!("    {e}\n");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vary_values_split_at_top_level_commas_and_bad_ones_are_named() {
        let v = parse_vary("vision.tau_ms=50, 100,200").unwrap();
        assert_eq!(v.key, "vision.tau_ms");
        assert_eq!(v.values, ["50", "100", "200"]);
        let v = parse_vary("stage.thermal_um_per_s=[0.0, 1.0],[2.0, 0.5]").unwrap();
        assert_eq!(v.values, ["[0.0, 1.0]", "[2.0, 0.5]"]);
        let v = parse_vary("motion.controller=\"pi\",\"smith\"").unwrap();
        assert_eq!(v.values, ["\"pi\"", "\"smith\""]);
        for (bad, says) in [
            ("vision.tau_ms", "not section.key"),
            ("tau_ms=1,2", "must be section.key"),
            ("vision.tau_ms=1,,2", "empty value"),
            ("vision.tau_ms=1,2,1", "twice"),
        ] {
            let e = parse_vary(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
        let many = format!(
            "vision.tau_ms={}",
            (0..101)
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(",")
        );
        assert!(parse_vary(&many)
            .unwrap_err()
            .to_string()
            .contains("at most 100"));
    }

    #[test]
    fn points_are_the_cross_product_with_stable_names() {
        let vary = [
            parse_vary("vision.tau_ms=50,100").unwrap(),
            parse_vary("motion.kp=2,4.2,8").unwrap(),
        ];
        let p = points(&vary, &["run.duration_s=1".into()], 2, 7);
        assert_eq!(p.len(), 12);
        assert_eq!(
            p[0].sets,
            [
                "run.duration_s=1",
                "vision.tau_ms=50",
                "motion.kp=2",
                "run.seed=7"
            ]
        );
        assert_eq!(p[1].seed, Some(8));
        assert_eq!(p[11].at, [1, 2]);
        assert_eq!(p[11].name, "vision.tau_ms=100__motion.kp=8__seed=8");
        let names: std::collections::BTreeSet<_> = p.iter().map(|q| q.name.clone()).collect();
        assert_eq!(names.len(), 12);
        // One seed: the launch file's, not set.
        let one = points(&vary, &[], 1, 7);
        assert_eq!(one.len(), 6);
        assert!(one
            .iter()
            .all(|q| q.seed.is_none() && !q.name.contains("seed")));
    }
}
