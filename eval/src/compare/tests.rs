#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

use super::*;
use crate::cocoeval::CocoStats;
use crate::report::{CategoryRow, ObjectTaskRow as ReportObjectTaskRow};

fn metrics(x: f64) -> TrialMetrics {
    TrialMetrics {
        trials: 3,
        recognition_accuracy: x,
        recognition_f1: x / 2.0,
        affordance_f1: x / 3.0,
        grasp_accuracy: x / 4.0,
        tog_accuracy: x / 5.0,
    }
}

fn seg(x: f64) -> SegmentationMetrics {
    let a = [x; 12];
    SegmentationMetrics {
        images: 2,
        instances: 3,
        mean_best_iou: x,
        coco: CocoStats {
            ap: a[0],
            ap50: a[1],
            ap75: a[2],
            ap_small: a[3],
            ap_medium: a[4],
            ap_large: a[5],
            ar1: a[6],
            ar10: a[7],
            ar100: a[8],
            ar_small: a[9],
            ar_medium: a[10],
            ar_large: a[11],
        },
    }
}

/// A report whose numbers all derive from `x`, with the groups in `groups`.
fn report(x: f64, groups: &[&str], before_ssf: bool) -> Report {
    let tm: BTreeMap<String, TrialMetrics> =
        groups.iter().map(|g| (g.to_string(), metrics(x))).collect();
    let sg: BTreeMap<String, SegmentationMetrics> =
        groups.iter().map(|g| (g.to_string(), seg(x))).collect();
    Report {
        annotations: "annotations.json".into(),
        split_kind: SplitKind::Category,
        class_agnostic_ap: true,
        trials: 6,
        trials_predicted: 6,
        trials_not_applicable: 0,
        truncated_line_ignored: None,
        segmentation_before_ssf: if before_ssf {
            sg.iter()
                .map(|(k, v)| (k.clone(), seg(v.mean_best_iou / 2.0)))
                .collect()
        } else {
            BTreeMap::new()
        },
        segmentation: sg,
        trial_metrics: tm,
        object_task: groups
            .iter()
            .filter(|g| !g.contains('/') && **g != "all")
            .map(|g| ReportObjectTaskRow {
                group: g.to_string(),
                category: "hammer".into(),
                task: "hitting".into(),
                trials: 3,
                grasp_accuracy: x,
                tog_accuracy: x / 2.0,
            })
            .collect(),
        recognition_by_category: vec![CategoryRow {
            group: "KC-KSC".into(),
            category: "hammer".into(),
            trials: 3,
            accuracy: x,
            f1: x / 2.0,
        }],
    }
}

fn run(framework: &str, dir: &str, dataset: Option<&str>, report: Report) -> RunReport {
    RunReport {
        framework: framework.into(),
        dir: dir.into(),
        stages: StageNames {
            segmenter: "sam-amg".into(),
            recognizer: "clip-zero-shot".into(),
            affordance: "affcorrs".into(),
            proposer: "antipodal".into(),
        },
        dataset: dataset.map(String::from),
        report,
    }
}

#[test]
fn every_cell_is_the_runs_own_number_and_missing_ones_are_not_recorded() {
    let a = report(
        0.8,
        &["all", "KC-KSC", "UC-USC", "UC-USC/multi-object"],
        true,
    );
    let b = report(0.4, &["all", "KC-KSC"], false);
    let runs = [
        run("binary-tog", "runs/b", Some("d1"), a.clone()),
        run("standard-tog", "runs/s", Some("d1"), b.clone()),
    ];
    let c = Comparison::new(&runs).unwrap();
    let groups: Vec<&str> = c.trial_metrics.iter().map(|r| r.group.as_str()).collect();
    assert_eq!(groups, ["all", "KC-KSC", "UC-USC", "UC-USC/multi-object"]);
    for row in &c.trial_metrics {
        assert_eq!(
            row.cells["binary-tog"].as_ref(),
            a.trial_metrics.get(&row.group)
        );
        assert_eq!(
            row.cells["standard-tog"].as_ref(),
            b.trial_metrics.get(&row.group)
        );
    }
    for row in &c.segmentation {
        assert_eq!(
            row.with_ssf["binary-tog"].as_ref(),
            a.segmentation.get(&row.group)
        );
        assert_eq!(
            row.without_ssf["binary-tog"].as_ref(),
            a.segmentation_before_ssf.get(&row.group)
        );
        assert_eq!(row.without_ssf["standard-tog"], None);
    }
    let uc = c.object_task.iter().find(|r| r.group == "UC-USC").unwrap();
    assert_eq!(uc.cells["standard-tog"], None);
    assert_eq!(
        uc.cells["binary-tog"].unwrap().tog_accuracy,
        a.object_task[1].tog_accuracy
    );
    assert_eq!(c.subsplits(), ["all", "KC-KSC", "UC-USC"]);
    let md = c.to_markdown();
    assert!(
        md.contains("| UC-USC | standard-tog | not recorded |"),
        "{md}"
    );
    assert!(md.contains("| all | binary-tog | sam-amg + SSF |"), "{md}");
    assert!(
        md.contains("| all | standard-tog | sam-amg | not recorded |"),
        "{md}"
    );
    assert!(md.contains("| Group | Object | Task | N | binary-tog | standard-tog |"));
    // The chart has a bar group per subsplit and is not blank.
    let img = c.tog_accuracy_chart();
    assert!(img.pixels().any(|p| *p == crate::chart::series_colour(0)));
    assert!(img.pixels().any(|p| *p == crate::chart::series_colour(1)));
}

#[test]
fn runs_on_other_data_or_scored_otherwise_are_refused() {
    let a = report(0.8, &["all"], false);
    let err = Comparison::new(&[
        run("binary-tog", "x", Some("aaaa"), a.clone()),
        run("os-tog", "y", Some("bbbb"), a.clone()),
    ])
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("different datasets") && err.contains("one `tog report` per split"),
        "{err}"
    );
    let mut fewer = a.clone();
    fewer.trials = 5;
    let err = Comparison::new(&[
        run("binary-tog", "x", None, a.clone()),
        run("os-tog", "y", None, fewer),
    ])
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("6 trials") && err.contains("5 trials"),
        "{err}"
    );
    let mut per_cat = a.clone();
    per_cat.class_agnostic_ap = false;
    let err = Comparison::new(&[
        run("binary-tog", "x", Some("d"), a.clone()),
        run("os-tog", "y", Some("d"), per_cat),
    ])
    .unwrap_err()
    .to_string();
    assert!(err.contains("scored differently"), "{err}");
    let err = Comparison::new(&[
        run("binary-tog", "x", Some("d"), a.clone()),
        run("binary-tog", "x", Some("d"), a.clone()),
    ])
    .unwrap_err()
    .to_string();
    assert!(err.contains("given twice"), "{err}");
    assert!(Comparison::new(&[]).is_err());
}

#[test]
fn runs_sharing_a_framework_are_told_apart_and_old_runs_get_a_note() {
    let mut a = report(0.8, &["all"], false);
    a.trials_predicted = 4;
    let c = Comparison::new(&[
        run("os-tog", "runs/one", None, a.clone()),
        run(
            "os-tog",
            "runs/two",
            Some("d"),
            report(0.5, &["all"], false),
        ),
    ])
    .unwrap();
    let labels: Vec<&str> = c.runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(labels, ["os-tog (runs/one)", "os-tog (runs/two)"]);
    assert!(c
        .notes
        .iter()
        .any(|n| n.contains("does not record its dataset")));
    assert!(c.notes.iter().any(|n| n.contains("4 of 6 trials")));
}
