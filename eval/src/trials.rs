//! Trial enumeration and the paper's subsplits.
//!
//! A trial is one (scene, object, task): every image × every non-crowd
//! object in it × every task of the [`TaskTable`] applicable to the
//! object's category (paper §"Dataset Experiments"; applicability as
//! [`TaskTable::applicable_tasks`]: the category is in the task's scope and
//! an `a` rule needs an `a` mask on the object).
//!
//! Subsplits (paper §"Category / Subcategory Testing Split"): a *known
//! category* (KC) is one of the 15 training categories; a *known
//! subcategory* (KSC) is a KC subcategory used for training, suffixes
//! `_01`, `_02`, `_03` (the category test split only holds `_01` of them).
//! Category split: KC-KSC (KC, KSC suffix), KC-USC (KC, other suffix, i.e.
//! `_04`), UC-USC (not KC). Subcategory split: KC or UC. Both are properties
//! of the trial's target object.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};
use tog_engine::tasks::{normalize_category, TaskTable};

use crate::annotations::{subcategory_suffix, Dataset};

/// The paper's 15 known categories (training set; Table "subcategory split, KC").
pub const PAPER_KNOWN_CATEGORIES: [&str; 15] = [
    "glue",
    "pen",
    "screwdriver",
    "razor",
    "spatula",
    "clip",
    "dish_brush",
    "controller",
    "grater",
    "toothpaste",
    "hammer",
    "scissors",
    "paint_brush",
    "pan",
    "spoon",
];

/// The subcategory suffixes seen in training (paper: `_01`, `_02`, `_03`).
pub const PAPER_KNOWN_SUFFIXES: [&str; 3] = ["01", "02", "03"];

/// Which test split an annotation file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitKind {
    /// Category split (1–5 objects of distinct categories); recognition F1 over categories.
    Category,
    /// Subcategory split (2–4 objects of one category); recognition F1 over subcategories.
    Subcategory,
}

impl SplitKind {
    /// Subcategory when every image holds ≥ 2 objects all of one category, else category.
    pub fn detect(ds: &Dataset) -> SplitKind {
        let all_same = ds.images.iter().all(|im| {
            let cats: Vec<&str> = ds
                .annotations_of(im.id)
                .filter(|a| !a.iscrowd)
                .filter_map(|a| ds.category_of(a).map(|c| c.supercategory.as_str()))
                .collect();
            cats.len() >= 2 && cats.iter().all(|c| *c == cats[0])
        });
        if all_same && !ds.images.is_empty() {
            SplitKind::Subcategory
        } else {
            SplitKind::Category
        }
    }
}

/// How trials are grouped into the paper's subsplits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitConfig {
    /// Known categories, compared by [`normalize_category`].
    pub known_categories: BTreeSet<String>,
    /// Known subcategory suffixes of known categories.
    pub known_suffixes: BTreeSet<String>,
}

impl Default for SplitConfig {
    /// The paper's 15 known categories and suffixes `01`–`03`.
    fn default() -> Self {
        SplitConfig {
            known_categories: PAPER_KNOWN_CATEGORIES
                .iter()
                .map(|c| normalize_category(c))
                .collect(),
            known_suffixes: PAPER_KNOWN_SUFFIXES.iter().map(|s| s.to_string()).collect(),
        }
    }
}

impl SplitConfig {
    /// A config with these known categories (any spelling) and the paper's suffixes.
    pub fn with_known_categories<S: AsRef<str>>(cats: &[S]) -> Self {
        SplitConfig {
            known_categories: cats
                .iter()
                .map(|c| normalize_category(c.as_ref()))
                .collect(),
            ..SplitConfig::default()
        }
    }

    /// Whether `category` (a super-category such as `dish_brush`) is known.
    pub fn is_known(&self, category: &str) -> bool {
        self.known_categories
            .contains(&normalize_category(category))
    }

    /// The category-split subsplit of an object.
    pub fn subsplit(&self, category: &str, subcategory: &str) -> Subsplit {
        if !self.is_known(category) {
            Subsplit::UcUsc
        } else if subcategory_suffix(subcategory).is_some_and(|s| self.known_suffixes.contains(s)) {
            Subsplit::KcKsc
        } else {
            Subsplit::KcUsc
        }
    }
}

/// The category split's subsplits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Subsplit {
    /// Known category, known subcategory.
    #[serde(rename = "KC-KSC")]
    KcKsc,
    /// Known category, unknown subcategory.
    #[serde(rename = "KC-USC")]
    KcUsc,
    /// Unknown category (hence unknown subcategory).
    #[serde(rename = "UC-USC")]
    UcUsc,
}

impl Subsplit {
    /// The paper's label.
    pub fn label(self) -> &'static str {
        match self {
            Subsplit::KcKsc => "KC-KSC",
            Subsplit::KcUsc => "KC-USC",
            Subsplit::UcUsc => "UC-USC",
        }
    }
}

/// One (scene, object, task) trial.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Trial {
    /// Scene image id.
    pub image_id: i64,
    /// Target annotation id.
    pub annotation_id: i64,
    /// Target object: its category name (knowledge-base key), e.g. `hammer_04`.
    pub object: String,
    /// Its super-category, e.g. `hammer`.
    pub category: String,
    /// Task name.
    pub task: String,
    /// Category-split subsplit of the target.
    pub subsplit: Subsplit,
    /// Whether the target's category is known (subcategory split KC / UC).
    pub known_category: bool,
    /// Whether the scene holds more than one (non-crowd) object.
    pub multi_object: bool,
}

impl Trial {
    /// The key that identifies the trial in a predictions file.
    pub fn key(&self) -> TrialKey {
        TrialKey {
            image_id: self.image_id,
            annotation_id: self.annotation_id,
            task: self.task.clone(),
        }
    }

    /// `image 4, object hammer_04 (annotation 17), task hitting`.
    pub fn describe(&self) -> String {
        format!(
            "image {}, object {} (annotation {}), task {}",
            self.image_id, self.object, self.annotation_id, self.task
        )
    }
}

/// What identifies a trial.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TrialKey {
    /// Scene image id.
    pub image_id: i64,
    /// Target annotation id.
    pub annotation_id: i64,
    /// Task name.
    pub task: String,
}

/// Every trial of a dataset: images in file order, their non-crowd objects
/// in file order, the applicable tasks in table order.
pub fn enumerate_trials(ds: &Dataset, table: &TaskTable, cfg: &SplitConfig) -> Vec<Trial> {
    let mut out = Vec::new();
    for im in &ds.images {
        let objects: Vec<_> = ds.annotations_of(im.id).filter(|a| !a.iscrowd).collect();
        let multi_object = objects.len() > 1;
        for ann in &objects {
            let Some(cat) = ds.category_of(ann) else {
                continue;
            };
            let affs: Vec<&str> = ann.affordances.iter().map(|a| a.name.as_str()).collect();
            for task in table.applicable_tasks(&cat.supercategory, &affs) {
                out.push(Trial {
                    image_id: im.id,
                    annotation_id: ann.id,
                    object: cat.name.clone(),
                    category: cat.supercategory.clone(),
                    task: task.name.clone(),
                    subsplit: cfg.subsplit(&cat.supercategory, &cat.name),
                    known_category: cfg.is_known(&cat.supercategory),
                    multi_object,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotations::strip_subcategory_suffix;

    #[test]
    fn subsplits_follow_the_paper() {
        let c = SplitConfig::default();
        assert_eq!(c.subsplit("hammer", "hammer_01"), Subsplit::KcKsc);
        assert_eq!(c.subsplit("hammer", "hammer_03"), Subsplit::KcKsc);
        assert_eq!(c.subsplit("hammer", "hammer_04"), Subsplit::KcUsc);
        assert_eq!(c.subsplit("dish brush", "dish_brush_04"), Subsplit::KcUsc);
        assert_eq!(c.subsplit("tongs", "tongs_01"), Subsplit::UcUsc);
        assert!(
            c.is_known("paint_brush") && c.is_known("PaintBrush") && !c.is_known("paint_roller")
        );
        let c = SplitConfig::with_known_categories(&["tongs"]);
        assert_eq!(c.subsplit("tongs", "tongs_01"), Subsplit::KcKsc);
        assert_eq!(c.subsplit("hammer", "hammer_01"), Subsplit::UcUsc);
    }

    #[test]
    fn subcategory_names() {
        assert_eq!(strip_subcategory_suffix("dish_brush_01"), "dish_brush");
        assert_eq!(strip_subcategory_suffix("hammer"), "hammer");
        assert_eq!(strip_subcategory_suffix("_01"), "_01");
        assert_eq!(crate::annotations::subcategory_suffix("pen_04"), Some("04"));
    }
}
