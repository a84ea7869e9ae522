//! Error type of the engine.
//!
//! Each error's `Display` says what failed at its own level and leaves the
//! cause to [`std::error::Error::source`], so a chain printed link by link
//! (anyhow's `{err:#}`, or [`Report`]) names every cause once.

use std::path::PathBuf;

/// The error a stage's model or algorithm failed with, kept typed behind
/// [`EngineError::Stage`] (downcast it to the model crate's error).
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything the engine can fail on, split by concern.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// A file could not be read or written (the source is the OS error).
    #[error("{path}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file is malformed or misses a field.
    #[error("{path}: {message}")]
    Format {
        /// The file involved.
        path: PathBuf,
        /// What is wrong and where (record, field).
        message: String,
    },
    /// An image or mask could not be decoded or has the wrong size.
    #[error("{path}: {message}")]
    Image {
        /// The file involved.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Bad input that is not tied to one file (a task name, an object key, a size).
    #[error("invalid input: {0}")]
    Input(String),
    /// A stage (network or algorithm) failed; the source is the model
    /// crate's error (or, for a check of the stage's output, its message).
    #[error("stage {stage}")]
    Stage {
        /// The stage's name.
        stage: String,
        /// Why it failed.
        #[source]
        source: BoxError,
    },
    /// A stage's model could not be loaded (the source says why).
    #[error("loading {what}")]
    Load {
        /// The model and where its weights were looked for.
        what: String,
        /// Why it failed.
        #[source]
        source: Box<EngineError>,
    },
    /// No valid (non-zero) depth around a pixel.
    #[error("no valid depth in the {window}x{window} window at pixel ({x}, {y}); move the grasp or fill depth holes")]
    MissingDepth {
        /// Column of the window centre.
        x: usize,
        /// Row of the window centre.
        y: usize,
        /// Side of the window searched.
        window: usize,
    },
    /// A kernel rejected its input.
    #[error(transparent)]
    Kernel(#[from] tog_kernels::KernelError),
}

/// Result alias of the engine.
pub type Result<T> = std::result::Result<T, EngineError>;

impl EngineError {
    /// An I/O error about `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EngineError::Io {
            path: path.into(),
            source,
        }
    }
    /// The stage `stage` failed with `source`: a model crate's error, kept
    /// typed as the error's source, or a message (a `String` or `&str`) for
    /// a failure that is no other error's (a poisoned lock, an output that
    /// breaks the stage contract).
    pub fn stage(stage: impl Into<String>, source: impl Into<BoxError>) -> Self {
        EngineError::Stage {
            stage: stage.into(),
            source: source.into(),
        }
    }
    /// This error and its causes, each once, joined by `: ` (as anyhow's `{err:#}`).
    pub fn report(&self) -> Report<'_> {
        Report(self)
    }
    /// Wraps `source` as the failure to load `what`.
    pub fn load(what: impl Into<String>, source: EngineError) -> Self {
        EngineError::Load {
            what: what.into(),
            source: Box::new(source),
        }
    }
    /// A format error about `path`.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        EngineError::Format {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Displays an error and each of its [`std::error::Error::source`]s once,
/// joined by `: ` (what anyhow prints for `{err:#}`), for front ends that
/// print a library error without anyhow (a serve response, an eval report).
#[derive(Debug, Clone, Copy)]
pub struct Report<'a>(pub &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for Report<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut cause = self.0.source();
        while let Some(c) = cause {
            write!(f, ": {c}")?;
            cause = c.source();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn a_missing_file_names_its_path_once_and_its_os_error_once() {
        let io = std::io::Error::from(std::io::ErrorKind::NotFound);
        let os = io.to_string();
        let e = EngineError::io("/nowhere/kb.json", io);
        assert_eq!(e.to_string(), "/nowhere/kb.json");
        let shown = e.report().to_string();
        assert_eq!(shown, format!("/nowhere/kb.json: {os}"));
        assert_eq!(shown.matches("kb.json").count(), 1, "{shown}");
        assert_eq!(shown.matches(os.as_str()).count(), 1, "{shown}");
    }

    #[test]
    fn a_stage_error_keeps_the_model_error_as_its_source() {
        #[derive(Debug, thiserror::Error)]
        #[error("tensor `w` missing")]
        struct ModelError;
        let e = EngineError::stage("s2anet", ModelError);
        assert_eq!(e.to_string(), "stage s2anet");
        let source = e.source().expect("a source");
        assert!(source.downcast_ref::<ModelError>().is_some(), "{source:?}");
        assert_eq!(e.report().to_string(), "stage s2anet: tensor `w` missing");
        let loading = EngineError::load("S²A-Net", e);
        assert_eq!(
            loading.report().to_string(),
            "loading S²A-Net: stage s2anet: tensor `w` missing"
        );
        let msg = EngineError::stage("fixed", "mask (1, 1) does not fit");
        assert_eq!(
            msg.report().to_string(),
            "stage fixed: mask (1, 1) does not fit"
        );
    }
}
