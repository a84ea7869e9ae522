//! Adapters from the model crates to the engine's stage traits.
//!
//! - [`SamSegmenter`]: tog-sam's automatic mask generator as a
//!   [`crate::stages::Segmenter`] (SSF is applied by the pipeline, not here);
//! - [`ClipRecognizer`]: tog-clip's zero-shot recogniser as a
//!   [`crate::stages::ObjectRecognizer`] (defined in
//!   [`crate::clip_recognizer`], re-exported here so every model adapter is
//!   found in one place).
//!
//! Both load their weights through [`tog_weights::Resolver`], which never
//! downloads: a missing file is an error that names it and the
//! `tog weights pull <id>` command that fetches it.

pub mod sam;

pub use crate::clip_recognizer::ClipRecognizer;
pub use sam::{sam_image, SamSegmenter, SAM_SEGMENTER_NAME};

/// Manifest id of the CLIP weights the [`ClipRecognizer`] loads.
pub const CLIP_WEIGHTS_ID: &str = "clip-vit-b32";
