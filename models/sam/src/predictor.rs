//! `SamPredictor`: embed an image once, then decode any number of prompts.

use crate::error::{input, Result, SamError};
use crate::processor::{apply_box, apply_coords, prepare, RgbImage, Upsampler};
use crate::prompt_encoder::PointLabel;
use crate::sam::Sam;
use candle_core::{Device, Tensor};
use rayon::prelude::*;

/// A cached image embedding with everything needed to decode prompts on it.
#[derive(Debug, Clone)]
pub struct ImageEmbedding {
    /// `(1, C, g, g)` encoder output.
    pub embedding: Tensor,
    /// `(1, g·g, C)`: embedding plus the no-mask dense embedding, channels-last.
    pub(crate) src: Tensor,
    /// `(1, g·g, C)`: dense positional encoding, channels-last.
    pub(crate) pe: Tensor,
    /// `(h, w)` of the image that was set.
    pub original_size: (usize, usize),
    /// `(h, w)` after the longest-side resize.
    pub input_size: (usize, usize),
}

/// One prompt: points (image pixel coordinates) with labels, and/or a box
/// `[x0, y0, x1, y1]`, optionally with a low-resolution mask input.
#[derive(Debug, Clone, Default)]
pub struct Prompt {
    /// Points and their labels.
    pub points: Vec<([f64; 2], PointLabel)>,
    /// Optional box.
    pub bbox: Option<[f64; 4]>,
    /// Optional mask input (upstream's `mask_input`): low-resolution logits
    /// `(4g, 4g)` or `(1, 4g, 4g)` (256 × 256 for the released models) in the
    /// padded network-input frame, typically one plane of an earlier
    /// [`Prediction::low_res`] (iterative refinement). `None`: the no-mask
    /// embedding. Not transformed by [`SamPredictor::predict`].
    pub mask_input: Option<Tensor>,
}

/// Masks predicted for one prompt.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Full-resolution logits per mask, `h × w` row-major each.
    pub logits: Vec<Vec<f32>>,
    /// Predicted IoU per mask.
    pub iou: Vec<f32>,
    /// Low-resolution logits `(masks, 4g, 4g)`.
    pub low_res: Tensor,
    /// `(h, w)` of the logits.
    pub size: (usize, usize),
}

/// The predictor: a model plus the embedding of the current image.
#[derive(Debug)]
pub struct SamPredictor<'a> {
    model: &'a Sam,
    image: Option<ImageEmbedding>,
}

impl Sam {
    /// Encodes one RGB image: resize, normalize, pad, run the encoder.
    pub fn embed_image(&self, img: &RgbImage) -> Result<ImageEmbedding> {
        let cfg = &self.config;
        let dev = Device::Cpu;
        let p = prepare(
            img,
            cfg.encoder.img_size,
            cfg.pixel_mean,
            cfg.pixel_std,
            &dev,
        )?;
        let embedding = self.image_encoder.forward(&p.tensor)?;
        self.embedding_from_tensor(embedding, p.original_size, p.input_size)
    }

    /// Wraps an encoder output `(1, C, g, g)` computed elsewhere.
    pub fn embedding_from_tensor(
        &self,
        embedding: Tensor,
        original_size: (usize, usize),
        input_size: (usize, usize),
    ) -> Result<ImageEmbedding> {
        let c = self.config.prompt_embed_dim;
        let g = self.config.embedding_size();
        if embedding.dims() != [1, c, g, g] {
            return Err(input(format!(
                "image embedding {:?} is not (1, {c}, {g}, {g})",
                embedding.dims()
            )));
        }
        let cl = |t: &Tensor| -> candle_core::Result<Tensor> {
            t.flatten_from(2)?.transpose(1, 2)?.contiguous()
        };
        let dense = self.prompt_encoder.no_mask_embed().reshape((1, c, 1, 1))?;
        let src = cl(&embedding.broadcast_add(&dense)?)?;
        let pe = cl(self.prompt_encoder.dense_pe())?;
        Ok(ImageEmbedding {
            embedding,
            src,
            pe,
            original_size,
            input_size,
        })
    }

    /// Sparse tokens `(B, T, C)` of prompts already in the resized-input frame;
    /// every prompt must have the same number of tokens.
    pub(crate) fn sparse_tokens(&self, prompts: &[Prompt]) -> Result<Tensor> {
        let c = self.prompt_encoder.embed_dim();
        let mut data = Vec::new();
        let mut tokens = None;
        for p in prompts {
            let e = self.prompt_encoder.embed_prompt(&p.points, p.bbox);
            let t = e.len() / c;
            if *tokens.get_or_insert(t) != t {
                return Err(input(
                    "prompts of one batch must have the same number of points and boxes",
                ));
            }
            data.extend(e);
        }
        let t = tokens.ok_or_else(|| input("empty prompt batch"))?;
        if t == 0 {
            return Err(input("a prompt needs at least one point or a box"));
        }
        Ok(Tensor::from_vec(data, (prompts.len(), t, c), &Device::Cpu)?)
    }

    /// The decoder's `src`: `(1, g·g, C)` shared when no prompt has a mask
    /// input, else `(B, g·g, C)`, embedding plus each prompt's dense
    /// embedding (its mask's, or the no-mask embedding).
    pub(crate) fn dense_src(&self, emb: &ImageEmbedding, prompts: &[Prompt]) -> Result<Tensor> {
        let s = self.prompt_encoder.mask_input_size();
        let mut masks = Vec::new();
        for m in prompts.iter().filter_map(|p| p.mask_input.as_ref()) {
            let ok = m.dims() == [s, s] || m.dims() == [1, s, s];
            if !ok {
                return Err(input(format!(
                    "mask input {:?} is not ({s}, {s}) or (1, {s}, {s})",
                    m.dims()
                )));
            }
            masks.push(m.to_dtype(candle_core::DType::F32)?.reshape((1, 1, s, s))?);
        }
        if masks.is_empty() {
            return Ok(emb.src.clone());
        }
        let dense = self.prompt_encoder.embed_masks(&Tensor::cat(&masks, 0)?)?;
        let image = emb.embedding.flatten_from(2)?.transpose(1, 2)?;
        let with_mask = dense.broadcast_add(&image)?;
        let mut next = 0;
        let rows = prompts
            .iter()
            .map(|p| {
                if p.mask_input.is_some() {
                    next += 1;
                    with_mask.narrow(0, next - 1, 1)
                } else {
                    Ok(emb.src.clone())
                }
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Tensor::cat(&rows, 0)?.contiguous()?)
    }

    /// Prompts in original-image pixel coordinates (an image of
    /// `original_size` `(h, w)`) moved to the resized-input frame, as
    /// upstream's `SamPredictor.predict`: `apply_coords` / `apply_boxes`, then
    /// rounded to f32. Non-finite coordinates are an error.
    pub fn to_input_frame(
        &self,
        prompts: &[Prompt],
        original_size: (usize, usize),
    ) -> Result<Vec<Prompt>> {
        let s = self.config.encoder.img_size;
        let (h, w) = original_size;
        let f32r = |v: f64| f64::from(v as f32);
        prompts
            .iter()
            .map(|p| {
                for (q, _) in &p.points {
                    if !q.iter().all(|v| v.is_finite()) {
                        return Err(input(format!("point {q:?} is not finite")));
                    }
                }
                if let Some(b) = p.bbox {
                    if !b.iter().all(|v| v.is_finite()) {
                        return Err(input(format!("box {b:?} is not finite")));
                    }
                }
                Ok(Prompt {
                    points: p
                        .points
                        .iter()
                        .map(|(q, l)| {
                            let t = apply_coords(*q, (h, w), s);
                            ([f32r(t[0]), f32r(t[1])], *l)
                        })
                        .collect(),
                    bbox: p.bbox.map(|b| apply_box(b, (h, w), s).map(f32r)),
                    mask_input: p.mask_input.clone(),
                })
            })
            .collect()
    }

    /// Decodes prompts given in the resized-input frame. `multimask` selects
    /// the 3 multimask outputs, otherwise the single-mask output. Prompts
    /// with and without mask inputs may be mixed in one batch.
    pub fn predict_transformed(
        &self,
        emb: &ImageEmbedding,
        prompts: &[Prompt],
        multimask: bool,
    ) -> Result<Vec<Prediction>> {
        let sparse = self.sparse_tokens(prompts)?;
        let src = self.dense_src(emb, prompts)?;
        let dec = self.mask_decoder.decode_tokens(&src, &emb.pe, &sparse)?;
        let nm = self.mask_decoder.num_mask_tokens();
        let outputs: Vec<usize> = if multimask {
            (1..nm).collect()
        } else {
            vec![0]
        };
        let low = self
            .mask_decoder
            .upscale(&dec.mask_tokens, &dec.keys, &outputs)?;
        let iou = dec.iou.to_vec2::<f32>()?;
        let up = Upsampler::new(
            low.dim(2)?,
            self.config.encoder.img_size,
            emb.input_size,
            emb.original_size,
        );
        let mut out = Vec::with_capacity(prompts.len());
        for (b, iou) in iou.iter().enumerate() {
            let lr = low.get(b)?;
            let planes = lr.flatten_from(1)?.to_vec2::<f32>()?;
            out.push(Prediction {
                logits: planes.par_iter().map(|p| up.apply(p)).collect(),
                iou: outputs.iter().map(|&i| iou[i]).collect(),
                low_res: lr,
                size: emb.original_size,
            });
        }
        Ok(out)
    }
}

impl<'a> SamPredictor<'a> {
    /// A predictor over `model` with no image set.
    pub fn new(model: &'a Sam) -> Self {
        SamPredictor { model, image: None }
    }

    /// Computes and caches the embedding of `img`.
    pub fn set_image(&mut self, img: &RgbImage) -> Result<()> {
        self.image = Some(self.model.embed_image(img)?);
        Ok(())
    }

    /// The cached embedding.
    pub fn embedding(&self) -> Option<&ImageEmbedding> {
        self.image.as_ref()
    }

    /// Forgets the image.
    pub fn reset_image(&mut self) {
        self.image = None;
    }

    /// Predicts masks for prompts in original-image pixel coordinates
    /// (`SamPredictor.predict` with `return_logits=True`; threshold the
    /// logits at the model's `mask_threshold` for binary masks). Point
    /// coordinates go through `apply_coords` and are rounded to f32 as upstream.
    pub fn predict(&self, prompts: &[Prompt], multimask: bool) -> Result<Vec<Prediction>> {
        let emb = self.image.as_ref().ok_or(SamError::NoImage)?;
        let transformed = self.model.to_input_frame(prompts, emb.original_size)?;
        self.model.predict_transformed(emb, &transformed, multimask)
    }
}
