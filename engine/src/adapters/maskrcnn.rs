//! tog-maskrcnn as two stages: [`MaskRcnnAffordance`] (Standard-TOG's
//! affordance detector) and [`MaskRcnnSegmenter`] (class-agnostic segments).
//!
//! **What the affordance detector sees.** Standard-TOG's affordance Mask
//! R-CNN is not public (`docs/reference.md`, "ResNet and the N-net"): its
//! input is ours to define. It runs on the chosen segment's masked crop
//! exactly as the pipeline makes it for the recognizers — the object cut out
//! (black outside its mask), centre-padded to a square — which torchvision's transform then resizes to 800 on the
//! short side. A detector trained on TD-TOG for this stage should therefore be
//! trained on such crops, with one class per affordance (`handle`, `blade`,
//! …) and the affordance masks cropped the same way; `tools/parity/maskrcnn.py`
//! documents the architecture it must have.
//!
//! **From detections to the task region.** The detections whose class is the
//! rule's affordance and whose score is at least `min_score` (0.5 by
//! default; torchvision's own 0.05 box threshold keeps many weak duplicates)
//! are united; a `NOT a` rule takes the object outside that union, an `a`
//! rule the union inside the object. No knowledge-base image is used — only
//! the rule's affordance name, looked up in the classes file.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device};
use image::RgbImage;
use tog_kernels::BitMask;
/// The detector's configuration (`tog parity maskrcnn` reads it from the reference).
pub use tog_maskrcnn::{BoxDetections, MaskRcnnConfig, StageInputs};
use tog_maskrcnn::{MaskRcnn, MaskRcnnOutput};
use tog_weights::{KeyMap, LoadReport};

use crate::error::{EngineError, Result};
use crate::stages::{AffordanceRecognizer, ReferenceView, SegmentCrop, Segmenter, StageOutput};
use crate::types::Segment;

/// Manifest id of torchvision's COCO Mask R-CNN (the architecture check).
pub const MASKRCNN_WEIGHTS_ID: &str = "maskrcnn-r50-fpn-coco";
/// Stage name of both Mask R-CNN stages.
pub const MASKRCNN_NAME: &str = "maskrcnn";
/// Default minimum detection score used by both stages.
pub const DEFAULT_MIN_SCORE: f32 = 0.5;
/// The tensor whose first dimension is the number of classes.
const CLASS_TENSOR: &str = "roi_heads.box_predictor.cls_score.weight";

/// The number of classes (background included) of a Mask R-CNN checkpoint,
/// read from the header of `roi_heads.box_predictor.cls_score.weight`.
pub fn checkpoint_num_classes(files: &[PathBuf], keys: &KeyMap) -> Result<usize> {
    for f in files {
        for (name, shape) in
            tog_weights::tensor_shapes(f).map_err(|e| EngineError::stage(MASKRCNN_NAME, e))?
        {
            if keys.apply(&name) == CLASS_TENSOR {
                if let Some(&k) = shape.first() {
                    return Ok(k);
                }
            }
        }
    }
    Err(EngineError::stage(
        MASKRCNN_NAME,
        format!(
            "{} has no {CLASS_TENSOR}: it is not a torchvision Mask R-CNN checkpoint",
            files
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    ))
}

/// Reads the class names of a `num_classes`-way detector (see
/// [`super::resnet::read_class_list`] for the file format): either the
/// `num_classes − 1` foreground classes in label order, or `num_classes`
/// names of which the first is the background (torchvision's
/// `__background__`). Returns the foreground names (label `i + 1` is `names[i]`).
pub fn read_maskrcnn_classes(path: &Path, num_classes: usize) -> Result<Vec<String>> {
    let mut names = super::resnet::read_class_list(path)?;
    if names.len() == num_classes {
        names.remove(0);
    } else if names.len() + 1 != num_classes {
        return Err(EngineError::format(
            path,
            format!(
                "lists {} classes but the checkpoint's predictor has {num_classes} outputs (background included): \
                 give {} foreground names, or {num_classes} with the background first",
                names.len(),
                num_classes.saturating_sub(1)
            ),
        ));
    }
    Ok(names)
}

/// A loaded detector and its foreground class names.
#[derive(Debug)]
pub struct MaskRcnnModel {
    net: MaskRcnn,
    classes: Vec<String>,
}

impl MaskRcnnModel {
    /// Loads `files` (safetensors or `.pth`, torchvision names old or new,
    /// see [`KeyMap::torchvision_maskrcnn`]). `cfg` defaults to
    /// `maskrcnn_resnet50_fpn` with the checkpoint's class count; `classes`
    /// must agree with that count. Without `classes`, labels are named
    /// `class1`, `class2`, ….
    pub fn load(
        files: &[PathBuf],
        cfg: Option<MaskRcnnConfig>,
        classes: Option<&Path>,
    ) -> Result<(Self, LoadReport)> {
        let keys = KeyMap::torchvision_maskrcnn();
        let k = checkpoint_num_classes(files, &keys)?;
        let cfg = match cfg {
            Some(c) if c.num_classes != k => {
                return Err(EngineError::stage(
                    MASKRCNN_NAME,
                    format!(
                        "the configuration has {} classes but the checkpoint's predictor has {k}",
                        c.num_classes
                    ),
                ))
            }
            Some(c) => c,
            None => MaskRcnnConfig::resnet50_fpn(k),
        };
        let classes = match classes {
            Some(p) => read_maskrcnn_classes(p, k)?,
            None => (1..k).map(|i| format!("class{i}")).collect(),
        };
        let (net, report) =
            tog_weights::load_checkpoint_with(files, &keys, DType::F32, &Device::Cpu, |vb| {
                MaskRcnn::new(&cfg, vb)
            })
            .map_err(|e| EngineError::stage(MASKRCNN_NAME, e))?;
        Ok((Self { net, classes }, report))
    }

    /// The foreground class names (label `i + 1` is `classes()[i]`).
    pub fn classes(&self) -> &[String] {
        &self.classes
    }

    /// The network.
    pub fn network(&self) -> &MaskRcnn {
        &self.net
    }

    /// Runs the detector.
    pub fn detect(&self, image: &RgbImage) -> Result<MaskRcnnOutput> {
        self.net
            .detect(image)
            .map_err(|e| EngineError::stage(MASKRCNN_NAME, e))
    }

    /// The label of class `name`.
    pub fn label_of(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c == name).map(|i| i + 1)
    }
}

/// Standard-TOG's affordance stage (see the module docs).
#[derive(Debug, Clone)]
pub struct MaskRcnnAffordance {
    model: Arc<MaskRcnnModel>,
    /// Minimum score of a detection that counts.
    pub min_score: f32,
}

impl MaskRcnnAffordance {
    /// Wraps a loaded detector with [`DEFAULT_MIN_SCORE`].
    pub fn new(model: Arc<MaskRcnnModel>) -> Self {
        Self {
            model,
            min_score: DEFAULT_MIN_SCORE,
        }
    }

    /// The union of the masks of `affordance` detected on `crop`, and how many
    /// detections it is made of.
    pub fn affordance_mask(&self, crop: &RgbImage, affordance: &str) -> Result<(BitMask, usize)> {
        let label = self.model.label_of(affordance).ok_or_else(|| {
            EngineError::stage(
                MASKRCNN_NAME,
                format!(
                "the task needs affordance {affordance:?}, which is not a class of this Mask R-CNN \
                 (classes: {}); use a checkpoint trained with it, or fix the classes file",
                self.model.classes.join(", ")
            ),
            )
        })?;
        let out = self.model.detect(crop)?;
        let mut union = BitMask::new(crop.width() as usize, crop.height() as usize);
        let mut n = 0;
        for d in out
            .detections
            .iter()
            .filter(|d| d.label == label && d.score >= self.min_score)
        {
            union = union
                .or(&d.mask)
                .map_err(|e| EngineError::stage(MASKRCNN_NAME, e))?;
            n += 1;
        }
        Ok((union, n))
    }
}

impl AffordanceRecognizer for MaskRcnnAffordance {
    fn name(&self) -> &str {
        MASKRCNN_NAME
    }

    fn not_applicable(&self, affordance: &str) -> Option<String> {
        self.model.label_of(affordance).is_none().then(|| {
            format!(
                "the task needs affordance {affordance:?}, which is not a class of this Mask R-CNN \
                 (classes: {}); use a checkpoint trained with it to answer such questions",
                self.model.classes.join(", ")
            )
        })
    }

    fn recognize(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> Result<StageOutput<BitMask>> {
        let Some(affordance) = reference.affordance else {
            return Ok(target.mask.clone().into());
        };
        let (found, _) = self.affordance_mask(&target.image, affordance)?;
        let region = if reference.excludes {
            target.mask.and_not(&found)
        } else {
            target.mask.and(&found)
        };
        Ok(region
            .map_err(|e| EngineError::stage(MASKRCNN_NAME, e))?
            .into())
    }
}

/// Mask R-CNN detections as class-agnostic segments (score = detection score).
#[derive(Debug, Clone)]
pub struct MaskRcnnSegmenter {
    model: Arc<MaskRcnnModel>,
    /// Minimum score of a detection that becomes a segment.
    pub min_score: f32,
}

impl MaskRcnnSegmenter {
    /// Wraps a loaded detector with [`DEFAULT_MIN_SCORE`].
    pub fn new(model: Arc<MaskRcnnModel>) -> Self {
        Self {
            model,
            min_score: DEFAULT_MIN_SCORE,
        }
    }
}

impl Segmenter for MaskRcnnSegmenter {
    fn name(&self) -> &str {
        MASKRCNN_NAME
    }

    /// Detections at or above `min_score` whose pasted mask is not empty, best first.
    fn segment(&self, image: &RgbImage) -> Result<StageOutput<Vec<Segment>>> {
        let out = self.model.detect(image)?;
        let segments: Vec<Segment> = out
            .detections
            .into_iter()
            .filter(|d| d.score >= self.min_score && !d.mask.is_empty())
            .map(|d| Segment::new(d.mask, f64::from(d.score), MASKRCNN_NAME))
            .collect();
        Ok(segments.into())
    }
}
