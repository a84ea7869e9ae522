//! The S²A-Net grasp proposer on the tiny mmrotate-ported detector
//! (tests/fixtures/s2anet, tools/parity/s2anet.py): loading the `.pth`
//! through tog-weights with the class count read from the checkpoint, and
//! detections → grasps equal to the reference's detections.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use candle_core::Device;
use image::RgbImage;
use tog_engine::adapters::s2anet::{checkpoint_classes, S2ANetProposer};
use tog_engine::stages::{GraspProposer, ProposalScope};
use tog_engine::types::wrap_half_pi;
use tog_s2anet::S2ANetConfig;
use tog_weights::KeyMap;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/s2anet")
        .join(rel)
}

#[test]
fn tiny_checkpoint_proposes_the_reference_detections_as_grasps() {
    let files = [fixture("tiny.pth")];
    assert_eq!(checkpoint_classes(&files, &KeyMap::identity()).unwrap(), 2);
    let mut cfg = S2ANetConfig::from_json_file(fixture("tiny.json")).unwrap();
    cfg.num_classes = 7; // replaced by the checkpoint's count
    let (proposer, report) = S2ANetProposer::load(&files, &KeyMap::identity(), Some(cfg)).unwrap();
    assert_eq!(proposer.detector().net().config().num_classes, 2);
    assert!(
        report
            .unused
            .iter()
            .all(|n| n.starts_with("fam_head.cls_convs")
                || n.starts_with("fam_head.retina_cls")
                || n.ends_with("num_batches_tracked")),
        "{:?}",
        report.unused
    );
    assert_eq!(proposer.scope(), ProposalScope::Scene);

    let io = candle_core::safetensors::load(fixture("io_0.safetensors"), &Device::Cpu).unwrap();
    let (h, w, _) = io["image"].dims3().unwrap();
    let raw = io["image"].flatten_all().unwrap().to_vec1::<u8>().unwrap();
    let image = RgbImage::from_raw(w as u32, h as u32, raw).unwrap();
    let proposed = proposer.propose(&image, &[], None).unwrap();
    let grasps = &proposed.value;
    let dets = io["dets"].to_vec2::<f32>().unwrap();
    let scores = io["det_scores"].to_vec1::<f32>().unwrap();
    assert_eq!(grasps.len(), dets.len());
    // Both lists are by descending score; equal scores would only swap neighbours.
    for (g, (d, s)) in grasps.iter().zip(dets.iter().zip(&scores)) {
        assert!((g.score - f64::from(*s)).abs() < 1e-4);
        assert!((g.cx - f64::from(d[0])).abs() < 1e-2 && (g.cy - f64::from(d[1])).abs() < 1e-2);
        assert!((g.w - f64::from(d[2])).abs() < 1e-2 && (g.h - f64::from(d[3])).abs() < 1e-2);
        assert!((g.theta_rad - wrap_half_pi(f64::from(d[4]))).abs() < 1e-4);
    }
    // The only finding, returned with the candidates: a 2-class
    // checkpoint's classes are all used.
    let notes = &proposed.diagnostics;
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].message.contains("2 classes"));
}

#[test]
fn a_checkpoint_that_is_not_there_fails_with_the_weights_error_as_source() {
    use std::error::Error as _;
    let missing = PathBuf::from("/nonexistent/s2anet.pth");
    let err = S2ANetProposer::load(&[missing], &KeyMap::identity(), None)
        .err()
        .expect("a missing checkpoint does not load");
    assert!(
        matches!(&err, tog_engine::EngineError::Stage { stage, .. } if stage == "s2anet"),
        "{err:?}"
    );
    let source = err.source().expect("the weights error");
    assert!(
        source.downcast_ref::<tog_weights::WeightsError>().is_some(),
        "{source:?}"
    );
    // The file is named once, by the weights error, not again by the stage.
    let shown = err.report().to_string();
    assert_eq!(
        shown.matches("/nonexistent/s2anet.pth").count(),
        1,
        "{shown}"
    );
}

#[test]
fn a_checkpoint_without_the_odm_classifier_is_named_as_not_s2anet() {
    let err = checkpoint_classes(
        &[PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/resnet/basic.safetensors")],
        &KeyMap::identity(),
    )
    .unwrap_err()
    .report()
    .to_string();
    assert!(err.contains("odm_head.odm_cls.weight"), "{err}");
}
