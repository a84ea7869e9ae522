//! The per-trial metrics of `docs/reference.md` ("Evaluation") and their aggregates.
//!
//! - Grasp correct: some ground-truth grasp of the target with rotated-
//!   rectangle IoU `> 0.25` and angle difference `< 30°`, the difference
//!   taken modulo π (`d = |θp − θg| mod π`, `min(d, π − d)`).
//! - Task-oriented grasp correct: grasp correct and its centre pixel
//!   (floor of the continuous centre; outside the image = outside) in the
//!   ground-truth task region Q.
//! - Affordance F1: `2|Q̂ ∧ Q| / (|Q̂| + |Q|)` per trial, 1 when both are
//!   empty, averaged over trials (a missing prediction is an empty Q̂).
//! - Recognition: the chosen segment's best-IoU non-crowd ground truth
//!   (first in file order on ties) when that IoU is `≥ 0.5`; correct when it
//!   is the target. Macro F1 averages, over the true labels of the group,
//!   `2PR/(P+R)` with `P = tp/(tp+fp)`, `R = tp/(tp+fn)` (0 when undefined);
//!   a trial with no matched instance predicts "none", which counts against
//!   precision of no label and against recall of its true label.

use std::collections::{BTreeMap, BTreeSet};

use tog_engine::types::Grasp;
use tog_kernels::RotatedRect;

/// IoU threshold of a correct grasp (strict `>`).
pub const GRASP_IOU_THRESHOLD: f64 = 0.25;
/// Angle threshold of a correct grasp, radians (strict `<`).
pub const GRASP_ANGLE_THRESHOLD_RAD: f64 = std::f64::consts::PI / 6.0;
/// IoU a chosen segment needs with a ground truth to count as recognizing it.
pub const RECOGNITION_IOU_THRESHOLD: f64 = 0.5;

/// Angle between two grasp axes modulo π, in [0, π/2].
pub fn angle_difference_mod_pi(a_rad: f64, b_rad: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let d = (a_rad - b_rad).abs().rem_euclid(pi);
    d.min(pi - d)
}

/// IoU of two rotated rectangles `(cx, cy, w, h, θ)` (exact convex clipping,
/// [`tog_kernels::rotated::rotated_iou`]); 0 when either has no area.
pub fn rotated_iou(a: [f64; 5], b: [f64; 5]) -> tog_kernels::Result<f64> {
    let r = |x: [f64; 5]| RotatedRect::new(x[0], x[1], x[2], x[3], x[4]);
    tog_kernels::rotated::rotated_iou(&r(a), &r(b))
}

/// Whether `pred` matches some ground-truth grasp `(cx, cy, w, h, θ)`.
/// Fails on non-finite or negative-sized rectangles.
pub fn grasp_correct(pred: &Grasp, gts: &[[f64; 5]]) -> tog_kernels::Result<bool> {
    let p = [pred.cx, pred.cy, pred.w, pred.h, pred.theta_rad];
    for g in gts {
        if angle_difference_mod_pi(p[4], g[4]) < GRASP_ANGLE_THRESHOLD_RAD
            && rotated_iou(p, *g)? > GRASP_IOU_THRESHOLD
        {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Pixel F1 of a predicted and a ground-truth region from their areas and overlap.
pub fn pixel_f1(pred_area: u64, gt_area: u64, intersection: u64) -> f64 {
    if pred_area + gt_area == 0 {
        1.0
    } else {
        2.0 * intersection as f64 / (pred_area + gt_area) as f64
    }
}

/// Macro F1 over the true labels: `pairs` are `(true, predicted)`, `None` = no prediction.
pub fn macro_f1(pairs: &[(String, Option<String>)]) -> f64 {
    let labels: BTreeSet<&str> = pairs.iter().map(|(t, _)| t.as_str()).collect();
    if labels.is_empty() {
        return 0.0;
    }
    let mut tp: BTreeMap<&str, u64> = BTreeMap::new();
    let mut fp: BTreeMap<&str, u64> = BTreeMap::new();
    let mut fneg: BTreeMap<&str, u64> = BTreeMap::new();
    for (t, p) in pairs {
        match p.as_deref() {
            Some(p) if p == t => *tp.entry(t.as_str()).or_default() += 1,
            Some(p) => {
                *fp.entry(p).or_default() += 1;
                *fneg.entry(t.as_str()).or_default() += 1;
            }
            None => *fneg.entry(t.as_str()).or_default() += 1,
        }
    }
    let f1s: Vec<f64> = labels
        .iter()
        .map(|l| {
            let tp = *tp.get(l).unwrap_or(&0) as f64;
            let fp = *fp.get(l).unwrap_or(&0) as f64;
            let fneg = *fneg.get(l).unwrap_or(&0) as f64;
            let p = if tp + fp > 0.0 { tp / (tp + fp) } else { 0.0 };
            let r = if tp + fneg > 0.0 {
                tp / (tp + fneg)
            } else {
                0.0
            };
            if p + r > 0.0 {
                2.0 * p * r / (p + r)
            } else {
                0.0
            }
        })
        .collect();
    f1s.iter().sum::<f64>() / f1s.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_difference_wraps_modulo_pi() {
        let pi = std::f64::consts::PI;
        assert!((angle_difference_mod_pi(pi / 2.0 - 0.1, -pi / 2.0 + 0.1) - 0.2).abs() < 1e-12);
        assert!((angle_difference_mod_pi(0.0, pi) - 0.0).abs() < 1e-12);
        assert!((angle_difference_mod_pi(0.3, -0.2) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn rotated_iou_of_hand_derivable_cases() {
        let iou = |a, b| rotated_iou(a, b).unwrap();
        // Identical.
        assert!((iou([5.0, 5.0, 4.0, 2.0, 0.3], [5.0, 5.0, 4.0, 2.0, 0.3]) - 1.0).abs() < 1e-12);
        // Half-shifted axis-aligned squares: overlap 2x4 of 4x4 each -> 8/24.
        assert!(
            (iou([0.0, 0.0, 4.0, 4.0, 0.0], [2.0, 0.0, 4.0, 4.0, 0.0]) - 8.0 / 24.0).abs() < 1e-12
        );
        // A square rotated by 90 degrees is itself.
        assert!(
            (iou(
                [0.0, 0.0, 4.0, 4.0, 0.0],
                [0.0, 0.0, 4.0, 4.0, std::f64::consts::FRAC_PI_2]
            ) - 1.0)
                .abs()
                < 1e-9
        );
        // Disjoint.
        assert_eq!(
            iou([0.0, 0.0, 2.0, 2.0, 0.0], [10.0, 0.0, 2.0, 2.0, 0.7]),
            0.0
        );
        // A 4x2 cross over itself rotated 90 degrees: overlap 2x2 = 4 of union 12.
        assert!(
            (iou(
                [0.0, 0.0, 4.0, 2.0, 0.0],
                [0.0, 0.0, 4.0, 2.0, std::f64::consts::FRAC_PI_2]
            ) - 4.0 / 12.0)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn macro_f1_by_hand() {
        let s = |x: &str| x.to_string();
        // a: tp 1, fn 1 (predicted b), fp 0 -> P 1, R .5, F1 2/3; b: tp 1, fp 1 -> P .5, R 1 -> 2/3.
        let pairs = vec![
            (s("a"), Some(s("a"))),
            (s("a"), Some(s("b"))),
            (s("b"), Some(s("b"))),
        ];
        assert!((macro_f1(&pairs) - 2.0 / 3.0).abs() < 1e-12);
        // A miss only hurts recall.
        let pairs = vec![(s("a"), Some(s("a"))), (s("a"), None)];
        assert!((macro_f1(&pairs) - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(pixel_f1(0, 0, 0), 1.0);
        assert_eq!(pixel_f1(10, 10, 5), 0.5);
    }
}
