//! Scores the mini-datasets of `tools/parity/eval.py` and compares every
//! number with pycocotools (COCOeval segm) and the Python reference of the
//! trial metrics (shapely rotated IoU), to 1e-6.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;

use serde_json::Value;
use tog_eval::annotations::Dataset;
use tog_eval::predictions;
use tog_eval::score::{scene_segments, score, score_trials, segmentation_metrics, ScoreOptions};
use tog_eval::trials::{enumerate_trials, SplitKind};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/eval")
        .join(name)
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-6, "{what}: ours {a} vs reference {b}");
}

fn check(name: &str, kind: SplitKind) {
    let ds = Dataset::load(&fixture(&format!("{name}.annotations.json"))).unwrap();
    let preds =
        predictions::read(&fixture(&format!("{name}.predictions.jsonl")), &ds, false).unwrap();
    let exp: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture(&format!("{name}.expected.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(SplitKind::detect(&ds), kind);
    let opts = ScoreOptions::default();
    let report = score(&ds, &preds, &opts).unwrap();
    assert_eq!(report.split_kind, kind);

    // Per-trial outcomes, in enumeration order.
    let trials = enumerate_trials(&ds, &opts.tasks, &opts.split);
    let outcomes = score_trials(&ds, &trials, &preds, &opts, kind).unwrap();
    let et = exp["trials"].as_array().unwrap();
    assert_eq!(outcomes.len(), et.len(), "{name}: trial count");
    for (o, e) in outcomes.iter().zip(et) {
        let what = format!("{name}: {}", o.trial.describe());
        assert_eq!(o.trial.image_id, e["image_id"].as_i64().unwrap(), "{what}");
        assert_eq!(
            o.trial.annotation_id,
            e["annotation_id"].as_i64().unwrap(),
            "{what}"
        );
        assert_eq!(o.trial.task, e["task"].as_str().unwrap(), "{what}");
        let group = match kind {
            SplitKind::Category => o.trial.subsplit.label().to_string(),
            SplitKind::Subcategory => {
                (if o.trial.known_category { "KC" } else { "UC" }).to_string()
            }
        };
        assert_eq!(group, e["group"].as_str().unwrap(), "{what}: group");
        assert_eq!(
            o.trial.multi_object,
            e["multi"].as_bool().unwrap(),
            "{what}: multi"
        );
        assert_eq!(
            o.predicted,
            e["predicted"].as_bool().unwrap(),
            "{what}: predicted"
        );
        assert_eq!(
            o.recognised_annotation,
            e["recognised_annotation"].as_i64(),
            "{what}: recognized"
        );
        assert_eq!(
            o.recognition_correct,
            e["recognition_correct"].as_bool().unwrap(),
            "{what}"
        );
        assert_eq!(o.true_label, e["true_label"].as_str().unwrap(), "{what}");
        assert_eq!(
            o.predicted_label.as_deref(),
            e["predicted_label"].as_str(),
            "{what}"
        );
        close(
            o.affordance_f1,
            e["affordance_f1"].as_f64().unwrap(),
            &format!("{what}: affordance F1"),
        );
        assert_eq!(
            o.grasp_correct,
            e["grasp_correct"].as_bool().unwrap(),
            "{what}: grasp"
        );
        assert_eq!(
            o.tog_correct,
            e["tog_correct"].as_bool().unwrap(),
            "{what}: tog"
        );
    }

    // Group trial metrics.
    let em = exp["trial_metrics"].as_object().unwrap();
    assert_eq!(report.trial_metrics.len(), em.len(), "{name}: trial groups");
    for (k, e) in em {
        let m = report
            .trial_metrics
            .get(k)
            .unwrap_or_else(|| panic!("{name}: no group {k}"));
        assert_eq!(m.trials as u64, e["trials"].as_u64().unwrap());
        close(
            m.recognition_accuracy,
            e["recognition_accuracy"].as_f64().unwrap(),
            &format!("{name} {k} rec acc"),
        );
        close(
            m.recognition_f1,
            e["recognition_f1"].as_f64().unwrap(),
            &format!("{name} {k} rec F1"),
        );
        close(
            m.affordance_f1,
            e["affordance_f1"].as_f64().unwrap(),
            &format!("{name} {k} aff F1"),
        );
        close(
            m.grasp_accuracy,
            e["grasp_accuracy"].as_f64().unwrap(),
            &format!("{name} {k} grasp"),
        );
        close(
            m.tog_accuracy,
            e["tog_accuracy"].as_f64().unwrap(),
            &format!("{name} {k} tog"),
        );
    }

    // Segmentation: COCOeval stats (class-agnostic in the report; per category directly).
    let es = exp["segmentation"].as_object().unwrap();
    assert_eq!(report.segmentation.len(), es.len(), "{name}: scene groups");
    let segs = scene_segments(&preds);
    for (k, e) in es {
        let m = report
            .segmentation
            .get(k)
            .unwrap_or_else(|| panic!("{name}: no scene group {k}"));
        assert_eq!(m.images as u64, e["images"].as_u64().unwrap(), "{name} {k}");
        assert_eq!(
            m.instances as u64,
            e["instances"].as_u64().unwrap(),
            "{name} {k}"
        );
        close(
            m.mean_best_iou,
            e["mean_best_iou"].as_f64().unwrap(),
            &format!("{name} {k} mean IoU"),
        );
        let want: Vec<f64> = e["coco_class_agnostic"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (i, (a, b)) in m.coco.to_array().iter().zip(&want).enumerate() {
            close(*a, *b, &format!("{name} {k} class-agnostic stats[{i}]"));
        }
        // The same image set with useCats = 1.
        let ids: Vec<i64> = ds
            .images
            .iter()
            .map(|im| im.id)
            .filter(|id| scene_in_group(&ds, *id, k, &trials, kind))
            .collect();
        assert_eq!(ids.len(), m.images, "{name} {k}: scene selection");
        let pc = segmentation_metrics(&ds, &ids, &segs, true).unwrap();
        let want: Vec<f64> = e["coco_per_category"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (i, (a, b)) in pc.coco.to_array().iter().zip(&want).enumerate() {
            close(*a, *b, &format!("{name} {k} per-category stats[{i}]"));
        }
    }

    // Object × task and recognition-by-category tables.
    let eo = exp["object_task"].as_object().unwrap();
    assert_eq!(report.object_task.len(), eo.len());
    for r in &report.object_task {
        let e = &eo[&format!("{}/{}/{}", r.group, r.category, r.task)];
        assert_eq!(r.trials as u64, e["trials"].as_u64().unwrap());
        close(
            r.grasp_accuracy,
            e["grasp_accuracy"].as_f64().unwrap(),
            "object-task grasp",
        );
        close(
            r.tog_accuracy,
            e["tog_accuracy"].as_f64().unwrap(),
            "object-task tog",
        );
    }
    let ec = exp["recognition_by_category"].as_object().unwrap();
    assert_eq!(report.recognition_by_category.len(), ec.len());
    for r in &report.recognition_by_category {
        let e = &ec[&format!("{}/{}", r.group, r.category)];
        assert_eq!(r.trials as u64, e["trials"].as_u64().unwrap());
        close(
            r.accuracy,
            e["accuracy"].as_f64().unwrap(),
            "by-category accuracy",
        );
        close(r.f1, e["f1"].as_f64().unwrap(), "by-category F1");
    }
}

/// Whether scene `id` is in scene group `key` (the rule of `score`).
fn scene_in_group(
    ds: &Dataset,
    id: i64,
    key: &str,
    trials: &[tog_eval::trials::Trial],
    kind: SplitKind,
) -> bool {
    let labels: Vec<String> = trials
        .iter()
        .filter(|t| t.image_id == id)
        .map(|t| match kind {
            SplitKind::Category => t.subsplit.label().to_string(),
            SplitKind::Subcategory => (if t.known_category { "KC" } else { "UC" }).to_string(),
        })
        .collect();
    let multi = ds.annotations_of(id).filter(|a| !a.iscrowd).count() > 1;
    let s = if multi {
        "multi-object"
    } else {
        "single-object"
    };
    let mut keys = vec!["all".to_string(), format!("all/{s}")];
    if let Some(f) = labels.first() {
        if labels.iter().all(|l| l == f) {
            keys.push(f.clone());
            keys.push(format!("{f}/{s}"));
        }
    }
    keys.iter().any(|k| k == key)
}

#[test]
fn category_split_matches_pycocotools_and_python_reference() {
    check("category", SplitKind::Category);
}

#[test]
fn subcategory_split_matches_pycocotools_and_python_reference() {
    check("subcategory", SplitKind::Subcategory);
}
