//! Every stage of CLIP that transformers' `CLIPModel` exposes, for `tog
//! parity clip`: the tokenizer's ids, the text tower's hidden states, the
//! OpenAI preprocessing, the vision tower's hidden states, both projections
//! and the logits, computed by the same code as the normal forward.

use crate::error::{ClipError, Result};
use crate::model::ClipModel;
use crate::processor::ClipImageProcessor;
use crate::tokenizer::ClipTokenizer;
use image::RgbImage;
use tog_nn::taps::{Taps, Tier};

/// Runs CLIP on `texts` and `images` and returns its taps in the order computed:
///
/// | tap | shape | tier |
/// | --- | --- | --- |
/// | `text.input_ids` | `[Bt, L]` (padded to the longest with `<\|endoftext\|>`) | EXACT |
/// | `text.embeddings` | `[Bt, L, Dt]` | LAYER |
/// | `text.layers.<i>` | `[Bt, L, Dt]` | ENCODER |
/// | `text.last_hidden_state` | `[Bt, L, Dt]` (after the final norm) | ENCODER |
/// | `text.pooled` | `[Bt, Dt]` | ENCODER |
/// | `text.embeds` | `[Bt, P]` (projected, not normalized) | ENCODER |
/// | `image.pixel_values` | `[Bi, 3, S, S]` (resize, crop, normalize) | LAYER |
/// | `image.embeddings` | `[Bi, 1+N, Dv]` | ENCODER |
/// | `image.pre_layrnorm` | `[Bi, 1+N, Dv]` | ENCODER |
/// | `image.layers.<i>` | `[Bi, 1+N, Dv]` | ENCODER |
/// | `image.pooled` | `[Bi, Dv]` | ENCODER |
/// | `image.embeds` | `[Bi, P]` (projected, not normalized) | ENCODER |
/// | `logits_per_image` | `[Bi, Bt]` | ENCODER |
///
/// With no texts the text taps and logits are left out (and `tokenizer` may
/// be `None`); likewise with no images.
pub fn parity_taps(
    model: &ClipModel,
    processor: &ClipImageProcessor,
    tokenizer: Option<&ClipTokenizer>,
    images: &[RgbImage],
    texts: &[&str],
) -> Result<Taps> {
    if texts.is_empty() && images.is_empty() {
        return Err(ClipError::Input("no texts and no images to run on".into()));
    }
    let mut taps = Taps::new();
    let text = if texts.is_empty() {
        None
    } else {
        let tokenizer =
            tokenizer.ok_or_else(|| ClipError::Input("texts to run on but no tokenizer".into()))?;
        let (ids, seq) = tokenizer.encode_batch(texts)?;
        let as_f32: Vec<f32> = ids.iter().map(|&i| i as f32).collect();
        taps.push(
            "text.input_ids",
            vec![texts.len(), seq],
            as_f32,
            Tier::EXACT,
        );
        Some(model.text_features_taps(&ids, texts.len(), seq, &mut taps)?)
    };
    let image = if images.is_empty() {
        None
    } else {
        let pixels = processor.preprocess(images)?;
        let dims = pixels.dims().to_vec();
        let values = pixels.flatten_all()?.to_vec1::<f32>()?;
        taps.push("image.pixel_values", dims, values, Tier::LAYER);
        Some(model.image_features_taps(&pixels, &mut taps)?)
    };
    if let (Some(t), Some(i)) = (text, image) {
        let logits = model.logits_per_image(&i, &t)?;
        let dims = logits.dims().to_vec();
        let values = logits.flatten_all()?.to_vec1::<f32>()?;
        taps.push("logits_per_image", dims, values, Tier::ENCODER);
    }
    Ok(taps)
}
