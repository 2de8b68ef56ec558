//! The paper's online-identification figures in its own setting (issue 17 item
//! 6), Figs. 31-35 and Fig. 36: [`pixelstage::paper::msp`], the same as
//! `pixelstage paper --only "Fig. 36"`.
//!
//! Run: `cargo bench -p pixelstage --bench paper_msp` (results in
//! target/bench-paper-msp/results.md and results.json, plots beside them).

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-paper-msp");
    let s = pixelstage::paper::msp::run(&root).expect("Figs. 31-36");
    pixelstage::paper::write_bench(&root, &s).expect("results");
}
