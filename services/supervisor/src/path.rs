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

use std::path::Path;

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
            }
        } else {
            Self {
                len,
                v: vmax,
                a: amax,
                t_acc: vmax / amax,
                t_cruise: (len - 2.0 * d_acc) / vmax,
            }
        }
    }

    /// Total time, s.
    pub fn duration(&self) -> f64 {
        2.0 * self.t_acc + self.t_cruise
    }

    /// (distance, speed, tangential acceleration) at time `t` into the piece.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let t = t.clamp(0.0, self.duration());
        let d_acc = 0.5 * self.a * self.t_acc * self.t_acc;
        if t < self.t_acc {
            (0.5 * self.a * t * t, self.a * t, self.a)
        } else if t < self.t_acc + self.t_cruise {
            (d_acc + self.v * (t - self.t_acc), self.v, 0.0)
        } else if t < self.duration() {
            let r = self.duration() - t;
            (self.len - 0.5 * self.a * r * r, self.a * r, -self.a)
        } else {
            (self.len, 0.0, 0.0)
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

impl Trajectory {
    /// Pieces travelled one after the other from `t_start` s, each with its own
    /// trapezoidal profile.
    pub fn from_pieces(geoms: &[Geom], vmax: f64, amax: f64, t_start: f64) -> Self {
        let moves: Vec<(Geom, f64)> = geoms.iter().map(|g| (*g, vmax)).collect();
        Self::from_moves(&moves, amax, t_start)
    }

    /// Pieces with their own speed limits (um/s), one after the other from `t_start`
    /// s, each with a trapezoidal profile under `amax` (exact stop between pieces).
    pub fn from_moves(moves: &[(Geom, f64)], amax: f64, t_start: f64) -> Self {
        let mut t = t_start;
        let mut pieces = Vec::with_capacity(moves.len());
        for (g, vmax) in moves {
            let profile = Trapezoid::new(geom_len(g), *vmax, amax);
            pieces.push(Piece {
                geom: *g,
                t0: t,
                profile,
            });
            t += profile.duration();
        }
        let start = pieces
            .first()
            .map(|p| Self::eval(&p.geom, 0.0, 0.0, 0.0).pos)
            .unwrap_or_default();
        Self {
            pieces,
            samples: Vec::new(),
            start,
            end_t: t,
        }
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

    /// Smallest box (min, max) in um holding the path, sampled every 1 ms.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let n = (self.end_t / 1e-3).ceil() as usize + 1;
        let mut add = |p: [f64; 2]| {
            for i in 0..2 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        };
        add(self.start);
        for k in 0..=n {
            add(self.sample(k as f64 * 1e-3).pos);
        }
        for s in &self.samples {
            add(s.1);
        }
        (lo, hi)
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
/// optional header line naming the columns; `#` comments. Times must increase
/// strictly; every value must be finite.
pub fn parse_csv(text: &str, file: &str, feed: Feed) -> Result<Trajectory, CsvError> {
    const TIMED: [&str; 3] = ["t_s", "x_mm", "y_mm"];
    const POINTS: [&str; 2] = ["x_mm", "y_mm"];
    let err = |line: usize, message: String| CsvError::Line {
        file: file.to_string(),
        line,
        message,
    };
    let mut fields: Option<&[&str]> = None;
    let mut rows: Vec<(usize, Vec<f64>)> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let cols: Vec<&str> = content.split(',').map(str::trim).collect();
        if rows.is_empty()
            && fields.is_none()
            && cols.first().is_some_and(|c| c.parse::<f64>().is_err())
        {
            if cols == TIMED {
                fields = Some(&TIMED);
                continue;
            }
            if cols == POINTS {
                fields = Some(&POINTS);
                continue;
            }
            return Err(err(
                line,
                format!("header must be \"t_s,x_mm,y_mm\" or \"x_mm,y_mm\", found {content:?}"),
            ));
        }
        let names: &[&str] = match fields {
            Some(f) => f,
            None => {
                let f: &[&str] = if cols.len() == 2 { &POINTS } else { &TIMED };
                fields = Some(f);
                f
            }
        };
        if cols.len() != names.len() {
            return Err(err(
                line,
                format!(
                    "expected {} fields ({}), found {}",
                    names.len(),
                    names.join(","),
                    cols.len()
                ),
            ));
        }
        let mut v = Vec::with_capacity(names.len());
        for (j, c) in cols.iter().enumerate() {
            let x: f64 = c.parse().map_err(|_| {
                err(
                    line,
                    format!(
                        "field {} (column {}) = {c:?}: not a number",
                        names[j],
                        j + 1
                    ),
                )
            })?;
            if !x.is_finite() {
                return Err(err(
                    line,
                    format!("field {} (column {}) = {c:?}: not finite", names[j], j + 1),
                ));
            }
            v.push(x);
        }
        if names.len() == 3 {
            if let Some((_, prev)) = rows.last() {
                if v[0] <= prev[0] {
                    return Err(err(
                        line,
                        format!(
                            "field t_s = {}: time must increase (previous {})",
                            v[0], prev[0]
                        ),
                    ));
                }
            } else if v[0] < 0.0 {
                return Err(err(line, format!("field t_s = {}: must be >= 0", v[0])));
            }
        }
        rows.push((line, v));
    }
    if fields == Some(&POINTS) {
        if rows.is_empty() {
            return Err(err(0, "needs at least one point".to_string()));
        }
        let mut at = [0.0, 0.0];
        let mut moves = Vec::with_capacity(rows.len());
        for (_, v) in &rows {
            let p = [v[0] * 1000.0, v[1] * 1000.0];
            if p != at {
                moves.push((Geom::Line { p0: at, p1: p }, feed.speed_um_s));
            }
            at = p;
        }
        return Ok(Trajectory::from_moves(
            &moves,
            feed.accel_um_s2,
            feed.start_s,
        ));
    }
    if rows.len() < 2 {
        return Err(err(0, "needs at least two points".to_string()));
    }
    Ok(Trajectory::from_samples(
        rows.iter()
            .map(|(_, v)| (v[0], [v[1] * 1000.0, v[2] * 1000.0]))
            .collect(),
    ))
}

/// Read and parse a CSV path file; bare points are travelled at `speed_um_s` under
/// `accel_um_s2` from `start_s`.
pub fn load_csv(
    path: &Path,
    speed_um_s: f64,
    accel_um_s2: f64,
    start_s: f64,
) -> Result<Trajectory, CsvError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CsvError::Read {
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

    const FEED: Feed = Feed {
        speed_um_s: 1000.0,
        accel_um_s2: 20_000.0,
        start_s: 0.0,
    };

    #[test]
    fn csv_of_points_is_travelled_at_the_feed() {
        let t = parse_csv("x_mm,y_mm\n1,0\n1,1\n", "p.csv", FEED).unwrap();
        // Two 1 mm lines at 1 mm/s with 20 mm/s^2: 1.05 s each.
        assert!((t.duration_s() - 2.1).abs() < 1e-9, "{}", t.duration_s());
        assert_eq!(t.sample(10.0).pos, [1000.0, 1000.0]);
        let mid = t.sample(0.525);
        assert!((mid.pos[0] - 500.0).abs() < 1e-6 && (mid.vel[0] - 1000.0).abs() < 1e-6);
        let e = parse_csv("x_mm,y_mm\n1,0\n2,inf\n", "p.csv", FEED)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:3: field y_mm (column 2)"), "{e}");
    }

    #[test]
    fn csv_interpolates_and_names_bad_lines() {
        let t = parse_csv("t_s,x_mm,y_mm\n0,0,0\n1,1,2\n", "p.csv", FEED).unwrap();
        let s = t.sample(0.5);
        assert_eq!(s.pos, [500.0, 1000.0]);
        assert_eq!(s.vel, [1000.0, 2000.0]);
        let e = parse_csv("0,0,0\n1,abc,2\n", "p.csv", FEED)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "p.csv:2: field x_mm (column 2) = \"abc\": not a number");
        let e = parse_csv("0,0,0\n1,1,1\n1,2,2\n", "p.csv", FEED)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:3: field t_s = 1"), "{e}");
        let e = parse_csv("0,0,0\n1,NaN,1\n", "p.csv", FEED)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:2: field x_mm"), "{e}");
        let e = parse_csv("0,0,0\n1,1\n", "p.csv", FEED)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("p.csv:2: expected 3 fields"), "{e}");
    }
}
