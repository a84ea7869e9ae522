//! tog-sam: Segment Anything (ViT-B/L/H) on candle, exact with Meta's
//! `segment-anything` and faster on CPU.
//!
//! - [`config`]: presets `SamConfig::vit_b/vit_l/vit_h`;
//! - [`sam::Sam`]: the networks ([`image_encoder`], [`prompt_encoder`], [`mask_decoder`]);
//! - [`processor`]: `ResizeLongestSide` (Pillow-exact bilinear), normalization, padding,
//!   coordinate maps and logit upsampling;
//! - [`predictor::SamPredictor`]: caches the image embedding, decodes point, box and
//!   low-res mask prompts;
//! - [`amg`]: `SamAutomaticMaskGenerator` with all its parameters;
//! - [`taps`]: the intermediate outputs `tog parity` compares with segment-anything's;
//!
//! All tensors are f32 on the CPU. What the reference computes, and where
//! tog departs from candle's SAM, is in `docs/reference.md` ("SAM").
//!
//! Upstream reference (segment-anything at a pinned commit; the parity
//! fixtures come from the `segment-anything==1.0` package):
//! - networks: [`modeling/image_encoder.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/modeling/image_encoder.py),
//!   [`modeling/prompt_encoder.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/modeling/prompt_encoder.py),
//!   [`modeling/mask_decoder.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/modeling/mask_decoder.py),
//!   [`modeling/transformer.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/modeling/transformer.py);
//! - [`predictor.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/predictor.py),
//!   [`utils/transforms.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/utils/transforms.py) (`ResizeLongestSide`);
//! - [`automatic_mask_generator.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/automatic_mask_generator.py) and
//!   [`utils/amg.py`](https://github.com/facebookresearch/segment-anything/blob/dca509fe793f601edb92606367a655c15ac00fdf/segment_anything/utils/amg.py).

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
pub mod taps;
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
