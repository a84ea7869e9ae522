//! `tog parity dino` on the committed reference (tests/fixtures/parity/dino:
//! DINO's hub ViT with the tiny weights of tests/fixtures/dino, patched by
//! UCL-AffCorrs' ViTExtractor at stride 4, and AffCorrs_V1 on one
//! source/target pair, written by tools/parity/reference_taps.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

const IMAGE_TAPS: [&str; 12] = [
    "loaded",
    "input",
    "patch_embed",
    "tokens",
    "blocks.0",
    "blocks.1",
    "blocks.2",
    "blocks.3",
    "key",
    "descriptors",
    "cls_attention",
    "saliency",
];

fn reference() -> PathBuf {
    fixture_path("parity/dino/ref.safetensors")
}

fn expected_taps() -> Vec<String> {
    let mut t: Vec<String> = ["source.", "target."]
        .iter()
        .flat_map(|p| IMAGE_TAPS.iter().map(move |t| format!("{p}{t}")))
        .collect();
    t.push("crf_unary.0".into());
    t
}

/// The tiny (f16) weights as an f32 safetensors file under `dir`, so that
/// one tensor can be shifted.
fn f32_weights(dir: &Path) -> PathBuf {
    let sub = dir.join("f32");
    std::fs::create_dir_all(&sub).unwrap();
    common::parity::f32_copy(&fixture_path("dino/model.safetensors"), &sub)
}

#[test]
fn every_tap_matches_dino_and_affcorrs() {
    // timm's safetensors and the torch-hub .pth: the same tensors
    for weights in ["dino/model.safetensors", "dino/model.pth"] {
        let run = parity("dino", &[&fixture_path(weights)], &reference(), &[]);
        let taps = assert_all_pass(&run);
        assert_eq!(taps, expected_taps(), "{weights}");
        assert!(run.stdout.contains("pass: all 25 taps"), "{}", run.stdout);
        // the load (Lanczos) is exact; the upsampled CRF input is at the load size
        assert_eq!(row(&run, "source.loaded")["max_abs"], 0.0);
        assert_eq!(
            row(&run, "crf_unary.0")["shape"],
            serde_json::json!([2, 32, 34])
        );
    }
}

#[test]
fn a_perturbed_stage_is_named_as_the_first_divergence() {
    let dir = tempfile::tempdir().unwrap();
    let base = f32_weights(dir.path());
    // the f32 copy itself passes
    assert_all_pass(&parity("dino", &[&base], &reference(), &[]));

    let w = perturbed(&base, "blocks.2.mlp.fc1.bias", 0.05, dir.path());
    let run = parity("dino", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "source.blocks.2");
    for t in [
        "source.blocks.3",
        "source.key",
        "source.descriptors",
        "target.blocks.2",
        "crf_unary.0",
    ] {
        assert_eq!(row(&run, t)["status"], "FAIL", "{t}");
    }
    // the image preprocessing on each side does not use the weights
    assert_eq!(row(&run, "target.input")["status"], "pass");

    // the position embeddings: the patch embedding passes, the tokens diverge
    let w = perturbed(&base, "pos_embed", 0.05, dir.path());
    let run = parity("dino", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "source.tokens");
    assert_eq!(row(&run, "source.patch_embed")["status"], "pass");
}
