//! Error type of the evaluator.

use std::path::PathBuf;

/// Everything the evaluator can fail on. Each variant names the file and,
/// where there is one, the record and field at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// A file could not be read or written.
    #[error("{path}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file is not valid JSON at all.
    #[error("{path}: not valid JSON: {message}")]
    Json {
        /// The file involved.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// An annotation file has a malformed or missing field.
    #[error("{path}: {record}: field `{field}`: {message}")]
    Annotation {
        /// The annotation file.
        path: PathBuf,
        /// The record, e.g. `annotations[3] (id 17, image_id 4)`.
        record: String,
        /// The field at fault, e.g. `grasps[2][4]`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A predictions file has a malformed record.
    #[error("{path}: line {line}{record}: field `{field}`: {message}")]
    Prediction {
        /// The predictions file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The trial it is about when known, e.g. ` (image 4, object hammer_04, task hitting)`.
        record: String,
        /// The field at fault.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// Bad input not tied to one file record (options, split directory).
    #[error("invalid input: {0}")]
    Input(String),
    /// A pipeline failed on a trial.
    #[error("pipeline {pipeline}: {trial}: {message}")]
    Pipeline {
        /// The pipeline's name.
        pipeline: String,
        /// The trial, e.g. `image 4, object hammer_04, task hitting`.
        trial: String,
        /// What went wrong.
        message: String,
    },
    /// A trial of a run failed, which stopped the run there (boxed: the
    /// details would make every `Result` of the crate large).
    #[error("{0}")]
    Trial(Box<TrialFailure>),
    /// Another process holds a run directory's lock.
    #[error(
        "{dir} is in use: another process (a `tog eval` or `tog eval merge` into it) holds its lock {lock}; wait until it ends, or give another --out"
    )]
    Busy {
        /// The run directory.
        dir: PathBuf,
        /// Its lock file.
        lock: PathBuf,
    },
    /// A kernel rejected its input.
    #[error(transparent)]
    Kernel(#[from] tog_kernels::KernelError),
    /// The engine rejected its input.
    #[error(transparent)]
    Engine(#[from] tog_engine::EngineError),
}

/// Where a run stopped and why: the scene and the trial, by name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrialFailure {
    /// The pipeline's name.
    pub pipeline: String,
    /// 1-based position of the trial in the run's trial list.
    pub position: usize,
    /// Trials in the run.
    pub total: usize,
    /// The scene's image file (relative to the split directory).
    pub scene: String,
    /// The scene's image id.
    pub image_id: i64,
    /// The target object.
    pub object: String,
    /// The target's annotation id.
    pub annotation_id: i64,
    /// The task.
    pub task: String,
    /// What went wrong.
    pub message: String,
}

impl std::fmt::Display for TrialFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} stopped at trial {} of {}: scene {} (image {}), object {} (annotation {}), task {}: {}",
            self.pipeline,
            self.position,
            self.total,
            self.scene,
            self.image_id,
            self.object,
            self.annotation_id,
            self.task,
            self.message
        )
    }
}

/// Result alias of the evaluator.
pub type Result<T> = std::result::Result<T, EvalError>;

impl EvalError {
    /// An I/O error about `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EvalError::Io {
            path: path.into(),
            source,
        }
    }
}
