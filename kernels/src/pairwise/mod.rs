//! Pairwise mask statistics: intersections, IoU and subset-ratio matrices,
//! and the paper's size-subset filter (SSF).
//!
//! Every pair is first pruned by bounding boxes: only the rows and words
//! where both boxes overlap are counted, and disjoint boxes cost nothing.
//! The matrices pack each mask once and sort the masks by the left edge of
//! their boxes (`columns`), so each mask meets only the window of masks
//! whose boxes can overlap it; a pair is counted on the row intervals of
//! its masks (one or two runs a row: SAM-like masks) or, where a mask has
//! more, on the bits of their boxes. Only the non-zero pairs are written
//! (to both halves of a symmetric matrix: no mirror pass), block of rows by
//! block, each block in cache while it is written. Large matrices are
//! counted and written in parallel with rayon, small ones on the calling
//! thread. Matrices are row-major `Vec`s (`m[i * n + j]`).

use crate::bitmask::BitMask;
use crate::error::Result;
use crate::popcount::{self, Kernels, Window};
use columns::{Columns, Hit, Packing};
use rayon::prelude::*;
use std::mem::MaybeUninit;

pub(crate) mod columns;

/// `|a ∧ b|` for two masks of the same size, restricted to the rows and
/// words where both bounding boxes overlap, with the fastest popcount.
pub(crate) fn intersection_unchecked(a: &BitMask, b: &BitMask) -> u64 {
    intersection_window(popcount::best(), a, b)
}

/// The word window of `a`'s and `b`'s buffers where both boxes overlap
/// (`None` when the boxes are disjoint or either mask is empty).
fn overlap_window(a: &BitMask, b: &BitMask) -> Option<Window> {
    let (ba, bb) = (a.bbox()?, b.bbox()?);
    if !ba.overlaps(&bb) {
        return None;
    }
    let y0 = ba.y0.max(bb.y0) as usize;
    let y1 = ba.y1.min(bb.y1) as usize;
    let w0 = (ba.x0.max(bb.x0) / 64) as usize;
    let w1 = (ba.x1.min(bb.x1) as usize).div_ceil(64);
    let stride = a.words_per_row();
    Some(Window {
        start: y0 * stride + w0,
        stride,
        len: w1 - w0,
        rows: y1 - y0,
    })
}

/// Pixel count of the overlap of the two bounding boxes (0 if disjoint):
/// an upper bound of the intersection.
fn overlap_box_area(a: &BitMask, b: &BitMask) -> u64 {
    match (a.bbox(), b.bbox()) {
        (Some(ba), Some(bb)) if ba.overlaps(&bb) => {
            let w = (ba.x1.min(bb.x1) - ba.x0.max(bb.x0)) as u64;
            let h = (ba.y1.min(bb.y1) - ba.y0.max(bb.y0)) as u64;
            w * h
        }
        _ => 0,
    }
}

fn intersection_window(k: &Kernels, a: &BitMask, b: &BitMask) -> u64 {
    match overlap_window(a, b) {
        Some(w) => (k.and_popcount_window)(a.words(), b.words(), w),
        None => 0,
    }
}

/// `|a ∧ b|` counted with a chosen popcount implementation (for benches and
/// tests comparing paths); same bounding-box pruning as
/// [`BitMask::intersection`].
pub fn intersection_with(kernels: &Kernels, a: &BitMask, b: &BitMask) -> Result<u64> {
    a.check_same_size(b)?;
    Ok(intersection_window(kernels, a, b))
}

/// Fails with `SizeMismatch` unless every mask has the size of the first.
fn check_sizes<'a>(mut masks: impl Iterator<Item = &'a BitMask>) -> Result<()> {
    let Some(first) = masks.next() else {
        return Ok(());
    };
    masks.try_for_each(|m| first.check_same_size(m))
}

/// Intersection over union from counts; 0 when the union is empty.
fn iou_of(i: u64, a: u64, b: u64) -> f64 {
    let u = a + b - i;
    if u == 0 {
        0.0
    } else {
        i as f64 / u as f64
    }
}

/// Below this many mask pairs (about 500 masks) a matrix is computed on the
/// calling thread: handing the work to the pool and waiting for it costs
/// two cross-thread wake-ups, and every phase waits for its slowest part,
/// which on a loaded machine (a descheduled worker) can exceed the whole
/// count; at 300 masks (45 000 pairs, under a millisecond) the calling
/// thread alone was faster in every paired run on a shared 2-core machine.
const PARALLEL_MIN_PAIRS: usize = 1 << 17;

/// Whether a matrix over `pairs` mask pairs is worth the thread pool.
fn worth_parallel(pairs: usize) -> bool {
    pairs >= PARALLEL_MIN_PAIRS && rayon::current_num_threads() > 1
}

/// The non-zero intersections of `a × b` (`b` `None`: `a × a`, pairs
/// `i < j` only), as hits with indices into the lists, handed chunk by
/// chunk of scanned masks to `each` (on the thread that scanned them, with
/// `parallel`), whose results come back in order.
fn scan_chunks<R: Send>(
    k: &Kernels,
    a: &[BitMask],
    b: Option<&[BitMask]>,
    parallel: bool,
    packing: Packing,
    each: impl Fn(&[Hit]) -> R + Sync + Send,
) -> Vec<R> {
    let mut ca = Columns::new(a, parallel, packing);
    let cb_owned;
    let (cb, upper) = match b {
        Some(b) => {
            let mut cb = Columns::new(b, parallel, packing);
            // A pair is counted on bits when either mask needs them.
            if ca.needs_bits() {
                cb.ensure_bits(b, parallel);
            }
            if cb.needs_bits() {
                ca.ensure_bits(a, parallel);
            }
            cb_owned = cb;
            (&cb_owned, false)
        }
        None => (&ca, true),
    };
    let m = ca.len();
    let run = |rows: std::ops::Range<usize>| {
        let mut h = Vec::new();
        (k.pair_scan)(&ca, cb, upper, rows, &mut h);
        for h in &mut h {
            *h = (ca.index(h.0), cb.index(h.1), h.2);
        }
        each(&h)
    };
    if !parallel {
        return vec![run(0..m)];
    }
    // Rows in sorted order meet a similar number of partners, so equal
    // chunks balance; several per thread absorb the rest.
    let chunk = m.div_ceil(8 * rayon::current_num_threads()).max(1);
    (0..m.div_ceil(chunk))
        .into_par_iter()
        .map(|c| run(c * chunk..((c + 1) * chunk).min(m)))
        .collect()
}

/// Matrices of at least this many entries (4 MiB of `f64`: past a core's
/// private cache) are streamed out block by block ([`stream_out`]).
const STREAM_MIN_ENTRIES: usize = 1 << 19;

/// An 8-byte matrix entry (the matrices hold `u64` or `f64`).
trait Word: Copy + Send + Sync {
    /// The entry's bits (only the x86-64 streaming stores need them).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    fn bits(self) -> u64;
}

impl Word for u64 {
    fn bits(self) -> u64 {
        self
    }
}

impl Word for f64 {
    fn bits(self) -> u64 {
        self.to_bits()
    }
}

/// Copies `src` to `dst` (the common prefix) with non-temporal stores where
/// the target has them (x86-64: `MOVNTI`, part of SSE2 and so of x86-64
/// itself), so that writing a matrix larger than the caches does not first
/// read every line of it.
fn stream_out<T: Word>(dst: &mut [MaybeUninit<T>], src: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        const { assert!(std::mem::size_of::<T>() == 8 && std::mem::align_of::<T>() >= 8) };
        for (d, s) in dst.iter_mut().zip(src) {
            // SAFETY: SSE2 is part of x86-64 (the intrinsic's only feature);
            // `d` is a valid, writable place of 8 bytes aligned to 8 (the
            // assertion above), and any 8 bytes are a valid `u64`/`f64`.
            unsafe { std::arch::x86_64::_mm_stream_si64(d.as_mut_ptr().cast(), s.bits() as i64) };
        }
        // SAFETY: as above (SSE2). Orders the streamed stores before the
        // later ones, which hand the matrix on.
        unsafe { std::arch::x86_64::_mm_sfence() };
    }
    #[cfg(not(target_arch = "x86_64"))]
    for (d, s) in dst.iter_mut().zip(src) {
        d.write(*s);
    }
}

/// Matrix entries per block of rows that [`fill`] writes at once: 256 KiB
/// of `f64`, so that a block stays in the private cache while it is zeroed
/// and its entries are put in.
const BLOCK_ENTRIES: usize = 1 << 15;

/// The row-major `|a|×|b|` matrix holding `f(i, j, |a_i ∧ b_j|)` wherever
/// that intersection is non-zero and `zero` elsewhere; with `b` `None`
/// (`a × a`) each pair is counted once and written to both `(i, j)` and
/// `(j, i)`, and the diagonal is `zero` (the caller's to set).
///
/// The matrix is written once, block of rows by block (in parallel for large
/// matrices): each scanned chunk hands its entries out by block as it is
/// counted, and each block is zeroed and given its entries while in cache.
/// A matrix of a thousand masks is 8 MB, past the private caches, and
/// writing entries where they fall in the whole of it (the transposed half
/// especially) would miss the cache on most of them.
fn fill<T: Word>(
    k: &Kernels,
    a: &[BitMask],
    b: Option<&[BitMask]>,
    zero: T,
    f: impl Fn(usize, usize, u64) -> T + Sync + Send,
) -> Vec<T> {
    let (n, m) = (a.len(), b.map_or(a.len(), <[BitMask]>::len));
    let sym = b.is_none();
    let pairs = n.saturating_mul(m) / if sym { 2 } else { 1 };
    if worth_parallel(pairs) {
        // One hand-over to the pool for the whole matrix (each parallel
        // iterator started from outside it would be one more).
        rayon::scope(|_| fill_on(k, a, b, zero, f, true))
    } else {
        fill_on(k, a, b, zero, f, false)
    }
}

/// [`fill`], on the pool with `parallel`.
fn fill_on<T: Word>(
    k: &Kernels,
    a: &[BitMask],
    b: Option<&[BitMask]>,
    zero: T,
    f: impl Fn(usize, usize, u64) -> T + Sync + Send,
    parallel: bool,
) -> Vec<T> {
    let (n, m) = (a.len(), b.map_or(a.len(), <[BitMask]>::len));
    let len = n * m;
    if len == 0 {
        return Vec::new();
    }
    let sym = b.is_none();
    // A power of two, so that finding an entry's block is a shift, not a
    // division (two per pair).
    let shift = (BLOCK_ENTRIES / m)
        .max(1)
        .ilog2()
        .min(n.next_power_of_two().ilog2());
    let rows = 1usize << shift;
    let blocks = n.div_ceil(rows);
    // Per scanned chunk, per block of rows: (position in the block, value),
    // each list allocated at its final size.
    let lists = scan_chunks(k, a, b, parallel, Packing::Auto, |h| {
        let mut count = vec![0usize; blocks];
        for &(i, j, _) in h {
            if let Some(c) = count.get_mut(i >> shift) {
                *c += 1;
            }
            if let (true, Some(c)) = (sym, count.get_mut(j >> shift)) {
                *c += 1;
            }
        }
        let mut l: Vec<Vec<(usize, T)>> = count.into_iter().map(Vec::with_capacity).collect();
        let mut put = |r: usize, c: usize, v: T| {
            if let Some(b) = l.get_mut(r >> shift) {
                b.push(((r & (rows - 1)) * m + c, v));
            }
        };
        for &(i, j, c) in h {
            let v = f(i, j, c);
            put(i, j, v);
            if sym {
                put(j, i, v);
            }
        }
        l
    });
    let entries = |bi: usize| {
        lists
            .iter()
            .flat_map(move |chunk| chunk.get(bi).map_or(&[][..], |l| &l[..]))
    };
    let mut out: Vec<T> = Vec::with_capacity(len);
    let Some(spare) = out.spare_capacity_mut().get_mut(..len) else {
        return Vec::new();
    };
    if len < STREAM_MIN_ENTRIES {
        // The matrix fits in the private cache: zeroed and filled in place.
        let write = |(bi, blk): (usize, &mut [MaybeUninit<T>])| {
            for x in blk.iter_mut() {
                x.write(zero);
            }
            for &(p, v) in entries(bi) {
                if let Some(x) = blk.get_mut(p) {
                    x.write(v);
                }
            }
        };
        if parallel {
            spare.par_chunks_mut(rows * m).enumerate().for_each(write);
        } else {
            spare.chunks_mut(rows * m).enumerate().for_each(write);
        }
    } else {
        // Each block is built in a cached scratch block and streamed out
        // past the caches: the matrix's lines are never read for
        // ownership, and do not evict the packed masks.
        let write = |scratch: &mut Vec<T>, (bi, blk): (usize, &mut [MaybeUninit<T>])| {
            scratch.clear();
            scratch.resize(blk.len(), zero);
            for &(p, v) in entries(bi) {
                if let Some(x) = scratch.get_mut(p) {
                    *x = v;
                }
            }
            stream_out(blk, scratch);
        };
        if parallel {
            spare
                .par_chunks_mut(rows * m)
                .enumerate()
                .for_each_init(Vec::new, write);
        } else {
            let mut scratch = Vec::new();
            for c in spare.chunks_mut(rows * m).enumerate() {
                write(&mut scratch, c);
            }
        }
    }
    // SAFETY: the first `len` elements (the capacity is at least `len`)
    // were all initialised: the blocks cover them, and each block's
    // elements were all written (`zero` to each, or a copy of a scratch
    // block of the same length).
    unsafe { out.set_len(len) };
    out
}

/// `N×N` matrix of `|m_i ∧ m_j|` (diagonal: the areas). Symmetric; only the
/// upper triangle is counted.
pub fn intersection_matrix(masks: &[BitMask]) -> Result<Vec<u64>> {
    intersection_matrix_with(popcount::best(), masks)
}

/// [`intersection_matrix`] counted with a chosen popcount implementation
/// (for benches and tests comparing paths).
pub fn intersection_matrix_with(kernels: &Kernels, masks: &[BitMask]) -> Result<Vec<u64>> {
    check_sizes(masks.iter())?;
    let n = masks.len();
    let mut out = fill(kernels, masks, None, 0, |_, _, c| c);
    for (i, m) in masks.iter().enumerate() {
        out[i * n + i] = m.area();
    }
    Ok(out)
}

/// `N×N` IoU matrix: symmetric, diagonal 1 for non-empty masks and 0 for
/// empty ones (IoU of two empty masks is defined as 0).
pub fn iou_matrix(masks: &[BitMask]) -> Result<Vec<f64>> {
    iou_matrix_with(popcount::best(), masks)
}

/// [`iou_matrix`] counted with a chosen popcount implementation (for
/// benches and tests comparing paths).
pub fn iou_matrix_with(kernels: &Kernels, masks: &[BitMask]) -> Result<Vec<f64>> {
    check_sizes(masks.iter())?;
    let n = masks.len();
    let mut out = fill(kernels, masks, None, 0.0, |i, j, c| {
        iou_of(c, masks[i].area(), masks[j].area())
    });
    for (i, m) in masks.iter().enumerate() {
        let a = m.area();
        out[i * n + i] = iou_of(a, a, a);
    }
    Ok(out)
}

/// `N×N` subset-ratio matrix `s[i][j] = |m_i ∧ m_j| / |m_i|` (0 when
/// `|m_i| = 0`): the share of mask `i` covered by mask `j`. Not symmetric.
pub fn subset_matrix(masks: &[BitMask]) -> Result<Vec<f64>> {
    let inter = intersection_matrix(masks)?;
    let n = masks.len();
    Ok(inter
        .iter()
        .enumerate()
        .map(|(ij, &c)| {
            let a = masks.get(ij / n.max(1)).map_or(0, BitMask::area);
            if a == 0 {
                0.0
            } else {
                c as f64 / a as f64
            }
        })
        .collect())
}

/// `|A|×|B|` matrix of `|a_i ∧ b_j|`, row-major over `a`. Every mask of
/// both lists must have the same size.
pub fn intersection_matrix_between(a: &[BitMask], b: &[BitMask]) -> Result<Vec<u64>> {
    intersection_matrix_between_with(popcount::best(), a, b)
}

/// [`intersection_matrix_between`] counted with a chosen popcount
/// implementation (for benches and tests comparing paths).
pub fn intersection_matrix_between_with(
    kernels: &Kernels,
    a: &[BitMask],
    b: &[BitMask],
) -> Result<Vec<u64>> {
    check_sizes(a.iter().chain(b))?;
    Ok(fill(kernels, a, Some(b), 0, |_, _, c| c))
}

/// `|A|×|B|` IoU matrix, row-major over `a` (e.g. predictions × ground
/// truth); 0 where both masks are empty.
pub fn iou_matrix_between(a: &[BitMask], b: &[BitMask]) -> Result<Vec<f64>> {
    iou_matrix_between_with(popcount::best(), a, b)
}

/// [`iou_matrix_between`] counted with a chosen popcount implementation
/// (for benches and tests comparing paths).
pub fn iou_matrix_between_with(
    kernels: &Kernels,
    a: &[BitMask],
    b: &[BitMask],
) -> Result<Vec<f64>> {
    check_sizes(a.iter().chain(b))?;
    Ok(fill(kernels, a, Some(b), 0.0, |i, j, c| {
        iou_of(c, a[i].area(), b[j].area())
    }))
}

/// The paper's size-subset filter (Algorithm 1), returning the kept indices
/// into `masks`, ascending.
///
/// 1. Keep masks whose area `s` satisfies `min_area_exclusive < s <
///    max_area_exclusive` (the paper uses 400 and 50 000).
/// 2. Among those survivors, in input order, drop survivor `i` if some later
///    survivor `j` has `|S_i ∧ S_j| / |S_i| > tau` (the paper uses 0.75),
///    the ratio computed in `f64` as numpy does. Drops do not affect the
///    tests of other masks.
///
/// Pairs whose bound `min(|S_i|, |S_j|, box overlap) / |S_i|` is not above
/// `tau` are skipped without counting, and each `i` stops at its first hit.
/// A NaN `tau` drops nothing in step 2. Masks of different sizes are a
/// `SizeMismatch` error.
pub fn size_subset_filter(
    masks: &[BitMask],
    min_area_exclusive: u64,
    max_area_exclusive: u64,
    tau: f64,
) -> Result<Vec<usize>> {
    size_subset_filter_with(
        popcount::best(),
        masks,
        min_area_exclusive,
        max_area_exclusive,
        tau,
    )
}

/// [`size_subset_filter`] counted with a chosen popcount implementation
/// (for tests comparing paths).
pub fn size_subset_filter_with(
    kernels: &Kernels,
    masks: &[BitMask],
    min_area_exclusive: u64,
    max_area_exclusive: u64,
    tau: f64,
) -> Result<Vec<usize>> {
    check_sizes(masks.iter())?;
    let surv: Vec<usize> = (0..masks.len())
        .filter(|&i| {
            let s = masks[i].area();
            min_area_exclusive < s && s < max_area_exclusive
        })
        .collect();
    let keep: Vec<bool> = surv
        .par_iter()
        .enumerate()
        .map(|(si, &i)| {
            let a = &masks[i];
            // area > min_area_exclusive >= 0, so ai >= 1.
            let ai = a.area() as f64;
            !surv[si + 1..].iter().any(|&j| {
                let b = &masks[j];
                let bound = a.area().min(b.area()).min(overlap_box_area(a, b));
                // Short-circuit: count only when the bound can exceed tau.
                bound as f64 / ai > tau && intersection_window(kernels, a, b) as f64 / ai > tau
            })
        })
        .collect();
    Ok(surv
        .into_iter()
        .zip(keep)
        .filter_map(|(i, k)| k.then_some(i))
        .collect())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use proptest::prelude::*;

    /// Ellipses on a 300×90 canvas (5 words a row), some wider than a word
    /// column, some touching the edges; by `kind`, whole (one interval a
    /// row), rings (up to two: the interval path's second slot) or striped
    /// (many: counted on bits, and so are their partners).
    fn blobs(spec: &[(f64, f64, f64, f64, u8)]) -> Vec<BitMask> {
        spec.iter()
            .map(|&(cx, cy, rx, ry, kind)| {
                BitMask::from_fn(300, 90, |x, y| {
                    let d = ((x as f64 - cx) / rx).powi(2) + ((y as f64 - cy) / ry).powi(2);
                    d <= 1.0
                        && match kind {
                            0 | 1 => true,
                            2 => d >= 0.3,
                            _ => x % 7 < 4,
                        }
                })
            })
            .collect()
    }

    /// Every non-zero `|a_i ∧ b_j|` (`i < j` without `b`), ascending, from
    /// whole-mask ANDs: no boxes, extents or sorting involved.
    fn want(a: &[BitMask], b: Option<&[BitMask]>) -> Vec<Hit> {
        let mut v = Vec::new();
        for (i, x) in a.iter().enumerate() {
            let (from, bs) = match b {
                Some(bs) => (0, bs),
                None => (i + 1, a),
            };
            for (j, y) in bs.iter().enumerate().skip(from) {
                let c = x.and(y).unwrap().area();
                if c != 0 {
                    v.push((i, j, c));
                }
            }
        }
        v
    }

    /// `fill_on`'s matrix against one built from `want`, for `a × a` and
    /// `a × b`, on the calling thread and the pool: small matrices (written
    /// in place) and one past `STREAM_MIN_ENTRIES` (streamed out), with
    /// widths that are not powers of two (partial last blocks).
    #[test]
    fn blocks_in_place_and_streamed_hold_every_pair() {
        let mut seed = 12345u64;
        let mut rnd = |hi: f64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * hi
        };
        for (n, w, h) in [(37usize, 300usize, 90usize), (800, 70, 16)] {
            let spec: Vec<_> = (0..n)
                .map(|i| {
                    (
                        rnd(w as f64),
                        rnd(h as f64),
                        1.0 + rnd(20.0),
                        1.0 + rnd(8.0),
                        (i % 4) as u8,
                    )
                })
                .collect();
            let masks: Vec<BitMask> = spec
                .iter()
                .map(|&(cx, cy, rx, ry, kind)| {
                    BitMask::from_fn(w, h, |x, y| {
                        let d = ((x as f64 - cx) / rx).powi(2) + ((y as f64 - cy) / ry).powi(2);
                        d <= 1.0 && (kind != 3 || x % 3 != 0)
                    })
                })
                .collect();
            let (a, b) = masks.split_at(n * 5 / 8);
            for (a, b) in [(&masks[..], None), (a, Some(b))] {
                let cols = b.map_or(a.len(), <[BitMask]>::len);
                let mut expected = vec![0u64; a.len() * cols];
                for (i, j, c) in want(a, b) {
                    expected[i * cols + j] = c;
                    if b.is_none() {
                        expected[j * cols + i] = c;
                    }
                }
                for parallel in [false, true] {
                    let got = fill_on(popcount::best(), a, b, 0u64, |_, _, c| c, parallel);
                    assert!(
                        got == expected,
                        "{n} masks, a × b {}, parallel {parallel}",
                        b.is_some()
                    );
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// The pool's path (packing split into parts, rows into chunks) and
        /// the calling thread's find the same pairs, on every popcount path,
        /// for `a × a` and `a × b`, with intervals where possible and with
        /// bits only; small matrices never take the pool's path through the
        /// public functions, so it is checked here.
        #[test]
        fn parallel_and_sequential_scans_find_the_same_pairs(
            spec in prop::collection::vec(
                (0.0..300.0f64, 0.0..90.0f64, 1.0..140.0f64, 1.0..60.0f64, 0u8..4), 0..40),
            split in 0usize..40,
            striped in any::<bool>(),
        ) {
            // Without `striped` every mask is an interval mask.
            let spec: Vec<_> = spec.into_iter()
                .map(|(x, y, rx, ry, k)| (x, y, rx, ry, if striped { k } else { k % 3 }))
                .collect();
            let masks = blobs(&spec);
            let (a, b) = masks.split_at(split.min(masks.len()));
            for k in popcount::available() {
                for (a, b) in [(&masks[..], None), (a, Some(b))] {
                    let expected = want(a, b);
                    for packing in [Packing::Auto, Packing::BitsOnly] {
                        for parallel in [false, true] {
                            let mut got = scan_chunks(&k, a, b, parallel, packing, <[Hit]>::to_vec).concat();
                            if b.is_none() {
                                // `a × a` pairs come in sorted order, either way round.
                                for h in &mut got {
                                    *h = (h.0.min(h.1), h.0.max(h.1), h.2);
                                }
                            }
                            got.sort_unstable();
                            prop_assert_eq!(&got, &expected, "{:?}, {:?}, parallel {}",
                                k.path, packing, parallel);
                        }
                    }
                }
            }
        }
    }
}
