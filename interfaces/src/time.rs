//! The time base: u64 nanoseconds everywhere.
//!
//! In lockstep mode time is simulated (`tick * tick_ns`); in realtime mode it is
//! CLOCK_MONOTONIC minus the run's epoch.

/// Nanoseconds per millisecond.
pub const NS_PER_MS: u64 = 1_000_000;
/// Nanoseconds per microsecond.
pub const NS_PER_US: u64 = 1_000;
/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec we pass; CLOCK_MONOTONIC is
    // always available on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// Seconds as f64 from ns.
pub fn secs(t_ns: u64) -> f64 {
    t_ns as f64 * 1e-9
}
