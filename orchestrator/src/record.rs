//! Recording a run: trace.csv, the error statistics and the series the plots use.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};
use pixelstage_interfaces::msg::Telemetry;
use serde::Serialize;

/// Running statistics of one error signal.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ErrStats {
    /// Samples.
    pub n: u64,
    /// Root mean square, um.
    pub rms_um: f64,
    /// Largest magnitude, um.
    pub max_um: f64,
    #[serde(skip)]
    sum_sq: f64,
}

impl ErrStats {
    /// Add one error sample, um.
    pub fn add(&mut self, e: f64) {
        self.n += 1;
        self.sum_sq += e * e;
        self.max_um = self.max_um.max(e.abs());
        self.rms_um = (self.sum_sq / self.n as f64).sqrt();
    }
}

/// Tracking-error statistics of a run.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Tracking {
    /// X error (commanded - true), um.
    pub x: ErrStats,
    /// Y error, um.
    pub y: ErrStats,
    /// Radial error, um.
    pub radial: ErrStats,
    /// Radial error over the last second of the run (settled), um.
    pub radial_last_second: ErrStats,
}

/// One row of the plotted series.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    /// Time, s.
    pub t_s: f64,
    /// Commanded x, y, um.
    pub cmd: [f64; 2],
    /// True x, y, um.
    pub truth: [f64; 2],
    /// Measured x, y, um.
    pub meas: [f64; 2],
    /// Drive commands, V.
    pub u: [f64; 2],
}

/// Writes trace.csv as telemetry arrives and keeps what the report needs.
pub struct Recorder {
    out: BufWriter<File>,
    /// Rows kept for the plots (every `keep_every`-th tick).
    pub rows: Vec<Row>,
    keep_every: u64,
    /// Tracking-error statistics.
    pub tracking: Tracking,
    /// Ticks recorded.
    pub ticks: u64,
    /// Measurements the servo loop had received by the last tick.
    pub measurements: u64,
    /// Measurements it rejected.
    pub rejected: u64,
    /// Servo ticks the loop missed (realtime mode).
    pub missed_ticks: u64,
    /// Identified plant models the servo loop adopted (modified Smith predictor).
    pub models_adopted: u64,
    /// Processes restarted during the run.
    pub restarts: Vec<RestartEvent>,
    /// Processes swapped during the run.
    pub swaps: Vec<SwapEvent>,
    /// Generation of the vision process the servo loop acts on (latest tick).
    pub meas_generation: u64,
    /// Ticks at which the servo loop's measurement count rose.
    pub measurement_ticks: Vec<u64>,
    /// Realtime runs: CLOCK_MONOTONIC of t = 0, ns.
    pub epoch_mono_ns: u64,
    /// How late the servo loop woke for each tick, ns (realtime mode).
    pub tick_late: hdrhistogram::Histogram<u64>,
    last_second_from_s: f64,
}

/// A process that exited during a run and was restarted.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RestartEvent {
    /// Its name.
    pub process: String,
    /// How it exited.
    pub exit: String,
    /// The generation it restarted as.
    pub generation: u64,
    /// When the orchestrator saw the exit (CLOCK_MONOTONIC ns).
    pub detected_mono_ns: u64,
    /// When the replacement was started (CLOCK_MONOTONIC ns).
    pub restarted_mono_ns: u64,
    /// When the servo loop had its first measurement after the restart, if it was a
    /// vision process (CLOCK_MONOTONIC ns; 0: none yet).
    pub first_measurement_mono_ns: u64,
    /// Measurements the servo loop had received when the exit was seen.
    pub measurements_at_exit: u64,
}

/// A process replaced by a standby entry during a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SwapEvent {
    /// The role.
    pub role: String,
    /// The process replaced.
    pub from: String,
    /// The standby entry that replaced it.
    pub to: String,
    /// The replacement's generation.
    pub generation: u64,
    /// Request seen (CLOCK_MONOTONIC ns).
    pub requested_mono_ns: u64,
    /// Replacement attached (ns).
    pub attached_mono_ns: u64,
    /// Old process stopped (ns).
    pub done_mono_ns: u64,
    /// The servo tick at which the request was taken (lockstep: the swap happens
    /// between this tick and the next).
    pub requested_tick: u64,
    /// The servo tick after which the old process stopped.
    pub done_tick: u64,
}

/// A swap as the summary reports it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SwapSummary {
    /// The event.
    #[serde(flatten)]
    pub event: SwapEvent,
    /// From the request to the old process stopped, ms.
    pub duration_ms: f64,
    /// Longest gap between the servo loop's measurements from the request to 1 s
    /// after the old process stopped, ms.
    pub longest_measurement_gap_ms: f64,
    /// Largest tracking error (commanded - true) in that window, um.
    pub max_error_um: f64,
    /// The window, run time s (from the request to 1 s after the old one stopped).
    pub window_s: [f64; 2],
    /// Baseline: the longest gap between measurements outside that window, ms (the
    /// machine's own stalls in the same run).
    pub longest_gap_outside_ms: f64,
}

impl SwapSummary {
    /// Summarise `e` from what `rec` recorded (`tick_ns` the servo tick).
    pub fn of(e: &SwapEvent, rec: &Recorder, tick_ns: u64) -> Self {
        let (t0, t1) = (e.requested_tick, e.done_tick + 1_000_000_000 / tick_ns);
        let (mut gap, mut outside) = (0u64, 0u64);
        for w in rec.measurement_ticks.windows(2) {
            if w[1] >= t0 && w[0] <= t1 {
                gap = gap.max(w[1] - w[0]);
            } else if w[0] > 500 {
                // Outside the window, after the first half second (start-up).
                outside = outside.max(w[1] - w[0]);
            }
        }
        let (s0, s1) = (
            t0 as f64 * tick_ns as f64 * 1e-9,
            t1 as f64 * tick_ns as f64 * 1e-9,
        );
        let max_error_um = rec
            .rows
            .iter()
            .filter(|r| r.t_s >= s0 && r.t_s <= s1)
            .map(|r| (r.cmd[0] - r.truth[0]).hypot(r.cmd[1] - r.truth[1]))
            .fold(0.0, f64::max);
        Self {
            event: e.clone(),
            duration_ms: e.done_mono_ns.saturating_sub(e.requested_mono_ns) as f64 * 1e-6,
            longest_measurement_gap_ms: gap as f64 * tick_ns as f64 * 1e-6,
            max_error_um,
            window_s: [s0, s1],
            longest_gap_outside_ms: outside as f64 * tick_ns as f64 * 1e-6,
        }
    }
}

/// Percentiles of a latency histogram, us.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Percentiles {
    /// Samples.
    pub n: u64,
    /// Median, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

impl Percentiles {
    /// Of a histogram in ns.
    pub fn of(h: &hdrhistogram::Histogram<u64>) -> Self {
        Self {
            n: h.len(),
            p50_us: h.value_at_quantile(0.5) as f64 * 1e-3,
            p99_us: h.value_at_quantile(0.99) as f64 * 1e-3,
            max_us: h.max() as f64 * 1e-3,
        }
    }
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        String::new()
    }
}

impl Recorder {
    /// Start `trace.csv` in `dir`; `total_ticks` sizes the kept series.
    pub fn create(dir: &Path, total_ticks: u64, duration_s: f64) -> Result<Self> {
        let path = dir.join("trace.csv");
        let f = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        writeln!(
            out,
            "t_s,cmd_x_um,cmd_y_um,true_x_um,true_y_um,meas_x_um,meas_y_um,err_x_um,err_y_um,u_x_v,u_y_v"
        )?;
        Ok(Self {
            out,
            rows: Vec::new(),
            keep_every: (total_ticks / 20_000).max(1),
            tracking: Tracking::default(),
            ticks: 0,
            measurements: 0,
            rejected: 0,
            missed_ticks: 0,
            models_adopted: 0,
            restarts: Vec::new(),
            swaps: Vec::new(),
            meas_generation: 0,
            measurement_ticks: Vec::new(),
            epoch_mono_ns: 0,
            // 1 ns to 100 s at three significant digits.
            tick_late: hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3)
                .context("latency histogram")?,
            last_second_from_s: duration_s - 1.0,
        })
    }

    /// Record one tick.
    pub fn add(&mut self, t: &Telemetry) -> Result<()> {
        let t_s = t.stamp.t_ns as f64 * 1e-9;
        let ex = t.cmd_x_um - t.true_x_um;
        let ey = t.cmd_y_um - t.true_y_um;
        writeln!(
            self.out,
            "{:.3},{},{},{},{},{},{},{},{},{},{}",
            t_s,
            num(t.cmd_x_um),
            num(t.cmd_y_um),
            num(t.true_x_um),
            num(t.true_y_um),
            num(t.meas_x_um),
            num(t.meas_y_um),
            num(ex),
            num(ey),
            num(t.u_x_v),
            num(t.u_y_v)
        )?;
        if ex.is_finite() && ey.is_finite() {
            self.tracking.x.add(ex);
            self.tracking.y.add(ey);
            self.tracking.radial.add(ex.hypot(ey));
            if t_s >= self.last_second_from_s {
                self.tracking.radial_last_second.add(ex.hypot(ey));
            }
        }
        if self.ticks.is_multiple_of(self.keep_every) {
            self.rows.push(Row {
                t_s,
                cmd: [t.cmd_x_um, t.cmd_y_um],
                truth: [t.true_x_um, t.true_y_um],
                meas: [t.meas_x_um, t.meas_y_um],
                u: [t.u_x_v, t.u_y_v],
            });
        }
        self.ticks += 1;
        if t.measurements > self.measurements {
            self.measurement_ticks.push(t.stamp.seq);
        }
        self.measurements = t.measurements;
        self.rejected = t.rejected;
        self.meas_generation = t.meas_generation;
        self.missed_ticks = t.missed_ticks;
        self.models_adopted = t.models_adopted;
        if t.tick_late_ns > 0 {
            self.tick_late.saturating_record(t.tick_late_ns);
        }
        Ok(())
    }

    /// Flush trace.csv.
    pub fn finish(&mut self) -> Result<()> {
        self.out.flush().context("cannot write trace.csv")
    }
}
