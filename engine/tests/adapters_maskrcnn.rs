//! Mask R-CNN as Standard-TOG's affordance stage and as a segmenter, with the
//! tiny random detector of tests/fixtures/maskrcnn (its outputs are checked
//! against torchvision in tog-maskrcnn's parity test): loading (new and old
//! torchvision names, safetensors and `.pth`), class files, bad checkpoints
//! and inputs, the rule → region mapping, and empty detection sets.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{Device, Tensor};
use image::{Rgb, RgbImage};
use tog_engine::adapters::maskrcnn::read_maskrcnn_classes;
use tog_engine::adapters::{MaskRcnnAffordance, MaskRcnnModel, MaskRcnnSegmenter};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::MeanColourRecognizer;
use tog_engine::pipeline::Pipeline;
use tog_engine::proposer::AntipodalProposer;
use tog_engine::stages::{AffordanceRecognizer, ReferenceView, SegmentCrop, Segmenter};
use tog_engine::tasks::TaskTable;
use tog_engine::types::DiagnosticCode;
use tog_kernels::BitMask;
use tog_maskrcnn::MaskRcnnConfig;

fn fixture(f: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/maskrcnn")
        .join(f)
}

fn config() -> MaskRcnnConfig {
    MaskRcnnConfig::from_json_file(fixture("config.json")).unwrap()
}

fn classes_file(dir: &Path, names: &[&str]) -> PathBuf {
    let p = dir.join(format!("classes_{}.txt", names.len()));
    std::fs::write(&p, names.join("\n")).unwrap();
    p
}

fn model(classes: &[&str]) -> Arc<MaskRcnnModel> {
    let tmp = tempfile::tempdir().unwrap();
    let c = classes_file(tmp.path(), classes);
    let (m, _) =
        MaskRcnnModel::load(&[fixture("model.safetensors")], Some(config()), Some(&c)).unwrap();
    Arc::new(m)
}

fn image(i: usize) -> RgbImage {
    image::open(fixture(&format!("image_{i}.png")))
        .unwrap()
        .to_rgb8()
}

#[test]
fn old_and_new_torchvision_names_load_to_the_same_detector() {
    let (new, report) =
        MaskRcnnModel::load(&[fixture("model.safetensors")], Some(config()), None).unwrap();
    let (old, _) =
        MaskRcnnModel::load(&[fixture("model_legacy.pth")], Some(config()), None).unwrap();
    assert!(report.used.contains("rpn.head.conv.0.0.weight"));
    assert_eq!(new.classes(), ["class1", "class2", "class3"]);
    let img = image(0);
    let (a, b) = (new.detect(&img).unwrap(), old.detect(&img).unwrap());
    assert!(!a.detections.is_empty());
    let boxes =
        |o: &tog_maskrcnn::MaskRcnnOutput| o.detections.iter().map(|d| d.bbox).collect::<Vec<_>>();
    assert_eq!(boxes(&a), boxes(&b));
}

#[test]
fn class_files_must_match_the_predictor() {
    let tmp = tempfile::tempdir().unwrap();
    let fg =
        read_maskrcnn_classes(&classes_file(tmp.path(), &["handle", "blade", "head"]), 4).unwrap();
    assert_eq!(fg, ["handle", "blade", "head"]);
    let with_bg = read_maskrcnn_classes(
        &classes_file(tmp.path(), &["__background__", "handle", "blade", "head"]),
        4,
    )
    .unwrap();
    assert_eq!(with_bg, fg);
    let err = MaskRcnnModel::load(
        &[fixture("model.safetensors")],
        Some(config()),
        Some(&classes_file(tmp.path(), &["a", "b", "c", "d", "e"])),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("lists 5 classes") && err.contains("4 outputs"),
        "{err}"
    );
}

#[test]
fn a_broken_checkpoint_names_the_missing_and_misshaped_tensors() {
    let mut t: HashMap<String, Tensor> =
        candle_core::safetensors::load(fixture("model.safetensors"), &Device::Cpu).unwrap();
    t.remove("roi_heads.box_head.fc7.weight");
    t.insert(
        "rpn.head.cls_logits.bias".into(),
        Tensor::zeros(7, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("broken.safetensors");
    candle_core::safetensors::save(&t, &p).unwrap();
    let err = MaskRcnnModel::load(&[p], Some(config()), None)
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        err.contains("roi_heads.box_head.fc7.weight") && err.contains("rpn.head.cls_logits.bias"),
        "{err}"
    );
    // A checkpoint of another network is named as such.
    let err = MaskRcnnModel::load(&[fixture("../resnet/basic.safetensors")], None, None)
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        err.contains("not a torchvision Mask R-CNN checkpoint"),
        "{err}"
    );
}

#[test]
fn an_image_under_32_pixels_is_a_clear_error() {
    let m = model(&["handle", "blade", "head"]);
    let err = m
        .detect(&RgbImage::new(20, 64))
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        err.contains("20x64") && err.contains("at least 32"),
        "{err}"
    );
}

fn entry(w: usize, h: usize) -> KbEntry {
    let object = BitMask::from_fn(w, h, |x, y| x > 10 && y > 10 && x < w - 10 && y < h - 10);
    KbEntry {
        key: "scissors_01".into(),
        category: "scissors".into(),
        subcategory: "scissors_01".into(),
        description: "scissors".into(),
        image_path: PathBuf::from("scissors.png"),
        image: RgbImage::from_pixel(w as u32, h as u32, Rgb([200, 200, 200])),
        object_mask: object.clone(),
        affordances: BTreeMap::from([("blade".to_string(), object)]),
        grasps: vec![],
    }
}

#[test]
fn the_rule_selects_the_affordance_class_inside_or_outside_the_object() {
    let mut stage = MaskRcnnAffordance::new(model(&["handle", "blade", "head"]));
    stage.min_score = 0.0;
    let img = image(0);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (blade, n) = stage.affordance_mask(&img, "blade").unwrap();
    assert!(
        n > 0 && !blade.is_empty(),
        "the fixture detects label 2 ('blade')"
    );
    let target = SegmentCrop {
        image: img.clone(),
        mask: BitMask::from_fn(w, h, |x, _| x < w / 2),
        geometry: tog_engine::pipeline::crop::CropGeometry::for_mask(
            &BitMask::from_fn(w, h, |_, _| true),
            tog_engine::pipeline::crop::CropConfig::default(),
        )
        .unwrap(),
    };
    let e = entry(w, h);
    let view = |excludes| ReferenceView {
        entry: &e,
        affordance: Some("blade"),
        excludes,
        image: img.clone(),
        object_mask: e.object_mask.clone(),
        task_mask: e.object_mask.clone(),
        rotation_deg: 0.0,
        key: None,
    };
    let inside = stage.recognize(&view(false), &target).unwrap().value;
    assert_eq!(inside, target.mask.and(&blade).unwrap());
    let outside = stage.recognize(&view(true), &target).unwrap().value;
    assert_eq!(outside, target.mask.and_not(&blade).unwrap());
    assert!(!inside.is_empty() && !outside.is_empty());
    // Fewer detections at a higher score bar, none above 1.
    stage.min_score = 1.01;
    assert!(stage
        .recognize(&view(false), &target)
        .unwrap()
        .value
        .is_empty());
    let err = stage
        .affordance_mask(&img, "spout")
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        err.contains("\"spout\"") && err.contains("handle, blade, head"),
        "{err}"
    );
}

#[test]
fn segments_are_the_confident_detections_and_none_is_a_diagnostic() {
    let m = model(&["handle", "blade", "head"]);
    let img = image(1);
    let mut seg = MaskRcnnSegmenter::new(m.clone());
    let segments = seg.segment(&img).unwrap().value;
    assert!(!segments.is_empty());
    assert!(segments
        .iter()
        .all(|s| s.score >= 0.5 && !s.mask.is_empty() && s.source == "maskrcnn"));
    assert!(segments.windows(2).all(|p| p[0].score >= p[1].score));
    seg.min_score = 1.01;
    assert!(seg.segment(&img).unwrap().value.is_empty());
    let (w, h) = (img.width() as usize, img.height() as usize);
    let kb = KnowledgeBase::from_entries(
        vec![entry(w, h)],
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap();
    let pipeline = Pipeline::new(
        Box::new(seg),
        Box::new(MeanColourRecognizer),
        Box::new(MaskRcnnAffordance::new(m)),
        Box::new(AntipodalProposer::default()),
    );
    let scene = pipeline.prepare(img).unwrap();
    let t = pipeline
        .query(&scene, &kb, "scissors_01", "cutting")
        .unwrap();
    assert!(t.grasp.is_none());
    assert!(
        t.diagnostics
            .iter()
            .any(|d| d.code == DiagnosticCode::NoSegments),
        "{:?}",
        t.diagnostics
    );
}
