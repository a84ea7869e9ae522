//! The TD-TOG loader against masks decoded by pycocotools
//! (`tests/fixtures/kb/td_tog_mini`, written by `tools/parity/kb.py`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod kb_common;

use std::path::PathBuf;

use kb_common::task_names;
use serde_json::Value;
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_kernels::rle::Rle;
use tog_kernels::BitMask;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/kb/td_tog_mini")
}

fn expected_mask(v: &Value, h: usize, w: usize) -> BitMask {
    let rle = Rle::from_compressed(h, w, v["counts"].as_str().unwrap()).unwrap();
    let m = rle.decode().unwrap();
    assert_eq!(m.area(), v["area"].as_u64().unwrap());
    m
}

#[test]
fn td_tog_masks_match_pycocotools() {
    let dir = fixture();
    let src = KbSource::TdTog {
        json: dir.join("reference.json"),
        images: dir.join("images"),
    };
    let loaded = KnowledgeBase::load(&src).unwrap();
    assert!(loaded.problems.is_empty(), "{:#?}", loaded.problems);
    let kb = loaded.kb;
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let expected = expected.as_object().unwrap();
    assert_eq!(kb.len(), expected.len());
    for (key, exp) in expected {
        let e = kb.get(key).unwrap_or_else(|| panic!("{key} missing"));
        let (h, w) = (
            exp["height"].as_u64().unwrap() as usize,
            exp["width"].as_u64().unwrap() as usize,
        );
        assert_eq!(e.dims(), (w, h));
        assert_eq!(
            e.object_mask,
            expected_mask(&exp["mask"], h, w),
            "{key} object mask"
        );
        let affs = exp["affordances"].as_object().unwrap();
        assert_eq!(
            e.affordance_names(),
            affs.keys().map(String::as_str).collect::<Vec<_>>()
        );
        for (name, m) in affs {
            assert_eq!(
                e.affordances[name],
                expected_mask(m, h, w),
                "{key} affordance {name}"
            );
        }
    }
    let h = kb.get("hammer_01").unwrap();
    assert_eq!(
        (h.category.as_str(), h.description.as_str()),
        ("hammer", "a hammer with a wooden handle")
    );
    assert_eq!(h.grasps, vec![[8.0, 12.0, 10.0, 4.0, 1.2]]);
    assert_eq!(kb.get("mug_03").unwrap().category, "mug");
    let p = kb.get("pizza_cutter_02").unwrap();
    assert_eq!(p.category, "pizza cutter");
    let tasks = task_names(&kb, "pizza_cutter_02");
    assert_eq!(tasks, ["transport", "handover", "cutting"]);
    let q = kb.task_region("pizza_cutter_02", "cutting").unwrap();
    assert_eq!(q.mask, p.object_mask.and(&p.affordances["grasp"]).unwrap());
}
