//! Scoring a predictions file against its annotations: per-trial outcomes,
//! grouped trial metrics, segmentation AP per scene group, and the paper's
//! per object × task and per category tables.

use std::collections::{BTreeMap, HashMap};

use tog_engine::tasks::{task_region, TaskTable};
use tog_kernels::BitMask;

use crate::annotations::{Annotation, Dataset};
use crate::cocoeval::{self, DtInstance, GtInstance, ImageInstances};
use crate::metrics;
use crate::predictions::{PredSegment, PredictionsFile, TrialPrediction};
use crate::report::{CategoryRow, ObjectTaskRow, Report, SegmentationMetrics, TrialMetrics};
use crate::trials::{enumerate_trials, SplitConfig, SplitKind, Trial, TrialKey};
use crate::{EvalError, Result};

/// How to score.
#[derive(Debug, Clone)]
pub struct ScoreOptions {
    /// Known categories and subcategory suffixes.
    pub split: SplitConfig,
    /// Split kind; `None` detects it ([`SplitKind::detect`]).
    pub kind: Option<SplitKind>,
    /// Tasks, rules and applicability.
    pub tasks: TaskTable,
    /// Per-category AP (`useCats = 1`, every segment needs a `category_id`)
    /// instead of the default class-agnostic AP (`useCats = 0`): the paper's
    /// segmenters (SAM) are class-agnostic.
    pub use_cats: bool,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            split: SplitConfig::default(),
            kind: None,
            tasks: TaskTable::paper(),
            use_cats: false,
        }
    }
}

/// The outcome of one trial.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrialOutcome {
    /// The trial.
    pub trial: Trial,
    /// Whether the predictions file has a record for it.
    pub predicted: bool,
    /// Annotation id the chosen segment recognizes (best IoU ≥ 0.5), if any.
    pub recognised_annotation: Option<i64>,
    /// Recognition correct.
    pub recognition_correct: bool,
    /// True label for F1 (category or subcategory by split kind).
    pub true_label: String,
    /// Predicted label (label of the recognized annotation).
    pub predicted_label: Option<String>,
    /// Affordance pixel F1.
    pub affordance_f1: f64,
    /// Grasp correct against the target's ground-truth grasps.
    pub grasp_correct: bool,
    /// Grasp correct and centre inside the ground-truth task region.
    pub tog_correct: bool,
    /// The record says the pipeline cannot answer this trial by design; it is
    /// left out of every metric and counted in the report's `trials_not_applicable`.
    pub not_applicable: bool,
}

/// Scores predictions; see the crate docs for every definition.
pub fn score(ds: &Dataset, preds: &PredictionsFile, opts: &ScoreOptions) -> Result<Report> {
    let kind = opts.kind.unwrap_or_else(|| SplitKind::detect(ds));
    let trials = enumerate_trials(ds, &opts.tasks, &opts.split);
    let all_outcomes = score_trials(ds, &trials, preds, opts, kind)?;
    // Trials the pipeline cannot answer by design are reported, not scored.
    let (not_applicable, outcomes): (Vec<TrialOutcome>, Vec<TrialOutcome>) =
        all_outcomes.into_iter().partition(|o| o.not_applicable);
    let segments = scene_segments(preds);
    let segments_before_ssf = scene_segments_before_ssf(preds);
    let mut report = Report {
        annotations: ds
            .path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        split_kind: kind,
        class_agnostic_ap: !opts.use_cats,
        trials: outcomes.len() + not_applicable.len(),
        trials_predicted: outcomes.iter().filter(|o| o.predicted).count() + not_applicable.len(),
        trials_not_applicable: not_applicable.len(),
        truncated_line_ignored: preds.truncated_line,
        segmentation: BTreeMap::new(),
        segmentation_before_ssf: BTreeMap::new(),
        trial_metrics: BTreeMap::new(),
        object_task: Vec::new(),
        recognition_by_category: Vec::new(),
    };

    // Trial groups.
    let group_of = |t: &Trial| -> String {
        match kind {
            SplitKind::Category => t.subsplit.label().to_string(),
            SplitKind::Subcategory => (if t.known_category { "KC" } else { "UC" }).to_string(),
        }
    };
    let scene_kind = |t: &Trial| {
        if t.multi_object {
            "multi-object"
        } else {
            "single-object"
        }
    };
    let mut groups: BTreeMap<String, Vec<&TrialOutcome>> = BTreeMap::new();
    for o in &outcomes {
        let g = group_of(&o.trial);
        let s = scene_kind(&o.trial);
        for key in [
            "all".to_string(),
            format!("all/{s}"),
            g.clone(),
            format!("{g}/{s}"),
        ] {
            groups.entry(key).or_default().push(o);
        }
    }
    for (k, v) in &groups {
        report.trial_metrics.insert(k.clone(), trial_metrics(v));
    }

    // Object × task table (group, super-category, task), in first-seen order.
    type Rows<'a> = Vec<((String, String, String), Vec<&'a TrialOutcome>)>;
    let mut ot: Rows<'_> = Vec::new();
    for o in &outcomes {
        let key = (
            group_of(&o.trial),
            o.trial.category.clone(),
            o.trial.task.clone(),
        );
        match ot.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(o),
            None => ot.push((key, vec![o])),
        }
    }
    report.object_task = ot
        .into_iter()
        .map(|((group, category, task), v)| {
            let n = v.len() as f64;
            ObjectTaskRow {
                group,
                category,
                task,
                trials: v.len(),
                grasp_accuracy: v.iter().filter(|o| o.grasp_correct).count() as f64 / n,
                tog_accuracy: v.iter().filter(|o| o.tog_correct).count() as f64 / n,
            }
        })
        .collect();

    // Recognition by (group, category), labels at the split's granularity.
    let mut bc: Vec<((String, String), Vec<&TrialOutcome>)> = Vec::new();
    for o in &outcomes {
        let key = (group_of(&o.trial), o.trial.category.clone());
        match bc.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(o),
            None => bc.push((key, vec![o])),
        }
    }
    report.recognition_by_category = bc
        .into_iter()
        .map(|((group, category), v)| {
            let m = trial_metrics(&v);
            CategoryRow {
                group,
                category,
                trials: v.len(),
                accuracy: m.recognition_accuracy,
                f1: m.recognition_f1,
            }
        })
        .collect();

    // Segmentation per scene group: a scene belongs to a group when all its targets do.
    let mut scene_groups: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    for im in &ds.images {
        let labels: Vec<String> = trials
            .iter()
            .filter(|t| t.image_id == im.id)
            .map(&group_of)
            .collect();
        let multi = ds.annotations_of(im.id).filter(|a| !a.iscrowd).count() > 1;
        let s = if multi {
            "multi-object"
        } else {
            "single-object"
        };
        let mut keys = vec!["all".to_string(), format!("all/{s}")];
        if let Some(first) = labels.first() {
            if labels.iter().all(|l| l == first) {
                keys.push(first.clone());
                keys.push(format!("{first}/{s}"));
            }
        }
        for k in keys {
            scene_groups.entry(k).or_default().push(im.id);
        }
    }
    for (k, ids) in &scene_groups {
        report.segmentation.insert(
            k.clone(),
            segmentation_metrics(ds, ids, &segments, opts.use_cats)?,
        );
        // Only when the records carry the segmenter's output before SSF.
        if !segments_before_ssf.is_empty() {
            report.segmentation_before_ssf.insert(
                k.clone(),
                segmentation_metrics(ds, ids, &segments_before_ssf, opts.use_cats)?,
            );
        }
    }
    Ok(report)
}

/// Per-trial outcomes of `trials` (missing predictions score as failures).
pub fn score_trials(
    ds: &Dataset,
    trials: &[Trial],
    preds: &PredictionsFile,
    opts: &ScoreOptions,
    kind: SplitKind,
) -> Result<Vec<TrialOutcome>> {
    let mut by_key: HashMap<TrialKey, &TrialPrediction> = HashMap::new();
    let index: HashMap<TrialKey, usize> = trials
        .iter()
        .enumerate()
        .map(|(i, t)| (t.key(), i))
        .collect();
    for r in &preds.records {
        let key = TrialKey {
            image_id: r.image_id,
            annotation_id: r.annotation_id,
            task: r.task.clone(),
        };
        let bad = |field: &str, message: String| EvalError::Prediction {
            path: preds.path.clone(),
            line: r.line,
            record: format!(
                " (image {}, object {}, task {})",
                r.image_id, r.object, r.task
            ),
            field: field.into(),
            message,
        };
        if !index.contains_key(&key) {
            return Err(bad(
                "task",
                format!(
                    "no such trial: task {:?} is not applicable to object {:?} (annotation {})",
                    r.task, r.object, r.annotation_id
                ),
            ));
        }
        if by_key.insert(key, &r.prediction).is_some() {
            return Err(bad("(record)", "a second record for this trial".into()));
        }
    }
    let label_of = |a: &Annotation| -> String {
        ds.category_of(a)
            .map(|c| match kind {
                SplitKind::Category => c.supercategory.clone(),
                SplitKind::Subcategory => c.name.clone(),
            })
            .unwrap_or_default()
    };
    let mut out = Vec::with_capacity(trials.len());
    for t in trials {
        let target = ds.annotation(t.annotation_id).ok_or_else(|| {
            EvalError::Input(format!("trial {}: annotation vanished", t.describe()))
        })?;
        let image = ds
            .image(t.image_id)
            .ok_or_else(|| EvalError::Input(format!("trial {}: image vanished", t.describe())))?;
        let empty = TrialPrediction::default();
        let p = by_key.get(&t.key()).copied();
        let pred = p.unwrap_or(&empty);

        // Recognition.
        let mut recognized = None;
        if let Some(seg) = &pred.chosen_segment {
            let mut best = (0.0f64, None);
            for a in ds.annotations_of(t.image_id).filter(|a| !a.iscrowd) {
                let iou = seg.iou(&a.mask, false)?;
                if iou > best.0 {
                    best = (iou, Some(a));
                }
            }
            if best.0 >= metrics::RECOGNITION_IOU_THRESHOLD {
                recognized = best.1;
            }
        }
        // Ground-truth task region.
        let m = target.mask.decode()?;
        let mut affs = BTreeMap::new();
        for a in &target.affordances {
            affs.insert(a.name.clone(), a.mask.decode()?);
        }
        let rule = opts.tasks.rule(&t.task)?;
        let q = task_region(&m, &affs, rule)?.mask;
        let q_hat = match &pred.task_region {
            Some(r) => r.decode()?,
            None => BitMask::new(image.width, image.height),
        };
        let affordance_f1 = metrics::pixel_f1(q_hat.area(), q.area(), q_hat.intersection(&q)?);
        // Grasps.
        let gts: Vec<[f64; 5]> = target
            .grasps
            .iter()
            .map(|g| [g.cx, g.cy, g.w, g.h, g.theta_rad])
            .collect();
        let grasp_correct = match &pred.grasp {
            Some(g) => metrics::grasp_correct(g, &gts)?,
            None => false,
        };
        let tog_correct = grasp_correct
            && pred
                .grasp
                .as_ref()
                .and_then(|g| g.centre_pixel(image.width, image.height))
                .is_some_and(|(x, y)| q.get(x, y));
        out.push(TrialOutcome {
            trial: t.clone(),
            predicted: p.is_some(),
            recognised_annotation: recognized.map(|a| a.id),
            recognition_correct: recognized.is_some_and(|a| a.id == target.id),
            true_label: label_of(target),
            predicted_label: recognized.map(label_of),
            affordance_f1,
            grasp_correct,
            tog_correct,
            not_applicable: pred.not_applicable,
        });
    }
    Ok(out)
}

fn trial_metrics(v: &[&TrialOutcome]) -> TrialMetrics {
    let n = v.len().max(1) as f64;
    let pairs: Vec<(String, Option<String>)> = v
        .iter()
        .map(|o| (o.true_label.clone(), o.predicted_label.clone()))
        .collect();
    TrialMetrics {
        trials: v.len(),
        recognition_accuracy: v.iter().filter(|o| o.recognition_correct).count() as f64 / n,
        recognition_f1: metrics::macro_f1(&pairs),
        affordance_f1: v.iter().map(|o| o.affordance_f1).sum::<f64>() / n,
        grasp_accuracy: v.iter().filter(|o| o.grasp_correct).count() as f64 / n,
        tog_accuracy: v.iter().filter(|o| o.tog_correct).count() as f64 / n,
    }
}

/// The scene segments of each image: from the first record of the image that has them.
pub fn scene_segments(preds: &PredictionsFile) -> HashMap<i64, &[PredSegment]> {
    first_per_image(preds, |p| p.segments.as_deref())
}

/// The segmenter's output before SSF of each image, from the first record of
/// the image that has it (empty when no record has the field).
pub fn scene_segments_before_ssf(preds: &PredictionsFile) -> HashMap<i64, &[PredSegment]> {
    first_per_image(preds, |p| p.segments_before_ssf.as_deref())
}

fn first_per_image<'a>(
    preds: &'a PredictionsFile,
    field: impl Fn(&'a TrialPrediction) -> Option<&'a [PredSegment]>,
) -> HashMap<i64, &'a [PredSegment]> {
    let mut out: HashMap<i64, &[PredSegment]> = HashMap::new();
    for r in &preds.records {
        if let Some(s) = field(&r.prediction) {
            out.entry(r.image_id).or_insert(s);
        }
    }
    out
}

/// COCO segm stats and mean best IoU over the images `ids`.
pub fn segmentation_metrics(
    ds: &Dataset,
    ids: &[i64],
    segments: &HashMap<i64, &[PredSegment]>,
    use_cats: bool,
) -> Result<SegmentationMetrics> {
    let cat_ids: Vec<i64> = ds.categories.iter().map(|c| c.id).collect();
    let pooled_cat = cat_ids.iter().copied().min().unwrap_or(0);
    let mut images = Vec::with_capacity(ids.len());
    let (mut iou_sum, mut n_gt) = (0.0, 0usize);
    for &id in ids {
        let gts: Vec<GtInstance> = ds
            .annotations_of(id)
            .map(|a| GtInstance {
                id: a.id,
                category_id: a.category_id,
                mask: a.mask.clone(),
                area: a.area,
                iscrowd: a.iscrowd,
            })
            .collect();
        let segs: &[PredSegment] = segments.get(&id).copied().unwrap_or(&[]);
        let mut dts = Vec::with_capacity(segs.len());
        for (i, s) in segs.iter().enumerate() {
            let category_id = if use_cats {
                s.category_id.ok_or_else(|| {
                    EvalError::Input(format!(
                        "image {id}: segments[{i}] has no category_id, needed for per-category AP"
                    ))
                })?
            } else {
                pooled_cat
            };
            dts.push(DtInstance {
                category_id,
                mask: s.mask.clone(),
                score: s.score,
            });
        }
        for g in gts.iter().filter(|g| !g.iscrowd) {
            let mut best = 0.0f64;
            for s in segs {
                best = best.max(s.mask.iou(&g.mask, false)?);
            }
            iou_sum += best;
            n_gt += 1;
        }
        images.push(ImageInstances {
            image_id: id,
            gts,
            dts,
        });
    }
    let stats = cocoeval::evaluate(&images, &cat_ids, use_cats)?;
    Ok(SegmentationMetrics {
        images: ids.len(),
        instances: n_gt,
        mean_best_iou: if n_gt == 0 {
            0.0
        } else {
            iou_sum / n_gt as f64
        },
        coco: stats,
    })
}
