//! torchvision's `RoIHeads` at inference: `TwoMLPHead` + `FastRCNNPredictor`
//! on 7×7 pooled proposals, `postprocess_detections`, then `MaskRCNNHeads` +
//! `MaskRCNNPredictor` on 14×14 pooled detections.

use candle_nn::VarBuilder;
use rayon::prelude::*;
use tog_nn::conv::{Activation, Conv2d, ConvSpec, ConvTranspose2d, FeatureMap};
use tog_nn::dense::{to_vec, Linear};
use tog_nn::taps::{Taps, Tier};

use crate::boxes::{big_enough, clip_to_image, decode, torchvision_batched_nms};
use crate::config::MaskRcnnConfig;
use crate::error::Result;
use crate::pooler::MultiScaleRoiAlign;

/// The tier of mask probabilities (`sigmoid` of the mask logits, and their
/// pasted interpolation): 1e-3 absolute. The logits are compared in the
/// scaled `ENCODER` tier, 1e-4 of their range; a full-size network's
/// logits span hundreds, and the sigmoid's slope (up to 1/4) turns a logit
/// within that tier into a probability up to ~1e-2 off, beyond `ENCODER`'s
/// 1e-4 on a range of 1 (measured: 6.2e-4 on a random full-size R50-FPN,
/// logits within 1.1e-5 of their range). 1e-3 is what logits within
/// `ENCODER` of a ±10 range give at most (`(1e-3 + 1e-2) / 4`), tightened.
pub const PROBABILITY: Tier = Tier::close("PROBABILITY", 1e-3, 0.0);

/// Box-head output for one image, before the mask branch (resized frame).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BoxDetections {
    /// `[x1, y1, x2, y2]`.
    pub boxes: Vec<[f32; 4]>,
    /// Class ids (1-based: 0 is the background and never returned).
    pub labels: Vec<usize>,
    /// Class probabilities.
    pub scores: Vec<f32>,
}

/// `roi_heads.{box_head, box_predictor, mask_head, mask_predictor}`.
#[derive(Clone, Debug)]
pub struct RoiHeads {
    num_classes: usize,
    box_pool: MultiScaleRoiAlign,
    mask_pool: MultiScaleRoiAlign,
    fc6: Linear,
    fc7: Linear,
    /// `cls_score` and `bbox_pred` stacked: `K + 4K` outputs.
    predictor: Linear,
    mask_convs: Vec<Conv2d>,
    deconv: ConvTranspose2d,
    /// `mask_fcn_logits`: `(K, C)` row-major and `(K,)`.
    mask_logits_w: Vec<f32>,
    mask_logits_b: Vec<f32>,
    score_thresh: f32,
    nms_thresh: f64,
    detections_per_img: usize,
}

impl RoiHeads {
    /// Loads the heads under `roi_heads` for `cfg`.
    pub fn new(cfg: &MaskRcnnConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let c = cfg.fpn_channels;
        let r = cfg.representation_size;
        let k = cfg.num_classes;
        // fc6 reads the pooled map flattened as (C, 7, 7); ours is (7, 7, C): permute its columns once.
        let vb6 = vb.pp("box_head.fc6");
        let w6 = to_vec(&vb6.get((r, c * 49), "weight")?)?;
        let mut w6p = vec![0.0f32; w6.len()];
        for o in 0..r {
            for ch in 0..c {
                for s in 0..49 {
                    w6p[o * c * 49 + s * c + ch] = w6[o * c * 49 + ch * 49 + s];
                }
            }
        }
        let fc6 = Linear::from_parts(w6p, Some(to_vec(&vb6.get(r, "bias")?)?), c * 49, r)?;
        let fc7 = Linear::load(r, r, true, vb.pp("box_head.fc7"))?;
        let cls = Linear::load(r, k, true, vb.pp("box_predictor.cls_score"))?;
        let reg = Linear::load(r, 4 * k, true, vb.pp("box_predictor.bbox_pred"))?;
        let predictor = Linear::concat(&[cls, reg])?;
        let mut mask_convs = Vec::with_capacity(cfg.mask_layers.len());
        let mut in_ch = c;
        for (i, &w) in cfg.mask_layers.iter().enumerate() {
            mask_convs.push(Conv2d::load(
                ConvSpec::new(in_ch, w, 3).padding(1),
                true,
                vb.pp(format!("mask_head.{i}.0")),
            )?);
            in_ch = w;
        }
        let vbp = vb.pp("mask_predictor");
        let deconv = ConvTranspose2d::load(in_ch, in_ch, 2, vbp.pp("conv5_mask"))?;
        let mask_logits_w = to_vec(&vbp.pp("mask_fcn_logits").get((k, in_ch, 1, 1), "weight")?)?;
        let mask_logits_b = to_vec(&vbp.pp("mask_fcn_logits").get(k, "bias")?)?;
        Ok(Self {
            num_classes: k,
            box_pool: MultiScaleRoiAlign {
                output: 7,
                sampling_ratio: 2,
            },
            mask_pool: MultiScaleRoiAlign {
                output: 14,
                sampling_ratio: 2,
            },
            fc6,
            fc7,
            predictor,
            mask_convs,
            deconv,
            mask_logits_w,
            mask_logits_b,
            score_thresh: cfg.box_score_thresh,
            nms_thresh: cfg.box_nms_thresh,
            detections_per_img: cfg.detections_per_img,
        })
    }

    /// Box head and `postprocess_detections` for one image's proposals.
    pub fn detect(
        &self,
        levels: &[FeatureMap],
        proposals: &[[f32; 4]],
        resized: (usize, usize),
    ) -> Result<BoxDetections> {
        self.detect_tapped(levels, proposals, resized, None)
    }

    /// [`Self::detect`], copying its stages into `taps` when given:
    /// `roi_heads.box_roi_pool` (`[P, C, 7, 7]`), `roi_heads.box_head`
    /// (`[P, R]`, after `fc7`'s ReLU), `roi_heads.class_logits` (`[P, K]`),
    /// `roi_heads.box_regression` (`[P, 4K]`), then the detections
    /// `roi_heads.boxes` (`[D, 4]`, resized frame), `roi_heads.scores` and
    /// `roi_heads.labels` (`[D]`).
    pub fn detect_tapped(
        &self,
        levels: &[FeatureMap],
        proposals: &[[f32; 4]],
        resized: (usize, usize),
        mut taps: Option<&mut Taps>,
    ) -> Result<BoxDetections> {
        let k = self.num_classes;
        if proposals.is_empty() {
            if let Some(t) = taps {
                let c = levels.first().map_or(0, |l| l.channels);
                t.push(
                    "roi_heads.box_roi_pool",
                    vec![0, c, 7, 7],
                    vec![],
                    Tier::ENCODER,
                );
                t.push(
                    "roi_heads.box_head",
                    vec![0, self.fc7.out_dim()],
                    vec![],
                    Tier::ENCODER,
                );
                t.push("roi_heads.class_logits", vec![0, k], vec![], Tier::ENCODER);
                t.push(
                    "roi_heads.box_regression",
                    vec![0, 4 * k],
                    vec![],
                    Tier::ENCODER,
                );
                push_detections(t, &BoxDetections::default());
            }
            return Ok(BoxDetections::default());
        }
        let pooled = self.box_pool.pool(levels, proposals, resized.0)?;
        if let Some(t) = taps.as_deref_mut() {
            t.push_nchw("roi_heads.box_roi_pool", &pooled, Tier::ENCODER);
        }
        let n = proposals.len();
        let mut h = self.fc6.forward(&pooled.data, n)?;
        drop(pooled);
        h.par_iter_mut().for_each(|v| *v = v.max(0.0));
        let mut h = self.fc7.forward(&h, n)?;
        h.par_iter_mut().for_each(|v| *v = v.max(0.0));
        let out = self.predictor.forward(&h, n)?;
        if let Some(t) = taps.as_deref_mut() {
            t.push(
                "roi_heads.box_head",
                vec![n, self.fc7.out_dim()],
                h.clone(),
                Tier::ENCODER,
            );
            let (mut logits, mut deltas) =
                (Vec::with_capacity(n * k), Vec::with_capacity(n * 4 * k));
            for row in out.chunks_exact(5 * k) {
                logits.extend_from_slice(&row[..k]);
                deltas.extend_from_slice(&row[k..]);
            }
            t.push("roi_heads.class_logits", vec![n, k], logits, Tier::ENCODER);
            t.push(
                "roi_heads.box_regression",
                vec![n, 4 * k],
                deltas,
                Tier::ENCODER,
            );
        }
        let mut boxes = Vec::new();
        let mut scores = Vec::new();
        let mut labels = Vec::new();
        for (p, row) in out.chunks_exact(5 * k).enumerate() {
            let (logits, deltas) = row.split_at(k);
            let probs = softmax(logits);
            for cls in 1..k {
                let mut b = decode(
                    &deltas[cls * 4..cls * 4 + 4],
                    &proposals[p],
                    [10.0, 10.0, 5.0, 5.0],
                );
                clip_to_image(&mut b, resized);
                if probs[cls] > self.score_thresh && big_enough(&b, 1e-2) {
                    boxes.push(b);
                    scores.push(probs[cls]);
                    labels.push(cls as i64);
                }
            }
        }
        let keep = torchvision_batched_nms(&boxes, &scores, &labels, self.nms_thresh)?;
        let keep = &keep[..keep.len().min(self.detections_per_img)];
        let det = BoxDetections {
            boxes: keep.iter().map(|&i| boxes[i]).collect(),
            labels: keep.iter().map(|&i| labels[i] as usize).collect(),
            scores: keep.iter().map(|&i| scores[i]).collect(),
        };
        if let Some(t) = taps {
            push_detections(t, &det);
        }
        Ok(det)
    }

    /// `maskrcnn_inference`: the `28 × 28` probability map of each
    /// detection's own class (row-major, one `Vec` per detection).
    pub fn masks(
        &self,
        levels: &[FeatureMap],
        det: &BoxDetections,
        resized: (usize, usize),
    ) -> Result<Vec<Vec<f32>>> {
        self.masks_tapped(levels, det, resized, None)
    }

    /// [`Self::masks`], copying its stages into `taps` when given:
    /// `roi_heads.mask_roi_pool` (`[D, C, 14, 14]`), `roi_heads.mask_head`
    /// (`[D, C', 14, 14]`, after the last 3×3 convolution's ReLU),
    /// `roi_heads.mask_logits` (`[D, 28, 28]`: the logits of each detection's
    /// own class) and `roi_heads.mask_probs` (`[D, 28, 28]`, their sigmoid).
    pub fn masks_tapped(
        &self,
        levels: &[FeatureMap],
        det: &BoxDetections,
        resized: (usize, usize),
        mut taps: Option<&mut Taps>,
    ) -> Result<Vec<Vec<f32>>> {
        if det.boxes.is_empty() {
            if let Some(t) = taps {
                let c = levels.first().map_or(0, |l| l.channels);
                let cm = self.mask_convs.last().map_or(c, |m| m.spec().out_channels);
                t.push(
                    "roi_heads.mask_roi_pool",
                    vec![0, c, 14, 14],
                    vec![],
                    Tier::ENCODER,
                );
                t.push(
                    "roi_heads.mask_head",
                    vec![0, cm, 14, 14],
                    vec![],
                    Tier::ENCODER,
                );
                t.push(
                    "roi_heads.mask_logits",
                    vec![0, 28, 28],
                    vec![],
                    Tier::ENCODER,
                );
                t.push("roi_heads.mask_probs", vec![0, 28, 28], vec![], PROBABILITY);
            }
            return Ok(Vec::new());
        }
        let mut x = self.mask_pool.pool(levels, &det.boxes, resized.0)?;
        if let Some(t) = taps.as_deref_mut() {
            t.push_nchw("roi_heads.mask_roi_pool", &x, Tier::ENCODER);
        }
        for conv in &self.mask_convs {
            x = conv.forward(&x, Activation::Relu, None)?;
        }
        if let Some(t) = taps.as_deref_mut() {
            t.push_nchw("roi_heads.mask_head", &x, Tier::ENCODER);
        }
        let x = self.deconv.forward(&x, true)?;
        let c = x.channels;
        let per = x.height * x.width;
        // Only the detected class's logit channel is needed per detection.
        let logit_map = |d: usize| -> Vec<f32> {
            let label = det.labels[d];
            let w = &self.mask_logits_w[label * c..][..c];
            let b = self.mask_logits_b[label];
            let img = &x.data[d * per * c..][..per * c];
            img.chunks_exact(c)
                .map(|px| px.iter().zip(w).fold(0.0f32, |s, (a, b)| s + a * b) + b)
                .collect()
        };
        let sigmoid = |z: f32| 1.0 / (1.0 + (-z).exp());
        let Some(t) = taps else {
            let maps = (0..det.boxes.len())
                .into_par_iter()
                .map(|d| logit_map(d).into_iter().map(sigmoid).collect())
                .collect();
            return Ok(maps);
        };
        let logits: Vec<Vec<f32>> = (0..det.boxes.len())
            .into_par_iter()
            .map(logit_map)
            .collect();
        let maps: Vec<Vec<f32>> = logits
            .iter()
            .map(|l| l.iter().copied().map(sigmoid).collect())
            .collect();
        let d = det.boxes.len();
        let shape = vec![d, x.height, x.width];
        t.push(
            "roi_heads.mask_logits",
            shape.clone(),
            logits.concat(),
            Tier::ENCODER,
        );
        t.push("roi_heads.mask_probs", shape, maps.concat(), PROBABILITY);
        Ok(maps)
    }
}

/// The detections as taps: `roi_heads.boxes` `[D, 4]`, `roi_heads.scores`
/// `[D]` (`ENCODER`) and `roi_heads.labels` `[D]` (`EXACT`).
fn push_detections(t: &mut Taps, det: &BoxDetections) {
    let d = det.boxes.len();
    t.push(
        "roi_heads.boxes",
        vec![d, 4],
        det.boxes.iter().flatten().copied().collect(),
        Tier::ENCODER,
    );
    t.push(
        "roi_heads.scores",
        vec![d],
        det.scores.clone(),
        Tier::ENCODER,
    );
    t.push(
        "roi_heads.labels",
        vec![d],
        det.labels.iter().map(|&l| l as f32).collect(),
        Tier::EXACT,
    );
}

/// `F.softmax` in `f32`: `exp(x − max) / Σ`.
fn softmax(x: &[f32]) -> Vec<f32> {
    let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = x.iter().map(|&v| (v - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.into_iter().map(|v| v / s).collect()
}
