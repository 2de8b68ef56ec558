//! Fast Gaussian samples for sensor noise.
//!
//! Every frame needs one normal deviate per pixel (300 k for VGA), so the sampler is
//! a table: the 65 536 quantiles `Phi^-1((i + 0.5) / 65536)`, indexed by 16 random
//! bits (four per 64-bit draw of xoshiro256++), rescaled to exactly unit variance. Its
//! tails stop at 4.3 sigma (a probability of 2e-5 beyond), which is far below what
//! 8-bit quantisation resolves.

use rand::{RngCore, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const BITS: u32 = 16;
const N: usize = 1 << BITS;

/// The quantile table, built once per process.
fn quantiles() -> &'static [f32; N] {
    static T: std::sync::OnceLock<Box<[f32; N]>> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut t = vec![0.0f64; N];
        for (i, v) in t.iter_mut().enumerate() {
            *v = inverse_normal_cdf((i as f64 + 0.5) / N as f64);
        }
        let var = t.iter().map(|v| v * v).sum::<f64>() / N as f64;
        let k = 1.0 / var.sqrt();
        let mut out = Box::new([0.0f32; N]);
        for (o, v) in out.iter_mut().zip(&t) {
            *o = (v * k) as f32;
        }
        out
    })
}

/// Standard normal deviates from a seeded xoshiro256++ stream.
pub struct Gaussian {
    rng: Xoshiro256PlusPlus,
    bits: u64,
    left: u32,
    table: &'static [f32; N],
}

impl Gaussian {
    /// A stream seeded by `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            bits: 0,
            left: 0,
            table: quantiles(),
        }
    }

    /// The table of deviates (index with [`Gaussian::next_index`]).
    pub fn table() -> &'static [f32; N] {
        quantiles()
    }

    /// Index of the next deviate in [`Gaussian::table`].
    #[inline]
    pub fn next_index(&mut self) -> usize {
        if self.left == 0 {
            self.bits = self.rng.next_u64();
            self.left = 64 / BITS;
        }
        let i = (self.bits & (N as u64 - 1)) as usize;
        self.bits >>= BITS;
        self.left -= 1;
        i
    }

    /// Four deviates from one 64-bit draw.
    #[inline]
    pub fn sample4(&mut self) -> [f32; 4] {
        let b = self.rng.next_u64();
        let m = N as u64 - 1;
        [
            self.table[(b & m) as usize],
            self.table[((b >> 16) & m) as usize],
            self.table[((b >> 32) & m) as usize],
            self.table[(b >> 48) as usize],
        ]
    }

    /// The next deviate.
    #[inline]
    pub fn sample(&mut self) -> f32 {
        let i = self.next_index();
        self.table[i]
    }
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, relative
/// error below 1.2e-9; the coefficients are quoted as published).
#[allow(clippy::excessive_precision)]
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383577518672690e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_cdf_matches_known_quantiles() {
        assert!(inverse_normal_cdf(0.5).abs() < 1e-12);
        assert!((inverse_normal_cdf(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306_167_813).abs() < 1e-8);
    }

    #[test]
    fn samples_have_unit_variance_and_normal_tails() {
        let mut g = Gaussian::new(1);
        let n = 2_000_000;
        let (mut s, mut s2, mut beyond2) = (0.0f64, 0.0f64, 0usize);
        for _ in 0..n {
            let v = g.sample() as f64;
            s += v;
            s2 += v * v;
            if v.abs() > 2.0 {
                beyond2 += 1;
            }
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 3e-3, "{mean}");
        assert!((var - 1.0).abs() < 3e-3, "{var}");
        // P(|z| > 2) = 0.0455.
        let frac = beyond2 as f64 / n as f64;
        assert!((frac - 0.0455).abs() < 1e-3, "{frac}");
    }
}
