//! The scenes a session knows by id: prepared ones (the last few, least
//! recently used evicted), ones still queued or being prepared in the
//! background (a question on one waits for it), and the last few whose
//! preparation failed (a question on one gets that error).

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use serde::Serialize;

use super::cache::SceneCache;
use super::error::{Field, ServiceError};
use super::session::PreparedScene;

/// Where a scene submitted by id stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneState {
    /// Waiting for the scenes submitted before it.
    Queued,
    /// Being prepared.
    Preparing,
    /// Prepared: questions on it are answered at once.
    Ready,
    /// Its preparation failed (asking about it returns the error).
    Failed,
}

#[derive(Debug)]
struct Table {
    ready: SceneCache<PreparedScene>,
    pending: BTreeMap<String, SceneState>,
    failed: SceneCache<ServiceError>,
}

/// Scenes by id, shared by the threads of a session.
#[derive(Debug)]
pub(super) struct SceneBoard {
    table: Mutex<Table>,
    changed: Condvar,
}

impl SceneBoard {
    /// A board keeping `capacity` prepared (and as many failed) scenes.
    pub(super) fn new(capacity: usize) -> Self {
        SceneBoard {
            table: Mutex::new(Table {
                ready: SceneCache::new(capacity),
                pending: BTreeMap::new(),
                failed: SceneCache::new(capacity),
            }),
            changed: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Table> {
        // A panic while holding the lock cannot leave the table half-updated
        // (each update is one insert or remove), so a poisoned lock is usable.
        self.table.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The most prepared scenes kept.
    pub(super) fn capacity(&self) -> usize {
        self.lock().ready.capacity()
    }

    /// Keeps `scene` under `id`, replacing what the id named.
    pub(super) fn keep(&self, id: String, scene: Arc<PreparedScene>) {
        let mut t = self.lock();
        t.pending.remove(&id);
        t.failed.remove(&id);
        t.ready.insert(id, scene);
        self.changed.notify_all();
    }

    /// Records that the preparation of `id` failed with `error`.
    pub(super) fn fail(&self, id: String, error: ServiceError) {
        let mut t = self.lock();
        t.pending.remove(&id);
        t.ready.remove(&id);
        t.failed.insert(id, Arc::new(error));
        self.changed.notify_all();
    }

    /// Marks `id` queued for preparation; refused while it is still pending
    /// or when `limit` scenes are pending already.
    pub(super) fn queue(&self, id: &str, limit: usize) -> Result<(), ServiceError> {
        let mut t = self.lock();
        if t.pending.contains_key(id) {
            return Err(ServiceError::bad(
                Field::Request,
                format!("scene {id:?} is still being prepared; ask about it (questions wait for it) or submit the new frame under another id"),
            ));
        }
        if t.pending.len() >= limit {
            return Err(ServiceError::Busy {
                pending: t.pending.len(),
            });
        }
        t.pending.insert(id.to_string(), SceneState::Queued);
        Ok(())
    }

    /// Marks the queued `id` as being prepared.
    pub(super) fn start(&self, id: &str) {
        let mut t = self.lock();
        if let Some(s) = t.pending.get_mut(id) {
            *s = SceneState::Preparing;
        }
        self.changed.notify_all();
    }

    /// The scene kept under `id`, waiting while it is queued or being
    /// prepared.
    pub(super) fn get(&self, id: &str) -> Result<Arc<PreparedScene>, ServiceError> {
        let mut t = self.lock();
        while t.pending.contains_key(id) {
            t = self.changed.wait(t).unwrap_or_else(|p| p.into_inner());
        }
        if let Some(s) = t.ready.get(id) {
            return Ok(s);
        }
        if let Some(e) = t.failed.get(id) {
            return Err(ServiceError::ScenePreparation {
                id: id.to_string(),
                source: e,
            });
        }
        Err(ServiceError::UnknownScene {
            id: id.to_string(),
            capacity: t.ready.capacity(),
        })
    }

    /// Where `id` stands (`None`: never submitted, or evicted), with the
    /// error of a failed preparation.
    pub(super) fn state(&self, id: &str) -> Option<(SceneState, Option<Arc<ServiceError>>)> {
        let mut t = self.lock();
        if let Some(s) = t.pending.get(id) {
            return Some((*s, None));
        }
        if t.ready.get(id).is_some() {
            return Some((SceneState::Ready, None));
        }
        t.failed.get(id).map(|e| (SceneState::Failed, Some(e)))
    }

    /// How many prepared scenes are kept.
    pub(super) fn ready_len(&self) -> usize {
        self.lock().ready.len()
    }

    /// How many scenes are queued or being prepared.
    pub(super) fn pending_len(&self) -> usize {
        self.lock().pending.len()
    }
}
