//! Pairwise mask statistics: intersections, IoU and subset-ratio matrices.

use crate::bitmask::BitMask;

/// `|a ∧ b|` for two masks of the same size, restricted to the rows and
/// words where both bounding boxes overlap.
pub(crate) fn intersection_unchecked(a: &BitMask, b: &BitMask) -> u64 {
    let (Some(ba), Some(bb)) = (a.bbox(), b.bbox()) else {
        return 0;
    };
    if !ba.overlaps(&bb) {
        return 0;
    }
    let y0 = ba.y0.max(bb.y0) as usize;
    let y1 = ba.y1.min(bb.y1) as usize;
    let w0 = (ba.x0.max(bb.x0) / 64) as usize;
    let w1 = ((ba.x1.min(bb.x1) as usize) + 63) / 64;
    let mut total = 0;
    for y in y0..y1 {
        total += crate::popcount::and_popcount(&a.row(y)[w0..w1], &b.row(y)[w0..w1]);
    }
    total
}
