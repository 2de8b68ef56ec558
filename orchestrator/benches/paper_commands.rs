//! The paper's Figs. 25-26 in its own setting (issue 17 item 5): 2 um commands by
//! intensity on Table 1's one-stripe line with the paper's bases and with every
//! code, beside this project's three-stripe line, read from single frames and from
//! the mean of ten: [`pixelstage::paper::commands`], the same as
//! `pixelstage paper --only "Figs. 25-26"`.
//!
//! Run: `cargo bench -p pixelstage --bench paper_commands` (results in
//! target/bench-paper-commands/results.md and results.json, the plot beside them).

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-paper-commands");
    let s = pixelstage::paper::commands::run(&root).expect("Figs. 25-26");
    pixelstage::paper::write_bench(&root, &s).expect("results");
}
