//! `tog parity maskrcnn` on the committed reference
//! (tests/fixtures/parity/maskrcnn: torchvision's MaskRCNN with the tiny
//! weights of tests/fixtures/maskrcnn on a 60×45 image, written by
//! tools/parity/reference_taps.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

const TAPS: [&str; 26] = [
    "transform",
    "backbone.body.layer1",
    "backbone.body.layer2",
    "backbone.body.layer3",
    "backbone.body.layer4",
    "backbone.fpn.0",
    "backbone.fpn.1",
    "backbone.fpn.2",
    "backbone.fpn.3",
    "backbone.fpn.pool",
    "rpn.proposals",
    "rpn.scores",
    "roi_heads.box_roi_pool",
    "roi_heads.box_head",
    "roi_heads.class_logits",
    "roi_heads.box_regression",
    "roi_heads.boxes",
    "roi_heads.scores",
    "roi_heads.labels",
    "roi_heads.mask_roi_pool",
    "roi_heads.mask_head",
    "roi_heads.mask_logits",
    "roi_heads.mask_probs",
    "boxes",
    "masks.probabilities",
    "masks",
];

fn reference() -> std::path::PathBuf {
    fixture_path("parity/maskrcnn/ref.safetensors")
}

#[test]
fn every_tap_matches_torchvision() {
    // torchvision >= 0.13 names (safetensors) and the pre-0.13 names of a legacy .pth
    for weights in ["maskrcnn/model.safetensors", "maskrcnn/model_legacy.pth"] {
        let run = parity("maskrcnn", &[&fixture_path(weights)], &reference(), &[]);
        let taps = assert_all_pass(&run);
        let mut want: Vec<String> = TAPS.iter().map(|t| format!("image0.{t}")).collect();
        want.extend((0..3).map(|j| format!("roi_align.{j}")));
        assert_eq!(taps, want, "{weights}");
        assert!(run.stdout.contains("pass: all 29 taps"), "{}", run.stdout);
        // four detections with non-empty masks, compared by IoU
        assert_eq!(row(&run, "image0.masks")["shape"][0], 4);
        assert!(row(&run, "image0.masks")["min_iou"].as_f64().unwrap() >= 0.99);
        // the non-square RoIAlign
        assert_eq!(
            row(&run, "roi_align.0")["shape"],
            serde_json::json!([8, 5, 7, 5])
        );
    }
}

#[test]
fn a_perturbed_stage_is_named_as_the_first_divergence() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixture_path("maskrcnn/model.safetensors");
    // the box head's first layer: everything up to the pooled box features still matches
    let weights = perturbed(&src, "roi_heads.box_head.fc6.weight", 0.01, dir.path());
    let run = parity("maskrcnn", &[&weights], &reference(), &[]);
    assert_diverges_at(&run, "image0.roi_heads.box_head");
    for t in ["image0.rpn.proposals", "image0.roi_heads.box_roi_pool"] {
        assert_eq!(row(&run, t)["status"], "pass", "{t}");
    }
    assert_eq!(row(&run, "roi_align.0")["status"], "pass");

    // the FPN's P3 output convolution: P2 (computed from the laterals) still matches
    let weights = perturbed(&src, "backbone.fpn.layer_blocks.1.0.bias", 0.01, dir.path());
    let run = parity("maskrcnn", &[&weights], &reference(), &[]);
    assert_diverges_at(&run, "image0.backbone.fpn.1");
    assert_eq!(row(&run, "image0.backbone.fpn.0")["status"], "pass");

    // the mask logits: detections match, the mask probabilities do not
    let weights = perturbed(
        &src,
        "roi_heads.mask_predictor.mask_fcn_logits.bias",
        1.0,
        dir.path(),
    );
    let run = parity("maskrcnn", &[&weights], &reference(), &[]);
    assert_diverges_at(&run, "image0.roi_heads.mask_logits");
    for t in ["image0.roi_heads.labels", "image0.roi_heads.mask_head"] {
        assert_eq!(row(&run, t)["status"], "pass", "{t}");
    }
    assert_eq!(row(&run, "image0.masks.probabilities")["status"], "FAIL");
}
