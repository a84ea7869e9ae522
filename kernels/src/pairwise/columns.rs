//! The packed form the pairwise matrices count on, and the pair scan.
//!
//! Each non-empty mask's bounding box is copied column-major once, keeping
//! per word column only its non-zero row extent ([`Columns`]), so a
//! pair's overlap is a few long contiguous runs (SAM-like masks are narrow
//! in words: a 100-px-wide blob spans 2–3 words per row) and the empty
//! corners of a box are neither stored nor counted.
//!
//! The masks of a set are sorted by the left edge of their boxes
//! ([`Columns`]), so the partners of a mask whose boxes can overlap it form
//! one window of the sorted list: it starts where a box at most the set's
//! widest box wide can still reach the mask's left edge, and ends at the
//! first box starting right of the mask. Pairs outside that window are never
//! looked at, which is most of them for scene-sized masks.
//!
//! Everything is kept in flat arrays in that order, so a mask's partners,
//! its neighbours in the order, also lie next to each other in memory.
//!
//! [`scan`] is generic over the popcount accumulator and written to be
//! inlined into one `#[target_feature]` function per SIMD path (see
//! `popcount::x86`), so the per-run counting is inline code and a pair's
//! runs are reduced once, not once per run.

use crate::bitmask::{BitMask, PixelBox};
use std::ops::Range;

/// One pair with a non-zero intersection: `(index in a, index in b,
/// |a ∧ b|)`, indices into the caller's (unsorted) lists.
pub(crate) type Hit = (usize, usize, u64);

/// A popcount accumulator over several `a & b` runs, reduced once.
pub(crate) trait AndAcc: Copy {
    /// The empty sum.
    fn zero() -> Self;
    /// Adds the set bits of `a & b` (the common prefix of the two slices).
    fn add(self, a: &[u64], b: &[u64]) -> Self;
    /// The sum so far.
    fn total(self) -> u64;
}

/// The portable accumulator (`u64::count_ones`).
#[derive(Clone, Copy)]
pub(crate) struct ScalarAcc(u64);

impl AndAcc for ScalarAcc {
    #[inline(always)]
    fn zero() -> Self {
        ScalarAcc(0)
    }
    #[inline(always)]
    fn add(self, a: &[u64], b: &[u64]) -> Self {
        ScalarAcc(
            self.0
                + a.iter()
                    .zip(b)
                    .map(|(x, y)| (x & y).count_ones() as u64)
                    .sum::<u64>(),
        )
    }
    #[inline(always)]
    fn total(self) -> u64 {
        self.0
    }
}

/// One word column of a mask's box: rows `first..end` hold its non-zero
/// words (`first == end` when the column is empty), row `first` stored at
/// `offset` in [`Columns::data`].
#[derive(Clone, Copy)]
struct Extent {
    first: u32,
    end: u32,
    offset: usize,
}

/// Appends the column extents of `m` (non-empty) to `ext` and their words
/// to `data`, column after column; `scratch` is reused between masks.
fn pack_into(
    m: &BitMask,
    b: PixelBox,
    ext: &mut Vec<Extent>,
    data: &mut Vec<u64>,
    scratch: &mut Vec<u64>,
) {
    let (y0, y1) = (b.y0 as usize, b.y1 as usize);
    let (w0, w1) = ((b.x0 / 64) as usize, (b.x1 as usize).div_ceil(64));
    let h = y1 - y0;
    // The whole box is copied column-major first, with no branch on the
    // words: the mask is usually out of cache, and a branch on each loaded
    // word would serialise the misses. The extents are found in the copy.
    scratch.clear();
    scratch.resize(h * (w1 - w0), 0);
    for (r, y) in (y0..y1).enumerate() {
        let row = m.row(y).get(w0..w1).unwrap_or(&[]);
        for (c, &w) in row.iter().enumerate() {
            if let Some(d) = scratch.get_mut(c * h + r) {
                *d = w;
            }
        }
    }
    for col in scratch.chunks_exact(h.max(1)) {
        let first = col.iter().position(|&w| w != 0).unwrap_or(h);
        let end = col.iter().rposition(|&w| w != 0).map_or(first, |p| p + 1);
        ext.push(Extent {
            first: (y0 + first) as u32,
            end: (y0 + end) as u32,
            offset: data.len(),
        });
        data.extend_from_slice(col.get(first..end).unwrap_or(&[]));
    }
}

/// Asks the cache for the words of `m`'s bounding box, so that packing
/// the next mask overlaps with fetching its words (a mask set rarely fits
/// in the private caches, and its rows cross pages, where the hardware
/// prefetcher stops).
#[inline]
fn prefetch_box(m: &BitMask) {
    #[cfg(target_arch = "x86_64")]
    if let Some(b) = m.bbox() {
        let wpr = m.words_per_row();
        let first = b.y0 as usize * wpr + (b.x0 / 64) as usize;
        let end = (b.y1 as usize - 1) * wpr + (b.x1 as usize).div_ceil(64);
        let words = m.words().get(first..end).unwrap_or(&[]);
        // One prefetch per cache line (8 words).
        for w in words.iter().step_by(8) {
            // SAFETY: SSE is part of x86-64 itself (the intrinsic's only
            // feature, always present), and a prefetch of a valid address
            // neither faults nor changes memory.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    (w as *const u64).cast(),
                )
            };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = m;
}

/// The non-empty masks of a list, sorted by the left edge of their boxes,
/// each packed as the non-zero extents of its word columns, in flat arrays
/// in sorted order.
pub(crate) struct Columns {
    /// Sorted position → index in the caller's list.
    order: Vec<usize>,
    /// Pixel boxes `[x0, y0, x1, y1]` in sorted order, contiguous for the
    /// overlap tests.
    boxes: Vec<[u32; 4]>,
    /// The widest box's width, bounding how far left a partner can start.
    max_width: u32,
    /// Per mask, the first word column of its box.
    w0: Vec<u32>,
    /// Per mask, its first extent in `ext`; one more entry ends the last.
    ext_start: Vec<usize>,
    /// Every mask's column extents, mask after mask.
    ext: Vec<Extent>,
    /// The extents' words.
    data: Vec<u64>,
}

/// A contiguous run of sorted masks, packed on its own (one thread's part).
struct Part {
    ext_len: Vec<usize>,
    ext: Vec<Extent>,
    data: Vec<u64>,
}

impl Part {
    fn new(masks: &[(&BitMask, PixelBox)]) -> Self {
        let mut p = Part {
            ext_len: Vec::with_capacity(masks.len()),
            ext: Vec::new(),
            data: Vec::new(),
        };
        let mut scratch = Vec::new();
        for (i, &(m, b)) in masks.iter().enumerate() {
            if let Some(&(next, _)) = masks.get(i + 1) {
                prefetch_box(next);
            }
            let before = p.ext.len();
            pack_into(m, b, &mut p.ext, &mut p.data, &mut scratch);
            p.ext_len.push(p.ext.len() - before);
        }
        p
    }
}

impl Columns {
    /// Sorts and packs `masks` (in parallel with `parallel`).
    pub(crate) fn new(masks: &[BitMask], parallel: bool) -> Self {
        use rayon::prelude::*;
        let mut items: Vec<(usize, &BitMask, PixelBox)> = masks
            .iter()
            .enumerate()
            .filter_map(|(i, m)| Some((i, m, m.bbox()?)))
            .collect();
        items.sort_by_key(|t| (t.2.x0, t.0));
        let sorted: Vec<(&BitMask, PixelBox)> = items.iter().map(|t| (t.1, t.2)).collect();
        let parts: Vec<Part> = if parallel {
            let chunk = sorted
                .len()
                .div_ceil(4 * rayon::current_num_threads())
                .max(1);
            sorted.par_chunks(chunk).map(Part::new).collect()
        } else {
            vec![Part::new(&sorted)]
        };
        let mut ext_start = Vec::with_capacity(items.len() + 1);
        ext_start.push(0);
        let (mut ext, mut data) = (Vec::new(), Vec::new());
        for (n, p) in parts.into_iter().enumerate() {
            if n == 0 {
                // The first (often the only) part keeps its arrays.
                ext = p.ext;
                data = p.data;
            } else {
                let base = data.len();
                data.extend_from_slice(&p.data);
                ext.extend(p.ext.iter().map(|e| Extent {
                    offset: e.offset + base,
                    ..*e
                }));
            }
            for len in p.ext_len {
                let last = ext_start.last().copied().unwrap_or(0);
                ext_start.push(last + len);
            }
        }
        Columns {
            order: items.iter().map(|t| t.0).collect(),
            boxes: items
                .iter()
                .map(|t| [t.2.x0, t.2.y0, t.2.x1, t.2.y1])
                .collect(),
            max_width: items.iter().map(|t| t.2.x1 - t.2.x0).max().unwrap_or(0),
            w0: items.iter().map(|t| t.2.x0 / 64).collect(),
            ext_start,
            ext,
            data,
        }
    }

    /// Number of non-empty masks.
    pub(crate) fn len(&self) -> usize {
        self.order.len()
    }

    /// The column extents of sorted mask `k` and its first word column.
    #[inline(always)]
    fn extents(&self, k: usize) -> (u32, &[Extent]) {
        let (s, e) = (
            self.ext_start.get(k).copied().unwrap_or(0),
            self.ext_start.get(k + 1).copied().unwrap_or(0),
        );
        (
            self.w0.get(k).copied().unwrap_or(0),
            self.ext.get(s..e).unwrap_or(&[]),
        )
    }

    /// Rows `y0..y1` (inside the extent) of the extent `e`.
    #[inline(always)]
    fn run(&self, e: Extent, y0: u32, y1: u32) -> &[u64] {
        let s = e.offset + (y0 - e.first) as usize;
        self.data.get(s..s + (y1 - y0) as usize).unwrap_or(&[])
    }
}

/// `|a_k ∧ b_l|` of two packed masks whose boxes overlap: per shared word
/// column, the rows where both extents overlap.
#[inline(always)]
fn count_pair<A: AndAcc>(a: &Columns, k: usize, b: &Columns, l: usize) -> u64 {
    let (wa, ea) = a.extents(k);
    let (wb, eb) = b.extents(l);
    let c0 = wa.max(wb);
    let c1 = (wa + ea.len() as u32).min(wb + eb.len() as u32);
    let mut acc = A::zero();
    for c in c0..c1 {
        let (Some(&xa), Some(&xb)) = (ea.get((c - wa) as usize), eb.get((c - wb) as usize)) else {
            continue;
        };
        let (y0, y1) = (xa.first.max(xb.first), xa.end.min(xb.end));
        if y0 < y1 {
            acc = acc.add(a.run(xa, y0, y1), b.run(xb, y0, y1));
        }
    }
    acc.total()
}

/// Pushes a [`Hit`] for every pair `(k, l)`, `k` in `rows` (sorted positions
/// of `a`) and `l` any mask of `b`, whose intersection is non-zero; with
/// `upper` (`b` is `a`), only `l > k`.
#[inline(always)]
pub(crate) fn scan<A: AndAcc>(
    a: &Columns,
    b: &Columns,
    upper: bool,
    rows: Range<usize>,
    hits: &mut Vec<Hit>,
) {
    let reach = b.max_width as u64;
    for k in rows {
        let (Some(bx), Some(&i)) = (a.boxes.get(k), a.order.get(k)) else {
            return;
        };
        // Boxes sorted by x0: those before `start` end left of this one
        // (in `upper`, those up to `k` were paired already), and the first
        // with x0 >= bx.x1 ends the window.
        let start = if upper {
            k + 1
        } else {
            b.boxes
                .partition_point(|q| q[0] as u64 + reach <= bx[0] as u64)
        };
        let window = b.boxes.get(start..).unwrap_or(&[]);
        for (l, by) in (start..).zip(window) {
            if by[0] >= bx[2] {
                break;
            }
            if by[2] <= bx[0] || by[1] >= bx[3] || bx[1] >= by[3] {
                continue;
            }
            let c = count_pair::<A>(a, k, b, l);
            if c != 0 {
                if let Some(&j) = b.order.get(l) {
                    hits.push((i, j, c));
                }
            }
        }
    }
}

/// The scan with the portable accumulator.
pub(crate) fn scan_scalar(
    a: &Columns,
    b: &Columns,
    upper: bool,
    rows: Range<usize>,
    hits: &mut Vec<Hit>,
) {
    scan::<ScalarAcc>(a, b, upper, rows, hits)
}
