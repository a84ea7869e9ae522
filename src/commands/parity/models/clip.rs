//! `tog parity clip`: transformers' `CLIPModel` with the OpenAI preprocessing.
//!
//! The model is loaded from the checkpoint (safetensors or a `.pth` state
//! dict, transformers' key names) with `tog_weights::load_checkpoint`, as the
//! pipeline's adapter loads it. The configuration is the reference's (or
//! `--config`): transformers' `config.json` (tog's `ClipConfig` reads it);
//! without one, `config.json` beside the weights, else ViT-B/32.
//!
//! The prompts are the reference's metadata `texts` (a JSON list of strings);
//! tog tokenizes them with `tokenizer.json` beside the (first) weights file,
//! padded to the longest with `<|endoftext|>` as the reference does, and
//! compares the ids. The images are the stored ones, all in one batch.
//! Taps, in computing order (`tog_clip::parity_taps`):
//!
//! | tap | tier |
//! | --- | --- |
//! | `text.input_ids` `[Bt, L]` | `EXACT` |
//! | `text.embeddings` (token + position) `[Bt, L, Dt]` | `LAYER` |
//! | `text.layers.<i>` (each encoder layer's output) | `ENCODER` |
//! | `text.last_hidden_state` (after the final norm) | `ENCODER` |
//! | `text.pooled` `[Bt, Dt]`, `text.embeds` (projection, not normalized) `[Bt, P]` | `ENCODER` |
//! | `image.pixel_values` (resize, crop, normalize) `[Bi, 3, S, S]` | `LAYER` |
//! | `image.embeddings` (patch embedding + class token + positions) | `ENCODER` |
//! | `image.pre_layrnorm`, `image.layers.<i>` `[Bi, 1+N, Dv]` | `ENCODER` |
//! | `image.pooled` `[Bi, Dv]`, `image.embeds` (projection, not normalized) `[Bi, P]` | `ENCODER` |
//! | `logits_per_image` `[Bi, Bt]` | `ENCODER` |

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use candle_core::{DType, Device};
use tog_engine::adapters::clip::{
    parity_taps, ClipConfig, ClipImageProcessor, ClipModel, ClipTokenizer,
};
use tog_nn::taps::Taps;
use tog_weights::KeyMap;

use crate::commands::parity::Context;

fn beside_weights(ctx: &Context, file: &str) -> Option<PathBuf> {
    let dir = ctx.weights.first()?.parent()?;
    let p = dir.join(file);
    p.is_file().then_some(p)
}

fn config(ctx: &Context) -> anyhow::Result<ClipConfig> {
    Ok(match &ctx.config {
        Some(text) => ClipConfig::from_json_str(text, Path::new("the reference's config"))
            .context(
                "the CLIP configuration (the reference's `config` metadata or --config) is not \
                 transformers' CLIP config.json",
            )?,
        None => match beside_weights(ctx, "config.json") {
            Some(p) => ClipConfig::from_json_file(&p)?,
            None => ClipConfig::vit_base_patch32(),
        },
    })
}

/// tog's taps of CLIP on the reference's prompts and images.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let cfg = config(ctx)?;
    let texts: Vec<String> = match ctx.reference.metadata.get("texts") {
        Some(t) => serde_json::from_str(t)
            .context("the reference's `texts` metadata is not a JSON list of strings")?,
        None => Vec::new(),
    };
    if texts.is_empty() && ctx.images.is_empty() {
        bail!("the reference stores no prompts (`texts`) and no images: nothing to run");
    }
    let tokenizer = if texts.is_empty() {
        None
    } else {
        let path = beside_weights(ctx, "tokenizer.json").with_context(|| {
            format!(
                "the reference has prompts, but there is no tokenizer.json beside {}: put the \
                 model's tokenizer.json (the hub's) in that folder",
                ctx.weights
                    .first()
                    .map_or_else(String::new, |p| p.display().to_string())
            )
        })?;
        Some(ClipTokenizer::from_file(&path)?)
    };
    let (model, report) = tog_weights::load_checkpoint(
        ctx.weights,
        &KeyMap::identity(),
        DType::F32,
        &Device::Cpu,
        |vb| ClipModel::new(&cfg, vb),
    )
    .with_context(|| {
        format!(
            "loading CLIP (text {}×{}, vision {}×{} at {}px) from {}; give the checkpoint the \
             reference was made from, or its config.json with --config",
            cfg.text_config.num_hidden_layers,
            cfg.text_config.hidden_size,
            cfg.vision_config.num_hidden_layers,
            cfg.vision_config.hidden_size,
            cfg.vision_config.image_size,
            ctx.weight_names()
        )
    })?;
    ctx.warn_unused(&report.unused, |n| n.ends_with("position_ids"), "CLIPModel");
    let processor = ClipImageProcessor::new(cfg.vision_config.image_size);
    let prompts: Vec<&str> = texts.iter().map(String::as_str).collect();
    Ok(parity_taps(
        &model,
        &processor,
        tokenizer.as_ref(),
        &ctx.images,
        &prompts,
    )?)
}
