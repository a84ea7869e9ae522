//! The DINO v1 ViT: patch embedding (with a stride override), position
//! embeddings interpolated as AffCorrs does, pre-norm blocks, taps.
//!
//! Key names are the torch-hub / timm ones (`cls_token`, `pos_embed`,
//! `patch_embed.proj`, `blocks.{i}.{norm1,attn.qkv,attn.proj,norm2,mlp.fc1,mlp.fc2}`,
//! `norm`), so `timm/vit_small_patch8_224.dino`'s safetensors and
//! `dino_deitsmall8_pretrain.pth` both load as they are.
//!
//! Block (DINO `vision_transformer.Block`, timm `Block` without layer scale):
//! `x += proj(attn(norm1(x)))`, `x += fc2(gelu(fc1(norm2(x))))`, exact GELU.

use crate::dino::attention::{attention, AttentionProbs, Shape};
use crate::dino::config::DinoConfig;
use crate::dino::pos_embed::interpolate_patch_pos_embed;
use candle_core::{bail, DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;
use tog_nn::dense::{add_bias_assign, to_vec, LayerNorm, Linear};
use tog_nn::fastmath::gelu_in_place as gelu;

/// What to return from one block (builder: `BlockTap::new(11).key().cls_attention()`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BlockTap {
    /// Block index, `0..depth`.
    pub block: usize,
    /// The `query` facet, `(B, heads, T, head_dim)`.
    pub query: bool,
    /// The `key` facet, `(B, heads, T, head_dim)`.
    pub key: bool,
    /// The `value` facet, `(B, heads, T, head_dim)`.
    pub value: bool,
    /// The block's output tokens, `(B, T, D)` (the reference's `token` facet).
    pub token: bool,
    /// Attention probabilities `softmax(q kᵀ / √head_dim)`.
    pub attention: AttentionProbs,
}

impl BlockTap {
    /// A tap on block `block` returning nothing yet.
    pub fn new(block: usize) -> Self {
        Self {
            block,
            ..Self::default()
        }
    }
    /// Also return the queries.
    pub fn query(mut self) -> Self {
        self.query = true;
        self
    }
    /// Also return the keys.
    pub fn key(mut self) -> Self {
        self.key = true;
        self
    }
    /// Also return the values.
    pub fn value(mut self) -> Self {
        self.value = true;
        self
    }
    /// Also return the output tokens.
    pub fn token(mut self) -> Self {
        self.token = true;
        self
    }
    /// Also return attention probabilities of the given kind.
    pub fn attention(mut self, kind: AttentionProbs) -> Self {
        self.attention = kind;
        self
    }
}

/// The facets one tapped block returned (each `None` unless asked for).
/// `T = 1 + nh·nw` tokens, CLS first, then patches row-major over the grid.
#[derive(Clone, Debug)]
pub struct BlockFeatures {
    /// Block index.
    pub block: usize,
    /// `(B, heads, T, head_dim)`, as the reference's `_get_hook('query')`.
    pub query: Option<Tensor>,
    /// `(B, heads, T, head_dim)`, as `_get_hook('key')`.
    pub key: Option<Tensor>,
    /// `(B, heads, T, head_dim)`, as `_get_hook('value')`.
    pub value: Option<Tensor>,
    /// `(B, T, D)` block output.
    pub token: Option<Tensor>,
    /// `(B, heads, T)` for [`AttentionProbs::ClsRow`] (row 0 of the `Full` matrix,
    /// CLS column included), `(B, heads, T, T)` for [`AttentionProbs::Full`].
    pub attention: Option<Tensor>,
}

/// Result of [`Dino::forward_taps`].
#[derive(Clone, Debug)]
pub struct DinoFeatures {
    /// Token grid `(nh, nw)`: `1 + (H − p) / stride`, `1 + (W − p) / stride`.
    pub grid: (usize, usize),
    /// The tapped blocks, in block order.
    pub blocks: Vec<BlockFeatures>,
}

impl DinoFeatures {
    /// The features of block `block`, if it was tapped.
    pub fn block(&self, block: usize) -> Option<&BlockFeatures> {
        self.blocks.iter().find(|b| b.block == block)
    }
}

/// The embedding stages of one [`Dino::forward_taps_embedded`] pass.
#[derive(Clone, Debug)]
pub struct DinoEmbedding {
    /// The patch convolution's output at the pass's stride, `(B, N, D)`
    /// (DINO's `patch_embed(x)`: patches row-major over the grid).
    pub patch_embed: Tensor,
    /// The tokens entering block 0, `(B, T, D)`: CLS token, then the patches,
    /// plus the (interpolated) position embeddings (DINO's `prepare_tokens`).
    pub tokens: Tensor,
}

/// One pre-norm transformer block (`blocks.{i}`).
#[derive(Clone, Debug)]
struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
}

/// Activation buffers reused by every block of a forward pass.
#[derive(Default)]
struct Scratch {
    h: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    proj: Vec<f32>,
    mlp: Vec<f32>,
}

impl Block {
    fn new(c: &DinoConfig, vb: VarBuilder) -> Result<Self> {
        let (d, eps) = (c.embed_dim, c.layer_norm_eps as f32);
        Ok(Self {
            norm1: LayerNorm::load(d, eps, vb.pp("norm1"))?,
            qkv: Linear::load(d, 3 * d, true, vb.pp("attn").pp("qkv"))?,
            proj: Linear::load(d, d, true, vb.pp("attn").pp("proj"))?,
            norm2: LayerNorm::load(d, eps, vb.pp("norm2"))?,
            fc1: Linear::load(d, c.mlp_dim, true, vb.pp("mlp").pp("fc1"))?,
            fc2: Linear::load(c.mlp_dim, d, true, vb.pp("mlp").pp("fc2"))?,
        })
    }

    /// `x`: `(batch·seq) × D`, updated in place. Returns the tapped facets when `tap` is set.
    fn forward(
        &self,
        x: &mut [f32],
        t: &mut Scratch,
        shape: Shape,
        tap: Option<&BlockTap>,
    ) -> Result<Option<BlockFeatures>> {
        let rows = shape.batch * shape.seq;
        self.norm1.forward_into(x, &mut t.h)?;
        self.qkv.forward_into(&t.h, rows, &mut t.qkv)?;
        let probs_kind = tap.map_or(AttentionProbs::None, |tp| tp.attention);
        let probs = attention(&t.qkv, shape, probs_kind, &mut t.attn)?;
        // proj, fc1 and fc2 add their bias in the pass that follows them
        // (residual sum, GELU) rather than in a fill of their output.
        self.proj
            .forward_into_unbiased(&t.attn, rows, &mut t.proj)?;
        add_bias_assign(x, &t.proj, self.proj.bias())?;
        self.norm2.forward_into(x, &mut t.h)?;
        self.fc1.forward_into_unbiased(&t.h, rows, &mut t.mlp)?;
        let (hidden, b1) = (self.fc1.out_dim(), self.fc1.bias());
        t.mlp
            .par_chunks_mut(hidden * (1usize << 14).div_ceil(hidden))
            .for_each(|c| {
                if let Some(b) = b1 {
                    for r in c.chunks_exact_mut(hidden) {
                        r.iter_mut().zip(b).for_each(|(v, &bv)| *v += bv);
                    }
                }
                gelu(c)
            });
        self.fc2.forward_into_unbiased(&t.mlp, rows, &mut t.proj)?;
        add_bias_assign(x, &t.proj, self.fc2.bias())?;
        let Some(tap) = tap else { return Ok(None) };
        let (b, n, hh, hd) = (shape.batch, shape.seq, shape.heads, shape.head_dim);
        let facet = |which: usize| -> Result<Tensor> {
            let w = hh * hd;
            let mut v = Vec::with_capacity(b * n * w);
            for bi in 0..b {
                for h in 0..hh {
                    for tok in 0..n {
                        let at = (bi * n + tok) * 3 * w + which * w + h * hd;
                        v.extend_from_slice(&t.qkv[at..at + hd]);
                    }
                }
            }
            Tensor::from_vec(v, (b, hh, n, hd), &Device::Cpu)
        };
        let attention = match (probs_kind, probs) {
            (AttentionProbs::ClsRow, Some(p)) => {
                Some(Tensor::from_vec(p, (b, hh, n), &Device::Cpu)?)
            }
            (AttentionProbs::Full, Some(p)) => {
                Some(Tensor::from_vec(p, (b, hh, n, n), &Device::Cpu)?)
            }
            _ => None,
        };
        Ok(Some(BlockFeatures {
            block: tap.block,
            query: tap.query.then(|| facet(0)).transpose()?,
            key: tap.key.then(|| facet(1)).transpose()?,
            value: tap.value.then(|| facet(2)).transpose()?,
            token: tap
                .token
                .then(|| Tensor::from_vec(x.to_vec(), (b, n, hh * hd), &Device::Cpu))
                .transpose()?,
            attention,
        }))
    }
}

/// DINO v1 ViT with a patch-stride override and taps on any block.
#[derive(Clone, Debug)]
pub struct Dino {
    cfg: DinoConfig,
    /// The `p × p` patch convolution as a product over `(c, ky, kx)`-ordered patches.
    patch_embed: Linear,
    cls_token: Vec<f32>,
    /// `(1 + G²) × D`.
    pos_embed: Vec<f32>,
    blocks: Vec<Block>,
    norm: LayerNorm,
}

impl Dino {
    /// Loads every tensor from `vb` (un-prefixed timm / torch-hub names); a
    /// missing or mis-shaped tensor is an error naming it.
    pub fn new(cfg: &DinoConfig, vb: VarBuilder) -> Result<Self> {
        let (d, p, g, ch) = (cfg.embed_dim, cfg.patch_size, cfg.pos_grid, cfg.in_chans);
        if d == 0 || cfg.num_heads == 0 || d % cfg.num_heads != 0 || p == 0 || g == 0 {
            bail!("DINO config {cfg:?}: embed_dim must be a positive multiple of num_heads, patch and grid positive");
        }
        let proj = vb.pp("patch_embed").pp("proj");
        let weight = to_vec(&proj.get((d, ch, p, p), "weight")?)?;
        let bias = to_vec(&proj.get(d, "bias")?)?;
        Ok(Self {
            patch_embed: Linear::from_parts(weight, Some(bias), ch * p * p, d)?,
            cls_token: to_vec(&vb.get((1, 1, d), "cls_token")?)?,
            pos_embed: to_vec(&vb.get((1, 1 + g * g, d), "pos_embed")?)?,
            blocks: (0..cfg.depth)
                .map(|i| Block::new(cfg, vb.pp("blocks").pp(i)))
                .collect::<Result<_>>()?,
            norm: LayerNorm::load(d, cfg.layer_norm_eps as f32, vb.pp("norm"))?,
            cfg: cfg.clone(),
        })
    }

    /// The configuration the model was built with.
    pub fn config(&self) -> &DinoConfig {
        &self.cfg
    }

    /// Token grid `(nh, nw)` for an `h × w` input at `stride` (floor rule of the
    /// convolution); errors when the image is smaller than a patch or `stride`
    /// does not divide the patch size (the reference asserts the same).
    pub fn grid(&self, (h, w): (usize, usize), stride: usize) -> Result<(usize, usize)> {
        let p = self.cfg.patch_size;
        if stride == 0 || !p.is_multiple_of(stride) {
            bail!("DINO: stride {stride} must divide the patch size {p}");
        }
        if h < p || w < p {
            bail!("DINO: a {h}x{w} image is smaller than one {p}x{p} patch");
        }
        Ok((1 + (h - p) / stride, 1 + (w - p) / stride))
    }

    /// Tokens after the patch embedding, CLS token and position embeddings:
    /// `(B·T) × D`, with `T = 1 + nh·nw`; and the patch embedding alone
    /// (`(B·nh·nw) × D`).
    #[allow(clippy::type_complexity)]
    fn embed(
        &self,
        pixels: &Tensor,
        stride: usize,
    ) -> Result<(usize, (usize, usize), Vec<f32>, Vec<f32>)> {
        let (b, ch, h, w) = pixels.dims4()?;
        if ch != self.cfg.in_chans {
            bail!(
                "DINO input is {:?}, expected (B, {}, H, W)",
                pixels.dims(),
                self.cfg.in_chans
            );
        }
        let (nh, nw) = self.grid((h, w), stride)?;
        let (p, d, g) = (self.cfg.patch_size, self.cfg.embed_dim, self.cfg.pos_grid);
        let px = to_vec(pixels)?;
        let k = ch * p * p;
        let np = nh * nw;
        let mut patches = vec![0.0f32; b * np * k];
        patches
            .par_chunks_mut(k)
            .enumerate()
            .for_each(|(row, dst)| {
                let (bi, cell) = (row / np, row % np);
                let (y0, x0) = ((cell / nw) * stride, (cell % nw) * stride);
                for c in 0..ch {
                    for ky in 0..p {
                        let src = ((bi * ch + c) * h + y0 + ky) * w + x0;
                        let at = (c * p + ky) * p;
                        dst[at..at + p].copy_from_slice(&px[src..src + p]);
                    }
                }
            });
        let emb = self.patch_embed.forward(&patches, b * np)?;
        let pos_patch = interpolate_patch_pos_embed(&self.pos_embed[d..], g, d, (nh, nw), (h, w))?;
        let seq = np + 1;
        let mut x = Vec::with_capacity(b * seq * d);
        for bi in 0..b {
            x.extend(
                self.cls_token
                    .iter()
                    .zip(&self.pos_embed[..d])
                    .map(|(a, b)| a + b),
            );
            x.extend(
                emb[bi * np * d..(bi + 1) * np * d]
                    .iter()
                    .zip(&pos_patch)
                    .map(|(a, b)| a + b),
            );
        }
        Ok((b, (nh, nw), x, emb))
    }

    fn shape(&self, batch: usize, seq: usize) -> Shape {
        Shape {
            batch,
            seq,
            heads: self.cfg.num_heads,
            head_dim: self.cfg.head_dim(),
        }
    }

    /// `(B, C, H, W)` normalized pixels → the facets `taps` ask for, running the
    /// patch convolution at `stride` (AffCorrs: 4; the model's own: the patch
    /// size) and stopping after the last tapped block. At most one tap per block.
    pub fn forward_taps(
        &self,
        pixels: &Tensor,
        stride: usize,
        taps: &[BlockTap],
    ) -> Result<DinoFeatures> {
        self.run_taps(pixels, stride, taps, false)
            .map(|(features, _)| features)
    }

    /// [`Self::forward_taps`], also returning the embedding stages (the patch
    /// convolution's output and the tokens entering block 0), for parity checks.
    pub fn forward_taps_embedded(
        &self,
        pixels: &Tensor,
        stride: usize,
        taps: &[BlockTap],
    ) -> Result<(DinoFeatures, DinoEmbedding)> {
        let (features, embedding) = self.run_taps(pixels, stride, taps, true)?;
        let embedding =
            embedding.ok_or_else(|| candle_core::Error::Msg("DINO: no embedding kept".into()))?;
        Ok((features, embedding))
    }

    fn run_taps(
        &self,
        pixels: &Tensor,
        stride: usize,
        taps: &[BlockTap],
        keep_embedding: bool,
    ) -> Result<(DinoFeatures, Option<DinoEmbedding>)> {
        let mut order: Vec<&BlockTap> = taps.iter().collect();
        order.sort_by_key(|t| t.block);
        if let Some(bad) = order.iter().find(|t| t.block >= self.cfg.depth) {
            bail!(
                "DINO: tap on block {} but the model has {} blocks",
                bad.block,
                self.cfg.depth
            );
        }
        if order.windows(2).any(|w| w[0].block == w[1].block) {
            bail!("DINO: two taps on the same block; merge them into one BlockTap");
        }
        let (b, grid, mut x, emb) = self.embed(pixels, stride)?;
        let shape = self.shape(b, 1 + grid.0 * grid.1);
        let d = self.cfg.embed_dim;
        let embedding = if keep_embedding {
            Some(DinoEmbedding {
                patch_embed: Tensor::from_vec(emb, (b, grid.0 * grid.1, d), &Device::Cpu)?,
                tokens: Tensor::from_vec(x.clone(), (b, shape.seq, d), &Device::Cpu)?,
            })
        } else {
            None
        };
        let last = order.last().map_or(0, |t| t.block + 1);
        let mut t = Scratch::default();
        let mut blocks = Vec::with_capacity(order.len());
        let mut next = order.iter().peekable();
        for (i, blk) in self.blocks[..last].iter().enumerate() {
            let tap = next.next_if(|tp| tp.block == i).copied();
            if let Some(f) = blk.forward(&mut x, &mut t, shape, tap)? {
                blocks.push(f);
            }
        }
        Ok((DinoFeatures { grid, blocks }, embedding))
    }

    /// `(B, C, H, W)` → `(B, T, D)`: every block, then the final `norm` (timm's
    /// `forward_features`; DINO's `get_intermediate_layers(x, 1)`).
    pub fn forward_features(&self, pixels: &Tensor, stride: usize) -> Result<Tensor> {
        let (b, grid, mut x, _) = self.embed(pixels, stride)?;
        let seq = 1 + grid.0 * grid.1;
        let shape = self.shape(b, seq);
        let mut t = Scratch::default();
        for blk in &self.blocks {
            blk.forward(&mut x, &mut t, shape, None)?;
        }
        let y = self.norm.forward(&x)?;
        Tensor::from_vec(y, (b, seq, self.cfg.embed_dim), &Device::Cpu)?.to_dtype(DType::F32)
    }
}
