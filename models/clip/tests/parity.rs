//! Parity of tog-clip with transformers / PIL / torchvision, on fixtures made by
//! `tools/parity/clip.py`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::excessive_precision)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use tog_clip::{
    mask_crop_pad, ClipConfig, ClipImageProcessor, ClipModel, ClipTokenizer, ZeroShotRecognizer,
};
use tog_testkit::{assert_close, fixture_path, load_fixture, Tolerance};

fn fixture(rel: &str) -> std::path::PathBuf {
    fixture_path(&format!("clip/{rel}"))
}

fn tiny_model() -> ClipModel {
    let cfg = ClipConfig::from_json_file(fixture("tiny/config.json")).unwrap();
    let weights = load_fixture(fixture("tiny/model.safetensors"));
    ClipModel::new(
        &cfg,
        VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu),
    )
    .unwrap()
}

#[test]
fn tiny_clip_matches_transformers() {
    let model = tiny_model();
    let io = load_fixture(fixture("tiny/io.safetensors"));
    let px = &io["pixel_values"];
    let ids = &io["input_ids"];
    let r = assert_close(
        "vision pooled",
        &model.vision_pooled(px).unwrap(),
        &io["vision_pooled"],
        Tolerance::ENCODER,
    );
    eprintln!("{r}");
    assert_close(
        "text pooled",
        &model.text_pooled(ids).unwrap(),
        &io["text_pooled"],
        Tolerance::ENCODER,
    );
    let img = model.get_image_features(px).unwrap();
    let txt = model.get_text_features(ids).unwrap();
    let r = assert_close(
        "image embeds",
        &img,
        &io["image_embeds"],
        Tolerance::abs(1e-4),
    );
    eprintln!("{r}");
    let r = assert_close(
        "text embeds",
        &txt,
        &io["text_embeds"],
        Tolerance::abs(1e-4),
    );
    eprintln!("{r}");
    let logits = model.logits_per_image(&img, &txt).unwrap();
    let r = assert_close(
        "logits per image",
        &logits,
        &io["logits_per_image"],
        Tolerance::abs(1e-3),
    );
    eprintln!("{r}");
}

#[test]
fn missing_tensor_is_named() {
    let cfg = ClipConfig::from_json_file(fixture("tiny/config.json")).unwrap();
    let mut weights = load_fixture(fixture("tiny/model.safetensors"));
    weights.remove("vision_model.embeddings.class_embedding");
    let err = ClipModel::new(
        &cfg,
        VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu),
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("vision_model.embeddings.class_embedding"),
        "{err}"
    );
}

fn load_rgb(path: &std::path::Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

#[test]
fn preprocessing_matches_pil_and_torchvision() {
    let expected = load_fixture(fixture("preprocess/expected.safetensors"));
    let proc = ClipImageProcessor::default();
    assert_eq!(expected.len(), 4);
    let mut names: Vec<_> = expected.keys().cloned().collect();
    names.sort();
    for name in names {
        let img = load_rgb(&fixture(&format!("preprocess/{name}.png")));
        let ours = proc.resize_and_crop(&img).unwrap();
        let want = expected[&name]
            .to_dtype(DType::U8)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<u8>()
            .unwrap();
        assert_eq!(want.len(), ours.as_raw().len(), "{name}");
        let diffs: Vec<u32> = ours
            .as_raw()
            .iter()
            .zip(&want)
            .map(|(a, b)| u32::from(a.abs_diff(*b)))
            .collect();
        let max = diffs.iter().max().copied().unwrap_or(0);
        let mean = diffs.iter().sum::<u32>() as f64 / diffs.len() as f64;
        eprintln!(
            "{name} {}x{}: max |Δ| {max}/255, mean |Δ| {mean:.5}/255",
            img.width(),
            img.height()
        );
        assert!(max <= 2, "{name}: max pixel difference {max}/255");
    }
}

#[test]
fn normalization_is_the_openai_formula() {
    let proc = ClipImageProcessor::new(2);
    let img =
        image::RgbImage::from_raw(2, 2, vec![0, 128, 255, 10, 20, 30, 40, 50, 60, 70, 80, 90])
            .unwrap();
    let mut out = Vec::new();
    proc.normalize_into(&img, &mut out);
    assert_eq!(out.len(), 12);
    let want_r0 = (0.0 / 255.0 - 0.48145466f32) / 0.26862954;
    let want_b0 = (255.0 / 255.0 - 0.40821073f32) / 0.27577711;
    assert!((out[0] - want_r0).abs() < 1e-6 && (out[8] - want_b0).abs() < 1e-6);
    assert!((out[4 + 1] - (20.0 / 255.0 - 0.4578275f32) / 0.26130258).abs() < 1e-6);
}

#[test]
fn tokenizer_matches_transformers_on_the_real_vocabulary() {
    let tok = ClipTokenizer::from_file(fixture("tokenizer/tokenizer.json")).unwrap();
    let cases: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("tokenizer/cases.json")).unwrap())
            .unwrap();
    let cases = cases["cases"].as_array().unwrap();
    assert!(cases.len() >= 200);
    let mut truncated = 0;
    for c in cases {
        let text = c["text"].as_str().unwrap();
        let want: Vec<u32> = c["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        let got = tok.encode(text).unwrap();
        assert_eq!(got, want, "{text:?}");
        if got.len() == 77 {
            truncated += 1;
            assert_eq!(got.last(), Some(&49407));
        }
    }
    assert!(truncated >= 3);
    let (ids, seq) = tok.encode_batch(&["a mug", "a long red hammer"]).unwrap();
    assert_eq!(ids.len(), 2 * seq);
    assert_eq!(ids[seq - 1], tok.pad_id());
}

#[test]
fn recognizer_matches_the_reference_pipeline() {
    let model = tiny_model();
    let tok = ClipTokenizer::from_file(fixture("tiny/tokenizer.json")).unwrap();
    let expected = load_fixture(fixture("recognizer/expected.safetensors"));
    let scene = load_rgb(&fixture("recognizer/scene.png"));
    let description = std::fs::read_to_string(fixture("recognizer/description.txt")).unwrap();
    let masks = expected["masks"]
        .to_dtype(DType::U8)
        .unwrap()
        .to_vec3::<u8>()
        .unwrap();
    let boxes = expected["boxes"].to_vec2::<f32>().unwrap();
    let rec = ZeroShotRecognizer::new(model, tok);
    let flat: Vec<Vec<bool>> = masks
        .iter()
        .map(|m| m.iter().flatten().map(|&v| v != 0).collect())
        .collect();
    let crops: Vec<image::RgbImage> = flat
        .iter()
        .zip(&boxes)
        .map(|(m, b)| {
            mask_crop_pad(
                &scene,
                m,
                [b[0] as i64, b[1] as i64, b[2] as i64, b[3] as i64],
                256,
            )
            .unwrap()
        })
        .collect();
    // the preprocessed crops are the reference's
    let size = rec.model().config().vision_config.image_size;
    let px = ClipImageProcessor::new(size).preprocess(&crops).unwrap();
    assert_close(
        "recognizer pixel values",
        &px,
        &expected["pixel_values"],
        Tolerance::abs(1e-5),
    );
    let s = rec.score(&crops, &description).unwrap();
    let got = Tensor::new(s.scores.as_slice(), &Device::Cpu).unwrap();
    let r = assert_close(
        "zero-shot scores",
        &got,
        &expected["scores"],
        Tolerance::abs(1e-4),
    );
    eprintln!("{r}");
    let want = expected["scores"].to_vec1::<f32>().unwrap();
    let want_best = want
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i);
    assert_eq!(s.best, want_best);
    // the same through score_segments, and the text features are cached once
    let segs: Vec<(&[bool], [i64; 4])> = flat
        .iter()
        .zip(&boxes)
        .map(|(m, b)| {
            (
                m.as_slice(),
                [b[0] as i64, b[1] as i64, b[2] as i64, b[3] as i64],
            )
        })
        .collect();
    assert_eq!(rec.score_segments(&scene, &segs, &description).unwrap(), s);
    assert_eq!(rec.cached_descriptions(), 1);
}

#[test]
fn mask_crop_pad_puts_the_odd_pixel_left_and_top() {
    let img = image::RgbImage::from_fn(5, 4, |x, y| {
        image::Rgb([x as u8 * 10 + 1, y as u8 * 10 + 1, 7])
    });
    let mut mask = vec![true; 20];
    mask[5 + 2] = false; // pixel (2, 1)
                         // crop x 1..4, y 0..3 → 3x3, padded to 6: left = top = 2 (1.5 rounded up on the left/top)
    let out = mask_crop_pad(&img, &mask, [1, 0, 4, 3], 6).unwrap();
    assert_eq!(out.get_pixel(2, 2), img.get_pixel(1, 0));
    assert_eq!(out.get_pixel(4, 4), img.get_pixel(3, 2));
    assert_eq!(out.get_pixel(3, 3).0, [0, 0, 0]); // masked out
    assert_eq!(out.get_pixel(1, 1).0, [0, 0, 0]); // padding
    assert_eq!(out.get_pixel(5, 5).0, [0, 0, 0]);
    // larger than the square: centre-cropped with the same rule (left = floor(-3/2)+1 = -1)
    let big = mask_crop_pad(&img, &[true; 20], [0, 0, 5, 4], 2).unwrap();
    assert_eq!(big.get_pixel(0, 0), img.get_pixel(1, 1));
    assert!(mask_crop_pad(&img, &mask, [3, 3, 3, 4], 6).is_err());
    assert!(mask_crop_pad(&img, &mask[..19], [0, 0, 1, 1], 6).is_err());
}

/// The parity taps come from the normal forward's code: their pooled outputs,
/// projections and logits are the normal forward's, and transformers'.
#[test]
fn parity_taps_agree_with_the_forward_and_transformers() {
    let model = tiny_model();
    let io = load_fixture(fixture("tiny/io.safetensors"));
    let px = &io["pixel_values"];
    let ids_t = &io["input_ids"];
    let (b, l) = ids_t.dims2().unwrap();
    let ids: Vec<u32> = ids_t
        .flatten_all()
        .unwrap()
        .to_vec1::<i64>()
        .unwrap()
        .into_iter()
        .map(|v| v as u32)
        .collect();
    let mut taps = tog_nn::taps::Taps::new();
    let txt = model.text_features_taps(&ids, b, l, &mut taps).unwrap();
    let img = model.image_features_taps(px, &mut taps).unwrap();
    let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "text.embeddings",
            "text.layers.0",
            "text.layers.1",
            "text.last_hidden_state",
            "text.pooled",
            "text.embeds",
            "image.embeddings",
            "image.pre_layrnorm",
            "image.layers.0",
            "image.layers.1",
            "image.pooled",
            "image.embeds",
        ]
    );
    // every token is kept: [batch, 77, width]
    assert_eq!(taps.get("text.layers.1").unwrap().shape, vec![b, l, 32]);
    let pooled = taps.get("text.pooled").unwrap();
    assert_eq!(
        pooled.data,
        model
            .text_pooled(ids_t)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    );
    let as_tensor = |name: &str| {
        let t = taps.get(name).unwrap();
        Tensor::from_vec(t.data.clone(), t.shape.clone(), &Device::Cpu).unwrap()
    };
    assert_close(
        "text pooled tap",
        &as_tensor("text.pooled"),
        &io["text_pooled"],
        Tolerance::ENCODER,
    );
    assert_close(
        "vision pooled tap",
        &as_tensor("image.pooled"),
        &io["vision_pooled"],
        Tolerance::ENCODER,
    );
    assert_close(
        "text embeds",
        &txt,
        &io["text_embeds"],
        Tolerance::abs(1e-4),
    );
    assert_close(
        "image embeds",
        &img,
        &io["image_embeds"],
        Tolerance::abs(1e-4),
    );
    assert_eq!(
        img.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        model
            .get_image_features(px)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    );
    // the pooled row is the last hidden state at the end-of-text token
    let last = taps.get("text.last_hidden_state").unwrap();
    let p0 = model.text_model().pooled_position(&ids[..l]).unwrap();
    assert_eq!(&last.data[p0 * 32..(p0 + 1) * 32], &pooled.data[..32]);
}
