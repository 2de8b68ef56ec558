//! A test signal added to the drive commands, for identifying the plant from a
//! recorded run (`pixelstage identify`, the paper's Fig. 13): a voltage step, a
//! linear chirp or a pseudo-random binary sequence, on both axes from
//! `[motion] excitation_start_s` on. The servo loop adds it to what its controller
//! asks for, inside the drive's limit; the trace records the sum (`u_x_v`,
//! `u_y_v`), which is what an identification needs.
//!
//! Each value is a function of the tick alone (the PRBS's shift register is
//! stepped forward from where it was, or again from its seed when a restarted loop
//! asks for an earlier tick), so a lockstep run stays byte-identical.

use pixelstage_interfaces::launch::{ExcitationKind, MotionSection};

/// Seeds of the two axes' shift registers (any non-zero 15-bit values; different,
/// so that the axes' sequences are not the same).
const SEEDS: [u16; 2] = [0x4A5B, 0x1C3D];

/// The excitation of one run.
#[derive(Debug, Clone)]
pub struct Excitation {
    kind: ExcitationKind,
    amp_v: f64,
    start_tick: u64,
    tick_s: f64,
    f0_hz: f64,
    f1_hz: f64,
    sweep_s: f64,
    bit_ticks: u64,
    /// Each axis's register and the bit it holds.
    prbs: [(u16, u64); 2],
}

/// One step of the maximal-length 15-bit register `x^15 + x^14 + 1`.
fn lfsr_step(s: u16) -> u16 {
    let bit = ((s >> 14) ^ (s >> 13)) & 1;
    ((s << 1) | bit) & 0x7FFF
}

impl Excitation {
    /// The excitation `[motion]` asks for, at servo ticks of `tick_s`.
    pub fn from_motion(m: &MotionSection, tick_s: f64) -> Self {
        Self {
            kind: m.excitation,
            amp_v: m.excitation_v,
            start_tick: (m.excitation_start_s / tick_s).round() as u64,
            tick_s,
            f0_hz: m.excitation_f0_hz,
            f1_hz: m.excitation_f1_hz,
            sweep_s: m.excitation_sweep_s,
            bit_ticks: ((m.excitation_bit_ms * 1e-3 / tick_s).round() as u64).max(1),
            prbs: [(SEEDS[0], 0), (SEEDS[1], 0)],
        }
    }

    /// Whether it adds anything at all.
    pub fn is_on(&self) -> bool {
        self.kind != ExcitationKind::None
    }

    /// The voltage added to axis `i`'s drive at `tick`.
    pub fn at(&mut self, i: usize, tick: u64) -> f64 {
        if self.kind == ExcitationKind::None || tick < self.start_tick {
            return 0.0;
        }
        let k = tick - self.start_tick;
        match self.kind {
            ExcitationKind::None => 0.0,
            ExcitationKind::Step => self.amp_v,
            ExcitationKind::Chirp => {
                // A linear sweep from f0 to f1 over sweep_s, repeated.
                let t = (k as f64 * self.tick_s) % self.sweep_s;
                let phase =
                    self.f0_hz * t + (self.f1_hz - self.f0_hz) * t * t / (2.0 * self.sweep_s);
                self.amp_v * (std::f64::consts::TAU * phase).sin()
            }
            ExcitationKind::Prbs => {
                let bit = k / self.bit_ticks;
                let (mut s, mut at) = self.prbs[i.min(1)];
                if bit < at {
                    (s, at) = (SEEDS[i.min(1)], 0);
                }
                // The sequence repeats every 32767 bits: at most that many steps.
                for _ in 0..(bit - at) % 32_767 {
                    s = lfsr_step(s);
                }
                at = bit;
                self.prbs[i.min(1)] = (s, at);
                if s & 1 == 1 {
                    self.amp_v
                } else {
                    -self.amp_v
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn excitation(kind: ExcitationKind) -> Excitation {
        let m = MotionSection {
            excitation: kind,
            excitation_v: 2.0,
            excitation_start_s: 0.5,
            excitation_bit_ms: 10.0,
            ..MotionSection::default()
        };
        Excitation::from_motion(&m, 1e-3)
    }

    #[test]
    fn the_register_runs_through_all_of_its_states() {
        let mut s = SEEDS[0];
        let mut n = 0u32;
        loop {
            s = lfsr_step(s);
            n += 1;
            if s == SEEDS[0] {
                break;
            }
            assert!(n < 40_000);
        }
        assert_eq!(n, 32_767);
    }

    #[test]
    fn each_kind_starts_on_time_and_has_its_shape() {
        let mut none = excitation(ExcitationKind::None);
        assert!(!none.is_on());
        assert!((0..3000).all(|k| none.at(0, k) == 0.0));
        let mut step = excitation(ExcitationKind::Step);
        assert_eq!(step.at(0, 499), 0.0);
        assert_eq!(step.at(0, 500), 2.0);
        assert_eq!(step.at(1, 5000), 2.0);
        // The PRBS: +-2 V, constant over each 10 ms bit, about as often each sign,
        // the axes different, and the same values when asked again from the start.
        let mut p = excitation(ExcitationKind::Prbs);
        let x: Vec<f64> = (0..20_500).map(|k| p.at(0, k)).collect();
        let y: Vec<f64> = (0..20_500).map(|k| p.at(1, k)).collect();
        assert!(x[..500].iter().all(|v| *v == 0.0));
        assert!(x[500..].iter().all(|v| v.abs() == 2.0));
        for b in 0..2000 {
            let bit = &x[500 + b * 10..510 + b * 10];
            assert!(bit.iter().all(|v| *v == bit[0]), "bit {b}");
        }
        let mean = x[500..].iter().sum::<f64>() / 20_000.0;
        assert!(mean.abs() < 0.2, "{mean}");
        assert_ne!(x, y);
        let again: Vec<f64> = (0..20_500).map(|k| p.at(0, k)).collect();
        assert_eq!(x, again);
        // The chirp: a sine of the amplitude, its zero crossings closer together
        // as the sweep goes on.
        let m = MotionSection {
            excitation: ExcitationKind::Chirp,
            excitation_v: 1.0,
            excitation_start_s: 0.0,
            excitation_f0_hz: 1.0,
            excitation_f1_hz: 50.0,
            excitation_sweep_s: 4.0,
            ..MotionSection::default()
        };
        let mut c = Excitation::from_motion(&m, 1e-3);
        let v: Vec<f64> = (0..4000).map(|k| c.at(0, k)).collect();
        assert!(v.iter().all(|x| x.abs() <= 1.0));
        assert!(v.iter().fold(0.0f64, |a, x| a.max(*x)) > 0.99);
        let crossings = |r: std::ops::Range<usize>| {
            v[r].windows(2)
                .filter(|w| w[0] < 0.0 && w[1] >= 0.0)
                .count()
        };
        // Mean frequency over the first and the last second: about 7 and 44 Hz.
        let (a, b) = (crossings(0..1000), crossings(3000..4000));
        assert!((5..=9).contains(&a) && (41..=47).contains(&b), "{a} {b}");
    }
}
