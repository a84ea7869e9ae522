//! Two-RLE walks: IoU (pycocotools `rleIou`) and union/intersection
//! (`rleMerge`).

use super::Rle;
use crate::error::{KernelError, Result};

/// A cursor over the runs of one RLE, advanced as pycocotools does: at most
/// one new run is loaded per step.
struct Cursor<'a> {
    counts: &'a [u32],
    next: usize,
    left: u32,
    value: bool,
}

impl<'a> Cursor<'a> {
    fn new(counts: &'a [u32]) -> Self {
        Cursor {
            counts,
            next: 1,
            left: counts.first().copied().unwrap_or(0),
            value: false,
        }
    }
    /// Consumes `c` pixels of the current run; loads the next run when the
    /// current one is used up.
    fn take(&mut self, c: u32) {
        self.left -= c;
        if self.left == 0 && self.next < self.counts.len() {
            self.left = self.counts[self.next];
            self.next += 1;
            self.value = !self.value;
        }
    }
    fn done(&self) -> bool {
        self.left == 0 && self.next >= self.counts.len()
    }
}

impl Rle {
    /// `(intersection, union)` pixel counts of two same-size RLEs.
    pub fn intersection_union(&self, other: &Rle) -> Result<(u64, u64)> {
        self.check_same_size(other)?;
        let mut a = Cursor::new(&self.counts);
        let mut b = Cursor::new(&other.counts);
        let (mut i, mut u) = (0u64, 0u64);
        while !(a.done() && b.done()) {
            let c = a.left.min(b.left);
            if a.value || b.value {
                u += c as u64;
                if a.value && b.value {
                    i += c as u64;
                }
            }
            a.take(c);
            b.take(c);
        }
        Ok((i, u))
    }

    /// IoU of a detection `self` with a ground truth `gt`, as pycocotools'
    /// `mask.iou([dt], [gt], [iscrowd])`: `|dt∧gt| / |dt∨gt|`, or with a
    /// crowd ground truth `|dt∧gt| / |dt|`; 0 when the intersection is empty.
    pub fn iou(&self, gt: &Rle, gt_is_crowd: bool) -> Result<f64> {
        let (i, u) = self.intersection_union(gt)?;
        if i == 0 {
            return Ok(0.0);
        }
        let u = if gt_is_crowd { self.area() } else { u };
        Ok(i as f64 / u as f64)
    }
}

/// All-pairs IoU as pycocotools' `mask.iou(dt, gt, iscrowd)`: row-major
/// `dt.len() × gt.len()`, entry `[d * gt.len() + g]`. `iscrowd` must be empty
/// (no crowd) or have one flag per ground truth. Pairs whose `toBbox` boxes
/// do not overlap are 0 without walking the runs (as pycocotools).
pub fn iou_matrix(dt: &[Rle], gt: &[Rle], iscrowd: &[bool]) -> Result<Vec<f64>> {
    if !iscrowd.is_empty() && iscrowd.len() != gt.len() {
        return Err(KernelError::InvalidInput(format!(
            "{} iscrowd flags for {} ground truths",
            iscrowd.len(),
            gt.len()
        )));
    }
    let db: Vec<[f64; 4]> = dt.iter().map(Rle::to_bbox).collect();
    let gb: Vec<[f64; 4]> = gt.iter().map(Rle::to_bbox).collect();
    let mut out = vec![0.0; dt.len() * gt.len()];
    for (d, r) in dt.iter().enumerate() {
        for (g, q) in gt.iter().enumerate() {
            r.check_same_size(q)?;
            let (a, b) = (db[d], gb[g]);
            let w = (a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0]);
            let h = (a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1]);
            if w <= 0.0 || h <= 0.0 {
                continue;
            }
            out[d * gt.len() + g] = r.iou(q, iscrowd.get(g).copied().unwrap_or(false))?;
        }
    }
    Ok(out)
}

/// Union (`intersect = false`) or intersection of RLEs of one size, with
/// the same counts as pycocotools' `mask.merge`. Fails on an empty list or
/// mixed sizes.
pub fn merge(rles: &[Rle], intersect: bool) -> Result<Rle> {
    let Some(first) = rles.first() else {
        return Err(KernelError::InvalidInput("merge of no RLEs".into()));
    };
    let mut acc = first.counts.clone();
    for r in &rles[1..] {
        first.check_same_size(r)?;
        let mut a = Cursor::new(&acc);
        let mut b = Cursor::new(&r.counts);
        let mut out = Vec::with_capacity(acc.len() + r.counts.len());
        let mut v = false;
        let mut cc: u32 = 0;
        loop {
            let c = a.left.min(b.left);
            cc += c;
            a.take(c);
            b.take(c);
            let vp = v;
            v = if intersect {
                a.value && b.value
            } else {
                a.value || b.value
            };
            let end = a.done() && b.done();
            if v != vp || end {
                out.push(cc);
                cc = 0;
            }
            if end {
                break;
            }
        }
        acc = out;
    }
    Rle::new(first.height, first.width, acc)
}
