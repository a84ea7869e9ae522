//! `tog parity sam` on the committed reference taps of segment-anything
//! (tests/fixtures/parity/sam, made by tools/parity/reference_taps.py from
//! the tiny SAM of tests/fixtures/sam), and on weights with one tensor
//! perturbed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

fn reference() -> PathBuf {
    fixture_path("parity/sam/ref.safetensors")
}

fn weights() -> PathBuf {
    fixture_path("sam/tiny_sam.safetensors")
}

/// Every stage, in the order tog computes them.
const TAPS: [&str; 18] = [
    "preprocess",
    "encoder.patch_embed",
    "encoder.block0",
    "encoder.block1",
    "encoder.embedding",
    "prompt.sparse",
    "prompt.dense",
    "prompt.dense_pe",
    "decoder.low_res",
    "decoder.iou",
    "masks.logits",
    "masks",
    "amg.masks",
    "amg.boxes",
    "amg.predicted_iou",
    "amg.stability_score",
    "amg.points",
    "amg.crop_boxes",
];

fn expected() -> Vec<String> {
    TAPS.iter().map(|t| format!("image0.{t}")).collect()
}

/// The tiny checkpoint is stored in F16; `perturbed` shifts f32 tensors,
/// so the perturbed copies start from an f32 copy (the same values).
fn f32_copy(dir: &Path) -> PathBuf {
    common::parity::f32_copy(&weights(), dir)
}

#[test]
fn the_committed_reference_passes_at_every_tap() {
    let run = parity("sam", &[&weights()], &reference(), &[]);
    assert_eq!(assert_all_pass(&run), expected(), "{}", run.stdout);
    // The generator's set is not empty, and the prompt has its point, the
    // background point and the padding token.
    assert_eq!(row(&run, "image0.amg.masks")["shape"][0], 28);
    assert_eq!(row(&run, "image0.prompt.sparse")["shape"][1], 3);
    assert!(run.stdout.contains("pass: all 18 taps within their tier"));
}

/// Meta ships SAM as `.pth`: the same weights pickled (F16, as
/// tiny_sam.safetensors) pass against the same reference, and so do the
/// transformers-named ones.
#[test]
fn pth_and_transformers_weights_pass_too() {
    let pth = fixture_path("parity/sam/tiny_sam.pth");
    assert_eq!(
        assert_all_pass(&parity("sam", &[&pth], &reference(), &[])),
        expected()
    );
    let hf = fixture_path("sam/tiny_sam_hf.safetensors");
    assert_eq!(
        assert_all_pass(&parity("sam", &[&hf], &reference(), &[])),
        expected()
    );
}

#[test]
fn an_f32_copy_of_the_weights_passes() {
    let dir = tempfile::tempdir().unwrap();
    let w = f32_copy(dir.path());
    assert_eq!(
        assert_all_pass(&parity("sam", &[&w], &reference(), &[])),
        expected()
    );
}

/// A shifted MLP bias in the second ViT block: the preprocessing, patch
/// embedding and first block still match, the second block is the first
/// stage to diverge.
#[test]
fn a_perturbed_encoder_block_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let src = f32_copy(dir.path());
    let out = tempfile::tempdir().unwrap();
    let w = perturbed(
        &src,
        "image_encoder.blocks.1.mlp.lin2.bias",
        0.05,
        out.path(),
    );
    let run = parity("sam", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image0.encoder.block1");
    assert_eq!(row(&run, "image0.encoder.block0")["status"], "pass");
    assert_eq!(row(&run, "image0.encoder.embedding")["status"], "FAIL");
}

/// A shifted foreground-point embedding: the whole image encoder matches,
/// the prompt's sparse embedding is the first stage to diverge.
#[test]
fn a_perturbed_prompt_encoder_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let src = f32_copy(dir.path());
    let out = tempfile::tempdir().unwrap();
    let w = perturbed(
        &src,
        "prompt_encoder.point_embeddings.1.weight",
        0.01,
        out.path(),
    );
    let run = parity("sam", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image0.prompt.sparse");
    assert_eq!(row(&run, "image0.encoder.embedding")["status"], "pass");
    assert_eq!(row(&run, "image0.prompt.dense")["status"], "pass");
}
