//! # tog-eval
//!
//! The TD-TOG benchmark: COCO-extended annotation loading
//! ([`annotations`]), trial enumeration and subsplits ([`trials`]), the
//! paper's metrics ([`cocoeval`] — a faithful port of pycocotools'
//! COCOeval for `segm` — and [`metrics`]), the predictions file format
//! ([`predictions`]), scoring into a report ([`score`], [`report`]) and a
//! resumable runner over a [`pipeline::Predictor`].
//!
//! Definitions (`docs/reference.md`, "Evaluation") are documented where they are implemented;
//! the Python reference that checks them is `tools/parity/eval.py`
//! (pycocotools COCOeval for AP, shapely for rotated IoU), whose fixtures
//! under `tests/fixtures/eval/` the tests match to 1e-6.
//!
//! The flow: [`annotations::Dataset::load`] → [`trials::enumerate_trials`]
//! (every scene × non-crowd object × applicable task) → a
//! [`pipeline::Predictor`] run by [`pipeline::run`] into a predictions file
//! ([`predictions`], JSONL, resumable) → [`score::score`] → a
//! [`report::Report`] (JSON via serde, [`report::Report::to_markdown`]);
//! several runs' reports side by side: [`compare::Comparison`] (with a bar
//! chart drawn by [`chart`]). A run directory records what determines its
//! predictions ([`fingerprint`]) and is written by one process at a time
//! ([`run_dir::RunLock`]), so that records made with different settings
//! are never mixed.
//!
//! Choices where the paper is silent: segmentation AP is class-agnostic by
//! default (the paper's segmenters are); affordance F1 is a per-trial mean;
//! recognition macro F1 averages over the true labels; a trial without a
//! prediction record scores as a failure on every metric; scene groups for
//! AP hold a scene only when all of its targets are in the group.

pub mod annotations;
pub mod chart;
pub mod cocoeval;
pub mod compare;
pub mod engine_pipeline;
pub mod error;
pub mod fingerprint;
mod json;
pub mod metrics;
pub mod mini;
pub mod pipeline;
pub mod predictions;
pub mod report;
pub mod run_dir;
pub mod score;
pub mod segm;
pub mod shard;
pub mod trials;

pub use error::{EvalError, Result, TrialFailure};
