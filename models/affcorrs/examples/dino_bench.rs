//! Times full-size DINO ViT-S/8 (random weights) on the CPU as AffCorrs runs
//! it: a 256×341 image at stride 4 (63×84 grid, 5,293 tokens), keys and the
//! CLS attention row of block 11; plus the stock 224² stride-8 forward.
//! Compare with `tools/parity/dino.py --bench` at the same thread count.
//! Prints one JSON line per case. Threads: rayon's pool (`RAYON_NUM_THREADS`).

use candle_core::{Device, Tensor};
use std::time::Instant;
use tog_affcorrs::dino::{AttentionProbs, BlockTap, Dino, DinoConfig};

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
    t.sort_by(f64::total_cmp);
    Ok((t[t.len() / 2], t[0]))
}

/// Peak resident set size so far, MiB (Linux; 0 elsewhere).
fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

fn main() -> candle_core::Result<()> {
    tog_nn::alloc::reuse_freed_memory();
    let vb = tog_nn::testing::RandomWeights::var_builder();
    let dino = Dino::new(&DinoConfig::vit_small_patch8(), vb)?;
    let threads = rayon::current_num_threads();
    let runs: usize = std::env::var("BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let x = Tensor::randn(0f32, 1.0, (1, 3, 256, 341), &Device::Cpu)?;
    let tap = [BlockTap::new(11).key().attention(AttentionProbs::ClsRow)];
    let (med, min) = time(runs, || dino.forward_taps(&x, 4, &tap).map(|_| ()))?;
    println!(
        "{{\"impl\":\"tog\",\"case\":\"affcorrs_256x341_s4_key_cls\",\"threads\":{threads},\"median_s\":{med:.4},\"min_s\":{min:.4},\"peak_rss_mib\":{:.0}}}",
        peak_rss_mib()
    );
    let x = Tensor::randn(0f32, 1.0, (1, 3, 224, 224), &Device::Cpu)?;
    let (med, min) = time(runs, || dino.forward_features(&x, 8).map(|_| ()))?;
    println!(
        "{{\"impl\":\"tog\",\"case\":\"features_224_s8\",\"threads\":{threads},\"median_s\":{med:.4},\"min_s\":{min:.4}}}"
    );
    Ok(())
}
