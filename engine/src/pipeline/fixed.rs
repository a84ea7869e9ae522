//! Stages that return what they were given: masks from files or from an
//! annotation (`tog predict --segments`, `tog eval`'s ground-truth segments)
//! and fixed grasp candidates.

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::stages::{GraspProposer, ProposalScope, Segmenter, StageOutput};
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

    fn segment(&self, image: &RgbImage) -> Result<StageOutput<Vec<Segment>>> {
        let dims = (image.width() as usize, image.height() as usize);
        if let Some(m) = self.masks.iter().find(|m| m.dims() != dims) {
            return Err(EngineError::stage(
                "fixed",
                format!("mask {:?} does not fit the {dims:?} image", m.dims()),
            ));
        }
        let segments: Vec<Segment> = self
            .masks
            .iter()
            .map(|m| Segment::new(m.clone(), 1.0, "fixed"))
            .collect();
        Ok(segments.into())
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
    ) -> Result<StageOutput<Vec<Grasp>>> {
        Ok(self.grasps.clone().into())
    }
}

/// Stage name of segments that come with each scene (`tog predict --segments`).
pub const GIVEN_NAME: &str = "given-masks";

/// The segmenter of a framework whose segments come with each scene
/// (precomputed masks, ground truth): [`Segmenter::segment`] refuses, and
/// the scene is prepared with `prepare_with_segments` instead.
#[derive(Debug, Clone, Copy, Default)]
pub struct GivenSegments;

impl GivenSegments {
    /// `masks` as the segments of a scene (score 1, source [`GIVEN_NAME`]).
    pub fn segments(masks: Vec<BitMask>) -> Vec<Segment> {
        masks
            .into_iter()
            .map(|m| Segment::new(m, 1.0, GIVEN_NAME))
            .collect()
    }
}

impl Segmenter for GivenSegments {
    fn name(&self) -> &str {
        GIVEN_NAME
    }

    fn segment(&self, _image: &RgbImage) -> Result<StageOutput<Vec<Segment>>> {
        Err(EngineError::Input(
            "this framework has no segmenter: its segments come with each scene \
             (give the masks, e.g. `--segments DIR`, or build it with a segmenter such as SAM)"
                .into(),
        ))
    }
}
