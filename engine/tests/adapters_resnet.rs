//! The ResNet recognizers against the reference: N-net embeddings, distances
//! and choice on tools/parity/resnet.py's port of os_tog's inference
//! (tests/fixtures/resnet/nnet), the classifier's probabilities, checkpoint
//! loading (.pth with os_tog's names vs safetensors), caching, and bad input.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use candle_core::Device;
use image::RgbImage;
use tog_engine::adapters::resnet::{load_resnet, read_class_list};
use tog_engine::adapters::{ClassifierRecognizer, NNetRecognizer};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::AlignedTransfer;
use tog_engine::pipeline::crop::CropConfig;
use tog_engine::pipeline::fixed::FixedSegmenter;
use tog_engine::pipeline::{Pipeline, PipelineConfig};
use tog_engine::proposer::AntipodalProposer;
use tog_engine::stages::{ObjectRecognizer, SegmentCrop};
use tog_engine::tasks::TaskTable;
use tog_engine::types::{DiagnosticCode, Segment};
use tog_kernels::BitMask;
use tog_resnet::{NNet, ResNetConfig};
use tog_weights::KeyMap;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/resnet")
        .join(rel)
}

fn expected() -> std::collections::HashMap<String, candle_core::Tensor> {
    candle_core::safetensors::load(fixture("nnet/expected.safetensors"), &Device::Cpu).unwrap()
}

fn png(rel: &str) -> RgbImage {
    image::open(fixture(rel)).unwrap().to_rgb8()
}

fn headless() -> ResNetConfig {
    ResNetConfig::from_json_file(fixture("bottleneck.json"))
        .unwrap()
        .with_classes(None)
}

/// N-net from os_tog's checkpoint naming (`module.feature_extractor.model.N.`).
fn os_tog_nnet() -> NNetRecognizer {
    let (net, report) = load_resnet(
        &[fixture("bottleneck_os_tog.pth")],
        &KeyMap::os_tog_nnet(),
        &headless(),
    )
    .unwrap();
    assert!(
        report
            .unused
            .iter()
            .all(|n| n.ends_with("num_batches_tracked")),
        "{:?}",
        report.unused
    );
    NNetRecognizer::new(NNet::new(net), true)
}

fn scene() -> (RgbImage, Vec<Segment>, Vec<SegmentCrop>) {
    let image = png("nnet/scene.png");
    let masks = candle_core::safetensors::load(fixture("nnet/masks.safetensors"), &Device::Cpu)
        .unwrap()["masks"]
        .to_vec3::<u8>()
        .unwrap();
    let (w, h) = (image.width() as usize, image.height() as usize);
    let mut segments = Vec::new();
    let mut crops = Vec::new();
    for m in &masks {
        let mask = BitMask::from_fn(w, h, |x, y| m[y][x] != 0);
        crops.push(SegmentCrop::from_mask(&image, &mask, CropConfig::default()).unwrap());
        segments.push(Segment::new(mask, 1.0, "fixture"));
    }
    (image, segments, crops)
}

fn reference(i: usize) -> KbEntry {
    let image = png(&format!("nnet/ref_{i}.png"));
    let mask_img = image::open(fixture(&format!("nnet/ref_{i}_mask.png")))
        .unwrap()
        .to_luma8();
    let (w, h) = (image.width() as usize, image.height() as usize);
    let object_mask = BitMask::from_fn(w, h, |x, y| {
        mask_img.get_pixel(x as u32, y as u32).0[0] > 127
    });
    KbEntry {
        key: format!("ref_{i}"),
        category: if i == 0 { "disc".into() } else { "bar".into() },
        subcategory: format!("ref_{i}"),
        description: String::new(),
        image_path: fixture(&format!("nnet/ref_{i}.png")),
        image,
        object_mask,
        affordances: BTreeMap::new(),
        grasps: vec![],
    }
}

#[test]
fn engine_crops_and_reference_inputs_equal_os_togs_bytes() {
    let (_, _, crops) = scene();
    for (s, c) in crops.iter().enumerate() {
        assert_eq!(
            c.image,
            png(&format!("nnet/scene_input_{s}.png")),
            "scene crop {s}"
        );
    }
    for r in 0..2 {
        let got = NNetRecognizer::reference_input(&reference(r)).unwrap();
        assert_eq!(
            got,
            png(&format!("nnet/ref_input_{r}.png")),
            "reference {r}"
        );
    }
}

#[test]
fn nnet_embeddings_distances_and_choice_match_os_tog() {
    let rec = os_tog_nnet();
    let (image, segments, crops) = scene();
    let features = rec.prepare(&image, &segments, &crops).unwrap().value;
    let want = expected();
    let scene_emb = want["scene_emb"].to_vec2::<f32>().unwrap();
    let ref_emb = want["ref_emb"].to_vec2::<f32>().unwrap();
    let dist = want["dist"].to_vec2::<f32>().unwrap();
    let chosen = want["chosen"].to_vec1::<i64>().unwrap();
    for (a, b) in features.per_segment.iter().zip(&scene_emb) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-4, "scene embedding {x} vs {y}");
        }
    }
    for r in 0..2 {
        let entry = reference(r);
        let e = rec.reference_embedding(&entry).unwrap();
        for (x, y) in e.iter().zip(&ref_emb[r]) {
            assert!((x - y).abs() < 1e-4, "reference embedding {x} vs {y}");
        }
        let scores = rec.score(&features, &entry).unwrap().value;
        for (s, d) in scores.iter().zip(&dist[r]) {
            assert!((-s - f64::from(*d)).abs() < 1e-4, "distance {} vs {d}", -s);
        }
        let best = (0..scores.len())
            .max_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(b.cmp(&a)))
            .unwrap();
        assert_eq!(best as i64, chosen[r], "reference {r}: {scores:?}");
    }
}

#[test]
fn os_tog_pth_and_safetensors_checkpoints_embed_identically() {
    let a = os_tog_nnet();
    let (net, _) = load_resnet(
        &[fixture("bottleneck.safetensors")],
        &KeyMap::identity(),
        &headless(),
    )
    .unwrap();
    let b = NNetRecognizer::new(NNet::new(net), true);
    let (image, segments, crops) = scene();
    assert_eq!(
        a.prepare(&image, &segments, &crops)
            .unwrap()
            .value
            .per_segment,
        b.prepare(&image, &segments, &crops)
            .unwrap()
            .value
            .per_segment
    );
    // Without the key map the os_tog names are not found: an error naming a tensor.
    let e = load_resnet(
        &[fixture("bottleneck_os_tog.pth")],
        &KeyMap::identity(),
        &headless(),
    )
    .unwrap_err()
    .report()
    .to_string();
    assert!(e.contains("conv1.weight"), "{e}");
}

#[test]
fn reference_embeddings_are_cached_per_entry_and_content() {
    let rec = os_tog_nnet();
    let mut entry = reference(0);
    let first = rec.reference_embedding(&entry).unwrap();
    let again = rec.reference_embedding(&entry).unwrap();
    assert!(
        std::sync::Arc::ptr_eq(&first, &again),
        "second call must hit the cache"
    );
    assert_eq!(rec.cached_references(), 1);
    // The reference changed (e.g. the file was edited and the KB reloaded).
    entry.image.put_pixel(100, 80, image::Rgb([255, 0, 255]));
    let changed = rec.reference_embedding(&entry).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&first, &changed));
    assert_eq!(rec.cached_references(), 1, "the stale embedding is dropped");
}

#[test]
fn an_empty_reference_mask_is_a_clear_error() {
    let rec = os_tog_nnet();
    let mut entry = reference(1);
    entry.object_mask = BitMask::new(entry.image.width() as usize, entry.image.height() as usize);
    let (image, segments, crops) = scene();
    let f = rec.prepare(&image, &segments, &crops).unwrap().value;
    let e = rec.score(&f, &entry).unwrap_err().to_string();
    assert!(
        e.contains("ref_1") && e.contains("empty object mask"),
        "{e}"
    );
}

fn classes_file(dir: &std::path::Path, names: &[&str]) -> PathBuf {
    let p = dir.join("classes.txt");
    std::fs::write(&p, format!("# index = output\n{}\n", names.join("\n"))).unwrap();
    p
}

fn classifier(dir: &std::path::Path) -> ClassifierRecognizer {
    // A tiny classifier in the engine's loader: build through load_resnet with the fixture config.
    let cfg = ResNetConfig::from_json_file(fixture("bottleneck.json")).unwrap();
    let (net, _) = load_resnet(&[fixture("bottleneck.pth")], &KeyMap::identity(), &cfg).unwrap();
    let names = read_class_list(&classes_file(dir, &["disc", "bar", "c2", "c3", "ref_x"])).unwrap();
    ClassifierRecognizer::new(tog_resnet::Classifier::new(net, names).unwrap())
}

#[test]
fn classifier_probabilities_match_torchvision_softmax() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = classifier(tmp.path());
    let (image, segments, crops) = scene();
    let f = rec.prepare(&image, &segments, &crops).unwrap().value;
    let want = expected()["scene_probs"].to_vec2::<f32>().unwrap();
    for (a, b) in f.per_segment.iter().zip(&want) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-4, "probability {x} vs {y}");
        }
    }
    // Category "bar" is class 1: the score is that column.
    let s = rec.score(&f, &reference(1)).unwrap().value;
    for (si, row) in s.iter().zip(&want) {
        assert!((si - f64::from(row[1])).abs() < 1e-4);
    }
}

#[test]
fn classifier_checkpoint_and_class_list_must_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let four = classes_file(tmp.path(), &["a", "b", "c", "d"]);
    let e = ClassifierRecognizer::load(
        &fixture("bottleneck.pth"),
        &four,
        &KeyMap::identity(),
        &headless(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("5 output classes") && e.contains("lists 4"),
        "{e}"
    );
    let dup = tmp.path().join("dup.json");
    std::fs::write(&dup, r#"["a","b","a","c","d"]"#).unwrap();
    let e = read_class_list(&dup).unwrap_err().to_string();
    assert!(e.contains("listed twice"), "{e}");
    let e = ClassifierRecognizer::load(
        &fixture("bottleneck_os_tog.pth"),
        &four,
        &KeyMap::os_tog_nnet(),
        &headless(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no fc.weight"), "{e}");
}

#[test]
fn unknown_category_is_a_not_applicable_diagnostic_not_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = classifier(tmp.path());
    let (image, segments, _) = scene();
    let mut unknown = reference(0);
    unknown.key = "kettle_01".into();
    unknown.subcategory = "kettle_01".into();
    unknown.category = "kettle".into();
    assert!(rec.not_applicable(&unknown).is_some());
    assert!(rec.not_applicable(&reference(0)).is_none());
    let kb = KnowledgeBase::from_entries(
        vec![unknown, reference(0)],
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap();
    let pipeline = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: segments.iter().map(|s| s.mask.clone()).collect(),
        }),
        Box::new(rec),
        Box::new(AlignedTransfer::default()),
        Box::new(AntipodalProposer::default()),
    )
    .with_config(PipelineConfig {
        enforce_task_scope: false,
        ..PipelineConfig::default()
    });
    let scene = pipeline.prepare(image).unwrap();
    let t = pipeline
        .query(&scene, &kb, "kettle_01", "transport")
        .unwrap();
    assert!(t.grasp.is_none() && t.recognition.is_none());
    assert!(
        t.diagnostics
            .iter()
            .any(|d| d.code == DiagnosticCode::RecognizerNotApplicable
                && d.message.contains("kettle")),
        "{:?}",
        t.diagnostics
    );
    let t = pipeline.query(&scene, &kb, "ref_0", "transport").unwrap();
    assert!(t.recognition.is_some(), "{:?}", t.diagnostics);
}
