//! Branch-free f32 kernels for SAM (softmaxes, the mask threshold) written
//! so the compiler vectorises them, compiled for AVX-512F and AVX2 and picked
//! at run time (`tog_nn::simd_dispatch!`); `exp` and the exact GELU are
//! `tog_nn::fastmath`'s. No fused multiply-adds are formed, so every
//! instruction set gives the same bits. The mask threshold is dispatched by
//! hand: an AVX2 build (x86-64) and a NEON build (aarch64) beside its scalar
//! twin, all giving the same words and counts.

use tog_nn::fastmath::{exp as exp_f32, lane_fold};
use tog_nn::simd_dispatch;

#[inline(always)]
fn softmax_cols_impl(x: &mut [f32], t: usize, n: usize) {
    let mut m = vec![0f32; n];
    let mut sum = vec![0f32; n];
    for block in x.chunks_exact_mut(t * n) {
        m.fill(f32::NEG_INFINITY);
        for r in block.chunks_exact(n) {
            for (a, &v) in m.iter_mut().zip(r) {
                *a = a.max(v);
            }
        }
        sum.fill(0.0);
        for r in block.chunks_exact_mut(n) {
            for ((v, &a), s) in r.iter_mut().zip(&m).zip(sum.iter_mut()) {
                *v = exp_f32(*v - a);
                *s += *v;
            }
        }
        for s in sum.iter_mut() {
            *s = 1.0 / *s;
        }
        for r in block.chunks_exact_mut(n) {
            for (v, &s) in r.iter_mut().zip(&sum) {
                *v *= s;
            }
        }
    }
}

simd_dispatch! {
    /// Softmax across the `t` rows (each `n` long) of every `t × n` block of
    /// `x`, in place: for each column, `e^(v − max) / Σ` over the block's rows.
    /// Vectorises along the columns where a softmax over few elements would not.
    pub(crate) fn softmax_cols => softmax_cols_impl(x: &mut [f32], t: usize, n: usize)
}

/// What turns a raw score block `q·kᵀ` into attention logits: the scale and
/// SAM's decomposed relative positions.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ScoreTerms<'a> {
    /// Multiplies `q·kᵀ`.
    pub scale: f32,
    /// `rel_h`: `rows × kw` (a query's term for every key row of the grid), or empty.
    pub rel_h: &'a [f32],
    /// `rel_w`: `rows × kw` (a query's term for every key column), or empty.
    pub rel_w: &'a [f32],
    /// Key grid width (keys are row-major in rows of `kw`).
    pub kw: usize,
    /// The first key row of this chunk.
    pub kh0: usize,
}

#[inline(always)]
fn rel_softmax_chunk_impl(
    scores: &mut [f32],
    n: usize,
    t: ScoreTerms<'_>,
    maxes: &mut [f32],
    sums: &mut [f32],
    out: &mut [f32],
    hd: usize,
) {
    let kw = t.kw.max(1);
    let kh = n / kw;
    for (i, (((row, m), l), o)) in scores
        .chunks_exact_mut(n)
        .zip(maxes.iter_mut())
        .zip(sums.iter_mut())
        .zip(out.chunks_exact_mut(hd))
        .enumerate()
    {
        if t.rel_h.is_empty() {
            row.iter_mut().for_each(|v| *v *= t.scale);
        } else {
            let rh = &t.rel_h[i * kw + t.kh0..i * kw + t.kh0 + kh];
            let rw = &t.rel_w[i * kw..(i + 1) * kw];
            for (seg, &a) in row.chunks_exact_mut(kw).zip(rh) {
                for (v, &b) in seg.iter_mut().zip(rw) {
                    *v = (*v * t.scale + a) + b;
                }
            }
        }
        let chunk_max = lane_fold(row, f32::NEG_INFINITY, |a, v| if v > a { v } else { a });
        if chunk_max > *m {
            // exp clamps its argument, so the first chunk (old max −∞) scales zeros.
            let alpha = exp_f32(*m - chunk_max);
            *l *= alpha;
            o.iter_mut().for_each(|x| *x *= alpha);
            *m = chunk_max;
        }
        let max = *m;
        for v in row.iter_mut() {
            *v = exp_f32(*v - max);
        }
        *l += lane_fold(row, 0.0, |a, v| a + v);
    }
}

simd_dispatch! {
    /// One key chunk of a streaming (online) softmax with SAM's decomposed
    /// relative positions, for the rows (`n` keys wide) of a score block:
    /// each score of key `(y, x)` becomes `s·scale + rel_h[i, kh0 + y] +
    /// rel_w[i, x]` (see [`ScoreTerms`]), the
    /// running row maximum and sum (`maxes`, `sums`) and the running
    /// `rows × hd` output `out` are rescaled to the new maximum, and the
    /// chunk turns into `exp(score − max)`, added into `sums`. The caller
    /// then adds `chunk · v` into `out` and, after the last chunk, divides by `sums`.
    pub(crate) fn rel_softmax_chunk => rel_softmax_chunk_impl(scores: &mut [f32], n: usize, t: ScoreTerms<'_>, maxes: &mut [f32], sums: &mut [f32], out: &mut [f32], hd: usize)
}

/// The mask threshold `t` and the two stability cuts `hi ≥ t ≥ lo` of
/// [`threshold_row`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cuts {
    pub(crate) t: f32,
    pub(crate) hi: f32,
    pub(crate) lo: f32,
}

/// One row of full-resolution logits against [`Cuts`]: sets bit `x % 64` of
/// `words[x / 64]` where `row[x] > t` (the other bits of those words are
/// cleared) and returns the number of values `> hi` and `> lo` (NaN is above
/// nothing). `words` must hold `row.len().div_ceil(64)` words.
pub(crate) fn threshold_row(row: &[f32], cuts: Cuts, words: &mut [u64]) -> (u64, u64) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { threshold_row_avx2(row, cuts, words) };
    }
    #[cfg(target_arch = "aarch64")]
    if std::arch::is_aarch64_feature_detected!("neon") {
        // SAFETY: NEON was detected at run time.
        return unsafe { threshold_row_neon(row, cuts, words) };
    }
    threshold_row_scalar(row, cuts, words)
}

fn threshold_row_scalar(row: &[f32], cuts: Cuts, words: &mut [u64]) -> (u64, u64) {
    let Cuts { t, hi, lo } = cuts;
    let (mut above_hi, mut above_lo) = (0u64, 0u64);
    for (word, px) in words.iter_mut().zip(row.chunks(64)) {
        let (mut w, mut h, mut l) = (0u64, 0u64, 0u64);
        for (i, &v) in px.iter().enumerate() {
            w |= u64::from(v > t) << i;
            h |= u64::from(v > hi) << i;
            l |= u64::from(v > lo) << i;
        }
        *word = w;
        above_hi += u64::from(h.count_ones());
        above_lo += u64::from(l.count_ones());
    }
    (above_hi, above_lo)
}

/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn threshold_row_avx2(row: &[f32], cuts: Cuts, words: &mut [u64]) -> (u64, u64) {
    use std::arch::x86_64::*;
    let Cuts { t, hi, lo } = cuts;
    let full = row.len() / 64;
    let (vt, vh, vl) = (_mm256_set1_ps(t), _mm256_set1_ps(hi), _mm256_set1_ps(lo));
    let (mut above_hi, mut above_lo) = (0u64, 0u64);
    for (c, word) in words.iter_mut().enumerate().take(full) {
        let px = &row[c * 64..c * 64 + 64];
        let (mut w, mut h, mut l) = (0u64, 0u64, 0u64);
        for k in 0..8 {
            // SAFETY: `px` holds 64 floats, so lanes 8k..8k+8 are in bounds.
            let v = unsafe { _mm256_loadu_ps(px.as_ptr().add(8 * k)) };
            // Ordered, non-signalling `>`: false for NaN, as Rust's `>`.
            let mt = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, vt)) as u32 as u64;
            let mh = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, vh)) as u32 as u64;
            let ml = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, vl)) as u32 as u64;
            w |= mt << (8 * k);
            h |= mh << (8 * k);
            l |= ml << (8 * k);
        }
        *word = w;
        above_hi += u64::from(h.count_ones());
        above_lo += u64::from(l.count_ones());
    }
    let rest = words.get_mut(full..).unwrap_or(&mut []);
    let (rh, rl) = threshold_row_scalar(&row[full * 64..], cuts, rest);
    (above_hi + rh, above_lo + rl)
}

/// [`threshold_row`] with NEON: per 64-value word, sixteen q-registers
/// compared with each cut (`vcgtq_f32`, false for NaN as `>` is); the
/// threshold's lane masks become the word's bits (lane `i` of register `k`
/// of a 16-value group is bit `4k + i`), and the cuts' masks (−1 where
/// above) are subtracted from per-lane counters. A tail of fewer than 64
/// values goes to the scalar twin.
///
/// # Safety
/// The CPU must support NEON.
#[cfg(target_arch = "aarch64")]
#[target_feature(enable = "neon")]
unsafe fn threshold_row_neon(row: &[f32], cuts: Cuts, words: &mut [u64]) -> (u64, u64) {
    use std::arch::aarch64::*;
    const LANE_BITS: [u32; 4] = [1, 2, 4, 8];
    let Cuts { t, hi, lo } = cuts;
    let (vt, vh, vl) = (vdupq_n_f32(t), vdupq_n_f32(hi), vdupq_n_f32(lo));
    // SAFETY: `LANE_BITS` holds the four u32 `vld1q_u32` reads.
    let bit0 = unsafe { vld1q_u32(LANE_BITS.as_ptr()) };
    let bits = [
        bit0,
        vshlq_n_u32::<4>(bit0),
        vshlq_n_u32::<8>(bit0),
        vshlq_n_u32::<12>(bit0),
    ];
    let (mut above_hi, mut above_lo) = (0u64, 0u64);
    let (full, _) = row.as_chunks::<64>();
    let done = full.len().min(words.len());
    for (px, word) in full.iter().zip(words.iter_mut()) {
        let mut w = 0u64;
        let (mut nh, mut nl) = (vdupq_n_u32(0), vdupq_n_u32(0));
        for (g, group) in px.as_chunks::<16>().0.iter().enumerate() {
            // SAFETY: `group` holds the 16 floats `vld1q_f32_x4` reads.
            let v = unsafe { vld1q_f32_x4(group.as_ptr()) };
            let v = [v.0, v.1, v.2, v.3];
            let mut m = vdupq_n_u32(0);
            for (&v, &b) in v.iter().zip(&bits) {
                m = vorrq_u32(m, vandq_u32(vcgtq_f32(v, vt), b));
                nh = vsubq_u32(nh, vcgtq_f32(v, vh));
                nl = vsubq_u32(nl, vcgtq_f32(v, vl));
            }
            // The lanes' bits are disjoint, so their sum is their union.
            w |= u64::from(vaddvq_u32(m)) << (16 * g);
        }
        *word = w;
        above_hi += u64::from(vaddvq_u32(nh));
        above_lo += u64::from(vaddvq_u32(nl));
    }
    let rest = words.get_mut(done..).unwrap_or(&mut []);
    let (rh, rl) = threshold_row_scalar(&row[done * 64..], cuts, rest);
    (above_hi + rh, above_lo + rl)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tog_nn::fastmath::softmax_rows;
    use tog_testkit::simd::Path;

    #[test]
    fn threshold_row_matches_the_plain_comparisons() {
        for len in [1usize, 63, 64, 65, 130, 640] {
            let mut row: Vec<f32> = (0..len)
                .map(|i| ((i * 7919 % 97) as f32 - 48.0) * 0.05)
                .collect();
            if len > 3 {
                row[3] = f32::NAN;
                row[len - 1] = 0.0;
            }
            let (t, hi, lo) = (0.0f32, 1.0f32, -1.0f32);
            let cuts = Cuts { t, hi, lo };
            let mut words = vec![u64::MAX; len.div_ceil(64)];
            let (h, l) = threshold_row(&row, cuts, &mut words);
            assert_eq!(h, row.iter().filter(|&&v| v > hi).count() as u64);
            assert_eq!(l, row.iter().filter(|&&v| v > lo).count() as u64);
            for (x, &v) in row.iter().enumerate() {
                assert_eq!(
                    (words[x / 64] >> (x % 64)) & 1 == 1,
                    v > t,
                    "len {len} x {x}"
                );
            }
            if len % 64 != 0 {
                assert_eq!(
                    words[len / 64] >> (len % 64),
                    0,
                    "bits past the row are clear"
                );
            }
            let mut scalar = vec![0u64; words.len()];
            assert_eq!(threshold_row_scalar(&row, cuts, &mut scalar), (h, l));
            assert_eq!(scalar, words);
        }
    }

    type ThresholdRow = fn(&[f32], Cuts, &mut [u64]) -> (u64, u64);

    /// The hand-dispatched builds of [`threshold_row`] this CPU runs, as
    /// `simd_dispatch!`'s `on` hands them out: the scalar twin as the
    /// baseline, the AVX2 build (x86-64), the NEON build (aarch64).
    fn threshold_row_on(path: Path) -> Option<ThresholdRow> {
        if !path.is_available() {
            return None;
        }
        match path {
            Path::Baseline => Some(threshold_row_scalar),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `is_available` detected AVX2 on this CPU.
            Path::Avx2 => Some(|r, c, w| unsafe { threshold_row_avx2(r, c, w) }),
            #[cfg(target_arch = "aarch64")]
            // SAFETY: `is_available` detected NEON on this CPU.
            Path::Neon => Some(|r, c, w| unsafe { threshold_row_neon(r, c, w) }),
            _ => None,
        }
    }

    #[test]
    fn threshold_rows_hand_written_builds_give_the_scalar_twins_words_and_counts() {
        use tog_testkit::simd::{each_build, test_values};
        let what = "threshold_row";
        // The hand-written builds are there wherever their set is detected,
        // so the comparison below cannot turn into "no build".
        for p in [Path::Avx2, Path::Neon] {
            assert_eq!(threshold_row_on(p).is_some(), p.is_available(), "{p}");
        }
        let cuts = Cuts {
            t: 0.0,
            hi: 1.5,
            lo: -1.5,
        };
        // The empty row, full 64-value words and every remainder kind; NaN,
        // ±∞, huge values, the signed zeros and values exactly on the cuts
        // (not above them); words longer and shorter than the row needs.
        let lens = [
            0usize, 1, 3, 4, 7, 15, 16, 17, 63, 64, 65, 127, 128, 129, 200, 640, 645,
        ];
        each_build(what, threshold_row_on, |p, f| {
            for len in lens {
                let mut row = test_values(len, len as u32, 3.0);
                let specials = [
                    f32::NAN,
                    0.0,
                    -0.0,
                    1.5,
                    -1.5,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                    1e30,
                    -1e30,
                    f32::MIN_POSITIVE,
                    f32::MAX,
                    -f32::MAX,
                ];
                for (k, v) in specials.into_iter().enumerate() {
                    if let Some(x) = row.get_mut(k * 7 % len.max(1)) {
                        *x = v;
                    }
                }
                if len > 64 {
                    row[64] = f32::NAN;
                    row[len - 1] = 1.5;
                }
                // Every value above all cuts, then none: full words and counts.
                for row in [row.clone(), vec![2.0; len], vec![-2.0; len]] {
                    for words_len in [len.div_ceil(64), len / 64, len.div_ceil(64) + 1] {
                        let mut scalar = vec![u64::MAX; words_len];
                        let want = threshold_row_scalar(&row, cuts, &mut scalar);
                        let mut words = vec![u64::MAX; words_len];
                        let got = f(&row, cuts, &mut words);
                        assert_eq!(got, want, "simd {what}: {p} counts, len {len}/{words_len}");
                        assert_eq!(
                            words, scalar,
                            "simd {what}: {p} words, len {len}/{words_len}"
                        );
                    }
                }
            }
        });
        // The dispatching function takes the best build.
        let row = test_values(645, 9, 3.0);
        let mut scalar = vec![0u64; 11];
        let want = threshold_row_scalar(&row, cuts, &mut scalar);
        let mut words = vec![0u64; 11];
        assert_eq!(threshold_row(&row, cuts, &mut words), want);
        assert_eq!(words, scalar);
    }

    /// Not a test: times each build of [`threshold_row`] this CPU runs, for
    /// `cargo test --release -p tog-sam --lib fastmath -- --ignored --nocapture`
    /// (under QEMU the ratios only indicate).
    #[test]
    #[ignore = "a timing, not a check"]
    fn bench_threshold_row_per_path() {
        use std::time::Instant;
        use tog_testkit::simd::test_values;
        let cuts = Cuts {
            t: 0.0,
            hi: 1.0,
            lo: -1.0,
        };
        let row = test_values(1024, 5, 3.0);
        let mut words = vec![0u64; 16];
        let reps = 500;
        // The paths take turns in each round and keep their best round, so a
        // busy machine slows them alike.
        let builds: Vec<(Path, ThresholdRow)> = Path::ALL
            .into_iter()
            .filter_map(|p| Some((p, threshold_row_on(p)?)))
            .collect();
        let mut best = vec![f64::INFINITY; builds.len()];
        let mut sink = 0u64;
        for _ in 0..21 {
            for ((_, f), best) in builds.iter().zip(best.iter_mut()) {
                let s = Instant::now();
                for _ in 0..reps {
                    let (h, l) = f(std::hint::black_box(&row), cuts, &mut words);
                    sink = sink.wrapping_add(h + l + words[3]);
                }
                *best = best.min(s.elapsed().as_secs_f64() * 1e9 / (reps * row.len()) as f64);
            }
        }
        let base = builds
            .iter()
            .zip(&best)
            .find(|((p, _), _)| *p == Path::Baseline)
            .map_or(f64::NAN, |(_, &ns)| ns);
        for ((p, _), ns) in builds.iter().zip(best) {
            eprintln!(
                "bench threshold_row 1024 values: {p}: {ns:.3} ns/value ({:.2}x the baseline's speed)",
                base / ns
            );
        }
        std::hint::black_box(sink);
    }

    #[test]
    fn every_simd_path_of_the_softmaxes_gives_the_baselines_bits() {
        use tog_testkit::simd::{compare_builds, test_values};
        // Columns off the 8- and 16-lane widths, a trailing partial block
        // (left alone), values past exp's clamp and the signed zeros.
        let (t, n) = (5usize, 37usize);
        let mut x = test_values(2 * t * n + 11, 11, 40.0);
        x[..6].copy_from_slice(&[0.0, -0.0, 200.0, -200.0, 1e-30, 3e4]);
        for (t, n) in [(t, n), (1, 3), (t * n, 2)] {
            let want = compare_builds("softmax_cols", softmax_cols::on, |f| {
                let mut y = x.clone();
                f(&mut y, t, n);
                y
            });
            let mut y = x.clone();
            softmax_cols(&mut y, t, n);
            assert_eq!(y, want);
        }

        // Two key chunks of a 7 × 7 key grid (3, then 4 key rows) for 3 query
        // rows and head width 5, the second raising some rows' maxima; with
        // and without the relative positions.
        let (rows, kw, hd) = (3usize, 7usize, 5usize);
        let rel_h = test_values(rows * kw, 12, 6.0);
        let rel_w = test_values(rows * kw, 13, 6.0);
        let chunk_a = test_values(rows * 3 * kw, 14, 30.0);
        let mut chunk_b = test_values(rows * 4 * kw, 15, 60.0);
        chunk_b[..3].copy_from_slice(&[-0.0, 1e4, -1e4]);
        let out0 = test_values(rows * hd, 16, 2.0);
        type RelChunk =
            fn(&mut [f32], usize, ScoreTerms<'_>, &mut [f32], &mut [f32], &mut [f32], usize);
        for rel in [true, false] {
            let run = |f: RelChunk| {
                let (mut a, mut b) = (chunk_a.clone(), chunk_b.clone());
                let mut maxes = vec![f32::NEG_INFINITY; rows];
                let mut sums = vec![0f32; rows];
                let mut out = out0.clone();
                let terms = |kh0| ScoreTerms {
                    scale: 0.125,
                    rel_h: if rel { &rel_h } else { &[] },
                    rel_w: if rel { &rel_w } else { &[] },
                    kw,
                    kh0,
                };
                f(
                    &mut a,
                    3 * kw,
                    terms(0),
                    &mut maxes,
                    &mut sums,
                    &mut out,
                    hd,
                );
                f(
                    &mut b,
                    4 * kw,
                    terms(3),
                    &mut maxes,
                    &mut sums,
                    &mut out,
                    hd,
                );
                [a, b, maxes, sums, out].concat()
            };
            let what = if rel {
                "rel_softmax_chunk"
            } else {
                "rel_softmax_chunk (no rel)"
            };
            let want = compare_builds(what, rel_softmax_chunk::on, run);
            assert_eq!(run(rel_softmax_chunk), want);
            assert!(want.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn softmaxes_match_f64_and_each_other() {
        let (t, n) = (7usize, 37usize);
        let data: Vec<f32> = (0..t * n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.3)
            .collect();
        // Rows of n (softmax_rows) against f64.
        let mut rows = data.clone();
        softmax_rows(&mut rows, n, 1.0);
        for (r, got) in data.chunks(n).zip(rows.chunks(n)) {
            let m = r
                .iter()
                .fold(f64::NEG_INFINITY, |a, &v| a.max(f64::from(v)));
            let z: f64 = r.iter().map(|&v| (f64::from(v) - m).exp()).sum();
            for (&v, &g) in r.iter().zip(got) {
                let want = (f64::from(v) - m).exp() / z;
                assert!((f64::from(g) - want).abs() < 1e-6, "{g} vs {want}");
            }
        }
        // Columns of a t × n block (softmax_cols) equal rows of its transpose.
        let mut cols = data.clone();
        softmax_cols(&mut cols, t, n);
        let mut tr: Vec<f32> = (0..n * t).map(|i| data[(i % t) * n + i / t]).collect();
        softmax_rows(&mut tr, t, 1.0);
        for (i, v) in tr.iter().enumerate() {
            let (c, r) = (i / t, i % t);
            assert!((v - cols[r * n + c]).abs() < 1e-7);
        }
    }
}
