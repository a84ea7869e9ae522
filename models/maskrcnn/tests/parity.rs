//! torchvision parity of tog-maskrcnn on a tiny random Mask R-CNN
//! (tests/fixtures/maskrcnn, made by tools/parity/maskrcnn.py).

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop
)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use tog_kernels::BitMask;
use tog_maskrcnn::{MaskRcnn, MaskRcnnConfig};
use tog_testkit::{fixture_path, load_fixture};

fn fixture(rel: &str) -> std::path::PathBuf {
    fixture_path(&format!("maskrcnn/{rel}"))
}

fn model(tensors: std::collections::HashMap<String, Tensor>) -> MaskRcnn {
    let cfg = MaskRcnnConfig::from_json_file(fixture("config.json")).unwrap();
    MaskRcnn::new(
        &cfg,
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )
    .unwrap()
}

fn rows4(t: &Tensor) -> Vec<[f32; 4]> {
    t.to_vec2::<f32>()
        .unwrap()
        .into_iter()
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect()
}

fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
}

fn max_abs4(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn check_image(net: &MaskRcnn, i: usize, exp: &std::collections::HashMap<String, Tensor>) {
    let img = image::open(fixture(&format!("image_{i}.png")))
        .unwrap()
        .to_rgb8();
    let out = net.detect(&img).unwrap();
    let resized = exp[&format!("resized_{i}")].to_vec1::<i64>().unwrap();
    assert_eq!(
        (out.resized.0 as i64, out.resized.1 as i64),
        (resized[0], resized[1]),
        "image {i} resized size"
    );

    // RPN proposals: same count, same order, within 1e-3 px; scores within 1e-4.
    let props = rows4(&exp[&format!("proposals_{i}")]);
    let pscores = exp[&format!("proposal_scores_{i}")]
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(
        out.proposals.boxes.len(),
        props.len(),
        "image {i}: proposal count"
    );
    let mut worst = 0.0f32;
    let mut swapped = 0;
    for (j, (ours, theirs)) in out.proposals.boxes.iter().zip(&props).enumerate() {
        let mut d = max_abs4(ours, theirs);
        if d > 1e-3 {
            // Objectness probabilities that agree to ~1e-7 can come out in either order
            // once rounding differs (another SIMD path): accept a neighbour whose
            // torchvision score is within 1e-6 of this one's.
            let near = (j.saturating_sub(3)..(j + 4).min(props.len())).find(|&k| {
                max_abs4(ours, &props[k]) <= 1e-3 && (pscores[k] - pscores[j]).abs() <= 1e-6
            });
            let Some(k) = near else {
                let around: Vec<_> = (j.saturating_sub(2)..(j + 3).min(props.len()))
                    .map(|k| {
                        (
                            k,
                            props[k],
                            pscores[k],
                            out.proposals.boxes[k],
                            out.proposals.scores[k],
                        )
                    })
                    .collect();
                panic!("image {i} proposal {j}: ours {ours:?} torchvision {theirs:?}; around (k, theirs, score, ours, score): {around:?}");
            };
            d = max_abs4(ours, &props[k]);
            swapped += 1;
        }
        assert!(
            (out.proposals.scores[j] - pscores[j]).abs() <= 1e-4,
            "image {i} proposal {j} score"
        );
        worst = worst.max(d);
    }
    eprintln!(
        "image {i}: {} proposals, max |Δ| {worst:.2e} px, {swapped} swapped among ties",
        props.len()
    );

    // Detections: the same set (each torchvision detection matched one to one by label,
    // box within 1e-3 px and score within 1e-4); order may differ only between near-equal scores.
    let boxes = rows4(&exp[&format!("boxes_{i}")]);
    let labels = exp[&format!("labels_{i}")].to_vec1::<i64>().unwrap();
    let scores = exp[&format!("scores_{i}")].to_vec1::<f32>().unwrap();
    assert_eq!(
        out.detections.len(),
        boxes.len(),
        "image {i}: detection count"
    );
    assert!(!boxes.is_empty(), "the fixture must have detections");
    let mut used = vec![false; boxes.len()];
    let mut matched = vec![0usize; boxes.len()];
    let (mut worst_box, mut worst_score, mut moved) = (0.0f32, 0.0f32, 0usize);
    for (j, b) in boxes.iter().enumerate() {
        let best = out
            .detections
            .iter()
            .enumerate()
            .filter(|(k, d)| !used[*k] && d.label as i64 == labels[j])
            .map(|(k, d)| (k, max_abs4(&d.bbox, b)))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap_or_else(|| {
                panic!(
                    "image {i} detection {j}: no unmatched detection of label {}",
                    labels[j]
                )
            });
        let d = &out.detections[best.0];
        assert!(
            best.1 <= 1e-3,
            "image {i} detection {j}: box {:?} vs torchvision {b:?}",
            d.bbox
        );
        let ds = (d.score - scores[j]).abs();
        assert!(
            ds <= 1e-4,
            "image {i} detection {j}: score {} vs {}",
            d.score,
            scores[j]
        );
        if best.0 != j {
            moved += 1;
            assert!(
                (scores[j] - scores[best.0.min(scores.len() - 1)]).abs() <= 1e-4,
                "image {i}: detection {j} found at {} with a clearly different rank",
                best.0
            );
        }
        used[best.0] = true;
        matched[j] = best.0;
        worst_box = worst_box.max(best.1);
        worst_score = worst_score.max(ds);
    }
    eprintln!(
        "image {i}: {} detections, max |Δbox| {worst_box:.2e}, max |Δscore| {worst_score:.2e}, {moved} swapped among ties",
        boxes.len()
    );

    // Masks of the first detections: 28x28 probabilities within 1e-4, pasted masks IoU >= 0.99.
    let probs = &exp[&format!("mask_probs_{i}")];
    let masks = &exp[&format!("masks_{i}")];
    let (k, h, w) = masks.dims3().unwrap();
    for j in 0..k {
        let d = &out.detections[matched[j]];
        let theirs = probs
            .get(j)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let dp = d
            .mask_probs
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(
            dp <= 1e-4,
            "image {i} mask {j}: probabilities differ by {dp}"
        );
        let tm = masks
            .get(j)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<u8>()
            .unwrap();
        let theirs = BitMask::from_u8(w, h, &tm).unwrap();
        assert_eq!(d.mask.dims(), (w, h));
        let inter = d.mask.and(&theirs).unwrap().area() as f64;
        let union = d.mask.or(&theirs).unwrap().area() as f64;
        let m_iou = if union == 0.0 { 1.0 } else { inter / union };
        assert!(m_iou >= 0.99, "image {i} mask {j}: IoU {m_iou}");
    }
}

#[test]
fn detections_match_torchvision() {
    let net = model(load_fixture(fixture("model.safetensors")));
    let exp = load_fixture(fixture("expected.safetensors"));
    for i in 0..3 {
        check_image(&net, i, &exp);
    }
}

#[test]
fn iou_helper_is_sane() {
    assert!((iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-6);
}

/// The full-size default reads exactly torchvision's `maskrcnn_resnet50_fpn()`
/// tensors (names and shapes of its state dict), batch-norm step counters aside.
#[test]
fn the_full_size_default_reads_exactly_torchvisions_tensors() {
    let text = std::fs::read_to_string(fixture("maskrcnn_resnet50_fpn_shapes.json")).unwrap();
    let shapes: std::collections::BTreeMap<String, Vec<usize>> =
        serde_json::from_str(&text).unwrap();
    let want: std::collections::BTreeMap<String, Vec<usize>> = shapes
        .into_iter()
        .filter(|(k, _)| !k.ends_with("num_batches_tracked"))
        .collect();
    let (vb, log) = tog_testkit::ShapeRecorder::var_builder();
    MaskRcnn::new(&MaskRcnnConfig::default(), vb).unwrap();
    let got: std::collections::BTreeMap<String, Vec<usize>> =
        log.lock().unwrap().iter().cloned().collect();
    assert_eq!(got, want);
    assert_eq!(
        log.lock().unwrap().len(),
        want.len(),
        "a tensor was read twice"
    );
}
