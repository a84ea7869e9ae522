//! The OS-TOG database JSON (valerija-h/os_tog, `DATABASE_FILE`):
//! `{objects: [{name, img_path, mask_path, affordances: [{name, mask_path}]}],
//! tasks: [{name, constraints}]}` with constraints `""`, `"aff"` or
//! `"NOT aff"`; paths relative to the JSON's directory.
//!
//! Mapping: key = `name`; category = `name` without a trailing `_NN`;
//! description = an optional `description` field, else the name with `_`
//! read as spaces. The vocabulary is every affordance some object has. The
//! `tasks` records override the built-in table by name (os_tog has no
//! categories, so an overriding task applies to every category); a rule
//! naming an affordance no object has is a problem.

use std::collections::BTreeSet;
use std::path::Path;

use serde_json::Value;

use super::assemble::{assemble, category_from_key, check_task_affordances, MaskSrc, RawEntry};
use super::json::{self, DuplicateField};
use super::{KbSource, KnowledgeBase, Loaded, ProblemKind, Problems};
use crate::error::{EngineError, Result};
use crate::tasks::{CategoryScope, TaskDef, TaskRule, TaskTable};

/// Loads an OS-TOG database JSON.
pub(crate) fn load(path: &Path) -> Result<Loaded> {
    let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
    let (value, repeated) = json::parse(&text)
        .map_err(|e| EngineError::format(path, format!("not valid JSON: {e}")))?;
    let Some(top) = value.as_object() else {
        return Err(EngineError::format(
            path,
            "expected an object {objects, tasks}",
        ));
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut problems = Problems::default();
    for (field, d) in json::outside(&repeated, "objects") {
        problems.push(path, field, ProblemKind::Malformed, d.message());
    }
    let mut raws = Vec::new();
    let mut vocabulary = BTreeSet::new();
    match top.get("objects") {
        Some(Value::Array(items)) => {
            for (i, item) in items.iter().enumerate() {
                let dups: Vec<_> = json::within(&repeated, "objects", i).collect();
                raws.push(parse_object(
                    dir,
                    path,
                    (i, item),
                    &dups,
                    &mut problems,
                    &mut vocabulary,
                ));
            }
        }
        _ => problems.push(
            path,
            "objects",
            ProblemKind::Malformed,
            "expected a list of objects",
        ),
    }
    let mut tasks = TaskTable::paper();
    let mut own = TaskTable::from_defs([]);
    match top.get("tasks") {
        None => {}
        Some(Value::Array(items)) => {
            for (i, t) in items.iter().enumerate() {
                let name = t.get("name").and_then(Value::as_str);
                let constraints = t.get("constraints").and_then(Value::as_str);
                let field = format!("tasks[{i}]");
                match (name, constraints.map(TaskRule::parse)) {
                    (Some(n), Some(Ok(rule))) => own.insert(TaskDef {
                        name: n.to_string(),
                        rule,
                        scope: CategoryScope::All,
                    }),
                    (Some(_), Some(Err(e))) => problems.push(
                        path,
                        format!("{field}.constraints"),
                        ProblemKind::Malformed,
                        e.to_string(),
                    ),
                    _ => problems.push(
                        path,
                        field,
                        ProblemKind::Malformed,
                        "expected {\"name\": string, \"constraints\": string}",
                    ),
                }
            }
        }
        Some(_) => problems.push(
            path,
            "tasks",
            ProblemKind::Malformed,
            "expected a list of tasks",
        ),
    }
    check_task_affordances(&own, &vocabulary, path, &mut problems);
    for t in own.tasks() {
        tasks.insert(t.clone());
    }
    let entries = assemble(raws, &vocabulary, &mut problems);
    let kb = KnowledgeBase::assembled(
        entries,
        vocabulary,
        tasks,
        KbSource::OsTog(path.to_path_buf()),
    );
    Ok(Loaded {
        kb,
        problems: problems.into_vec(),
    })
}

/// Object `i` of the database at `path`; `repeated` holds the fields given
/// twice inside it (paths from the object).
fn parse_object(
    dir: &Path,
    path: &Path,
    (i, item): (usize, &Value),
    repeated: &[(String, &DuplicateField)],
    problems: &mut Problems,
    vocabulary: &mut BTreeSet<String>,
) -> RawEntry {
    let before = problems.len();
    let name = item
        .get("name")
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string();
    let field = format!(
        "objects[{i}] ({})",
        if name.is_empty() { "?" } else { &name }
    );
    json::report_repeated(problems, path, &field, repeated);
    let key_repeated = repeated.iter().any(|(rest, _)| rest == ".name");
    let mut text = |k: &str| -> String {
        match item.get(k).and_then(Value::as_str) {
            Some(s) if !s.is_empty() => s.to_string(),
            _ => {
                problems.push(
                    path,
                    format!("{field}.{k}"),
                    ProblemKind::Malformed,
                    "expected a non-empty string",
                );
                String::new()
            }
        }
    };
    let _ = text("name");
    let img = text("img_path");
    let mask = text("mask_path");
    let mut affordances = Vec::new();
    match item.get("affordances") {
        None => {}
        Some(Value::Array(affs)) => {
            for (j, a) in affs.iter().enumerate() {
                let an = a.get("name").and_then(Value::as_str);
                let ap = a.get("mask_path").and_then(Value::as_str);
                match (an, ap) {
                    (Some(n), Some(p)) if !n.is_empty() => {
                        vocabulary.insert(n.to_string());
                        affordances.push((n.to_string(), MaskSrc::File(dir.join(p))));
                    }
                    _ => problems.push(
                        path,
                        format!("{field}.affordances[{j}]"),
                        ProblemKind::Malformed,
                        "expected {\"name\": string, \"mask_path\": string}",
                    ),
                }
            }
        }
        Some(_) => problems.push(
            path,
            format!("{field}.affordances"),
            ProblemKind::Malformed,
            "expected a list of {name, mask_path}",
        ),
    }
    let description = match item.get("description").and_then(Value::as_str) {
        Some(d) => d.to_string(),
        None => name.replace('_', " "),
    };
    RawEntry {
        category: category_from_key(&name),
        subcategory: name.clone(),
        key: name,
        description,
        image: (!img.is_empty()).then(|| dir.join(&img)),
        mask: (!mask.is_empty()).then(|| MaskSrc::File(dir.join(&mask))),
        affordances,
        grasps: Vec::new(),
        origin: path.to_path_buf(),
        field,
        broken: problems.len() != before,
        key_repeated,
    }
}
