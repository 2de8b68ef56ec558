//! Recording a run: trace.csv, the error statistics and the series the plots use.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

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

/// Buckets of the measurement-gap record, at most (about 80 kB whatever the run's
/// length).
pub const GAP_BUCKETS: usize = 20_000;
/// The finest bucket of the measurement-gap record, ticks (100 ms at 1 ms ticks).
const GAP_BUCKET_MIN_TICKS: u64 = 100;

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
    /// Setpoints it dropped (older than the one it held, not finite).
    pub bad_setpoints: u64,
    /// Ticks the servo loop ran whose telemetry never reached the recorder (its
    /// subscriber's queue overflowed): sequence gaps not explained by missed ticks.
    pub telemetry_dropped: u64,
    /// Telemetry messages refused (failed their check or did not move on).
    pub bad_telemetry: u64,
    /// The motion process's counters (measurements, rejected, bad setpoints,
    /// missed ticks, models adopted): its generation, the sums over its earlier
    /// generations, and the latest of this one.
    counted: (u32, [u64; 5], [u64; 5]),
    /// The last tick recorded, the servo loop's missed ticks then, and its
    /// generation.
    last_seq: Option<(u64, u64, u32)>,
    /// Servo ticks the loop missed (realtime mode).
    pub missed_ticks: u64,
    /// Identified plant models the servo loop adopted (modified Smith predictor).
    pub models_adopted: u64,
    /// Processes restarted during the run.
    pub restarts: Vec<RestartEvent>,
    /// Processes swapped during the run.
    pub swaps: Vec<SwapEvent>,
    /// The longest gap between the servo loop's measurements that ended in each
    /// bucket of `gap_bucket_ticks` ticks, ticks: at most [`GAP_BUCKETS`] buckets
    /// whatever the run's length (not one entry per measurement).
    gap_buckets: Vec<u32>,
    gap_bucket_ticks: u64,
    /// Tick of the servo loop's last new measurement.
    last_measurement_tick: Option<u64>,
    /// How late the servo loop woke for each tick, ns (realtime mode).
    pub tick_late: hdrhistogram::Histogram<u64>,
    /// The planned duration, s.
    duration_s: f64,
    /// The radial errors of the last second recorded (time s, error um), oldest
    /// first: at most a second of ticks.
    recent: std::collections::VecDeque<(f64, f64)>,
    /// Rows written since trace.csv was last flushed.
    unflushed: u32,
    /// summary.json, rewritten as a partial summary while the run goes on.
    summary_path: PathBuf,
    partial_at: std::time::Instant,
    /// The run's id and launch file, for the partial summary.
    pub run_label: (String, String),
}

/// Rows between flushes of trace.csv: a crash of the orchestrator loses at most
/// these (100 ms at 1 ms ticks), and never leaves half a row (the buffer holds many
/// more, so only a flush writes, and it writes whole rows).
const FLUSH_ROWS: u32 = 100;
/// How often the partial summary is rewritten, wall-clock.
const PARTIAL_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The partial summary written while a run goes on (summary.json; replaced by the
/// final one at its end, so a crash leaves this, marked `"partial": true`).
#[derive(Debug, Serialize)]
struct PartialSummary<'a> {
    run_id: &'a str,
    launch: &'a str,
    status: &'static str,
    partial: bool,
    ticks_run: u64,
    measurements_received: u64,
    measurements_rejected: u64,
    missed_ticks: u64,
    restarts: usize,
    tracking_error_um: Tracking,
}

/// Write `text` to `path` so that a reader (or a crash) sees either the old
/// contents or the new, never a part: a temporary file beside it, then a rename.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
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
        let (gap, outside) = rec.measurement_gaps(t0, t1);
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

/// The true position (um) and the drive (V) to six decimals (1 pm, 1 uV): an
/// identification from the trace (`pixelstage identify`) reads the plant's
/// fastest pole in the first few nanometres of each move, which 0.1 nm rounding
/// would blur by about 1 % of its coefficients.
fn fine(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6}")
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
            bad_setpoints: 0,
            telemetry_dropped: 0,
            bad_telemetry: 0,
            last_seq: None,
            counted: (0, [0; 5], [0; 5]),
            missed_ticks: 0,
            models_adopted: 0,
            restarts: Vec::new(),
            swaps: Vec::new(),
            gap_buckets: Vec::new(),
            gap_bucket_ticks: (total_ticks / GAP_BUCKETS as u64).max(GAP_BUCKET_MIN_TICKS),
            last_measurement_tick: None,
            // 1 ns to 100 s at three significant digits.
            tick_late: hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3)
                .context("latency histogram")?,
            duration_s,
            recent: std::collections::VecDeque::new(),
            unflushed: 0,
            summary_path: dir.join("summary.json"),
            partial_at: std::time::Instant::now(),
            run_label: (String::new(), String::new()),
        })
    }

    /// Record one tick; whether it was recorded. Telemetry that fails its check, or
    /// that does not move on from the last tick of its generation (a stale copy,
    /// another process's flood), is counted in `bad_telemetry` and not recorded.
    pub fn add(&mut self, t: &Telemetry) -> Result<bool> {
        use pixelstage_interfaces::msg::check::Check;
        let stale = self
            .last_seq
            .is_some_and(|(seq, _, g)| g == t.stamp.generation && t.stamp.seq <= seq);
        if stale || t.problem().is_some() {
            self.bad_telemetry += 1;
            return Ok(false);
        }
        let t_s = t.stamp.t_ns as f64 * 1e-9;
        let ex = t.cmd_x_um - t.true_x_um;
        let ey = t.cmd_y_um - t.true_y_um;
        writeln!(
            self.out,
            "{:.3},{},{},{},{},{},{},{},{},{},{}",
            t_s,
            num(t.cmd_x_um),
            num(t.cmd_y_um),
            fine(t.true_x_um),
            fine(t.true_y_um),
            num(t.meas_x_um),
            num(t.meas_y_um),
            num(ex),
            num(ey),
            fine(t.u_x_v),
            fine(t.u_y_v)
        )?;
        if ex.is_finite() && ey.is_finite() {
            self.tracking.x.add(ex);
            self.tracking.y.add(ey);
            self.tracking.radial.add(ex.hypot(ey));
            self.recent.push_back((t_s, ex.hypot(ey)));
            while self
                .recent
                .front()
                .is_some_and(|&(t0, _)| t0 < t_s - 1.0 - 1e-3)
            {
                self.recent.pop_front();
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
        if let Some((seq, missed, generation)) = self.last_seq {
            // Ticks the loop coasted through (missed) have no telemetry by design,
            // nor have those while a motion process was replaced.
            if generation == t.stamp.generation {
                let gap = t.stamp.seq.saturating_sub(seq + 1);
                let coasted = t.missed_ticks.saturating_sub(missed);
                self.telemetry_dropped += gap.saturating_sub(coasted);
            }
        }
        self.last_seq = Some((t.stamp.seq, t.missed_ticks, t.stamp.generation));
        // The motion process's counters start over with each of its generations:
        // the run's are the sums over them.
        let c = [
            t.measurements,
            t.rejected,
            t.bad_setpoints,
            t.missed_ticks,
            t.models_adopted,
        ];
        if t.stamp.generation > self.counted.0 {
            for (b, l) in self.counted.1.iter_mut().zip(self.counted.2) {
                *b += l;
            }
            self.counted = (t.stamp.generation, self.counted.1, [0; 5]);
        }
        if t.stamp.generation == self.counted.0 {
            self.counted.2 = c;
        }
        let total: [u64; 5] = std::array::from_fn(|i| self.counted.1[i] + self.counted.2[i]);
        if total[0] > self.measurements {
            self.note_measurement(t.stamp.seq);
        }
        self.measurements = total[0];
        self.rejected = total[1];
        self.bad_setpoints = total[2];
        self.missed_ticks = total[3];
        self.models_adopted = total[4];
        // A restarted process is back once the servo loop has a measurement more.
        for r in self.restarts.iter_mut() {
            if r.first_measurement_mono_ns == 0 && self.measurements > r.measurements_at_exit {
                r.first_measurement_mono_ns = pixelstage_interfaces::time::monotonic_ns();
            }
        }
        if t.tick_late_ns > 0 {
            self.tick_late.saturating_record(t.tick_late_ns);
        }
        self.unflushed += 1;
        if self.unflushed >= FLUSH_ROWS {
            self.unflushed = 0;
            self.out.flush().context("cannot write trace.csv")?;
            if self.partial_at.elapsed() >= PARTIAL_EVERY {
                self.write_partial()?;
            }
        }
        Ok(true)
    }

    /// Set `tracking.radial_last_second` to the last second recorded: the second
    /// before the planned end of a run that ran its course, the second before the
    /// last tick of one that stopped early (interrupted, failed) or is still going.
    fn settle_last_second(&mut self) {
        let mut last = self.recent.iter().rev();
        let end = match (last.next(), last.next()) {
            (Some(&(t1, _)), Some(&(t0, _))) => (t1 + (t1 - t0)).min(self.duration_s),
            (Some(&(t1, _)), None) => t1,
            _ => return,
        };
        let mut e = ErrStats::default();
        for &(t, r) in &self.recent {
            if t >= end - 1.0 {
                e.add(r);
            }
        }
        self.tracking.radial_last_second = e;
    }

    /// Write the partial summary now.
    pub fn write_partial(&mut self) -> Result<()> {
        self.partial_at = std::time::Instant::now();
        self.settle_last_second();
        let p = PartialSummary {
            run_id: &self.run_label.0,
            launch: &self.run_label.1,
            status: "running",
            partial: true,
            ticks_run: self.ticks,
            measurements_received: self.measurements,
            measurements_rejected: self.rejected,
            missed_ticks: self.missed_ticks,
            restarts: self.restarts.len(),
            tracking_error_um: self.tracking,
        };
        write_atomic(&self.summary_path, &serde_json::to_string_pretty(&p)?)
    }

    /// The servo loop had a new measurement at tick `k`.
    fn note_measurement(&mut self, k: u64) {
        if let Some(prev) = self.last_measurement_tick {
            let gap = u32::try_from(k.saturating_sub(prev)).unwrap_or(u32::MAX);
            let b = ((k / self.gap_bucket_ticks) as usize).min(GAP_BUCKETS);
            if self.gap_buckets.len() <= b {
                self.gap_buckets.resize(b + 1, 0);
            }
            self.gap_buckets[b] = self.gap_buckets[b].max(gap);
        }
        self.last_measurement_tick = Some(k);
    }

    /// The longest gap between measurements ending within ticks `t0..=t1` (to the
    /// buckets' resolution), and the longest ending outside it after the first 500
    /// ticks (start-up), ticks.
    pub fn measurement_gaps(&self, t0: u64, t1: u64) -> (u64, u64) {
        let bt = self.gap_bucket_ticks;
        let (b0, b1) = (t0 / bt, t1 / bt + 1);
        let (mut inside, mut outside) = (0u64, 0u64);
        for (b, &g) in self.gap_buckets.iter().enumerate() {
            let b = b as u64;
            if (b0..=b1).contains(&b) {
                inside = inside.max(g.into());
            } else if (b + 1) * bt > 500 {
                outside = outside.max(g.into());
            }
        }
        (inside, outside)
    }

    /// Flush trace.csv and settle the last second's statistics.
    pub fn finish(&mut self) -> Result<()> {
        self.settle_last_second();
        self.out.flush().context("cannot write trace.csv")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pixelstage_interfaces::msg::Stamp;

    fn tel(generation: u32, seq: u64, measurements: u64, missed: u64) -> Telemetry {
        Telemetry {
            stamp: Stamp {
                t_ns: seq * 1_000_000,
                pub_ns: seq * 1_000_000,
                seq,
                generation,
                reserved: 0,
            },
            measurements,
            missed_ticks: missed,
            ..Telemetry::default()
        }
    }

    #[test]
    fn the_last_second_is_the_last_second_recorded_when_a_run_stops_early() {
        let dir = std::env::temp_dir().join(format!("pxs-last-second-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A 6 s run stopped at 1.5 s: an error of 2 um until 0.5 s, 0.5 um after.
        let mut rec = Recorder::create(&dir, 6000, 6.0).unwrap();
        for seq in 0..1500u64 {
            let mut t = tel(1, seq, 0, 0);
            t.cmd_x_um = if seq < 500 { 2.0 } else { 0.5 };
            rec.add(&t).unwrap();
        }
        rec.finish().unwrap();
        let last = rec.tracking.radial_last_second;
        assert!(
            (last.rms_um - 0.5).abs() < 1e-12 && last.max_um == 0.5,
            "{last:?}"
        );
        assert!((999..=1001).contains(&last.n), "{last:?}");
        // A 2 s run that ran its course: the second before its planned end.
        let mut rec = Recorder::create(&dir, 2000, 2.0).unwrap();
        for seq in 0..2000u64 {
            let mut t = tel(1, seq, 0, 0);
            t.cmd_x_um = if seq < 1000 { 2.0 } else { 0.25 };
            rec.add(&t).unwrap();
        }
        rec.finish().unwrap();
        let last = rec.tracking.radial_last_second;
        assert_eq!(last.n, 1000, "{last:?}");
        assert!((last.rms_um - 0.25).abs() < 1e-12, "{last:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn counters_add_up_over_motion_restarts() {
        let dir = std::env::temp_dir().join(format!("pxs-rec-counters-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut r = Recorder::create(&dir, 100, 0.1).unwrap();
        // Generation 0 counts to 5 measurements and 7 missed ticks, then dies; the
        // replacement counts from zero again.
        for (k, m, missed) in [(0, 1, 0), (1, 3, 2), (2, 5, 7)] {
            r.add(&tel(0, k, m, missed)).unwrap();
        }
        assert_eq!((r.measurements, r.missed_ticks), (5, 7));
        for (k, m, missed) in [(10, 0, 0), (11, 2, 1)] {
            r.add(&tel(1, k, m, missed)).unwrap();
        }
        assert_eq!(
            (r.measurements, r.missed_ticks),
            (7, 8),
            "summed over generations"
        );
        // A late message of the old generation changes nothing.
        r.add(&tel(0, 3, 6, 7)).unwrap();
        assert_eq!((r.measurements, r.missed_ticks), (7, 8));
        r.add(&tel(2, 20, 4, 0)).unwrap();
        assert_eq!((r.measurements, r.missed_ticks), (11, 8));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
