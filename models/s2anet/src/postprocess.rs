//! Test-time post-processing: mmrotate's `RotatedAnchorHead._get_bboxes_single`
//! on the ODM outputs, then `multiclass_nms_rotated` with mmcv's rotated NMS.
//!
//! Per level: sigmoid scores; when a level has more than `nms_pre`
//! locations, the `nms_pre` with the highest best-class score; decode
//! against the FAM boxes with the centre clamped to the resized (unpadded)
//! image. Then all levels together: `(x, y, w, h)` divided by the resize
//! scale (`(sx, sy, sx, sy)`, the angle untouched), every (box, class) with
//! score `> score_thr`, rotated NMS per class by descending score that
//! **suppresses at IoU ≥ `iou_thr`** (mmcv's `nms_rotated_cpu` compares
//! `ovr >= iou_threshold` although its docstring says "greater than"), and
//! the first `max_per_img`. mmrotate separates classes by shifting centres
//! by `label · (max coordinate + 1)`; running NMS within each class is the
//! same thing without the large coordinates.
//!
//! Ties in score are visited by index (torch's sort order for equal keys is
//! unspecified). Beyond the reference: boxes or scores that are not finite
//! (a broken checkpoint) and boxes with a side below
//! [`MIN_SIDE_PX`] are dropped before NMS and counted in [`Detections`].

use std::cmp::Ordering;

use tog_kernels::rotated::{rotated_iou, RotatedRect};

use crate::coder::{decode, RBox};
use crate::config::S2ANetConfig;
use crate::model::LevelOutput;

/// Boxes with `w` or `h` below this many (original-image) pixels are dropped as degenerate.
pub const MIN_SIDE_PX: f32 = 1e-3;

/// One detection in original-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// `[cx, cy, w, h, a]` as mmrotate reports it (see [`crate::coder`]).
    pub rbox: RBox,
    /// Sigmoid class score.
    pub score: f32,
    /// 0-based class.
    pub label: usize,
}

/// The detections of one image and what was dropped on the way.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Detections {
    /// Kept detections, by descending score.
    pub detections: Vec<Detection>,
    /// (box, class) pairs above the score threshold before NMS.
    pub candidates: usize,
    /// Pairs dropped because a box coordinate or score was NaN/∞.
    pub dropped_non_finite: usize,
    /// Pairs dropped because the box had a side below [`MIN_SIDE_PX`].
    pub dropped_degenerate: usize,
}

/// How the network input relates to the original image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageGeometry {
    /// Resized, unpadded `(height, width)` (mmrotate's `img_shape`).
    pub resized: (usize, usize),
    /// `(w_scale, h_scale)`: resized size over original size, per axis.
    pub scale: (f32, f32),
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Descending by value, NaN last, ties by index.
fn by_score_desc(a: (usize, f32), b: (usize, f32)) -> Ordering {
    let key = |v: f32| if v.is_nan() { f32::NEG_INFINITY } else { v };
    key(b.1).total_cmp(&key(a.1)).then(a.0.cmp(&b.0))
}

/// Runs the post-processing on the network's levels.
pub fn detect(levels: &[LevelOutput], geom: ImageGeometry, cfg: &S2ANetConfig) -> Detections {
    let nc = cfg.num_classes;
    let t = &cfg.test;
    let mut boxes: Vec<RBox> = Vec::new();
    let mut scores: Vec<f32> = Vec::new();
    for lvl in levels {
        let n = lvl.rois.len();
        let mut rows: Vec<usize> = (0..n).collect();
        if n > t.nms_pre {
            let mut best: Vec<(usize, f32)> = (0..n)
                .map(|i| {
                    let m = lvl.logits[i * nc..(i + 1) * nc]
                        .iter()
                        .map(|&l| sigmoid(l))
                        .fold(f32::NEG_INFINITY, f32::max);
                    (i, m)
                })
                .collect();
            best.sort_by(|a, b| by_score_desc(*a, *b));
            rows = best.iter().take(t.nms_pre).map(|&(i, _)| i).collect();
        }
        for i in rows {
            boxes.push(decode(
                &lvl.rois[i],
                &lvl.deltas[i * 5..i * 5 + 5],
                cfg.angle_version,
                Some(geom.resized),
            ));
            scores.extend(lvl.logits[i * nc..(i + 1) * nc].iter().map(|&l| sigmoid(l)));
        }
    }
    let (sx, sy) = geom.scale;
    for b in &mut boxes {
        b[0] /= sx;
        b[1] /= sy;
        b[2] /= sx;
        b[3] /= sy;
    }
    let mut out = Detections::default();
    // (candidate index, score), candidates as (box row, class).
    let mut cands: Vec<(usize, usize, f32)> = Vec::new();
    for (r, b) in boxes.iter().enumerate() {
        for c in 0..nc {
            let s = scores[r * nc + c];
            if s.is_nan() {
                out.dropped_non_finite += 1;
                continue;
            }
            if s <= t.score_thr {
                continue;
            }
            out.candidates += 1;
            if b.iter().any(|v| !v.is_finite()) {
                out.dropped_non_finite += 1;
            } else if b[2] < MIN_SIDE_PX || b[3] < MIN_SIDE_PX {
                out.dropped_degenerate += 1;
            } else {
                cands.push((r, c, s));
            }
        }
    }
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| by_score_desc((a, cands[a].2), (b, cands[b].2)));
    let rects: Vec<RotatedRect> = cands
        .iter()
        .map(|&(r, _, _)| {
            let b = boxes[r];
            RotatedRect::new(
                f64::from(b[0]),
                f64::from(b[1]),
                f64::from(b[2]),
                f64::from(b[3]),
                f64::from(b[4]),
            )
        })
        .collect();
    let mut suppressed = vec![false; cands.len()];
    let mut kept: Vec<usize> = Vec::new();
    for (pos, &i) in order.iter().enumerate() {
        if suppressed[i] {
            continue;
        }
        kept.push(i);
        if kept.len() == t.max_per_img {
            break;
        }
        for &j in &order[pos + 1..] {
            if suppressed[j] || cands[j].1 != cands[i].1 {
                continue;
            }
            // Both rectangles are finite with positive sides, so the IoU is defined.
            let iou = rotated_iou(&rects[i], &rects[j]).unwrap_or(0.0);
            if iou >= f64::from(t.iou_thr) {
                suppressed[j] = true;
            }
        }
    }
    out.detections = kept
        .into_iter()
        .map(|i| {
            let (r, c, s) = cands[i];
            Detection {
                rbox: boxes[r],
                score: s,
                label: c,
            }
        })
        .collect();
    out
}

/// A reference implementation's detections (mmrotate's `(boxes, scores,
/// labels)`, in its order), to compare ours with as sets.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReferenceDetections {
    /// `[cx, cy, w, h, a]` per detection.
    pub boxes: Vec<RBox>,
    /// Scores.
    pub scores: Vec<f32>,
    /// 0-based classes.
    pub labels: Vec<usize>,
}

/// `ours` reordered to pair with the reference's detections: for each
/// reference detection in its order, the unpaired one of ours with the same
/// label and the largest rotated IoU (ties: the closer score), by
/// [`tog_nn::taps::reference_order`]: ours left unpaired fill the
/// reference's unpaired places in our order, then follow it, so an
/// element-wise comparison of the result with the reference fails exactly
/// when the two sets differ (a different count is a different shape).
pub fn in_reference_order(ours: &[Detection], reference: &ReferenceDetections) -> Vec<Detection> {
    let rect = |b: &RBox| {
        RotatedRect::new(
            f64::from(b[0]),
            f64::from(b[1]),
            f64::from(b[2]),
            f64::from(b[3]),
            f64::from(b[4]),
        )
    };
    let n = reference
        .boxes
        .len()
        .min(reference.scores.len())
        .min(reference.labels.len());
    let theirs: Vec<RotatedRect> = reference.boxes[..n].iter().map(rect).collect();
    let mine: Vec<RotatedRect> = ours.iter().map(|d| rect(&d.rbox)).collect();
    let order = tog_nn::taps::reference_order(ours.len(), theirs.len(), |k, j| {
        if ours[k].label != reference.labels[j] {
            return None;
        }
        let iou = rotated_iou(&mine[k], &theirs[j]).unwrap_or(0.0);
        (iou > 0.0).then(|| (iou, -f64::from((ours[k].score - reference.scores[j]).abs())))
    });
    order.into_iter().map(|k| ours[k]).collect()
}

/// Tier of the detections' scores (sigmoids after the whole network).
pub const SCORE_TIER: tog_nn::taps::Tier = tog_nn::taps::Tier::ENCODER;

/// The detections as taps `dets.boxes` `(n, 5)` ([`crate::model::BOX_TIER`]),
/// `dets.scores` `(n)` ([`SCORE_TIER`]) and `dets.labels` `(n)` (EXACT), in
/// the order given.
pub fn detection_taps(dets: &[Detection]) -> tog_nn::taps::Taps {
    let mut t = tog_nn::taps::Taps::new();
    t.push(
        "dets.boxes",
        vec![dets.len(), 5],
        dets.iter().flat_map(|d| d.rbox).collect(),
        crate::model::BOX_TIER,
    );
    t.push(
        "dets.scores",
        vec![dets.len()],
        dets.iter().map(|d| d.score).collect(),
        SCORE_TIER,
    );
    t.push(
        "dets.labels",
        vec![dets.len()],
        dets.iter().map(|d| d.label as f32).collect(),
        tog_nn::taps::Tier::EXACT,
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level(rois: Vec<RBox>, logits: Vec<f32>) -> LevelOutput {
        let n = rois.len();
        LevelOutput {
            stride: 8,
            height: 1,
            width: n,
            rois,
            aligned: None,
            logits,
            deltas: vec![0.0; 5 * n],
        }
    }

    fn cfg() -> S2ANetConfig {
        S2ANetConfig::r50_fpn_le135().with_classes(1)
    }

    const GEOM: ImageGeometry = ImageGeometry {
        resized: (100, 100),
        scale: (1.0, 1.0),
    };

    #[test]
    fn iou_equal_to_the_threshold_suppresses() {
        // IoU of [0,2]x[0,1] and [0,1]x[0,1] is exactly 1/2.
        let mut c = cfg();
        c.test.iou_thr = 0.5;
        let l = level(
            vec![[1.0, 0.5, 2.0, 1.0, 0.0], [0.5, 0.5, 1.0, 1.0, 0.0]],
            vec![2.0, 1.0],
        );
        let d = detect(std::slice::from_ref(&l), GEOM, &c);
        assert_eq!(d.detections.len(), 1);
        assert_eq!(d.detections[0].rbox[2], 2.0);
        c.test.iou_thr = 0.51;
        assert_eq!(detect(&[l], GEOM, &c).detections.len(), 2);
    }

    #[test]
    fn detections_pair_with_the_reference_by_label_and_iou() {
        let d = |x: f32, label: usize, score: f32| Detection {
            rbox: [x, 10.0, 8.0, 4.0, 0.1],
            score,
            label,
        };
        let ours = [d(50.0, 0, 0.9), d(10.0, 1, 0.8), d(10.2, 0, 0.7)];
        let reference = ReferenceDetections {
            boxes: vec![
                [10.0, 10.0, 8.0, 4.0, 0.1],
                [10.0, 10.0, 8.0, 4.0, 0.1],
                [50.0, 10.0, 8.0, 4.0, 0.1],
            ],
            scores: vec![0.7, 0.8, 0.9],
            labels: vec![0, 1, 0],
        };
        let got = in_reference_order(&ours, &reference);
        assert_eq!(got, vec![ours[2], ours[1], ours[0]]);
        // A reference detection without a partner takes one of ours that is
        // left, whose values then differ; extra ones of ours follow.
        let reference = ReferenceDetections {
            boxes: vec![[300.0, 10.0, 8.0, 4.0, 0.1]],
            scores: vec![0.5],
            labels: vec![0],
        };
        assert_eq!(in_reference_order(&ours, &reference), ours.to_vec());
        let t = detection_taps(&ours);
        assert_eq!(
            t.get("dets.labels").map(|t| t.data.clone()),
            Some(vec![0.0, 1.0, 0.0])
        );
        assert_eq!(
            t.get("dets.boxes").map(|t| t.shape.clone()),
            Some(vec![3, 5])
        );
    }

    #[test]
    fn broken_values_are_dropped_and_counted() {
        let l = level(
            vec![
                [10.0, 10.0, f32::NAN, 4.0, 0.0],
                [30.0, 30.0, 0.0, 4.0, 0.0],
                [60.0, 60.0, 4.0, 4.0, 0.0],
                [80.0, 80.0, 4.0, 4.0, 0.0],
            ],
            vec![3.0, 3.0, f32::NAN, -10.0],
        );
        let d = detect(&[l], GEOM, &cfg());
        assert!(d.detections.is_empty());
        assert_eq!((d.dropped_non_finite, d.dropped_degenerate), (2, 1));
    }
}
