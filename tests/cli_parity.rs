//! `tog parity`'s refusals: a file that is no reference, a reference of
//! another model, missing weights, images that are not the reference's.
//! (Each network's passing and diverging runs are in tests/parity_<model>.rs.)

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use common::{fails_with, fixture_path, p, tog};

/// A reference file holding one input image and one tap, for `model`.
fn reference(path: &Path, model: &str, image: &image::RgbImage) {
    let (w, h) = image.dimensions();
    let tap = [1.0f32, 2.0];
    let tap_bytes: Vec<u8> = tap.iter().flat_map(|v| v.to_le_bytes()).collect();
    let tensors = vec![
        (
            "input.image.0".to_string(),
            safetensors::tensor::TensorView::new(
                safetensors::Dtype::U8,
                vec![h as usize, w as usize, 3],
                image.as_raw(),
            )
            .unwrap(),
        ),
        (
            "tap.x".to_string(),
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &tap_bytes)
                .unwrap(),
        ),
    ];
    let meta = std::collections::HashMap::from([
        ("tog_parity".to_string(), "1".to_string()),
        ("model".to_string(), model.to_string()),
    ]);
    safetensors::serialize_to_file(tensors, Some(meta), path).unwrap();
}

/// `tog parity MODEL --weights W --reference R EXTRA…`.
fn parity(model: &str, weights: &Path, reference: &Path, extra: &[&Path]) -> std::process::Output {
    let mut args = vec![
        "parity",
        model,
        "--weights",
        p(weights),
        "--reference",
        p(reference),
    ];
    if !extra.is_empty() {
        args.push("--image");
        args.extend(extra.iter().map(|e| p(e)));
    }
    tog(&args)
}

fn image(seed: u8) -> image::RgbImage {
    image::RgbImage::from_fn(8, 6, |x, y| {
        image::Rgb([x as u8 * 7 + seed, y as u8 * 11, seed])
    })
}

#[test]
fn refuses_files_that_are_not_references() {
    let weights = fixture_path("resnet/bottleneck.safetensors");
    let out = parity("resnet", &weights, &weights, &[]);
    fails_with(
        &out,
        &["is not a tog parity reference", "reference_taps.py"],
    );
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing.safetensors");
    let out = parity("resnet", &weights, &missing, &[]);
    fails_with(&out, &["reading the reference file", "nothing.safetensors"]);
}

#[test]
fn refuses_a_reference_of_another_model_and_missing_weights() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path().join("ref.safetensors");
    reference(&r, "sam", &image(0));
    let weights = fixture_path("resnet/bottleneck.safetensors");
    let out = parity("resnet", &weights, &r, &[]);
    fails_with(
        &out,
        &["holds taps of `sam`, not `resnet`", "tog parity sam"],
    );
    let report = dir.path().join("no/such/folder/report.json");
    let out = tog(&[
        "parity",
        "sam",
        "--weights",
        p(&weights),
        "--reference",
        p(&r),
        "--json",
        p(&report),
    ]);
    fails_with(&out, &["--json", "does not exist"]);
    let none = dir.path().join("none.pth");
    let out = parity("sam", &none, &r, &[]);
    fails_with(&out, &["weights file", "none.pth", "not found"]);
}

#[test]
fn refuses_images_other_than_the_references() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path().join("ref.safetensors");
    reference(&r, "resnet", &image(0));
    let other = dir.path().join("other.png");
    image(1).save(&other).unwrap();
    let weights = fixture_path("resnet/bottleneck.safetensors");
    let out = parity("resnet", &weights, &r, &[&other]);
    fails_with(
        &out,
        &[
            "other.png is not the image the reference was made from",
            "image.0",
        ],
    );
    let same = dir.path().join("same.png");
    image(0).save(&same).unwrap();
    let out = parity("resnet", &weights, &r, &[&same, &same]);
    fails_with(&out, &["made from 1 image(s), 2 given"]);
}
