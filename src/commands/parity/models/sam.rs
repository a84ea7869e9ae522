//! `tog parity sam`: segment-anything's `SamPredictor` and
//! `SamAutomaticMaskGenerator` as tog-sam runs them.
//!
//! The model is loaded as the pipeline loads it
//! (`tog_engine::adapters::sam::load_sam`: safetensors or Meta's `.pth`,
//! Meta's or transformers' tensor names). The configuration is the
//! reference's `config` metadata (or `--config`): tog's SAM JSON, the fields
//! given replacing ViT-L's (`sam_config_from_json`); without one, ViT-L
//! (`sam_vit_l_0b3195.pth`). The reference's `config` also holds, under
//! `amg`, the generator's parameters it ran with; without them the `amg.*`
//! taps are not computed.
//!
//! Inputs: the stored images, `input.points` `[P, 2]` (image pixels) and
//! `input.labels` `[P]` (1 foreground, 0 background), one multimask prompt.
//! Taps per image `i` (prefix `image<i>.`), in computing order
//! (`tog_sam::taps`):
//!
//! | tap | tier |
//! | --- | --- |
//! | `preprocess` `[1, 3, S, S]`: resize, normalise, pad | `EXACT` |
//! | `encoder.patch_embed` `[1, g, g, C]` | `PATCH`: 1e-5 + 1e-5·\|ref\| (768-term sums reaching \|30\|) |
//! | `encoder.block<k>` `[1, g, g, C]`, the blocks the reference stores | `ENCODER` |
//! | `encoder.embedding` `[1, 256, g, g]` | `ENCODER` |
//! | `prompt.sparse` `[1, T, 256]`, `prompt.dense_pe` `[1, 256, g, g]` | `LAYER` |
//! | `prompt.dense` `[1, 256, g, g]` (the no-mask embedding) | `EXACT` |
//! | `decoder.low_res` `[3, 4g, 4g]`, `decoder.iou` `[3]` | `ENCODER` |
//! | `masks.logits` `[3, h, w]` (postprocessed) | `ENCODER` |
//! | `masks` `[3, h, w]` (logits > threshold) | `MASK` |
//! | `amg.masks` `[N, h, w]` | `MASK` |
//! | `amg.boxes` `[N, 4]` (XYWH) | `BOX`: 1 pixel (a mask within `MASK` may move an edge) |
//! | `amg.predicted_iou`, `amg.stability_score` `[N]` | `ENCODER` |
//! | `amg.points` `[N, 2]`, `amg.crop_boxes` `[N, 4]` | `EXACT` |
//!
//! The generator's masks are compared as a set in the reference's order:
//! each reference mask is paired with the unpaired one of tog's that
//! overlaps it most (upstream's order is NMS by predicted IoU, where scores
//! equal within f32 noise may swap); a different count shows as a shape
//! difference.

use std::path::Path;

use anyhow::{bail, Context as _};
use serde_json::Value;
use tog_engine::adapters::sam::{
    amg_taps, load_sam, predictor_taps, sam_config_from_json, sam_image, AmgConfig, PointLabel,
    SamConfig,
};
use tog_nn::taps::Taps;

use crate::commands::parity::Context;

/// tog's taps of SAM on the reference's images and prompt.
pub fn taps(ctx: &Context) -> anyhow::Result<Taps> {
    let cfg = match &ctx.config {
        Some(text) => {
            let mut v: Value = serde_json::from_str(text).context(
                "the SAM configuration (the reference's `config` or --config) is not JSON",
            )?;
            if let Some(o) = v.as_object_mut() {
                o.remove("amg");
            }
            sam_config_from_json(SamConfig::vit_l(), &v.to_string(), Path::new("--config"))
                .context("the SAM configuration (the reference's `config` or --config)")?
        }
        None => SamConfig::vit_l(),
    };
    let amg = amg_config(ctx)?;
    let (model, _) = load_sam(ctx.weights, &cfg).with_context(|| {
        format!(
            "loading SAM (ViT width {}, depth {}, input {}) from {}; give the checkpoint the \
             reference was made from, or its configuration with --config",
            cfg.encoder.embed_dim,
            cfg.encoder.depth,
            cfg.encoder.img_size,
            ctx.weight_names()
        )
    })?;
    let points = prompt_points(ctx)?;
    let mut out = Taps::new();
    for (i, image) in ctx.images()?.iter().enumerate() {
        let prefix = format!("image{i}.");
        let blocks: Vec<usize> = (0..cfg.encoder.depth)
            .filter(|k| {
                ctx.reference
                    .taps
                    .contains_key(&format!("{prefix}encoder.block{k}"))
            })
            .collect();
        let img = sam_image(image)?;
        let taps = predictor_taps(&model, &img, &points, &blocks)
            .with_context(|| format!("running SAM's predictor on image {i}"))?;
        out.extend_prefixed(&prefix, taps);
        if let Some(amg) = &amg {
            let reference = match ctx.reference.taps.get(&format!("{prefix}amg.masks")) {
                Some(t) => Some((
                    t.dims().to_vec(),
                    t.to_dtype(candle_core::DType::F32)?
                        .flatten_all()?
                        .to_vec1::<f32>()?,
                )),
                None => None,
            };
            let taps = amg_taps(
                &model,
                &img,
                amg,
                reference
                    .as_ref()
                    .map(|(s, d)| (s.as_slice(), d.as_slice())),
            )
            .with_context(|| format!("running SAM's automatic mask generator on image {i}"))?;
            out.extend_prefixed(&prefix, taps);
        }
    }
    Ok(out)
}

/// The stored prompt: `input.points` `[P, 2]` with `input.labels` `[P]`.
fn prompt_points(ctx: &Context) -> anyhow::Result<Vec<([f64; 2], PointLabel)>> {
    let (shape, xy) = ctx
        .reference
        .input_f32("points")
        .context("the SAM reference stores its prompt as input.points [P, 2]")?;
    let (lshape, labels) = ctx
        .reference
        .input_i64("labels")
        .context("the SAM reference stores its prompt's labels as input.labels [P]")?;
    if shape.len() != 2 || shape[1] != 2 || lshape != [shape[0]] || shape[0] == 0 {
        bail!(
            "input.points {shape:?} and input.labels {lshape:?} are not [P, 2] and [P] with P > 0"
        );
    }
    xy.chunks_exact(2)
        .zip(labels)
        .map(|(p, l)| {
            let label = match l {
                1 => PointLabel::Foreground,
                0 => PointLabel::Background,
                other => bail!("point label {other}: SAM's labels are 1 (foreground) or 0"),
            };
            Ok(([f64::from(p[0]), f64::from(p[1])], label))
        })
        .collect()
}

/// The generator's parameters from the reference's `config` metadata
/// (`amg`); `None` when it holds none.
fn amg_config(ctx: &Context) -> anyhow::Result<Option<AmgConfig>> {
    let Some(text) = ctx.reference.metadata.get("config") else {
        return Ok(None);
    };
    let v: Value =
        serde_json::from_str(text).context("the reference's `config` metadata is not JSON")?;
    let Some(amg) = v.get("amg") else {
        return Ok(None);
    };
    let obj = amg
        .as_object()
        .context("the reference's `config.amg` is not a JSON object")?;
    let mut c = AmgConfig::default();
    let bad =
        |k: &str| format!("the reference's `config.amg.{k}` is not a number of the right kind");
    let uint = |k: &str, v: &Value| v.as_u64().map(|x| x as usize).with_context(|| bad(k));
    let float = |k: &str, v: &Value| v.as_f64().with_context(|| bad(k));
    for (k, v) in obj {
        match k.as_str() {
            "points_per_side" => c.points_per_side = Some(uint(k, v)?),
            "points_per_batch" => c.points_per_batch = uint(k, v)?,
            "pred_iou_thresh" => c.pred_iou_thresh = float(k, v)? as f32,
            "stability_score_thresh" => c.stability_score_thresh = float(k, v)? as f32,
            "stability_score_offset" => c.stability_score_offset = float(k, v)? as f32,
            "box_nms_thresh" => c.box_nms_thresh = float(k, v)?,
            "crop_n_layers" => c.crop_n_layers = uint(k, v)?,
            "crop_nms_thresh" => c.crop_nms_thresh = float(k, v)?,
            "crop_overlap_ratio" => c.crop_overlap_ratio = float(k, v)?,
            "crop_n_points_downscale_factor" => c.crop_n_points_downscale_factor = uint(k, v)?,
            "min_mask_region_area" => c.min_mask_region_area = uint(k, v)?,
            other => bail!(
                "the reference's `config.amg` has a parameter tog's generator does not know: {other}"
            ),
        }
    }
    Ok(Some(c))
}
