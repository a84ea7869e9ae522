//! The embedding API: a framework — Binary-TOG, OS-TOG, Standard-TOG or
//! any choice of stages — built once from a typed [`FrameworkConfig`] and a
//! weights [`Resolver`], then [`Framework::prepare`] once per camera frame
//! and [`Framework::query`] once per (object, task) question on it.
//!
//! ```no_run
//! use tog_engine::framework::{Framework, FrameworkConfig, Preset};
//! use tog_engine::kb::{KbSource, KnowledgeBase};
//! # fn main() -> tog_engine::Result<()> {
//! let kb = KnowledgeBase::open(&KbSource::Dir("my_kb".into()))?;
//! let resolver = tog_weights::Resolver::new(None);
//! let tog = Framework::new(&FrameworkConfig::preset(Preset::BinaryTog), kb, &resolver)?;
//! let image = tog_engine::imageio::open_image("scene.png".as_ref())
//!     .map_err(|e| tog_engine::EngineError::Input(e.to_string()))?;
//! let scene = tog.prepare(image.to_rgb8())?;
//! let trace = tog.query(&scene, "mug_05", "handover")?;
//! println!("{:?} in {:.2} s", trace.grasp, trace.timings.query_s);
//! # Ok(()) }
//! ```
//!
//! `engine/examples/embed.rs` runs the committed demo this way.
//!
//! Any stage can be replaced: in the configuration ([`SegmenterSpec`],
//! [`RecognizerSpec`], [`AffordanceSpec`], [`ProposerSpec`]), or with your
//! own implementation of the stage trait through [`FrameworkBuilder`].
//! A stage whose trained weights are not public (Standard-TOG's classifier
//! and affordance Mask R-CNN, a grasp-trained S²A-Net) fails with an error
//! naming the flag that gives them, never with a silent substitute.

mod build;
pub mod config;
pub mod record;

use image::RgbImage;
use tog_kernels::BitMask;
use tog_weights::Resolver;

pub use build::load_sam;
pub use config::{
    AffCorrsSpec, AffordanceSpec, AmgSettings, Foreground, FrameworkConfig, MaskRcnnSpec, Preset,
    ProposerSpec, RecognizerSpec, ResNetSpec, S2aNetSpec, SamModel, SamSpec, SegmenterSpec,
};
pub use record::{QueryRecord, WeightsInfo};

use crate::error::Result;
use crate::kb::KnowledgeBase;
use crate::pipeline::fixed::GivenSegments;
use crate::pipeline::{Pipeline, Scene};
use crate::stages::{AffordanceRecognizer, GraspProposer, ObjectRecognizer, Segmenter};
use crate::types::{StageNames, Trace};

/// A built framework: the four stages with their networks loaded, the
/// pipeline configuration and the knowledge base the questions refer to.
#[derive(Debug)]
pub struct Framework {
    name: &'static str,
    pipeline: Pipeline,
    kb: KnowledgeBase,
    weights: Vec<WeightsInfo>,
    notes: Vec<String>,
    given_segments: bool,
}

/// Builds a [`Framework`] from a configuration, with any stage replaced by
/// an object of your own.
pub struct FrameworkBuilder {
    config: FrameworkConfig,
    kb: KnowledgeBase,
    segmenter: Option<Box<dyn Segmenter>>,
    recognizer: Option<Box<dyn ObjectRecognizer>>,
    affordance: Option<Box<dyn AffordanceRecognizer>>,
    proposer: Option<Box<dyn GraspProposer>>,
}

impl FrameworkBuilder {
    /// A builder for `config` answering questions about `kb`.
    pub fn new(config: FrameworkConfig, kb: KnowledgeBase) -> Self {
        FrameworkBuilder {
            config,
            kb,
            segmenter: None,
            recognizer: None,
            affordance: None,
            proposer: None,
        }
    }
    /// Uses `stage` as the segmenter instead of the configuration's.
    pub fn segmenter(mut self, stage: Box<dyn Segmenter>) -> Self {
        self.segmenter = Some(stage);
        self
    }
    /// Uses `stage` as the object recognizer instead of the configuration's.
    pub fn recognizer(mut self, stage: Box<dyn ObjectRecognizer>) -> Self {
        self.recognizer = Some(stage);
        self
    }
    /// Uses `stage` as the affordance stage instead of the configuration's.
    pub fn affordance(mut self, stage: Box<dyn AffordanceRecognizer>) -> Self {
        self.affordance = Some(stage);
        self
    }
    /// Uses `stage` as the grasp proposer instead of the configuration's.
    pub fn proposer(mut self, stage: Box<dyn GraspProposer>) -> Self {
        self.proposer = Some(stage);
        self
    }

    /// Loads the configured stages that were not replaced (weights through
    /// `resolver`, never downloaded).
    pub fn build(self, resolver: &Resolver) -> Result<Framework> {
        let c = &self.config;
        let mut weights = Vec::new();
        let segmenter = match self.segmenter {
            Some(s) => s,
            None => build::segmenter(&c.segmenter, resolver, &mut weights)?,
        };
        let recognizer = match self.recognizer {
            Some(s) => s,
            None => build::recognizer(&c.recognizer, resolver, &mut weights)?,
        };
        let (affordance, note) = match self.affordance {
            Some(s) => (s, None),
            None => build::affordance(&c.affordance, resolver, &mut weights)?,
        };
        let proposer = match self.proposer {
            Some(s) => s,
            None => build::proposer(&c.proposer, resolver, &mut weights)?,
        };
        let given_segments = segmenter.name() == GivenSegments.name();
        let pipeline =
            Pipeline::new(segmenter, recognizer, affordance, proposer).with_config(c.pipeline);
        let notes = record::stage_notes(&stage_names(&pipeline), note.as_deref());
        Ok(Framework {
            name: c.name(),
            pipeline,
            kb: self.kb,
            weights,
            notes,
            given_segments,
        })
    }
}

fn stage_names(p: &Pipeline) -> StageNames {
    let (segmenter, recognizer, affordance, proposer) = p.stage_names();
    StageNames {
        segmenter: segmenter.into(),
        recognizer: recognizer.into(),
        affordance: affordance.into(),
        proposer: proposer.into(),
    }
}

impl Framework {
    /// Builds `config`'s stages (see [`FrameworkBuilder::build`]).
    pub fn new(config: &FrameworkConfig, kb: KnowledgeBase, resolver: &Resolver) -> Result<Self> {
        FrameworkBuilder::new(config.clone(), kb).build(resolver)
    }

    /// Segments `image` and does the scene work every query shares
    /// (SSF, crops, recognition features).
    pub fn prepare(&self, image: RgbImage) -> Result<Scene> {
        self.pipeline.prepare(image)
    }

    /// The scene work on masks that come with the scene (a framework with
    /// [`SegmenterSpec::Given`], or ground truth); each mask must be image-sized.
    pub fn prepare_with_masks(&self, image: RgbImage, masks: Vec<BitMask>) -> Result<Scene> {
        self.pipeline
            .prepare_with_segments(image, GivenSegments::segments(masks))
    }

    /// Whether scenes come with their masks ([`SegmenterSpec::Given`]).
    pub fn takes_given_segments(&self) -> bool {
        self.given_segments
    }

    /// Answers "grasp `object` for `task`" on `scene`: the trace of every
    /// stage, with per-stage wall times.
    pub fn query(&self, scene: &Scene, object: &str, task: &str) -> Result<Trace> {
        self.pipeline.query(scene, &self.kb, object, task)
    }

    /// The tasks this framework cannot answer at all, with the reason (a
    /// Mask R-CNN without the task's affordance class); see
    /// [`Pipeline::unanswerable_tasks`].
    pub fn unanswerable_tasks(&self) -> Vec<(String, String)> {
        self.pipeline.unanswerable_tasks(&self.kb)
    }

    /// The answer record of `trace` (what `tog predict` prints per query).
    pub fn record(&self, trace: &Trace) -> QueryRecord {
        QueryRecord {
            object: trace.object.clone(),
            task: trace.task.clone(),
            grasp: trace.grasp,
            stages: trace.stages.clone(),
            stage_notes: self.notes.clone(),
            weights: self.weights.clone(),
            summary: record::summary(trace),
            diagnostics: trace.diagnostics.clone(),
            timings: trace.timings,
        }
    }

    /// The framework's name: its preset's (`binary-tog`), or `custom`.
    pub fn name(&self) -> &'static str {
        self.name
    }
    /// The names of the four stages.
    pub fn stages(&self) -> StageNames {
        stage_names(&self.pipeline)
    }
    /// Notes on the stages that are not the paper's networks.
    pub fn stage_notes(&self) -> &[String] {
        &self.notes
    }
    /// The networks loaded, with their files.
    pub fn weights(&self) -> &[WeightsInfo] {
        &self.weights
    }
    /// The knowledge base.
    pub fn kb(&self) -> &KnowledgeBase {
        &self.kb
    }
    /// The pipeline underneath (for lower-level use).
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }
    /// The pipeline and the knowledge base (`tog eval` runs its trials on them).
    pub fn into_parts(self) -> (Pipeline, KnowledgeBase) {
        (self.pipeline, self.kb)
    }
}
