//! `tog parity dino`: DINO's ViT as AffCorrs runs it (the extractor at
//! stride 4, log-binned key descriptors, CLS-attention saliency) and the
//! unary map AffCorrs hands to the dense CRF.
//!
//! The ViT is loaded from the checkpoint (DINO's torch-hub `.pth` or timm's
//! safetensors, the same names) with `tog_weights::load_checkpoint`, as the
//! pipeline's adapter loads it. The configuration is the reference's (or
//! `--config`): `{"dino": DinoConfig, "affcorrs": AffCorrsConfig}` JSON; without
//! one, ViT-S/8 with AffCorrs' settings and k-means started from the first
//! rows (the reference's k-means are started that way to be reproducible).
//!
//! Stored inputs: `image.0` the source, `image.1` the target (optional),
//! `part.<k>` the source's part masks (u8 `[H, W]`, nonzero = part) and
//! `target_mask` (the target's foreground; without it, its saliency).
//! Taps, in computing order (`AffCorrs::features_taps`, per image with the
//! prefix `source.` / `target.`, then `AffCorrs::transfer_taps`):
//!
//! | tap | tier |
//! | --- | --- |
//! | `loaded`: the image at the load size (Pillow Lanczos) `[H, W, 3]` | `EXACT` |
//! | `input`: ImageNet-normalized `[1, 3, H, W]` | `LAYER` |
//! | `patch_embed`: the patch convolution at the stride `[1, N, D]` | `ENCODER` |
//! | `tokens`: CLS + patches + interpolated positions `[1, T, D]` | `ENCODER` |
//! | `blocks.<i>`, `i` = 0 … `layer`: block outputs `[1, T, D]` | `ENCODER` |
//! | `key`: block `layer`'s key facet `[1, heads, T, head_dim]` | `ENCODER` |
//! | `descriptors`: log-binned, CLS dropped `[1, 1, N, 17·D]` | `ENCODER` |
//! | `cls_attention`: block `layer`'s CLS attention row `[1, heads, T]` | `ENCODER` |
//! | `saliency`: heads averaged, min-max normalized `[1, N]` | `ENCODER` |
//! | `crf_unary.<k>`: part `k`'s score and "not part" maps, nearest-upsampled to the target's load size `[2, H, W]` | `ENCODER` |

use anyhow::{bail, Context as _};
use candle_core::{DType, Device};
use tog_engine::adapters::affcorrs::{AffCorrs, AffCorrsConfig, Dino, DinoConfig, Mask};
use tog_nn::taps::Taps;
use tog_weights::KeyMap;

use crate::commands::parity::Context;

fn config(ctx: &Context) -> anyhow::Result<(DinoConfig, AffCorrsConfig)> {
    let Some(text) = &ctx.config else {
        let mut settings = AffCorrsConfig::default();
        settings.matching.first_rows_init = true;
        return Ok((DinoConfig::vit_small_patch8(), settings));
    };
    let what = "the DINO configuration (the reference's `config` metadata or --config) is not \
                {\"dino\": DinoConfig, \"affcorrs\": AffCorrsConfig} JSON";
    let v: serde_json::Value = serde_json::from_str(text).context(what)?;
    let dino = match v.get("dino") {
        Some(d) => serde_json::from_value(d.clone()).context(what)?,
        None => DinoConfig::vit_small_patch8(),
    };
    let settings = match v.get("affcorrs") {
        Some(a) => serde_json::from_value(a.clone()).context(what)?,
        None => AffCorrsConfig::default(),
    };
    Ok((dino, settings))
}

fn mask(ctx: &Context, name: &str) -> anyhow::Result<Mask> {
    let (shape, data) = ctx.reference.input_i64(name)?;
    let [h, w] = shape[..] else {
        bail!("the reference's input `{name}` is {shape:?}, not a [height, width] mask");
    };
    Ok(Mask::new(w, h, data.iter().map(|&v| v != 0).collect())?)
}

/// tog's taps of DINO and AffCorrs on the reference's images and masks.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let (cfg, settings) = config(ctx)?;
    let (dino, report) = tog_weights::load_checkpoint(
        ctx.weights,
        &KeyMap::identity(),
        DType::F32,
        &Device::Cpu,
        |vb| Dino::new(&cfg, vb),
    )
    .with_context(|| {
        format!(
            "loading DINO ({} blocks, width {}, {} heads, patch {}) from {}; give the checkpoint \
             the reference was made from, or its configuration with --config",
            cfg.depth,
            cfg.embed_dim,
            cfg.num_heads,
            cfg.patch_size,
            ctx.weight_names()
        )
    })?;
    ctx.warn_unused(&report.unused, |n| n.starts_with("head."), "DINO's ViT");
    let ac = AffCorrs::new(dino, settings).context("AffCorrs' settings do not fit this DINO")?;
    let images = ctx.images()?;
    let mut parts = Vec::new();
    while ctx
        .reference
        .inputs
        .contains_key(&format!("part.{}", parts.len()))
    {
        parts.push(mask(ctx, &format!("part.{}", parts.len()))?);
    }
    let target_mask = if ctx.reference.inputs.contains_key("target_mask") {
        Some(mask(ctx, "target_mask")?)
    } else {
        None
    };
    let mut out = Taps::new();
    let mut taps = Taps::new();
    let source = ac
        .features_taps(&images[0], &mut taps)
        .context("AffCorrs on the source image (input image.0)")?;
    out.extend_prefixed("source.", taps);
    let Some(target_image) = images.get(1) else {
        return Ok(out);
    };
    let mut taps = Taps::new();
    let target = ac
        .features_taps(target_image, &mut taps)
        .context("AffCorrs on the target image (input image.1)")?;
    out.extend_prefixed("target.", taps);
    if !parts.is_empty() {
        let prepared = ac
            .prepare_target(&target, target_mask.as_ref())
            .context("AffCorrs' target clusters")?;
        ac.transfer_taps(&source, &parts, &target, &prepared, &mut out)
            .context("AffCorrs' part correspondences")?;
    }
    Ok(out)
}
