//! Latency of the running system per channel and end to end, against the raw
//! iceoryx2 floor and a copying Unix socket measured in the same run: runs
//! `pixelstage bench latency` (see `orchestrator/src/bench_latency.rs`).
//!
//! Run: `cargo bench -p pixelstage --bench latency` (results in
//! target/bench-latency: results.md, results.json, percentile plots).

use std::path::PathBuf;
use std::process::Command;

fn main() -> anyhow::Result<()> {
    let out = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-latency");
    let mut args = vec!["bench".to_string(), "latency".to_string()];
    args.extend(["--out".to_string(), out.display().to_string()]);
    // Pass through what cargo bench leaves after `--` (e.g. --quick, --duration 4).
    args.extend(std::env::args().skip(1).filter(|a| a != "--bench"));
    let st = Command::new(env!("CARGO_BIN_EXE_pixelstage"))
        .args(&args)
        .status()?;
    anyhow::ensure!(st.success(), "pixelstage bench latency failed: {st}");
    Ok(())
}
