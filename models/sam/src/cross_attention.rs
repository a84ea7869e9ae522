//! The two-way transformer's cross-attentions between prompt tokens and
//! image tokens, arranged so the image side is projected once per image and
//! never split into heads per prompt (see [`CrossAttention`]).

use crate::layers::{softmax_dim1, softmax_last_dim, with_f32, Norm};
use crate::transformer::Attention;
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// What a cross-attention knows of the image side before the prompts come.
pub(crate) enum ImageSide<'a> {
    /// Every prompt sees the same image tokens: for token→image, the keys of
    /// `image + pe` and the values of `image`, per head `(H, N, d)`, computed once.
    SharedKv { k: &'a Tensor, v: &'a Tensor },
    /// Every prompt sees the same image tokens: for image→token, the queries
    /// of `image + pe` per head `(H, N, d)`, computed once.
    SharedQ { q: &'a Tensor },
    /// Image tokens per prompt `(B, N, C)`, and the projection of the
    /// positional encoding alone, per head `(H, N, d)` (token→image: `pe W_kᵀ`;
    /// image→token: `pe W_qᵀ + b_q`).
    PerPrompt {
        image: &'a Tensor,
        pe_proj: &'a Tensor,
    },
}

/// A cross-attention between the prompt tokens and the image tokens.
///
/// There are `N = g·g` image tokens (4096 for real SAM) but only `T` prompt
/// tokens (7 for a point prompt). When the image tokens are the same for
/// every prompt (the first block) their projections are computed once per
/// image. When they differ per prompt, projecting them (`N·C·C/2` per
/// projection and prompt) costs far more than pushing the few token-side
/// vectors through the same matrices, so the image-side projections are
/// folded into the token side. Per head `h`, with `W_h` the head's rows of a
/// projection and `x` the image tokens:
/// - token→image: `softmax(q_h ((x + pe) W_k,hᵀ + b_k,h)ᵀ) (x W_v,hᵀ + b_v,h)` is
///   `softmax((q_h W_k,h) xᵀ + q_h (pe W_k,hᵀ)ᵀ) x W_v,hᵀ + b_v,h`: the key
///   bias adds one constant per score row, which softmax ignores, and
///   attention rows sum to 1, which carries the value bias through;
/// - image→token: `Σ_h softmax(((x + pe) W_q,hᵀ + b_q,h) k_hᵀ) v_h W_o,hᵀ` is
///   `Σ_h softmax(x (W_q,hᵀ k_hᵀ) + (pe W_q,hᵀ + b_q,h) k_hᵀ) (v_h W_o,hᵀ)`, with
///   the output bias shared out over the heads (each head's weights sum to 1).
///
/// `pe W_kᵀ` and `pe W_qᵀ + b_q` do not depend on the prompts and are
/// computed once per image. The image tokens then meet only GEMMs against
/// `H·T` columns, and no image-sized tensor is split into heads. The results
/// equal the reference's up to f32 rounding order.
#[derive(Debug)]
pub(crate) struct CrossAttention {
    plain: Attention,
    dim: usize,
    /// `(H, d, C)`: the key projection's rows per head.
    wk_heads: Tensor,
    /// `(H, C, d)`: the value projection per head, transposed.
    wv_t_heads: Tensor,
    /// `(H, 1, d)`.
    bv_heads: Tensor,
    /// `(H, d, C)`: the query projection's rows per head.
    wq_heads: Tensor,
    /// `(H, d, C)`: the output projection's columns per head, transposed.
    wo_t_heads: Tensor,
    /// `(C)`: the output bias divided by the number of heads.
    bo_share: Tensor,
}

/// `(…, N, H·d) → (H, N, d)` for a batch-1 input.
fn heads_of(x: &Tensor, heads: usize) -> Result<Tensor> {
    let n = x.dim(x.rank() - 2)?;
    let c = x.dim(x.rank() - 1)?;
    x.reshape((n, heads, c / heads))?
        .transpose(0, 1)?
        .contiguous()
}

impl CrossAttention {
    pub(crate) fn new(dim: usize, heads: usize, downsample: usize, vb: VarBuilder) -> Result<Self> {
        let plain = Attention::new(dim, heads, downsample, vb.clone())?;
        let i = plain.internal;
        let d = i / heads;
        let w = |name: &str, shape: (usize, usize)| vb.pp(name).get(shape, "weight");
        let b = |name: &str, len: usize| vb.pp(name).get(len, "bias");
        let wk_heads = w("k_proj", (i, dim))?.reshape((heads, d, dim))?;
        let wv_t_heads = w("v_proj", (i, dim))?
            .reshape((heads, d, dim))?
            .transpose(1, 2)?
            .contiguous()?;
        let wq_heads = w("q_proj", (i, dim))?.reshape((heads, d, dim))?;
        let wo_t_heads = w("out_proj", (dim, i))?
            .reshape((dim, heads, d))?
            .permute((1, 2, 0))?
            .contiguous()?;
        Ok(CrossAttention {
            dim,
            wk_heads,
            wv_t_heads,
            bv_heads: b("v_proj", i)?.reshape((heads, 1, d))?,
            wq_heads,
            wo_t_heads,
            bo_share: (b("out_proj", dim)? / heads as f64)?,
            plain,
        })
    }

    fn heads(&self) -> usize {
        self.plain.heads
    }

    /// Keys of `image + pe` and values of `image` for a batch-1 image, per head `(H, N, d)`.
    pub(crate) fn shared_kv(&self, image: &Tensor, pe: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = self.heads();
        Ok((
            heads_of(&self.plain.k.forward(&image.broadcast_add(pe)?)?, h)?,
            heads_of(&self.plain.v.forward(image)?, h)?,
        ))
    }

    /// Queries of `image + pe` for a batch-1 image, per head `(H, N, d)`.
    pub(crate) fn shared_q(&self, image: &Tensor, pe: &Tensor) -> Result<Tensor> {
        heads_of(
            &self.plain.q.forward(&image.broadcast_add(pe)?)?,
            self.heads(),
        )
    }

    /// `pe W_kᵀ` per head `(H, N, d)` (token→image use).
    pub(crate) fn pe_keys(&self, pe: &Tensor) -> Result<Tensor> {
        let (n, c) = (pe.dim(1)?, pe.dim(2)?);
        let k = pe.reshape((n, c))?.matmul(self.plain.k.weight_t())?;
        heads_of(&k, self.heads())
    }

    /// `pe W_qᵀ + b_q` per head `(H, N, d)` (image→token use).
    pub(crate) fn pe_queries(&self, pe: &Tensor) -> Result<Tensor> {
        heads_of(&self.plain.q.forward(pe)?, self.heads())
    }

    /// Prompt tokens `q_in (B, T, C)` attend to the image tokens (keys
    /// `image + pe`, values `image`). Returns `(B, T, C)`.
    pub(crate) fn tokens_to_image(&self, q_in: &Tensor, side: ImageSide) -> Result<Tensor> {
        let (b, t, _) = q_in.dims3()?;
        let (h, c) = (self.heads(), self.dim);
        let d = self.plain.internal / h;
        let ht = h * t;
        // Scaled queries per head: (H, B·T, d).
        let q = (self.plain.q.forward(q_in)? / self.plain.scale())?
            .reshape((b * t, h, d))?
            .transpose(0, 1)?
            .contiguous()?;
        let o = match side {
            ImageSide::SharedKv { k, v } => {
                let a = softmax_last_dim(&q.matmul(&k.t()?)?)?;
                a.matmul(v)? // (H, B·T, d)
            }
            ImageSide::SharedQ { .. } => {
                candle_core::bail!("token→image attention given image queries")
            }
            ImageSide::PerPrompt { image, pe_proj } => {
                let n = image.dim(1)?;
                let qk = q
                    .matmul(&self.wk_heads)? // (H, B·T, C)
                    .reshape((h, b, t, c))?
                    .transpose(0, 1)?
                    .contiguous()?
                    .reshape((b, ht, c))?;
                let on_pe = q
                    .matmul(&pe_proj.t()?)? // (H, B·T, N)
                    .reshape((h, b, t, n))?
                    .transpose(0, 1)?
                    .contiguous()?
                    .reshape((b, ht, n))?;
                let scores = (qk.matmul(&image.t()?)? + on_pe)?;
                let a = softmax_last_dim(&scores)?;
                // U = A · image, then o_h = U_h W_v,hᵀ + b_v,h.
                a.matmul(image)?
                    .reshape((b, h, t, c))?
                    .transpose(0, 1)?
                    .contiguous()?
                    .reshape((h, b * t, c))?
                    .matmul(&self.wv_t_heads)?
                    .broadcast_add(&self.bv_heads)?
            }
        };
        let o = o
            .reshape((h, b, t, d))?
            .permute((1, 2, 0, 3))?
            .contiguous()?
            .reshape((b, t, h * d))?;
        self.plain.out.forward(&o)
    }

    /// Image tokens (queries `image + pe`) attend to the prompt tokens: keys
    /// `k_in (B, T, C)`, values `v_in (B, T, C)`. Returns the attention
    /// weights `A (B, H·T, N)` and the values through the output projection
    /// `V (B, H·T, C)`: the attention output is `Aᵀ·V` (see [`residual_attention_norm`]).
    ///
    /// Scores are laid out `(B, H·T, N)` (image tokens last), so the softmax
    /// over each head's `T` tokens runs along contiguous image rows.
    pub(crate) fn image_to_tokens(
        &self,
        side: ImageSide,
        k_in: &Tensor,
        v_in: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let (b, t, _) = k_in.dims3()?;
        let (h, c) = (self.heads(), self.dim);
        let d = self.plain.internal / h;
        let ht = h * t;
        // Scaled keys per head: (H, B·T, d).
        let k = (self.plain.k.forward(k_in)? / self.plain.scale())?
            .reshape((b * t, h, d))?
            .transpose(0, 1)?
            .contiguous()?;
        // k_h · (H, N, d)ᵀ → (H, B·T, N) → (B, H·T, N).
        let per_head = |qh: &Tensor| -> Result<Tensor> {
            let n = qh.dim(1)?;
            k.matmul(&qh.t()?)?
                .reshape((h, b, t, n))?
                .transpose(0, 1)?
                .contiguous()?
                .reshape((b, ht, n))
        };
        let scores = match side {
            ImageSide::SharedQ { q } => per_head(q)?,
            ImageSide::SharedKv { .. } => {
                candle_core::bail!("image→token attention given image keys")
            }
            ImageSide::PerPrompt { image, pe_proj } => {
                // k_h W_q,h: (H, B·T, C) → (B, H·T, C), against the image tokens.
                let kq = k
                    .matmul(&self.wq_heads)?
                    .reshape((h, b, t, c))?
                    .transpose(0, 1)?
                    .contiguous()?
                    .reshape((b, ht, c))?;
                (kq.matmul(&image.t()?)? + per_head(pe_proj)?)?
            }
        };
        let n = scores.dim(2)?;
        let a = softmax_dim1(&scores.reshape((b * h, t, n))?)?.reshape((b, ht, n))?;
        // v_h W_o,hᵀ + b_o / H: (H, B·T, C) → (B, H·T, C).
        let vo = self
            .plain
            .v
            .forward(v_in)?
            .reshape((b * t, h, d))?
            .transpose(0, 1)?
            .contiguous()?
            .matmul(&self.wo_t_heads)?
            .broadcast_add(&self.bo_share)?
            .reshape((h, b, t, c))?
            .transpose(0, 1)?
            .contiguous()?
            .reshape((b, ht, c))?;
        Ok((a, vo))
    }
}

/// `norm(image + Aᵀ·V)` per prompt, written once: `image (1 | B, N, C)` (the
/// residual), `a (B, H·T, N)` attention weights, `vo (B, H·T, C)` the
/// token-side values through the output projection. Each prompt's product
/// accumulates into its copy of the residual and is normalized in place, so
/// no other image-sized tensor is made.
pub(crate) fn residual_attention_norm(
    image: &Tensor,
    a: &Tensor,
    vo: &Tensor,
    norm: &Norm,
) -> Result<Tensor> {
    use rayon::prelude::*;
    use tog_nn::gemm::{matmul, MatRef, Threads};
    let (b, ht, n) = a.dims3()?;
    let c = vo.dim(2)?;
    let (ib, inn, ic) = image.dims3()?;
    if inn != n || ic != c || (ib != 1 && ib != b) {
        candle_core::bail!(
            "residual attention: image {:?}, weights {:?}, values {:?}",
            image.dims(),
            a.dims(),
            vo.dims()
        );
    }
    let mut out = with_f32(image, |img| {
        let mut v = Vec::with_capacity(b * n * c);
        for _ in 0..b / ib {
            v.extend_from_slice(img);
        }
        Ok(v)
    })?;
    with_f32(a, |a| {
        with_f32(vo, |vo| {
            out.par_chunks_mut(n * c)
                .enumerate()
                .try_for_each(|(p, dst)| -> Result<()> {
                    // Aᵀ of prompt p: (N, H·T) with row stride 1, column stride N.
                    let at = MatRef {
                        data: &a[p * ht * n..(p + 1) * ht * n],
                        rows: n,
                        cols: ht,
                        row_stride: 1,
                        col_stride: n,
                    };
                    let v = MatRef::row_major(&vo[p * ht * c..(p + 1) * ht * c], ht, c);
                    matmul(dst, c, true, at, v, Threads::Single)?;
                    norm.normalize_rows(dst)
                })
        })
    })?;
    Tensor::from_vec(out, (b, n, c), image.device())
}
