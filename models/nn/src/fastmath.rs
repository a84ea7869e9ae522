//! Vectorisable elementwise math: libm's `expf` and `erff` are scalar calls
//! the compiler cannot vectorise, which made CLIP's QuickGELU and attention
//! softmax, DINO's and SAM's, and their exact GELUs, cost whole percents of a
//! forward pass. The polynomial and rational forms below are branch-free, so
//! loops over them compiled through [`crate::simd_dispatch!`] become AVX2 /
//! AVX-512 code; they are accurate to a few ulp (the unit tests bound them
//! against f64). No fused multiply-adds are formed, so every instruction set
//! gives the same bits. On aarch64 the softmax rows and the GELUs also have
//! hand-written NEON builds (`neon.rs`), the same operations in the same
//! order.

#[cfg(target_arch = "aarch64")]
mod neon;

/// `2^23 · 1.5`: adding it rounds an `f32` of magnitude < 2^22 to an integer.
const ROUND_MAGIC: f32 = 12_582_912.0;
const LOG2_E: f32 = std::f32::consts::LOG2_E;
// ln 2 split so that `n · LN2_HI` is exact for |n| < 2^9 (Cephes).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// [`exp`]'s argument range (clamped outside).
const EXP_MIN: f32 = -87.3;
const EXP_MAX: f32 = 88.7;
/// Cephes' `expf` polynomial in `r`, highest power first.
const EXP_P: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];

/// `e^x` for `x` in about `[-87.3, 88.7]` (clamped outside), Cephes' `expf`
/// polynomial; relative error ≲ 2 ulp. Branch-free so that loops over it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    // n = round(x / ln 2) via the magic-number trick (no SSE4.1 `roundps` needed).
    let t = x * LOG2_E + ROUND_MAGIC;
    let n_bits = t.to_bits() as i32 - ROUND_MAGIC.to_bits() as i32;
    let n = t - ROUND_MAGIC;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = EXP_P[0];
    p = p * r + EXP_P[1];
    p = p * r + EXP_P[2];
    p = p * r + EXP_P[3];
    p = p * r + EXP_P[4];
    p = p * r + EXP_P[5];
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((n_bits + 127) << 23) as u32)
}

#[inline(always)]
fn softmax_rows_impl(x: &mut [f32], row: usize, scale: f32) {
    for r in x.chunks_exact_mut(row.max(1)) {
        let max = lane_fold(r, f32::NEG_INFINITY, |a, v| if v > a { v } else { a });
        for v in r.iter_mut() {
            *v = exp((*v - max) * scale);
        }
        let inv = 1.0 / lane_fold(r, 0.0, |a, v| a + v);
        r.iter_mut().for_each(|v| *v *= inv);
    }
}

crate::simd_dispatch! {
    /// Softmax of each `row`-long row of `x` times `scale`, in place:
    /// `e^((v − max)·scale) / Σ`, the max and the sum folded over 16 lanes
    /// (a trailing partial row is left alone). Hand-written NEON build on aarch64.
    pub fn softmax_rows => softmax_rows_impl(x: &mut [f32], row: usize, scale: f32),
        neon = neon::softmax_rows
}

/// [`erf`]'s argument range (clamped outside).
const ERF_MAX: f32 = 4.0;
/// [`erf`]'s numerator polynomial in `x²` (times `x`), highest power first.
const ERF_P: [f32; 7] = [
    -2.726_142_3e-10,
    2.770_681_4e-8,
    -2.101_024e-6,
    -5.692_506_4e-5,
    -7.349_906_3e-4,
    -2.954_600_5e-3,
    -1.609_603_3e-2,
];
/// [`erf`]'s denominator polynomial in `x²`, highest power first.
const ERF_Q: [f32; 5] = [
    -1.456_607_2e-5,
    -2.133_740_6e-4,
    -1.682_827e-3,
    -7.373_329e-3,
    -1.426_474e-2,
];

/// `erf(x)` as a rational function of `x` on `[-4, 4]` (clamped outside, where
/// |1 − |erf|| < 2·10⁻⁸), the minimax form XLA and Eigen use for `f32`;
/// absolute error below 5·10⁻⁷ in f32 (PyTorch's CPU kernel, Abramowitz–Stegun
/// 7.1.26 evaluated in f32, is off by up to 5.3·10⁻⁷ near 0), at half its cost.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let x = x.clamp(-ERF_MAX, ERF_MAX);
    let x2 = x * x;
    let mut p = ERF_P[0];
    p = p * x2 + ERF_P[1];
    p = p * x2 + ERF_P[2];
    p = p * x2 + ERF_P[3];
    p = p * x2 + ERF_P[4];
    p = p * x2 + ERF_P[5];
    p = p * x2 + ERF_P[6];
    let mut q = ERF_Q[0];
    q = q * x2 + ERF_Q[1];
    q = q * x2 + ERF_Q[2];
    q = q * x2 + ERF_Q[3];
    q = q * x2 + ERF_Q[4];
    x * p / q
}

/// Exact (erf) GELU of one value, `½·x·(1 + erf(x/√2))` (PyTorch's `nn.GELU()`).
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline(always)]
fn gelu_impl(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = gelu(*v);
    }
}

crate::simd_dispatch! {
    /// In place `x = gelu(x)` ([`gelu`]), vectorised; hand-written NEON build on aarch64.
    pub fn gelu_in_place => gelu_impl(x: &mut [f32]), neon = neon::gelu_in_place
}

#[inline(always)]
fn gelu_shifted_impl(x: &mut [f32], bias: f32) {
    for v in x.iter_mut() {
        *v = gelu(*v + bias);
    }
}

crate::simd_dispatch! {
    /// In place `x = gelu(x + bias)` for one scalar `bias`: one feature row
    /// of a transposed (`features × tokens`) pre-activation. Hand-written
    /// NEON build on aarch64.
    pub fn gelu_shifted_in_place => gelu_shifted_impl(x: &mut [f32], bias: f32),
        neon = neon::gelu_shifted_in_place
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
        let mut scalar = x.clone();
        gelu_impl(&mut scalar);
        gelu_in_place(&mut x);
        assert_eq!(
            x, scalar,
            "the SIMD build and the scalar one give the same bits"
        );
        for (a, b) in x.iter().zip(&want) {
            assert!(
                (f64::from(*a) - b).abs() < 1e-6 * b.abs().max(1.0),
                "{a} vs {b}"
            );
        }
        let mut tails = [-30.0f32, -9.0, 9.0, 30.0];
        gelu_in_place(&mut tails);
        assert_eq!(tails, [-0.0, -0.0, 9.0, 30.0]);
        let mut shifted: Vec<f32> = (-50..50).map(|i| i as f32 * 0.1).collect();
        let want: Vec<f32> = shifted.iter().map(|&v| gelu(v + 0.25)).collect();
        gelu_shifted_in_place(&mut shifted, 0.25);
        assert_eq!(shifted, want);
    }

    #[test]
    fn lane_fold_matches_a_plain_fold() {
        let x: Vec<f32> = (0..37).map(|i| ((i * 7) % 11) as f32 - 3.0).collect();
        assert_eq!(lane_fold(&x, f32::NEG_INFINITY, f32::max), 7.0);
        assert_eq!(lane_fold(&x, 0.0, |a, v| a + v), x.iter().sum::<f32>());
        assert_eq!(lane_fold(&[], 0.0, |a, v| a + v), 0.0);
    }

    #[test]
    fn every_simd_path_gives_the_baselines_bits() {
        use crate::simd::{compare_builds, test_values, Path};
        // Lengths off the 4-, 8- and 16-lane widths, values past exp's clamp and
        // erf's [-4, 4], and the signed zeros.
        let mut x = test_values(5 * 37, 1, 12.0);
        x[..6].copy_from_slice(&[0.0, -0.0, 200.0, -200.0, 1e-30, -4.5]);
        for (row, scale) in [(37, 0.125), (1, 1.0), (185, 3.0)] {
            let want = compare_builds("softmax_rows", softmax_rows::on, |f| {
                let mut y = x.clone();
                f(&mut y, row, scale);
                y
            });
            let mut y = x.clone();
            softmax_rows(&mut y, row, scale);
            assert_eq!(y, want, "dispatch ({})", Path::best());
        }
        let want = compare_builds("gelu_in_place", gelu_in_place::on, |f| {
            let mut y = x.clone();
            f(&mut y);
            y
        });
        let mut y = x.clone();
        gelu_in_place(&mut y);
        assert_eq!(y, want);
        let want = compare_builds("gelu_shifted_in_place", gelu_shifted_in_place::on, |f| {
            let mut y = x.clone();
            f(&mut y, -0.375);
            y
        });
        let mut y = x.clone();
        gelu_shifted_in_place(&mut y, -0.375);
        assert_eq!(y, want);
    }

    /// The loops with a hand-written NEON build hand it out wherever NEON is
    /// detected (so the comparisons here cannot turn into "no NEON build").
    #[test]
    fn the_hand_written_neon_builds_are_there_on_aarch64() {
        use crate::simd::Path;
        let neon = Path::Neon.is_available();
        assert_eq!(neon, cfg!(target_arch = "aarch64"));
        assert_eq!(softmax_rows::on(Path::Neon).is_some(), neon);
        assert_eq!(gelu_in_place::on(Path::Neon).is_some(), neon);
        assert_eq!(gelu_shifted_in_place::on(Path::Neon).is_some(), neon);
    }

    /// Every length from 0 to 70 (each remainder of 4 and 16, empty input),
    /// empty rows, a trailing partial row, and inputs at and past the clamps:
    /// exp's argument at ±87.3 / 88.7 and far beyond, erf's at ±4 and beyond,
    /// huge finite magnitudes, subnormals and the signed zeros.
    #[test]
    fn every_simd_path_gives_the_baselines_bits_on_edge_lengths_and_values() {
        use crate::simd::{compare_builds, test_values};
        let extremes = [
            0.0f32,
            -0.0,
            87.3,
            -87.3,
            88.7,
            -88.7,
            88.72,
            -87.4,
            4.0,
            -4.0,
            5.657, // 4·√2: erf's clamp after the 1/√2 scaling
            -5.657,
            1e30,
            -1e30,
            f32::MAX,
            -f32::MAX,
            f32::MIN_POSITIVE,
            -1e-42,
            1e-42,
            0.5,
            -0.5,
        ];
        for len in 0..=70usize {
            let mut x = test_values(len, 100 + len as u32, 30.0);
            for (k, v) in x.iter_mut().enumerate().filter(|(k, _)| k % 3 == 0) {
                *v = extremes[(k / 3 + len) % extremes.len()];
            }
            for bias in [0.0f32, -0.375, 3.0] {
                compare_builds(
                    "gelu_shifted_in_place (edges)",
                    gelu_shifted_in_place::on,
                    |f| {
                        let mut y = x.clone();
                        f(&mut y, bias);
                        y
                    },
                );
            }
            compare_builds("gelu_in_place (edges)", gelu_in_place::on, |f| {
                let mut y = x.clone();
                f(&mut y);
                y
            });
            // Softmax rows over values bounded so that no NaN arises
            // (`v − max` finite; with the negative scale `(v − max)·scale`
            // stays below exp's overflow to ∞): whole rows, a trailing
            // partial row, and `row = 0` (rows of one).
            let bounded: Vec<f32> = x.iter().map(|v| v.clamp(-1e4, 1e4)).collect();
            for row in [len.max(1), 1, 3, 16, 17, 0] {
                for scale in [1.0f32, 0.125, 40.0, -0.004] {
                    compare_builds("softmax_rows (edges)", softmax_rows::on, |f| {
                        let mut y = bounded.clone();
                        f(&mut y, row, scale);
                        y
                    });
                }
            }
        }
        // An empty slice with empty rows is left alone.
        let mut empty: Vec<f32> = Vec::new();
        softmax_rows(&mut empty, 0, 1.0);
        gelu_in_place(&mut empty);
        assert!(empty.is_empty());
    }
}
