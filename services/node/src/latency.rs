//! Latency of the messages a process receives, in HDR histograms (realtime runs).
//!
//! Every message carries the time it was published ([`Stamp::pub_ns`], on the run's
//! time base); a receiver records `now - pub_ns` when the message becomes readable
//! to it, per channel, and the vision chain's stages (exposure to measurement, to
//! drive command applied) where they end. Two sets of histograms: the whole run's,
//! written as JSON when the process stops ([`write`]), and the last heartbeat
//! interval's, sent in the heartbeat ([`interval`]) and then cleared.
//!
//! Recording does not allocate once a series' histograms exist.
//!
//! [`Stamp::pub_ns`]: pixelstage_interfaces::msg::Stamp

use std::path::Path;
use std::sync::Mutex;

use hdrhistogram::Histogram;
use pixelstage_interfaces::msg::{series, SeriesLatency};
use pixelstage_interfaces::names::Channel;

/// Highest latency kept exactly; longer ones are recorded as this, ns (60 s).
pub const MAX_NS: u64 = 60_000_000_000;

struct Book {
    total: Vec<Option<Histogram<u64>>>,
    interval: Vec<Option<Histogram<u64>>>,
}

static BOOK: Mutex<Option<Book>> = Mutex::new(None);

fn new_hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("valid bounds")
}

/// Record one latency of series `s` (one of [`series`]; a channel's index for its
/// publish-to-receive latency).
pub fn record(s: usize, ns: u64) {
    if s >= series::COUNT {
        return;
    }
    let mut g = BOOK.lock().unwrap_or_else(|p| p.into_inner());
    let b = g.get_or_insert_with(|| Book {
        total: (0..series::COUNT).map(|_| None).collect(),
        interval: (0..series::COUNT).map(|_| None).collect(),
    });
    let v = ns.clamp(1, MAX_NS);
    b.total[s].get_or_insert_with(new_hist).saturating_record(v);
    b.interval[s]
        .get_or_insert_with(new_hist)
        .saturating_record(v);
}

/// Record the publish-to-receive latency of a message of `channel`.
pub fn record_channel(channel: Channel, ns: u64) {
    record(channel as usize, ns);
}

/// The latencies since the previous call, per series; clears them.
pub fn interval() -> [SeriesLatency; series::COUNT] {
    let mut out = [SeriesLatency::default(); series::COUNT];
    let mut g = BOOK.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(b) = g.as_mut() {
        for (o, h) in out.iter_mut().zip(b.interval.iter_mut()) {
            if let Some(h) = h.as_mut() {
                *o = summarise(h);
                h.reset();
            }
        }
    }
    out
}

fn summarise(h: &Histogram<u64>) -> SeriesLatency {
    if h.is_empty() {
        return SeriesLatency::default();
    }
    SeriesLatency {
        count: h.len(),
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        max_ns: h.max(),
    }
}

/// One series of a run as written to disk: its recorded values and their counts.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SeriesFile {
    /// The series' name ([`series::NAMES`]).
    pub series: String,
    /// `[value_ns, count]` of every distinct recorded value (HDR, 3 digits).
    pub counts: Vec<[u64; 2]>,
}

/// The whole run's histograms of one process, as written by [`write`].
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ProcessFile {
    /// The process's name.
    pub process: String,
    /// Its generation.
    pub generation: u32,
    /// Its series that have samples.
    pub series: Vec<SeriesFile>,
}

/// Write the whole run's histograms to `path` (nothing if none was recorded).
pub fn write(path: &Path, process: &str, generation: u32) -> std::io::Result<bool> {
    let g = BOOK.lock().unwrap_or_else(|p| p.into_inner());
    let Some(b) = g.as_ref() else {
        return Ok(false);
    };
    let series = b
        .total
        .iter()
        .enumerate()
        .filter_map(|(i, h)| {
            let h = h.as_ref()?;
            Some(SeriesFile {
                series: series::NAMES[i].to_string(),
                counts: h
                    .iter_recorded()
                    .map(|v| [v.value_iterated_to(), v.count_at_value()])
                    .collect(),
            })
        })
        .collect();
    let f = ProcessFile {
        process: process.to_string(),
        generation,
        series,
    };
    std::fs::write(path, serde_json::to_vec(&f).map_err(std::io::Error::other)?)?;
    Ok(true)
}

/// Rebuild a histogram from a written series.
pub fn histogram(s: &SeriesFile) -> Histogram<u64> {
    let mut h = new_hist();
    for &[v, n] in &s.counts {
        h.saturating_record_n(v.clamp(1, MAX_NS), n);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_summarises_and_round_trips_through_the_file() {
        for v in 1..=1000u64 {
            record(Channel::Frames as usize, v * 1000);
        }
        record(series::EXPOSURE_TO_DRIVE, 5_000_000);
        let i = interval();
        let f = &i[Channel::Frames as usize];
        assert_eq!(f.count, 1000);
        assert!((f.p50_ns as f64 - 500_000.0).abs() < 1000.0, "{f:?}");
        assert!((f.max_ns as f64 - 1_000_000.0).abs() < 1000.0, "{f:?}");
        assert_eq!(i[series::EXPOSURE_TO_DRIVE].count, 1);
        // The interval is cleared, the run's totals are not.
        assert_eq!(interval()[Channel::Frames as usize].count, 0);
        let dir = std::env::temp_dir().join(format!("pxs-lat-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("l.json");
        assert!(write(&p, "locator", 2).unwrap());
        let back: ProcessFile = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        assert_eq!(back.generation, 2);
        let s = back.series.iter().find(|s| s.series == "frames").unwrap();
        let h = histogram(s);
        assert_eq!(h.len(), 1000);
        assert!((h.value_at_quantile(0.99) as f64 - 990_000.0).abs() < 1000.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
