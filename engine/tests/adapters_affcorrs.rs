//! AffCorrs as the pipeline's affordance stage, with the tiny random DINO of
//! tests/fixtures/affcorrs/whole (its outputs are checked against the
//! reference in tog-affcorrs' whole_parity test): the stage runs inside a
//! query, returns a crop-sized mask, and reuses a reference's features.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use image::{Rgb, RgbImage};
use tog_affcorrs::dino::{Dino, DinoConfig};
use tog_affcorrs::transfer::{AffCorrs, AffCorrsConfig};
use tog_engine::adapters::{AffCorrsAffordance, TargetForeground};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::Pipeline;
use tog_engine::pipeline::{baseline::MeanColourRecognizer, fixed::FixedSegmenter};
use tog_engine::proposer::AntipodalProposer;
use tog_engine::tasks::TaskTable;
use tog_kernels::BitMask;

const W: usize = 240;
const H: usize = 180;

fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(W, H, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

fn paint(img: &mut RgbImage, m: &BitMask, c: [u8; 3]) {
    for (x, y, p) in img.enumerate_pixels_mut() {
        if m.get(x as usize, y as usize) {
            *p = Rgb(c);
        }
    }
}

fn affcorrs() -> AffCorrsAffordance {
    let cfg = DinoConfig::from_json_file(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/affcorrs/whole/config.json"),
    )
    .unwrap();
    let tensors = candle_core::safetensors::load(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/affcorrs/whole/dino.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    let dino = Dino::new(
        &cfg,
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )
    .unwrap();
    // Small load size and cluster counts keep the test quick; the reference
    // settings are exercised by tog-affcorrs' parity tests.
    let cfg = AffCorrsConfig {
        load_size: 96,
        matching: tog_affcorrs::matching::MatchConfig {
            n_kq: 4,
            n_kt: 12,
            n_kt_bg: 6,
            ..Default::default()
        },
        ..AffCorrsConfig::default()
    };
    let mut a = AffCorrsAffordance::new(AffCorrs::new(dino, cfg).unwrap());
    a.foreground = TargetForeground::Segment;
    a
}

#[test]
fn affcorrs_runs_as_the_affordance_stage_and_caches_reference_features() {
    let (handle, head) = (rect(30, 95, 130, 115), rect(130, 80, 150, 130));
    let mut scene = RgbImage::from_pixel(W as u32, H as u32, Rgb([235, 235, 235]));
    paint(&mut scene, &handle, [200, 30, 30]);
    paint(&mut scene, &head, [120, 120, 120]);
    let (kh, kd) = (rect(20, 45, 120, 65), rect(120, 30, 140, 80));
    let mut kb_img = RgbImage::from_pixel(W as u32, H as u32, Rgb([235, 235, 235]));
    paint(&mut kb_img, &kh, [200, 30, 30]);
    paint(&mut kb_img, &kd, [120, 120, 120]);
    let entry = KbEntry {
        key: "hammer_01".into(),
        category: "hammer".into(),
        subcategory: "hammer_01".into(),
        description: "a hammer".into(),
        image_path: PathBuf::from("hammer.png"),
        image: kb_img,
        object_mask: kh.or(&kd).unwrap(),
        affordances: BTreeMap::from([("grasp".to_string(), kh.clone())]),
        grasps: vec![],
    };
    let kb = KnowledgeBase::from_entries(
        vec![entry],
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap();
    let pipeline = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: vec![handle.or(&head).unwrap()],
        }),
        Box::new(MeanColourRecognizer),
        Box::new(affcorrs()),
        Box::new(AntipodalProposer::default()),
    );
    let s = pipeline.prepare(scene).unwrap();
    let t = pipeline.query(&s, &kb, "hammer_01", "hitting").unwrap();
    assert_eq!(t.stages.affordance, "affcorrs");
    let region = t.task_region.as_ref().expect("a task region");
    assert_eq!(region.dims(), (W, H));
    // The same question again: the reference view's DINO features are reused.
    let t2 = pipeline.query(&s, &kb, "hammer_01", "hitting").unwrap();
    assert_eq!(t2.task_region, t.task_region, "deterministic");
}

/// A knowledge-base entry of `img` whose object is `obj`.
fn box_entry(img: &RgbImage, obj: &BitMask) -> KbEntry {
    KbEntry {
        key: "box_01".into(),
        category: "box".into(),
        subcategory: "box_01".into(),
        description: String::new(),
        image_path: PathBuf::new(),
        image: img.clone(),
        object_mask: obj.clone(),
        affordances: BTreeMap::new(),
        grasps: vec![],
    }
}

#[test]
fn cached_reference_features_are_reused() {
    use tog_engine::pipeline::crop::CropConfig;
    use tog_engine::stages::{ReferenceKey, ReferenceView, SegmentCrop};
    let a = affcorrs();
    let obj = rect(40, 40, 200, 140);
    let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([20, 20, 20]));
    paint(&mut img, &obj, [180, 90, 40]);
    let crop = SegmentCrop::from_mask(&img, &obj, CropConfig::default()).unwrap();
    let g = crop.geometry;
    let entry = box_entry(&img, &obj);
    let half = g.crop_mask(&rect(40, 40, 120, 140)).unwrap();
    let view = ReferenceView {
        entry: &entry,
        affordance: Some("grasp"),
        excludes: false,
        image: crop.image.clone(),
        object_mask: crop.mask.clone(),
        task_mask: half,
        rotation_deg: 0.0,
        key: Some(ReferenceKey {
            kb: 1,
            object: entry.key.clone(),
            crop: CropConfig::default(),
            rotation_bits: 0.0f64.to_bits(),
        }),
    };
    let m1 = a.transfer(&view, &crop).unwrap().value;
    assert_eq!(a.cached_references(), 1);
    let m2 = a.transfer(&view, &crop).unwrap().value;
    assert_eq!(a.cached_references(), 1);
    assert_eq!(m1, m2);
    assert_eq!(m1.dims(), crop.mask.dims());
    // A view without a key is computed afresh, not cached (and not hashed).
    let unkeyed = ReferenceView {
        key: None,
        ..view.clone()
    };
    assert_eq!(a.transfer(&unkeyed, &crop).unwrap().value, m1);
    assert_eq!(a.cached_references(), 1);
    // An empty part: a defined (empty) region with a diagnostic, no panic.
    let empty = ReferenceView {
        task_mask: BitMask::new(crop.mask.dims().0, crop.mask.dims().1),
        ..view
    };
    let out = a.transfer(&empty, &crop).unwrap();
    assert!(out.value.is_empty());
    assert!(
        out.diagnostics
            .iter()
            .any(|d| d.message.starts_with("affcorrs: ") && d.message.contains("empty")),
        "{:?}",
        out.diagnostics
    );
}

#[test]
fn a_further_question_on_a_segment_reuses_its_features_and_answers_the_same() {
    use tog_engine::pipeline::crop::CropConfig;
    use tog_engine::stages::{ReferenceKey, ReferenceView, SegmentCrop, TargetKey};
    // Caches of one entry each: the bounds are what they say.
    let a = affcorrs().with_cache_sizes(1, 1);
    let obj = rect(40, 40, 200, 140);
    let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([20, 20, 20]));
    paint(&mut img, &obj, [180, 90, 40]);
    paint(&mut img, &rect(40, 40, 120, 140), [60, 120, 200]);
    let crop = SegmentCrop::from_mask(&img, &obj, CropConfig::default()).unwrap();
    let g = crop.geometry;
    let entry = box_entry(&img, &obj);
    let view = |task: BitMask| ReferenceView {
        entry: &entry,
        affordance: Some("grasp"),
        excludes: false,
        image: crop.image.clone(),
        object_mask: crop.mask.clone(),
        task_mask: task,
        rotation_deg: 0.0,
        key: Some(ReferenceKey {
            kb: 1,
            object: entry.key.clone(),
            crop: CropConfig::default(),
            rotation_bits: 0.0f64.to_bits(),
        }),
    };
    let left = view(g.crop_mask(&rect(40, 40, 120, 140)).unwrap());
    let right = view(g.crop_mask(&rect(120, 40, 200, 140)).unwrap());
    let key = TargetKey {
        scene: 7,
        segment: 0,
    };
    // Two tasks on one target: the cached features give what a fresh
    // computation gives, task for task.
    for v in [&left, &right, &left] {
        let fresh = a.transfer(v, &crop).unwrap();
        let kept = a.transfer_target(v, &crop, key).unwrap();
        assert_eq!(fresh, kept);
    }
    assert_eq!(a.cached_targets(), 1);
    // Another segment evicts the first (cap 1), and answers alike.
    let other = TargetKey {
        scene: 7,
        segment: 1,
    };
    assert_eq!(
        a.transfer_target(&left, &crop, other).unwrap(),
        a.transfer(&left, &crop).unwrap()
    );
    assert_eq!(a.cached_targets(), 1);
    assert_eq!(a.cached_references(), 1);
    // Caches of size 0 keep nothing.
    let none = affcorrs().with_cache_sizes(0, 0);
    assert_eq!(
        none.transfer_target(&left, &crop, key).unwrap(),
        a.transfer(&left, &crop).unwrap()
    );
    assert_eq!((none.cached_targets(), none.cached_references()), (0, 0));
}
