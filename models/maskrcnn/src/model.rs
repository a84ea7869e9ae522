//! The whole detector: transform → ResNet body → FPN → RPN → box head →
//! mask head → boxes and masks in the original image.

use std::time::{Duration, Instant};

use candle_nn::VarBuilder;
use image::RgbImage;
use tog_kernels::BitMask;
use tog_resnet::ResNet;

use crate::config::MaskRcnnConfig;
use crate::error::Result;
use crate::fpn::Fpn;
use crate::processor::{boxes_to_original, paste_mask, transform};
use crate::roi_heads::RoiHeads;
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
        let mut times = MaskRcnnTimes::default();
        let t = Instant::now();
        let x = transform(image, &self.cfg)?;
        times.transform = t.elapsed();
        let t = Instant::now();
        let pyramid = self.body.pyramid(&x.input)?;
        let levels = self.fpn.forward(&pyramid)?.levels;
        drop(pyramid);
        times.backbone = t.elapsed();
        let t = Instant::now();
        let padded = (x.input.height, x.input.width);
        let proposals = self.rpn.forward(&levels, padded, x.resized)?;
        times.rpn = t.elapsed();
        let t = Instant::now();
        let pooled_levels = &levels[..4];
        let det = self
            .heads
            .detect(pooled_levels, &proposals.boxes, x.resized)?;
        times.box_head = t.elapsed();
        let t = Instant::now();
        let probs = self.heads.masks(pooled_levels, &det, x.resized)?;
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
        Ok(MaskRcnnOutput {
            detections,
            proposals,
            resized: x.resized,
            times,
        })
    }
}
