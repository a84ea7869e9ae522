//! Parity of tog-s2anet with a torch port of mmrotate 0.3.4's S²A-Net
//! (tests/fixtures/s2anet, made by tools/parity/s2anet.py): a tiny network
//! (narrow ResNet, FPN 32, 2 classes) on two images of different aspect
//! ratios, the deformable convolution alone against torchvision, and the
//! active rotating filter against mmcv's index tables.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use tog_kernels::rotated::{rotated_iou, RotatedRect};
use tog_nn::conv::{Activation, ConvSpec, DeformConv2d, FeatureMap};
use tog_s2anet::postprocess::{detect, ImageGeometry};
use tog_s2anet::processor::{normalize_pad, rescaled_size, resize_linear_cv2};
use tog_s2anet::{arf, S2ANet, S2ANetConfig};
use tog_testkit::{assert_close, fixture_path, load_fixture, Tolerance};

fn fixture(rel: &str) -> std::path::PathBuf {
    fixture_path(&format!("s2anet/{rel}"))
}

fn config() -> S2ANetConfig {
    S2ANetConfig::from_json_file(fixture("tiny.json")).unwrap()
}

fn net_from(tensors: HashMap<String, Tensor>) -> S2ANet {
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
    S2ANet::new(&config(), vb).unwrap()
}

fn pth_tensors() -> HashMap<String, Tensor> {
    candle_core::pickle::read_all(fixture("tiny.pth"))
        .unwrap()
        .into_iter()
        .collect()
}

fn t1(v: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_slice(v, shape, &Device::Cpu).unwrap()
}

fn u8_image(t: &Tensor) -> (Vec<u8>, usize, usize) {
    let (h, w, _) = t.dims3().unwrap();
    (t.flatten_all().unwrap().to_vec1::<u8>().unwrap(), w, h)
}

fn rect(b: &[f32]) -> RotatedRect {
    let f = |i: usize| f64::from(b[i]);
    RotatedRect::new(f(0), f(1), f(2), f(3), f(4))
}

#[test]
fn deformable_convolution_matches_torchvision() {
    let f = load_fixture(fixture("deform.safetensors"));
    for i in 0..2 {
        let x = FeatureMap::from_nchw(&f[&format!("x_{i}")]).unwrap();
        let off = FeatureMap::from_nchw(&f[&format!("offset_{i}")]).unwrap();
        let w = &f[&format!("weight_{i}")];
        let (cout, cin, _, _) = w.dims4().unwrap();
        let spec_v = f[&format!("spec_{i}")].to_vec1::<i64>().unwrap();
        let mut spec = ConvSpec::new(cin, cout, 3)
            .stride(spec_v[0] as usize)
            .padding(spec_v[1] as usize);
        spec.dilation = (spec_v[2] as usize, spec_v[2] as usize);
        let conv = DeformConv2d::from_torch(
            spec,
            &w.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            Some(&f[&format!("bias_{i}")].to_vec1::<f32>().unwrap()),
        )
        .unwrap();
        let y = conv.forward(&x, &off, Activation::Identity).unwrap();
        let r = assert_close(
            &format!("deform_conv2d case {i}"),
            &y.to_nchw(&Device::Cpu).unwrap(),
            &f[&format!("out_{i}")],
            Tolerance::LAYER,
        );
        eprintln!("deform case {i}: max |Δ| {:.2e}", r.max_abs);
    }
}

#[test]
fn active_rotating_filter_matches_mmcv_for_all_eight_rotations() {
    let f = load_fixture(fixture("arf.safetensors"));
    let idx: Vec<i64> = f["indices"]
        .to_dtype(DType::I64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(
        idx,
        arf::default_indices(3).unwrap(),
        "ORConv2d.get_indices"
    );
    let w = f["weight"].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (filters, cin, _, _, _) = f["weight"].dims5().unwrap();
    let e = arf::expand(&w, filters, cin, 9, &idx).unwrap();
    assert_close(
        "expanded weight",
        &t1(&e, f["expanded"].dims()),
        &f["expanded"],
        Tolerance::EXACT,
    );
}

/// The whole detector on both fixture images: FAM boxes, AlignConv, ODM
/// scores and deltas per level, then the final detections.
fn check_image(net: &S2ANet, i: usize) {
    let io = load_fixture(fixture(&format!("io_{i}.safetensors")));
    let (resized, w, h) = u8_image(&io["resized"]);
    let input = normalize_pad(&resized, w, h, 32).unwrap();
    let levels = net.forward_levels(&input, true).unwrap();
    let nc = net.config().num_classes;
    for (l, lvl) in levels.iter().enumerate() {
        let n = lvl.rois.len();
        let rois: Vec<f32> = lvl.rois.iter().flatten().copied().collect();
        let r = assert_close(
            &format!("image {i} level {l} FAM rois"),
            &t1(&rois, &[n, 5]),
            &io[&format!("rois_{l}")],
            Tolerance::abs(1e-3),
        );
        eprintln!("image {i} level {l}: rois max |Δ| {:.2e}", r.max_abs);
        let aligned = lvl.aligned.as_ref().unwrap().to_nchw(&Device::Cpu).unwrap();
        let r = assert_close(
            &format!("image {i} level {l} AlignConv"),
            &aligned,
            &io[&format!("aligned_{l}")],
            Tolerance::abs(1e-4),
        );
        eprintln!("image {i} level {l}: aligned max |Δ| {:.2e}", r.max_abs);
        let scores: Vec<f32> = lvl
            .logits
            .iter()
            .map(|&v| 1.0 / (1.0 + (-v).exp()))
            .collect();
        let r = assert_close(
            &format!("image {i} level {l} ODM scores"),
            &t1(&scores, &[n, nc]),
            &io[&format!("scores_{l}")],
            Tolerance::abs(1e-4),
        );
        eprintln!("image {i} level {l}: scores max |Δ| {:.2e}", r.max_abs);
        assert_close(
            &format!("image {i} level {l} ODM deltas"),
            &t1(&lvl.deltas, &[n, 5]),
            &io[&format!("deltas_{l}")],
            Tolerance::abs(1e-4),
        );
    }
    let g = io["geometry"].to_vec1::<f32>().unwrap();
    let geom = ImageGeometry {
        resized: (g[0] as usize, g[1] as usize),
        scale: (g[2], g[3]),
    };
    let dets = detect(&levels, geom, net.config());
    let ref_boxes = io["dets"].to_vec2::<f32>().unwrap();
    let ref_scores = io["det_scores"].to_vec1::<f32>().unwrap();
    let ref_labels = io["det_labels"].to_vec1::<i64>().unwrap();
    assert!(
        !ref_boxes.is_empty(),
        "the fixture must have detections to compare"
    );
    assert_eq!(
        dets.detections.len(),
        ref_boxes.len(),
        "image {i}: number of detections"
    );
    // Same set: each reference detection pairs with a distinct one of ours
    // of the same class, rotated IoU >= 0.99 and score within 1e-4.
    let mut used = vec![false; dets.detections.len()];
    let mut worst_iou = 1.0f64;
    for ((rb, &rs), &rl) in ref_boxes.iter().zip(&ref_scores).zip(&ref_labels) {
        let best = dets
            .detections
            .iter()
            .enumerate()
            .filter(|(k, d)| !used[*k] && d.label as i64 == rl && (d.score - rs).abs() <= 1e-4)
            .map(|(k, d)| (k, rotated_iou(&rect(&d.rbox), &rect(rb)).unwrap()))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let (k, iou) = best.unwrap_or_else(|| panic!("image {i}: no match for {rb:?} score {rs}"));
        assert!(iou >= 0.99, "image {i}: {rb:?} best IoU {iou}");
        used[k] = true;
        worst_iou = worst_iou.min(iou);
    }
    eprintln!(
        "image {i}: {} detections, same set, worst IoU {worst_iou:.6}",
        ref_boxes.len()
    );
}

#[test]
fn tiny_s2anet_matches_mmrotate_on_two_aspect_ratios() {
    let net = net_from(load_fixture(fixture("tiny.safetensors")));
    check_image(&net, 0);
    check_image(&net, 1);
}

#[test]
fn the_test_resize_is_opencv_exact() {
    let f = load_fixture(fixture("resize.safetensors"));
    let (src, sw, sh) = u8_image(&f["src"]);
    for k in 0..4 {
        let (want, dw, dh) = u8_image(&f[&format!("out_{k}")]);
        assert_eq!(
            resize_linear_cv2(&src, sw, sh, dw, dh),
            want,
            "{sw}x{sh} -> {dw}x{dh}"
        );
    }
    for i in 0..2 {
        let io = load_fixture(fixture(&format!("io_{i}.safetensors")));
        let (image, w, h) = u8_image(&io["image"]);
        let (want, nw, nh) = u8_image(&io["resized"]);
        assert_eq!(rescaled_size(w, h, config().test_scale), (nw, nh));
        assert_eq!(resize_linear_cv2(&image, w, h, nw, nh), want, "image {i}");
    }
}

#[test]
fn pth_and_safetensors_with_or_without_the_indices_buffer_give_the_same_network() {
    // mmrotate saves `or_conv.indices` as an IntTensor; candle's pickle reader
    // (used here) has no int32 storage and leaves it out, so this `.pth` map
    // loads through the rebuilt table. tog-weights' reader keeps it (tested in
    // weights/tests and tests/parity_s2anet.rs); a safetensors conversion may
    // keep it (int32) too: then it is read.
    let pth = pth_tensors();
    let st = load_fixture(fixture("tiny.safetensors"));
    assert!(!st.contains_key("odm_head.or_conv.indices"));
    let mut with_indices = st.clone();
    let idx = load_fixture(fixture("arf.safetensors"))["indices"].clone();
    assert_eq!(idx.dtype(), DType::I32);
    with_indices.insert("odm_head.or_conv.indices".into(), idx);
    let io = load_fixture(fixture("io_1.safetensors"));
    let (resized, w, h) = u8_image(&io["resized"]);
    let input = normalize_pad(&resized, w, h, 32).unwrap();
    let base = net_from(st).forward_levels(&input, false).unwrap();
    for (name, tensors) in [("pth", pth.clone()), ("with indices", with_indices)] {
        let other = net_from(tensors).forward_levels(&input, false).unwrap();
        for (x, y) in base.iter().zip(&other) {
            assert_eq!(x.logits, y.logits, "{name}");
            assert_eq!(x.deltas, y.deltas, "{name}");
        }
    }
    // A corrupt index buffer is an error, not a silent permutation.
    let mut bad = pth;
    bad.insert(
        "odm_head.or_conv.indices".into(),
        Tensor::full(12i64, (1, 3, 3, 8), &Device::Cpu).unwrap(),
    );
    let vb = VarBuilder::from_tensors(bad, DType::F32, &Device::Cpu);
    let err = S2ANet::new(&config(), vb).unwrap_err().to_string();
    assert!(err.contains("outside 1..=9"), "{err}");
}

#[test]
fn a_missing_tensor_is_named() {
    let mut st = load_fixture(fixture("tiny.safetensors"));
    st.remove("align_conv.ac.3.deform_conv.weight");
    let vb = VarBuilder::from_tensors(st, DType::F32, &Device::Cpu);
    let err = S2ANet::new(&config(), vb).unwrap_err().to_string();
    assert!(err.contains("align_conv.ac.3.deform_conv.weight"), "{err}");
}

#[test]
fn odd_images_and_a_broken_checkpoint_never_panic() {
    let tensors = load_fixture(fixture("tiny.safetensors"));
    let det = tog_s2anet::Detector::new(net_from(tensors.clone()));
    // A single pixel and a 3-pixel-wide strip run; a strip too thin to resize is an error.
    for (w, h) in [(1, 1), (3, 700)] {
        let im = image::RgbImage::from_pixel(w, h, image::Rgb([90, 160, 30]));
        det.detect(&im).unwrap();
    }
    let thin = image::RgbImage::new(1, 5000);
    assert!(det.detect(&thin).is_err());
    // NaN regression outputs (a broken checkpoint): every box is dropped and counted.
    let mut broken = tensors;
    broken.insert(
        "odm_head.odm_reg.bias".into(),
        Tensor::full(f32::NAN, 5, &Device::Cpu).unwrap(),
    );
    let det = tog_s2anet::Detector::new(net_from(broken));
    let io = load_fixture(fixture("io_0.safetensors"));
    let (raw, w, h) = u8_image(&io["image"]);
    let im = image::RgbImage::from_raw(w as u32, h as u32, raw).unwrap();
    let d = det.detect(&im).unwrap();
    assert!(d.detections.is_empty());
    assert!(
        d.candidates > 0 && d.dropped_non_finite == d.candidates,
        "{d:?}"
    );
}

#[test]
fn inspection_is_the_forward_with_every_stage_kept() {
    let net = net_from(load_fixture(fixture("tiny.safetensors")));
    let io = load_fixture(fixture("io_0.safetensors"));
    let (resized, w, h) = u8_image(&io["resized"]);
    let input = normalize_pad(&resized, w, h, 32).unwrap();
    let levels = net.forward_levels(&input, true).unwrap();
    let ins = net.inspect(&input).unwrap();
    assert_eq!(ins.fpn.len(), 5);
    let nc = net.config().num_classes;
    for (l, (a, b)) in levels.iter().zip(&ins.levels).enumerate() {
        assert_eq!(a.rois, b.output.rois, "level {l}");
        assert_eq!(a.logits, b.output.logits, "level {l}");
        assert_eq!(a.deltas, b.output.deltas, "level {l}");
        assert_eq!(
            a.aligned.as_ref().unwrap().data,
            b.output.aligned.as_ref().unwrap().data
        );
        let cls = b
            .fam_cls
            .as_ref()
            .expect("tiny.safetensors has the FAM classifier");
        assert_eq!(
            (cls.height, cls.width, cls.channels),
            (a.height, a.width, nc)
        );
        assert_eq!(b.fam_reg.channels, 5);
        // The ODM's pooled features are the maxima of the oriented ones.
        assert_eq!(b.or_feat.channels, 8 * b.pooled.channels);
        assert_eq!(
            b.or_feat.data[..8].iter().copied().fold(f32::MIN, f32::max),
            b.pooled.data[0]
        );
    }
    // Against the fixture: the FAM's deltas decode into the reference's rois.
    let taps = ins.taps();
    let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names[..9],
        [
            "backbone.c2",
            "backbone.c3",
            "backbone.c4",
            "backbone.c5",
            "fpn.p3",
            "fpn.p4",
            "fpn.p5",
            "fpn.p6",
            "fpn.p7"
        ]
    );
    assert_eq!(names[9..11], ["fam.p3.cls", "fam.p3.reg"]);
    assert_eq!(names.last(), Some(&"odm.p7.reg"));
    let rois = taps.get("fam.p4.rois").unwrap();
    assert_close(
        "fam.p4.rois",
        &t1(&rois.data, &rois.shape),
        &io["rois_1"],
        Tolerance::abs(1e-3),
    );
    let cls = taps.get("odm.p3.cls").unwrap();
    let scores: Vec<f32> = {
        let (hw, n) = (cls.shape[2] * cls.shape[3], cls.shape[1]);
        (0..hw * n)
            .map(|k| 1.0 / (1.0 + (-cls.data[(k % n) * hw + k / n]).exp()))
            .collect()
    };
    assert_close(
        "odm.p3.cls (NCHW) as scores",
        &t1(&scores, &[scores.len() / nc, nc]),
        &io["scores_0"],
        Tolerance::abs(1e-4),
    );
}

#[test]
fn a_checkpoint_without_the_fam_classifier_loads_and_says_so_when_asked() {
    let mut st = load_fixture(fixture("tiny.safetensors"));
    st.retain(|k, _| {
        !(k.starts_with("fam_head.cls_convs") || k.starts_with("fam_head.retina_cls"))
    });
    let net = net_from(st);
    let io = load_fixture(fixture("io_1.safetensors"));
    let (resized, w, h) = u8_image(&io["resized"]);
    let input = normalize_pad(&resized, w, h, 32).unwrap();
    let ins = net.inspect(&input).unwrap();
    assert!(ins.levels.iter().all(|l| l.fam_cls.is_none()));
    assert!(ins.taps().get("fam.p3.cls").is_none());
}
