//! Our own knowledge-base format: a directory with a `kb.json` manifest.
//!
//! ```json
//! {
//!   "format": "tog-kb",
//!   "version": 1,
//!   "affordances": ["grasp", "contain"],
//!   "tasks": [{"name": "pouring", "rule": "NOT contain"}],
//!   "entries": [{
//!     "key": "mug_01", "category": "mug", "subcategory": "mug_01",
//!     "description": "a blue round mug",
//!     "image": "entries/mug_01/image.png", "mask": "entries/mug_01/mask.png",
//!     "affordances": {"grasp": "entries/mug_01/aff_grasp.png"},
//!     "grasps": [[320.0, 240.0, 40.0, 20.0, 0.5]]
//!   }]
//! }
//! ```
//!
//! Paths are relative to the directory. `affordances` (the vocabulary) is
//! optional and defaults to the affordances named by the built-in task
//! table; `tasks` is optional and overrides the built-in table by name (the
//! records of [`crate::tasks::TaskTable::apply_json`]). Masks are PNGs where
//! any non-zero pixel is set. Grasps are `(cx, cy, w, h, theta_rad)` pixels.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::assemble::{assemble, check_task_affordances, MaskSrc, RawEntry};
use super::json::{self, DuplicateField};
use super::{KbSource, KnowledgeBase, Loaded, ProblemKind, Problems};
use crate::error::{EngineError, Result};
use crate::tasks::TaskTable;

/// Name of the manifest file inside a knowledge-base directory.
pub const MANIFEST_FILE: &str = "kb.json";
/// The manifest version this build reads and writes.
pub const MANIFEST_VERSION: u64 = 1;
/// The `format` tag of a manifest.
pub const MANIFEST_FORMAT: &str = "tog-kb";

/// A manifest as written by a fresh `tog kb add`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `"tog-kb"`.
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u64,
    /// The affordance vocabulary.
    pub affordances: Vec<String>,
    /// The entries.
    pub entries: Vec<ManifestEntry>,
}

/// One manifest entry; paths relative to the knowledge-base directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestEntry {
    /// Unique key.
    pub key: String,
    /// Object category.
    pub category: String,
    /// Object subcategory.
    pub subcategory: String,
    /// Text description.
    pub description: String,
    /// RGB image (PNG).
    pub image: String,
    /// Object mask (PNG).
    pub mask: String,
    /// Affordance masks (PNG) by affordance name.
    pub affordances: BTreeMap<String, String>,
    /// Grasps `(cx, cy, w, h, theta_rad)`.
    pub grasps: Vec<[f64; 5]>,
}

const ENTRY_FIELDS: [&str; 8] = [
    "key",
    "category",
    "subcategory",
    "description",
    "image",
    "mask",
    "affordances",
    "grasps",
];
const TOP_FIELDS: [&str; 5] = ["format", "version", "affordances", "tasks", "entries"];

/// `DIR/kb.json` parsed: its path, its value (JSON's reading: of a field
/// given twice, the last) and every field given twice in one object.
pub(crate) struct ManifestText {
    /// The manifest's path.
    pub path: PathBuf,
    /// The parsed value, always an object.
    pub value: Value,
    /// Fields repeated within one object.
    pub repeated: Vec<DuplicateField>,
}

/// Reads and parses `DIR/kb.json` as JSON (fatal errors only).
pub(crate) fn read_manifest_value(dir: &Path) -> Result<ManifestText> {
    let path = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| EngineError::io(&path, e))?;
    let (value, repeated) = json::parse(&text)
        .map_err(|e| EngineError::format(&path, format!("not valid JSON: {e}")))?;
    if !value.is_object() {
        return Err(EngineError::format(
            &path,
            "the manifest must be a JSON object",
        ));
    }
    Ok(ManifestText {
        path,
        value,
        repeated,
    })
}

/// The field name of entry `i` in problems: `entries[3] (hammer_04)`.
pub(crate) fn entry_field(i: usize, item: &Value) -> String {
    let key_hint = item.get("key").and_then(Value::as_str).unwrap_or("?");
    format!("entries[{i}] ({key_hint})")
}

/// The first field given twice in `m`, as a problem's field and message.
pub(crate) fn first_repeated(m: &ManifestText) -> Option<(String, String)> {
    let entries = m.value.get("entries").and_then(Value::as_array);
    if let Some(items) = entries {
        for (i, item) in items.iter().enumerate() {
            if let Some((rest, d)) = json::within(&m.repeated, "entries", i).next() {
                return Some((format!("{}{rest}", entry_field(i, item)), d.message()));
            }
        }
    }
    json::outside(&m.repeated, "entries")
        .next()
        .map(|(f, d)| (f, d.message()))
}

/// The vocabulary and task table a manifest declares, recording problems.
pub(crate) fn vocabulary_and_tasks(
    path: &Path,
    top: &Map<String, Value>,
    problems: &mut Problems,
) -> (BTreeSet<String>, TaskTable) {
    let mut tasks = TaskTable::paper();
    let vocabulary = match top.get("affordances") {
        None => tasks.affordances(),
        Some(Value::Array(items)) => {
            let mut v = BTreeSet::new();
            for (i, it) in items.iter().enumerate() {
                match it.as_str() {
                    Some(s) if !s.trim().is_empty() => {
                        v.insert(s.to_string());
                    }
                    _ => problems.push(
                        path,
                        format!("affordances[{i}]"),
                        ProblemKind::Malformed,
                        "expected a non-empty affordance name",
                    ),
                }
            }
            v
        }
        Some(_) => {
            problems.push(
                path,
                "affordances",
                ProblemKind::Malformed,
                "expected a list of names",
            );
            tasks.affordances()
        }
    };
    if let Some(t) = top.get("tasks") {
        let text = t.to_string();
        let mut own = TaskTable::from_defs([]);
        match own.apply_json(&text, path) {
            Ok(()) => {
                check_task_affordances(&own, &vocabulary, path, problems);
                if let Err(e) = tasks.apply_json(&text, path) {
                    problems.push(path, "tasks", ProblemKind::Malformed, e.to_string());
                }
            }
            Err(e) => problems.push(path, "tasks", ProblemKind::Malformed, e.to_string()),
        }
    }
    (vocabulary, tasks)
}

/// Loads a knowledge-base directory.
pub(crate) fn load_dir(dir: &Path) -> Result<Loaded> {
    let ManifestText {
        path,
        value,
        repeated,
    } = read_manifest_value(dir)?;
    let mut problems = Problems::default();
    for (field, d) in json::outside(&repeated, "entries") {
        problems.push(&path, field, ProblemKind::Malformed, d.message());
    }
    let Some(top) = value.as_object() else {
        return Err(EngineError::format(
            &path,
            "the manifest must be a JSON object",
        ));
    };
    for k in top.keys().filter(|k| !TOP_FIELDS.contains(&k.as_str())) {
        problems.push(
            &path,
            k.as_str(),
            ProblemKind::Malformed,
            "unknown top-level field",
        );
    }
    match top.get("format").and_then(Value::as_str) {
        Some(MANIFEST_FORMAT) => {}
        _ => problems.push(
            &path,
            "format",
            ProblemKind::Malformed,
            "expected \"tog-kb\"",
        ),
    }
    match top.get("version").and_then(Value::as_u64) {
        Some(MANIFEST_VERSION) => {}
        Some(v) => problems.push(
            &path,
            "version",
            ProblemKind::Malformed,
            format!("version {v} is not supported (this build reads {MANIFEST_VERSION})"),
        ),
        None => problems.push(
            &path,
            "version",
            ProblemKind::Malformed,
            "expected an integer",
        ),
    }
    let (vocabulary, tasks) = vocabulary_and_tasks(&path, top, &mut problems);
    let mut raws = Vec::new();
    match top.get("entries") {
        Some(Value::Array(items)) => {
            for (i, item) in items.iter().enumerate() {
                let dups: Vec<_> = json::within(&repeated, "entries", i).collect();
                raws.push(parse_entry(dir, &path, i, item, &dups, &mut problems));
            }
        }
        _ => problems.push(
            &path,
            "entries",
            ProblemKind::Malformed,
            "expected a list of entries",
        ),
    }
    let entries = assemble(raws, &vocabulary, &mut problems);
    let kb = KnowledgeBase::assembled(entries, vocabulary, tasks, KbSource::Dir(dir.to_path_buf()));
    Ok(Loaded {
        kb,
        problems: problems.into_vec(),
    })
}

/// Entry `i` of the manifest at `path`; `repeated` holds the fields given
/// twice inside it (paths from the entry).
fn parse_entry(
    dir: &Path,
    path: &Path,
    i: usize,
    item: &Value,
    repeated: &[(String, &DuplicateField)],
    problems: &mut Problems,
) -> RawEntry {
    let empty = Map::new();
    let obj = item.as_object().unwrap_or(&empty);
    let field = entry_field(i, item);
    let before = problems.len();
    json::report_repeated(problems, path, &field, repeated);
    let key_repeated = repeated.iter().any(|(rest, _)| rest == ".key");
    if !item.is_object() {
        problems.push(path, &field, ProblemKind::Malformed, "expected an object");
    }
    for k in obj.keys().filter(|k| !ENTRY_FIELDS.contains(&k.as_str())) {
        problems.push(
            path,
            format!("{field}.{k}"),
            ProblemKind::Malformed,
            "unknown field",
        );
    }
    let mut text = |name: &str, required: bool| -> Option<String> {
        match obj.get(name) {
            Some(Value::String(s)) if !s.trim().is_empty() => Some(s.clone()),
            None if !required => None,
            _ => {
                problems.push(
                    path,
                    format!("{field}.{name}"),
                    ProblemKind::Malformed,
                    "expected a non-empty string",
                );
                None
            }
        }
    };
    let key = text("key", true).unwrap_or_default();
    let category = text("category", false);
    let subcategory = text("subcategory", false);
    let description = text("description", true).unwrap_or_default();
    let image = text("image", true).unwrap_or_default();
    let mask = text("mask", true).unwrap_or_default();
    let mut affordances = Vec::new();
    match obj.get("affordances") {
        None => {}
        Some(Value::Object(m)) => {
            for (name, v) in m {
                match v.as_str() {
                    Some(p) => affordances.push((name.clone(), MaskSrc::File(dir.join(p)))),
                    None => problems.push(
                        path,
                        format!("{field}.affordances.{name}"),
                        ProblemKind::Malformed,
                        "expected a mask path",
                    ),
                }
            }
        }
        Some(_) => problems.push(
            path,
            format!("{field}.affordances"),
            ProblemKind::Malformed,
            "expected an object {name: mask path}",
        ),
    }
    let grasps = match obj.get("grasps") {
        None => Vec::new(),
        Some(v) => parse_grasps(v).unwrap_or_else(|msg| {
            problems.push(path, format!("{field}.grasps"), ProblemKind::Malformed, msg);
            Vec::new()
        }),
    };
    if !key.is_empty() && !super::is_valid_key(&key) {
        problems.push(
            path,
            format!("{field}.key"),
            ProblemKind::BadKey,
            "a key may hold ASCII letters, digits, '_', '-', '.', and not start with '.'",
        );
    }
    let broken = problems.len() != before;
    RawEntry {
        category: category.unwrap_or_else(|| super::assemble::category_from_key(&key)),
        subcategory: subcategory.unwrap_or_else(|| key.clone()),
        key,
        description,
        image: (!image.is_empty()).then(|| dir.join(&image)),
        mask: (!mask.is_empty()).then(|| MaskSrc::File(dir.join(&mask))),
        affordances,
        grasps,
        origin: path.to_path_buf(),
        field,
        broken,
        key_repeated,
    }
}

/// Parses grasps: a list of `[cx, cy, w, h, theta_rad]` or of
/// `{"cx", "cy", "w", "h", "theta_rad"}` objects. `null` (JSON's NaN) is
/// read as NaN so that validation can name it.
pub fn parse_grasps(v: &Value) -> std::result::Result<Vec<[f64; 5]>, String> {
    let Some(items) = v.as_array() else {
        return Err("expected a list of grasps [cx, cy, w, h, theta_rad]".to_string());
    };
    let num = |x: Option<&Value>| -> Option<f64> {
        match x {
            Some(Value::Null) => Some(f64::NAN),
            Some(x) => x.as_f64(),
            None => None,
        }
    };
    let mut out = Vec::with_capacity(items.len());
    for (i, g) in items.iter().enumerate() {
        let vals: Option<Vec<f64>> = match g {
            Value::Array(a) if a.len() == 5 => a.iter().map(|x| num(Some(x))).collect(),
            Value::Object(o) => ["cx", "cy", "w", "h", "theta_rad"]
                .iter()
                .map(|k| num(o.get(*k)))
                .collect(),
            _ => None,
        };
        match vals {
            Some(v) => out.push([v[0], v[1], v[2], v[3], v[4]]),
            None => {
                return Err(format!(
                    "grasp [{i}]: expected [cx, cy, w, h, theta_rad] numbers or an object with those keys"
                ))
            }
        }
    }
    Ok(out)
}
