//! The automatic mask generator, matching segment-anything's
//! `SamAutomaticMaskGenerator` (parameters, defaults, filtering order, crops,
//! uncropping, NMS, small-region removal, output forms).
//!
//! Speed-ups that keep the reference's results: the first two-way block's
//! image-side projections are computed once per batch (see the decoder);
//! prompts whose IoU predictions all fail `pred_iou_thresh` skip the
//! upscaling path (the IoU head does not need it); full-resolution logits are
//! produced per kept mask only for the pixels the second resize reads, and
//! thresholding and stability counting happen in the same pass, so no
//! `(B, 3, 1024, 1024)` float tensor is ever built.

mod generator;
pub mod grid;

pub use generator::{
    AmgConfig, GenerateStats, MaskRecord, OutputMode, SamAutomaticMaskGenerator, Segmentation,
};
