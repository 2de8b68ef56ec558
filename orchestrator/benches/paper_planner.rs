//! The paper's predictive planner in its own setting (issue 17 item 2), Figs.
//! 15-22: the held display against the planner's corrections on a servo chosen by
//! the stability condition, the boundary swept through the full system (lockstep)
//! against the analytic one, and the project's additions on one table:
//! [`pixelstage::paper::planner`], the same as `pixelstage paper --only "Figs. 15-22"`.
//!
//! Run: `cargo bench -p pixelstage --bench paper_planner` (results in
//! target/bench-paper-planner/results.md and results.json, plots and runs beside
//! them).

use std::path::{Path, PathBuf};

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-paper-planner");
    let s =
        pixelstage::paper::planner::run_with(&root, Path::new(env!("CARGO_BIN_EXE_pixelstage")))
            .expect("Figs. 15-22");
    pixelstage::paper::write_bench(&root, &s).expect("results");
}
