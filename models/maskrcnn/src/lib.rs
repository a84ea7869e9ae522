//! tog-maskrcnn: torchvision's `maskrcnn_resnet50_fpn` at inference, on CPU,
//! reproducing torchvision's detections (Standard-TOG's affordance detector
//! and a class-agnostic segmenter).
//!
//! Every step follows torchvision (REFERENCE.md §6): [`processor`] (the
//! `GeneralizedRCNNTransform` and the inverse maps of its `postprocess`),
//! the ResNet body of `tog-resnet`, [`fpn`] (with the `pool` level),
//! [`rpn`] (anchors, top-k, NMS per level), [`pooler`] (`MultiScaleRoIAlign`
//! on `tog_nn::roi_align`), [`roi_heads`] (box head, per-class NMS, mask
//! head) and [`boxes`] (coder, clipping, torchvision's `batched_nms`
//! including its coordinate-offset path). [`MaskRcnn::detect`] runs them all.
//!
//! Tensor names are torchvision ≥ 0.13's (`backbone.fpn.inner_blocks.0.0.weight`,
//! `rpn.head.conv.0.0.weight`, `roi_heads.mask_head.0.0.weight`); checkpoints
//! saved by older torchvision are renamed by `tog_weights::maskrcnn_names`.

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
pub use model::{Detection, MaskRcnn, MaskRcnnOutput, MaskRcnnTimes};
