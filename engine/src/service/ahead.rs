//! Frames prepared ahead: a robot sends the frame when it reaches the
//! viewpoint and the question later. [`ScenePreparer::submit`] checks the
//! input, queues it and returns its scene id at once; one background thread
//! prepares the queued scenes one at a time, in order; a question on a scene
//! still queued or being prepared waits for it ([`Session::scene`]), and
//! questions on other scenes are answered meanwhile.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;

use super::error::ServiceError;
use super::input::SceneInput;
use super::scenes::SceneState;
use super::session::Session;
use super::wire::{guarded, ErrorBody, Op, Request, Response};

struct Job {
    id: String,
    input: SceneInput,
}

/// A session with a background thread that prepares submitted scenes.
#[derive(Debug)]
pub struct ScenePreparer {
    session: Arc<Session>,
    jobs: mpsc::Sender<Job>,
    busy: Arc<AtomicBool>,
}

impl std::fmt::Debug for Job {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Job").field("id", &self.id).finish()
    }
}

impl ScenePreparer {
    /// Starts the preparing thread of `session` (it ends when the preparer
    /// is dropped, after the scene it is on).
    pub fn start(session: Arc<Session>) -> std::io::Result<Self> {
        let (jobs, queue) = mpsc::channel::<Job>();
        let busy = Arc::new(AtomicBool::new(false));
        let (s, b) = (session.clone(), busy.clone());
        std::thread::Builder::new()
            .name("tog-scene-prep".into())
            .spawn(move || {
                for Job { id, input } in queue {
                    b.store(true, Ordering::SeqCst);
                    s.board().start(&id);
                    let prepared =
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| s.prepare(input)));
                    match prepared {
                        Ok(Ok(scene)) => s.keep_scene(id, Arc::new(scene)),
                        Ok(Err(e)) => s.board().fail(id, e),
                        Err(_) => s.board().fail(
                            id,
                            ServiceError::Panicked {
                                step: "preparing the scene".into(),
                            },
                        ),
                    }
                    b.store(false, Ordering::SeqCst);
                }
            })?;
        Ok(ScenePreparer {
            session,
            jobs,
            busy,
        })
    }

    /// The session.
    pub fn session(&self) -> &Arc<Session> {
        &self.session
    }

    /// Whether a scene is being prepared now.
    pub fn preparing(&self) -> bool {
        self.busy.load(Ordering::SeqCst)
    }

    /// Queues `input` for preparation under `id` (a new `scene-N` when
    /// `None`) and returns the id. Refused while `id` is still pending, or
    /// when as many scenes as the session keeps are pending already.
    pub fn submit(&self, id: Option<String>, input: SceneInput) -> Result<String, ServiceError> {
        let id = id.unwrap_or_else(|| self.session.new_scene_id());
        let limit = self.session.scene_capacity().max(1);
        self.session.board().queue(&id, limit)?;
        if let Err(mpsc::SendError(job)) = self.jobs.send(Job {
            id: id.clone(),
            input,
        }) {
            let e = ServiceError::Panicked {
                step: "handing the scene to the preparing thread".into(),
            };
            self.session.board().fail(job.id, e);
        }
        Ok(id)
    }

    /// The response to the request `body`: `op: "scene"` is queued and
    /// answered at once (state `queued`); the rest as [`Session::respond`].
    pub fn respond(&self, body: &[u8]) -> Response {
        guarded(|| match Request::parse(body) {
            Ok(req) => self.handle(req),
            Err(r) => r,
        })
    }

    /// The response to `req` (see [`Self::respond`]).
    pub fn handle(&self, req: Request) -> Response {
        if req.op != Op::Scene {
            return self.session.handle(req);
        }
        let submitted = self
            .session
            .scene_request(&req)
            .and_then(|(id, input)| self.submit(Some(id), input));
        match submitted {
            Ok(id) => Response::Scene {
                id: req.id,
                state: self
                    .session
                    .scene_state(&id)
                    .map_or(SceneState::Queued, |(s, _)| s),
                scene_id: id,
                error: None,
            },
            Err(e) => Response::error(req.id, ErrorBody::from(&e)),
        }
    }
}
