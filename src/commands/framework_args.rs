//! The flags that choose a framework's stages, shared by `tog predict` and
//! `tog serve`: they become a [`FrameworkConfig`] and tog-engine builds it.
//!
//! The base configuration is `--framework PRESET`, `--framework-config
//! FILE` (JSON, see `tog_engine::framework::config`) or, without either,
//! today's defaults (CLIP recognition, the `auto` affordance stage, the
//! antipodal proposer, segments from `--segments` or `--segmenter sam`).
//! Stage flags that are given override the base.

use std::path::PathBuf;

use anyhow::{bail, Context};
use tog_engine::framework::{
    Framework, FrameworkConfig, MaskRcnnSpec, Preset, RecognizerSpec, SamModel, SamSpec,
    SegmenterSpec,
};
use tog_engine::kb::{KnowledgeBase, ProblemKind};
use tog_engine::pipeline::PipelineConfig;
use tog_weights::Resolver;

use super::affordance::AffordanceArgs;
use super::common::{self, read_json, KbArgs};
use super::grasps::GraspsArgs;
use super::maskrcnn::MaskRcnnSegmenterArgs;
use super::recognizer::{hint_key_map, RecognizerArgs};
use crate::GlobalArgs;

/// Which segmenter runs when no `--segments` are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SegmenterArg {
    /// SAM's automatic mask generator (needs SAM weights).
    Sam,
    /// Mask R-CNN detections as segments (--seg-maskrcnn-checkpoint, else
    /// torchvision's COCO weights `maskrcnn-r50-fpn-coco`).
    Maskrcnn,
}

/// SAM presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamModelArg {
    /// ViT-B.
    VitB,
    /// ViT-L (the paper's).
    VitL,
    /// ViT-H.
    VitH,
}

impl From<SamModelArg> for SamModel {
    fn from(m: SamModelArg) -> Self {
        match m {
            SamModelArg::VitB => SamModel::VitB,
            SamModelArg::VitL => SamModel::VitL,
            SamModelArg::VitH => SamModel::VitH,
        }
    }
}

/// The framework presets of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[allow(clippy::enum_variant_names)] // the paper's names
pub enum PresetArg {
    /// SAM → CLIP → AffCorrs → grasps.
    BinaryTog,
    /// SAM → N-net → AffCorrs → grasps.
    OsTog,
    /// SAM → ResNet-50 classifier → Mask R-CNN affordances → grasps (needs your trained
    /// classifier and affordance detector: --classifier-checkpoint, --maskrcnn-checkpoint).
    StandardTog,
}

/// The framework flags.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("kb_source").required(true).args(["kb", "kb_os_tog", "kb_td_tog"])))]
pub struct FrameworkArgs {
    /// Knowledge base (exactly one source).
    #[command(flatten)]
    pub kb: KbArgs,
    /// Task-table JSON overriding the built-in tasks by name.
    #[arg(long, value_name = "FILE")]
    pub tasks: Option<PathBuf>,
    /// The stages and their weights.
    #[command(flatten)]
    pub stages: StageArgs,
}

/// The flags that choose the stages (everything of [`FrameworkArgs`] but the
/// knowledge base and the task table, which `tog eval` takes from its own flags).
#[derive(Debug, clap::Args)]
pub struct StageArgs {
    /// Start from a preset of the paper (stage flags that are given override its stages).
    #[arg(long, value_enum, conflicts_with = "framework_config")]
    pub framework: Option<PresetArg>,
    /// Start from a framework configuration (JSON: preset, segmenter, recognizer,
    /// affordance, proposer, pipeline; see the README).
    #[arg(long, value_name = "FILE")]
    pub framework_config: Option<PathBuf>,
    /// Precomputed segments: a directory of PNG masks (non-zero = segment, sorted
    /// by file name) or a JSON list of COCO RLEs (or of objects with a `segmentation`).
    #[arg(long, value_name = "DIR_OR_JSON", conflicts_with = "segmenter")]
    pub segments: Option<PathBuf>,
    /// Segmenter to run when no --segments are given.
    #[arg(long, value_enum)]
    pub segmenter: Option<SegmenterArg>,
    /// Below this best recognition score the object counts as absent: a
    /// `target_not_found` diagnostic and no grasp (default: off, as the paper,
    /// which always takes the best segment). On the recognizer's scale: CLIP
    /// and the classifier give probabilities, N-net negative distances.
    #[arg(long, value_name = "SCORE", allow_negative_numbers = true)]
    pub min_recognition_score: Option<f64>,
    /// SAM preset of the weights (default: vit-l).
    #[arg(long, value_enum)]
    pub sam_model: Option<SamModelArg>,
    /// SAM checkpoint (safetensors, segment-anything's or transformers' key names); default:
    /// the manifest entry `sam-<model>` resolved like every weight.
    #[arg(long, value_name = "FILE")]
    pub sam_checkpoint: Option<PathBuf>,
    /// SAM hyper-parameters (JSON) replacing the preset's, for a checkpoint that is not
    /// ViT-B/L/H (fields of tog-sam's SamConfig; "encoder" holds EncoderConfig's).
    #[arg(long, value_name = "FILE")]
    pub sam_config: Option<PathBuf>,
    /// SAM automatic mode: points per image side (default 32, segment-anything's; 16 is ~4× faster).
    #[arg(long)]
    pub sam_points_per_side: Option<usize>,
    /// SAM automatic mode: keep masks whose predicted IoU exceeds this (default 0.88).
    #[arg(long)]
    pub sam_pred_iou_thresh: Option<f32>,
    /// SAM automatic mode: keep masks whose stability score reaches this (default 0.95).
    #[arg(long)]
    pub sam_stability_score_thresh: Option<f32>,
    /// SAM automatic mode: crop layers (default 0 = whole image only).
    #[arg(long)]
    pub sam_crop_n_layers: Option<usize>,
    /// SAM automatic mode: remove islands and holes smaller than this many pixels (default 0 = off).
    #[arg(long)]
    pub sam_min_mask_region_area: Option<usize>,
    /// The Mask R-CNN segmenter.
    #[command(flatten)]
    pub seg_maskrcnn: MaskRcnnSegmenterArgs,
    /// Object recognizer and its weights.
    #[command(flatten)]
    pub recognizer: RecognizerArgs,
    /// Affordance stage and its weights.
    #[command(flatten)]
    pub affordance: AffordanceArgs,
    /// Grasp proposer and its weights.
    #[command(flatten)]
    pub grasps: GraspsArgs,
    /// Pipeline configuration JSON (SSF, crop, alignment, fallback); default: the paper's
    /// (or the framework configuration's).
    #[arg(long, value_name = "FILE")]
    pub pipeline_config: Option<PathBuf>,
}

impl FrameworkArgs {
    /// The knowledge base; problems are a warning on stderr (their entries are skipped).
    pub fn load_kb(&self) -> anyhow::Result<KnowledgeBase> {
        let source = self
            .kb
            .source("give exactly one of --kb DIR, --kb-os-tog FILE, --kb-td-tog JSON")?;
        let (kb, problems) = common::load_kb(&source, self.tasks.as_deref())?;
        // Two entries under one key make every question on it ambiguous:
        // refuse, as `tog kb check` does, instead of picking one.
        let duplicates: Vec<String> = problems
            .iter()
            .filter(|p| p.kind == ProblemKind::DuplicateKey)
            .map(|p| format!("  {p}"))
            .collect();
        if !duplicates.is_empty() {
            bail!(
                "the knowledge base has duplicate keys, so a question on them is ambiguous:\n{}\n\
                 rename or remove one entry of each (`tog kb check` lists every problem)",
                duplicates.join("\n")
            );
        }
        if !problems.is_empty() {
            eprintln!(
                "warning: the knowledge base has {} problem(s); entries with problems are skipped (run `tog kb check`)",
                problems.len()
            );
        }
        Ok(kb)
    }

    /// The framework configuration the flags describe.
    pub fn config(&self) -> anyhow::Result<FrameworkConfig> {
        self.stages.config()
    }

    /// Loads every network of `config` once.
    pub fn build(
        &self,
        config: &FrameworkConfig,
        kb: KnowledgeBase,
        global: &GlobalArgs,
    ) -> anyhow::Result<Framework> {
        build(config, kb, global)
    }
}

/// Loads every network of `config` once.
pub fn build(
    config: &FrameworkConfig,
    kb: KnowledgeBase,
    global: &GlobalArgs,
) -> anyhow::Result<Framework> {
    let resolver = Resolver::new(global.weights_dir.clone());
    Framework::new(config, kb, &resolver).map_err(|e| hint_key_map(e.into(), &config.recognizer))
}

impl StageArgs {
    fn sam_flags_given(&self) -> bool {
        self.sam_model.is_some()
            || self.sam_checkpoint.is_some()
            || self.sam_config.is_some()
            || self.sam_points_per_side.is_some()
            || self.sam_pred_iou_thresh.is_some()
            || self.sam_stability_score_thresh.is_some()
            || self.sam_crop_n_layers.is_some()
            || self.sam_min_mask_region_area.is_some()
    }

    /// The framework configuration the flags describe.
    pub fn config(&self) -> anyhow::Result<FrameworkConfig> {
        let base = match (&self.framework, &self.framework_config) {
            (Some(p), _) => Some(FrameworkConfig::preset(match p {
                PresetArg::BinaryTog => Preset::BinaryTog,
                PresetArg::OsTog => Preset::OsTog,
                PresetArg::StandardTog => Preset::StandardTog,
            })),
            (None, Some(f)) => Some(
                serde_json::from_value(read_json(f, "framework configuration")?)
                    .with_context(|| format!("{}: not a framework configuration", f.display()))?,
            ),
            (None, None) => None,
        };
        let segmenter = if self.segments.is_some() {
            SegmenterSpec::Given
        } else if self.segmenter == Some(SegmenterArg::Maskrcnn)
            || (self.segmenter.is_none() && self.seg_maskrcnn.given())
        {
            let base_m = match base.as_ref().map(|b| &b.segmenter) {
                Some(SegmenterSpec::MaskRcnn(m)) => m.clone(),
                _ => MaskRcnnSpec::default(),
            };
            SegmenterSpec::MaskRcnn(self.seg_maskrcnn.spec(base_m))
        } else if self.segmenter.is_some() || self.sam_flags_given() {
            let base_sam = match base.as_ref().map(|b| &b.segmenter) {
                Some(SegmenterSpec::Sam(s)) => s.clone(),
                _ => SamSpec::default(),
            };
            SegmenterSpec::Sam(self.sam_spec(base_sam))
        } else {
            match &base {
                Some(b) => b.segmenter.clone(),
                None => bail!(
                    "no segments: give --segments DIR_OR_JSON (precomputed masks) or --segmenter sam|maskrcnn"
                ),
            }
        };
        let (recognizer, affordance, proposer, preset, pipeline) = match &base {
            Some(b) => (
                b.recognizer.clone(),
                b.affordance.clone(),
                b.proposer.clone(),
                b.preset,
                b.pipeline,
            ),
            None => {
                let d = FrameworkConfig::default();
                (
                    RecognizerSpec::Clip,
                    d.affordance,
                    d.proposer,
                    None,
                    d.pipeline,
                )
            }
        };
        let mut pipeline: PipelineConfig = match &self.pipeline_config {
            None => pipeline,
            Some(p) => serde_json::from_value(read_json(p, "pipeline configuration")?)
                .with_context(|| format!("{}: not a pipeline configuration", p.display()))?,
        };
        if let Some(min) = self.min_recognition_score {
            if !min.is_finite() {
                bail!("--min-recognition-score {min}: give a finite number");
            }
            pipeline.min_recognition_score = Some(min);
        }
        Ok(FrameworkConfig {
            preset,
            segmenter,
            recognizer: self.recognizer.spec(recognizer)?,
            affordance: self.affordance.spec(affordance),
            proposer: self.grasps.spec(proposer),
            pipeline,
        })
    }

    fn sam_spec(&self, base: SamSpec) -> SamSpec {
        let mut s = base;
        if let Some(m) = self.sam_model {
            s.model = m.into();
        }
        s.checkpoint = self.sam_checkpoint.clone().or(s.checkpoint);
        s.config = self.sam_config.clone().or(s.config);
        let a = &mut s.amg;
        a.points_per_side = self.sam_points_per_side.unwrap_or(a.points_per_side);
        a.pred_iou_thresh = self.sam_pred_iou_thresh.unwrap_or(a.pred_iou_thresh);
        a.stability_score_thresh = self
            .sam_stability_score_thresh
            .unwrap_or(a.stability_score_thresh);
        a.crop_n_layers = self.sam_crop_n_layers.unwrap_or(a.crop_n_layers);
        a.min_mask_region_area = self
            .sam_min_mask_region_area
            .unwrap_or(a.min_mask_region_area);
        s
    }
}
