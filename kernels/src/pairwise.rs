//! Pairwise mask statistics: intersections, IoU and subset-ratio matrices,
//! and the paper's size-subset filter (SSF).
//!
//! Every pair is first pruned by bounding boxes: only the rows and words
//! where both boxes overlap are counted, and disjoint boxes cost nothing.
//! The matrices copy each mask's box words column-major once, so a pair's
//! overlap is counted as a few long contiguous runs.
//! Rows of a matrix are computed in parallel with rayon. Matrices are
//! row-major `Vec`s (`m[i * n + j]`).

use crate::bitmask::BitMask;
use crate::error::Result;
use crate::popcount::{self, Kernels, Window};
use rayon::prelude::*;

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

/// The words of a mask's bounding box stored column-major (one word column
/// after another, its rows contiguous), so that the overlap of two boxes is
/// a few long contiguous runs instead of many 1–3-word row pieces: SAM-like
/// masks are narrow in words (a 100-px-wide blob spans 2–3 words per row).
struct ColumnWords {
    /// First word column of the box.
    w0: usize,
    /// First row of the box.
    y0: usize,
    /// Rows of the box.
    rows: usize,
    /// `data[c * rows + r]` is word `(y0 + r, w0 + c)`.
    data: Vec<u64>,
}

impl ColumnWords {
    fn new(m: &BitMask) -> Option<Self> {
        let b = m.bbox()?;
        let (y0, y1) = (b.y0 as usize, b.y1 as usize);
        let (w0, w1) = ((b.x0 / 64) as usize, (b.x1 as usize).div_ceil(64));
        let rows = y1 - y0;
        let mut data = Vec::with_capacity(rows * (w1 - w0));
        for c in w0..w1 {
            data.extend((y0..y1).map(|y| m.row(y).get(c).copied().unwrap_or(0)));
        }
        Some(ColumnWords { w0, y0, rows, data })
    }

    /// Rows `y0..y1` (inside the box) of word column `c` (inside the box).
    fn run(&self, c: usize, y0: usize, y1: usize) -> &[u64] {
        let s = (c - self.w0) * self.rows;
        self.data
            .get(s + y0 - self.y0..s + y1 - self.y0)
            .unwrap_or(&[])
    }
}

/// `|a ∧ b|` from the column-major box words, the boxes already known to
/// overlap.
fn intersection_columns(
    k: &Kernels,
    a: &BitMask,
    ca: &ColumnWords,
    b: &BitMask,
    cb: &ColumnWords,
) -> u64 {
    let (Some(ba), Some(bb)) = (a.bbox(), b.bbox()) else {
        return 0;
    };
    if !ba.overlaps(&bb) {
        return 0;
    }
    let y0 = ba.y0.max(bb.y0) as usize;
    let y1 = ba.y1.min(bb.y1) as usize;
    let w0 = (ba.x0.max(bb.x0) / 64) as usize;
    let w1 = (ba.x1.min(bb.x1) as usize).div_ceil(64);
    (w0..w1)
        .map(|c| (k.and_popcount)(ca.run(c, y0, y1), cb.run(c, y0, y1)))
        .sum()
}

/// Non-zero intersections `(j, |a_i ∧ b_j|)` of every `a_i`, rows in
/// parallel; with `upper`, only `j > i` (and `b` is `a`).
fn sparse_rows(a: &[BitMask], b: &[BitMask], upper: bool) -> Vec<Vec<(usize, u64)>> {
    let k = popcount::best();
    let cols = |ms: &[BitMask]| -> Vec<Option<ColumnWords>> {
        ms.par_iter().map(ColumnWords::new).collect()
    };
    let ca = cols(a);
    let cb_owned;
    let cb = if upper {
        &ca
    } else {
        cb_owned = cols(b);
        &cb_owned
    };
    a.par_iter()
        .zip(ca.par_iter())
        .enumerate()
        .map(|(i, (x, cx))| {
            let Some(cx) = cx else {
                return Vec::new();
            };
            let from = if upper { i + 1 } else { 0 };
            b.iter()
                .zip(cb.iter())
                .enumerate()
                .skip(from)
                .filter_map(|(j, (y, cy))| {
                    let c = intersection_columns(k, x, cx, y, cy.as_ref()?);
                    (c != 0).then_some((j, c))
                })
                .collect()
        })
        .collect()
}

/// `N×N` matrix of `|m_i ∧ m_j|` (diagonal: the areas). Symmetric; only the
/// upper triangle is counted.
pub fn intersection_matrix(masks: &[BitMask]) -> Result<Vec<u64>> {
    check_sizes(masks.iter())?;
    let n = masks.len();
    let mut out = vec![0u64; n * n];
    for (i, row) in sparse_rows(masks, masks, true).into_iter().enumerate() {
        out[i * n + i] = masks[i].area();
        for (j, c) in row {
            out[i * n + j] = c;
            out[j * n + i] = c;
        }
    }
    Ok(out)
}

/// `N×N` IoU matrix: symmetric, diagonal 1 for non-empty masks and 0 for
/// empty ones (IoU of two empty masks is defined as 0).
pub fn iou_matrix(masks: &[BitMask]) -> Result<Vec<f64>> {
    check_sizes(masks.iter())?;
    let n = masks.len();
    let mut out = vec![0.0f64; n * n];
    for (i, row) in sparse_rows(masks, masks, true).into_iter().enumerate() {
        let ai = masks[i].area();
        out[i * n + i] = iou_of(ai, ai, ai);
        for (j, c) in row {
            let v = iou_of(c, ai, masks[j].area());
            out[i * n + j] = v;
            out[j * n + i] = v;
        }
    }
    Ok(out)
}

/// `N×N` subset-ratio matrix `s[i][j] = |m_i ∧ m_j| / |m_i|` (0 when
/// `|m_i| = 0`): the share of mask `i` covered by mask `j`. Not symmetric.
pub fn subset_matrix(masks: &[BitMask]) -> Result<Vec<f64>> {
    check_sizes(masks.iter())?;
    let n = masks.len();
    let ratio = |c: u64, a: u64| if a == 0 { 0.0 } else { c as f64 / a as f64 };
    let mut out = vec![0.0f64; n * n];
    for (i, row) in sparse_rows(masks, masks, true).into_iter().enumerate() {
        let ai = masks[i].area();
        out[i * n + i] = ratio(ai, ai);
        for (j, c) in row {
            out[i * n + j] = ratio(c, ai);
            out[j * n + i] = ratio(c, masks[j].area());
        }
    }
    Ok(out)
}

/// `|A|×|B|` matrix of `|a_i ∧ b_j|`, row-major over `a`. Every mask of
/// both lists must have the same size.
pub fn intersection_matrix_between(a: &[BitMask], b: &[BitMask]) -> Result<Vec<u64>> {
    check_sizes(a.iter().chain(b))?;
    let m = b.len();
    let mut out = vec![0u64; a.len() * m];
    for (i, row) in sparse_rows(a, b, false).into_iter().enumerate() {
        for (j, c) in row {
            out[i * m + j] = c;
        }
    }
    Ok(out)
}

/// `|A|×|B|` IoU matrix, row-major over `a` (e.g. predictions × ground
/// truth); 0 where both masks are empty.
pub fn iou_matrix_between(a: &[BitMask], b: &[BitMask]) -> Result<Vec<f64>> {
    check_sizes(a.iter().chain(b))?;
    let m = b.len();
    let mut out = vec![0.0f64; a.len() * m];
    for (i, row) in sparse_rows(a, b, false).into_iter().enumerate() {
        let ai = a[i].area();
        for (j, c) in row {
            out[i * m + j] = iou_of(c, ai, b[j].area());
        }
    }
    Ok(out)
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
                bound as f64 / ai > tau && intersection_unchecked(a, b) as f64 / ai > tau
            })
        })
        .collect();
    Ok(surv
        .into_iter()
        .zip(keep)
        .filter_map(|(i, k)| k.then_some(i))
        .collect())
}
