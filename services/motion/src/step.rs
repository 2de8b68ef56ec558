//! The paper's step-response simulations (Fig. 27-29), in process: the motion
//! process's own servo loop ([`ServoLoop`]) on a stage that is the plant alone
//! ([`StepStage`]) at a 1 ms tick, a unit step of the reference at t = 0 from
//! rest, the delay in the feedback path only (a measurement of the plant's
//! output every tick, d = tau / Ts ticks late), and the metrics taken on the
//! undelayed plant output.
//!
//! The paper's loops compare the reference now with the delayed measurement;
//! the servo loop compares the command at the exposure with it (its
//! time-consistent error) and drives nothing before its first measurement. For
//! a step the two agree once the measurement of the step's own time arrives;
//! before that the paper's loop acts on the reference minus a measured 0 (the
//! stage at rest). The servo loop gives exactly that when it starts d ticks
//! before the step with the step already commanded: no measurement reaches it
//! in those ticks, so it drives 0 V and the plant stays at rest, and the
//! measurements of those ticks (position 0, command the step) then arrive as
//! the paper's first d. Without a delay the measurement is of the tick itself,
//! which the servo loop reads from its encoders: the undelayed loop runs on
//! encoder feedback.
//!
//! Also the modified-Smith-predictor study: a step disturbance added to the
//! fed-back measurement, optionally with the plant's gain off the controller's
//! model, and an online estimator that gives the predictor new models as it
//! runs (adopted, or refused, by the servo loop as in the motion process).

use pixelstage_interfaces::launch::{FeedbackKind, Launch, PiFormKind};
use pixelstage_interfaces::msg::{Measurement, Stamp, Status};

use crate::model::AxisModel;
use crate::plant::Tf3;
use crate::servo::{Desired, ServoLoop};
use crate::stage_io::{Sample, StageIo};

/// Which controller closes the loop: the launch file's kinds, one type for the
/// motion process and these simulations. `Dual` needs encoders besides the
/// vision measurements, which these simulations do not model: it closes the loop
/// like `Pi` here, and the `step` command refuses it.
pub use pixelstage_interfaces::launch::ControllerKind;

/// A source of plant models for the modified Smith predictor: it observes the
/// aligned input and delayed measured output of each tick and may return a new
/// model.
pub trait ModelEstimator {
    /// One tick's drive command `u` (V) and the measured output `y` (mm) of the same
    /// tick (both as they reach the estimator, i.e. `d` ticks late).
    fn observe(&mut self, u: f64, y: f64) -> Option<AxisModel>;
}

/// One step experiment.
#[derive(Debug, Clone)]
pub struct StepConfig {
    /// Controller.
    pub controller: ControllerKind,
    /// Proportional gain, V per mm.
    pub p: f64,
    /// Integral time, minutes (LabVIEW form, as Table 2's I).
    pub i_min: f64,
    /// Feedback delay, ticks.
    pub delay_ticks: usize,
    /// The plant.
    pub plant: AxisModel,
    /// The Smith predictor's (initial) model.
    pub model: AxisModel,
    /// Run length, ticks.
    pub ticks: usize,
    /// Tick, s.
    pub tick_s: f64,
    /// Step of the reference, mm (the paper: a unit step).
    pub step_mm: f64,
    /// Drive limit, V (infinite: the paper's linear simulations).
    pub drive_limit_v: f64,
    /// A step added to the fed-back measurement: (tick it starts, size in mm).
    pub disturbance: Option<(usize, f64)>,
    /// The tick the disturbance is taken away again (a pulse: two events), if any.
    pub disturbance_end: Option<usize>,
    /// Gaussian noise added to the fed-back measurement from a tick on: (tick,
    /// standard deviation in mm, seed). The paper's Fig. 31 injects noise after
    /// 2.5 s.
    pub feedback_noise: Option<(usize, f64, u64)>,
}

impl StepConfig {
    /// The paper's setting for `controller` with gains `p`, `i_min` and a delay of
    /// `delay_ticks`: corrected Eq. 12 as plant and model, unit step, no limit.
    pub fn paper(controller: ControllerKind, p: f64, i_min: f64, delay_ticks: usize) -> Self {
        Self {
            controller,
            p,
            i_min,
            delay_ticks,
            plant: AxisModel::eq12_corrected(),
            model: AxisModel::eq12_corrected(),
            ticks: 5000,
            tick_s: 1e-3,
            step_mm: 1.0,
            drive_limit_v: f64::INFINITY,
            disturbance: None,
            disturbance_end: None,
            feedback_noise: None,
        }
    }

    /// The motion section of a launch file that makes the servo loop this
    /// experiment's controller: the gains and limit, vision feedback with the
    /// delay (encoder feedback without one), no feed-forward or observer, and a
    /// watchdog that neither refuses nor outlives the delayed measurements.
    fn launch(&self) -> Launch {
        let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml")
            .expect("the built-in launch file parses");
        let tick_ms = self.tick_s * 1e3;
        l.run.tick_us = (self.tick_s * 1e6).round() as u64;
        l.vision.tau_ms = self.delay_ticks as f64 * tick_ms;
        let m = &mut l.motion;
        m.controller = match self.controller {
            ControllerKind::Dual => ControllerKind::Pi,
            k => k,
        };
        m.kp = self.p;
        m.ti_min = self.i_min;
        m.pi_form = PiFormKind::Labview;
        m.drive_limit_v = self.drive_limit_v;
        m.feedforward = false;
        m.dob_hz = 0.0;
        m.feedback = if self.delay_ticks == 0 {
            FeedbackKind::Encoder
        } else {
            FeedbackKind::Vision
        };
        m.watchdog_age_ms = (self.delay_ticks + 1) as f64 * tick_ms;
        m.watchdog_max_err_um = f64::INFINITY;
        m.watchdog_predict_ms = (self.ticks + self.delay_ticks + 1) as f64 * tick_ms;
        l
    }
}

/// The stage of a step experiment: the plant alone, driven exactly (no
/// H-bridge, encoder quantisation or machine errors) and read as the plant's
/// output plus the experiment's feedback disturbance; axis y is not moved.
#[derive(Debug, Clone)]
pub struct StepStage {
    /// The plant of axis x.
    pub plant: Tf3,
    /// Added to what axis x reads, mm (the disturbance on the fed-back signal).
    pub offset_mm: f64,
    tick_ns: u64,
}

impl StageIo for StepStage {
    fn sense(&mut self, tick: u64) -> Sample {
        Sample {
            t_ns: tick * self.tick_ns,
            axes_um: [(self.plant.output() + self.offset_mm) * 1e3, 0.0],
        }
    }

    fn drive(&mut self, u_v: [f64; 2]) -> [f64; 2] {
        self.plant.step(u_v[0]);
        [u_v[0], 0.0]
    }
}

/// The recorded response.
#[derive(Debug, Clone, Default)]
pub struct StepResponse {
    /// Undelayed plant output each tick (before the tick's command acts), mm.
    pub y: Vec<f64>,
    /// Drive command each tick, V.
    pub u: Vec<f64>,
    /// What the controller took as the output each tick (delayed measurement, or the
    /// Smith prediction), mm.
    pub feedback: Vec<f64>,
    /// Models the predictor adopted: (tick, velocity gain of the model, mm/s/V).
    pub adoptions: Vec<(usize, f64)>,
    /// Models the servo loop refused as implausible.
    pub refused: usize,
}

/// Run one experiment on the servo loop. `estimator` feeds the modified Smith
/// predictor (ignored for the other controllers).
pub fn simulate(c: &StepConfig, mut estimator: Option<&mut dyn ModelEstimator>) -> StepResponse {
    let (n, d) = (c.ticks, c.delay_ticks);
    let l = c.launch();
    let stage = StepStage {
        plant: c.plant.into(),
        offset_mm: 0.0,
        tick_ns: l.tick_ns(),
    };
    let mut servo = ServoLoop::with_stage(&l, stage);
    servo.control[0].model.set_model(c.model, 0);
    let step = Desired {
        x_um: c.step_mm * 1e3,
        ..Desired::default()
    };
    // The d ticks before the step (see the module's text): nothing measured yet,
    // so the loop drives 0 V and the plant stays at rest.
    for k in 0..d as u64 {
        servo.tick(k, &step);
    }
    let mut r = StepResponse {
        y: Vec::with_capacity(n),
        u: Vec::with_capacity(n),
        feedback: Vec::with_capacity(n),
        ..StepResponse::default()
    };
    // The fed-back signal (plant output plus any disturbance) of every tick since
    // the loop started, the d ticks before the step at rest.
    let mut fed = vec![0.0; d];
    fed.reserve(n);
    let mut version = 0;
    for k in 0..n {
        let tick = (k + d) as u64;
        let y = servo.stage.plant.output();
        let mut dist = match c.disturbance {
            Some((at, size)) if k >= at && c.disturbance_end.is_none_or(|end| k < end) => size,
            _ => 0.0,
        };
        if let Some((at, sd, seed)) = c.feedback_noise {
            if k >= at {
                dist += sd * gaussian(seed, k as u64);
            }
        }
        fed.push(y + dist);
        servo.stage.offset_mm = dist;
        if d > 0 {
            // The measurement exposed d ticks ago, released now.
            let exposed = tick - d as u64;
            servo.accept(&measurement(fed[k], exposed * l.tick_ns()), tick);
        }
        // A model identified from what has reached the estimator is adopted
        // before the tick, as the motion process does: the predictor's output now
        // is its state's, and the new coefficients move it from this tick on.
        // Without a delay the tick's own drive is what goes with its measurement,
        // so the estimator sees the two after the tick.
        let msp = c.controller == ControllerKind::Msp;
        if msp && d > 0 && k >= d {
            let u_then = r.u[k - d];
            offer(
                &mut servo,
                estimator.as_deref_mut(),
                (u_then, fed[k], k),
                c.tick_s,
                &mut r,
                &mut version,
            );
        }
        let out = servo.tick(tick, &step);
        let u = out.u[0];
        if msp && d == 0 {
            offer(
                &mut servo,
                estimator.as_deref_mut(),
                (u, fed[k], k),
                c.tick_s,
                &mut r,
                &mut version,
            );
        }
        r.y.push(y);
        r.u.push(u);
        r.feedback.push((out.cmd[0] - out.ctrl_err[0]) * 1e-3);
    }
    r
}

/// Give the estimator tick `k`'s drive `u` and measurement `y`; a model it returns
/// is offered to the servo loop, which adopts it or refuses it.
fn offer(
    servo: &mut ServoLoop<StepStage>,
    estimator: Option<&mut (dyn ModelEstimator + '_)>,
    (u, y, k): (f64, f64, usize),
    tick_s: f64,
    r: &mut StepResponse,
    version: &mut u64,
) {
    let Some(m) = estimator.and_then(|e| e.observe(u, y)) else {
        return;
    };
    *version += 1;
    if servo.adopt_model(0, m, *version).is_ok() {
        let [c0, c1] = m.velocity_denominator();
        r.adoptions
            .push((k, m.num_at_one() / (1.0 + c0 + c1) / tick_s));
    } else {
        r.refused += 1;
    }
}

/// A good measurement of axis x at `pos_mm`, exposed at `t_ns`.
fn measurement(pos_mm: f64, t_ns: u64) -> Measurement {
    Measurement {
        stamp: Stamp {
            t_ns,
            ..Stamp::default()
        },
        release_ns: t_ns,
        pos_x_um: pos_mm * 1e3,
        pos_y_um: 0.0,
        status: Status::Ok.code(),
        ..Measurement::default()
    }
}

/// Step-response metrics of `y` (sampled every `tick_s`) towards `target` from 0.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StepMetrics {
    /// 10-90 % rise time, s (NaN if never reached).
    pub rise_s: f64,
    /// First time after which the output stays within 2 % of the target, s.
    pub settling_2pct_s: f64,
    /// The same for 5 %.
    pub settling_5pct_s: f64,
    /// Peak beyond the target, % of the step (0 if none).
    pub overshoot_pct: f64,
    /// |final - target|, % of the step, the final value the mean of the last 5 %.
    pub steady_state_error_pct: f64,
    /// Times the output crosses the target (an oscillation crosses it repeatedly).
    pub crossings: u32,
    /// Bounded and settled by the end of the run.
    pub stable: bool,
}

impl StepMetrics {
    /// Measure `y` between `from` and its end, relative to a move from `start` to
    /// `target` (for a disturbance response: the levels before and after).
    pub fn measure(y: &[f64], tick_s: f64, start: f64, target: f64) -> Self {
        let step = target - start;
        let rel = |v: f64| (v - start) / step;
        let n = y.len();
        let first = |frac: f64| y.iter().position(|&v| rel(v) >= frac);
        let rise_s = match (first(0.1), first(0.9)) {
            (Some(a), Some(b)) => (b - a) as f64 * tick_s,
            _ => f64::NAN,
        };
        let settle = |band: f64| match y.iter().rposition(|&v| (rel(v) - 1.0).abs() > band) {
            None => 0.0,
            Some(k) if k + 1 < n => (k + 1) as f64 * tick_s,
            Some(_) => f64::NAN,
        };
        let peak = y.iter().map(|&v| rel(v)).fold(f64::MIN, f64::max);
        let tail = &y[n - (n / 20).max(1)..];
        let fin = tail.iter().sum::<f64>() / tail.len() as f64;
        let sse = (rel(fin) - 1.0).abs() * 100.0;
        // Stable: finite, and over the last fifth the output varies little (2 % of
        // the step) and not much more than over the fifth before (a growing
        // oscillation grows by far more), or less than 0.2 % at all (the slow tail
        // of a long integral time): it has come to rest, wherever a disturbance left
        // it.
        let range = |s: &[f64]| {
            let (lo, hi) = s.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &v| {
                (lo.min(rel(v)), hi.max(rel(v)))
            });
            hi - lo
        };
        let (a, b) = (&y[3 * n / 5..4 * n / 5], &y[4 * n / 5..]);
        let finite = y.iter().all(|v| v.is_finite());
        let (ra, rb) = (range(a), range(b));
        let stable = finite && (rb < 0.002 || (rb < 0.02 && rb <= 1.25 * ra));
        let crossings = y
            .windows(2)
            .filter(|w| (rel(w[0]) - 1.0).signum() != (rel(w[1]) - 1.0).signum())
            .count() as u32;
        Self {
            rise_s,
            crossings,
            settling_2pct_s: settle(0.02),
            settling_5pct_s: settle(0.05),
            overshoot_pct: ((peak - 1.0) * 100.0).max(0.0),
            steady_state_error_pct: sse,
            stable,
        }
    }
}

/// A standard normal value that depends on `seed` and `k` alone (SplitMix64
/// hashes, Box-Muller): the same noise on every run and every machine.
fn gaussian(seed: u64, k: u64) -> f64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let a = mix(seed ^ k.wrapping_mul(2));
    let b = mix(a ^ k.wrapping_mul(2).wrapping_add(1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// How a rise time is read off a step response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum RiseDef {
    /// From 10 % to 90 % of the reference level.
    TenToNinety,
    /// From 5 % to 95 %.
    FiveToNinetyFive,
    /// From the time origin to the first time the output reaches 100 %.
    OriginToHundred,
}

/// What the bands and percentages are relative to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LevelDef {
    /// The commanded step (1 for a unit step).
    Target,
    /// The response's own final value (the mean of its last 5 %).
    Final,
}

/// Where times are counted from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum OriginDef {
    /// The step of the reference (t = 0).
    Step,
    /// The end of the feedback delay (t = tau): when the loop first sees the move.
    DelayEnd,
}

/// One complete definition of rise and settling time: every choice a table of
/// step-response figures leaves to its reader.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TimingDef {
    pub rise: RiseDef,
    /// Settling band, fraction of the step (0.02: 2 %).
    pub band: f64,
    pub level: LevelDef,
    pub origin: OriginDef,
}

impl TimingDef {
    /// Every combination: three rise definitions, 2 % and 5 % bands, two levels,
    /// two origins.
    pub fn all() -> Vec<TimingDef> {
        let mut v = Vec::new();
        for rise in [
            RiseDef::TenToNinety,
            RiseDef::FiveToNinetyFive,
            RiseDef::OriginToHundred,
        ] {
            for band in [0.02, 0.05] {
                for level in [LevelDef::Target, LevelDef::Final] {
                    for origin in [OriginDef::Step, OriginDef::DelayEnd] {
                        v.push(TimingDef {
                            rise,
                            band,
                            level,
                            origin,
                        });
                    }
                }
            }
        }
        v
    }

    /// A short name, e.g. "10-90 %, 2 % band of the target, from the step".
    pub fn name(&self) -> String {
        let rise = match self.rise {
            RiseDef::TenToNinety => "rise 10-90 %",
            RiseDef::FiveToNinetyFive => "rise 5-95 %",
            RiseDef::OriginToHundred => "rise to 100 %",
        };
        let level = match self.level {
            LevelDef::Target => "target",
            LevelDef::Final => "final value",
        };
        let origin = match self.origin {
            OriginDef::Step => "from the step",
            OriginDef::DelayEnd => "from the end of the delay",
        };
        format!(
            "{rise}, {:.0} % band, of the {level}, {origin}",
            self.band * 100.0
        )
    }

    /// Rise and settling time of the unit-step response `y` (from 0, sampled every
    /// `tick_s`, the feedback delayed by `delay_s`), s; NaN where the response
    /// never gets there.
    pub fn measure(&self, y: &[f64], tick_s: f64, delay_s: f64) -> (f64, f64) {
        let n = y.len();
        if n == 0 {
            return (f64::NAN, f64::NAN);
        }
        let level = match self.level {
            LevelDef::Target => 1.0,
            LevelDef::Final => {
                let tail = &y[n - (n / 20).max(1)..];
                tail.iter().sum::<f64>() / tail.len() as f64
            }
        };
        let origin = match self.origin {
            OriginDef::Step => 0.0,
            OriginDef::DelayEnd => delay_s,
        };
        let first = |frac: f64| {
            y.iter()
                .position(|&v| v >= frac * level)
                .map(|k| k as f64 * tick_s)
        };
        let rise = match self.rise {
            RiseDef::TenToNinety => first(0.9).zip(first(0.1)).map(|(b, a)| b - a),
            RiseDef::FiveToNinetyFive => first(0.95).zip(first(0.05)).map(|(b, a)| b - a),
            RiseDef::OriginToHundred => first(1.0).map(|t| t - origin),
        };
        let settle = match y
            .iter()
            .rposition(|&v| ((v - level) / level).abs() > self.band)
        {
            None => Some(0.0),
            Some(k) if k + 1 < n => Some((k + 1) as f64 * tick_s - origin),
            Some(_) => None,
        };
        (rise.unwrap_or(f64::NAN), settle.unwrap_or(f64::NAN))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{Pi, SmithModel};

    #[test]
    fn a_disturbance_pulse_and_feedback_noise_reach_the_fed_back_signal_only_when_asked() {
        let mut c = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        c.ticks = 4000;
        c.disturbance = Some((1500, 0.05));
        c.disturbance_end = Some(2500);
        let r = simulate(&c, None);
        // Moved by the disturbance (the other way), and back after it ends.
        assert!((r.y[2400] - (1.0 - 0.05)).abs() < 0.006, "{}", r.y[2400]);
        assert!((r.y[3900] - 1.0).abs() < 0.006, "{}", r.y[3900]);
        assert!(r.y[1499] > 0.99 && r.y[2499] < 0.96);
        // Noise from a tick on: the same each run, none before.
        let mut n = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        n.ticks = 3000;
        n.feedback_noise = Some((2000, 1e-3, 7));
        let (a, b) = (simulate(&n, None), simulate(&n, None));
        assert_eq!(a.feedback, b.feedback);
        let clean = simulate(
            &StepConfig {
                feedback_noise: None,
                ..n.clone()
            },
            None,
        );
        assert_eq!(a.y[..2050], clean.y[..2050]);
        assert_ne!(a.y[2200..], clean.y[2200..]);
        let g: Vec<f64> = (0..20_000).map(|k| gaussian(3, k)).collect();
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        let var = g.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / g.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }

    #[test]
    fn each_timing_definition_reads_its_own_rise_and_settling() {
        // A first-order response 1 - exp(-t / 0.1) at 1 ms, settling at 1.02.
        let y: Vec<f64> = (0..3000)
            .map(|k| 1.02 * (1.0 - (-(k as f64) * 1e-3 / 0.1).exp()))
            .collect();
        let def = |rise, band, level, origin| TimingDef {
            rise,
            band,
            level,
            origin,
        };
        let (r, s) = def(RiseDef::TenToNinety, 0.02, LevelDef::Final, OriginDef::Step)
            .measure(&y, 1e-3, 0.1);
        // ln(9) tau and ln(50) tau for a first-order response.
        assert!(
            (r - 0.2197).abs() < 2e-3 && (s - 0.3912).abs() < 2e-3,
            "{r} {s}"
        );
        let (_, s_from_delay) = def(
            RiseDef::TenToNinety,
            0.02,
            LevelDef::Final,
            OriginDef::DelayEnd,
        )
        .measure(&y, 1e-3, 0.1);
        assert!((s - s_from_delay - 0.1).abs() < 1e-9);
        // Of the target 1, the 2 % band is entered when y first passes 0.98.
        let (r, s) = def(
            RiseDef::OriginToHundred,
            0.02,
            LevelDef::Target,
            OriginDef::Step,
        )
        .measure(&y, 1e-3, 0.1);
        let t98 = -0.1 * (1.0 - 0.98 / 1.02f64).ln();
        let t100 = -0.1 * (1.0 - 1.0 / 1.02f64).ln();
        assert!((s - t98).abs() < 2e-3 && (r - t100).abs() < 2e-3, "{r} {s}");
        let (r, _) = def(
            RiseDef::FiveToNinetyFive,
            0.05,
            LevelDef::Final,
            OriginDef::Step,
        )
        .measure(&y, 1e-3, 0.1);
        assert!((r - 0.1 * 19f64.ln()).abs() < 2e-3, "{r}");
        // Never settled: NaN.
        let ramp: Vec<f64> = (0..100).map(|k| k as f64 * 0.05).collect();
        assert!(def(
            RiseDef::TenToNinety,
            0.02,
            LevelDef::Target,
            OriginDef::Step
        )
        .measure(&ramp, 1e-3, 0.0)
        .1
        .is_nan());
        assert_eq!(TimingDef::all().len(), 24);
    }

    /// The paper's loop written out by hand (as these simulations were before they
    /// ran on the servo loop): the error is the reference now minus the delayed
    /// measurement (0 before the first), or the Smith prediction from it.
    fn paper_loop(c: &StepConfig, mut est: Option<&mut dyn ModelEstimator>) -> Vec<f64> {
        let d = c.delay_ticks;
        let mut plant = Tf3::from(c.plant);
        let mut pi = Pi::labview(c.p, c.i_min, c.drive_limit_v);
        let mut sm = SmithModel::new(c.model.into(), d + 2);
        let (mut fed, mut u_hist, mut y) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..c.ticks {
            let dist = c
                .disturbance
                .map_or(0.0, |(at, v)| if k >= at { v } else { 0.0 });
            fed.push(plant.output() + dist);
            let (y_meas, k_meas) = if k >= d {
                (fed[k - d], k - d)
            } else {
                (0.0, 0)
            };
            let fb = match c.controller {
                ControllerKind::Smith | ControllerKind::Msp if k >= d => {
                    sm.predict(y_meas, k_meas as u64)
                }
                ControllerKind::Smith | ControllerKind::Msp => sm.output(),
                _ => y_meas,
            };
            let u = pi.update(c.step_mm - fb, c.tick_s, 0.0);
            if c.controller == ControllerKind::Msp && k >= d {
                if let Some(m) = est
                    .as_deref_mut()
                    .and_then(|e| e.observe(if d == 0 { u } else { u_hist[k - d] }, y_meas))
                {
                    sm.set_model(m, sm.version + 1);
                }
            }
            y.push(plant.output());
            u_hist.push(u);
            plant.step(u);
            sm.step(u);
        }
        y
    }

    /// A crude estimator for the comparison: it keeps what it is given, and on its
    /// 1000th observation proposes the plant's true model (1.3 times the nominal
    /// gain), then nothing.
    struct Oracle(Vec<(f64, f64)>, AxisModel);

    fn oracle(m: AxisModel) -> Oracle {
        Oracle(Vec::new(), m)
    }

    impl ModelEstimator for Oracle {
        fn observe(&mut self, u: f64, y: f64) -> Option<AxisModel> {
            self.0.push((u, y));
            (self.0.len() == 1000).then_some(self.1)
        }
    }

    #[test]
    fn the_servo_loop_closes_the_papers_loop_to_rounding() {
        let truth = AxisModel::eq12_corrected().with_gain(1.3);
        for (kind, p, d) in [
            (ControllerKind::Pi, 4.2, 100),
            (ControllerKind::Pi, 16.0, 1),
            (ControllerKind::Pi, 4.2, 0),
            (ControllerKind::Smith, 16.0, 100),
            (ControllerKind::Smith, 14.0, 300),
            (ControllerKind::Smith, 16.0, 0),
            (ControllerKind::Msp, 16.0, 100),
            (ControllerKind::Msp, 16.0, 1),
            (ControllerKind::Msp, 16.0, 0),
        ] {
            let mut c = StepConfig::paper(kind, p, 0.5, d);
            c.ticks = 3000;
            c.plant = truth;
            c.drive_limit_v = 12.0;
            c.disturbance = Some((2000, 0.05));
            let (mut seen_paper, mut seen_loop) = (oracle(truth), oracle(truth));
            let want = paper_loop(&c, Some(&mut seen_paper));
            let got = simulate(&c, Some(&mut seen_loop));
            // The estimator saw the same drive and measurement, tick by tick.
            assert_eq!(seen_paper.0.len(), seen_loop.0.len(), "{kind:?} d={d}");
            for (a, b) in seen_paper.0.iter().zip(&seen_loop.0) {
                assert!(
                    (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-9,
                    "{a:?} {b:?}"
                );
            }
            let worst = want
                .iter()
                .zip(&got.y)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "{kind:?} P={p} d={d}: {worst:e} mm");
            let adopted = got.adoptions.len();
            assert_eq!(
                adopted,
                usize::from(kind == ControllerKind::Msp),
                "{kind:?}"
            );
        }
    }

    #[test]
    fn an_implausible_model_is_refused_by_the_servo_loop_and_changes_nothing() {
        let c = StepConfig::paper(ControllerKind::Msp, 16.0, 0.5, 100);
        let bad = AxisModel::eq12_corrected().with_gain(-1.0);
        let refused = simulate(&c, Some(&mut oracle(bad)));
        assert_eq!((refused.adoptions.len(), refused.refused), (0, 1));
        assert_eq!(refused.y, simulate(&c, None).y);
    }

    fn metrics(c: &StepConfig) -> StepMetrics {
        let r = simulate(c, None);
        StepMetrics::measure(&r.y, c.tick_s, 0.0, c.step_mm)
    }

    #[test]
    fn metrics_of_a_first_order_response_are_its_closed_forms() {
        // y = 1 - exp(-t / T), T = 0.1 s: rise 10-90 % = T ln 9, 2 % settling T ln 50.
        let t = 0.1;
        let y: Vec<f64> = (0..5000)
            .map(|k| 1.0 - (-(k as f64) * 1e-3 / t).exp())
            .collect();
        let m = StepMetrics::measure(&y, 1e-3, 0.0, 1.0);
        assert!((m.rise_s - t * 9f64.ln()).abs() < 2e-3, "{}", m.rise_s);
        assert!((m.settling_2pct_s - t * 50f64.ln()).abs() < 2e-3);
        assert!((m.settling_5pct_s - t * 20f64.ln()).abs() < 2e-3);
        assert_eq!(m.overshoot_pct, 0.0);
        assert!(m.stable);
    }

    #[test]
    fn smith_predictor_with_a_perfect_model_is_the_undelayed_loop_delayed() {
        // With a perfect model the Smith loop's output is the delay-free loop's
        // output; only the measurement is late.
        let smith = simulate(
            &StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100),
            None,
        );
        let free = simulate(&StepConfig::paper(ControllerKind::Pi, 16.0, 0.5, 0), None);
        for (a, b) in smith.y.iter().zip(&free.y) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn pi_with_the_smith_gains_oscillates_at_100_ms() {
        // Fig. 29: the PI with P = 16 and the 100 ms delay rings about the target,
        // far beyond the 5 % overshoot rule; with its own gains it does not.
        let m = metrics(&StepConfig::paper(ControllerKind::Pi, 16.0, 0.5, 100));
        assert!(m.overshoot_pct > 20.0 && m.crossings >= 4, "{m:?}");
        let ok = metrics(&StepConfig::paper(ControllerKind::Pi, 4.2, 0.5, 100));
        assert!(ok.stable && ok.overshoot_pct < 5.0, "{ok:?}");
        // Twice that gain and the loop diverges.
        let bad = metrics(&StepConfig::paper(ControllerKind::Pi, 32.0, 0.5, 100));
        assert!(!bad.stable, "{bad:?}");
    }

    #[test]
    fn printed_plant_is_reported_unstable() {
        let mut c = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        c.plant = AxisModel::eq12_printed();
        c.model = AxisModel::eq12_printed();
        assert!(!metrics(&c).stable);
    }

    #[test]
    fn a_feedback_disturbance_moves_the_output_by_its_size_the_other_way() {
        let mut c = StepConfig::paper(ControllerKind::Smith, 16.0, 0.5, 100);
        c.ticks = 8000;
        c.disturbance = Some((3000, 0.05));
        let r = simulate(&c, None);
        let end = *r.y.last().unwrap();
        // Within the integral's slow tail (Ti = 30 s leaves ~0.4 % of the step).
        assert!((end - 0.95).abs() < 6e-3, "{end}");
        assert!(r.y[2999] > 0.99, "{}", r.y[2999]);
    }
}
