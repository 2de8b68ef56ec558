//! Every message that crosses a process boundary.
//!
//! All types are `#[repr(C)]`, plain old data and [`ZeroCopySend`], so iceoryx2
//! moves them through shared memory without serialisation. Each one starts with a
//! [`Stamp`]: the time it is valid for, when it was published, a sequence number
//! and the generation of the process that wrote it.
//!
//! ```
//! use pixelstage_interfaces::msg::{Stamp, Setpoint};
//! let sp = Setpoint { stamp: Stamp { t_ns: 1_000_000, ..Stamp::default() }, x_um: 5.0, ..Setpoint::default() };
//! assert_eq!(sp.stamp.t_ns, 1_000_000);
//! ```

use iceoryx2::prelude::ZeroCopySend;

/// Header carried by every message.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[repr(C)]
pub struct Stamp {
    /// Time the content is valid for, ns on the run's time base (exposure time for a
    /// frame and for the measurement made from it).
    pub t_ns: u64,
    /// Time the message was published, ns on the run's time base. In lockstep mode
    /// this is the simulated time of the tick during which it was written; receivers
    /// use it to consume only what was published before the tick they handle.
    pub pub_ns: u64,
    /// Per-publisher sequence number, starting at 0.
    pub seq: u64,
    /// Generation of the publishing process (0 for the first start; raised on each
    /// restart or swap) so that receivers can drop a replaced process's late messages.
    pub generation: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// Clock master -> worker: handle tick `tick` (lockstep mode only).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("pixelstage::Tick")]
#[repr(C)]
pub struct Tick {
    /// `stamp.t_ns` is the simulated time of the tick.
    pub stamp: Stamp,
    /// Tick index; `t_ns = tick * tick_ns`.
    pub tick: u64,
    /// Non-zero: the run is over; acknowledge and exit.
    pub stop: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// Worker -> clock master: the tick is handled (or, with `tick == READY`, the worker
/// has created all its ports and is ready for tick 0).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("pixelstage::Ack")]
#[repr(C)]
pub struct Ack {
    /// Header.
    pub stamp: Stamp,
    /// Index of the worker in the launch file's process list.
    pub worker: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The tick acknowledged, or [`Ack::READY`].
    pub tick: u64,
    /// The next tick at which this worker must run on its own schedule
    /// (`u64::MAX`: only when woken by data).
    pub next_due: u64,
    /// Bit mask of [`crate::names::Channel`]s this worker published on during the tick.
    pub published: u64,
    /// Bit mask of channels whose publication should wake this worker on the next
    /// tick (sent with the ready acknowledgement).
    pub wake_on: u64,
}

impl Ack {
    /// Tick value of the ready acknowledgement sent once before tick 0.
    pub const READY: u64 = u64::MAX;
}

/// Orchestrator -> all (realtime mode): start at `epoch_ns` on CLOCK_MONOTONIC, or stop.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("pixelstage::Control")]
#[repr(C)]
pub struct Control {
    /// Header.
    pub stamp: Stamp,
    /// CLOCK_MONOTONIC time, ns, that is t = 0 of the run.
    pub epoch_ns: u64,
    /// Non-zero: stop now.
    pub stop: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// Supervisor -> vision: what the LCD shows from `stamp.t_ns` on.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::Display")]
#[repr(C)]
pub struct Display {
    /// `stamp.t_ns`: the time from which the LCD shows this state.
    pub stamp: Stamp,
    /// Target centre on the LCD, um, in stage coordinates (x right, y up), relative to
    /// the point of the LCD that sits on the camera's axis when the stage is at 0.
    pub target_x_um: f64,
    /// See `target_x_um`.
    pub target_y_um: f64,
}

/// Supervisor -> motion: the desired stage motion over one display period, as the
/// positions and velocities at its two ends (`stamp.t_ns` and `end_ns`); the servo
/// loop interpolates between them (cubic Hermite) every tick and feeds forward the
/// interpolant's velocity and acceleration.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::Setpoint")]
#[repr(C)]
pub struct Setpoint {
    /// `stamp.t_ns`: the start of the segment.
    pub stamp: Stamp,
    /// End of the segment, ns.
    pub end_ns: u64,
    /// Desired stage position at the start, um.
    pub x_um: f64,
    /// Desired stage position at the start, um.
    pub y_um: f64,
    /// Desired velocity at the start, um/s.
    pub vx_um_s: f64,
    /// Desired velocity at the start, um/s.
    pub vy_um_s: f64,
    /// Desired position at the end, um.
    pub end_x_um: f64,
    /// Desired position at the end, um.
    pub end_y_um: f64,
    /// Desired velocity at the end, um/s.
    pub end_vx_um_s: f64,
    /// Desired velocity at the end, um/s.
    pub end_vy_um_s: f64,
}

/// Pixel formats of [`FrameHeader::format`].
pub mod pixel_format {
    /// 8-bit monochrome, one byte per pixel.
    pub const MONO8: u32 = 0;
}

/// Camera -> locator, recorder: header of a frame; the pixels follow as the `[u8]`
/// payload of the same sample (`stride * height` bytes).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// `stamp.t_ns`: the middle of the exposure; `stamp.seq`: the frame number.
    pub stamp: Stamp,
    /// Exposure time, ns.
    pub exposure_ns: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// One of [`pixel_format`].
    pub format: u32,
    /// What the LCD showed during the exposure (the display state's target, um), so
    /// the locator can turn the image position into a stage position.
    pub display_x_um: f64,
    /// See `display_x_um`.
    pub display_y_um: f64,
    /// Sequence number of the display state shown.
    pub display_seq: u64,
}

/// Status of a [`Measurement`]: typed on both sides, a `u32` code on the wire
/// ([`Status::code`], read back by [`Measurement::status`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Status {
    /// Target found; the measurement is valid.
    Ok = 0,
    /// No target in the frame.
    NotFound = 1,
    /// A target-like structure, but too little contrast to trust.
    LowContrast = 2,
    /// The line fit did not converge or too few edge points.
    FitFailed = 3,
    /// Two or more targets of similar strength in the frame.
    Ambiguous = 4,
}

impl Status {
    /// Every status.
    pub const ALL: [Status; 5] = [
        Status::Ok,
        Status::NotFound,
        Status::LowContrast,
        Status::FitFailed,
        Status::Ambiguous,
    ];

    /// Its code on the wire.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// The status of wire code `code`, if it is one.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.code() == code)
    }

    /// Its name in reports (`ok`, `not_found`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::NotFound => "not_found",
            Status::LowContrast => "low_contrast",
            Status::FitFailed => "fit_failed",
            Status::Ambiguous => "ambiguous",
        }
    }
}

/// The statuses by their wire names, as constants.
pub mod status {
    use super::Status;
    /// [`Status::Ok`].
    pub const OK: Status = Status::Ok;
    /// [`Status::NotFound`].
    pub const NOT_FOUND: Status = Status::NotFound;
    /// [`Status::LowContrast`].
    pub const LOW_CONTRAST: Status = Status::LowContrast;
    /// [`Status::FitFailed`].
    pub const FIT_FAILED: Status = Status::FitFailed;
    /// [`Status::Ambiguous`].
    pub const AMBIGUOUS: Status = Status::Ambiguous;
}

/// Vision -> motion, supervisor: where the camera saw the target.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::Measurement")]
#[repr(C)]
pub struct Measurement {
    /// `stamp.t_ns`: the exposure time of the frame; `stamp.seq`: measurement number.
    pub stamp: Stamp,
    /// Sequence number of the frame measured.
    pub frame_seq: u64,
    /// Earliest time, ns, at which the servo loop may act on it (exposure + tau).
    pub release_ns: u64,
    /// Stage move that brings the target onto the principal point, um (x right, y up).
    pub err_x_um: f64,
    /// See `err_x_um`.
    pub err_y_um: f64,
    /// Measured stage position, um: the target's position on the camera minus where
    /// the display showed it.
    pub pos_x_um: f64,
    /// See `pos_x_um`.
    pub pos_y_um: f64,
    /// Target position in the image, px (origin at the centre of the top-left pixel,
    /// x right, y down).
    pub x_px: f64,
    /// See `x_px`.
    pub y_px: f64,
    /// Target rotation, rad (positive: the horizontal line's right end goes up).
    pub theta_rad: f64,
    /// Object-side size of one camera pixel, um/px.
    pub um_per_px: f64,
    /// Covariance of (pos_x, pos_y), um^2: [xx, xy, yy].
    pub cov_um2: [f64; 3],
    /// A [`Status`] code ([`Status::code`]); read it with [`Measurement::status`].
    pub status: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl Measurement {
    /// Its status; `None` for a code that is none (a message from another build,
    /// or hostile).
    pub fn status(&self) -> Option<Status> {
        Status::from_code(self.status)
    }

    /// Whether its status is [`Status::Ok`].
    pub fn is_ok(&self) -> bool {
        self.status == Status::Ok.code()
    }
}

/// Motion -> supervisor, recorder: one servo tick.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::Telemetry")]
#[repr(C)]
pub struct Telemetry {
    /// `stamp.t_ns`: the tick's time; `stamp.seq`: the tick index.
    pub stamp: Stamp,
    /// Commanded stage position at this tick, um.
    pub cmd_x_um: f64,
    /// See `cmd_x_um`.
    pub cmd_y_um: f64,
    /// True stage position (simulation only; NaN on hardware), um.
    pub true_x_um: f64,
    /// See `true_x_um`.
    pub true_y_um: f64,
    /// Latest measured stage position the loop acts on, um (NaN before the first).
    pub meas_x_um: f64,
    /// See `meas_x_um`.
    pub meas_y_um: f64,
    /// Encoder reading of each axis, um.
    pub enc_x_um: f64,
    /// See `enc_x_um`.
    pub enc_y_um: f64,
    /// Error the controller acts on, um.
    pub ctrl_err_x_um: f64,
    /// See `ctrl_err_x_um`.
    pub ctrl_err_y_um: f64,
    /// Drive command applied, V.
    pub u_x_v: f64,
    /// See `u_x_v`.
    pub u_y_v: f64,
    /// Valid measurements received so far.
    pub measurements: u64,
    /// Measurements rejected so far (bad status, stale, out of range).
    pub rejected: u64,
    /// Servo ticks missed so far (realtime mode: the loop woke too late); the plant
    /// kept moving under the held drive command through them.
    pub missed_ticks: u64,
    /// Watchdog state: 0 acting on fresh measurements, 1 running on the predictor,
    /// 2 holding position on the encoders.
    pub watchdog: u64,
    /// Ticks spent predicting or holding so far.
    pub watchdog_ticks: u64,
    /// Realtime mode: how late the servo loop woke for this tick, ns (0 in lockstep).
    pub tick_late_ns: u64,
    /// Plant models the predictor has adopted so far (modified Smith predictor).
    pub models_adopted: u64,
    /// Generation of the vision process whose measurements the loop acts on.
    pub meas_generation: u64,
    /// Measurements dropped because a newer generation had already spoken.
    pub stale_generation: u64,
    /// Setpoints dropped (for a time before the one held, or not finite).
    pub bad_setpoints: u64,
    /// Simulation: each axis's plant state after the tick (5 numbers an axis, their
    /// meaning the plant's own), so that a replacement motion process continues
    /// the same motion.
    pub plant_state: [f64; 10],
}

/// `pixelstage swap` -> orchestrator: replace the running process of `role` by the
/// standby entry `entry`, or (when `binary` is set) by that program with `args`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pixelstage::SwapRequest")]
#[repr(C)]
pub struct SwapRequest {
    /// Request id (the CLI's pid and a counter), echoed in the reply.
    pub id: u64,
    /// Role, NUL-padded ASCII.
    pub role: [u8; 16],
    /// Standby entry name, NUL-padded ASCII (empty when `binary` is given).
    pub entry: [u8; 32],
    /// Absolute path of the replacement program, NUL-padded ("builtin": the
    /// service compiled into `pixelstage`); empty: use `entry`.
    pub binary: [u8; 256],
    /// Its arguments, separated by [`SwapRequest::ARG_SEPARATOR`], NUL-padded.
    pub args: [u8; 512],
}

impl SwapRequest {
    /// Separates the arguments in `args` (ASCII unit separator).
    pub const ARG_SEPARATOR: char = '\u{1f}';
}

impl Default for SwapRequest {
    fn default() -> Self {
        Self {
            id: 0,
            role: [0; 16],
            entry: [0; 32],
            binary: [0; 256],
            args: [0; 512],
        }
    }
}

/// Orchestrator -> `pixelstage swap`: the outcome of a request.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pixelstage::SwapReply")]
#[repr(C)]
pub struct SwapReply {
    /// The request's id.
    pub id: u64,
    /// 1: swapped; 0: refused or failed (the old process keeps running).
    pub ok: u64,
    /// What happened, NUL-padded UTF-8.
    pub message: [u8; 240],
}

impl Default for SwapReply {
    fn default() -> Self {
        Self {
            id: 0,
            ok: 0,
            message: [0; 240],
        }
    }
}

/// Copy `s` into a NUL-padded fixed field (truncated to fit).
pub fn to_field<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let b = s.as_bytes();
    let n = b.len().min(N);
    out[..n].copy_from_slice(&b[..n]);
    out
}

/// The text of a NUL-padded fixed field.
pub fn from_field(f: &[u8]) -> String {
    let end = f.iter().position(|&c| c == 0).unwrap_or(f.len());
    String::from_utf8_lossy(&f[..end]).into_owned()
}

/// Supervisor -> motion: a plant model identified online for one axis, in the form
/// of Eq. 12 (u in V, y in mm, 1 ms samples).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::PlantModel")]
#[repr(C)]
pub struct PlantModel {
    /// `stamp.t_ns`: the tick whose data the estimate includes; `stamp.seq`: the
    /// version (1, 2, ... per axis).
    pub stamp: Stamp,
    /// Axis: 0 = X, 1 = Y.
    pub axis: u64,
    /// Numerator (z^2, z, 1), mm/V.
    pub b: [f64; 3],
    /// Denominator below z^3 (z^2, z, 1).
    pub a: [f64; 3],
    /// Steady velocity gain, mm/s per V.
    pub kv_mm_s_per_v: f64,
    /// Mechanical time constant, s.
    pub tau_m_s: f64,
}

/// Motion (plant) -> camera: the true stage pose (simulation only).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
)]
#[type_name("pixelstage::StageTruth")]
#[repr(C)]
pub struct StageTruth {
    /// `stamp.t_ns`: the time the pose is valid for.
    pub stamp: Stamp,
    /// Stage position, um.
    pub x_um: f64,
    /// Stage position, um.
    pub y_um: f64,
    /// Stage rotation about Z, rad.
    pub theta_rad: f64,
}

/// The latency series a process records (realtime runs): one per data channel
/// (publish to receive), then the two stages of the vision chain.
pub mod series {
    /// Number of series: the seven channels, then the two chain stages.
    pub const COUNT: usize = 9;
    /// Frame exposure (its mid-time) to the measurement made from it being published.
    pub const EXPOSURE_TO_MEASUREMENT: usize = 7;
    /// Frame exposure to the drive command computed from its measurement being applied.
    pub const EXPOSURE_TO_DRIVE: usize = 8;

    /// The series' names, as in reports.
    pub const NAMES: [&str; COUNT] = [
        "display",
        "frames",
        "measurement",
        "setpoint",
        "telemetry",
        "stage-truth",
        "plant-model",
        "exposure-to-measurement",
        "exposure-to-drive",
    ];
}

/// One latency series over a heartbeat interval, ns.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
pub struct SeriesLatency {
    /// Samples in the interval (0: nothing received).
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// Largest.
    pub max_ns: u64,
}

/// Every process -> orchestrator, status tools: I am alive, and this is how I run.
/// Sent every `run.heartbeat_ms` of wall-clock time from the process's main loop, so
/// a process that hangs stops sending it.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("pixelstage::Heartbeat")]
#[repr(C)]
pub struct Heartbeat {
    /// `stamp.pub_ns`: CLOCK_MONOTONIC when sent; `stamp.generation`: the sender's.
    pub stamp: Stamp,
    /// Index of the process in the launch file's process list.
    pub worker: u32,
    /// Its pid.
    pub pid: u32,
    /// Times it was restarted by its policy before this generation.
    pub restarts: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Ticks handled since start.
    pub ticks: u64,
    /// Ticks handled per second of wall-clock time over the last interval.
    pub rate_hz: f64,
    /// How late its latest tick woke, ns (realtime).
    pub late_ns: u64,
    /// Per [`series`]: the latency over the last interval (realtime runs).
    pub latency: [SeriesLatency; series::COUNT],
    /// Messages dropped so far per data channel (in `names::Channel::ALL`'s order):
    /// they failed their [`check::Check`] or went back in sequence or time.
    pub bad_messages: [u64; 7],
    /// Its name in the launch file, NUL-padded.
    pub name: [u8; 32],
}

#[cfg(test)]
mod status_tests {
    use super::*;

    #[test]
    fn a_status_survives_the_wire_and_an_unknown_code_is_none() {
        for st in Status::ALL {
            let m = Measurement {
                status: st.code(),
                ..Measurement::default()
            };
            assert_eq!(m.status(), Some(st));
            assert_eq!(m.is_ok(), st == Status::Ok);
        }
        let names: Vec<&str> = Status::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(
            names,
            ["ok", "not_found", "low_contrast", "fit_failed", "ambiguous"]
        );
        assert_eq!(Status::from_code(5), None);
        assert_eq!(Status::from_code(u32::MAX), None);
    }
}

/// Checks of a message's own fields, applied by every receiver before it acts on
/// one (`pixelstage_node::Inbox`): a message that fails is counted and dropped.
pub mod check {
    use super::{Display, Measurement, PlantModel, Setpoint, StageTruth, Status, Telemetry};

    /// The largest position a message may carry, um (1 m: beyond any display).
    pub const MAX_POS_UM: f64 = 1e6;
    /// The largest speed a message may carry, um/s (10 m/s).
    pub const MAX_SPEED_UM_S: f64 = 1e7;
    /// The longest setpoint segment, ns (a display update is at most 10 s).
    pub const MAX_SEGMENT_NS: u64 = 10_000_000_000;

    /// What is wrong with a message, if anything.
    pub trait Check {
        /// The first problem found, as a short reason.
        fn problem(&self) -> Option<&'static str>;
        /// The stream of the message within its channel whose sequence numbers
        /// increase (the axis of a plant model; 0 otherwise).
        fn stream(&self) -> u64 {
            0
        }
    }

    fn positions(v: &[f64]) -> bool {
        v.iter().all(|x| x.is_finite() && x.abs() <= MAX_POS_UM)
    }

    fn speeds(v: &[f64]) -> bool {
        v.iter().all(|x| x.is_finite() && x.abs() <= MAX_SPEED_UM_S)
    }

    impl Check for Setpoint {
        fn problem(&self) -> Option<&'static str> {
            if !positions(&[self.x_um, self.y_um, self.end_x_um, self.end_y_um]) {
                return Some("a position that is not finite or beyond 1 m");
            }
            if !speeds(&[
                self.vx_um_s,
                self.vy_um_s,
                self.end_vx_um_s,
                self.end_vy_um_s,
            ]) {
                return Some("a velocity that is not finite or beyond 10 m/s");
            }
            if self.end_ns < self.stamp.t_ns || self.end_ns - self.stamp.t_ns > MAX_SEGMENT_NS {
                return Some("a segment that ends before it starts or lasts over 10 s");
            }
            None
        }
    }

    impl Check for Measurement {
        fn problem(&self) -> Option<&'static str> {
            let Some(st) = self.status() else {
                return Some("an unknown status");
            };
            if self.release_ns < self.stamp.t_ns {
                return Some("released before its exposure");
            }
            if st == Status::Ok {
                if !positions(&[self.err_x_um, self.err_y_um, self.pos_x_um, self.pos_y_um]) {
                    return Some("a position that is not finite or beyond 1 m");
                }
                let [xx, xy, yy] = self.cov_um2;
                if !(xx.is_finite() && xy.is_finite() && yy.is_finite() && xx >= 0.0 && yy >= 0.0) {
                    return Some("a covariance that is not finite or negative");
                }
                if !(self.x_px.is_finite() && self.y_px.is_finite() && self.theta_rad.is_finite()) {
                    return Some("an image position or angle that is not finite");
                }
            }
            None
        }
    }

    impl Check for PlantModel {
        fn problem(&self) -> Option<&'static str> {
            if self.axis > 1 {
                return Some("an axis other than 0 (x) or 1 (y)");
            }
            if !self.a.iter().chain(&self.b).all(|v| v.is_finite()) {
                return Some("coefficients that are not finite");
            }
            None
        }
        fn stream(&self) -> u64 {
            self.axis
        }
    }

    impl Check for StageTruth {
        fn problem(&self) -> Option<&'static str> {
            if !positions(&[self.x_um, self.y_um]) || !self.theta_rad.is_finite() {
                return Some("a pose that is not finite or beyond 1 m");
            }
            None
        }
    }

    impl Check for Display {
        fn problem(&self) -> Option<&'static str> {
            if !positions(&[self.target_x_um, self.target_y_um]) {
                return Some("a target position that is not finite or beyond 1 m");
            }
            None
        }
    }

    impl Check for Telemetry {
        fn problem(&self) -> Option<&'static str> {
            if !positions(&[self.cmd_x_um, self.cmd_y_um]) {
                return Some("a commanded position that is not finite or beyond 1 m");
            }
            if !(self.u_x_v.is_finite() && self.u_y_v.is_finite()) {
                return Some("a drive command that is not finite");
            }
            None
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn hostile_messages_are_named_and_good_ones_pass() {
            let good = Setpoint {
                end_ns: 10_000_000,
                ..Setpoint::default()
            };
            assert_eq!(good.problem(), None);
            for bad in [
                Setpoint {
                    x_um: f64::NAN,
                    ..good
                },
                Setpoint {
                    end_y_um: 1e300,
                    ..good
                },
                Setpoint {
                    vx_um_s: f64::INFINITY,
                    ..good
                },
                Setpoint {
                    end_ns: 0,
                    stamp: super::super::Stamp {
                        t_ns: 5,
                        ..Default::default()
                    },
                    ..good
                },
                Setpoint {
                    end_ns: u64::MAX,
                    ..good
                },
            ] {
                assert!(bad.problem().is_some(), "{bad:?}");
            }
            let m = Measurement {
                release_ns: 1,
                ..Measurement::default()
            };
            assert_eq!(m.problem(), None);
            assert!(Measurement { status: 99, ..m }.problem().is_some());
            assert!(Measurement {
                pos_x_um: f64::NAN,
                ..m
            }
            .problem()
            .is_some());
            assert!(Measurement {
                cov_um2: [-1.0, 0.0, 1.0],
                ..m
            }
            .problem()
            .is_some());
            // A measurement without a target may carry NaN positions.
            let lost = Measurement {
                status: Status::NotFound.code(),
                pos_x_um: f64::NAN,
                ..m
            };
            assert_eq!(lost.problem(), None);
            assert!(PlantModel {
                axis: 2,
                ..PlantModel::default()
            }
            .problem()
            .is_some());
            assert!(PlantModel {
                a: [f64::NAN, 0.0, 0.0],
                ..PlantModel::default()
            }
            .problem()
            .is_some());
            assert_eq!(
                PlantModel {
                    axis: 1,
                    ..PlantModel::default()
                }
                .stream(),
                1
            );
            assert!(StageTruth {
                theta_rad: f64::NAN,
                ..StageTruth::default()
            }
            .problem()
            .is_some());
            assert!(Display {
                target_y_um: f64::INFINITY,
                ..Display::default()
            }
            .problem()
            .is_some());
            assert!(Telemetry {
                u_x_v: f64::NAN,
                ..Telemetry::default()
            }
            .problem()
            .is_some());
        }
    }
}
