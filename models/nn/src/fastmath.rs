//! Vectorisable elementwise math: libm's `expf` is a scalar call the
//! compiler cannot vectorise, which made CLIP's QuickGELU and attention
//! softmax, and DINO's, cost whole percents of a forward pass. The
//! polynomial form below is branch-free, so loops over it compiled through
//! [`crate::simd_dispatch!`] become AVX2 / AVX-512 code; it is accurate to a
//! few ulp (the unit test bounds it against f64).

/// `2^23 · 1.5`: adding it rounds an `f32` of magnitude < 2^22 to an integer.
const ROUND_MAGIC: f32 = 12_582_912.0;
const LOG2_E: f32 = std::f32::consts::LOG2_E;
// ln 2 split so that `n · LN2_HI` is exact for |n| < 2^9 (Cephes).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

/// `e^x` for `x` in about `[-87.3, 88.7]` (clamped outside), Cephes' `expf`
/// polynomial; relative error ≲ 2 ulp. Branch-free so that loops over it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.3, 88.7);
    // n = round(x / ln 2) via the magic-number trick (no SSE4.1 `roundps` needed).
    let t = x * LOG2_E + ROUND_MAGIC;
    let n_bits = t.to_bits() as i32 - ROUND_MAGIC.to_bits() as i32;
    let n = t - ROUND_MAGIC;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((n_bits + 127) << 23) as u32)
}

/// `max` and `Σ` folds of `x` over 16 interleaved lanes (element `i` into lane
/// `i mod 16`), so the loop vectorises; the lanes are combined with the same `f`.
#[inline(always)]
pub fn lane_fold(x: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [init; 16];
    let mut chunks = x.chunks_exact(16);
    for ch in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(ch) {
            *a = f(*a, v);
        }
    }
    for (a, &v) in acc.iter_mut().zip(chunks.remainder()) {
        *a = f(*a, v);
    }
    acc.iter().fold(init, |a, &v| f(a, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_a_few_ulp() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let x = -87.0 + i as f32 * (87.0 + 88.0) / 200_000.0;
            let want = f64::from(x).exp();
            let rel = ((f64::from(exp(x)) - want) / want).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 4e-7, "max relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-1000.0) >= 0.0 && exp(-1000.0) < 1e-37);
    }

    #[test]
    fn lane_fold_matches_a_plain_fold() {
        let x: Vec<f32> = (0..37).map(|i| ((i * 7) % 11) as f32 - 3.0).collect();
        assert_eq!(lane_fold(&x, f32::NEG_INFINITY, f32::max), 7.0);
        assert_eq!(lane_fold(&x, 0.0, |a, v| a + v), x.iter().sum::<f32>());
        assert_eq!(lane_fold(&[], 0.0, |a, v| a + v), 0.0);
    }
}
