//! The latencies a run's processes recorded (realtime runs): read from the files they
//! leave in the run's log folder, merged per series and receiving process, reported
//! as percentiles and as percentile plots.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result};
use hdrhistogram::Histogram;
use pixelstage_node::latency as lat;

use crate::report::{self, Series};

/// Percentiles of a latency histogram, us.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct Quantiles {
    /// Samples.
    pub n: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Quantiles {
    /// Of a histogram in ns.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let q = |p: f64| h.value_at_quantile(p) as f64 * 1e-3;
        Self {
            n: h.len(),
            p50_us: q(0.5),
            p90_us: q(0.9),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: h.max() as f64 * 1e-3,
        }
    }
}

/// Every process's histograms in `log_dir`, merged over generations: key
/// `"series@process"` (for example `frames@locator`).
pub fn collect(log_dir: &Path) -> Result<BTreeMap<String, Histogram<u64>>> {
    let mut out: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    let Ok(rd) = std::fs::read_dir(log_dir) else {
        return Ok(out);
    };
    // latency-PROCESS-GENERATION.hlog (a process name may hold '-').
    let mut files: Vec<(std::path::PathBuf, String)> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let n = p.file_name()?.to_str()?;
            let stem = n.strip_prefix("latency-")?.strip_suffix(".hlog")?;
            let (process, generation) = stem.rsplit_once('-')?;
            generation.parse::<u32>().ok()?;
            let process = process.to_string();
            Some((p, process))
        })
        .collect();
    files.sort();
    for (f, process) in files {
        let size = std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
        if size > lat::MAX_LOG_BYTES as u64 {
            anyhow::bail!(
                "{}: {size} bytes, more than the {} of a latency log",
                f.display(),
                lat::MAX_LOG_BYTES
            );
        }
        let bytes = std::fs::read(&f).with_context(|| format!("cannot read {}", f.display()))?;
        let series = lat::read(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: not a latency log: {e}", f.display()))?;
        for (name, h) in series {
            let key = format!("{name}@{process}");
            match out.get_mut(&key) {
                Some(m) => {
                    let _ = m.add(&h);
                }
                None => {
                    out.insert(key, h);
                }
            }
        }
    }
    Ok(out)
}

/// The percentile curve of `h`: x = "nines" (-log10(1 - q): 1 is p90, 3 is p99.9),
/// y = log10 of the latency in us.
pub fn curve(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let mut pts = Vec::new();
    if h.is_empty() {
        return pts;
    }
    let max_nines = (h.len() as f64).log10().max(1.0);
    let mut x = 0.0;
    while x <= max_nines + 1e-9 {
        let q = 1.0 - 10f64.powf(-x);
        let v = h.value_at_quantile(q).max(1) as f64 * 1e-3;
        pts.push((x, v.log10()));
        x += 0.05;
    }
    pts.push((max_nines + 0.05, (h.max().max(1) as f64 * 1e-3).log10()));
    pts
}

/// Plot the percentile curves of several labelled histograms into one PNG.
pub fn plot<'a, K: AsRef<str> + 'a>(
    file: &Path,
    title: &str,
    curves: impl IntoIterator<Item = (&'a K, &'a Histogram<u64>)>,
) -> Result<()> {
    let series: Vec<Series> = curves
        .into_iter()
        .enumerate()
        .map(|(i, (label, h))| Series {
            label: label.as_ref(),
            points: curve(h),
            color: report::PALETTE[i % report::PALETTE.len()],
            markers: false,
        })
        .collect();
    report::plot_series(
        file,
        title,
        "percentile, nines (1 = p90, 2 = p99, 3 = p99.9)",
        "log10 latency, us",
        &series,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curve_rises_to_the_maximum() {
        let mut h = Histogram::<u64>::new_with_bounds(1, lat::MAX_NS, 3).unwrap();
        for v in 1..=10_000u64 {
            h.record(v * 100).unwrap();
        }
        let c = curve(&h);
        assert!(c.windows(2).all(|w| w[1].1 >= w[0].1 - 1e-12));
        let top = c.last().unwrap().1;
        assert!(
            (top - (1_000_000.0f64 * 1e-3).log10()).abs() < 0.01,
            "{top}"
        );
        let q = Quantiles::of(&h);
        assert!((q.p50_us - 500.0).abs() < 1.0, "{q:?}");
        assert!((q.p999_us - 999.0).abs() < 2.0, "{q:?}");
    }
}
