//! The public taps (`ResNet::taps`, `recognition::taps`): the stem's outputs
//! (`stem.conv_bn_relu`, `stem.maxpool`) and every later stage against
//! torchvision's, from the committed `tog parity` reference
//! (tests/fixtures/parity/resnet, written by tools/parity/reference_taps.py);
//! and the taps are the forward's own values.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use image::RgbImage;
use tog_nn::taps::compare;
use tog_resnet::processor::normalize_imagenet;
use tog_resnet::{NNet, ResNet, ResNetConfig};
use tog_testkit::{fixture_path, load_fixture};

fn load() -> ResNet {
    let cfg = ResNetConfig::from_json_file(fixture_path("resnet/bottleneck.json")).unwrap();
    let tensors = load_fixture(fixture_path("resnet/bottleneck.safetensors"));
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
    ResNet::new(&cfg, vb).unwrap()
}

fn reference() -> std::collections::HashMap<String, candle_core::Tensor> {
    load_fixture(fixture_path("parity/resnet/ref.safetensors"))
}

fn image(refs: &std::collections::HashMap<String, candle_core::Tensor>, i: usize) -> RgbImage {
    let t = &refs[&format!("input.image.{i}")];
    let (h, w, _) = t.dims3().unwrap();
    let data = t.flatten_all().unwrap().to_vec1::<u8>().unwrap();
    RgbImage::from_raw(w as u32, h as u32, data).unwrap()
}

#[test]
fn every_tap_matches_torchvision_within_its_tier() {
    let net = load();
    let refs = reference();
    for i in 0..2 {
        let img = image(&refs, i);
        let taps = tog_resnet::recognition::taps(&net, &[&img]).unwrap();
        let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            [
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
                "probabilities"
            ]
        );
        for tap in taps.iter() {
            let r = &refs[&format!("tap.image{i}.{}", tap.name)];
            let data = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let c = compare(tap, r.dims(), &data);
            assert!(c.pass, "image {i} {}: {}", tap.name, c.reason);
            eprintln!("image {i} {}: max |Δ| {:.2e}", tap.name, c.max_abs);
        }
    }
}

#[test]
fn taps_are_the_forward_outputs() {
    let net = load();
    let refs = reference();
    let img = image(&refs, 1);
    let x = normalize_imagenet(&[&img]).unwrap();
    let taps = net.taps(&x).unwrap();
    let p = net.pyramid(&x).unwrap();
    let mut nchw = tog_nn::taps::Taps::new();
    for (k, m) in [("layer1", &p.c2), ("layer2", &p.c3), ("layer3", &p.c4)] {
        nchw.push_nchw(k, m, tog_nn::taps::Tier::EXACT);
    }
    nchw.push_nchw("layer4", &p.c5, tog_nn::taps::Tier::EXACT);
    for k in ["layer1", "layer2", "layer3", "layer4"] {
        assert_eq!(taps.get(k).unwrap().data, nchw.get(k).unwrap().data, "{k}");
    }
    let pooled = net.pooled(&x).unwrap();
    assert_eq!(taps.get("pooled").unwrap().data, pooled[0]);
    assert_eq!(
        taps.get("logits").unwrap().data,
        net.head(&pooled).unwrap()[0]
    );
    let emb = NNet::new(net.clone()).embed(&[&img]).unwrap();
    let rt = tog_resnet::recognition::taps(&net, &[&img]).unwrap();
    assert_eq!(rt.get("embedding").unwrap().data, emb[0]);
    // the stem's max pool feeds layer1: its shape is the stride-4 grid
    let mp = taps.get("stem.maxpool").unwrap();
    assert_eq!(mp.shape, vec![1, 64, 13, 10]);
    let stem = taps.get("stem.conv_bn_relu").unwrap();
    assert_eq!(stem.shape, vec![1, 64, 26, 20]);
    assert!(stem.data.iter().all(|v| *v >= 0.0), "after ReLU");
}
