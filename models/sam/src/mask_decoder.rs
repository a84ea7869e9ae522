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
use crate::layers::{gelu, Lin, Norm2d, Up2};
use crate::transformer::TwoWayTransformer;
use candle_core::{IndexOp, Result, Tensor};
use candle_nn::VarBuilder;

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
    up1: Up2,
    up_norm: Norm2d,
    up2: Up2,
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
            up1: Up2::new(c, c / 4, vb.pp("output_upscaling.0"))?,
            up_norm: Norm2d::new(c / 4, 1e-6, vb.pp("output_upscaling.1"))?,
            up2: Up2::new(c / 4, c / 8, vb.pp("output_upscaling.3"))?,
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
    /// embedding, channels-last; `pe (1, g·g, C)` the dense positional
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
        let b = keys.dim(0)?;
        let g = self.grid;
        let x = keys.reshape((b, g, g, self.dim))?;
        let x = gelu(&self.up_norm.forward_channels_last(&self.up1.forward(&x)?)?)?;
        let x = gelu(&self.up2.forward(&x)?)?; // (B, 4g, 4g, C/8)
        let x = x.reshape((b, 16 * g * g, self.dim / 8))?;
        let mut hyper = Vec::with_capacity(outputs.len());
        for &i in outputs {
            let mlp = self
                .hyper
                .get(i)
                .ok_or_else(|| candle_core::Error::Msg(format!("no mask output {i}")))?;
            hyper.push(mlp.forward(&mask_tokens.i((.., i))?.contiguous()?)?);
        }
        let hyper = Tensor::stack(&hyper, 1)?; // (B, k, C/8)
        hyper
            .matmul(&x.t()?)?
            .reshape((b, outputs.len(), 4 * g, 4 * g))
    }
}
