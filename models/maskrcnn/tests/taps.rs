//! The public taps of the detector (`MaskRcnn::detect_with_taps`: transform,
//! C2..C5, P2..P6, proposals, pooled box features, box head, detections,
//! mask head, pasted mask probabilities, masks) and the non-square RoIAlign,
//! against torchvision's, from the committed `tog parity` reference
//! (tests/fixtures/parity/maskrcnn, written by tools/parity/reference_taps.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use image::RgbImage;
use tog_maskrcnn::processor::paste_mask_probs;
use tog_maskrcnn::{MaskRcnn, MaskRcnnConfig};
use tog_nn::conv::FeatureMap;
use tog_nn::roi_align::{roi_align, RoiAlignSpec};
use tog_nn::taps::{compare, Taps, Tier};
use tog_testkit::{fixture_path, load_fixture};

fn reference() -> HashMap<String, Tensor> {
    load_fixture(fixture_path("parity/maskrcnn/ref.safetensors"))
}

fn net() -> MaskRcnn {
    let cfg = MaskRcnnConfig::from_json_file(fixture_path("parity/maskrcnn/config.json")).unwrap();
    let tensors = load_fixture(fixture_path("maskrcnn/model.safetensors"));
    MaskRcnn::new(
        &cfg,
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )
    .unwrap()
}

fn image(refs: &HashMap<String, Tensor>) -> RgbImage {
    let t = &refs["input.image.0"];
    let (h, w, _) = t.dims3().unwrap();
    RgbImage::from_raw(
        w as u32,
        h as u32,
        t.flatten_all().unwrap().to_vec1::<u8>().unwrap(),
    )
    .unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
}

#[test]
fn every_stage_matches_torchvision_within_its_tier() {
    let refs = reference();
    let (out, taps) = net().detect_with_taps(&image(&refs)).unwrap();
    let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names.len(), 26, "{names:?}");
    assert_eq!(names[0], "transform");
    assert!(names.contains(&"masks.probabilities"));
    for tap in taps.iter() {
        let r = &refs[&format!("tap.image0.{}", tap.name)];
        let c = compare(tap, r.dims(), &values(r));
        assert!(c.pass, "{}: {}", tap.name, c.reason);
        eprintln!("{}: max |Δ| {:.2e}", tap.name, c.max_abs);
    }
    assert!(!out.detections.is_empty());
}

#[test]
fn taps_are_what_detect_returns() {
    let refs = reference();
    let img = image(&refs);
    let n = net();
    let plain = n.detect(&img).unwrap();
    let (out, taps) = n.detect_with_taps(&img).unwrap();
    assert_eq!(plain.proposals, out.proposals);
    assert_eq!(plain.detections.len(), out.detections.len());
    let (h, w) = (img.height() as usize, img.width() as usize);
    let probs = &taps.get("masks.probabilities").unwrap().data;
    let masks = &taps.get("masks").unwrap().data;
    for (k, (a, b)) in plain.detections.iter().zip(&out.detections).enumerate() {
        assert_eq!(a.bbox, b.bbox);
        assert_eq!(a.mask_probs, b.mask_probs);
        assert_eq!(a.mask, b.mask);
        // the pasted probabilities thresholded are the detector's mask, pixel for pixel
        let p = &probs[k * h * w..][..h * w];
        assert_eq!(
            p,
            paste_mask_probs(&a.mask_probs, 28, a.bbox, (h, w)).unwrap()
        );
        assert!(
            a.mask.area() > 0,
            "detection {k}: the fixture's masks are not empty"
        );
        for y in 0..h {
            for x in 0..w {
                assert_eq!(a.mask.get(x, y), p[y * w + x] > 0.5, "({x}, {y})");
                assert_eq!(
                    masks[k * h * w + y * w + x],
                    f32::from(u8::from(a.mask.get(x, y)))
                );
            }
        }
    }
    let mp = &taps.get("roi_heads.mask_probs").unwrap().data;
    assert_eq!(
        mp,
        &out.detections
            .iter()
            .flat_map(|d| d.mask_probs.clone())
            .collect::<Vec<_>>()
    );
}

/// `torchvision.ops.roi_align(..., output_size=(7, 5) / (3, 9))`, the cases
/// the reference stores (border-crossing, tiny, degenerate, outside boxes).
#[test]
fn non_square_roi_align_matches_torchvision() {
    let refs = reference();
    let x = FeatureMap::from_nchw(&refs["input.roi_align.features"]).unwrap();
    let rois: Vec<[f32; 5]> = values(&refs["input.roi_align.rois"])
        .chunks_exact(5)
        .map(|r| [r[0], r[1], r[2], r[3], r[4]])
        .collect();
    let params = values(&refs["input.roi_align.params"]);
    assert_eq!(params.len(), 15);
    let mut seen = Vec::new();
    for (j, p) in params.chunks_exact(5).enumerate() {
        let spec = RoiAlignSpec {
            output: (p[0] as usize, p[1] as usize),
            spatial_scale: p[2],
            sampling_ratio: p[3] as usize,
            aligned: p[4] != 0.0,
        };
        seen.push(spec.output);
        let mut taps = Taps::new();
        taps.push_nchw("r", &roi_align(&x, &rois, spec).unwrap(), Tier::LAYER);
        let r = &refs[&format!("tap.roi_align.{j}")];
        let c = compare(taps.get("r").unwrap(), r.dims(), &values(r));
        assert!(c.pass, "case {j} {spec:?}: {}", c.reason);
    }
    assert!(seen.contains(&(7, 5)));
    // the square form is the (p, p) rectangle
    let sq = RoiAlignSpec::square(7, 0.5, 2, false);
    assert_eq!(sq.output, (7, 7));
}
