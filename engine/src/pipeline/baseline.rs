//! Baseline stages with no network: the aligned-transfer affordance stage
//! and the mean-colour recognizer (dry runs, the demo, `tog eval`'s baseline).

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::Result;
use crate::kb::KbEntry;
use crate::stages::{
    AffordanceRecognizer, ObjectRecognizer, ReferenceView, SceneFeatures, SegmentCrop, StageOutput,
};
use crate::types::Segment;

/// Transfers the reference task region by the alignment rotation only: the
/// predicted crop region is the rotated reference `c_Q`, optionally clipped
/// to the target segment. It recognizes nothing; it shows how far crop,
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

    fn recognize(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> Result<StageOutput<BitMask>> {
        let region = if self.clip_to_target {
            reference.task_mask.and(&target.mask)?
        } else {
            reference.task_mask.clone()
        };
        Ok(region.into())
    }
}

/// Mean RGB of `image` under `mask` (zeros for an empty mask).
pub fn mean_colour(image: &RgbImage, mask: &BitMask) -> [f64; 3] {
    let mut sum = [0.0f64; 3];
    let mut n = 0u64;
    for (x, y, p) in image.enumerate_pixels() {
        if mask.get(x as usize, y as usize) {
            for (s, v) in sum.iter_mut().zip(p.0) {
                *s += v as f64;
            }
            n += 1;
        }
    }
    if n > 0 {
        for s in &mut sum {
            *s /= n as f64;
        }
    }
    sum
}

/// Recognizes by colour: the score of a segment is minus the Euclidean
/// distance between its mean RGB and the mean RGB of the reference object.
#[derive(Debug, Clone, Copy, Default)]
pub struct MeanColourRecognizer;

impl ObjectRecognizer for MeanColourRecognizer {
    fn name(&self) -> &str {
        "mean-colour"
    }

    fn prepare(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        _crops: &[SegmentCrop],
    ) -> Result<StageOutput<SceneFeatures>> {
        let per_segment: Vec<Vec<f32>> = segments
            .iter()
            .map(|s| {
                mean_colour(image, &s.mask)
                    .iter()
                    .map(|v| *v as f32)
                    .collect()
            })
            .collect();
        Ok(SceneFeatures::from(per_segment).into())
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<StageOutput<Vec<f64>>> {
        let r = mean_colour(&entry.image, &entry.object_mask);
        let scores: Vec<f64> = features
            .per_segment
            .iter()
            .map(|f| {
                let d2: f64 = f.iter().zip(r).map(|(a, b)| (*a as f64 - b).powi(2)).sum();
                -d2.sqrt()
            })
            .collect();
        Ok(scores.into())
    }
}
