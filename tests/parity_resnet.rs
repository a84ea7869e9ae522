//! `tog parity resnet` on the committed reference (tests/fixtures/parity/resnet,
//! torchvision's ResNet with the tiny bottleneck weights of
//! tests/fixtures/resnet, written by tools/parity/reference_taps.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

const TAPS: [&str; 11] = [
    "input",
    "stem.conv_bn_relu",
    "stem.maxpool",
    "layer1",
    "layer2",
    "layer3",
    "layer4",
    "pooled",
    "embedding",
    "logits",
    "probabilities",
];

fn reference() -> std::path::PathBuf {
    fixture_path("parity/resnet/ref.safetensors")
}

fn expected_taps() -> Vec<String> {
    (0..2)
        .flat_map(|i| TAPS.iter().map(move |t| format!("image{i}.{t}")))
        .collect()
}

#[test]
fn every_tap_matches_torchvision() {
    for weights in ["resnet/bottleneck.safetensors", "resnet/bottleneck.pth"] {
        let run = parity("resnet", &[&fixture_path(weights)], &reference(), &[]);
        let taps = assert_all_pass(&run);
        assert_eq!(taps, expected_taps(), "{weights}");
        assert!(run.stdout.contains("pass: all 22 taps"), "{}", run.stdout);
        // the stem's max pool is compared, within the whole-network tier
        assert!(
            row(&run, "image0.stem.maxpool")["max_abs"]
                .as_f64()
                .unwrap()
                < 1e-4
        );
    }
}

#[test]
fn os_tog_nnet_checkpoint_gives_the_same_embeddings() {
    // os_tog's N-net file: the same network without fc, under
    // module.feature_extractor.model.N. names; headless, so the classifier's
    // taps are the reference's only.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture_path("resnet/bottleneck.json")).unwrap(),
    )
    .unwrap();
    cfg["num_classes"] = serde_json::Value::Null;
    let cfg_path = dir.path().join("headless.json");
    std::fs::write(&cfg_path, cfg.to_string()).unwrap();
    let run = parity(
        "resnet",
        &[&fixture_path("resnet/bottleneck_os_tog.pth")],
        &reference(),
        &["--config", cfg_path.to_str().unwrap()],
    );
    assert!(run.success, "{}\n{}", run.stdout, run.stderr);
    for t in run.report["taps"].as_array().unwrap() {
        let name = t["tap"].as_str().unwrap();
        if name.ends_with(".logits") || name.ends_with(".probabilities") {
            assert_eq!(t["status"], "not computed", "{t}");
        } else {
            assert_eq!(t["status"], "pass", "{t}");
        }
    }
    assert_eq!(run.report["passed"], 18);
}

#[test]
fn a_perturbed_stage_is_named_as_the_first_divergence() {
    let dir = tempfile::tempdir().unwrap();
    let weights = perturbed(
        &fixture_path("resnet/bottleneck.safetensors"),
        "layer2.0.conv2.weight",
        0.01,
        dir.path(),
    );
    let run = parity("resnet", &[&weights], &reference(), &[]);
    assert_diverges_at(&run, "image0.layer2");
    for t in ["image0.stem.maxpool", "image0.layer1"] {
        assert_eq!(row(&run, t)["status"], "pass", "{t}");
    }
    for t in [
        "image0.layer3",
        "image0.pooled",
        "image0.logits",
        "image1.layer2",
    ] {
        assert_eq!(row(&run, t)["status"], "FAIL", "{t}");
    }
    // the stem's batch norm shifted: the stem is the first diverging stage
    let weights = perturbed(
        &fixture_path("resnet/bottleneck.safetensors"),
        "bn1.bias",
        0.01,
        dir.path(),
    );
    let run = parity("resnet", &[&weights], &reference(), &[]);
    assert_diverges_at(&run, "image0.stem.conv_bn_relu");
    assert_eq!(row(&run, "image0.input")["status"], "pass");
}
