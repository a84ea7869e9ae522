//! Benchmark server for `tools/bench/clip_vs_torch.sh` (not a test): full-size
//! CLIP ViT-B/32 with random weights (speed does not depend on the values)
//! answering one command per stdin line, so the driver can alternate ours
//! and PyTorch's runs pair by pair on the same machine state. Threads:
//! rayon's pool (`RAYON_NUM_THREADS`).
//!
//! Commands: `info` → SIMD path and threads; `image_b1`, `image_b32` (image
//! features of N×3×224×224), `text_b1_len77`, `text_b1_len8` (text features
//! of one sequence of that length) → one timed run, `{"case", "s"}`;
//! `quit`. Each output is one JSON line.

use std::time::Instant;

use candle_core::{Device, Tensor};
use tog_clip::{ClipConfig, ClipModel};

/// `<|startoftext|>` tokens… `<|endoftext|>`: the EOS is the last token, so
/// all `len` positions count.
fn token_ids(len: usize) -> Vec<u32> {
    let mut ids: Vec<u32> = (0..len as u32).map(|i| 320 + i * 7).collect();
    if let Some(first) = ids.first_mut() {
        *first = 49406;
    }
    if let Some(last) = ids.last_mut() {
        *last = 49407;
    }
    ids
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // As the `tog` binary does.
    tog_nn::alloc::reuse_freed_memory();
    let cfg = ClipConfig::vit_base_patch32();
    let vb = tog_testkit::RandomWeights::var_builder();
    let model = ClipModel::new(&cfg, vb)?;
    let px1 = Tensor::randn(0f32, 1.0, (1, 3, 224, 224), &Device::Cpu)?;
    let px32 = Tensor::randn(0f32, 1.0, (32, 3, 224, 224), &Device::Cpu)?;
    let (ids77, ids8) = (token_ids(77), token_ids(8));
    tog_testkit::bench_server("", |case| {
        let t = Instant::now();
        match case {
            "image_b1" => drop(std::hint::black_box(model.get_image_features(&px1)?)),
            "image_b32" => drop(std::hint::black_box(model.get_image_features(&px32)?)),
            "text_b1_len77" => drop(std::hint::black_box(
                model.text_features_from_ids(&ids77, 1, 77)?,
            )),
            "text_b1_len8" => drop(std::hint::black_box(
                model.text_features_from_ids(&ids8, 1, 8)?,
            )),
            _ => return Err(format!("unknown case {case:?}").into()),
        }
        Ok(format!(
            "{{\"case\":\"{case}\",\"s\":{:.6}}}",
            t.elapsed().as_secs_f64()
        ))
    })
}
