//! Benchmark server for tools/bench/maskrcnn_vs_torch.py (not a test): a
//! full-size `maskrcnn_resnet50_fpn` loaded from the safetensors the driver
//! saved from torchvision's own randomly initialised model (so both sides
//! run the same weights and find the same detections), answering one
//! command per stdin line so the driver can alternate ours and torchvision's
//! runs pair by pair.
//!
//! Usage: `maskrcnn_bench WEIGHTS.safetensors` then commands on stdin:
//! `info` → SIMD path and threads; `run IMAGE.png` → one timed detection,
//! `{"whole", "transform", "backbone", "rpn", "box_head", "mask_head",
//! "postprocess", "detections"}` in seconds; `mem` → peak RSS so far; `quit`.

use std::time::Instant;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use tog_maskrcnn::{MaskRcnn, MaskRcnnConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tog_nn::alloc::reuse_freed_memory();
    let weights = std::env::args()
        .nth(1)
        .ok_or("usage: maskrcnn_bench WEIGHTS.safetensors")?;
    let tensors = candle_core::safetensors::load(&weights, &Device::Cpu)?;
    let k = tensors
        .get("roi_heads.box_predictor.cls_score.weight")
        .ok_or("not a Mask R-CNN state dict")?
        .dim(0)?;
    let net = MaskRcnn::new(
        &MaskRcnnConfig::resnet50_fpn(k),
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )?;
    tog_testkit::bench_server("", |cmd| {
        let Some(path) = cmd.strip_prefix("run ") else {
            return Err(format!("unknown command {cmd:?}").into());
        };
        let img = image::open(path.trim())?.to_rgb8();
        let t = Instant::now();
        let o = net.detect(&img)?;
        let whole = t.elapsed().as_secs_f64();
        let s = o.times;
        Ok(format!(
            "{{\"whole\":{whole:.6},\"transform\":{:.6},\"backbone\":{:.6},\"rpn\":{:.6},\"box_head\":{:.6},\"mask_head\":{:.6},\"postprocess\":{:.6},\"detections\":{}}}",
            s.transform.as_secs_f64(),
            s.backbone.as_secs_f64(),
            s.rpn.as_secs_f64(),
            s.box_head.as_secs_f64(),
            s.mask_head.as_secs_f64(),
            s.postprocess.as_secs_f64(),
            o.detections.len()
        ))
    })
}
