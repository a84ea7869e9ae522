//! Answers one request at a time: parses it, prepares (or finds) its scene,
//! answers each query with the same record as `tog predict`.

use std::path::Path;
use std::sync::Arc;

use base64::Engine as _;
use image::{DynamicImage, RgbImage};
use serde_json::{json, Value};
use tog_engine::framework::Framework;
use tog_engine::pipeline::Scene;
use tog_engine::pose::DepthMap;

use super::cache::SceneCache;
use super::paths::{PathPolicy, Want};
use super::request::{ErrorKind, Request, ServeError};
use crate::commands::answer::{self, DepthInput, Extras};
use crate::commands::framework_args::FrameworkArgs;

/// A prepared scene with what its queries need besides it.
#[derive(Debug)]
pub struct CachedScene {
    scene: Scene,
    depth: Option<DepthInput>,
    /// The image path the request named (null for base64 images).
    image: Value,
}

/// The server's state: the framework, loaded once, and the scene cache.
pub struct Handler<'a> {
    framework: &'a Framework,
    args: &'a FrameworkArgs,
    cache: SceneCache<CachedScene>,
    paths: PathPolicy,
}

fn err(kind: ErrorKind, message: impl Into<String>) -> ServeError {
    ServeError::new(kind, message)
}

fn decode_base64(field: &str, text: &str) -> Result<Vec<u8>, ServeError> {
    base64::engine::general_purpose::STANDARD
        .decode(text.trim())
        .map_err(|e| {
            err(
                ErrorKind::BadImage,
                format!("{field}: not valid base64 ({e}); send the file's bytes base64-encoded (standard alphabet, with padding)"),
            )
        })
}

/// Reads an image from a path (checked by `paths` first) or base64 bytes.
fn read_image(
    paths: &PathPolicy,
    what: &str,
    path: Option<&Path>,
    base64: Option<&str>,
) -> Result<Option<DynamicImage>, ServeError> {
    match (path, base64) {
        (Some(_), Some(_)) => Err(err(
            ErrorKind::BadRequest,
            format!("give {what} or {what}_base64, not both"),
        )),
        (Some(p), None) => {
            let bytes = paths
                .read(what, p)
                .map_err(|m| err(ErrorKind::BadImage, m))?;
            image::load_from_memory(&bytes)
                .map(Some)
                .map_err(|e| err(ErrorKind::BadImage, format!("{what} {p:?}: {e}")))
        }
        (None, Some(b)) => {
            let bytes = decode_base64(&format!("{what}_base64"), b)?;
            image::load_from_memory(&bytes).map(Some).map_err(|e| {
                err(
                    ErrorKind::BadImage,
                    format!("{what}_base64: not a PNG or JPEG image ({e}); a truncated upload looks like this"),
                )
            })
        }
        (None, None) => Ok(None),
    }
}

impl<'a> Handler<'a> {
    /// A handler caching up to `cache_scenes` scenes, reading the paths
    /// requests name as `paths` allows.
    pub fn new(
        framework: &'a Framework,
        args: &'a FrameworkArgs,
        cache_scenes: usize,
        paths: PathPolicy,
    ) -> Self {
        Handler {
            framework,
            args,
            cache: SceneCache::new(cache_scenes),
            paths,
        }
    }

    /// The response to the request `body`: `{"id", "scene_id", "results"}`
    /// or `{"id", "error": {"kind", "message"}}`, and the error's kind. A
    /// panic in a stage (a bug) becomes a `failed` response, and the server
    /// goes on.
    pub fn respond(&mut self, body: &[u8]) -> (Value, Option<ErrorKind>) {
        let caught =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.respond_inner(body)));
        caught.unwrap_or_else(|_| {
            let e = err(
                ErrorKind::Failed,
                "internal error: a stage panicked on this request (a bug: please report it with the request)",
            );
            (error_json(Value::Null, &e), Some(e.kind))
        })
    }

    fn respond_inner(&mut self, body: &[u8]) -> (Value, Option<ErrorKind>) {
        let req: Request = match serde_json::from_slice(body) {
            Ok(r) => r,
            Err(e) => {
                let id = serde_json::from_slice::<Value>(body)
                    .ok()
                    .and_then(|v| v.get("id").cloned())
                    .unwrap_or(Value::Null);
                let e = err(
                    ErrorKind::BadRequest,
                    format!("not a request ({e}); expected JSON with `image`, `image_base64` or `scene_id` and `queries: [{{object, task}}]`"),
                );
                return (error_json(id, &e), Some(e.kind));
            }
        };
        match self.answer(&req) {
            Ok(results) => (
                json!({"id": req.id, "scene_id": req.scene_id, "results": results}),
                None,
            ),
            Err(e) => (error_json(req.id.clone(), &e), Some(e.kind)),
        }
    }

    fn answer(&mut self, req: &Request) -> Result<Vec<Value>, ServeError> {
        let kb = self.framework.kb();
        for q in &req.queries {
            kb.entry(&q.object).map_err(|e| {
                err(
                    ErrorKind::UnknownObject,
                    format!("object {:?}: {e}", q.object),
                )
            })?;
            kb.tasks()
                .rule(&q.task)
                .map_err(|e| err(ErrorKind::UnknownTask, format!("task {:?}: {e}", q.task)))?;
        }
        let scene = self.scene(req)?;
        req.queries
            .iter()
            .map(|q| {
                let trace = self
                    .framework
                    .query(&scene.scene, &q.object, &q.task)
                    .map_err(|e| {
                        err(
                            ErrorKind::Failed,
                            format!("grasping {:?} for {:?}: {}", q.object, q.task, e.report()),
                        )
                    })?;
                let extras = Extras {
                    image: scene.image.clone(),
                    ..Extras::default()
                };
                answer::record(self.framework, &trace, scene.depth.as_ref(), extras)
                    .map_err(|e| err(ErrorKind::Failed, format!("{e:#}")))
            })
            .collect()
    }

    /// The request's scene: prepared from its image (and cached under its
    /// `scene_id`), or the cached scene of its `scene_id`.
    fn scene(&mut self, req: &Request) -> Result<Arc<CachedScene>, ServeError> {
        // Every path is checked before any file is opened.
        for (field, path) in [("image", &req.image), ("depth", &req.depth)] {
            if let Some(p) = path {
                self.paths
                    .check(field, p, Want::File)
                    .map_err(|m| err(ErrorKind::BadImage, m))?;
            }
        }
        let segments = match &req.segments {
            Some(p) => Some(
                self.paths
                    .check("segments", p, Want::FileOrFolder)
                    .map_err(|m| err(ErrorKind::BadRequest, m))?,
            ),
            None => None,
        };
        let image = read_image(
            &self.paths,
            "image",
            req.image.as_deref(),
            req.image_base64.as_deref(),
        )?;
        let Some(image) = image else {
            if req.depth.is_some() || req.depth_base64.is_some() || req.segments.is_some() {
                return Err(err(
                    ErrorKind::BadRequest,
                    "depth and segments come with the scene's image: send them with `image` or `image_base64`",
                ));
            }
            let Some(id) = &req.scene_id else {
                return Err(err(
                    ErrorKind::BadRequest,
                    "no scene: give `image` (a path), `image_base64` (PNG/JPEG bytes) or the `scene_id` of a cached scene",
                ));
            };
            return self.cache.get(id).ok_or_else(|| {
                err(
                    ErrorKind::UnknownScene,
                    format!("no cached scene {id:?} (never sent, or evicted: the cache keeps the last {} scenes); send its image again", self.cache_capacity()),
                )
            });
        };
        let image: RgbImage = image.to_rgb8();
        let depth = self.depth(req, image.dimensions())?;
        let scene = self
            .args
            .prepare(self.framework, image, segments.as_deref())
            .map_err(|e| err(ErrorKind::Failed, format!("processing the scene: {e:#}")))?;
        let cached = Arc::new(CachedScene {
            scene,
            depth,
            image: req.image.as_ref().map_or(Value::Null, |p| json!(p)),
        });
        if let Some(id) = &req.scene_id {
            self.cache.insert(id.clone(), cached.clone());
        }
        Ok(cached)
    }

    fn cache_capacity(&self) -> usize {
        self.cache.capacity()
    }

    fn depth(&self, req: &Request, dims: (u32, u32)) -> Result<Option<DepthInput>, ServeError> {
        let Some(img) = read_image(
            &self.paths,
            "depth",
            req.depth.as_deref(),
            req.depth_base64.as_deref(),
        )?
        else {
            return Ok(None);
        };
        let Some(k) = req.intrinsics else {
            return Err(err(
                ErrorKind::BadRequest,
                "depth needs `intrinsics`: {\"fx\", \"fy\", \"ppx\", \"ppy\"} of the colour camera",
            ));
        };
        let DynamicImage::ImageLuma16(d) = img else {
            return Err(err(
                ErrorKind::BadImage,
                format!(
                    "depth: expected a 16-bit grayscale PNG, got {:?}",
                    img.color()
                ),
            ));
        };
        if d.dimensions() != dims {
            return Err(err(
                ErrorKind::BadImage,
                format!(
                    "depth is {:?}, the colour image is {dims:?}; depth must be aligned to colour",
                    d.dimensions()
                ),
            ));
        }
        let (w, h) = d.dimensions();
        let depth = DepthMap::new(
            w as usize,
            h as usize,
            d.into_raw(),
            req.depth_scale.unwrap_or(0.001),
        )
        .map_err(|e| err(ErrorKind::BadImage, format!("depth: {e}")))?;
        Ok(Some(DepthInput {
            depth,
            intrinsics: k,
            base_from_camera: req.base_from_camera,
            window: req.depth_window.unwrap_or(5),
        }))
    }

    /// How many scenes are cached.
    pub fn cached_scenes(&self) -> usize {
        self.cache.len()
    }
}

/// The error response of `e` to the request `id`.
pub fn error_json(id: Value, e: &ServeError) -> Value {
    json!({"id": id, "error": e})
}
