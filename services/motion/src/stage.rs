//! The two-axis stage that carries the LCD, with the machine errors of section 2.3
//! of the paper: where the axes' positions put the LCD in the world (the camera's
//! frame) is not where the nominal kinematic model says.
//!
//! The axis positions `(qx, qy)` (what the encoders read) map to the pose of the
//! LCD's origin as
//!
//! ```text
//! x = qx (1 + ex) + qy sin(alpha) + sy(qy) + dx(t)
//! y = qy (1 + ey) + sx(qx)        + dy(t)
//! theta = yaw qx
//! ```
//!
//! with `ex, ey` the scale errors, `alpha` the squareness error between the axes,
//! `sx(qx)` the straightness of the X guide (a sinusoid of amplitude `straightness_x`
//! and period `straightness_period`, lateral to X), `sy(qy)` that of the Y guide, `dx,
//! dy` a thermal drift growing linearly in time, and `yaw` an angular error of the X
//! carriage (rotation about Z, which the camera sees). The nominal kinematic model is
//! the identity (Fig. 4b): an error vector the camera measures in the world is the
//! correction of the axis commands.

use pixelstage_interfaces::launch::StageSection;

/// The machine errors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MachineErrors {
    /// Squareness error between X and Y, rad.
    pub squareness_rad: f64,
    /// Straightness of the X guide (deviation in y along x), amplitude, um.
    pub straightness_x_um: f64,
    /// Straightness of the Y guide (deviation in x along y), amplitude, um.
    pub straightness_y_um: f64,
    /// Period of the straightness errors along the guide, um.
    pub straightness_period_um: f64,
    /// Scale error of X, relative.
    pub scale_x: f64,
    /// Scale error of Y, relative.
    pub scale_y: f64,
    /// Thermal drift of the LCD in the world, um/s.
    pub thermal_um_per_s: [f64; 2],
    /// Rotation about Z per um of X travel, rad/um.
    pub yaw_rad_per_um: f64,
}

impl MachineErrors {
    /// From a launch file's `[stage]`.
    pub fn from_section(s: &StageSection) -> Self {
        Self {
            squareness_rad: s.squareness_urad * 1e-6,
            straightness_x_um: s.straightness_x_um,
            straightness_y_um: s.straightness_y_um,
            straightness_period_um: s.straightness_period_mm * 1e3,
            scale_x: s.scale_x_ppm * 1e-6,
            scale_y: s.scale_y_ppm * 1e-6,
            thermal_um_per_s: s.thermal_um_per_s,
            yaw_rad_per_um: s.yaw_urad_per_mm * 1e-6 * 1e-3,
        }
    }

    /// World pose (x um, y um, theta rad) of the LCD origin for axis positions `q`
    /// (um) at time `t_s`.
    pub fn pose(&self, q: [f64; 2], t_s: f64) -> (f64, f64, f64) {
        let w = if self.straightness_period_um > 0.0 {
            std::f64::consts::TAU / self.straightness_period_um
        } else {
            0.0
        };
        let x = q[0] * (1.0 + self.scale_x)
            + q[1] * self.squareness_rad.sin()
            + self.straightness_y_um * (w * q[1]).sin()
            + self.thermal_um_per_s[0] * t_s;
        let y = q[1] * (1.0 + self.scale_y)
            + self.straightness_x_um * (w * q[0]).sin()
            + self.thermal_um_per_s[1] * t_s;
        (x, y, self.yaw_rad_per_um * q[0])
    }

    /// True if there are no machine errors.
    pub fn is_perfect(&self) -> bool {
        *self
            == Self {
                straightness_period_um: self.straightness_period_um,
                ..Self::default()
            }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_error_shows_in_the_pose() {
        let none = MachineErrors::default();
        assert_eq!(none.pose([100.0, -50.0], 3.0), (100.0, -50.0, 0.0));
        assert!(none.is_perfect());
        let sq = MachineErrors {
            squareness_rad: 100e-6,
            ..none
        };
        // 100 urad over 1 mm of Y: 0.1 um in x.
        let (x, y, _) = sq.pose([0.0, 1000.0], 0.0);
        assert!((x - 0.1).abs() < 1e-9 && (y - 1000.0).abs() < 1e-12);
        let st = MachineErrors {
            straightness_x_um: 5.0,
            straightness_period_um: 4000.0,
            ..none
        };
        let (_, y, _) = st.pose([1000.0, 0.0], 0.0);
        assert!((y - 5.0).abs() < 1e-9, "{y}");
        let th = MachineErrors {
            thermal_um_per_s: [1.0, -0.5],
            ..none
        };
        assert_eq!(th.pose([0.0, 0.0], 10.0), (10.0, -5.0, 0.0));
        let sc = MachineErrors {
            scale_x: 50e-6,
            yaw_rad_per_um: 1e-9,
            ..none
        };
        let (x, _, t) = sc.pose([2000.0, 0.0], 0.0);
        assert!((x - 2000.1).abs() < 1e-9 && (t - 2e-6).abs() < 1e-15);
        assert!(!sc.is_perfect());
    }
}
