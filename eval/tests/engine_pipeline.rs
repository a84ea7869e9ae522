//! The engine's composed pipeline (ground-truth segments, mean-colour
//! recognition, aligned affordance transfer, antipodal proposer: no
//! weights) run through the evaluator on a synthetic two-object scene.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

use image::{Rgb, RgbImage};
use serde_json::json;
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::AlignedTransfer;
use tog_engine::pipeline::Pipeline;
use tog_engine::pipeline::{baseline::MeanColourRecognizer, fixed::FixedSegmenter};
use tog_engine::proposer::AntipodalProposer;
use tog_engine::tasks::TaskTable;
use tog_eval::annotations::Dataset;
use tog_eval::engine_pipeline::{EnginePipeline, SegmentSource};
use tog_eval::score::{score, ScoreOptions};
use tog_eval::trials::{enumerate_trials, SplitConfig};
use tog_kernels::BitMask;

const W: u32 = 96;
const H: u32 = 64;

/// Rectangles `[x0, y0, x1, y1)` of the two objects and their colours.
const OBJECTS: [(&str, [u32; 4], [u8; 3]); 2] = [
    ("hammer_01", [6, 8, 46, 32], [200, 30, 30]),
    ("spoon_04", [52, 30, 90, 56], [30, 40, 210]),
];

fn rect_mask(r: [u32; 4]) -> BitMask {
    BitMask::from_fn(W as usize, H as usize, |x, y| {
        (r[0] as usize..r[2] as usize).contains(&x) && (r[1] as usize..r[3] as usize).contains(&y)
    })
}

fn poly(r: [u32; 4]) -> Vec<f64> {
    // pycocotools rasterises the polygon (x0,y0)-(x1-1,y1-1) to exactly [x0,x1) x [y0,y1).
    let (a, b, c, d) = (
        r[0] as f64,
        r[1] as f64,
        r[2] as f64 - 1.0,
        r[3] as f64 - 1.0,
    );
    vec![a, b, c, b, c, d, a, d]
}

fn write_split(dir: &Path) -> RgbImage {
    let mut img = RgbImage::from_pixel(W, H, Rgb([240, 240, 240]));
    let mut anns = Vec::new();
    for (i, (_, r, c)) in OBJECTS.iter().enumerate() {
        // The grasp half is darker.
        for y in r[1]..r[3] {
            for x in r[0]..r[2] {
                let k = if x < (r[0] + r[2]) / 2 { 2 } else { 1 };
                img.put_pixel(x, y, Rgb([c[0] / k, c[1] / k, c[2] / k]));
            }
        }
        let half = [r[0], r[1], (r[0] + r[2]) / 2, r[3]];
        let cx = (r[0] + r[2]) as f64 / 2.0;
        let cy = (r[1] + r[3]) as f64 / 2.0;
        anns.push(json!({
            "id": i + 1, "image_id": 1, "category_id": i + 1, "iscrowd": 0,
            "segmentation": [poly(*r)],
            "affordances": [{"aff_id": 1, "segmentation": [poly(half)]}],
            "grasps": [[cx, cy, 30.0, 8.0, 0.0], [cx, cy, 20.0, 8.0, 1.5]],
            "grasps_id": [2 * i + 1, 2 * i + 2]
        }));
    }
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    img.save(dir.join("rgb/0001.png")).unwrap();
    let ds = json!({
        "images": [{"id": 1, "width": W, "height": H, "file_name": "rgb/0001.png"}],
        "categories": [{"id": 1, "name": "hammer_01", "supercategory": "hammer"},
                        {"id": 2, "name": "spoon_04", "supercategory": "spoon"}],
        "affordances": [{"id": 1, "name": "grasp"}],
        "annotations": anns
    });
    std::fs::write(dir.join("annotations.json"), ds.to_string()).unwrap();
    img
}

fn kb(img: &RgbImage) -> KnowledgeBase {
    let entries = OBJECTS
        .iter()
        .map(|(name, r, _)| {
            let mut affs = BTreeMap::new();
            affs.insert(
                "grasp".to_string(),
                rect_mask([r[0], r[1], (r[0] + r[2]) / 2, r[3]]),
            );
            KbEntry {
                key: name.to_string(),
                category: name.rsplit_once('_').unwrap().0.to_string(),
                subcategory: name.to_string(),
                description: format!("a {name}"),
                image_path: "scene.png".into(),
                image: img.clone(),
                object_mask: rect_mask(*r),
                affordances: affs,
                grasps: vec![],
            }
        })
        .collect();
    KnowledgeBase::from_entries(entries, TaskTable::paper(), KbSource::Dir("mem".into())).unwrap()
}

#[test]
fn engine_pipeline_runs_and_scores() {
    let dir = tempfile::tempdir().unwrap();
    let img = write_split(dir.path());
    let ds = Dataset::load(&dir.path().join("annotations.json")).unwrap();
    let core = Pipeline::new(
        Box::new(FixedSegmenter::default()),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(AntipodalProposer::default()),
    );
    let mut p = EnginePipeline::new(
        "gt-segments-baseline",
        core,
        kb(&img),
        SegmentSource::GroundTruth,
    );
    let trials = enumerate_trials(&ds, &TaskTable::paper(), &SplitConfig::default());
    assert_eq!(trials.len(), 6); // transport, handover, hitting / scooping each
    let preds = dir.path().join("out.jsonl");
    let s = tog_eval::pipeline::run(
        &ds,
        dir.path(),
        &trials,
        &mut p,
        &preds,
        None,
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(s.ran, 6);
    let file = tog_eval::predictions::read(&preds, &ds, false).unwrap();
    let text = std::fs::read_to_string(&preds).unwrap();
    // Segments are written once per scene.
    assert_eq!(text.matches("\"segments\"").count(), 1);
    let r = score(&ds, &file, &ScoreOptions::default()).unwrap();
    let all = &r.trial_metrics["all"];
    assert_eq!(all.trials, 6);
    assert_eq!(all.recognition_accuracy, 1.0);
    // `transport` has no rule: the predicted region is the chosen segment, the
    // ground truth the object mask, so F1 is 1. (The affordance tasks depend
    // on the engine's rotation alignment, which is tested in the engine.)
    let outs =
        tog_eval::score::score_trials(&ds, &trials, &file, &ScoreOptions::default(), r.split_kind)
            .unwrap();
    for o in outs.iter().filter(|o| o.trial.task == "transport") {
        assert_eq!(o.affordance_f1, 1.0, "{}", o.trial.describe());
    }
    let seg = &r.segmentation["all"];
    assert_eq!(seg.mean_best_iou, 1.0);
    assert!((seg.coco.ap - 1.0).abs() < 1e-12, "{:?}", seg.coco);
    // The segmenter's output before SSF (here the ground-truth masks, every
    // one of them) is written once per scene too, and scored on its own.
    assert_eq!(text.matches("\"segments_before_ssf\"").count(), 1);
    let raw = tog_eval::score::scene_segments_before_ssf(&file);
    let objects = ds.annotations.iter().filter(|a| !a.iscrowd).count();
    assert_eq!(raw.values().map(|s| s.len()).sum::<usize>(), objects);
    let before = &r.segmentation_before_ssf["all"];
    assert_eq!(before.mean_best_iou, 1.0);
    assert_eq!(before.instances, objects);
    // Predictions without the field give a report without the table.
    let stripped: String = text
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("segments_before_ssf");
            v.to_string() + "\n"
        })
        .collect();
    let plain = dir.path().join("plain.jsonl");
    std::fs::write(&plain, stripped).unwrap();
    let file = tog_eval::predictions::read(&plain, &ds, false).unwrap();
    let r2 = score(&ds, &file, &ScoreOptions::default()).unwrap();
    assert!(r2.segmentation_before_ssf.is_empty());
    assert_eq!(r2.segmentation, r.segmentation);
    assert!(!serde_json::to_string(&r2)
        .unwrap()
        .contains("segmentation_before_ssf"));
}
