//! G-code toolpaths (the subset a two-axis part program uses), turned into path
//! pieces with their feed rates.
//!
//! Supported: `G0` (rapid), `G1` (line), `G2`/`G3` (arcs, cw / ccw, centre by `I J`
//! offsets from the start or by radius `R`, negative for the long way round), `G4`
//! (dwell: `P` seconds, on a line of its own words), `G17` (XY plane; `G18` and
//! `G19` are refused by name), `G20`/`G21` (inch / mm), `G54`-`G59` (work
//! coordinate systems 1-6, whose offsets are zero until `G10 L2 Pn X.. Y..` sets
//! them in the program: an absolute end point is the program's coordinate plus the
//! offset of the system in force), `G61` (exact stop: every move starts and ends
//! at rest, the default) and `G64 P` (blending: the corner between two `G0`/`G1`
//! lines is cut by a tangent arc at most P from the corner, travelled without
//! stopping at the speed its curvature allows under the acceleration limit; arcs
//! and dwells still stop), `G90`/`G91` (absolute / incremental),
//! `G94` (feed per minute), `F` (feed, per minute), `N` line numbers, a program
//! number `O1234` on a line of its own, `( )` and `;` comments, `%` lines, and the
//! program-flow words `M0 M1 M2 M30` and spindle words `M3 M4 M5` (accepted, no
//! effect on a stage). O-word subroutines and flow control (`o100 sub`, `call`,
//! `if`, `while`) are refused by name: post the program without subroutines.
//! Motion modes and `F` are modal. The stage starts at (0, 0). Anything else, an
//! arc whose radius is inconsistent, or a feed move before any `F`, is an error
//! naming the line and the column of the word.
//!
//! A program is hostile input: every end point and every arc must lie within the
//! display's travel ([`Limits`]); feeds, arc offsets and radii, and dwells are
//! bounded ([`MIN_FEED_MM_MIN`] .. [`MAX_FEED_MM_MIN`], [`MAX_ARC_UM`],
//! [`MAX_DWELL_S`]), and so are the moves ([`crate::path::MAX_PIECES`]), the path's
//! duration ([`crate::path::MAX_PATH_END_S`]) and the words on a line
//! ([`MAX_WORDS`]); values echoed in errors are cut short ([`crate::path::clip`]).
//! Parsing is linear in the text.
//!
//! ```
//! use pixelstage_supervisor::gcode::parse;
//! use pixelstage_supervisor::path::Limits;
//! let travel = Limits::display([300.0, 225.0]);
//! let moves = parse("G21 G90\nG1 X1 Y0 F60\nG3 X0 Y1 I-1 J0\n", "part.nc", &travel).unwrap();
//! assert_eq!(moves.len(), 2);
//! let far = parse("G0 X1000000000000000000000\n", "far.nc", &travel).unwrap_err();
//! assert!(far.to_string().starts_with("far.nc:1:4: word X1000000000000000000000: x = "));
//! ```

use crate::path::{at_most, clip, geom_bounds, num, Builder, Geom, Limits, Trajectory, MAX_PIECES};

/// A G-code program could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}:{col}: {message}")]
pub struct GcodeError {
    /// The file.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column of the offending word.
    pub col: usize,
    /// What is wrong.
    pub message: String,
}

/// One move: its geometry (um) and speed (um/s); or a dwell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Geometry, um (of a dwell: the point where the stage waits).
    pub geom: Geom,
    /// Speed along it, um/s (0 for a dwell).
    pub speed_um_s: f64,
    /// Time waited (`G4`), s; 0 for a move.
    pub dwell_s: f64,
    /// `G64 P` in force: how far a corner with the next move may be cut, um (0:
    /// exact stop, `G61`).
    pub blend_um: f64,
    /// Source line.
    pub line: usize,
    /// Column of the source word (the last coordinate, or `G4`).
    pub col: usize,
}

/// Rapid (`G0`) speed, um/s: the nominal axis's steady speed at 60 % of the 12 V
/// drive (0.4597 mm/s per V: 3.31 mm/s), which leaves the drive room for a plant
/// up to 40 % weaker than the model and for the controller and the acceleration's
/// feed-forward. (At 5 mm/s, 10.9 V of the 12, a plant 0.7 or 0.8 times the model
/// saturated the drive on the rapids: the robustness bench.)
pub const RAPID_UM_S: f64 = 3_300.0;

/// Fastest feed, mm/min (1 m/s, 300 times the rapids): a larger `F` is a mistake.
pub const MAX_FEED_MM_MIN: f64 = 60_000.0;

/// Slowest feed, mm/min (1 um/min); slow feeds are also bounded by the path's
/// duration ([`crate::path::MAX_PATH_END_S`]).
pub const MIN_FEED_MM_MIN: f64 = 1e-3;

/// Largest arc centre offset (`I`, `J`) or radius (`R`), um (10 m): an arc within
/// the display may have its centre outside it, not arbitrarily far.
pub const MAX_ARC_UM: f64 = 1e7;

/// Longest dwell (`G4 P`), s: an hour.
pub const MAX_DWELL_S: f64 = 3_600.0;

/// Most words on one line.
pub const MAX_WORDS: usize = 64;

/// Relative difference allowed between an arc's start and end radius (I J form),
/// and the absolute floor, um.
const RADIUS_TOL_REL: f64 = 1e-3;
const RADIUS_TOL_UM: f64 = 2.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Rapid,
    Line,
    Cw,
    Ccw,
}

/// Parse a program; `file` names it in errors; every point must lie within
/// `limits`. At most [`MAX_PIECES`] moves.
pub fn parse(text: &str, file: &str, limits: &Limits) -> Result<Vec<Move>, GcodeError> {
    let mut moves = Vec::new();
    parse_into(text, file, limits, |m| {
        if moves.len() >= MAX_PIECES {
            return Err(format!("the program has more than {MAX_PIECES} moves"));
        }
        moves.push(m);
        Ok(())
    })?;
    Ok(moves)
}

/// The path of a program (see [`parse`]): its moves one after the other from
/// `t_start` s with trapezoidal profiles under `amax` um/s^2, bounded in pieces and
/// duration ([`Builder`]).
pub fn trajectory(
    text: &str,
    file: &str,
    limits: &Limits,
    amax: f64,
    t_start: f64,
) -> Result<Trajectory, GcodeError> {
    let moves = parse(text, file, limits)?;
    let mut b = Builder::new(amax, t_start);
    let at = |m: &Move, e: crate::path::PathBound| GcodeError {
        file: file.to_string(),
        line: m.line,
        col: m.col,
        message: e.to_string(),
    };
    if moves.iter().all(|m| m.blend_um == 0.0) {
        for m in &moves {
            match m.geom {
                // A dwell: its geometry is the point.
                Geom::Line { p0, .. } if m.dwell_s > 0.0 => b.push_dwell(p0, m.dwell_s),
                g => b.push_move(g, m.speed_um_s),
            }
            .map_err(|e| at(m, e))?;
        }
        return Ok(b.build());
    }
    for (m, geom, profile) in blend::plan(&moves, amax) {
        match profile {
            None => b.push_dwell(geom_start(&geom), m.dwell_s),
            Some(p) => b.push_profile(geom, p),
        }
        .map_err(|e| at(m, e))?;
    }
    Ok(b.build())
}

fn geom_start(g: &Geom) -> [f64; 2] {
    match *g {
        Geom::Line { p0, .. } => p0,
        Geom::Arc { center, r, a0, .. } => [center[0] + r * a0.cos(), center[1] + r * a0.sin()],
        Geom::Samples => [0.0, 0.0],
    }
}

/// `G64`: the corners between lines cut by tangent arcs, and a speed plan that
/// carries the speed through them.
mod blend {
    use super::Move;
    use crate::path::{Geom, Trapezoid};

    /// Directions closer than this, rad, meet tangentially (arcs from I J or R
    /// meet their lines to rounding).
    const TANGENT_RAD: f64 = 1e-4;

    /// The blend at the corner after a move.
    #[derive(Debug, Clone, Copy)]
    struct Corner {
        /// How far back from the corner each line is cut, um.
        cut: f64,
        /// The arc that replaces the corner (none for lines in a row).
        arc: Option<Geom>,
        /// Fastest speed through the corner, um/s.
        vmax: f64,
    }

    fn line(m: &Move) -> Option<([f64; 2], [f64; 2])> {
        match m.geom {
            Geom::Line { p0, p1 } if m.dwell_s == 0.0 && p0 != p1 => Some((p0, p1)),
            _ => None,
        }
    }

    /// A move's direction at its start and at its end, and its length (lines and
    /// arcs, not dwells).
    fn tangents(m: &Move) -> Option<([f64; 2], [f64; 2], f64)> {
        if m.dwell_s > 0.0 {
            return None;
        }
        match m.geom {
            Geom::Line { p0, p1 } if p0 != p1 => {
                let (d, l) = unit(p0, p1);
                Some((d, d, l))
            }
            Geom::Arc { r, a0, sweep, .. } if r > 0.0 && sweep != 0.0 => {
                let dir = sweep.signum();
                let t = |a: f64| [-a.sin() * dir, a.cos() * dir];
                Some((t(a0), t(a0 + sweep), r * sweep.abs()))
            }
            _ => None,
        }
    }

    fn unit(p0: [f64; 2], p1: [f64; 2]) -> ([f64; 2], f64) {
        let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
        let l = dx.hypot(dy);
        ([dx / l, dy / l], l)
    }

    /// The corner between moves `a` and `b` when both are blended: passed at speed
    /// where they meet tangentially (lines in a row, a line and an arc tangent to
    /// it), cut by an arc between two lines; none (a stop) otherwise.
    fn corner(a: &Move, b: &Move, amax: f64) -> Option<Corner> {
        if a.blend_um == 0.0 || b.blend_um == 0.0 {
            return None;
        }
        let ((_, d1, _), (d2, _, _)) = (tangents(a)?, tangents(b)?);
        let cos = (d1[0] * d2[0] + d1[1] * d2[1]).clamp(-1.0, 1.0);
        let turn = cos.acos();
        let feed = a.speed_um_s.min(b.speed_um_s);
        if turn < TANGENT_RAD {
            return Some(Corner {
                cut: 0.0,
                arc: None,
                vmax: feed,
            });
        }
        let ((a0, a1), (b0, b1)) = (line(a)?, line(b)?);
        let ((_, l1), (_, l2)) = (unit(a0, a1), unit(b0, b1));
        // Nearly back on itself: a stop.
        if turn > std::f64::consts::PI - 1e-3 {
            return None;
        }
        let tol = a.blend_um.min(b.blend_um);
        let half = turn / 2.0;
        // The arc tangent to both lines whose middle is `tol` from the corner,
        // smaller where it would take more than half of either line.
        let mut r = tol / (1.0 / half.cos() - 1.0);
        let mut cut = r * half.tan();
        let room = 0.5 * l1.min(l2);
        if cut > room {
            cut = room;
            r = cut / half.tan();
        }
        let side = (d1[0] * d2[1] - d1[1] * d2[0]).signum();
        let start = [a1[0] - d1[0] * cut, a1[1] - d1[1] * cut];
        let center = [start[0] - side * d1[1] * r, start[1] + side * d1[0] * r];
        let a0 = (start[1] - center[1]).atan2(start[0] - center[0]);
        Some(Corner {
            cut,
            arc: Some(Geom::Arc {
                center,
                r,
                a0,
                sweep: side * turn,
            }),
            vmax: feed.min((amax * r).sqrt()),
        })
    }

    /// Each piece to travel: its move, its geometry, and its profile (none: a
    /// dwell).
    pub(super) fn plan(moves: &[Move], amax: f64) -> Vec<(&Move, Geom, Option<Trapezoid>)> {
        let n = moves.len();
        let corners: Vec<Option<Corner>> = (0..n.saturating_sub(1))
            .map(|k| corner(&moves[k], &moves[k + 1], amax))
            .collect();
        let cut_before = |k: usize| {
            k.checked_sub(1)
                .and_then(|j| corners[j])
                .map_or(0.0, |c| c.cut)
        };
        let cut_after = |k: usize| corners.get(k).copied().flatten().map_or(0.0, |c| c.cut);
        // Length of each move after its corners are cut (lines; others unchanged).
        let len: Vec<f64> = (0..n)
            .map(|k| match tangents(&moves[k]) {
                Some((_, _, l)) => (l - cut_before(k) - cut_after(k)).max(0.0),
                None => 0.0,
            })
            .collect();
        // Speed at each corner: its own limit, then what deceleration to the
        // stops after it (backwards) and acceleration from those before it
        // (forwards) allow over the lines between.
        let mut v: Vec<f64> = corners.iter().map(|c| c.map_or(0.0, |c| c.vmax)).collect();
        for j in (0..v.len()).rev() {
            let next = v.get(j + 1).copied().unwrap_or(0.0);
            v[j] = v[j].min((next * next + 2.0 * amax * len[j + 1]).sqrt());
        }
        for j in 0..v.len() {
            let prev = j.checked_sub(1).map_or(0.0, |i| v[i]);
            v[j] = v[j].min((prev * prev + 2.0 * amax * len[j]).sqrt());
        }
        let mut out = Vec::with_capacity(n * 2);
        for (k, m) in moves.iter().enumerate() {
            if m.dwell_s > 0.0 {
                out.push((m, m.geom, None));
                continue;
            }
            let v_in = k.checked_sub(1).map_or(0.0, |j| v[j]);
            let v_out = v.get(k).copied().unwrap_or(0.0);
            match line(m) {
                Some((p0, p1)) => {
                    let (d, _) = unit(p0, p1);
                    let (c0, c1) = (cut_before(k), cut_after(k));
                    let g = Geom::Line {
                        p0: [p0[0] + d[0] * c0, p0[1] + d[1] * c0],
                        p1: [p1[0] - d[0] * c1, p1[1] - d[1] * c1],
                    };
                    if len[k] > 0.0 {
                        out.push((
                            m,
                            g,
                            Some(Trapezoid::between(len[k], v_in, v_out, m.speed_um_s, amax)),
                        ));
                    }
                }
                None => out.push((
                    m,
                    m.geom,
                    Some(Trapezoid::between(len[k], v_in, v_out, m.speed_um_s, amax)),
                )),
            }
            if let Some(Corner {
                arc: Some(g), vmax, ..
            }) = corners.get(k).copied().flatten()
            {
                let l = super::geom_len(&g);
                if l > 0.0 {
                    let p = if v_out > 0.0 {
                        Trapezoid::constant(l, v_out)
                    } else {
                        Trapezoid::new(l, vmax.max(1e-3), amax)
                    };
                    out.push((m, g, Some(p)));
                }
            }
        }
        out
    }
}

fn geom_len(g: &Geom) -> f64 {
    match *g {
        Geom::Line { p0, p1 } => (p1[0] - p0[0]).hypot(p1[1] - p0[1]),
        Geom::Arc { r, sweep, .. } => r * sweep.abs(),
        Geom::Samples => 0.0,
    }
}

/// A word of a line: letter, value, 1-based column, the number as written.
#[derive(Debug, Clone, Copy)]
struct Word<'a> {
    letter: char,
    value: f64,
    col: usize,
    text: &'a str,
}

impl Word<'_> {
    /// The word as written, cut short for a message.
    fn shown(&self) -> String {
        format!("{}{}", self.letter, clip(self.text))
    }
}

/// Parse, handing each move to `sink` (which may refuse it, with a message).
fn parse_into(
    text: &str,
    file: &str,
    limits: &Limits,
    mut sink: impl FnMut(Move) -> Result<(), String>,
) -> Result<(), GcodeError> {
    let mut any = false;
    let mut pos = [0.0f64; 2];
    let mut mode: Option<Mode> = None;
    let mut feed_um_s: Option<f64> = None;
    let mut scale = 1000.0; // um per program unit (G21)
    let mut absolute = true;
    // Work offsets of G54..G59, um (set by G10 L2), and the system in force.
    let mut offsets = [[0.0f64; 2]; 6];
    let mut wcs = 0usize;
    // G64 P: the corner tolerance in force, um (0: G61, exact stop).
    let mut blend_um = 0.0f64;
    let mut words = Vec::with_capacity(MAX_WORDS);
    let mut last_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        last_line = line;
        let err = |col: usize, message: String| GcodeError {
            file: file.to_string(),
            line,
            col,
            message,
        };
        if let Some(o) = o_word(raw) {
            match o {
                Ok(()) => continue,
                Err((col, m)) => return Err(err(col, m)),
            }
        }
        line_words(raw, &mut words).map_err(|(col, m)| err(col, m))?;
        let mut target: [Option<Word>; 2] = [None, None];
        let mut ij: [Option<Word>; 2] = [None, None];
        let mut radius: Option<Word> = None;
        let mut dwell: Option<Word> = None;
        let mut p_word: Option<Word> = None;
        let mut l_word: Option<Word> = None;
        let mut g10: Option<Word> = None;
        let mut g64: Option<Word> = None;
        let mut motion_col = 0;
        let mut new_mode = None;
        let mut feed_word: Option<Word> = None;
        for w in &words {
            let (letter, value, col) = (w.letter, w.value, w.col);
            match letter {
                'N' => {}
                'G' => match tenths(value) {
                    Some(0) => new_mode = Some(Mode::Rapid),
                    Some(10) => new_mode = Some(Mode::Line),
                    Some(20) => new_mode = Some(Mode::Cw),
                    Some(30) => new_mode = Some(Mode::Ccw),
                    Some(40) => dwell = Some(*w),
                    Some(170) | Some(940) => {}
                    Some(610) => blend_um = 0.0,
                    Some(640) => g64 = Some(*w),
                    Some(t @ (540 | 550 | 560 | 570 | 580 | 590)) => wcs = (t as usize - 540) / 10,
                    Some(100) => g10 = Some(*w),
                    Some(t @ (180 | 190)) => {
                        return Err(err(
                            col,
                            format!(
                                "{}: the {} plane; the stage moves in the XY plane only (G17)",
                                w.shown(),
                                if t == 180 { "XZ" } else { "YZ" }
                            ),
                        ))
                    }
                    Some(200) => scale = 25_400.0,
                    Some(210) => scale = 1000.0,
                    Some(900) => absolute = true,
                    Some(910) => absolute = false,
                    _ => return Err(err(col, format!("unsupported word {}", w.shown()))),
                },
                'M' => {
                    if !matches!(tenths(value), Some(0 | 10 | 20 | 30 | 40 | 50 | 300)) {
                        return Err(err(col, format!("unsupported word {}", w.shown())));
                    }
                }
                'F' => {
                    if value <= 0.0 {
                        return Err(err(col, format!("feed {} must be > 0", w.shown())));
                    }
                    feed_word = Some(*w);
                }
                'X' | 'Y' => {
                    target[(letter == 'Y') as usize] = Some(*w);
                    motion_col = motion_col.max(col);
                }
                'I' | 'J' => ij[(letter == 'J') as usize] = Some(*w),
                'R' => radius = Some(*w),
                'P' => p_word = Some(*w),
                'L' => l_word = Some(*w),
                other => {
                    let what = if other == 'Z' {
                        " (the stage has two axes, X and Y)"
                    } else {
                        ""
                    };
                    return Err(err(col, format!("unsupported word {}{what}", w.shown())));
                }
            }
        }
        // Units apply to F on the same line too.
        if let Some(f) = feed_word {
            let mm_min = f.value * scale / 1000.0;
            if !(MIN_FEED_MM_MIN..=MAX_FEED_MM_MIN).contains(&mm_min) {
                return Err(err(
                    f.col,
                    format!(
                        "feed {}: {} mm/min, beyond {MIN_FEED_MM_MIN} .. {MAX_FEED_MM_MIN} mm/min",
                        f.shown(),
                        num(mm_min)
                    ),
                ));
            }
            feed_um_s = Some(f.value * scale / 60.0);
        }
        if new_mode.is_some() {
            mode = new_mode;
        }
        if let Some(g4) = dwell {
            if let Some(w) = target.iter().chain(&ij).chain(&[radius]).flatten().next() {
                return Err(err(
                    w.col,
                    format!(
                        "{}: G4 (dwell) takes P only, on a line without X Y I J R",
                        w.shown()
                    ),
                ));
            }
            let Some(p) = p_word else {
                return Err(err(
                    g4.col,
                    "G4 (dwell) needs P, the time in seconds".to_string(),
                ));
            };
            if !(0.0..=MAX_DWELL_S).contains(&p.value) {
                return Err(err(
                    p.col,
                    format!("dwell {}: must be 0 to {MAX_DWELL_S} s", p.shown()),
                ));
            }
            if p.value > 0.0 {
                sink(Move {
                    geom: Geom::Line { p0: pos, p1: pos },
                    speed_um_s: 0.0,
                    dwell_s: p.value,
                    blend_um: 0.0,
                    line,
                    col: g4.col,
                })
                .map_err(|m| err(g4.col, m))?;
                any = true;
            }
            continue;
        }
        if let Some(g) = g64 {
            if let Some(w) = words.iter().find(|w| !matches!(w.letter, 'G' | 'P' | 'N')) {
                return Err(err(
                    w.col,
                    format!("{}: G64 takes P only, on a line of its own", w.shown()),
                ));
            }
            let Some(p) = p_word else {
                return Err(err(
                    g.col,
                    "G64 needs P, how far a corner may be cut (program units)".to_string(),
                ));
            };
            let tol = p.value * scale;
            if !(MIN_BLEND_UM..=MAX_BLEND_UM).contains(&tol) {
                return Err(err(
                    p.col,
                    format!(
                        "G64 {}: {} mm, outside {} .. {} mm",
                        p.shown(),
                        num(tol / 1000.0),
                        num(MIN_BLEND_UM / 1000.0),
                        num(MAX_BLEND_UM / 1000.0)
                    ),
                ));
            }
            blend_um = tol;
            continue;
        }
        if let Some(g) = g10 {
            set_offset(g, l_word, p_word, target, &words, scale, wcs, &mut offsets)
                .map_err(|(c, m)| err(c, m))?;
            continue;
        }
        if let Some(l) = l_word {
            return Err(err(l.col, format!("{} without G10", l.shown())));
        }
        if let Some(p) = p_word {
            return Err(err(
                p.col,
                format!("{} without G4 (dwell) or G10", p.shown()),
            ));
        }
        let moves_here = target.iter().any(Option::is_some);
        if !moves_here {
            if let Some(w) = words.iter().find(|w| matches!(w.letter, 'I' | 'J' | 'R')) {
                return Err(err(
                    w.col,
                    "arc words without an X or Y end point".to_string(),
                ));
            }
            continue;
        }
        let Some(m) = mode else {
            return Err(err(
                motion_col,
                "a coordinate before any motion mode (G0 G1 G2 G3)".to_string(),
            ));
        };
        let mut end = pos;
        for k in 0..2 {
            if let Some(w) = target[k] {
                end[k] = if absolute {
                    w.value * scale + offsets[wcs][k]
                } else {
                    pos[k] + w.value * scale
                };
                if !at_most(end[k].abs(), limits.half_travel_um[k]) {
                    return Err(err(
                        w.col,
                        format!("word {}: {}", w.shown(), limits.beyond(k, end[k])),
                    ));
                }
            }
        }
        let speed = match m {
            Mode::Rapid => RAPID_UM_S,
            _ => feed_um_s.ok_or_else(|| {
                err(
                    motion_col,
                    "missing feed rate: no F word before this feed move".to_string(),
                )
            })?,
        };
        let geom = match m {
            Mode::Rapid | Mode::Line => Geom::Line { p0: pos, p1: end },
            Mode::Cw | Mode::Ccw => {
                for w in ij.iter().chain(&[radius]).flatten() {
                    if !at_most((w.value * scale).abs(), MAX_ARC_UM) {
                        return Err(err(
                            w.col,
                            format!(
                                "word {}: {} mm, larger than the {} mm an arc's centre offset or radius may be",
                                w.shown(),
                                num(w.value * scale / 1000.0),
                                num(MAX_ARC_UM / 1000.0)
                            ),
                        ));
                    }
                }
                let ccw = m == Mode::Ccw;
                let g = arc(pos, end, ccw, ij, radius, scale)
                    .map_err(|(c, msg)| err(c.unwrap_or(motion_col), msg))?;
                let (lo, hi) = geom_bounds(&g);
                if let Some((axis, v)) = limits.box_outside(lo, hi) {
                    let col = ij
                        .iter()
                        .chain(&[radius])
                        .flatten()
                        .map(|w| w.col)
                        .min()
                        .unwrap_or(motion_col);
                    return Err(err(
                        col,
                        format!("the arc reaches {}", limits.beyond(axis, v)),
                    ));
                }
                g
            }
        };
        let zero_length = match geom {
            Geom::Line { p0, p1 } => p0 == p1,
            _ => false,
        };
        if !zero_length {
            sink(Move {
                geom,
                speed_um_s: speed,
                dwell_s: 0.0,
                blend_um,
                line,
                col: motion_col,
            })
            .map_err(|m| err(motion_col, m))?;
            any = true;
        }
        pos = end;
    }
    if !any {
        return Err(GcodeError {
            file: file.to_string(),
            line: last_line.max(1),
            col: 1,
            message: "the program has no move".to_string(),
        });
    }
    Ok(())
}

/// Smallest and largest corner tolerance of `G64 P`, um (0.1 um .. 1 mm).
pub const MIN_BLEND_UM: f64 = 0.1;
/// See [`MIN_BLEND_UM`].
pub const MAX_BLEND_UM: f64 = 1000.0;

/// Most a work offset (`G10 L2`) may be, um (10 m).
pub const MAX_OFFSET_UM: f64 = 1e7;

/// `G10 L2 Pn X.. Y..`: set the offsets of work coordinate system n (1-6 for
/// G54-G59; 0: the one in force) to X, Y (in program units; an axis not given
/// keeps its offset).
#[allow(clippy::too_many_arguments)]
fn set_offset(
    g10: Word,
    l: Option<Word>,
    p: Option<Word>,
    target: [Option<Word>; 2],
    words: &[Word],
    scale: f64,
    wcs: usize,
    offsets: &mut [[f64; 2]; 6],
) -> Result<(), (usize, String)> {
    if let Some(w) = words.iter().find(|w| {
        matches!(w.letter, 'I' | 'J' | 'R' | 'F') || (w.letter == 'G' && w.col != g10.col)
    }) {
        return Err((
            w.col,
            format!(
                "{}: G10 takes L2, P and X Y only, on a line of its own",
                w.shown()
            ),
        ));
    }
    match l {
        Some(l) if l.value == 2.0 => {}
        Some(l) => {
            return Err((
                l.col,
                format!(
                    "{}: only G10 L2 (set a work offset) is supported",
                    l.shown()
                ),
            ))
        }
        None => return Err((g10.col, "G10 needs L2 (set a work offset)".to_string())),
    }
    let Some(p) = p else {
        return Err((
            g10.col,
            "G10 L2 needs P, the coordinate system (1-6 for G54-G59, 0 the one in force)"
                .to_string(),
        ));
    };
    let n = match tenths(p.value) {
        Some(0) => wcs,
        Some(t @ (10 | 20 | 30 | 40 | 50 | 60)) => t as usize / 10 - 1,
        _ => {
            return Err((
                p.col,
                format!(
                    "{}: the coordinate system must be 1-6 (G54-G59) or 0",
                    p.shown()
                ),
            ))
        }
    };
    for (k, w) in target.iter().enumerate() {
        if let Some(w) = w {
            let v = w.value * scale;
            if !at_most(v.abs(), MAX_OFFSET_UM) {
                return Err((
                    w.col,
                    format!(
                        "work offset {}: {} mm, beyond the {} mm an offset may be",
                        w.shown(),
                        num(v / 1000.0),
                        num(MAX_OFFSET_UM / 1000.0)
                    ),
                ));
            }
            offsets[n][k] = v;
        }
    }
    Ok(())
}

/// A line that starts with an O word: `Some(Ok)` for a program number alone on its
/// line (`O1234`, perhaps with a comment), `Some(Err)` for O-word flow control
/// (`o100 sub`, `call`, `if`, ...), which is refused; `None` for any other line.
fn o_word(raw: &str) -> Option<Result<(), (usize, String)>> {
    let lead = raw.len() - raw.trim_start().len();
    let t = raw.trim_start();
    let rest = t.strip_prefix(['O', 'o'])?;
    let col = raw[..lead].chars().count() + 1;
    let digits = rest.len() - rest.trim_start_matches(|c: char| c.is_ascii_digit()).len();
    let (number, after) = rest.split_at(digits);
    let after = after.trim();
    if !number.is_empty() && (after.is_empty() || after.starts_with('(') || after.starts_with(';'))
    {
        return Some(Ok(()));
    }
    let keyword: String = after
        .chars()
        .take_while(|c| c.is_ascii_alphabetic())
        .take(12)
        .collect();
    Some(Err((
        col,
        format!(
            "O-word {}: subroutines and flow control (sub, call, if, while, repeat) are not supported; post the program without them (expand subroutines in the CAM post-processor)",
            clip(&format!("o{number} {keyword}"))
        ),
    )))
}

/// A word's value in tenths when it is a whole number of tenths (G91.1 is 911).
fn tenths(v: f64) -> Option<i64> {
    let t = v * 10.0;
    (t.fract() == 0.0 && t.abs() < 1e6).then_some(t as i64)
}

/// The arc from `p0` to `p1`: centre from `ij` (offsets from `p0`) or radius `r`.
fn arc(
    p0: [f64; 2],
    p1: [f64; 2],
    ccw: bool,
    ij: [Option<Word>; 2],
    r: Option<Word>,
    scale: f64,
) -> Result<Geom, (Option<usize>, String)> {
    let center = if let Some(rw) = r {
        let rcol = rw.col;
        if ij.iter().any(Option::is_some) {
            return Err((Some(rcol), "an arc takes I J or R, not both".to_string()));
        }
        let rr = rw.value * scale;
        let d = [p1[0] - p0[0], p1[1] - p0[1]];
        let chord = d[0].hypot(d[1]);
        if chord == 0.0 {
            return Err((Some(rcol), "a full circle needs I J, not R".to_string()));
        }
        if chord > 2.0 * rr.abs() * (1.0 + RADIUS_TOL_REL) + RADIUS_TOL_UM {
            return Err((
                Some(rcol),
                format!(
                    "arc radius {} is inconsistent: the end point is {:.4} apart, more than the diameter",
                    rw.shown(),
                    chord / scale
                ),
            ));
        }
        let h = (rr * rr - chord * chord / 4.0).max(0.0).sqrt();
        let mid = [(p0[0] + p1[0]) / 2.0, (p0[1] + p1[1]) / 2.0];
        let n = [-d[1] / chord, d[0] / chord]; // left of the chord
                                               // The centre is left of the chord for a ccw arc shorter than half a turn.
        let side = if ccw == (rr > 0.0) { 1.0 } else { -1.0 };
        [mid[0] + side * h * n[0], mid[1] + side * h * n[1]]
    } else {
        let (i, j) = (
            ij[0].map_or(0.0, |w| w.value),
            ij[1].map_or(0.0, |w| w.value),
        );
        if i == 0.0 && j == 0.0 {
            return Err((
                None,
                "an arc needs its centre (I J) or its radius (R)".to_string(),
            ));
        }
        [p0[0] + i * scale, p0[1] + j * scale]
    };
    let r0 = (p0[0] - center[0]).hypot(p0[1] - center[1]);
    let r1 = (p1[0] - center[0]).hypot(p1[1] - center[1]);
    if (r0 - r1).abs() > RADIUS_TOL_REL * r0.max(r1) + RADIUS_TOL_UM {
        return Err((
            None,
            format!(
                "arc radius is inconsistent: {:.4} at the start, {:.4} at the end",
                r0 / scale,
                r1 / scale
            ),
        ));
    }
    let a0 = (p0[1] - center[1]).atan2(p0[0] - center[0]);
    let a1 = (p1[1] - center[1]).atan2(p1[0] - center[0]);
    let tau = std::f64::consts::TAU;
    let mut sweep = a1 - a0;
    // a1 - a0 lies within +-2 pi: at most two turns added.
    if ccw {
        while sweep <= 1e-12 {
            sweep += tau;
        }
    } else {
        while sweep >= -1e-12 {
            sweep -= tau;
        }
    }
    // A full circle when start and end coincide; otherwise within one turn.
    if p0 != p1 {
        sweep = if ccw { sweep.min(tau) } else { sweep.max(-tau) };
    }
    Ok(Geom::Arc {
        center,
        r: (r0 + r1) / 2.0,
        a0,
        sweep,
    })
}

/// The words of one line into `out`, comments removed; or the column and what is
/// wrong. Linear in the line, at most [`MAX_WORDS`] words.
fn line_words<'a>(raw: &'a str, out: &mut Vec<Word<'a>>) -> Result<(), (usize, String)> {
    out.clear();
    if raw.trim() == "%" {
        return Ok(());
    }
    let b = raw.as_bytes();
    let mut k = 0; // byte
    let mut col = 1; // 1-based column (characters) of byte k
    while k < b.len() {
        let c = b[k];
        if c == b';' {
            break;
        }
        if c == b'(' {
            match b[k..].iter().position(|&x| x == b')') {
                Some(n) => {
                    col += raw[k..k + n + 1].chars().count();
                    k += n + 1;
                    continue;
                }
                None => return Err((col, "comment opened with ( is not closed".to_string())),
            }
        }
        if !c.is_ascii_alphabetic() {
            let ch = raw[k..].chars().next().unwrap_or(' ');
            if ch.is_whitespace() {
                k += ch.len_utf8();
                col += 1;
                continue;
            }
            return Err((
                col,
                format!("expected a word (letter and number), found {ch:?}"),
            ));
        }
        let letter = c.to_ascii_uppercase() as char;
        let wcol = col;
        k += 1;
        col += 1;
        let start = k;
        while k < b.len() && (b[k].is_ascii_digit() || matches!(b[k], b'.' | b'-' | b'+')) {
            k += 1;
            col += 1;
        }
        let num = &raw[start..k];
        let value: f64 = num.parse().map_err(|_| {
            (
                wcol,
                format!("word {letter}: {:?} is not a number", clip(num)),
            )
        })?;
        if !value.is_finite() {
            return Err((wcol, format!("word {letter}{}: not finite", clip(num))));
        }
        if out.len() >= MAX_WORDS {
            return Err((wcol, format!("more than {MAX_WORDS} words on a line")));
        }
        out.push(Word {
            letter,
            value,
            col: wcol,
            text: num,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::{MAX_PATH_END_S, MAX_PIECES};

    /// The default display's travel, +-150 x +-112.5 mm.
    fn travel() -> Limits {
        Limits::display([300.0, 225.0])
    }

    fn end_of(g: &Geom) -> [f64; 2] {
        match *g {
            Geom::Line { p1, .. } => p1,
            Geom::Arc {
                center,
                r,
                a0,
                sweep,
            } => [
                center[0] + r * (a0 + sweep).cos(),
                center[1] + r * (a0 + sweep).sin(),
            ],
            Geom::Samples => [f64::NAN; 2],
        }
    }

    #[test]
    fn lines_units_modes_and_feeds() {
        let p = "%\nN10 G21 G90 (metric, absolute)\nN20 G0 X1 Y2\nN30 G1 X2 F120 ; feed 120 mm/min\nY3\nG91 X-1\nG20 G90 X0.1 Y0 F60\nM30\n%\n";
        let m = parse(p, "a.nc", &travel()).unwrap();
        assert_eq!(m.len(), 5);
        assert_eq!(m[0].speed_um_s, RAPID_UM_S);
        assert_eq!(m[0].line, 3);
        assert!((m[1].speed_um_s - 2000.0).abs() < 1e-9);
        assert_eq!(end_of(&m[2].geom), [2000.0, 3000.0]); // modal G1, Y only
        assert_eq!(end_of(&m[3].geom), [1000.0, 3000.0]); // G91
        assert!((end_of(&m[4].geom)[0] - 2540.0).abs() < 1e-9); // G20: 0.1 in
        assert!((m[4].speed_um_s - 60.0 * 25_400.0 / 60.0).abs() < 1e-9);
    }

    #[test]
    fn arcs_by_centre_and_by_radius_agree() {
        // A quarter circle of radius 1 mm ccw from (1, 0) to (0, 1) about the origin.
        let a = parse("G1 X1 F60\nG3 X0 Y1 I-1 J0\n", "a", &travel()).unwrap();
        let b = parse("G1 X1 F60\nG3 X0 Y1 R1\n", "b", &travel()).unwrap();
        for m in [&a[1], &b[1]] {
            let Geom::Arc {
                center, r, sweep, ..
            } = m.geom
            else {
                panic!("not an arc")
            };
            assert!(
                center[0].abs() < 1e-6 && center[1].abs() < 1e-6,
                "{center:?}"
            );
            assert!((r - 1000.0).abs() < 1e-6);
            assert!(
                (sweep - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
                "{sweep}"
            );
        }
        // Clockwise, and the long way round with a negative R.
        let c = parse("G1 X1 F60\nG2 X0 Y1 R1\n", "c", &travel()).unwrap();
        let Geom::Arc { center, sweep, .. } = c[1].geom else {
            panic!()
        };
        assert!((center[0] - 1000.0).abs() < 1e-6 && (center[1] - 1000.0).abs() < 1e-6);
        assert!((sweep + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let d = parse("G1 X1 F60\nG3 X0 Y1 R-1\n", "d", &travel()).unwrap();
        let Geom::Arc { sweep, .. } = d[1].geom else {
            panic!()
        };
        assert!((sweep - 1.5 * std::f64::consts::PI).abs() < 1e-9, "{sweep}");
        // A full circle by I J.
        let f = parse("G1 X1 F60\nG2 X1 Y0 I-1\n", "f", &travel()).unwrap();
        let Geom::Arc { sweep, .. } = f[1].geom else {
            panic!()
        };
        assert!((sweep + std::f64::consts::TAU).abs() < 1e-9);
    }

    #[test]
    fn errors_name_line_column_and_what() {
        let e = |p: &str| parse(p, "bad.nc", &travel()).unwrap_err();
        let x = e("G1 X1 F60\nG1 X2 S1000\n");
        assert_eq!((x.line, x.col), (2, 7));
        assert!(x.message.contains("unsupported word S1000"), "{x}");
        let x = e("G1 X1\n");
        assert_eq!((x.line, x.col), (1, 4));
        assert!(x.message.contains("missing feed"), "{x}");
        let x = e("G1 X1 F60\nG2 X3 Y0 R0.5\n");
        assert!(x.message.contains("inconsistent"), "{x}");
        assert_eq!((x.line, x.col), (2, 10));
        let x = e("G1 X1 F60\nG3 X0 Y1 I-1 J0.3\n");
        assert!(x.message.contains("inconsistent"), "{x}");
        let x = e("G1 X1 Z-1 F60\n");
        assert!(x.message.contains("two axes"), "{x}");
        let x = e("G1 X1 (open comment\n");
        assert_eq!(x.col, 7);
        let x = e("G1 X1.2.3 F60\n");
        assert!(x.message.contains("not a number"), "{x}");
        let x = e("G56.1 G1 X1 F60\n");
        assert!(x.message.contains("unsupported word G56.1"), "{x}");
        assert_eq!(x.to_string(), format!("bad.nc:1:1: {}", x.message));
        let x = e("(nothing)\n");
        assert!(x.message.contains("no move"), "{x}");
    }

    /// A scratch directory of this test process.
    fn scratch(name: &str) -> std::path::PathBuf {
        let d =
            std::env::temp_dir().join(format!("pixelstage-gcode-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// The default launch with a G-code toolpath of `text`.
    fn launch_with(name: &str, text: &str) -> pixelstage_interfaces::launch::Launch {
        use pixelstage_interfaces::launch::{Launch, PathKind};
        let dir = scratch(name);
        let f = dir.join(format!("{name}.nc"));
        std::fs::write(&f, text).unwrap();
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        l.path.kind = PathKind::Gcode;
        l.path.file = Some(f);
        l
    }

    #[test]
    fn huge_coordinates_are_refused_naming_file_line_word_and_value() {
        // Issue 13: this passed the travel check and drove the stage off the display.
        let e = |p: &str| parse(p, "far.nc", &travel()).unwrap_err();
        let x = e("G0 X1000000000000000000000\n");
        assert_eq!((x.line, x.col), (1, 4));
        assert!(
            x.message.starts_with("word X1000000000000000000000: x = 1.000e21 mm, beyond the display's travel of +-150.000 mm"),
            "{x}"
        );
        // Just beyond, on either axis; incremental; in inches; the display's size.
        assert!(e("G0 X150.001\n").message.contains("x = 150.001 mm"));
        let x = e("G0 X1\nG0 Y-112.6\n");
        assert_eq!((x.line, x.col), (2, 4));
        assert!(x.message.contains("word Y-112.6: y = -112.600 mm"), "{x}");
        assert!(parse("G0 X150 Y-112.5\n", "ok.nc", &travel()).is_ok());
        let x = e("G91 G0 X100\nG0 X100\n");
        assert_eq!(x.line, 2);
        assert!(x.message.contains("word X100: x = 200.000 mm"), "{x}");
        assert!(e("G20 G0 X6\n").message.contains("x = 152.400 mm"));
        let small = parse("G0 X20\n", "s.nc", &Limits::display([30.0, 30.0])).unwrap_err();
        assert!(small.message.contains("+-15.000 mm"), "{small}");
        // An arc whose end points are inside but which bulges out.
        let x = e("G0 X140\nG2 X140 Y0 I10 F60\n");
        assert_eq!((x.line, x.col), (2, 12));
        assert!(x.message.contains("the arc reaches x = 160.000 mm"), "{x}");
        assert!(parse("G0 X140\nG2 X140 Y0 I5 F60\n", "ok.nc", &travel()).is_ok());
        // Arc offsets and radii, feeds.
        let x = e("G1 X1 F60\nG2 X2 Y0 R100000\n");
        assert!(
            x.message
                .contains("word R100000: 100000.000 mm, larger than"),
            "{x}"
        );
        let x = e("G1 X1 F60\nG2 X1 Y0 I1000000000000\n");
        assert!(x.message.contains("word I1000000000000"), "{x}");
        let x = e("G1 X1 F1000000\n");
        assert!(
            x.message
                .contains("feed F1000000: 1000000.000 mm/min, beyond"),
            "{x}"
        );
        let x = e("G1 X1 F0.0000000001\n");
        assert!(x.message.contains("feed F0.0000000001"), "{x}");
        assert!(parse("G20 G1 X1 F2000\n", "ok.nc", &travel()).is_ok()); // 50800 mm/min
        assert!(e("G20 G1 X1 F3000\n").message.contains("76200.000 mm/min"));
    }

    #[test]
    fn huge_paths_are_refused_quickly_even_on_a_huge_display() {
        // Issue 13: `G1 X1000000000 Y1 F60` hung validation at 100 % CPU (10 min).
        let x = parse("G1 X1000000000 Y1 F60\n", "long.nc", &travel()).unwrap_err();
        assert!(
            x.message.contains("word X1000000000: x = 1.000e9 mm"),
            "{x}"
        );
        // Whatever display.size_mm says, the travel checked is at most 1 m.
        let huge = Limits::display([1e300, f64::INFINITY]);
        assert_eq!(huge.half_travel_um, [1e6, 1e6]);
        assert_eq!(Limits::display([f64::NAN, -1.0]).half_travel_um, [0.0, 0.0]);
        let x = parse("G1 X1000000000 Y1 F60\n", "long.nc", &huge).unwrap_err();
        assert!(x.message.contains("+-1000.000 mm"), "{x}");
        // Within the travel but too slow: the duration is bounded.
        let x = trajectory("G1 X100 F0.01\n", "slow.nc", &travel(), 20_000.0, 0.0).unwrap_err();
        assert_eq!((x.line, x.col), (1, 4));
        assert!(
            x.message
                .contains(&format!("later than {MAX_PATH_END_S} s")),
            "{x}"
        );
        let x = trajectory("G4 P3600\n", "dwell.nc", &travel(), 20_000.0, 86_000.0).unwrap_err();
        assert!(
            x.message.contains("the path would end at 89600.000 s"),
            "{x}"
        );
        let t = trajectory("G1 X100 F60\n", "ok.nc", &travel(), 20_000.0, 0.0).unwrap();
        assert!((t.duration_s() - 100.05).abs() < 1e-9, "{}", t.duration_s());
        // Through the launch: refused before the travel check is reached.
        let l = launch_with("long", "G1 X1000000000 Y1 F60\n");
        let e = crate::trajectory(&l).unwrap_err().to_string();
        assert!(e.contains("long.nc:1:4: word X1000000000"), "{e}");
        let l = launch_with("far", "G0 X1000000000000000000000\n");
        let e = crate::trajectory(&l).unwrap_err().to_string();
        assert!(
            e.contains("far.nc:1:4: word X1000000000000000000000"),
            "{e}"
        );
        let mut l = launch_with("ok", "G1 X1 F60\n");
        let t = crate::trajectory(&l).unwrap();
        crate::check_travel(&l, &t).unwrap();
        // A launch path that is not a file: the travel check is exact (it used to
        // sample the path every 1 ms, and a huge one had no sample).
        l.path.kind = pixelstage_interfaces::launch::PathKind::Square;
        l.path.size_mm = 1e21;
        let t = crate::trajectory(&l).unwrap();
        let e = crate::check_travel(&l, &t).unwrap_err().to_string();
        assert!(e.contains("beyond the display's travel"), "{e}");
        let _ = std::fs::remove_dir_all(scratch("long"));
        let _ = std::fs::remove_dir_all(scratch("far"));
        let _ = std::fs::remove_dir_all(scratch("ok"));
    }

    #[test]
    fn moves_and_words_are_bounded() {
        // MAX_PIECES + 1 moves (1.5 MB of text): refused at the move beyond.
        let mut p = String::from("G1 F60\n");
        for _ in 0..=MAX_PIECES / 2 {
            p.push_str("X1\nX0\n");
        }
        let x = parse(&p, "many.nc", &travel()).unwrap_err();
        assert_eq!(x.line, MAX_PIECES + 2, "{x}");
        assert!(x.message.contains("more than 250000 moves"), "{x}");
        // (Fast, so that the duration is not what refuses it.)
        let p = p.replace("F60", "F60000");
        let x = trajectory(&p, "many.nc", &travel(), 1e9, 0.0).unwrap_err();
        assert_eq!(x.line, MAX_PIECES + 2, "{x}");
        assert!(x.message.contains("more than 250000 moves"), "{x}");
        // Words on a line.
        let line = "N1 ".repeat(MAX_WORDS + 1);
        let x = parse(&line, "words.nc", &travel()).unwrap_err();
        assert_eq!(x.col, 3 * MAX_WORDS + 1);
        assert!(x.message.contains("more than 64 words"), "{x}");
    }

    #[test]
    fn a_10_mb_number_is_cut_short_in_the_error() {
        // Issue 13: the whole 10 MB number was echoed in the error.
        let digits = "1".repeat(10_000_000);
        let texts = [
            |d: &str| format!("G1 X{d} F60\n"),
            |d: &str| format!("G1 X1 F60 S{d}\n"),
            |d: &str| format!("G1 X1-{d}-1 F60\n"),
            |d: &str| format!("G{d}.5 X1\n"),
            |d: &str| format!("G1 X1 F60\nG1 X2 P{}\n", &d[..1000]),
            |d: &str| format!("G1 X1 F60\nG2 X2 Y0 R0.{}1\n", d.replace('1', "0")),
            |d: &str| format!("G1 X1 F{}\n", &d[..300]),
        ];
        for p in texts.iter().map(|f| f(&digits)) {
            let x = parse(&p, "big.nc", &travel()).unwrap_err();
            let s = x.to_string();
            assert!(s.len() < 200, "{} bytes: {}", s.len(), &s[..300]);
            assert!(s.contains("..."), "{s}");
        }
        // Long comments are fine, and columns count characters.
        let p = format!("(´{}) G1 X1 Z1 F60\n", "c".repeat(1_000_000));
        let x = parse(&p, "c.nc", &travel()).unwrap_err();
        assert_eq!(x.col, 1_000_011);
        assert!(x.message.contains("unsupported word Z1"), "{x}");
    }

    #[test]
    fn dwell_and_g54_are_accepted() {
        let p = "G54 G21 G90\nG1 X1 F60\nG4 P0.5\nG1 X2\nG4 P0\n";
        let m = parse(p, "dwell.nc", &travel()).unwrap();
        assert_eq!(m.len(), 3);
        assert_eq!(m[1].dwell_s, 0.5);
        assert_eq!(
            m[1].geom,
            Geom::Line {
                p0: [1000.0, 0.0],
                p1: [1000.0, 0.0]
            }
        );
        assert_eq!((m[1].line, m[1].col), (3, 1));
        let t = trajectory(p, "dwell.nc", &travel(), 20_000.0, 0.0).unwrap();
        let one = crate::path::Trapezoid::new(1000.0, 1000.0, 20_000.0).duration();
        assert!((t.duration_s() - (2.0 * one + 0.5)).abs() < 1e-9);
        for k in 0..=10 {
            let s = t.sample(one + 0.05 * k as f64);
            assert_eq!(s.pos, [1000.0, 0.0]);
            assert_eq!(s.vel, [0.0, 0.0]);
        }
        assert!((t.sample(one + 0.5 + one / 2.0).pos[0] - 1500.0).abs() < 1e-6);
        // G4 keeps the motion mode.
        assert_eq!(
            parse("G1 X1 F60\nG4 P1\nX2\n", "m.nc", &travel())
                .unwrap()
                .len(),
            3
        );
        let e = |p: &str| parse(p, "bad.nc", &travel()).unwrap_err();
        assert!(e("G4 P7200\n")
            .message
            .contains("dwell P7200: must be 0 to 3600 s"));
        assert!(e("G4 P-1\n").message.contains("dwell P-1"));
        assert!(e("G4\n").message.contains("needs P"));
        let x = e("G1 F60\nG4 X1 P1\n");
        assert_eq!((x.line, x.col), (2, 4));
        assert!(x.message.contains("X1: G4 (dwell) takes P only"), "{x}");
        let x = e("G1 X1 P1 F60\n");
        assert_eq!(x.col, 7);
        assert!(x.message.contains("P1 without G4 (dwell) or G10"), "{x}");
        assert!(e("G4 P0\n").message.contains("no move"));
    }

    #[test]
    fn work_offsets_planes_exact_stop_and_o_words() {
        let m = |p: &str| parse(p, "w.nc", &travel()).unwrap();
        let e = |p: &str| parse(p, "bad.nc", &travel()).unwrap_err();
        // G55 with an offset set by G10 L2 P2: absolute points move by it; G54's
        // offset stays zero; incremental moves and arc centres are unaffected.
        let p = "G21 G90 G17 G61\nG10 L2 P2 X5 Y-2\nG55 G1 X1 Y1 F60\nG91 X1\nG90 G54 X1 Y1\n";
        let v = m(p);
        assert_eq!(v.len(), 3);
        assert_eq!(
            v[0].geom,
            Geom::Line {
                p0: [0.0, 0.0],
                p1: [6000.0, -1000.0]
            }
        );
        assert_eq!(
            v[1].geom,
            Geom::Line {
                p0: [6000.0, -1000.0],
                p1: [7000.0, -1000.0]
            }
        );
        assert_eq!(
            v[2].geom,
            Geom::Line {
                p0: [7000.0, -1000.0],
                p1: [1000.0, 1000.0]
            }
        );
        // P0: the system in force; inches scale the offset; one axis keeps the other.
        let v = m("G20 G57\nG10 L2 P0 X0.1\nG10 L2 P4 Y0.2\nG1 X0 Y0 F1\n");
        assert_eq!(
            v[0].geom,
            Geom::Line {
                p0: [0.0, 0.0],
                p1: [2540.0, 5080.0]
            }
        );
        // An offset that puts a point off the display is caught at the point.
        let x = e("G10 L2 P1 X200\nG1 X0 F60\n");
        assert_eq!((x.line, x.col), (2, 4));
        let x = e("G10 L2 P7 X1\n");
        assert!(
            x.message.contains("P7: the coordinate system must be 1-6"),
            "{x}"
        );
        let x = e("G10 L20 P1 X1\n");
        assert!(x.message.contains("only G10 L2"), "{x}");
        let x = e("G10 P1 X1\n");
        assert!(x.message.contains("G10 needs L2"), "{x}");
        let x = e("G10 L2 P1 X100000\n");
        assert!(
            x.message
                .contains("X100000: 100000.000 mm, beyond the 10000.000 mm"),
            "{x}"
        );
        let x = e("G10 L2 P1 X1 G1\n");
        assert_eq!(x.col, 14);
        let x = e("G1 X1 L2 F60\n");
        assert!(x.message.contains("L2 without G10"), "{x}");
        // Planes other than XY, and blending, refused by name.
        let x = e("G18\nG1 X1 F60\n");
        assert!(
            x.message
                .contains("G18: the XZ plane; the stage moves in the XY plane only (G17)"),
            "{x}"
        );
        assert!(e("G19 G1 X1 F60\n").message.contains("G19: the YZ plane"));
        assert!(e("G64\nG1 X1 F60\n").message.contains("G64 needs P"));
        let x = e("G64 P5\nG1 X1 F60\n");
        assert!(x.message.contains("G64 P5: 5.000 mm, outside "), "{x}");
        assert!(e("G64 X1 P0.01\n").message.contains("X1: G64 takes P only"));
        // O words: a program number alone is fine; subroutines are refused by name.
        assert_eq!(m("%\nO1234 (bracket)\nG1 X1 F60\n%\n").len(), 1);
        let x = e("G1 X1 F60\n  o100 sub\nG1 X2\no100 endsub\n");
        assert_eq!((x.line, x.col), (2, 3));
        assert!(
            x.message
                .contains("O-word o100 sub: subroutines and flow control"),
            "{x}"
        );
        assert!(e("O200 call\n").message.contains("O-word o200 call"));
        assert!(e("O\n").message.contains("O-word"));
    }

    #[test]
    fn g64_cuts_corners_within_its_tolerance_and_does_not_stop_there() {
        let amax = 20_000.0;
        let sq = "G21 G90 G64 P0.01\nG1 X2 Y0 F600\nY2\nX0\nY0\n";
        let t = trajectory(sq, "sq.nc", &travel(), amax, 0.0).unwrap();
        let exact = trajectory(
            &sq.replace("G64 P0.01", "G61"),
            "sq.nc",
            &travel(),
            amax,
            0.0,
        )
        .unwrap();
        // Faster than stopping at every corner (2.474 s against 2.530 s).
        assert!(
            t.duration_s() < exact.duration_s() - 0.03,
            "{} {}",
            t.duration_s(),
            exact.duration_s()
        );
        let dt = 1e-4;
        let n = (t.duration_s() / dt) as usize;
        let (mut near, mut slowest) = (f64::INFINITY, f64::INFINITY);
        let mut last = t.sample(0.0);
        for k in 1..=n {
            let tk = k as f64 * dt;
            let s = t.sample(tk);
            // Continuous position and velocity, acceleration within the limit.
            let dp = (s.pos[0] - last.pos[0]).hypot(s.pos[1] - last.pos[1]);
            let dv = (s.vel[0] - last.vel[0]).hypot(s.vel[1] - last.vel[1]);
            assert!(dp <= 10_000.0 * dt + 1e-9, "t = {tk}: jump {dp} um");
            assert!(
                dv <= amax * dt * 1.01 + 1e-9,
                "t = {tk}: speed jump {dv} um/s"
            );
            assert!(
                s.acc[0].hypot(s.acc[1]) <= amax * (1.0 + 1e-9),
                "t = {tk}: {:?}",
                s.acc
            );
            near = near.min((s.pos[0] - 2000.0).hypot(s.pos[1]));
            if tk > 0.3 && tk < t.duration_s() - 0.3 {
                slowest = slowest.min(s.vel[0].hypot(s.vel[1]));
            }
            last = s;
        }
        // The corner (2, 0) is passed 10 um inside, at sqrt(a r) = 695 um/s.
        assert!((near - 10.0).abs() < 0.05, "nearest the corner: {near} um");
        assert!(slowest > 650.0, "slowest between the ends: {slowest} um/s");
        let end = t.sample(t.duration_s() + 1.0);
        assert!(end.pos[0].abs() < 1e-6 && end.pos[1].abs() < 1e-6 && end.vel == [0.0, 0.0]);
        // The speed where a program's path first reaches x = 1 mm.
        let speed_at_1mm = |program: &str| {
            let t = trajectory(program, "p.nc", &travel(), amax, 0.0).unwrap();
            let tk = (0..40_000)
                .map(|k| k as f64 * dt)
                .find(|&tk| t.sample(tk).pos[0] >= 1000.0 - 1e-9)
                .unwrap();
            let v = t.sample(tk).vel;
            v[0].hypot(v[1])
        };
        // Lines in a row, and a line and an arc tangent to it: no stop between
        // them. An arc that turns away from the line still starts from rest.
        let v = speed_at_1mm("G21 G64 P0.01\nG1 X1 F600\nX2\n");
        assert!(v > 6000.0, "lines in a row: {v}");
        let v = speed_at_1mm("G21 G64 P0.01\nG1 X1 F600\nG3 X2 Y1 I0 J1\n");
        assert!(v > 5000.0, "through the tangent join: {v}");
        let v = speed_at_1mm("G21 G64 P0.01\nG1 X1 F600\nG3 X1 Y2 I-1 J1\n");
        assert!(v < 5.0, "from rest: {v}");
        // G61 ends the blending.
        let m = parse("G21 G64 P0.01\nG1 X1 F600\nG61\nX2\n", "m.nc", &travel()).unwrap();
        assert_eq!((m[0].blend_um, m[1].blend_um), (10.0, 0.0));
    }
}
