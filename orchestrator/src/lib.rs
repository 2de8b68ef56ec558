//! The `pixelstage` command: starts a run from a launch file, is its clock master in
//! lockstep mode, records it and reports on it.
//!
//! `pixelstage run` with no arguments runs the default simulation (deploy/sim.toml,
//! compiled in). The service processes it starts are this same executable with the
//! hidden `service ROLE` subcommand, or any program a launch file names.
//!
//! [`cli`] is the command line; [`run`] the run pipeline (load and validate a
//! launch file, start the processes, drive the clock through [`clock`], record
//! through [`record`]); [`summary`] the report a run leaves.

pub mod agent;
pub mod bench_latency;
pub mod bridge;
pub mod builtin;
pub mod cli;
pub mod clock;
pub mod control_cli;
pub mod echo;
pub mod faults;
pub mod floor;
pub mod fuzz;
pub mod graph;
pub mod identify;
pub mod latency;
pub mod locate_eval;
pub mod paper;
pub mod plan_cli;
pub mod procs;
pub mod record;
pub mod replay;
pub mod report;
pub mod report_html;
pub mod run;
pub mod secure;
pub mod snapshot;
pub mod status;
pub mod summary;
pub mod sweep;
pub mod tap;
pub mod top;
pub mod vision_cli;

pub use cli::{main_entry, Cli};
pub use run::{RunArgs, COMPARE_FEEDBACK_TEXT};

/// The iceoryx2 file prefix of a run (for tools and tests that check for leftovers).
pub fn domain_prefix(run_id: &str) -> String {
    pixelstage_interfaces::names::domain_prefix(run_id)
}
