//! The launch file: a TOML document that says which processes to start and every
//! parameter of the experiment. `deploy/sim.toml` is the default and documents each
//! field.
//!
//! A launch file is parsed and validated whole before anything starts; every error
//! names the file, the line and the field. Every numeric field has a lower and an
//! upper bound (NaN and infinities are refused), derived from what the simulation
//! sizes or computes by it, so that a valid file keeps memory and time finite; the
//! file itself is at most [`MAX_LAUNCH_BYTES`], so validating it is bounded too.
//!
//! ```
//! use pixelstage_interfaces::launch::Launch;
//! let text = r#"
//! [[process]]
//! name = "motion"
//! role = "motion"
//! "#;
//! let err = Launch::parse(text, "x.toml").unwrap_err().to_string();
//! assert!(err.contains("x.toml"), "{err}");
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::time::{NS_PER_MS, NS_PER_US};

/// A launch file could not be used; the message names file, line and field.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The file could not be read.
    #[error("{file}: cannot read: {err}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        err: std::io::Error,
    },
    /// The file is larger than a launch file may be ([`MAX_LAUNCH_BYTES`]).
    #[error("{file}: {size} bytes or more, larger than the {MAX_LAUNCH_BYTES} bytes (1 MiB) a launch file may be")]
    TooLarge {
        /// The file.
        file: String,
        /// Its size, bytes (at least).
        size: u64,
    },
    /// The TOML did not parse or did not match the schema (unknown field, wrong type).
    #[error("{file}:{line}:{column}: {message}")]
    Syntax {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What was wrong.
        message: String,
    },
    /// A value is out of its range or inconsistent with another.
    #[error("{file}:{line}: {field} = {value}: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// 1-based line of the field (0 when the field is absent and its default is at fault).
        line: usize,
        /// `section.key` of the field.
        field: String,
        /// The value found.
        value: String,
        /// What is wrong with it.
        message: String,
    },
}

/// Longest run, s: a day.
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Latest time a square or circle path may end, s: a day less a second, as a toolpath
/// file (the supervisor samples a path every 1 ms up to its end to check its travel).
pub const MAX_PATH_END_S: f64 = 86_399.0;

/// Largest launch file, bytes (1 MiB; the default is about 8 kB): parsing and
/// validating it is linear in its size.
pub const MAX_LAUNCH_BYTES: usize = 1 << 20;

/// Longest vision delay, ms (the paper's are 100 to 300 ms).
pub const MAX_DELAY_MS: f64 = 10_000.0;

/// Longest camera frame period, ms.
pub const MAX_FRAME_PERIOD_MS: f64 = 10_000.0;

/// Longest display update period, ms.
pub const MAX_UPDATE_MS: f64 = 10_000.0;

/// Most camera frames in flight over the vision delay (tau / frame period).
pub const MAX_FRAMES_IN_FLIGHT: u64 = 1000;

/// Most pixels of a camera frame (16 Mpx).
pub const MAX_FRAME_PIXELS: u64 = 16 << 20;

/// Most pixel exposures of the flat-field calibration (frames x pixels), 2^32.
pub const MAX_FLAT_FIELD_PIXELS: u64 = 1 << 32;

/// Farthest a target reaches from its centre, LCD pixels: its LCD window then has
/// 3 x 1025^2 stripes (about 28 MB with their radiances).
pub const MAX_TARGET_PX: u32 = 512;

/// The camera's view bounds a target's reach, but never below this, LCD pixels (the
/// default camera sees 62 LCD pixels along its diagonal).
pub const MIN_VIEW_PX: u32 = 64;

/// Most display updates the model planner plans ahead (a point each).
pub const MAX_PLANNED_UPDATES: f64 = 1e6;

/// The clock the run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// The orchestrator steps every process through simulated ticks: reproducible.
    Lockstep,
    /// Every process runs on CLOCK_MONOTONIC at its own period.
    Realtime,
}

/// `[run]`: the run as a whole.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Simulated (lockstep) or wall-clock (realtime) duration, s.
    pub duration_s: f64,
    /// Clock mode.
    pub clock: ClockMode,
    /// Servo tick, us: the quantum of simulated time.
    pub tick_us: u64,
    /// Seed of every random number (sensor noise).
    pub seed: u64,
    /// How long a waiting process busy-polls before it blocks on an event, us.
    pub spin_us: u64,
    /// How long the orchestrator waits for a process to attach or acknowledge, ms.
    pub ack_timeout_ms: u64,
    /// Realtime runs: how a process that is woken by data (the locator) waits for it.
    pub wait: WaitKind,
    /// Every process sends a heartbeat this often (wall-clock), ms.
    pub heartbeat_ms: u64,
    /// Realtime runs: a process whose heartbeats stop for this long is taken as hung,
    /// killed, and restarted by its policy; 0: never.
    pub heartbeat_timeout_ms: u64,
    /// Programs other than those beside the pixelstage executable that a process
    /// `binary` or `pixelstage swap --binary` may start: paths of programs, or of
    /// folders (ending in `/`) whose programs may all run. Anything else is refused.
    pub allow_programs: Vec<String>,
    /// A run over hosts: the frames may cross hosts (one zenoh message per frame,
    /// width x height bytes for 8-bit frames); otherwise a launch file that would send them
    /// across is refused.
    pub frames_cross_hosts: bool,
}

/// Most entries of `[run] allow_programs`.
pub const MAX_ALLOWED_PROGRAMS: usize = 64;

/// How a process woken by data waits for it in a realtime run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaitKind {
    /// Look for new data at every servo tick (sleeping in between).
    Poll,
    /// Block until the publisher's event says there is data (iceoryx2 WaitSet).
    Event,
    /// Spin-then-wait: block until shortly before the next arrival expected from the
    /// arrivals so far, busy-poll from there (`spin_us` plus the arrivals' jitter on
    /// each side), then block on the event.
    Spin,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            duration_s: 10.0,
            clock: ClockMode::Lockstep,
            tick_us: 1000,
            seed: 1,
            spin_us: 50,
            ack_timeout_ms: 10_000,
            wait: WaitKind::Event,
            heartbeat_ms: 100,
            heartbeat_timeout_ms: 1000,
            allow_programs: Vec::new(),
            frames_cross_hosts: false,
        }
    }
}

/// The path kinds the supervisor can follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PathKind {
    /// A square of side `size_mm` starting at the origin, counter-clockwise.
    Square,
    /// A circle of diameter `size_mm` through the origin.
    Circle,
    /// A step from the origin to (`x_mm`, `y_mm`) at t = 0.
    Step,
    /// Points t,x,y from the CSV file `file`.
    Csv,
    /// A G-code part program in `file` (G0 G1 G2 G3, F, G20/G21, G90/G91).
    Gcode,
}

/// `[path]`: what the stage should do.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathSection {
    /// Kind of path.
    pub kind: PathKind,
    /// Square side or circle diameter, mm.
    pub size_mm: f64,
    /// Feed rate along the path, mm/s.
    pub speed_mm_s: f64,
    /// Acceleration limit, mm/s^2.
    pub accel_mm_s2: f64,
    /// Step target, mm.
    pub x_mm: f64,
    /// Step target, mm.
    pub y_mm: f64,
    /// Time before the path starts, s.
    pub start_s: f64,
    /// CSV or G-code file (`kind = "csv"` / `"gcode"`), relative to the launch file's
    /// folder.
    pub file: Option<PathBuf>,
    /// Path planning: plain display of the path, or the paper's predictive planner
    /// with smooth or instantaneous correction.
    pub planner: PlannerKind,
    /// The planner's display command step (pixelation), um.
    pub planner_step_um: f64,
}

/// Path planners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    /// The path as it is (the baseline).
    Plain,
    /// The predictive planner, smooth correction.
    Smooth,
    /// The predictive planner, instantaneous correction as printed
    /// (`x^_c = x^_v - e^_c`).
    Instantaneous,
    /// The predictive planner, instantaneous correction read sign-consistently
    /// (`x^_c = x^_v + e^_c`: the correcting point on the display position).
    Consistent,
    /// The paper's baseline (section 6, Step 2, Fig. 17): the display updated once
    /// every tau and held in between, the setpoint the held point (no velocity).
    Held,
    /// The path played through a simulation of the servo loop on the nominal plant
    /// model before the run, the setpoint corrected until the simulated stage
    /// follows it (iterative learning on the model).
    Model,
}

impl Default for PathSection {
    fn default() -> Self {
        Self {
            kind: PathKind::Square,
            size_mm: 2.0,
            speed_mm_s: 1.0,
            accel_mm_s2: 20.0,
            x_mm: 0.5,
            y_mm: 0.5,
            start_s: 0.2,
            file: None,
            planner: PlannerKind::Plain,
            planner_step_um: 0.1,
        }
    }
}

/// The target the display shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PatternKind {
    /// Two perpendicular bright lines on black, with four reference elements.
    Crosshair,
    /// Four grey areas meeting at a corner.
    Checker,
}

/// Tone bases for sub-pixel commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BasisKind {
    /// The paper's: {0, 127, 255} for stripes, {0, 80, 130, 180, 255} for rows.
    Paper,
    /// Every code 0..=255.
    Full,
}

/// `[display]`: the LCD carried by the stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisplaySection {
    /// LCD pixel pitch along x, um (three stripes).
    pub pixel_w_um: f64,
    /// LCD pixel pitch along y, um.
    pub pixel_h_um: f64,
    /// Emitting fraction of a stripe's width (the rest is black matrix).
    pub fill_x: f64,
    /// Emitting fraction of a pixel's height.
    pub fill_y: f64,
    /// Code-to-luminance exponent (1 = linear).
    pub gamma: f64,
    /// Weight of the R, G, B stripes in the monochrome camera's signal.
    pub stripe_weight: [f64; 3],
    /// The target shown.
    pub pattern: PatternKind,
    /// Crosshair line width, LCD pixels.
    pub line_px: u32,
    /// Width of the crosshair's vertical line in stripes (0: three per `line_px`,
    /// whole pixels; 1: the paper's one-stripe line of Table 1).
    pub line_stripes: u32,
    /// Crosshair arm half-length, LCD pixels.
    pub arm_px: u32,
    /// Show the crosshair's four reference elements.
    pub reference_elements: bool,
    /// Offset of each reference element from the centre along x and y, LCD pixels.
    pub ref_offset_px: u32,
    /// Side of each reference element, LCD pixels.
    pub ref_size_px: u32,
    /// Codes of the checker's areas: top-left, top-right, bottom-left, bottom-right.
    pub checker_greys: [u8; 4],
    /// Half-size of the checker, LCD pixels.
    pub checker_half_px: u32,
    /// Tone bases for sub-pixel commands.
    pub basis: BasisKind,
    /// Display update period, ms.
    pub update_ms: f64,
    /// Displayable area, mm (width, height): bounds the travel.
    pub size_mm: [f64; 2],
}

impl Default for DisplaySection {
    fn default() -> Self {
        Self {
            pixel_w_um: 294.0,
            pixel_h_um: 292.0,
            fill_x: 0.8,
            fill_y: 0.9,
            gamma: 1.0,
            stripe_weight: [1.0, 1.0, 1.0],
            pattern: PatternKind::Crosshair,
            line_px: 1,
            line_stripes: 0,
            arm_px: 10,
            reference_elements: true,
            ref_offset_px: 5,
            ref_size_px: 1,
            checker_greys: [230, 40, 40, 230],
            checker_half_px: 10,
            basis: BasisKind::Full,
            update_ms: 10.0,
            size_mm: [300.0, 225.0],
        }
    }
}

/// `[camera]`: the fixed camera under the stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Frame width, px.
    pub width: u32,
    /// Frame height, px.
    pub height: u32,
    /// Sensor pixel pitch, um.
    pub pixel_um: f64,
    /// Thin-lens magnification f/Z.
    pub magnification: f64,
    /// Gaussian lens PSF sigma, px.
    pub psf_sigma_px: f64,
    /// Frame period, ms.
    pub frame_period_ms: f64,
    /// Exposure time, us.
    pub exposure_us: f64,
    /// Dark level, DN.
    pub black_dn: f64,
    /// Signal of a fully lit LCD stripe above the dark level, DN.
    pub signal_dn: f64,
    /// Conversion gain, electrons per DN (sets the shot noise).
    pub gain_e_per_dn: f64,
    /// Read noise, DN rms.
    pub read_noise_dn: f64,
    /// Photo-response non-uniformity, relative rms.
    pub prnu: f64,
    /// Dark-signal non-uniformity, DN rms.
    pub dsnu_dn: f64,
    /// Gauss-Legendre nodes per pixel side when the LCD is rotated.
    pub quadrature: u32,
    /// Seed of the fixed-pattern noise.
    pub fixed_pattern_seed: u64,
    /// Dark and flat frames averaged at start for the in-camera flat-field
    /// correction (0: off).
    pub flat_field_frames: u32,
    /// Replay recorded frames instead of rendering: a folder of 8- or 16-bit
    /// grayscale PNGs of the camera's size, sent in name order at the frame period,
    /// over and over, each as a frame of the target at the LCD's centre (relative to
    /// the launch file's folder).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay: Option<PathBuf>,
    /// Take the frames from a Video4Linux2 camera instead of rendering them: its
    /// device file (`/dev/video0`). It must deliver `width` x `height` in a raw
    /// format; realtime runs only; needs a pixelstage built with `--features v4l2`
    /// (docs/deploy.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub device: Option<PathBuf>,
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            pixel_um: 5.6,
            magnification: 0.25,
            psf_sigma_px: 1.0,
            frame_period_ms: 20.0,
            exposure_us: 2000.0,
            black_dn: 10.0,
            signal_dn: 200.0,
            gain_e_per_dn: 40.0,
            read_noise_dn: 1.0,
            prnu: 0.005,
            dsnu_dn: 0.3,
            quadrature: 4,
            fixed_pattern_seed: 1,
            flat_field_frames: 0,
            replay: None,
            device: None,
        }
    }
}

impl CameraSection {
    /// Object-side size of one camera pixel, um/px.
    pub fn um_per_px(&self) -> f64 {
        self.pixel_um / self.magnification
    }
}

/// Locators the vision process offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LocatorKind {
    /// The paper's method: intensity-weighted centroids across the lines and a
    /// perpendicular line fit.
    Crosshair,
    /// The paper's method, then the model-fit refiner (Gauss-Newton on the camera
    /// model of what the display shows): at the Cramer-Rao bound, about 5 ms a frame.
    Fit,
    /// The paper's method for a crosshair; for a checker, the paper's method and
    /// then the model-fit refiner (the paper's checker method alone is off by up to
    /// a stripe where the corner sits between stripes).
    Auto,
}

impl LocatorKind {
    /// Whether the model-fit refiner runs for `pattern`.
    pub fn fits(self, pattern: PatternKind) -> bool {
        match self {
            Self::Crosshair => false,
            Self::Fit => true,
            Self::Auto => pattern == PatternKind::Checker,
        }
    }
}

/// `[vision]`: the locator.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionSection {
    /// Processing delay tau from exposure to the measurement's release, ms.
    pub tau_ms: f64,
    /// The locator.
    pub locator: LocatorKind,
}

impl Default for VisionSection {
    fn default() -> Self {
        Self {
            tau_ms: 100.0,
            locator: LocatorKind::Auto,
        }
    }
}

/// Plant models of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// Eq. 12 with its unstable pole moved onto the integrator (z = 1).
    Corrected,
    /// Eq. 12 exactly as printed (unstable; for comparison).
    Printed,
    /// A continuous DC motor on a ball screw (armature, inertia, viscous and Coulomb
    /// friction) whose linear part is the corrected Eq. 12, integrated within ticks.
    Dcmotor,
}

/// The controller of each axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// PI on the time-consistent vision error.
    Pi,
    /// Smith predictor with the corrected Eq. 12 as its model.
    Smith,
    /// Modified Smith predictor (its model replaced by identified ones).
    Msp,
    /// Encoders in the loop, vision measuring what they miss: the PI acts on the
    /// command against the encoder position plus the machine error (world minus
    /// axis) the camera measured, extrapolated over the vision delay.
    Dual,
}

impl ControllerKind {
    /// Every kind.
    pub const ALL: [ControllerKind; 4] = [Self::Pi, Self::Smith, Self::Msp, Self::Dual];

    /// Its name in a launch file.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Pi => "pi",
            Self::Smith => "smith",
            Self::Msp => "msp",
            Self::Dual => "dual",
        }
    }

    /// The kind named `s` (as in a launch file).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// How the PI's gains are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PiFormKind {
    /// LabVIEW: kp and the integral time ti_min in minutes.
    Labview,
    /// Parallel: kp and ki_per_s.
    Parallel,
}

/// A test signal added to the drive commands, for identifying the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExcitationKind {
    /// None (every ordinary run).
    None,
    /// A constant `excitation_v` from `excitation_start_s` on.
    Step,
    /// A sine of `excitation_v` swept linearly from `excitation_f0_hz` to
    /// `excitation_f1_hz` over `excitation_sweep_s`, repeated.
    Chirp,
    /// A pseudo-random binary sequence of +-`excitation_v`, one bit per
    /// `excitation_bit_ms` (a 15-bit maximal-length shift register).
    Prbs,
}

/// What the servo loop feeds back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeedbackKind {
    /// The camera's measurement of the LCD (direct sensing of the tool point).
    Vision,
    /// The axis encoders, the kinematic model outside the loop (conventional).
    Encoder,
}

/// `[stage]`: the machine errors of the stage carrying the LCD (all zero by default).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageSection {
    /// Squareness error between X and Y, urad.
    pub squareness_urad: f64,
    /// Straightness of the X guide (lateral deviation), amplitude, um.
    pub straightness_x_um: f64,
    /// Straightness of the Y guide, amplitude, um.
    pub straightness_y_um: f64,
    /// Period of the straightness errors along the guides, mm.
    pub straightness_period_mm: f64,
    /// Scale error of X, ppm.
    pub scale_x_ppm: f64,
    /// Scale error of Y, ppm.
    pub scale_y_ppm: f64,
    /// Thermal drift of the LCD in the world, um/s (x, y).
    pub thermal_um_per_s: [f64; 2],
    /// Rotation about Z per mm of X travel, urad/mm.
    pub yaw_urad_per_mm: f64,
}

impl Default for StageSection {
    fn default() -> Self {
        Self {
            squareness_urad: 0.0,
            straightness_x_um: 0.0,
            straightness_y_um: 0.0,
            straightness_period_mm: 4.0,
            scale_x_ppm: 0.0,
            scale_y_ppm: 0.0,
            thermal_um_per_s: [0.0, 0.0],
            yaw_urad_per_mm: 0.0,
        }
    }
}

/// `[motion]`: the servo loop.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionSection {
    /// Plant model of each axis.
    pub plant: PlantKind,
    /// Proportional gain, V per mm of error.
    pub kp: f64,
    /// Integral time, minutes (LabVIEW PID form: Ki = kp / (60 ti_min) per s).
    pub ti_min: f64,
    /// Drive saturation, V.
    pub drive_limit_v: f64,
    /// Feed forward the setpoint's velocity and acceleration through the plant model.
    pub feedforward: bool,
    /// Controller of each axis.
    pub controller: ControllerKind,
    /// Form of the PI's gains.
    pub pi_form: PiFormKind,
    /// Integral gain of the parallel form, V per mm and s.
    pub ki_per_s: f64,
    /// Feedback: vision or encoder.
    pub feedback: FeedbackKind,
    /// Gain of the simulated plant relative to Eq. 12 (1: the controller's model is
    /// exact; else a plant/model mismatch for the modified Smith predictor).
    pub plant_gain: f64,
    /// PWM resolution of the H-bridge, duty counts over the supply per PWM period
    /// (0: ideal).
    pub pwm_counts: u32,
    /// PWM periods per servo tick over which the duty is dithered (the FPGA sets
    /// the duty every period): the tick's mean drive has `pwm_counts` times this
    /// many levels.
    pub pwm_periods_per_tick: u32,
    /// Encoder resolution, counts per mm (0: ideal).
    pub encoder_counts_per_mm: f64,
    /// Watchdog: a measurement older than this at arrival is not acted on, ms
    /// (0: the vision delay plus three frame periods).
    pub watchdog_age_ms: f64,
    /// Watchdog: a measurement further than this from the command is not acted on, um.
    pub watchdog_max_err_um: f64,
    /// Watchdog: how long the loop runs on its predictor without a measurement before
    /// it holds position on the encoders, ms.
    pub watchdog_predict_ms: f64,
    /// Bandwidth of the disturbance observer on the encoders, Hz (0: off): it
    /// estimates what the plant needs beyond the nominal model (a gain or inertia
    /// error, friction, a load) as an input disturbance and cancels it, so that the
    /// controllers see the nominal plant. Not with `msp`, which identifies the plant
    /// instead.
    pub dob_hz: f64,
    /// Simulation: the moving mass (the axes' inertia) is multiplied by
    /// `inertia_factor` at this time, s (0: never).
    pub inertia_step_s: f64,
    /// Simulation: the factor of `inertia_step_s`.
    pub inertia_factor: f64,
    /// A test signal added to both axes' drive commands (identification runs:
    /// `pixelstage identify`).
    pub excitation: ExcitationKind,
    /// Its amplitude, V.
    pub excitation_v: f64,
    /// When it starts, s.
    pub excitation_start_s: f64,
    /// The chirp's first frequency, Hz.
    pub excitation_f0_hz: f64,
    /// The chirp's last frequency, Hz.
    pub excitation_f1_hz: f64,
    /// The chirp's sweep time, s.
    pub excitation_sweep_s: f64,
    /// The PRBS's bit time, ms.
    pub excitation_bit_ms: f64,
}

impl Default for MotionSection {
    fn default() -> Self {
        Self {
            plant: PlantKind::Corrected,
            kp: 4.2,
            ti_min: 0.5,
            drive_limit_v: 12.0,
            feedforward: true,
            controller: ControllerKind::Pi,
            pi_form: PiFormKind::Labview,
            ki_per_s: 0.14,
            feedback: FeedbackKind::Vision,
            plant_gain: 1.0,
            pwm_counts: 2000,
            pwm_periods_per_tick: 20,
            encoder_counts_per_mm: 56_000.0,
            watchdog_age_ms: 0.0,
            watchdog_max_err_um: 2000.0,
            watchdog_predict_ms: 200.0,
            dob_hz: 0.0,
            inertia_step_s: 0.0,
            inertia_factor: 2.0,
            excitation: ExcitationKind::None,
            excitation_v: 1.0,
            excitation_start_s: 0.5,
            excitation_f0_hz: 0.5,
            excitation_f1_hz: 100.0,
            excitation_sweep_s: 8.0,
            excitation_bit_ms: 20.0,
        }
    }
}

impl std::str::FromStr for Role {
    type Err = String;

    /// [`Role::parse`], with an error that lists the roles.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Role::parse(s).ok_or_else(|| {
            let names: Vec<&str> = Role::EVERY.iter().map(|r| r.as_str()).collect();
            format!("unknown role {s:?} ({})", names.join(", "))
        })
    }
}

/// What a process is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Servo loop and plant.
    Motion,
    /// Frame acquisition (simulated camera).
    Camera,
    /// Target localisation.
    Locator,
    /// Path, display and planning.
    Supervisor,
    /// An extra subscriber of the frame channel that only records its latency (any
    /// number; for measuring the channel under more subscribers).
    Sink,
    /// The real LCD: a full-screen window showing each display state (a pixelstage
    /// built with `--features window`; docs/deploy.md). Optional.
    Lcd,
}

impl Role {
    /// Every role a run needs, in start order.
    pub const ALL: [Role; 4] = [Role::Motion, Role::Supervisor, Role::Camera, Role::Locator];

    /// The role's name as written in launch files.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Motion => "motion",
            Role::Camera => "camera",
            Role::Locator => "locator",
            Role::Supervisor => "supervisor",
            Role::Sink => "sink",
            Role::Lcd => "lcd",
        }
    }

    /// Every role there is.
    pub const EVERY: [Role; 6] = [
        Role::Motion,
        Role::Camera,
        Role::Locator,
        Role::Supervisor,
        Role::Sink,
        Role::Lcd,
    ];

    /// The role named `s` as written in launch files.
    pub fn parse(s: &str) -> Option<Role> {
        Self::EVERY.into_iter().find(|r| r.as_str() == s)
    }

    /// The data channels a process of this role publishes on (a channel mask).
    pub const fn outputs(self) -> u64 {
        use crate::names::Channel;
        match self {
            Role::Motion => Channel::Telemetry.bit() | Channel::StageTruth.bit(),
            Role::Camera => Channel::Frames.bit(),
            Role::Locator => Channel::Measurement.bit(),
            Role::Supervisor => {
                Channel::Display.bit() | Channel::Setpoint.bit() | Channel::PlantModel.bit()
            }
            Role::Sink | Role::Lcd => 0,
        }
    }
}

/// `[[process]]`: one process to start.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessEntry {
    /// Unique name (also its iceoryx2 node name).
    pub name: String,
    /// What it does.
    pub role: Role,
    /// `"builtin"` (the service compiled into `pixelstage`) or the path of a program
    /// (relative paths are taken from the working directory; a bare name is looked up
    /// on PATH).
    #[serde(default = "builtin")]
    pub binary: String,
    /// Extra arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: std::collections::BTreeMap<String, String>,
    /// CPUs the process may run on (CPU affinity); empty: any.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Realtime priority (SCHED_FIFO, 1 to 99); none: normal scheduling. Applied when
    /// permitted; otherwise the run goes on at normal priority with a warning.
    #[serde(default)]
    pub rt_priority: Option<u8>,
    /// What to do when it exits during a run (realtime clock): never restart it (the
    /// run stops), restart it on a failure, or always.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// Wait before a restart, ms (doubled for each restart within the window).
    #[serde(default = "default_backoff_ms")]
    pub restart_backoff_ms: u64,
    /// Restarts allowed within `restart_window_s`; one more stops the run.
    #[serde(default = "default_restart_limit")]
    pub restart_limit: u32,
    /// The window of `restart_limit`, s.
    #[serde(default = "default_restart_window_s")]
    pub restart_window_s: f64,
    /// This process's own parameters: tables of the launch file's sections it reads
    /// (`[vision]`, `[camera]`, `[motion]`, `[stage]`, `[display]`) whose fields
    /// replace the run's for it alone, e.g. `set.vision = { locator = "fit" }`.
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub set: toml::Table,
    /// The `[[host]]` it runs on, by name; none: the orchestrator's own host.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<String>,
}

/// `[[host]]`: a machine of the run, reached over zenoh by its agent.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// Unique name, as a process's `host` names it.
    pub name: String,
    /// The zenoh endpoint its agent listens on (e.g. `tcp/0.0.0.0:7447`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    /// The zenoh endpoint its agent is reached at (e.g. `tcp/192.168.1.20:7447`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connect: Option<String>,
}

impl HostEntry {
    /// The host's one endpoint (`listen` or `connect`).
    pub fn endpoint(&self) -> &str {
        self.listen
            .as_deref()
            .or(self.connect.as_deref())
            .unwrap_or("")
    }
}

/// Most `[[host]]` entries a launch file may have.
pub const MAX_HOSTS: usize = 8;

/// The zenoh transports an endpoint may name.
pub const ENDPOINT_PROTOCOLS: [&str; 4] = ["tcp", "udp", "quic", "tls"];

/// Check a zenoh endpoint `proto/address:port`: a known transport, an address
/// (a name, an IPv4 address or a bracketed IPv6 one) and a port of 1 to 65535.
pub fn check_endpoint(e: &str) -> Result<(), String> {
    let Some((proto, rest)) = e.split_once('/') else {
        return Err("must be PROTOCOL/ADDRESS:PORT, e.g. tcp/192.168.1.20:7447".into());
    };
    if !ENDPOINT_PROTOCOLS.contains(&proto) {
        return Err(format!(
            "unknown transport {proto:?} (one of {ENDPOINT_PROTOCOLS:?})"
        ));
    }
    let Some((addr, port)) = rest.rsplit_once(':') else {
        return Err("no port: must be PROTOCOL/ADDRESS:PORT".into());
    };
    match port.parse::<u16>() {
        Ok(p) if p > 0 => {}
        _ => return Err(format!("port {port:?}: must be 1 to 65535")),
    }
    let addr_ok = if let Some(v6) = addr.strip_prefix('[').and_then(|a| a.strip_suffix(']')) {
        v6.parse::<std::net::Ipv6Addr>().is_ok()
    } else {
        !addr.is_empty()
            && addr.len() <= 253
            && addr
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '.' || c == '-')
    };
    if !addr_ok {
        return Err(format!("address {addr:?}: not a host name or IP address"));
    }
    Ok(())
}

/// Most processes a launch file may start (the clock's acknowledgement service has
/// room for them, restarted ones and a swap's replacement).
pub const MAX_PROCESSES: usize = 12;

/// Most `[[standby]]` processes a launch file may have.
pub const MAX_STANDBY: usize = 32;

/// The sections a process's `set` may change.
pub const SETTABLE: [&str; 5] = ["vision", "camera", "motion", "stage", "display"];

impl Launch {
    /// The launch as process `entry` sees it: the run's, with its `set` tables merged
    /// in, validated. Errors name the field.
    pub fn for_process(&self, entry: &ProcessEntry) -> Result<Launch, String> {
        if entry.set.is_empty() {
            return Ok(self.clone());
        }
        let mut doc = toml::Table::try_from(self).map_err(|e| e.to_string())?;
        for (section, v) in &entry.set {
            if !SETTABLE.contains(&section.as_str()) {
                return Err(format!(
                    "set.{section}: a process may set only {SETTABLE:?} (the run's [run], [path] and process lists are shared)"
                ));
            }
            let Some(fields) = v.as_table() else {
                return Err(format!("set.{section} = {v}: must be a table of fields"));
            };
            let Some(toml::Value::Table(target)) = doc.get_mut(section) else {
                return Err(format!("set.{section}: no such section"));
            };
            // An unknown field is refused by the schema when the result is parsed.
            for (k, val) in fields {
                target.insert(k.clone(), val.clone());
            }
        }
        let text = toml::to_string(&doc).map_err(|e| e.to_string())?;
        let name = format!("set of process {:?}", entry.name);
        Launch::parse_any_size(&text, &name).map_err(|e| {
            // The merged document's own line numbers mean nothing to the user.
            match e {
                LaunchError::Invalid {
                    field,
                    value,
                    message,
                    ..
                } => format!("set: {field} = {value}: {message}"),
                LaunchError::Syntax { message, .. } => format!("set: {message}"),
                other => format!("set: {other}"),
            }
        })
    }
}

/// Restart policies.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// An exit stops the run.
    #[default]
    Never,
    /// Restart after an exit that is not a success (a crash, a signal).
    OnFailure,
    /// Restart after any exit.
    Always,
}

fn default_backoff_ms() -> u64 {
    100
}

fn default_restart_limit() -> u32 {
    3
}

fn default_restart_window_s() -> f64 {
    60.0
}

fn builtin() -> String {
    BUILTIN.to_string()
}

/// The `binary` value that selects the service compiled into `pixelstage`.
pub const BUILTIN: &str = "builtin";

/// A whole launch file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Launch {
    /// `[run]`.
    #[serde(default)]
    pub run: RunSection,
    /// `[path]`.
    #[serde(default)]
    pub path: PathSection,
    /// `[display]`.
    #[serde(default)]
    pub display: DisplaySection,
    /// `[camera]`.
    #[serde(default)]
    pub camera: CameraSection,
    /// `[vision]`.
    #[serde(default)]
    pub vision: VisionSection,
    /// `[motion]`.
    #[serde(default)]
    pub motion: MotionSection,
    /// `[stage]`.
    #[serde(default)]
    pub stage: StageSection,
    /// `[[process]]`, in start order.
    #[serde(default, rename = "process")]
    pub processes: Vec<ProcessEntry>,
    /// `[[standby]]`: processes not started with the run, ready to replace the
    /// running one of their role (`pixelstage swap ROLE --with NAME`).
    #[serde(default, rename = "standby")]
    pub standby: Vec<ProcessEntry>,
    /// `[[host]]`: the machines of a run split over hosts (none: one host).
    #[serde(default, rename = "host", skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<HostEntry>,
}

/// Checks of one field, with the line it stands on.
struct Checker<'a> {
    text: &'a str,
    file: &'a str,
}

impl Checker<'_> {
    fn fail(&self, section: &str, key: &str, value: impl ToString, message: &str) -> LaunchError {
        self.fail_at(
            find_line(self.text, section, key),
            section,
            key,
            value,
            message,
        )
    }

    /// [`Checker::fail`] for field `key` of entry `index` of the array of tables
    /// `[[table]]` (a process or a standby).
    fn fail_entry(
        &self,
        table: &str,
        index: usize,
        key: &str,
        value: impl ToString,
        message: &str,
    ) -> LaunchError {
        self.fail_at(
            entry_line(self.text, table, index, key),
            table,
            key,
            value,
            message,
        )
    }

    fn fail_at(
        &self,
        line: usize,
        section: &str,
        key: &str,
        value: impl ToString,
        message: &str,
    ) -> LaunchError {
        LaunchError::Invalid {
            file: self.file.to_string(),
            line,
            field: match (section.is_empty(), key.is_empty()) {
                (true, _) => key.to_string(),
                (false, true) => section.to_string(),
                (false, false) => format!("{section}.{key}"),
            },
            value: value.to_string(),
            message: message.to_string(),
        }
    }

    /// `v` must lie in `range` (NaN does not), else `message`.
    fn within(
        &self,
        section: &str,
        key: &str,
        v: f64,
        range: std::ops::RangeInclusive<f64>,
        message: &str,
    ) -> Result<(), LaunchError> {
        if range.contains(&v) {
            Ok(())
        } else {
            Err(self.fail(section, key, v, message))
        }
    }

    /// [`Checker::within`] for an integer.
    fn int(
        &self,
        section: &str,
        key: &str,
        v: u64,
        range: std::ops::RangeInclusive<u64>,
        message: &str,
    ) -> Result<(), LaunchError> {
        if range.contains(&v) {
            Ok(())
        } else {
            Err(self.fail(section, key, v, message))
        }
    }

    /// `v_ms` must be a whole number (>= min) of ticks, and at most `max_ms`
    /// (`why` says why).
    fn ticks(
        &self,
        section: &str,
        key: &str,
        v_ms: f64,
        tick_ns: u64,
        (min, max_ms): (u64, f64),
        why: &str,
    ) -> Result<u64, LaunchError> {
        // NaN, infinities, negative values and anything above max_ms are refused
        // here, before they are turned into ticks (a cast that would saturate).
        let lowest = if min == 0 { 0.0 } else { f64::MIN_POSITIVE };
        if !(lowest..=max_ms).contains(&v_ms) {
            let low = if min == 0 { "0" } else { "> 0" };
            return Err(self.fail(
                section,
                key,
                v_ms,
                &format!("must be {low} and at most {max_ms} ms: {why}"),
            ));
        }
        let ns = v_ms * NS_PER_MS as f64;
        let n = (ns / tick_ns as f64).round();
        if (n * tick_ns as f64 - ns).abs() > 1.0 || (n as u64) < min {
            return Err(self.fail(
                section,
                key,
                v_ms,
                &format!(
                    "must be a whole number (at least {min}) of servo ticks of {} us",
                    tick_ns / NS_PER_US
                ),
            ));
        }
        Ok(n as u64)
    }
}

/// 1-based line of `key = ...` in entry `index` (0-based) of the array of tables
/// `[[table]]`; the entry's header line when the key is absent; 0 when there is no
/// such entry.
fn entry_line(text: &str, table: &str, index: usize, key: &str) -> usize {
    let mut count = 0;
    let mut inside = false;
    let mut header = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(rest) = line.strip_prefix('[') {
            let name = rest
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim();
            if inside {
                break;
            }
            if rest.starts_with('[') && name == table {
                if count == index {
                    inside = true;
                    header = i + 1;
                }
                count += 1;
            }
            continue;
        }
        if inside {
            if let Some((k, _)) = line.split_once('=') {
                let k = k.trim();
                if k == key || k.strip_prefix(key).is_some_and(|r| r.starts_with('.')) {
                    return i + 1;
                }
            }
        }
    }
    header
}

/// 1-based line of `key = ...` inside table `[section]` (or `[[section]]`), or 0.
pub fn find_line(text: &str, section: &str, key: &str) -> usize {
    let mut current = String::new();
    let mut fallback = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(rest) = line.strip_prefix('[') {
            current = rest
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string();
            if current == section && key.is_empty() {
                return i + 1;
            }
            if current == section && fallback == 0 {
                fallback = i + 1;
            }
            continue;
        }
        if current == section {
            if let Some((k, _)) = line.split_once('=') {
                // `key = ...`, or a dotted key below it (`set.vision = { .. }`).
                let k = k.trim();
                if k == key || k.strip_prefix(key).is_some_and(|r| r.starts_with('.')) {
                    return i + 1;
                }
            }
        }
    }
    fallback
}

impl Launch {
    /// The default launch file (deploy/sim.toml), compiled in.
    pub const DEFAULT_TEXT: &'static str = include_str!("../../deploy/sim.toml");

    /// Parse and validate `text` (at most [`MAX_LAUNCH_BYTES`]); `file` names it in
    /// errors.
    pub fn parse(text: &str, file: &str) -> Result<Launch, LaunchError> {
        if text.len() > MAX_LAUNCH_BYTES {
            return Err(LaunchError::TooLarge {
                file: file.to_string(),
                size: text.len() as u64,
            });
        }
        if declares_extends(text) {
            return Err(LaunchError::Invalid {
                file: file.to_string(),
                line: find_line(text, "", "extends"),
                field: "extends".to_string(),
                value: "..".to_string(),
                message: "a text without its folder cannot extend a file: load it from its file (--launch FILE)".to_string(),
            });
        }
        Self::parse_any_size(text, file)
    }

    /// A launch compiled into the program (`text`, named `file`), which may extend
    /// the built-in default `"sim.toml"` and nothing else.
    pub fn parse_builtin(text: &str, file: &str) -> Result<Launch, LaunchError> {
        if !declares_extends(text) {
            return Launch::parse(text, file);
        }
        let mut doc = toml_table(text, file)?;
        match doc.remove("extends") {
            None => Launch::parse(text, file),
            Some(toml::Value::String(b)) if b == "sim.toml" => {
                let mut base = toml_table(Self::DEFAULT_TEXT, "sim.toml")?;
                merge(&mut base, doc);
                let merged = toml::to_string(&base).map_err(|e| LaunchError::Syntax {
                    file: file.to_string(),
                    line: 0,
                    column: 0,
                    message: e.to_string(),
                })?;
                let chain = [
                    (file.to_string(), text.to_string()),
                    ("sim.toml".to_string(), Self::DEFAULT_TEXT.to_string()),
                ];
                Launch::parse_any_size(&merged, file).map_err(|e| attribute(e, &merged, &chain))
            }
            Some(other) => Err(LaunchError::Invalid {
                file: file.to_string(),
                line: find_line(text, "", "extends"),
                field: "extends".to_string(),
                value: other.to_string(),
                message: "a built-in launch may extend \"sim.toml\" only".to_string(),
            }),
        }
    }

    /// [`Launch::parse`] without the size limit (for documents made from a parsed
    /// one).
    fn parse_any_size(text: &str, file: &str) -> Result<Launch, LaunchError> {
        let launch: Launch = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
            LaunchError::Syntax {
                file: file.to_string(),
                line,
                column,
                message: e.message().to_string(),
            }
        })?;
        launch.validate(text, file)?;
        Ok(launch)
    }

    /// The text of the launch file at `path`, read no further than
    /// [`MAX_LAUNCH_BYTES`] (a link to /dev/zero is refused, not read forever).
    pub fn read_text(path: &Path) -> Result<String, LaunchError> {
        let file = path.display().to_string();
        read_limited(path).map_err(|e| match e {
            Ok(size) => LaunchError::TooLarge {
                file: file.clone(),
                size,
            },
            Err(err) => LaunchError::Read {
                file: file.clone(),
                err,
            },
        })
    }

    /// Read, parse and validate a launch file. Relative paths inside it (the CSV path)
    /// are resolved against the file's folder.
    pub fn load(path: &Path) -> Result<Launch, LaunchError> {
        Self::load_with_text(path).map(|(l, _)| l)
    }

    /// [`Launch::load`], and the document it read: the file's text, or with an
    /// `extends` chain the merged document (every field the run uses, in one file).
    ///
    /// `extends = "base.toml"` (a path relative to the file's folder) makes the file
    /// the base's fields with its own on top: its tables are merged into the base's
    /// key by key, and an array of tables it has (`[[process]]`, `[[standby]]`)
    /// replaces the base's. A base may extend another, up to [`MAX_EXTENDS`] files.
    /// Errors name the file of the chain, and its line, where the field is written.
    pub fn load_with_text(path: &Path) -> Result<(Launch, String), LaunchError> {
        let file = path.display().to_string();
        let text = Self::read_text(path)?;
        let (mut launch, text) = if declares_extends(&text) {
            let doc = toml_table(&text, &file)?;
            let mut chain = vec![(file.clone(), text.clone())];
            let mut seen = vec![std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())];
            let dir = path.parent().unwrap_or(Path::new("."));
            let merged = expand(doc, &file, dir, &mut chain, &mut seen)?;
            let merged_text = toml::to_string(&merged).map_err(|e| LaunchError::Syntax {
                file: file.clone(),
                line: 0,
                column: 0,
                message: e.to_string(),
            })?;
            let launch = Launch::parse_any_size(&merged_text, &file)
                .map_err(|e| attribute(e, &merged_text, &chain))?;
            let names: Vec<&str> = chain.iter().map(|c| c.0.as_str()).collect();
            let header = format!(
                "# {} merged (extends: {}); every field the run used.\n",
                file,
                names[1..].join(" <- ")
            );
            (launch, header + &merged_text)
        } else {
            (Launch::parse(&text, &file)?, text)
        };
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut launch.path.file, &mut launch.camera.replay]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        // The same for a process's own camera.replay.
        for e in launch.processes.iter_mut().chain(launch.standby.iter_mut()) {
            let r = e
                .set
                .get_mut("camera")
                .and_then(|c| c.as_table_mut())
                .and_then(|c| c.get_mut("replay"));
            if let Some(toml::Value::String(s)) = r {
                if Path::new(s.as_str()).is_relative() {
                    *s = base.join(s.as_str()).display().to_string();
                }
            }
        }
        Ok((launch, text))
    }

    /// Servo tick, ns.
    pub fn tick_ns(&self) -> u64 {
        self.run.tick_us * NS_PER_US
    }

    /// How long a process of a lockstep run busy-polls for its next tick (and the
    /// orchestrator for the acknowledgements) before it blocks: `run.spin_us` when
    /// this machine has a core for every process and the orchestrator, else none.
    /// In lockstep one process works at a time; on fewer cores the others' spinning
    /// takes the CPU from the one that works (the default run on 2 cores: 13.1x real
    /// time without spinning, 9.4x with 50 us, 5.4x with 200 us). The results are
    /// the same either way: only the waiting changes.
    pub fn lockstep_spin(&self) -> std::time::Duration {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cores > self.processes.len() {
            std::time::Duration::from_micros(self.run.spin_us)
        } else {
            std::time::Duration::ZERO
        }
    }

    /// Ticks in the run.
    pub fn total_ticks(&self) -> u64 {
        (self.run.duration_s * 1e9 / self.tick_ns() as f64).round() as u64
    }

    /// Vision delay, ticks.
    pub fn tau_ticks(&self) -> u64 {
        ms_to_ticks(self.vision.tau_ms, self.tick_ns())
    }

    /// Camera frame period, ticks.
    pub fn frame_ticks(&self) -> u64 {
        ms_to_ticks(self.camera.frame_period_ms, self.tick_ns())
    }

    /// Display update period, ticks.
    pub fn display_ticks(&self) -> u64 {
        ms_to_ticks(self.display.update_ms, self.tick_ns())
    }

    fn validate(&self, text: &str, file: &str) -> Result<(), LaunchError> {
        // Every numeric field is bounded, NaN and infinities refused, so that what
        // the processes size by these values (histories, frames, the target's LCD
        // window, the sampled path) stays finite and small; the checks are O(1) a
        // field (and O(n) in the process lists), so validation itself is bounded by
        // the size of the text (at most MAX_LAUNCH_BYTES).
        let c = Checker { text, file };
        self.validate_run(&c)?;
        self.validate_periods(&c)?;
        self.validate_camera(&c)?;
        self.validate_display(&c)?;
        self.validate_path(&c)?;
        self.validate_motion(&c)?;
        self.validate_stage(&c)?;
        self.validate_processes(&c)?;
        self.validate_hosts(&c)
    }

    fn validate_hosts(&self, c: &Checker) -> Result<(), LaunchError> {
        if self.hosts.len() > MAX_HOSTS {
            return Err(c.fail_entry(
                "host",
                MAX_HOSTS,
                "",
                self.hosts.len(),
                &format!("a launch file has at most {MAX_HOSTS} hosts"),
            ));
        }
        let mut names = std::collections::BTreeSet::new();
        let mut endpoints = std::collections::BTreeMap::new();
        for (i, h) in self.hosts.iter().enumerate() {
            if !valid_name(&h.name) {
                return Err(c.fail_entry(
                    "host",
                    i,
                    "name",
                    format!("{:?}", h.name),
                    "must be 1-32 characters of a-z, 0-9, '-' or '_'",
                ));
            }
            if !names.insert(h.name.as_str()) {
                return Err(c.fail_entry(
                    "host",
                    i,
                    "name",
                    format!("{:?}", h.name),
                    "is used twice",
                ));
            }
            let (key, e) = match (&h.listen, &h.connect) {
                (Some(e), None) => ("listen", e),
                (None, Some(e)) => ("connect", e),
                _ => {
                    return Err(c.fail_entry(
                        "host",
                        i,
                        "name",
                        format!("{:?}", h.name),
                        &format!(
                            "host {:?}: give exactly one of listen and connect (its agent's zenoh endpoint)",
                            h.name
                        ),
                    ))
                }
            };
            if let Err(m) = check_endpoint(e) {
                return Err(c.fail_entry(
                    "host",
                    i,
                    key,
                    format!("{e:?}"),
                    &format!("host {:?}: {m}", h.name),
                ));
            }
            if let Some(other) = endpoints.insert(e.as_str(), h.name.as_str()) {
                return Err(c.fail_entry(
                    "host",
                    i,
                    key,
                    format!("{e:?}"),
                    &format!("host {:?}: host {other:?} has this endpoint too", h.name),
                ));
            }
        }
        let entries = self
            .processes
            .iter()
            .enumerate()
            .map(|(i, p)| ("process", i, p))
            .chain(
                self.standby
                    .iter()
                    .enumerate()
                    .map(|(i, p)| ("standby", i, p)),
            );
        for (table, i, p) in entries {
            if let Some(h) = &p.host {
                if !names.contains(h.as_str()) {
                    let known: Vec<&str> = names.iter().copied().collect();
                    return Err(c.fail_entry(
                        table,
                        i,
                        "host",
                        format!("{h:?}"),
                        &format!(
                            "{table} {:?}: no [[host]] of that name (the file has {known:?})",
                            p.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_run(&self, c: &Checker) -> Result<(), LaunchError> {
        let r = &self.run;
        c.int(
            "run",
            "tick_us",
            r.tick_us,
            10..=100_000,
            "must be 10 to 100000 us",
        )?;
        let tick_s = self.tick_ns() as f64 * 1e-9;
        c.within(
            "run",
            "duration_s",
            r.duration_s,
            tick_s..=MAX_DURATION_S,
            &format!("must be one servo tick ({tick_s} s) to one day (86400 s)"),
        )?;
        // run.seed: any u64.
        c.int(
            "run",
            "spin_us",
            r.spin_us,
            0..=100_000,
            "must be 0 to 100000 us (0.1 s): a waiter busy-polls this long, burning a CPU",
        )?;
        c.int(
            "run",
            "ack_timeout_ms",
            r.ack_timeout_ms,
            100..=3_600_000,
            "must be 100 ms to one hour (3600000 ms)",
        )?;
        c.int(
            "run",
            "heartbeat_ms",
            r.heartbeat_ms,
            10..=10_000,
            "must be 10 to 10000 ms",
        )?;
        if r.heartbeat_timeout_ms != 0
            && !(3 * r.heartbeat_ms..=3_600_000).contains(&r.heartbeat_timeout_ms)
        {
            return Err(c.fail(
                "run",
                "heartbeat_timeout_ms",
                r.heartbeat_timeout_ms,
                "must be 0 (off) or at least three heartbeat periods (run.heartbeat_ms) and at most one hour (3600000 ms)",
            ));
        }
        if r.allow_programs.len() > MAX_ALLOWED_PROGRAMS {
            return Err(c.fail(
                "run",
                "allow_programs",
                r.allow_programs.len(),
                &format!("at most {MAX_ALLOWED_PROGRAMS} entries"),
            ));
        }
        if let Some(p) = r
            .allow_programs
            .iter()
            .find(|p| p.is_empty() || p.len() > 4096 || p.contains('\0'))
        {
            return Err(c.fail(
                "run",
                "allow_programs",
                format!("{:?}", p.chars().take(40).collect::<String>()),
                "each entry is the path of a program, or of a folder ending in /, of 1 to 4096 bytes",
            ));
        }
        Ok(())
    }

    /// The periods in servo ticks: the vision delay, the frame and display periods.
    fn validate_periods(&self, c: &Checker) -> Result<(), LaunchError> {
        let tick_ns = self.tick_ns();
        // Lockstep: a measurement is computed on the tick after its exposure and
        // released on a later one, so tau is at least two ticks. Realtime: tau is an
        // extra delay on top of what the work really takes, and may be 0.
        let min_tau = if self.run.clock == ClockMode::Lockstep {
            2
        } else {
            0
        };
        // The servo loop keeps a history of tau plus four frame periods, a value a
        // tick (8 bytes an axis): at the 10 us tick, 10 s of tau and 10 s of frame
        // period are 5e6 ticks, 40 MB an axis. Delays in the paper are 100 to 300 ms.
        let tau = c.ticks(
            "vision",
            "tau_ms",
            self.vision.tau_ms,
            tick_ns,
            (min_tau, MAX_DELAY_MS),
            "the servo loop keeps a history of tau (one value a servo tick)",
        )?;
        // A camera of one frame in 10 s is one in 500 at the default 50 frames/s;
        // 10 s lets a run have a single frame (the lockstep bench's barrier-only run).
        let frame = c.ticks(
            "camera",
            "frame_period_ms",
            self.camera.frame_period_ms,
            tick_ns,
            (1, MAX_FRAME_PERIOD_MS),
            "the servo loop keeps a history of four frame periods (one value a servo tick)",
        )?;
        // LCDs refresh at 30 to 500 Hz; an update every 10 s is a still display.
        c.ticks(
            "display",
            "update_ms",
            self.display.update_ms,
            tick_ns,
            (1, MAX_UPDATE_MS),
            "an LCD refreshes at tens of Hz; 10 s is a still display",
        )?;
        // The locator holds the measurement of every frame until its release, tau
        // after the exposure.
        if tau > MAX_FRAMES_IN_FLIGHT * frame {
            return Err(c.fail(
                "vision",
                "tau_ms",
                self.vision.tau_ms,
                &format!(
                    "must be at most {MAX_FRAMES_IN_FLIGHT} camera frame periods (camera.frame_period_ms = {}): the locator holds a measurement per frame for tau",
                    self.camera.frame_period_ms
                ),
            ));
        }
        Ok(())
    }

    fn validate_camera(&self, c: &Checker) -> Result<(), LaunchError> {
        let cam = &self.camera;
        c.int(
            "camera",
            "width",
            cam.width as u64,
            16..=8192,
            "must be 16 to 8192 px",
        )?;
        c.int(
            "camera",
            "height",
            cam.height as u64,
            16..=8192,
            "must be 16 to 8192 px",
        )?;
        if cam.width as u64 * cam.height as u64 > MAX_FRAME_PIXELS {
            return Err(c.fail(
                "camera",
                "height",
                cam.height,
                &format!(
                    "camera.width x height = {} x {}: a frame may have at most {MAX_FRAME_PIXELS} pixels (16 Mpx: every process and the shared memory hold frames whole)",
                    cam.width, cam.height
                ),
            ));
        }
        c.within(
            "camera",
            "pixel_um",
            cam.pixel_um,
            0.5..=100.0,
            "must be 0.5 to 100 um (sensor pixel pitches are about 1 to 25 um)",
        )?;
        c.within(
            "camera",
            "magnification",
            cam.magnification,
            1e-3..=100.0,
            "must be 0.001 (a distant camera) to 100 (a microscope)",
        )?;
        // The renderer spreads every stripe over 6 sigma around it.
        c.within(
            "camera",
            "psf_sigma_px",
            cam.psf_sigma_px,
            0.0..=20.0,
            "must be 0 (none) to 20 px: the renderer spreads each stripe over 6 sigma",
        )?;
        c.within(
            "camera",
            "exposure_us",
            cam.exposure_us,
            0.0..=cam.frame_period_ms * 1e3,
            &format!(
                "must be 0 to the frame period ({} us, camera.frame_period_ms): a camera exposes within its frame",
                cam.frame_period_ms * 1e3
            ),
        )?;
        c.within(
            "camera",
            "black_dn",
            cam.black_dn,
            0.0..=255.0,
            "must be 0 to 255 DN (8 bits)",
        )?;
        c.within(
            "camera",
            "signal_dn",
            cam.signal_dn,
            f64::MIN_POSITIVE..=255.0,
            "must be > 0 and at most 255 DN (8 bits)",
        )?;
        if cam.black_dn + cam.signal_dn > 255.0 {
            return Err(c.fail(
                "camera",
                "signal_dn",
                cam.signal_dn,
                "black_dn + signal_dn must fit in 8 bits (<= 255)",
            ));
        }
        c.within(
            "camera",
            "gain_e_per_dn",
            cam.gain_e_per_dn,
            0.01..=1e6,
            "must be 0.01 to 1e6 electrons per DN",
        )?;
        c.within(
            "camera",
            "read_noise_dn",
            cam.read_noise_dn,
            0.0..=255.0,
            "must be 0 to 255 DN rms (the whole 8-bit range)",
        )?;
        if !(cam.prnu.is_finite() && (0.0..0.5).contains(&cam.prnu)) {
            return Err(c.fail("camera", "prnu", cam.prnu, "must be 0 to 0.5"));
        }
        c.within(
            "camera",
            "dsnu_dn",
            cam.dsnu_dn,
            0.0..=255.0,
            "must be 0 to 255 DN rms (the whole 8-bit range)",
        )?;
        c.int(
            "camera",
            "quadrature",
            cam.quadrature as u64,
            1..=6,
            "must be 1 to 6",
        )?;
        // camera.fixed_pattern_seed: any u64.
        c.int(
            "camera",
            "flat_field_frames",
            cam.flat_field_frames as u64,
            0..=10_000,
            "must be 0 (off) to 10000",
        )?;
        // The calibration at start exposes every pixel `2 frames` times.
        let exposed = cam.flat_field_frames as u64 * cam.width as u64 * cam.height as u64;
        if exposed > MAX_FLAT_FIELD_PIXELS {
            return Err(c.fail(
                "camera",
                "flat_field_frames",
                cam.flat_field_frames,
                &format!(
                    "flat_field_frames x width x height = {exposed}: at most {MAX_FLAT_FIELD_PIXELS} (2^32; the camera exposes that many pixels twice before the run)"
                ),
            ));
        }
        if let Some(dev) = &cam.device {
            let v = dev.display();
            if cam.replay.is_some() {
                return Err(c.fail(
                    "camera",
                    "device",
                    v,
                    "camera.device and camera.replay are both set: a camera takes its frames from one source",
                ));
            }
            if self.run.clock != ClockMode::Realtime {
                return Err(c.fail(
                    "camera",
                    "device",
                    v,
                    "a real camera runs on the wall clock: set run.clock = \"realtime\"",
                ));
            }
        }
        Ok(())
    }

    fn validate_display(&self, c: &Checker) -> Result<(), LaunchError> {
        let d = &self.display;
        for (k, v) in [("pixel_w_um", d.pixel_w_um), ("pixel_h_um", d.pixel_h_um)] {
            c.within(
                "display",
                k,
                v,
                1.0..=10_000.0,
                "must be 1 to 10000 um (a microdisplay's pixel to a 10 mm LED wall's)",
            )?;
        }
        for (k, v) in [("fill_x", d.fill_x), ("fill_y", d.fill_y)] {
            c.within(
                "display",
                k,
                v,
                f64::MIN_POSITIVE..=1.0,
                "must be > 0 and at most 1 (the emitting fraction)",
            )?;
        }
        c.within(
            "display",
            "gamma",
            d.gamma,
            0.1..=10.0,
            "must be 0.1 to 10 (displays have 1.8 to 2.6)",
        )?;
        for &w in &d.stripe_weight {
            c.within(
                "display",
                "stripe_weight",
                w,
                0.0..=10.0,
                "must be 0 to 10 each",
            )?;
        }
        if d.stripe_weight.iter().all(|&w| w == 0.0) {
            return Err(c.fail(
                "display",
                "stripe_weight",
                "[0, 0, 0]",
                "the camera must see at least one stripe colour",
            ));
        }
        // The display travels with the stage (+-1 m at most; the default is
        // +-150 mm by +-112.5 mm).
        for &v in &d.size_mm {
            c.within(
                "display",
                "size_mm",
                v,
                1.0..=2000.0,
                "must be 1 to 2000 mm each",
            )?;
        }
        // checker_greys: u8, any code.
        c.int(
            "display",
            "line_px",
            d.line_px as u64,
            1..=64,
            "must be 1 to 64",
        )?;
        c.int(
            "display",
            "line_stripes",
            d.line_stripes as u64,
            0..=192,
            "must be 0 (three per line_px) or 1 to 192",
        )?;
        if d.arm_px < d.line_px * 2 {
            return Err(c.fail(
                "display",
                "arm_px",
                d.arm_px,
                "must be at least 2 x line_px",
            ));
        }
        // The target (its arms, reference elements or checker) reaches this far
        // from its centre; the LCD window drawn, and rendered by the camera at every
        // display update, has 3 (2 reach + 1)^2 stripes (9 bytes each).
        let cam = &self.camera;
        let view = ((cam.width as f64).hypot(cam.height as f64) * cam.um_per_px()
            / d.pixel_w_um.min(d.pixel_h_um))
        .ceil();
        let half = (d.size_mm[0] * 500.0 / d.pixel_w_um)
            .min(d.size_mm[1] * 500.0 / d.pixel_h_um)
            .floor();
        let limit = (MAX_TARGET_PX as f64)
            .min(half)
            .min(view.max(MIN_VIEW_PX as f64)) as u64;
        let why = format!(
            "on half the display ({half} pixels, display.size_mm), within what the camera sees ({view} pixels along the frame's diagonal, counted as at least {MIN_VIEW_PX}) and at most {MAX_TARGET_PX} (the target's LCD window is rendered at every display update)"
        );
        c.int(
            "display",
            "arm_px",
            d.arm_px as u64,
            0..=limit,
            &format!("must be at most {limit} LCD pixels: {why}"),
        )?;
        c.int(
            "display",
            "ref_size_px",
            d.ref_size_px as u64,
            1..=limit,
            &format!("must be 1 to {limit} LCD pixels: {why}"),
        )?;
        // Their spacing gives the magnification: 0 gives none.
        c.int(
            "display",
            "ref_offset_px",
            d.ref_offset_px as u64,
            1..=limit.saturating_sub(d.ref_size_px as u64),
            &format!(
                "must be at least 1 (the reference elements' spacing gives the magnification) and ref_offset_px + ref_size_px at most {limit} LCD pixels: {why}"
            ),
        )?;
        c.int(
            "display",
            "checker_half_px",
            d.checker_half_px as u64,
            1..=limit,
            &format!("must be 1 to {limit} LCD pixels: {why}"),
        )?;
        Ok(())
    }

    fn validate_path(&self, c: &Checker) -> Result<(), LaunchError> {
        let p = &self.path;
        let d = &self.display;
        let side = d.size_mm[0].max(d.size_mm[1]);
        // The exact check of the path against the travel is the supervisor's
        // (check_travel); this bounds what is sampled to make it.
        c.within(
            "path",
            "size_mm",
            p.size_mm,
            f64::MIN_POSITIVE..=side,
            &format!(
                "must be > 0 and at most the display's size ({side} mm, display.size_mm): a larger path goes beyond the display's travel"
            ),
        )?;
        c.within(
            "path",
            "speed_mm_s",
            p.speed_mm_s,
            1e-3..=1e3,
            "must be 0.001 to 1000 mm/s",
        )?;
        c.within(
            "path",
            "accel_mm_s2",
            p.accel_mm_s2,
            1e-3..=1e6,
            "must be 0.001 to 1e6 mm/s^2",
        )?;
        for (k, v, size) in [
            ("x_mm", p.x_mm, d.size_mm[0]),
            ("y_mm", p.y_mm, d.size_mm[1]),
        ] {
            let half = size / 2.0;
            c.within(
                "path",
                k,
                v,
                -half..=half,
                &format!(
                    "must be within +-{half} mm: a step further goes beyond the display's travel (display.size_mm)"
                ),
            )?;
        }
        c.within(
            "path",
            "start_s",
            p.start_s,
            0.0..=MAX_PATH_END_S,
            "must be 0 to 86399 s (a day less a second: the path is sampled every 1 ms up to its end)",
        )?;
        // The path is sampled every 1 ms up to its end (the travel check): it must
        // end within a day. A piece of length l under v and a takes l/v + v/a
        // (2 sqrt(l/a) when it never reaches v).
        let (len, pieces) = match p.kind {
            PathKind::Square => (p.size_mm, 4.0),
            PathKind::Circle => (std::f64::consts::PI * p.size_mm, 1.0),
            // Step: at start_s; csv and gcode: bounded by the supervisor as it reads them.
            PathKind::Step | PathKind::Csv | PathKind::Gcode => (0.0, 0.0),
        };
        let (v, a) = (p.speed_mm_s, p.accel_mm_s2);
        let piece_s = if v * v / a >= len {
            2.0 * (len / a).sqrt()
        } else {
            len / v + v / a
        };
        let along = pieces * piece_s;
        let end = p.start_s + along;
        if end > MAX_PATH_END_S {
            // Name what makes it long: the dwell, the feed or the acceleration.
            let cruise = pieces * len / v;
            let (k, value) = if p.start_s >= along {
                ("start_s", p.start_s)
            } else if cruise >= along / 2.0 {
                ("speed_mm_s", v)
            } else {
                ("accel_mm_s2", a)
            };
            return Err(c.fail(
                "path",
                k,
                value,
                &format!(
                    "the path would end at {end:.0} s (start_s + {along:.0} s along it), later than 86399 s (a day less a second: it is sampled every 1 ms up to its end)"
                ),
            ));
        }
        if p.kind == PathKind::Gcode && p.file.is_none() {
            return Err(c.fail("path", "kind", "\"gcode\"", "needs path.file"));
        }
        if p.kind == PathKind::Csv && p.file.is_none() {
            return Err(c.fail("path", "kind", "\"csv\"", "needs path.file"));
        }
        let pixel = d.pixel_w_um.max(d.pixel_h_um);
        c.within(
            "path",
            "planner_step_um",
            p.planner_step_um,
            0.0..=pixel,
            &format!("must be 0 (none) to one LCD pixel ({pixel} um): a sub-pixel command step"),
        )?;
        // The model planner simulates the whole run ahead, a point per display update.
        if p.planner == PlannerKind::Model {
            let updates = self.run.duration_s / (self.display.update_ms * 1e-3);
            if updates > MAX_PLANNED_UPDATES {
                return Err(c.fail(
                    "path",
                    "planner",
                    "\"model\"",
                    &format!(
                        "plans the run ahead, a point per display update: run.duration_s / display.update_ms = {updates:.0}, at most {MAX_PLANNED_UPDATES:.0}"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_motion(&self, c: &Checker) -> Result<(), LaunchError> {
        let m = &self.motion;
        c.within(
            "motion",
            "kp",
            m.kp,
            f64::MIN_POSITIVE..=1e4,
            "must be > 0 and at most 10000 V/mm",
        )?;
        // An integral time shorter than the servo tick is not sampled.
        let tick_min = self.tick_ns() as f64 * 1e-9 / 60.0;
        c.within(
            "motion",
            "ti_min",
            m.ti_min,
            tick_min..=1e4,
            &format!("must be one servo tick ({tick_min:.3e} min) to 10000 min"),
        )?;
        c.within(
            "motion",
            "ki_per_s",
            m.ki_per_s,
            0.0..=1e7,
            "must be 0 to 1e7 V per mm and s",
        )?;
        c.within(
            "motion",
            "drive_limit_v",
            m.drive_limit_v,
            f64::MIN_POSITIVE..=1000.0,
            "must be > 0 and at most 1000 V",
        )?;
        c.within(
            "motion",
            "plant_gain",
            m.plant_gain,
            0.01..=100.0,
            "must be 0.01 to 100 (the plant against the model)",
        )?;
        c.int(
            "motion",
            "pwm_counts",
            m.pwm_counts as u64,
            0..=1_000_000,
            "must be 0 (ideal) to 1000000 (a 20-bit PWM)",
        )?;
        c.int(
            "motion",
            "pwm_periods_per_tick",
            m.pwm_periods_per_tick as u64,
            1..=1000,
            "must be 1 to 1000",
        )?;
        c.within(
            "motion",
            "encoder_counts_per_mm",
            m.encoder_counts_per_mm,
            0.0..=1e9,
            "must be 0 (ideal) to 1e9 counts per mm (1 pm)",
        )?;
        c.within(
            "motion",
            "watchdog_age_ms",
            m.watchdog_age_ms,
            0.0..=60_000.0,
            "must be 0 (tau + 3 frame periods) to 60000 ms",
        )?;
        c.within(
            "motion",
            "watchdog_max_err_um",
            m.watchdog_max_err_um,
            f64::MIN_POSITIVE..=1e6,
            "must be > 0 and at most 1e6 um (1 m)",
        )?;
        c.within(
            "motion",
            "watchdog_predict_ms",
            m.watchdog_predict_ms,
            0.0..=60_000.0,
            "must be 0 to 60000 ms",
        )?;
        c.within(
            "motion",
            "dob_hz",
            m.dob_hz,
            0.0..=100.0,
            "must be 0 (off) to 100 Hz",
        )?;
        if m.dob_hz > 0.0 && m.controller == ControllerKind::Msp {
            return Err(c.fail(
                "motion",
                "dob_hz",
                m.dob_hz,
                "the disturbance observer is for pi, smith and dual; msp identifies the plant instead",
            ));
        }
        c.within(
            "motion",
            "inertia_step_s",
            m.inertia_step_s,
            0.0..=1e6,
            "must be 0 (never) to 1e6 s",
        )?;
        c.within(
            "motion",
            "inertia_factor",
            m.inertia_factor,
            0.1..=10.0,
            "must be 0.1 to 10",
        )?;
        for (k, v, r, why) in [
            (
                "excitation_v",
                m.excitation_v,
                0.0..=m.drive_limit_v,
                "must be 0 to the drive limit, V",
            ),
            (
                "excitation_start_s",
                m.excitation_start_s,
                0.0..=1e6,
                "must be 0 to 1e6 s",
            ),
            (
                "excitation_f0_hz",
                m.excitation_f0_hz,
                0.0..=500.0,
                "must be 0 to 500 Hz (the servo tick's Nyquist frequency at 1 kHz)",
            ),
            (
                "excitation_f1_hz",
                m.excitation_f1_hz,
                0.0..=500.0,
                "must be 0 to 500 Hz (the servo tick's Nyquist frequency at 1 kHz)",
            ),
            (
                "excitation_sweep_s",
                m.excitation_sweep_s,
                0.01..=1e6,
                "must be 0.01 to 1e6 s",
            ),
            (
                "excitation_bit_ms",
                m.excitation_bit_ms,
                1.0..=60_000.0,
                "must be 1 to 60000 ms",
            ),
        ] {
            c.within("motion", k, v, r, why)?;
        }
        Ok(())
    }

    fn validate_stage(&self, c: &Checker) -> Result<(), LaunchError> {
        let st = &self.stage;
        // Machine errors: far beyond those of a working machine, within the
        // small-angle model of the stage.
        for (k, v, max, unit) in [
            ("squareness_urad", st.squareness_urad, 1e4, "urad"),
            ("straightness_x_um", st.straightness_x_um, 1e3, "um"),
            ("straightness_y_um", st.straightness_y_um, 1e3, "um"),
            ("scale_x_ppm", st.scale_x_ppm, 1e4, "ppm"),
            ("scale_y_ppm", st.scale_y_ppm, 1e4, "ppm"),
            ("thermal_um_per_s", st.thermal_um_per_s[0], 100.0, "um/s"),
            ("thermal_um_per_s", st.thermal_um_per_s[1], 100.0, "um/s"),
            ("yaw_urad_per_mm", st.yaw_urad_per_mm, 100.0, "urad/mm"),
        ] {
            c.within(
                "stage",
                k,
                v,
                -max..=max,
                &format!("must be within +-{max} {unit}"),
            )?;
        }
        c.within(
            "stage",
            "straightness_period_mm",
            st.straightness_period_mm,
            0.01..=1e4,
            "must be 0.01 to 10000 mm",
        )?;
        Ok(())
    }

    fn validate_processes(&self, c: &Checker) -> Result<(), LaunchError> {
        if self.processes.is_empty() {
            return Err(c.fail("process", "", "(none)", "the launch file starts no process"));
        }
        if self.standby.len() > MAX_STANDBY {
            // Each is checked with its own parameters (Launch::for_process) before a
            // run: a parse of the whole file each.
            return Err(c.fail_entry(
                "standby",
                MAX_STANDBY,
                "",
                self.standby.len(),
                &format!("a launch file has at most {MAX_STANDBY} standby processes"),
            ));
        }
        if self.processes.len() > MAX_PROCESSES {
            return Err(c.fail(
                "process",
                "",
                self.processes.len(),
                &format!("a run starts at most {MAX_PROCESSES} processes"),
            ));
        }
        let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
        let entries = || {
            let tagged = |t: &'static str| move |(i, p)| (t, i, p);
            self.processes
                .iter()
                .enumerate()
                .map(tagged("process"))
                .chain(self.standby.iter().enumerate().map(tagged("standby")))
        };
        for (table, i, p) in entries() {
            let fail = |k: &str, v: &dyn std::fmt::Display, m: &str| {
                c.fail_entry(table, i, k, v, &format!("{} {:?}: {m}", table, p.name))
            };
            if p.cpus.len() > 1024 {
                return Err(fail(
                    "cpus",
                    &p.cpus.len(),
                    "at most 1024 CPUs (CPU_SETSIZE)",
                ));
            }
            if let Some(&bad) = p.cpus.iter().find(|&&k| k >= ncpu) {
                return Err(fail(
                    "cpus",
                    &bad,
                    &format!("this machine has CPUs 0 to {}", ncpu - 1),
                ));
            }
            if !(p.restart_window_s > 0.0 && p.restart_window_s <= MAX_DURATION_S) {
                return Err(fail(
                    "restart_window_s",
                    &p.restart_window_s,
                    "must be a number of seconds > 0 and at most one day (86400 s)",
                ));
            }
            if p.restart_backoff_ms > 60_000 {
                return Err(fail(
                    "restart_backoff_ms",
                    &p.restart_backoff_ms,
                    "must be at most 60000 ms",
                ));
            }
            if p.restart_limit > 1000 {
                return Err(fail(
                    "restart_limit",
                    &p.restart_limit,
                    "must be 0 to 1000 restarts",
                ));
            }
            if let Some(pr) = p.rt_priority {
                if !(1..=99).contains(&pr) {
                    return Err(fail("rt_priority", &pr, "must be 1 to 99 (SCHED_FIFO)"));
                }
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for (table, i, p) in entries() {
            if !valid_name(&p.name) {
                return Err(c.fail_entry(
                    table,
                    i,
                    "name",
                    format!("{:?}", p.name),
                    "must be 1-32 characters of a-z, 0-9, '-' or '_'",
                ));
            }
            if !seen.insert(p.name.as_str()) {
                return Err(c.fail_entry(
                    table,
                    i,
                    "name",
                    format!("{:?}", p.name),
                    "is used twice",
                ));
            }
        }
        for role in Role::ALL {
            let n = self.processes.iter().filter(|p| p.role == role).count();
            if n != 1 {
                return Err(c.fail(
                    "process",
                    "role",
                    format!("\"{}\"", role.as_str()),
                    &format!(
                        "a run needs exactly one {} process, found {n}",
                        role.as_str()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A process's or a host's name: 1-32 characters of a-z, 0-9, '-' or '_'.
/// A process, host or channel name: 1-32 letters, digits, '-' or '_'.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 32
        && name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
}

/// The text of `path`, read no further than [`MAX_LAUNCH_BYTES`] + 1 bytes (a FIFO or
/// `/dev/zero` ends too); `Err(Ok(size))` when it is larger.
/// Does `text` set the top-level key `extends` (a line `extends = ...` before the
/// first table)? Checked without parsing, so that a file without it is parsed once,
/// by the schema (whose integers are wider than a generic TOML table's).
fn declares_extends(text: &str) -> bool {
    for l in text.lines() {
        let l = l.trim_start();
        if l.starts_with('[') {
            return false;
        }
        if let Some(rest) = l.strip_prefix("extends") {
            if rest.trim_start().starts_with('=') {
                return true;
            }
        }
    }
    false
}

/// Most files an `extends` chain may hold (the file itself included).
pub const MAX_EXTENDS: usize = 8;

/// `text` as a TOML table; a syntax error names `file`, line and column.
fn toml_table(text: &str, file: &str) -> Result<toml::Table, LaunchError> {
    text.parse::<toml::Table>().map_err(|e| {
        let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
        LaunchError::Syntax {
            file: file.to_string(),
            line,
            column,
            message: e.message().to_string(),
        }
    })
}

/// `doc` (of `file`, in folder `dir`) with its `extends` chain merged under it;
/// `chain` gets each base's (file, text), `seen` their real paths (a cycle is an
/// error).
fn expand(
    mut doc: toml::Table,
    file: &str,
    dir: &Path,
    chain: &mut Vec<(String, String)>,
    seen: &mut Vec<std::path::PathBuf>,
) -> Result<toml::Table, LaunchError> {
    let Some(ext) = doc.remove("extends") else {
        return Ok(doc);
    };
    let bad = |value: String, message: String| LaunchError::Invalid {
        file: file.to_string(),
        line: find_line(&chain_text(chain, file), "", "extends"),
        field: "extends".to_string(),
        value,
        message,
    };
    let toml::Value::String(rel) = ext else {
        return Err(bad(
            ext.to_string(),
            "must be the path of a launch file".into(),
        ));
    };
    let shown = format!("{:?}", rel.chars().take(80).collect::<String>());
    let path = dir.join(&rel);
    let real = std::fs::canonicalize(&path).map_err(|e| {
        bad(
            shown.clone(),
            format!("cannot open {}: {e}", path.display()),
        )
    })?;
    if seen.contains(&real) {
        return Err(bad(
            shown,
            "extends itself, through its chain of bases".into(),
        ));
    }
    if chain.len() >= MAX_EXTENDS {
        return Err(bad(
            shown,
            format!("a chain of extends holds at most {MAX_EXTENDS} files"),
        ));
    }
    seen.push(real);
    let base_file = path.display().to_string();
    let base_text = Launch::read_text(&path)?;
    let base_doc = toml_table(&base_text, &base_file)?;
    chain.push((base_file.clone(), base_text));
    let mut base = expand(
        base_doc,
        &base_file,
        path.parent().unwrap_or(Path::new(".")),
        chain,
        seen,
    )?;
    merge(&mut base, doc);
    Ok(base)
}

/// The text of `file` in `chain`.
fn chain_text(chain: &[(String, String)], file: &str) -> String {
    chain
        .iter()
        .find(|c| c.0 == file)
        .map(|c| c.1.clone())
        .unwrap_or_default()
}

/// `top` over `base`: tables merged key by key, anything else (arrays of tables
/// included) replaced.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The line of `key` in `section` of `text`, if the key itself is written there.
fn key_line(text: &str, section: &str, key: &str) -> Option<usize> {
    let l = find_line(text, section, key);
    let line = text.lines().nth(l.checked_sub(1)?)?.trim();
    (!line.starts_with('[')).then_some(l)
}

/// An error found in the merged document of an `extends` chain, moved to the file
/// of the chain (and its line) where the field is written; the first file when none
/// writes it (a default is at fault).
fn attribute(e: LaunchError, merged: &str, chain: &[(String, String)]) -> LaunchError {
    let locate = |section: &str, key: &str| -> (String, usize) {
        chain
            .iter()
            .find_map(|(f, t)| key_line(t, section, key).map(|l| (f.clone(), l)))
            .unwrap_or_else(|| (chain[0].0.clone(), 0))
    };
    match e {
        LaunchError::Invalid {
            field,
            value,
            message,
            ..
        } => {
            let (section, key) = field.rsplit_once('.').unwrap_or(("", field.as_str()));
            let (file, line) = locate(section, key);
            LaunchError::Invalid {
                file,
                line,
                field,
                value,
                message,
            }
        }
        LaunchError::Syntax { line, message, .. } => {
            // The key on that line of the merged document, and its section.
            let lines: Vec<&str> = merged.lines().collect();
            let at = line.saturating_sub(1).min(lines.len().saturating_sub(1));
            let key = lines
                .get(at)
                .and_then(|l| l.split_once('='))
                .map_or("", |(k, _)| k.trim());
            let section = lines[..at]
                .iter()
                .rev()
                .find_map(|l| l.trim().strip_prefix('['))
                .map_or("", |r| {
                    r.trim_start_matches('[').split(']').next().unwrap_or("")
                });
            let (file, line) = locate(section.trim(), key);
            LaunchError::Syntax {
                file,
                line,
                column: 0,
                message,
            }
        }
        other => other,
    }
}

fn read_limited(path: &Path) -> Result<String, Result<u64, std::io::Error>> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(Err)?;
    let mut buf = Vec::new();
    f.take(MAX_LAUNCH_BYTES as u64 + 1)
        .read_to_end(&mut buf)
        .map_err(Err)?;
    if buf.len() > MAX_LAUNCH_BYTES {
        return Err(Ok(buf.len() as u64));
    }
    String::from_utf8(buf).map_err(|e| Err(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))
}

fn ms_to_ticks(ms: f64, tick_ns: u64) -> u64 {
    (ms * NS_PER_MS as f64 / tick_ns as f64).round() as u64
}

/// 1-based (line, column) of byte offset `pos` in `text`.
fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let before = &text[..pos.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_launch_file_is_valid() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "deploy/sim.toml").expect("valid");
        assert_eq!(l.processes.len(), 4);
        assert_eq!(l.tau_ticks(), 100);
    }

    #[test]
    fn unknown_field_names_line_and_field() {
        let text = Launch::DEFAULT_TEXT.replace("tau_ms = 100", "tau_ms = 100\nbogus = 1");
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        let line = text.lines().position(|l| l.starts_with("bogus")).unwrap() + 1;
        assert!(e.starts_with(&format!("f.toml:{line}:")), "{e}");
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn bad_value_names_its_line() {
        let text = Launch::DEFAULT_TEXT.replace("tau_ms = 100.0", "tau_ms = 100.5");
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        let line = text.lines().position(|l| l.starts_with("tau_ms")).unwrap() + 1;
        assert!(
            e.starts_with(&format!("f.toml:{line}: vision.tau_ms = 100.5")),
            "{e}"
        );
    }

    #[test]
    fn observer_and_mass_change_fields_are_bounded_and_named() {
        for (from, to, field) in [
            ("dob_hz = 40.0 ", "dob_hz = -1.0 ", "motion.dob_hz = -1"),
            (
                "dob_hz = 40.0 ",
                "dob_hz = 1e9 ",
                "motion.dob_hz = 1000000000",
            ),
            ("dob_hz = 40.0 ", "dob_hz = nan ", "motion.dob_hz = NaN"),
            (
                "inertia_step_s = 0.0 ",
                "inertia_step_s = inf ",
                "motion.inertia_step_s = inf",
            ),
            (
                "inertia_factor = 2.0 ",
                "inertia_factor = 0.0 ",
                "motion.inertia_factor = 0",
            ),
            (
                "inertia_factor = 2.0 ",
                "inertia_factor = 1e300 ",
                "motion.inertia_factor = 1",
            ),
        ] {
            assert!(Launch::DEFAULT_TEXT.contains(from), "{from}");
            let text = Launch::DEFAULT_TEXT.replacen(from, to, 1);
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            let line = text
                .lines()
                .position(|l| l.starts_with(to.trim_end()))
                .unwrap()
                + 1;
            assert!(e.starts_with(&format!("f.toml:{line}: {field}")), "{e}");
        }
        // The default has the observer at 40 Hz; with the modified Smith predictor
        // it is refused, and a file without the key has it off.
        let l = Launch::parse(Launch::DEFAULT_TEXT, "f.toml").unwrap();
        assert_eq!(l.motion.dob_hz, 40.0);
        assert_eq!(MotionSection::default().dob_hz, 0.0);
        let msp = Launch::DEFAULT_TEXT.replacen("controller = \"pi\"", "controller = \"msp\"", 1);
        let e = Launch::parse(&msp, "f.toml").unwrap_err().to_string();
        assert!(e.contains("motion.dob_hz") && e.contains("msp"), "{e}");
    }

    #[test]
    fn unknown_role_is_rejected() {
        let text = Launch::DEFAULT_TEXT.replace("role = \"camera\"", "role = \"kamera\"");
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(e.contains("kamera"), "{e}");
    }

    #[test]
    fn missing_role_is_rejected() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "f").unwrap();
        let mut text = String::new();
        for p in l.processes.iter().filter(|p| p.role != Role::Locator) {
            text += &format!(
                "[[process]]\nname = \"{}\"\nrole = \"{}\"\n",
                p.name,
                p.role.as_str()
            );
        }
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(e.contains("exactly one locator"), "{e}");
    }

    /// The default launch file with `key = value` in `[section]` (replacing the
    /// key's line, or inserted below the first `[section]` / `[[section]]` header),
    /// and the 1-based line it is on.
    fn with_key(section: &str, key: &str, value: &str) -> (String, usize) {
        let mut out = Vec::new();
        let (mut current, mut line, mut header) = (String::new(), 0, 0);
        for raw in Launch::DEFAULT_TEXT.lines() {
            let t = raw.trim_start();
            if let Some(rest) = t.strip_prefix('[') {
                current = rest
                    .trim_start_matches('[')
                    .split(']')
                    .next()
                    .unwrap()
                    .to_string();
                out.push(raw.to_string());
                if current == section && header == 0 {
                    header = out.len();
                }
                continue;
            }
            let k = t.split('=').next().unwrap().trim();
            if line == 0 && current == section && t.contains('=') && k == key {
                out.push(format!("{key} = {value}"));
                line = out.len();
            } else {
                out.push(raw.to_string());
            }
        }
        if line == 0 {
            assert!(header > 0, "no [{section}] in the default launch file");
            out.insert(header, format!("{key} = {value}"));
            line = header + 1;
        }
        (out.join("\n") + "\n", line)
    }

    /// What the schema does with a value.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Expect {
        /// Refused by validation, naming the field and its line.
        Invalid,
        /// Not of the field's type (a float for an integer, -1 or 2^32 for a u32):
        /// refused by the parser at the field's line.
        Syntax,
        /// Accepted.
        Valid,
    }

    /// Parse the default file with `section.key = value`; check what `expect` says.
    fn check(section: &str, key: &str, value: &str, expect: Expect) {
        let (text, line) = with_key(section, key, value);
        let r = Launch::parse(&text, "f.toml");
        let case = format!("{section}.{key} = {value}");
        match (expect, r) {
            (Expect::Valid, Ok(_)) => {}
            (Expect::Invalid, Err(e @ LaunchError::Invalid { .. })) => {
                let LaunchError::Invalid {
                    line: l, field: f, ..
                } = &e
                else {
                    unreachable!()
                };
                assert_eq!(
                    (f.as_str(), *l),
                    (format!("{section}.{key}").as_str(), line),
                    "{case}: {e}"
                );
                assert!(e
                    .to_string()
                    .starts_with(&format!("f.toml:{line}: {section}.{key} = ")));
            }
            (Expect::Syntax, Err(e @ LaunchError::Syntax { .. })) => {
                let LaunchError::Syntax { line: l, .. } = &e else {
                    unreachable!()
                };
                assert_eq!(*l, line, "{case}: {e}");
            }
            (x, r) => panic!("{case}: expected {x:?}, got {r:?}"),
        }
    }

    #[test]
    fn every_numeric_field_refuses_hostile_values_by_name() {
        use Expect::*;
        // Floats: the generic hostile values, and those just past each bound.
        let floats: &[(&str, &str, &[&str])] = &[
            ("run", "duration_s", &["0.0", "-1.0", "1e-9", "86401.0"]),
            ("path", "size_mm", &["0.0", "-1.0", "300.5", "1e6", "1e20"]),
            ("path", "speed_mm_s", &["0.0", "-1.0", "1e-9", "1e4"]),
            ("path", "accel_mm_s2", &["0.0", "1e-12", "1e7"]),
            ("path", "x_mm", &["150.5", "-150.5", "1e6"]),
            ("path", "y_mm", &["112.6", "-112.6"]),
            ("path", "start_s", &["-1.0", "86400.0", "1e12"]),
            ("path", "planner_step_um", &["-1.0", "295.0"]),
            ("display", "pixel_w_um", &["0.0", "-1.0", "0.5", "1e5"]),
            ("display", "pixel_h_um", &["0.0", "1e5"]),
            ("display", "fill_x", &["0.0", "1.5"]),
            ("display", "fill_y", &["0.0", "-0.5"]),
            ("display", "gamma", &["0.0", "-1.0", "11.0"]),
            (
                "display",
                "update_ms",
                &["0.0", "-1.0", "10.5", "1e9", "10001.0"],
            ),
            ("camera", "pixel_um", &["0.0", "0.4", "101.0"]),
            ("camera", "magnification", &["0.0", "1e-4", "101.0"]),
            ("camera", "psf_sigma_px", &["-1.0", "21.0"]),
            (
                "camera",
                "frame_period_ms",
                &["0.0", "-20.0", "20.5", "1e9"],
            ),
            ("camera", "exposure_us", &["-1.0", "20001.0"]),
            ("camera", "black_dn", &["-1.0", "256.0"]),
            ("camera", "signal_dn", &["0.0", "-1.0", "246.0"]),
            ("camera", "gain_e_per_dn", &["0.0", "1e7"]),
            ("camera", "read_noise_dn", &["-1.0", "256.0"]),
            ("camera", "prnu", &["-1.0", "0.5"]),
            ("camera", "dsnu_dn", &["-1.0", "256.0"]),
            (
                "vision",
                "tau_ms",
                &["-1.0", "0.0", "100.5", "1e10", "10001.0"],
            ),
            ("motion", "kp", &["0.0", "-4.2", "1e5"]),
            ("motion", "ti_min", &["0.0", "-1.0", "1e-6", "1e5"]),
            ("motion", "ki_per_s", &["-1.0", "1e8"]),
            ("motion", "drive_limit_v", &["0.0", "1001.0"]),
            ("motion", "plant_gain", &["0.0", "101.0"]),
            ("motion", "encoder_counts_per_mm", &["-1.0", "1e10"]),
            ("motion", "watchdog_age_ms", &["-1.0", "60001.0"]),
            ("motion", "watchdog_max_err_um", &["0.0", "1e7"]),
            ("motion", "watchdog_predict_ms", &["-1.0", "60001.0"]),
            ("motion", "dob_hz", &["-1.0", "101.0"]),
            ("motion", "inertia_step_s", &["-1.0", "2e6"]),
            ("motion", "inertia_factor", &["0.0", "11.0"]),
            ("motion", "excitation_v", &["-1.0", "12.5", "nan"]),
            ("motion", "excitation_start_s", &["-1.0", "inf"]),
            ("motion", "excitation_f0_hz", &["-1.0", "501.0"]),
            ("motion", "excitation_f1_hz", &["1e9"]),
            ("motion", "excitation_sweep_s", &["0.0", "1e7"]),
            ("motion", "excitation_bit_ms", &["0.5", "1e5"]),
            ("stage", "squareness_urad", &["1e5"]),
            ("stage", "straightness_x_um", &["1e4"]),
            ("stage", "straightness_y_um", &["-1e4"]),
            ("stage", "straightness_period_mm", &["0.0", "-4.0", "1e5"]),
            ("stage", "scale_x_ppm", &["1e5"]),
            ("stage", "scale_y_ppm", &["-1e5"]),
            ("stage", "yaw_urad_per_mm", &["101.0"]),
            ("process", "restart_window_s", &["0.0", "-1.0", "86401.0"]),
        ];
        for &(section, key, extra) in floats {
            for v in ["1e300", "-1e300", "nan", "inf", "-inf"]
                .iter()
                .chain(extra)
            {
                check(section, key, v, Invalid);
            }
            // Not a float at all.
            check(section, key, "\"1\"", Syntax);
        }
        // Unsigned integers: huge values are refused by validation, values of no
        // unsigned type by the parser.
        let u32s: &[(&str, &str, &[&str])] = &[
            ("camera", "width", &["0", "15", "8193"]),
            ("camera", "height", &["0", "15", "8193"]),
            ("camera", "quadrature", &["0", "7"]),
            ("camera", "flat_field_frames", &["10001"]),
            ("display", "line_px", &["0", "65"]),
            ("display", "line_stripes", &["193"]),
            ("display", "arm_px", &["0", "1", "65", "10000"]),
            ("display", "ref_offset_px", &["0", "64", "10000"]),
            ("display", "ref_size_px", &["0", "65", "10000"]),
            ("display", "checker_half_px", &["0", "65", "10000"]),
            ("motion", "pwm_counts", &["1000001"]),
            ("motion", "pwm_periods_per_tick", &["0", "1001"]),
            ("process", "restart_limit", &["1001"]),
        ];
        for &(section, key, extra) in u32s {
            for v in ["4294967295"].iter().chain(extra) {
                check(section, key, v, Invalid);
            }
            for v in ["-1", "1e300", "nan", "4294967296", "9223372036854775807"] {
                check(section, key, v, Syntax);
            }
        }
        let u64s: &[(&str, &str, &[&str])] = &[
            ("run", "tick_us", &["0", "9", "100001"]),
            ("run", "spin_us", &["100001"]),
            ("run", "ack_timeout_ms", &["0", "99", "3600001"]),
            ("run", "heartbeat_ms", &["0", "9", "10001"]),
            ("run", "heartbeat_timeout_ms", &["1", "299", "3600001"]),
            ("process", "restart_backoff_ms", &["60001"]),
        ];
        for &(section, key, extra) in u64s {
            for v in ["9223372036854775807", "18446744073709551615"]
                .iter()
                .chain(extra)
            {
                check(section, key, v, Invalid);
            }
            for v in ["-1", "1e300", "nan", "18446744073709551616"] {
                check(section, key, v, Syntax);
            }
        }
        // Seeds may be any u64.
        for (section, key) in [("run", "seed"), ("camera", "fixed_pattern_seed")] {
            for v in ["0", "9223372036854775807", "18446744073709551615"] {
                check(section, key, v, Valid);
            }
            check(section, key, "-1", Syntax);
        }
        for v in ["0", "100", "255"] {
            check("process", "rt_priority", v, Invalid);
        }
        for v in ["-1", "256", "1e300"] {
            check("process", "rt_priority", v, Syntax);
        }
        // Arrays: each element.
        let arrays: &[(&str, &str, &str, Expect)] = &[
            ("display", "stripe_weight", "[1e300, 1.0, 1.0]", Invalid),
            ("display", "stripe_weight", "[1.0, nan, 1.0]", Invalid),
            ("display", "stripe_weight", "[1.0, 1.0, -inf]", Invalid),
            ("display", "stripe_weight", "[-1.0, 1.0, 1.0]", Invalid),
            ("display", "stripe_weight", "[0.0, 0.0, 0.0]", Invalid),
            ("display", "stripe_weight", "[0.0, 1.0, 0.0]", Valid),
            ("display", "stripe_weight", "[1.0, 1.0]", Syntax),
            ("display", "size_mm", "[1e300, 225.0]", Invalid),
            ("display", "size_mm", "[300.0, nan]", Invalid),
            ("display", "size_mm", "[0.0, 225.0]", Invalid),
            ("display", "size_mm", "[-300.0, 225.0]", Invalid),
            ("display", "size_mm", "[300.0, inf]", Invalid),
            ("stage", "thermal_um_per_s", "[1e300, 0.0]", Invalid),
            ("stage", "thermal_um_per_s", "[0.0, nan]", Invalid),
            ("stage", "thermal_um_per_s", "[-inf, 0.0]", Invalid),
            ("stage", "thermal_um_per_s", "[0.0, 101.0]", Invalid),
            ("stage", "thermal_um_per_s", "[-100.0, 100.0]", Valid),
            ("display", "checker_greys", "[256, 0, 0, 0]", Syntax),
            ("display", "checker_greys", "[0, -1, 0, 0]", Syntax),
            ("display", "checker_greys", "[0, 255, 0, 255]", Valid),
            ("process", "cpus", "[4096]", Invalid),
            ("process", "cpus", "[9223372036854775807]", Invalid),
            ("process", "cpus", "[-1]", Syntax),
        ];
        for &(section, key, v, expect) in arrays {
            check(section, key, v, expect);
        }
    }

    #[test]
    fn the_bounds_themselves_are_accepted() {
        use Expect::Valid;
        for (section, key, v) in [
            ("run", "duration_s", "86400.0"),
            ("run", "duration_s", "0.001"),
            ("run", "spin_us", "100000"),
            ("run", "heartbeat_timeout_ms", "0"),
            ("vision", "tau_ms", "10000.0"),
            // The lockstep bench's barrier-only run: one frame in its 10 s.
            ("camera", "frame_period_ms", "10000.0"),
            ("display", "update_ms", "10000.0"),
            ("camera", "width", "8192"),
            ("camera", "height", "2048"),
            ("display", "arm_px", "64"),
            ("display", "checker_half_px", "64"),
            ("display", "ref_offset_px", "63"),
            ("path", "size_mm", "300.0"),
            ("path", "x_mm", "-150.0"),
            ("path", "speed_mm_s", "0.001"),
            ("path", "accel_mm_s2", "0.001"),
            ("path", "start_s", "86000.0"),
            ("motion", "pwm_counts", "0"),
            ("process", "restart_limit", "1000"),
        ] {
            check(section, key, v, Valid);
        }
    }

    #[test]
    fn huge_delays_and_periods_are_refused_before_anything_is_sized() {
        // Regression: tau_ms = 1e10 and frame_period_ms = 1e9 passed validation, and
        // the servo loop's history (tau + 4 frame periods, a value a tick) then
        // asked for 80 and 32 GB.
        for (section, key, v) in [
            ("vision", "tau_ms", "1e10"),
            ("camera", "frame_period_ms", "1e9"),
            ("display", "update_ms", "1e9"),
        ] {
            let (text, line) = with_key(section, key, v);
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("f.toml:{line}: {section}.{key} = "))
                    && e.contains("at most"),
                "{e}"
            );
        }
        // At the bounds the history stays small: 10 s of tau and 10 s of frame period
        // at the shortest tick are 5e6 ticks.
        let (text, _) = with_key("vision", "tau_ms", "10000.0");
        let text = text
            .replacen("frame_period_ms = 20.0", "frame_period_ms = 10000.0", 1)
            .replacen("tick_us = 1000", "tick_us = 10", 1);
        let l = Launch::parse(&text, "f.toml").unwrap();
        assert_eq!(l.tau_ticks() + 4 * l.frame_ticks(), 5_000_000);
        // Frames in flight over tau: at most 1000.
        let text = Launch::DEFAULT_TEXT
            .replacen("tau_ms = 100.0", "tau_ms = 10000.0", 1)
            .replacen("frame_period_ms = 20.0", "frame_period_ms = 1.0", 1)
            .replacen("exposure_us = 2000.0", "exposure_us = 500.0", 1);
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.contains("vision.tau_ms = 10000") && e.contains("1000 camera frame periods"),
            "{e}"
        );
    }

    #[test]
    fn targets_are_bounded_by_what_the_display_and_camera_show() {
        // Regression: arm_px = 10000 drew a 60000 x 20000 stripe window (7.6 GB).
        for key in ["arm_px", "ref_offset_px", "ref_size_px", "checker_half_px"] {
            let (text, line) = with_key("display", key, "10000");
            let t0 = std::time::Instant::now();
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            assert!(t0.elapsed().as_secs_f64() < 0.5);
            assert!(
                e.starts_with(&format!("f.toml:{line}: display.{key} = 10000"))
                    && e.contains("64 LCD pixels: on half the display (385 pixels"),
                "{e}"
            );
        }
        // A camera that sees more allows more, up to half the display (385 pixels
        // along y at the default pitch and size) and never more than 512.
        let wide = Launch::DEFAULT_TEXT
            .replacen("width = 640", "width = 8192", 1)
            .replacen("height = 480", "height = 2048", 1);
        for (arm, ok) in [("385", true), ("386", false)] {
            let text = wide.replacen("arm_px = 10 ", &format!("arm_px = {arm} "), 1);
            assert_eq!(Launch::parse(&text, "f.toml").is_ok(), ok, "arm_px = {arm}");
        }
        let big = wide
            .replacen("size_mm = [300.0, 225.0]", "size_mm = [2000.0, 2000.0]", 1)
            .replacen("magnification = 0.25", "magnification = 0.01", 1);
        for (arm, ok) in [("512", true), ("513", false)] {
            let text = big.replacen("arm_px = 10 ", &format!("arm_px = {arm} "), 1);
            assert_eq!(Launch::parse(&text, "f.toml").is_ok(), ok, "arm_px = {arm}");
        }
        // The sum of the reference elements' offset and size.
        let text = Launch::DEFAULT_TEXT
            .replacen("ref_offset_px = 5 ", "ref_offset_px = 60 ", 1)
            .replacen("ref_size_px = 1\n", "ref_size_px = 5\n", 1);
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(e.contains("display.ref_offset_px = 60"), "{e}");
    }

    #[test]
    fn paths_that_take_too_long_or_go_too_far_are_refused_by_the_field_to_change() {
        for (key, v, named) in [
            ("speed_mm_s", "1e-9", "path.speed_mm_s = 0.000000001"),
            ("accel_mm_s2", "1e-12", "path.accel_mm_s2 = 0.000000000001"),
            ("start_s", "1e12", "path.start_s = 1000000000000"),
            ("size_mm", "1e6", "path.size_mm = 1000000"),
            ("size_mm", "1e20", "path.size_mm = 100000000000000000000"),
        ] {
            let (text, line) = with_key("path", key, v);
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            assert!(e.starts_with(&format!("f.toml:{line}: {named}:")), "{e}");
        }
        let (text, _) = with_key("path", "size_mm", "400.0");
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(e.contains("beyond the display's travel"), "{e}");
        // Within every bound, a 100 mm square at 1 um/s would take 4e5 s to sample.
        let slow = Launch::DEFAULT_TEXT
            .replacen("size_mm = 2.0", "size_mm = 100.0", 1)
            .replacen("speed_mm_s = 1.0", "speed_mm_s = 0.001", 1);
        for kind in ["square", "circle"] {
            let text = slow.replacen("kind = \"square\"", &format!("kind = \"{kind}\""), 1);
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            assert!(
                e.contains("path.speed_mm_s = 0.001") && e.contains("later than 86399 s"),
                "{e}"
            );
        }
        // A step ignores the feed; so does the dwell's bound.
        let step = slow.replacen("kind = \"square\"", "kind = \"step\"", 1);
        assert!(Launch::parse(&step, "f.toml").is_ok());
        // The dwell plus the path.
        let late = Launch::DEFAULT_TEXT.replacen("start_s = 0.2", "start_s = 86398.0", 1);
        let e = Launch::parse(&late, "f.toml").unwrap_err().to_string();
        assert!(e.contains("path.start_s = 86398"), "{e}");
        // The model planner plans the whole run, a point per display update.
        let model = Launch::DEFAULT_TEXT
            .replacen("planner = \"plain\"", "planner = \"model\"", 1)
            .replacen("duration_s = 10.0", "duration_s = 86400.0", 1);
        let e = Launch::parse(&model, "f.toml").unwrap_err().to_string();
        assert!(e.contains("path.planner = \"model\""), "{e}");
    }

    #[test]
    fn frames_are_bounded_in_pixels_and_calibration_work() {
        let text = Launch::DEFAULT_TEXT
            .replacen("width = 640", "width = 8192", 1)
            .replacen("height = 480", "height = 8192", 1);
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.contains("camera.height = 8192") && e.contains("16 Mpx"),
            "{e}"
        );
        let text = Launch::DEFAULT_TEXT
            .replacen("width = 640", "width = 8192", 1)
            .replacen("height = 480", "height = 2048", 1)
            .replacen("flat_field_frames = 0 ", "flat_field_frames = 10000 ", 1);
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(e.contains("camera.flat_field_frames = 10000"), "{e}");
        let text = Launch::DEFAULT_TEXT.replacen(
            "flat_field_frames = 0 ",
            "flat_field_frames = 10000 ",
            1,
        );
        assert!(Launch::parse(&text, "f.toml").is_ok());
    }

    #[test]
    fn a_real_camera_needs_the_realtime_clock_and_no_replay_beside_it() {
        let with = |extra: &str, clock: &str| {
            Launch::DEFAULT_TEXT
                .replacen("[camera]\n", &format!("[camera]\n{extra}\n"), 1)
                .replacen("clock = \"lockstep\"", &format!("clock = \"{clock}\""), 1)
        };
        let text = with("device = \"/dev/video0\"", "lockstep");
        let line = text
            .lines()
            .position(|l| l.starts_with("device ="))
            .unwrap()
            + 1;
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("f.toml:{line}: camera.device = /dev/video0")),
            "{e}"
        );
        assert!(e.contains("set run.clock = \"realtime\""), "{e}");
        let text = with("device = \"/dev/video0\"\nreplay = \"rec\"", "realtime");
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.contains("camera.device and camera.replay are both set"),
            "{e}"
        );
        let l = Launch::parse(&with("device = \"/dev/video0\"", "realtime"), "f.toml").unwrap();
        assert_eq!(l.camera.device.as_deref(), Some(Path::new("/dev/video0")));
    }

    #[test]
    fn process_errors_name_the_line_of_their_own_entry() {
        let text = Launch::DEFAULT_TEXT.replacen(
            "name = \"locator\"\nrole = \"locator\"",
            "name = \"locator\"\nrole = \"locator\"\nrestart_limit = 5000",
            1,
        );
        let line = text
            .lines()
            .position(|l| l == "restart_limit = 5000")
            .unwrap()
            + 1;
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "f.toml:{line}: process.restart_limit = 5000: process \"locator\""
            )),
            "{e}"
        );
        let text = format!(
            "{}\n[[standby]]\nname = \"a\"\nrole = \"locator\"\n\n[[standby]]\nname = \"b\"\nrole = \"camera\"\nrestart_window_s = nan\n",
            Launch::DEFAULT_TEXT
        );
        let line = text
            .lines()
            .position(|l| l == "restart_window_s = nan")
            .unwrap()
            + 1;
        let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("f.toml:{line}: standby.restart_window_s = NaN")),
            "{e}"
        );
        // A process's own parameters are bounded alike.
        let text = Launch::DEFAULT_TEXT.replacen(
            "name = \"camera\"\nrole = \"camera\"",
            "name = \"camera\"\nrole = \"camera\"\nset.display = { arm_px = 10000 }",
            1,
        );
        let l = Launch::parse(&text, "f.toml").unwrap();
        let e = l.for_process(&l.processes[2]).unwrap_err();
        assert!(
            e.starts_with("set: display.arm_px = 10000: must be at most 64"),
            "{e}"
        );
    }

    #[test]
    fn hosts_and_their_endpoints_are_checked_by_name_and_line() {
        let split = |hosts: &str, host_of_camera: &str| {
            let text = Launch::DEFAULT_TEXT.replacen(
                "name = \"camera\"\nrole = \"camera\"",
                &format!("name = \"camera\"\nrole = \"camera\"\n{host_of_camera}"),
                1,
            );
            format!("{text}\n{hosts}")
        };
        let two = "[[host]]\nname = \"laptop\"\nlisten = \"tcp/0.0.0.0:7447\"\n\n[[host]]\nname = \"vision\"\nconnect = \"tcp/192.168.1.20:7447\"\n";
        let l = Launch::parse(&split(two, "host = \"vision\""), "f.toml").unwrap();
        assert_eq!(l.hosts.len(), 2);
        assert_eq!(l.hosts[1].endpoint(), "tcp/192.168.1.20:7447");
        assert_eq!(l.processes[2].host.as_deref(), Some("vision"));
        assert!(l.processes[0].host.is_none(), "the default: the local host");
        // Each refusal names the file, the line of the field and the value.
        let cases: [(&str, &str, &str, &str); 6] = [
            (two, "host = \"crio\"", "host = \"crio\"", "process.host = \"crio\": process \"camera\": no [[host]] of that name (the file has [\"laptop\", \"vision\"])"),
            (
                "[[host]]\nname = \"a\"\nlisten = \"tcp/127.0.0.1:7447\"\n\n[[host]]\nname = \"b\"\nlisten = \"tcp/127.0.0.1:7447\"\n",
                "",
                "listen = \"tcp/127.0.0.1:7447\"",
                "host.listen = \"tcp/127.0.0.1:7447\": host \"b\": host \"a\" has this endpoint too",
            ),
            (
                "[[host]]\nname = \"a\"\nlisten = \"tcp/127.0.0.1:70000\"\n",
                "",
                "listen = \"tcp/127.0.0.1:70000\"",
                "port \"70000\": must be 1 to 65535",
            ),
            (
                "[[host]]\nname = \"a\"\nconnect = \"serial/ttyS0\"\n",
                "",
                "connect = \"serial/ttyS0\"",
                "unknown transport \"serial\"",
            ),
            (
                "[[host]]\nname = \"a\"\n",
                "",
                "name = \"a\"",
                "give exactly one of listen and connect",
            ),
            (
                "[[host]]\nname = \"a b\"\nlisten = \"tcp/h:1\"\n",
                "",
                "name = \"a b\"",
                "must be 1-32 characters",
            ),
        ];
        for (hosts, camera, needle, message) in cases {
            let text = split(hosts, camera);
            // The last line that reads `needle` (the second host's, where two do).
            let line = text
                .lines()
                .enumerate()
                .filter(|(_, x)| *x == needle)
                .last()
                .unwrap()
                .0
                + 1;
            let e = Launch::parse(&text, "f.toml").unwrap_err().to_string();
            assert!(e.starts_with(&format!("f.toml:{line}: ")), "{needle}: {e}");
            assert!(e.contains(message), "{e}");
        }
        // Bounded in number.
        let many: String = (0..9)
            .map(|i| {
                format!(
                    "[[host]]\nname = \"h{i}\"\nlisten = \"tcp/127.0.0.1:{}\"\n",
                    7000 + i
                )
            })
            .collect();
        let e = Launch::parse(&split(&many, ""), "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("at most 8 hosts"), "{e}");
        // IPv6 and names are addresses; a bare word is not an endpoint.
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        assert!(check_endpoint("udp/vision-pc.local:7447").is_ok());
        assert!(check_endpoint("tcp/[::zz]:7447").is_err());
        assert!(check_endpoint("vision").is_err());
        assert!(check_endpoint("tcp/vision").is_err());
    }

    #[test]
    fn every_deploy_file_validates() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let l = Launch::load(&path).unwrap_or_else(|e| panic!("{e}"));
                for p in l.processes.iter().chain(&l.standby) {
                    l.for_process(p)
                        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                }
                n += 1;
            }
        }
        assert!(n >= 10, "{n} launch files in {}", dir.display());
    }

    /// `section.key` of every field of `v` (a launch as JSON), tables of tables
    /// flattened one level (the sections).
    fn fields(v: &serde_json::Value) -> Vec<(String, serde_json::Value)> {
        let mut out = Vec::new();
        for (sec, t) in v.as_object().unwrap() {
            if let Some(o) = t.as_object() {
                for (k, x) in o {
                    out.push((format!("{sec}.{k}"), x.clone()));
                }
            }
        }
        out
    }

    #[test]
    fn sim_toml_lists_every_field_with_its_default() {
        let sim = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        // The schema's defaults: a launch of nothing but its processes.
        let bare = Launch::parse(
            "[[process]]\nname = \"motion\"\nrole = \"motion\"\n[[process]]\nname = \"supervisor\"\nrole = \"supervisor\"\n[[process]]\nname = \"camera\"\nrole = \"camera\"\n[[process]]\nname = \"locator\"\nrole = \"locator\"\n",
            "bare.toml",
        )
        .unwrap();
        let (a, b) = (
            serde_json::to_value(&sim).unwrap(),
            serde_json::to_value(&bare).unwrap(),
        );
        let doc: toml::Table = Launch::DEFAULT_TEXT.parse().unwrap();
        let mut n = 0;
        for (field, default) in fields(&b) {
            let (sec, key) = field.split_once('.').unwrap();
            // Optional fields with no value (path.file, camera.replay) are described
            // in comments.
            if default.is_null() {
                assert!(
                    Launch::DEFAULT_TEXT.contains(&format!("# {key} = ")),
                    "{field} is not described in sim.toml"
                );
                continue;
            }
            assert!(
                doc.get(sec).and_then(|t| t.get(key)).is_some(),
                "{field} is not listed in sim.toml"
            );
            let here = &a[sec][key];
            if field == "motion.dob_hz" {
                assert_ne!(here, &default, "the header's exception is stale");
            } else {
                assert_eq!(here, &default, "sim.toml's {field} is not the default");
            }
            n += 1;
        }
        assert!(n >= 80, "{n} fields");
    }

    /// Write `files` (name, text) into a fresh folder; its path.
    fn files(tag: &str, files: &[(&str, &str)]) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("pxs-extends-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for (n, t) in files {
            std::fs::write(d.join(n), t).unwrap();
        }
        d
    }

    #[test]
    fn extends_is_the_base_with_the_files_own_fields_on_top() {
        let d = files(
            "merge",
            &[
                ("sim.toml", Launch::DEFAULT_TEXT),
                (
                    "mid.toml",
                    "extends = \"sim.toml\"\n[motion]\nkp = 5.0\n[run]\nduration_s = 3.0\n",
                ),
                (
                    "top.toml",
                    "extends = \"mid.toml\"\n[run]\nduration_s = 2.0\n[[process]]\nname = \"motion\"\nrole = \"motion\"\n[[process]]\nname = \"supervisor\"\nrole = \"supervisor\"\n[[process]]\nname = \"camera\"\nrole = \"camera\"\n[[process]]\nname = \"loc\"\nrole = \"locator\"\n",
                ),
            ],
        );
        let sim = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let (top, text) = Launch::load_with_text(&d.join("top.toml")).unwrap();
        assert_eq!(top.run.duration_s, 2.0, "the file's own field");
        assert_eq!(top.motion.kp, 5.0, "the middle base's field");
        assert_eq!(
            top.motion.dob_hz, sim.motion.dob_hz,
            "the last base's field"
        );
        assert_eq!(top.processes.len(), 4);
        assert_eq!(
            top.processes[3].name, "loc",
            "its process list replaces the base's"
        );
        // The merged document holds every field, and loads to the same launch.
        let again = Launch::parse(&text, "merged").unwrap();
        assert_eq!(
            serde_json::to_value(&again).unwrap(),
            serde_json::to_value(&top).unwrap()
        );
        assert!(text.starts_with("# ") && text.contains("extends: "));
        // A file that extends sim.toml and changes nothing is sim.toml.
        std::fs::write(d.join("same.toml"), "extends = \"sim.toml\"\n").unwrap();
        let same = Launch::load(&d.join("same.toml")).unwrap();
        assert_eq!(
            serde_json::to_value(&same).unwrap(),
            serde_json::to_value(&sim).unwrap()
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn an_extends_chain_names_the_file_and_line_of_each_error() {
        let d = files(
            "errors",
            &[
                ("sim.toml", Launch::DEFAULT_TEXT),
                (
                    "bad-child.toml",
                    "extends = \"sim.toml\"\n\n[motion]\nkp = -3.0\n",
                ),
                (
                    "bad-base.toml",
                    "extends = \"sim.toml\"\n[camera]\nwidth = 0\n",
                ),
                (
                    "on-bad-base.toml",
                    "# x\nextends = \"bad-base.toml\"\n[motion]\nkp = 4.0\n",
                ),
                (
                    "unknown.toml",
                    "extends = \"sim.toml\"\n[motion]\n\nkpp = 4.0\n",
                ),
                ("a.toml", "extends = \"b.toml\"\n"),
                ("b.toml", "extends = \"a.toml\"\n"),
                ("missing.toml", "extends = \"nope.toml\"\n"),
                ("number.toml", "extends = 5\n"),
            ],
        );
        let err = |f: &str| Launch::load(&d.join(f)).unwrap_err().to_string();
        let cases = [
            ("bad-child.toml", "bad-child.toml:4: motion.kp = -3"),
            ("on-bad-base.toml", "bad-base.toml:3: camera.width = 0"),
            ("unknown.toml", "unknown.toml:4:"),
            ("a.toml", "extends itself"),
            (
                "missing.toml",
                "missing.toml:1: extends = \"nope.toml\": cannot open",
            ),
            ("number.toml", "must be the path of a launch file"),
        ];
        for (f, want) in cases {
            let e = err(f);
            assert!(e.contains(want), "{f}: {e}");
        }
        assert!(
            err("unknown.toml").contains("kpp"),
            "{}",
            err("unknown.toml")
        );
        // A chain longer than MAX_EXTENDS files is refused.
        let d2 = files("deep", &[]);
        for i in 0..MAX_EXTENDS + 2 {
            let text = if i == MAX_EXTENDS + 1 {
                Launch::DEFAULT_TEXT.to_string()
            } else {
                format!("extends = \"f{}.toml\"\n", i + 1)
            };
            std::fs::write(d2.join(format!("f{i}.toml")), text).unwrap();
        }
        let e = Launch::load(&d2.join("f0.toml")).unwrap_err().to_string();
        assert!(e.contains(&format!("at most {MAX_EXTENDS} files")), "{e}");
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_dir_all(&d2);
    }

    #[test]
    fn validation_is_bounded_whatever_the_input() {
        // Larger than a launch file may be: refused before it is parsed, and read no
        // further than the limit (/dev/zero never ends).
        let big = format!(
            "{}#{}\n",
            Launch::DEFAULT_TEXT,
            "x".repeat(MAX_LAUNCH_BYTES)
        );
        let e = Launch::parse(&big, "f.toml").unwrap_err();
        assert!(matches!(e, LaunchError::TooLarge { .. }), "{e}");
        if Path::new("/dev/zero").exists() {
            let e = Launch::load(Path::new("/dev/zero")).unwrap_err();
            assert!(
                e.to_string().contains("larger than the 1048576 bytes"),
                "{e}"
            );
        }
        // Nested just under the limit: the parser's recursion limit, not the stack.
        let half = MAX_LAUNCH_BYTES / 2 - 16;
        let nested = format!("x = {}{}\n", "[".repeat(half), "]".repeat(half));
        let t0 = std::time::Instant::now();
        assert!(matches!(
            Launch::parse(&nested, "f.toml"),
            Err(LaunchError::Syntax { .. })
        ));
        // Ten thousand standby entries: refused by their number (each would be
        // checked with its own parameters, a parse of the whole file each), at the
        // first one too many.
        let mut many = Launch::DEFAULT_TEXT.to_string();
        for i in 0..10_000 {
            many += &format!("[[standby]]\nname = \"s{i}\"\nrole = \"sink\"\n");
        }
        let line = many
            .lines()
            .position(|l| l == format!("name = \"s{MAX_STANDBY}\""))
            .unwrap();
        let e = Launch::parse(&many, "f.toml").unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "f.toml:{line}: standby = 10000: a launch file has at most 32"
            )),
            "{e}"
        );
        // Within the number, every name is checked.
        let mut some = Launch::DEFAULT_TEXT.to_string();
        for i in 0..MAX_STANDBY {
            some += &format!("[[standby]]\nname = \"s{}\"\nrole = \"sink\"\n", i.min(30));
        }
        let e = Launch::parse(&some, "f.toml").unwrap_err().to_string();
        assert!(e.contains("standby.name = \"s30\": is used twice"), "{e}");
        assert!(t0.elapsed().as_secs_f64() < 2.0, "{:?}", t0.elapsed());
    }

    #[test]
    fn find_line_finds_key_in_its_table() {
        let t = "[a]\nx = 1\n[b]\nx = 2\n";
        assert_eq!(find_line(t, "b", "x"), 4);
        assert_eq!(find_line(t, "a", "x"), 2);
        assert_eq!(find_line(t, "b", "y"), 3);
        assert_eq!(find_line(t, "c", "x"), 0);
    }
    #[test]
    fn lockstep_processes_spin_only_with_a_core_for_each() {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.run.spin_us = 50;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        // As many processes as cores (with the orchestrator, one more spinner than
        // cores): nobody spins.
        let one = l.processes[0].clone();
        l.processes = vec![one.clone(); cores];
        assert_eq!(l.lockstep_spin(), std::time::Duration::ZERO);
        // Fewer: they spin for spin_us.
        l.processes = vec![one; cores - 1];
        assert_eq!(l.lockstep_spin(), std::time::Duration::from_micros(50));
    }
}
