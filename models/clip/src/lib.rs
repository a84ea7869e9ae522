//! tog-clip: CLIP ViT-B/32 for zero-shot recognition of segmented objects.
//!
//! - [`config`]: [`ClipConfig`] with the `vit_base_patch32()` preset and a
//!   reader for transformers' `config.json`;
//! - [`model`]: vision and text towers, projections and logit scale
//!   ([`ClipModel`]), with transformers' checkpoint key names;
//! - [`processor`]: OpenAI preprocessing (Pillow-exact bicubic short-side
//!   resize, centre crop, mean/std) on `image` buffers;
//! - [`tokenizer`]: the CLIP byte-level BPE tokenizer (hub `tokenizer.json`),
//!   truncated to 77 tokens;
//! - [`recognizer`]: [`ZeroShotRecognizer`], scoring masked, cropped and padded
//!   segments against an object description.
//!
//! candle-transformers ships a CLIP too; we do not use it because it invents
//! random values for a missing `class_embedding` / `logit_scale`, and because
//! its op-by-op CPU forward is 2.5–3× slower than PyTorch. The towers here run
//! on `tog_nn::dense` (fused QKV, bias-fused GEMM, slice-level attention).

#![warn(missing_docs)]

pub mod config;
pub mod error;
pub mod model;
pub mod processor;
pub mod recognizer;
pub mod tokenizer;

pub use config::{ClipConfig, ClipTextConfig, ClipVisionConfig};
pub use error::{ClipError, Result};
pub use model::ClipModel;
pub use processor::ClipImageProcessor;
pub use recognizer::{mask_crop_pad, Scores, ZeroShotRecognizer};
pub use tokenizer::ClipTokenizer;
