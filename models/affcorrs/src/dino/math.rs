//! The softmax pieces of attention, vectorisable (`exp`, the lane folds and
//! the exact-erf GELU are `tog_nn::fastmath`'s).
//!
//! libm's `expf` is a scalar call the compiler cannot vectorise; at
//! AffCorrs resolution one forward evaluates ~2·10⁹ exponentials (softmax
//! over 5,293² scores × 6 heads × 12 blocks), which would cost seconds.
//! The polynomial forms are branch-free, so the
//! `simd_dispatch!` builds turn them into AVX2 / AVX-512 code, and they are
//! accurate to a few ulp (unit tests bound them against f64 references).

use tog_nn::fastmath::{exp, lane_fold};

/// Row-wise `exp((s − max_row) · scale)` of a `rows × n` score block, in
/// place; writes each row's `1 / Σ` into `inv_sums[row]`. Three simple
/// passes (max, exp, sum) each vectorise fully; one fused loop did not.
#[inline(always)]
fn softmax_unnormalized_impl(scores: &mut [f32], n: usize, scale: f32, inv_sums: &mut [f32]) {
    for (row, inv) in scores.chunks_exact_mut(n).zip(inv_sums.iter_mut()) {
        let max = lane_fold(row, f32::NEG_INFINITY, |a, v| if v > a { v } else { a });
        for v in row.iter_mut() {
            *v = exp((*v - max) * scale);
        }
        *inv = 1.0 / lane_fold(row, 0.0, |a, v| a + v);
    }
}

tog_nn::simd_dispatch! {
    /// Row-wise unnormalized softmax of `scale · scores` (see [`softmax_unnormalized_impl`]).
    pub(crate) fn softmax_unnormalized => softmax_unnormalized_impl(scores: &mut [f32], n: usize, scale: f32, inv_sums: &mut [f32])
}

/// One key chunk of an online (streaming) softmax, for `rows` query rows:
/// `scores` is the `rows × n` chunk of raw scores `q kᵀ`, `maxes` / `sums`
/// the running row maxima and `Σ exp`, `out` the running `rows × hd`
/// unnormalized outputs. Raises each row's maximum to cover the chunk,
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

    #[test]
    fn softmax_rows_sum_to_one() {
        let n = 13;
        let mut s: Vec<f32> = (0..3 * n).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let orig = s.clone();
        let mut inv = [0.0; 3];
        softmax_unnormalized(&mut s, n, 0.5, &mut inv);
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

    #[test]
    fn every_simd_path_of_the_softmaxes_gives_the_baselines_bits() {
        use tog_testkit::simd::{compare_paths, test_values};
        // Rows off the 8- and 16-lane widths, values past exp's clamp and the
        // signed zeros.
        let mut x = test_values(4 * 37, 31, 40.0);
        x[..6].copy_from_slice(&[0.0, -0.0, 200.0, -200.0, 1e-30, 3e4]);
        for (n, scale) in [(37usize, 0.125f32), (1, 1.0), (148, 3.0), (3, -0.5)] {
            let run = |f: fn(&mut [f32], usize, f32, &mut [f32])| {
                let mut y = x.clone();
                let mut inv = vec![0f32; y.len() / n];
                f(&mut y, n, scale, &mut inv);
                [y, inv].concat()
            };
            let want = compare_paths("softmax_unnormalized", |p| {
                run(softmax_unnormalized::on(p).expect("available"))
            });
            assert_eq!(run(softmax_unnormalized), want);
        }

        // Three key chunks (19, 23, then 5 keys) for 3 query rows and head
        // width 5; later chunks raise some rows' maxima, one stays below.
        let (rows, hd) = (3usize, 5usize);
        let mut chunks = vec![
            (19, test_values(rows * 19, 32, 20.0)),
            (23, test_values(rows * 23, 33, 45.0)),
            (5, test_values(rows * 5, 34, 5.0)),
        ];
        chunks[1].1[..3].copy_from_slice(&[-0.0, 1e4, -1e4]);
        let out0 = test_values(rows * hd, 35, 2.0);
        type Online = fn(&mut [f32], usize, f32, &mut [f32], &mut [f32], &mut [f32], usize);
        let run = |f: Online| {
            let mut maxes = vec![f32::NEG_INFINITY; rows];
            let mut sums = vec![0f32; rows];
            let mut out = out0.clone();
            let mut all = Vec::new();
            for (n, c) in &chunks {
                let mut c = c.clone();
                f(&mut c, *n, 0.35, &mut maxes, &mut sums, &mut out, hd);
                all.extend(c);
            }
            [all, maxes, sums, out].concat()
        };
        let want = compare_paths("softmax_chunk_online", |p| {
            run(softmax_chunk_online::on(p).expect("available"))
        });
        assert_eq!(run(softmax_chunk_online), want);
        assert!(want.iter().all(|v| v.is_finite()));
    }
}
