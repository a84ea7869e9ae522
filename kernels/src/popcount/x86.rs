//! x86-64 implementations of the counting kernels.
//!
//! Every `#[target_feature]` function here is private and reached only
//! through the safe wrappers in the `*_kernels()` constructors, which the
//! parent module calls only after `is_x86_feature_detected!` confirmed every
//! feature the function enables.

use super::{Kernels, Path, Window};
use crate::pairwise::columns::{scan, AndAcc, Columns, Hit, IvAcc, ScalarAcc, ScalarIv};
use std::arch::x86_64::*;
use std::ops::Range;

/// Start and end of row `r` of a window, if it lies inside `len` words.
#[inline(always)]
fn window_row(w: &Window, r: usize, len_a: usize, len_b: usize) -> Option<(usize, usize)> {
    let s = r.checked_mul(w.stride)?.checked_add(w.start)?;
    let e = s.checked_add(w.len)?;
    (e <= len_a && e <= len_b).then_some((s, e))
}

// ------------------------------------------------------------------ POPCNT

#[target_feature(enable = "popcnt")]
fn pc_popcnt(w: &[u64]) -> u64 {
    w.iter().map(|x| x.count_ones() as u64).sum()
}

#[target_feature(enable = "popcnt")]
fn and_popcnt(a: &[u64], b: &[u64]) -> u64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x & y).count_ones() as u64)
        .sum()
}

#[target_feature(enable = "popcnt")]
fn andnot_popcnt(a: &[u64], b: &[u64]) -> u64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x & !y).count_ones() as u64)
        .sum()
}

#[target_feature(enable = "popcnt")]
fn window_popcnt(a: &[u64], b: &[u64], w: Window) -> u64 {
    let mut t = 0;
    for r in 0..w.rows {
        let Some((s, e)) = window_row(&w, r, a.len(), b.len()) else {
            break;
        };
        t += and_popcnt(&a[s..e], &b[s..e]);
    }
    t
}

/// The pair scan with `u64::count_ones` compiled to `POPCNT`.
#[target_feature(enable = "popcnt")]
fn scan_popcnt(a: &Columns, b: &Columns, upper: bool, rows: Range<usize>, hits: &mut Vec<Hit>) {
    scan::<ScalarAcc, ScalarIv>(a, b, upper, rows, hits)
}

pub(super) fn popcnt_kernels() -> Kernels {
    // SAFETY (all four wrappers): this constructor is only called by
    // `popcount::popcnt()`/`avx2()`/`avx512()` after detecting "popcnt".
    Kernels {
        path: Path::Popcnt,
        popcount: |w| unsafe { pc_popcnt(w) },
        and_popcount: |a, b| unsafe { and_popcnt(a, b) },
        and_not_popcount: |a, b| unsafe { andnot_popcnt(a, b) },
        and_popcount_window: |a, b, w| unsafe { window_popcnt(a, b, w) },
        pair_scan: |a, b, u, r, h| unsafe { scan_popcnt(a, b, u, r, h) },
    }
}

// -------------------------------------------------------------------- AVX2

/// Per-64-bit-lane popcounts of a 256-bit vector (nibble table + `vpsadbw`).
#[target_feature(enable = "avx2")]
#[inline]
fn popcnt256(v: __m256i) -> __m256i {
    let lut = _mm256_setr_epi8(
        0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3,
        3, 4,
    );
    let low = _mm256_set1_epi8(0x0f);
    let lo = _mm256_and_si256(v, low);
    let hi = _mm256_and_si256(_mm256_srli_epi16::<4>(v), low);
    let cnt = _mm256_add_epi8(_mm256_shuffle_epi8(lut, lo), _mm256_shuffle_epi8(lut, hi));
    _mm256_sad_epu8(cnt, _mm256_setzero_si256())
}

#[target_feature(enable = "avx2")]
#[inline]
fn hsum256(v: __m256i) -> u64 {
    let lo = _mm256_castsi256_si128(v);
    let hi = _mm256_extracti128_si256::<1>(v);
    let s = _mm_add_epi64(lo, hi);
    (_mm_cvtsi128_si64(s) as u64).wrapping_add(_mm_extract_epi64::<1>(s) as u64)
}

/// Loads 4 words at `p[i..i + 4]`.
#[target_feature(enable = "avx2")]
#[inline]
fn load256(p: &[u64], i: usize) -> __m256i {
    debug_assert!(i + 4 <= p.len());
    let chunk = &p[i..i + 4];
    // SAFETY: `chunk` holds exactly 4 initialised u64 (32 bytes); loadu has
    // no alignment requirement.
    unsafe { _mm256_loadu_si256(chunk.as_ptr().cast()) }
}

/// `op` selects the combination: 0 = a, 1 = a & b, 2 = a & !b.
#[target_feature(enable = "avx2,popcnt")]
#[inline]
fn count_avx2<const OP: u8>(a: &[u64], b: &[u64]) -> u64 {
    let n = if OP == 0 {
        a.len()
    } else {
        a.len().min(b.len())
    };
    let mut acc0 = _mm256_setzero_si256();
    let mut acc1 = _mm256_setzero_si256();
    let mut i = 0;
    while i + 8 <= n {
        let (mut x0, mut x1) = (load256(a, i), load256(a, i + 4));
        if OP == 1 {
            x0 = _mm256_and_si256(x0, load256(b, i));
            x1 = _mm256_and_si256(x1, load256(b, i + 4));
        } else if OP == 2 {
            x0 = _mm256_andnot_si256(load256(b, i), x0);
            x1 = _mm256_andnot_si256(load256(b, i + 4), x1);
        }
        acc0 = _mm256_add_epi64(acc0, popcnt256(x0));
        acc1 = _mm256_add_epi64(acc1, popcnt256(x1));
        i += 8;
    }
    if i + 4 <= n {
        let mut x = load256(a, i);
        if OP == 1 {
            x = _mm256_and_si256(x, load256(b, i));
        } else if OP == 2 {
            x = _mm256_andnot_si256(load256(b, i), x);
        }
        acc0 = _mm256_add_epi64(acc0, popcnt256(x));
        i += 4;
    }
    let mut t = hsum256(_mm256_add_epi64(acc0, acc1));
    while i < n {
        let x = match OP {
            0 => a[i],
            1 => a[i] & b[i],
            _ => a[i] & !b[i],
        };
        t += x.count_ones() as u64;
        i += 1;
    }
    t
}

#[target_feature(enable = "avx2,popcnt")]
fn window_avx2(a: &[u64], b: &[u64], w: Window) -> u64 {
    let mut t = 0;
    for r in 0..w.rows {
        let Some((s, e)) = window_row(&w, r, a.len(), b.len()) else {
            break;
        };
        t += count_avx2::<1>(&a[s..e], &b[s..e]);
    }
    t
}

/// AVX2 pair-scan accumulator: 4-word chunks through [`popcnt256`] into
/// a vector, the last 0–3 words with `POPCNT`.
///
/// Only built inside [`scan_avx2`], which runs only where AVX2 and POPCNT
/// were detected: that is what makes the `unsafe` intrinsic calls of its
/// (always inlined) methods sound.
#[derive(Clone, Copy)]
struct Avx2Acc(__m256i, u64);

impl AndAcc for Avx2Acc {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (AVX2 detected).
        Avx2Acc(unsafe { _mm256_setzero_si256() }, 0)
    }
    #[inline(always)]
    fn add(self, a: &[u64], b: &[u64]) -> Self {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        let Avx2Acc(mut v, mut t) = self;
        let mut i = 0;
        while i + 4 <= n {
            // SAFETY: see the type's comment (AVX2 detected); `load256`
            // reads `i..i + 4`, inside both slices.
            v = unsafe {
                _mm256_add_epi64(v, popcnt256(_mm256_and_si256(load256(a, i), load256(b, i))))
            };
            i += 4;
        }
        for (x, y) in a[i..].iter().zip(&b[i..]) {
            t += (x & y).count_ones() as u64;
        }
        Avx2Acc(v, t)
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (AVX2 detected).
        unsafe { hsum256(self.0) }.wrapping_add(self.1)
    }
}

/// AVX2 interval accumulator: 16 rows per step in `u16` lanes
/// (`min`/`max`, saturating subtraction for `max(0, ·)`), widened pairwise
/// into `i32` lanes with `vpmaddwd`; the last 0–15 rows one by one.
///
/// Only built inside [`scan_avx2`], which runs only where AVX2 was
/// detected: that is what makes its (always inlined) intrinsics sound.
#[derive(Clone, Copy)]
struct Avx2Iv(__m256i, u64);

/// Loads 16 `u16` at `p[i..i + 16]`.
#[target_feature(enable = "avx2")]
#[inline]
fn load256_u16(p: &[u16], i: usize) -> __m256i {
    let chunk = &p[i..i + 16];
    // SAFETY: `chunk` holds exactly 16 initialised u16 (32 bytes); loadu
    // has no alignment requirement.
    unsafe { _mm256_loadu_si256(chunk.as_ptr().cast()) }
}

impl IvAcc for Avx2Iv {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (AVX2 detected).
        Avx2Iv(unsafe { _mm256_setzero_si256() }, 0)
    }
    #[inline(always)]
    fn add(self, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> Self {
        let n = sa.len().min(ea.len()).min(sb.len()).min(eb.len());
        let Avx2Iv(mut v, mut t) = self;
        let mut i = 0;
        while i + 16 <= n {
            // SAFETY: see the type's comment (AVX2 detected); the loads
            // read `i..i + 16`, inside all four slices.
            v = unsafe {
                let e = _mm256_min_epu16(load256_u16(ea, i), load256_u16(eb, i));
                let s = _mm256_max_epu16(load256_u16(sa, i), load256_u16(sb, i));
                let d = _mm256_subs_epu16(e, s);
                _mm256_add_epi32(v, _mm256_madd_epi16(d, _mm256_set1_epi16(1)))
            };
            i += 16;
        }
        while i < n {
            t += ea[i].min(eb[i]).saturating_sub(sa[i].max(sb[i])) as u64;
            i += 1;
        }
        Avx2Iv(v, t)
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (AVX2 detected). The i32 lanes are
        // non-negative (see `IvAcc`), so widening them is exact.
        unsafe {
            let lo = _mm256_cvtepu32_epi64(_mm256_castsi256_si128(self.0));
            let hi = _mm256_cvtepu32_epi64(_mm256_extracti128_si256::<1>(self.0));
            hsum256(_mm256_add_epi64(lo, hi))
        }
        .wrapping_add(self.1)
    }
}

#[target_feature(enable = "avx2,popcnt")]
fn scan_avx2(a: &Columns, b: &Columns, upper: bool, rows: Range<usize>, hits: &mut Vec<Hit>) {
    scan::<Avx2Acc, Avx2Iv>(a, b, upper, rows, hits)
}

pub(super) fn avx2_kernels() -> Kernels {
    // SAFETY (all four wrappers): only called by `popcount::avx2()` after
    // detecting "avx2" and "popcnt".
    Kernels {
        path: Path::Avx2,
        popcount: |w| unsafe { count_avx2::<0>(w, &[]) },
        and_popcount: |a, b| unsafe { count_avx2::<1>(a, b) },
        and_not_popcount: |a, b| unsafe { count_avx2::<2>(a, b) },
        and_popcount_window: |a, b, w| unsafe { window_avx2(a, b, w) },
        pair_scan: |a, b, u, r, h| unsafe { scan_avx2(a, b, u, r, h) },
    }
}

// ----------------------------------------------------------------- AVX-512

/// Loads 8 words at `p[i..i + 8]`.
#[target_feature(enable = "avx512f")]
#[inline]
fn load512(p: &[u64], i: usize) -> __m512i {
    debug_assert!(i + 8 <= p.len());
    let chunk = &p[i..i + 8];
    // SAFETY: `chunk` holds exactly 8 initialised u64 (64 bytes); loadu has
    // no alignment requirement.
    unsafe { _mm512_loadu_si512(chunk.as_ptr().cast()) }
}

/// Loads the `p.len() - i < 8` words from `i` on, zeroing the other lanes.
#[target_feature(enable = "avx512f")]
#[inline]
fn load512_tail(p: &[u64], i: usize) -> __m512i {
    let rest = &p[i.min(p.len())..];
    let k: __mmask8 = ((1u16 << rest.len().min(8)) - 1) as u8;
    // SAFETY: the mask enables exactly the first `rest.len()` (< 8 or
    // clamped to 8) lanes, all inside `rest`; masked-off lanes are not read
    // (AVX-512 masked loads suppress faults and accesses for them).
    unsafe { _mm512_maskz_loadu_epi64(k, rest.as_ptr().cast()) }
}

#[target_feature(enable = "avx512f,avx512vpopcntdq,popcnt")]
#[inline]
fn count_avx512<const OP: u8>(a: &[u64], b: &[u64]) -> u64 {
    let n = if OP == 0 {
        a.len()
    } else {
        a.len().min(b.len())
    };
    let (a, b) = (&a[..n], if OP == 0 { b } else { &b[..n] });
    let mut acc0 = _mm512_setzero_si512();
    let mut acc1 = _mm512_setzero_si512();
    let mut i = 0;
    while i + 16 <= n {
        let (mut x0, mut x1) = (load512(a, i), load512(a, i + 8));
        if OP == 1 {
            x0 = _mm512_and_si512(x0, load512(b, i));
            x1 = _mm512_and_si512(x1, load512(b, i + 8));
        } else if OP == 2 {
            x0 = _mm512_andnot_si512(load512(b, i), x0);
            x1 = _mm512_andnot_si512(load512(b, i + 8), x1);
        }
        acc0 = _mm512_add_epi64(acc0, _mm512_popcnt_epi64(x0));
        acc1 = _mm512_add_epi64(acc1, _mm512_popcnt_epi64(x1));
        i += 16;
    }
    if i + 8 <= n {
        let mut x = load512(a, i);
        if OP == 1 {
            x = _mm512_and_si512(x, load512(b, i));
        } else if OP == 2 {
            x = _mm512_andnot_si512(load512(b, i), x);
        }
        acc0 = _mm512_add_epi64(acc0, _mm512_popcnt_epi64(x));
        i += 8;
    }
    if i < n {
        let mut x = load512_tail(a, i);
        if OP == 1 {
            x = _mm512_and_si512(x, load512_tail(b, i));
        } else if OP == 2 {
            x = _mm512_andnot_si512(load512_tail(b, i), x);
        }
        acc1 = _mm512_add_epi64(acc1, _mm512_popcnt_epi64(x));
    }
    _mm512_reduce_add_epi64(_mm512_add_epi64(acc0, acc1)) as u64
}

/// Number of leading rows of `w` that lie inside both buffers.
#[inline(always)]
fn rows_inside(w: &Window, len_a: usize, len_b: usize) -> usize {
    let n = len_a.min(len_b);
    let Some(room) = n.checked_sub(w.start).and_then(|r| r.checked_sub(w.len)) else {
        return 0;
    };
    match room.checked_div(w.stride) {
        Some(q) => w.rows.min(q.saturating_add(1)),
        None => w.rows,
    }
}

/// `(a & b)` popcounts of up to 8 words at `a[s..]`/`b[s..]` under lane mask
/// `k`, added to `acc`.
#[target_feature(enable = "avx512f,avx512vpopcntdq")]
#[inline]
fn masked_and_acc(acc: __m512i, a: &[u64], b: &[u64], k: __mmask8) -> __m512i {
    debug_assert!(a.len() >= k.count_ones() as usize && b.len() >= k.count_ones() as usize);
    // SAFETY: callers pass slices holding at least as many words as `k`
    // enables (the enabled lanes are the lowest ones); masked-off lanes are
    // neither read nor faulted on.
    let (va, vb) = unsafe {
        (
            _mm512_maskz_loadu_epi64(k, a.as_ptr().cast()),
            _mm512_maskz_loadu_epi64(k, b.as_ptr().cast()),
        )
    };
    _mm512_add_epi64(acc, _mm512_popcnt_epi64(_mm512_and_si512(va, vb)))
}

#[target_feature(enable = "avx512f,avx512vpopcntdq,popcnt")]
fn window_avx512(a: &[u64], b: &[u64], w: Window) -> u64 {
    let rows = rows_inside(&w, a.len(), b.len());
    if w.len == 0 || rows == 0 {
        return 0;
    }
    let mut acc = _mm512_setzero_si512();
    if w.len <= 8 {
        // One masked vector per operand and row; the mask is the same for
        // every row of the window.
        let k: __mmask8 = ((1u16 << w.len) - 1) as u8;
        for r in 0..rows {
            let s = w.start + r * w.stride;
            acc = masked_and_acc(acc, &a[s..s + w.len], &b[s..s + w.len], k);
        }
    } else if w.len <= 16 {
        let k: __mmask8 = ((1u16 << (w.len - 8)) - 1) as u8;
        for r in 0..rows {
            let s = w.start + r * w.stride;
            let (x, y) = (&a[s..s + w.len], &b[s..s + w.len]);
            acc = masked_and_acc(acc, x, y, 0xff);
            acc = masked_and_acc(acc, &x[8..], &y[8..], k);
        }
    } else {
        let mut t = 0;
        for r in 0..rows {
            let s = w.start + r * w.stride;
            t += count_avx512::<1>(&a[s..s + w.len], &b[s..s + w.len]);
        }
        return t;
    }
    _mm512_reduce_add_epi64(acc) as u64
}

/// AVX-512 pair-scan accumulator: 8 words per `vpopcntq`, the last 1–7
/// words through one masked load, summed in a vector that is reduced once
/// per pair.
///
/// Only built inside [`scan_avx512`], which runs only where AVX-512F,
/// VPOPCNTDQ and POPCNT were detected: that is what makes the `unsafe`
/// intrinsic calls of its (always inlined) methods sound.
#[derive(Clone, Copy)]
struct Avx512Acc(__m512i);

impl AndAcc for Avx512Acc {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (AVX-512F detected).
        Avx512Acc(unsafe { _mm512_setzero_si512() })
    }
    #[inline(always)]
    fn add(self, a: &[u64], b: &[u64]) -> Self {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        let mut v = self.0;
        let mut i = 0;
        while i + 8 <= n {
            // SAFETY: see the type's comment (features detected);
            // `load512` reads `i..i + 8`, inside both slices.
            v = unsafe {
                _mm512_add_epi64(
                    v,
                    _mm512_popcnt_epi64(_mm512_and_si512(load512(a, i), load512(b, i))),
                )
            };
            i += 8;
        }
        if i < n {
            let k: __mmask8 = ((1u16 << (n - i)) - 1) as u8;
            // SAFETY: see the type's comment; `n - i` < 8 words remain in
            // both slices and `k` enables exactly those lanes.
            v = unsafe { masked_and_acc(v, &a[i..], &b[i..], k) };
        }
        Avx512Acc(v)
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (AVX-512F detected).
        unsafe { _mm512_reduce_add_epi64(self.0) as u64 }
    }
}

/// AVX-512 interval accumulator: 32 rows per step in `u16` lanes
/// (`min`/`max`, saturating subtraction for `max(0, ·)`), widened pairwise
/// into `i32` lanes with `vpmaddwd`; the last 1–31 rows through masked
/// loads (zero lanes add nothing).
///
/// Only built inside [`scan_avx512`], which runs only where AVX-512F and
/// AVX-512BW were detected: that is what makes its (always inlined)
/// intrinsics sound.
#[derive(Clone, Copy)]
struct Avx512Iv(__m512i);

/// Loads the `min(32, p.len() - i)` `u16` from `i` on, zeroing the other
/// lanes.
#[target_feature(enable = "avx512f,avx512bw")]
#[inline]
fn load512_u16(p: &[u16], i: usize) -> __m512i {
    let rest = &p[i.min(p.len())..];
    let k: __mmask32 = if rest.len() >= 32 {
        !0
    } else {
        (1u32 << rest.len()) - 1
    };
    // SAFETY: the mask enables exactly the first `min(32, rest.len())`
    // lanes, all inside `rest`; masked-off lanes are not read.
    unsafe { _mm512_maskz_loadu_epi16(k, rest.as_ptr().cast()) }
}

impl IvAcc for Avx512Iv {
    #[inline(always)]
    fn zero() -> Self {
        // SAFETY: see the type's comment (AVX-512F detected).
        Avx512Iv(unsafe { _mm512_setzero_si512() })
    }
    #[inline(always)]
    fn add(self, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> Self {
        let n = sa.len().min(ea.len()).min(sb.len()).min(eb.len());
        let (sa, ea, sb, eb) = (&sa[..n], &ea[..n], &sb[..n], &eb[..n]);
        let mut v = self.0;
        let mut i = 0;
        while i < n {
            // SAFETY: see the type's comment (features detected); the loads
            // read inside the slices (masked at the end).
            v = unsafe {
                let e = _mm512_min_epu16(load512_u16(ea, i), load512_u16(eb, i));
                let s = _mm512_max_epu16(load512_u16(sa, i), load512_u16(sb, i));
                let d = _mm512_subs_epu16(e, s);
                _mm512_add_epi32(v, _mm512_madd_epi16(d, _mm512_set1_epi16(1)))
            };
            i += 32;
        }
        Avx512Iv(v)
    }
    #[inline(always)]
    fn total(self) -> u64 {
        // SAFETY: see the type's comment (AVX-512F detected). The i32 lanes
        // are non-negative and their sum fits in i32 (see `IvAcc`).
        unsafe { _mm512_reduce_add_epi32(self.0) as u32 as u64 }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vpopcntdq,popcnt")]
fn scan_avx512(a: &Columns, b: &Columns, upper: bool, rows: Range<usize>, hits: &mut Vec<Hit>) {
    scan::<Avx512Acc, Avx512Iv>(a, b, upper, rows, hits)
}

pub(super) fn avx512_kernels() -> Kernels {
    // SAFETY (all five wrappers): only called by `popcount::avx512()` after
    // detecting "avx512f", "avx512bw", "avx512vpopcntdq" and "popcnt".
    Kernels {
        path: Path::Avx512,
        popcount: |w| unsafe { count_avx512::<0>(w, &[]) },
        and_popcount: |a, b| unsafe { count_avx512::<1>(a, b) },
        and_not_popcount: |a, b| unsafe { count_avx512::<2>(a, b) },
        and_popcount_window: |a, b, w| unsafe { window_avx512(a, b, w) },
        pair_scan: |a, b, u, r, h| unsafe { scan_avx512(a, b, u, r, h) },
    }
}
