//! Several runs' reports side by side, as the paper compares its frameworks
//! (`tog report RUN_DIR…`): overall metrics by subsplit and scene type
//! (its Tables 4–5), segmentation before and after SSF (Table 3), TOG
//! accuracy per object × task (Tables 6–7) and recognition by category —
//! by subcategory label in the subcategory split (Tables 8–9) — plus a bar
//! chart of TOG accuracy per subsplit.
//!
//! Nothing is scored here: every number is the run's own [`Report`] (what
//! `tog eval` and `tog score` computed), placed in a table. A number a run
//! does not have is `None` in the JSON and "not recorded" in the markdown.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::Serialize;
use tog_engine::types::StageNames;

use crate::chart::{self, Series};
use crate::report::{
    f3, pct, segmentation_cells, sort_groups, trial_cells, Report, SegmentationMetrics,
    TrialMetrics,
};
use crate::trials::SplitKind;
use crate::{EvalError, Result};

/// What a table cell says for a number a run does not have.
pub const NOT_RECORDED: &str = "not recorded";

/// One run to compare: what `tog eval --framework` left in its directory.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The framework's name (`framework.json`'s `framework`).
    pub framework: String,
    /// The run directory, as given.
    pub dir: String,
    /// The four stages that ran.
    pub stages: StageNames,
    /// A digest of the annotation file the run was scored on, when the run
    /// recorded one (`framework.json`'s `dataset.annotations_sha256`).
    pub dataset: Option<String>,
    /// The run's report (`report.json`).
    pub report: Report,
}

/// A run as the comparison lists it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// The column label: the framework's name, with the run directory when
    /// two runs share a framework.
    pub label: String,
    /// The framework's name.
    pub framework: String,
    /// The run directory.
    pub dir: String,
    /// The four stages that ran.
    pub stages: StageNames,
    /// Trials enumerated.
    pub trials: usize,
    /// Trials with a record.
    pub trials_predicted: usize,
    /// Trials the framework cannot answer by design (left out of the metrics).
    pub trials_not_applicable: usize,
}

/// Per run label, the run's value (`None`: not recorded).
pub type Cells<T> = BTreeMap<String, Option<T>>;

/// A row of values keyed by scene or trial group (`all`, `KC-USC/multi-object`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupRow<T> {
    /// The group.
    pub group: String,
    /// Each run's value.
    pub cells: Cells<T>,
}

/// Segmentation of one scene group, after and before SSF.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentationRow {
    /// The scene group.
    pub group: String,
    /// The segments after SSF (what recognition sees).
    pub with_ssf: Cells<SegmentationMetrics>,
    /// The segmenter's own output.
    pub without_ssf: Cells<SegmentationMetrics>,
}

/// One object × task cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObjectTaskCell {
    /// Trials.
    pub trials: usize,
    /// Grasp accuracy.
    pub grasp_accuracy: f64,
    /// Task-oriented grasp accuracy.
    pub tog_accuracy: f64,
}

/// TOG accuracy of one (group, object, task).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectTaskRow {
    /// Subsplit (category split) or KC/UC (subcategory split).
    pub group: String,
    /// Object category.
    pub category: String,
    /// Task.
    pub task: String,
    /// Each run's value.
    pub cells: Cells<ObjectTaskCell>,
}

/// One recognition cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecognitionCell {
    /// Trials.
    pub trials: usize,
    /// Recognition accuracy.
    pub accuracy: f64,
    /// Macro F1 over the category's labels (subcategories in the subcategory split).
    pub f1: f64,
}

/// Recognition of one (group, category).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecognitionRow {
    /// Subsplit or KC/UC.
    pub group: String,
    /// Category.
    pub category: String,
    /// Each run's value.
    pub cells: Cells<RecognitionCell>,
}

/// The side-by-side tables of several runs on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// The annotation file's name.
    pub annotations: String,
    /// The split kind.
    pub split_kind: SplitKind,
    /// Whether segmentation AP pooled all categories.
    pub class_agnostic_ap: bool,
    /// The runs, in the order given (the tables' column order).
    pub runs: Vec<RunSummary>,
    /// Remarks on the inputs (incomplete runs, datasets checked by name only).
    pub notes: Vec<String>,
    /// Trial metrics by trial group.
    pub trial_metrics: Vec<GroupRow<TrialMetrics>>,
    /// Segmentation by scene group.
    pub segmentation: Vec<SegmentationRow>,
    /// Per object × task accuracies.
    pub object_task: Vec<ObjectTaskRow>,
    /// Recognition by category.
    pub recognition: Vec<RecognitionRow>,
}

/// The column labels: the framework's name, or `name (dir)` for runs that share one.
fn labels(runs: &[RunReport]) -> Result<Vec<String>> {
    for (i, a) in runs.iter().enumerate() {
        if let Some(b) = runs[i + 1..].iter().find(|b| b.dir == a.dir) {
            return Err(EvalError::Input(format!(
                "the run directory {} is given twice; name each run once",
                b.dir
            )));
        }
    }
    Ok(runs
        .iter()
        .map(|r| {
            if runs.iter().filter(|o| o.framework == r.framework).count() > 1 {
                format!("{} ({})", r.framework, r.dir)
            } else {
                r.framework.clone()
            }
        })
        .collect())
}

/// Checks that every run was scored on the same dataset the same way.
fn check_same_dataset(runs: &[RunReport], notes: &mut Vec<String>) -> Result<()> {
    let Some(first) = runs.first() else {
        return Err(EvalError::Input("no run to report on".into()));
    };
    let fix = "report runs of one split together (one `tog report` per split)";
    for r in &runs[1..] {
        let (a, b) = (&first.report, &r.report);
        match (&first.dataset, &r.dataset) {
            (Some(x), Some(y)) if x != y => {
                return Err(EvalError::Input(format!(
                    "{} and {} ran on different datasets (their annotation files differ: SHA-256 {}… and {}…); {fix}",
                    first.dir,
                    r.dir,
                    x.get(..12).unwrap_or(x),
                    y.get(..12).unwrap_or(y)
                )))
            }
            (Some(_), Some(_)) => {}
            _ => {
                let old = if first.dataset.is_none() { first } else { r };
                let note = format!(
                    "{}'s framework.json does not record its dataset (a run made before tog recorded it): \
                     the runs were compared by annotation file name, split kind and trial count only",
                    old.dir
                );
                if !notes.contains(&note) {
                    notes.push(note);
                }
            }
        }
        if a.annotations != b.annotations || a.split_kind != b.split_kind || a.trials != b.trials {
            return Err(EvalError::Input(format!(
                "{} and {} ran on different datasets ({} with {} trials, {} split; {} with {} trials, {} split); {fix}",
                first.dir,
                r.dir,
                a.annotations,
                a.trials,
                split_name(a.split_kind),
                b.annotations,
                b.trials,
                split_name(b.split_kind)
            )));
        }
        if a.class_agnostic_ap != b.class_agnostic_ap {
            return Err(EvalError::Input(format!(
                "{} and {} were scored differently (class-agnostic AP in one, per-category AP in the other); \
                 score both the same way (`tog score` with or without --per-category-ap)",
                first.dir, r.dir
            )));
        }
    }
    Ok(())
}

fn split_name(k: SplitKind) -> &'static str {
    match k {
        SplitKind::Category => "category",
        SplitKind::Subcategory => "subcategory",
    }
}

/// The union of `keys` over runs, in display order.
fn groups<'a>(keys: impl Iterator<Item = &'a String>) -> Vec<String> {
    let mut g: Vec<String> = keys.cloned().collect();
    g.sort();
    g.dedup();
    sort_groups(&mut g);
    g
}

/// Rows keyed by `key`, in first-seen order over the runs, grouped by trial
/// group in display order.
fn keyed_rows<K: Clone + PartialEq, T>(
    runs: &[RunReport],
    labels: &[String],
    rows_of: impl Fn(&Report) -> Vec<(K, T)>,
    group_of: impl Fn(&K) -> &str,
) -> Vec<(K, Cells<T>)> {
    let mut out: Vec<(K, Cells<T>)> = Vec::new();
    for (r, label) in runs.iter().zip(labels) {
        for (k, v) in rows_of(&r.report) {
            let i = match out.iter().position(|(o, _)| *o == k) {
                Some(i) => i,
                None => {
                    let empty = labels.iter().map(|l| (l.clone(), None)).collect();
                    out.push((k, empty));
                    out.len() - 1
                }
            };
            out[i].1.insert(label.clone(), Some(v));
        }
    }
    let mut order: Vec<String> = out.iter().map(|(k, _)| group_of(k).to_string()).collect();
    sort_groups(&mut order);
    order.dedup();
    let rank = |k: &K| {
        order
            .iter()
            .position(|g| g == group_of(k))
            .unwrap_or(order.len())
    };
    out.sort_by_key(|(k, _)| rank(k));
    out
}

impl Comparison {
    /// Places the runs' reports side by side. Errors when the runs were not
    /// on one dataset or not scored alike, or a directory is given twice.
    pub fn new(runs: &[RunReport]) -> Result<Self> {
        let mut notes = Vec::new();
        check_same_dataset(runs, &mut notes)?;
        let labels = labels(runs)?;
        let first = &runs[0].report;
        for (r, l) in runs.iter().zip(&labels) {
            let rep = &r.report;
            if rep.trials_predicted < rep.trials {
                notes.push(format!(
                    "{l}: {} of {} trials have a record (an unfinished run); the others score as failures",
                    rep.trials_predicted, rep.trials
                ));
            }
            if rep.trials_not_applicable > 0 {
                notes.push(format!(
                    "{l}: {} trials are not applicable (categories its classifier does not know) and left out of its metrics",
                    rep.trials_not_applicable
                ));
            }
        }
        let cells = |f: &dyn Fn(&Report) -> Option<SegmentationMetrics>| -> Cells<_> {
            runs.iter()
                .zip(&labels)
                .map(|(r, l)| (l.clone(), f(&r.report)))
                .collect()
        };
        let trial_metrics = groups(runs.iter().flat_map(|r| r.report.trial_metrics.keys()))
            .into_iter()
            .map(|g| GroupRow {
                cells: runs
                    .iter()
                    .zip(&labels)
                    .map(|(r, l)| (l.clone(), r.report.trial_metrics.get(&g).cloned()))
                    .collect(),
                group: g,
            })
            .collect();
        let segmentation = groups(runs.iter().flat_map(|r| {
            r.report
                .segmentation
                .keys()
                .chain(r.report.segmentation_before_ssf.keys())
        }))
        .into_iter()
        .map(|g| SegmentationRow {
            with_ssf: cells(&|rep| rep.segmentation.get(&g).cloned()),
            without_ssf: cells(&|rep| rep.segmentation_before_ssf.get(&g).cloned()),
            group: g,
        })
        .collect();
        let object_task = keyed_rows(
            runs,
            &labels,
            |rep| {
                rep.object_task
                    .iter()
                    .map(|o| {
                        let key = (o.group.clone(), o.category.clone(), o.task.clone());
                        let cell = ObjectTaskCell {
                            trials: o.trials,
                            grasp_accuracy: o.grasp_accuracy,
                            tog_accuracy: o.tog_accuracy,
                        };
                        (key, cell)
                    })
                    .collect()
            },
            |k| k.0.as_str(),
        )
        .into_iter()
        .map(|((group, category, task), cells)| ObjectTaskRow {
            group,
            category,
            task,
            cells,
        })
        .collect();
        let recognition = keyed_rows(
            runs,
            &labels,
            |rep| {
                rep.recognition_by_category
                    .iter()
                    .map(|c| {
                        let cell = RecognitionCell {
                            trials: c.trials,
                            accuracy: c.accuracy,
                            f1: c.f1,
                        };
                        ((c.group.clone(), c.category.clone()), cell)
                    })
                    .collect()
            },
            |k| k.0.as_str(),
        )
        .into_iter()
        .map(|((group, category), cells)| RecognitionRow {
            group,
            category,
            cells,
        })
        .collect();
        Ok(Comparison {
            annotations: first.annotations.clone(),
            split_kind: first.split_kind,
            class_agnostic_ap: first.class_agnostic_ap,
            runs: runs
                .iter()
                .zip(&labels)
                .map(|(r, l)| RunSummary {
                    label: l.clone(),
                    framework: r.framework.clone(),
                    dir: r.dir.clone(),
                    stages: r.stages.clone(),
                    trials: r.report.trials,
                    trials_predicted: r.report.trials_predicted,
                    trials_not_applicable: r.report.trials_not_applicable,
                })
                .collect(),
            notes,
            trial_metrics,
            segmentation,
            object_task,
            recognition,
        })
    }

    fn labels(&self) -> Vec<&str> {
        self.runs.iter().map(|r| r.label.as_str()).collect()
    }

    /// The subsplits of the chart: trial groups without a scene type (`all`,
    /// `KC-KSC`, … or `KC`, `UC`), in display order.
    pub fn subsplits(&self) -> Vec<String> {
        self.trial_metrics
            .iter()
            .map(|r| r.group.clone())
            .filter(|g| !g.contains('/'))
            .collect()
    }

    /// A bar chart of TOG accuracy (%) per subsplit, one bar per run.
    pub fn tog_accuracy_chart(&self) -> image::RgbImage {
        let subsplits = self.subsplits();
        let series: Vec<Series> = self
            .runs
            .iter()
            .map(|run| Series {
                label: run.label.clone(),
                values: subsplits
                    .iter()
                    .map(|g| {
                        self.trial_metrics
                            .iter()
                            .find(|r| r.group == *g)
                            .and_then(|r| r.cells.get(&run.label).cloned().flatten())
                            .map(|m| 100.0 * m.tog_accuracy)
                    })
                    .collect(),
            })
            .collect();
        let title = format!(
            "TOG ACCURACY (%) BY SUBSPLIT: {} ({} SPLIT)",
            self.annotations,
            split_name(self.split_kind)
        );
        chart::bar_chart(&title, &subsplits, &series)
    }

    /// The tables as markdown.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let labels = self.labels();
        let _ = writeln!(
            s,
            "# TD-TOG frameworks side by side: {} ({} split)\n",
            self.annotations,
            split_name(self.split_kind)
        );
        let _ = writeln!(s, "| Framework | Run | Segmenter | Recognizer | Affordance | Grasps | Trials | With a record | Not applicable |\n|---|---|---|---|---|---|---|---|---|");
        for r in &self.runs {
            let st = &r.stages;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.label,
                r.dir,
                st.segmenter,
                st.recognizer,
                st.affordance,
                st.proposer,
                r.trials,
                r.trials_predicted,
                r.trials_not_applicable
            );
        }
        if !self.notes.is_empty() {
            let _ = writeln!(s);
            for n in &self.notes {
                let _ = writeln!(s, "- {n}");
            }
        }
        let blank = |n: usize| vec![NOT_RECORDED; n].join(" | ");

        let _ = writeln!(s, "\n## Recognition, affordance and task-oriented grasp accuracy by subsplit and scene type\n\n| Trials | Framework | N | Recognition acc | Recognition F1 | Affordance F1 | Grasp acc (%) | TOG acc (%) |\n|---|---|---|---|---|---|---|---|");
        for row in &self.trial_metrics {
            for l in &labels {
                let cells = match row.cells.get(*l).cloned().flatten() {
                    Some(m) => trial_cells(&m).join(" | "),
                    None => blank(6),
                };
                let _ = writeln!(s, "| {} | {l} | {cells} |", row.group);
            }
        }

        let _ = writeln!(
            s,
            "\n## Segmentation ({})\n\n| Scenes | Framework | Segments | N | IoU | AP | AP50 | AP75 | APs | APm | APl |\n|---|---|---|---|---|---|---|---|---|---|---|",
            if self.class_agnostic_ap {
                "class-agnostic AP"
            } else {
                "per-category AP"
            }
        );
        for row in &self.segmentation {
            for r in &self.runs {
                let l = r.label.as_str();
                let seg = &r.stages.segmenter;
                for (what, cells) in [
                    (seg.clone(), &row.without_ssf),
                    (format!("{seg} + SSF"), &row.with_ssf),
                ] {
                    let c = match cells.get(l).cloned().flatten() {
                        Some(m) => segmentation_cells(&m).join(" | "),
                        None => blank(8),
                    };
                    let _ = writeln!(s, "| {} | {l} | {what} | {c} |", row.group);
                }
            }
        }

        let _ = writeln!(
            s,
            "\n## Task-oriented grasp accuracy (%) by object and task\n\n| Group | Object | Task | N | {} |\n|---|---|---|---|{}",
            labels.join(" | "),
            "---|".repeat(labels.len())
        );
        for row in &self.object_task {
            let ns: Vec<String> = labels
                .iter()
                .map(|l| {
                    row.cells
                        .get(*l)
                        .copied()
                        .flatten()
                        .map_or_else(|| "–".to_string(), |c| c.trials.to_string())
                })
                .collect();
            let n = if ns.iter().all(|x| *x == ns[0]) {
                ns[0].clone()
            } else {
                ns.join(" / ")
            };
            let acc: Vec<String> = labels
                .iter()
                .map(|l| {
                    row.cells
                        .get(*l)
                        .copied()
                        .flatten()
                        .map_or_else(|| NOT_RECORDED.to_string(), |c| pct(c.tog_accuracy))
                })
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {n} | {} |",
                row.group,
                row.category,
                row.task,
                acc.join(" | ")
            );
        }

        let by = match self.split_kind {
            SplitKind::Category => "category",
            SplitKind::Subcategory => "category (F1 over subcategory labels)",
        };
        let head: Vec<String> = labels
            .iter()
            .map(|l| format!("{l} N | {l} accuracy | {l} F1"))
            .collect();
        let _ = writeln!(
            s,
            "\n## Object recognition by {by}\n\n| Group | Category | {} |\n|---|---|{}",
            head.join(" | "),
            "---|---|---|".repeat(labels.len())
        );
        for row in &self.recognition {
            let c: Vec<String> = labels
                .iter()
                .map(|l| match row.cells.get(*l).copied().flatten() {
                    Some(c) => format!("{} | {} | {}", c.trials, f3(c.accuracy), f3(c.f1)),
                    None => blank(3),
                })
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} |",
                row.group,
                row.category,
                c.join(" | ")
            );
        }
        s
    }
}

#[cfg(test)]
mod tests;
