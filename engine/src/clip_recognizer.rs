//! Binary-TOG's zero-shot object recognition: CLIP ViT-B/32 image features of
//! each segment's masked, padded crop against the text features of the
//! knowledge-base entry's description, `softmax(100 · cos)` over segments.
//!
//! A thin adapter over [`tog_clip::ZeroShotRecognizer`]; weights come from
//! [`tog_weights`] (`clip-vit-b32`).

use image::RgbImage;
use tog_clip::{ClipConfig, ClipModel, ClipTokenizer, ZeroShotRecognizer};
use tog_weights::{LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::kb::KbEntry;
use crate::stages::{ObjectRecognizer, SceneFeatures, SegmentCrop};
use crate::types::Segment;

const NAME: &str = "clip-zero-shot";

fn stage_err(e: impl std::fmt::Display) -> EngineError {
    EngineError::Stage { stage: NAME.to_string(), message: e.to_string() }
}

/// CLIP zero-shot recogniser for the pipelines.
#[derive(Debug)]
pub struct ClipRecognizer {
    inner: ZeroShotRecognizer,
}

impl ClipRecognizer {
    /// Wraps a ready recogniser.
    pub fn new(inner: ZeroShotRecognizer) -> Self {
        Self { inner }
    }

    /// Loads `clip-vit-b32` (model, tokenizer, config) through `resolver`;
    /// returns the load report (unused tensors such as `position_ids`).
    pub fn load(resolver: &Resolver) -> Result<(Self, LoadReport)> {
        let entry = tog_weights::entry("clip-vit-b32").map_err(stage_err)?;
        let files = resolver.resolve(entry).map_err(stage_err)?;
        let cfg = match files.path("config.json") {
            Some(p) => ClipConfig::from_json_file(p).map_err(stage_err)?,
            None => ClipConfig::vit_base_patch32(),
        };
        let tokenizer_path = files.path("tokenizer.json").ok_or_else(|| stage_err("tokenizer.json not resolved"))?;
        let tokenizer = ClipTokenizer::from_file(tokenizer_path).map_err(stage_err)?;
        let (model, report) = tog_weights::load_safetensors(
            &files.weights(),
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
            |vb| ClipModel::new(&cfg, vb),
        )
        .map_err(stage_err)?;
        Ok((Self::new(ZeroShotRecognizer::new(model, tokenizer)), report))
    }

    /// The wrapped recogniser.
    pub fn inner(&self) -> &ZeroShotRecognizer {
        &self.inner
    }
}

impl ObjectRecognizer for ClipRecognizer {
    fn name(&self) -> &str {
        NAME
    }

    fn prepare(&self, _image: &RgbImage, _segments: &[Segment], crops: &[SegmentCrop]) -> Result<SceneFeatures> {
        let images: Vec<RgbImage> = crops.iter().map(|c| c.image.clone()).collect();
        let per_segment = self.inner.image_features(&images).map_err(stage_err)?;
        Ok(SceneFeatures { per_segment, extra: None })
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<Vec<f64>> {
        let s = self.inner.score_features(&features.per_segment, &entry.description).map_err(stage_err)?;
        Ok(s.scores.into_iter().map(f64::from).collect())
    }
}
