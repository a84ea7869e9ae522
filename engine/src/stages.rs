//! The four stage traits the model crates implement, and the values they exchange.
//!
//! A pipeline is `Segmenter → (SSF) → ObjectRecognizer → AffordanceRecognizer
//! → GraspProposer → selection`. Scene-level work — segments, their masked
//! 256² crops, per-segment recognition features and scene-wide grasp
//! candidates — is computed once per scene (see [`crate::pipeline::Scene`])
//! and reused by every (object, task) query on it.
//!
//! Every stage method returns its value with its diagnostics
//! ([`StageOutput`]): a non-fatal finding reaches the trace as part of what
//! the stage returned, never by asking the stage afterwards.

use image::RgbImage;
use tog_kernels::BitMask;

use crate::error::Result;
use crate::kb::KbEntry;
use crate::pipeline::crop::{CropConfig, CropGeometry};
use crate::types::{Diagnostic, Grasp, Segment};

/// What a stage returns: its value and the non-fatal findings that came
/// with it (dropped detections, empty clusters, …), which the pipeline adds
/// to the trace in the order the stages ran.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutput<T> {
    /// The stage's result.
    pub value: T,
    /// Its findings; empty when there is nothing to report.
    pub diagnostics: Vec<Diagnostic>,
}

impl<T> StageOutput<T> {
    /// `value` with `diagnostics`.
    pub fn new(value: T, diagnostics: Vec<Diagnostic>) -> Self {
        StageOutput { value, diagnostics }
    }
    /// The value and the diagnostics, apart.
    pub fn into_parts(self) -> (T, Vec<Diagnostic>) {
        (self.value, self.diagnostics)
    }
}

impl<T> From<T> for StageOutput<T> {
    /// A value with nothing to report.
    fn from(value: T) -> Self {
        StageOutput::new(value, Vec::new())
    }
}

/// Proposes segments of a scene (e.g. SAM's automatic mask generator, Mask R-CNN).
pub trait Segmenter: Send + Sync {
    /// Short name recorded as [`Segment::source`] and in errors.
    fn name(&self) -> &str;
    /// Segments `image`; every mask is image-sized.
    fn segment(&self, image: &RgbImage) -> Result<StageOutput<Vec<Segment>>>;
}

/// A segment's masked crop, centre-padded to a square (`c_ĉ` in the paper).
#[derive(Debug, Clone)]
pub struct SegmentCrop {
    /// The masked, cropped, padded (and possibly resized) image; black outside the mask.
    pub image: RgbImage,
    /// The segment's mask in the crop frame.
    pub mask: BitMask,
    /// How to map crop pixels back to the scene.
    pub geometry: CropGeometry,
}

impl SegmentCrop {
    /// The crop of `mask` out of `image` (black outside the mask) with the
    /// geometry `cfg` gives: what the pipeline hands the recognizers.
    pub fn from_mask(image: &RgbImage, mask: &BitMask, cfg: CropConfig) -> Result<Self> {
        let geometry = CropGeometry::for_mask(mask, cfg)?;
        Ok(SegmentCrop {
            image: geometry.crop_image(image, Some(mask))?,
            mask: geometry.crop_mask(mask)?,
            geometry,
        })
    }
}

/// Per-scene recognition features, computed once by [`ObjectRecognizer::prepare`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneFeatures {
    /// One feature vector per (kept) segment, in segment order: CLIP image
    /// embeddings, N-net embeddings, classifier probabilities, …
    pub per_segment: Vec<Vec<f32>>,
}

impl From<Vec<Vec<f32>>> for SceneFeatures {
    /// Per-segment features.
    fn from(per_segment: Vec<Vec<f32>>) -> Self {
        SceneFeatures { per_segment }
    }
}

/// Scores how likely each segment is the target object.
pub trait ObjectRecognizer: Send + Sync {
    /// Short name for traces and errors.
    fn name(&self) -> &str;
    /// Computes per-segment features once per scene. `crops[i]` is the
    /// masked, padded crop of `segments[i]`.
    fn prepare(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> Result<StageOutput<SceneFeatures>>;
    /// Why this recognizer cannot look for `entry` at all (e.g. a closed-set
    /// classifier that does not know its class), or `None` when it can. The
    /// pipeline records the reason as a diagnostic instead of scoring.
    fn not_applicable(&self, _entry: &KbEntry) -> Option<String> {
        None
    }
    /// One score per segment for the knowledge-base entry `entry` (higher =
    /// more likely; e.g. softmax probabilities, or negative distances).
    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<StageOutput<Vec<f64>>>;
}

/// The knowledge-base reference after crop/pad and alignment, in the target crop's frame.
#[derive(Debug, Clone)]
pub struct ReferenceView<'a> {
    /// The entry the reference comes from.
    pub entry: &'a KbEntry,
    /// The rule's affordance, if the rule names one.
    pub affordance: Option<&'a str>,
    /// Whether the rule is `NOT affordance`: the task region (and `task_mask`)
    /// is the object outside the affordance. Recognizers that find the
    /// affordance itself on the target (Mask R-CNN) need it; transfer
    /// methods (AffCorrs) move `task_mask` and ignore it.
    pub excludes: bool,
    /// The reference crop `c_I` (masked by the object mask), rotated by the alignment.
    pub image: RgbImage,
    /// The reference object mask in the crop frame, rotated.
    pub object_mask: BitMask,
    /// The reference task region `c_Q`, rotated.
    pub task_mask: BitMask,
    /// The rotation the alignment applied, degrees counter-clockwise.
    pub rotation_deg: f64,
    /// What identifies `image` (and `object_mask`) among the views this
    /// process makes, so that a stage may keep per-view work (AffCorrs: the
    /// reference's DINO descriptors) for the next question shown the same
    /// view; `None`: the view is not to be cached.
    pub key: Option<ReferenceKey>,
}

/// Identifies a reference view by how the pipeline made it: the knowledge
/// base ([`crate::kb::KnowledgeBase::id`], unique in the process; its
/// entries never change), the entry, the crop-and-pad sizes and the
/// alignment's rotation. Two views with equal keys have the same image and
/// object mask (their task masks may differ: the key is for work on the
/// image, which no task changes). A key, not a hash of the pixels, so a
/// stage never hashes an image to find work it did before.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ReferenceKey {
    /// The knowledge base's id.
    pub kb: u64,
    /// The entry's key.
    pub object: String,
    /// The crop-and-pad sizes the view was cut with.
    pub crop: CropConfig,
    /// The alignment's rotation, as the bits of its `f64` degrees.
    pub rotation_bits: u64,
}

/// Which segment of which prepared scene an affordance stage is asked about:
/// the key under which a stage may keep per-target work (AffCorrs: the
/// target's DINO descriptors) for further questions on the same segment.
/// `scene` is [`crate::pipeline::Scene::id`], unique in the process (not a
/// content hash), so entries of a dropped scene are never hit again and age
/// out of the stage's bounded cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TargetKey {
    /// The scene's id.
    pub scene: u64,
    /// Index of the segment among the scene's kept segments.
    pub segment: usize,
}

/// Transfers the reference task region onto the target crop (`c_Q̂`).
pub trait AffordanceRecognizer: Send + Sync {
    /// Short name for traces and errors.
    fn name(&self) -> &str;
    /// Why this recognizer cannot find `affordance` at all (a closed-set
    /// detector without that class), or `None` when it can. The pipeline
    /// records the reason as an `affordance_not_applicable` diagnostic
    /// instead of calling [`Self::recognize`], so an evaluation counts the
    /// trial apart rather than stopping.
    fn not_applicable(&self, _affordance: &str) -> Option<String> {
        None
    }
    /// The task region in the target crop's frame (same size as `target.mask`).
    fn recognize(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> Result<StageOutput<BitMask>>;
    /// [`Self::recognize`] on the kept segment `key` of a prepared scene,
    /// which the pipeline calls: a stage may reuse work on the same target
    /// across questions. The result must equal [`Self::recognize`]'s.
    fn recognize_target(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
        _key: TargetKey,
    ) -> Result<StageOutput<BitMask>> {
        self.recognize(reference, target)
    }
}

/// Whether a proposer's candidates depend on the target segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProposalScope {
    /// Candidates for the whole scene (e.g. S²A-Net); computed once per scene.
    Scene,
    /// Candidates for one target segment (e.g. the antipodal proposer); cached per segment.
    Segment,
}

/// Proposes grasp candidates in scene coordinates.
pub trait GraspProposer: Send + Sync {
    /// Short name for traces and errors.
    fn name(&self) -> &str;
    /// Whether candidates depend on the target segment.
    fn scope(&self) -> ProposalScope;
    /// Candidates for `image` with the proposer's findings (e.g. detections
    /// dropped as broken), which the pipeline keeps with the candidates in
    /// the scene and adds to every trace that uses them. `segments` are the
    /// kept segments; `target` indexes the chosen one when
    /// [`GraspProposer::scope`] is `Segment` (`None` for scene-wide proposers).
    fn propose(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        target: Option<usize>,
    ) -> Result<StageOutput<Vec<Grasp>>>;
}
