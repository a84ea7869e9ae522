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
//! - [`taps`]: [`parity_taps`], every stage transformers exposes, for `tog parity clip`;
//! - [`recognizer`]: [`ZeroShotRecognizer`], scoring masked, cropped and padded
//!   segments against an object description.
//!
//! candle-transformers ships a CLIP too; we do not use it because it invents
//! random values for a missing `class_embedding` / `logit_scale`, and because
//! its op-by-op CPU forward is 2.5–3× slower than PyTorch. The towers here run
//! on `tog_nn::dense` (fused QKV, bias-fused GEMM, slice-level attention).
//!
//! Upstream reference (each file at the commit it is pinned to; the parity
//! fixtures come from the `transformers` version in
//! `tools/parity/requirements.txt`):
//! - the towers and key names: transformers'
//!   [`models/clip/modeling_clip.py`](https://github.com/huggingface/transformers/blob/679021a6b0ded09d623a96e2bd2f822c5a548872/src/transformers/models/clip/modeling_clip.py);
//! - the tokenizer: transformers'
//!   [`models/clip/tokenization_clip.py`](https://github.com/huggingface/transformers/blob/dc78c950801754520209ec58ec35b1d765601eda/src/transformers/models/clip/tokenization_clip.py);
//! - the preprocessing: OpenAI's [`clip/clip.py`](https://github.com/openai/CLIP/blob/d05afc436d78f1c48dc0dbf8e5980a9d471f35f6/clip/clip.py)
//!   (`_transform`) and transformers'
//!   [`image_processing_clip.py`](https://github.com/huggingface/transformers/blob/8f3e5ebe573f12bad1e1a7fce9e6589311f041ed/src/transformers/models/clip/image_processing_clip.py).

#![warn(missing_docs)]

pub mod config;
pub mod error;
pub mod model;
pub mod processor;
pub mod recognizer;
pub mod taps;
pub mod tokenizer;

pub use config::{ClipConfig, ClipTextConfig, ClipVisionConfig};
pub use error::{ClipError, Result};
pub use model::ClipModel;
pub use processor::ClipImageProcessor;
pub use recognizer::{mask_crop_pad, Scores, ZeroShotRecognizer};
pub use taps::parity_taps;
pub use tokenizer::ClipTokenizer;
