//! Errors of tog-clip.

use std::path::PathBuf;

/// What can go wrong while loading or running CLIP.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClipError {
    /// A tensor operation or weight lookup failed (the source, candle's error, names the tensor).
    #[error("CLIP model")]
    Model(#[from] candle_core::Error),
    /// A configuration file could not be read or parsed.
    #[error("CLIP config {path}: {message}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The tokenizer file could not be loaded or a text could not be encoded.
    #[error("CLIP tokenizer: {0}")]
    Tokenizer(String),
    /// An input had the wrong size or content.
    #[error("CLIP input: {0}")]
    Input(String),
}

/// Result alias of tog-clip.
pub type Result<T> = std::result::Result<T, ClipError>;
