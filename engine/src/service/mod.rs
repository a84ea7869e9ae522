//! The application layer every front end shares: `tog predict`, `tog
//! serve`, `tog eval`'s framework runs and programs that embed tog.
//!
//! A [`Session`] holds a built [`Framework`](crate::framework::Framework)
//! and what a long-running caller keeps: the [`PathPolicy`] its inputs are
//! read under (regular files only, optionally confined to a folder), the
//! segments every scene comes with, if any, and the last few prepared scenes
//! by id. A camera frame is a [`SceneInput`] (the image from a path, bytes
//! or pixels; given segments; aligned depth with the intrinsics), prepared
//! once with [`Session::prepare`]; each [`Question`] on it is answered by
//! [`Session::ask`] with an [`Answer`]: the framework's record plus the
//! grasp's robot pose. Errors are typed ([`ServiceError`]): an unknown
//! object or task, a bad input naming its [`Field`], an unknown scene id, or
//! a stage's failure with its source. [`Request`] / [`Response`] are the
//! JSON protocol of `tog serve`, answered by [`Session::respond`].
//!
//! ```no_run
//! use tog_engine::framework::{Framework, FrameworkConfig, Preset};
//! use tog_engine::kb::{KbSource, KnowledgeBase};
//! use tog_engine::service::{ImageSource, Question, SceneInput, Session};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let kb = KnowledgeBase::open(&KbSource::Dir("my_kb".into()))?;
//! let config = FrameworkConfig::preset(Preset::BinaryTog);
//! let session = Session::new(Framework::new(&config, kb, &tog_weights::Resolver::new(None))?);
//! let scene = session.prepare(SceneInput::new(ImageSource::Path("scene.png".into())))?;
//! let answer = session.ask(&scene, &Question::new("mug_05", "handover"))?;
//! println!("{}", answer.to_json()?);
//! # Ok(()) }
//! ```

mod ahead;
mod answer;
mod cache;
mod error;
mod files;
mod input;
mod scenes;
mod session;
mod wire;

pub use ahead::ScenePreparer;
pub use answer::{pose_of, Answer};
pub use cache::SceneCache;
pub use error::{Field, ServiceError};
pub use files::{PathPolicy, Want};
pub use input::{
    decode_image, read_depth, read_intrinsics, read_matrix, read_segments, Depth, DepthSource,
    ImageSource, LoadedScene, SceneInput, SegmentsSource, DEFAULT_DEPTH_SCALE,
    DEFAULT_DEPTH_WINDOW,
};
pub use scenes::SceneState;
pub use session::{check_question, PreparedScene, Question, Session, DEFAULT_CACHED_SCENES};
pub use wire::{ErrorBody, ErrorKind, Op, Request, Response};
