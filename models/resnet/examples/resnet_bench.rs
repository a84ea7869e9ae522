//! Benchmark server for tools/bench/resnet_vs_torch.py (not a test): a
//! full-size ResNet-50 with random weights (speed does not depend on the
//! values) answering one command per stdin line, so the driver can alternate
//! ours and PyTorch's runs pair by pair on the same machine state.
//!
//! Commands: `info` → SIMD path and threads; `b1_224`, `b1_256`, `b16_256`
//! (pooled embeddings of N×3×S×S) and `pyramid_800x1088` (C2..C5 of one
//! 800×1088 image) → one timed run, `{"case", "s"}`; `mem` → peak RSS so far.
//! Each output is one JSON line.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use tog_nn::conv::FeatureMap;
use tog_resnet::{ResNet, ResNetConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tog_nn::alloc::reuse_freed_memory();
    let vb = tog_testkit::RandomWeights::var_builder();
    let net = ResNet::new(&ResNetConfig::resnet50(), vb)?;
    let mut inputs: HashMap<&str, FeatureMap> = HashMap::new();
    let make = |n: usize, h: usize, w: usize| -> Result<FeatureMap, Box<dyn std::error::Error>> {
        let t = Tensor::randn(0f32, 1.0, (n, 3, h, w), &Device::Cpu)?;
        Ok(FeatureMap::from_nchw(&t)?)
    };
    inputs.insert("b1_224", make(1, 224, 224)?);
    inputs.insert("b1_256", make(1, 256, 256)?);
    inputs.insert("b16_256", make(16, 256, 256)?);
    inputs.insert("pyramid_800x1088", make(1, 800, 1088)?);
    tog_testkit::bench_server("", |case| {
        let x = inputs
            .get(case)
            .ok_or_else(|| format!("unknown case {case:?}"))?;
        let t = Instant::now();
        if case.starts_with("pyramid") {
            std::hint::black_box(net.pyramid(x)?);
        } else {
            std::hint::black_box(net.pooled(x)?);
        }
        Ok(format!(
            "{{\"case\":\"{case}\",\"s\":{:.6}}}",
            t.elapsed().as_secs_f64()
        ))
    })
}
