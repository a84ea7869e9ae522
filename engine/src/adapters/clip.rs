//! Binary-TOG's zero-shot object recognition: CLIP ViT-B/32 image features of
//! each segment's masked, padded crop against the text features of the
//! knowledge-base entry's description, `softmax(100 · cos)` over segments.
//!
//! A thin adapter over [`tog_clip::ZeroShotRecognizer`]; weights come from
//! [`tog_weights`] (`clip-vit-b32`).

use image::RgbImage;
use tog_clip::ZeroShotRecognizer;
/// The model, its configuration, preprocessing and tokenizer, and its parity
/// taps (`tog parity clip`), for callers outside the engine.
pub use tog_clip::{parity_taps, ClipConfig, ClipImageProcessor, ClipModel, ClipTokenizer};
use tog_weights::{LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::kb::KbEntry;
use crate::stages::{ObjectRecognizer, SceneFeatures, SegmentCrop, StageOutput};
use crate::types::Segment;

const NAME: &str = "clip-zero-shot";

/// CLIP zero-shot recognizer for the pipelines.
#[derive(Debug)]
pub struct ClipRecognizer {
    inner: ZeroShotRecognizer,
}

impl ClipRecognizer {
    /// Wraps a ready recognizer.
    pub fn new(inner: ZeroShotRecognizer) -> Self {
        Self { inner }
    }

    /// Loads `clip-vit-b32` (model, tokenizer, config) through `resolver`;
    /// returns the load report (unused tensors such as `position_ids`).
    pub fn load(resolver: &Resolver) -> Result<(Self, LoadReport)> {
        let entry = tog_weights::entry("clip-vit-b32").map_err(|e| EngineError::stage(NAME, e))?;
        let files = resolver
            .resolve(entry)
            .map_err(|e| EngineError::stage(NAME, e))?;
        let cfg = match files.path("config.json") {
            Some(p) => ClipConfig::from_json_file(p).map_err(|e| EngineError::stage(NAME, e))?,
            None => ClipConfig::vit_base_patch32(),
        };
        let tokenizer_path = files
            .path("tokenizer.json")
            .ok_or_else(|| EngineError::stage(NAME, "tokenizer.json not resolved"))?;
        let tokenizer =
            ClipTokenizer::from_file(tokenizer_path).map_err(|e| EngineError::stage(NAME, e))?;
        let (model, report) = tog_weights::load_safetensors(
            &files.weights(),
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
            |vb| ClipModel::new(&cfg, vb),
        )
        .map_err(|e| EngineError::stage(NAME, e))?;
        Ok((Self::new(ZeroShotRecognizer::new(model, tokenizer)), report))
    }

    /// The wrapped recognizer.
    pub fn inner(&self) -> &ZeroShotRecognizer {
        &self.inner
    }
}

impl ObjectRecognizer for ClipRecognizer {
    fn name(&self) -> &str {
        NAME
    }

    fn prepare(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> Result<StageOutput<SceneFeatures>> {
        let images: Vec<RgbImage> = crops.iter().map(|c| c.image.clone()).collect();
        let per_segment = self
            .inner
            .image_features(&images)
            .map_err(|e| EngineError::stage(NAME, e))?;
        Ok(SceneFeatures::from(per_segment).into())
    }

    fn score(&self, features: &SceneFeatures, entry: &KbEntry) -> Result<StageOutput<Vec<f64>>> {
        let s = self
            .inner
            .score_features(&features.per_segment, &entry.description)
            .map_err(|e| EngineError::stage(NAME, e))?;
        let scores: Vec<f64> = s.scores.into_iter().map(f64::from).collect();
        Ok(scores.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::crop::CropConfig;
    use std::collections::BTreeMap;
    use std::path::PathBuf;
    use tog_kernels::BitMask;

    fn fixture(rel: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/clip")
            .join(rel)
    }

    /// The engine's own crop/pad feeding the adapter reproduces the reference
    /// pipeline's scores (tools/parity/clip.py, tiny random CLIP).
    #[test]
    fn engine_crops_through_the_adapter_match_the_reference_scores() {
        let cfg = ClipConfig::from_json_file(fixture("tiny/config.json")).unwrap();
        let (model, _) = tog_weights::load_safetensors(
            &[fixture("tiny/model.safetensors")],
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
            |vb| ClipModel::new(&cfg, vb),
        )
        .unwrap();
        let tok = ClipTokenizer::from_file(fixture("tiny/tokenizer.json")).unwrap();
        let rec = ClipRecognizer::new(ZeroShotRecognizer::new(model, tok));
        let expected = candle_core::safetensors::load(
            fixture("recognizer/expected.safetensors"),
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let masks = expected["masks"]
            .to_dtype(candle_core::DType::U8)
            .unwrap()
            .to_vec3::<u8>()
            .unwrap();
        let want = expected["scores"].to_vec1::<f32>().unwrap();
        let scene = image::open(fixture("recognizer/scene.png"))
            .unwrap()
            .to_rgb8();
        let (w, h) = (scene.width() as usize, scene.height() as usize);
        let mut segments = Vec::new();
        let mut crops = Vec::new();
        for m in &masks {
            let mask = BitMask::from_fn(w, h, |x, y| m[y][x] != 0);
            crops.push(SegmentCrop::from_mask(&scene, &mask, CropConfig::default()).unwrap());
            segments.push(Segment::new(mask, 1.0, "fixture"));
        }
        let features = rec.prepare(&scene, &segments, &crops).unwrap().value;
        let entry = KbEntry {
            key: "mug_01".into(),
            category: "mug".into(),
            subcategory: "mug_01".into(),
            description: std::fs::read_to_string(fixture("recognizer/description.txt")).unwrap(),
            image_path: PathBuf::new(),
            image: scene.clone(),
            object_mask: BitMask::new(w, h),
            affordances: BTreeMap::new(),
            grasps: Vec::new(),
        };
        let got = rec.score(&features, &entry).unwrap().value;
        assert_eq!(got.len(), want.len());
        for (g, e) in got.iter().zip(&want) {
            assert!((g - f64::from(*e)).abs() < 1e-4, "{got:?} vs {want:?}");
        }
    }
}
