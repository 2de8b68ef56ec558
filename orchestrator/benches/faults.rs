//! The fault matrix (`pixelstage::faults`): for each clock, process and fault, real
//! runs of the default launch file (a sink added, every process restarted on
//! failure) with the fault made for real at a random time, `FAULT_REPS` times (2).
//! Printed and written as a table: the outcome (recovered by the restart policy,
//! stopped with its cause named, or bad), the time from detection to the
//! replacement, the largest position error and how far the stage went outside the
//! box of its commanded positions (the safe envelope), telemetry rows lost, messages dropped
//! by the receivers' checks, and processes or iceoryx2 files left behind.
//!
//! Run: `cargo bench -p pixelstage --bench faults` (about 13 minutes; table.md and
//! results.json in target/bench-faults/). `FAULT_REPS=1` halves it;
//! `FAULT_FILTER=lockstep:motion` runs the matching cells only.

use std::fmt::Write as _;
use std::path::PathBuf;

use pixelstage::faults::{cell_dir, run_cell, Cell, Fault, PROCESSES};
use rand::{Rng, SeedableRng};

/// How far outside the box of its commanded positions the stage may go, um.
const ENVELOPE_UM: f64 = 250.0;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-faults");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("bench folder");
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_pixelstage"));
    let reps: usize = std::env::var("FAULT_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2)
        .clamp(1, 20);
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(13);
    let mut table = String::from(
        "| clock | process | fault | when | outcome | restarts | detection to replacement | max error | outside the commanded box | ticks lost | messages dropped | leftovers | detail |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut results = Vec::new();
    let (mut n, mut bad) = (0, 0);
    for clock in ["lockstep", "realtime"] {
        for process in PROCESSES {
            for fault in Fault::ALL.into_iter().filter(|f| f.applies(process)) {
                // FAULT_FILTER=realtime:motion:Kill (any part) runs only matching cells.
                let name = format!("{clock}:{process}:{fault:?}");
                if std::env::var("FAULT_FILTER").is_ok_and(|f| !name.contains(&f)) {
                    continue;
                }
                for rep in 0..reps {
                    // From inside: a tick of the run (lockstep 8 s, realtime 4 s);
                    // from outside: a wall-clock delay after the processes are up
                    // (a lockstep run goes about six times faster than real time).
                    let inside = matches!(fault, Fault::Hang | Fault::ExitEarly);
                    let at = match (inside, clock) {
                        (true, "lockstep") => rng.random_range(2000..6000),
                        (true, _) => rng.random_range(1000..2500),
                        (false, "lockstep") => rng.random_range(200..900),
                        (false, _) => rng.random_range(800..2200),
                    };
                    let cell = Cell {
                        clock,
                        process,
                        fault,
                        at,
                        stop_ms: if fault == Fault::Stop {
                            rng.random_range(100..2000)
                        } else {
                            0
                        },
                    };
                    let dir = cell_dir(&root, &cell, rep);
                    let tag = format!("{n}");
                    let r = match run_cell(&exe, &cell, &dir, &tag) {
                        Ok(r) => r,
                        Err(e) => panic!("{cell:?}: {e:#}"),
                    };
                    n += 1;
                    // The safe envelope: the commanded box, plus what a stale
                    // setpoint may coast (servo::SETPOINT_COAST_S at 1 mm/s) and a
                    // margin.
                    if r.outcome == "bad"
                        || r.leftovers > 0
                        || r.ticks_lost > 0
                        || r.excursion_um > ENVELOPE_UM
                    {
                        bad += 1;
                    }
                    let when = if inside {
                        format!("tick {at}")
                    } else if fault == Fault::Stop {
                        format!("{at} ms, for {} ms", cell.stop_ms)
                    } else {
                        format!("{at} ms")
                    };
                    let line = format!(
                        "| {clock} | {process} | {fault:?} | {when} | {} | {} | {} | {:.1} um | {:.1} um | {} | {} | {} | {} |",
                        r.outcome,
                        r.restarts,
                        r.recover_ms.map_or("-".to_string(), |m| format!("{m:.0} ms")),
                        r.max_error_um,
                        r.excursion_um,
                        r.ticks_lost,
                        r.bad_messages,
                        r.leftovers,
                        r.detail.replace('|', "/").chars().take(160).collect::<String>()
                    );
                    println!("{line}");
                    let _ = writeln!(table, "{line}");
                    results.push(r);
                }
            }
        }
    }
    let _ = writeln!(
        table,
        "\n{n} runs; {bad} bad (outcome bad, ticks lost, leftovers, or over {ENVELOPE_UM} um outside the commanded box)."
    );
    println!("{n} runs; {bad} bad");
    std::fs::write(root.join("table.md"), &table).expect("table");
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&results).expect("json"),
    )
    .expect("results");
}
