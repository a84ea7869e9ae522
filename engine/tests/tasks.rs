//! Task rules R(t), the paper's task table and the task region Q, on
//! hand-built masks (expected values from the definitions Q = M∩F, M∖F, M).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

use tog_engine::tasks::{
    normalize_category, task_region, CategoryScope, RegionBranch, TaskRule, TaskTable,
};
use tog_kernels::BitMask;

/// The paper's Table "tasks", transcribed independently of the library.
const EXPECTED: [(&str, &str); 21] = [
    ("transport", ""),
    ("handover", "NOT grasp"),
    ("brushing", "grasp"),
    ("clamping", "grasp"),
    ("connecting", "connect"),
    ("cutting", "grasp"),
    ("flipping", "grasp"),
    ("frying", "grasp"),
    ("gluing", "grasp"),
    ("grating", "grasp"),
    ("hitting", "grasp"),
    ("measuring", "grasp"),
    ("opening", "open"),
    ("painting", "NOT paint"),
    ("peeling", "grasp"),
    ("scooping", "grasp"),
    ("screwing", "NOT screw"),
    ("scrubbing", "grasp"),
    ("shaving", "grasp"),
    ("sweeping", "NOT contain"),
    ("writing", "grasp"),
];

fn rect(w: usize, h: usize, x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(w, h, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

#[test]
fn paper_table_has_the_21_rules() {
    let t = TaskTable::paper();
    assert_eq!(t.tasks().len(), 21);
    for (name, rule) in EXPECTED {
        let expected = match rule.strip_prefix("NOT ") {
            _ if rule.is_empty() => TaskRule::Whole,
            Some(a) => TaskRule::Excludes(a.to_string()),
            None => TaskRule::Requires(rule.to_string()),
        };
        assert_eq!(t.rule(name).unwrap(), &expected, "task {name}");
        assert_eq!(t.rule(name).unwrap().to_string(), rule);
    }
    let affs: Vec<String> = t.affordances().into_iter().collect();
    assert_eq!(
        affs,
        ["connect", "contain", "grasp", "open", "paint", "screw"]
    );
    let err = t.rule("juggling").unwrap_err().to_string();
    assert!(
        err.contains("juggling") && err.contains("transport"),
        "{err}"
    );
}

#[test]
fn rule_parsing() {
    assert_eq!(TaskRule::parse("").unwrap(), TaskRule::Whole);
    assert_eq!(TaskRule::parse("-").unwrap(), TaskRule::Whole);
    assert_eq!(
        TaskRule::parse(" grasp ").unwrap(),
        TaskRule::Requires("grasp".into())
    );
    assert_eq!(
        TaskRule::parse("NOT grasp").unwrap(),
        TaskRule::Excludes("grasp".into())
    );
    assert_eq!(
        TaskRule::parse("not  grasp").unwrap(),
        TaskRule::Excludes("grasp".into())
    );
    for bad in ["NOT", "a b", "NOT a b", "not"] {
        assert!(TaskRule::parse(bad).is_err(), "{bad:?} must not parse");
    }
    let r: TaskRule = serde_json::from_str("\"NOT paint\"").unwrap();
    assert_eq!(serde_json::to_string(&r).unwrap(), "\"NOT paint\"");
}

/// Every one of the 21 tasks on an object that has every affordance: the
/// region is exactly the definition for its rule, pixel by pixel.
#[test]
fn every_task_region_follows_its_rule() {
    let (w, h) = (20, 12);
    let m = rect(w, h, 2, 2, 18, 10);
    let mut affs = BTreeMap::new();
    for (i, a) in ["connect", "contain", "grasp", "open", "paint", "screw"]
        .iter()
        .enumerate()
    {
        // Overlapping the object, and sticking out of it on the right for some.
        affs.insert(
            a.to_string(),
            rect(w, h, 1 + 2 * i, 0, 6 + 2 * i + (i % 2) * 10, 7),
        );
    }
    let table = TaskTable::paper();
    for (name, _) in EXPECTED {
        let rule = table.rule(name).unwrap();
        let q = task_region(&m, &affs, rule).unwrap();
        let expected = BitMask::from_fn(w, h, |x, y| match rule {
            TaskRule::Whole => m.get(x, y),
            TaskRule::Requires(a) => m.get(x, y) && affs[a].get(x, y),
            TaskRule::Excludes(a) => m.get(x, y) && !affs[a].get(x, y),
        });
        assert_eq!(q.mask, expected, "task {name}");
        let branch = match rule {
            TaskRule::Whole => RegionBranch::Whole,
            TaskRule::Requires(a) => RegionBranch::Intersect(a.clone()),
            TaskRule::Excludes(a) => RegionBranch::Subtract(a.clone()),
        };
        assert_eq!(q.branch, branch, "task {name}");
        assert!(q.is_applicable() && !q.is_empty());
    }
}

#[test]
fn intersect_subtract_whole_by_hand() {
    // M: x in 0..6, F: x in 4..8 (2 columns outside M), 1 row.
    let m = BitMask::from_u8(8, 1, &[1, 1, 1, 1, 1, 1, 0, 0]).unwrap();
    let f = BitMask::from_u8(8, 1, &[0, 0, 0, 0, 1, 1, 1, 1]).unwrap();
    let affs = BTreeMap::from([("grasp".to_string(), f)]);
    let inter = task_region(&m, &affs, &TaskRule::Requires("grasp".into())).unwrap();
    assert_eq!(inter.mask.to_u8(), [0, 0, 0, 0, 1, 1, 0, 0]);
    assert!(
        inter
            .diagnostics
            .iter()
            .any(|d| d.contains("2 pixel(s) outside")),
        "{:?}",
        inter.diagnostics
    );
    let sub = task_region(&m, &affs, &TaskRule::Excludes("grasp".into())).unwrap();
    assert_eq!(sub.mask.to_u8(), [1, 1, 1, 1, 0, 0, 0, 0]);
    assert!(sub.diagnostics.is_empty());
    let whole = task_region(&m, &affs, &TaskRule::Whole).unwrap();
    assert_eq!(whole.mask, m);
}

#[test]
fn not_rule_without_the_mask_falls_back_to_the_whole_object() {
    let m = rect(10, 10, 1, 1, 9, 9);
    let affs = BTreeMap::from([("grasp".to_string(), rect(10, 10, 1, 1, 3, 3))]);
    let q = task_region(&m, &affs, &TaskRule::Excludes("paint".into())).unwrap();
    assert_eq!(q.mask, m);
    assert_eq!(
        q.branch,
        RegionBranch::SubtractFallbackWhole("paint".into())
    );
    assert!(q.is_applicable());
    assert!(
        q.diagnostics[0].contains("no 'paint' mask"),
        "{:?}",
        q.diagnostics
    );
}

#[test]
fn requires_rule_without_the_mask_is_not_applicable() {
    let m = rect(10, 10, 1, 1, 9, 9);
    let q = task_region(&m, &BTreeMap::new(), &TaskRule::Requires("open".into())).unwrap();
    assert!(!q.is_applicable());
    assert!(q.is_empty());
    assert_eq!(q.mask.dims(), (10, 10));
    assert_eq!(q.branch, RegionBranch::NotApplicable("open".into()));
    assert!(
        q.diagnostics[0].contains("does not apply"),
        "{:?}",
        q.diagnostics
    );
}

#[test]
fn empty_region_is_reported_and_size_mismatch_is_an_error() {
    let m = rect(10, 10, 2, 2, 5, 5);
    let all = BTreeMap::from([("grasp".to_string(), rect(10, 10, 0, 0, 10, 10))]);
    let q = task_region(&m, &all, &TaskRule::Excludes("grasp".into())).unwrap();
    assert!(q.is_empty() && q.is_applicable());
    assert!(
        q.diagnostics.iter().any(|d| d.contains("empty")),
        "{:?}",
        q.diagnostics
    );
    let disjoint = BTreeMap::from([("grasp".to_string(), rect(10, 10, 6, 6, 9, 9))]);
    let q = task_region(&m, &disjoint, &TaskRule::Requires("grasp".into())).unwrap();
    assert!(q.is_empty() && q.is_applicable());
    let wrong = BTreeMap::from([("grasp".to_string(), rect(9, 10, 0, 0, 3, 3))]);
    assert!(task_region(&m, &wrong, &TaskRule::Requires("grasp".into())).is_err());
    assert!(task_region(&m, &wrong, &TaskRule::Excludes("grasp".into())).is_err());
}

fn names(v: Vec<&tog_engine::tasks::TaskDef>) -> Vec<&str> {
    v.into_iter().map(|t| t.name.as_str()).collect()
}

#[test]
fn applicability_follows_the_paper_categories() {
    let t = TaskTable::paper();
    assert_eq!(
        names(t.applicable_tasks("hammer", &["grasp"])),
        ["transport", "handover", "hitting"]
    );
    // Cable: handover excluded by the table; connecting needs the connect mask.
    assert_eq!(
        names(t.applicable_tasks("cable", &["connect", "grasp"])),
        ["transport", "connecting"]
    );
    assert_eq!(
        names(t.applicable_tasks("cable", &[] as &[&str])),
        ["transport"]
    );
    // Category spellings are normalized.
    assert_eq!(
        names(t.applicable_tasks("pizza_cutter", &["grasp"])),
        ["transport", "handover", "cutting"]
    );
    assert_eq!(
        names(t.applicable_tasks("paintbrush", &["grasp", "paint"])),
        ["transport", "handover", "painting"]
    );
    // NOT-rules apply without the mask (fallback to the whole object).
    assert_eq!(
        names(t.applicable_tasks("dustpan", &["grasp"])),
        ["transport", "handover", "sweeping"]
    );
    assert_eq!(
        names(t.applicable_tasks("toothpaste", &["grasp", "open"])),
        ["transport", "handover", "opening"]
    );
    assert_eq!(
        names(t.applicable_tasks("chisel", &["grasp"])),
        ["transport", "handover"]
    );
    assert_eq!(
        normalize_category("Measuring Cup"),
        normalize_category("measuring_cup")
    );
}

#[test]
fn json_overrides() {
    let mut t = TaskTable::paper();
    let json = r#"[{"name": "hitting", "rule": "NOT grasp", "categories": ["hammer", "mallet"]},
                   {"name": "pouring", "constraints": "NOT contain", "except_categories": ["pan"]}]"#;
    t.apply_json(json, Path::new("over.json")).unwrap();
    assert_eq!(t.tasks().len(), 22);
    assert_eq!(
        t.rule("hitting").unwrap(),
        &TaskRule::Excludes("grasp".into())
    );
    assert_eq!(
        t.get("pouring").unwrap().scope,
        CategoryScope::AllExcept(vec!["pan".into()])
    );
    assert!(names(t.applicable_tasks("mallet", &["grasp"])).contains(&"hitting"));
    assert!(!names(t.applicable_tasks("pan", &["grasp"])).contains(&"pouring"));

    let mut r = TaskTable::paper();
    r.apply_json(
        r#"{"replace": true, "tasks": [{"name": "poke"}]}"#,
        Path::new("r.json"),
    )
    .unwrap();
    assert_eq!(r.tasks().len(), 1);
    assert_eq!(r.rule("poke").unwrap(), &TaskRule::Whole);

    let bad =
        TaskTable::paper().apply_json(r#"[{"name": "x", "rule": "NOT a b"}]"#, Path::new("b.json"));
    let msg = bad.unwrap_err().to_string();
    assert!(
        msg.contains("b.json") && msg.contains("tasks[0].rule"),
        "{msg}"
    );
    let both = r#"[{"name": "x", "categories": ["a"], "except_categories": ["b"]}]"#;
    assert!(TaskTable::paper()
        .apply_json(both, Path::new("c.json"))
        .is_err());
    assert!(TaskTable::paper()
        .apply_json("{", Path::new("d.json"))
        .is_err());
}
