//! The packed form the pairwise matrices count on, and the pair scan.
//!
//! Each non-empty mask is packed once, in one of two forms ([`Columns`]):
//!
//! - as **row intervals**, when no row of it has more than
//!   [`IV_MAX_SLOTS`] runs of set pixels (SAM-like masks: one, some unions
//!   two): per row of its box and per slot, the run's start and end as
//!   `u16`, in planes. A pair of such masks is counted as
//!   `Σ_rows Σ_slots max(0, min(end) − max(start))`, 32 rows per AVX-512
//!   step (16 with AVX2 or NEON), with no popcount and a few bytes per row
//!   instead of a word per row and word column;
//! - as the **bits** of its box, copied column-major keeping per word column
//!   only its non-zero row extent, so that a pair's overlap is a few long
//!   contiguous runs and the empty corners of a box are neither stored nor
//!   counted. Only packed when some mask of the pair cannot be stored as
//!   intervals (then for every mask of the set, so mixed pairs can be
//!   counted on bits).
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
//! [`scan`] is generic over the popcount and interval accumulators and
//! written to be inlined into one `#[target_feature]` function per SIMD
//! path (see `popcount::x86` and `popcount::neon`), so the per-run counting
//! is inline code and a pair's runs are reduced once, not once per run.

use crate::bitmask::{BitMask, PixelBox};
use std::ops::Range;

/// One pair with a non-zero intersection: `(sorted position in a, sorted
/// position in b, |a ∧ b|)` ([`Columns::index`] maps them back).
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

/// A sum of row-interval overlaps over several runs of rows, reduced once.
///
/// `add` takes the starts and ends (`sa`, `ea` of one mask, `sb`, `eb` of
/// the other, equally long: one entry per row) of one interval slot of each
/// mask and adds `Σ max(0, min(ea, eb) − max(sa, sb))`, the pixels the two
/// intervals share on each row. Coordinates are below 2¹⁵ and every sum
/// fits in `i32` (see [`IV_MAX_WIDTH`]).
pub(crate) trait IvAcc: Copy {
    /// The empty sum.
    fn zero() -> Self;
    /// Adds the overlaps of one slot pair over the rows of the slices.
    fn add(self, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> Self;
    /// The sum so far.
    fn total(self) -> u64;
}

/// The portable interval accumulator.
#[derive(Clone, Copy)]
pub(crate) struct ScalarIv(u64);

impl IvAcc for ScalarIv {
    #[inline(always)]
    fn zero() -> Self {
        ScalarIv(0)
    }
    #[inline(always)]
    fn add(self, sa: &[u16], ea: &[u16], sb: &[u16], eb: &[u16]) -> Self {
        let mut t = 0u32;
        for (((&sa, &ea), &sb), &eb) in sa.iter().zip(ea).zip(sb).zip(eb) {
            t += ea.min(eb).saturating_sub(sa.max(sb)) as u32;
        }
        ScalarIv(self.0 + t as u64)
    }
    #[inline(always)]
    fn total(self) -> u64 {
        self.0
    }
}

/// Masks at most this wide (and with fewer than 2³¹ pixels) may be stored
/// as row intervals: `u16` coordinates, and per-lane partial sums that
/// fit the SIMD accumulators' `i32` lanes (no sum exceeds the mask's
/// pixel count).
const IV_MAX_WIDTH: usize = 1 << 15;

/// Most intervals per row a mask may have to be stored as intervals (a pair
/// costs the product of its masks' counts per row; SAM-like masks have 1,
/// some unions 2).
const IV_MAX_SLOTS: usize = 2;

/// Where one sorted mask's row intervals lie in [`Columns::iv`]: `slots`
/// interval slots (0: the mask is counted on its bits), each a plane of `h`
/// starts then a plane of `h` ends, one entry per row of its box.
#[derive(Clone, Copy)]
struct IvRef {
    off: usize,
    slots: usize,
}

/// Appends the row intervals of `m` (non-empty, box `b`) to `iv` as
/// [`IvRef`] planes and returns their slot count, or `None` (nothing
/// appended) when some row has more than [`IV_MAX_SLOTS`] intervals.
/// `scratch` is reused between masks.
fn pack_iv(m: &BitMask, b: PixelBox, iv: &mut Vec<u16>, scratch: &mut Vec<u16>) -> Option<usize> {
    let (y0, y1) = (b.y0 as usize, b.y1 as usize);
    let (w0, w1) = ((b.x0 / 64) as usize, (b.x1 as usize).div_ceil(64));
    let h = y1 - y0;
    scratch.clear();
    scratch.resize(2 * IV_MAX_SLOTS * h, 0);
    let mut slots = 0;
    for (r, y) in (y0..y1).enumerate() {
        let row = m.row(y).get(w0..w1).unwrap_or(&[]);
        let (mut n, mut open, mut carry) = (0usize, false, 0u64);
        let mut se = [0u16; 2 * IV_MAX_SLOTS];
        for (c, &x) in row.iter().enumerate() {
            // Bits that differ from the bit before them: alternately the
            // start and the end of an interval.
            let mut t = x ^ ((x << 1) | carry);
            carry = x >> 63;
            let base = ((w0 + c) * 64) as u32;
            while t != 0 {
                let pos = (base + t.trailing_zeros()) as u16;
                if open {
                    se[2 * n + 1] = pos;
                    n += 1;
                } else if n == IV_MAX_SLOTS {
                    return None;
                } else {
                    se[2 * n] = pos;
                }
                open = !open;
                t &= t - 1;
            }
        }
        if open {
            // Ends at the last word's end (only when that is the width).
            se[2 * n + 1] = (w1 * 64) as u16;
            n += 1;
        }
        for s in 0..n {
            scratch[2 * s * h + r] = se[2 * s];
            scratch[(2 * s + 1) * h + r] = se[2 * s + 1];
        }
        slots = slots.max(n);
    }
    iv.extend_from_slice(scratch.get(..2 * slots * h).unwrap_or(&[]));
    Some(slots)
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

/// How [`Columns::new`] stores the masks.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Packing {
    /// Row intervals where a mask allows it, bits for the rest (and for
    /// every mask when any needs them, so that mixed pairs can be counted).
    Auto,
    /// Bits for every mask, no intervals (for tests of the bit path).
    #[cfg_attr(not(test), allow(dead_code))]
    BitsOnly,
}

/// The non-empty masks of a list, sorted by the left edge of their boxes,
/// each packed in flat arrays in sorted order: as row intervals (one
/// start/end per row and slot, [`IvRef`]) when every row has at most
/// [`IV_MAX_SLOTS`] intervals, and as the non-zero extents of its word
/// columns when some mask of the pair cannot be stored as intervals.
pub(crate) struct Columns {
    /// Sorted position → index in the caller's list.
    order: Vec<usize>,
    /// Pixel boxes `[x0, y0, x1, y1]` in sorted order, contiguous for the
    /// overlap tests.
    boxes: Vec<[u32; 4]>,
    /// The widest box's width, bounding how far left a partner can start.
    max_width: u32,
    /// Per mask, where its row intervals lie in `iv`.
    ivs: Vec<IvRef>,
    /// Every interval mask's planes, mask after mask.
    iv: Vec<u16>,
    /// Whether the bit columns below are packed (for every mask).
    has_bits: bool,
    /// Per mask, the first word column of its box.
    w0: Vec<u32>,
    /// Per mask, its first extent in `ext`; one more entry ends the last.
    ext_start: Vec<usize>,
    /// Every mask's column extents, mask after mask.
    ext: Vec<Extent>,
    /// The extents' words.
    data: Vec<u64>,
}

/// Calls `f` on each mask in order, asking the cache for the next one's box
/// first (see [`prefetch_box`]).
fn each_prefetched<'a>(
    masks: &[(&'a BitMask, PixelBox)],
    mut f: impl FnMut(&'a BitMask, PixelBox),
) {
    for (i, &(m, b)) in masks.iter().enumerate() {
        if let Some(&(next, _)) = masks.get(i + 1) {
            prefetch_box(next);
        }
        f(m, b);
    }
}

/// A contiguous run of sorted masks, packed on its own (one thread's part).
#[derive(Default)]
struct Part {
    ext_len: Vec<usize>,
    ext: Vec<Extent>,
    data: Vec<u64>,
}

impl Part {
    fn new(masks: &[(&BitMask, PixelBox)]) -> Self {
        let mut p = Part {
            ext_len: Vec::with_capacity(masks.len()),
            ..Part::default()
        };
        let mut scratch = Vec::new();
        each_prefetched(masks, |m, b| {
            let before = p.ext.len();
            pack_into(m, b, &mut p.ext, &mut p.data, &mut scratch);
            p.ext_len.push(p.ext.len() - before);
        });
        p
    }
}

/// A contiguous run of sorted masks' row intervals (one thread's part):
/// per mask its slot count (0: not storable as intervals) and length.
#[derive(Default)]
struct IvPart {
    slots: Vec<(usize, usize)>,
    iv: Vec<u16>,
}

impl IvPart {
    fn new(masks: &[(&BitMask, PixelBox)]) -> Self {
        let mut p = IvPart {
            slots: Vec::with_capacity(masks.len()),
            ..IvPart::default()
        };
        let mut scratch = Vec::new();
        each_prefetched(masks, |m, b| {
            let before = p.iv.len();
            let slots = pack_iv(m, b, &mut p.iv, &mut scratch).unwrap_or(0);
            p.slots.push((slots, p.iv.len() - before));
        });
        p
    }
}

/// Splits `sorted` in parts (in parallel with `parallel`) and packs each
/// with `f`, in order.
fn parts<'a, P: Send>(
    sorted: &[(&'a BitMask, PixelBox)],
    parallel: bool,
    f: impl Fn(&[(&'a BitMask, PixelBox)]) -> P + Sync + Send,
) -> Vec<P> {
    use rayon::prelude::*;
    if parallel {
        let chunk = sorted
            .len()
            .div_ceil(4 * rayon::current_num_threads())
            .max(1);
        sorted.par_chunks(chunk).map(f).collect()
    } else {
        vec![f(sorted)]
    }
}

impl Columns {
    /// Sorts and packs `masks` (in parallel with `parallel`); all masks
    /// must have the same size.
    pub(crate) fn new(masks: &[BitMask], parallel: bool, packing: Packing) -> Self {
        let mut items: Vec<(usize, &BitMask, PixelBox)> = masks
            .iter()
            .enumerate()
            .filter_map(|(i, m)| Some((i, m, m.bbox()?)))
            .collect();
        items.sort_by_key(|t| (t.2.x0, t.0));
        let sorted: Vec<(&BitMask, PixelBox)> = items.iter().map(|t| (t.1, t.2)).collect();
        let fits = masks.first().is_some_and(|m| {
            m.width() <= IV_MAX_WIDTH && m.width().saturating_mul(m.height()) < 1 << 31
        });
        let (mut ivs, mut iv) = (Vec::with_capacity(items.len()), Vec::new());
        if packing == Packing::Auto && fits {
            for (n, p) in parts(&sorted, parallel, IvPart::new)
                .into_iter()
                .enumerate()
            {
                let base = iv.len();
                if n == 0 {
                    iv = p.iv;
                } else {
                    iv.extend_from_slice(&p.iv);
                }
                let mut off = base;
                for (slots, len) in p.slots {
                    ivs.push(IvRef { off, slots });
                    off += len;
                }
            }
        } else {
            ivs.resize(items.len(), IvRef { off: 0, slots: 0 });
        }
        let mut c = Columns {
            order: items.iter().map(|t| t.0).collect(),
            boxes: items
                .iter()
                .map(|t| [t.2.x0, t.2.y0, t.2.x1, t.2.y1])
                .collect(),
            max_width: items.iter().map(|t| t.2.x1 - t.2.x0).max().unwrap_or(0),
            ivs,
            iv,
            has_bits: false,
            w0: Vec::new(),
            ext_start: Vec::new(),
            ext: Vec::new(),
            data: Vec::new(),
        };
        if c.needs_bits() {
            c.pack_bits(&sorted, parallel);
        }
        c
    }

    /// Whether some mask cannot be counted as intervals.
    pub(crate) fn needs_bits(&self) -> bool {
        self.ivs.iter().any(|r| r.slots == 0)
    }

    /// Packs the bit columns of every mask, if not done yet (`masks`: the
    /// list this was built from).
    pub(crate) fn ensure_bits(&mut self, masks: &[BitMask], parallel: bool) {
        if !self.has_bits {
            let sorted: Vec<(&BitMask, PixelBox)> = self
                .order
                .iter()
                .filter_map(|&i| masks.get(i).and_then(|m| Some((m, m.bbox()?))))
                .collect();
            self.pack_bits(&sorted, parallel);
        }
    }

    fn pack_bits(&mut self, sorted: &[(&BitMask, PixelBox)], parallel: bool) {
        let mut ext_start = Vec::with_capacity(sorted.len() + 1);
        ext_start.push(0);
        let (mut ext, mut data) = (Vec::new(), Vec::new());
        for (n, p) in parts(sorted, parallel, Part::new).into_iter().enumerate() {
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
        self.w0 = sorted.iter().map(|t| t.1.x0 / 64).collect();
        self.ext_start = ext_start;
        self.ext = ext;
        self.data = data;
        self.has_bits = true;
    }

    /// Number of non-empty masks.
    pub(crate) fn len(&self) -> usize {
        self.order.len()
    }

    /// Sorted position → index in the caller's list.
    #[inline(always)]
    pub(crate) fn index(&self, k: usize) -> usize {
        self.order.get(k).copied().unwrap_or(0)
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

    /// Entries `from..from + len` of plane `p` (slot `p / 2`, starts when
    /// even, ends when odd) of an interval mask of box height `h`.
    #[inline(always)]
    fn plane(&self, r: IvRef, h: usize, p: usize, from: usize, len: usize) -> &[u16] {
        let s = r.off + p * h + from;
        self.iv.get(s..s + len).unwrap_or(&[])
    }
}

/// `|a_k ∧ b_l|` of two interval masks whose boxes `bx`, `by` overlap:
/// over the rows both boxes share, the overlaps of every slot pair.
#[inline(always)]
fn count_iv<V: IvAcc>(
    a: &Columns,
    (ra, bx): (IvRef, &[u32; 4]),
    b: &Columns,
    (rb, by): (IvRef, &[u32; 4]),
) -> u64 {
    let (y0, y1) = (bx[1].max(by[1]), bx[3].min(by[3]));
    let len = (y1 - y0) as usize;
    let (ha, hb) = ((bx[3] - bx[1]) as usize, (by[3] - by[1]) as usize);
    let (fa, fb) = ((y0 - bx[1]) as usize, (y0 - by[1]) as usize);
    let mut acc = V::zero();
    for p in 0..ra.slots {
        let sa = a.plane(ra, ha, 2 * p, fa, len);
        let ea = a.plane(ra, ha, 2 * p + 1, fa, len);
        for q in 0..rb.slots {
            let sb = b.plane(rb, hb, 2 * q, fb, len);
            let eb = b.plane(rb, hb, 2 * q + 1, fb, len);
            acc = acc.add(sa, ea, sb, eb);
        }
    }
    acc.total()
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
/// `upper` (`b` is `a`), only `l > k`. Hits hold sorted positions. Pairs of
/// interval masks are counted on their intervals, the others on their bits
/// (which the caller packed: [`Columns::ensure_bits`]).
#[inline(always)]
pub(crate) fn scan<A: AndAcc, V: IvAcc>(
    a: &Columns,
    b: &Columns,
    upper: bool,
    rows: Range<usize>,
    hits: &mut Vec<Hit>,
) {
    let reach = b.max_width as u64;
    for k in rows {
        let (Some(bx), Some(&ra)) = (a.boxes.get(k), a.ivs.get(k)) else {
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
        let ivs = b.ivs.get(start..).unwrap_or(&[]);
        for ((l, by), &rb) in (start..).zip(window).zip(ivs) {
            if by[0] >= bx[2] {
                break;
            }
            if by[2] <= bx[0] || by[1] >= bx[3] || bx[1] >= by[3] {
                continue;
            }
            let c = if ra.slots != 0 && rb.slots != 0 {
                count_iv::<V>(a, (ra, bx), b, (rb, by))
            } else {
                count_pair::<A>(a, k, b, l)
            };
            if c != 0 {
                hits.push((k, l, c));
            }
        }
    }
}

/// The scan with the portable accumulators.
pub(crate) fn scan_scalar(
    a: &Columns,
    b: &Columns,
    upper: bool,
    rows: Range<usize>,
    hits: &mut Vec<Hit>,
) {
    scan::<ScalarAcc, ScalarIv>(a, b, upper, rows, hits)
}
