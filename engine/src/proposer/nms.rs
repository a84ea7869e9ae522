//! Rotated NMS and IoU for grasps, over `tog_kernels::rotated`.

use tog_kernels::rotated::{rotated_iou as rect_iou, rotated_nms, RotatedRect};

use crate::error::Result;
use crate::types::Grasp;

/// The grasp's rectangle (same corner convention as [`Grasp::corners`]).
pub fn to_rect(g: &Grasp) -> RotatedRect {
    RotatedRect::new(g.cx, g.cy, g.w, g.h, g.theta_rad)
}

/// IoU of two grasp rectangles (exact convex clipping).
pub fn rotated_iou(a: &Grasp, b: &Grasp) -> Result<f64> {
    Ok(rect_iou(&to_rect(a), &to_rect(b))?)
}

/// Greedy NMS: highest score first (earlier index on ties); drops every
/// grasp whose IoU with a kept one exceeds `iou_threshold`. Returns kept
/// indices in descending-score order. Non-finite fields are an error.
pub fn nms(grasps: &[Grasp], iou_threshold: f64) -> Result<Vec<usize>> {
    let rects: Vec<RotatedRect> = grasps.iter().map(to_rect).collect();
    let scores: Vec<f64> = grasps.iter().map(|g| g.score).collect();
    Ok(rotated_nms(&rects, &scores, iou_threshold)?)
}
