//! The service's errors: typed, so a transport maps them to its own codes
//! (HTTP statuses, exit codes) by variant, never by reading messages.

use std::fmt;

use crate::error::EngineError;

/// Which part of the input a [`ServiceError::BadInput`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Field {
    /// The scene image (path, bytes or base64).
    Image,
    /// The aligned depth image.
    Depth,
    /// The given segments (mask folder, PNG list, RLE JSON).
    Segments,
    /// The colour intrinsics.
    Intrinsics,
    /// The base ← camera transform.
    BaseFromCamera,
    /// The folder request paths are confined to.
    DataRoot,
    /// The request as a whole (its JSON, or fields that do not go together).
    Request,
}

impl Field {
    /// The field's name in a request.
    pub fn name(self) -> &'static str {
        match self {
            Field::Image => "image",
            Field::Depth => "depth",
            Field::Segments => "segments",
            Field::Intrinsics => "intrinsics",
            Field::BaseFromCamera => "base_from_camera",
            Field::DataRoot => "data_root",
            Field::Request => "request",
        }
    }
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a service call can fail on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The object of a question is not in the knowledge base.
    #[error("{message}")]
    UnknownObject {
        /// The key asked for.
        object: String,
        /// The knowledge base's answer (with some of the keys it has).
        message: String,
    },
    /// The task of a question is not in the task table.
    #[error("{message}")]
    UnknownTask {
        /// The task asked for.
        task: String,
        /// The task table's answer (with the tasks it has).
        message: String,
    },
    /// An input could not be read, decoded or does not fit the scene; the
    /// message names the input as the caller wrote it and the fix.
    #[error("{message}")]
    BadInput {
        /// The input concerned.
        field: Field,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A scene id names no prepared scene of the session.
    #[error("no cached scene {id:?} (never sent, or evicted: the cache keeps the last {capacity} scenes); send its image again")]
    UnknownScene {
        /// The id asked for.
        id: String,
        /// How many scenes the session keeps.
        capacity: usize,
    },
    /// The background preparation of the scene `id` failed (`source` is why).
    #[error("the scene {id:?} could not be prepared")]
    ScenePreparation {
        /// The scene id.
        id: String,
        /// The preparation's error.
        #[source]
        source: std::sync::Arc<ServiceError>,
    },
    /// Too many scenes are waiting to be prepared.
    #[error("{pending} scenes are already waiting to be prepared; submit this one when one of them is ready (GET /scene/ID says)")]
    Busy {
        /// How many are waiting.
        pending: usize,
    },
    /// A stage panicked (a bug): the server goes on.
    #[error(
        "internal error: a stage panicked while {step} (a bug: please report it with the request)"
    )]
    Panicked {
        /// What was being done.
        step: String,
    },
    /// A stage failed; `step` says on what (the scene, or which question).
    #[error("{step}")]
    Stage {
        /// "processing the scene …" or "grasping "mug" for "pour"".
        step: String,
        /// The stage's error.
        #[source]
        source: EngineError,
    },
}

/// The message of a lookup error (`EngineError::Input`'s text without its
/// "invalid input" prefix; any other error's whole chain).
pub(super) fn lookup_message(e: &EngineError) -> String {
    match e {
        EngineError::Input(m) => m.clone(),
        e => e.report().to_string(),
    }
}

impl ServiceError {
    /// A [`ServiceError::BadInput`] about `field`.
    pub fn bad(field: Field, message: impl Into<String>) -> Self {
        ServiceError::BadInput {
            field,
            message: message.into(),
        }
    }

    /// The error and its causes, outermost first, joined by `": "` (what
    /// `{:#}` of an `anyhow::Error` shows): each cause once.
    pub fn chain(&self) -> String {
        crate::error::Report(self).to_string()
    }
}
