//! Zero-shot recognition of a described object among segments.
//!
//! As Binary-TOG does with CLIP: each segment is cut out of the scene (pixels
//! outside its mask set to black), cropped to its box, zero-padded to 256×256
//! with the odd pixel on the left/top (os_tog's `pad_PIL_image`), then
//! preprocessed and encoded; the scores are `softmax(100 · cos(image, text))`
//! over the segments.

use crate::error::{ClipError, Result};
use crate::model::ClipModel;
use crate::processor::ClipImageProcessor;
use crate::tokenizer::ClipTokenizer;
use image::RgbImage;
use std::collections::HashMap;
use std::sync::Mutex;

/// The result of scoring segments against one description.
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    /// `softmax(logit_scale · cos)` over the segments, in input order.
    pub scores: Vec<f32>,
    /// Cosine similarity of each segment to the description.
    pub cosine: Vec<f32>,
    /// Index of the highest score (`None` when there were no segments).
    pub best: Option<usize>,
}

/// Masks `image` with `mask` (row-major, `width·height`), crops the box
/// `[x1, y1, x2, y2)` (pixels outside the image read as black, as Pillow's
/// `crop`) and centre-pads (or centre-crops) the result to `size × size`
/// with black, the odd remainder going to the left/top.
pub fn mask_crop_pad(
    image: &RgbImage,
    mask: &[bool],
    bbox: [i64; 4],
    size: u32,
) -> Result<RgbImage> {
    let (w, h) = (i64::from(image.width()), i64::from(image.height()));
    if mask.len() as i64 != w * h {
        return Err(ClipError::Input(format!(
            "mask has {} pixels, image is {w}x{h}",
            mask.len()
        )));
    }
    let [x1, y1, x2, y2] = bbox;
    let (cw, ch) = (x2 - x1, y2 - y1);
    if cw <= 0 || ch <= 0 {
        return Err(ClipError::Input(format!("empty box {bbox:?}")));
    }
    let ds = i64::from(size);
    // Python floor division, then the extra pixel of an odd remainder on the left/top.
    let left = (ds - cw).div_euclid(2) + (ds - cw).rem_euclid(2);
    let top = (ds - ch).div_euclid(2) + (ds - ch).rem_euclid(2);
    let mut out = RgbImage::new(size, size);
    for (ox, oy, px) in out.enumerate_pixels_mut() {
        let (cx, cy) = (i64::from(ox) - left, i64::from(oy) - top);
        if cx < 0 || cy < 0 || cx >= cw || cy >= ch {
            continue;
        }
        let (sx, sy) = (x1 + cx, y1 + cy);
        if sx < 0 || sy < 0 || sx >= w || sy >= h || !mask[(sy * w + sx) as usize] {
            continue;
        }
        *px = *image.get_pixel(sx as u32, sy as u32);
    }
    Ok(out)
}

/// CLIP zero-shot scorer with a per-description text-feature cache.
#[derive(Debug)]
pub struct ZeroShotRecognizer {
    model: ClipModel,
    tokenizer: ClipTokenizer,
    processor: ClipImageProcessor,
    /// Side of the padded square each segment is placed in (256 in Binary-TOG).
    pub pad_size: u32,
    /// Images per forward pass.
    pub batch_size: usize,
    /// Multiplier of the cosine before the softmax (100, CLIP's trained scale).
    pub logit_scale: f32,
    text_cache: Mutex<HashMap<String, Vec<f32>>>,
}

impl ZeroShotRecognizer {
    /// A recognizer with Binary-TOG's settings (pad 256, scale 100, batches of 32)
    /// and the OpenAI processor at the model's input size.
    pub fn new(model: ClipModel, tokenizer: ClipTokenizer) -> Self {
        let processor = ClipImageProcessor::new(model.config().vision_config.image_size);
        Self {
            model,
            tokenizer,
            processor,
            pad_size: 256,
            batch_size: 32,
            logit_scale: 100.0,
            text_cache: Mutex::new(HashMap::new()),
        }
    }

    /// The underlying model.
    pub fn model(&self) -> &ClipModel {
        &self.model
    }

    /// L2-normalized text features of `description`, computed once per distinct text.
    pub fn text_features(&self, description: &str) -> Result<Vec<f32>> {
        if let Some(f) = self.cache().get(description) {
            return Ok(f.clone());
        }
        let ids = self.tokenizer.encode(description)?;
        let f = self.model.text_features_from_ids(&ids, 1, ids.len())?;
        let f = normalized(f.flatten_all()?.to_vec1::<f32>()?);
        self.cache().insert(description.to_string(), f.clone());
        Ok(f)
    }

    /// Number of cached descriptions.
    pub fn cached_descriptions(&self) -> usize {
        self.cache().len()
    }

    fn cache(&self) -> std::sync::MutexGuard<'_, HashMap<String, Vec<f32>>> {
        // A panic elsewhere cannot leave the map half-written: recover it.
        self.text_cache.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// L2-normalized image features of already padded crops, in batches.
    pub fn image_features(&self, crops: &[RgbImage]) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(crops.len());
        for chunk in crops.chunks(self.batch_size.max(1)) {
            let pixels = self.processor.preprocess(chunk)?;
            let f = self.model.get_image_features(&pixels)?.to_vec2::<f32>()?;
            out.extend(f.into_iter().map(normalized));
        }
        Ok(out)
    }

    /// Scores padded segment crops (see [`mask_crop_pad`]) against `description`.
    pub fn score(&self, crops: &[RgbImage], description: &str) -> Result<Scores> {
        let images = self.image_features(crops)?;
        self.score_features(&images, description)
    }

    /// Scores already computed (normalized) image features against `description`;
    /// lets a caller encode a scene's segments once and query many descriptions.
    pub fn score_features(&self, images: &[Vec<f32>], description: &str) -> Result<Scores> {
        let text = self.text_features(description)?;
        if let Some(bad) = images.iter().find(|i| i.len() != text.len()) {
            return Err(ClipError::Input(format!(
                "image feature of width {} vs text width {}",
                bad.len(),
                text.len()
            )));
        }
        let cosine: Vec<f32> = images
            .iter()
            .map(|i| i.iter().zip(&text).map(|(a, b)| a * b).sum())
            .collect();
        let logits: Vec<f32> = cosine.iter().map(|c| c * self.logit_scale).collect();
        let max = logits.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let exp: Vec<f32> = logits.iter().map(|v| (v - max).exp()).collect();
        let z: f32 = exp.iter().sum();
        let scores: Vec<f32> = exp.iter().map(|e| e / z).collect();
        let best =
            scores
                .iter()
                .enumerate()
                .fold(None, |b: Option<(usize, f32)>, (i, &s)| match b {
                    Some((_, bs)) if bs >= s => b,
                    _ => Some((i, s)),
                });
        Ok(Scores {
            scores,
            cosine,
            best: best.map(|(i, _)| i),
        })
    }

    /// Masks, crops and pads each `(mask, box)` segment of `scene`, then [`Self::score`]s them.
    pub fn score_segments(
        &self,
        scene: &RgbImage,
        segments: &[(&[bool], [i64; 4])],
        description: &str,
    ) -> Result<Scores> {
        let crops: Vec<RgbImage> = segments
            .iter()
            .map(|(m, b)| mask_crop_pad(scene, m, *b, self.pad_size))
            .collect::<Result<_>>()?;
        self.score(&crops, description)
    }
}

fn normalized(v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        v.into_iter().map(|x| x / n).collect()
    } else {
        v
    }
}
