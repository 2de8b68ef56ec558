//! The soak (issue 13): one realtime run of the default launch file (deploy/sim.toml,
//! every process set to `restart = "on-failure"`) for `SOAK_MIN` minutes (10), with
//! one worker SIGKILLed every `SOAK_KILL_S` seconds (60), in turn locator, camera,
//! supervisor, motion. Every 10 s it samples the memory of the orchestrator and of
//! every worker (VmRSS, RssAnon, RssShmem from /proc/PID/status, and open fds; a
//! restarted worker is a new pid and a new generation), the run's iceoryx2 files, the
//! partial summary.json, and the CPU of the machine and of the run's processes. At
//! the end it reads the final summary.json and trace.csv (per minute: the RMS of the
//! radial error, the ticks absent).
//!
//! Printed and written to target/bench-soak/: table.md (RSS per process at the start
//! (first sample after 20 s) and at the end, growth, least-squares slope in MB/hour
//! within each generation, restarts made and counted, missed ticks, per-minute
//! tracking error and CPU, a verdict), rss.csv, kills.csv, timeline.csv (the partial
//! summaries, files and CPU), rss.png (VmRSS and RssAnon against time), and the
//! run's own folder run/. docs/soak.md has the figures of a full run.
//!
//! Run: `cargo bench -p pixelstage --bench soak` (about 11 minutes).
//! `SOAK_MIN=1 SOAK_KILL_S=15` is a quick check (about 1.5 minutes);
//! `SOAK_KILL=locator` kills only the locator (a comma-separated list: the order).

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use pixelstage::faults::{processes_of_run, worker_pid};
use pixelstage::report::{register_font, PALETTE};
use pixelstage_interfaces::launch::Launch;

/// The workers of the default launch file.
const WORKERS: [&str; 4] = ["motion", "supervisor", "camera", "locator"];
/// The order they are killed in (`SOAK_KILL=locator,camera` replaces it).
const KILL_ORDER: [&str; 4] = ["locator", "camera", "supervisor", "motion"];
/// Memory sampling period, s.
const SAMPLE_S: f64 = 10.0;
/// Samples younger than this (since the run's start or a process's restart) are
/// start-up, not growth, s.
const WARMUP_S: f64 = 20.0;
/// Growth above this slope is flagged, MB/hour.
const LEAK_MB_PER_H: f64 = 5.0;
/// The per-minute RMS is also given without this long after each kill, s.
const AFTER_KILL_S: f64 = 10.0;
/// No kill later than this before the run's end, s (the replacement must be seen).
const KILL_MARGIN_S: f64 = 10.0;

/// No memory sample this close to the run's end, s (the processes are stopping).
const END_MARGIN_S: f64 = 2.0;

/// KiB per MB (MB here is 2^20 bytes, as /proc's kB are KiB).
const KB_PER_MB: f64 = 1024.0;

/// The default launch file with every process restarted on failure (as
/// `pixelstage::faults` builds its matrix's, without its sink and its shorter
/// acknowledgement timeout: the soak runs the default system).
fn launch_text() -> String {
    let mut t = Launch::DEFAULT_TEXT.to_string();
    for p in WORKERS {
        let entry = format!("name = \"{p}\"\nrole = \"{p}\"");
        assert!(t.contains(&entry), "default launch file without {p}");
        t = t.replacen(&entry, &format!("{entry}\nrestart = \"on-failure\""), 1);
    }
    t
}

/// One memory sample of one process.
#[derive(Debug, Clone)]
struct Sample {
    /// Run time (since the realtime epoch), s.
    t_s: f64,
    name: String,
    pid: u32,
    generation: u64,
    rss_kb: u64,
    anon_kb: u64,
    shmem_kb: u64,
    fds: usize,
}

/// One injected kill.
#[derive(Debug, Clone)]
struct Kill {
    t_s: f64,
    process: &'static str,
    pid: u32,
    generation: u64,
    /// The replacement's pid and generation, and how long after the kill it was seen.
    replacement: Option<(u32, u64, f64)>,
}

/// The partial summary at one sampling time.
#[derive(Debug, Clone, Default)]
struct Partial {
    ticks_run: u64,
    missed_ticks: u64,
    restarts: u64,
    radial_rms_um: f64,
}

/// The machine's CPU over the last sampling interval, % of all its CPUs.
#[derive(Debug, Clone, Copy, Default)]
struct Cpu {
    /// Busy (user, nice, system, irq, softirq).
    busy: f64,
    /// Of which the run's processes (orchestrator and workers).
    run: f64,
    /// Stolen by the hypervisor.
    steal: f64,
}

/// What is sampled of the whole run at one time.
#[derive(Debug, Clone, Default)]
struct Moment {
    t_s: f64,
    /// The run's iceoryx2 files: how many, bytes.
    files: (usize, u64),
    partial: Option<Partial>,
    /// Over the interval that ends here.
    cpu: Option<Cpu>,
}

/// The machine's CPU time so far, jiffies: (busy, steal, total).
type Jiffies = (u64, u64, u64);

fn machine_jiffies() -> Option<Jiffies> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let v: Vec<u64> = s
        .lines()
        .next()?
        .strip_prefix("cpu ")?
        .split_whitespace()
        .take(8)
        .map(|x| x.parse().unwrap_or(0))
        .collect();
    // user nice system idle iowait irq softirq steal
    (v.len() == 8).then(|| (v[0] + v[1] + v[2] + v[5] + v[6], v[7], v.iter().sum()))
}

/// User plus system CPU time of `pid`, jiffies.
fn process_jiffies(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command's closing parenthesis: state is field 3, utime 14, stime 15.
    let rest = &s[s.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// VmRSS, RssAnon, RssShmem of `pid`, kB.
fn mem_kb(pid: u32) -> Option<(u64, u64, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |k: &str| {
        s.lines()
            .find_map(|l| l.strip_prefix(k))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    };
    Some((field("VmRSS:")?, field("RssAnon:")?, field("RssShmem:")?))
}

fn open_fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// The generation the orchestrator started `pid` as (`PIXELSTAGE_GENERATION`).
fn generation_of(pid: u32) -> u64 {
    let env = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
    env.split(|&b| b == 0)
        .find_map(|kv| kv.strip_prefix(&b"PIXELSTAGE_GENERATION="[..]))
        .and_then(|g| std::str::from_utf8(g).ok()?.parse().ok())
        .unwrap_or(0)
}

/// The run's iceoryx2 files: how many, and their bytes.
fn domain_files(run_id: &str) -> (usize, u64) {
    let prefix = pixelstage::domain_prefix(run_id);
    pixelstage::status::domain_files()
        .iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
        })
        .fold((0, 0), |(n, b), p| {
            (n + 1, b + std::fs::metadata(p).map_or(0, |m| m.len()))
        })
}

fn cpu_count() -> usize {
    std::fs::read_to_string("/proc/stat")
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("cpu") && !l.starts_with("cpu "))
        .count()
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

fn read_json(p: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

/// `restarts` of a summary: an array in the final one, a count in the partial one.
fn restart_count(s: &serde_json::Value) -> u64 {
    s["restarts"]
        .as_array()
        .map(|a| a.len() as u64)
        .or_else(|| s["restarts"].as_u64())
        .unwrap_or(0)
}

/// Least-squares slope of `y` against `t` within groups (one intercept per group,
/// one common slope), per s, with its standard error; None with too few points.
fn pooled_slope(groups: &[Vec<(f64, f64)>]) -> Option<(f64, f64)> {
    let (mut sxy, mut sxx, mut n, mut g) = (0.0, 0.0, 0usize, 0usize);
    let mut centred = Vec::new();
    for pts in groups.iter().filter(|p| p.len() >= 2) {
        let m = pts.len() as f64;
        let tm = pts.iter().map(|p| p.0).sum::<f64>() / m;
        let ym = pts.iter().map(|p| p.1).sum::<f64>() / m;
        for &(t, y) in pts {
            sxy += (t - tm) * (y - ym);
            sxx += (t - tm) * (t - tm);
            centred.push((t - tm, y - ym));
        }
        n += pts.len();
        g += 1;
    }
    if sxx <= 0.0 || n < g + 2 {
        return None;
    }
    let b = sxy / sxx;
    let ss: f64 = centred.iter().map(|(t, y)| (y - b * t).powi(2)).sum();
    let se = (ss / (n - g - 1) as f64 / sxx).sqrt();
    Some((b, se))
}

/// Per minute of the run from trace.csv: rows, and the radial error's sum of
/// squares and max, over all rows and without the rows within `AFTER_KILL_S` of a
/// kill.
#[derive(Debug, Clone, Copy, Default)]
struct Minute {
    rows: u64,
    n: u64,
    sum_sq: f64,
    max: f64,
    n_quiet: u64,
    sum_sq_quiet: f64,
    max_quiet: f64,
}

fn per_minute(trace: &Path, kills: &[f64], minutes: u64) -> BTreeMap<u64, Minute> {
    let mut out: BTreeMap<u64, Minute> = BTreeMap::new();
    let Ok(f) = std::fs::File::open(trace) else {
        return out;
    };
    for line in std::io::BufReader::with_capacity(1 << 20, f)
        .lines()
        .skip(1)
        .map_while(Result::ok)
    {
        // t_s,cmd_x,cmd_y,true_x,true_y,meas_x,meas_y,err_x,err_y,u_x,u_y
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 11 {
            continue;
        }
        let Ok(t) = f[0].parse::<f64>() else {
            continue;
        };
        // The last rows, at the run's very end, count in its last minute.
        let minute = ((t / 60.0).max(0.0) as u64).min(minutes - 1);
        let m = out.entry(minute).or_default();
        m.rows += 1;
        let (Ok(ex), Ok(ey)) = (f[7].parse::<f64>(), f[8].parse::<f64>()) else {
            continue;
        };
        let e = ex.hypot(ey);
        if !e.is_finite() {
            continue;
        }
        m.n += 1;
        m.sum_sq += e * e;
        m.max = m.max.max(e);
        if !kills.iter().any(|&k| t >= k && t < k + AFTER_KILL_S) {
            m.n_quiet += 1;
            m.sum_sq_quiet += e * e;
            m.max_quiet = m.max_quiet.max(e);
        }
    }
    out
}

/// The run's time now, s, given the wall-clock instant of its epoch.
fn run_time(epoch: Instant) -> f64 {
    epoch.elapsed().as_secs_f64()
}

/// Wait until trace.csv has rows and estimate the wall-clock instant of the run's
/// time 0 from its last row (trace.csv is flushed every 100 rows, so the last row
/// is at most about 0.1 s old).
fn find_epoch(trace: &Path, child: &mut Child, limit: Duration) -> Option<Instant> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if child.try_wait().ok().flatten().is_some() {
            return None;
        }
        if let Ok(text) = std::fs::read_to_string(trace) {
            let last = text
                .lines()
                .skip(1)
                .filter(|l| l.split(',').count() >= 11)
                .last()
                .and_then(|l| l.split(',').next()?.parse::<f64>().ok());
            if let Some(t) = last {
                let now = Instant::now();
                return now
                    .checked_sub(Duration::from_secs_f64(t.max(0.0)))
                    .or(Some(now));
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

fn mb(kb: u64) -> f64 {
    kb as f64 / KB_PER_MB
}

/// The processes, in the order of the tables and the plot's colours.
const NAMES: [&str; 5] = ["orchestrator", "motion", "supervisor", "camera", "locator"];

/// VmRSS (top) and RssAnon (bottom) of each process against run time, one line
/// per generation, a grey line at each kill.
fn plot_rss(
    file: &Path,
    title: &str,
    samples: &[Sample],
    kills: &[Kill],
    minutes: f64,
) -> Result<(), String> {
    use plotters::prelude::*;
    register_font();
    pixelstage::report::save_png(file, (1100, 950), |root| {
        root.fill(&WHITE).map_err(|x| anyhow::anyhow!("{x}"))?;
        let root = root
            .titled(title, ("sans-serif", 24))
            .map_err(|x| anyhow::anyhow!("{x}"))?;
        let panels = root.split_evenly((2, 1));
        let t1 = minutes;
        type Field = fn(&Sample) -> u64;
        let fields: [(&str, Field, f64); 2] = [
            ("VmRSS (MB)", |s| s.rss_kb, 0.9),
            ("RssAnon (MB)", |s| s.anon_kb, 0.15),
        ];
        for (p, (panel, (y_desc, field, room))) in panels.iter().zip(fields).enumerate() {
            let (lo, hi) = samples
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                    (lo.min(mb(field(s))), hi.max(mb(field(s))))
                });
            let span = (hi - lo).max(1.0);
            // Head room above the lines for the legend (top) and the kills' names.
            let (y0, y1) = ((lo - 0.05 * span).max(0.0), hi + room * span);
            let mut chart = ChartBuilder::on(panel)
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..t1 * 1.02, y0..y1)
                .map_err(|x| anyhow::anyhow!("{x}"))?;
            chart
                .configure_mesh()
                .x_desc("run time (min)")
                .y_desc(y_desc)
                .label_style(("sans-serif", 15))
                .draw()
                .map_err(|x| anyhow::anyhow!("{x}"))?;
            let mark = BLACK.mix(0.55);
            for (i, k) in kills.iter().enumerate() {
                let x = k.t_s / 60.0;
                let a = chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, y0), (x, y1)],
                        mark.stroke_width(2),
                    )))
                    .map_err(|x| anyhow::anyhow!("{x}"))?;
                if i == 0 && p == 0 {
                    a.label("SIGKILL").legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], mark.stroke_width(2))
                    });
                }
                if p == 0 && kills.len() <= 24 {
                    chart
                        .draw_series(std::iter::once(Text::new(
                            format!(" {}", k.process),
                            (x, y1),
                            ("sans-serif", 13).into_font().color(&BLACK),
                        )))
                        .map_err(|x| anyhow::anyhow!("{x}"))?;
                }
            }
            for (i, name) in NAMES.iter().enumerate() {
                let color = PALETTE[i];
                let mut pids: Vec<u32> = Vec::new();
                for s in samples.iter().filter(|s| s.name == *name) {
                    if !pids.contains(&s.pid) {
                        pids.push(s.pid);
                    }
                }
                for (g, pid) in pids.iter().enumerate() {
                    let pts: Vec<(f64, f64)> = samples
                        .iter()
                        .filter(|s| s.pid == *pid && s.name == *name)
                        .map(|s| (s.t_s / 60.0, mb(field(s))))
                        .collect();
                    chart
                        .draw_series(pts.iter().map(|&q| Circle::new(q, 2, color.filled())))
                        .map_err(|x| anyhow::anyhow!("{x}"))?;
                    let a = chart
                        .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                        .map_err(|x| anyhow::anyhow!("{x}"))?;
                    if g == 0 && p == 0 {
                        a.label(*name).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                        });
                    }
                }
            }
            if p == 0 {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperLeft)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 14))
                    .draw()
                    .map_err(|x| anyhow::anyhow!("{x}"))?;
            }
        }
        Ok(())
    })
    .map_err(|x| x.to_string())
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-soak");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("bench folder");
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_pixelstage"));
    let minutes: u64 = std::env::var("SOAK_MIN")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10)
        .clamp(1, 120);
    let kill_s: f64 = std::env::var("SOAK_KILL_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0f64)
        .clamp(5.0, 3600.0);
    let order: Vec<&'static str> = match std::env::var("SOAK_KILL") {
        Ok(v) => v
            .split(',')
            .map(|p| {
                *WORKERS
                    .iter()
                    .find(|w| **w == p.trim())
                    .unwrap_or_else(|| panic!("SOAK_KILL: {p:?} is not one of {WORKERS:?}"))
            })
            .collect(),
        Err(_) => KILL_ORDER.to_vec(),
    };
    assert!(!order.is_empty(), "SOAK_KILL names no process");
    let duration_s = (minutes * 60) as f64;
    let run_id: String = format!(
        "soak{:x}{:x}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() & 0xffff)
    )
    .chars()
    .filter(char::is_ascii_alphanumeric)
    .take(16)
    .collect();
    let launch = root.join("launch.toml");
    std::fs::write(&launch, launch_text()).expect("launch file");
    let out = root.join("run");
    let load_start = loadavg();
    println!(
        "soak: {minutes} min realtime, run {run_id}, a kill every {kill_s} s ({}), load {load_start}",
        order.join(", ")
    );

    let wall0 = Instant::now();
    let mut child = Command::new(&exe)
        .args(["run", "--quiet", "--clock", "realtime", "--duration"])
        .arg(format!("{duration_s}"))
        .args(["--run-id", &run_id, "--launch"])
        .arg(&launch)
        .arg("--out")
        .arg(&out)
        .stdout(std::fs::File::create(root.join("run-stdout.log")).expect("log"))
        .stderr(std::fs::File::create(root.join("run-stderr.log")).expect("log"))
        .spawn()
        .expect("start pixelstage");
    let orch_pid = child.id();
    let up = Instant::now();
    while WORKERS.iter().any(|w| worker_pid(&run_id, w).is_none())
        && up.elapsed() < Duration::from_secs(30)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let epoch = find_epoch(&out.join("trace.csv"), &mut child, Duration::from_secs(60))
        .unwrap_or_else(|| {
            let _ = child.kill();
            panic!(
                "the run did not start: {}",
                std::fs::read_to_string(root.join("run-stderr.log")).unwrap_or_default()
            )
        });
    println!(
        "  started: epoch {:.2} s after spawn",
        epoch.saturating_duration_since(wall0).as_secs_f64()
    );

    let mut samples: Vec<Sample> = Vec::new();
    let mut moments: Vec<Moment> = Vec::new();
    // The machine's and each process's CPU time at the last sample.
    let mut cpu_prev: Option<(Jiffies, HashMap<u32, u64>)> = None;
    let mut kills: Vec<Kill> = Vec::new();
    // When each pid was first seen, run time (its generation's start).
    let mut born: HashMap<u32, f64> = HashMap::new();
    for (pid, _) in processes_of_run(&run_id) {
        born.insert(pid, 0.0);
    }
    born.insert(orch_pid, 0.0);
    let mut next_sample = 0.0;
    let mut next_kill = kill_s;
    let deadline = wall0 + Duration::from_secs_f64(duration_s + 180.0);
    let mut timed_out = false;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break Some(st);
        }
        if Instant::now() > deadline {
            timed_out = true;
            let _ = child.kill();
            break child.wait().ok();
        }
        let now = run_time(epoch);
        // Not in the last seconds: the run is stopping its processes then.
        if now >= next_sample && now < duration_s - END_MARGIN_S {
            next_sample += SAMPLE_S;
            let mut procs: Vec<(u32, String)> = vec![(orch_pid, "orchestrator".to_string())];
            procs.extend(processes_of_run(&run_id));
            let machine = machine_jiffies();
            let jiffies: HashMap<u32, u64> = procs
                .iter()
                .filter_map(|(p, _)| Some((*p, process_jiffies(*p)?)))
                .collect();
            let mut moment = Moment {
                t_s: now,
                files: domain_files(&run_id),
                ..Moment::default()
            };
            if let (Some(m1), Some((m0, j0))) = (machine, &cpu_prev) {
                let total = m1.2.saturating_sub(m0.2).max(1) as f64;
                // The run's processes that lived through the whole interval.
                let run: u64 = jiffies
                    .iter()
                    .filter_map(|(p, j)| Some(j.saturating_sub(*j0.get(p)?)))
                    .sum();
                moment.cpu = Some(Cpu {
                    busy: m1.0.saturating_sub(m0.0) as f64 / total * 100.0,
                    run: run as f64 / total * 100.0,
                    steal: m1.1.saturating_sub(m0.1) as f64 / total * 100.0,
                });
            }
            if let Some(m) = machine {
                cpu_prev = Some((m, jiffies));
            }
            for (pid, name) in procs {
                let Some((rss_kb, anon_kb, shmem_kb)) = mem_kb(pid) else {
                    continue;
                };
                born.entry(pid).or_insert(now);
                samples.push(Sample {
                    t_s: now,
                    generation: if name == "orchestrator" {
                        0
                    } else {
                        generation_of(pid)
                    },
                    name,
                    pid,
                    rss_kb,
                    anon_kb,
                    shmem_kb,
                    fds: open_fds(pid),
                });
            }
            if let Some(s) = read_json(&out.join("summary.json")) {
                moment.partial = Some(Partial {
                    ticks_run: s["ticks_run"].as_u64().unwrap_or(0),
                    missed_ticks: s["missed_ticks"].as_u64().unwrap_or(0),
                    restarts: restart_count(&s),
                    radial_rms_um: s["tracking_error_um"]["radial"]["rms_um"]
                        .as_f64()
                        .unwrap_or(f64::NAN),
                });
            }
            moments.push(moment);
        }
        if now >= next_kill {
            next_kill += kill_s;
            if now + KILL_MARGIN_S < duration_s {
                let process = order[kills.len() % order.len()];
                if let Some(pid) = worker_pid(&run_id, process) {
                    let generation = generation_of(pid);
                    // SAFETY: kill has no memory preconditions; pid is the run's.
                    unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
                    let t_s = run_time(epoch);
                    let seen = Instant::now();
                    let mut replacement = None;
                    while seen.elapsed() < Duration::from_secs(10) {
                        if let Some(p) = worker_pid(&run_id, process).filter(|&p| p != pid) {
                            let after = seen.elapsed().as_secs_f64();
                            born.insert(p, t_s + after);
                            replacement = Some((p, generation_of(p), after));
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    println!(
                        "  {t_s:7.1} s: SIGKILL {process} (pid {pid}, generation {generation}); replacement {}",
                        replacement.map_or("not seen within 10 s".to_string(), |(p, g, a)| {
                            format!("pid {p}, generation {g}, seen after {:.0} ms", a * 1e3)
                        })
                    );
                    kills.push(Kill {
                        t_s,
                        process,
                        pid,
                        generation,
                        replacement,
                    });
                } else {
                    println!("  {now:7.1} s: {process} not running, no kill");
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let wall_s = wall0.elapsed().as_secs_f64();
    let load_end = loadavg();
    // What the run left: its processes and iceoryx2 files, once they had 5 s to go.
    let gone = Instant::now();
    let left = || processes_of_run(&run_id).len() + domain_files(&run_id).0;
    while left() > 0 && gone.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let leftovers = left();

    // --- The records.
    let mut csv = String::from("t_s,process,pid,generation,vmrss_kb,rssanon_kb,rssshmem_kb,fds\n");
    for s in &samples {
        let _ = writeln!(
            csv,
            "{:.1},{},{},{},{},{},{},{}",
            s.t_s, s.name, s.pid, s.generation, s.rss_kb, s.anon_kb, s.shmem_kb, s.fds
        );
    }
    std::fs::write(root.join("rss.csv"), csv).expect("rss.csv");
    let mut kcsv = String::from(
        "t_s,process,pid,generation,replacement_pid,replacement_generation,replacement_seen_ms\n",
    );
    for k in &kills {
        let (rp, rg, ra) = k.replacement.map_or(
            (String::new(), String::new(), String::new()),
            |(p, g, a)| (p.to_string(), g.to_string(), format!("{:.0}", a * 1e3)),
        );
        let _ = writeln!(
            kcsv,
            "{:.2},{},{},{},{rp},{rg},{ra}",
            k.t_s, k.process, k.pid, k.generation
        );
    }
    std::fs::write(root.join("kills.csv"), kcsv).expect("kills.csv");
    let mut tcsv = String::from(
        "t_s,ticks_run,missed_ticks,restarts,radial_rms_um,iceoryx2_files,iceoryx2_bytes,cpu_busy_pct,cpu_run_pct,cpu_steal_pct\n",
    );
    for m in &moments {
        let p = m.partial.clone().unwrap_or_default();
        let c = m.cpu.map_or(String::from(",,"), |c| {
            format!("{:.1},{:.1},{:.1}", c.busy, c.run, c.steal)
        });
        let _ = writeln!(
            tcsv,
            "{:.1},{},{},{},{:.3},{},{},{c}",
            m.t_s, p.ticks_run, p.missed_ticks, p.restarts, p.radial_rms_um, m.files.0, m.files.1
        );
    }
    std::fs::write(root.join("timeline.csv"), tcsv).expect("timeline.csv");

    // --- The final summary.
    let summary = read_json(&out.join("summary.json"));
    let sget = |k: &str| {
        summary
            .as_ref()
            .map_or(serde_json::Value::Null, |s| s[k].clone())
    };
    let run_status = sget("status").as_str().unwrap_or("no summary").to_string();
    let partial = sget("partial").as_bool().unwrap_or(false);
    let counted = summary.as_ref().map_or(0, restart_count);
    let missed = sget("missed_ticks").as_u64().unwrap_or(0);
    let ticks_run = sget("ticks_run").as_u64().unwrap_or(0);
    let dropped = sget("telemetry_dropped").as_u64().unwrap_or(0);
    let bad_map = sget("bad_messages");
    let bad: u64 = bad_map
        .as_object()
        .map_or(0, |o| o.values().filter_map(|v| v.as_u64()).sum());
    let radial = sget("tracking_error_um")["radial"].clone();
    let jitter = sget("tick_jitter");
    // Restarts the bench did not cause (the heartbeat watchdog's, a replacement
    // that died): every kill of ours is an exit by SIGKILL and nothing more.
    let other_restarts: Vec<String> = sget("restarts")
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|r| r["exit"].as_str() != Some("exited with signal: 9 (SIGKILL)"))
                .map(|r| {
                    format!(
                        "{} ({})",
                        r["process"].as_str().unwrap_or("?"),
                        r["exit"].as_str().unwrap_or("?")
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let restart_list: Vec<String> = sget("restarts")
        .as_array()
        .map(|a| {
            a.iter()
                .map(|r| {
                    format!(
                        "{} gen {} ({}), replaced after {:.0} ms",
                        r["process"].as_str().unwrap_or("?"),
                        r["generation"],
                        r["exit"].as_str().unwrap_or("?"),
                        r["restarted_mono_ns"]
                            .as_u64()
                            .unwrap_or(0)
                            .saturating_sub(r["detected_mono_ns"].as_u64().unwrap_or(0))
                            as f64
                            * 1e-6
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let kill_times: Vec<f64> = kills.iter().map(|k| k.t_s).collect();
    let minutes_stats = per_minute(&out.join("trace.csv"), &kill_times, minutes);
    let trace_rows: u64 = minutes_stats.values().map(|m| m.rows).sum();

    // --- Memory per process.
    let mut table = String::new();
    let _ = writeln!(
        table,
        "Soak: {minutes} min realtime run of the default launch file (every process `restart = \"on-failure\"`), a SIGKILL every {kill_s} s ({} in turn), memory sampled every {SAMPLE_S} s.\n",
        order.join(", ")
    );
    let _ = writeln!(
        table,
        "Run {run_id}: status {run_status}{}, exit {}, wall {wall_s:.0} s, load average {load_start} at the start and {load_end} at the end{}.\n",
        if partial { " (partial summary)" } else { "" },
        status.map_or("-".to_string(), |s| s.to_string()),
        if timed_out { ", TIMED OUT and killed" } else { "" }
    );
    let _ = writeln!(
        table,
        "| process | generations | RSS start (first sample after {WARMUP_S} s) | RSS end | growth | slope within generations | RssAnon start / end | anon slope | fds start / end |\n|---|---|---|---|---|---|---|---|---|"
    );
    // The orchestrator's plot rows (record::Recorder keeps one tick in
    // total/20 000): a bounded store that fills evenly over the run.
    let rows_bound_mb =
        20_000.0 * std::mem::size_of::<pixelstage::record::Row>() as f64 / 1048576.0;
    let rows_mb_h = rows_bound_mb / duration_s * 3600.0;
    let mut verdicts: Vec<String> = Vec::new();
    let mut gen_table = String::from(
        "| process | generation | pid | from | to | samples after warm-up | RSS first / last | slope |\n|---|---|---|---|---|---|---|---|\n",
    );
    for name in NAMES {
        let mine: Vec<&Sample> = samples.iter().filter(|s| s.name == name).collect();
        if mine.is_empty() {
            let _ = writeln!(table, "| {name} | no samples | | | | | | | |");
            verdicts.push(format!("{name}: NO SAMPLES"));
            continue;
        }
        let warm: Vec<&&Sample> = mine.iter().filter(|s| s.t_s >= WARMUP_S).collect();
        let first = warm.first().copied().unwrap_or(&mine[0]);
        let last = mine[mine.len() - 1];
        // One group per pid (generation), samples at least WARMUP_S after it began.
        let mut pids: Vec<u32> = Vec::new();
        for s in &mine {
            if !pids.contains(&s.pid) {
                pids.push(s.pid);
            }
        }
        let mut rss_groups = Vec::new();
        let mut anon_groups = Vec::new();
        for &pid in &pids {
            let b = born.get(&pid).copied().unwrap_or(0.0);
            let g: Vec<&&Sample> = mine
                .iter()
                .filter(|s| s.pid == pid && s.t_s - b >= WARMUP_S)
                .collect();
            let all: Vec<&&Sample> = mine.iter().filter(|s| s.pid == pid).collect();
            let rss: Vec<(f64, f64)> = g.iter().map(|s| (s.t_s, mb(s.rss_kb))).collect();
            let slope = pooled_slope(std::slice::from_ref(&rss))
                .map_or("-".to_string(), |(b, se)| {
                    format!("{:+.2} ± {:.2} MB/h", b * 3600.0, se * 3600.0)
                });
            let _ = writeln!(
                gen_table,
                "| {name} | {} | {pid} | {:.0} s | {:.0} s | {} | {} | {slope} |",
                all[0].generation,
                b,
                all[all.len() - 1].t_s,
                g.len(),
                g.first().map_or("-".to_string(), |f| format!(
                    "{:.2} / {:.2} MB",
                    mb(f.rss_kb),
                    mb(g[g.len() - 1].rss_kb)
                )),
            );
            anon_groups.push(g.iter().map(|s| (s.t_s, mb(s.anon_kb))).collect::<Vec<_>>());
            rss_groups.push(rss);
        }
        let slope = pooled_slope(&rss_groups);
        let anon = pooled_slope(&anon_groups);
        let fmt = |s: Option<(f64, f64)>| {
            s.map_or("-".to_string(), |(b, se)| {
                format!("{:+.2} ± {:.2} MB/h", b * 3600.0, se * 3600.0)
            })
        };
        let _ = writeln!(
            table,
            "| {name} | {} | {:.2} MB | {:.2} MB | {:+.2} MB | {} | {:.2} / {:.2} MB | {} | {} / {} |",
            pids.len(),
            mb(first.rss_kb),
            mb(last.rss_kb),
            mb(last.rss_kb) - mb(first.rss_kb),
            fmt(slope),
            mb(first.anon_kb),
            mb(last.anon_kb),
            fmt(anon),
            first.fds,
            last.fds
        );
        let rows = if name == "orchestrator" {
            format!(
                ", of which the bounded plot rows {rows_mb_h:+.2} MB/h, the rest {:+.2} MB/h",
                slope.map_or(f64::NAN, |(b, _)| b * 3600.0 - rows_mb_h)
            )
        } else {
            String::new()
        };
        // Where the growth is: private memory (RssAnon) or shared memory touched.
        let anon_note = match anon {
            Some((a, _)) if a * 3600.0 <= LEAK_MB_PER_H => format!(
                "; RssAnon {:+.2} MB/h, so the growth is shared or file memory touched",
                a * 3600.0
            ),
            Some((a, _)) => format!("; RssAnon {:+.2} MB/h", a * 3600.0),
            None => String::new(),
        };
        match slope {
            Some((b, se)) if b * 3600.0 > LEAK_MB_PER_H => verdicts.push(format!(
                "{name}: GROWS {:+.2} ± {:.2} MB/h, above the {LEAK_MB_PER_H} MB/h threshold{rows}{anon_note}",
                b * 3600.0,
                se * 3600.0
            )),
            Some((b, se)) => verdicts.push(format!(
                "{name}: no growth above {LEAK_MB_PER_H} MB/h ({:+.2} ± {:.2} MB/h{rows})",
                b * 3600.0,
                se * 3600.0
            )),
            None => verdicts.push(format!("{name}: too few samples for a slope")),
        }
    }
    let _ = writeln!(
        table,
        "\nSlopes are least-squares fits (± standard error) over the samples taken at least {WARMUP_S} s after the run's start or the process's restart, one intercept per generation and a common slope (a restarted process starts over). MB = 2^20 bytes. RSS includes the shared memory the process has touched (RssShmem).\n"
    );
    let _ = writeln!(
        table,
        "The orchestrator keeps at most 20 000 rows of {} bytes for its plots ({rows_bound_mb:.2} MB) whatever the run's length, spread evenly over the run: {rows_mb_h:+.2} MB/h of its slope in a run of {minutes} min is that bounded store.\n",
        std::mem::size_of::<pixelstage::record::Row>()
    );
    let _ = writeln!(table, "Per generation:\n\n{gen_table}");
    let f0 = moments
        .iter()
        .find(|m| m.t_s >= WARMUP_S)
        .or(moments.first());
    if let (Some(a), Some(b)) = (f0, moments.last()) {
        let (lo, hi) = moments.iter().fold((usize::MAX, 0), |(lo, hi), m| {
            (lo.min(m.files.0), hi.max(m.files.0))
        });
        let _ = writeln!(
            table,
            "iceoryx2 files of the run: {} ({:.2} MB) at {:.0} s, {} ({:.2} MB) at {:.0} s, {lo}-{hi} over the run; {leftovers} processes and files left 5 s after the end.\n",
            a.files.0,
            a.files.1 as f64 / 1048576.0,
            a.t_s,
            b.files.0,
            b.files.1 as f64 / 1048576.0,
            b.t_s
        );
    }

    // --- Restarts and ticks.
    let replaced = kills.iter().filter(|k| k.replacement.is_some()).count();
    let _ = writeln!(
        table,
        "Restarts: {} kills made, {replaced} replacements seen, {counted} restarts counted in summary.json.\n",
        kills.len()
    );
    for k in &kills {
        let _ = writeln!(
            table,
            "- {:.1} s: {} pid {} (generation {}) -> {}",
            k.t_s,
            k.process,
            k.pid,
            k.generation,
            k.replacement
                .map_or("no replacement seen".to_string(), |(p, g, a)| format!(
                    "pid {p} (generation {g}) seen after {:.0} ms",
                    a * 1e3
                ))
        );
    }
    if !restart_list.is_empty() {
        let _ = writeln!(table, "\nsummary.json's restarts:\n");
        for r in &restart_list {
            let _ = writeln!(table, "- {r}");
        }
    }
    let expected_ticks = (duration_s * 1000.0) as u64;
    let _ = writeln!(
        table,
        "\nTicks: {ticks_run} recorded of about {expected_ticks} (trace.csv rows: {trace_rows}, so {} ticks absent: coasted through, motion restarts, lost); missed_ticks {missed} (summary.json); telemetry rows lost {dropped}; messages dropped by the checks {bad} {}; tick lateness (summary.json) {}.",
        expected_ticks.saturating_sub(trace_rows),
        if bad > 0 { bad_map.to_string() } else { String::new() },
        if jitter.is_null() {
            "-".to_string()
        } else {
            format!(
                "p50 {:.0} us, p99 {:.0} us, max {:.0} us",
                jitter["p50_us"].as_f64().unwrap_or(f64::NAN),
                jitter["p99_us"].as_f64().unwrap_or(f64::NAN),
                jitter["max_us"].as_f64().unwrap_or(f64::NAN)
            )
        }
    );
    if jitter["max_us"].as_f64().unwrap_or(0.0) > 1e6 {
        let _ = writeln!(
            table,
            "\nThe lateness's max is over a second: a restarted motion process's first tick is due at tick 0 (`Worker::first_due`), so its lateness is measured from the run's epoch, about the time of the restart."
        );
    }
    {
        let partials: Vec<(f64, u64)> = moments
            .iter()
            .filter_map(|m| Some((m.t_s, m.partial.as_ref()?.missed_ticks)))
            .collect();
        let steps: Vec<String> = partials
            .windows(2)
            .filter(|w| w[1].1 < w[0].1)
            .map(|w| {
                format!(
                    "{} at {:.0} s to {} at {:.0} s",
                    w[0].1, w[0].0, w[1].1, w[1].0
                )
            })
            .collect();
        if !steps.is_empty() {
            let _ = writeln!(
                table,
                "\nThe partial summary's missed_ticks went back during the run ({}): the count is motion's own and starts over with each motion generation, so the final figure covers the last motion generation only.",
                steps.join("; ")
            );
        }
    }
    let _ = writeln!(
        table,
        "\nRadial tracking error of the whole run (summary.json): RMS {:.3} um, max {:.1} um.\n",
        radial["rms_um"].as_f64().unwrap_or(f64::NAN),
        radial["max_um"].as_f64().unwrap_or(f64::NAN)
    );

    // --- Per minute.
    let _ = writeln!(
        table,
        "| minute | kills in it | trace rows | ticks absent | radial RMS | radial max | RMS without {AFTER_KILL_S} s after each kill | max without | machine CPU busy | of it the run | steal |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let mut rms_quiet: Vec<f64> = Vec::new();
    for (&m, s) in &minutes_stats {
        let (a, b) = (m as f64 * 60.0, m as f64 * 60.0 + 60.0);
        let in_it: Vec<&str> = kills
            .iter()
            .filter(|k| k.t_s >= a && k.t_s < b)
            .map(|k| k.process)
            .collect();
        // A minute of 1 ms ticks.
        let expected = 60_000u64;
        let rms = |ss: f64, n: u64| {
            if n > 0 {
                (ss / n as f64).sqrt()
            } else {
                f64::NAN
            }
        };
        let q = rms(s.sum_sq_quiet, s.n_quiet);
        if m > 0 {
            rms_quiet.push(q);
        }
        // The sampling intervals that end within the minute.
        let cpus: Vec<Cpu> = moments
            .iter()
            .filter(|x| x.t_s > a && x.t_s <= b)
            .filter_map(|x| x.cpu)
            .collect();
        let avg = |f: fn(&Cpu) -> f64| {
            if cpus.is_empty() {
                "-".to_string()
            } else {
                format!(
                    "{:.0} %",
                    cpus.iter().map(f).sum::<f64>() / cpus.len() as f64
                )
            }
        };
        let _ = writeln!(
            table,
            "| {m} | {} | {} | {} | {:.3} um | {:.1} um | {q:.3} um | {:.1} um | {} | {} | {} |",
            if in_it.is_empty() {
                "-".to_string()
            } else {
                in_it.join(", ")
            },
            s.rows,
            expected.saturating_sub(s.rows),
            rms(s.sum_sq, s.n),
            s.max,
            s.max_quiet,
            avg(|c| c.busy),
            avg(|c| c.run),
            avg(|c| c.steal)
        );
    }
    let _ = writeln!(
        table,
        "\nMinute 0 holds the default path itself (the 2 mm square, about 8.4 s from 0.2 s); after it the stage holds the path's end point. Ticks absent: ticks of the minute with no row in trace.csv (the servo loop coasted through them, a motion restart, or lost telemetry). CPU: % of all the machine's {} CPUs from /proc/stat, the run's processes' share from their /proc/PID/stat (the rest is other work on the machine).\n",
        cpu_count()
    );

    // --- Verdict.
    if kills.len() as u64 != counted {
        verdicts.push(format!(
            "restarts: {} kills made but {counted} counted in the summary{}",
            kills.len(),
            if other_restarts.is_empty() {
                String::new()
            } else {
                format!(", not by the bench: {}", other_restarts.join("; "))
            }
        ));
    } else {
        verdicts.push(format!("restarts: {counted} made and counted"));
    }
    if run_status != "completed" || timed_out {
        verdicts.push(format!("run: status {run_status}, NOT COMPLETED"));
    }
    if leftovers > 0 {
        verdicts.push(format!("{leftovers} LEFTOVERS"));
    }
    if dropped > 0 {
        verdicts.push(format!("{dropped} telemetry rows LOST"));
    }
    if rms_quiet.len() >= 2 {
        let lo = rms_quiet.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rms_quiet.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        verdicts.push(format!(
            "per-minute RMS from minute 1 on without the {AFTER_KILL_S} s after each kill: {lo:.3}-{hi:.3} um"
        ));
    }
    let _ = writeln!(table, "Verdict: {}.", verdicts.join("; "));

    // --- The plot.
    if let Err(e) = plot_rss(
        &root.join("rss.png"),
        &format!(
            "Soak: memory per process ({minutes} min realtime, a SIGKILL every {kill_s} s; a line per generation)"
        ),
        &samples,
        &kills,
        minutes as f64,
    ) {
        eprintln!("rss.png: {e}");
    }

    std::fs::write(root.join("table.md"), &table).expect("table.md");
    println!("{table}");
    println!("written: {}", root.display());
}
