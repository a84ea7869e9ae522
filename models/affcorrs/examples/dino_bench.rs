//! Benchmark server for tools/bench/dino_vs_timm.py (not a test): full-size
//! DINO ViT-S/8 answering one command per stdin line, so the driver can
//! alternate ours and timm's runs pair by pair on the same machine state.
//!
//! Usage: `dino_bench [WEIGHTS.safetensors INPUTS.safetensors]`. With the two
//! files (the driver writes them: timm's randomly initialised state dict and
//! its input images) both sides run the same weights on the same pixels, so
//! `dump` can show the outputs agree; without them the weights and inputs are
//! random.
//!
//! Commands: `info`; `s8_224` (`forward_features` of 1×3×224×224 at stride 8,
//! the model's own), `s4_256x344` (the same at stride 4 on 256×344, the
//! AffCorrs regime: 63×85 grid, 5,356 tokens), `affcorrs_key_cls` (what
//! AffCorrs taps: block 11's keys and CLS attention row, 256×344, stride 4)
//! → one timed run, `{"case", "s"}`; `dump CASE PATH` → the case's output
//! written to PATH as safetensors (`out`); `mem` → peak RSS so far.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use tog_affcorrs::dino::{AttentionProbs, BlockTap, Dino, DinoConfig};

type BoxResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> BoxResult<()> {
    tog_nn::alloc::reuse_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cfg = DinoConfig::vit_small_patch8();
    let (dino, inputs) = match args.as_slice() {
        [weights, inputs] => {
            let w = candle_core::safetensors::load(weights, &Device::Cpu)?;
            let vb = candle_nn::VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
            (
                Dino::new(&cfg, vb)?,
                candle_core::safetensors::load(inputs, &Device::Cpu)?,
            )
        }
        [] => {
            let vb = tog_testkit::RandomWeights::var_builder();
            let mut inputs = HashMap::new();
            inputs.insert(
                "x224".to_string(),
                Tensor::randn(0f32, 1.0, (1, 3, 224, 224), &Device::Cpu)?,
            );
            inputs.insert(
                "x344".to_string(),
                Tensor::randn(0f32, 1.0, (1, 3, 256, 344), &Device::Cpu)?,
            );
            (Dino::new(&cfg, vb)?, inputs)
        }
        _ => return Err("usage: dino_bench [WEIGHTS.safetensors INPUTS.safetensors]".into()),
    };
    let input = |name: &str| -> BoxResult<&Tensor> {
        inputs
            .get(name)
            .ok_or_else(|| format!("inputs file has no tensor {name:?}").into())
    };
    let run = |case: &str| -> BoxResult<Tensor> {
        Ok(match case {
            "s8_224" => dino.forward_features(input("x224")?, 8)?,
            "s4_256x344" => dino.forward_features(input("x344")?, 4)?,
            "affcorrs_key_cls" => {
                let tap = [BlockTap::new(11).key().attention(AttentionProbs::ClsRow)];
                let f = dino.forward_taps(input("x344")?, 4, &tap)?;
                let b = f.block(11).ok_or("no block-11 features")?;
                b.key.clone().ok_or("no keys")?
            }
            other => return Err(format!("unknown case {other:?}").into()),
        })
    };
    tog_testkit::bench_server(",\"model\":\"vit_small_patch8\"", |line| {
        if let Some(rest) = line.strip_prefix("dump ") {
            let (case, path) = rest.split_once(' ').ok_or("usage: dump CASE PATH")?;
            let out = run(case)?;
            candle_core::safetensors::save(&HashMap::from([("out", out)]), path)?;
            return Ok(format!("{{\"case\":\"{case}\",\"dumped\":\"{path}\"}}"));
        }
        let t = Instant::now();
        std::hint::black_box(run(line)?);
        Ok(format!(
            "{{\"case\":\"{line}\",\"s\":{:.6}}}",
            t.elapsed().as_secs_f64()
        ))
    })
}
