//! Times full-size CLIP ViT-B/32 (random weights) on the CPU; used by
//! `tools/bench/clip_vs_torch.sh`. Prints one JSON line per case with the
//! median seconds. Threads: rayon's pool (`RAYON_NUM_THREADS`).

use candle_core::{Device, Tensor};
use std::time::Instant;
use tog_clip::{ClipConfig, ClipModel};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (median, min) seconds of `runs` calls after one warm-up call.
fn time(
    runs: usize,
    mut f: impl FnMut() -> candle_core::Result<()>,
) -> candle_core::Result<(f64, f64)> {
    f()?;
    let mut t = Vec::new();
    for _ in 0..runs {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64());
    }
    let min = t.iter().copied().fold(f64::INFINITY, f64::min);
    Ok((median(t), min))
}

fn report(case: &str, threads: usize, (median, min): (f64, f64)) {
    println!(
        "{{\"impl\":\"tog\",\"case\":\"{case}\",\"threads\":{threads},\"median_s\":{median:.5},\"min_s\":{min:.5}}}"
    );
}

fn main() -> candle_core::Result<()> {
    let cfg = ClipConfig::vit_base_patch32();
    let vb = tog_nn::testing::RandomWeights::var_builder();
    let model = ClipModel::new(&cfg, vb)?;
    let threads = rayon::current_num_threads();
    let runs: usize = std::env::var("BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    // BENCH_CASE=image_b1 (etc.) runs one case only (for profiling).
    let only = std::env::var("BENCH_CASE").ok();
    let wanted = |c: &str| only.as_deref().is_none_or(|o| o == c);
    for batch in [1usize, 32] {
        if !wanted(&format!("image_b{batch}")) {
            continue;
        }
        let px = Tensor::randn(0f32, 1.0, (batch, 3, 224, 224), &Device::Cpu)?;
        let r = if batch == 1 {
            runs
        } else {
            runs.div_ceil(3).max(3)
        };
        let t = time(r, || model.get_image_features(&px).map(|_| ()))?;
        report(&format!("image_b{batch}"), threads, t);
    }
    for len in [77usize, 8] {
        if !wanted(&format!("text_b1_len{len}")) {
            continue;
        }
        // <|startoftext|> tokens… <|endoftext|>: the EOS is the last token, so all `len` positions count.
        let mut ids: Vec<u32> = (0..len as u32).map(|i| 320 + i * 7).collect();
        ids[0] = 49406;
        ids[len - 1] = 49407;
        let t = time(runs, || {
            model.text_features_from_ids(&ids, 1, len).map(|_| ())
        })?;
        report(&format!("text_b1_len{len}"), threads, t);
    }
    Ok(())
}
