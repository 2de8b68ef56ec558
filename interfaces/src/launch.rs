//! The launch file: a TOML document that says which processes to start and every
//! parameter of the experiment. `deploy/sim.toml` is the default and documents each
//! field.
//!
//! A launch file is parsed and validated whole before anything starts; every error
//! names the file, the line and the field.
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
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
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
}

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
    /// The predictive planner, instantaneous correction.
    Instantaneous,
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

/// How the PI's gains are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PiFormKind {
    /// LabVIEW: kp and the integral time ti_min in minutes.
    Labview,
    /// Parallel: kp and ki_per_s.
    Parallel,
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
        }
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
}

/// Most processes a launch file may start (the clock's acknowledgement service has
/// room for them, restarted ones and a swap's replacement).
pub const MAX_PROCESSES: usize = 12;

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
        Launch::parse(&text, &name).map_err(|e| {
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
}

/// Checks of one field, with the line it stands on.
struct Checker<'a> {
    text: &'a str,
    file: &'a str,
}

impl Checker<'_> {
    fn fail(&self, section: &str, key: &str, value: impl ToString, message: &str) -> LaunchError {
        LaunchError::Invalid {
            file: self.file.to_string(),
            line: find_line(self.text, section, key),
            field: if section.is_empty() {
                key.to_string()
            } else {
                format!("{section}.{key}")
            },
            value: value.to_string(),
            message: message.to_string(),
        }
    }

    fn positive(&self, section: &str, key: &str, v: f64) -> Result<(), LaunchError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.fail(section, key, v, "must be a finite number > 0"))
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

    fn non_negative(&self, section: &str, key: &str, v: f64) -> Result<(), LaunchError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.fail(section, key, v, "must be a finite number >= 0"))
        }
    }

    /// `v_ms` must be a whole number (>= min) of ticks.
    fn ticks(
        &self,
        section: &str,
        key: &str,
        v_ms: f64,
        tick_ns: u64,
        min: u64,
    ) -> Result<u64, LaunchError> {
        if min == 0 {
            self.non_negative(section, key, v_ms)?;
        } else {
            self.positive(section, key, v_ms)?;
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

    /// Parse and validate `text`; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Launch, LaunchError> {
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

    /// Read, parse and validate a launch file. Relative paths inside it (the CSV path)
    /// are resolved against the file's folder.
    pub fn load(path: &Path) -> Result<Launch, LaunchError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Read {
            file: file.clone(),
            source,
        })?;
        let mut launch = Launch::parse(&text, &file)?;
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
        Ok(launch)
    }

    /// Servo tick, ns.
    pub fn tick_ns(&self) -> u64 {
        self.run.tick_us * NS_PER_US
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
        let c = Checker { text, file };
        let r = &self.run;
        c.positive("run", "duration_s", r.duration_s)?;
        if r.duration_s > 86_400.0 {
            return Err(c.fail("run", "duration_s", r.duration_s, "must be at most one day"));
        }
        if !(10..=100_000).contains(&r.tick_us) {
            return Err(c.fail("run", "tick_us", r.tick_us, "must be 10 to 100000 us"));
        }
        if r.ack_timeout_ms < 100 {
            return Err(c.fail("run", "ack_timeout_ms", r.ack_timeout_ms, "must be >= 100"));
        }
        if !(10..=10_000).contains(&r.heartbeat_ms) {
            return Err(c.fail(
                "run",
                "heartbeat_ms",
                r.heartbeat_ms,
                "must be 10 to 10000 ms",
            ));
        }
        if r.heartbeat_timeout_ms != 0 && r.heartbeat_timeout_ms < 3 * r.heartbeat_ms {
            return Err(c.fail(
                "run",
                "heartbeat_timeout_ms",
                r.heartbeat_timeout_ms,
                "must be 0 (off) or at least three heartbeat periods (run.heartbeat_ms)",
            ));
        }
        let tick_ns = self.tick_ns();
        // Lockstep: a measurement is computed on the tick after its exposure and
        // released on a later one, so tau is at least two ticks. Realtime: tau is an
        // extra delay on top of what the work really takes, and may be 0.
        let min_tau = if r.clock == ClockMode::Lockstep { 2 } else { 0 };
        c.ticks("vision", "tau_ms", self.vision.tau_ms, tick_ns, min_tau)?;
        c.ticks(
            "camera",
            "frame_period_ms",
            self.camera.frame_period_ms,
            tick_ns,
            1,
        )?;
        c.ticks("display", "update_ms", self.display.update_ms, tick_ns, 1)?;

        let p = &self.path;
        c.positive("path", "size_mm", p.size_mm)?;
        c.positive("path", "speed_mm_s", p.speed_mm_s)?;
        c.positive("path", "accel_mm_s2", p.accel_mm_s2)?;
        c.non_negative("path", "start_s", p.start_s)?;
        for (k, v) in [("x_mm", p.x_mm), ("y_mm", p.y_mm)] {
            if !v.is_finite() {
                return Err(c.fail("path", k, v, "must be finite"));
            }
        }
        if p.kind == PathKind::Gcode && p.file.is_none() {
            return Err(c.fail("path", "kind", "\"gcode\"", "needs path.file"));
        }
        if p.kind == PathKind::Csv && p.file.is_none() {
            return Err(c.fail("path", "kind", "\"csv\"", "needs path.file"));
        }

        let d = &self.display;
        c.positive("display", "pixel_w_um", d.pixel_w_um)?;
        c.positive("display", "pixel_h_um", d.pixel_h_um)?;
        c.positive("display", "size_mm", d.size_mm[0].min(d.size_mm[1]))?;
        if d.line_px == 0 || d.line_px > 64 {
            return Err(c.fail("display", "line_px", d.line_px, "must be 1 to 64"));
        }
        if d.arm_px < d.line_px * 2 {
            return Err(c.fail(
                "display",
                "arm_px",
                d.arm_px,
                "must be at least 2 x line_px",
            ));
        }

        let cam = &self.camera;
        if !(16..=8192).contains(&cam.width) {
            return Err(c.fail("camera", "width", cam.width, "must be 16 to 8192 px"));
        }
        if !(16..=8192).contains(&cam.height) {
            return Err(c.fail("camera", "height", cam.height, "must be 16 to 8192 px"));
        }
        c.positive("camera", "pixel_um", cam.pixel_um)?;
        c.positive("camera", "magnification", cam.magnification)?;
        c.non_negative("camera", "psf_sigma_px", cam.psf_sigma_px)?;
        c.non_negative("camera", "exposure_us", cam.exposure_us)?;
        c.non_negative("camera", "black_dn", cam.black_dn)?;
        c.positive("camera", "signal_dn", cam.signal_dn)?;
        c.positive("camera", "gain_e_per_dn", cam.gain_e_per_dn)?;
        c.non_negative("camera", "read_noise_dn", cam.read_noise_dn)?;
        c.non_negative("camera", "dsnu_dn", cam.dsnu_dn)?;
        if !(cam.prnu.is_finite() && (0.0..0.5).contains(&cam.prnu)) {
            return Err(c.fail("camera", "prnu", cam.prnu, "must be 0 to 0.5"));
        }
        if cam.flat_field_frames > 10_000 {
            return Err(c.fail(
                "camera",
                "flat_field_frames",
                cam.flat_field_frames,
                "must be 0 (off) to 10000",
            ));
        }
        if !(1..=6).contains(&cam.quadrature) {
            return Err(c.fail("camera", "quadrature", cam.quadrature, "must be 1 to 6"));
        }
        if cam.black_dn + cam.signal_dn > 255.0 {
            return Err(c.fail(
                "camera",
                "signal_dn",
                cam.signal_dn,
                "black_dn + signal_dn must fit in 8 bits (<= 255)",
            ));
        }

        let m = &self.motion;
        c.positive("motion", "kp", m.kp)?;
        c.positive("motion", "ti_min", m.ti_min)?;
        c.positive("motion", "drive_limit_v", m.drive_limit_v)?;
        c.non_negative("motion", "ki_per_s", m.ki_per_s)?;
        c.positive("motion", "plant_gain", m.plant_gain)?;
        c.non_negative("path", "planner_step_um", self.path.planner_step_um)?;
        if m.pwm_periods_per_tick == 0 || m.pwm_periods_per_tick > 1000 {
            return Err(c.fail(
                "motion",
                "pwm_periods_per_tick",
                m.pwm_periods_per_tick,
                "must be 1 to 1000",
            ));
        }
        c.non_negative("motion", "encoder_counts_per_mm", m.encoder_counts_per_mm)?;
        c.non_negative("motion", "watchdog_age_ms", m.watchdog_age_ms)?;
        c.positive("motion", "watchdog_max_err_um", m.watchdog_max_err_um)?;
        c.non_negative("motion", "watchdog_predict_ms", m.watchdog_predict_ms)?;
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
        let st = &self.stage;
        for (k, v) in [
            ("squareness_urad", st.squareness_urad),
            ("straightness_x_um", st.straightness_x_um),
            ("straightness_y_um", st.straightness_y_um),
            ("scale_x_ppm", st.scale_x_ppm),
            ("scale_y_ppm", st.scale_y_ppm),
            ("thermal_um_per_s", st.thermal_um_per_s[0]),
            ("thermal_um_per_s", st.thermal_um_per_s[1]),
            ("yaw_urad_per_mm", st.yaw_urad_per_mm),
        ] {
            if !v.is_finite() {
                return Err(c.fail("stage", k, v, "must be a finite number"));
            }
        }
        c.positive("stage", "straightness_period_mm", st.straightness_period_mm)?;

        self.validate_processes(&c)
    }

    fn validate_processes(&self, c: &Checker) -> Result<(), LaunchError> {
        let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
        for p in self.processes.iter().chain(&self.standby) {
            if let Some(&bad) = p.cpus.iter().find(|&&k| k >= ncpu) {
                return Err(c.fail(
                    "process",
                    "cpus",
                    bad,
                    &format!(
                        "process {:?}: this machine has CPUs 0 to {}",
                        p.name,
                        ncpu - 1
                    ),
                ));
            }
            if !(p.restart_window_s.is_finite() && p.restart_window_s > 0.0) {
                return Err(c.fail(
                    "process",
                    "restart_window_s",
                    p.restart_window_s,
                    &format!("process {:?}: must be a number of seconds > 0", p.name),
                ));
            }
            if p.restart_backoff_ms > 60_000 {
                return Err(c.fail(
                    "process",
                    "restart_backoff_ms",
                    p.restart_backoff_ms,
                    &format!("process {:?}: must be at most 60000 ms", p.name),
                ));
            }
            if let Some(pr) = p.rt_priority {
                if !(1..=99).contains(&pr) {
                    return Err(c.fail(
                        "process",
                        "rt_priority",
                        pr,
                        &format!("process {:?}: must be 1 to 99 (SCHED_FIFO)", p.name),
                    ));
                }
            }
        }
        if self.processes.is_empty() {
            return Err(c.fail("process", "", "(none)", "the launch file starts no process"));
        }
        if self.processes.len() > MAX_PROCESSES {
            return Err(c.fail(
                "process",
                "",
                self.processes.len(),
                &format!("a run starts at most {MAX_PROCESSES} processes"),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for p in self.processes.iter().chain(&self.standby) {
            let ok_name = !p.name.is_empty()
                && p.name.len() <= 32
                && p.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
            if !ok_name {
                return Err(c.fail(
                    "process",
                    "name",
                    format!("{:?}", p.name),
                    "must be 1-32 characters of a-z, 0-9, '-' or '_'",
                ));
            }
            if !seen.insert(p.name.clone()) {
                return Err(c.fail("process", "name", format!("{:?}", p.name), "is used twice"));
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

    #[test]
    fn find_line_finds_key_in_its_table() {
        let t = "[a]\nx = 1\n[b]\nx = 2\n";
        assert_eq!(find_line(t, "b", "x"), 4);
        assert_eq!(find_line(t, "a", "x"), 2);
        assert_eq!(find_line(t, "b", "y"), 3);
        assert_eq!(find_line(t, "c", "x"), 0);
    }
}
