//! Benchmark driver for tools/bench/sam_vs_torch.sh (not a test).
//!
//! `cargo run --release -p tog-sam --example bench -- WEIGHTS.safetensors MODE`
//! with MODE one of `encoder`, `decoder`, `amgN`, `amgallN` (N points per side), or
//! `decN`, `decallN` (the generator on a saved embedding: `... WEIGHTS MODE EMB.safetensors`),
//! or `decparity` (`... WEIGHTS decparity EMB OUT`: 64 prompts' outputs for
//! tools/bench/sam_decoder_parity.sh); prints one JSON line.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::time::Instant;
use tog_sam::processor::apply_coords;
use tog_sam::{AmgConfig, PointLabel, Prompt, RgbImage, Sam, SamAutomaticMaskGenerator, SamConfig};

/// The synthetic 640×480 test image both sides build.
fn test_image() -> RgbImage {
    let (w, h) = (640usize, 480usize);
    let mut d = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            d.extend_from_slice(&[
                ((x * 7 + y * 3) % 256) as u8,
                ((x * y) % 256) as u8,
                (((x ^ y) * 5) % 256) as u8,
            ]);
        }
    }
    RgbImage::new(w, h, d).unwrap()
}

/// The 64 single-point prompts of the `decoder` modes (an 8 × 8 grid on 640 × 480).
fn grid_prompts() -> Vec<Prompt> {
    (0..64)
        .map(|i| {
            let p = [(i % 8) as f64 * 80.0 + 40.0, (i / 8) as f64 * 60.0 + 30.0];
            Prompt {
                points: vec![(apply_coords(p, (480, 640), 1024), PointLabel::Foreground)],
                ..Default::default()
            }
        })
        .collect()
}

/// `{prefix}N`: the generator's defaults at N points per side;
/// `{prefix}allN`: also pred_iou_thresh 0 (no prompt can skip the upscaling).
fn amg_config(mode: &str, prefix: &str) -> AmgConfig {
    let rest = &mode[prefix.len()..];
    let (all, n) = match rest.strip_prefix("all") {
        Some(n) => (true, n),
        None => (false, rest),
    };
    AmgConfig {
        points_per_side: Some(n.parse().unwrap()),
        pred_iou_thresh: if all { 0.0 } else { 0.88 },
        ..AmgConfig::default()
    }
}

fn main() {
    // As the `tog` binary does; TOG_BENCH_DEFAULT_MALLOC=1 keeps glibc's defaults.
    if std::env::var_os("TOG_BENCH_DEFAULT_MALLOC").is_none() {
        tog_nn::alloc::reuse_freed_memory();
    }
    let args: Vec<String> = std::env::args().collect();
    let (path, mode) = (&args[1], args[2].as_str());
    let vb =
        unsafe { VarBuilder::from_mmaped_safetensors(&[path], DType::F32, &Device::Cpu).unwrap() };
    let sam = Sam::new(&SamConfig::vit_l(), vb).unwrap();
    let img = test_image();
    match mode {
        "encoder" => {
            let x = Tensor::zeros((1, 3, 1024, 1024), DType::F32, &Device::Cpu).unwrap();
            let x = (x + 0.5).unwrap();
            let t = Instant::now();
            let e = sam.image_encoder.forward(&x).unwrap();
            println!(
                "{{\"mode\":\"encoder\",\"seconds\":{:.3},\"shape\":{:?}}}",
                t.elapsed().as_secs_f64(),
                e.dims()
            );
        }
        "decparity" => {
            // Full-size decoder parity: 64 point prompts on the saved
            // embedding (argument 3), outputs written to argument 4.
            let t = candle_core::safetensors::load(&args[3], &Device::Cpu).unwrap();
            let emb = sam
                .embedding_from_tensor(t["embedding"].clone(), (480, 640), (768, 1024))
                .unwrap();
            let out = sam
                .predict_transformed(&emb, &grid_prompts(), true)
                .unwrap();
            let low: Vec<Tensor> = out.iter().map(|p| p.low_res.clone()).collect();
            let iou: Vec<f32> = out.iter().flat_map(|p| p.iou.clone()).collect();
            let map = std::collections::HashMap::from([
                ("low".to_string(), Tensor::stack(&low, 0).unwrap()),
                (
                    "iou".to_string(),
                    Tensor::from_vec(iou, (out.len(), 3), &Device::Cpu).unwrap(),
                ),
            ]);
            candle_core::safetensors::save(&map, &args[4]).unwrap();
            println!("{{\"mode\":\"decparity\",\"saved\":{:?}}}", args[4]);
        }
        "decoder" => {
            let emb = sam.embed_image(&img).unwrap();
            let prompts = grid_prompts();
            let t = Instant::now();
            let out = sam.predict_transformed(&emb, &prompts, true).unwrap();
            println!(
                "{{\"mode\":\"decoder\",\"seconds\":{:.3},\"prompts\":{}}}",
                t.elapsed().as_secs_f64(),
                out.len()
            );
        }
        m if m.starts_with("dec") => {
            // `decN` / `decallN`: the generator on the embedding saved by the
            // reference side's `embed` mode (path in argument 3): decoding only.
            let cfg = amg_config(m, "dec");
            let t = candle_core::safetensors::load(&args[3], &Device::Cpu).unwrap();
            let emb = sam
                .embedding_from_tensor(t["embedding"].clone(), (480, 640), (768, 1024))
                .unwrap();
            let gen = SamAutomaticMaskGenerator::new(&sam, cfg).unwrap();
            let t = Instant::now();
            let masks = gen.generate_from_embedding(&emb).unwrap();
            println!(
                "{{\"mode\":\"{m}\",\"decode_seconds\":{:.3},\"masks\":{}}}",
                t.elapsed().as_secs_f64(),
                masks.len()
            );
        }
        m if m.starts_with("amg") => {
            let cfg = amg_config(m, "amg");
            let gen = SamAutomaticMaskGenerator::new(&sam, cfg).unwrap();
            let (masks, st) = gen.generate_with_stats(&img).unwrap();
            println!(
                "{{\"mode\":\"{m}\",\"seconds\":{:.3},\"encoder_seconds\":{:.3},\"decode_seconds\":{:.3},\"masks\":{}}}",
                st.total_seconds,
                st.encoder_seconds,
                st.total_seconds - st.encoder_seconds,
                masks.len()
            );
        }
        other => panic!("unknown mode {other}"),
    }
}
