//! Cost of the fits' small solves: the hand-written Gaussian elimination that
//! `linalg` used before (kept below as the baseline) against `linalg::solve` /
//! `linalg::inverse_diagonal` (Cholesky on nalgebra stack matrices), at the sizes
//! the callers use: 3 (`locate::lines`), 4 (`locate::fit`, `crlb`), 5
//! (`locate::fit_rotated`). Run: `cargo bench -p pixelstage-vision --bench linalg`.

use std::hint::black_box;
use std::time::Instant;

use pixelstage_vision::linalg;

/// BASELINE, not used by the crate: `linalg` as it was before nalgebra (Gaussian
/// elimination with partial pivoting, one full elimination per inverse entry).
mod baseline {
    /// Solve `m x = r`; None if `m` is singular.
    pub fn solve<const N: usize>(mut m: [[f64; N]; N], mut r: [f64; N]) -> Option<[f64; N]> {
        for col in 0..N {
            let piv = (col..N).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
            if m[piv][col].abs() < 1e-300 {
                return None;
            }
            m.swap(col, piv);
            r.swap(col, piv);
            for row in col + 1..N {
                let f = m[row][col] / m[col][col];
                let pivot_row = m[col];
                for (d, s) in m[row].iter_mut().zip(pivot_row).skip(col) {
                    *d -= f * s;
                }
                r[row] -= f * r[col];
            }
        }
        let mut x = [0.0; N];
        for i in (0..N).rev() {
            let s: f64 = (i + 1..N).map(|k| m[i][k] * x[k]).sum();
            x[i] = (r[i] - s) / m[i][i];
        }
        Some(x)
    }

    /// The first `K` diagonal entries of `m`'s inverse; NaN where `m` is singular.
    pub fn inverse_diagonal<const N: usize, const K: usize>(m: [[f64; N]; N]) -> [f64; K] {
        let mut out = [f64::NAN; K];
        for (k, o) in out.iter_mut().enumerate() {
            let mut e = [0.0; N];
            e[k] = 1.0;
            if let Some(x) = solve(m, e) {
                *o = x[k];
            }
        }
        out
    }
}

/// xorshift64: deterministic inputs.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

/// `COUNT` normal matrices `J^T W J` (64 rows of badly scaled columns, like the
/// fits': px derivatives, a gain column of O(100), a constant column) with their
/// right-hand sides.
fn problems<const N: usize>(rng: &mut Rng) -> Vec<([[f64; N]; N], [f64; N])> {
    (0..COUNT)
        .map(|_| {
            let (mut a, mut b) = ([[0.0; N]; N], [0.0; N]);
            for _ in 0..64 {
                let j: [f64; N] =
                    std::array::from_fn(|p| rng.next() * [30.0, 30.0, 200.0, 1.0, 0.01][p % 5]);
                let (w, res) = (0.5 + rng.next(), rng.next());
                for p in 0..N {
                    b[p] += w * j[p] * res;
                    for k in 0..N {
                        a[p][k] += w * j[p] * j[k];
                    }
                }
            }
            (a, b)
        })
        .collect()
}

const COUNT: usize = 1024;
const ROUNDS: usize = 200;
const BATCHES: usize = 21;

/// ns per call of `old` and of `new` over all problems, and old / new: the
/// medians over `BATCHES` batches, each timing the two back to back (so that
/// the load of a shared machine hits both alike).
fn time<T, U>(old: impl Fn() -> T, new: impl Fn() -> U) -> (f64, f64, f64) {
    let per_call = |t0: Instant| t0.elapsed().as_secs_f64() * 1e9 / (ROUNDS * COUNT) as f64;
    let (mut to, mut tn, mut ratio) = (vec![], vec![], vec![]);
    for _ in 0..BATCHES {
        let t0 = Instant::now();
        for _ in 0..ROUNDS {
            black_box(old());
        }
        let o = per_call(t0);
        let t0 = Instant::now();
        for _ in 0..ROUNDS {
            black_box(new());
        }
        let n = per_call(t0);
        to.push(o);
        tn.push(n);
        ratio.push(o / n);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (median(to), median(tn), median(ratio))
}

fn row(what: &str, (old, new, ratio): (f64, f64, f64), err: f64) {
    println!(
        "  {what:<24} old (elimination) {old:6.1} ns   new (nalgebra Cholesky) {new:6.1} ns   old/new {ratio:4.2}   max rel. difference {err:.1e}"
    );
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

fn bench<const N: usize, const K: usize>(rng: &mut Rng, users: &str) {
    let ps = problems::<N>(rng);
    let mut err = 0.0f64;
    for (a, b) in &ps {
        let (x0, x1) = (
            baseline::solve(*a, *b).unwrap(),
            linalg::solve(*a, *b).unwrap(),
        );
        err = x0.iter().zip(&x1).fold(err, |e, (p, q)| e.max(rel(*p, *q)));
    }
    let t = time(
        || {
            ps.iter()
                .map(|(a, b)| baseline::solve(*a, *b).map_or(0.0, |x| x[0]))
                .sum::<f64>()
        },
        || {
            ps.iter()
                .map(|(a, b)| linalg::solve(*a, *b).map_or(0.0, |x| x[0]))
                .sum::<f64>()
        },
    );
    println!("N = {N} ({users}):");
    row(&format!("solve {N}x{N}"), t, err);
    let mut err = 0.0f64;
    for (a, _) in &ps {
        let d0: [f64; K] = baseline::inverse_diagonal(*a);
        let d1: [f64; K] = linalg::inverse_diagonal(*a);
        err = d0.iter().zip(&d1).fold(err, |e, (p, q)| e.max(rel(*p, *q)));
    }
    let t = time(
        || {
            ps.iter()
                .map(|(a, _)| baseline::inverse_diagonal::<N, K>(*a)[0])
                .sum::<f64>()
        },
        || {
            ps.iter()
                .map(|(a, _)| linalg::inverse_diagonal::<N, K>(*a)[0])
                .sum::<f64>()
        },
    );
    row(&format!("inverse_diagonal<{N}, {K}>"), t, err);
}

fn main() {
    let mut rng = Rng(0x5EED_2024);
    println!(
        "small SPD solves, ns per call (medians of {BATCHES} interleaved batches of {ROUNDS} x {COUNT} calls):"
    );
    bench::<3, 2>(&mut rng, "locate::lines; inverse for comparison only");
    bench::<4, 2>(&mut rng, "locate::fit, crlb");
    bench::<5, 2>(&mut rng, "locate::fit_rotated");
}
