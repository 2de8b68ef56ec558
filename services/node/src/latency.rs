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

/// Write the whole run's histograms to `path` (nothing if none was recorded) as a
/// standard HdrHistogram interval log: one interval per series, tagged with the
/// series' name ([`series::NAMES`]), values in ns, V2 compressed encoding; a comment
/// names the process and its generation. HdrHistogram's tools (HistogramLogAnalyzer,
/// `HistogramLogProcessor`) read it.
pub fn write(path: &Path, process: &str, generation: u32) -> std::io::Result<bool> {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2DeflateSerializer;
    let g = BOOK.lock().unwrap_or_else(|p| p.into_inner());
    let Some(b) = g.as_ref() else {
        return Ok(false);
    };
    let mut out = Vec::new();
    let mut ser = V2DeflateSerializer::new();
    let start = std::time::SystemTime::now();
    let mut log = IntervalLogWriterBuilder::new()
        .add_comment(&format!(
            "pixelstage latency of process {process}, generation {generation}; values in ns; one interval per series, tagged with its name"
        ))
        .with_start_time(start)
        .with_base_time(start)
        .begin_log_with(&mut out, &mut ser)?;
    for (i, h) in b.total.iter().enumerate() {
        let Some(h) = h.as_ref() else { continue };
        let tag = Tag::new(series::NAMES[i]);
        log.write_histogram(h, std::time::Duration::ZERO, std::time::Duration::ZERO, tag)
            .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
    }
    drop(log);
    std::fs::write(path, out)?;
    Ok(true)
}

/// Most bytes of an interval log [`read`] takes (a run's log is a few kB).
pub const MAX_LOG_BYTES: usize = 16 << 20;

/// The series of an interval log written by [`write`]: (series name, histogram),
/// in the file's order. Errors name what is wrong (not a log, a bad histogram, an
/// untagged or oversized one).
pub fn read(bytes: &[u8]) -> Result<Vec<(String, Histogram<u64>)>, String> {
    use base64::Engine as _;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;
    if bytes.len() > MAX_LOG_BYTES {
        return Err(format!(
            "{} bytes: more than the {MAX_LOG_BYTES} of a latency log",
            bytes.len()
        ));
    }
    let mut out = Vec::new();
    let mut de = Deserializer::new();
    for (n, e) in IntervalLogIterator::new(bytes).enumerate() {
        let e = e.map_err(|e| format!("entry {}: not an interval log entry: {e:?}", n + 1))?;
        let LogEntry::Interval(ih) = e else { continue };
        let name = ih
            .tag()
            .map(|t| t.as_str().to_string())
            .ok_or_else(|| format!("entry {}: a histogram without its series tag", n + 1))?;
        let raw = base64::engine::general_purpose::STANDARD
            .decode(ih.encoded_histogram())
            .map_err(|e| format!("series {name}: not base64: {e}"))?;
        let h: Histogram<u64> = de
            .deserialize(&mut std::io::Cursor::new(raw))
            .map_err(|e| format!("series {name}: not an HdrHistogram: {e:?}"))?;
        out.push((name, h));
    }
    Ok(out)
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
        let p = dir.join("l.hlog");
        assert!(write(&p, "locator", 2).unwrap());
        let text = std::fs::read(&p).unwrap();
        // The standard interval log: a comment, StartTime and BaseTime, one tagged
        // line per series.
        let t = String::from_utf8_lossy(&text);
        assert!(
            t.starts_with("#pixelstage latency of process locator, generation 2"),
            "{t}"
        );
        assert!(
            t.contains("#[StartTime: ") && t.contains("#[BaseTime: "),
            "{t}"
        );
        assert!(t.lines().any(|l| l.starts_with("Tag=frames,")), "{t}");
        let back = read(&text).unwrap();
        let h = &back.iter().find(|(n, _)| n == "frames").unwrap().1;
        assert_eq!(h.len(), 1000);
        assert!((h.value_at_quantile(0.99) as f64 - 990_000.0).abs() < 1000.0);
        std::fs::remove_dir_all(&dir).unwrap();
        // Not a log, a bad histogram: errors, no panic.
        assert!(read(b"Tag=frames,0.0,0.0,0.0,AAAA\n").is_err());
        assert!(read(b"Tag=frames,0.0,0.0,0.0,!!!\n").is_err());
        assert!(read(b"1.0,x\n").is_err());
        assert!(read(b"").unwrap().is_empty());
    }
}
