//! The JSON protocol of `tog serve` (HTTP bodies and JSON Lines alike): a
//! [`Request`] names a scene (an image, or the id of a kept scene) and the
//! questions on it; the [`Response`] carries one [`Answer`] per question, or
//! an error with its [`ErrorKind`].

use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::answer::Answer;
use super::error::{Field, ServiceError};
use super::files::Want;
use super::input::{
    DepthSource, ImageSource, SceneInput, SegmentsSource, DEFAULT_DEPTH_SCALE, DEFAULT_DEPTH_WINDOW,
};
use super::scenes::SceneState;
use super::session::{PreparedScene, Question, Session};
use crate::pose::Intrinsics;

/// What a request asks for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Op {
    /// Answer the questions (on the request's image, or a kept scene).
    #[default]
    Predict,
    /// Prepare the request's image and keep it under `scene_id` (with a
    /// [`super::ScenePreparer`]: in the background, answered at once).
    Scene,
    /// Where the scene `scene_id` stands.
    SceneState,
}

/// One request: a scene (an image, or the id of a kept scene) and the
/// questions on it.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Request {
    /// What the request asks for (default `predict`).
    #[serde(default)]
    pub op: Op,
    /// Echoed in the response, to pair answers with requests.
    #[serde(default)]
    pub id: Value,
    /// Keeps the scene under this id (with an image), or asks about the scene
    /// kept under it (without one).
    pub scene_id: Option<String>,
    /// Path of the scene image (PNG or JPEG): a regular file, as the
    /// session's file policy allows.
    pub image: Option<PathBuf>,
    /// The scene image's PNG or JPEG bytes, base64 (standard alphabet, padded).
    pub image_base64: Option<String>,
    /// Given segments for this scene (a folder of PNG masks or a JSON of RLEs).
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
    /// The questions, answered in order (may be empty: prepares and keeps the scene).
    #[serde(default)]
    pub queries: Vec<Question>,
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
    /// `scene_id` without an image names no kept scene.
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

impl ServiceError {
    /// The kind a response reports this error as.
    pub fn kind(&self) -> ErrorKind {
        match self {
            ServiceError::UnknownObject { .. } => ErrorKind::UnknownObject,
            ServiceError::UnknownTask { .. } => ErrorKind::UnknownTask,
            ServiceError::UnknownScene { .. } => ErrorKind::UnknownScene,
            ServiceError::BadInput {
                field: Field::Image | Field::Depth,
                ..
            } => ErrorKind::BadImage,
            ServiceError::BadInput { .. } => ErrorKind::BadRequest,
            ServiceError::Stage { .. } => ErrorKind::Failed,
            ServiceError::ScenePreparation { source, .. } => source.kind(),
            ServiceError::Busy { .. } => ErrorKind::Busy,
            ServiceError::Panicked { .. } => ErrorKind::Failed,
        }
    }
}

/// An error response's body: its kind and a message naming the problem and the fix.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorBody {
    /// The kind.
    pub kind: ErrorKind,
    /// What is wrong and how to fix it.
    pub message: String,
}

impl ErrorBody {
    /// An error of `kind`.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        ErrorBody {
            kind,
            message: message.into(),
        }
    }
}

impl From<&ServiceError> for ErrorBody {
    fn from(e: &ServiceError) -> Self {
        ErrorBody::new(e.kind(), e.chain())
    }
}

/// The answer to a [`Request`].
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Response {
    /// A scene submitted, or asked about.
    Scene {
        /// The request's `id`.
        id: Value,
        /// The scene's id (the request's, or one the server chose).
        scene_id: String,
        /// Where it stands.
        state: SceneState,
        /// Why its preparation failed.
        #[serde(skip_serializing_if = "Option::is_none")]
        error: Option<ErrorBody>,
    },
    /// One answer per question, in order.
    Answers {
        /// The request's `id`.
        id: Value,
        /// The request's `scene_id`.
        scene_id: Option<String>,
        /// The answers.
        results: Vec<Answer>,
        /// Remarks for the server's log (e.g. given segments that were empty).
        #[serde(skip)]
        warnings: Vec<String>,
    },
    /// The request failed.
    Error {
        /// The request's `id` (null when it could not be read).
        id: Value,
        /// What went wrong.
        error: ErrorBody,
    },
}

impl Response {
    /// An error response to the request `id`.
    pub fn error(id: Value, error: ErrorBody) -> Self {
        Response::Error { id, error }
    }

    /// The error's kind, if it is one.
    pub fn error_kind(&self) -> Option<ErrorKind> {
        match self {
            Response::Error { error, .. } => Some(error.kind),
            _ => None,
        }
    }

    /// The HTTP status of the response: the error's, 202 for a scene still
    /// queued or being prepared, else 200.
    pub fn http_status(&self) -> u16 {
        match self {
            Response::Error { error, .. } => error.kind.http_status(),
            Response::Scene {
                state: SceneState::Queued | SceneState::Preparing,
                ..
            } => 202,
            _ => 200,
        }
    }

    /// The log remarks of an answered request.
    pub fn warnings(&self) -> &[String] {
        match self {
            Response::Answers { warnings, .. } => warnings,
            _ => &[],
        }
    }

    /// The response as JSON, keys in canonical (sorted) order.
    pub fn to_json(&self) -> Value {
        serde_json::to_value(self).unwrap_or_else(|e| {
            serde_json::json!({"id": Value::Null, "error": ErrorBody::new(
                ErrorKind::Failed,
                format!("internal error: the response could not be serialised ({e})"),
            )})
        })
    }
}

fn bad(field: Field, m: impl Into<String>) -> ServiceError {
    ServiceError::bad(field, m)
}

impl Request {
    /// Parses a request from JSON bytes; the error is the response to send.
    pub fn parse(body: &[u8]) -> Result<Request, Response> {
        serde_json::from_slice(body).map_err(|e| {
            let id = serde_json::from_slice::<Value>(body)
                .ok()
                .and_then(|v| v.get("id").cloned())
                .unwrap_or(Value::Null);
            Response::error(
                id,
                ErrorBody::new(
                    ErrorKind::BadRequest,
                    format!("not a request ({e}); expected JSON with `image`, `image_base64` or `scene_id` and `queries: [{{object, task}}]`"),
                ),
            )
        })
    }

    /// `{"op": "scene_state", "scene_id": id}`.
    pub fn scene_state(id: impl Into<String>) -> Request {
        Request {
            op: Op::SceneState,
            scene_id: Some(id.into()),
            ..Request::default()
        }
    }
}

/// `f()`, with a panic (a bug in a stage) answered as a `failed` response,
/// so a server goes on.
pub(super) fn guarded(f: impl FnOnce() -> Response) -> Response {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Response::error(
            Value::Null,
            ErrorBody::new(
                ErrorKind::Failed,
                "internal error: a stage panicked on this request (a bug: please report it with the request)",
            ),
        )
    })
}

impl Session {
    /// The response to the request `body` (JSON bytes). A panic in a stage (a
    /// bug) becomes a `failed` response, so a server goes on.
    pub fn respond(&self, body: &[u8]) -> Response {
        guarded(|| match Request::parse(body) {
            Ok(req) => self.handle(req),
            Err(r) => r,
        })
    }

    /// The response to `req`. `op: "scene"` prepares the scene here and now
    /// (a [`super::ScenePreparer`] does it in the background instead).
    pub fn handle(&self, req: Request) -> Response {
        let result = match req.op {
            Op::Predict => self
                .answer(&req)
                .map(|(results, warnings)| Response::Answers {
                    id: req.id.clone(),
                    scene_id: req.scene_id.clone(),
                    results,
                    warnings,
                }),
            Op::Scene => self.scene_request(&req).and_then(|(id, input)| {
                let scene = self.prepare(input)?;
                self.keep_scene(id.clone(), Arc::new(scene));
                Ok(Response::Scene {
                    id: req.id.clone(),
                    scene_id: id,
                    state: SceneState::Ready,
                    error: None,
                })
            }),
            Op::SceneState => self.state_response(&req),
        };
        result.unwrap_or_else(|e| Response::error(req.id, ErrorBody::from(&e)))
    }

    /// `op: "scene_state"`: where the request's `scene_id` stands.
    fn state_response(&self, req: &Request) -> Result<Response, ServiceError> {
        let Some(id) = &req.scene_id else {
            return Err(bad(
                Field::Request,
                "scene_state needs the `scene_id` to report on",
            ));
        };
        let (state, error) = self
            .scene_state(id)
            .ok_or_else(|| ServiceError::UnknownScene {
                id: id.clone(),
                capacity: self.scene_capacity(),
            })?;
        Ok(Response::Scene {
            id: req.id.clone(),
            scene_id: id.clone(),
            state,
            error: error.map(|e| ErrorBody::from(&*e)),
        })
    }

    /// `op: "scene"`: the scene's id (the request's, or a new `scene-N`)
    /// and input, checked (paths included) before anything is read.
    pub(super) fn scene_request(
        &self,
        req: &Request,
    ) -> Result<(String, SceneInput), ServiceError> {
        if !req.queries.is_empty() {
            return Err(bad(
                Field::Request,
                "a scene request carries no questions: send them afterwards with `scene_id` (POST /predict, or op \"predict\")",
            ));
        }
        let Some(input) = self.scene_input(req)? else {
            return Err(bad(
                Field::Request,
                "a scene request needs the frame: `image` (a path) or `image_base64` (PNG/JPEG bytes)",
            ));
        };
        let id = req.scene_id.clone().unwrap_or_else(|| self.new_scene_id());
        Ok((id, input))
    }

    fn answer(&self, req: &Request) -> Result<(Vec<Answer>, Vec<String>), ServiceError> {
        for q in &req.queries {
            self.check(q)?;
        }
        let scene = self.request_scene(req)?;
        let mut warnings = Vec::new();
        if scene.given_segments() == Some(0) {
            warnings
                .push("the given segments hold no segment; the result will have no grasp".into());
        }
        let answers = req
            .queries
            .iter()
            .map(|q| self.ask(&scene, q))
            .collect::<Result<_, _>>()?;
        Ok((answers, warnings))
    }

    /// The request's scene input, its paths checked before any file is
    /// opened; `None` when it names no image.
    fn scene_input(&self, req: &Request) -> Result<Option<SceneInput>, ServiceError> {
        for (field, path) in [(Field::Image, &req.image), (Field::Depth, &req.depth)] {
            if let Some(p) = path {
                self.files()
                    .check(field.name(), p, Want::File)
                    .map_err(|m| bad(field, m))?;
            }
        }
        if let Some(p) = &req.segments {
            self.files()
                .check(Field::Segments.name(), p, Want::FileOrFolder)
                .map_err(|m| bad(Field::Segments, m))?;
        }
        let Some(image) = image_source("image", &req.image, &req.image_base64)? else {
            if req.depth.is_some() || req.depth_base64.is_some() || req.segments.is_some() {
                return Err(bad(
                    Field::Request,
                    "depth and segments come with the scene's image: send them with `image` or `image_base64`",
                ));
            }
            return Ok(None);
        };
        let mut input = SceneInput::new(image);
        input.segments = req.segments.clone().map(SegmentsSource::Path);
        if let Some(depth) = image_source("depth", &req.depth, &req.depth_base64)? {
            let Some(k) = req.intrinsics else {
                return Err(bad(
                    Field::Request,
                    "depth needs `intrinsics`: {\"fx\", \"fy\", \"ppx\", \"ppy\"} of the colour camera",
                ));
            };
            input.depth = Some(DepthSource {
                image: depth,
                intrinsics: k,
                scale: req.depth_scale.unwrap_or(DEFAULT_DEPTH_SCALE),
                base_from_camera: req.base_from_camera,
                window: req.depth_window.unwrap_or(DEFAULT_DEPTH_WINDOW),
            });
        }
        Ok(Some(input))
    }

    /// The request's scene: prepared from its image (and kept under its
    /// `scene_id`), or the scene kept under its `scene_id` (waited for while
    /// it is prepared in the background).
    fn request_scene(&self, req: &Request) -> Result<Arc<PreparedScene>, ServiceError> {
        let Some(input) = self.scene_input(req)? else {
            let Some(id) = &req.scene_id else {
                return Err(bad(
                    Field::Request,
                    "no scene: give `image` (a path), `image_base64` (PNG/JPEG bytes) or the `scene_id` of a cached scene",
                ));
            };
            return self.scene(id);
        };
        let scene = Arc::new(self.prepare(input)?);
        if let Some(id) = &req.scene_id {
            self.keep_scene(id.clone(), scene.clone());
        }
        Ok(scene)
    }
}

/// The image of `what` (a path or base64), if the request has one.
fn image_source(
    what: &str,
    path: &Option<PathBuf>,
    base64: &Option<String>,
) -> Result<Option<ImageSource>, ServiceError> {
    match (path, base64) {
        (Some(_), Some(_)) => Err(bad(
            Field::Request,
            format!("give {what} or {what}_base64, not both"),
        )),
        (Some(p), None) => Ok(Some(ImageSource::Path(p.clone()))),
        (None, Some(b)) => Ok(Some(ImageSource::Base64(b.clone()))),
        (None, None) => Ok(None),
    }
}
