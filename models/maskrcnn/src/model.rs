//! The whole detector: transform → ResNet body → FPN → RPN → box head →
//! mask head → boxes and masks in the original image.

use std::time::{Duration, Instant};

use candle_nn::VarBuilder;
use image::RgbImage;
use tog_kernels::BitMask;
use tog_nn::taps::{Taps, Tier};
use tog_resnet::ResNet;

use crate::config::MaskRcnnConfig;
use crate::error::MaskRcnnError;
use crate::error::Result;
use crate::fpn::Fpn;
use crate::processor::{boxes_to_original, paste_mask, paste_mask_probs, transform};
use crate::roi_heads::{BoxDetections, RoiHeads};
use crate::rpn::{Proposals, Rpn};

/// One detection in the original image.
#[derive(Clone, Debug)]
pub struct Detection {
    /// `[x1, y1, x2, y2]` in original-image pixels.
    pub bbox: [f32; 4],
    /// Class id (1-based; 0 is the background).
    pub label: usize,
    /// Class probability.
    pub score: f32,
    /// The `28 × 28` mask probabilities of `label` over the (resized-frame) box, row-major.
    pub mask_probs: Vec<f32>,
    /// The pasted mask, `prob > mask_threshold`, original size.
    pub mask: BitMask,
}

/// Wall time of each phase of one Mask R-CNN call.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MaskRcnnTimes {
    /// Normalize, resize, pad.
    pub transform: Duration,
    /// ResNet body and FPN.
    pub backbone: Duration,
    /// Region proposals.
    pub rpn: Duration,
    /// Box head and per-class NMS.
    pub box_head: Duration,
    /// Mask head.
    pub mask_head: Duration,
    /// Box rescaling and mask pasting.
    pub postprocess: Duration,
}

/// Everything one call produces, proposals included (for inspection).
#[derive(Clone, Debug)]
pub struct MaskRcnnOutput {
    /// Detections, best first.
    pub detections: Vec<Detection>,
    /// The RPN's proposals (resized frame), best first.
    pub proposals: Proposals,
    /// `(h, w)` the image was resized to.
    pub resized: (usize, usize),
    /// Stage wall times.
    pub times: MaskRcnnTimes,
}

/// Inputs [`MaskRcnn::taps_given`] gives the heads instead of the
/// network's own (resized frame).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageInputs {
    /// Proposals for the box head instead of the RPN's.
    pub proposals: Option<Vec<[f32; 4]>>,
    /// Detections for the mask head and the pasting instead of the box
    /// head's (labels 1-based, as torchvision's).
    pub detections: Option<BoxDetections>,
}

/// torchvision's `MaskRCNN` (v1) at inference.
#[derive(Clone, Debug)]
pub struct MaskRcnn {
    cfg: MaskRcnnConfig,
    body: ResNet,
    fpn: Fpn,
    rpn: Rpn,
    heads: RoiHeads,
}

impl MaskRcnn {
    /// Builds the network from torchvision-named tensors (`backbone.body.*`,
    /// `backbone.fpn.*`, `rpn.head.*`, `roi_heads.*`, the `.0.` names of
    /// torchvision ≥ 0.13; older names are mapped in `tog-weights`).
    pub fn new(cfg: &MaskRcnnConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let body = ResNet::new(&cfg.backbone, vb.pp("backbone.body"))?;
        let in_channels = [0, 1, 2, 3].map(|i| cfg.backbone.stage_channels(i));
        let fpn = Fpn::new(in_channels, cfg.fpn_channels, vb.pp("backbone.fpn"))?;
        let rpn = Rpn::new(&cfg.rpn, cfg.fpn_channels, vb.pp("rpn.head"))?;
        let heads = RoiHeads::new(cfg, vb.pp("roi_heads"))?;
        Ok(Self {
            cfg: cfg.clone(),
            body,
            fpn,
            rpn,
            heads,
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &MaskRcnnConfig {
        &self.cfg
    }

    /// Detects objects in one RGB image. An image with nothing above the
    /// score threshold gives an empty `detections` list.
    pub fn detect(&self, image: &RgbImage) -> Result<MaskRcnnOutput> {
        self.run(image, None)
    }

    /// [`Self::detect`] with every stage torchvision's `MaskRCNN` computes,
    /// in computing order (NCHW maps; `P` proposals, `D` detections):
    ///
    /// | tap | shape | tier |
    /// | --- | --- | --- |
    /// | `transform` (normalized, resized, zero-padded to 32) | `[1, 3, Hp, Wp]` | `LAYER` |
    /// | `backbone.body.layer1` … `layer4` (C2..C5) | NCHW | `ENCODER` |
    /// | `backbone.fpn.0` … `3`, `backbone.fpn.pool` (P2..P6) | NCHW | `ENCODER` |
    /// | `rpn.proposals` (resized frame), `rpn.scores` | `[P, 4]`, `[P]` | `ENCODER` |
    /// | `roi_heads.box_roi_pool`, `box_head`, `class_logits`, `box_regression` | `[P, C, 7, 7]`, `[P, R]`, `[P, K]`, `[P, 4K]` | `ENCODER` |
    /// | `roi_heads.boxes`, `roi_heads.scores` (resized frame) | `[D, 4]`, `[D]` | `ENCODER` |
    /// | `roi_heads.labels` | `[D]` | `EXACT` |
    /// | `roi_heads.mask_roi_pool`, `mask_head` | `[D, C, 14, 14]` | `ENCODER` |
    /// | `roi_heads.mask_logits`, `mask_probs` (own class) | `[D, 28, 28]` | `ENCODER`, [`PROBABILITY`](crate::roi_heads::PROBABILITY) |
    /// | `boxes` (original frame) | `[D, 4]` | `ENCODER` |
    /// | `masks.probabilities` (pasted, before thresholding) | `[D, H, W]` | [`PROBABILITY`](crate::roi_heads::PROBABILITY) |
    /// | `masks` (`probability > mask_threshold`, 0/1) | `[D, H, W]` | `MASK` |
    ///
    /// Boxes are pixel coordinates derived from whole-network outputs, hence
    /// the `ENCODER` tier's relative part. Only the pasting into image-sized
    /// probability maps is extra work; every other tap is a copy of what
    /// [`Self::detect`] computes.
    pub fn detect_with_taps(&self, image: &RgbImage) -> Result<(MaskRcnnOutput, Taps)> {
        let mut taps = Taps::new();
        let out = self.run(image, Some(&mut taps))?;
        Ok((out, taps))
    }

    /// The taps of [`Self::detect_with_taps`].
    pub fn taps(&self, image: &RgbImage) -> Result<Taps> {
        Ok(self.detect_with_taps(image)?.1)
    }

    /// The taps of [`Self::detect_with_taps`], the heads run on the inputs
    /// `given` instead of the network's own where it names them: the box
    /// head on given proposals, the mask head and the pasting on given
    /// detections (both in the resized frame, as the `rpn.proposals` and
    /// `roi_heads.*` taps are). So a stage-by-stage comparison checks each
    /// head on the reference's own inputs: RoIAlign samples the maps at the
    /// boxes' coordinates, and proposals that agree within their tier
    /// (hundredths of a pixel on a full-size network) still move the
    /// pooled features beyond theirs. The network's own proposals and
    /// detections are still tapped.
    pub fn taps_given(&self, image: &RgbImage, given: &StageInputs) -> Result<Taps> {
        if let Some(d) = &given.detections {
            let k = self.cfg.num_classes;
            if d.labels.len() != d.boxes.len() || d.scores.len() != d.boxes.len() {
                return Err(MaskRcnnError::Input {
                    message: format!(
                        "given detections: {} boxes, {} labels, {} scores; give one of each per \
                         detection",
                        d.boxes.len(),
                        d.labels.len(),
                        d.scores.len()
                    ),
                });
            }
            if let Some(bad) = d.labels.iter().find(|&&l| l == 0 || l >= k) {
                return Err(MaskRcnnError::Input {
                    message: format!(
                        "given detections: label {bad} is not a class of this network (1..{k}, \
                         0 is the background)"
                    ),
                });
            }
        }
        let mut taps = Taps::new();
        self.run_given(image, Some(&mut taps), Some(given))?;
        Ok(taps)
    }

    fn run(&self, image: &RgbImage, taps: Option<&mut Taps>) -> Result<MaskRcnnOutput> {
        self.run_given(image, taps, None)
    }

    fn run_given(
        &self,
        image: &RgbImage,
        mut taps: Option<&mut Taps>,
        given: Option<&StageInputs>,
    ) -> Result<MaskRcnnOutput> {
        let mut times = MaskRcnnTimes::default();
        let t = Instant::now();
        let x = transform(image, &self.cfg)?;
        times.transform = t.elapsed();
        if let Some(tp) = taps.as_deref_mut() {
            tp.push_nchw("transform", &x.input, Tier::LAYER);
        }
        let t = Instant::now();
        let pyramid = self.body.pyramid(&x.input)?;
        let levels = self.fpn.forward(&pyramid)?.levels;
        if let Some(tp) = taps.as_deref_mut() {
            let stages = [&pyramid.c2, &pyramid.c3, &pyramid.c4, &pyramid.c5];
            for (i, m) in stages.into_iter().enumerate() {
                tp.push_nchw(format!("backbone.body.layer{}", i + 1), m, Tier::ENCODER);
            }
            for (i, m) in levels.iter().enumerate() {
                let name = if i < 4 {
                    format!("backbone.fpn.{i}")
                } else {
                    "backbone.fpn.pool".to_string()
                };
                tp.push_nchw(name, m, Tier::ENCODER);
            }
        }
        drop(pyramid);
        times.backbone = t.elapsed();
        let t = Instant::now();
        let padded = (x.input.height, x.input.width);
        let proposals = self.rpn.forward(&levels, padded, x.resized)?;
        times.rpn = t.elapsed();
        if let Some(tp) = taps.as_deref_mut() {
            let p = proposals.boxes.len();
            let flat = proposals.boxes.iter().flatten().copied().collect();
            tp.push("rpn.proposals", vec![p, 4], flat, Tier::ENCODER);
            tp.push(
                "rpn.scores",
                vec![p],
                proposals.scores.clone(),
                Tier::ENCODER,
            );
        }
        let t = Instant::now();
        let pooled_levels = &levels[..4];
        let head_proposals = given
            .and_then(|g| g.proposals.as_deref())
            .unwrap_or(&proposals.boxes);
        let det = self.heads.detect_tapped(
            pooled_levels,
            head_proposals,
            x.resized,
            taps.as_deref_mut(),
        )?;
        let det = match given.and_then(|g| g.detections.clone()) {
            Some(d) => d,
            None => det,
        };
        times.box_head = t.elapsed();
        let t = Instant::now();
        let probs = self
            .heads
            .masks_tapped(pooled_levels, &det, x.resized, taps.as_deref_mut())?;
        times.mask_head = t.elapsed();
        let t = Instant::now();
        let mut boxes = det.boxes.clone();
        boxes_to_original(&mut boxes, x.resized, x.original);
        let mut detections = Vec::with_capacity(boxes.len());
        for (i, (bbox, mask_probs)) in boxes.into_iter().zip(probs).enumerate() {
            let mask = paste_mask(&mask_probs, 28, bbox, x.original, self.cfg.mask_threshold)?;
            detections.push(Detection {
                bbox,
                label: det.labels[i],
                score: det.scores[i],
                mask_probs,
                mask,
            });
        }
        times.postprocess = t.elapsed();
        if let Some(tp) = taps {
            let (h, w) = x.original;
            let d = detections.len();
            let flat = detections.iter().flat_map(|d| d.bbox).collect();
            tp.push("boxes", vec![d, 4], flat, Tier::ENCODER);
            let mut pasted = Vec::with_capacity(d * h * w);
            let mut masks = Vec::with_capacity(d * h * w);
            for det in &detections {
                pasted.extend(paste_mask_probs(&det.mask_probs, 28, det.bbox, x.original)?);
                for y in 0..h {
                    for xx in 0..w {
                        masks.push(if det.mask.get(xx, y) { 1.0 } else { 0.0 });
                    }
                }
            }
            tp.push(
                "masks.probabilities",
                vec![d, h, w],
                pasted,
                crate::roi_heads::PROBABILITY,
            );
            tp.push("masks", vec![d, h, w], masks, Tier::MASK);
        }
        Ok(MaskRcnnOutput {
            detections,
            proposals,
            resized: x.resized,
            times,
        })
    }
}
