//! Benchmark server for tools/bench/sam_vs_torch.py (not a test): SAM with
//! the random weights the reference side made, answering one command per
//! stdin line (`tog_testkit::bench_server`), so the driver can alternate
//! ours and segment-anything's runs pair by pair on the same machine state.
//!
//! `cargo run --release -p tog-sam --example sam_bench -- MODEL WEIGHTS.safetensors [EMB.safetensors]`
//! with MODEL `vit_b`, `vit_l` or `vit_h`. Commands, each one timed run and
//! one JSON line:
//! - `encoder`: the image encoder on a 1×3×1024×1024 input;
//! - `decoder`: 64 single-point prompts (an 8 × 8 grid) on the test image's
//!   embedding (computed once, untimed, by the first `decoder`);
//! - `amgN` / `amgallN`: the automatic mask generator on the test image at
//!   N points per side (`all`: pred_iou_thresh 0, so no prompt can skip the
//!   upscaling), encoder included, with its encoder / decode split;
//! - `decN` / `decallN`: the generator on the embedding in EMB (saved by the
//!   reference side's `embed`): decoding only;
//! - `decparity OUT`: the 64 prompts' outputs on EMB, written to OUT (for
//!   tools/bench/sam_decoder_parity.sh).
//!
//! `info`, `mem` and `quit` as in every bench server. Ours runs as the `tog`
//! binary does, with `tog_nn::alloc::reuse_freed_memory()`;
//! TOG_BENCH_DEFAULT_MALLOC=1 keeps glibc's defaults instead.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::error::Error;
use std::time::Instant;
use tog_sam::processor::apply_coords;
use tog_sam::{
    AmgConfig, ImageEmbedding, PointLabel, Prompt, RgbImage, Sam, SamAutomaticMaskGenerator,
    SamConfig,
};

type Res<T> = std::result::Result<T, Box<dyn Error>>;

/// The synthetic 640×480 test image both sides build.
fn test_image() -> Res<RgbImage> {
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
    Ok(RgbImage::new(w, h, d)?)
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
fn amg_config(mode: &str, prefix: &str) -> Res<AmgConfig> {
    let rest = mode.strip_prefix(prefix).unwrap_or(mode);
    let (all, n) = match rest.strip_prefix("all") {
        Some(n) => (true, n),
        None => (false, rest),
    };
    let n: usize = n
        .parse()
        .map_err(|_| format!("{mode}: expected {prefix}N or {prefix}allN"))?;
    Ok(AmgConfig {
        points_per_side: Some(n),
        pred_iou_thresh: if all { 0.0 } else { 0.88 },
        ..AmgConfig::default()
    })
}

fn config(model: &str) -> Res<SamConfig> {
    match model.replace('-', "_").as_str() {
        "vit_b" => Ok(SamConfig::vit_b()),
        "vit_l" => Ok(SamConfig::vit_l()),
        "vit_h" => Ok(SamConfig::vit_h()),
        other => Err(format!("unknown model {other:?} (vit_b, vit_l or vit_h)").into()),
    }
}

/// What the commands share: the network, the test image, and the two
/// embeddings, each made on first use.
struct Bench {
    sam: Sam,
    img: RgbImage,
    emb_path: Option<String>,
    saved: Option<ImageEmbedding>,
    of_image: Option<ImageEmbedding>,
}

impl Bench {
    /// The embedding saved by the reference side (EMB).
    fn saved(&mut self) -> Res<&ImageEmbedding> {
        if self.saved.is_none() {
            let path = self
                .emb_path
                .as_ref()
                .ok_or("this command needs EMB (the third argument)")?;
            let t = candle_core::safetensors::load(path, &Device::Cpu)?;
            let e = t.get("embedding").ok_or("EMB holds no `embedding`")?;
            self.saved = Some(self.sam.embedding_from_tensor(
                e.clone(),
                (480, 640),
                (768, 1024),
            )?);
        }
        self.saved.as_ref().ok_or_else(|| "no embedding".into())
    }

    /// Ours of the test image (untimed).
    fn of_image(&mut self) -> Res<&ImageEmbedding> {
        if self.of_image.is_none() {
            self.of_image = Some(self.sam.embed_image(&self.img)?);
        }
        self.of_image.as_ref().ok_or_else(|| "no embedding".into())
    }

    fn run(&mut self, cmd: &str) -> Res<String> {
        let mut words = cmd.split_whitespace();
        let mode = words.next().unwrap_or("");
        Ok(match mode {
            "encoder" => {
                let x = (Tensor::zeros((1, 3, 1024, 1024), DType::F32, &Device::Cpu)? + 0.5)?;
                let t = Instant::now();
                let e = self.sam.image_encoder.forward(&x)?;
                format!(
                    "{{\"mode\":\"encoder\",\"seconds\":{:.4},\"shape\":{:?}}}",
                    t.elapsed().as_secs_f64(),
                    e.dims()
                )
            }
            "decoder" => {
                let prompts = grid_prompts();
                self.of_image()?;
                let emb = self.of_image.as_ref().ok_or("no embedding")?;
                let t = Instant::now();
                let out = self.sam.predict_transformed(emb, &prompts, true)?;
                format!(
                    "{{\"mode\":\"decoder\",\"seconds\":{:.4},\"prompts\":{}}}",
                    t.elapsed().as_secs_f64(),
                    out.len()
                )
            }
            "decparity" => {
                let out_path = words.next().ok_or("usage: decparity OUT")?;
                self.saved()?;
                let emb = self.saved.as_ref().ok_or("no embedding")?;
                let out = self.sam.predict_transformed(emb, &grid_prompts(), true)?;
                let low: Vec<Tensor> = out.iter().map(|p| p.low_res.clone()).collect();
                let iou: Vec<f32> = out.iter().flat_map(|p| p.iou.clone()).collect();
                let map = std::collections::HashMap::from([
                    ("low".to_string(), Tensor::stack(&low, 0)?),
                    (
                        "iou".to_string(),
                        Tensor::from_vec(iou, (out.len(), 3), &Device::Cpu)?,
                    ),
                ]);
                candle_core::safetensors::save(&map, out_path)?;
                format!("{{\"mode\":\"decparity\",\"saved\":{out_path:?}}}")
            }
            m if m.starts_with("dec") => {
                let cfg = amg_config(m, "dec")?;
                self.saved()?;
                let emb = self.saved.as_ref().ok_or("no embedding")?;
                let gen = SamAutomaticMaskGenerator::new(&self.sam, cfg)?;
                let t = Instant::now();
                let masks = gen.generate_from_embedding(emb)?;
                format!(
                    "{{\"mode\":\"{m}\",\"decode_seconds\":{:.4},\"masks\":{}}}",
                    t.elapsed().as_secs_f64(),
                    masks.len()
                )
            }
            m if m.starts_with("amg") => {
                let gen = SamAutomaticMaskGenerator::new(&self.sam, amg_config(m, "amg")?)?;
                let (masks, st) = gen.generate_with_stats(&self.img)?;
                format!(
                    "{{\"mode\":\"{m}\",\"seconds\":{:.4},\"encoder_seconds\":{:.4},\"decode_seconds\":{:.4},\"masks\":{}}}",
                    st.total_seconds,
                    st.encoder_seconds,
                    st.total_seconds - st.encoder_seconds,
                    masks.len()
                )
            }
            other => return Err(format!("unknown command {other:?}").into()),
        })
    }
}

fn main() -> Res<()> {
    // As the `tog` binary does; TOG_BENCH_DEFAULT_MALLOC=1 keeps glibc's defaults.
    let tuned = std::env::var_os("TOG_BENCH_DEFAULT_MALLOC").is_none();
    if tuned {
        tog_nn::alloc::reuse_freed_memory();
    }
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(path)) = (args.get(1), args.get(2)) else {
        return Err("usage: sam_bench MODEL WEIGHTS.safetensors [EMB.safetensors]".into());
    };
    // SAFETY: the weights file is not modified while it is mapped (the
    // bench made it and only reads it).
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[path], DType::F32, &Device::Cpu)? };
    let mut bench = Bench {
        sam: Sam::new(&config(model)?, vb)?,
        img: test_image()?,
        emb_path: args.get(3).cloned(),
        saved: None,
        of_image: None,
    };
    let extra = format!(",\"model\":{model:?},\"malloc_tuned\":{tuned}");
    tog_testkit::bench_server(&extra, |cmd| bench.run(cmd))
}
