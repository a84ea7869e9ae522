//! tog-maskrcnn: torchvision's `maskrcnn_resnet50_fpn` at inference, on CPU,
//! reproducing torchvision's detections (Standard-TOG's affordance detector
//! and a class-agnostic segmenter).
//!
//! Every step follows torchvision (`docs/reference.md`, "Mask R-CNN"): [`processor`] (the
//! `GeneralizedRCNNTransform` and the inverse maps of its `postprocess`),
//! the ResNet body of `tog-resnet`, [`fpn`] (with the `pool` level),
//! [`rpn`] (anchors, top-k, NMS per level), [`pooler`] (`MultiScaleRoIAlign`
//! on `tog_nn::roi_align`), [`roi_heads`] (box head, per-class NMS, mask
//! head) and [`boxes`] (coder, clipping, torchvision's `batched_nms`
//! including its coordinate-offset path). [`MaskRcnn::detect`] runs them all.
//!
//! Tensor names are torchvision ≥ 0.13's (`backbone.fpn.inner_blocks.0.0.weight`,
//! `rpn.head.conv.0.0.weight`, `roi_heads.mask_head.0.0.weight`); checkpoints
//! saved by older torchvision are renamed by `tog_weights::KeyMap::torchvision_maskrcnn`.
//!
//! Upstream reference (pytorch/vision, each file at the commit it is pinned to):
//! - [`models/detection/mask_rcnn.py`](https://github.com/pytorch/vision/blob/ac33f9e324952a3fd1d858d12adfda323c5c155d/torchvision/models/detection/mask_rcnn.py)
//!   (`maskrcnn_resnet50_fpn`, the heads' layout);
//! - [`models/detection/transform.py`](https://github.com/pytorch/vision/blob/27e55560e982e420c3fffecb750feaa8aaf9ca20/torchvision/models/detection/transform.py)
//!   (`GeneralizedRCNNTransform`);
//! - [`models/detection/backbone_utils.py`](https://github.com/pytorch/vision/blob/06177eec38f97c7e85d55d81f100b17245b0aa23/torchvision/models/detection/backbone_utils.py)
//!   (the FPN backbone);
//! - [`models/detection/rpn.py`](https://github.com/pytorch/vision/blob/e8dd7c6c5c1e21b9acdec623b63d5d5559d9e0d7/torchvision/models/detection/rpn.py);
//! - [`models/detection/roi_heads.py`](https://github.com/pytorch/vision/blob/e1380cbd38031a7db23f8690d83a09012be96c18/torchvision/models/detection/roi_heads.py)
//!   (the box and mask heads, `paste_masks_in_image`);
//! - [`ops/poolers.py`](https://github.com/pytorch/vision/blob/b04687517d57badc74027430166d69a6e7e9d6bc/torchvision/ops/poolers.py)
//!   (`MultiScaleRoIAlign`).

#![warn(missing_docs)]

pub mod boxes;
pub mod config;
pub mod error;
pub mod fpn;
pub mod model;
pub mod pooler;
pub mod processor;
pub mod roi_heads;
pub mod rpn;

pub use config::{MaskRcnnConfig, RpnConfig};
pub use error::{MaskRcnnError, Result};
pub use model::{Detection, MaskRcnn, MaskRcnnOutput, MaskRcnnTimes, StageInputs};
pub use roi_heads::BoxDetections;
