//! SAM's ViT image encoder (`ImageEncoderViT`), with query-chunked attention.
//!
//! Same weights and arithmetic as segment-anything; what differs is memory:
//! attention is evaluated a band of query rows at a time, so a global block of
//! ViT-L never holds the full `16 × 4096 × 4096` score tensor (1 GiB) — only
//! [`SCORE_CHUNK_ELEMS`] scores at once. The relative-position terms are added
//! by one fused pass over each band.

use crate::config::EncoderConfig;
use crate::layers::{gelu, Lin, Norm, Norm2d, PatchConv};
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};
use candle_nn::VarBuilder;

/// Upper bound on attention scores held at once per block (f32 elements, 128 MiB).
pub const SCORE_CHUNK_ELEMS: usize = 32 << 20;

/// `scores[b, i, x, kh, kw] + rel_h[b, i, x, kh] + rel_w[b, i, x, kw]`, in that order.
struct AddRelPos {
    bq: usize,
    kh: usize,
    kw: usize,
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let s = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s[a..b]),
        None => candle_core::bail!("relative positions: {what} must be contiguous"),
    }
}

impl CustomOp3 for AddRelPos {
    fn name(&self) -> &'static str {
        "sam-add-rel-pos"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let (a, rh, rw) = (
            contiguous(s1, l1, "scores")?,
            contiguous(s2, l2, "rel_h")?,
            contiguous(s3, l3, "rel_w")?,
        );
        let (kh, kw) = (self.kh, self.kw);
        let n = kh * kw;
        if a.len() != self.bq * n || rh.len() != self.bq * kh || rw.len() != self.bq * kw {
            candle_core::bail!("relative positions: inconsistent sizes");
        }
        let mut out = vec![0f32; a.len()];
        out.par_chunks_mut(n).enumerate().for_each(|(q, dst)| {
            let src = &a[q * n..(q + 1) * n];
            let h = &rh[q * kh..(q + 1) * kh];
            let w = &rw[q * kw..(q + 1) * kw];
            for (y, hy) in h.iter().enumerate() {
                let (d, s) = (&mut dst[y * kw..(y + 1) * kw], &src[y * kw..(y + 1) * kw]);
                for ((d, s), wx) in d.iter_mut().zip(s).zip(w) {
                    *d = *s + *hy + *wx;
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((self.bq, n))))
    }
}

/// `get_rel_pos` for equal query and key sizes: `R[i, j] = table[i - j + size - 1]`.
fn rel_table(size: usize, table: &Tensor) -> Result<Tensor> {
    let idx: Vec<u32> = (0..size)
        .flat_map(|i| (0..size).map(move |j| (i + size - 1 - j) as u32))
        .collect();
    let idx = Tensor::from_vec(idx, size * size, table.device())?;
    let hd = table.dim(1)?;
    table.index_select(&idx, 0)?.reshape((size, size, hd))
}

#[derive(Debug)]
struct Attention {
    qkv: Lin,
    proj: Lin,
    heads: usize,
    scale: f64,
    /// `(R_h, R_w)` as `(size, size, head_dim)`, transposed to `(size, head_dim, size)`.
    rel: Option<(Tensor, Tensor)>,
}

impl Attention {
    fn new(cfg: &EncoderConfig, size: usize, vb: VarBuilder) -> Result<Self> {
        let dim = cfg.embed_dim;
        let hd = dim / cfg.num_heads;
        let rel = if cfg.use_rel_pos {
            let h = vb.get((2 * size - 1, hd), "rel_pos_h")?;
            let w = vb.get((2 * size - 1, hd), "rel_pos_w")?;
            let t = |r: Tensor| -> Result<Tensor> { r.transpose(1, 2)?.contiguous() };
            Some((t(rel_table(size, &h)?)?, t(rel_table(size, &w)?)?))
        } else {
            None
        };
        Ok(Attention {
            qkv: Lin::new(dim, 3 * dim, cfg.qkv_bias, vb.pp("qkv"))?,
            proj: Lin::new(dim, dim, true, vb.pp("proj"))?,
            heads: cfg.num_heads,
            scale: 1.0 / (hd as f64).sqrt(),
            rel,
        })
    }

    /// `(B, H, W, C) → (B, H, W, C)`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let (nh, hd, n) = (self.heads, c / self.heads, h * w);
        let bh = b * nh;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, n, 3, nh, hd))?
            .permute((2, 0, 3, 1, 4))?
            .contiguous()?;
        let qkv = qkv.reshape((3, bh, n, hd))?;
        let (q, k, v) = (qkv.get(0)?, qkv.get(1)?, qkv.get(2)?);
        let kt = k.t()?;
        let rows_per_chunk = (SCORE_CHUNK_ELEMS / (bh * w * n).max(1)).clamp(1, h);
        let mut outs = Vec::with_capacity(h.div_ceil(rows_per_chunk));
        let mut r0 = 0;
        while r0 < h {
            let rows = rows_per_chunk.min(h - r0);
            let qc = q.narrow(1, r0 * w, rows * w)?;
            let scores = (&qc * self.scale)?.matmul(&kt)?;
            let scores = match &self.rel {
                Some((rh, rw)) => {
                    // rel_h[b, i, x, kh] = q[b, i, x, :] · R_h[r0 + i, kh, :]
                    let qr = qc
                        .reshape((bh, rows, w, hd))?
                        .transpose(0, 1)?
                        .contiguous()?
                        .reshape((rows, bh * w, hd))?;
                    let relh = qr.matmul(&rh.narrow(0, r0, rows)?)?;
                    let relh = relh
                        .reshape((rows, bh, w, h))?
                        .transpose(0, 1)?
                        .contiguous()?;
                    // rel_w[b, i, x, kw] = q[b, i, x, :] · R_w[x, kw, :]
                    let qw = qc
                        .reshape((bh, rows, w, hd))?
                        .permute((2, 0, 1, 3))?
                        .contiguous()?
                        .reshape((w, bh * rows, hd))?;
                    let relw = qw
                        .matmul(rw)?
                        .reshape((w, bh, rows, w))?
                        .permute((1, 2, 0, 3))?
                        .contiguous()?;
                    let op = AddRelPos {
                        bq: bh * rows * w,
                        kh: h,
                        kw: w,
                    };
                    scores
                        .apply_op3_no_bwd(&relh, &relw, &op)?
                        .reshape((bh, rows * w, n))?
                }
                None => scores,
            };
            let p = candle_nn::ops::softmax_last_dim(&scores)?;
            outs.push(p.matmul(&v)?);
            r0 += rows;
        }
        let out = if outs.len() == 1 {
            outs.remove(0)
        } else {
            Tensor::cat(&outs, 1)?
        };
        let out = out
            .reshape((b, nh, h, w, hd))?
            .permute((0, 2, 3, 1, 4))?
            .contiguous()?
            .reshape((b, h, w, c))?;
        self.proj.forward(&out)
    }
}

#[derive(Debug)]
struct Block {
    norm1: Norm,
    attn: Attention,
    norm2: Norm,
    lin1: Lin,
    lin2: Lin,
    window: usize,
}

fn window_partition(x: &Tensor, ws: usize) -> Result<(Tensor, (usize, usize))> {
    let (b, h, w, c) = x.dims4()?;
    let (ph, pw) = ((ws - h % ws) % ws, (ws - w % ws) % ws);
    let mut x = x.clone();
    if ph > 0 {
        x = x.pad_with_zeros(1, 0, ph)?;
    }
    if pw > 0 {
        x = x.pad_with_zeros(2, 0, pw)?;
    }
    let (hp, wp) = (h + ph, w + pw);
    let win = x
        .reshape((b, hp / ws, ws, wp / ws, ws, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .contiguous()?
        .reshape((b * (hp / ws) * (wp / ws), ws, ws, c))?;
    Ok((win, (hp, wp)))
}

fn window_unpartition(
    win: &Tensor,
    ws: usize,
    (hp, wp): (usize, usize),
    (h, w): (usize, usize),
) -> Result<Tensor> {
    let c = win.dim(3)?;
    let b = win.dim(0)? / ((hp / ws) * (wp / ws));
    let x = win
        .reshape((b, hp / ws, wp / ws, ws, ws, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .contiguous()?
        .reshape((b, hp, wp, c))?;
    if hp > h || wp > w {
        x.narrow(1, 0, h)?.narrow(2, 0, w)?.contiguous()
    } else {
        Ok(x)
    }
}

impl Block {
    fn new(cfg: &EncoderConfig, window: usize, vb: VarBuilder) -> Result<Self> {
        let dim = cfg.embed_dim;
        let size = if window == 0 { cfg.grid() } else { window };
        Ok(Block {
            norm1: Norm::new(dim, 1e-6, vb.pp("norm1"))?,
            attn: Attention::new(cfg, size, vb.pp("attn"))?,
            norm2: Norm::new(dim, 1e-6, vb.pp("norm2"))?,
            lin1: Lin::new(dim, dim * cfg.mlp_ratio, true, vb.pp("mlp.lin1"))?,
            lin2: Lin::new(dim * cfg.mlp_ratio, dim, true, vb.pp("mlp.lin2"))?,
            window,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (_, h, w, _) = x.dims4()?;
        let y = self.norm1.forward(x)?;
        let y = if self.window > 0 {
            let (win, pad) = window_partition(&y, self.window)?;
            window_unpartition(&self.attn.forward(&win)?, self.window, pad, (h, w))?
        } else {
            self.attn.forward(&y)?
        };
        let x = (x + y)?;
        let m = self
            .lin2
            .forward(&gelu(&self.lin1.forward(&self.norm2.forward(&x)?)?)?)?;
        x + m
    }
}

/// The ViT-B/L/H image encoder of SAM. Tensor names follow Meta's checkpoint
/// below `image_encoder.` (`patch_embed.proj`, `pos_embed`, `blocks.{i}`, `neck.{0..3}`).
#[derive(Debug)]
pub struct ImageEncoderViT {
    patch_embed: PatchConv,
    pos_embed: Option<Tensor>,
    blocks: Vec<Block>,
    neck0: Lin,
    neck1: Norm2d,
    neck2: candle_nn::Conv2d,
    neck3: Norm2d,
    cfg: EncoderConfig,
}

impl ImageEncoderViT {
    /// Builds the encoder from `vb` (the `image_encoder` prefix).
    pub fn new(cfg: &EncoderConfig, vb: VarBuilder) -> Result<Self> {
        let g = cfg.grid();
        let pos_embed = if cfg.use_abs_pos {
            Some(vb.get((1, g, g, cfg.embed_dim), "pos_embed")?)
        } else {
            None
        };
        let blocks = (0..cfg.depth)
            .map(|i| {
                let window = if cfg.global_attn_indexes.contains(&i) {
                    0
                } else {
                    cfg.window_size
                };
                Block::new(cfg, window, vb.pp("blocks").pp(i))
            })
            .collect::<Result<Vec<_>>>()?;
        let w0 = vb.get((cfg.out_chans, cfg.embed_dim, 1, 1), "neck.0.weight")?;
        let neck0 = Lin::from_weight(&w0.reshape((cfg.out_chans, cfg.embed_dim))?)?;
        let conv = candle_nn::Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        Ok(ImageEncoderViT {
            patch_embed: PatchConv::new(
                cfg.in_chans,
                cfg.embed_dim,
                cfg.patch_size,
                vb.pp("patch_embed.proj"),
            )?,
            pos_embed,
            blocks,
            neck0,
            neck1: Norm2d::new(cfg.out_chans, 1e-6, vb.pp("neck.1"))?,
            neck2: candle_nn::conv2d_no_bias(
                cfg.out_chans,
                cfg.out_chans,
                3,
                conv,
                vb.pp("neck.2"),
            )?,
            neck3: Norm2d::new(cfg.out_chans, 1e-6, vb.pp("neck.3"))?,
            cfg: cfg.clone(),
        })
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    /// `(B, 3, S, S) → (B, out_chans, S/16, S/16)`: normalised, padded images to embeddings.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let s = self.cfg.img_size;
        let (_, c, h, w) = x.dims4()?;
        if (c, h, w) != (self.cfg.in_chans, s, s) || x.dtype() != DType::F32 {
            candle_core::bail!(
                "image encoder: input {:?} {:?} is not (B, {}, {s}, {s}) f32",
                x.dims(),
                x.dtype(),
                self.cfg.in_chans
            );
        }
        let mut x = self.patch_embed.forward(x)?;
        if let Some(p) = &self.pos_embed {
            x = x.broadcast_add(p)?;
        }
        for b in &self.blocks {
            x = b.forward(&x)?;
        }
        let x = self.neck1.forward_channels_last(&self.neck0.forward(&x)?)?;
        let x = x.permute((0, 3, 1, 2))?.contiguous()?.apply(&self.neck2)?;
        let x = self
            .neck3
            .forward_channels_last(&x.permute((0, 2, 3, 1))?.contiguous()?)?;
        x.permute((0, 3, 1, 2))?.contiguous()
    }
}
