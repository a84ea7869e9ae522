//! The evaluation report: JSON (serde) and a markdown rendering.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::{Deserialize, Serialize};

use crate::cocoeval::CocoStats;
use crate::trials::SplitKind;

/// Segmentation metrics over a group of scenes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentationMetrics {
    /// Scenes in the group.
    pub images: usize,
    /// Non-crowd ground-truth instances.
    pub instances: usize,
    /// Mean over instances of the best IoU with any predicted segment (0 when none).
    pub mean_best_iou: f64,
    /// pycocotools COCOeval segm stats.
    pub coco: CocoStats,
}

/// Trial metrics over a group of trials (fractions in [0, 1]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialMetrics {
    /// Trials in the group.
    pub trials: usize,
    /// Fraction whose chosen segment recognizes the target.
    pub recognition_accuracy: f64,
    /// Macro F1 of recognition labels.
    pub recognition_f1: f64,
    /// Mean affordance pixel F1.
    pub affordance_f1: f64,
    /// Fraction with a correct grasp.
    pub grasp_accuracy: f64,
    /// Fraction with a correct task-oriented grasp.
    pub tog_accuracy: f64,
}

/// One row of the per object × task table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectTaskRow {
    /// Subsplit (category split) or KC/UC (subcategory split).
    pub group: String,
    /// Object category (super-category).
    pub category: String,
    /// Task.
    pub task: String,
    /// Trials.
    pub trials: usize,
    /// Grasp accuracy.
    pub grasp_accuracy: f64,
    /// Task-oriented grasp accuracy.
    pub tog_accuracy: f64,
}

/// One row of the recognition-by-category table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CategoryRow {
    /// Subsplit or KC/UC.
    pub group: String,
    /// Category.
    pub category: String,
    /// Trials.
    pub trials: usize,
    /// Recognition accuracy.
    pub accuracy: f64,
    /// Macro F1 over the category's labels (subcategories in the subcategory split).
    pub f1: f64,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Annotation file name.
    pub annotations: String,
    /// Split kind used for groups and labels.
    pub split_kind: SplitKind,
    /// Whether AP pooled all categories (`useCats = 0`).
    pub class_agnostic_ap: bool,
    /// Trials enumerated.
    pub trials: usize,
    /// Trials with a prediction record.
    pub trials_predicted: usize,
    /// Trials whose record says the pipeline cannot answer them by design
    /// (Standard-TOG on a category its classifier does not know): counted in
    /// `trials`, left out of every metric (the paper reports them apart).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub trials_not_applicable: usize,
    /// Line number of a truncated last line that was ignored.
    pub truncated_line_ignored: Option<usize>,
    /// Segmentation by scene group (`all`, `all/single-object`, subsplit, subsplit/…).
    pub segmentation: BTreeMap<String, SegmentationMetrics>,
    /// The same for the segmenter's output before SSF (the paper's "SAM"
    /// row beside "SAM + SSF"), when the predictions carry it
    /// (`segments_before_ssf`); empty otherwise.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub segmentation_before_ssf: BTreeMap<String, SegmentationMetrics>,
    /// Trial metrics by group.
    pub trial_metrics: BTreeMap<String, TrialMetrics>,
    /// Per object × task accuracies.
    pub object_task: Vec<ObjectTaskRow>,
    /// Recognition by category.
    pub recognition_by_category: Vec<CategoryRow>,
}

/// Display order of group keys: `all` first, then the paper's subsplit order.
fn group_rank(key: &str) -> (usize, usize, String) {
    let (head, tail) = key.split_once('/').unwrap_or((key, ""));
    let h = ["all", "KC-KSC", "KC-USC", "UC-USC", "KC", "UC"]
        .iter()
        .position(|x| *x == head)
        .unwrap_or(9);
    let t = ["", "single-object", "multi-object"]
        .iter()
        .position(|x| *x == tail)
        .unwrap_or(9);
    (h, t, key.to_string())
}

fn ordered<V>(m: &BTreeMap<String, V>) -> Vec<(&String, &V)> {
    let mut v: Vec<_> = m.iter().collect();
    v.sort_by_key(|(k, _)| group_rank(k));
    v
}

/// Group keys in display order (`all` first, then the paper's subsplits).
pub(crate) fn sort_groups(keys: &mut [String]) {
    keys.sort_by_key(|k| group_rank(k));
}

/// A fraction in [0, 1] to three decimals.
pub(crate) fn f3(x: f64) -> String {
    format!("{x:.3}")
}

/// A fraction in [0, 1] as a percentage to one decimal.
pub(crate) fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// The cells of a segmentation row after its label: N, IoU, AP, AP50, AP75, APs, APm, APl.
pub(crate) fn segmentation_cells(m: &SegmentationMetrics) -> [String; 8] {
    let c = &m.coco;
    [
        m.images.to_string(),
        f3(m.mean_best_iou),
        f3(c.ap),
        f3(c.ap50),
        f3(c.ap75),
        f3(c.ap_small),
        f3(c.ap_medium),
        f3(c.ap_large),
    ]
}

/// The cells of a trial-metrics row after its label: N, recognition accuracy
/// and F1, affordance F1, grasp and TOG accuracy (%).
pub(crate) fn trial_cells(m: &TrialMetrics) -> [String; 6] {
    [
        m.trials.to_string(),
        f3(m.recognition_accuracy),
        f3(m.recognition_f1),
        f3(m.affordance_f1),
        pct(m.grasp_accuracy),
        pct(m.tog_accuracy),
    ]
}

impl Report {
    /// Markdown tables: segmentation, trial metrics, object × task, recognition by category.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# TD-TOG evaluation: {} ({} split)\n\n{} trials, {} with predictions.\n",
            self.annotations,
            match self.split_kind {
                SplitKind::Category => "category",
                SplitKind::Subcategory => "subcategory",
            },
            self.trials,
            self.trials_predicted
        );
        if self.trials_not_applicable > 0 {
            let _ = writeln!(
                s,
                "{} trials not applicable to this pipeline (its classifier does not know the category, or its affordance stage lacks the task's affordance): left out of the metrics below.\n",
                self.trials_not_applicable
            );
        }
        let _ = writeln!(
            s,
            "## Segmentation ({})\n",
            if self.class_agnostic_ap {
                "class-agnostic AP"
            } else {
                "per-category AP"
            }
        );
        let _ = writeln!(s, "| Scenes | N | IoU | AP | AP50 | AP75 | APs | APm | APl |\n|---|---|---|---|---|---|---|---|---|");
        for (k, m) in ordered(&self.segmentation) {
            let _ = writeln!(s, "| {k} | {} |", segmentation_cells(m).join(" | "));
        }
        if !self.segmentation_before_ssf.is_empty() {
            let _ = writeln!(s, "\n## Segmentation before SSF (the segmenter's own output)\n\n| Scenes | N | IoU | AP | AP50 | AP75 | APs | APm | APl |\n|---|---|---|---|---|---|---|---|---|");
            for (k, m) in ordered(&self.segmentation_before_ssf) {
                let _ = writeln!(s, "| {k} | {} |", segmentation_cells(m).join(" | "));
            }
        }
        let _ = writeln!(s, "\n## Trials\n\n| Trials | N | Recognition acc | Recognition F1 | Affordance F1 | Grasp acc (%) | TOG acc (%) |\n|---|---|---|---|---|---|---|");
        for (k, m) in ordered(&self.trial_metrics) {
            let _ = writeln!(s, "| {k} | {} |", trial_cells(m).join(" | "));
        }
        let _ = writeln!(s, "\n## Task-oriented grasp accuracy by object and task\n\n| Group | Object | Task | N | Grasp acc (%) | TOG acc (%) |\n|---|---|---|---|---|---|");
        for r in &self.object_task {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r.group,
                r.category,
                r.task,
                r.trials,
                pct(r.grasp_accuracy),
                pct(r.tog_accuracy)
            );
        }
        let _ = writeln!(s, "\n## Object recognition by category\n\n| Group | Category | N | Accuracy | F1 |\n|---|---|---|---|---|");
        for r in &self.recognition_by_category {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} |",
                r.group,
                r.category,
                r.trials,
                f3(r.accuracy),
                f3(r.f1)
            );
        }
        s
    }
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}
