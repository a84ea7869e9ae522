//! The typed configuration of a [`super::Framework`]: which stage runs at
//! each of the four places, with its weights and thresholds, and the
//! pipeline's own tunables.
//!
//! The defaults are the paper's. As JSON (`tog predict --framework-config`,
//! `tog serve --framework-config`) a configuration reads, e.g.
//!
//! ```json
//! {"preset": "binary-tog",
//!  "segmenter": {"kind": "sam", "model": "vit-b", "amg": {"points_per_side": 16}},
//!  "recognizer": {"kind": "clip"},
//!  "affordance": {"kind": "auto"},
//!  "proposer": {"kind": "antipodal"}}
//! ```
//!
//! Every field may be left out (its default is used). `preset` only names
//! the framework in outputs; start from [`FrameworkConfig::preset`] to get
//! a preset's stages.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::pipeline::PipelineConfig;

/// The three frameworks of the TD-TOG paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// SAM → CLIP zero-shot recognition → AffCorrs → grasps.
    BinaryTog,
    /// SAM → N-net one-shot recognition → AffCorrs → grasps.
    OsTog,
    /// SAM → ResNet-50 classifier → Mask R-CNN affordances → grasps.
    StandardTog,
}

impl Preset {
    /// The preset's name as configurations and outputs spell it (`binary-tog`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::BinaryTog => "binary-tog",
            Preset::OsTog => "os-tog",
            Preset::StandardTog => "standard-tog",
        }
    }
}

/// SAM checkpoints the manifest knows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SamModel {
    /// ViT-B (`sam-vit-b`).
    VitB,
    /// ViT-L (`sam-vit-l`), the paper's.
    #[default]
    VitL,
    /// ViT-H (`sam-vit-h`).
    VitH,
}

impl SamModel {
    /// The manifest id of the preset's weights.
    pub fn weights_id(self) -> &'static str {
        match self {
            SamModel::VitB => "sam-vit-b",
            SamModel::VitL => "sam-vit-l",
            SamModel::VitH => "sam-vit-h",
        }
    }
}

/// The automatic mask generator's thresholds (segment-anything's defaults;
/// the rest of tog-sam's `AmgConfig` keeps its defaults too).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AmgSettings {
    /// Points per image side of the prompt grid (32; 16 is ~4× faster).
    pub points_per_side: usize,
    /// Keep masks whose predicted IoU exceeds this (0.88).
    pub pred_iou_thresh: f32,
    /// Keep masks whose stability score reaches this (0.95).
    pub stability_score_thresh: f32,
    /// Crop layers (0 = the whole image only).
    pub crop_n_layers: usize,
    /// Remove islands and holes smaller than this many pixels (0 = off).
    pub min_mask_region_area: usize,
}

impl Default for AmgSettings {
    fn default() -> Self {
        AmgSettings {
            points_per_side: 32,
            pred_iou_thresh: 0.88,
            stability_score_thresh: 0.95,
            crop_n_layers: 0,
            min_mask_region_area: 0,
        }
    }
}

/// SAM's automatic mask generator as the segmenter.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamSpec {
    /// The preset (ViT-L by default): its hyper-parameters and manifest id.
    pub model: SamModel,
    /// A safetensors checkpoint to load instead of the manifest's weights.
    pub checkpoint: Option<PathBuf>,
    /// A JSON file of hyper-parameters replacing the preset's (a checkpoint
    /// that is none of ViT-B/L/H, e.g. the tests' tiny SAM).
    pub config: Option<PathBuf>,
    /// The generator's thresholds.
    pub amg: AmgSettings,
}

/// A Mask R-CNN (torchvision `maskrcnn_resnet50_fpn` state dict) of the
/// segmenter or the affordance stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaskRcnnSpec {
    /// The checkpoint (.pth or .safetensors, old or new torchvision names).
    /// The affordance stage needs one (no public Standard-TOG detector); the
    /// segmenter defaults to torchvision's COCO weights (`maskrcnn-r50-fpn-coco`).
    pub checkpoint: Option<PathBuf>,
    /// tog-maskrcnn's `MaskRcnnConfig` as JSON for another architecture
    /// (default: `maskrcnn_resnet50_fpn` with the checkpoint's class count).
    pub config: Option<PathBuf>,
    /// Class names (foreground in label order, or all with the background
    /// first); the affordance stage needs them: they are the task rules'
    /// affordance names.
    pub classes: Option<PathBuf>,
    /// Minimum detection score that counts (0.5).
    pub min_score: f32,
}

impl Default for MaskRcnnSpec {
    fn default() -> Self {
        Self {
            checkpoint: None,
            config: None,
            classes: None,
            min_score: 0.5,
        }
    }
}

/// The segmenter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum SegmenterSpec {
    /// No segmenter: the masks come with each scene
    /// ([`super::Framework::prepare_with_masks`]).
    Given,
    /// SAM's automatic mask generator.
    Sam(SamSpec),
    /// Mask R-CNN detections as segments.
    MaskRcnn(MaskRcnnSpec),
}

/// A ResNet checkpoint of the recognizers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ResNetSpec {
    /// The checkpoint (.safetensors, or a PyTorch .pth/.pt zip). N-net
    /// without one runs on torchvision's ImageNet ResNet-50 (`resnet50-tv2-in1k`).
    pub checkpoint: Option<PathBuf>,
    /// Tensor renaming: `os-tog` (os_tog's names) or prefix rules `FROM=TO,…`.
    pub key_map: Option<String>,
    /// Architecture: `resnet18|34|50|101` or a JSON file of tog-resnet's `ResNetConfig`.
    pub arch: String,
    /// The classifier's class names (one per output index), for the classifier only.
    pub classes: Option<PathBuf>,
}

impl Default for ResNetSpec {
    fn default() -> Self {
        ResNetSpec {
            checkpoint: None,
            key_map: None,
            arch: "resnet50".into(),
            classes: None,
        }
    }
}

/// The object recognizer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum RecognizerSpec {
    /// CLIP ViT-B/32 zero-shot against the entry's description (`clip-vit-b32`).
    Clip,
    /// N-net: the nearest ResNet embedding to the entry's reference image.
    Nnet(ResNetSpec),
    /// A ResNet classifier over known classes (needs `checkpoint` and `classes`).
    Classifier(ResNetSpec),
    /// Mean-RGB distance to the entry's object (no network; dry runs).
    MeanColour,
}

/// Where AffCorrs takes the target's foreground from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Foreground {
    /// DINO's CLS-attention saliency, as os_tog runs AffCorrs.
    #[default]
    Saliency,
    /// The chosen segment's mask.
    Segment,
}

/// AffCorrs' weights and foreground.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AffCorrsSpec {
    /// A DINO ViT-S/8 checkpoint instead of the manifest's `dino-vits8`.
    pub dino_checkpoint: Option<PathBuf>,
    /// A JSON file of tog-affcorrs' `DinoConfig` (`embed_dim`, `depth`,
    /// `num_heads`, `patch_size`, `mlp_dim`, `pos_grid`, `in_chans`,
    /// `layer_norm_eps`) for a checkpoint that is not ViT-S/8, e.g. the
    /// tests' tiny DINO. AffCorrs reads block 11 and saliency heads 0, 2, 4
    /// and 5, so the model needs at least 12 blocks and 6 heads. Default:
    /// ViT-S/8.
    pub dino_config: Option<PathBuf>,
    /// A JSON file of tog-affcorrs' `AffCorrsConfig` (`load_size`, `stride`,
    /// `layer`, `saliency_heads`, `saliency_thresh`, `matching` with `n_kq`,
    /// `n_kt`, `n_kt_bg`, …, `crf_iterations`; absent fields keep the
    /// reference's values). Default: the reference's settings (load size
    /// 256, stride 4, block 11, 10 / 80 / 80 clusters).
    pub affcorrs_config: Option<PathBuf>,
    /// The target's foreground.
    pub foreground: Foreground,
}

/// The affordance stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum AffordanceSpec {
    /// AffCorrs when its DINO weights resolve, else the aligned-transfer
    /// baseline (a stage note says so).
    Auto(AffCorrsSpec),
    /// AffCorrs, insisting on its weights.
    Affcorrs(AffCorrsSpec),
    /// The reference task region carried over by crop, pad and alignment (no network).
    AlignedTransfer,
    /// Standard-TOG's affordance Mask R-CNN on the target's crop.
    MaskRcnn(MaskRcnnSpec),
}

/// An mmrotate S²A-Net checkpoint of the grasp proposer.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct S2aNetSpec {
    /// The checkpoint (`.pth` or safetensors, R50-FPN le135; the class count
    /// is read from it). Without one: mmrotate's DOTA weights
    /// (`s2anet-r50-fpn-dota-le135`), an architecture check whose boxes are
    /// aerial objects, not grasps (a stage note says so).
    pub checkpoint: Option<PathBuf>,
    /// tog-s2anet's `S2ANetConfig` as JSON for a checkpoint that is not the
    /// R50-FPN le135 preset.
    pub config: Option<PathBuf>,
}

/// The grasp proposer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ProposerSpec {
    /// The training-free antipodal proposer (no network).
    Antipodal,
    /// S²A-Net rotated grasp detection (the paper's).
    S2aNet(S2aNetSpec),
}

/// Every choice a framework is built from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameworkConfig {
    /// The preset this configuration started from (names the framework in outputs).
    pub preset: Option<Preset>,
    /// The segmenter.
    pub segmenter: SegmenterSpec,
    /// The object recognizer.
    pub recognizer: RecognizerSpec,
    /// The affordance stage.
    pub affordance: AffordanceSpec,
    /// The grasp proposer.
    pub proposer: ProposerSpec,
    /// SSF, crop, alignment and fallback tunables (the paper's by default).
    pub pipeline: PipelineConfig,
}

impl Default for FrameworkConfig {
    /// Binary-TOG.
    fn default() -> Self {
        FrameworkConfig::preset(Preset::BinaryTog)
    }
}

impl FrameworkConfig {
    /// The stages of a preset. Grasps come from the antipodal proposer in
    /// all three until S²A-Net is built (set `proposer` to override).
    pub fn preset(preset: Preset) -> Self {
        let sam = SegmenterSpec::Sam(SamSpec::default());
        let affcorrs = AffordanceSpec::Auto(AffCorrsSpec::default());
        let (recognizer, affordance) = match preset {
            Preset::BinaryTog => (RecognizerSpec::Clip, affcorrs),
            Preset::OsTog => (RecognizerSpec::Nnet(ResNetSpec::default()), affcorrs),
            Preset::StandardTog => (
                RecognizerSpec::Classifier(ResNetSpec::default()),
                AffordanceSpec::MaskRcnn(MaskRcnnSpec::default()),
            ),
        };
        FrameworkConfig {
            preset: Some(preset),
            segmenter: sam,
            recognizer,
            affordance,
            proposer: ProposerSpec::Antipodal,
            pipeline: PipelineConfig::default(),
        }
    }

    /// The framework's name in outputs: the preset's, `custom` without one.
    pub fn name(&self) -> &'static str {
        self.preset.map_or("custom", Preset::name)
    }
}
