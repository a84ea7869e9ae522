//! Running a pipeline over a split, resumably.
//!
//! Predictions are appended to a JSONL file one trial at a time (flushed
//! per line). On start the file is read; a truncated last line left by an
//! interruption is cut off, and every trial that already has a record is
//! skipped, so a resumed run produces the same file content per trial (and
//! the same report) as an uninterrupted one.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use tog_engine::tasks::{task_region, TaskTable};
use tog_engine::types::Grasp;
use tog_kernels::rle::Rle;

use crate::annotations::{Dataset, Image};
use crate::error::TrialFailure;
use crate::predictions::{self, PredSegment, TrialPrediction};
use crate::trials::{Trial, TrialKey};
use crate::{EvalError, Result};

/// The dataset scene a predictor is asked about: an annotated image of a
/// split (not the engine's prepared [`tog_engine::pipeline::Scene`]).
#[derive(Debug, Clone, Copy)]
pub struct DatasetScene<'a> {
    /// The annotation file (pipelines may only read `image`'s files; an
    /// oracle may read ground truth).
    pub dataset: &'a Dataset,
    /// The scene image record.
    pub image: &'a Image,
    /// The split directory the image's `file_name` is relative to.
    pub split_dir: &'a Path,
}

impl DatasetScene<'_> {
    /// Path of the RGB image.
    pub fn rgb_path(&self) -> PathBuf {
        self.split_dir.join(&self.image.file_name)
    }
}

/// A task-oriented grasping pipeline as the evaluator sees it: one
/// prediction record per trial (the engine's pipeline is one implementor,
/// through [`crate::engine_pipeline::EnginePipeline`]).
pub trait Predictor {
    /// Name recorded in every prediction record.
    fn name(&self) -> &str;
    /// Predicts one trial. `segments` in the result are the scene's segments
    /// for AP (the runner keeps them on the first record of each scene).
    fn predict(&mut self, scene: &DatasetScene<'_>, trial: &Trial) -> Result<TrialPrediction>;
}

/// A pipeline that answers from the ground truth: the target's mask as the
/// chosen segment, every object mask (score 1) as the segments, the ground-
/// truth task region, and the target's first ground-truth grasp centred in
/// that region (else its first grasp). It needs
/// no weights and exists to test the evaluator end to end: it scores 1 on
/// every metric a ground-truth answer can reach.
#[derive(Debug, Clone, Default)]
pub struct OraclePipeline {
    tasks: TaskTable,
}

impl OraclePipeline {
    /// An oracle using `tasks` for the task rules.
    pub fn new(tasks: TaskTable) -> Self {
        OraclePipeline { tasks }
    }
}

impl Predictor for OraclePipeline {
    fn name(&self) -> &str {
        "oracle"
    }

    fn predict(&mut self, scene: &DatasetScene<'_>, trial: &Trial) -> Result<TrialPrediction> {
        let ds = scene.dataset;
        let fail = |m: String| EvalError::Pipeline {
            pipeline: "oracle".into(),
            trial: trial.describe(),
            message: m,
        };
        let target = ds
            .annotation(trial.annotation_id)
            .ok_or_else(|| fail("no such annotation".into()))?;
        let m = target.mask.decode()?;
        let mut affs = BTreeMap::new();
        for a in &target.affordances {
            affs.insert(a.name.clone(), a.mask.decode()?);
        }
        let q = task_region(&m, &affs, self.tasks.rule(&trial.task)?)?;
        // The first ground-truth grasp whose centre lies in Q (else the first).
        let as_grasp = |g: &crate::annotations::GtGrasp| Grasp {
            cx: g.cx,
            cy: g.cy,
            w: g.w,
            h: g.h,
            theta_rad: g.theta_rad,
            score: 1.0,
        };
        let (w, h) = (scene.image.width, scene.image.height);
        let grasp = target
            .grasps
            .iter()
            .map(as_grasp)
            .find(|g| g.centre_pixel(w, h).is_some_and(|(x, y)| q.mask.get(x, y)))
            .or_else(|| target.grasps.first().map(as_grasp));
        let segments = ds
            .annotations_of(scene.image.id)
            .filter(|a| !a.iscrowd)
            .map(|a| PredSegment {
                mask: a.mask.clone(),
                score: 1.0,
                category_id: Some(a.category_id),
            })
            .collect();
        Ok(TrialPrediction {
            chosen_segment: Some(target.mask.clone()),
            task_region: Some(Rle::encode(&q.mask)?),
            grasp,
            segments: Some(segments),
            ..TrialPrediction::default()
        })
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSummary {
    /// Trials in the split.
    pub total: usize,
    /// Trials already in the predictions file when the run started.
    pub already_done: usize,
    /// Trials predicted by this run.
    pub ran: usize,
    /// Whether a truncated last line was cut off before resuming.
    pub repaired_truncated_line: bool,
}

/// Cuts a last line that has no newline and is not valid JSON (an
/// interrupted append). Returns whether it cut anything.
pub fn repair_truncated_tail(path: &Path) -> Result<bool> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(EvalError::io(path, e)),
    };
    if bytes.is_empty() || bytes.last() == Some(&b'\n') {
        return Ok(false);
    }
    let start = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let tail = &bytes[start..];
    if serde_json::from_slice::<serde_json::Value>(tail).is_ok() {
        // A complete record that only misses its newline: keep it, add the newline.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| EvalError::io(path, e))?;
        predictions::append_line(&mut f, path, "")?;
        return Ok(false);
    }
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| EvalError::io(path, e))?;
    f.set_len(start as u64)
        .map_err(|e| EvalError::io(path, e))?;
    Ok(true)
}

/// Runs `pipeline` on every trial without a record in `predictions_path`,
/// appending records; stops after `limit` new trials when given.
/// `progress(done, total)` is called after each trial.
pub fn run(
    ds: &Dataset,
    split_dir: &Path,
    trials: &[Trial],
    pipeline: &mut dyn Predictor,
    predictions_path: &Path,
    limit: Option<usize>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunSummary> {
    run_timed(
        ds,
        split_dir,
        trials,
        pipeline,
        predictions_path,
        None,
        limit,
        progress,
    )
}

/// [`run`], also appending each new trial's stage wall times (when the
/// pipeline reports them) to the JSON Lines file `timings_path`:
/// `{"image_id", "annotation_id", "task", "timings": {...}}`. Timings live
/// apart from the predictions so that two runs write identical predictions.
/// An error that stops the run is an [`EvalError::Trial`]: it names the
/// scene, the trial's position and its object and task.
#[allow(clippy::too_many_arguments)]
pub fn run_timed(
    ds: &Dataset,
    split_dir: &Path,
    trials: &[Trial],
    pipeline: &mut dyn Predictor,
    predictions_path: &Path,
    timings_path: Option<&Path>,
    limit: Option<usize>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunSummary> {
    let repaired = repair_truncated_tail(predictions_path)?;
    let mut timings_file = match timings_path {
        Some(tp) => {
            repair_truncated_tail(tp)?;
            Some((
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(tp)
                    .map_err(|e| EvalError::io(tp, e))?,
                tp,
            ))
        }
        None => None,
    };
    let existing = predictions::read(predictions_path, ds, true)?;
    let mut done: HashSet<TrialKey> = HashSet::new();
    let mut scenes_with_segments: HashSet<i64> = HashSet::new();
    let mut scenes_with_raw_segments: HashSet<i64> = HashSet::new();
    for r in &existing.records {
        done.insert(TrialKey {
            image_id: r.image_id,
            annotation_id: r.annotation_id,
            task: r.task.clone(),
        });
        if r.prediction.segments.is_some() {
            scenes_with_segments.insert(r.image_id);
        }
        if r.prediction.segments_before_ssf.is_some() {
            scenes_with_raw_segments.insert(r.image_id);
        }
    }
    let already_done = trials.iter().filter(|t| done.contains(&t.key())).count();
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(predictions_path)
        .map_err(|e| EvalError::io(predictions_path, e))?;
    let mut ran = 0usize;
    let mut count = already_done;
    progress(count, trials.len());
    let name = pipeline.name().to_string();
    for (i, t) in trials.iter().enumerate() {
        if done.contains(&t.key()) {
            continue;
        }
        if limit.is_some_and(|l| ran >= l) {
            break;
        }
        // Whatever stops the run names the scene and the trial.
        let stopped = |scene: &str, message: String| {
            EvalError::Trial(Box::new(TrialFailure {
                pipeline: name.clone(),
                position: i + 1,
                total: trials.len(),
                scene: scene.to_string(),
                image_id: t.image_id,
                object: t.object.clone(),
                annotation_id: t.annotation_id,
                task: t.task.clone(),
                message,
            }))
        };
        let image = ds
            .image(t.image_id)
            .ok_or_else(|| stopped("(none)", "no such image in the annotation file".into()))?;
        let scene = DatasetScene {
            dataset: ds,
            image,
            split_dir,
        };
        let mut p = pipeline.predict(&scene, t).map_err(|e| {
            let message = match e {
                // Its own message names the trial already.
                EvalError::Pipeline { message, .. } => message,
                // The engine's error and its causes, each once.
                EvalError::Engine(e) => e.report().to_string(),
                e => tog_engine::error::Report(&e).to_string(),
            };
            stopped(&image.file_name, message)
        })?;
        if let Some(g) = &p.grasp {
            if ![g.cx, g.cy, g.w, g.h, g.theta_rad, g.score]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(stopped(
                    &image.file_name,
                    format!("grasp has a non-finite field: {g:?}"),
                ));
            }
        }
        if let Some(s) = p
            .segments
            .iter()
            .chain(p.segments_before_ssf.iter())
            .flatten()
            .find(|s| !s.score.is_finite())
        {
            return Err(stopped(
                &image.file_name,
                format!("a segment has a non-finite score {}", s.score),
            ));
        }
        // A scene's segments go into its first record only (see `predictions`).
        if scenes_with_segments.contains(&t.image_id) {
            p.segments = None;
        } else if p.segments.is_some() {
            scenes_with_segments.insert(t.image_id);
        }
        if scenes_with_raw_segments.contains(&t.image_id) {
            p.segments_before_ssf = None;
        } else if p.segments_before_ssf.is_some() {
            scenes_with_raw_segments.insert(t.image_id);
        }
        let line = predictions::to_json_line(
            t.image_id,
            t.annotation_id,
            &t.object,
            &t.task,
            pipeline.name(),
            &p,
        );
        if let (Some((tf, tp)), Some(times)) = (timings_file.as_mut(), p.timings.take()) {
            let tl = serde_json::json!({
                "image_id": t.image_id,
                "annotation_id": t.annotation_id,
                "task": t.task,
                "timings": times,
            });
            predictions::append_line(tf, tp, &tl.to_string())?;
        }
        predictions::append_line(&mut file, predictions_path, &line)?;
        done.insert(t.key());
        ran += 1;
        count += 1;
        progress(count, trials.len());
    }
    Ok(RunSummary {
        total: trials.len(),
        already_done,
        ran,
        repaired_truncated_line: repaired,
    })
}
