//! Loading the tiny CLIP fixture (made by tools/parity/clip.py) through the load report.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use candle_core::{DType, Device, Tensor};
use std::path::PathBuf;
use tog_clip::{ClipConfig, ClipModel};
use tog_weights::load_safetensors;

fn tiny(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/clip/tiny")
        .join(file)
}

fn build(files: &[PathBuf]) -> tog_weights::Result<(ClipModel, tog_weights::LoadReport)> {
    let cfg = ClipConfig::from_json_file(tiny("config.json")).unwrap();
    load_safetensors(files, DType::F32, &Device::Cpu, |vb| {
        ClipModel::new(&cfg, vb)
    })
}

#[test]
fn full_checkpoint_loads_with_a_clean_report() {
    let (model, report) = build(&[tiny("model.safetensors")]).unwrap();
    assert_eq!(report.used.len(), 78);
    assert!(report.unused.is_empty(), "{:?}", report.unused);
    assert!(model.logit_scale() > 1.0);
}

#[test]
fn missing_mis_shaped_and_unused_tensors_are_reported() {
    let mut t = candle_core::safetensors::load(tiny("model.safetensors"), &Device::Cpu).unwrap();
    t.remove("text_model.final_layer_norm.bias").unwrap();
    let w = t
        .remove("vision_model.encoder.layers.1.mlp.fc1.weight")
        .unwrap();
    t.insert(
        "vision_model.encoder.layers.1.mlp.fc1.weight".into(),
        w.t().unwrap().contiguous().unwrap(),
    );
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("broken.safetensors");
    candle_core::safetensors::save(&t, &bad).unwrap();
    let msg = build(std::slice::from_ref(&bad)).unwrap_err().to_string();
    assert!(
        msg.contains("missing tensor text_model.final_layer_norm.bias"),
        "{msg}"
    );
    assert!(
        msg.contains("vision_model.encoder.layers.1.mlp.fc1.weight") && msg.contains("[48, 96]"),
        "{msg}"
    );
    assert!(msg.contains(&bad.display().to_string()), "{msg}");

    let mut extra =
        candle_core::safetensors::load(tiny("model.safetensors"), &Device::Cpu).unwrap();
    extra.insert(
        "text_model.embeddings.position_ids".into(),
        Tensor::zeros((1, 77), DType::I64, &Device::Cpu).unwrap(),
    );
    let with_extra = tmp.path().join("extra.safetensors");
    candle_core::safetensors::save(&extra, &with_extra).unwrap();
    let (_, report) = build(&[with_extra]).unwrap();
    assert_eq!(
        report.unused.iter().collect::<Vec<_>>(),
        ["text_model.embeddings.position_ids"]
    );

    let unreadable = tmp.path().join("nope.safetensors");
    let msg = build(std::slice::from_ref(&unreadable))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("nope.safetensors"), "{msg}");
}

#[test]
fn non_finite_tensors_are_named_in_every_float_dtype_and_layout() {
    use tog_weights::{load_tensors, WeightsError};
    let cases = [
        (DType::F32, false),
        (DType::F16, false),
        (DType::BF16, false),
        (DType::F64, false),
        // A transposed (non-contiguous) tensor takes the copying path.
        (DType::F32, true),
    ];
    for (dtype, transposed) in cases {
        let v = [1.0f32, f32::NAN, 2.0, f32::INFINITY, 3.0, 4.0];
        let mut t = Tensor::new(&v, &Device::Cpu)
            .unwrap()
            .reshape((2, 3))
            .unwrap()
            .to_dtype(dtype)
            .unwrap();
        if transposed {
            t = t.t().unwrap();
        }
        let shape = t.dims().to_vec();
        let good = Tensor::ones(2, dtype, &Device::Cpu).unwrap();
        let tensors = [("w".to_string(), t), ("b".to_string(), good)]
            .into_iter()
            .collect();
        let err = load_tensors(tensors, "ckpt.safetensors", dtype, &Device::Cpu, |vb| {
            // Asked twice: reported once.
            vb.get(shape.as_slice(), "w")?;
            vb.get(shape.as_slice(), "w")?;
            vb.get(2, "b")
        })
        .unwrap_err();
        let WeightsError::NonFinite { details, .. } = &err else {
            panic!("{dtype:?}: {err}");
        };
        assert_eq!(
            details, "tensor w in ckpt.safetensors has 2 NaN or infinite value(s)",
            "{dtype:?} transposed {transposed}"
        );
    }
}
