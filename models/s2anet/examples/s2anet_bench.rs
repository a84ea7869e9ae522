//! Benchmark server for tools/bench/s2anet_vs_torch.py (not a test): the
//! full-size S²A-Net R50-FPN le135 with the random weights the driver wrote
//! (the same tensors the torch reference runs), answering one command per
//! stdin line so the driver can alternate ours and torch's runs pair by pair.
//!
//! Usage: `s2anet_bench WEIGHTS.safetensors CONFIG.json IMAGE.png`.
//! Commands: `info`; `features` (backbone + FPN), `heads` (FAM, AlignConv,
//! ODM on cached features), `post` (post-processing on cached head
//! outputs), `whole` (image → detections, preprocessing included) → one
//! timed run `{"case", "s", "detections"}`; `mem` → peak RSS so far.

use std::time::Instant;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use tog_s2anet::{postprocess, processor, Detector, S2ANet, S2ANetConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tog_nn::alloc::reuse_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let [_, weights, config, image] = args.as_slice() else {
        return Err("usage: s2anet_bench WEIGHTS.safetensors CONFIG.json IMAGE.png".into());
    };
    let cfg = S2ANetConfig::from_json_file(config)?;
    // SAFETY: the weights file is written once by the driver and not modified while mapped.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[weights], DType::F32, &Device::Cpu)? };
    let detector = Detector::new(S2ANet::new(&cfg, vb)?);
    let net = detector.net();
    let image = image::open(image)?.to_rgb8();
    let prepared = processor::prepare(&image, cfg.test_scale, cfg.pad_divisor)?;
    let feats = net.features(&prepared.input)?;
    let levels = net.heads(&feats, false)?;
    let info = format!(
        ",\"input\":[{},{}]",
        prepared.input.height, prepared.input.width
    );
    tog_testkit::bench_server(&info, |case| {
        let t = Instant::now();
        let n = match case {
            "features" => std::hint::black_box(net.features(&prepared.input)?).len(),
            "heads" => std::hint::black_box(net.heads(&feats, false)?).len(),
            "post" => postprocess::detect(&levels, prepared.geometry, &cfg)
                .detections
                .len(),
            "whole" => detector.detect(&image)?.detections.len(),
            other => return Err(format!("unknown case {other:?}").into()),
        };
        Ok(format!(
            "{{\"case\":\"{case}\",\"s\":{:.6},\"detections\":{n}}}",
            t.elapsed().as_secs_f64()
        ))
    })
}
