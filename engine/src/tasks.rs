//! Tasks, their affordance rules `R(t)` and the task region `Q`.
//!
//! A task maps to at most one affordance by a rule (paper, Table "tasks"):
//! no rule (the whole object), `a` (grasp inside the affordance `a`) or
//! `NOT a` (grasp anywhere on the object except `a`). The task region is
//! `Q = M ∩ F_a`, `Q = M ∖ F_a` or `Q = M` for the object mask `M` and the
//! affordance mask `F_a`.
//!
//! Two cases the paper leaves open are fixed here, and every call reports
//! which branch it took in [`TaskRegion::branch`]:
//! - `NOT a` on an object without a mask for `a`: `Q = M`, the behaviour of
//!   the os_tog reference (`get_reference_aff_mask`), with a diagnostic.
//! - `a` on an object without a mask for `a`: the task does not apply to the
//!   object. This is not an error: the result is an empty region with
//!   [`RegionBranch::NotApplicable`] and a diagnostic, so a pipeline can
//!   return a structured "not applicable" result instead of failing.
//!
//! Which tasks are tried on an object ([`TaskTable::applicable_tasks`])
//! follows the paper's "Affected Object Categories" column: a task applies
//! to an object when its category is in the task's scope and, for an `a`
//! rule, the object has a mask for `a`.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};

/// The affordance rule `R(t)` of a task.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum TaskRule {
    /// No rule: the whole object is the task region (`""`).
    Whole,
    /// Grasp inside this affordance (`"aff"`).
    Requires(String),
    /// Grasp on the object outside this affordance (`"NOT aff"`).
    Excludes(String),
}

impl TaskRule {
    /// Parses the os_tog constraint syntax: `""` (or `"-"`), `"aff"` or `"NOT aff"`.
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim();
        if t.is_empty() || t == "-" {
            return Ok(TaskRule::Whole);
        }
        let words: Vec<&str> = t.split_whitespace().collect();
        match words.as_slice() {
            [not, aff] if not.eq_ignore_ascii_case("not") => {
                Ok(TaskRule::Excludes((*aff).to_string()))
            }
            [aff] if !aff.eq_ignore_ascii_case("not") => Ok(TaskRule::Requires((*aff).to_string())),
            _ => Err(EngineError::Input(format!(
                "task rule {text:?}: expected \"\", \"AFFORDANCE\" or \"NOT AFFORDANCE\""
            ))),
        }
    }

    /// The affordance the rule names, if any.
    pub fn affordance(&self) -> Option<&str> {
        match self {
            TaskRule::Whole => None,
            TaskRule::Requires(a) | TaskRule::Excludes(a) => Some(a),
        }
    }
}

impl fmt::Display for TaskRule {
    /// Writes the os_tog constraint syntax, the inverse of [`TaskRule::parse`].
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TaskRule::Whole => Ok(()),
            TaskRule::Requires(a) => write!(f, "{a}"),
            TaskRule::Excludes(a) => write!(f, "NOT {a}"),
        }
    }
}

impl FromStr for TaskRule {
    type Err = EngineError;
    fn from_str(s: &str) -> Result<Self> {
        TaskRule::parse(s)
    }
}

impl Serialize for TaskRule {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for TaskRule {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        TaskRule::parse(&s).map_err(serde::de::Error::custom)
    }
}

/// Normalizes a category name for matching: lower-case ASCII letters and
/// digits only, so `"pizza cutter"`, `"pizza_cutter"` and `"PizzaCutter"`
/// (and the paper's `"paint brush"` / `"paintbrush"`) compare equal.
pub fn normalize_category(name: &str) -> String {
    name.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .map(|c| c.to_ascii_lowercase())
        .collect()
}

/// The object categories a task applies to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "categories")]
pub enum CategoryScope {
    /// Every category.
    All,
    /// Every category except these.
    AllExcept(Vec<String>),
    /// Only these categories.
    Only(Vec<String>),
}

impl CategoryScope {
    /// Whether `category` is in the scope (names compared by [`normalize_category`]).
    pub fn admits(&self, category: &str) -> bool {
        let c = normalize_category(category);
        let listed = |list: &[String]| list.iter().any(|x| normalize_category(x) == c);
        match self {
            CategoryScope::All => true,
            CategoryScope::AllExcept(list) => !listed(list),
            CategoryScope::Only(list) => listed(list),
        }
    }
}

/// One task: its name, rule and the categories it applies to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TaskDef {
    /// Task name, e.g. `"handover"`.
    pub name: String,
    /// Its affordance rule.
    pub rule: TaskRule,
    /// The object categories it applies to.
    pub scope: CategoryScope,
}

/// The paper's Table "tasks": name, rule, affected categories (the scopes of
/// `transport`, all, and `handover`, all but cable, are set in [`TaskTable::paper`]).
const PAPER_TASKS: [(&str, &str, &[&str]); 21] = [
    ("transport", "", &[]),
    ("handover", "NOT grasp", &[]),
    ("brushing", "grasp", &["hairbrush", "toothbrush"]),
    ("clamping", "grasp", &["clip", "tongs"]),
    ("connecting", "connect", &["cable"]),
    ("cutting", "grasp", &["pizza cutter", "scissors"]),
    ("flipping", "grasp", &["spatula"]),
    ("frying", "grasp", &["pan"]),
    ("gluing", "grasp", &["glue"]),
    ("grating", "grasp", &["grater"]),
    ("hitting", "grasp", &["hammer", "tenderizer"]),
    ("measuring", "grasp", &["thermometer"]),
    ("opening", "open", &["toothpaste", "vitamin"]),
    ("painting", "NOT paint", &["paint brush", "paint roller"]),
    ("peeling", "grasp", &["peeler"]),
    ("scooping", "grasp", &["measuring cup", "spoon"]),
    ("screwing", "NOT screw", &["screw", "screwdriver"]),
    ("scrubbing", "grasp", &["dish brush"]),
    ("shaving", "grasp", &["razor"]),
    ("sweeping", "NOT contain", &["dustpan"]),
    ("writing", "grasp", &["marker", "pen"]),
];

/// One record of a task-table JSON file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskRecord {
    name: String,
    #[serde(alias = "constraints", default)]
    rule: String,
    #[serde(default)]
    categories: Option<Vec<String>>,
    #[serde(default)]
    except_categories: Option<Vec<String>>,
}

/// A task-table JSON file: either a bare list of records or an object.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum TaskFile {
    List(Vec<TaskRecord>),
    Object {
        #[serde(default)]
        replace: bool,
        tasks: Vec<TaskRecord>,
    },
}

/// The task table: every known task with its rule and scope, in a fixed order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TaskTable {
    tasks: Vec<TaskDef>,
}

impl Default for TaskTable {
    fn default() -> Self {
        Self::paper()
    }
}

impl TaskTable {
    /// The paper's 21 tasks with their rules and affected categories.
    pub fn paper() -> Self {
        let tasks = PAPER_TASKS
            .iter()
            .map(|(name, rule, cats)| {
                // The constants are "", "aff" or "NOT aff": split without an error path.
                let rule = match rule.strip_prefix("NOT ") {
                    _ if rule.is_empty() => TaskRule::Whole,
                    Some(a) => TaskRule::Excludes(a.to_string()),
                    None => TaskRule::Requires(rule.to_string()),
                };
                let scope = match *name {
                    "transport" => CategoryScope::All,
                    "handover" => CategoryScope::AllExcept(vec!["cable".to_string()]),
                    _ => CategoryScope::Only(cats.iter().map(|c| c.to_string()).collect()),
                };
                TaskDef {
                    name: name.to_string(),
                    rule,
                    scope,
                }
            })
            .collect();
        TaskTable { tasks }
    }

    /// A table from explicit definitions; a later definition of a name replaces an earlier one.
    pub fn from_defs(defs: impl IntoIterator<Item = TaskDef>) -> Self {
        let mut t = TaskTable { tasks: Vec::new() };
        for d in defs {
            t.insert(d);
        }
        t
    }

    /// Adds a task, replacing any task of the same name in place.
    pub fn insert(&mut self, def: TaskDef) {
        match self.tasks.iter_mut().find(|t| t.name == def.name) {
            Some(slot) => *slot = def,
            None => self.tasks.push(def),
        }
    }

    /// Applies the overrides of a task-table JSON text on top of `self`.
    ///
    /// Format: `[{"name", "rule" (or "constraints"), "categories"?, "except_categories"?}]`
    /// or `{"replace": bool, "tasks": [...]}`. A record replaces the task of
    /// the same name entirely (absent `categories` = all categories); with
    /// `"replace": true` the table is cleared first. `origin` names the
    /// source in error messages.
    pub fn apply_json(&mut self, text: &str, origin: &Path) -> Result<()> {
        let file: TaskFile = serde_json::from_str(text).map_err(|e| {
            EngineError::format(origin, format!("task table: {e} (expected a list of {{name, rule, categories?, except_categories?}} or {{replace, tasks}})"))
        })?;
        let (replace, records) = match file {
            TaskFile::List(r) => (false, r),
            TaskFile::Object { replace, tasks } => (replace, tasks),
        };
        let mut defs = Vec::with_capacity(records.len());
        for (i, r) in records.into_iter().enumerate() {
            let rule = TaskRule::parse(&r.rule)
                .map_err(|e| EngineError::format(origin, format!("tasks[{i}].rule: {e}")))?;
            let scope = match (r.categories, r.except_categories) {
                (Some(_), Some(_)) => {
                    return Err(EngineError::format(
                        origin,
                        format!(
                            "tasks[{i}] ({}): give categories or except_categories, not both",
                            r.name
                        ),
                    ))
                }
                (Some(c), None) => CategoryScope::Only(c),
                (None, Some(x)) => CategoryScope::AllExcept(x),
                (None, None) => CategoryScope::All,
            };
            defs.push(TaskDef {
                name: r.name,
                rule,
                scope,
            });
        }
        if replace {
            self.tasks.clear();
        }
        for d in defs {
            self.insert(d);
        }
        Ok(())
    }

    /// The paper's table with the overrides of a JSON file applied (see [`TaskTable::apply_json`]).
    pub fn paper_with_overrides(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
        let mut t = Self::paper();
        t.apply_json(&text, path)?;
        Ok(t)
    }

    /// Every task, in table order.
    pub fn tasks(&self) -> &[TaskDef] {
        &self.tasks
    }

    /// The task called `name`.
    pub fn get(&self, name: &str) -> Option<&TaskDef> {
        self.tasks.iter().find(|t| t.name == name)
    }

    /// The rule of task `name`, or an input error naming the known tasks.
    pub fn rule(&self, name: &str) -> Result<&TaskRule> {
        self.get(name).map(|t| &t.rule).ok_or_else(|| {
            let known: Vec<&str> = self.tasks.iter().map(|t| t.name.as_str()).collect();
            EngineError::Input(format!(
                "unknown task {name:?}; known tasks: {}",
                known.join(", ")
            ))
        })
    }

    /// Every affordance named by some rule.
    pub fn affordances(&self) -> BTreeSet<String> {
        self.tasks
            .iter()
            .filter_map(|t| t.rule.affordance().map(str::to_string))
            .collect()
    }

    /// The tasks tried on an object of `category` that has masks for `affordances`:
    /// the category is in the task's scope and, for an `a` rule, `a` is among
    /// `affordances`. `Whole` and `NOT a` rules need no mask (see the module docs).
    pub fn applicable_tasks<S: AsRef<str>>(
        &self,
        category: &str,
        affordances: &[S],
    ) -> Vec<&TaskDef> {
        self.tasks
            .iter()
            .filter(|t| t.scope.admits(category))
            .filter(|t| match &t.rule {
                TaskRule::Requires(a) => affordances.iter().any(|x| x.as_ref() == a),
                TaskRule::Whole | TaskRule::Excludes(_) => true,
            })
            .collect()
    }
}

/// Which branch of the rule produced a task region.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "branch", content = "affordance")]
pub enum RegionBranch {
    /// No rule: `Q = M`.
    Whole,
    /// `a` rule: `Q = M ∩ F_a`.
    Intersect(String),
    /// `NOT a` rule: `Q = M ∖ F_a`.
    Subtract(String),
    /// `NOT a` rule on an object without a mask for `a`: `Q = M` (os_tog behaviour).
    SubtractFallbackWhole(String),
    /// `a` rule on an object without a mask for `a`: the task does not apply; `Q = ∅`.
    NotApplicable(String),
}

/// The task region `Q` of an object for a task, with how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRegion {
    /// The region `Q`, same size as the object mask.
    pub mask: BitMask,
    /// Which rule branch was used.
    pub branch: RegionBranch,
    /// Non-fatal findings (fallbacks, empty region, affordance outside the object).
    pub diagnostics: Vec<String>,
}

impl TaskRegion {
    /// Whether the task applies to the object (every branch but [`RegionBranch::NotApplicable`]).
    pub fn is_applicable(&self) -> bool {
        !matches!(self.branch, RegionBranch::NotApplicable(_))
    }

    /// Whether `Q` has no pixel.
    pub fn is_empty(&self) -> bool {
        self.mask.is_empty()
    }
}

/// Computes the task region `Q` of `object` (mask `M`) with affordance masks
/// `affordances` (`F`) under `rule`; see the module docs for the fallbacks.
///
/// Errors only when an affordance mask's size differs from the object mask's.
pub fn task_region(
    object: &BitMask,
    affordances: &BTreeMap<String, BitMask>,
    rule: &TaskRule,
) -> Result<TaskRegion> {
    let mut diagnostics = Vec::new();
    let (mask, branch) = match rule {
        TaskRule::Whole => (object.clone(), RegionBranch::Whole),
        TaskRule::Requires(a) => match affordances.get(a) {
            Some(f) => {
                let q = object.and(f)?;
                let outside = f.area() - q.area();
                if outside > 0 {
                    diagnostics.push(format!(
                        "affordance '{a}' has {outside} pixel(s) outside the object mask; they are not part of the task region"
                    ));
                }
                (q, RegionBranch::Intersect(a.clone()))
            }
            None => {
                diagnostics.push(format!(
                    "object has no '{a}' mask: the task (rule '{a}') does not apply to it"
                ));
                let (w, h) = object.dims();
                (BitMask::new(w, h), RegionBranch::NotApplicable(a.clone()))
            }
        },
        TaskRule::Excludes(a) => match affordances.get(a) {
            Some(f) => (object.and_not(f)?, RegionBranch::Subtract(a.clone())),
            None => {
                diagnostics.push(format!(
                    "object has no '{a}' mask: NOT-rule falls back to the whole object (os_tog behaviour)"
                ));
                (
                    object.clone(),
                    RegionBranch::SubtractFallbackWhole(a.clone()),
                )
            }
        },
    };
    if mask.is_empty() && !matches!(branch, RegionBranch::NotApplicable(_)) {
        diagnostics.push(format!("task region is empty (rule '{rule}')"));
    }
    Ok(TaskRegion {
        mask,
        branch,
        diagnostics,
    })
}
