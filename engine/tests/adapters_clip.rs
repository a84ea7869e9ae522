//! The CLIP adapter end to end: the tiny random CLIP of tools/parity/clip.py
//! (`tests/fixtures/clip/tiny/`) behind [`ClipRecognizer`], through
//! `Pipeline::prepare` / `Pipeline::query` on a small synthetic scene. The
//! recognizer's scores in the trace must be tog-clip's own scores for the
//! same segments.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use image::{Rgb, RgbImage};
use tog_clip::{ClipConfig, ClipModel, ClipTokenizer, ZeroShotRecognizer};
use tog_engine::adapters::ClipRecognizer;
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::AlignedTransfer;
use tog_engine::pipeline::fixed::FixedSegmenter;
use tog_engine::pipeline::Pipeline;
use tog_engine::proposer::AntipodalProposer;
use tog_engine::tasks::TaskTable;
use tog_kernels::BitMask;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/clip/tiny")
        .join(rel)
}

fn tiny_recognizer() -> ZeroShotRecognizer {
    let cfg = ClipConfig::from_json_file(fixture("config.json")).unwrap();
    let (model, _) = tog_weights::load_safetensors(
        &[fixture("model.safetensors")],
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
        |vb| ClipModel::new(&cfg, vb),
    )
    .unwrap();
    let tok = ClipTokenizer::from_file(fixture("tokenizer.json")).unwrap();
    ZeroShotRecognizer::new(model, tok)
}

const W: usize = 200;
const H: usize = 150;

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

struct Spec {
    image: RgbImage,
    masks: Vec<BitMask>,
    handle: BitMask,
    head: BitMask,
}

/// A hammer (red handle, grey head), a blue square and a green bar on white.
fn scene() -> Spec {
    let handle = rect(20, 74, 100, 88);
    let head = rect(100, 60, 114, 100);
    let blue = rect(140, 20, 180, 60);
    let green = rect(130, 110, 190, 124);
    let mut image = RgbImage::from_pixel(W as u32, H as u32, Rgb([240, 240, 240]));
    paint(&mut image, &handle, [200, 30, 30]);
    paint(&mut image, &head, [120, 120, 120]);
    paint(&mut image, &blue, [30, 30, 200]);
    paint(&mut image, &green, [30, 180, 40]);
    let hammer = handle.or(&head).unwrap();
    Spec {
        image,
        masks: vec![blue, hammer, green],
        handle,
        head,
    }
}

fn kb(spec: &Spec) -> KnowledgeBase {
    let mut affordances = BTreeMap::new();
    affordances.insert("grasp".to_string(), spec.handle.clone());
    affordances.insert("hit".to_string(), spec.head.clone());
    let entry = KbEntry {
        key: "hammer_01".into(),
        category: "hammer".into(),
        subcategory: "hammer_01".into(),
        description: "a red mug".into(),
        image_path: PathBuf::from("hammer_01.png"),
        image: spec.image.clone(),
        object_mask: spec.handle.or(&spec.head).unwrap(),
        affordances,
        grasps: vec![],
    };
    KnowledgeBase::from_entries(
        vec![entry],
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap()
}

#[test]
fn clip_scores_in_the_trace_are_tog_clips_own() {
    let spec = scene();
    let kb = kb(&spec);
    let pipeline = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: spec.masks.clone(),
        }),
        Box::new(ClipRecognizer::new(tiny_recognizer())),
        Box::new(AlignedTransfer::default()),
        Box::new(AntipodalProposer::default()),
    );
    let scene = pipeline.prepare(spec.image.clone()).unwrap();
    assert_eq!(scene.segments().len(), 3, "SSF keeps three disjoint shapes");
    assert_eq!(scene.features().per_segment.len(), 3);
    let width = scene.features().per_segment[0].len();
    assert_eq!(width, 24, "the tiny CLIP's projection_dim");
    for f in &scene.features().per_segment {
        assert_eq!(f.len(), width);
        let norm: f32 = f.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "features are L2-normalized");
    }

    let trace = pipeline.query(&scene, &kb, "hammer_01", "hitting").unwrap();
    assert_eq!(trace.stages.recognizer, "clip-zero-shot");
    let rec = trace.recognition.as_ref().unwrap();
    assert_eq!(rec.scores.len(), 3);
    let total: f64 = rec.scores.iter().sum();
    assert!((total - 1.0).abs() < 1e-5, "softmax over segments: {total}");

    // tog-clip's own scoring, on tog-clip's own masked crops of the scene.
    let reference = tiny_recognizer();
    let bools: Vec<Vec<bool>> = spec.masks.iter().map(|m| m.to_bools()).collect();
    let segs: Vec<(&[bool], [i64; 4])> = spec
        .masks
        .iter()
        .zip(&bools)
        .map(|(m, b)| {
            let bb = m.bbox().unwrap();
            (
                b.as_slice(),
                [bb.x0.into(), bb.y0.into(), bb.x1.into(), bb.y1.into()],
            )
        })
        .collect();
    let want = reference
        .score_segments(&spec.image, &segs, "a red mug")
        .unwrap();
    for (g, w) in rec.scores.iter().zip(&want.scores) {
        assert!(
            (g - f64::from(*w)).abs() < 1e-5,
            "{:?} vs {:?}",
            rec.scores,
            want.scores
        );
    }
    assert_eq!(Some(rec.chosen), want.best);

    // And exactly its scores on the pipeline's own crops.
    let crops: Vec<RgbImage> = scene.crops().iter().map(|c| c.image.clone()).collect();
    let exact = reference.score(&crops, "a red mug").unwrap();
    let exact: Vec<f64> = exact.scores.iter().map(|v| f64::from(*v)).collect();
    assert_eq!(rec.scores, exact);

    // The rest of the pipeline ran on the chosen segment.
    assert_eq!(
        trace.object_mask.as_ref().unwrap(),
        &scene.segments()[rec.chosen].mask
    );
    assert_eq!(trace.task_region.as_ref().unwrap().dims(), (W, H));
    assert!(trace.grasp.is_some() || !trace.diagnostics.is_empty());
}

#[test]
fn missing_clip_weights_name_the_file_and_the_pull_command() {
    let empty = tempfile::tempdir().unwrap();
    let resolver = tog_weights::Resolver {
        weights_dir: Some(empty.path().to_path_buf()),
        hub_cache: None,
    };
    let msg = ClipRecognizer::load(&resolver)
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        msg.contains("model.safetensors") && msg.contains("tog weights pull clip-vit-b32"),
        "{msg}"
    );
}
