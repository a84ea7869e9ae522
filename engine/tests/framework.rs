//! The embedding API: presets, stages without public weights, stage overrides,
//! configuration JSON, and prepare/query on the committed demo.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use tog_engine::framework::{
    AffordanceSpec, Framework, FrameworkBuilder, FrameworkConfig, MaskRcnnSpec, Preset,
    ProposerSpec, RecognizerSpec, S2aNetSpec, SegmenterSpec,
};
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::MeanColourRecognizer;
use tog_engine::EngineError;
use tog_kernels::BitMask;
use tog_weights::Resolver;

fn demo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/demo"))
}

fn kb() -> KnowledgeBase {
    KnowledgeBase::open(&KbSource::Dir(demo().join("kb"))).unwrap()
}

/// A resolver that finds nothing.
fn nothing() -> Resolver {
    let empty = std::env::temp_dir().join("tog-framework-test-no-weights");
    std::fs::create_dir_all(&empty).unwrap();
    Resolver {
        weights_dir: Some(empty.clone()),
        hub_cache: Some(empty),
    }
}

#[test]
fn s2anet_without_a_checkpoint_names_the_flag_and_the_dota_weights() {
    let mut cfg = FrameworkConfig::preset(Preset::BinaryTog);
    cfg.segmenter = SegmenterSpec::Given;
    cfg.recognizer = RecognizerSpec::MeanColour;
    cfg.affordance = AffordanceSpec::AlignedTransfer;
    cfg.proposer = ProposerSpec::S2aNet(S2aNetSpec::default());
    let err = Framework::new(&cfg, kb(), &nothing())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--s2anet-checkpoint")
            && err.contains("tog weights pull s2anet-r50-fpn-dota-le135"),
        "{err}"
    );
}

#[test]
fn standard_tog_needs_its_trained_checkpoints_and_says_which() {
    // The classifier comes first; then the affordance Mask R-CNN's checkpoint and classes.
    let mut cfg = FrameworkConfig::preset(Preset::StandardTog);
    cfg.segmenter = SegmenterSpec::Given;
    let err = Framework::new(&cfg, kb(), &nothing())
        .unwrap_err()
        .to_string();
    assert!(err.contains("--classifier-checkpoint"), "{err}");
    cfg.recognizer = RecognizerSpec::MeanColour;
    let err = Framework::new(&cfg, kb(), &nothing())
        .unwrap_err()
        .to_string();
    assert!(err.contains("--maskrcnn-checkpoint"), "{err}");
    let fixture = |f: &str| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/maskrcnn")
            .join(f)
    };
    cfg.affordance = AffordanceSpec::MaskRcnn(MaskRcnnSpec {
        checkpoint: Some(fixture("model.safetensors")),
        config: Some(fixture("config.json")),
        ..MaskRcnnSpec::default()
    });
    let err = Framework::new(&cfg, kb(), &nothing())
        .unwrap_err()
        .to_string();
    assert!(err.contains("--maskrcnn-classes"), "{err}");
    // The segmenter without a checkpoint looks for torchvision's COCO weights.
    cfg.segmenter = SegmenterSpec::MaskRcnn(MaskRcnnSpec::default());
    let err = Framework::new(&cfg, kb(), &nothing()).unwrap_err();
    let chain = err.report().to_string();
    assert!(
        chain.contains("tog weights pull maskrcnn-r50-fpn-coco"),
        "{chain}"
    );
}

#[test]
fn presets_name_their_missing_weights() {
    let mut cfg = FrameworkConfig::preset(Preset::BinaryTog);
    cfg.segmenter = SegmenterSpec::Given;
    let err = Framework::new(&cfg, kb(), &nothing()).unwrap_err();
    let chain = err.report().to_string();
    assert!(
        chain.contains("clip-vit-b32") && chain.contains("tog weights pull clip-vit-b32"),
        "{chain}"
    );
}

#[test]
fn a_stage_object_overrides_the_configuration_and_queries_share_the_scene() {
    // Binary-TOG asks for CLIP, which is not there; the override replaces it.
    let mut cfg = FrameworkConfig::preset(Preset::BinaryTog);
    cfg.segmenter = SegmenterSpec::Given;
    cfg.affordance = AffordanceSpec::AlignedTransfer;
    let tog = FrameworkBuilder::new(cfg, kb())
        .recognizer(Box::new(MeanColourRecognizer))
        .build(&nothing())
        .unwrap();
    assert_eq!(tog.name(), "binary-tog");
    assert_eq!(tog.stages().recognizer, "mean-colour");
    assert!(tog.takes_given_segments());
    let image = image::open(demo().join("scene.png")).unwrap().to_rgb8();
    assert!(matches!(
        tog.prepare(image.clone()),
        Err(EngineError::Input(_))
    ));
    let mut files: Vec<_> = std::fs::read_dir(demo().join("segments"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let masks = files
        .iter()
        .map(|f| BitMask::from_gray(&image::open(f).unwrap().to_luma8()))
        .collect();
    let scene = tog.prepare_with_masks(image, masks).unwrap();
    let a = tog.query(&scene, "hammer_01", "handover").unwrap();
    let b = tog.query(&scene, "hammer_01", "hitting").unwrap();
    assert!(a.grasp.is_some() && b.grasp.is_some());
    assert_ne!(a.grasp, b.grasp);
    assert_eq!(
        a.timings.ssf_crops_s, b.timings.ssf_crops_s,
        "one scene, one scene cost"
    );
    assert!(a.timings.query_s > 0.0);
    let rec = tog.record(&a);
    assert_eq!(rec.summary["segments_kept"], 2);
    assert!(rec.stage_notes.iter().any(|n| n.contains("mean-colour")));
    let q = |o: &str, t: &str| tog_engine::service::Question::new(o, t);
    assert!(matches!(
        tog_engine::service::check_question(tog.kb(), &q("nope", "handover")),
        Err(tog_engine::service::ServiceError::UnknownObject { .. })
    ));
    assert!(matches!(
        tog_engine::service::check_question(tog.kb(), &q("hammer_01", "juggling")),
        Err(tog_engine::service::ServiceError::UnknownTask { .. })
    ));
}

#[test]
fn configurations_read_from_json_with_defaults_and_reject_typos() {
    let cfg: FrameworkConfig = serde_json::from_str(
        r#"{"preset": "os-tog", "segmenter": {"kind": "sam", "model": "vit-b", "amg": {"points_per_side": 16}},
            "recognizer": {"kind": "mean-colour"}}"#,
    )
    .unwrap();
    assert_eq!(cfg.name(), "os-tog");
    let SegmenterSpec::Sam(sam) = &cfg.segmenter else {
        panic!("{cfg:?}")
    };
    assert_eq!(
        (sam.amg.points_per_side, sam.amg.pred_iou_thresh),
        (16, 0.88)
    );
    assert_eq!(cfg.recognizer, RecognizerSpec::MeanColour);
    assert_eq!(cfg.proposer, ProposerSpec::Antipodal);
    let back: FrameworkConfig =
        serde_json::from_value(serde_json::to_value(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
    assert!(
        serde_json::from_str::<FrameworkConfig>(r#"{"recogniser": {"kind": "clip"}}"#).is_err()
    );
    assert!(serde_json::from_str::<FrameworkConfig>(
        r#"{"segmenter": {"kind": "sam", "modle": "vit-b"}}"#
    )
    .is_err());
    // The pipeline's tunables and AffCorrs' files may be given in part.
    let cfg: FrameworkConfig = serde_json::from_str(
        r#"{"pipeline": {"ssf": {"max_area": 7}, "align": {}},
            "affordance": {"kind": "affcorrs", "dino_config": "d.json", "affcorrs_config": "a.json"}}"#,
    )
    .unwrap();
    let paper = tog_engine::pipeline::PipelineConfig::default();
    assert_eq!(cfg.pipeline.ssf.max_area, 7);
    assert_eq!(
        (cfg.pipeline.ssf.min_area, cfg.pipeline.ssf.tau),
        (paper.ssf.min_area, paper.ssf.tau)
    );
    assert_eq!(
        (cfg.pipeline.crop, cfg.pipeline.align),
        (paper.crop, paper.align)
    );
    let AffordanceSpec::Affcorrs(a) = &cfg.affordance else {
        panic!("{cfg:?}")
    };
    assert_eq!(a.dino_config.as_deref(), Some(Path::new("d.json")));
    assert_eq!(a.affcorrs_config.as_deref(), Some(Path::new("a.json")));
    assert_eq!(a.dino_checkpoint, None);
}
