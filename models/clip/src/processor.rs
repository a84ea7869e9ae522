//! OpenAI CLIP preprocessing on `image` buffers.
//!
//! The reference (`openai/CLIP` and transformers' PIL processor) resizes the
//! shorter side to 224 with Pillow's bicubic filter, centre-crops 224×224,
//! scales to `[0, 1]` and normalizes with CLIP's mean and std. Ours matches
//! that bit for bit up to the float normalization: the resize is
//! `tog_nn::resize::resize_bicubic_u8`, a port of Pillow's fixed-point path.

use crate::error::{ClipError, Result};
use candle_core::{Device, Tensor};
use image::RgbImage;
use tog_nn::resize::resize_bicubic_u8;

/// CLIP's per-channel mean.
pub const OPENAI_CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
/// CLIP's per-channel standard deviation.
pub const OPENAI_CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

/// Resize → centre crop → normalize, producing `(B, 3, size, size)` tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipImageProcessor {
    /// Target short side and crop side (224 for ViT-B/32).
    pub size: usize,
    /// Per-channel mean.
    pub mean: [f32; 3],
    /// Per-channel standard deviation.
    pub std: [f32; 3],
}

impl Default for ClipImageProcessor {
    fn default() -> Self {
        Self::new(224)
    }
}

impl ClipImageProcessor {
    /// The OpenAI processor for a model with `size × size` input.
    pub fn new(size: usize) -> Self {
        Self {
            size,
            mean: OPENAI_CLIP_MEAN,
            std: OPENAI_CLIP_STD,
        }
    }

    /// Short side to `size` (long side truncated as torchvision does), then the centre
    /// `size × size` crop (offsets rounded half-to-even as Python's `round`). 8-bit result.
    pub fn resize_and_crop(&self, img: &RgbImage) -> Result<RgbImage> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 || self.size == 0 {
            return Err(ClipError::Input(format!(
                "cannot preprocess a {w}x{h} image to {}",
                self.size
            )));
        }
        let s = self.size;
        let (nw, nh) = if w <= h {
            (s, (s as f64 * h as f64 / w as f64) as usize)
        } else {
            ((s as f64 * w as f64 / h as f64) as usize, s)
        };
        let resized = if (nw, nh) == (w, h) {
            img.as_raw().clone()
        } else {
            resize_bicubic_u8(img.as_raw(), w, h, 3, nw, nh)?
        };
        let top = ((nh as f64 - s as f64) / 2.0).round_ties_even().max(0.0) as usize;
        let left = ((nw as f64 - s as f64) / 2.0).round_ties_even().max(0.0) as usize;
        let mut out = Vec::with_capacity(s * s * 3);
        for y in top..top + s {
            let row = &resized[(y * nw + left) * 3..(y * nw + left + s) * 3];
            out.extend_from_slice(row);
        }
        RgbImage::from_raw(s as u32, s as u32, out)
            .ok_or_else(|| ClipError::Input("crop buffer size".into()))
    }

    /// `(x / 255 - mean) / std`, channels first, appended to `out` (`3·size²` values).
    pub fn normalize_into(&self, crop: &RgbImage, out: &mut Vec<f32>) {
        let raw = crop.as_raw();
        for c in 0..3 {
            out.extend(
                raw.chunks_exact(3)
                    .map(|px| (f32::from(px[c]) / 255.0 - self.mean[c]) / self.std[c]),
            );
        }
    }

    /// Preprocesses a batch into a `(B, 3, size, size)` tensor.
    pub fn preprocess(&self, images: &[RgbImage]) -> Result<Tensor> {
        let mut data = Vec::with_capacity(images.len() * 3 * self.size * self.size);
        for img in images {
            let crop = self.resize_and_crop(img)?;
            self.normalize_into(&crop, &mut data);
        }
        Ok(Tensor::from_vec(
            data,
            (images.len(), 3, self.size, self.size),
            &Device::Cpu,
        )?)
    }
}
