//! One answered question: the framework's record, the robot pose of its
//! grasp when the scene came with depth, and the files the caller wrote.

use serde::Serialize;
use serde_json::Value;

use super::input::Depth;
use crate::framework::QueryRecord;
use crate::pose::GraspPose;
use crate::types::Trace;

/// One answered question, as `tog predict` prints it and `tog serve` returns it.
#[derive(Debug, Clone, Serialize)]
pub struct Answer {
    /// Object, task, grasp, stages and their notes, weights, summary,
    /// diagnostics and timings.
    #[serde(flatten)]
    pub record: QueryRecord,
    /// The scene image's path, when it came from a file.
    pub image: Option<String>,
    /// The grasp's 3-D pose (with depth and intrinsics; `null` otherwise).
    pub pose: Option<GraspPose>,
    /// Why there is no pose although depth was given.
    pub pose_error: Option<String>,
    /// The trace file the caller wrote, if any.
    pub trace_file: Option<String>,
    /// The overlay pictures the caller wrote.
    pub viz: Vec<String>,
    /// Every stage's output (not part of the record; write it with `serde_json`).
    #[serde(skip)]
    pub trace: Trace,
}

impl Answer {
    /// The record as JSON with its keys in canonical (sorted) order, the form
    /// `tog predict` prints and `tog serve` returns.
    pub fn to_json(&self) -> serde_json::Result<Value> {
        serde_json::to_value(self)
    }
}

/// `(pose, pose_error)` of `trace`'s grasp; both `None` without depth.
pub fn pose_of(trace: &Trace, depth: Option<&Depth>) -> (Option<GraspPose>, Option<String>) {
    let Some(d) = depth else {
        return (None, None);
    };
    let Some(grasp) = &trace.grasp else {
        return (
            None,
            Some("no grasp was selected, so there is no pose".into()),
        );
    };
    match d.pose(grasp) {
        Ok(p) => (Some(p), None),
        Err(e) => (None, Some(e.to_string())),
    }
}
