//! `tog parity clip` on the committed reference (tests/fixtures/parity/clip:
//! transformers' CLIPModel with the tiny weights of tests/fixtures/clip/tiny,
//! three prompts and two small images, written by tools/parity/reference_taps.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};

use common::fixture_path;
use common::parity::{assert_all_pass, assert_diverges_at, parity, perturbed, row};

fn reference() -> PathBuf {
    fixture_path("parity/clip/ref.safetensors")
}

fn weights() -> PathBuf {
    fixture_path("clip/tiny/model.safetensors")
}

fn expected_taps() -> Vec<String> {
    let mut t = vec![
        "text.input_ids",
        "text.embeddings",
        "text.layers.0",
        "text.layers.1",
    ];
    t.extend([
        "text.last_hidden_state",
        "text.pooled",
        "text.embeds",
        "image.pixel_values",
        "image.embeddings",
        "image.pre_layrnorm",
        "image.layers.0",
        "image.layers.1",
        "image.pooled",
        "image.embeds",
        "logits_per_image",
    ]);
    t.into_iter().map(String::from).collect()
}

/// The tiny weights with `tensor` shifted by `delta`, beside a copy of the tokenizer.
fn perturbed_with_tokenizer(tensor: &str, delta: f32, dir: &Path) -> PathBuf {
    std::fs::copy(
        fixture_path("clip/tiny/tokenizer.json"),
        dir.join("tokenizer.json"),
    )
    .unwrap();
    perturbed(&weights(), tensor, delta, dir)
}

#[test]
fn every_tap_matches_transformers() {
    let run = parity("clip", &[&weights()], &reference(), &[]);
    let taps = assert_all_pass(&run);
    assert_eq!(taps, expected_taps());
    assert!(run.stdout.contains("pass: all 15 taps"), "{}", run.stdout);
    // the tokenizer's ids are equal, the towers within their tier
    assert_eq!(row(&run, "text.input_ids")["max_abs"], 0.0);
    assert_eq!(
        row(&run, "text.input_ids")["shape"],
        serde_json::json!([3, 20])
    );
    assert!(row(&run, "logits_per_image")["max_abs"].as_f64().unwrap() < 1e-4);
}

#[test]
fn a_perturbed_stage_is_named_as_the_first_divergence() {
    let dir = tempfile::tempdir().unwrap();
    // the text tower's second layer: its output is the first to differ
    let w = perturbed_with_tokenizer("text_model.encoder.layers.1.mlp.fc1.bias", 0.05, dir.path());
    let run = parity("clip", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "text.layers.1");
    for t in ["text.last_hidden_state", "text.embeds", "logits_per_image"] {
        assert_eq!(row(&run, t)["status"], "FAIL", "{t}");
    }
    // the image tower does not use it
    for t in ["image.pixel_values", "image.layers.1", "image.embeds"] {
        assert_eq!(row(&run, t)["status"], "pass", "{t}");
    }

    // the vision tower's pre-norm: every text tap passes, the image diverges there
    let w = perturbed_with_tokenizer("vision_model.pre_layrnorm.weight", 0.05, dir.path());
    let run = parity("clip", &[&w], &reference(), &[]);
    assert_diverges_at(&run, "image.pre_layrnorm");
    assert_eq!(row(&run, "image.embeddings")["status"], "pass");
    assert_eq!(row(&run, "image.pooled")["status"], "FAIL");
}

#[test]
fn prompts_without_a_tokenizer_are_refused_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("model.safetensors");
    std::fs::copy(weights(), &w).unwrap();
    let run = parity("clip", &[&w], &reference(), &[]);
    assert!(!run.success);
    assert!(run.stderr.contains("tokenizer.json"), "{}", run.stderr);
}
