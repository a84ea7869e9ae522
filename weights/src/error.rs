//! Errors of tog-weights.

use std::path::PathBuf;

/// What can go wrong while finding or loading weights.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WeightsError {
    /// The id is not in the manifest.
    #[error("unknown model id {id:?}; known ids: {known}")]
    UnknownModel {
        /// The requested id.
        id: String,
        /// Comma-separated ids of the manifest.
        known: String,
    },
    /// A file of a model was not found anywhere.
    #[error("{file} of {id} ({repo}) not found; looked in: {searched}. Pass --weights-dir with the file, or run `tog weights pull {id}`")]
    NotFound {
        /// Model id.
        id: String,
        /// Hub repository.
        repo: String,
        /// The missing file name.
        file: String,
        /// Places looked in, `; `-separated.
        searched: String,
    },
    /// A file could not be read or parsed.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// A tensor-name map (`FROM=TO,…`) could not be parsed.
    #[error("key map {spec:?}: {message}")]
    KeyMap {
        /// The map as given.
        spec: String,
        /// What is wrong.
        message: String,
    },
    /// Two checkpoint tensors end up under one name after renaming.
    #[error("{files}: tensors {first:?} and {second:?} are both read as {name:?} after renaming; fix the key map")]
    Collision {
        /// The checkpoint files.
        files: String,
        /// The shared name.
        name: String,
        /// One original name.
        first: String,
        /// The other.
        second: String,
    },
    /// Tensors the model needs are missing or have the wrong shape.
    #[error("{files}: {details}")]
    Incompatible {
        /// The checkpoint files, `, `-separated.
        files: String,
        /// One clause per missing or mis-shaped tensor.
        details: String,
    },
    /// Tensors the model uses hold NaN or infinite values: every output
    /// would be garbage (or silently empty), so the load is refused.
    #[error("{files}: {details}; the checkpoint is damaged or was saved from a diverged run: re-download it (`tog weights verify` checks the manifest's files) or re-export it")]
    NonFinite {
        /// The checkpoint files, `, `-separated.
        files: String,
        /// One clause per tensor with non-finite values.
        details: String,
    },
    /// Building the model failed for another reason.
    #[error("building the model from {files}")]
    Model {
        /// The checkpoint files.
        files: String,
        /// The model's error (candle's, or the model crate's own).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// Downloading failed (feature `download`).
    #[error("download of {file} from {repo}: {message}")]
    Download {
        /// Hub repository.
        repo: String,
        /// File name.
        file: String,
        /// What failed.
        message: String,
    },
}

/// Result alias of tog-weights.
pub type Result<T> = std::result::Result<T, WeightsError>;
