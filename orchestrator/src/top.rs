//! `pixelstage top [--run-id ID]`: a live terminal view of a running system,
//! attached from any terminal to the run's iceoryx2 domain like `status`: its
//! processes (generation, restarts, rate, latency percentiles from their
//! heartbeats), the servo loop's counters and watchdog state, and live plots of
//! the tracking error and of the commanded and measured positions. Keys: p or
//! space pauses the view, n switches to the next run going, q or Esc quits.
//!
//! It only subscribes: the run's processes do not know it is there, and a
//! lockstep run is not slowed by it beyond the CPU it takes (bench `top`).

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _, Result};
use pixelstage_interfaces::ipc::{self, Sub, Svc};
use pixelstage_interfaces::msg::{from_field, Heartbeat, Telemetry};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize as _};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Cell, Chart, Dataset, GraphType, Paragraph, Row, Table};
use ratatui::Frame;

use crate::status::{self, ProcessStatus};

/// The nice value top runs at where SCHED_IDLE is refused.
pub const NICE: i32 = 19;

/// `pixelstage top`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct TopArgs {
    /// The run to attach to; default: the first one going (n switches).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Screen refreshes per second (1 to 60).
    #[arg(long, default_value_t = 10.0, value_parser = parse_hz)]
    pub hz: f64,
    /// Simulated seconds the plots show (0.5 to 600).
    #[arg(long, default_value_t = 10.0, value_parser = parse_window)]
    pub window_s: f64,
    /// On quitting, write how often the screen was refreshed (JSON) to this file;
    /// default: none.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
}

fn bounded(s: &str, lo: f64, hi: f64, unit: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(lo..=hi).contains(&v) {
        return Err(format!("{v} {unit}: must be within {lo} to {hi} {unit}"));
    }
    Ok(v)
}

fn parse_hz(s: &str) -> Result<f64, String> {
    bounded(s, 1.0, 60.0, "Hz")
}

fn parse_window(s: &str) -> Result<f64, String> {
    bounded(s, 0.5, 600.0, "s")
}

/// One telemetry sample as the plots keep it.
#[derive(Debug, Clone, Copy)]
struct Point {
    /// Its place in the run's telemetry since top attached (for a thinning that
    /// keeps the same points from one refresh to the next).
    seq: u64,
    t_s: f64,
    /// Tracking error: commanded - true (simulation) or commanded - measured, um.
    err: [f64; 2],
    cmd: [f64; 2],
    meas: [f64; 2],
}

/// The ports on one run and what they brought.
struct Attached {
    run_id: String,
    // Kept for the life of the ports.
    _node: iceoryx2::node::Node<Svc>,
    telemetry: Sub<Telemetry>,
    heartbeats: Sub<Heartbeat>,
    points: VecDeque<Point>,
    latest: Option<Telemetry>,
    beats: BTreeMap<String, Heartbeat>,
    processes: Vec<ProcessStatus>,
    /// Each process's scheduling policy (by pid), listed with the processes.
    scheds: BTreeMap<i64, (String, bool)>,
    listed_at: Instant,
    /// Telemetry arrivals of the last second (wall clock), for its rate.
    arrivals: VecDeque<(Instant, u64)>,
    /// The error is against the true position (a simulation) or the measured one.
    against_truth: bool,
    alive: bool,
    received: u64,
    /// The plots' axes, kept from one refresh to the next.
    axes: Axes,
}

/// Most telemetry points kept for the plots (a lockstep run at 10x real time
/// delivers 10 kHz).
const MAX_POINTS: usize = 600_000;

impl Attached {
    fn new(run_id: &str) -> Result<Self> {
        let node = ipc::node(run_id, "top")?;
        let telemetry = ipc::attach::<Telemetry>(&node, run_id)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("subscribe to the telemetry of run {run_id}: {e:?}"))?;
        let heartbeats = ipc::attach::<Heartbeat>(&node, run_id)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("subscribe to the heartbeats of run {run_id}: {e:?}"))?;
        let mut a = Self {
            run_id: run_id.to_string(),
            _node: node,
            telemetry,
            heartbeats,
            points: VecDeque::new(),
            latest: None,
            beats: BTreeMap::new(),
            processes: Vec::new(),
            scheds: BTreeMap::new(),
            listed_at: Instant::now(),
            arrivals: VecDeque::new(),
            against_truth: true,
            alive: true,
            received: 0,
            axes: Axes::default(),
        };
        a.list();
        Ok(a)
    }

    /// Take what arrived; forget points older than `window_s` before the newest.
    fn drain(&mut self, window_s: f64, keep: bool) -> Result<()> {
        if !keep {
            // Paused: taken and dropped, so that the publishers' samples come back
            // to them a few at a time rather than all at once on resuming.
            while self
                .telemetry
                .receive()
                .map_err(|e| anyhow!("receive telemetry: {e:?}"))?
                .is_some()
            {}
            while self
                .heartbeats
                .receive()
                .map_err(|e| anyhow!("receive heartbeats: {e:?}"))?
                .is_some()
            {}
            return Ok(());
        }
        let mut n = 0u64;
        while let Some(s) = self
            .telemetry
            .receive()
            .map_err(|e| anyhow!("receive telemetry: {e:?}"))?
        {
            let t = *s;
            n += 1;
            let truth = [t.true_x_um, t.true_y_um];
            let meas = [t.meas_x_um, t.meas_y_um];
            let against_truth = truth.iter().all(|v| v.is_finite());
            self.against_truth = against_truth;
            let other = if against_truth { truth } else { meas };
            self.received += 1;
            self.points.push_back(Point {
                seq: self.received,
                t_s: t.stamp.t_ns as f64 * 1e-9,
                err: [t.cmd_x_um - other[0], t.cmd_y_um - other[1]],
                cmd: [t.cmd_x_um, t.cmd_y_um],
                meas,
            });
            self.latest = Some(t);
        }
        // A restarted motion process starts its time again: keep only the newest.
        if let Some(newest) = self.points.back().map(|p| p.t_s) {
            while self
                .points
                .front()
                .is_some_and(|p| p.t_s < newest - window_s || p.t_s > newest)
                || self.points.len() > MAX_POINTS
            {
                self.points.pop_front();
            }
        }
        while let Some(h) = self
            .heartbeats
            .receive()
            .map_err(|e| anyhow!("receive heartbeats: {e:?}"))?
        {
            let key = format!("{}-{}", from_field(&h.name), h.stamp.generation);
            self.beats.insert(key, *h);
        }
        let now = Instant::now();
        self.arrivals.push_back((now, n));
        while self
            .arrivals
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.arrivals.pop_front();
        }
        if now.duration_since(self.listed_at) >= Duration::from_secs(1) {
            self.list();
        }
        Ok(())
    }

    /// The run's processes (its observers left out), their scheduling, and
    /// whether any is alive: once a second.
    fn list(&mut self) {
        self.processes = status::processes(&self.run_id).unwrap_or_default();
        self.processes.retain(|p| !status::is_observer(&p.name));
        self.scheds = self
            .processes
            .iter()
            .map(|p| (p.pid, sched_of(p.pid)))
            .collect();
        self.alive = self.processes.iter().any(|p| p.state == "alive");
        self.listed_at = Instant::now();
    }

    fn telemetry_hz(&self) -> f64 {
        let (Some(first), Some(last)) = (self.arrivals.front(), self.arrivals.back()) else {
            return 0.0;
        };
        let span = last.0.duration_since(first.0).as_secs_f64();
        let n: u64 = self.arrivals.iter().skip(1).map(|a| a.1).sum();
        if span > 0.05 {
            n as f64 / span
        } else {
            0.0
        }
    }
}

/// What the screen shows besides the run.
struct View {
    paused: bool,
    frames: u64,
    started: Instant,
    /// Refreshes in the last second.
    drawn: VecDeque<Instant>,
    message: String,
    window_s: f64,
}

impl View {
    fn refresh_hz(&self) -> f64 {
        match (self.drawn.front(), self.drawn.back()) {
            (Some(a), Some(b)) if self.drawn.len() > 1 => {
                (self.drawn.len() - 1) as f64 / b.duration_since(*a).as_secs_f64().max(1e-6)
            }
            _ => 0.0,
        }
    }
}

/// A process's scheduling policy and priority, as `top` shows it.
fn sched_of(pid: i64) -> (String, bool) {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return ("?".into(), false);
    };
    // SAFETY: queries of another process's scheduling, with a valid out-parameter.
    let policy = unsafe { libc::sched_getscheduler(pid) };
    let mut param = libc::sched_param { sched_priority: 0 };
    let prio = if unsafe { libc::sched_getparam(pid, &mut param) } == 0 {
        param.sched_priority
    } else {
        0
    };
    match policy {
        libc::SCHED_FIFO => (format!("FIFO {prio}"), true),
        libc::SCHED_RR => (format!("RR {prio}"), true),
        libc::SCHED_OTHER => ("other".into(), false),
        libc::SCHED_BATCH => ("batch".into(), false),
        libc::SCHED_IDLE => ("idle".into(), false),
        _ => ("?".into(), false),
    }
}

fn watchdog_name(w: u64) -> (&'static str, Color) {
    match w {
        0 => ("acting on measurements", Color::Green),
        1 => ("predicting (no fresh measurement)", Color::Yellow),
        2 => ("HOLDING on the encoders", Color::Red),
        _ => ("unknown", Color::Magenta),
    }
}

/// The plots' axes, kept from one refresh to the next: a refresh then changes
/// only the cells where points came or went, and each changed cell costs the
/// terminal (and the kernel's tty layer, at ordinary priority) work.
#[derive(Debug, Default, Clone, Copy)]
struct Axes {
    err: Option<[f64; 2]>,
    x: Option<[f64; 2]>,
    y: Option<[f64; 2]>,
}

/// The smallest step of the 1-2-5 series that is at least `v` (> 0).
fn nice_step(v: f64) -> f64 {
    let v = v.max(1e-9);
    let e = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * e)
        .find(|s| *s >= v * (1.0 - 1e-12))
        .unwrap_or(10.0 * e)
}

fn extent(vals: impl Iterator<Item = f64>) -> Option<[f64; 2]> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    lo.is_finite().then_some([lo, hi])
}

/// Bounds for the data: `prev` while it holds them and they fill at least a
/// quarter of it, else new ones on a 1-2-5 grid, half a step of margin each side.
fn sticky(prev: Option<[f64; 2]>, vals: impl Iterator<Item = f64>) -> [f64; 2] {
    let Some([lo, hi]) = extent(vals) else {
        return prev.unwrap_or([-1.0, 1.0]);
    };
    if let Some([a, b]) = prev {
        if a <= lo && hi <= b && hi - lo >= 0.25 * (b - a) {
            return [a, b];
        }
    }
    let span = (hi - lo).max(1e-3 * lo.abs().max(hi.abs())).max(1e-3);
    let q = nice_step(span / 5.0);
    [
        ((lo - 0.5 * q) / q).floor() * q,
        ((hi + 0.5 * q) / q).ceil() * q,
    ]
}

/// The time axis: `window` wide, moved on in quarters of it, so that between
/// moves new points only add to its right end.
fn sweep(newest: f64, window: f64) -> [f64; 2] {
    let step = window / 4.0;
    let right = ((newest / step).floor() + 1.0) * step;
    [right - window, right]
}

/// The lowest and the highest of `value` in each `bin`-wide slice of time from
/// `from` on: a plot of them shows every excursion, and the slices (fixed in
/// time) keep their points from one refresh to the next but for the newest.
fn envelope(
    points: &VecDeque<Point>,
    from: f64,
    bin: f64,
    value: impl Fn(&Point) -> f64,
) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut cur: Option<(i64, f64, f64)> = None;
    let flush = |c: (i64, f64, f64), out: &mut Vec<(f64, f64)>| {
        let t = c.0 as f64 * bin;
        out.push((t, c.1));
        if c.2 != c.1 {
            out.push((t, c.2));
        }
    };
    for p in points.iter().filter(|p| p.t_s >= from) {
        let v = value(p);
        if !v.is_finite() {
            continue;
        }
        let k = (p.t_s / bin).floor() as i64;
        cur = match cur {
            Some(c) if c.0 == k => Some((k, c.1.min(v), c.2.max(v))),
            Some(c) => {
                flush(c, &mut out);
                Some((k, v, v))
            }
            None => Some((k, v, v)),
        };
    }
    if let Some(c) = cur {
        flush(c, &mut out);
    }
    out
}

/// About `max` of the points: those whose place in the telemetry is a multiple
/// of a power of two, so that the same ones are kept from refresh to refresh.
fn thin(points: &VecDeque<Point>, max: usize) -> impl Iterator<Item = &Point> {
    let every = (points.len() / max.max(1) + 1).next_power_of_two() as u64;
    points.iter().filter(move |p| p.seq % every == 0)
}

fn fmt_num(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

fn draw(f: &mut Frame, run: Option<&mut Attached>, runs: &[String], view: &View) {
    let nproc = run.as_deref().map_or(1, |r| r.processes.len()).clamp(1, 16) as u16;
    let [head, procs, counters, plots, foot] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(nproc + 3),
        Constraint::Length(5),
        Constraint::Min(8),
        Constraint::Length(1),
    ])
    .areas(f.area());
    let index = run
        .as_deref()
        .and_then(|r| runs.iter().position(|x| *x == r.run_id))
        .map_or(String::new(), |i| format!(" ({} of {})", i + 1, runs.len()));
    let mut title = vec![
        Span::styled("pixelstage top", Style::new().add_modifier(Modifier::BOLD)),
        Span::raw(match run.as_deref() {
            Some(r) => format!("  run {}{index}", r.run_id),
            None => "  no run going: waiting for one".to_string(),
        }),
    ];
    if let Some(t) = run.as_deref().and_then(|r| r.latest) {
        title.push(Span::raw(format!(
            "  t = {:.3} s",
            t.stamp.t_ns as f64 * 1e-9
        )));
    }
    if let Some(r) = run.as_deref() {
        title.push(Span::raw(format!("  telemetry {:.0} Hz", r.telemetry_hz())));
        if !r.alive {
            title.push(Span::styled("  ENDED", Style::new().fg(Color::Red)));
        }
    }
    if view.paused {
        title.push(Span::styled(
            "  PAUSED",
            Style::new().fg(Color::Black).bg(Color::Yellow),
        ));
    }
    title.push(Span::raw(format!("  refresh {:.1} Hz", view.refresh_hz())));
    f.render_widget(Paragraph::new(Line::from(title)), head);

    let Some(run) = run else {
        f.render_widget(
            Paragraph::new(view.message.as_str()).block(Block::bordered().title("processes")),
            procs,
        );
        keys(f, foot);
        return;
    };
    // Processes, with their newest heartbeat.
    let mono = pixelstage_interfaces::time::monotonic_ns();
    let mut rows = Vec::new();
    for p in &run.processes {
        let b = run.beats.get(&p.name).map(|h| status::beat_status(h, mono));
        let lat = b.as_ref().and_then(|b| {
            b.latency
                .iter()
                .max_by_key(|(_, l)| l.samples)
                .map(|(k, l)| format!("{k} p50 {:.0} / p99 {:.0} us", l.p50_us, l.p99_us))
        });
        let state_style = match p.state {
            "alive" => Style::new().fg(Color::Green),
            "dead" => Style::new().fg(Color::Red),
            _ => Style::new(),
        };
        let sched = run.scheds.get(&p.pid).map_or("?", |s| s.0.as_str());
        rows.push(Row::new(vec![
            Cell::from(p.name.clone()),
            Cell::from(p.state).style(state_style),
            Cell::from(p.pid.to_string()),
            Cell::from(sched),
            Cell::from(b.as_ref().map_or("-".into(), |b| b.generation.to_string())),
            Cell::from(b.as_ref().map_or("-".into(), |b| b.restarts.to_string())),
            Cell::from(
                b.as_ref()
                    .map_or("-".into(), |b| format!("{:.0}", b.rate_hz)),
            ),
            Cell::from(lat.unwrap_or_else(|| "-".into())),
        ]));
    }
    let table = Table::new(
        rows,
        [
            Constraint::Length(18),
            Constraint::Length(6),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(4),
            Constraint::Length(9),
            Constraint::Length(8),
            Constraint::Min(20),
        ],
    )
    .header(
        Row::new(vec![
            "process",
            "state",
            "pid",
            "sched",
            "gen",
            "restarts",
            "rate Hz",
            "latency (most samples)",
        ])
        .style(Style::new().add_modifier(Modifier::BOLD)),
    )
    .block(Block::bordered().title("processes"));
    f.render_widget(table, procs);

    // The servo loop's counters and the error over the window.
    let errs: Vec<f64> = run
        .points
        .iter()
        .map(|p| p.err[0].hypot(p.err[1]))
        .collect();
    let rms = (errs
        .iter()
        .filter(|e| e.is_finite())
        .map(|e| e * e)
        .sum::<f64>()
        / errs.len().max(1) as f64)
        .sqrt();
    let emax = errs
        .iter()
        .copied()
        .filter(|e| e.is_finite())
        .fold(0.0, f64::max);
    let against = if run.against_truth {
        "true"
    } else {
        "measured"
    };
    // Whether the servo loop is realtime scheduled: if not, its tick lateness
    // shows every other process that wakes on the machine (top and the terminal
    // it draws in included).
    let motion_sched = run
        .processes
        .iter()
        .find(|p| p.name.starts_with("motion") && p.state == "alive")
        .and_then(|p| run.scheds.get(&p.pid));
    let sched_line = match &motion_sched {
        Some((s, true)) => Line::from(format!(
            "servo loop scheduled {s}: its timing is kept from the processes below it"
        ))
        .style(Style::new().fg(Color::Green)),
        Some((s, false)) => Line::from(format!(
            "servo loop under ordinary scheduling ({s}): its tick lateness shows every process that wakes on this machine; rt_priority in the launch file makes it realtime"
        ))
        .style(Style::new().fg(Color::Yellow)),
        None => Line::from("servo loop: no motion process on this machine"),
    };
    let lines = match run.latest {
        Some(t) => {
            let (w, c) = watchdog_name(t.watchdog);
            vec![
                Line::from(vec![
                    Span::raw("watchdog: "),
                    Span::styled(w, Style::new().fg(c).add_modifier(Modifier::BOLD)),
                    Span::raw(format!(
                        "   measurements {}  rejected {}  missed ticks {}  models adopted {}  tick late {:.1} us",
                        t.measurements,
                        t.rejected,
                        t.missed_ticks,
                        t.models_adopted,
                        t.tick_late_ns as f64 * 1e-3
                    )),
                ]),
                Line::from(format!(
                    "tracking error (commanded - {against}) over the last {:.1} s: now {} um, RMS {} um, max {} um",
                    view.window_s,
                    fmt_num(errs.last().copied().unwrap_or(f64::NAN)),
                    fmt_num(rms),
                    fmt_num(emax)
                )),
                sched_line,
            ]
        }
        None => vec![Line::from("no telemetry yet")],
    };
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title("servo loop")),
        counters,
    );

    // Live plots.
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(plots);
    let newest = run.points.back().map_or(0.0, |p| p.t_s);
    let tb = sweep(newest, view.window_s);
    let bin = view.window_s / (left.width.max(10) as f64 * 2.0);
    let ex = envelope(&run.points, tb[0], bin, |p| p.err[0]);
    let ey = envelope(&run.points, tb[0], bin, |p| p.err[1]);
    let eb = sticky(run.axes.err, ex.iter().chain(&ey).map(|p| p.1));
    run.axes.err = Some(eb);
    let errors = chart(
        [("x", Color::Cyan, &ex), ("y", Color::Magenta, &ey)],
        GraphType::Line,
        format!("tracking error (commanded - {against}), um"),
        tb,
        eb,
    )
    .x_axis(axis(tb).title("t (s)"));
    f.render_widget(errors, left);
    let width = right.width.max(10) as usize * 2;
    let cmd: Vec<(f64, f64)> = thin(&run.points, width)
        .map(|p| (p.cmd[0], p.cmd[1]))
        .collect();
    let meas: Vec<(f64, f64)> = thin(&run.points, width)
        .filter(|p| p.meas.iter().all(|v| v.is_finite()))
        .map(|p| (p.meas[0], p.meas[1]))
        .collect();
    let xb = sticky(run.axes.x, cmd.iter().chain(&meas).map(|p| p.0));
    let yb = sticky(run.axes.y, cmd.iter().chain(&meas).map(|p| p.1));
    run.axes.x = Some(xb);
    run.axes.y = Some(yb);
    let xy = chart(
        [
            ("commanded", Color::Blue, &cmd),
            ("measured", Color::Red, &meas),
        ],
        GraphType::Scatter,
        "position, um (x right, y up)".to_string(),
        xb,
        yb,
    );
    f.render_widget(xy, right);
    keys(f, foot);
}

/// An axis over `b` labelled at its ends.
fn axis<'a>(b: [f64; 2]) -> Axis<'a> {
    Axis::default()
        .bounds(b)
        .labels([fmt_num(b[0]), fmt_num(b[1])])
}

/// One series of a chart: its name, colour and points.
type Series<'a> = (&'a str, Color, &'a [(f64, f64)]);

/// A braille chart of two named series.
fn chart<'a>(
    series: [Series<'a>; 2],
    kind: GraphType,
    title: String,
    xb: [f64; 2],
    yb: [f64; 2],
) -> Chart<'a> {
    let sets = series
        .into_iter()
        .map(|(name, c, d)| {
            Dataset::default()
                .name(name)
                .marker(Marker::Braille)
                .graph_type(kind)
                .style(Style::new().fg(c))
                .data(d)
        })
        .collect();
    Chart::new(sets)
        .block(Block::bordered().title(title))
        .x_axis(axis(xb))
        .y_axis(axis(yb))
}

fn keys(f: &mut Frame, area: Rect) {
    f.render_widget(
        Paragraph::new("keys: p/space pause   n next run   q/Esc quit").dim(),
        area,
    );
}

/// Refresh statistics written with `--stats`.
#[derive(Debug, serde::Serialize)]
struct Stats {
    frames: u64,
    seconds: f64,
    refresh_hz: f64,
    /// Bytes written to the terminal, and the writes they took, per refresh.
    bytes_per_refresh: f64,
    writes_per_refresh: f64,
    runs_seen: Vec<String>,
}

/// The terminal's output, counted.
struct Counted {
    out: std::io::Stdout,
    /// Bytes and writes, shared with the refresh loop.
    counts: std::rc::Rc<std::cell::Cell<[u64; 2]>>,
}

impl std::io::Write for Counted {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.out.write(buf)?;
        let [b, w] = self.counts.get();
        self.counts.set([b + n as u64, w + 1]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// `pixelstage top`.
pub fn top(args: &TopArgs) -> Result<()> {
    ipc::quiet_logs();
    if let Some(id) = &args.run_id {
        if !status::runs().contains(id) {
            anyhow::bail!("no run {id:?} is going (see `pixelstage status`)");
        }
    }
    // A monitor yields to what it monitors: SCHED_IDLE, so that any process of
    // the run (realtime scheduled or not) that wakes takes the CPU from top at
    // once; where that is refused, the lowest nice value.
    // SAFETY: scheduling calls on this process only, with a valid parameter.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        if libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) != 0 {
            libc::setpriority(libc::PRIO_PROCESS, 0, NICE);
        }
    }
    // The screen's bytes go out in one write per refresh (a buffer in front of
    // stdout, flushed by ratatui at the end of each frame): each write to a
    // terminal costs the kernel's tty work, which runs at ordinary priority.
    ratatui::crossterm::terminal::enable_raw_mode().context("cannot set up the terminal")?;
    let counts = std::rc::Rc::new(std::cell::Cell::new([0u64; 2]));
    let counted = Counted {
        out: std::io::stdout(),
        counts: counts.clone(),
    };
    let mut out = std::io::BufWriter::with_capacity(1 << 18, counted);
    ratatui::crossterm::execute!(out, ratatui::crossterm::terminal::EnterAlternateScreen)
        .context("cannot set up the terminal")?;
    let mut terminal = ratatui::Terminal::new(ratatui::backend::CrosstermBackend::new(out))
        .context("cannot set up the terminal")?;
    let r = run_screen(&mut terminal, args, &counts);
    // Everything drawn goes out before the terminal is given back.
    let _ = terminal.show_cursor();
    let _ = std::io::Write::flush(terminal.backend_mut());
    drop(terminal);
    ratatui::restore();
    let stats = r?;
    if let Some(file) = &args.stats {
        crate::record::write_atomic(file, &serde_json::to_string_pretty(&stats)?)?;
    }
    Ok(())
}

type Screen = ratatui::Terminal<ratatui::backend::CrosstermBackend<std::io::BufWriter<Counted>>>;

fn run_screen(
    terminal: &mut Screen,
    args: &TopArgs,
    counts: &std::cell::Cell<[u64; 2]>,
) -> Result<Stats> {
    let period = Duration::from_secs_f64(1.0 / args.hz);
    let mut view = View {
        paused: false,
        frames: 0,
        started: Instant::now(),
        drawn: VecDeque::new(),
        message: String::new(),
        window_s: args.window_s,
    };
    let mut runs = status::runs();
    let mut runs_at = Instant::now();
    let mut seen = Vec::new();
    let mut want = args.run_id.clone().or_else(|| runs.first().cloned());
    let mut run: Option<Attached> = None;
    let mut tried_at: Option<Instant> = None;
    'screen: loop {
        let due = Instant::now() + period;
        if runs_at.elapsed() >= Duration::from_secs(1) {
            runs = status::runs();
            runs_at = Instant::now();
            if want.is_none() {
                want = runs.first().cloned();
            }
        }
        // Attach to the run wanted (again each second while it is not there yet).
        if run.as_ref().map(|r| &r.run_id) != want.as_ref() {
            if let Some(id) = &want {
                if tried_at.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                    tried_at = Some(Instant::now());
                    run = None;
                    match Attached::new(id) {
                        Ok(a) => {
                            if !seen.contains(id) {
                                seen.push(id.clone());
                            }
                            run = Some(a);
                            view.message.clear();
                        }
                        Err(e) => view.message = format!("attaching to run {id}: {e:#}"),
                    }
                }
            }
        }
        if let Some(r) = run.as_mut() {
            r.drain(args.window_s, !view.paused)?;
        }
        terminal
            .draw(|f| draw(f, run.as_mut(), &runs, &view))
            .context("draw the screen")?;
        view.frames += 1;
        let now = Instant::now();
        view.drawn.push_back(now);
        while view
            .drawn
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            view.drawn.pop_front();
        }
        // Keys until the next refresh is due.
        loop {
            let left = due.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            if !event::poll(left).context("read the terminal")? {
                break;
            }
            let Event::Key(k) = event::read().context("read the terminal")? else {
                continue;
            };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            match k.code {
                KeyCode::Char('q') | KeyCode::Esc => break 'screen,
                KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => break 'screen,
                KeyCode::Char('p') | KeyCode::Char(' ') => view.paused = !view.paused,
                KeyCode::Char('n') | KeyCode::Tab => {
                    runs = status::runs();
                    runs_at = Instant::now();
                    if !runs.is_empty() {
                        let i = want
                            .as_ref()
                            .and_then(|w| runs.iter().position(|r| r == w))
                            .map_or(0, |i| (i + 1) % runs.len());
                        want = Some(runs[i].clone());
                        tried_at = None;
                    }
                }
                _ => {}
            }
        }
    }
    let seconds = view.started.elapsed().as_secs_f64();
    let [bytes, writes] = counts.get();
    let per = |n: u64| n as f64 / view.frames.max(1) as f64;
    Ok(Stats {
        frames: view.frames,
        seconds,
        refresh_hz: view.frames as f64 / seconds.max(1e-9),
        bytes_per_refresh: per(bytes),
        writes_per_refresh: per(writes),
        runs_seen: seen,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pts(n: u64, dt: f64) -> VecDeque<Point> {
        (0..n)
            .map(|k| {
                let t = k as f64 * dt;
                Point {
                    seq: k + 1,
                    t_s: t,
                    err: [(t * 7.0).sin(), (t * 3.0).cos()],
                    cmd: [t * 100.0, 0.0],
                    meas: [f64::NAN; 2],
                }
            })
            .collect()
    }

    #[test]
    fn the_axes_stay_put_while_the_data_fit_them_and_move_when_they_do_not() {
        assert_eq!(nice_step(0.3), 0.5);
        assert_eq!(nice_step(1.0), 1.0);
        assert_eq!(nice_step(0.0011), 0.002);
        let b = sticky(None, [0.2, 1.7].into_iter());
        assert!(b[0] <= 0.2 && b[1] >= 1.7 && b[1] - b[0] < 3.0, "{b:?}");
        // Data that move within them keep them.
        assert_eq!(sticky(Some(b), [0.3, 1.5].into_iter()), b);
        // Data beyond them, or filling too little of them, move them.
        let wider = sticky(Some(b), [0.2, 4.0].into_iter());
        assert!(wider[1] >= 4.0, "{wider:?}");
        let tiny = sticky(Some(b), [1.0, 1.01].into_iter());
        assert!(tiny[1] - tiny[0] < 0.1 && tiny[0] <= 1.0 && tiny[1] >= 1.01);
        // No data: the previous ones.
        assert_eq!(sticky(Some(b), std::iter::empty()), b);
        // The time axis moves in quarters of the window.
        assert_eq!(sweep(3.1, 10.0), [-5.0, 5.0]);
        assert_eq!(sweep(4.9, 10.0), [-5.0, 5.0]);
        assert_eq!(sweep(5.0, 10.0), [-2.5, 7.5]);
    }

    #[test]
    fn new_points_change_only_the_newest_slice_of_the_plots() {
        let all = pts(5000, 1e-3);
        let mut some = all.clone();
        some.truncate(4000);
        let (a, b) = (
            envelope(&all, 0.0, 0.05, |p| p.err[0]),
            envelope(&some, 0.0, 0.05, |p| p.err[0]),
        );
        // Every slice but the last of the shorter is the same in the longer.
        let last_t = b.last().unwrap().0;
        let kept: Vec<_> = b.iter().filter(|p| p.0 < last_t).collect();
        assert!(kept.len() > 100);
        for (x, y) in kept.iter().zip(&a) {
            assert_eq!(**x, *y);
        }
        // The envelope holds each slice's extremes.
        let hi = a.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert_eq!(hi, all.iter().map(|p| p.err[0]).fold(f64::MIN, f64::max));
        // The thinned XY points are the same ones while the count stays.
        let t1: Vec<u64> = thin(&some, 300).map(|p| p.seq).collect();
        let mut moved = some.clone();
        moved.pop_front();
        moved.push_back(all[4000]);
        let t2: Vec<u64> = thin(&moved, 300).map(|p| p.seq).collect();
        assert!(t1.len() <= 300 && t1.len() > 100, "{}", t1.len());
        let common = t1.iter().filter(|s| t2.contains(s)).count();
        assert!(common + 1 >= t1.len(), "{common} of {}", t1.len());
    }
}
