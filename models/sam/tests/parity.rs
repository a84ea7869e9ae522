//! Network parity with segment-anything on the tiny trained SAM of
//! tools/parity/sam.py: preprocessing, image embedding, decoder outputs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use candle_core::{DType, Device, Tensor};
use common::{fixture, image, tiny_sam};
use std::collections::HashMap;
use tog_sam::processor::{prepare, resize_bilinear_rgb8};
use tog_sam::{PointLabel, Prompt, SamPredictor};
use tog_testkit::{assert_close, Tolerance};

const TOL: Tolerance = Tolerance::abs(1e-4);

#[test]
fn pillow_bilinear_resize_is_exact() {
    let f = fixture("net.safetensors");
    for (src, dst) in [("image", "resized"), ("big_image", "big_resized")] {
        let img = image(&f[src]);
        let (oh, ow, _) = f[dst].dims3().unwrap();
        let ours = resize_bilinear_rgb8(&img.data, img.width, img.height, ow, oh).unwrap();
        let want = f[dst].flatten_all().unwrap().to_vec1::<u8>().unwrap();
        let bad = ours.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(
            bad,
            0,
            "{src}: {bad} of {} bytes differ from Pillow",
            want.len()
        );
    }
}

#[test]
fn preprocessing_and_embedding_match() {
    let f = fixture("net.safetensors");
    let sam = tiny_sam();
    let img = image(&f["image"]);
    let cfg = &sam.config;
    let p = prepare(
        &img,
        cfg.encoder.img_size,
        cfg.pixel_mean,
        cfg.pixel_std,
        &Device::Cpu,
    )
    .unwrap();
    // (resized - mean) / std in f32 inside the resized area, zero padding outside.
    let resized = f["resized"].flatten_all().unwrap().to_vec1::<u8>().unwrap();
    let (nh, nw) = p.input_size;
    let t = p.tensor.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let s = cfg.encoder.img_size;
    for c in 0..3 {
        for y in 0..s {
            for x in 0..s {
                let want = if y < nh && x < nw {
                    (f32::from(resized[(y * nw + x) * 3 + c]) - cfg.pixel_mean[c])
                        / cfg.pixel_std[c]
                } else {
                    0.0
                };
                assert_eq!(t[(c * s + y) * s + x], want, "input at c{c} y{y} x{x}");
            }
        }
    }
    let emb = sam.image_encoder.forward(&p.tensor).unwrap();
    let r = assert_close("embedding", &emb, &f["embedding"], TOL);
    eprintln!("{r}");
}

fn label(l: f64) -> PointLabel {
    if l > 0.5 {
        PointLabel::Foreground
    } else {
        PointLabel::Background
    }
}

fn to_tensor(v: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn max_abs(t: &Tensor) -> f32 {
    t.abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn net_meta() -> serde_json::Value {
    serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(tog_testkit::fixture_path("sam/amg.json")).unwrap(),
    )
    .unwrap()["net_prompts"]
        .clone()
}

/// The prompt of fixture case `m`; a mask input named `"p0_low[1]"` is that
/// plane of the fixture tensor.
fn case_prompt(m: &serde_json::Value, f: &HashMap<String, Tensor>) -> Prompt {
    let mut prompt = Prompt::default();
    if let Some(pts) = m["point_coords"].as_array() {
        let labels = m["point_labels"].as_array().unwrap();
        for (p, l) in pts.iter().zip(labels) {
            let p = p.as_array().unwrap();
            prompt.points.push((
                [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()],
                label(l.as_f64().unwrap()),
            ));
        }
    }
    if let Some(b) = m["box"].as_array() {
        let b: Vec<f64> = b.iter().map(|v| v.as_f64().unwrap()).collect();
        prompt.bbox = Some([b[0], b[1], b[2], b[3]]);
    }
    if let Some(src) = m["mask_input"].as_str() {
        let (name, idx) = src.trim_end_matches(']').split_once('[').unwrap();
        prompt.mask_input = Some(f[name].get(idx.parse().unwrap()).unwrap());
    }
    prompt
}

const CASES: [&str; 6] = ["p0", "p1", "p2", "p3", "m0", "m1"];

/// Cases whose full-resolution logits the fixture holds (the others: low-res only).
const FULL: [&str; 3] = ["p1", "p3", "m0"];

/// Checks one case's outputs against the fixture; returns the worst
/// absolute errors (IoU, low-res logits, full logits).
fn check_case(case: &str, out: &tog_sam::Prediction, f: &HashMap<String, Tensor>) -> [f64; 3] {
    let n = out.iou.len();
    let iou = assert_close(
        &format!("{case} iou"),
        &to_tensor(&out.iou, &[n]),
        &f[&format!("{case}_iou")],
        TOL,
    );
    let low = assert_close(
        &format!("{case} low-res"),
        &out.low_res,
        &f[&format!("{case}_low")],
        TOL,
    );
    let want = f.get(&format!("{case}_logits"));
    assert_eq!(want.is_some(), FULL.contains(&case), "{case}: full logits");
    let full = want.map_or(0.0, |want| {
        let (h, w) = out.size;
        let flat: Vec<f32> = out.logits.concat();
        assert_close(
            &format!("{case} logits"),
            &to_tensor(&flat, &[n, h, w]),
            want,
            TOL,
        )
        .max_abs
    });
    [iou.max_abs, low.max_abs, full]
}

#[test]
fn point_box_and_mask_prompts_match() {
    let f = fixture("net.safetensors");
    let meta = net_meta();
    let sam = tiny_sam();
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    let mut worst = [0f64; 3];
    for case in CASES {
        let m = &meta[case];
        assert!(m.is_object(), "fixture lacks case {case}");
        let multimask = m["multimask_output"].as_bool().unwrap();
        let prompt = case_prompt(m, &f);
        assert_eq!(prompt.mask_input.is_some(), case.starts_with('m'));
        let out = pred.predict(&[prompt], multimask).unwrap().remove(0);
        let e = check_case(case, &out, &f);
        let full = if FULL.contains(&case) {
            format!("{:.2e}", e[2])
        } else {
            "not stored".into()
        };
        eprintln!(
            "{case}: max |Δ| iou {:.2e}, low-res {:.2e}, logits {full}, max |ref low-res| {:.1}",
            e[0],
            e[1],
            max_abs(&f[&format!("{case}_low")])
        );
        for (w, e) in worst.iter_mut().zip(e) {
            *w = w.max(e);
        }
    }
    eprintln!(
        "all cases: max |Δ| iou {:.2e}, low-res {:.2e}, logits {:.2e}",
        worst[0], worst[1], worst[2]
    );
}

#[test]
fn mixed_mask_and_plain_prompts_in_one_batch() {
    // A batch holding prompts with and without mask inputs gives each the
    // outputs it has alone (m0 and p1 have two points each).
    let f = fixture("net.safetensors");
    let meta = net_meta();
    let sam = tiny_sam();
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    let prompts = [
        case_prompt(&meta["p1"], &f),
        case_prompt(&meta["m0"], &f),
        case_prompt(&meta["p1"], &f),
    ];
    let out = pred.predict(&prompts, false).unwrap();
    check_case("p1", &out[0], &f);
    check_case("m0", &out[1], &f);
    check_case("p1", &out[2], &f);
    // The mask input matters: without it, m0's prompt gives other logits.
    let plain = Prompt {
        mask_input: None,
        ..case_prompt(&meta["m0"], &f)
    };
    let out = pred.predict(&[plain], false).unwrap().remove(0);
    let d = (&out.low_res - &f["m0_low"]).unwrap().abs().unwrap();
    let d = d.max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(d > 0.1, "m0 without its mask input differs by only {d}");
    eprintln!("m0 without its mask input: max |Δ| {d:.2}");
}

#[test]
fn mask_input_of_wrong_size_is_an_error() {
    let f = fixture("net.safetensors");
    let sam = tiny_sam();
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    let s = sam.prompt_encoder.mask_input_size();
    assert_eq!(s, 4 * sam.config.embedding_size());
    let prompt = Prompt {
        points: vec![([10.0, 10.0], PointLabel::Foreground)],
        mask_input: Some(Tensor::zeros((s, s + 1), DType::F32, &Device::Cpu).unwrap()),
        ..Default::default()
    };
    let err = pred.predict(&[prompt], false).unwrap_err().to_string();
    assert!(err.contains("mask input"), "{err}");
}

#[test]
fn batched_points_match_generator_path() {
    let f = fixture("net.safetensors");
    let sam = tiny_sam();
    let emb = sam.embed_image(&image(&f["image"])).unwrap();
    let pts = f["batch_points"].to_vec2::<f64>().unwrap();
    let s = sam.config.encoder.img_size;
    let prompts: Vec<Prompt> = pts
        .iter()
        .map(|p| Prompt {
            points: vec![(
                tog_sam::processor::apply_coords([p[0], p[1]], emb.original_size, s),
                PointLabel::Foreground,
            )],
            bbox: None,
            mask_input: None,
        })
        .collect();
    let out = sam.predict_transformed(&emb, &prompts, true).unwrap();
    let iou: Vec<f32> = out.iter().flat_map(|o| o.iou.clone()).collect();
    assert_close(
        "batch iou",
        &to_tensor(&iou, &[pts.len(), 3]),
        &f["batch_iou"],
        TOL,
    );
    // The fixture keeps one plane per prompt: output i % 3 of prompt i.
    let low = Tensor::stack(
        &out.iter()
            .enumerate()
            .map(|(i, o)| o.low_res.get(i % 3).unwrap())
            .collect::<Vec<_>>(),
        0,
    )
    .unwrap();
    let r = assert_close("batch low-res", &low, &f["batch_low"], TOL);
    eprintln!("{r}");
    let stab: Vec<f32> = out
        .iter()
        .flat_map(|o| {
            o.logits.iter().map(|l| {
                let hi = l.iter().filter(|&&v| v > 1.0).count() as f32;
                let lo = l.iter().filter(|&&v| v > -1.0).count() as f32;
                hi / lo
            })
        })
        .collect();
    let r = assert_close(
        "batch stability",
        &to_tensor(&stab, &[pts.len(), 3]),
        &f["batch_stability"],
        TOL,
    );
    eprintln!("{r}");
}

#[test]
fn transformers_checkpoint_loads_through_rename_map() {
    use candle_nn::VarBuilder;
    let f = fixture("net.safetensors");
    let w = fixture("tiny_sam_hf.safetensors");
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)
        .rename_f(tog_weights::sam_rename::meta_to_transformers);
    let sam = tog_sam::Sam::new(&common::tiny_config(), vb).unwrap();
    let emb = sam.embed_image(&image(&f["image"])).unwrap();
    for (what, want) in [
        ("embedding vs transformers", "hf_embedding"),
        ("embedding vs segment-anything", "embedding"),
    ] {
        let r = assert_close(what, &emb.embedding, &f[want], TOL);
        eprintln!("{r}");
    }
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    let meta = net_meta();
    for case in ["p0", "m0"] {
        let m = &meta[case];
        let multimask = m["multimask_output"].as_bool().unwrap();
        let out = pred
            .predict(&[case_prompt(m, &f)], multimask)
            .unwrap()
            .remove(0);
        let e = check_case(case, &out, &f);
        eprintln!(
            "{case} via transformers names: max |Δ| iou {:.2e}, low-res {:.2e}, logits {:.2e}",
            e[0], e[1], e[2]
        );
    }
}
