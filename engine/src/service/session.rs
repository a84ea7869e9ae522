//! A built framework with the state a long-running caller keeps: the files
//! it may read, the segments every scene comes with (if any) and the last
//! few prepared scenes by id.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use super::answer::{pose_of, Answer};
use super::error::{lookup_message, ServiceError};
use super::files::PathPolicy;
use super::input::{read_segments, Depth, LoadedScene, SceneInput, SegmentsSource};
use super::scenes::{SceneBoard, SceneState};
use crate::framework::Framework;
use crate::kb::KnowledgeBase;
use crate::pipeline::Scene;

/// Prepared scenes a session keeps by id, by default.
pub const DEFAULT_CACHED_SCENES: usize = 8;

/// One (object, task) question.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Question {
    /// Knowledge-base key of the object.
    pub object: String,
    /// Task name.
    pub task: String,
}

impl Question {
    /// "Grasp `object` for `task`".
    pub fn new(object: impl Into<String>, task: impl Into<String>) -> Self {
        Question {
            object: object.into(),
            task: task.into(),
        }
    }
}

/// Checks that `q`'s object is in `kb` and its task in `kb`'s task table,
/// so a bad question fails before any scene work (or any model is loaded).
pub fn check_question(kb: &KnowledgeBase, q: &Question) -> Result<(), ServiceError> {
    kb.entry(&q.object)
        .map_err(|e| ServiceError::UnknownObject {
            object: q.object.clone(),
            message: lookup_message(&e),
        })?;
    kb.tasks()
        .rule(&q.task)
        .map_err(|e| ServiceError::UnknownTask {
            task: q.task.clone(),
            message: lookup_message(&e),
        })?;
    Ok(())
}

/// A scene after the work every question on it shares.
#[derive(Debug)]
pub struct PreparedScene {
    scene: Scene,
    depth: Option<Depth>,
    image_path: Option<PathBuf>,
    given_segments: Option<usize>,
}

impl PreparedScene {
    /// The pipeline's scene (segments, SSF, recognition features).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    /// The depth that came with it.
    pub fn depth(&self) -> Option<&Depth> {
        self.depth.as_ref()
    }
    /// The image's path, when it came from a file.
    pub fn image_path(&self) -> Option<&std::path::Path> {
        self.image_path.as_deref()
    }
    /// How many segments came with the scene (`None`: a segmenter ran).
    pub fn given_segments(&self) -> Option<usize> {
        self.given_segments
    }
}

/// A framework answering questions on scenes: what `tog predict`, `tog
/// serve` and an embedding program share.
#[derive(Debug)]
pub struct Session {
    framework: Framework,
    files: PathPolicy,
    default_segments: Option<SegmentsSource>,
    scenes: SceneBoard,
    /// Scenes submitted without an id so far.
    unnamed: AtomicU64,
}

impl Session {
    /// A session on `framework`: any regular file may be read, no default
    /// segments, the last [`DEFAULT_CACHED_SCENES`] scenes kept by id.
    pub fn new(framework: Framework) -> Self {
        Session {
            framework,
            files: PathPolicy::default(),
            default_segments: None,
            scenes: SceneBoard::new(DEFAULT_CACHED_SCENES),
            unnamed: AtomicU64::new(0),
        }
    }

    /// Reads the files of scene inputs as `files` allows.
    pub fn with_files(mut self, files: PathPolicy) -> Self {
        self.files = files;
        self
    }

    /// The segments of every scene that comes without its own (read
    /// wherever the process can, not under [`Self::with_files`]' policy:
    /// they are the session owner's, not a request's).
    pub fn with_default_segments(mut self, segments: Option<SegmentsSource>) -> Self {
        self.default_segments = segments;
        self
    }

    /// Keeps the last `n` prepared scenes by id (0: none).
    pub fn with_cached_scenes(mut self, n: usize) -> Self {
        self.scenes = SceneBoard::new(n);
        self
    }

    /// The framework.
    pub fn framework(&self) -> &Framework {
        &self.framework
    }

    /// The file policy scene inputs are read under.
    pub fn files(&self) -> &PathPolicy {
        &self.files
    }

    /// Checks `q` against the knowledge base ([`check_question`]).
    pub fn check(&self, q: &Question) -> Result<(), ServiceError> {
        check_question(self.framework.kb(), q)
    }

    /// Reads `input` (with the default segments when it has none) and does
    /// the scene work.
    pub fn prepare(&self, input: SceneInput) -> Result<PreparedScene, ServiceError> {
        let own_segments = input.segments.is_some();
        let mut loaded = input.load(&self.files)?;
        if let (false, Some(defaults)) = (own_segments, &self.default_segments) {
            // The session's own segments come from whoever built it (e.g.
            // `tog serve --segments`), not from a request: they are read
            // wherever the process can read, not under the request policy.
            let (w, h) = loaded.image.dimensions();
            loaded.segments = Some(read_segments(
                &PathPolicy::default(),
                defaults.clone(),
                w as usize,
                h as usize,
            )?);
        }
        self.prepare_loaded(loaded)
    }

    /// The scene work on an input already read ([`SceneInput::load`]).
    pub fn prepare_loaded(&self, loaded: LoadedScene) -> Result<PreparedScene, ServiceError> {
        let step = match &loaded.image_path {
            Some(p) => format!("processing the scene {}", p.display()),
            None => "processing the scene".to_string(),
        };
        let given_segments = loaded.segments.as_ref().map(Vec::len);
        let scene = match loaded.segments {
            Some(masks) => self.framework.prepare_with_masks(loaded.image, masks),
            None => self.framework.prepare(loaded.image),
        }
        .map_err(|source| ServiceError::Stage { step, source })?;
        Ok(PreparedScene {
            scene,
            depth: loaded.depth,
            image_path: loaded.image_path,
            given_segments,
        })
    }

    /// Answers `q` on `scene`: the record, with the pose when the scene has depth.
    pub fn ask(&self, scene: &PreparedScene, q: &Question) -> Result<Answer, ServiceError> {
        self.check(q)?;
        let trace = self
            .framework
            .query(&scene.scene, &q.object, &q.task)
            .map_err(|source| ServiceError::Stage {
                step: format!("grasping {:?} for {:?}", q.object, q.task),
                source,
            })?;
        let (pose, pose_error) = pose_of(&trace, scene.depth.as_ref());
        Ok(Answer {
            record: self.framework.record(&trace),
            image: scene.image_path.as_ref().map(|p| p.display().to_string()),
            pose,
            pose_error,
            trace_file: None,
            viz: Vec::new(),
            trace,
        })
    }

    /// Keeps `scene` under `id` (the least recently used beyond the capacity is evicted).
    pub fn keep_scene(&self, id: String, scene: Arc<PreparedScene>) {
        self.scenes.keep(id, scene);
    }

    /// The scene kept under `id`; one still queued or being prepared in the
    /// background ([`super::ScenePreparer`]) is waited for.
    pub fn scene(&self, id: &str) -> Result<Arc<PreparedScene>, ServiceError> {
        self.scenes.get(id)
    }

    /// Where the scene `id` stands (`None`: never submitted, or evicted),
    /// with the error of a failed preparation.
    pub fn scene_state(&self, id: &str) -> Option<(SceneState, Option<Arc<ServiceError>>)> {
        self.scenes.state(id)
    }

    /// How many prepared scenes are kept.
    pub fn cached_scenes(&self) -> usize {
        self.scenes.ready_len()
    }

    /// How many scenes are queued or being prepared in the background.
    pub fn pending_scenes(&self) -> usize {
        self.scenes.pending_len()
    }

    /// The most prepared scenes kept.
    pub fn scene_capacity(&self) -> usize {
        self.scenes.capacity()
    }

    /// An id for a scene submitted without one: `scene-1`, `scene-2`, …
    pub(super) fn new_scene_id(&self) -> String {
        format!("scene-{}", self.unnamed.fetch_add(1, Ordering::SeqCst) + 1)
    }

    pub(super) fn board(&self) -> &SceneBoard {
        &self.scenes
    }
}
