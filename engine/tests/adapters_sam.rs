//! The SAM adapter end to end: the tiny trained SAM of tools/parity/sam.py
//! (`tests/fixtures/sam/tiny_sam.safetensors`) behind [`SamSegmenter`],
//! through `Pipeline::prepare` / `Pipeline::query` on a small synthetic scene.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use image::{Rgb, RgbImage};
use tog_engine::adapters::{SamSegmenter, SAM_SEGMENTER_NAME};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::AlignedTransfer;
use tog_engine::pipeline::baseline::MeanColourRecognizer;
use tog_engine::pipeline::Pipeline;
use tog_engine::proposer::AntipodalProposer;
use tog_engine::stages::Segmenter;
use tog_engine::tasks::TaskTable;
use tog_kernels::BitMask;
use tog_sam::{AmgConfig, SamAutomaticMaskGenerator, Segmentation};

#[path = "../../models/sam/tests/common/tiny.rs"]
mod tiny_sam;
use tiny_sam::tiny_config;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/sam")
        .join(rel)
}

/// Relaxed thresholds so that the tiny model yields masks on any scene;
/// a small grid keeps the test fast.
fn relaxed() -> AmgConfig {
    AmgConfig {
        points_per_side: Some(8),
        pred_iou_thresh: 0.0,
        stability_score_thresh: 0.0,
        ..AmgConfig::default()
    }
}

fn load(amg: AmgConfig) -> SamSegmenter {
    let (seg, report) =
        SamSegmenter::from_safetensors(&[fixture("tiny_sam.safetensors")], &tiny_config(), amg)
            .unwrap();
    assert!(!report.used.is_empty());
    seg
}

const W: usize = 160;
const H: usize = 120;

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

/// A hammer (red handle 60×12, grey head 12×30) and a blue square on black.
fn scene() -> (RgbImage, BitMask, BitMask) {
    let handle = rect(20, 59, 80, 71);
    let head = rect(80, 50, 92, 80);
    let mug = rect(115, 20, 145, 50);
    let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([0, 0, 0]));
    paint(&mut img, &handle, [200, 30, 30]);
    paint(&mut img, &head, [120, 120, 120]);
    paint(&mut img, &mug, [30, 30, 200]);
    (img, handle, head)
}

fn kb(image: &RgbImage, handle: &BitMask, head: &BitMask) -> KnowledgeBase {
    let mut affordances = BTreeMap::new();
    affordances.insert("grasp".to_string(), handle.clone());
    affordances.insert("hit".to_string(), head.clone());
    let entry = KbEntry {
        key: "hammer_01".into(),
        category: "hammer".into(),
        subcategory: "hammer_01".into(),
        description: "a hammer".into(),
        image_path: PathBuf::from("hammer_01.png"),
        image: image.clone(),
        object_mask: handle.or(head).unwrap(),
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
fn segments_are_the_generators_masks_and_scores() {
    let seg = load(relaxed());
    let (img, _, _) = scene();
    let got = seg.segment(&img).unwrap().value;
    assert!(!got.is_empty(), "relaxed thresholds must give masks");

    let sam_img = tog_engine::adapters::sam_image(&img).unwrap();
    let want = SamAutomaticMaskGenerator::new(seg.model(), relaxed())
        .unwrap()
        .generate(&sam_img)
        .unwrap();
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        let Segmentation::Binary(m) = &w.segmentation else {
            panic!("default output mode is binary");
        };
        assert_eq!(&g.mask, m);
        assert_eq!(g.mask.dims(), (W, H));
        assert_eq!(g.mask.area(), w.area);
        assert_eq!(g.score, f64::from(w.predicted_iou));
        assert_eq!(g.source, SAM_SEGMENTER_NAME);
        assert_eq!(g.bbox, g.mask.bbox());
    }
}

#[test]
fn sam_runs_through_the_pipeline_query() {
    let (img, handle, head) = scene();
    let kb = kb(&img, &handle, &head);
    let pipeline = Pipeline::new(
        Box::new(load(relaxed())),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(AntipodalProposer::default()),
    );
    let scene = pipeline.prepare(img.clone()).unwrap();
    let raw = scene.raw_segments().len();
    assert!(raw > 0);
    assert_eq!(scene.ssf().len(), raw);
    assert_eq!(scene.crops().len(), scene.segments().len());
    for c in scene.crops() {
        assert_eq!(
            c.mask.dims(),
            (c.image.width() as usize, c.image.height() as usize)
        );
    }
    let trace = pipeline.query(&scene, &kb, "hammer_01", "hitting").unwrap();
    assert_eq!(trace.stages.segmenter, SAM_SEGMENTER_NAME);
    assert_eq!(trace.segments_raw.len(), raw);
    assert_eq!((trace.width, trace.height), (W, H));
    if scene.segments().is_empty() {
        assert!(trace.grasp.is_none() && !trace.diagnostics.is_empty());
    } else {
        let rec = trace.recognition.as_ref().unwrap();
        assert_eq!(rec.scores.len(), scene.segments().len());
        assert_eq!(trace.object_mask.as_ref().unwrap().dims(), (W, H));
        assert_eq!(trace.task_region.as_ref().unwrap().dims(), (W, H));
        // Either a grasp, or a diagnostic saying why there is none.
        assert!(trace.grasp.is_some() || !trace.diagnostics.is_empty());
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_problem() {
    let seg = load(relaxed());
    let tiny = RgbImage::new(4, 4);
    let msg = seg.segment(&tiny).unwrap_err().report().to_string();
    assert!(msg.contains("sam-amg") && msg.contains("4x4"), "{msg}");

    let bad_grid = AmgConfig {
        points_per_side: None,
        ..AmgConfig::default()
    };
    let (model, _) = tog_weights::load_checkpoint_with(
        &[fixture("tiny_sam.safetensors")],
        &tog_weights::KeyMap::identity(),
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
        |vb| tog_sam::Sam::new(&tiny_config(), vb),
    )
    .unwrap();
    let msg = SamSegmenter::new(model, bad_grid)
        .unwrap_err()
        .report()
        .to_string();
    assert!(msg.contains("points_per_side"), "{msg}");

    // The CLIP checkpoint has none of SAM's tensors: the error names one.
    let clip = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/clip/tiny/model.safetensors");
    let msg = SamSegmenter::from_safetensors(&[clip], &tiny_config(), relaxed())
        .unwrap_err()
        .report()
        .to_string();
    assert!(
        msg.contains("missing tensor image_encoder.") && msg.contains("model.safetensors"),
        "{msg}"
    );
}

#[test]
fn transformers_named_checkpoint_gives_the_same_segments() {
    use tog_engine::adapters::sam::SamNaming;
    let meta = fixture("tiny_sam.safetensors");
    let hf = fixture("tiny_sam_hf.safetensors");
    assert_eq!(SamNaming::detect(&[meta]).unwrap(), SamNaming::Meta);
    assert_eq!(
        SamNaming::detect(std::slice::from_ref(&hf)).unwrap(),
        SamNaming::Transformers
    );
    let (via_hf, report) =
        SamSegmenter::from_safetensors(&[hf], &tiny_config(), relaxed()).unwrap();
    assert!(report.used.iter().all(|n| !n.starts_with("image_encoder.")));
    let (img, _, _) = scene();
    let a = load(relaxed()).segment(&img).unwrap().value;
    let b = via_hf.segment(&img).unwrap().value;
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(x.mask.iou(&y.mask).unwrap() >= 0.99);
        assert!((x.score - y.score).abs() < 1e-4);
    }

    let not_st = std::env::temp_dir().join("tog-adapters-not-safetensors.bin");
    std::fs::write(&not_st, b"\xff\xff\xff\xff\xff\xff\xff\xffjunk").unwrap();
    let msg = SamNaming::detect(&[not_st]).unwrap_err().to_string();
    assert!(msg.contains("not a safetensors file"), "{msg}");
}
