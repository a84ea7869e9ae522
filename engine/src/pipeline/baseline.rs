//! A baseline affordance recogniser with no network.

use tog_kernels::BitMask;

use crate::error::Result;
use crate::stages::{AffordanceRecognizer, ReferenceView, SegmentCrop};

/// Transfers the reference task region by the alignment rotation only: the
/// predicted crop region is the rotated reference `c_Q`, optionally clipped
/// to the target segment. It recognises nothing; it shows how far crop,
/// pad and rotation alone carry the reference region, and lets a pipeline
/// run end to end without affordance weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlignedTransfer {
    /// Intersect the transferred region with the target segment's crop mask.
    pub clip_to_target: bool,
}

impl Default for AlignedTransfer {
    fn default() -> Self {
        AlignedTransfer {
            clip_to_target: true,
        }
    }
}

impl AffordanceRecognizer for AlignedTransfer {
    fn name(&self) -> &str {
        "aligned-transfer"
    }

    fn recognise(&self, reference: &ReferenceView<'_>, target: &SegmentCrop) -> Result<BitMask> {
        if self.clip_to_target {
            Ok(reference.task_mask.and(&target.mask)?)
        } else {
            Ok(reference.task_mask.clone())
        }
    }
}
