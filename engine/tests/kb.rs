//! Our own knowledge-base format: loading, validation that collects every
//! problem, lookups, and the atomic `add_entry`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod kb_common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use kb_common::{mask, task_names};
use serde_json::json;
use tog_engine::kb::{
    add_entry, AddOutcome, AddRequest, KbSource, KnowledgeBase, ProblemKind, MANIFEST_FILE,
};
use tog_engine::tasks::RegionBranch;

const W: u32 = 16;
const H: u32 = 12;

fn rgb(dir: &Path, name: &str, w: u32, h: u32) -> PathBuf {
    kb_common::rgb_png(dir, name, w, h, |x, y| [x as u8 * 10, y as u8 * 20, 7])
}

fn write_manifest(dir: &Path, v: serde_json::Value) {
    std::fs::write(
        dir.join(MANIFEST_FILE),
        serde_json::to_string_pretty(&v).unwrap(),
    )
    .unwrap();
}

/// A clean two-entry knowledge base.
fn good_kb(dir: &Path) {
    rgb(dir, "h/image.png", W, H);
    mask(dir, "h/mask.png", W, H, [2, 2, 14, 10]);
    mask(dir, "h/grasp.png", W, H, [2, 2, 8, 10]);
    rgb(dir, "c/image.png", W, H);
    mask(dir, "c/mask.png", W, H, [0, 0, 4, 4]);
    mask(dir, "c/connect.png", W, H, [0, 0, 2, 2]);
    write_manifest(
        dir,
        json!({"format": "tog-kb", "version": 1, "entries": [
            {"key": "hammer_04", "description": "a claw hammer", "image": "h/image.png",
             "mask": "h/mask.png", "affordances": {"grasp": "h/grasp.png"},
             "grasps": [[5.0, 6.0, 8.0, 3.0, 0.25], {"cx": 1, "cy": 2, "w": 3, "h": 4, "theta_rad": -1.5}]},
            {"key": "cable_01", "category": "cable", "subcategory": "usb", "description": "a usb cable",
             "image": "c/image.png", "mask": "c/mask.png", "affordances": {"connect": "c/connect.png"}}
        ]}),
    );
}

/// Every file's bytes under `dir`, by relative path.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.insert(p.strip_prefix(dir).unwrap().join(""), Vec::new());
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn loads_a_clean_knowledge_base() {
    let tmp = tempfile::tempdir().unwrap();
    good_kb(tmp.path());
    let src = KbSource::Dir(tmp.path().to_path_buf());
    let loaded = KnowledgeBase::load(&src).unwrap();
    assert!(loaded.problems.is_empty(), "{:?}", loaded.problems);
    let kb = KnowledgeBase::open(&src).unwrap();
    assert_eq!(kb.len(), 2);
    let h = kb.get("hammer_04").unwrap();
    assert_eq!(
        (h.category.as_str(), h.subcategory.as_str()),
        ("hammer", "hammer_04")
    );
    assert_eq!(h.dims(), (W as usize, H as usize));
    assert_eq!(h.object_mask.area(), 12 * 8);
    assert_eq!(h.affordances["grasp"].area(), 6 * 8);
    assert_eq!(
        h.grasps,
        vec![[5.0, 6.0, 8.0, 3.0, 0.25], [1.0, 2.0, 3.0, 4.0, -1.5]]
    );
    assert_eq!(h.image.get_pixel(3, 2).0, [30, 40, 7]);
    let c = kb.get("cable_01").unwrap();
    assert_eq!(
        (c.category.as_str(), c.subcategory.as_str()),
        ("cable", "usb")
    );
    assert_eq!(kb.by_category("Cable").count(), 1);
    assert_eq!(
        kb.categories().into_iter().collect::<Vec<_>>(),
        ["cable", "hammer"]
    );
    let tasks = task_names(&kb, "hammer_04");
    assert_eq!(tasks, ["transport", "handover", "hitting"]);
    let q = kb.task_region("hammer_04", "handover").unwrap();
    assert_eq!(q.branch, RegionBranch::Subtract("grasp".into()));
    assert_eq!(q.mask.area(), 6 * 8);
    let q = kb.task_region("cable_01", "handover").unwrap();
    assert_eq!(
        q.branch,
        RegionBranch::SubtractFallbackWhole("grasp".into())
    );
    let err = kb.entry("hammer_99").unwrap_err().to_string();
    assert!(
        err.contains("hammer_99") && err.contains("hammer_04"),
        "{err}"
    );
    assert!(kb.task_region("hammer_04", "juggling").is_err());
}

#[test]
fn a_malformed_knowledge_base_reports_every_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    rgb(d, "a/image.png", W, H);
    mask(d, "a/mask.png", W, H, [1, 1, 5, 5]);
    mask(d, "a/small.png", W - 1, H, [1, 1, 5, 5]);
    mask(d, "a/empty.png", W, H, [0, 0, 0, 0]);
    std::fs::write(d.join("a/garbage.png"), b"not a png").unwrap();
    write_manifest(
        d,
        json!({"format": "tog-kb", "version": 1, "affordances": ["grasp", "cut"],
               "tasks": [{"name": "pouring", "rule": "NOT contain"}],
               "entries": [
            {"key": "e0", "description": "missing image", "image": "a/nope.png", "mask": "a/mask.png"},
            {"key": "e1", "description": "garbage image", "image": "a/garbage.png", "mask": "a/mask.png"},
            {"key": "e2", "description": "small mask", "image": "a/image.png", "mask": "a/small.png"},
            {"key": "e3", "description": "aff problems", "image": "a/image.png", "mask": "a/mask.png",
             "affordances": {"paint": "a/mask.png", "grasp": "a/empty.png"}},
            {"key": "e3", "description": "duplicate", "image": "a/image.png", "mask": "a/mask.png"},
            {"key": "e5", "description": "grasps", "image": "a/image.png", "mask": "a/mask.png",
             "grasps": [[1, 1, 0, 3, 0], [1, 1, 2, null, 0], [1, 1, 2, 2, 0]]},
            {"key": "e6", "image": "a/image.png", "mask": "a/empty.png"},
            {"key": "e7", "description": "ok", "image": "a/image.png", "mask": "a/mask.png"}
        ]}),
    );
    let before = snapshot(d);
    let src = KbSource::Dir(d.to_path_buf());
    let problems = KnowledgeBase::check(&src);
    assert_eq!(
        snapshot(d),
        before,
        "check must not modify the knowledge base"
    );
    let find = |kind: ProblemKind, field: &str| {
        problems
            .iter()
            .find(|p| p.kind == kind && p.field == field)
            .unwrap_or_else(|| panic!("no {kind:?} at {field}: {problems:#?}"))
    };
    assert_eq!(
        find(ProblemKind::MissingFile, "entries[0] (e0).image").file,
        d.join("a/nope.png")
    );
    assert_eq!(
        find(ProblemKind::UnreadableImage, "entries[1] (e1).image").file,
        d.join("a/garbage.png")
    );
    let sm = find(ProblemKind::SizeMismatch, "entries[2] (e2).mask");
    assert_eq!(sm.file, d.join("a/small.png"));
    assert!(
        sm.message.contains("15x12") && sm.message.contains("16x12"),
        "{}",
        sm.message
    );
    assert_eq!(
        find(
            ProblemKind::UnknownAffordance,
            "entries[3] (e3).affordances.paint"
        )
        .file,
        d.join(MANIFEST_FILE)
    );
    assert_eq!(
        find(ProblemKind::EmptyMask, "entries[3] (e3).affordances.grasp").file,
        d.join("a/empty.png")
    );
    find(ProblemKind::DuplicateKey, "entries[4] (e3).key");
    find(ProblemKind::BadGrasp, "entries[5] (e5).grasps[0]");
    find(ProblemKind::BadGrasp, "entries[5] (e5).grasps[1]");
    find(ProblemKind::Malformed, "entries[6] (e6).description");
    find(ProblemKind::EmptyMask, "entries[6] (e6).mask");
    let t = find(
        ProblemKind::UnknownTaskAffordance,
        "tasks[0] (pouring).rule",
    );
    assert!(t.message.contains("contain"));
    assert_eq!(problems.len(), 11, "{problems:#?}");

    // Lenient load keeps only the clean entry; strict open lists every problem.
    let loaded = KnowledgeBase::load(&src).unwrap();
    assert_eq!(
        loaded
            .kb
            .entries()
            .iter()
            .map(|e| e.key.as_str())
            .collect::<Vec<_>>(),
        ["e7"]
    );
    let err = KnowledgeBase::open(&src).unwrap_err().to_string();
    assert!(
        err.contains("11 problem(s)") && err.contains("a/nope.png") && err.contains("grasps[1]"),
        "{err}"
    );
}

#[test]
fn unreadable_manifests_are_one_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = KnowledgeBase::check(&KbSource::Dir(tmp.path().join("nothing")));
    assert_eq!(missing.len(), 1);
    assert_eq!(missing[0].kind, ProblemKind::MissingFile);
    std::fs::write(tmp.path().join(MANIFEST_FILE), "{ not json").unwrap();
    let bad = KnowledgeBase::check(&KbSource::Dir(tmp.path().to_path_buf()));
    assert_eq!(bad.len(), 1);
    assert_eq!(
        (bad[0].kind, bad[0].file.clone()),
        (ProblemKind::Malformed, tmp.path().join(MANIFEST_FILE))
    );
    write_manifest(
        tmp.path(),
        json!({"format": "x", "version": 9, "entries": {}, "extra": 1}),
    );
    let fields: Vec<String> = KnowledgeBase::check(&KbSource::Dir(tmp.path().to_path_buf()))
        .into_iter()
        .map(|p| p.field)
        .collect();
    assert_eq!(fields, ["extra", "format", "version", "entries"]);
}

fn request(src: &Path, key: &str) -> AddRequest {
    AddRequest {
        key: key.to_string(),
        image: rgb(src, "in/image.png", W, H),
        mask: mask(src, "in/mask.png", W, H, [3, 3, 9, 9]).into(),
        affordances: vec![(
            "grasp".to_string(),
            mask(src, "in/grasp.png", W, H, [3, 3, 5, 9]).into(),
        )],
        grasps: vec![[4.0, 5.0, 6.0, 2.0, 0.5]],
        description: "a red mug".to_string(),
        category: Some("mug".to_string()),
        ..AddRequest::default()
    }
}

#[test]
fn add_creates_then_extends_a_knowledge_base() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    let req = request(tmp.path(), "mug_01");
    let AddOutcome::Added(rec) = add_entry(&kb_dir, &req).unwrap() else {
        panic!("rejected")
    };
    assert_eq!(rec.image, "entries/mug_01/image.png");
    let mut second = request(tmp.path(), "mug_02");
    second.category = None;
    let AddOutcome::Added(rec2) = add_entry(&kb_dir, &second).unwrap() else {
        panic!("rejected")
    };
    assert_eq!(rec2.category, "mug");
    let kb = KnowledgeBase::open(&KbSource::Dir(kb_dir.clone())).unwrap();
    assert_eq!(kb.len(), 2);
    let e = kb.get("mug_01").unwrap();
    assert_eq!(e.object_mask.area(), 36);
    assert_eq!(e.affordances["grasp"].area(), 12);
    assert_eq!(e.grasps, vec![[4.0, 5.0, 6.0, 2.0, 0.5]]);
    assert_eq!(e.description, "a red mug");
    assert!(!kb_dir.join("kb.json.tmp").exists());
    let leftovers: Vec<_> = std::fs::read_dir(&kb_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    let mut leftovers = leftovers;
    leftovers.sort();
    assert_eq!(leftovers, ["entries", "kb.json"]);
}

#[test]
fn a_rejected_add_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    good_kb(&kb_dir);
    let before = snapshot(&kb_dir);
    let mut bad = request(tmp.path(), "hammer_04"); // duplicate key
    bad.affordances.push((
        "paint".into(),
        mask(tmp.path(), "in/p.png", W, H, [0, 0, 0, 0]).into(),
    ));
    bad.affordances.push((
        "wobble".into(),
        mask(tmp.path(), "in/wob.png", W + 1, H, [0, 0, 2, 2]).into(),
    ));
    bad.grasps.push([1.0, 1.0, -2.0, 1.0, 0.0]);
    bad.description = " ".into();
    let AddOutcome::Rejected(problems) = add_entry(&kb_dir, &bad).unwrap() else {
        panic!("accepted")
    };
    let kinds: Vec<ProblemKind> = problems.iter().map(|p| p.kind).collect();
    for k in [
        ProblemKind::DuplicateKey,
        ProblemKind::EmptyMask,
        ProblemKind::UnknownAffordance,
        ProblemKind::SizeMismatch,
        ProblemKind::BadGrasp,
        ProblemKind::Malformed,
    ] {
        assert!(kinds.contains(&k), "{k:?} missing in {problems:#?}");
    }
    assert_eq!(snapshot(&kb_dir), before);
    // Into a directory that does not exist: nothing is created.
    let absent = tmp.path().join("absent");
    let mut bad = request(tmp.path(), "x_01");
    bad.mask = tmp.path().join("in/none.png").into();
    assert!(matches!(
        add_entry(&absent, &bad).unwrap(),
        AddOutcome::Rejected(_)
    ));
    assert!(!absent.exists());
    // An unknown affordance is accepted with extend_vocabulary.
    let mut ext = request(tmp.path(), "mug_03");
    ext.affordances = vec![(
        "pour".into(),
        mask(tmp.path(), "in/pour.png", W, H, [3, 3, 4, 4]).into(),
    )];
    ext.extend_vocabulary = true;
    assert!(matches!(
        add_entry(&kb_dir, &ext).unwrap(),
        AddOutcome::Added(_)
    ));
    let kb = KnowledgeBase::open(&KbSource::Dir(kb_dir)).unwrap();
    assert!(kb.vocabulary().contains("pour") && kb.vocabulary().contains("grasp"));
}

#[test]
fn a_failed_write_rolls_back() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    good_kb(&kb_dir);
    // A plain file where the entries directory must go: the write fails
    // after the staging directory and kb.json.tmp were written.
    std::fs::write(kb_dir.join("entries"), b"in the way").unwrap();
    let before = snapshot(&kb_dir);
    let err = add_entry(&kb_dir, &request(tmp.path(), "mug_01")).unwrap_err();
    assert!(err.to_string().contains("entries"), "{err}");
    assert_eq!(snapshot(&kb_dir), before);
}

#[test]
fn add_refuses_a_manifest_of_another_version() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    std::fs::create_dir_all(&kb_dir).unwrap();
    write_manifest(
        &kb_dir,
        json!({"format": "tog-kb", "version": 2, "entries": []}),
    );
    let before = snapshot(&kb_dir);
    let err = add_entry(&kb_dir, &request(tmp.path(), "mug_01"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("version 1"), "{err}");
    assert_eq!(snapshot(&kb_dir), before);
}

#[test]
fn concurrent_adds_from_threads_all_land() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = std::sync::Arc::new(tmp.path().join("new/kb"));
    let n = 8;
    let first = request(tmp.path(), "mug_00");
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(n));
    let handles: Vec<_> = (0..n)
        .map(|k| {
            let (kb_dir, barrier) = (kb_dir.clone(), barrier.clone());
            let req = AddRequest {
                key: format!("mug_{k:02}"),
                ..first.clone()
            };
            std::thread::spawn(move || {
                barrier.wait();
                add_entry(&kb_dir, &req).unwrap()
            })
        })
        .collect();
    for h in handles {
        assert!(matches!(h.join().unwrap(), AddOutcome::Added(_)));
    }
    let kb = KnowledgeBase::open(&KbSource::Dir(kb_dir.to_path_buf())).unwrap();
    assert_eq!(kb.len(), n);
    let mut left: Vec<String> = std::fs::read_dir(&*kb_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    left.sort();
    assert_eq!(left, ["entries", "kb.json"]);
}

#[test]
fn stale_staging_is_removed_by_the_next_write_only() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    good_kb(&kb_dir);
    std::fs::create_dir(kb_dir.join(".tog-add-gone_01-4242-17")).unwrap();
    std::fs::write(kb_dir.join(".kb.json.AbC123.tmp"), "{\"entr").unwrap();
    std::fs::write(kb_dir.join("kb.json.tmp"), "{").unwrap();
    let before = snapshot(&kb_dir);
    let check = tog_engine::kb::check_add(&kb_dir, &request(tmp.path(), "mug_01")).unwrap();
    assert!(matches!(check, AddOutcome::Checked(_)));
    assert_eq!(snapshot(&kb_dir), before, "a dry run removes nothing");
    let added = add_entry(&kb_dir, &request(tmp.path(), "mug_01")).unwrap();
    assert!(matches!(added, AddOutcome::Added(_)));
    for gone in [
        ".tog-add-gone_01-4242-17",
        ".kb.json.AbC123.tmp",
        "kb.json.tmp",
    ] {
        assert!(!kb_dir.join(gone).exists(), "{gone} left");
    }
    assert_eq!(
        KnowledgeBase::open(&KbSource::Dir(kb_dir)).unwrap().len(),
        3
    );
}

#[test]
fn a_field_given_twice_is_named_not_taken_for_another_key() {
    let tmp = tempfile::tempdir().unwrap();
    let kb_dir = tmp.path().join("kb");
    let d = kb_dir.as_path();
    good_kb(d);
    // entries[1] says "cable_01" and then, by a slip, "hammer_04" again; its
    // "grasps" of entries[0] twice too; and the top-level "format" twice.
    let text = std::fs::read_to_string(d.join(MANIFEST_FILE)).unwrap();
    let text = text
        .replacen(
            "\"key\": \"cable_01\"",
            "\"key\": \"cable_01\", \"key\": \"hammer_04\"",
            1,
        )
        .replacen("\"grasps\": [", "\"grasps\": [], \"grasps\": [", 1)
        .replacen(
            "\"format\": \"tog-kb\"",
            "\"format\": \"tog-kb\", \"format\": \"tog-kb\"",
            1,
        );
    std::fs::write(d.join(MANIFEST_FILE), &text).unwrap();
    let problems = KnowledgeBase::check(&KbSource::Dir(d.to_path_buf()));
    let fields: Vec<&str> = problems.iter().map(|p| p.field.as_str()).collect();
    assert_eq!(
        fields,
        [
            "format",
            "entries[0] (hammer_04).grasps",
            "entries[1] (hammer_04).key"
        ],
        "{problems:#?}"
    );
    assert!(problems.iter().all(|p| p.kind == ProblemKind::Malformed));
    assert!(problems[2]
        .message
        .contains("\"cable_01\", then \"hammer_04\""));
    assert!(!problems.iter().any(|p| p.kind == ProblemKind::DuplicateKey));
    // An add refuses to rewrite such a manifest.
    let req = request(tmp.path(), "mug_09");
    let before = snapshot(d);
    let err = add_entry(d, &req).unwrap_err();
    assert!(err.to_string().contains("refusing to modify it"), "{err}");
    assert_eq!(snapshot(d), before);
}

#[test]
fn an_os_tog_object_with_its_name_twice_is_named_as_such() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    rgb(d, "a.png", W, H);
    mask(d, "a_m.png", W, H, [1, 1, 9, 9]);
    let db = d.join("db.json");
    let object = |name: &str| {
        format!(
            r#"{{"name": "{name}", "img_path": "a.png", "mask_path": "a_m.png", "affordances": []}}"#
        )
    };
    let second = object("pan_02").replacen(
        "\"name\": \"pan_02\"",
        "\"name\": \"pan_02\", \"name\": \"pan_01\"",
        1,
    );
    std::fs::write(
        &db,
        format!(r#"{{"objects": [{}, {second}]}}"#, object("pan_01")),
    )
    .unwrap();
    let problems = KnowledgeBase::check(&KbSource::OsTog(db.clone()));
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert_eq!(problems[0].field, "objects[1] (pan_01).name");
    assert_eq!(problems[0].file, db);
    assert!(problems[0].message.contains("\"pan_02\", then \"pan_01\""));
}
