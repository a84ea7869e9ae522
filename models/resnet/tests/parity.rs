//! torchvision parity of tog-resnet on tiny random networks
//! (tests/fixtures/resnet, made by tools/parity/resnet.py).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use tog_nn::conv::FeatureMap;
use tog_resnet::{ResNet, ResNetConfig};
use tog_testkit::{assert_close, fixture_path, load_fixture, Tolerance};

/// "within 1e-4" (absolute), the bar for C2..C5 and logits.
const TOL: Tolerance = Tolerance::abs(1e-4);

fn fixture(rel: &str) -> std::path::PathBuf {
    fixture_path(&format!("resnet/{rel}"))
}

fn load(name: &str) -> (ResNet, ResNetConfig) {
    let cfg = ResNetConfig::from_json_file(fixture(&format!("{name}.json"))).unwrap();
    let tensors = load_fixture(fixture(&format!("{name}.safetensors")));
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
    (ResNet::new(&cfg, vb).unwrap(), cfg)
}

fn rows_tensor(rows: &[Vec<f32>]) -> Tensor {
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (rows.len(), rows[0].len()), &Device::Cpu).unwrap()
}

fn check_io(name: &str, net: &ResNet, cases: usize) {
    let io = load_fixture(fixture(&format!("{name}_io.safetensors")));
    for i in 0..cases {
        let x = &io[&format!("input_{i}")];
        let [c2, c3, c4, c5] = net.pyramid_nchw(x, &Device::Cpu).unwrap();
        for (k, got) in [("c2", c2), ("c3", c3), ("c4", c4), ("c5", c5)] {
            let r = assert_close(
                &format!("{name} {k}_{i} {:?}", x.dims()),
                &got,
                &io[&format!("{k}_{i}")],
                TOL,
            );
            eprintln!("{name} {k}_{i}: max |Δ| {:.2e}", r.max_abs);
        }
        let fm = FeatureMap::from_nchw(x).unwrap();
        let pooled = net.pooled(&fm).unwrap();
        assert_close(
            &format!("{name} pooled_{i}"),
            &rows_tensor(&pooled),
            &io[&format!("pooled_{i}")],
            TOL,
        );
        let logits = net.head(&pooled).unwrap();
        let r = assert_close(
            &format!("{name} logits_{i}"),
            &rows_tensor(&logits),
            &io[&format!("logits_{i}")],
            TOL,
        );
        eprintln!("{name} logits_{i}: max |Δ| {:.2e}", r.max_abs);
    }
}

#[test]
fn bottleneck_pyramid_pooled_and_logits_match_torchvision() {
    let (net, cfg) = load("bottleneck");
    assert_eq!(cfg.layers, [2, 1, 1, 1]);
    check_io("bottleneck", &net, 3);
}

#[test]
fn basic_block_network_matches_torchvision() {
    let (net, _) = load("basic");
    check_io("basic", &net, 2);
}

#[test]
fn pth_and_safetensors_give_the_same_network() {
    let (st, cfg) = load("bottleneck");
    let vb = VarBuilder::from_pth(fixture("bottleneck.pth"), DType::F32, &Device::Cpu).unwrap();
    let pth = ResNet::new(&cfg, vb).unwrap();
    let io = load_fixture(fixture("bottleneck_io.safetensors"));
    let x = FeatureMap::from_nchw(&io["input_1"]).unwrap();
    let a = st.logits(&x).unwrap();
    let b = pth.logits(&x).unwrap();
    assert_eq!(a, b, "the same weights must give bit-identical outputs");
}

/// The full-size presets read exactly torchvision's tensors (names and
/// shapes from `torchvision.models.resnetXX().state_dict()`), except the
/// batch-norm step counters; headless, exactly those minus `fc.*`.
#[test]
fn full_size_presets_read_exactly_torchvisions_tensors() {
    for (name, cfg) in [
        ("resnet18", ResNetConfig::resnet18()),
        ("resnet34", ResNetConfig::resnet34()),
        ("resnet50", ResNetConfig::resnet50()),
        ("resnet101", ResNetConfig::resnet101()),
    ] {
        let text = std::fs::read_to_string(fixture(&format!("{name}_shapes.json"))).unwrap();
        let shapes: HashMap<String, Vec<usize>> = serde_json::from_str(&text).unwrap();
        let want: std::collections::BTreeMap<String, Vec<usize>> = shapes
            .into_iter()
            .filter(|(k, _)| !k.ends_with("num_batches_tracked"))
            .collect();
        for headless in [false, true] {
            let (vb, log) = tog_testkit::ShapeRecorder::var_builder();
            let cfg = if headless {
                cfg.clone().with_classes(None)
            } else {
                cfg.clone()
            };
            ResNet::new(&cfg, vb).unwrap();
            let got: std::collections::BTreeMap<String, Vec<usize>> =
                log.lock().unwrap().iter().cloned().collect();
            let expected: std::collections::BTreeMap<String, Vec<usize>> = want
                .iter()
                .filter(|(k, _)| !(headless && k.starts_with("fc.")))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            assert_eq!(got, expected, "{name} (headless: {headless})");
            assert_eq!(
                log.lock().unwrap().len(),
                expected.len(),
                "{name}: a tensor was read twice"
            );
        }
    }
}

#[test]
fn bad_inputs_are_errors() {
    let (net, _) = load("basic");
    let two_channel = FeatureMap::zeros(1, 32, 32, 2);
    let e = net.pooled(&two_channel).unwrap_err().to_string();
    assert!(e.contains("3 input channels"), "{e}");
    // 1x1 input still runs (every stage floors to at least one pixel).
    assert!(net.pooled(&FeatureMap::zeros(1, 1, 1, 3)).is_ok());
    let headless = ResNet::new(
        &ResNetConfig::from_json_file(fixture("basic.json"))
            .unwrap()
            .with_classes(None),
        VarBuilder::from_tensors(
            load_fixture(fixture("basic.safetensors")),
            DType::F32,
            &Device::Cpu,
        ),
    )
    .unwrap();
    let pooled = headless.pooled(&FeatureMap::zeros(1, 16, 16, 3)).unwrap();
    assert!(headless
        .head(&pooled)
        .unwrap_err()
        .to_string()
        .contains("without a classifier head"));
}
