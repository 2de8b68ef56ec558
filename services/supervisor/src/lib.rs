//! The supervisor service: toolpaths, what the display shows, and (later issues)
//! path planning and online system identification.

pub mod gcode;
pub mod identify;
pub mod path;
pub mod planner;
pub mod precomp;
pub mod service;
pub mod sysid;

use pixelstage_interfaces::launch::{Launch, PathKind};

use crate::path::Trajectory;

/// The trajectory a launch file's `[path]` describes (positions in um).
pub fn trajectory(l: &Launch) -> anyhow::Result<Trajectory> {
    let p = &l.path;
    let (v, a) = (p.speed_mm_s * 1000.0, p.accel_mm_s2 * 1000.0);
    // Toolpath files: every point within the display's travel, read and parsed
    // within bounds (path::read_toolpath, path::Limits).
    let limits = path::Limits::display(l.display.size_mm);
    Ok(match p.kind {
        PathKind::Square => Trajectory::square(p.size_mm * 1000.0, v, a, p.start_s),
        PathKind::Circle => Trajectory::circle(p.size_mm * 1000.0, v, a, p.start_s),
        PathKind::Step => Trajectory::step([p.x_mm * 1000.0, p.y_mm * 1000.0], p.start_s),
        PathKind::Csv => {
            let file = p
                .file
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("path.kind = \"csv\" needs path.file"))?;
            path::load_csv(file, v, a, p.start_s, &limits)?
        }
        PathKind::Gcode => {
            let file = p
                .file
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("path.kind = \"gcode\" needs path.file"))?;
            let name = file.display().to_string();
            let text = path::read_toolpath(file)
                .map_err(|e| anyhow::anyhow!("{name}: cannot read: {e}"))?;
            gcode::trajectory(&text, &name, &limits, a, p.start_s)?
        }
    })
}

/// Reject a path that would take the displayed target off the LCD.
pub fn check_travel(l: &Launch, t: &Trajectory) -> anyhow::Result<()> {
    let (lo, hi) = t.bounds();
    let half = [l.display.size_mm[0] * 500.0, l.display.size_mm[1] * 500.0];
    for i in 0..2 {
        let axis = ["x", "y"][i];
        // Refused also when a bound is not a number.
        if !(lo[i] >= -half[i] && hi[i] <= half[i]) {
            anyhow::bail!(
                "the path spans {axis} = {} .. {} mm, beyond the display's travel of +-{} mm (display.size_mm)",
                path::num(lo[i] / 1000.0),
                path::num(hi[i] / 1000.0),
                path::num(half[i] / 1000.0)
            );
        }
    }
    Ok(())
}
