//! SAM's ViT image encoder (`ImageEncoderViT`) on plain row-major buffers.
//!
//! Same weights and arithmetic as segment-anything; what differs is how the
//! work is laid out. Tokens stay a `(H·W) × C` buffer through all blocks.
//! The dense layers run as one single-threaded GEMM per block of
//! `ROW_BLOCK` token rows, rayon spreading the blocks over the cores, with
//! the layer norm before and the GELU / bias / residual after fused into the
//! same task (the MLP's hidden activation never leaves the task). Attention
//! runs per window (windowed blocks) or per band of grid rows (global
//! blocks), head by head: the score block (at most `64 × 4096` for ViT-L's
//! global blocks, 1 MiB) gets the decomposed relative positions and the
//! softmax in one pass, and `p·v` is written straight into its head's
//! columns. Window padding exists only as keys (`k`, `v` of a zero token:
//! the biases); padded queries, whose outputs segment-anything discards,
//! are not computed.

use crate::config::EncoderConfig;
use crate::fastmath;
use crate::layers::{Dense, Lin, Norm, Norm2d, PatchConv};
use candle_core::{DType, Result, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;
use std::cell::RefCell;
use tog_nn::fastmath::{gelu_in_place, gelu_shifted_in_place};
use tog_nn::gemm::{matmul, MatRef, Threads};

/// Token rows per dense-layer task.
const ROW_BLOCK: usize = 256;

/// Queries per attention task at most (whole rows of the window or grid).
const QUERY_BLOCK: usize = 256;

/// Keys per chunk of the streaming softmax at most (whole key rows): the
/// `QUERY_BLOCK × KEY_CHUNK` score tile (1 MiB) and the chunk's `Kᵀ` and `V`
/// stay in a core's L2. ViT-L's global blocks (4096 keys) run 4 chunks; a
/// 14 × 14 window runs as one plain softmax.
const KEY_CHUNK: usize = 1024;

/// Per-thread scratch of the row-block and attention tasks.
#[derive(Default)]
struct TaskScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    d: Vec<f32>,
    e: Vec<f32>,
    f: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<TaskScratch> = RefCell::new(TaskScratch::default());
}

/// Runs `f` with this thread's scratch (no rayon calls may happen inside).
fn with_scratch<R>(f: impl FnOnce(&mut TaskScratch) -> R) -> R {
    SCRATCH.with(|s| f(&mut s.borrow_mut()))
}

/// `v[..n]`, growing `v` when shorter.
fn grow(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if v.len() < n {
        v.resize(n, 0.0);
    }
    &mut v[..n]
}

/// `get_rel_pos` for equal query and key sizes, laid out for
/// products with the queries: `t[(i·hd + d)·size + j] = table[i − j + size − 1, d]`.
fn rel_table(size: usize, hd: usize, table: &Tensor) -> Result<Vec<f32>> {
    let t = table.flatten_all()?.to_vec1::<f32>()?;
    if t.len() != (2 * size - 1) * hd {
        candle_core::bail!("relative positions: table is not ({}, {hd})", 2 * size - 1);
    }
    let mut out = vec![0f32; size * hd * size];
    for i in 0..size {
        for j in 0..size {
            let r = &t[(i + size - 1 - j) * hd..(i + size - j) * hd];
            for (d, &v) in r.iter().enumerate() {
                out[(i * hd + d) * size + j] = v;
            }
        }
    }
    Ok(out)
}

/// The windows of one block over a `g × g` grid: `ws`-sided windows
/// (`ws = g` for global attention), the grid zero-padded to whole windows.
#[derive(Clone, Copy, Debug)]
struct Windows {
    g: usize,
    ws: usize,
    per_side: usize,
}

impl Windows {
    fn new(g: usize, window: usize) -> Self {
        let ws = if window == 0 { g } else { window };
        Windows {
            g,
            ws,
            per_side: g.div_ceil(ws),
        }
    }

    fn count(&self) -> usize {
        self.per_side * self.per_side
    }

    /// Valid (unpadded) rows and columns of window `w`.
    fn valid(&self, w: usize) -> (usize, usize) {
        let (wy, wx) = (w / self.per_side, w % self.per_side);
        (
            self.ws.min(self.g - wy * self.ws),
            self.ws.min(self.g - wx * self.ws),
        )
    }

    /// Grid token of window `w`'s local position `(y, x)` (`None` in the padding).
    fn token(&self, w: usize, y: usize, x: usize) -> Option<usize> {
        let (wy, wx) = (w / self.per_side, w % self.per_side);
        let (gy, gx) = (wy * self.ws + y, wx * self.ws + x);
        (gy < self.g && gx < self.g).then_some(gy * self.g + gx)
    }

    /// For each grid token, its row in window order (windows row-major,
    /// each window's valid tokens row-major).
    fn order(&self) -> Vec<usize> {
        let mut pos = vec![0usize; self.g * self.g];
        let mut r = 0;
        for w in 0..self.count() {
            let (vh, vw) = self.valid(w);
            for y in 0..vh {
                for x in 0..vw {
                    if let Some(t) = self.token(w, y, x) {
                        pos[t] = r;
                    }
                    r += 1;
                }
            }
        }
        pos
    }
}

#[derive(Debug)]
struct Attention {
    qkv: Dense,
    proj: Dense,
    heads: usize,
    scale: f32,
    /// `(R_h, R_w)` laid out by [`rel_table`].
    rel: Option<(Vec<f32>, Vec<f32>)>,
}

impl Attention {
    fn new(cfg: &EncoderConfig, size: usize, vb: VarBuilder) -> Result<Self> {
        let dim = cfg.embed_dim;
        let hd = dim / cfg.num_heads;
        let rel = if cfg.use_rel_pos {
            let h = vb.get((2 * size - 1, hd), "rel_pos_h")?;
            let w = vb.get((2 * size - 1, hd), "rel_pos_w")?;
            Some((rel_table(size, hd, &h)?, rel_table(size, hd, &w)?))
        } else {
            None
        };
        Ok(Attention {
            qkv: Dense::new(dim, 3 * dim, cfg.qkv_bias, vb.pp("qkv"))?,
            proj: Dense::new(dim, dim, true, vb.pp("proj"))?,
            heads: cfg.num_heads,
            scale: 1.0 / (hd as f32).sqrt(),
            rel,
        })
    }
}

#[derive(Debug)]
struct Block {
    norm1: Norm,
    attn: Attention,
    norm2: Norm,
    lin1: Dense,
    lin2: Dense,
    window: usize,
}

/// Activations of one block, reused by the next.
#[derive(Default)]
struct Buffers {
    /// q, k, v of every token without their biases, feature-major per row
    /// block: block `i` is `3C × rows_i` for grid tokens `i·ROW_BLOCK..`.
    qkv: Vec<f32>,
    /// Per (window, head): `Q` (`ws² × hd`), `Kᵀ` (`hd × ws²`), `V` (`ws² × hd`),
    /// biases added, padding included.
    qkv_win: Vec<f32>,
    /// `N × C`: attention output, window order, token-major.
    att: Vec<f32>,
    /// Projected attention output without its bias, window order,
    /// feature-major per row block (as `qkv`).
    proj: Vec<f32>,
}

/// Element `(f, t)` of a feature-major-per-row-block buffer of `n` tokens
/// and `f_dim` features (see [`Buffers::qkv`]).
#[inline(always)]
fn blocked_index(f: usize, t: usize, n: usize, f_dim: usize) -> usize {
    let (blk, r) = (t / ROW_BLOCK, t % ROW_BLOCK);
    let rows = ROW_BLOCK.min(n - blk * ROW_BLOCK);
    blk * ROW_BLOCK * f_dim + f * rows + r
}

/// `x[r, j] += yt[j, r] + bias[j]` for the `rows × c` rows of `x`, `yt` `c × rows`.
fn add_transposed(x: &mut [f32], yt: &[f32], bias: Option<&[f32]>, rows: usize, c: usize) {
    const J: usize = 16;
    for j0 in (0..c).step_by(J) {
        let j1 = (j0 + J).min(c);
        for (r, xr) in x.chunks_exact_mut(c).enumerate().take(rows) {
            for j in j0..j1 {
                let b = bias.map_or(0.0, |b| b[j]);
                xr[j] += yt[j * rows + r] + b;
            }
        }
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
            lin1: Dense::new(dim, dim * cfg.mlp_ratio, true, vb.pp("mlp.lin1"))?,
            lin2: Dense::new(dim * cfg.mlp_ratio, dim, true, vb.pp("mlp.lin2"))?,
            window,
        })
    }

    /// One block on the `g × g` tokens `x` (`g² × C`), in place.
    fn forward(&self, x: &mut [f32], g: usize, c: usize, bufs: &mut Buffers) -> Result<()> {
        let n = g * g;
        let a = &self.attn;
        let (nh, hd) = (a.heads, c / a.heads);
        let win = Windows::new(g, self.window);
        let (ws, np) = (win.ws, win.ws * win.ws);

        // qkvᵀ = W_qkv · norm1(x)ᵀ per row block (biases added when packing).
        let qkv = grow(&mut bufs.qkv, n * 3 * c);
        qkv.par_chunks_mut(ROW_BLOCK * 3 * c)
            .zip(x.par_chunks(ROW_BLOCK * c))
            .try_for_each(|(dst, src)| {
                with_scratch(|s| {
                    let rows = src.len() / c;
                    let t = grow(&mut s.a, src.len());
                    t.copy_from_slice(src);
                    self.norm1.normalize_rows(t)?;
                    a.qkv.rows_t_into(t, rows, dst)
                })
            })?;
        let qkv = &bufs.qkv[..n * 3 * c];

        // Q, Kᵀ, V of every (window, head), biases added; padded tokens are a
        // zero token's q, k, v (the biases). With relative positions also
        // rel_h, rel_w (`ws² × ws` each) of every query position.
        let bias = a.qkv.bias();
        let rel_len = if a.rel.is_some() { 2 * np * ws } else { 0 };
        let per = 3 * np * hd + rel_len;
        let packed = grow(&mut bufs.qkv_win, win.count() * nh * per);
        packed
            .par_chunks_mut(per)
            .enumerate()
            .try_for_each(|(wh, dst)| {
                let (w, h) = (wh / nh, wh % nh);
                let (q, rest) = dst.split_at_mut(np * hd);
                let (kt, rest) = rest.split_at_mut(np * hd);
                let (v, rel) = rest.split_at_mut(np * hd);
                let (vh, vw) = win.valid(w);
                // 16 features at a time, so the rows of Q and V being written
                // (one cache line per token) stay in L1.
                for (d0, y) in (0..hd)
                    .step_by(16)
                    .flat_map(|d0| (0..ws).map(move |y| (d0, y)))
                {
                    for d in d0..(d0 + 16).min(hd) {
                        let f = [h * hd + d, c + h * hd + d, 2 * c + h * hd + d];
                        let bq = bias.map_or(0.0, |b| b[f[0]]);
                        let bk = bias.map_or(0.0, |b| b[f[1]]);
                        let bv = bias.map_or(0.0, |b| b[f[2]]);
                        let p0 = y * ws;
                        let valid = if y < vh { vw } else { 0 };
                        if valid > 0 {
                            let t0 = win.token(w, y, 0).unwrap_or(0);
                            let (blk, r) = (t0 / ROW_BLOCK, t0 % ROW_BLOCK);
                            if r + valid <= ROW_BLOCK {
                                let rows = ROW_BLOCK.min(n - blk * ROW_BLOCK);
                                let at = |fi: usize| {
                                    let o = blk * ROW_BLOCK * 3 * c + fi * rows + r;
                                    &qkv[o..o + valid]
                                };
                                for (xx, &val) in at(f[0]).iter().enumerate() {
                                    q[(p0 + xx) * hd + d] = val + bq;
                                }
                                for (o, &val) in kt[d * np + p0..d * np + p0 + valid]
                                    .iter_mut()
                                    .zip(at(f[1]))
                                {
                                    *o = val + bk;
                                }
                                for (xx, &val) in at(f[2]).iter().enumerate() {
                                    v[(p0 + xx) * hd + d] = val + bv;
                                }
                            } else {
                                for xx in 0..valid {
                                    let t = t0 + xx;
                                    let p = p0 + xx;
                                    q[p * hd + d] = qkv[blocked_index(f[0], t, n, 3 * c)] + bq;
                                    kt[d * np + p] = qkv[blocked_index(f[1], t, n, 3 * c)] + bk;
                                    v[p * hd + d] = qkv[blocked_index(f[2], t, n, 3 * c)] + bv;
                                }
                            }
                        }
                        for p in p0 + valid..p0 + ws {
                            q[p * hd + d] = bq;
                            kt[d * np + p] = bk;
                            v[p * hd + d] = bv;
                        }
                    }
                }
                if let Some((th, tw)) = &a.rel {
                    let (rh, rw) = rel.split_at_mut(np * ws);
                    // Queries of one grid row share R_h's rows, those of one column R_w's.
                    for y in 0..ws {
                        matmul(
                            &mut rh[y * ws * ws..],
                            ws,
                            false,
                            MatRef::row_major(&q[y * ws * hd..], ws, hd),
                            MatRef::row_major(&th[y * hd * ws..], hd, ws),
                            Threads::Single,
                        )?;
                    }
                    for xx in 0..ws {
                        matmul(
                            &mut rw[xx * ws..],
                            ws * ws,
                            false,
                            MatRef {
                                data: &q[xx * hd..],
                                rows: ws,
                                cols: hd,
                                row_stride: ws * hd,
                                col_stride: 1,
                            },
                            MatRef::row_major(&tw[xx * hd * ws..], hd, ws),
                            Threads::Single,
                        )?;
                    }
                }
                Ok::<(), candle_core::Error>(())
            })?;
        let packed = &bufs.qkv_win[..win.count() * nh * per];

        // Attention tasks: (window, band of at most QUERY_BLOCK queries), all
        // heads; output in window order. Keys stream in chunks of whole key
        // rows, at most KEY_CHUNK keys (online softmax; one chunk in windows).
        let band = (QUERY_BLOCK / ws).clamp(1, ws);
        let kc_rows = (KEY_CHUNK / ws).clamp(1, ws);
        let att = grow(&mut bufs.att, n * c);
        let mut tasks: Vec<(usize, usize, usize, &mut [f32])> = Vec::new();
        let mut rest = &mut att[..];
        for w in 0..win.count() {
            let (vh, vw) = win.valid(w);
            let mut y0 = 0;
            while y0 < vh {
                let rows = band.min(vh - y0);
                let (head, tail) = rest.split_at_mut(rows * vw * c);
                tasks.push((w, y0, rows, head));
                rest = tail;
                y0 += rows;
            }
        }
        tasks.into_par_iter().try_for_each(|(w, y0, rows, dst)| {
            with_scratch(|s| {
                let (_, vw) = win.valid(w);
                let m = rows * vw;
                let q = grow(&mut s.a, m * hd);
                let scores = grow(&mut s.b, m * kc_rows * ws);
                let (rh, rw) = if a.rel.is_some() {
                    (grow(&mut s.c, m * ws), grow(&mut s.d, m * ws))
                } else {
                    (&mut s.c[..0], &mut s.d[..0])
                };
                let o = grow(&mut s.e, m * hd);
                let stats = grow(&mut s.f, 2 * m);
                for h in 0..nh {
                    let wh = &packed[(w * nh + h) * per..(w * nh + h + 1) * per];
                    let (qp, rest) = wh.split_at(np * hd);
                    let (kt, rest) = rest.split_at(np * hd);
                    let v = &rest[..np * hd];
                    for (i, qi) in q.chunks_exact_mut(hd).enumerate() {
                        let p = (y0 + i / vw) * ws + i % vw;
                        qi.copy_from_slice(&qp[p * hd..(p + 1) * hd]);
                    }
                    if a.rel.is_some() {
                        let (prh, prw) = wh[3 * np * hd..].split_at(np * ws);
                        for i in 0..m {
                            let p = (y0 + i / vw) * ws + i % vw;
                            rh[i * ws..(i + 1) * ws].copy_from_slice(&prh[p * ws..(p + 1) * ws]);
                            rw[i * ws..(i + 1) * ws].copy_from_slice(&prw[p * ws..(p + 1) * ws]);
                        }
                    }
                    let (maxes, sums) = stats.split_at_mut(m);
                    maxes.fill(f32::NEG_INFINITY);
                    sums.fill(0.0);
                    o.fill(0.0);
                    let mut ky = 0;
                    while ky < ws {
                        let kr = kc_rows.min(ws - ky);
                        let (k0, nk) = (ky * ws, kr * ws);
                        let tile = &mut scores[..m * nk];
                        matmul(
                            tile,
                            nk,
                            false,
                            MatRef::row_major(q, m, hd),
                            MatRef {
                                data: &kt[k0..],
                                rows: hd,
                                cols: nk,
                                row_stride: np,
                                col_stride: 1,
                            },
                            Threads::Single,
                        )?;
                        let terms = fastmath::ScoreTerms {
                            scale: a.scale,
                            rel_h: rh,
                            rel_w: rw,
                            kw: ws,
                            kh0: ky,
                        };
                        fastmath::rel_softmax_chunk(tile, nk, terms, maxes, sums, o, hd);
                        matmul(
                            o,
                            hd,
                            true,
                            MatRef::row_major(tile, m, nk),
                            MatRef::row_major(&v[k0 * hd..(k0 + nk) * hd], nk, hd),
                            Threads::Single,
                        )?;
                        ky += kr;
                    }
                    for ((d, orow), &l) in dst
                        .chunks_exact_mut(c)
                        .zip(o.chunks_exact(hd))
                        .zip(sums.iter())
                    {
                        let z = 1.0 / l;
                        for (dv, &ov) in d[h * hd..(h + 1) * hd].iter_mut().zip(orow) {
                            *dv = ov * z;
                        }
                    }
                }
                Ok::<(), candle_core::Error>(())
            })
        })?;
        let att = &bufs.att[..n * c];

        // x += proj(att) + b: the product feature-major per row block of the
        // window order, added back in grid order (fused when the orders agree).
        let pb = a.proj.bias();
        if self.window == 0 {
            x.par_chunks_mut(ROW_BLOCK * c)
                .zip(att.par_chunks(ROW_BLOCK * c))
                .try_for_each(|(xs, src)| {
                    with_scratch(|s| {
                        let rows = src.len() / c;
                        let yt = grow(&mut s.a, src.len());
                        a.proj.rows_t_into(src, rows, yt)?;
                        add_transposed(xs, yt, pb, rows, c);
                        Ok::<(), candle_core::Error>(())
                    })
                })?;
        } else {
            let proj = grow(&mut bufs.proj, n * c);
            proj.par_chunks_mut(ROW_BLOCK * c)
                .zip(att.par_chunks(ROW_BLOCK * c))
                .try_for_each(|(dst, src)| a.proj.rows_t_into(src, src.len() / c, dst))?;
            let proj = &bufs.proj[..n * c];
            let order = win.order();
            x.par_chunks_mut(ROW_BLOCK * c)
                .enumerate()
                .for_each(|(blk, xs)| {
                    for (r, xr) in xs.chunks_exact_mut(c).enumerate() {
                        let o = order[blk * ROW_BLOCK + r];
                        let (pblk, pr) = (o / ROW_BLOCK, o % ROW_BLOCK);
                        let prow = ROW_BLOCK.min(n - pblk * ROW_BLOCK);
                        let tile = &proj[pblk * ROW_BLOCK * c..];
                        for (j, xv) in xr.iter_mut().enumerate() {
                            *xv += tile[j * prow + pr] + pb.map_or(0.0, |b| b[j]);
                        }
                    }
                });
        }

        // x += lin2(gelu(lin1(norm2(x)))), all within each row block, the
        // hidden activation feature-major.
        let hidden = self.lin1.out_dim();
        x.par_chunks_mut(ROW_BLOCK * c).try_for_each(|xs| {
            with_scratch(|s| {
                let rows = xs.len() / c;
                let t = grow(&mut s.a, xs.len());
                t.copy_from_slice(xs);
                self.norm2.normalize_rows(t)?;
                let ht = grow(&mut s.b, rows * hidden);
                self.lin1.rows_t_into(t, rows, ht)?;
                match self.lin1.bias() {
                    Some(b) => ht
                        .chunks_exact_mut(rows)
                        .zip(b)
                        .for_each(|(r, &bj)| gelu_shifted_in_place(r, bj)),
                    None => gelu_in_place(ht),
                }
                let yt = grow(&mut s.c, xs.len());
                self.lin2.t_t_into(ht, rows, yt)?;
                add_transposed(xs, yt, self.lin2.bias(), rows, c);
                Ok::<(), candle_core::Error>(())
            })
        })?;
        Ok(())
    }
}

/// Intermediate outputs of the image encoder ([`ImageEncoderViT::forward_with_taps`]).
#[derive(Debug, Clone)]
pub struct EncoderOutputs {
    /// `patch_embed`'s output `(B, g, g, C)` (channels-last, before the
    /// absolute position embedding), as segment-anything's `PatchEmbed`.
    pub patch_embed: Tensor,
    /// `(i, output of block i)`, `(B, g, g, C)` each, ascending `i`.
    pub blocks: Vec<(usize, Tensor)>,
    /// The encoder's output `(B, out_chans, g, g)`, as [`ImageEncoderViT::forward`].
    pub embedding: Tensor,
}

/// What [`ImageEncoderViT::forward_with_taps`] collects during the pass.
struct Recorder {
    /// Block indices to record, ascending.
    keep: Vec<usize>,
    /// `keep[k]`'s outputs, every image of the batch in turn.
    blocks: Vec<Vec<f32>>,
    patch_embed: Option<Tensor>,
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

    /// `(B, 3, S, S) → (B, out_chans, S/16, S/16)`: normalized, padded images to embeddings.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.run(x, None)
    }

    /// [`Self::forward`] with its intermediate outputs (for `tog parity`):
    /// the patch embedding and the outputs of the blocks listed in `blocks`
    /// (indices into `0..depth`; others are ignored), as segment-anything's
    /// `patch_embed` and `blocks[i]` return them. The same computation as
    /// `forward`, the requested block outputs copied out on the way.
    pub fn forward_with_taps(&self, x: &Tensor, blocks: &[usize]) -> Result<EncoderOutputs> {
        let mut keep: Vec<usize> = blocks
            .iter()
            .copied()
            .filter(|&i| i < self.blocks.len())
            .collect();
        keep.sort_unstable();
        keep.dedup();
        let mut rec = Recorder {
            blocks: vec![Vec::new(); keep.len()],
            keep,
            patch_embed: None,
        };
        let embedding = self.run(x, Some(&mut rec))?;
        let patch_embed = rec
            .patch_embed
            .ok_or_else(|| candle_core::Error::Msg("image encoder: no patch embedding".into()))?;
        let (b, g, _, c) = patch_embed.dims4()?;
        let blocks = rec
            .keep
            .into_iter()
            .zip(rec.blocks)
            .map(|(i, data)| Ok((i, Tensor::from_vec(data, (b, g, g, c), x.device())?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderOutputs {
            patch_embed,
            blocks,
            embedding,
        })
    }

    /// The forward pass; with `rec`, also recording intermediate outputs.
    fn run(&self, x: &Tensor, mut rec: Option<&mut Recorder>) -> Result<Tensor> {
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
        if let Some(r) = rec.as_mut() {
            r.patch_embed = Some(x.clone());
        }
        if let Some(p) = &self.pos_embed {
            x = x.broadcast_add(p)?;
        }
        let (b, g, _, ch) = x.dims4()?;
        let mut tokens = x.flatten_all()?.to_vec1::<f32>()?;
        let mut bufs = Buffers::default();
        for img in tokens.chunks_exact_mut(g * g * ch) {
            for (i, blk) in self.blocks.iter().enumerate() {
                blk.forward(img, g, ch, &mut bufs)?;
                if let Some(r) = rec.as_mut() {
                    if let Some(k) = r.keep.iter().position(|&j| j == i) {
                        r.blocks[k].extend_from_slice(img);
                    }
                }
            }
        }
        drop(bufs);
        let x = Tensor::from_vec(tokens, (b, g, g, ch), x.device())?;
        let x = self.neck1.forward_channels_last(&self.neck0.forward(&x)?)?;
        let x = x.permute((0, 3, 1, 2))?.contiguous()?.apply(&self.neck2)?;
        let x = self
            .neck3
            .forward_channels_last(&x.permute((0, 2, 3, 1))?.contiguous()?)?;
        x.permute((0, 3, 1, 2))?.contiguous()
    }
}
