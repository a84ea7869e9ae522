//! SAM's intermediate outputs for `tog parity` ([`tog_nn::taps`]), named
//! and laid out as `tools/parity/taps/sam.py` records them from
//! segment-anything (`SamPredictor`, `SamAutomaticMaskGenerator`):
//!
//! | tap | shape | tier |
//! | --- | --- | --- |
//! | `preprocess` | `(1, 3, S, S)` | `EXACT` (Pillow-exact resize, then `(x − mean) / std` in f32) |
//! | `encoder.patch_embed` | `(1, g, g, C_vit)` | [`PATCH`] (1e-5 + 1e-5·\|ref\|) |
//! | `encoder.block{i}` | `(1, g, g, C_vit)` | `ENCODER` |
//! | `encoder.embedding` | `(1, C, g, g)` | `ENCODER` |
//! | `prompt.sparse` | `(1, T, C)` | `LAYER` |
//! | `prompt.dense` | `(1, C, g, g)` | `EXACT` |
//! | `prompt.dense_pe` | `(1, C, g, g)` | `LAYER` |
//! | `decoder.low_res` | `(3, 4g, 4g)` | `ENCODER` |
//! | `decoder.iou` | `(3)` | `ENCODER` |
//! | `masks.logits` | `(3, h, w)` | `ENCODER` |
//! | `masks` | `(3, h, w)` | `MASK` |
//! | `amg.masks` | `(N, h, w)` | `MASK` |
//! | `amg.boxes` | `(N, 4)` | `BOX` (1 pixel) |
//! | `amg.predicted_iou`, `amg.stability_score` | `(N)` | `ENCODER` |
//! | `amg.points`, `amg.crop_boxes` | `(N, 2)`, `(N, 4)` | `EXACT` |
//!
//! The `prompt.*`, `decoder.*` and `masks*` taps are one multimask prompt
//! (`SamPredictor.predict(points, labels, multimask_output=True)`); the
//! `amg.*` taps the generator's annotations (`bbox`, `predicted_iou`,
//! `stability_score`, `point_coords`, `crop_box`). Every tap is computed by
//! the code the normal calls run ([`prepare`],
//! [`ImageEncoderViT::forward_with_taps`](crate::image_encoder::ImageEncoderViT::forward_with_taps),
//! [`Sam::predict_transformed`], [`SamAutomaticMaskGenerator::generate`]).

use crate::amg::{AmgConfig, OutputMode, SamAutomaticMaskGenerator, Segmentation};
use crate::error::{input, Result};
use crate::predictor::Prompt;
use crate::processor::{prepare, RgbImage};
use crate::prompt_encoder::PointLabel;
use crate::sam::Sam;
use candle_core::{Device, Tensor};
use tog_kernels::BitMask;
use tog_nn::taps::{Taps, Tier};

/// The patch embedding is one layer, but each output is a 16·16·3 = 768-term
/// dot product and reaches |30| and more (the tiny model's; ViT-L's are of
/// the same order), where an f32 ulp is 2e-6 to 4e-6 and the summation
/// order alone moves a value by several ulps (3e-5 seen): `LAYER`'s 1e-5
/// plus 1e-5 relative.
pub const PATCH: Tier = Tier::close("PATCH", 1e-5, 1e-5);

/// A box is its mask's extent: a mask within [`Tier::MASK`] may gain or
/// lose a pixel at an edge, which moves that side of its box by one.
pub const BOX: Tier = Tier::close("BOX", 1.0, 0.0);

fn push(taps: &mut Taps, name: &str, t: &Tensor, tier: Tier) -> Result<()> {
    let data = t
        .to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    taps.push(name, t.dims().to_vec(), data, tier);
    Ok(())
}

/// The predictor's taps on one image (`preprocess` … `masks`, see the
/// module docs): preprocessing, the encoder (patch embedding, the outputs
/// of the blocks listed in `blocks`, the embedding), then one multimask
/// prompt of `points` in original-image pixels: its sparse and dense
/// embeddings, the decoder's low-resolution logits and IoU predictions, the
/// logits at image size and the binary masks.
pub fn predictor_taps(
    model: &Sam,
    img: &RgbImage,
    points: &[([f64; 2], PointLabel)],
    blocks: &[usize],
) -> Result<Taps> {
    if points.is_empty() {
        return Err(input("the prompt needs at least one point"));
    }
    let cfg = &model.config;
    let mut taps = Taps::new();
    let p = prepare(
        img,
        cfg.encoder.img_size,
        cfg.pixel_mean,
        cfg.pixel_std,
        &Device::Cpu,
    )?;
    push(&mut taps, "preprocess", &p.tensor, Tier::EXACT)?;
    let enc = model.image_encoder.forward_with_taps(&p.tensor, blocks)?;
    push(&mut taps, "encoder.patch_embed", &enc.patch_embed, PATCH)?;
    for (i, b) in &enc.blocks {
        push(&mut taps, &format!("encoder.block{i}"), b, Tier::ENCODER)?;
    }
    push(
        &mut taps,
        "encoder.embedding",
        &enc.embedding,
        Tier::ENCODER,
    )?;
    let emb = model.embedding_from_tensor(enc.embedding, p.original_size, p.input_size)?;

    let prompt = Prompt {
        points: points.to_vec(),
        bbox: None,
        mask_input: None,
    };
    let transformed = model.to_input_frame(&[prompt], emb.original_size)?;
    push(
        &mut taps,
        "prompt.sparse",
        &model.sparse_tokens(&transformed)?,
        Tier::LAYER,
    )?;
    let (c, g) = (cfg.prompt_embed_dim, cfg.embedding_size());
    let dense = model
        .prompt_encoder
        .no_mask_embed()
        .reshape((1, c, 1, 1))?
        .broadcast_as((1, c, g, g))?;
    push(&mut taps, "prompt.dense", &dense, Tier::EXACT)?;
    push(
        &mut taps,
        "prompt.dense_pe",
        model.prompt_encoder.dense_pe(),
        Tier::LAYER,
    )?;

    let pred = model
        .predict_transformed(&emb, &transformed, true)?
        .into_iter()
        .next()
        .ok_or_else(|| input("the decoder returned no prediction"))?;
    push(&mut taps, "decoder.low_res", &pred.low_res, Tier::ENCODER)?;
    let k = pred.iou.len();
    taps.push("decoder.iou", vec![k], pred.iou.clone(), Tier::ENCODER);
    let (h, w) = pred.size;
    let logits: Vec<f32> = pred.logits.concat();
    let t = cfg.mask_threshold;
    let binary = logits.iter().map(|&v| f32::from(u8::from(v > t))).collect();
    taps.push("masks.logits", vec![k, h, w], logits, Tier::ENCODER);
    taps.push("masks", vec![k, h, w], binary, Tier::MASK);
    Ok(taps)
}

/// The automatic mask generator's taps on one image (`amg.*`, see the
/// module docs) with the parameters `cfg` (its output mode is ignored).
///
/// The generator's masks are a set: upstream orders them by NMS on
/// predicted IoU, where values equal within f32 noise may swap. When
/// `reference` (the reference's `amg.masks`, shape and values) holds as
/// many masks of the same size, ours are put in its order, each reference
/// mask taking the unmatched one of ours that overlaps it most (as
/// `tests/amg.rs` matches them); otherwise they stay in our order and the
/// shapes tell the difference.
pub fn amg_taps(
    model: &Sam,
    img: &RgbImage,
    cfg: &AmgConfig,
    reference: Option<(&[usize], &[f32])>,
) -> Result<Taps> {
    let cfg = AmgConfig {
        output_mode: OutputMode::BinaryMask,
        ..cfg.clone()
    };
    let records = SamAutomaticMaskGenerator::new(model, cfg)?.generate(img)?;
    let (h, w) = (img.height, img.width);
    let masks = records
        .iter()
        .map(|r| match &r.segmentation {
            Segmentation::Binary(m) => Ok(m.clone()),
            _ => Err(input("the generator returned a non-binary mask")),
        })
        .collect::<Result<Vec<BitMask>>>()?;
    let order = match reference {
        Some((shape, data)) if shape == [masks.len(), h, w] => match_order(&masks, data, h, w)?,
        _ => (0..masks.len()).collect(),
    };
    let n = order.len();
    let mut taps = Taps::new();
    let mut mdata = Vec::with_capacity(n * h * w);
    for &i in &order {
        mdata.extend(masks[i].to_u8().into_iter().map(f32::from));
    }
    taps.push("amg.masks", vec![n, h, w], mdata, Tier::MASK);
    let rows = |f: &dyn Fn(usize) -> Vec<f32>| order.iter().flat_map(|&i| f(i)).collect();
    let boxes = rows(&|i| records[i].bbox.map(|v| v as f32).to_vec());
    taps.push("amg.boxes", vec![n, 4], boxes, BOX);
    let iou = rows(&|i| vec![records[i].predicted_iou]);
    taps.push("amg.predicted_iou", vec![n], iou, Tier::ENCODER);
    let stab = rows(&|i| vec![records[i].stability_score]);
    taps.push("amg.stability_score", vec![n], stab, Tier::ENCODER);
    let pts = rows(&|i| records[i].point_coords.map(|v| v as f32).to_vec());
    taps.push("amg.points", vec![n, 2], pts, Tier::EXACT);
    let crops = rows(&|i| records[i].crop_box.map(|v| v as f32).to_vec());
    taps.push("amg.crop_boxes", vec![n, 4], crops, Tier::EXACT);
    Ok(taps)
}

/// Our masks in the reference's order (`n × h × w`, values > 0.5 set): for
/// each reference mask in turn, the unpaired one of ours with the highest
/// IoU ([`tog_nn::taps::reference_order`]).
fn match_order(ours: &[BitMask], reference: &[f32], h: usize, w: usize) -> Result<Vec<usize>> {
    let mut iou = Vec::with_capacity(ours.len());
    for plane in reference.chunks_exact(h * w) {
        let bits: Vec<u8> = plane.iter().map(|&v| u8::from(v > 0.5)).collect();
        let r = BitMask::from_u8(w, h, &bits)?;
        let row = ours
            .iter()
            .map(|m| m.iou(&r))
            .collect::<std::result::Result<Vec<f64>, _>>()?;
        iou.push(row);
    }
    Ok(tog_nn::taps::reference_order(
        ours.len(),
        iou.len(),
        |i, j| Some((iou[j][i], 0.0)),
    ))
}
