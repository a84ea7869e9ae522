//! `tog_nn::roi_align` against `torchvision.ops.roi_align` on random features
//! and boxes that cross the border, are tiny, degenerate or fully outside
//! (tests/fixtures/maskrcnn/roi_align.*, made by tools/parity/maskrcnn.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::Device;
use tog_nn::conv::FeatureMap;
use tog_nn::roi_align::{roi_align, RoiAlignSpec};
use tog_testkit::{assert_close, fixture_path, load_fixture, Tolerance};

#[derive(serde::Deserialize)]
struct Case {
    name: String,
    output: usize,
    spatial_scale: f32,
    sampling_ratio: usize,
    aligned: bool,
}

#[test]
fn roi_align_matches_torchvision() {
    let dir = |f: &str| fixture_path(&format!("maskrcnn/{f}"));
    let t = load_fixture(dir("roi_align.safetensors"));
    let cases: Vec<Case> =
        serde_json::from_str(&std::fs::read_to_string(dir("roi_align.json")).unwrap()).unwrap();
    let x = FeatureMap::from_nchw(&t["features"]).unwrap();
    let rois: Vec<[f32; 5]> = t["rois"]
        .to_vec2::<f32>()
        .unwrap()
        .into_iter()
        .map(|r| [r[0], r[1], r[2], r[3], r[4]])
        .collect();
    assert_eq!(cases.len(), 4);
    for c in cases {
        let spec = RoiAlignSpec::square(c.output, c.spatial_scale, c.sampling_ratio, c.aligned);
        let ours = roi_align(&x, &rois, spec)
            .unwrap()
            .to_nchw(&Device::Cpu)
            .unwrap();
        let r = assert_close(
            &c.name,
            &ours,
            &t[&format!("out_{}", c.name)],
            Tolerance::abs(1e-5),
        );
        eprintln!("{}: max |Δ| {:.2e}", c.name, r.max_abs);
    }
}

#[test]
fn roi_align_rejects_a_bad_batch_index() {
    let x = FeatureMap::zeros(1, 4, 4, 2);
    let spec = RoiAlignSpec::square(2, 1.0, 2, false);
    let err = roi_align(&x, &[[1.0, 0.0, 0.0, 2.0, 2.0]], spec).unwrap_err();
    assert!(err.to_string().contains("batch index"), "{err}");
}
