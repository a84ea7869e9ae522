//! The OS-TOG database JSON and TD-TOG reference-split loaders.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod kb_common;

use std::path::{Path, PathBuf};

use kb_common::{kinds_and_fields, mask, task_names};
use serde_json::json;
use tog_engine::kb::{decode_segmentation, KbSource, KnowledgeBase, ProblemKind};
use tog_engine::tasks::{RegionBranch, TaskRule};
use tog_kernels::rle::Rle;
use tog_kernels::BitMask;

fn rgb(dir: &Path, name: &str, w: u32, h: u32) -> PathBuf {
    kb_common::rgb_png(dir, name, w, h, |x, y| [x as u8, y as u8, 1])
}

#[test]
fn os_tog_database() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    rgb(d, "db/hammer.png", 10, 8);
    mask(d, "db/hammer_mask.png", 10, 8, [1, 1, 9, 7]);
    mask(d, "db/hammer_grasp.png", 10, 8, [1, 1, 4, 7]);
    rgb(d, "db/mug.png", 10, 8);
    mask(d, "db/mug_mask.png", 10, 8, [2, 2, 6, 6]);
    let db = d.join("database.json");
    std::fs::write(
        &db,
        json!({
            "objects": [
                {"name": "hammer", "img_path": "db/hammer.png", "mask_path": "db/hammer_mask.png",
                 "affordances": [{"name": "grasp", "mask_path": "db/hammer_grasp.png"}]},
                {"name": "mug", "img_path": "db/mug.png", "mask_path": "db/mug_mask.png", "affordances": []}
            ],
            "tasks": [{"name": "transport", "constraints": ""},
                      {"name": "handover", "constraints": "NOT grasp"},
                      {"name": "hitting", "constraints": "grasp"}]
        })
        .to_string(),
    )
    .unwrap();
    let src = KbSource::OsTog(db.clone());
    assert!(KnowledgeBase::check(&src).is_empty());
    let kb = KnowledgeBase::open(&src).unwrap();
    assert_eq!(kb.len(), 2);
    let h = kb.get("hammer").unwrap();
    assert_eq!(
        (h.category.as_str(), h.description.as_str()),
        ("hammer", "hammer")
    );
    assert_eq!(kb.vocabulary().iter().collect::<Vec<_>>(), ["grasp"]);
    assert_eq!(
        kb.tasks().rule("hitting").unwrap(),
        &TaskRule::Requires("grasp".into())
    );
    // handover on the mug (no grasp mask): whole object, as os_tog.
    let q = kb.task_region("mug", "handover").unwrap();
    assert_eq!(
        q.branch,
        RegionBranch::SubtractFallbackWhole("grasp".into())
    );
    assert_eq!(q.mask.area(), 16);
    let q = kb.task_region("hammer", "handover").unwrap();
    assert_eq!(q.mask.area(), 8 * 6 - 3 * 6);
    // os_tog tasks have no categories: hitting applies to any object with a grasp mask.
    let t = task_names(&kb, "hammer");
    assert_eq!(t, ["transport", "handover", "hitting"]);

    // Broken database: every problem at once.
    std::fs::write(
        &db,
        json!({
            "objects": [
                {"name": "hammer", "img_path": "db/missing.png", "mask_path": "db/hammer_mask.png",
                 "affordances": [{"name": "grasp"}]},
                {"name": "mug", "img_path": "db/mug.png", "mask_path": "db/hammer_mask.png"},
                {"img_path": "db/mug.png", "mask_path": "db/mug_mask.png"}
            ],
            "tasks": [{"name": "painting", "constraints": "NOT paint"}, {"name": "odd", "constraints": "a b"}]
        })
        .to_string(),
    )
    .unwrap();
    let problems = KnowledgeBase::check(&src);
    let got = kinds_and_fields(&problems);
    assert_eq!(
        got,
        [
            (ProblemKind::Malformed, "objects[0] (hammer).affordances[0]"),
            (ProblemKind::Malformed, "objects[2] (?).name"),
            (ProblemKind::Malformed, "tasks[1].constraints"),
            (
                ProblemKind::UnknownTaskAffordance,
                "tasks[0] (painting).rule"
            ),
            (ProblemKind::MissingFile, "objects[0] (hammer).image"),
        ],
        "{problems:#?}"
    );
    assert_eq!(problems[4].file, d.join("db/missing.png"));
}

fn td_tog_json(rle_compressed: &str) -> serde_json::Value {
    json!({
        "info": {"year": 2024},
        "images": [{"id": 1, "width": 8, "height": 6, "file_name": "ref/hammer_04.png", "depth_name": "d.png"},
                   {"id": 2, "width": 8, "height": 6, "file_name": "ref/mug_01.png"}],
        "super_categories": [{"id": 3, "name": "mug"}],
        "categories": [{"id": 10, "name": "hammer_04", "supercategory": "hammer", "description": "a wooden hammer"},
                       {"id": 11, "name": "mug_01", "supercategory": 3}],
        "affordances": [{"id": 1, "name": "grasp"}, {"id": 2, "name": "contain"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 10, "iscrowd": 0,
             "segmentation": [[1.0, 1.0, 1.0, 4.0, 6.0, 4.0, 6.0, 1.0]],
             "affordances": [{"aff_id": 1, "segmentation": {"size": [6, 8], "counts": [7, 3, 3, 3, 32]}}],
             "grasps": [[3.0, 2.5, 4.0, 2.0, 1.25]], "grasps_id": [1]},
            {"id": 2, "image_id": 2, "category_id": 11, "iscrowd": 0,
             "segmentation": {"size": [6, 8], "counts": rle_compressed},
             "affordances": [{"aff_id": 2, "segmentation": {"size": [6, 8], "counts": rle_compressed}}],
             "grasps": []}
        ]
    })
}

#[test]
fn td_tog_reference_split() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    rgb(d, "img/ref/hammer_04.png", 8, 6);
    rgb(d, "img/ref/mug_01.png", 8, 6);
    let mug = BitMask::from_fn(8, 6, |x, y| (2..5).contains(&x) && (1..4).contains(&y));
    let compressed = Rle::encode(&mug).unwrap().to_compressed();
    let json = d.join("reference.json");
    std::fs::write(&json, td_tog_json(&compressed).to_string()).unwrap();
    let src = KbSource::TdTog {
        json: json.clone(),
        images: d.join("img"),
    };
    let loaded = KnowledgeBase::load(&src).unwrap();
    assert!(loaded.problems.is_empty(), "{:#?}", loaded.problems);
    let kb = loaded.kb;
    let h = kb.get("hammer_04").unwrap();
    assert_eq!(
        (h.category.as_str(), h.subcategory.as_str()),
        ("hammer", "hammer_04")
    );
    assert_eq!(h.description, "a wooden hammer");
    assert_eq!(h.grasps, vec![[3.0, 2.5, 4.0, 2.0, 1.25]]);
    // Uncompressed column-major counts [7, 3, 3, 3, 32] on 6 rows: pixel
    // indices 7..10 (column 1, rows 1..4) and 13..16 (column 2, rows 1..4).
    let expected = BitMask::from_fn(8, 6, |x, y| {
        let i = x * 6 + y;
        (7..10).contains(&i) || (13..16).contains(&i)
    });
    assert_eq!(h.affordances["grasp"], expected);
    let polygon = tog_kernels::polygon::polygons_to_rle(
        &[vec![1.0, 1.0, 1.0, 4.0, 6.0, 4.0, 6.0, 1.0]],
        6,
        8,
    )
    .unwrap()
    .decode()
    .unwrap();
    assert_eq!(h.object_mask, polygon);
    let m = kb.get("mug_01").unwrap();
    assert_eq!(m.category, "mug");
    assert_eq!(m.description, "mug");
    assert_eq!(m.object_mask, mug);
    assert_eq!(m.affordances["contain"], mug);
    assert_eq!(
        kb.vocabulary().iter().collect::<Vec<_>>(),
        ["contain", "grasp"]
    );

    // Problems: unknown aff_id, RLE of the wrong size, missing image, bad grasp.
    let mut v = td_tog_json(&compressed);
    v["annotations"][0]["affordances"][0]["aff_id"] = json!(9);
    v["annotations"][1]["segmentation"]["size"] = json!([5, 8]);
    v["annotations"][1]["grasps"] = json!([[1, 1, 0, 1, 0]]);
    v["images"][0]["file_name"] = json!("ref/none.png");
    std::fs::write(&json, v.to_string()).unwrap();
    let problems = KnowledgeBase::check(&src);
    let got = kinds_and_fields(&problems);
    assert_eq!(
        got,
        [
            (
                ProblemKind::UnknownAffordance,
                "annotations[0] (hammer_04).affordances[0].aff_id"
            ),
            (
                ProblemKind::Malformed,
                "annotations[1] (mug_01).segmentation"
            ),
            (ProblemKind::MissingFile, "annotations[0] (hammer_04).image"),
            (ProblemKind::BadGrasp, "annotations[1] (mug_01).grasps[0]"),
        ],
        "{problems:#?}"
    );
}

#[test]
fn segmentation_decoding_errors() {
    assert!(decode_segmentation(None, 4, 4).is_err());
    assert!(decode_segmentation(Some(&json!([[1.0, 2.0]])), 4, 4).is_err());
    assert!(decode_segmentation(Some(&json!({"size": [4, 4], "counts": [3, 20]})), 4, 4).is_err());
    let ok =
        decode_segmentation(Some(&json!({"size": [2, 2], "counts": [1, 2, 1]})), 2, 2).unwrap();
    // Column-major: pixels 1 (x=0, y=1) and 2 (x=1, y=0) are set.
    assert_eq!(ok.to_u8(), [0, 1, 1, 0]);
}
