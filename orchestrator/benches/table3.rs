//! Table 3 under every definition of rise and settling time (issue 17 item 4):
//! [`pixelstage::paper::table3`], the same as `pixelstage paper --only "Table 3"`.
//!
//! Run: `cargo bench -p pixelstage --bench table3` (results in
//! target/bench-table3/results.md and results.json, the responses in
//! responses.png).

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-table3");
    let s = pixelstage::paper::table3::run(&root).expect("Table 3");
    pixelstage::paper::write_bench(&root, &s).expect("results");
}
