//! `tog_sam::taps` (what `tog parity sam` compares) against the fixtures of
//! tools/parity/sam.py, and the encoder's tapped forward against the plain one.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use candle_core::Device;
use common::{fixture, image, tiny_sam};
use tog_sam::processor::prepare;
use tog_sam::taps::{amg_taps, predictor_taps};
use tog_sam::{AmgConfig, PointLabel};
use tog_testkit::{assert_close, Tolerance};

const TOL: Tolerance = Tolerance::abs(1e-4);

fn tensor(t: &tog_nn::taps::Tap) -> candle_core::Tensor {
    candle_core::Tensor::from_vec(t.data.clone(), t.shape.clone(), &Device::Cpu).unwrap()
}

/// The tapped forward is the forward: same embedding bits, the requested
/// blocks only, the last block's output what the neck reads.
#[test]
fn encoder_taps_leave_the_forward_unchanged() {
    let f = fixture("net.safetensors");
    let sam = tiny_sam();
    let cfg = &sam.config;
    let img = image(&f["image"]);
    let p = prepare(
        &img,
        cfg.encoder.img_size,
        cfg.pixel_mean,
        cfg.pixel_std,
        &Device::Cpu,
    )
    .unwrap();
    let plain = sam.image_encoder.forward(&p.tensor).unwrap();
    let tapped = sam
        .image_encoder
        .forward_with_taps(&p.tensor, &[1, 7, 0, 1])
        .unwrap();
    let bits = |t: &candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(bits(&plain), bits(&tapped.embedding));
    let idx: Vec<usize> = tapped.blocks.iter().map(|(i, _)| *i).collect();
    assert_eq!(idx, vec![0, 1], "blocks in range, ascending, once each");
    let g = cfg.embedding_size();
    assert_eq!(tapped.patch_embed.dims(), [1, g, g, cfg.encoder.embed_dim]);
    assert_eq!(tapped.blocks[1].1.dims(), [1, g, g, cfg.encoder.embed_dim]);
    assert_ne!(bits(&tapped.blocks[0].1), bits(&tapped.blocks[1].1));
}

/// The predictor's taps reproduce the fixture's embedding and the
/// multimask point case `p0` (segment-anything's outputs).
#[test]
fn predictor_taps_match_the_network_fixture() {
    let f = fixture("net.safetensors");
    let sam = tiny_sam();
    let img = image(&f["image"]);
    let taps = predictor_taps(
        &sam,
        &img,
        &[([60.0, 20.0], PointLabel::Foreground)],
        &[0, 1],
    )
    .unwrap();
    let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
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
        ]
    );
    let get = |n: &str| tensor(taps.get(n).unwrap());
    assert_close("embedding", &get("encoder.embedding"), &f["embedding"], TOL);
    assert_close("low_res", &get("decoder.low_res"), &f["p0_low"], TOL);
    assert_close("iou", &get("decoder.iou"), &f["p0_iou"], TOL);
    // One point without a box: the point and upstream's padding point.
    assert_eq!(taps.get("prompt.sparse").unwrap().shape, [1, 2, 64]);
    let logits = taps.get("masks.logits").unwrap();
    let masks = taps.get("masks").unwrap();
    assert_eq!(logits.shape, [3, 48, 120]);
    assert_eq!(masks.shape, logits.shape);
    for (m, l) in masks.data.iter().zip(&logits.data) {
        assert_eq!(*m, if *l > 0.0 { 1.0 } else { 0.0 });
    }
    assert!(predictor_taps(&sam, &img, &[], &[]).is_err());
}

/// The generator's taps: as many masks as the fixture's `relaxed` case,
/// and put in a given reference order by overlap.
#[test]
fn amg_taps_follow_the_reference_order() {
    let images = fixture("amg_images.safetensors");
    let sam = tiny_sam();
    let img = image(&images["a"]);
    let cfg = AmgConfig {
        points_per_side: Some(4),
        pred_iou_thresh: 0.6,
        stability_score_thresh: 0.8,
        ..AmgConfig::default()
    };
    let ours = amg_taps(&sam, &img, &cfg, None).unwrap();
    let masks = ours.get("amg.masks").unwrap();
    let n = masks.shape[0];
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tog_testkit::fixture_path("sam/amg.json")).unwrap(),
    )
    .unwrap();
    let case = meta["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["image"] == "a" && c["config_name"] == "relaxed")
        .unwrap();
    assert_eq!(n, case["masks"].as_array().unwrap().len());
    assert!(n >= 3, "the case must produce masks");
    assert_eq!(masks.shape, [n, img.height, img.width]);
    assert_eq!(ours.get("amg.boxes").unwrap().shape, [n, 4]);
    // A reference holding the same masks reversed: ours follow it.
    let plane = img.height * img.width;
    let reversed: Vec<f32> = (0..n)
        .rev()
        .flat_map(|i| masks.data[i * plane..(i + 1) * plane].to_vec())
        .collect();
    let again = amg_taps(&sam, &img, &cfg, Some((&masks.shape, &reversed))).unwrap();
    assert_eq!(again.get("amg.masks").unwrap().data, reversed);
    let iou = &ours.get("amg.predicted_iou").unwrap().data;
    let rev_iou: Vec<f32> = iou.iter().rev().copied().collect();
    assert_eq!(again.get("amg.predicted_iou").unwrap().data, rev_iou);
}
