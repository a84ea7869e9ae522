//! tog-weights: which checkpoint each model uses, where it is on disk, and
//! loading it with a report of what matched.
//!
//! - [`manifest`]: model id → hub repository, revision, files, format;
//! - [`resolve`]: finds the files in an explicit directory, then in the
//!   Hugging Face hub cache, and (feature `download`, on explicit request
//!   only) downloads them;
//! - [`keymap`]: ordered prefix rewrites of tensor names (`module.`, os_tog's
//!   `feature_extractor.model.N.`);
//! - [`pth`]: reads PyTorch zip checkpoints with every storage type (integer
//!   buffers included, which candle's pickle reader skips);
//! - [`load`]: builds a model from safetensors or PyTorch `.pth` files through a recording
//!   `VarBuilder` backend and returns a [`LoadReport`]; missing and mis-shaped
//!   tensors are errors that name every tensor and the files searched.
//!
//! Model crates never depend on this crate; the engine and CLI do.

#![warn(missing_docs)]

pub mod error;
pub mod keymap;
pub mod load;
pub mod manifest;
pub mod pth;
pub mod resolve;
pub mod sam_rename;

pub use error::{Result, WeightsError};
pub use keymap::KeyMap;
pub use load::{
    load_checkpoint, load_checkpoint_with, load_safetensors, load_tensors, read_checkpoint,
    safetensors_shapes, tensor_shapes, LoadReport, Mismatch,
};
pub use manifest::{entry, ModelEntry, WeightFormat, MANIFEST};
pub use pth::{pth_tensor_infos, read_pth, PthTensorInfo};
pub use resolve::{hub_cache_dir, ResolvedFiles, Resolver};
