//! A `tog serve` request, and the typed errors a request can get.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use tog_engine::pose::Intrinsics;

/// One request: a scene (an image, or the id of a cached scene) and the
/// questions on it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Request {
    /// Echoed in the response, to pair answers with requests.
    #[serde(default)]
    pub id: Value,
    /// Caches the scene under this id (with an image), or queries the scene
    /// cached under it (without one).
    pub scene_id: Option<String>,
    /// Path of the scene image (PNG or JPEG) on the server's file system: a
    /// regular file (under `--data-root` when one is given).
    pub image: Option<PathBuf>,
    /// The scene image's PNG or JPEG bytes, base64 (standard alphabet, padded).
    pub image_base64: Option<String>,
    /// Precomputed segments for this scene (a directory of PNG masks or a JSON of RLEs).
    pub segments: Option<PathBuf>,
    /// Path of the aligned 16-bit depth PNG (needs `intrinsics`).
    pub depth: Option<PathBuf>,
    /// The aligned 16-bit depth PNG's bytes, base64.
    pub depth_base64: Option<String>,
    /// Colour intrinsics `{fx, fy, ppx, ppy}` (pixels).
    pub intrinsics: Option<Intrinsics>,
    /// Metres per depth unit (default 0.001).
    pub depth_scale: Option<f64>,
    /// Base ← camera 4×4 row-major transform.
    pub base_from_camera: Option<[[f64; 4]; 4]>,
    /// Side of the robust-depth window (default 5).
    pub depth_window: Option<usize>,
    /// The questions, answered in order (may be empty: prepares and caches the scene).
    #[serde(default)]
    pub queries: Vec<Query>,
}

/// One (object, task) question.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Query {
    /// Knowledge-base key of the object.
    pub object: String,
    /// Task name.
    pub task: String,
}

/// What kind of failure an error response reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// Not JSON, or not a request (a missing or unknown field, a wrong type).
    BadRequest,
    /// Over the request size limit (`--max-request-bytes`).
    TooLarge,
    /// The image or depth could not be read or decoded (bad path, bad base64, not PNG/JPEG).
    BadImage,
    /// `scene_id` without an image names no cached scene.
    UnknownScene,
    /// An object that is not in the knowledge base.
    UnknownObject,
    /// A task that is not in the task table.
    UnknownTask,
    /// A stage failed on this scene.
    Failed,
    /// An HTTP path the server does not have.
    NotFound,
    /// A method the HTTP path does not take (the `Allow` header says which does).
    MethodNotAllowed,
    /// The whole HTTP request did not arrive within `--read-timeout-secs`.
    Timeout,
    /// The server is stopping (SIGTERM / SIGINT): the request was not run.
    ShuttingDown,
    /// Too many open HTTP connections: try again later.
    Busy,
}

impl ErrorKind {
    /// The HTTP status of the error.
    pub fn http_status(self) -> u16 {
        match self {
            ErrorKind::BadRequest | ErrorKind::BadImage => 400,
            ErrorKind::TooLarge => 413,
            ErrorKind::UnknownScene | ErrorKind::NotFound => 404,
            ErrorKind::UnknownObject | ErrorKind::UnknownTask => 422,
            ErrorKind::Failed => 500,
            ErrorKind::MethodNotAllowed => 405,
            ErrorKind::Timeout => 408,
            ErrorKind::ShuttingDown | ErrorKind::Busy => 503,
        }
    }
}

/// A request's failure: its kind and a message naming the problem and the fix.
#[derive(Debug, Clone, Serialize)]
pub struct ServeError {
    /// The kind.
    pub kind: ErrorKind,
    /// What is wrong and how to fix it.
    pub message: String,
}

impl ServeError {
    /// An error of `kind`.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        ServeError {
            kind,
            message: message.into(),
        }
    }
}
