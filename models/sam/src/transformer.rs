//! SAM's two-way transformer (`TwoWayTransformer`), arranged for batches of
//! prompts on a CPU.
//!
//! - For prompts without a mask input every prompt sees the same image
//!   embedding, so the first block's image-side projections (and, for every
//!   later cross-attention, those of the positional encoding) are computed
//!   once per image and cached across batches of prompts.
//! - Where image tokens differ per prompt, the cross-attentions fold the
//!   image-side projections into the token side (see [`CrossAttention`]):
//!   image tokens meet only small per-prompt matrices of `H·T` columns, which
//!   removes most of the decoder's FLOPs and every head split of an
//!   image-sized tensor.
//!
//! The results are the reference's up to f32 rounding order (the parity tests
//! hold them to 1e-4).

use crate::cross_attention::{residual_attention_norm, CrossAttention, ImageSide};
use crate::layers::{softmax_last_dim, Lin, Norm};
use candle_core::{Result, Tensor, TensorId};
use candle_nn::VarBuilder;
use std::sync::{Arc, Mutex};

/// One attention layer with optional downsampled internal width.
#[derive(Debug)]
pub(crate) struct Attention {
    pub(crate) q: Lin,
    pub(crate) k: Lin,
    pub(crate) v: Lin,
    pub(crate) out: Lin,
    pub(crate) heads: usize,
    pub(crate) internal: usize,
}

/// `(B, N, h·d) → (B, h, N, d)`.
fn split(x: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, n, c) = x.dims3()?;
    x.reshape((b, n, heads, c / heads))?
        .transpose(1, 2)?
        .contiguous()
}

/// `(B, h, N, d) → (B, N, h·d)`.
fn merge(x: &Tensor) -> Result<Tensor> {
    let (b, h, n, d) = x.dims4()?;
    x.transpose(1, 2)?.contiguous()?.reshape((b, n, h * d))
}

impl Attention {
    pub(crate) fn new(dim: usize, heads: usize, downsample: usize, vb: VarBuilder) -> Result<Self> {
        let internal = dim / downsample;
        Ok(Attention {
            q: Lin::new(dim, internal, true, vb.pp("q_proj"))?,
            k: Lin::new(dim, internal, true, vb.pp("k_proj"))?,
            v: Lin::new(dim, internal, true, vb.pp("v_proj"))?,
            out: Lin::new(internal, dim, true, vb.pp("out_proj"))?,
            heads,
            internal,
        })
    }

    pub(crate) fn scale(&self) -> f64 {
        ((self.internal / self.heads) as f64).sqrt()
    }

    /// Plain attention, every operand per prompt: `(B, Nq, C), (B, Nk, C), (B, Nk, C) → (B, Nq, C)`.
    fn forward(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let q = split(&self.q.forward(q)?, self.heads)?;
        let k = split(&self.k.forward(k)?, self.heads)?;
        let v = split(&self.v.forward(v)?, self.heads)?;
        let a = (q.matmul(&k.t()?)? / self.scale())?;
        let a = softmax_last_dim(&a)?;
        self.out.forward(&merge(&a.matmul(&v)?)?)
    }
}

#[derive(Debug)]
struct Mlp {
    lin1: Lin,
    lin2: Lin,
}

impl Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.lin2.forward(&self.lin1.forward(x)?.relu()?)
    }
}

#[derive(Debug)]
struct TwoWayBlock {
    self_attn: Attention,
    norm1: Norm,
    t2i: CrossAttention,
    norm2: Norm,
    mlp: Mlp,
    norm3: Norm,
    i2t: CrossAttention,
    norm4: Norm,
    skip_first_layer_pe: bool,
}

impl TwoWayBlock {
    fn new(dim: usize, heads: usize, mlp_dim: usize, skip: bool, vb: VarBuilder) -> Result<Self> {
        Ok(TwoWayBlock {
            self_attn: Attention::new(dim, heads, 1, vb.pp("self_attn"))?,
            norm1: Norm::new(dim, 1e-5, vb.pp("norm1"))?,
            t2i: CrossAttention::new(dim, heads, 2, vb.pp("cross_attn_token_to_image"))?,
            norm2: Norm::new(dim, 1e-5, vb.pp("norm2"))?,
            mlp: Mlp {
                lin1: Lin::new(dim, mlp_dim, true, vb.pp("mlp.lin1"))?,
                lin2: Lin::new(mlp_dim, dim, true, vb.pp("mlp.lin2"))?,
            },
            norm3: Norm::new(dim, 1e-5, vb.pp("norm3"))?,
            i2t: CrossAttention::new(dim, heads, 2, vb.pp("cross_attn_image_to_token"))?,
            norm4: Norm::new(dim, 1e-5, vb.pp("norm4"))?,
            skip_first_layer_pe: skip,
        })
    }

    /// `queries (B, T, C)`, `keys (1, N, C)` shared by all prompts or
    /// `(B, N, C)`, with what the two cross-attentions know of them →
    /// `(queries (B, T, C), keys (B, N, C))`.
    fn forward(
        &self,
        queries: &Tensor,
        keys: &Tensor,
        query_pe: &Tensor,
        t2i_side: ImageSide,
        i2t_side: ImageSide,
    ) -> Result<(Tensor, Tensor)> {
        let queries = if self.skip_first_layer_pe {
            self.self_attn.forward(queries, queries, queries)?
        } else {
            let q = (queries + query_pe)?;
            (queries + self.self_attn.forward(&q, &q, queries)?)?
        };
        let queries = self.norm1.forward(&queries)?;
        let q = (&queries + query_pe)?;
        let attn = self.t2i.tokens_to_image(&q, t2i_side)?;
        let queries = self.norm2.forward(&(queries + attn)?)?;
        let queries = self
            .norm3
            .forward(&(&queries + self.mlp.forward(&queries)?)?)?;
        let q = (&queries + query_pe)?;
        let (a, vo) = self.i2t.image_to_tokens(i2t_side, &q, &queries)?;
        let keys = residual_attention_norm(keys, &a, &vo, &self.norm4)?;
        Ok((queries, keys))
    }
}

/// Image-side tensors that do not depend on the prompts, for one image
/// embedding and positional encoding.
#[derive(Debug)]
struct ImageCache {
    /// `(image id, pe id)` they were computed from.
    key: (TensorId, TensorId),
    /// First block with a batch-1 image: token→image keys and values, image→token queries.
    first: Option<(Tensor, Tensor, Tensor)>,
    /// Per block: token→image `pe W_kᵀ` and image→token `pe W_qᵀ + b_q`, per head.
    pe: Vec<(Tensor, Tensor)>,
    /// The final attention's `pe W_kᵀ`, per head.
    final_pe: Tensor,
}

/// The two-way transformer; names follow Meta's checkpoint below `mask_decoder.transformer.`.
#[derive(Debug)]
pub(crate) struct TwoWayTransformer {
    layers: Vec<TwoWayBlock>,
    final_attn: CrossAttention,
    norm_final: Norm,
    /// The image side of the last image decoded (the automatic mask
    /// generator decodes many batches of prompts on one embedding).
    cache: Mutex<Option<Arc<ImageCache>>>,
}

impl TwoWayTransformer {
    pub(crate) fn new(
        depth: usize,
        dim: usize,
        heads: usize,
        mlp_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let layers = (0..depth)
            .map(|i| TwoWayBlock::new(dim, heads, mlp_dim, i == 0, vb.pp("layers").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(TwoWayTransformer {
            layers,
            final_attn: CrossAttention::new(dim, heads, 2, vb.pp("final_attn_token_to_image"))?,
            norm_final: Norm::new(dim, 1e-5, vb.pp("norm_final_attn"))?,
            cache: Mutex::new(None),
        })
    }

    /// The prompt-independent image side of `image` and `pe`, from the
    /// cache when the same tensors were seen last.
    fn image_cache(&self, image: &Tensor, pe: &Tensor) -> Result<Arc<ImageCache>> {
        let key = (image.id(), pe.id());
        let mut slot = self
            .cache
            .lock()
            .map_err(|_| candle_core::Error::Msg("decoder cache lock poisoned".into()))?;
        if let Some(c) = slot.as_ref().filter(|c| c.key == key) {
            return Ok(Arc::clone(c));
        }
        let first = match (self.layers.first(), image.dim(0)? == 1) {
            (Some(l), true) => {
                let (k, v) = l.t2i.shared_kv(image, pe)?;
                Some((k, v, l.i2t.shared_q(image, pe)?))
            }
            _ => None,
        };
        let pe_proj = self
            .layers
            .iter()
            .map(|l| Ok((l.t2i.pe_keys(pe)?, l.i2t.pe_queries(pe)?)))
            .collect::<Result<Vec<_>>>()?;
        let c = Arc::new(ImageCache {
            key,
            first,
            pe: pe_proj,
            final_pe: self.final_attn.pe_keys(pe)?,
        });
        *slot = Some(Arc::clone(&c));
        Ok(c)
    }

    /// `image (1, N, C)` shared by all prompts (or `(B, N, C)`, one per prompt,
    /// as with mask inputs), `pe (1, N, C)`, `tokens (B, T, C)`
    /// → `(queries (B, T, C), keys (B, N, C))`.
    pub(crate) fn forward(
        &self,
        image: &Tensor,
        pe: &Tensor,
        tokens: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let b = tokens.dim(0)?;
        if image.dim(0)? != 1 && image.dim(0)? != b {
            candle_core::bail!(
                "two-way transformer: image batch {} for {b} prompts",
                image.dim(0)?
            )
        }
        let cache = self.image_cache(image, pe)?;
        let mut queries = tokens.clone();
        let mut keys = image.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let (q, k) = match (&cache.first, i, keys.dim(0)?) {
                (Some((k, v, q)), 0, 1) => layer.forward(
                    &queries,
                    &keys,
                    tokens,
                    ImageSide::SharedKv { k, v },
                    ImageSide::SharedQ { q },
                )?,
                _ => {
                    let (pk, pq) = cache.pe.get(i).ok_or_else(|| {
                        candle_core::Error::Msg("decoder cache: missing block".into())
                    })?;
                    if keys.dim(0)? != b {
                        keys = keys
                            .broadcast_as((b, keys.dim(1)?, keys.dim(2)?))?
                            .contiguous()?;
                    }
                    layer.forward(
                        &queries,
                        &keys,
                        tokens,
                        ImageSide::PerPrompt {
                            image: &keys,
                            pe_proj: pk,
                        },
                        ImageSide::PerPrompt {
                            image: &keys,
                            pe_proj: pq,
                        },
                    )?
                }
            };
            queries = q;
            keys = k;
        }
        if keys.dim(0)? != b {
            keys = keys
                .broadcast_as((b, keys.dim(1)?, keys.dim(2)?))?
                .contiguous()?;
        }
        let q = (&queries + tokens)?;
        let attn = self.final_attn.tokens_to_image(
            &q,
            ImageSide::PerPrompt {
                image: &keys,
                pe_proj: &cache.final_pe,
            },
        )?;
        let queries = self.norm_final.forward(&(queries + attn)?)?;
        Ok((queries, keys))
    }
}
