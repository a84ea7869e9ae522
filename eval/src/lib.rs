//! # tog-eval
//!
//! The TD-TOG benchmark: COCO-extended annotation loading
//! ([`annotations`]), trial enumeration and subsplits ([`trials`]), the
//! paper's metrics ([`cocoeval`] — a faithful port of pycocotools'
//! COCOeval for `segm` — and [`metrics`]), the predictions file format
//! ([`predictions`]), scoring into a report ([`score`], [`report`]) and a
//! resumable runner over a [`pipeline::Pipeline`].
//!
//! Definitions (REFERENCE §8) are documented where they are implemented;
//! the Python reference that checks them is `tools/parity/eval.py`.

pub mod annotations;
pub mod cocoeval;
pub mod engine_pipeline;
pub mod error;
mod json;
pub mod metrics;
pub mod pipeline;
pub mod predictions;
pub mod report;
pub mod score;
pub mod segm;
pub mod trials;

pub use error::{EvalError, Result};
