//! What a framework answers per query, as `tog predict` and `tog serve`
//! print it: the grasp, the stages that ran (with notes on what each is),
//! the weights they read, a compact summary of every stage's output, the
//! diagnostics and the stage timings.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::adapters::{NNET_IMAGENET_ID, NNET_IMAGENET_NAME, S2ANET_DOTA_NAME, S2ANET_NAME};
use crate::pipeline::fixed::GIVEN_NAME;
use crate::types::{Diagnostic, Grasp, StageNames, StageTimes, Trace};

/// The load report of one network a framework read.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WeightsInfo {
    /// The manifest id (`clip-vit-b32`), the stage (`sam`) or the checkpoint path.
    pub id: String,
    /// The files read.
    pub files: Vec<PathBuf>,
    /// How many tensors the model loaded.
    pub tensors_used: usize,
    /// Tensors in the files the model did not ask for.
    pub tensors_unused: Vec<String>,
}

impl WeightsInfo {
    /// The record of `report` under `id`.
    pub fn from_report(id: &str, report: &tog_weights::LoadReport) -> Self {
        WeightsInfo {
            id: id.to_string(),
            files: report.files.clone(),
            tensors_used: report.used.len(),
            tensors_unused: report.unused.iter().cloned().collect(),
        }
    }
}

/// One query's answer.
#[derive(Debug, Clone, Serialize)]
pub struct QueryRecord {
    /// The object's knowledge-base key.
    pub object: String,
    /// The task.
    pub task: String,
    /// The selected grasp (`null` with diagnostics saying why).
    pub grasp: Option<Grasp>,
    /// The four stages' names.
    pub stages: StageNames,
    /// What each stage that is not the paper's network is.
    pub stage_notes: Vec<String>,
    /// The networks' load reports.
    pub weights: Vec<WeightsInfo>,
    /// A compact account of every stage's output (see [`summary`]).
    pub summary: Value,
    /// Non-fatal findings.
    pub diagnostics: Vec<Diagnostic>,
    /// Wall time of each stage.
    pub timings: StageTimes,
}

/// A compact account of every stage's output: segment counts and areas,
/// recognition scores (with the chosen segment's `score` and its `margin`
/// over the runner-up), the chosen object's and task region's areas, the
/// alignment, candidate counts and how the grasp was selected.
pub fn summary(trace: &Trace) -> Value {
    let recognition = trace.recognition.as_ref().map(|r| {
        let score = r.scores.get(r.chosen).copied();
        // The margin to the runner-up: how sure the choice is (null with one segment).
        let runner_up = r
            .scores
            .iter()
            .enumerate()
            .filter(|&(i, s)| i != r.chosen && s.is_finite())
            .map(|(_, s)| *s)
            .reduce(f64::max);
        json!({
            "chosen": r.chosen,
            "chosen_raw_index": trace.kept.get(r.chosen),
            "score": score,
            "margin": score.zip(runner_up).map(|(s, n)| s - n),
            "scores": r.scores,
        })
    });
    let areas: Vec<u64> = trace
        .kept
        .iter()
        .filter_map(|&i| trace.segments_raw.get(i))
        .map(|s| s.mask.area())
        .collect();
    json!({
        "segments_raw": trace.segments_raw.len(),
        "segments_kept": trace.kept.len(),
        "kept": trace.kept,
        "segment_areas": areas,
        "recognition": recognition,
        "object_area": trace.object_mask.as_ref().map(|m| m.area()),
        "reference_region": trace.reference_region,
        "alignment_deg": trace.alignment.as_ref().map(|a| a.chosen_deg),
        "task_region_area": trace.task_region.as_ref().map(|m| m.area()),
        "candidates": trace.candidates.len(),
        "in_region": trace.in_region.len(),
        "selection": trace.selection,
    })
}

/// Notes on the stages named `stages` that are not the paper's networks, so
/// that a result is never mistaken for the full pipeline; `affordance_note`
/// is the build's own note (e.g. `auto` fell back to the baseline).
pub fn stage_notes(stages: &StageNames, affordance_note: Option<&str>) -> Vec<String> {
    let mut notes = Vec::new();
    if stages.affordance == "aligned-transfer" {
        notes.push(format!(
            "affordance stage `{}` is a baseline: the reference task region carried over by crop, pad and alignment rotation (no affordance network)",
            stages.affordance
        ));
    }
    notes.extend(affordance_note.map(str::to_string));
    match stages.proposer.as_str() {
        "antipodal" => notes.push(
            "grasp stage `antipodal` is the training-free antipodal proposer (no grasp network)".into(),
        ),
        S2ANET_NAME => notes.push(
            "grasp stage `s2anet`: S²A-Net detections from the given checkpoint".into(),
        ),
        S2ANET_DOTA_NAME => notes.push(format!(
            "grasp stage `{S2ANET_DOTA_NAME}`: S²A-Net on mmrotate's DOTA weights — aerial-object boxes, not grasps (an architecture check)"
        )),
        _ => {}
    }
    match stages.recognizer.as_str() {
        "mean-colour" => notes.push(
            "recognizer `mean-colour` compares mean RGB with the entry's object (no network)".into(),
        ),
        NNET_IMAGENET_NAME => notes.push(format!(
            "recognizer `{NNET_IMAGENET_NAME}` is N-net on torchvision's ImageNet ResNet-50 (`{NNET_IMAGENET_ID}`): \
             no trained N-net checkpoint was given (--nnet-checkpoint)"
        )),
        _ => {}
    }
    if stages.segmenter == GIVEN_NAME {
        notes.push("segments were given (--segments); no segmenter ran".to_string());
    }
    notes
}
