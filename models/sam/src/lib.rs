//! tog-sam: Segment Anything (ViT-B/L/H) on candle, exact with Meta's
//! `segment-anything` and faster on CPU.
//!
//! - [`config`]: presets `SamConfig::vit_b/vit_l/vit_h`;
//! - [`sam::Sam`]: the networks ([`image_encoder`], [`prompt_encoder`], [`mask_decoder`]);
//! - [`processor`]: `ResizeLongestSide` (Pillow-exact bilinear), normalisation, padding,
//!   coordinate maps and logit upsampling;
//! - [`predictor::SamPredictor`]: caches the image embedding, decodes point, box and
//!   low-res mask prompts;
//! - [`amg`]: `SamAutomaticMaskGenerator` with all its parameters;
//!
//! All tensors are f32 on the CPU.

#![warn(missing_docs)]

pub mod amg;
pub mod config;
mod cross_attention;
pub mod error;
mod fastmath;
pub mod image_encoder;
mod layers;
pub mod mask_decoder;
pub mod predictor;
pub mod processor;
pub mod prompt_encoder;
pub mod sam;
mod transformer;
mod upscale;

pub use amg::{
    AmgConfig, GenerateStats, MaskRecord, OutputMode, SamAutomaticMaskGenerator, Segmentation,
};
pub use config::{EncoderConfig, SamConfig};
pub use error::{Result, SamError};
pub use predictor::{ImageEmbedding, Prediction, Prompt, SamPredictor};
pub use processor::RgbImage;
pub use prompt_encoder::PointLabel;
pub use sam::Sam;
