//! SAM's mask decoder (`MaskDecoder`): two-way transformer, IoU head, and the
//! upscaling path with hypernetwork MLPs.
//!
//! The decoder is split in two so callers can skip work: [`MaskDecoder::decode_tokens`]
//! runs the transformer and the IoU head for a batch of prompts;
//! [`MaskDecoder::upscale`] turns the kept prompts' transformer outputs into
//! low-resolution mask logits. The IoU head never needs the upscaling, so a
//! prompt whose IoU predictions all fail a threshold can stop after the first
//! step (the automatic mask generator does this).

use crate::config::SamConfig;
use crate::layers::{with_f32, Lin};
use crate::transformer::TwoWayTransformer;
use crate::upscale::Upscaler;
use candle_core::{IndexOp, Result, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

#[derive(Debug)]
struct Mlp {
    layers: Vec<Lin>,
}

impl Mlp {
    fn new(input: usize, hidden: usize, output: usize, n: usize, vb: VarBuilder) -> Result<Self> {
        let layers = (0..n)
            .map(|i| {
                let a = if i == 0 { input } else { hidden };
                let b = if i + 1 == n { output } else { hidden };
                Lin::new(a, b, true, vb.pp("layers").pp(i))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp { layers })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

/// Transformer outputs for a batch of prompts (before upscaling).
#[derive(Debug, Clone)]
pub struct DecodedTokens {
    /// All IoU predictions `(B, 1 + num_multimask_outputs)` (index 0 is the single-mask output).
    pub iou: Tensor,
    /// Mask-token outputs `(B, 1 + num_multimask_outputs, C)`.
    pub mask_tokens: Tensor,
    /// Image-side outputs `(B, g·g, C)`.
    pub keys: Tensor,
}

/// The mask decoder; names follow Meta's checkpoint below `mask_decoder.`.
#[derive(Debug)]
pub struct MaskDecoder {
    transformer: TwoWayTransformer,
    output_tokens: Tensor,
    iou_head: Mlp,
    upscaler: Upscaler,
    hyper: Vec<Mlp>,
    dim: usize,
    grid: usize,
}

impl MaskDecoder {
    /// Builds the decoder from `vb` (the `mask_decoder` prefix).
    pub fn new(cfg: &SamConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.prompt_embed_dim;
        let nm = cfg.num_multimask_outputs + 1;
        let iou_token = vb.get((1, c), "iou_token.weight")?;
        let mask_tokens = vb.get((nm, c), "mask_tokens.weight")?;
        let hyper = (0..nm)
            .map(|i| Mlp::new(c, c, c / 8, 3, vb.pp("output_hypernetworks_mlps").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(MaskDecoder {
            transformer: TwoWayTransformer::new(
                cfg.decoder_depth,
                c,
                cfg.decoder_heads,
                cfg.decoder_mlp_dim,
                vb.pp("transformer"),
            )?,
            output_tokens: Tensor::cat(&[&iou_token, &mask_tokens], 0)?,
            iou_head: Mlp::new(
                c,
                cfg.iou_head_hidden_dim,
                nm,
                cfg.iou_head_depth,
                vb.pp("iou_prediction_head"),
            )?,
            upscaler: Upscaler::load(c, &vb.pp("output_upscaling"))?,
            hyper,
            dim: c,
            grid: cfg.embedding_size(),
        })
    }

    /// Number of mask tokens (`1 + num_multimask_outputs`).
    pub fn num_mask_tokens(&self) -> usize {
        self.hyper.len()
    }

    /// Runs the transformer and IoU head.
    ///
    /// `src (1, g·g, C)` is the image embedding plus the dense (no-mask)
    /// embedding, channels-last (or `(B, g·g, C)`, one per prompt, when
    /// prompts carry mask inputs); `pe (1, g·g, C)` the dense positional
    /// encoding; `sparse (B, T, C)` the prompt tokens.
    pub fn decode_tokens(
        &self,
        src: &Tensor,
        pe: &Tensor,
        sparse: &Tensor,
    ) -> Result<DecodedTokens> {
        let b = sparse.dim(0)?;
        let nm = self.hyper.len();
        let out = self
            .output_tokens
            .unsqueeze(0)?
            .broadcast_as((b, nm + 1, self.dim))?;
        let tokens = Tensor::cat(&[&out, sparse], 1)?.contiguous()?;
        let (hs, keys) = self.transformer.forward(src, pe, &tokens)?;
        let iou = self.iou_head.forward(&hs.i((.., 0))?.contiguous()?)?;
        let mask_tokens = hs.narrow(1, 1, nm)?.contiguous()?;
        Ok(DecodedTokens {
            iou,
            mask_tokens,
            keys,
        })
    }

    /// Low-resolution mask logits `(B, |outputs|, 4g, 4g)` for the selected mask
    /// outputs (indices into `0..num_mask_tokens()`), from [`DecodedTokens`]
    /// restricted to the prompts to upscale.
    pub fn upscale(
        &self,
        mask_tokens: &Tensor,
        keys: &Tensor,
        outputs: &[usize],
    ) -> Result<Tensor> {
        let (b, g) = (keys.dim(0)?, self.grid);
        let out = self.upscale_planes(mask_tokens, keys, outputs)?;
        Tensor::from_vec(
            out,
            (b, outputs.len(), 4 * g, 4 * g),
            &candle_core::Device::Cpu,
        )
    }

    /// [`MaskDecoder::upscale`]'s logits as one row-major buffer
    /// `(B, |outputs|, 4g, 4g)`, for callers that read them on the CPU.
    pub fn upscale_planes(
        &self,
        mask_tokens: &Tensor,
        keys: &Tensor,
        outputs: &[usize],
    ) -> Result<Vec<f32>> {
        let b = keys.dim(0)?;
        let g = self.grid;
        let k = outputs.len();
        let mut hyper = Vec::with_capacity(k);
        for &i in outputs {
            let mlp = self
                .hyper
                .get(i)
                .ok_or_else(|| candle_core::Error::Msg(format!("no mask output {i}")))?;
            hyper.push(mlp.forward(&mask_tokens.i((.., i))?.contiguous()?)?);
        }
        let o2 = self.upscaler.out_channels();
        let hyper = Tensor::stack(&hyper, 1)?.flatten_all()?.to_vec1::<f32>()?; // (B, k, C/8)
        let plane = 16 * g * g;
        let mut out = vec![0f32; b * k * plane];
        let (kc, hc) = (g * g * self.dim, k * o2);
        // keys: (B, g·g, C), read in place.
        with_f32(keys, |keys| {
            out.par_chunks_mut((k * plane).max(1))
                .enumerate()
                .try_for_each(|(p, dst)| {
                    self.upscaler.run(
                        &keys[p * kc..(p + 1) * kc],
                        g,
                        &hyper[p * hc..(p + 1) * hc],
                        dst,
                    )
                })
        })?;
        Ok(out)
    }
}
