//! # tog-engine
//!
//! Orchestration of tog's task-oriented grasping pipelines: the knowledge
//! base, the task rules and task regions, the stage traits the model crates
//! implement, pipeline composition (SSF, crop/pad, affordance alignment,
//! grasp filtering and selection), a training-free grasp proposer, the
//! depth → robot-pose conversion and per-stage visualisation.
//!
//! Programs start at [`framework`]: a [`framework::Framework`] built once
//! from a typed configuration (the paper's presets, any stage replaceable),
//! then `prepare(image)` per scene and `query(&scene, object, task)` per
//! question. [`service`] adds what every front end shares on top: scene
//! inputs from files or bytes, question checks, the answer record with the
//! robot pose, typed errors and `tog serve`'s JSON protocol.

pub mod adapters;
pub mod error;
pub mod framework;
pub mod fsutil;
pub mod imageio;
pub mod kb;
pub mod pipeline;
pub mod pose;
pub mod proposer;
pub mod service;
pub mod stages;
pub mod tasks;
pub mod types;
pub mod viz;

pub use error::{EngineError, Result};
