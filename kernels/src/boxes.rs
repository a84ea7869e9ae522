//! Axis-aligned boxes `[x1, y1, x2, y2]` with torchvision's conventions:
//! area `(x2 - x1) * (y2 - y1)` (no `+1`), IoU, NMS and class-aware
//! (batched) NMS matching `torchvision.ops.box_iou`, `nms` and
//! `batched_nms`.
//!
//! Arithmetic runs in the boxes' own precision (`f32` or `f64`), in the
//! same order as torchvision, so `f32` results equal torchvision's `float32`
//! results bit for bit. Non-finite coordinates or scores are errors; boxes
//! with `x2 < x1` are not rejected (torchvision does not either) and give
//! negative areas.

use crate::error::{KernelError, Result};
use std::ops::{Add, Div, Mul, Sub};

/// A box coordinate type: `f32` or `f64`.
pub trait BoxCoord:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
{
    /// Zero.
    const ZERO: Self;
    /// Widening conversion.
    fn to_f64(self) -> f64;
    /// Whether the value is finite.
    fn finite(self) -> bool;
}

impl BoxCoord for f32 {
    const ZERO: Self = 0.0;
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
}

impl BoxCoord for f64 {
    const ZERO: Self = 0.0;
    fn to_f64(self) -> f64 {
        self
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
}

#[inline]
fn max<T: BoxCoord>(a: T, b: T) -> T {
    if b > a {
        b
    } else {
        a
    }
}

#[inline]
fn min<T: BoxCoord>(a: T, b: T) -> T {
    if b < a {
        b
    } else {
        a
    }
}

/// `(x2 - x1) * (y2 - y1)`.
#[inline]
pub fn box_area<T: BoxCoord>(b: &[T; 4]) -> T {
    (b[2] - b[0]) * (b[3] - b[1])
}

/// Intersection area of two boxes, widths and heights clamped at 0.
#[inline]
pub fn box_intersection<T: BoxCoord>(a: &[T; 4], b: &[T; 4]) -> T {
    let w = max(min(a[2], b[2]) - max(a[0], b[0]), T::ZERO);
    let h = max(min(a[3], b[3]) - max(a[1], b[1]), T::ZERO);
    w * h
}

fn check_boxes<T: BoxCoord>(boxes: &[[T; 4]], what: &str) -> Result<()> {
    if let Some(i) = boxes.iter().position(|b| b.iter().any(|v| !v.finite())) {
        return Err(KernelError::InvalidInput(format!(
            "{what} box {i} has a non-finite coordinate: {:?}",
            boxes[i]
        )));
    }
    Ok(())
}

fn check_scores<T: BoxCoord>(scores: &[T], n: usize) -> Result<()> {
    if scores.len() != n {
        return Err(KernelError::InvalidInput(format!(
            "{} scores for {n} boxes",
            scores.len()
        )));
    }
    if let Some(i) = scores.iter().position(|s| !s.finite()) {
        return Err(KernelError::InvalidInput(format!(
            "score {i} is not finite: {:?}",
            scores[i]
        )));
    }
    Ok(())
}

/// IoU of two boxes as torchvision: `inter / (area_a + area_b - inter)`.
/// A zero union (torchvision: NaN) is 0 here.
pub fn iou<T: BoxCoord>(a: &[T; 4], b: &[T; 4]) -> T {
    let inter = box_intersection(a, b);
    let union = box_area(a) + box_area(b) - inter;
    if union == T::ZERO {
        T::ZERO
    } else {
        inter / union
    }
}

/// All-pairs IoU, row-major `a.len() × b.len()` (`torchvision.ops.box_iou`),
/// zero unions giving 0 instead of NaN.
pub fn box_iou<T: BoxCoord>(a: &[[T; 4]], b: &[[T; 4]]) -> Result<Vec<T>> {
    check_boxes(a, "first")?;
    check_boxes(b, "second")?;
    let mut out = Vec::with_capacity(a.len() * b.len());
    for p in a {
        out.extend(b.iter().map(|q| iou(p, q)));
    }
    Ok(out)
}

/// Indices sorted by descending score, ties by ascending index (the order
/// of torchvision's stable descending sort).
pub fn order_by_score<T: BoxCoord>(scores: &[T]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&i, &j| {
        scores[j]
            .partial_cmp(&scores[i])
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    order
}

/// Greedy suppression shared by the NMS variants: visits `order` (indices
/// below `n`), keeps each index not yet suppressed and suppresses every later
/// one for which `overlaps(kept, later)` holds; returns the kept indices in
/// visit order.
pub(crate) fn greedy_suppress(
    n: usize,
    order: &[usize],
    mut overlaps: impl FnMut(usize, usize) -> bool,
) -> Vec<usize> {
    let mut suppressed = vec![false; n];
    let mut keep = Vec::new();
    for (oi, &i) in order.iter().enumerate() {
        if suppressed[i] {
            continue;
        }
        keep.push(i);
        for &j in &order[oi + 1..] {
            if !suppressed[j] && overlaps(i, j) {
                suppressed[j] = true;
            }
        }
    }
    keep
}

/// Greedy NMS over the boxes listed in `order`.
fn greedy<T: BoxCoord>(
    boxes: &[[T; 4]],
    areas: &[T],
    order: &[usize],
    iou_threshold: f64,
) -> Vec<usize> {
    greedy_suppress(boxes.len(), order, |i, j| {
        let inter = box_intersection(&boxes[i], &boxes[j]);
        // As torchvision: 0/0 is NaN and NaN > thr is false.
        let ovr = inter / (areas[i] + areas[j] - inter);
        ovr.to_f64() > iou_threshold
    })
}

/// Non-maximum suppression as `torchvision.ops.nms`: boxes visited by
/// descending score (ties by index), a box is dropped when its IoU with a
/// kept box exceeds `iou_threshold`; returns kept indices in visit order.
pub fn nms<T: BoxCoord>(boxes: &[[T; 4]], scores: &[T], iou_threshold: f64) -> Result<Vec<usize>> {
    check_boxes(boxes, "input")?;
    check_scores(scores, boxes.len())?;
    let order = order_by_score(scores);
    let areas: Vec<T> = boxes.iter().map(box_area).collect();
    Ok(greedy(boxes, &areas, &order, iou_threshold))
}

/// Class-aware NMS as `torchvision.ops.batched_nms`: boxes of different
/// `classes` never suppress each other. Output in descending score order,
/// ties by index (what torchvision's coordinate-offset path returns).
pub fn batched_nms<T: BoxCoord>(
    boxes: &[[T; 4]],
    scores: &[T],
    classes: &[i64],
    iou_threshold: f64,
) -> Result<Vec<usize>> {
    check_boxes(boxes, "input")?;
    check_scores(scores, boxes.len())?;
    if classes.len() != boxes.len() {
        return Err(KernelError::InvalidInput(format!(
            "{} class ids for {} boxes",
            classes.len(),
            boxes.len()
        )));
    }
    let order = order_by_score(scores);
    // Per class, keeping the global order inside each class.
    let mut by_class: std::collections::BTreeMap<i64, Vec<usize>> = Default::default();
    for &i in &order {
        by_class.entry(classes[i]).or_default().push(i);
    }
    let areas: Vec<T> = boxes.iter().map(box_area).collect();
    let mut kept = vec![false; boxes.len()];
    for members in by_class.values() {
        for i in greedy(boxes, &areas, members, iou_threshold) {
            kept[i] = true;
        }
    }
    Ok(order.into_iter().filter(|&i| kept[i]).collect())
}
