//! Deterministic stages with no model, for tests, examples and dry runs.

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::kb::KbEntry;
use crate::stages::{
    GraspProposer, ObjectRecognizer, ProposalScope, SceneFeatures, SegmentCrop, Segmenter,
};
use crate::types::{Grasp, Segment};

/// Returns the same masks for every image (score 1, source `fixed`).
#[derive(Debug, Clone, Default)]
pub struct FixedSegmenter {
    /// The masks to return.
    pub masks: Vec<BitMask>,
}

impl Segmenter for FixedSegmenter {
    fn name(&self) -> &str {
        "fixed"
    }

    fn segment(&self, image: &RgbImage) -> Result<Vec<Segment>> {
        let dims = (image.width() as usize, image.height() as usize);
        if let Some(m) = self.masks.iter().find(|m| m.dims() != dims) {
            return Err(EngineError::Stage {
                stage: "fixed".into(),
                message: format!("mask {:?} does not fit the {dims:?} image", m.dims()),
            });
        }
        Ok(self
            .masks
            .iter()
            .map(|m| Segment::new(m.clone(), 1.0, "fixed"))
            .collect())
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

/// Recognises by colour: the score of a segment is minus the Euclidean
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
    ) -> Result<SceneFeatures> {
        let per_segment: Vec<Vec<f32>> = segments
            .iter()
            .map(|s| {
                mean_colour(image, &s.mask)
                    .iter()
                    .map(|v| *v as f32)
                    .collect()
            })
            .collect();
        Ok(per_segment.into())
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<Vec<f64>> {
        let r = mean_colour(&entry.image, &entry.object_mask);
        Ok(features
            .per_segment
            .iter()
            .map(|f| {
                let d2: f64 = f.iter().zip(r).map(|(a, b)| (*a as f64 - b).powi(2)).sum();
                -d2.sqrt()
            })
            .collect())
    }
}

/// Returns the same scene-wide candidates for every image.
#[derive(Debug, Clone, Default)]
pub struct FixedGrasps {
    /// The candidates to return.
    pub grasps: Vec<Grasp>,
}

impl GraspProposer for FixedGrasps {
    fn name(&self) -> &str {
        "fixed"
    }

    fn scope(&self) -> ProposalScope {
        ProposalScope::Scene
    }

    fn propose(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        _target: Option<usize>,
    ) -> Result<Vec<Grasp>> {
        Ok(self.grasps.clone())
    }
}
