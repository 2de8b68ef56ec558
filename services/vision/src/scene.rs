//! What the LCD shows, as configured by a launch file: the display model, the target
//! and its tone bases, turned into the emission the camera model images.

use pixelstage_interfaces::launch::{BasisKind, Launch, PatternKind};

use crate::display::{DisplayModel, Emission, Framebuffer};
use crate::targets::{self, Bases, CheckerSpec, CrosshairSpec};

/// The displayed target.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// Crosshair with its tone bases.
    Crosshair(CrosshairSpec, Bases),
    /// Checkered pattern.
    Checker(CheckerSpec),
}

/// Display and target.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The LCD.
    pub display: DisplayModel,
    /// What it shows.
    pub target: Target,
}

impl Scene {
    /// From a launch file's `[display]`.
    pub fn from_launch(l: &Launch) -> Self {
        let d = &l.display;
        let display = DisplayModel::from_section(d);
        let target = match d.pattern {
            PatternKind::Crosshair => {
                let spec = CrosshairSpec {
                    line_stripes: if d.line_stripes == 0 {
                        3 * d.line_px
                    } else {
                        d.line_stripes
                    },
                    line_rows: d.line_px,
                    arm_px: d.arm_px,
                    reference_elements: d.reference_elements,
                    ref_offset_px: d.ref_offset_px,
                    ref_size_px: d.ref_size_px,
                };
                let bases = match d.basis {
                    BasisKind::Paper => Bases::paper(&display, &spec),
                    BasisKind::Full => Bases::full(&display, &spec),
                };
                Target::Crosshair(spec, bases)
            }
            PatternKind::Checker => Target::Checker(CheckerSpec {
                greys: d.checker_greys,
                half_px: d.checker_half_px,
            }),
        };
        Self { display, target }
    }

    /// The framebuffer window showing the target at (`x_um`, `y_um`) on the LCD.
    pub fn framebuffer(&self, x_um: f64, y_um: f64) -> Framebuffer {
        match &self.target {
            Target::Crosshair(spec, bases) => {
                targets::crosshair(&self.display, spec, bases, x_um, y_um)
            }
            Target::Checker(spec) => targets::checker(&self.display, spec, x_um, y_um),
        }
    }

    /// The emission of the target at (`x_um`, `y_um`) on the LCD.
    pub fn emission(&self, x_um: f64, y_um: f64) -> Emission {
        Emission::new(&self.display, &self.framebuffer(x_um, y_um))
    }
}
