//! End to end, a few cells of the fault matrix (`pixelstage::faults`; the whole
//! table is the bench `faults`): real processes, real signals, faults from inside a
//! process and a flood from another, in both clocks. Each run recovers by the
//! restart policy or stops with its cause named, loses no telemetry row and leaves
//! no process or iceoryx2 file behind.

mod common;

use pixelstage::faults::{run_cell, Cell, CellResult, Fault};

fn cell(
    clock: &'static str,
    process: &'static str,
    fault: Fault,
    at: u64,
    stop_ms: u64,
) -> CellResult {
    let _serial = common::serial();
    let c = Cell {
        clock,
        process,
        fault,
        at,
        stop_ms,
    };
    let dir = common::scratch(&format!("fault-{clock}-{process}-{fault:?}"));
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_pixelstage-under-test"));
    let tag: String = format!("{}{process}", &clock[..1])
        .chars()
        .take(6)
        .collect();
    let r = run_cell(exe, &c, &dir, &tag).expect("run the cell");
    assert_eq!(r.leftovers, 0, "{r:?}");
    assert_eq!(r.ticks_lost, 0, "{r:?}");
    r
}

#[test]
fn a_motion_process_that_hangs_in_its_tick_is_killed_by_the_watchdog_and_restarted() {
    let r = cell("realtime", "motion", Fault::Hang, 1500, 0);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert_eq!(r.restarts, 1, "{r:?}");
    assert!(r.detail.contains("killed as hung"), "{r:?}");
    // The stage kept its place through the restart (about a second of hang and
    // the path running on: well under the 1.8 mm of a stage sent back to the start).
    assert!(r.max_error_um < 1500.0, "{r:?}");
}

#[test]
fn a_replacement_that_dies_at_once_is_restarted_again() {
    let r = cell("realtime", "supervisor", Fault::DiesAgain, 1500, 0);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert_eq!(r.restarts, 2, "{r:?}");
}

#[test]
fn a_camera_that_exits_0_early_in_lockstep_stops_the_run_and_says_why() {
    let r = cell("lockstep", "camera", Fault::ExitEarly, 3000, 0);
    assert_eq!(r.outcome, "stopped", "{r:?}");
    assert!(
        r.detail.contains("camera") && r.detail.contains("exited successfully"),
        "{r:?}"
    );
}

#[test]
fn a_stopped_locator_in_lockstep_holds_the_clock_and_the_run_goes_on() {
    let r = cell("lockstep", "locator", Fault::Stop, 400, 800);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert_eq!(r.restarts, 0, "{r:?}");
}

#[test]
fn a_flood_of_stale_setpoints_is_dropped_and_the_stage_tracks_on() {
    let r = cell("realtime", "motion", Fault::Flood, 1000, 0);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert!(r.bad_messages > 1000, "{r:?}");
    assert!(r.max_error_um < 50.0, "{r:?}");
}

#[test]
fn a_flood_of_stale_frames_is_dropped_and_never_measured() {
    let r = cell("lockstep", "locator", Fault::Flood, 300, 0);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert!(r.bad_messages > 100, "{r:?}");
    // A stale black frame measured would be a measurement far off (or a rejected
    // one); the error stays that of the undisturbed run.
    assert!(r.max_error_um < 10.0, "{r:?}");
}

#[test]
fn a_motion_process_killed_in_lockstep_is_replaced_without_commanding_the_origin() {
    let r = cell("lockstep", "motion", Fault::Kill, 250, 0);
    assert_eq!(r.outcome, "recovered", "{r:?}");
    assert_eq!(r.restarts, 1, "{r:?}");
    // Before: the replacement commanded (0, 0) until the supervisor's next setpoint
    // reached it, and its plant started at the origin (0.8-2.4 mm of error). Now the
    // error is its start from rest while the path moves on (0.14-0.29 mm).
    assert!(r.max_error_um < 600.0, "{r:?}");
    assert!(r.excursion_um < 50.0, "{r:?}");
}
