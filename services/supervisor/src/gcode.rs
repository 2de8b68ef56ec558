//! G-code toolpaths (the subset a two-axis part program uses), turned into path
//! pieces with their feed rates.
//!
//! Supported: `G0` (rapid), `G1` (line), `G2`/`G3` (arcs, cw / ccw, centre by `I J`
//! offsets from the start or by radius `R`, negative for the long way round), `G17`
//! (XY plane), `G20`/`G21` (inch / mm), `G90`/`G91` (absolute / incremental), `G94`
//! (feed per minute), `F` (feed, per minute), `N` line numbers, `( )` and `;`
//! comments, `%` lines, and the program-flow words `M0 M1 M2 M30` and spindle
//! words `M3 M4 M5` (accepted, no effect on a stage). Motion modes and `F` are
//! modal. The stage starts at (0, 0). Anything else, an arc whose radius is
//! inconsistent, or a feed move before any `F`, is an error naming the line and
//! the column of the word.
//!
//! ```
//! use pixelstage_supervisor::gcode::parse;
//! let moves = parse("G21 G90\nG1 X1 Y0 F60\nG3 X0 Y1 I-1 J0\n", "part.nc").unwrap();
//! assert_eq!(moves.len(), 2);
//! ```

use crate::path::Geom;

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

/// One move: its geometry (um) and speed (um/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Geometry, um.
    pub geom: Geom,
    /// Speed along it, um/s.
    pub speed_um_s: f64,
    /// Source line.
    pub line: usize,
}

/// Rapid (`G0`) speed, um/s: the nominal axis's steady speed at 60 % of the 12 V
/// drive (0.4597 mm/s per V: 3.31 mm/s), which leaves the drive room for a plant
/// up to 40 % weaker than the model and for the controller and the acceleration's
/// feed-forward. (At 5 mm/s, 10.9 V of the 12, a plant 0.7 or 0.8 times the model
/// saturated the drive on the rapids: the robustness bench.)
pub const RAPID_UM_S: f64 = 3_300.0;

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

/// Parse a program; `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<Vec<Move>, GcodeError> {
    let mut moves = Vec::new();
    let mut pos = [0.0f64; 2];
    let mut mode: Option<Mode> = None;
    let mut feed_um_s: Option<f64> = None;
    let mut scale = 1000.0; // um per program unit (G21)
    let mut absolute = true;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let err = |col: usize, message: String| GcodeError {
            file: file.to_string(),
            line,
            col,
            message,
        };
        let words = words(raw).map_err(|(col, m)| err(col, m))?;
        let mut target: [Option<f64>; 2] = [None, None];
        let mut ij: [Option<f64>; 2] = [None, None];
        let mut radius: Option<(f64, usize)> = None;
        let mut motion_col = 0;
        let mut new_mode = None;
        let mut feed_word = None;
        for &(letter, value, col) in &words {
            match letter {
                'N' => {}
                'G' => match tenths(value) {
                    Some(0) => new_mode = Some(Mode::Rapid),
                    Some(10) => new_mode = Some(Mode::Line),
                    Some(20) => new_mode = Some(Mode::Cw),
                    Some(30) => new_mode = Some(Mode::Ccw),
                    Some(170) | Some(940) => {}
                    Some(200) => scale = 25_400.0,
                    Some(210) => scale = 1000.0,
                    Some(900) => absolute = true,
                    Some(910) => absolute = false,
                    _ => return Err(err(col, format!("unsupported word G{value}"))),
                },
                'M' => {
                    if !matches!(tenths(value), Some(0 | 10 | 20 | 30 | 40 | 50 | 300)) {
                        return Err(err(col, format!("unsupported word M{value}")));
                    }
                }
                'F' => {
                    if value <= 0.0 {
                        return Err(err(col, format!("feed F{value} must be > 0")));
                    }
                    feed_word = Some(value);
                }
                'X' | 'Y' => {
                    target[(letter == 'Y') as usize] = Some(value);
                    motion_col = motion_col.max(col);
                }
                'I' | 'J' => ij[(letter == 'J') as usize] = Some(value),
                'R' => radius = Some((value, col)),
                other => {
                    let what = if other == 'Z' {
                        " (the stage has two axes, X and Y)"
                    } else {
                        ""
                    };
                    return Err(err(col, format!("unsupported word {other}{value}{what}")));
                }
            }
        }
        // Units apply to F on the same line too.
        if let Some(f) = feed_word {
            feed_um_s = Some(f * scale / 60.0);
        }
        if new_mode.is_some() {
            mode = new_mode;
        }
        let moves_here = target.iter().any(Option::is_some);
        if !moves_here {
            if ij.iter().any(Option::is_some) || radius.is_some() {
                let col = words
                    .iter()
                    .find(|w| matches!(w.0, 'I' | 'J' | 'R'))
                    .map_or(1, |w| w.2);
                return Err(err(
                    col,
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
            if let Some(v) = target[k] {
                end[k] = if absolute {
                    v * scale
                } else {
                    pos[k] + v * scale
                };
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
                let ccw = m == Mode::Ccw;
                arc(pos, end, ccw, ij, radius, scale)
                    .map_err(|(c, msg)| err(c.unwrap_or(motion_col), msg))?
            }
        };
        let zero_length = match geom {
            Geom::Line { p0, p1 } => p0 == p1,
            _ => false,
        };
        if !zero_length {
            moves.push(Move {
                geom,
                speed_um_s: speed,
                line,
            });
        }
        pos = end;
    }
    if moves.is_empty() {
        return Err(GcodeError {
            file: file.to_string(),
            line: text.lines().count().max(1),
            col: 1,
            message: "the program has no move".to_string(),
        });
    }
    Ok(moves)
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
    ij: [Option<f64>; 2],
    r: Option<(f64, usize)>,
    scale: f64,
) -> Result<Geom, (Option<usize>, String)> {
    let center = if let Some((rv, rcol)) = r {
        if ij.iter().any(Option::is_some) {
            return Err((Some(rcol), "an arc takes I J or R, not both".to_string()));
        }
        let rr = rv * scale;
        let d = [p1[0] - p0[0], p1[1] - p0[1]];
        let chord = d[0].hypot(d[1]);
        if chord == 0.0 {
            return Err((Some(rcol), "a full circle needs I J, not R".to_string()));
        }
        if chord > 2.0 * rr.abs() * (1.0 + RADIUS_TOL_REL) + RADIUS_TOL_UM {
            return Err((
                Some(rcol),
                format!(
                    "arc radius R{rv} is inconsistent: the end point is {:.4} apart, more than the diameter",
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
        let (i, j) = (ij[0].unwrap_or(0.0), ij[1].unwrap_or(0.0));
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

/// A word: letter, value, 1-based column.
type Word = (char, f64, usize);

/// The words of one line, comments removed; or the column and what is wrong.
fn words(raw: &str) -> Result<Vec<Word>, (usize, String)> {
    let mut out = Vec::new();
    let chars: Vec<char> = raw.chars().collect();
    let mut k = 0;
    if chars.iter().collect::<String>().trim() == "%" {
        return Ok(out);
    }
    while k < chars.len() {
        let c = chars[k];
        if c.is_whitespace() {
            k += 1;
            continue;
        }
        if c == ';' {
            break;
        }
        if c == '(' {
            match chars[k..].iter().position(|&x| x == ')') {
                Some(n) => {
                    k += n + 1;
                    continue;
                }
                None => return Err((k + 1, "comment opened with ( is not closed".to_string())),
            }
        }
        if !c.is_ascii_alphabetic() {
            return Err((
                k + 1,
                format!("expected a word (letter and number), found {c:?}"),
            ));
        }
        let letter = c.to_ascii_uppercase();
        let col = k + 1;
        k += 1;
        let start = k;
        while k < chars.len()
            && (chars[k].is_ascii_digit() || matches!(chars[k], '.' | '-' | '+' | ' '))
        {
            // Spaces inside a number are not allowed; stop at one after digits.
            if chars[k] == ' ' {
                break;
            }
            k += 1;
        }
        let num: String = chars[start..k].iter().collect();
        let value: f64 = num
            .parse()
            .map_err(|_| (col, format!("word {letter}: {num:?} is not a number")))?;
        if !value.is_finite() {
            return Err((col, format!("word {letter}{num}: not finite")));
        }
        out.push((letter, value, col));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let m = parse(p, "a.nc").unwrap();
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
        let a = parse("G1 X1 F60\nG3 X0 Y1 I-1 J0\n", "a").unwrap();
        let b = parse("G1 X1 F60\nG3 X0 Y1 R1\n", "b").unwrap();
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
        let c = parse("G1 X1 F60\nG2 X0 Y1 R1\n", "c").unwrap();
        let Geom::Arc { center, sweep, .. } = c[1].geom else {
            panic!()
        };
        assert!((center[0] - 1000.0).abs() < 1e-6 && (center[1] - 1000.0).abs() < 1e-6);
        assert!((sweep + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let d = parse("G1 X1 F60\nG3 X0 Y1 R-1\n", "d").unwrap();
        let Geom::Arc { sweep, .. } = d[1].geom else {
            panic!()
        };
        assert!((sweep - 1.5 * std::f64::consts::PI).abs() < 1e-9, "{sweep}");
        // A full circle by I J.
        let f = parse("G1 X1 F60\nG2 X1 Y0 I-1\n", "f").unwrap();
        let Geom::Arc { sweep, .. } = f[1].geom else {
            panic!()
        };
        assert!((sweep + std::f64::consts::TAU).abs() < 1e-9);
    }

    #[test]
    fn errors_name_line_column_and_what() {
        let e = |p: &str| parse(p, "bad.nc").unwrap_err();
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
        let x = e("G54 G1 X1 F60\n");
        assert!(x.message.contains("G54"), "{x}");
        assert_eq!(x.to_string(), format!("bad.nc:1:1: {}", x.message));
        let x = e("(nothing)\n");
        assert!(x.message.contains("no move"), "{x}");
    }
}
