//! A physical axis plant: a brushed DC servo on a ball screw, its H-bridge drive and
//! its encoder.
//!
//! The linear part of [`DcMotor`] is built to reproduce the corrected Eq. 12 (the
//! paper's identified third-order model at Ts = 1 ms with its unstable pole moved to
//! z = 1): the same continuous poles `0, -1/tau_m, -1/tau_e` and the same steady
//! velocity gain `kv`. On top of that it adds what the transfer function leaves out:
//! Coulomb and static (breakaway) friction with a sticking rotor, the H-bridge's
//! saturation and PWM duty quantisation ([`HBridge`]) and the encoder's count
//! quantisation ([`Encoder`]).
//!
//! ```text
//!  u (V) --> HBridge::apply --> DcMotor::step --> position (mm) --> Encoder::read
//! ```
//!
//! Armature and mechanics, with `i` the current, `w` the motor speed, `theta` the
//! motor angle and `u` the applied voltage:
//!
//! ```text
//!  L di/dt     = u - R i - Ke w
//!  J dw/dt     = Kt i - b w - T_friction
//!  dtheta/dt   = w
//!  x (mm)      = theta * lead / (2 pi * gear_ratio)
//! ```
//!
//! ```
//! use pixelstage_motion::dcmotor::{AxisPlant, DcMotor, DcMotorParams, Encoder, HBridge};
//! # fn main() -> Result<(), pixelstage_motion::dcmotor::ParamError> {
//! let params = DcMotorParams::matching_eq12().with_default_friction();
//! let mut motor = DcMotor::new(params)?;
//! let drive = HBridge::ni9505(12.0)?;
//! let encoder = Encoder::on_motor(2000, &params)?;
//! for _ in 0..100 {
//!     motor.step(drive.apply(1.0), 1e-3);
//! }
//! let measured = encoder.read(motor.position_mm());
//! assert!(measured > 0.0 && measured <= motor.position_mm());
//! # Ok(())
//! # }
//! ```

use std::f64::consts::PI;
use std::fmt;

pub use crate::model::{MotorModel, EQ12_TS_S};
pub use crate::plant::AxisPlant;

/// Why a set of parameters was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamError {
    /// The named parameter must be finite and strictly positive.
    NotPositive(&'static str),
    /// The named parameter must be finite and zero or positive.
    Negative(&'static str),
    /// The static (breakaway) friction torque is below the Coulomb friction torque.
    StaticBelowCoulomb,
    /// No physical motor has these time constants and this gain with the chosen
    /// resistance and viscous rate (the viscous rate must be below `1/tau_m`).
    Infeasible,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotPositive(name) => write!(f, "{name} must be finite and > 0"),
            Self::Negative(name) => write!(f, "{name} must be finite and >= 0"),
            Self::StaticBelowCoulomb => {
                write!(f, "static friction must be at least the Coulomb friction")
            }
            Self::Infeasible => write!(
                f,
                "no motor matches: need 0 <= viscous rate < 1/tau_m and tau_m >= tau_e > 0"
            ),
        }
    }
}

impl std::error::Error for ParamError {}

fn positive(value: f64, name: &'static str) -> Result<f64, ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ParamError::NotPositive(name))
    }
}

fn non_negative(value: f64, name: &'static str) -> Result<f64, ParamError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(ParamError::Negative(name))
    }
}

/// Parameters of a brushed DC servo driving the axis through an optional gearhead and
/// a ball screw. All quantities are at the motor shaft (inertia and friction of the
/// gearhead, screw and carriage reflected to it).
///
/// The linear part (`coulomb_nm = static_nm = 0`) has the transfer function
///
/// ```text
///  x(s)        Kt * mm_per_rad
///  ---- = --------------------------------
///  u(s)    s ((L s + R)(J s + b) + Kt Ke)
/// ```
///
/// with `Ke = Kt` (SI units) and `mm_per_rad = lead / (2 pi gear_ratio)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DcMotorParams {
    /// Armature resistance R, ohm.
    pub r_ohm: f64,
    /// Armature inductance L, H.
    pub l_h: f64,
    /// Torque constant Kt, N m/A; equal to the back-emf constant Ke, V s/rad.
    pub k_nm_per_a: f64,
    /// Rotor plus reflected load inertia J, kg m^2.
    pub j_kg_m2: f64,
    /// Viscous friction b, N m s/rad.
    pub b_nm_s_per_rad: f64,
    /// Coulomb (sliding) friction torque Tc, N m; 0 disables friction.
    pub coulomb_nm: f64,
    /// Static (breakaway) friction torque Ts >= Tc, N m.
    pub static_nm: f64,
    /// Lead of the ball screw, mm of travel per screw revolution.
    pub lead_mm: f64,
    /// Gearhead reduction, motor revolutions per screw revolution (1 = direct drive).
    pub gear_ratio: f64,
}

impl DcMotorParams {
    /// Resistance chosen for [`Self::matching_eq12`], ohm.
    pub const EQ12_R_OHM: f64 = 2.0;
    /// Viscous rate `b / J` chosen for [`Self::matching_eq12`], 1/s.
    pub const EQ12_VISCOUS_RATE_PER_S: f64 = 1.0;
    /// Screw lead chosen for [`Self::matching_eq12`], mm per revolution.
    pub const EQ12_LEAD_MM: f64 = 2.0;
    /// Gearhead ratio chosen for [`Self::matching_eq12`].
    pub const EQ12_GEAR_RATIO: f64 = 14.0;

    /// A motor whose linear part reproduces the corrected Eq. 12 exactly: continuous
    /// poles `0, -1/tau_m, -1/tau_e` and velocity gain `kv` of
    /// [`MotorModel::eq12_corrected`]. Friction off; add it with
    /// [`Self::with_default_friction`] or [`Self::with_friction`].
    ///
    /// Chosen: R = 2 ohm, viscous rate b/J = 1/s, a 2 mm lead ball screw behind a
    /// 14:1 gearhead. Solved (see [`Self::matching`]): L = 4.107 mH, Kt = Ke = 0.0482
    /// N m/A, J = 2.93e-5 kg m^2, b = 2.93e-5 N m s/rad: a small iron-core brushed
    /// servo (about 5.05 V/krpm, 2.05 ms L/R).
    ///
    /// Why a gearhead: `kv` is only 0.46 mm/s per V. Direct drive on a 2 mm lead
    /// (motor speed gain `g = 1.44 rad/s per V`) would need either Kt = 0.675 N m/A
    /// with J = 5.7e-3 kg m^2 (a large torque motor), or, at the same J as here,
    /// Kt = 0.0038 N m/A with a viscous drag 180 times the back-emf damping `Kt^2/R`
    /// (a motor that is mostly a brake). A 14:1 reduction makes every value ordinary;
    /// viscous drag is then 2.5 % of the back-emf damping.
    pub fn matching_eq12() -> Self {
        Self::solve(
            &MotorModel::eq12_corrected(),
            Self::EQ12_R_OHM,
            Self::EQ12_VISCOUS_RATE_PER_S,
            Self::EQ12_LEAD_MM,
            Self::EQ12_GEAR_RATIO,
        )
    }

    /// Solve for the inductance, torque constant, inertia and viscous friction that give
    /// `model`'s poles and gain exactly, given the resistance `r_ohm`, the viscous rate
    /// `viscous_rate_per_s = b / J` (beta), the screw lead and the gear ratio.
    /// Friction is off.
    ///
    /// Derivation. With `a1 = 1/tau_m`, `a2 = 1/tau_e`, `S = a1 + a2`, `P = a1 a2` and
    /// the motor-speed gain `g = kv * 2 pi * gear_ratio / lead` (rad/s per V), the
    /// characteristic polynomial `(L s + R)(J s + b) + Kt^2`, divided by `L J`, must be
    /// `s^2 + S s + P`, and the DC speed gain `Kt / (R b + Kt^2)` must be `g`:
    ///
    /// ```text
    ///  b/J + R/L            = S      =>  L  = R / (S - beta)
    ///  (R b + Kt^2) / (L J) = P
    ///  Kt / (R b + Kt^2)    = g      =>  Kt = g P L J
    /// ```
    ///
    /// Substituting `b = beta J` and `Kt = g P L J` into the second equation and
    /// solving the (linear in J) result gives
    ///
    /// ```text
    ///  J  = (a1 - beta)(a2 - beta)(S - beta) / (g^2 P^2 R)
    ///  Kt = (a1 - beta)(a2 - beta) / (g P)
    ///  b  = beta J
    /// ```
    ///
    /// All positive exactly when `0 <= beta < a1`, which also puts the electrical
    /// time constant `L/R = 1/(S - beta)` between `1/S` and `tau_e`: the physical
    /// branch. The result has the poles and gain exactly, to rounding.
    pub fn matching(
        model: &MotorModel,
        r_ohm: f64,
        viscous_rate_per_s: f64,
        lead_mm: f64,
        gear_ratio: f64,
    ) -> Result<Self, ParamError> {
        positive(model.kv_mm_s_per_v, "kv_mm_s_per_v")?;
        positive(model.tau_mech_s, "tau_mech_s")?;
        positive(model.tau_elec_s, "tau_elec_s")?;
        positive(r_ohm, "r_ohm")?;
        non_negative(viscous_rate_per_s, "viscous_rate_per_s")?;
        positive(lead_mm, "lead_mm")?;
        positive(gear_ratio, "gear_ratio")?;
        if model.tau_elec_s > model.tau_mech_s || viscous_rate_per_s >= 1.0 / model.tau_mech_s {
            return Err(ParamError::Infeasible);
        }
        let p = Self::solve(model, r_ohm, viscous_rate_per_s, lead_mm, gear_ratio);
        p.validate()?;
        Ok(p)
    }

    /// The closed form of [`Self::matching`] without checks.
    fn solve(model: &MotorModel, r: f64, beta: f64, lead_mm: f64, gear_ratio: f64) -> Self {
        let a1 = 1.0 / model.tau_mech_s;
        let a2 = 1.0 / model.tau_elec_s;
        let s = a1 + a2;
        let prod = a1 * a2;
        let g = model.kv_mm_s_per_v * 2.0 * PI * gear_ratio / lead_mm;
        let j = (a1 - beta) * (a2 - beta) * (s - beta) / (g * g * prod * prod * r);
        Self {
            r_ohm: r,
            l_h: r / (s - beta),
            k_nm_per_a: (a1 - beta) * (a2 - beta) / (g * prod),
            j_kg_m2: j,
            b_nm_s_per_rad: beta * j,
            coulomb_nm: 0.0,
            static_nm: 0.0,
            lead_mm,
            gear_ratio,
        }
    }

    /// The same motor with Coulomb friction `coulomb_nm` and breakaway torque
    /// `static_nm` (raised to `coulomb_nm` if below it). Negative or non-finite values
    /// are taken as 0.
    pub fn with_friction(mut self, coulomb_nm: f64, static_nm: f64) -> Self {
        let clean = |v: f64| if v.is_finite() && v > 0.0 { v } else { 0.0 };
        self.coulomb_nm = clean(coulomb_nm);
        self.static_nm = clean(static_nm).max(self.coulomb_nm);
        self
    }

    /// The same motor with a small, realistic default friction: Coulomb torque 3 % and
    /// breakaway torque 4 % of the torque at 1 A (`Kt * 1 A`). For
    /// [`Self::matching_eq12`] that is 1.45 and 1.93 mN m: breakaway at 80 mV.
    pub fn with_default_friction(self) -> Self {
        let t1a = self.k_nm_per_a * 1.0;
        self.with_friction(0.03 * t1a, 0.04 * t1a)
    }

    /// Check every parameter is finite, positive where needed, and `Ts >= Tc`.
    pub fn validate(&self) -> Result<(), ParamError> {
        positive(self.r_ohm, "r_ohm")?;
        positive(self.l_h, "l_h")?;
        positive(self.k_nm_per_a, "k_nm_per_a")?;
        positive(self.j_kg_m2, "j_kg_m2")?;
        non_negative(self.b_nm_s_per_rad, "b_nm_s_per_rad")?;
        non_negative(self.coulomb_nm, "coulomb_nm")?;
        non_negative(self.static_nm, "static_nm")?;
        positive(self.lead_mm, "lead_mm")?;
        positive(self.gear_ratio, "gear_ratio")?;
        if self.static_nm < self.coulomb_nm {
            return Err(ParamError::StaticBelowCoulomb);
        }
        Ok(())
    }

    /// Axis travel per radian of motor rotation, mm/rad.
    pub fn mm_per_rad(&self) -> f64 {
        self.lead_mm / (2.0 * PI * self.gear_ratio)
    }

    /// Coefficients `[L J, L b + R J, R b + Kt Ke]` of the characteristic polynomial
    /// `(L s + R)(J s + b) + Kt Ke` (coefficients of s^2, s, 1).
    pub fn characteristic_poly(&self) -> [f64; 3] {
        let (r, l, k, j, b) = (
            self.r_ohm,
            self.l_h,
            self.k_nm_per_a,
            self.j_kg_m2,
            self.b_nm_s_per_rad,
        );
        [l * j, l * b + r * j, r * b + k * k]
    }

    /// The linear part's two non-zero poles `(slow, fast)`, 1/s (negative), or `None`
    /// if they are complex (an underdamped motor) or the polynomial is degenerate.
    pub fn continuous_poles(&self) -> Option<(f64, f64)> {
        let [c2, c1, c0] = self.characteristic_poly();
        if !c2.is_finite() || c2 <= 0.0 {
            return None;
        }
        let (bb, cc) = (c1 / c2, c0 / c2);
        let disc = bb * bb - 4.0 * cc;
        if !disc.is_finite() || disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        // Stable root pair: the fast one directly, the slow one from the product.
        let fast = (-bb - sq) / 2.0;
        if fast == 0.0 {
            return None;
        }
        Some((cc / fast, fast))
    }

    /// Steady axis velocity per volt of the linear part, mm/s per V:
    /// `Kt / (R b + Kt Ke) * mm_per_rad`.
    pub fn kv_mm_s_per_v(&self) -> f64 {
        let k = self.k_nm_per_a;
        k / (self.r_ohm * self.b_nm_s_per_rad + k * k) * self.mm_per_rad()
    }

    /// The linear part as a [`MotorModel`], or `None` if its poles are complex.
    pub fn linear_model(&self) -> Option<MotorModel> {
        let (slow, fast) = self.continuous_poles()?;
        Some(MotorModel {
            kv_mm_s_per_v: self.kv_mm_s_per_v(),
            tau_mech_s: -1.0 / slow,
            tau_elec_s: -1.0 / fast,
        })
    }

    /// Smallest steady voltage that breaks the rotor loose from rest: `Ts R / Kt`, V.
    pub fn breakaway_voltage(&self) -> f64 {
        self.static_nm * self.r_ohm / self.k_nm_per_a
    }
}

/// A brushed DC servo on a ball screw, integrated with fixed-step RK4 under a
/// zero-order-hold voltage, with Coulomb and static friction.
///
/// Friction: while the rotor sticks its speed is exactly zero and only the current
/// evolves; it breaks loose when the motor torque `|Kt i|` exceeds the breakaway torque
/// `Ts`. While it slides the Coulomb torque `Tc` opposes the direction of motion, held
/// fixed over each RK4 substep; a substep that ends with the speed at or past zero
/// stops the rotor there (speed set to exactly zero), and it sticks unless `|Kt i|`
/// exceeds `Ts`, in which case it slides on the other way. So the speed never
/// oscillates around zero. With `Tc = Ts = 0` the model is purely linear.
///
/// `step` does not allocate.
#[derive(Debug, Clone, PartialEq)]
pub struct DcMotor {
    params: DcMotorParams,
    /// RK4 substeps per tick (each of `dt_s / substeps`); 0 is taken as 1. Default
    /// [`DcMotor::DEFAULT_SUBSTEPS`].
    pub substeps: u32,
    current_a: f64,
    omega_rad_s: f64,
    theta_rad: f64,
    stuck: bool,
    /// Direction of sliding when the speed is exactly zero after a breakaway (+-1).
    slide_dir: f64,
    inv_l: f64,
    inv_j: f64,
    mm_per_rad: f64,
    frictionless: bool,
}

impl DcMotor {
    /// Default RK4 substeps per tick: 20 (50 us at 1 ms).
    pub const DEFAULT_SUBSTEPS: u32 = 20;

    /// A motor at rest (no current, no speed, position 0) with these parameters.
    pub fn new(params: DcMotorParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Self {
            params,
            substeps: Self::DEFAULT_SUBSTEPS,
            current_a: 0.0,
            omega_rad_s: 0.0,
            theta_rad: 0.0,
            stuck: true,
            slide_dir: 1.0,
            inv_l: 1.0 / params.l_h,
            inv_j: 1.0 / params.j_kg_m2,
            mm_per_rad: params.mm_per_rad(),
            frictionless: params.coulomb_nm == 0.0 && params.static_nm == 0.0,
        })
    }

    /// The same motor with `substeps` RK4 substeps per tick (at least 1).
    pub fn with_substeps(mut self, substeps: u32) -> Self {
        self.substeps = substeps.max(1);
        self
    }

    /// The parameters.
    pub fn params(&self) -> &DcMotorParams {
        &self.params
    }

    /// Armature current, A.
    pub fn current_a(&self) -> f64 {
        self.current_a
    }

    /// Motor speed, rad/s.
    pub fn omega_rad_s(&self) -> f64 {
        self.omega_rad_s
    }

    /// Motor angle, rad.
    pub fn angle_rad(&self) -> f64 {
        self.theta_rad
    }

    /// True while static friction holds the rotor (never with friction off).
    pub fn is_stuck(&self) -> bool {
        !self.frictionless && self.stuck
    }

    /// Back to rest at position 0.
    pub fn reset(&mut self) {
        self.current_a = 0.0;
        self.omega_rad_s = 0.0;
        self.theta_rad = 0.0;
        self.stuck = true;
        self.slide_dir = 1.0;
    }

    /// Time derivatives `(di/dt, dw/dt)` at current `i`, speed `w`, with the friction
    /// torque `fric` (signed, opposing motion).
    #[inline]
    fn deriv(&self, u: f64, fric: f64, i: f64, w: f64) -> (f64, f64) {
        let p = &self.params;
        (
            (u - p.r_ohm * i - p.k_nm_per_a * w) * self.inv_l,
            (p.k_nm_per_a * i - p.b_nm_s_per_rad * w - fric) * self.inv_j,
        )
    }

    /// One classical RK4 substep of the sliding (or frictionless) dynamics.
    #[inline]
    fn rk4_slide(&mut self, u: f64, fric: f64, h: f64) {
        let (i0, w0) = (self.current_a, self.omega_rad_s);
        let (di1, dw1) = self.deriv(u, fric, i0, w0);
        let (i1, w1) = (i0 + 0.5 * h * di1, w0 + 0.5 * h * dw1);
        let (di2, dw2) = self.deriv(u, fric, i1, w1);
        let (i2, w2) = (i0 + 0.5 * h * di2, w0 + 0.5 * h * dw2);
        let (di3, dw3) = self.deriv(u, fric, i2, w2);
        let (i3, w3) = (i0 + h * di3, w0 + h * dw3);
        let (di4, dw4) = self.deriv(u, fric, i3, w3);
        self.current_a = i0 + h / 6.0 * (di1 + 2.0 * di2 + 2.0 * di3 + di4);
        self.omega_rad_s = w0 + h / 6.0 * (dw1 + 2.0 * dw2 + 2.0 * dw3 + dw4);
        // dtheta/dt = w: the RK4 stage speeds w0, w1, w2, w3.
        self.theta_rad += h / 6.0 * (w0 + 2.0 * w1 + 2.0 * w2 + w3);
    }

    /// One RK4 substep of the current with the rotor held (`w = 0`).
    #[inline]
    fn rk4_stuck(&mut self, u: f64, h: f64) {
        let i0 = self.current_a;
        let f = |i: f64| (u - self.params.r_ohm * i) * self.inv_l;
        let k1 = f(i0);
        let k2 = f(i0 + 0.5 * h * k1);
        let k3 = f(i0 + 0.5 * h * k2);
        let k4 = f(i0 + h * k3);
        self.current_a = i0 + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }

    fn substep(&mut self, u: f64, h: f64) {
        if self.frictionless {
            self.rk4_slide(u, 0.0, h);
            return;
        }
        let ts = self.params.static_nm;
        if self.stuck {
            let drive = self.params.k_nm_per_a * self.current_a;
            if drive.abs() > ts {
                self.stuck = false;
                self.omega_rad_s = 0.0;
                self.slide_dir = drive.signum();
            } else {
                self.rk4_stuck(u, h);
                return;
            }
        }
        let dir = if self.omega_rad_s != 0.0 {
            self.omega_rad_s.signum()
        } else {
            self.slide_dir
        };
        self.rk4_slide(u, self.params.coulomb_nm * dir, h);
        if self.omega_rad_s * dir <= 0.0 {
            // Stopped within this substep: hold at zero, stick unless driven past
            // breakaway, then slide the other way.
            self.omega_rad_s = 0.0;
            let drive = self.params.k_nm_per_a * self.current_a;
            if drive.abs() > ts {
                self.slide_dir = drive.signum();
            } else {
                self.stuck = true;
            }
        }
    }
}

impl AxisPlant for DcMotor {
    /// Integrates `substeps` RK4 substeps with `u_v` held. A non-finite `u_v` is taken
    /// as 0 V; a non-positive or non-finite `dt_s` leaves the state unchanged.
    fn step(&mut self, u_v: f64, dt_s: f64) -> f64 {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return self.position_mm();
        }
        let u = if u_v.is_finite() { u_v } else { 0.0 };
        let n = self.substeps.max(1);
        let h = dt_s / f64::from(n);
        for _ in 0..n {
            self.substep(u, h);
        }
        self.position_mm()
    }

    fn position_mm(&self) -> f64 {
        self.theta_rad * self.mm_per_rad
    }

    fn velocity_mm_s(&self) -> f64 {
        self.omega_rad_s * self.mm_per_rad
    }

    fn place_at_rest(&mut self, position_mm: f64) {
        if position_mm.is_finite() {
            self.theta_rad = position_mm / self.mm_per_rad;
            self.omega_rad_s = 0.0;
            self.current_a = 0.0;
            self.stuck = true;
        }
    }

    /// Current, speed, angle, stuck (1) or sliding (0), the direction of sliding.
    fn state(&self) -> crate::plant::PlantState {
        [
            self.current_a,
            self.omega_rad_s,
            self.theta_rad,
            f64::from(u8::from(self.stuck)),
            self.slide_dir,
        ]
    }

    fn set_state(&mut self, s: crate::plant::PlantState) -> bool {
        if !s.iter().all(|v| v.is_finite()) {
            return false;
        }
        (self.current_a, self.omega_rad_s, self.theta_rad) = (s[0], s[1], s[2]);
        self.stuck = s[3] != 0.0;
        self.slide_dir = if s[4] < 0.0 { -1.0 } else { 1.0 };
        true
    }

    /// The rotor plus load inertia `J` scaled; current, speed and angle carry on.
    fn scale_inertia(&mut self, factor: f64, _dt_s: f64) -> bool {
        if !(factor.is_finite() && factor > 0.0) {
            return false;
        }
        self.params.j_kg_m2 *= factor;
        self.inv_j = 1.0 / self.params.j_kg_m2;
        true
    }
}

/// A PWM H-bridge like the NI 9505: saturates at the supply voltage and realises the
/// command with a finite duty-cycle resolution.
///
/// Applied voltage `= round(clamp(u / supply, -1, 1) * counts) / counts * supply`.
/// The bridge is ideal otherwise (no dead time, no switching ripple: the motor sees
/// the PWM period's average, which is fine at 20 kHz against a 2 ms L/R).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HBridge {
    supply_v: f64,
    counts: u32,
}

impl HBridge {
    /// Duty resolution of the NI 9505 as driven here: a 40 MHz FPGA clock over a
    /// 20 kHz PWM period, 2000 counts from 0 to full scale.
    pub const NI9505_COUNTS: u32 = 2000;

    /// A bridge on `supply_v` (V, > 0) with `counts` (>= 1) duty steps over full scale.
    pub fn new(supply_v: f64, counts: u32) -> Result<Self, ParamError> {
        positive(supply_v, "supply_v")?;
        if counts == 0 {
            return Err(ParamError::NotPositive("counts"));
        }
        Ok(Self { supply_v, counts })
    }

    /// An NI 9505-like bridge on `supply_v` with [`Self::NI9505_COUNTS`] duty steps.
    pub fn ni9505(supply_v: f64) -> Result<Self, ParamError> {
        Self::new(supply_v, Self::NI9505_COUNTS)
    }

    /// A bridge whose resolution is `round(clock_hz / pwm_hz)` counts.
    pub fn from_clock(supply_v: f64, clock_hz: f64, pwm_hz: f64) -> Result<Self, ParamError> {
        positive(clock_hz, "clock_hz")?;
        positive(pwm_hz, "pwm_hz")?;
        let counts = (clock_hz / pwm_hz).round();
        if !(1.0..=f64::from(u32::MAX)).contains(&counts) {
            return Err(ParamError::NotPositive("counts"));
        }
        // In range of u32 by the check above.
        Self::new(supply_v, counts as u32)
    }

    /// Supply (and saturation) voltage, V.
    pub fn supply_v(&self) -> f64 {
        self.supply_v
    }

    /// Duty steps over full scale.
    pub fn counts(&self) -> u32 {
        self.counts
    }

    /// One duty step, V.
    pub fn lsb_v(&self) -> f64 {
        self.supply_v / f64::from(self.counts)
    }

    /// Signed duty in counts, `-counts..=counts`, for command `u_v` (NaN gives 0).
    pub fn duty_counts(&self, u_v: f64) -> i64 {
        if u_v.is_nan() {
            return 0;
        }
        let duty = (u_v / self.supply_v).clamp(-1.0, 1.0);
        // |duty * counts| <= u32::MAX, exactly representable and in range of i64.
        (duty * f64::from(self.counts)).round() as i64
    }

    /// The voltage the bridge actually applies for command `u_v`, V.
    pub fn apply(&self, u_v: f64) -> f64 {
        self.duty_counts(u_v) as f64 / f64::from(self.counts) * self.supply_v
    }
}

impl Default for HBridge {
    /// An NI 9505-like bridge on 24 V with 2000 duty counts.
    fn default() -> Self {
        Self {
            supply_v: 24.0,
            counts: Self::NI9505_COUNTS,
        }
    }
}

/// An incremental encoder read through an up/down counter: the position is floored to
/// a whole count (towards minus infinity, also for negative positions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoder {
    counts_per_mm: f64,
}

impl Encoder {
    /// An encoder with `counts_per_mm` (> 0) counts per mm of axis travel.
    pub fn new(counts_per_mm: f64) -> Result<Self, ParamError> {
        positive(counts_per_mm, "counts_per_mm")?;
        Ok(Self { counts_per_mm })
    }

    /// A `lines_per_rev`-line quadrature encoder (x4 decoding) on the motor shaft of
    /// `params`: `4 * lines * gear_ratio / lead` counts per mm. 2000 lines on
    /// [`DcMotorParams::matching_eq12`] gives 56 000 counts/mm (17.9 nm).
    pub fn on_motor(lines_per_rev: u32, params: &DcMotorParams) -> Result<Self, ParamError> {
        if lines_per_rev == 0 {
            return Err(ParamError::NotPositive("lines_per_rev"));
        }
        positive(params.gear_ratio, "gear_ratio")?;
        positive(params.lead_mm, "lead_mm")?;
        Self::new(4.0 * f64::from(lines_per_rev) * params.gear_ratio / params.lead_mm)
    }

    /// Counts per mm.
    pub fn counts_per_mm(&self) -> f64 {
        self.counts_per_mm
    }

    /// One count, mm.
    pub fn resolution_mm(&self) -> f64 {
        1.0 / self.counts_per_mm
    }

    /// The counter value at `position_mm`: `floor(position_mm * counts_per_mm)`,
    /// saturating at the `i64` range (NaN gives 0).
    pub fn count(&self, position_mm: f64) -> i64 {
        // Float-to-int `as` saturates and maps NaN to 0.
        (position_mm * self.counts_per_mm).floor() as i64
    }

    /// The position the counter reports for a true `position_mm`, mm.
    pub fn read(&self, position_mm: f64) -> f64 {
        self.count(position_mm) as f64 / self.counts_per_mm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{AxisModel, EQ12_DEN as EQ12_DEN_PRINTED, EQ12_NUM};

    const TS: f64 = EQ12_TS_S;

    /// The two stable real poles of Eq. 12 as printed, `(mechanical, electrical)`:
    /// the corrected model's motor poles.
    fn eq12_stable_poles() -> (f64, f64) {
        AxisModel::eq12_corrected()
            .motor_poles()
            .expect("real motor poles")
    }

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    /// The corrected Eq. 12 denominator below z^3: (z - 1)(z - pm)(z - pe).
    fn corrected_den() -> [f64; 3] {
        let (pm, pe) = eq12_stable_poles();
        [-(1.0 + pm + pe), pm + pe + pm * pe, -pm * pe]
    }

    /// y[k+1] = -a0 y[k] - a1 y[k-1] - a2 y[k-2] + b0 u[k] + b1 u[k-1] + b2 u[k-2].
    struct Diff {
        b: [f64; 3],
        a: [f64; 3],
        y: [f64; 3],
        u: [f64; 2],
    }

    impl Diff {
        fn new(b: [f64; 3], a: [f64; 3]) -> Self {
            Self {
                b,
                a,
                y: [0.0; 3],
                u: [0.0; 2],
            }
        }
        fn step(&mut self, u: f64) -> f64 {
            let [b0, b1, b2] = self.b;
            let [a0, a1, a2] = self.a;
            let y = -a0 * self.y[0] - a1 * self.y[1] - a2 * self.y[2]
                + b0 * u
                + b1 * self.u[0]
                + b2 * self.u[1];
            self.y = [y, self.y[0], self.y[1]];
            self.u = [u, self.u[0]];
            y
        }
    }

    /// Exact zero-order-hold numerator of `kv / (s (tm s + 1)(te s + 1))` over
    /// (z - 1)(z - pm)(z - pe), from the sampled analytic unit-step response.
    fn zoh_numerator(m: &MotorModel, den: [f64; 3]) -> [f64; 3] {
        let (tm, te, kv) = (m.tau_mech_s, m.tau_elec_s, m.kv_mm_s_per_v);
        let s = |k: f64| {
            let t = k * TS;
            kv * (t - tm - te + (tm * tm * (-t / tm).exp() - te * te * (-t / te).exp()) / (tm - te))
        };
        let (s1, s2, s3) = (s(1.0), s(2.0), s(3.0));
        let b0 = s1;
        let b1 = s2 + den[0] * s1 - b0;
        let b2 = s3 + den[0] * s2 + den[1] * s1 - b0 - b1;
        [b0, b1, b2]
    }

    /// Deterministic pseudo-random voltages in [-2, 2] V, each held 1..=20 ticks.
    fn prbs(n: usize) -> Vec<f64> {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let v = (next() >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0;
            let hold = 1 + (next() % 20) as usize;
            for _ in 0..hold.min(n - out.len()) {
                out.push(v);
            }
        }
        out
    }

    /// Max |motor - reference| and max |reference| over the input sequence.
    fn compare(motor: &mut DcMotor, reference: &mut Diff, u: &[f64]) -> (f64, f64) {
        let mut err: f64 = 0.0;
        let mut scale: f64 = 0.0;
        for &v in u {
            let x = motor.step(v, TS);
            let y = reference.step(v);
            err = err.max((x - y).abs());
            scale = scale.max(y.abs());
        }
        (err, scale)
    }

    #[test]
    fn eq12_poles_and_derived_time_constants() -> TestResult {
        let (pm, pe) = eq12_stable_poles();
        let [a0, a1, a2] = EQ12_DEN_PRINTED;
        let cubic = |z: f64| ((z + a0) * z + a1) * z + a2;
        println!("p_mech = {pm:.12}, p_elec = {pe:.12}");
        assert!(cubic(pm).abs() < 1e-15 && cubic(pe).abs() < 1e-15);
        assert!((pm - 0.95626).abs() < 5e-6 && (pe - 0.64198).abs() < 5e-6);

        let m = MotorModel::eq12_corrected();
        println!(
            "tau_m = {:.9} s, tau_e = {:.9} s, kv = {:.9} mm/s/V",
            m.tau_mech_s, m.tau_elec_s, m.kv_mm_s_per_v
        );
        let (qm, qe) = m.discrete_poles(TS);
        assert!((qm - pm).abs() < 1e-15 && (qe - pe).abs() < 1e-15);

        // The motor's own characteristic polynomial has exactly these poles and kv.
        let p = DcMotorParams::matching_eq12();
        p.validate()?;
        let lin = p.linear_model().ok_or("complex poles")?;
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        println!(
            "motor: tau_m rel err {:.2e}, tau_e {:.2e}, kv {:.2e}",
            rel(lin.tau_mech_s, m.tau_mech_s),
            rel(lin.tau_elec_s, m.tau_elec_s),
            rel(lin.kv_mm_s_per_v, m.kv_mm_s_per_v)
        );
        assert!(rel(lin.tau_mech_s, m.tau_mech_s) < 1e-12);
        assert!(rel(lin.tau_elec_s, m.tau_elec_s) < 1e-12);
        assert!(rel(lin.kv_mm_s_per_v, m.kv_mm_s_per_v) < 1e-12);
        let (zm, ze) = lin.discrete_poles(TS);
        assert!((zm - pm).abs() < 1e-13 && (ze - pe).abs() < 1e-13);
        Ok(())
    }

    #[test]
    fn eq12_parameters_are_plausible() {
        let p = DcMotorParams::matching_eq12();
        println!("{p:?}");
        println!(
            "L/R = {:.4e} s, mm/rad = {:.6e}, breakaway (default friction) = {:.4} V",
            p.l_h / p.r_ohm,
            p.mm_per_rad(),
            p.with_default_friction().breakaway_voltage()
        );
        assert!((1.0..=3.0).contains(&p.r_ohm));
        assert!((1e-3..=1e-2).contains(&p.l_h));
        assert!((1e-5..=1e-4).contains(&p.j_kg_m2));
        assert!((0.01..=0.1).contains(&p.k_nm_per_a));
        assert!((2.0..=5.0).contains(&p.lead_mm));
        assert!(p.b_nm_s_per_rad >= 0.0 && p.b_nm_s_per_rad < 1e-4);
        // Back-emf damping dominates viscous drag, as in a real servo.
        assert!(p.k_nm_per_a * p.k_nm_per_a / p.r_ohm > 10.0 * p.b_nm_s_per_rad);
        // The closed form is the checked one.
        let checked = DcMotorParams::matching(
            &MotorModel::eq12_corrected(),
            DcMotorParams::EQ12_R_OHM,
            DcMotorParams::EQ12_VISCOUS_RATE_PER_S,
            DcMotorParams::EQ12_LEAD_MM,
            DcMotorParams::EQ12_GEAR_RATIO,
        );
        assert_eq!(checked, Ok(p));
    }

    #[test]
    fn matching_rejects_unphysical_requests() -> TestResult {
        let m = MotorModel::eq12_corrected();
        let beta_max = 1.0 / m.tau_mech_s;
        assert_eq!(
            DcMotorParams::matching(&m, 2.0, beta_max, 2.0, 14.0),
            Err(ParamError::Infeasible)
        );
        assert_eq!(
            DcMotorParams::matching(&m, 0.0, 1.0, 2.0, 14.0),
            Err(ParamError::NotPositive("r_ohm"))
        );
        let swapped = MotorModel {
            tau_mech_s: m.tau_elec_s,
            tau_elec_s: m.tau_mech_s,
            ..m
        };
        assert_eq!(
            DcMotorParams::matching(&swapped, 2.0, 1.0, 2.0, 14.0),
            Err(ParamError::Infeasible)
        );
        // Any feasible choice reproduces the model.
        for (r, beta, lead, gear) in [(1.0, 0.0, 5.0, 1.0), (3.0, 40.0, 4.0, 33.0)] {
            let lin = DcMotorParams::matching(&m, r, beta, lead, gear)?
                .linear_model()
                .ok_or("complex poles")?;
            assert!(((lin.tau_mech_s - m.tau_mech_s) / m.tau_mech_s).abs() < 1e-12);
            assert!(((lin.tau_elec_s - m.tau_elec_s) / m.tau_elec_s).abs() < 1e-12);
            assert!(((lin.kv_mm_s_per_v - m.kv_mm_s_per_v) / m.kv_mm_s_per_v).abs() < 1e-12);
        }
        Ok(())
    }

    #[test]
    fn linear_motor_matches_exact_zoh_of_its_continuous_model() -> TestResult {
        let p = DcMotorParams::matching_eq12();
        let lin = p.linear_model().ok_or("complex poles")?;
        let den = corrected_den();
        let b = zoh_numerator(&lin, den);
        println!("ZOH numerator {b:?} vs printed {EQ12_NUM:?}");

        let mut motor = DcMotor::new(p)?;
        let (err, scale) = compare(&mut motor, &mut Diff::new(b, den), &[1.0; 2000]);
        println!(
            "ZOH step: max err {err:.3e} mm of {scale:.4} mm, rel {:.3e}",
            err / scale
        );
        assert!(err / scale < 1e-9);

        let u = prbs(5000);
        let mut motor = DcMotor::new(p)?;
        let (err, scale) = compare(&mut motor, &mut Diff::new(b, den), &u);
        println!(
            "ZOH prbs: max err {err:.3e} mm of {scale:.4} mm, rel {:.3e}",
            err / scale
        );
        assert!(err / scale < 1e-9);

        // Fewer substeps: still close, RK4's h^4 error visible.
        let mut motor = DcMotor::new(p)?.with_substeps(2);
        let (err2, _) = compare(&mut motor, &mut Diff::new(b, den), &u);
        println!(
            "ZOH prbs, 2 substeps: max err {err2:.3e} mm, rel {:.3e}",
            err2 / scale
        );
        assert!(err2 / scale < 1e-5 && err2 > err);
        Ok(())
    }

    #[test]
    fn linear_motor_matches_corrected_eq12() -> TestResult {
        let p = DcMotorParams::matching_eq12();
        let den = corrected_den();

        // 1 V step for 2 s.
        let mut motor = DcMotor::new(p)?;
        let mut eq12 = Diff::new(EQ12_NUM, den);
        let (err, scale) = compare(&mut motor, &mut eq12, &[1.0; 2000]);
        println!(
            "Eq12 step: max err {err:.3e} mm of {scale:.4} mm, rel {:.3e}",
            err / scale
        );
        // Eq. 12's numerator is printed to 5 significant figures; it differs from the
        // exact ZOH numerator of these poles by up to 0.35 % per coefficient (same
        // sum), which shows as a sub-micrometre lag difference.
        assert!(err < 1e-6 && err / scale < 1e-6);

        // Steady velocity equals kv.
        let kv = MotorModel::eq12_corrected().kv_mm_s_per_v;
        let v = motor.velocity_mm_s();
        println!(
            "steady velocity {v:.12} vs kv {kv:.12}, rel {:.2e}",
            (v - kv) / kv
        );
        assert!(((v - kv) / kv).abs() < 1e-9);
        // Eq. 12's own per-tick velocity at the end agrees too.
        let last = eq12.y[0] - eq12.y[1];
        assert!(((last / TS - kv) / kv).abs() < 1e-9);

        // Pseudo-random voltages.
        let u = prbs(5000);
        let mut motor = DcMotor::new(p)?;
        let (err, scale) = compare(&mut motor, &mut Diff::new(EQ12_NUM, den), &u);
        println!(
            "Eq12 prbs: max err {err:.3e} mm of {scale:.4} mm, rel {:.3e}",
            err / scale
        );
        assert!(err / scale < 2e-5);
        Ok(())
    }

    fn friction_motor() -> Result<DcMotor, ParamError> {
        DcMotor::new(DcMotorParams::matching_eq12().with_default_friction())
    }

    #[test]
    fn below_breakaway_the_rotor_stays_exactly_still() -> TestResult {
        let mut m = friction_motor()?;
        let vb = m.params().breakaway_voltage();
        for u in [0.99 * vb, -0.99 * vb] {
            m.reset();
            for _ in 0..1000 {
                m.step(u, TS);
                assert_eq!(m.velocity_mm_s(), 0.0);
                assert_eq!(m.position_mm(), 0.0);
                assert!(m.is_stuck());
            }
            // The current did settle to u/R, just short of breaking loose.
            assert!((m.current_a() - u / m.params().r_ohm).abs() < 1e-12);
        }
        // A dither alternating sign every tick, peak below breakaway: no motion at all.
        m.reset();
        for k in 0..1000 {
            let u = if k % 2 == 0 { 0.9 * vb } else { -0.9 * vb };
            m.step(u, TS);
            assert_eq!(m.velocity_mm_s(), 0.0);
        }
        assert_eq!(m.position_mm(), 0.0);
        Ok(())
    }

    #[test]
    fn above_breakaway_it_moves_and_reverses_without_chatter() -> TestResult {
        let mut m = friction_motor()?;
        let p = *m.params();
        let vb = p.breakaway_voltage();
        for _ in 0..200 {
            m.step(1.01 * vb, TS);
        }
        let (x1, v1) = (m.position_mm(), m.velocity_mm_s());
        println!(
            "1.01 Vb = {:.5} V for 0.2 s: x {x1:.4e} mm, v {v1:.4e} mm/s",
            1.01 * vb
        );
        assert!(x1 > 0.0 && v1 > 0.0 && !m.is_stuck());

        // Steady sliding speed with Coulomb friction: (Kt u/R - Tc) / (Kt^2/R + b).
        let u = 1.0;
        for _ in 0..1000 {
            m.step(u, TS);
        }
        let k = p.k_nm_per_a;
        let w_ss = (k * u / p.r_ohm - p.coulomb_nm) / (k * k / p.r_ohm + p.b_nm_s_per_rad);
        let v_ss = w_ss * p.mm_per_rad();
        let v = m.velocity_mm_s();
        println!(
            "1 V: v {v:.9} mm/s, predicted {v_ss:.9}, rel {:.2e}",
            (v - v_ss) / v_ss
        );
        assert!(((v - v_ss) / v_ss).abs() < 1e-9);

        // Reverse: it decelerates, stops and runs the other way.
        let mut sign_changes = 0;
        let mut prev = m.velocity_mm_s();
        for _ in 0..1000 {
            m.step(-u, TS);
            let v = m.velocity_mm_s();
            if v * prev < 0.0 {
                sign_changes += 1;
            }
            if v != 0.0 {
                prev = v;
            }
        }
        println!(
            "reversed: v {:.9} mm/s, sign changes {sign_changes}",
            m.velocity_mm_s()
        );
        assert_eq!(sign_changes, 1);
        assert!(((m.velocity_mm_s() + v_ss) / v_ss).abs() < 1e-9);

        // Coast to a stop at 0 V: speed falls monotonically, then is exactly 0 and the
        // rotor sticks; no sign flips tick to tick.
        let mut prev = m.velocity_mm_s();
        let mut stop_tick = None;
        for k in 0..2000 {
            m.step(0.0, TS);
            let v = m.velocity_mm_s();
            assert!(v <= 0.0 && v.abs() <= prev.abs(), "tick {k}: {prev} -> {v}");
            if v == 0.0 && stop_tick.is_none() {
                stop_tick = Some(k);
            }
            if stop_tick.is_some() {
                assert_eq!(v, 0.0);
                assert!(m.is_stuck());
            }
            prev = v;
        }
        let stop = stop_tick.ok_or("never stopped")?;
        println!("coasting from 1 V speed: stuck after {} ticks", stop + 1);

        // A small voltage below breakaway after motion: still stuck, position frozen.
        let x_stop = m.position_mm();
        for _ in 0..500 {
            m.step(0.5 * vb, TS);
            assert_eq!(m.velocity_mm_s(), 0.0);
        }
        assert_eq!(m.position_mm(), x_stop);
        Ok(())
    }

    #[test]
    fn hbridge_quantises_and_saturates() -> TestResult {
        let hb = HBridge::ni9505(12.0)?;
        let lsb = hb.lsb_v();
        assert_eq!(lsb, 0.006);
        assert_eq!(hb.apply(1.0), 167.0 / 2000.0 * 12.0); // 166.67 counts -> 167
        assert_eq!(hb.apply(0.0029), 0.0); // 0.483 counts -> 0
        assert_eq!(hb.apply(0.0031), lsb); // 0.517 counts -> 1
        assert_eq!(hb.apply(-0.0031), -lsb);
        assert_eq!(hb.apply(12.0), 12.0);
        assert_eq!(hb.apply(30.0), 12.0);
        assert_eq!(hb.apply(-1e9), -12.0);
        assert_eq!(hb.apply(f64::INFINITY), 12.0);
        assert_eq!(hb.apply(f64::NAN), 0.0);
        assert_eq!(hb.duty_counts(-100.0), -2000);
        let mut worst: f64 = 0.0;
        for k in -13_000..=13_000 {
            let u = f64::from(k) * 1e-3 + 1.234_567e-5;
            let a = hb.apply(u);
            let n = a / lsb;
            assert!((n - n.round()).abs() < 1e-9, "{u} -> {a}");
            assert!(a.abs() <= 12.0);
            if u.abs() <= 12.0 {
                worst = worst.max((a - u).abs());
            }
        }
        println!("HBridge 12 V: lsb {lsb} V, worst in-range error {worst:.6} V");
        assert!(worst <= 0.5 * lsb + 1e-12);
        let fpga = HBridge::from_clock(24.0, 40e6, 20e3)?;
        assert_eq!(fpga, HBridge::default());
        assert!(HBridge::new(0.0, 2000).is_err() && HBridge::new(12.0, 0).is_err());
        Ok(())
    }

    #[test]
    fn encoder_floors_to_whole_counts() -> TestResult {
        let enc = Encoder::on_motor(2000, &DcMotorParams::matching_eq12())?;
        assert_eq!(enc.counts_per_mm(), 56_000.0);
        let q = enc.resolution_mm();
        assert_eq!(enc.count(0.0), 0);
        assert_eq!(enc.count(0.5 * q), 0);
        assert_eq!(enc.count(-0.5 * q), -1);
        assert_eq!(enc.count(-1e-12), -1);
        assert_eq!(enc.count(-1.5 * q), -2);
        assert_eq!(enc.count(f64::NAN), 0);
        let mut worst: f64 = 0.0;
        for k in -20_000..=20_000 {
            let x = f64::from(k) * 1.37e-5 + 3.1e-7;
            let r = enc.read(x);
            let e = x - r;
            assert!((0.0..q).contains(&e), "{x} -> {r}");
            assert!(r <= x);
            worst = worst.max(e);
        }
        println!(
            "Encoder: {} counts/mm, q {q:.4e} mm, worst error {worst:.4e} mm",
            enc.counts_per_mm()
        );
        assert!(Encoder::new(0.0).is_err());
        Ok(())
    }

    #[test]
    fn degenerate_ticks_and_inputs_are_harmless() -> TestResult {
        let mut m = DcMotor::new(DcMotorParams::matching_eq12())?;
        for _ in 0..10 {
            m.step(1.0, TS);
        }
        let snapshot = m.clone();
        m.step(5.0, 0.0);
        m.step(5.0, -1.0);
        m.step(5.0, f64::NAN);
        assert_eq!(m, snapshot);
        let mut z = snapshot.clone();
        m.step(f64::NAN, TS);
        z.step(0.0, TS);
        assert_eq!(m, z);
        let bad = DcMotorParams {
            l_h: 0.0,
            ..DcMotorParams::matching_eq12()
        };
        assert_eq!(DcMotor::new(bad), Err(ParamError::NotPositive("l_h")));
        let bad = DcMotorParams {
            static_nm: 0.0,
            coulomb_nm: 1e-3,
            ..DcMotorParams::matching_eq12()
        };
        assert_eq!(DcMotor::new(bad), Err(ParamError::StaticBelowCoulomb));
        // The trait is object safe and Send.
        let boxed: Box<dyn AxisPlant> = Box::new(friction_motor()?);
        let send: &dyn Send = &boxed;
        let _ = send;
        Ok(())
    }
}
