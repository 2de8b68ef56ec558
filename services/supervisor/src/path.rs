//! Time-parameterised paths: what the stage should do, sampled at any time.
//!
//! A [`Trajectory`] is a list of pieces (straight lines and arcs), each travelled with
//! a trapezoidal speed profile under the feed-rate and acceleration limits, stopping
//! at the end of each piece (exact stop, as at the corners of a square). All
//! positions are in um, times in s.
//!
//! ```
//! use pixelstage_supervisor::path::Trajectory;
//! let sq = Trajectory::square(2000.0, 1000.0, 20_000.0, 0.0);
//! let end = sq.sample(sq.duration_s() + 1.0);
//! assert!(end.pos[0].abs() < 1e-9 && end.pos[1].abs() < 1e-9);
//! ```
//!
//! Toolpath files (CSV here, G-code in [`crate::gcode`]) are hostile input: they are
//! read through [`read_toolpath`] (regular files of at most [`MAX_FILE_BYTES`]), every
//! point must lie within the display's travel ([`Limits`]), and the path they make is
//! bounded in pieces ([`MAX_PIECES`], [`MAX_SAMPLES`]) and in time
//! ([`MAX_PATH_END_S`]), so that validating and sampling it is bounded in time and
//! memory whatever the file holds.

use std::io::Read;
use std::path::Path;

/// Largest toolpath file read, bytes (16 MiB): far above any part program for a
/// stage of this size (the example part is 427 bytes), and it bounds the memory a
/// file costs (the text, and at most [`MAX_PIECES`] pieces or [`MAX_SAMPLES`] points).
pub const MAX_FILE_BYTES: u64 = 16 * 1024 * 1024;

/// Largest half-travel a toolpath is checked against, um (1 m), whatever
/// `display.size_mm` says: keeps the arithmetic on coordinates (squares of radii,
/// lengths, durations) far from overflow.
pub const MAX_HALF_TRAVEL_UM: f64 = 1e6;

/// Latest time a toolpath may end, s: one day (the bound of `[run] duration_s`)
/// less the second the orchestrator adds after a `--toolpath` path, so that the
/// run it makes of the path stays within one day (86.4 million 1 ms ticks).
pub const MAX_PATH_END_S: f64 = 86_400.0 - 1.0;

/// Most pieces (moves, dwells) a toolpath makes: 250 000 pieces are 24 MB (a piece
/// is 96 bytes), a small multiple of [`MAX_FILE_BYTES`].
pub const MAX_PIECES: usize = 250_000;

/// Most time-stamped points a CSV path holds: 1 000 000 (24 MB, 24 bytes each), a
/// 16 MiB file of `t_s,x_mm,y_mm` lines holds about that many.
pub const MAX_SAMPLES: usize = 1_000_000;

/// Fastest speed between two time-stamped CSV points, um/s (1 m/s, the fastest
/// G-code feed, `F60000`): 300 times the stage's rapids.
pub const MAX_POINT_SPEED_UM_S: f64 = 1e6;

/// Characters of a token or value echoed in an error message, before `...`.
pub const ECHO_CHARS: usize = 40;

/// `s` for an error message: at most [`ECHO_CHARS`] characters, then `...`.
pub fn clip(s: &str) -> String {
    match s.char_indices().nth(ECHO_CHARS) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

/// A number for an error message: three decimals, or an exponent when very large
/// or small (never hundreds of digits).
pub fn num(v: f64) -> String {
    if v == 0.0 || (1e-3..1e9).contains(&v.abs()) {
        format!("{v:.3}")
    } else {
        format!("{v:.3e}")
    }
}

/// Whether `v <= max`: false when `v` is not a number.
pub fn at_most(v: f64, max: f64) -> bool {
    v <= max
}

/// What a toolpath file may ask of the stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Half the travel per axis, um: every point of the path must lie within +-this
    /// of the origin.
    pub half_travel_um: [f64; 2],
}

impl Limits {
    /// The display's travel, as `check_travel` has it: the displayable area
    /// `size_mm` (width, height) centred on the origin; capped at
    /// [`MAX_HALF_TRAVEL_UM`], and zero for a size that is not a number.
    pub fn display(size_mm: [f64; 2]) -> Self {
        let half = size_mm.map(|s| {
            let h = s * 500.0;
            if h.is_nan() {
                0.0
            } else {
                h.clamp(0.0, MAX_HALF_TRAVEL_UM)
            }
        });
        Self {
            half_travel_um: half,
        }
    }

    /// The first axis on which the box `lo .. hi` (um) leaves the travel, and the
    /// coordinate that does.
    pub fn box_outside(&self, lo: [f64; 2], hi: [f64; 2]) -> Option<(usize, f64)> {
        (0..2).find_map(|i| {
            if !at_most(lo[i].abs(), self.half_travel_um[i]) {
                Some((i, lo[i]))
            } else if !at_most(hi[i].abs(), self.half_travel_um[i]) {
                Some((i, hi[i]))
            } else {
                None
            }
        })
    }

    /// "the display's travel of +-.. mm (display.size_mm)" on `axis`.
    pub fn travel(&self, axis: usize) -> String {
        format!(
            "the display's travel of +-{} mm (display.size_mm)",
            num(self.half_travel_um[axis] / 1000.0)
        )
    }

    /// "x = .. mm, beyond the display's travel of +-.. mm (display.size_mm)".
    pub fn beyond(&self, axis: usize, v_um: f64) -> String {
        format!(
            "{} = {} mm, beyond {}",
            ["x", "y"][axis],
            num(v_um / 1000.0),
            self.travel(axis)
        )
    }
}

/// Read a toolpath file as text: a regular file (after symlinks) of at most
/// [`MAX_FILE_BYTES`], in UTF-8. Devices (`/dev/zero`), FIFOs and directories are
/// refused without being read; a file larger than the cap (or growing past it) is
/// refused after reading at most the cap and a byte. The memory is the file's size.
pub fn read_toolpath(path: &Path) -> std::io::Result<String> {
    use std::io::{Error, ErrorKind};
    let regular = |m: &std::fs::Metadata| -> std::io::Result<()> {
        if m.is_file() {
            return Ok(());
        }
        let what = {
            #[cfg(unix)]
            {
                use std::os::unix::fs::FileTypeExt;
                let t = m.file_type();
                if t.is_char_device() || t.is_block_device() {
                    "a device"
                } else if t.is_fifo() {
                    "a FIFO"
                } else if t.is_socket() {
                    "a socket"
                } else if t.is_dir() {
                    "a directory"
                } else {
                    "not a file"
                }
            }
            #[cfg(not(unix))]
            {
                if m.is_dir() {
                    "a directory"
                } else {
                    "not a file"
                }
            }
        };
        Err(Error::new(
            ErrorKind::InvalidInput,
            format!("not a regular file ({what}); a toolpath must be a file"),
        ))
    };
    let too_big = |size: &str| {
        Error::new(
            ErrorKind::InvalidData,
            format!("{size} larger than the {MAX_FILE_BYTES} bytes (16 MiB) a toolpath may be"),
        )
    };
    // Before opening: opening a FIFO would wait for a writer.
    let m = std::fs::metadata(path)?;
    regular(&m)?;
    if m.len() > MAX_FILE_BYTES {
        return Err(too_big(&format!("{} bytes,", m.len())));
    }
    let f = std::fs::File::open(path)?;
    // The file opened may not be the one looked at (replaced in between).
    let m = f.metadata()?;
    regular(&m)?;
    let mut buf = Vec::with_capacity(m.len().min(MAX_FILE_BYTES) as usize + 1);
    f.take(MAX_FILE_BYTES + 1).read_to_end(&mut buf)?;
    if buf.len() as u64 > MAX_FILE_BYTES {
        return Err(too_big("grew while read,"));
    }
    String::from_utf8(buf).map_err(|e| {
        Error::new(
            ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (byte {} is not)",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// Position, velocity and acceleration at one time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct State {
    /// Position, um.
    pub pos: [f64; 2],
    /// Velocity, um/s.
    pub vel: [f64; 2],
    /// Acceleration, um/s^2.
    pub acc: [f64; 2],
}

/// Distance travelled along a piece under a trapezoidal (or triangular) speed profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    /// Length, um.
    pub len: f64,
    /// Peak speed reached, um/s.
    pub v: f64,
    /// Acceleration, um/s^2.
    pub a: f64,
    /// Time accelerating (and decelerating), s.
    pub t_acc: f64,
    /// Time at peak speed, s.
    pub t_cruise: f64,
    /// Speed at the start, um/s (0: from rest).
    pub v0: f64,
    /// Speed at the end, um/s (0: to rest).
    pub v1: f64,
    /// Time decelerating, s (`t_acc` when both ends are at rest).
    pub t_dec: f64,
}

impl Trapezoid {
    /// The fastest profile over `len` under speed `vmax` and acceleration `amax`.
    pub fn new(len: f64, vmax: f64, amax: f64) -> Self {
        let d_acc = vmax * vmax / (2.0 * amax);
        if 2.0 * d_acc >= len {
            // Triangular: never reaches vmax.
            let v = (len * amax).sqrt();
            Self {
                len,
                v,
                a: amax,
                t_acc: v / amax,
                t_cruise: 0.0,
                v0: 0.0,
                v1: 0.0,
                t_dec: v / amax,
            }
        } else {
            Self {
                len,
                v: vmax,
                a: amax,
                t_acc: vmax / amax,
                t_cruise: (len - 2.0 * d_acc) / vmax,
                v0: 0.0,
                v1: 0.0,
                t_dec: vmax / amax,
            }
        }
    }

    /// The fastest profile over `len` from speed `v0` to speed `v1` under `vmax`
    /// and `amax` (`v0`, `v1` at most `vmax`, and reachable from each other over
    /// `len`: |v1² - v0²| <= 2 amax len; the caller's speed plan sees to it, and a
    /// slight excess from rounding is absorbed).
    pub fn between(len: f64, v0: f64, v1: f64, vmax: f64, amax: f64) -> Self {
        let (v0, v1) = (v0.clamp(0.0, vmax), v1.clamp(0.0, vmax));
        let peak = ((2.0 * amax * len + v0 * v0 + v1 * v1) / 2.0).sqrt();
        let v = peak.min(vmax).max(v0).max(v1);
        let d_acc = (v * v - v0 * v0) / (2.0 * amax);
        let d_dec = (v * v - v1 * v1) / (2.0 * amax);
        let cruise = ((len - d_acc - d_dec) / v.max(1e-12)).max(0.0);
        Self {
            len,
            v,
            a: amax,
            t_acc: (v - v0) / amax,
            t_cruise: cruise,
            v0,
            v1,
            t_dec: (v - v1) / amax,
        }
    }

    /// A constant speed `v` over `len` (a blend between two moves).
    pub fn constant(len: f64, v: f64) -> Self {
        Self {
            len,
            v,
            a: 0.0,
            t_acc: 0.0,
            t_cruise: len / v,
            v0: v,
            v1: v,
            t_dec: 0.0,
        }
    }

    /// Total time, s.
    pub fn duration(&self) -> f64 {
        if self.t_dec == self.t_acc {
            2.0 * self.t_acc + self.t_cruise
        } else {
            self.t_acc + self.t_cruise + self.t_dec
        }
    }

    /// (distance, speed, tangential acceleration) at time `t` into the piece.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let t = t.clamp(0.0, self.duration());
        if self.v0 == 0.0 && self.v1 == 0.0 {
            // From rest to rest (every move but a blended one), as it always was.
            let d_acc = 0.5 * self.a * self.t_acc * self.t_acc;
            return if t < self.t_acc {
                (0.5 * self.a * t * t, self.a * t, self.a)
            } else if t < self.t_acc + self.t_cruise {
                (d_acc + self.v * (t - self.t_acc), self.v, 0.0)
            } else if t < self.duration() {
                let r = self.duration() - t;
                (self.len - 0.5 * self.a * r * r, self.a * r, -self.a)
            } else {
                (self.len, 0.0, 0.0)
            };
        }
        let d_acc = self.v0 * self.t_acc + 0.5 * self.a * self.t_acc * self.t_acc;
        if t < self.t_acc {
            (
                self.v0 * t + 0.5 * self.a * t * t,
                self.v0 + self.a * t,
                self.a,
            )
        } else if t < self.t_acc + self.t_cruise {
            (d_acc + self.v * (t - self.t_acc), self.v, 0.0)
        } else if t < self.duration() {
            let r = self.duration() - t;
            (
                self.len - (self.v1 * r + 0.5 * self.a * r * r),
                self.v1 + self.a * r,
                -self.a,
            )
        } else {
            (self.len, self.v1, 0.0)
        }
    }
}

/// The geometry of a piece.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Geom {
    /// Straight line from `p0` to `p1`, um.
    Line {
        /// Start, um.
        p0: [f64; 2],
        /// End, um.
        p1: [f64; 2],
    },
    /// Arc about `center` of radius `r` from angle `a0` through `sweep` (rad, + = ccw).
    Arc {
        /// Centre, um.
        center: [f64; 2],
        /// Radius, um.
        r: f64,
        /// Start angle, rad.
        a0: f64,
        /// Swept angle, rad.
        sweep: f64,
    },
    /// Points of a polyline sampled in time (from CSV): linear between them.
    Samples,
}

#[derive(Debug, Clone)]
struct Piece {
    geom: Geom,
    t0: f64,
    profile: Trapezoid,
}

/// A path in time.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pieces: Vec<Piece>,
    /// Time-stamped points (CSV paths), s and um.
    samples: Vec<(f64, [f64; 2])>,
    start: [f64; 2],
    end_t: f64,
}

fn geom_len(g: &Geom) -> f64 {
    match *g {
        Geom::Line { p0, p1 } => (p1[0] - p0[0]).hypot(p1[1] - p0[1]),
        Geom::Arc { r, sweep, .. } => r * sweep.abs(),
        Geom::Samples => 0.0,
    }
}

/// A box (min, max) growing to hold points; a coordinate that is not a number makes
/// it unbounded on that axis.
#[derive(Debug, Clone, Copy)]
struct Bbox {
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Bbox {
    const EMPTY: Self = Self {
        lo: [f64::INFINITY; 2],
        hi: [f64::NEG_INFINITY; 2],
    };

    fn add(&mut self, p: [f64; 2]) {
        for (i, v) in p.into_iter().enumerate() {
            if v.is_nan() {
                self.lo[i] = f64::NEG_INFINITY;
                self.hi[i] = f64::INFINITY;
            } else {
                self.lo[i] = self.lo[i].min(v);
                self.hi[i] = self.hi[i].max(v);
            }
        }
    }
}

/// Smallest box (min, max) in um holding a piece's geometry: the end points of a
/// line; of an arc, its end points and the extreme points (0, 90, 180, 270 degrees)
/// its sweep passes. Empty (min > max) for [`Geom::Samples`].
pub fn geom_bounds(g: &Geom) -> ([f64; 2], [f64; 2]) {
    let mut b = Bbox::EMPTY;
    match *g {
        Geom::Line { p0, p1 } => {
            b.add(p0);
            b.add(p1);
        }
        Geom::Arc {
            center,
            r,
            a0,
            sweep,
        } => {
            let at = |a: f64| [center[0] + r * a.cos(), center[1] + r * a.sin()];
            b.add(at(a0));
            b.add(at(a0 + sweep));
            let (lo, hi) = if sweep >= 0.0 {
                (a0, a0 + sweep)
            } else {
                (a0 + sweep, a0)
            };
            let q = std::f64::consts::FRAC_PI_2;
            if !at_most(hi - lo, std::f64::consts::TAU) {
                // A full turn (or not a number): the whole circle.
                b.add([center[0] - r, center[1] - r]);
                b.add([center[0] + r, center[1] + r]);
            } else {
                // At most four quarter-turn angles within less than a turn.
                let k0 = (lo / q).ceil();
                for k in 0..5 {
                    let a = (k0 + k as f64) * q;
                    if a > hi {
                        break;
                    }
                    b.add(at(a));
                }
            }
        }
        Geom::Samples => {}
    }
    (b.lo, b.hi)
}

/// A path a file describes exceeds a bound.
#[derive(Debug, Clone, PartialEq)]
pub enum PathBound {
    /// More than [`MAX_PIECES`] pieces.
    TooManyPieces,
    /// The path would end after [`MAX_PATH_END_S`] (or at a time that is not a
    /// number), at `end_s`.
    TooLong {
        /// When it would end, s.
        end_s: f64,
    },
}

impl std::fmt::Display for PathBound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TooManyPieces => write!(f, "the path has more than {MAX_PIECES} moves"),
            Self::TooLong { end_s } => write!(
                f,
                "the path would end at {} s, later than {MAX_PATH_END_S} s (a day less a second)",
                num(*end_s)
            ),
        }
    }
}

impl std::error::Error for PathBound {}

/// A path built piece by piece, refusing pieces beyond [`MAX_PIECES`] or ending
/// after [`MAX_PATH_END_S`]: what a toolpath file makes.
#[derive(Debug, Clone)]
pub struct Builder {
    pieces: Vec<Piece>,
    t: f64,
    amax: f64,
    checked: bool,
}

impl Builder {
    /// An empty path starting at `t_start` s, its moves accelerating at `amax` um/s^2.
    pub fn new(amax: f64, t_start: f64) -> Self {
        Self {
            pieces: Vec::new(),
            t: t_start,
            amax,
            checked: true,
        }
    }

    /// When the path built so far ends, s.
    pub fn end_s(&self) -> f64 {
        self.t
    }

    /// Number of pieces so far.
    pub fn len(&self) -> usize {
        self.pieces.len()
    }

    /// Whether no piece was added.
    pub fn is_empty(&self) -> bool {
        self.pieces.is_empty()
    }

    fn push(&mut self, geom: Geom, profile: Trapezoid) -> Result<(), PathBound> {
        let end_s = self.t + profile.duration();
        if self.checked {
            if self.pieces.len() >= MAX_PIECES {
                return Err(PathBound::TooManyPieces);
            }
            if !at_most(end_s, MAX_PATH_END_S) {
                return Err(PathBound::TooLong { end_s });
            }
        }
        self.pieces.push(Piece {
            geom,
            t0: self.t,
            profile,
        });
        self.t = end_s;
        Ok(())
    }

    /// Travel `geom` at up to `vmax` um/s, from and to a stop.
    pub fn push_move(&mut self, geom: Geom, vmax: f64) -> Result<(), PathBound> {
        let profile = Trapezoid::new(geom_len(&geom), vmax, self.amax);
        self.push(geom, profile)
    }

    /// A piece with a profile of the caller's (a blended move's).
    pub fn push_profile(&mut self, geom: Geom, profile: Trapezoid) -> Result<(), PathBound> {
        self.push(geom, profile)
    }

    /// Hold still at `at` um for `s` seconds.
    pub fn push_dwell(&mut self, at: [f64; 2], s: f64) -> Result<(), PathBound> {
        let profile = Trapezoid {
            len: 0.0,
            v: 0.0,
            a: 0.0,
            t_acc: 0.0,
            t_cruise: s,
            v0: 0.0,
            v1: 0.0,
            t_dec: 0.0,
        };
        self.push(Geom::Line { p0: at, p1: at }, profile)
    }

    /// The path.
    pub fn build(self) -> Trajectory {
        let start = self
            .pieces
            .first()
            .map(|p| Trajectory::eval(&p.geom, 0.0, 0.0, 0.0).pos)
            .unwrap_or_default();
        Trajectory {
            pieces: self.pieces,
            samples: Vec::new(),
            start,
            end_t: self.t,
        }
    }
}

impl Trajectory {
    /// Pieces travelled one after the other from `t_start` s, each with its own
    /// trapezoidal profile.
    pub fn from_pieces(geoms: &[Geom], vmax: f64, amax: f64, t_start: f64) -> Self {
        let moves: Vec<(Geom, f64)> = geoms.iter().map(|g| (*g, vmax)).collect();
        Self::from_moves(&moves, amax, t_start)
    }

    /// Pieces with their own speed limits (um/s), one after the other from `t_start`
    /// s, each with a trapezoidal profile under `amax` (exact stop between pieces).
    /// Not bounded: for paths a file describes, see [`Builder`].
    pub fn from_moves(moves: &[(Geom, f64)], amax: f64, t_start: f64) -> Self {
        let mut b = Builder {
            pieces: Vec::with_capacity(moves.len()),
            t: t_start,
            amax,
            checked: false,
        };
        for (g, vmax) in moves {
            // Unchecked: cannot fail.
            let _ = b.push_move(*g, *vmax);
        }
        b.build()
    }

    /// Square of side `side` um from the origin, counter-clockwise.
    pub fn square(side: f64, vmax: f64, amax: f64, t_start: f64) -> Self {
        let c = [
            [0.0, 0.0],
            [side, 0.0],
            [side, side],
            [0.0, side],
            [0.0, 0.0],
        ];
        let geoms: Vec<Geom> = c
            .windows(2)
            .map(|w| Geom::Line { p0: w[0], p1: w[1] })
            .collect();
        Self::from_pieces(&geoms, vmax, amax, t_start)
    }

    /// Circle of diameter `d` um through the origin (centre at (d/2, 0)), once ccw.
    pub fn circle(d: f64, vmax: f64, amax: f64, t_start: f64) -> Self {
        let g = Geom::Arc {
            center: [d / 2.0, 0.0],
            r: d / 2.0,
            a0: std::f64::consts::PI,
            sweep: 2.0 * std::f64::consts::PI,
        };
        Self::from_pieces(&[g], vmax, amax, t_start)
    }

    /// Jump to `target` um at `t_start`.
    pub fn step(target: [f64; 2], t_start: f64) -> Self {
        Self {
            pieces: Vec::new(),
            samples: vec![(t_start, [0.0, 0.0]), (t_start, target)],
            start: [0.0, 0.0],
            end_t: t_start,
        }
    }

    /// Through time-stamped points (s, um), linear in between, holding the first point
    /// before and the last after.
    pub fn from_samples(samples: Vec<(f64, [f64; 2])>) -> Self {
        let start = samples.first().map(|s| s.1).unwrap_or_default();
        let end_t = samples.last().map(|s| s.0).unwrap_or(0.0);
        Self {
            pieces: Vec::new(),
            samples,
            start,
            end_t,
        }
    }

    /// Time at which the path ends, s.
    pub fn duration_s(&self) -> f64 {
        self.end_t
    }

    fn eval(g: &Geom, s: f64, v: f64, at: f64) -> State {
        match *g {
            Geom::Line { p0, p1 } => {
                let len = geom_len(g);
                let u = if len > 0.0 {
                    [(p1[0] - p0[0]) / len, (p1[1] - p0[1]) / len]
                } else {
                    [0.0, 0.0]
                };
                State {
                    pos: [p0[0] + u[0] * s, p0[1] + u[1] * s],
                    vel: [u[0] * v, u[1] * v],
                    acc: [u[0] * at, u[1] * at],
                }
            }
            Geom::Arc {
                center,
                r,
                a0,
                sweep,
            } => {
                let dir = sweep.signum();
                let ang = a0 + dir * s / r;
                let (sn, cs) = ang.sin_cos();
                // Tangent (direction of travel) and inward normal.
                let t = [-sn * dir, cs * dir];
                let n = [-cs, -sn];
                let ac = v * v / r;
                State {
                    pos: [center[0] + r * cs, center[1] + r * sn],
                    vel: [t[0] * v, t[1] * v],
                    acc: [t[0] * at + n[0] * ac, t[1] * at + n[1] * ac],
                }
            }
            Geom::Samples => State::default(),
        }
    }

    /// The desired state at time `t` s.
    pub fn sample(&self, t: f64) -> State {
        if !self.samples.is_empty() {
            return self.sample_points(t);
        }
        let Some(first) = self.pieces.first() else {
            return State {
                pos: self.start,
                ..State::default()
            };
        };
        if t < first.t0 {
            return State {
                pos: self.start,
                ..State::default()
            };
        }
        let idx = self.pieces.partition_point(|p| p.t0 <= t).saturating_sub(1);
        let p = &self.pieces[idx];
        let (s, v, a) = p.profile.at(t - p.t0);
        Self::eval(&p.geom, s, v, a)
    }

    fn sample_points(&self, t: f64) -> State {
        let s = &self.samples;
        let i = s.partition_point(|p| p.0 <= t);
        if i == 0 {
            return State {
                pos: s[0].1,
                ..State::default()
            };
        }
        if i >= s.len() {
            return State {
                pos: s[s.len() - 1].1,
                ..State::default()
            };
        }
        let (t0, p0) = s[i - 1];
        let (t1, p1) = s[i];
        let dt = t1 - t0;
        let f = (t - t0) / dt;
        let vel = [(p1[0] - p0[0]) / dt, (p1[1] - p0[1]) / dt];
        State {
            pos: [p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])],
            vel,
            acc: [0.0, 0.0],
        }
    }

    /// Smallest box (min, max) in um holding the path: from its geometry (every
    /// piece's [`geom_bounds`], every point), exact and in time proportional to the
    /// pieces whatever the path's duration. A coordinate that is not a number makes
    /// the box unbounded on its axis.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let mut b = Bbox::EMPTY;
        b.add(self.start);
        for p in &self.pieces {
            let (lo, hi) = geom_bounds(&p.geom);
            if lo[0] <= hi[0] {
                b.add(lo);
                b.add(hi);
            }
        }
        for s in &self.samples {
            b.add(s.1);
        }
        (b.lo, b.hi)
    }
}

/// A CSV path could not be used; the message names file, line and field.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// A line is wrong.
    #[error("{file}:{line}: {message}")]
    Line {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong, naming the field.
        message: String,
    },
}

/// How a CSV path of bare points (`x_mm,y_mm`) is travelled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feed {
    /// Speed along the path, um/s.
    pub speed_um_s: f64,
    /// Acceleration limit, um/s^2.
    pub accel_um_s2: f64,
    /// Start time, s.
    pub start_s: f64,
}

/// Parse a CSV path: lines `t_s,x_mm,y_mm` (time-stamped points, linear in between),
/// or `x_mm,y_mm` (points joined by lines from the origin, travelled at `feed`); an
/// optional header line naming the columns (its fields may be quoted,
/// `"x_mm","y_mm"`); `#` comments. Times must increase strictly and end by
/// [`MAX_PATH_END_S`]; every value must be finite, every point within `limits`'
/// travel; time-stamped points at most [`MAX_SAMPLES`], at most
/// [`MAX_POINT_SPEED_UM_S`] apart in speed; bare points at most [`MAX_PIECES`] moves,
/// ending by [`MAX_PATH_END_S`].
pub fn parse_csv(
    text: &str,
    file: &str,
    feed: Feed,
    limits: &Limits,
) -> Result<Trajectory, CsvError> {
    const TIMED: [&str; 3] = ["t_s", "x_mm", "y_mm"];
    const POINTS: [&str; 2] = ["x_mm", "y_mm"];
    let err = |line: usize, message: String| CsvError::Line {
        file: file.to_string(),
        line,
        message,
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut fields: Option<&[&str]> = None;
    let mut rows = 0usize;
    // Time-stamped points, and the line and time (as written) of the last.
    let mut samples: Vec<(f64, [f64; 2])> = Vec::new();
    let mut last = (0, String::new());
    // Bare points: the moves, and where the last ended.
    let mut moves = Builder::new(feed.accel_um_s2, feed.start_s);
    let mut at = [0.0, 0.0];
    // The csv crate splits the fields (quoted ones too); `#` starts a comment,
    // on a line of its own or after the fields.
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(text.as_bytes());
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line() as usize);
                return Err(err(line, format!("not CSV: {e}")));
            }
        }
        let line = record.position().map_or(0, |p| p.line() as usize);
        let mut cols_v: Vec<&str> = Vec::with_capacity(record.len());
        for c in record.iter() {
            match c.split_once('#') {
                Some((before, _)) => {
                    cols_v.push(before.trim());
                    break;
                }
                None => cols_v.push(c),
            }
        }
        while cols_v.last() == Some(&"") && cols_v.len() == 1 {
            cols_v.pop();
        }
        if cols_v.is_empty() {
            continue;
        }
        if cols_v.len() == 1 && cols_v[0].contains(';') {
            return Err(err(
                line,
                format!(
                    "fields separated by ';' ({:?}): a pixelstage CSV separates them by ',' (export it with comma separators and '.' decimals)",
                    clip(cols_v[0])
                ),
            ));
        }
        let n_cols = cols_v.len();
        let content = cols_v.join(",");
        let cols = || cols_v.iter().copied();
        // A header's names, quoted or not (a quote after a space is no CSV quote:
        // `"t_s", "x_mm"` keeps the second's quotes).
        let names_of = || {
            cols().map(|c| {
                c.strip_prefix('"')
                    .and_then(|c| c.strip_suffix('"'))
                    .map_or(c, str::trim)
            })
        };
        if fields.is_none() && cols().next().is_some_and(|c| c.parse::<f64>().is_err()) {
            if names_of().eq(TIMED) {
                fields = Some(&TIMED);
                continue;
            }
            if names_of().eq(POINTS) {
                fields = Some(&POINTS);
                continue;
            }
            return Err(err(
                line,
                format!(
                    "header must be \"t_s,x_mm,y_mm\" or \"x_mm,y_mm\", found {:?}",
                    clip(&content)
                ),
            ));
        }
        let names: &[&str] = match fields {
            Some(f) => f,
            None => {
                let f: &[&str] = if n_cols == 2 { &POINTS } else { &TIMED };
                fields = Some(f);
                f
            }
        };
        if n_cols != names.len() {
            return Err(err(
                line,
                format!(
                    "expected {} fields ({}), found {n_cols}",
                    names.len(),
                    names.join(","),
                ),
            ));
        }
        let mut v = [0.0; 3];
        let mut text_of = [""; 3];
        for (j, c) in cols().enumerate() {
            let field = || format!("field {} (column {}) = {:?}", names[j], j + 1, clip(c));
            let x: f64 = c
                .parse()
                .map_err(|_| err(line, format!("{}: not a number", field())))?;
            if !x.is_finite() {
                return Err(err(line, format!("{}: not finite", field())));
            }
            // Coordinates: within the travel.
            if j + 2 >= names.len() {
                let axis = j + 2 - names.len();
                if !at_most((x * 1000.0).abs(), limits.half_travel_um[axis]) {
                    return Err(err(
                        line,
                        format!("{}: beyond {}", field(), limits.travel(axis)),
                    ));
                }
            }
            v[j] = x;
            text_of[j] = c;
        }
        rows += 1;
        if names.len() == 3 {
            let (t, p) = (v[0], [v[1] * 1000.0, v[2] * 1000.0]);
            let t_text = clip(text_of[0]);
            if let Some(&(t0, p0)) = samples.last() {
                if t <= t0 {
                    return Err(err(
                        line,
                        format!(
                            "field t_s = {t_text}: time must increase (previous {})",
                            clip(&last.1)
                        ),
                    ));
                }
                let speed = (p[0] - p0[0]).hypot(p[1] - p0[1]) / (t - t0);
                if !at_most(speed, MAX_POINT_SPEED_UM_S) {
                    return Err(err(
                        line,
                        format!(
                            "{} mm/s from the point of line {}, faster than {} mm/s",
                            num(speed / 1000.0),
                            last.0,
                            num(MAX_POINT_SPEED_UM_S / 1000.0)
                        ),
                    ));
                }
            } else if t < 0.0 {
                return Err(err(line, format!("field t_s = {t_text}: must be >= 0")));
            }
            if t > MAX_PATH_END_S {
                return Err(err(
                    line,
                    format!(
                        "field t_s = {t_text}: later than {MAX_PATH_END_S} s (a day less a second)"
                    ),
                ));
            }
            if samples.len() >= MAX_SAMPLES {
                return Err(err(line, format!("more than {MAX_SAMPLES} points")));
            }
            samples.push((t, p));
            last = (line, text_of[0].to_string());
        } else {
            let p = [v[0] * 1000.0, v[1] * 1000.0];
            if p != at {
                moves
                    .push_move(Geom::Line { p0: at, p1: p }, feed.speed_um_s)
                    .map_err(|e| err(line, e.to_string()))?;
            }
            at = p;
        }
    }
    if fields == Some(&POINTS) {
        if rows == 0 {
            return Err(err(0, "needs at least one point".to_string()));
        }
        return Ok(moves.build());
    }
    if samples.len() < 2 {
        return Err(err(0, "needs at least two points".to_string()));
    }
    Ok(Trajectory::from_samples(samples))
}

/// Read ([`read_toolpath`]) and parse ([`parse_csv`]) a CSV path file; bare points
/// are travelled at `speed_um_s` under `accel_um_s2` from `start_s`.
pub fn load_csv(
    path: &Path,
    speed_um_s: f64,
    accel_um_s2: f64,
    start_s: f64,
    limits: &Limits,
) -> Result<Trajectory, CsvError> {
    let file = path.display().to_string();
    let text = read_toolpath(path).map_err(|source| CsvError::Read {
        file: file.clone(),
        source,
    })?;
    parse_csv(
        &text,
        &file,
        Feed {
            speed_um_s,
            accel_um_s2,
            start_s,
        },
        limits,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_reaches_its_length_with_limits_respected() {
        let p = Trapezoid::new(2000.0, 1000.0, 20_000.0);
        assert!((p.t_acc - 0.05).abs() < 1e-12);
        assert!((p.duration() - 2.05).abs() < 1e-12);
        let (s, v, _) = p.at(p.duration());
        assert_eq!((s, v), (2000.0, 0.0));
        let (s, v, a) = p.at(1.0);
        assert!((s - (25.0 + 950.0)).abs() < 1e-9 && v == 1000.0 && a == 0.0);
    }

    #[test]
    fn triangular_profile_when_too_short() {
        let p = Trapezoid::new(10.0, 1000.0, 20_000.0);
        assert_eq!(p.t_cruise, 0.0);
        assert!((p.v - (10.0f64 * 20_000.0).sqrt()).abs() < 1e-9);
        assert!((p.at(p.duration()).0 - 10.0).abs() < 1e-12);
    }

    #[test]
    fn square_visits_its_corners() {
        let sq = Trajectory::square(2000.0, 1000.0, 20_000.0, 0.5);
        let side = Trapezoid::new(2000.0, 1000.0, 20_000.0).duration();
        let c = sq.sample(0.5 + side).pos;
        assert!((c[0] - 2000.0).abs() < 1e-9 && c[1].abs() < 1e-9, "{c:?}");
        let c = sq.sample(0.5 + 2.0 * side).pos;
        assert!(
            (c[0] - 2000.0).abs() < 1e-9 && (c[1] - 2000.0).abs() < 1e-9,
            "{c:?}"
        );
        assert_eq!(sq.sample(0.1).pos, [0.0, 0.0]);
    }

    #[test]
    fn circle_stays_on_its_radius_with_centripetal_acceleration() {
        let c = Trajectory::circle(2000.0, 1000.0, 20_000.0, 0.0);
        for k in 0..100 {
            let s = c.sample(k as f64 * c.duration_s() / 100.0);
            let r = (s.pos[0] - 1000.0).hypot(s.pos[1]);
            assert!((r - 1000.0).abs() < 1e-6, "{r}");
        }
        // Mid-revolution at cruise speed: |a| = v^2 / r = 1000 um/s^2.
        let s = c.sample(c.duration_s() / 2.0);
        let a = s.acc[0].hypot(s.acc[1]);
        assert!((a - 1000.0).abs() < 1e-6, "{a}");
    }

    /// The default display's travel, +-150 x +-112.5 mm.
    const TRAVEL: Limits = Limits {
        half_travel_um: [150_000.0, 112_500.0],
    };

    const FEED: Feed = Feed {
        speed_um_s: 1000.0,
        accel_um_s2: 20_000.0,
        start_s: 0.0,
    };

    #[test]
    fn csv_of_points_is_travelled_at_the_feed() {
        let t = parse_csv("x_mm,y_mm\n1,0\n1,1\n", "p.csv", FEED, &TRAVEL).unwrap();
        // Two 1 mm lines at 1 mm/s with 20 mm/s^2: 1.05 s each.
        assert!((t.duration_s() - 2.1).abs() < 1e-9, "{}", t.duration_s());
        assert_eq!(t.sample(10.0).pos, [1000.0, 1000.0]);
        let mid = t.sample(0.525);
        assert!((mid.pos[0] - 500.0).abs() < 1e-6 && (mid.vel[0] - 1000.0).abs() < 1e-6);
        let e = parse_csv("x_mm,y_mm\n1,0\n2,inf\n", "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:3: field y_mm (column 2)"), "{e}");
    }

    #[test]
    fn csv_interpolates_and_names_bad_lines() {
        let t = parse_csv("t_s,x_mm,y_mm\n0,0,0\n1,1,2\n", "p.csv", FEED, &TRAVEL).unwrap();
        let s = t.sample(0.5);
        assert_eq!(s.pos, [500.0, 1000.0]);
        assert_eq!(s.vel, [1000.0, 2000.0]);
        let e = parse_csv("0,0,0\n1,abc,2\n", "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "p.csv:2: field x_mm (column 2) = \"abc\": not a number");
        let e = parse_csv("0,0,0\n1,1,1\n1,2,2\n", "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:3: field t_s = 1"), "{e}");
        let e = parse_csv("0,0,0\n1,NaN,1\n", "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:2: field x_mm"), "{e}");
        let e = parse_csv("0,0,0\n1,1\n", "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:2: expected 3 fields"), "{e}");
    }

    /// A scratch directory of this test process.
    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("pixelstage-path-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn csv_err(text: &str) -> String {
        parse_csv(text, "p.csv", FEED, &TRAVEL)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bounds_come_from_the_geometry_whatever_the_duration() {
        // Issue 13: sampled every 1 ms, a path of 3e20 s had no sample but its start
        // (the sample count overflowed), and one of 3e8 s took hours.
        let far = Trajectory::from_pieces(
            &[Geom::Line {
                p0: [0.0, 0.0],
                p1: [1e24, -5.0],
            }],
            3300.0,
            20_000.0,
            0.0,
        );
        assert_eq!(far.bounds(), ([0.0, -5.0], [1e24, 0.0]));
        // Exact on arcs: the circle through the origin of diameter 2 mm.
        let (lo, hi) = Trajectory::circle(2000.0, 1000.0, 20_000.0, 0.0).bounds();
        for (a, b) in lo.iter().chain(&hi).zip([0.0, -1000.0, 2000.0, 1000.0]) {
            assert!((a - b).abs() < 1e-9, "{lo:?} {hi:?}");
        }
        // A quarter from 10 to 100 degrees passes 90 degrees only.
        let g = Geom::Arc {
            center: [0.0, 0.0],
            r: 1.0,
            a0: 10f64.to_radians(),
            sweep: 90f64.to_radians(),
        };
        let (lo, hi) = geom_bounds(&g);
        assert!((hi[1] - 1.0).abs() < 1e-12 && (hi[0] - 10f64.to_radians().cos()).abs() < 1e-12);
        assert!((lo[0] - 100f64.to_radians().cos()).abs() < 1e-12);
        assert!((lo[1] - 10f64.to_radians().sin()).abs() < 1e-12);
        // Not a number: unbounded, so the travel check refuses it.
        let nan = Trajectory::from_pieces(
            &[Geom::Line {
                p0: [0.0, 0.0],
                p1: [f64::NAN, 1.0],
            }],
            1.0,
            1.0,
            0.0,
        );
        assert_eq!(
            nan.bounds(),
            ([f64::NEG_INFINITY, 0.0], [f64::INFINITY, 1.0])
        );
        // Huge angles do not loop.
        let g = Geom::Arc {
            center: [0.0, 0.0],
            r: 1.0,
            a0: 1e300,
            sweep: 1.0,
        };
        let (lo, hi) = geom_bounds(&g);
        assert!(lo[0] <= hi[0]);
    }

    #[test]
    fn csv_points_beyond_the_travel_are_refused() {
        // Issue 13: a point at 1e300 passed the travel check.
        let e = csv_err("x_mm,y_mm\n1,0\n1e300,0\n");
        assert_eq!(
            e,
            "p.csv:3: field x_mm (column 1) = \"1e300\": beyond the display's travel of +-150.000 mm (display.size_mm)"
        );
        let e = csv_err("t_s,x_mm,y_mm\n0,0,0\n1,0,-112.6\n");
        assert!(e.starts_with("p.csv:3: field y_mm (column 3) = \"-112.6\": beyond the display's travel of +-112.500 mm"), "{e}");
        assert!(parse_csv("150,-112.5\n", "p.csv", FEED, &TRAVEL).is_ok());
        // Through the launch, also with a huge display (checked at most 1 m).
        use pixelstage_interfaces::launch::{Launch, PathKind};
        let dir = scratch("far");
        let f = dir.join("far.csv");
        std::fs::write(&f, "x_mm,y_mm\n1e300,0\n").unwrap();
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.path.kind = PathKind::Csv;
        l.path.file = Some(f);
        let e = crate::trajectory(&l).unwrap_err().to_string();
        assert!(
            e.contains("far.csv:2: field x_mm (column 1) = \"1e300\": beyond"),
            "{e}"
        );
        l.display.size_mm = [1e300, 1e300];
        let e = crate::trajectory(&l).unwrap_err().to_string();
        assert!(e.contains("+-1000.000 mm"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn csv_nan_and_infinity_are_refused() {
        for (v, what) in [
            ("NaN", "not finite"),
            ("nan", "not finite"),
            ("inf", "not finite"),
            ("-inf", "not finite"),
            ("infinity", "not finite"),
            ("1e400", "not finite"),
            ("0x10", "not a number"),
            ("", "not a number"),
        ] {
            let e = csv_err(&format!("x_mm,y_mm\n1,{v}\n"));
            assert_eq!(e, format!("p.csv:2: field y_mm (column 2) = {v:?}: {what}"));
            let e = csv_err(&format!("0,0,0\n{v},1,1\n"));
            assert!(e.starts_with("p.csv:2: field t_s (column 1)"), "{e}");
        }
    }

    #[test]
    fn csv_paths_are_bounded_in_time_speed_and_points() {
        let e = csv_err("0,0,0\n1000000000,1,1\n");
        assert!(
            e.contains("field t_s = 1000000000: later than 86399 s"),
            "{e}"
        );
        // Bare points too slow to end within a day.
        let slow = Feed {
            speed_um_s: 1.0,
            ..FEED
        };
        let e = parse_csv("x_mm,y_mm\n1,0\n100,0\n", "p.csv", slow, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("p.csv:3: the path would end at 100000.000 s, later than 86399 s"),
            "{e}"
        );
        // Time-stamped points: speed.
        let e = csv_err("0,0,0\n0.000001,100,0\n");
        assert!(
            e.starts_with(
                "p.csv:2: 100000000.000 mm/s from the point of line 1, faster than 1000.000 mm/s"
            ),
            "{e}"
        );
        // Bare points: at most MAX_PIECES moves (2 MB of text).
        let mut text = String::with_capacity(2_100_000);
        for _ in 0..=MAX_PIECES / 2 {
            text.push_str("1,0\n0,0\n");
        }
        let fast = Feed {
            speed_um_s: 1e6,
            accel_um_s2: 1e9,
            start_s: 0.0,
        };
        let e = parse_csv(&text, "p.csv", fast, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            format!(
                "p.csv:{}: the path has more than {MAX_PIECES} moves",
                MAX_PIECES + 1
            )
        );
    }

    #[test]
    fn csv_time_stamped_points_are_bounded_in_number() {
        // At most MAX_SAMPLES (12 MB of text).
        use std::fmt::Write;
        let mut text = String::with_capacity(13_000_000);
        for k in 0..=MAX_SAMPLES {
            writeln!(text, "{}.{:03},0,0", k / 1000, k % 1000).unwrap();
        }
        let e = csv_err(&text);
        assert_eq!(
            e,
            format!("p.csv:{}: more than {MAX_SAMPLES} points", MAX_SAMPLES + 1)
        );
    }

    #[test]
    fn a_10_mb_number_in_a_csv_is_cut_short_in_the_error() {
        // Issue 13: the whole 10 MB number was echoed in the error.
        let digits = "1".repeat(10_000_000);
        let texts = [
            |d: &str| format!("x_mm,y_mm\n{d},0\n"),
            |d: &str| format!("x_mm,y_mm\n0,{d}x\n"),
            |d: &str| format!("t_s,x_mm,y_mm\n2,0,0\n1{d},0,0\n"),
            |d: &str| format!("t_s,x_mm,y_mm\n0.{d},0,0\n0.1,0,0\n"),
            |d: &str| format!("{d}a,b\n"),
            |d: &str| format!("x_mm,y_mm,{d}\n"),
            |d: &str| format!("1,{}\n", d.replace('1', ",")),
        ];
        for text in texts.iter().map(|f| f(&digits)) {
            let e = csv_err(&text);
            assert!(e.len() < 200, "{} bytes: {}", e.len(), &e[..300]);
        }
    }

    #[test]
    fn csv_with_semicolons_or_broken_quotes_is_refused_by_line() {
        let e = csv_err("x_mm;y_mm\n1;0\n");
        assert!(
            e.starts_with("p.csv:1: fields separated by ';' (\"x_mm;y_mm\"): a pixelstage CSV separates them by ','"),
            "{e}"
        );
        let e = csv_err("x_mm,y_mm\n1,0\n2;0\n");
        assert!(e.starts_with("p.csv:3: fields separated by ';'"), "{e}");
        // Quoted numbers are numbers; a trailing comment is a comment.
        let t = parse_csv(
            "x_mm,y_mm\n\"1\",0 # first corner\n",
            "p.csv",
            FEED,
            &TRAVEL,
        )
        .unwrap();
        assert_eq!(t.sample(10.0).pos, [1000.0, 0.0]);
        // A quote left open takes the lines after it into its field.
        let e = csv_err("x_mm,y_mm\n1,0\n1,\"1\n2,0\n");
        assert!(
            e.starts_with("p.csv:3:") && e.contains("not a number"),
            "{e}"
        );
    }

    #[test]
    fn quoted_csv_headers_are_accepted() {
        let t = parse_csv("\"x_mm\",\"y_mm\"\n1,0\n", "p.csv", FEED, &TRAVEL).unwrap();
        assert_eq!(t.sample(10.0).pos, [1000.0, 0.0]);
        let t = parse_csv(
            "\u{feff}\"t_s\", \"x_mm\" ,\"y_mm\"\r\n0,0,0\r\n1,1,1\r\n",
            "p.csv",
            FEED,
            &TRAVEL,
        )
        .unwrap();
        assert_eq!(t.sample(0.5).pos, [500.0, 500.0]);
        let e = csv_err("\"x_mm\",\"z_mm\"\n1,0\n");
        assert!(e.starts_with("p.csv:1: header must be"), "{e}");
    }

    #[test]
    fn a_symlink_to_dev_zero_is_refused_unread() {
        // Issue 13: read whole, it grew to 6.7 GB within 5 s.
        let dir = scratch("zero");
        let f = dir.join("zero.csv");
        let _ = std::fs::remove_file(&f);
        std::os::unix::fs::symlink("/dev/zero", &f).unwrap();
        let e = read_toolpath(&f).unwrap_err().to_string();
        assert!(e.contains("not a regular file (a device)"), "{e}");
        let e = load_csv(&f, 1000.0, 20_000.0, 0.0, &TRAVEL)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("{}: cannot read: not a regular file", f.display())),
            "{e}"
        );
        let e = read_toolpath(&dir).unwrap_err().to_string();
        assert!(e.contains("(a directory)"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_fifo_is_refused_without_waiting_for_a_writer() {
        let dir = scratch("fifo");
        let f = dir.join("fifo.nc");
        let _ = std::fs::remove_file(&f);
        match std::process::Command::new("mkfifo").arg(&f).status() {
            Ok(s) if s.success() => {}
            _ => {
                eprintln!("no mkfifo: skipped");
                return;
            }
        }
        // A writer, so that a regression (opening the FIFO) reads a program and
        // fails the test instead of waiting for ever.
        let w = f.clone();
        let writer = std::thread::spawn(move || {
            use std::io::Write;
            let mut o = std::fs::OpenOptions::new().write(true).open(w).unwrap();
            let _ = o.write_all(b"G1 X1 F60\n");
        });
        let r = read_toolpath(&f);
        if r.is_err() {
            // Not opened: release the writer.
            drop(std::fs::File::open(&f).unwrap());
        }
        writer.join().unwrap();
        let e = r.unwrap_err().to_string();
        assert!(e.contains("not a regular file (a FIFO)"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn oversized_and_binary_files_are_refused() {
        // Issue 13: a 50 MB G-code file took 678 MB.
        let dir = scratch("big");
        let f = dir.join("big.csv");
        std::fs::write(&f, vec![b'\n'; 17_000_000]).unwrap();
        let e = read_toolpath(&f).unwrap_err().to_string();
        assert_eq!(
            e,
            "17000000 bytes, larger than the 16777216 bytes (16 MiB) a toolpath may be"
        );
        std::fs::write(&f, b"x_mm,y_mm\n1,\xff\n").unwrap();
        let e = read_toolpath(&f).unwrap_err().to_string();
        assert_eq!(e, "not UTF-8 text (byte 12 is not)");
        std::fs::write(&f, b"x_mm,y_mm\n1,0\n").unwrap();
        assert_eq!(read_toolpath(&f).unwrap(), "x_mm,y_mm\n1,0\n");
        let e = read_toolpath(&dir.join("none.csv")).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        let _ = std::fs::remove_dir_all(dir);
    }
}
