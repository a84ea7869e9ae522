//! Network parity with segment-anything on the tiny trained SAM of
//! tools/parity/sam.py: preprocessing, image embedding, decoder outputs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use candle_core::{Device, Tensor};
use common::{fixture, image, tiny_sam};
use tog_nn::testing::{assert_close, Tolerance};
use tog_sam::processor::{prepare, resize_bilinear_rgb8};
use tog_sam::{PointLabel, Prompt, SamPredictor};

const TOL: Tolerance = Tolerance::abs(1e-4);

/// Mask logits of the trained fixture reach |500| (one f32 ulp there is 3e-5)
/// and every logit is a dot product whose terms are that large and cancel, so
/// the f32 error scales with the largest magnitude `M` of the reference:
/// `1e-4 + 2e-6 · M` (observed: 3.4e-4 with M ≈ 600).
fn logits_tol(reference: &Tensor) -> Tolerance {
    let m = reference
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    Tolerance::abs(1e-4 + 2e-6 * f64::from(m))
}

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

#[test]
fn point_and_box_prompts_match() {
    let f = fixture("net.safetensors");
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tog_nn::testing::fixture_path(
            env!("CARGO_MANIFEST_DIR"),
            "sam/amg.json",
        ))
        .unwrap(),
    )
    .unwrap();
    let sam = tiny_sam();
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    for case in ["p0", "p1", "p2", "p3"] {
        let m = &meta["net_prompts"][case];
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
        let multimask = m["multimask_output"].as_bool().unwrap();
        let out = pred.predict(&[prompt], multimask).unwrap().remove(0);
        let n = out.iou.len();
        assert_close(
            &format!("{case} iou"),
            &to_tensor(&out.iou, &[n]),
            &f[&format!("{case}_iou")],
            TOL,
        );
        assert_close(
            &format!("{case} low-res"),
            &out.low_res,
            &f[&format!("{case}_low")],
            logits_tol(&f[&format!("{case}_low")]),
        );
        let (h, w) = out.size;
        let flat: Vec<f32> = out.logits.concat();
        assert_close(
            &format!("{case} logits"),
            &to_tensor(&flat, &[n, h, w]),
            &f[&format!("{case}_logits")],
            logits_tol(&f[&format!("{case}_logits")]),
        );
    }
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
    let low = Tensor::stack(
        &out.iter().map(|o| o.low_res.clone()).collect::<Vec<_>>(),
        0,
    )
    .unwrap();
    assert_close(
        "batch low-res",
        &low,
        &f["batch_low"],
        logits_tol(&f["batch_low"]),
    );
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
    assert_close(
        "batch stability",
        &to_tensor(&stab, &[pts.len(), 3]),
        &f["batch_stability"],
        TOL,
    );
}

#[test]
fn transformers_checkpoint_loads_through_rename_map() {
    use candle_core::DType;
    use candle_nn::VarBuilder;
    let f = fixture("net.safetensors");
    let w = fixture("tiny_sam_hf.safetensors");
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)
        .rename_f(tog_weights::sam_rename::meta_to_transformers);
    let sam = tog_sam::Sam::new(&common::tiny_config(), vb).unwrap();
    let emb = sam.embed_image(&image(&f["image"])).unwrap();
    assert_close(
        "embedding vs transformers",
        &emb.embedding,
        &f["hf_embedding"],
        TOL,
    );
    assert_close(
        "embedding vs segment-anything",
        &emb.embedding,
        &f["embedding"],
        TOL,
    );
    let prompt = Prompt {
        points: vec![([60.0, 40.0], PointLabel::Foreground)],
        bbox: None,
    };
    let mut pred = SamPredictor::new(&sam);
    pred.set_image(&image(&f["image"])).unwrap();
    let out = pred.predict(&[prompt], true).unwrap().remove(0);
    assert_close(
        "p0 iou via transformers names",
        &to_tensor(&out.iou, &[3]),
        &f["p0_iou"],
        TOL,
    );
    assert_close(
        "p0 low-res via transformers names",
        &out.low_res,
        &f["p0_low"],
        logits_tol(&f["p0_low"]),
    );
}
