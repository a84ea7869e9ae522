//! Exact-erf GELU and the softmax pieces of attention, vectorisable
//! (`exp` and the lane folds are `tog_nn::fastmath`'s).
//!
//! libm's `expf`/`erff` are scalar calls the compiler cannot vectorise; at
//! AffCorrs resolution one forward evaluates ~2·10⁹ exponentials (softmax
//! over 5,293² scores × 6 heads × 12 blocks) and ~10⁸ erfs (GELU), which
//! would cost seconds. The polynomial forms below are branch-free, so the
//! `simd_dispatch!` builds turn them into AVX2 / AVX-512 code, and they are
//! accurate to a few ulp (unit tests bound them against f64 references).

use tog_nn::fastmath::{exp, lane_fold};

/// `erf(x)` as a rational function of `x` on `[-4, 4]` (clamped outside, where
/// |1 − |erf|| < 2·10⁻⁸), the minimax form XLA and Eigen use for `f32`.
#[inline(always)]
pub(crate) fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10_f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 + -2.101_024e-6;
    p = p * x2 + -5.692_506_4e-5;
    p = p * x2 + -7.349_906_3e-4;
    p = p * x2 + -2.954_600_5e-3;
    p = p * x2 + -1.609_603_3e-2;
    let mut q = -1.456_607_2e-5_f32;
    q = q * x2 + -2.133_740_6e-4;
    q = q * x2 + -1.682_827e-3;
    q = q * x2 + -7.373_329e-3;
    q = q * x2 + -1.426_474e-2;
    x * p / q
}

#[inline(always)]
fn gelu_impl(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
    }
}

tog_nn::simd_dispatch! {
    /// In place `x = x · ½(1 + erf(x/√2))`: PyTorch's exact `nn.GELU()`.
    pub(crate) fn gelu => gelu_impl(x: &mut [f32])
}

/// Row-wise `exp((s − max_row) · scale)` of a `rows × n` score block, in
/// place; writes each row's `1 / Σ` into `inv_sums[row]`. Three simple
/// passes (max, exp, sum) each vectorise fully; one fused loop did not.
#[inline(always)]
fn softmax_unnormalised_impl(scores: &mut [f32], n: usize, scale: f32, inv_sums: &mut [f32]) {
    for (row, inv) in scores.chunks_exact_mut(n).zip(inv_sums.iter_mut()) {
        let max = lane_fold(row, f32::NEG_INFINITY, |a, v| if v > a { v } else { a });
        for v in row.iter_mut() {
            *v = exp((*v - max) * scale);
        }
        *inv = 1.0 / lane_fold(row, 0.0, |a, v| a + v);
    }
}

tog_nn::simd_dispatch! {
    /// Row-wise unnormalised softmax of `scale · scores` (see [`softmax_unnormalised_impl`]).
    pub(crate) fn softmax_unnormalised => softmax_unnormalised_impl(scores: &mut [f32], n: usize, scale: f32, inv_sums: &mut [f32])
}

/// One key chunk of an online (streaming) softmax, for `rows` query rows:
/// `scores` is the `rows × n` chunk of raw scores `q kᵀ`, `maxes` / `sums`
/// the running row maxima and `Σ exp`, `out` the running `rows × hd`
/// unnormalised outputs. Raises each row's maximum to cover the chunk,
/// rescales that row's sum and output by `exp((old − new) · scale)`, and
/// turns the chunk into `exp((s − max) · scale)` in place, added into the
/// sums. `out` then takes `+= chunk · v` and, after the last chunk,
/// `/= sums`.
#[inline(always)]
fn softmax_chunk_online_impl(
    scores: &mut [f32],
    n: usize,
    scale: f32,
    maxes: &mut [f32],
    sums: &mut [f32],
    out: &mut [f32],
    hd: usize,
) {
    for (((row, m), l), o) in scores
        .chunks_exact_mut(n)
        .zip(maxes.iter_mut())
        .zip(sums.iter_mut())
        .zip(out.chunks_exact_mut(hd))
    {
        let chunk_max = lane_fold(row, f32::NEG_INFINITY, |a, v| if v > a { v } else { a });
        let new_max = if chunk_max > *m { chunk_max } else { *m };
        if new_max > *m {
            // exp clamps its argument, so the first chunk (old max −∞) gives 0.
            let alpha = exp((*m - new_max) * scale);
            *l *= alpha;
            o.iter_mut().for_each(|x| *x *= alpha);
            *m = new_max;
        }
        for v in row.iter_mut() {
            *v = exp((*v - new_max) * scale);
        }
        *l += lane_fold(row, 0.0, |a, v| a + v);
    }
}

tog_nn::simd_dispatch! {
    /// One key chunk of the streaming softmax (see [`softmax_chunk_online_impl`]).
    pub(crate) fn softmax_chunk_online => softmax_chunk_online_impl(scores: &mut [f32], n: usize, scale: f32, maxes: &mut [f32], sums: &mut [f32], out: &mut [f32], hd: usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// erf by its Taylor series in f64 (|x| ≤ 4.5: cancellation costs < 8 of 16 digits).
    fn erf_f64(x: f64) -> f64 {
        let (mut term, mut sum, x2) = (x, x, x * x);
        for n in 1..200 {
            term *= -x2 / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn erf_and_gelu_match_f64() {
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let x = -4.5 + i as f32 * 9.0 / 20_000.0;
            worst = worst.max((f64::from(erf(x)) - erf_f64(f64::from(x))).abs());
        }
        assert!(worst < 5e-7, "max |erf error| {worst}");
        // |x| ≤ 6 keeps the Taylor oracle accurate (|x/√2| ≤ 4.3).
        let mut x: Vec<f32> = (-222..=222).map(|i| i as f32 / 37.0).collect();
        let want: Vec<f64> = x
            .iter()
            .map(|&v| 0.5 * f64::from(v) * (1.0 + erf_f64(f64::from(v) / 2f64.sqrt())))
            .collect();
        gelu(&mut x);
        for (a, b) in x.iter().zip(&want) {
            assert!(
                (f64::from(*a) - b).abs() < 1e-6 * b.abs().max(1.0),
                "{a} vs {b}"
            );
        }
        let mut tails = [-30.0f32, -9.0, 9.0, 30.0];
        gelu(&mut tails);
        assert_eq!(tails, [-0.0, -0.0, 9.0, 30.0]);
    }

    #[test]
    fn softmax_rows_sum_to_one() {
        let n = 13;
        let mut s: Vec<f32> = (0..3 * n).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let orig = s.clone();
        let mut inv = [0.0; 3];
        softmax_unnormalised(&mut s, n, 0.5, &mut inv);
        for r in 0..3 {
            let row = &orig[r * n..(r + 1) * n];
            let m = row.iter().cloned().fold(f32::MIN, f32::max);
            let z: f64 = row.iter().map(|&v| (f64::from(v - m) * 0.5).exp()).sum();
            for c in 0..n {
                let want = (f64::from(row[c] - m) * 0.5).exp() / z;
                let got = f64::from(s[r * n + c] * inv[r]);
                assert!((got - want).abs() < 1e-6, "{got} vs {want}");
            }
        }
    }
}
