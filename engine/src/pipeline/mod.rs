//! Pipeline composition: segment → SSF → recognize → crop/pad → align →
//! affordance recognition → un-crop → grasp filtering and selection.
//!
//! [`Pipeline::prepare`] does the scene-level work once (segments, SSF,
//! masked crops, recognition features) and returns a [`Scene`];
//! [`Pipeline::query`] answers one (object, task) question on it and returns
//! the [`Trace`] of every stage. Grasp candidates are computed lazily and
//! cached in the scene (once per scene for scene-wide proposers, once per
//! target segment for per-segment ones), with the proposer's diagnostics.
//!
//! Each stage returns its value with its diagnostics
//! ([`crate::stages::StageOutput`]); the scene keeps those of the segmenter
//! and the recognizer's features, and every trace on the scene carries them
//! first, then the query's in the order the stages ran. Caches belong to the
//! scene (grasp candidates) or are bounded in a stage under keys the pipeline
//! hands it ([`TargetKey`], [`ReferenceKey`]).
//!
//! Failures that are about the question — an object missing from the
//! knowledge base, an unknown task — are typed errors. Findings about the
//! scene — no segment, a task that does not apply to the object, an empty
//! task region, no candidate in the region — give a trace without a grasp
//! (or with a recorded fallback) and a diagnostic saying why.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use image::RgbImage;
use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::kb::{KbEntry, KnowledgeBase};
use crate::stages::{
    AffordanceRecognizer, GraspProposer, ObjectRecognizer, ProposalScope, ReferenceKey,
    ReferenceView, SceneFeatures, SegmentCrop, Segmenter, StageOutput, TargetKey,
};
use crate::tasks::{task_region, RegionBranch, TaskRule};
use crate::types::{
    Diagnostic, DiagnosticCode, Grasp, RecognitionTrace, Segment, SsfDecision, StageNames,
    StageTimes, Trace,
};

pub mod align;
pub mod baseline;
pub mod crop;
pub mod fixed;
pub mod select;
pub mod ssf;

use align::{align_reference, AlignConfig};
use crop::{CropConfig, CropGeometry};
use select::FallbackPolicy;
use ssf::SsfConfig;

/// Every tunable of the composition (the defaults are the paper's). In
/// JSON every field, and every field of its parts, may be left out (its
/// default is used), e.g. `{"ssf": {"max_area": 307200}}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PipelineConfig {
    /// Size-subset filtering thresholds.
    pub ssf: SsfConfig,
    /// Crop-and-pad sizes.
    pub crop: CropConfig,
    /// Affordance alignment.
    pub align: AlignConfig,
    /// What to do when no candidate lies in the task region.
    pub fallback: FallbackPolicy,
    /// Refuse tasks whose category scope excludes the object's category.
    pub enforce_task_scope: bool,
    /// When set, a best recognition score below it means "the object is not
    /// in the scene": the trace gets a `target_not_found` diagnostic and no
    /// grasp. `None` (the default, as the paper) always takes the argmax.
    /// The scale is the recognizer's own (CLIP and the classifier:
    /// probabilities in [0, 1]; N-net: negative embedding distances).
    pub min_recognition_score: Option<f64>,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            ssf: SsfConfig::default(),
            crop: CropConfig::default(),
            align: AlignConfig::default(),
            fallback: FallbackPolicy::ObjectMask,
            enforce_task_scope: true,
            min_recognition_score: None,
        }
    }
}

/// A proposer's candidates with its diagnostics, shared by the queries that use them.
pub type Proposals = Arc<StageOutput<Vec<Grasp>>>;

/// The source of [`Scene::id`].
static NEXT_SCENE_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

/// The scene-level results shared by every query on one image.
#[derive(Debug)]
pub struct Scene {
    id: u64,
    image: RgbImage,
    raw: Vec<Segment>,
    ssf: Vec<SsfDecision>,
    kept: Vec<usize>,
    segments: Vec<Segment>,
    crops: Vec<SegmentCrop>,
    features: SceneFeatures,
    /// What the segmenter and the recognizer's `prepare` reported.
    diagnostics: Vec<Diagnostic>,
    proposals: Mutex<BTreeMap<Option<usize>, Proposals>>,
    /// The scene stages' wall times (the query fields stay zero).
    times: StageTimes,
}

impl Scene {
    /// A number no other scene of this process has: the key (with a segment
    /// index) of the work stages keep per target ([`crate::stages::TargetKey`]).
    pub fn id(&self) -> u64 {
        self.id
    }
    /// The scene image.
    pub fn image(&self) -> &RgbImage {
        &self.image
    }
    /// Segmenter output before SSF.
    pub fn raw_segments(&self) -> &[Segment] {
        &self.raw
    }
    /// SSF's decision per raw segment.
    pub fn ssf(&self) -> &[SsfDecision] {
        &self.ssf
    }
    /// The segments SSF kept, in order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }
    /// Masked, padded crops of the kept segments.
    pub fn crops(&self) -> &[SegmentCrop] {
        &self.crops
    }
    /// Recognition features of the kept segments.
    pub fn features(&self) -> &SceneFeatures {
        &self.features
    }
    /// What the scene stages (segmenter, recognizer features) reported; every
    /// trace on the scene starts with these.
    pub fn diagnostics(&self) -> &[Diagnostic] {
        &self.diagnostics
    }
    /// Wall times of the scene stages (segmenter, SSF and crops, recognizer features).
    pub fn times(&self) -> StageTimes {
        self.times
    }
}

/// The four stages and the configuration that joins them.
pub struct Pipeline {
    segmenter: Box<dyn Segmenter>,
    recognizer: Box<dyn ObjectRecognizer>,
    affordance: Box<dyn AffordanceRecognizer>,
    proposer: Box<dyn GraspProposer>,
    config: PipelineConfig,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("segmenter", &self.segmenter.name())
            .field("recognizer", &self.recognizer.name())
            .field("affordance", &self.affordance.name())
            .field("proposer", &self.proposer.name())
            .field("config", &self.config)
            .finish()
    }
}

impl Pipeline {
    /// A pipeline of these stages with the paper's configuration.
    pub fn new(
        segmenter: Box<dyn Segmenter>,
        recognizer: Box<dyn ObjectRecognizer>,
        affordance: Box<dyn AffordanceRecognizer>,
        proposer: Box<dyn GraspProposer>,
    ) -> Self {
        Pipeline {
            segmenter,
            recognizer,
            affordance,
            proposer,
            config: PipelineConfig::default(),
        }
    }

    /// Replaces the configuration.
    pub fn with_config(mut self, config: PipelineConfig) -> Self {
        self.config = config;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// The names of the segmenter, recognizer, affordance stage and proposer.
    pub fn stage_names(&self) -> (&str, &str, &str, &str) {
        (
            self.segmenter.name(),
            self.recognizer.name(),
            self.affordance.name(),
            self.proposer.name(),
        )
    }

    /// Segments `image` and does the scene-level work.
    pub fn prepare(&self, image: RgbImage) -> Result<Scene> {
        let start = Instant::now();
        let (raw, diagnostics) = self.segmenter.segment(&image)?.into_parts();
        let segment_s = start.elapsed().as_secs_f64();
        let mut scene = self.prepare_scene(image, raw, diagnostics)?;
        scene.times.segment_s = segment_s;
        Ok(scene)
    }

    /// Scene-level work on segments from elsewhere (e.g. ground-truth masks).
    pub fn prepare_with_segments(&self, image: RgbImage, raw: Vec<Segment>) -> Result<Scene> {
        self.prepare_scene(image, raw, Vec::new())
    }

    /// Scene-level work on `raw`, which came with the segmenter's `diagnostics`.
    fn prepare_scene(
        &self,
        image: RgbImage,
        raw: Vec<Segment>,
        mut diagnostics: Vec<Diagnostic>,
    ) -> Result<Scene> {
        let dims = (image.width() as usize, image.height() as usize);
        if let Some((i, s)) = raw.iter().enumerate().find(|(_, s)| s.mask.dims() != dims) {
            return Err(EngineError::stage(
                self.segmenter.name(),
                format!("segment {i} is {:?}, the image is {dims:?}", s.mask.dims()),
            ));
        }
        let start = Instant::now();
        let masks: Vec<BitMask> = raw.iter().map(|s| s.mask.clone()).collect();
        let decisions = ssf::size_subset_filter(&masks, &self.config.ssf)?;
        let kept = ssf::kept_indices(&decisions);
        let segments: Vec<Segment> = kept.iter().map(|&i| raw[i].clone()).collect();
        let crops = segments
            .iter()
            .map(|s| SegmentCrop::from_mask(&image, &s.mask, self.config.crop))
            .collect::<Result<Vec<_>>>()?;
        let ssf_crops_s = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let features = if segments.is_empty() {
            SceneFeatures::default()
        } else {
            let (features, notes) = self
                .recognizer
                .prepare(&image, &segments, &crops)?
                .into_parts();
            diagnostics.extend(notes);
            features
        };
        Ok(Scene {
            id: NEXT_SCENE_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            image,
            raw,
            ssf: decisions,
            kept,
            segments,
            crops,
            features,
            diagnostics,
            proposals: Mutex::new(BTreeMap::new()),
            times: StageTimes {
                ssf_crops_s,
                recognizer_prepare_s: start.elapsed().as_secs_f64(),
                ..StageTimes::default()
            },
        })
    }

    /// Grasp candidates for `target` with the proposer's diagnostics (both
    /// cached in the scene).
    pub fn candidates(&self, scene: &Scene, target: usize) -> Result<Proposals> {
        let key = match self.proposer.scope() {
            ProposalScope::Scene => None,
            ProposalScope::Segment => Some(target),
        };
        let poisoned = || EngineError::stage(self.proposer.name(), "candidate cache lock poisoned");
        if let Some(c) = scene.proposals.lock().map_err(|_| poisoned())?.get(&key) {
            return Ok(c.clone());
        }
        let c = Arc::new(self.proposer.propose(&scene.image, &scene.segments, key)?);
        scene
            .proposals
            .lock()
            .map_err(|_| poisoned())?
            .insert(key, c.clone());
        Ok(c)
    }

    /// Answers "grasp `object` for `task`" on `scene`.
    ///
    /// Errors: `object` not in `kb`, `task` not in its task table, or a stage failing.
    pub fn query(
        &self,
        scene: &Scene,
        kb: &KnowledgeBase,
        object: &str,
        task: &str,
    ) -> Result<Trace> {
        let start = Instant::now();
        let mut trace = self.query_untimed(scene, kb, object, task)?;
        trace.timings.query_s = start.elapsed().as_secs_f64();
        Ok(trace)
    }

    /// [`Pipeline::query`] without the whole-query time.
    fn query_untimed(
        &self,
        scene: &Scene,
        kb: &KnowledgeBase,
        object: &str,
        task: &str,
    ) -> Result<Trace> {
        let entry = kb.entry(object)?;
        let rule = kb.tasks().rule(task)?.clone();
        let (w, h) = (scene.image.width() as usize, scene.image.height() as usize);
        let mut trace = Trace::new(w, h, object, task);
        trace.diagnostics = scene.diagnostics.clone();
        trace.timings = scene.times;
        trace.segments_raw = scene.raw.clone();
        trace.ssf = scene.ssf.clone();
        trace.kept = scene.kept.clone();
        trace.stages = StageNames {
            segmenter: self.segmenter.name().to_string(),
            recognizer: self.recognizer.name().to_string(),
            affordance: self.affordance.name().to_string(),
            proposer: self.proposer.name().to_string(),
        };
        let diag =
            |t: &mut Trace, code, msg: String| t.diagnostics.push(Diagnostic::new(code, msg));

        if self.config.enforce_task_scope {
            let admitted = kb
                .tasks()
                .get(task)
                .is_some_and(|d| d.scope.admits(&entry.category));
            if !admitted {
                let msg = format!(
                    "task {task:?} does not apply to category {:?} of {object:?}",
                    entry.category
                );
                diag(&mut trace, DiagnosticCode::TaskNotApplicable, msg);
                return Ok(trace);
            }
        }
        if scene.segments.is_empty() {
            let msg = format!(
                "no segment survived SSF ({} from the segmenter)",
                scene.raw.len()
            );
            diag(&mut trace, DiagnosticCode::NoSegments, msg);
            return Ok(trace);
        }
        if let Some(reason) = self.recognizer.not_applicable(entry) {
            diag(&mut trace, DiagnosticCode::RecognizerNotApplicable, reason);
            return Ok(trace);
        }
        if let Some(reason) = rule
            .affordance()
            .and_then(|a| self.affordance.not_applicable(a))
        {
            let msg = format!("{object}/{task}: {reason}");
            diag(&mut trace, DiagnosticCode::AffordanceNotApplicable, msg);
            return Ok(trace);
        }
        let t = Instant::now();
        let chosen = self.recognize(scene, entry, &mut trace)?;
        trace.timings.recognize_s = t.elapsed().as_secs_f64();
        if let (Some(min), Some(r)) = (self.config.min_recognition_score, &trace.recognition) {
            let best = r.scores[r.chosen];
            if best < min {
                let msg = format!(
                    "{object:?} not found: the best segment ({chosen}) scores {best:.4} with {:?}, \
                     below min_recognition_score {min}",
                    self.recognizer.name()
                );
                diag(&mut trace, DiagnosticCode::TargetNotFound, msg);
                return Ok(trace);
            }
        }
        let target = &scene.segments[chosen];
        trace.object_mask = Some(target.mask.clone());

        let region = task_region(&entry.object_mask, &entry.affordances, &rule)?;
        trace.reference_region = serde_json::to_value(&region.branch).ok();
        for d in &region.diagnostics {
            let code = match region.branch {
                RegionBranch::SubtractFallbackWhole(_) => DiagnosticCode::MissingAffordance,
                RegionBranch::NotApplicable(_) => DiagnosticCode::TaskNotApplicable,
                _ => DiagnosticCode::Note,
            };
            diag(&mut trace, code, format!("{object}/{task}: {d}"));
        }
        if !region.is_applicable() {
            return Ok(trace);
        }
        let t = Instant::now();
        let q_hat = if rule == TaskRule::Whole {
            let msg = format!(
                "task {task:?} has no affordance rule: the task region is the chosen segment"
            );
            diag(&mut trace, DiagnosticCode::RuleWithoutAffordance, msg);
            target.mask.clone()
        } else if region.is_empty() {
            let msg = format!("reference task region of {object:?} for {task:?} is empty");
            diag(&mut trace, DiagnosticCode::EmptyReferenceRegion, msg);
            BitMask::new(w, h)
        } else {
            let reference = Reference {
                kb: kb.id(),
                entry,
                rule: &rule,
                task_mask: &region.mask,
            };
            self.transfer(scene, chosen, &reference, &mut trace)?
        };
        trace.timings.affordance_s = t.elapsed().as_secs_f64();
        if q_hat.is_empty() {
            diag(
                &mut trace,
                DiagnosticCode::EmptyTaskRegion,
                "the predicted task region is empty".into(),
            );
        }

        let t = Instant::now();
        let proposed = self.candidates(scene, chosen)?;
        trace.timings.grasps_s = t.elapsed().as_secs_f64();
        let candidates = &proposed.value;
        trace.candidates = candidates.clone();
        trace
            .diagnostics
            .extend(proposed.diagnostics.iter().cloned());
        if candidates.is_empty() {
            let msg = format!("proposer {:?} returned no candidate", self.proposer.name());
            diag(&mut trace, DiagnosticCode::NoCandidates, msg);
        }
        let sel = select::select(
            candidates,
            &q_hat,
            &target.mask,
            self.config.fallback,
            &mut trace.diagnostics,
        );
        trace.in_region = sel.in_region;
        if let Some((i, how)) = sel.chosen {
            trace.grasp = Some(candidates[i]);
            trace.selection = Some(how);
        }
        trace.task_region = Some(q_hat);
        Ok(trace)
    }

    /// The tasks of `kb`'s table whose affordance this pipeline's affordance
    /// stage cannot find at all, with the reason: their questions are
    /// answered `affordance_not_applicable` (checked once, before a run).
    pub fn unanswerable_tasks(&self, kb: &KnowledgeBase) -> Vec<(String, String)> {
        kb.tasks()
            .tasks()
            .iter()
            .filter_map(|t| {
                let a = t.rule.affordance()?;
                let why = self.affordance.not_applicable(a)?;
                Some((t.name.clone(), why))
            })
            .collect()
    }

    /// Scores the kept segments for `entry` and returns the argmax (first on ties).
    fn recognize(&self, scene: &Scene, entry: &KbEntry, trace: &mut Trace) -> Result<usize> {
        let (scores, notes) = self.recognizer.score(&scene.features, entry)?.into_parts();
        trace.diagnostics.extend(notes);
        if scores.len() != scene.segments.len() {
            return Err(EngineError::stage(
                self.recognizer.name(),
                format!(
                    "returned {} scores for {} segments",
                    scores.len(),
                    scene.segments.len()
                ),
            ));
        }
        let mut chosen: Option<usize> = None;
        for (i, s) in scores.iter().enumerate() {
            if !s.is_finite() {
                trace.diagnostics.push(Diagnostic::new(
                    DiagnosticCode::BadScore,
                    format!(
                        "recognizer {:?} scored segment {i} {s}; ignored",
                        self.recognizer.name()
                    ),
                ));
            } else if chosen.is_none_or(|c| *s > scores[c]) {
                chosen = Some(i);
            }
        }
        let chosen = chosen.ok_or_else(|| {
            EngineError::stage(
                self.recognizer.name(),
                format!("no finite score for {:?}", entry.key),
            )
        })?;
        trace.recognition = Some(RecognitionTrace { scores, chosen });
        Ok(chosen)
    }

    /// Crops and aligns the reference, runs affordance recognition on the
    /// target crop and maps the result back to the scene.
    fn transfer(
        &self,
        scene: &Scene,
        chosen: usize,
        reference: &Reference<'_>,
        trace: &mut Trace,
    ) -> Result<BitMask> {
        let Reference {
            kb,
            entry,
            rule,
            task_mask: q,
        } = *reference;
        let target = &scene.crops[chosen];
        let geom = CropGeometry::for_mask(&entry.object_mask, self.config.crop)?;
        let ref_image = geom.crop_image(&entry.image, Some(&entry.object_mask))?;
        let ref_object = geom.crop_mask(&entry.object_mask)?;
        let ref_task = geom.crop_mask(q)?;
        let aligned = align_reference(
            &target.image,
            &ref_image,
            &ref_object,
            &ref_task,
            &self.config.align,
        )?;
        let view = ReferenceView {
            entry,
            affordance: rule.affordance(),
            excludes: matches!(rule, TaskRule::Excludes(_)),
            image: aligned.image,
            object_mask: aligned.object_mask,
            task_mask: aligned.task_mask,
            rotation_deg: aligned.trace.chosen_deg,
            key: Some(ReferenceKey {
                kb,
                object: entry.key.clone(),
                crop: self.config.crop,
                rotation_bits: aligned.trace.chosen_deg.to_bits(),
            }),
        };
        trace.alignment = Some(aligned.trace);
        let key = TargetKey {
            scene: scene.id,
            segment: chosen,
        };
        let (crop_q, notes) = self
            .affordance
            .recognize_target(&view, target, key)?
            .into_parts();
        trace.diagnostics.extend(notes);
        if crop_q.dims() != target.mask.dims() {
            return Err(EngineError::stage(
                self.affordance.name(),
                format!(
                    "returned a {:?} mask for a {:?} crop",
                    crop_q.dims(),
                    target.mask.dims()
                ),
            ));
        }
        target.geometry.uncrop_mask(&crop_q)
    }
}

/// The reference side of a transfer: the entry of knowledge base `kb`, the
/// task's rule and its reference task region (in the entry's frame).
#[derive(Clone, Copy)]
struct Reference<'a> {
    kb: u64,
    entry: &'a KbEntry,
    rule: &'a TaskRule,
    task_mask: &'a BitMask,
}
