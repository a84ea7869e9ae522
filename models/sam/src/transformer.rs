//! SAM's two-way transformer (`TwoWayTransformer`), with the image side of
//! the first block computed once for a whole batch of prompts.
//!
//! For prompts without a mask input every prompt sees the same image
//! embedding and positional encoding, so in the first block the key/value
//! projections of the token→image attention and the query projection of the
//! image→token attention are identical across prompts. They are computed once
//! (batch 1) and the attention products are arranged so that the shared
//! operand is one GEMM operand for all prompts. The arithmetic per prompt is
//! the reference's.

use crate::layers::{Lin, Norm};
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// One attention layer with optional downsampled internal width.
#[derive(Debug)]
pub(crate) struct Attention {
    q: Lin,
    k: Lin,
    v: Lin,
    out: Lin,
    heads: usize,
    internal: usize,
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
    fn new(dim: usize, heads: usize, downsample: usize, vb: VarBuilder) -> Result<Self> {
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

    fn scale(&self) -> f64 {
        ((self.internal / self.heads) as f64).sqrt()
    }

    /// Plain attention, every operand per prompt: `(B, Nq, C), (B, Nk, C), (B, Nk, C) → (B, Nq, C)`.
    fn forward(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let q = split(&self.q.forward(q)?, self.heads)?;
        let k = split(&self.k.forward(k)?, self.heads)?;
        let v = split(&self.v.forward(v)?, self.heads)?;
        let a = (q.matmul(&k.t()?)? / self.scale())?;
        let a = candle_nn::ops::softmax_last_dim(&a)?;
        self.out.forward(&merge(&a.matmul(&v)?)?)
    }

    /// Per-prompt queries `(B, T, C)` against keys/values shared by all prompts `(1, N, C)`.
    fn forward_shared_kv(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let (b, t, _) = q.dims3()?;
        let (h, d) = (self.heads, self.internal / self.heads);
        // (B, T, h, d) → (h, B·T, d)
        let qh = self
            .q
            .forward(q)?
            .reshape((b * t, h, d))?
            .transpose(0, 1)?
            .contiguous()?;
        let kh = split(&self.k.forward(k)?, h)?.squeeze(0)?; // (h, N, d)
        let vh = split(&self.v.forward(v)?, h)?.squeeze(0)?;
        let a = (qh.matmul(&kh.t()?)? / self.scale())?;
        let a = candle_nn::ops::softmax_last_dim(&a)?;
        let o = a.matmul(&vh)?; // (h, B·T, d)
        let o = o.transpose(0, 1)?.contiguous()?.reshape((b, t, h * d))?;
        self.out.forward(&o)
    }

    /// Queries shared by all prompts `(1, N, C)` against per-prompt keys/values `(B, T, C)`.
    fn forward_shared_q(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let (b, t, _) = k.dims3()?;
        let n = q.dim(1)?;
        let (h, d) = (self.heads, self.internal / self.heads);
        let qh = split(&self.q.forward(q)?, h)?.squeeze(0)?; // (h, N, d)
                                                             // (B, T, h, d) → (h, d, B·T)
        let kh = self
            .k
            .forward(k)?
            .reshape((b * t, h, d))?
            .permute((1, 2, 0))?
            .contiguous()?;
        let vh = split(&self.v.forward(v)?, h)?; // (B, h, T, d)
        let a = (qh.matmul(&kh)? / self.scale())?.reshape((h, n, b, t))?;
        let a = candle_nn::ops::softmax_last_dim(&a)?;
        let a = a.permute((2, 0, 1, 3))?.contiguous()?; // (B, h, N, T)
        self.out.forward(&merge(&a.matmul(&vh)?)?)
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
    t2i: Attention,
    norm2: Norm,
    mlp: Mlp,
    norm3: Norm,
    i2t: Attention,
    norm4: Norm,
    skip_first_layer_pe: bool,
}

/// The image-side state: shared by all prompts (batch 1) or per prompt.
enum Keys {
    Shared(Tensor),
    PerPrompt(Tensor),
}

impl TwoWayBlock {
    fn new(dim: usize, heads: usize, mlp_dim: usize, skip: bool, vb: VarBuilder) -> Result<Self> {
        Ok(TwoWayBlock {
            self_attn: Attention::new(dim, heads, 1, vb.pp("self_attn"))?,
            norm1: Norm::new(dim, 1e-5, vb.pp("norm1"))?,
            t2i: Attention::new(dim, heads, 2, vb.pp("cross_attn_token_to_image"))?,
            norm2: Norm::new(dim, 1e-5, vb.pp("norm2"))?,
            mlp: Mlp {
                lin1: Lin::new(dim, mlp_dim, true, vb.pp("mlp.lin1"))?,
                lin2: Lin::new(mlp_dim, dim, true, vb.pp("mlp.lin2"))?,
            },
            norm3: Norm::new(dim, 1e-5, vb.pp("norm3"))?,
            i2t: Attention::new(dim, heads, 2, vb.pp("cross_attn_image_to_token"))?,
            norm4: Norm::new(dim, 1e-5, vb.pp("norm4"))?,
            skip_first_layer_pe: skip,
        })
    }

    fn forward(
        &self,
        queries: &Tensor,
        keys: Keys,
        query_pe: &Tensor,
        key_pe: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let queries = if self.skip_first_layer_pe {
            self.self_attn.forward(queries, queries, queries)?
        } else {
            let q = (queries + query_pe)?;
            (queries + self.self_attn.forward(&q, &q, queries)?)?
        };
        let queries = self.norm1.forward(&queries)?;
        let q = (&queries + query_pe)?;
        let (keys, shared) = match keys {
            Keys::Shared(k) => (k, true),
            Keys::PerPrompt(k) => (k, false),
        };
        let k = keys.broadcast_add(key_pe)?;
        let attn = if shared {
            self.t2i.forward_shared_kv(&q, &k, &keys)?
        } else {
            self.t2i.forward(&q, &k, &keys)?
        };
        let queries = self.norm2.forward(&(queries + attn)?)?;
        let queries = self
            .norm3
            .forward(&(&queries + self.mlp.forward(&queries)?)?)?;
        let q = (&queries + query_pe)?;
        let attn = if shared {
            self.i2t.forward_shared_q(&k, &q, &queries)?
        } else {
            self.i2t.forward(&k, &q, &queries)?
        };
        let keys = self.norm4.forward(&keys.broadcast_add(&attn)?)?;
        Ok((queries, keys))
    }
}

/// The two-way transformer; names follow Meta's checkpoint below `mask_decoder.transformer.`.
#[derive(Debug)]
pub(crate) struct TwoWayTransformer {
    layers: Vec<TwoWayBlock>,
    final_attn: Attention,
    norm_final: Norm,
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
            final_attn: Attention::new(dim, heads, 2, vb.pp("final_attn_token_to_image"))?,
            norm_final: Norm::new(dim, 1e-5, vb.pp("norm_final_attn"))?,
        })
    }

    /// `image (1, N, C)` shared by all prompts, `pe (1, N, C)`, `tokens (B, T, C)`
    /// → `(queries (B, T, C), keys (B, N, C))`.
    pub(crate) fn forward(
        &self,
        image: &Tensor,
        pe: &Tensor,
        tokens: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let b = tokens.dim(0)?;
        let mut queries = tokens.clone();
        let mut keys = Keys::Shared(image.clone());
        for layer in &self.layers {
            let (q, k) = layer.forward(&queries, keys, tokens, pe)?;
            queries = q;
            keys = Keys::PerPrompt(k);
        }
        let keys = match keys {
            Keys::PerPrompt(k) if k.dim(0)? == b => k,
            Keys::PerPrompt(k) | Keys::Shared(k) => {
                k.broadcast_as((b, k.dim(1)?, k.dim(2)?))?.contiguous()?
            }
        };
        let q = (&queries + tokens)?;
        let k = keys.broadcast_add(pe)?;
        let attn = self.final_attn.forward(&q, &k, &keys)?;
        let queries = self.norm_final.forward(&(queries + attn)?)?;
        Ok((queries, keys))
    }
}
