//! What the HTTP connection threads answer without the prediction worker:
//! `GET /health` from counters the worker keeps up to date, and `GET
//! /version` from a description of the framework taken at start.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use serde_json::{json, Value};
use tog_engine::framework::Framework;
use tog_engine::service::ScenePreparer;

/// The prediction worker's state, as `/health` reports it.
#[derive(Debug, Default)]
pub struct State {
    /// Whether a prediction is running.
    pub busy: AtomicBool,
    /// Predictions waiting for the worker.
    pub queued: AtomicUsize,
}

impl State {
    /// The `GET /health` body.
    pub fn health(&self, preparer: &ScenePreparer) -> Value {
        json!({
            "status": "ok",
            "cached_scenes": preparer.session().cached_scenes(),
            "busy": self.busy.load(Ordering::SeqCst),
            "queued": self.queued.load(Ordering::SeqCst),
            "preparing": preparer.preparing(),
            "scenes_waiting": preparer.session().pending_scenes(),
        })
    }
}

/// `GET /version`: tog's version, the framework, its stages and its weights
/// files with their sizes and SHA-256 (computed on the first call, by the
/// connection thread that asks, not by the prediction worker).
#[derive(Debug)]
pub struct VersionInfo {
    head: Value,
    weights: Vec<(String, Vec<PathBuf>)>,
    done: Mutex<Option<Value>>,
}

impl VersionInfo {
    /// The description of `framework`.
    pub fn new(framework: &Framework) -> Self {
        VersionInfo {
            head: json!({
                "tog": env!("CARGO_PKG_VERSION"),
                "framework": framework.name(),
                "stages": framework.stages(),
            }),
            weights: framework
                .weights()
                .iter()
                .map(|w| (w.id.clone(), w.files.clone()))
                .collect(),
            done: Mutex::new(None),
        }
    }

    /// The `GET /version` body.
    pub fn get(&self) -> Value {
        let mut done = self.done.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(v) = &*done {
            return v.clone();
        }
        let weights: Vec<Value> = self
            .weights
            .iter()
            .map(|(id, files)| {
                let files: Vec<Value> = files
                    .iter()
                    .map(|f| match crate::commands::weights::file_digest(f) {
                        Ok((bytes, sha256)) => json!({"path": f, "bytes": bytes, "sha256": sha256}),
                        Err(e) => json!({"path": f, "error": format!("{e:#}")}),
                    })
                    .collect();
                json!({"id": id, "files": files})
            })
            .collect();
        let mut v = self.head.clone();
        if let Some(o) = v.as_object_mut() {
            o.insert("weights".into(), Value::Array(weights));
        }
        *done = Some(v.clone());
        v
    }
}
