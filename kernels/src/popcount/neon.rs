//! aarch64 NEON implementations of the counting kernels.
//!
//! Every word count is `vcntq_u8` (per-byte popcounts of 16 bytes), the
//! bytes of several vectors added while they cannot overflow a byte, then
//! widened pairwise (`vpadalq_u8` into `u16` lanes, `vpaddlq_u16` and
//! `vpadalq_u32` into `u64` lanes) and reduced once at the end.
//!
//! NEON is part of every aarch64 target Rust supports, so the parent module's
//! `is_aarch64_feature_detected!("neon")` check cannot fail there; it is
//! kept so that this path is chosen the way the x86-64 paths are. Every
//! `#[target_feature]` function here is private and reached only through
//! the safe wrappers in [`neon_kernels`], which `popcount::neon()` calls
//! only after that check.

use super::{Kernels, Path, Window};
use crate::pairwise::columns::{scan, AndAcc, Columns, Hit, IvAcc};
use std::arch::aarch64::*;
use std::ops::Range;

/// 8-word chunks whose byte counts are summed in one `u16` accumulator
/// before it is widened into the `u64` lanes: a chunk adds at most
/// `2 × 4 × 8 = 64` to each `u16` lane, and `1024 × 64 = 65 536` would
/// overflow, so 512 chunks (at most 32 768) stay well inside.
const CHUNKS_PER_FLUSH: usize = 512;

/// Loads the two words of `p`.
#[target_feature(enable = "neon")]
#[inline]
fn load2(p: &[u64; 2]) -> uint64x2_t {
    // SAFETY: `p` holds exactly 2 initialised u64 (16 bytes); `vld1q_u64`
    // has no alignment requirement beyond the element's, which a `u64`
    // array has.
    unsafe { vld1q_u64(p.as_ptr()) }
}

/// Loads the eight words of `p` as four vectors.
#[target_feature(enable = "neon")]
#[inline]
fn load8(p: &[u64; 8]) -> [uint64x2_t; 4] {
    let (pairs, _) = p.as_chunks::<2>();
    let mut v = [vdupq_n_u64(0); 4];
    for (d, s) in v.iter_mut().zip(pairs) {
        *d = load2(s);
    }
    v
}

/// Loads the eight `u16` of `p`.
#[target_feature(enable = "neon")]
#[inline]
fn load_u16(p: &[u16; 8]) -> uint16x8_t {
    // SAFETY: `p` holds exactly 8 initialised u16 (16 bytes), aligned as
    // `u16`, all `vld1q_u16` reads.
    unsafe { vld1q_u16(p.as_ptr()) }
}

/// `x`, `x & y` or `x & !y` for `OP` 0, 1 or 2.
#[target_feature(enable = "neon")]
#[inline]
fn combine<const OP: u8>(x: uint64x2_t, y: uint64x2_t) -> uint64x2_t {
    match OP {
        0 => x,
        1 => vandq_u64(x, y),
        _ => vbicq_u64(x, y),
    }
}

/// Per-byte popcounts of a vector (each byte at most 8).
#[target_feature(enable = "neon")]
#[inline]
fn cnt(x: uint64x2_t) -> uint8x16_t {
    vcntq_u8(vreinterpretq_u8_u64(x))
}

/// `x`, `x & y` or `x & !y` for `OP` 0, 1 or 2, one word.
#[inline(always)]
fn combine_word<const OP: u8>(x: u64, y: u64) -> u64 {
    match OP {
        0 => x,
        1 => x & y,
        _ => x & !y,
    }
}

/// Adds the set bits of `a`, `a & b` or `a & !b` (`OP` 0, 1 or 2; the
/// common prefix of the slices for 1 and 2, `b` unused for 0) to the two
/// `u64` lanes of `acc`; a last odd word is counted apart and returned
/// beside the lanes. Whole 8-word chunks go through four vectors per step,
/// the last 0–3 pairs of words through one vector each.
#[target_feature(enable = "neon")]
#[inline]
fn count_into<const OP: u8>(mut acc: uint64x2_t, a: &[u64], b: &[u64]) -> (uint64x2_t, u64) {
    let n = if OP == 0 {
        a.len()
    } else {
        a.len().min(b.len())
    };
    let a = a.get(..n).unwrap_or(&[]);
    // With OP 0, `b` is never combined in: iterate `a` twice instead.
    let b = if OP == 0 {
        a
    } else {
        b.get(..n).unwrap_or(&[])
    };
    let (a8, a_rest) = a.as_chunks::<8>();
    let (b8, b_rest) = b.as_chunks::<8>();
    for (ca, cb) in a8.chunks(CHUNKS_PER_FLUSH).zip(b8.chunks(CHUNKS_PER_FLUSH)) {
        let mut acc16 = vdupq_n_u16(0);
        for (xa, xb) in ca.iter().zip(cb) {
            let x = load8(xa);
            let y = if OP == 0 { x } else { load8(xb) };
            // Four byte counts of at most 8 each: at most 32 a byte.
            let c01 = vaddq_u8(
                cnt(combine::<OP>(x[0], y[0])),
                cnt(combine::<OP>(x[1], y[1])),
            );
            let c23 = vaddq_u8(
                cnt(combine::<OP>(x[2], y[2])),
                cnt(combine::<OP>(x[3], y[3])),
            );
            acc16 = vpadalq_u8(acc16, vaddq_u8(c01, c23));
        }
        acc = vpadalq_u32(acc, vpaddlq_u16(acc16));
    }
    let (a2, a_last) = a_rest.as_chunks::<2>();
    let (b2, b_last) = b_rest.as_chunks::<2>();
    if !a2.is_empty() {
        // At most 3 pairs: at most 24 a byte.
        let mut c = vdupq_n_u8(0);
        for (xa, xb) in a2.iter().zip(b2) {
            let x = load2(xa);
            let y = if OP == 0 { x } else { load2(xb) };
            c = vaddq_u8(c, cnt(combine::<OP>(x, y)));
        }
        acc = vpadalq_u32(acc, vpaddlq_u16(vpaddlq_u8(c)));
    }
    let t = a_last
        .iter()
        .zip(b_last)
        .map(|(&x, &y)| combine_word::<OP>(x, y).count_ones() as u64)
        .sum();
    (acc, t)
}

/// Set bits of `a`, `a & b` or `a & !b` (`OP` 0, 1 or 2).
#[target_feature(enable = "neon")]
fn count_neon<const OP: u8>(a: &[u64], b: &[u64]) -> u64 {
    let (v, t) = count_into::<OP>(vdupq_n_u64(0), a, b);
    vaddvq_u64(v).wrapping_add(t)
}

/// [`Kernels::and_popcount_window`]: every row counted into the same
/// lanes, reduced once (window rows are often only a few words long).
#[target_feature(enable = "neon")]
fn window_neon(a: &[u64], b: &[u64], w: Window) -> u64 {
    let mut v = vdupq_n_u64(0);
    let mut t = 0u64;
    super::for_window_rows(a, b, w, |x, y| {
        let (nv, nt) = count_into::<1>(v, x, y);
        v = nv;
        t = t.wrapping_add(nt);
    });
    vaddvq_u64(v).wrapping_add(t)
}

/// NEON pair-scan accumulator: the runs' `a & b` counts in two `u64`
/// lanes ([`count_into`]) and their last odd words in a scalar, reduced
/// once per pair.
///
/// Only built inside [`scan_neon`], which runs only where NEON was detected
/// (and NEON is baseline on aarch64): that is what makes the intrinsic
/// calls of its (always inlined) methods sound.
#[derive(Clone, Copy)]
struct NeonAcc(uint64x2_t, u64);

impl AndAcc for NeonAcc {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (NEON detected).
        NeonAcc(unsafe { vdupq_n_u64(0) }, 0)
    }
    #[inline(always)]
    fn add(self, a: &[u64], b: &[u64]) -> Self {
        // SAFETY: see the type's comment (NEON detected).
        let (v, t) = unsafe { count_into::<1>(self.0, a, b) };
        NeonAcc(v, self.1.wrapping_add(t))
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (NEON detected).
        unsafe { vaddvq_u64(self.0) }.wrapping_add(self.1)
    }
}

/// NEON interval accumulator: 16 rows per step in `u16` lanes (`min`/`max`,
/// saturating subtraction for `max(0, ·)`), widened pairwise into `u32`
/// lanes with `vpadalq_u16`; then at most one 8-row step, the last 0–7
/// rows one by one.
///
/// Only built inside [`scan_neon`], which runs only where NEON was detected
/// (and NEON is baseline on aarch64): that is what makes the intrinsic
/// calls of its (always inlined) methods sound.
#[derive(Clone, Copy)]
struct NeonIv(uint32x4_t, u64);

/// Loads the sixteen `u16` of `p` as two vectors.
#[target_feature(enable = "neon")]
#[inline]
fn load_u16x16(p: &[u16; 16]) -> [uint16x8_t; 2] {
    let (halves, _) = p.as_chunks::<8>();
    let mut v = [vdupq_n_u16(0); 2];
    for (d, s) in v.iter_mut().zip(halves) {
        *d = load_u16(s);
    }
    v
}

/// `max(0, min(ea, eb) − max(sa, sb))` per `u16` lane.
#[target_feature(enable = "neon")]
#[inline]
fn overlap(sa: uint16x8_t, ea: uint16x8_t, sb: uint16x8_t, eb: uint16x8_t) -> uint16x8_t {
    vqsubq_u16(vminq_u16(ea, eb), vmaxq_u16(sa, sb))
}

/// The interval overlaps of [`IvAcc::add`] (the common prefix of the four
/// slices): 16-row groups into two `u32` accumulators, then at most one
/// 8-row group, all summed into `acc`; the last 0–7 rows are returned
/// beside it.
#[target_feature(enable = "neon")]
#[inline]
fn iv_into(acc: uint32x4_t, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> (uint32x4_t, u64) {
    let n = sa.len().min(ea.len()).min(sb.len()).min(eb.len());
    let (sa, ea) = (sa.get(..n).unwrap_or(&[]), ea.get(..n).unwrap_or(&[]));
    let (sb, eb) = (sb.get(..n).unwrap_or(&[]), eb.get(..n).unwrap_or(&[]));
    let ((sa16, sa_r), (ea16, ea_r)) = (sa.as_chunks::<16>(), ea.as_chunks::<16>());
    let ((sb16, sb_r), (eb16, eb_r)) = (sb.as_chunks::<16>(), eb.as_chunks::<16>());
    let (mut acc0, mut acc1) = (acc, vdupq_n_u32(0));
    for ((sa, ea), (sb, eb)) in sa16.iter().zip(ea16).zip(sb16.iter().zip(eb16)) {
        let ([sa0, sa1], [ea0, ea1]) = (load_u16x16(sa), load_u16x16(ea));
        let ([sb0, sb1], [eb0, eb1]) = (load_u16x16(sb), load_u16x16(eb));
        acc0 = vpadalq_u16(acc0, overlap(sa0, ea0, sb0, eb0));
        acc1 = vpadalq_u16(acc1, overlap(sa1, ea1, sb1, eb1));
    }
    let ((sa8, sa_r), (ea8, ea_r)) = (sa_r.as_chunks::<8>(), ea_r.as_chunks::<8>());
    let ((sb8, sb_r), (eb8, eb_r)) = (sb_r.as_chunks::<8>(), eb_r.as_chunks::<8>());
    for ((sa, ea), (sb, eb)) in sa8.iter().zip(ea8).zip(sb8.iter().zip(eb8)) {
        let d = overlap(load_u16(sa), load_u16(ea), load_u16(sb), load_u16(eb));
        acc0 = vpadalq_u16(acc0, d);
    }
    let mut t = 0u64;
    for (((&sa, &ea), &sb), &eb) in sa_r.iter().zip(ea_r).zip(sb_r).zip(eb_r) {
        t += ea.min(eb).saturating_sub(sa.max(sb)) as u64;
    }
    (vaddq_u32(acc0, acc1), t)
}

impl IvAcc for NeonIv {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (NEON detected).
        NeonIv(unsafe { vdupq_n_u32(0) }, 0)
    }
    #[inline(always)]
    fn add(self, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> Self {
        // SAFETY: see the type's comment (NEON detected).
        let (v, t) = unsafe { iv_into(self.0, sa, ea, sb, eb) };
        NeonIv(v, self.1.wrapping_add(t))
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (NEON detected). The u32 lanes
        // hold partial sums of one pair's overlap, which fits in i32 (see
        // `IvAcc`); `vaddlvq_u32` widens them before adding.
        unsafe { vaddlvq_u32(self.0) }.wrapping_add(self.1)
    }
}

#[target_feature(enable = "neon")]
fn scan_neon(a: &Columns, b: &Columns, upper: bool, rows: Range<usize>, hits: &mut Vec<Hit>) {
    scan::<NeonAcc, NeonIv>(a, b, upper, rows, hits)
}

/// The NEON set. Only `popcount::neon()` calls this, after detecting
/// "neon".
pub(super) fn neon_kernels() -> Kernels {
    // SAFETY (all five wrappers): only called by `popcount::neon()` after
    // detecting "neon".
    Kernels {
        path: Path::Neon,
        popcount: |w| unsafe { count_neon::<0>(w, &[]) },
        and_popcount: |a, b| unsafe { count_neon::<1>(a, b) },
        and_not_popcount: |a, b| unsafe { count_neon::<2>(a, b) },
        and_popcount_window: |a, b, w| unsafe { window_neon(a, b, w) },
        pair_scan: |a, b, u, r, h| unsafe { scan_neon(a, b, u, r, h) },
    }
}

#[cfg(test)]
mod tests {
    //! The NEON functions against the scalar references at the lengths where
    //! their steps change: 0–80 words (8-word chunks, 0–3 pairs, an odd
    //! word), runs long enough to flush the `u16` lanes several times, and
    //! windows whose rows touch or cross the ends of the buffers.

    #![allow(clippy::expect_used)]

    use super::*;
    use crate::pairwise::columns::{ScalarAcc, ScalarIv};
    use crate::popcount::{
        and_not_popcount_scalar, and_popcount_scalar, and_popcount_window_scalar, popcount_scalar,
    };

    /// The NEON set; NEON is baseline on aarch64, so its absence is a bug
    /// of the detection and fails here rather than skipping.
    fn k() -> Kernels {
        assert!(std::arch::is_aarch64_feature_detected!("neon"));
        crate::popcount::neon().expect("popcount::neon() is None on aarch64")
    }

    fn rng(seed: u64) -> impl FnMut() -> u64 {
        let mut s = seed | 1;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        }
    }

    /// Random words, sparse words, all ones and all zeros, 300 of each.
    fn buffers() -> Vec<Vec<u64>> {
        let mut r = rng(7);
        let random: Vec<u64> = (0..300).map(|_| r()).collect();
        let sparse: Vec<u64> = (0..300).map(|_| r() & r() & r()).collect();
        vec![random, sparse, vec![!0; 300], vec![0; 300]]
    }

    #[test]
    fn counts_equal_scalar_at_every_length_and_offset() {
        let k = k();
        let bufs = buffers();
        let mut checked = 0;
        for a in &bufs {
            for b in &bufs {
                for off in 0..3 {
                    for n in 0..=80 {
                        let x = &a[off..off + n];
                        // `b` both as long as `a` and longer and shorter.
                        for m in [n, n + 5, n.saturating_sub(3)] {
                            let y = &b[1..1 + m];
                            assert_eq!((k.popcount)(x), popcount_scalar(x), "n {n}");
                            assert_eq!(
                                (k.and_popcount)(x, y),
                                and_popcount_scalar(x, y),
                                "n {n} m {m}"
                            );
                            assert_eq!(
                                (k.and_not_popcount)(x, y),
                                and_not_popcount_scalar(x, y),
                                "n {n} m {m}"
                            );
                            assert_eq!(
                                (k.and_not_popcount)(y, x),
                                and_not_popcount_scalar(y, x),
                                "n {n} m {m}"
                            );
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert_eq!(checked, 16 * 3 * 81 * 3);
        assert_eq!((k.popcount)(&[]), 0);
        assert_eq!((k.and_popcount)(&[], &[!0; 9]), 0);
        assert_eq!((k.and_not_popcount)(&[!0; 9], &[]), 0);
        assert_eq!((k.and_popcount)(&[!0; 9], &[!0; 8]), 8 * 64);
    }

    #[test]
    fn long_runs_flush_the_byte_lanes_in_time() {
        // All ones drives every `u16` lane to its bound: a flush interval
        // of more than 1023 chunks would wrap and lose counts.
        let k = k();
        let chunk = CHUNKS_PER_FLUSH * 8;
        let ones = vec![!0u64; 3 * chunk + 11];
        let zeros = vec![0u64; ones.len()];
        for n in [chunk - 1, chunk, chunk + 1, 2 * chunk + 8, ones.len()] {
            let (x, z) = (&ones[..n], &zeros[..n]);
            let all = 64 * n as u64;
            assert_eq!((k.popcount)(x), all, "{n}");
            assert_eq!((k.and_popcount)(x, x), all, "{n}");
            assert_eq!((k.and_not_popcount)(x, z), all, "{n}");
            assert_eq!((k.and_not_popcount)(x, x), 0, "{n}");
            assert_eq!((k.and_popcount)(x, z), 0, "{n}");
        }
        let mut r = rng(11);
        let big: Vec<u64> = (0..ones.len()).map(|_| r()).collect();
        let other: Vec<u64> = (0..ones.len()).map(|_| r()).collect();
        assert_eq!((k.popcount)(&big), popcount_scalar(&big));
        assert_eq!(
            (k.and_popcount)(&big, &other),
            and_popcount_scalar(&big, &other)
        );
        assert_eq!(
            (k.and_not_popcount)(&big, &other),
            and_not_popcount_scalar(&big, &other)
        );
    }

    #[test]
    fn windows_equal_scalar_at_the_buffer_ends() {
        let k = k();
        let bufs = buffers();
        let (a, b) = (&bufs[0][..250], &bufs[1][..]);
        let (ones, n) = (&bufs[2][..], a.len().min(b.len()));
        let win = |start, stride, len, rows| Window {
            start,
            stride,
            len,
            rows,
        };
        let mut windows = vec![
            // The last row ends exactly at the shorter buffer's end...
            win(n - 9 - 4 * 20, 20, 9, 5),
            // ... or one word past it (that row and later ones end the sum).
            win(n - 9 - 4 * 20 + 1, 20, 9, 5),
            win(0, 0, 17, 6),
            win(0, 10, 0, 30),
            win(3, 11, 9, 0),
            win(n, 1, 0, 3),
            win(n, 1, 1, 3),
            win(n + 1, 0, 0, 3),
            win(usize::MAX, 1, 1, 2),
            win(5, usize::MAX, 3, 4),
            win(5, 7, usize::MAX, 4),
            win(0, n, n, 2),
        ];
        for start in [0, 1, 7, 8, 9] {
            for len in [1, 2, 3, 7, 8, 9, 15, 16, 17, 25] {
                for stride in [len, len + 1, 40] {
                    windows.push(win(start, stride, len, 300));
                }
            }
        }
        for w in windows {
            assert_eq!(
                (k.and_popcount_window)(a, b, w),
                and_popcount_window_scalar(a, b, w),
                "{w:?}"
            );
            assert_eq!(
                (k.and_popcount_window)(b, a, w),
                and_popcount_window_scalar(b, a, w),
                "{w:?}"
            );
        }
        // Independent of the scalar reference: rows of ones in a 300-word
        // buffer; the tenth row ends at word 300 (counted) or 301 (not).
        assert_eq!(
            (k.and_popcount_window)(ones, ones, win(18, 30, 12, 10)),
            10 * 12 * 64
        );
        assert_eq!(
            (k.and_popcount_window)(ones, ones, win(19, 30, 12, 10)),
            9 * 12 * 64
        );
        assert_eq!((k.and_popcount_window)(ones, &[], win(0, 1, 1, 1)), 0);
    }

    #[test]
    fn pair_accumulators_equal_the_scalar_ones() {
        // NEON detected (asserted by `k`), so building the accumulators
        // here is as sound as inside `scan_neon`.
        let _ = k();
        let mut r = rng(23);
        let words: Vec<u64> = (0..400).map(|_| r() & r()).collect();
        let coords: Vec<u16> = (0..800).map(|_| (r() % 200) as u16).collect();
        for case in 0..300 {
            let (mut acc, mut want) = (NeonAcc::zero(), ScalarAcc::zero());
            let (mut iv, mut want_iv) = (NeonIv::zero(), ScalarIv::zero());
            for _ in 0..1 + case % 5 {
                let (i, j) = ((r() % 200) as usize, (r() % 200) as usize);
                let (n, m) = ((r() % 60) as usize, (r() % 60) as usize);
                let (x, y) = (
                    &words[i..i + n],
                    &words[j..j + if case % 3 == 0 { n } else { m }],
                );
                acc = acc.add(x, y);
                want = want.add(x, y);
                let q = |o: usize, len: usize| &coords[o..o + len];
                let (o, p) = ((r() % 300) as usize, (r() % 300) as usize);
                let lens = [n, n, if case % 2 == 0 { n } else { m }, n];
                let (sa, ea) = (q(o, lens[0]), q(o + 400, lens[1]));
                let (sb, eb) = (q(p, lens[2]), q(p + 400, lens[3]));
                iv = iv.add(sa, ea, sb, eb);
                want_iv = want_iv.add(sa, ea, sb, eb);
            }
            assert_eq!(acc.total(), want.total(), "case {case}");
            assert_eq!(iv.total(), want_iv.total(), "case {case}");
        }
        // Intervals: nested, touching, disjoint, empty, reversed, at the
        // coordinate bound; 37 rows (two 16-row steps, no 8-row step, 5
        // single rows) and 24 rows (one of each step but the single rows).
        for rows in [37usize, 24, 8, 7, 1, 0] {
            let pick = |v: [u16; 6]| -> Vec<u16> { (0..rows).map(|i| v[i % 6]).collect() };
            let sa = pick([0, 10, 5, 20, 32767, 100]);
            let ea = pick([100, 20, 5, 30, 32768, 90]);
            let sb = pick([10, 20, 0, 0, 0, 0]);
            let eb = pick([50, 40, 9, 20, 32768, 65535]);
            let got = NeonIv::zero().add(&sa, &ea, &sb, &eb).total();
            assert_eq!(got, ScalarIv::zero().add(&sa, &ea, &sb, &eb).total());
            let per_six = [40u64, 0, 0, 0, 1, 0];
            let want: u64 = (0..rows).map(|i| per_six[i % 6]).sum();
            assert_eq!(got, want, "{rows} rows");
        }
        assert_eq!(NeonAcc::zero().add(&[!0; 21], &[!0; 20]).total(), 20 * 64);
    }
}
