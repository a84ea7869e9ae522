//! Multi-head self-attention computed head by head and row block by row block.
//!
//! At AffCorrs resolution (stride 4 on 256×341: 5,293 tokens) one head's
//! score matrix is 112 MB and all six are 672 MB, which the reference
//! materialises (`attn = (q @ kᵀ) * scale`). Softmax is row-wise, so the
//! output rows `softmax(q_r kᵀ·scale) v` of a block of query rows need only
//! that block's scores: each task holds `rows × seq` scores for one head
//! (≤ 5.4 MB at 256 rows), and at most one task per thread is live. The
//! normalization `1/Σ` is applied to the `rows × head_dim` product instead
//! of the `rows × seq` probabilities (same value, fewer multiplies), except
//! where probabilities are returned.

use crate::dino::math::{softmax_chunk_online, softmax_unnormalized};
use candle_core::{bail, Result};
use rayon::prelude::*;
use tog_nn::gemm::{matmul, MatRef, Threads};

/// Which attention probabilities a tapped block returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AttentionProbs {
    /// None (the cheapest).
    #[default]
    None,
    /// Only the CLS token's row, `(B, heads, T)`: what AffCorrs' saliency uses.
    ClsRow,
    /// Every row, `(B, heads, T, T)` (672 MB for ViT-S/8 at AffCorrs resolution).
    Full,
}

/// Query rows per task at most; fewer when that would leave cores idle.
const ROW_BLOCK: usize = 256;

/// Keys per chunk of the streaming softmax. Without full probabilities to
/// return, a task of [`ROW_BLOCK`] query rows walks the keys in chunks of
/// this many, keeping a running row maximum and sum (the online softmax of
/// flash attention): the `rows × KEY_CHUNK` score tile (1 MiB) stays in
/// L2 however long the sequence, and `gemm` packs each key and value chunk
/// once per 256 query rows. Sequences up to this length run in one chunk,
/// which is the plain softmax exactly.
const KEY_CHUNK: usize = 1024;

/// Bytes of one task's score block that stay in a core's L2 cache with
/// room for its K/V panels (the development machine has 2 MiB per core): the
/// block is written by `q kᵀ`, rewritten by the softmax and read by `p v`, so
/// a block that spills to L3 pays all three passes there. At AffCorrs
/// resolution (5,293 keys) this gives 64-row blocks, which ran ~20% faster
/// than 256-row ones (1 thread, whole ViT-S/8 forward at stride 4).
const SCORE_BLOCK_BYTES: usize = 3 << 19;

/// Query rows per task for `n` keys: the score block within
/// [`SCORE_BLOCK_BYTES`], a multiple of 16, between 32 and [`ROW_BLOCK`].
fn row_block(n: usize) -> usize {
    let fit = SCORE_BLOCK_BYTES / (4 * n.max(1));
    (fit / 16 * 16).clamp(32, ROW_BLOCK)
}

/// Where a task puts its probabilities.
enum Sink<'a> {
    None,
    /// The CLS row of one `(b, h)`: `seq` values.
    Row0(&'a mut [f32]),
    /// Rows `r0..r0+rows` of one `(b, h)`: `rows · seq` values, also the task's score buffer.
    Block(&'a mut [f32]),
}

/// The shape of one attention call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shape {
    pub batch: usize,
    pub seq: usize,
    pub heads: usize,
    pub head_dim: usize,
}

/// `qkv`: `(batch·seq) × 3·width` with q, k, v side by side, heads `h·head_dim..`
/// inside each (timm/DINO's `qkv` Linear). Writes `(batch·seq) × width` into
/// `out` and returns the probabilities asked for (`(B, heads, T)` or
/// `(B, heads, T, T)` row-major).
pub(crate) fn attention(
    qkv: &[f32],
    s: Shape,
    probs: AttentionProbs,
    out: &mut Vec<f32>,
) -> Result<Option<Vec<f32>>> {
    let (n, hd, w) = (s.seq, s.head_dim, s.heads * s.head_dim);
    if qkv.len() != s.batch * n * 3 * w || n == 0 || hd == 0 {
        bail!(
            "attention: qkv has {} values, expected {} x {n} x {}",
            qkv.len(),
            s.batch,
            3 * w
        );
    }
    let bh_count = s.batch * s.heads;
    // Kᵀ (hd × n) and V (n × hd) of each (b, h), contiguous: gemm re-reads them per task.
    let packed: Vec<(Vec<f32>, Vec<f32>)> = (0..bh_count)
        .into_par_iter()
        .map(|bh| {
            let (b, h) = (bh / s.heads, bh % s.heads);
            let mut kt = vec![0.0f32; hd * n];
            let mut v = Vec::with_capacity(n * hd);
            for t in 0..n {
                let row = &qkv[(b * n + t) * 3 * w..(b * n + t + 1) * 3 * w];
                let k = &row[w + h * hd..w + (h + 1) * hd];
                for (d, &x) in k.iter().enumerate() {
                    kt[d * n + t] = x;
                }
                v.extend_from_slice(&row[2 * w + h * hd..2 * w + (h + 1) * hd]);
            }
            (kt, v)
        })
        .collect();

    let threads = rayon::current_num_threads().max(1);
    let streaming = probs != AttentionProbs::Full && n > KEY_CHUNK;
    let mut rb = if streaming { ROW_BLOCK } else { row_block(n) }.min(n);
    while rb > 32 && bh_count * n.div_ceil(rb) < 4 * threads {
        rb /= 2;
    }
    let mut prob_buf = match probs {
        AttentionProbs::None => Vec::new(),
        AttentionProbs::ClsRow => vec![0.0f32; bh_count * n],
        AttentionProbs::Full => vec![0.0f32; bh_count * n * n],
    };
    let mut items: Vec<(usize, usize, Sink<'_>)> = Vec::with_capacity(bh_count * n.div_ceil(rb));
    match probs {
        AttentionProbs::None => {
            for bh in 0..bh_count {
                items.extend((0..n).step_by(rb).map(|r0| (bh, r0, Sink::None)));
            }
        }
        AttentionProbs::ClsRow => {
            for (bh, row) in prob_buf.chunks_mut(n).enumerate() {
                items.push((bh, 0, Sink::Row0(row)));
                items.extend((rb..n).step_by(rb).map(|r0| (bh, r0, Sink::None)));
            }
        }
        AttentionProbs::Full => {
            for (bh, mat) in prob_buf.chunks_mut(n * n).enumerate() {
                for (i, blk) in mat.chunks_mut(rb * n).enumerate() {
                    items.push((bh, i * rb, Sink::Block(blk)));
                }
            }
        }
    }
    let scale = (hd as f32).powf(-0.5);
    let results: Vec<(usize, usize, Vec<f32>)> = items
        .into_par_iter()
        .map_init(
            || (Vec::<f32>::new(), Vec::<f32>::new()),
            |(scratch, inv), (bh, r0, sink)| -> Result<(usize, usize, Vec<f32>)> {
                let (b, h) = (bh / s.heads, bh % s.heads);
                let rows = rb.min(n - r0);
                let (kt, v) = &packed[bh];
                let q = MatRef {
                    data: &qkv[(b * n + r0) * 3 * w + h * hd..],
                    rows,
                    cols: hd,
                    row_stride: 3 * w,
                    col_stride: 1,
                };
                if streaming {
                    let o = streamed_rows(q, kt, v, n, hd, scale, scratch)?;
                    if let Sink::Row0(dst) = sink {
                        // The CLS row's probabilities over all keys, exactly as returned
                        // by the unchunked path.
                        let q0 = MatRef { rows: 1, ..q };
                        matmul(
                            dst,
                            n,
                            false,
                            q0,
                            MatRef::row_major(kt, hd, n),
                            Threads::Single,
                        )?;
                        inv.resize(1, 0.0);
                        softmax_unnormalized(dst, n, scale, inv);
                        let z = inv[0];
                        dst.iter_mut().for_each(|p| *p *= z);
                    }
                    return Ok((bh, r0, o));
                }
                let mut sink = sink;
                let scores: &mut [f32] = match &mut sink {
                    Sink::Block(blk) => blk,
                    _ => {
                        scratch.resize(rows * n, 0.0);
                        &mut scratch[..]
                    }
                };
                matmul(
                    scores,
                    n,
                    false,
                    q,
                    MatRef::row_major(kt, hd, n),
                    Threads::Single,
                )?;
                inv.resize(rows, 0.0);
                softmax_unnormalized(scores, n, scale, inv);
                let mut o = vec![0.0f32; rows * hd];
                matmul(
                    &mut o,
                    hd,
                    false,
                    MatRef::row_major(scores, rows, n),
                    MatRef::row_major(v, n, hd),
                    Threads::Single,
                )?;
                for (r, &z) in o.chunks_exact_mut(hd).zip(inv.iter()) {
                    r.iter_mut().for_each(|x| *x *= z);
                }
                match sink {
                    Sink::None => {}
                    Sink::Row0(dst) => {
                        let z = inv[0];
                        dst.iter_mut()
                            .zip(&scratch[..n])
                            .for_each(|(d, &p)| *d = p * z);
                    }
                    Sink::Block(blk) => {
                        for (r, &z) in blk.chunks_exact_mut(n).zip(inv.iter()) {
                            r.iter_mut().for_each(|x| *x *= z);
                        }
                    }
                }
                Ok((bh, r0, o))
            },
        )
        .collect::<Result<_>>()?;
    out.clear();
    out.resize(s.batch * n * w, 0.0);
    for (bh, r0, o) in results {
        let (b, h) = (bh / s.heads, bh % s.heads);
        for (i, r) in o.chunks_exact(hd).enumerate() {
            let at = (b * n + r0 + i) * w + h * hd;
            out[at..at + hd].copy_from_slice(r);
        }
    }
    Ok(match probs {
        AttentionProbs::None => None,
        _ => Some(prob_buf),
    })
}

/// `softmax(q kᵀ · scale) v` for the rows of `q`, streaming over the keys in
/// [`KEY_CHUNK`]s (online softmax); `kt` is `hd × n`, `v` is `n × hd`.
fn streamed_rows(
    q: MatRef<'_>,
    kt: &[f32],
    v: &[f32],
    n: usize,
    hd: usize,
    scale: f32,
    tile: &mut Vec<f32>,
) -> Result<Vec<f32>> {
    let rows = q.rows;
    let mut maxes = vec![f32::NEG_INFINITY; rows];
    let mut sums = vec![0.0f32; rows];
    let mut o = vec![0.0f32; rows * hd];
    for c0 in (0..n).step_by(KEY_CHUNK) {
        let bc = KEY_CHUNK.min(n - c0);
        tile.resize(rows * bc, 0.0);
        let keys = MatRef {
            data: &kt[c0..],
            rows: hd,
            cols: bc,
            row_stride: n,
            col_stride: 1,
        };
        matmul(&mut tile[..rows * bc], bc, false, q, keys, Threads::Single)?;
        softmax_chunk_online(
            &mut tile[..rows * bc],
            bc,
            scale,
            &mut maxes,
            &mut sums,
            &mut o,
            hd,
        );
        matmul(
            &mut o,
            hd,
            true,
            MatRef::row_major(&tile[..rows * bc], rows, bc),
            MatRef::row_major(&v[c0 * hd..(c0 + bc) * hd], bc, hd),
            Threads::Single,
        )?;
    }
    for (r, &l) in o.chunks_exact_mut(hd).zip(&sums) {
        let z = 1.0 / l;
        r.iter_mut().for_each(|x| *x *= z);
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct evaluation, f64, one row at a time.
    fn naive(qkv: &[f32], s: Shape) -> (Vec<f64>, Vec<f64>) {
        let w = s.heads * s.head_dim;
        let at = |b: usize, t: usize, c: usize| f64::from(qkv[(b * s.seq + t) * 3 * w + c]);
        let mut out = vec![0.0; s.batch * s.seq * w];
        let mut p = vec![0.0; s.batch * s.heads * s.seq * s.seq];
        for b in 0..s.batch {
            for h in 0..s.heads {
                for i in 0..s.seq {
                    let l: Vec<f64> = (0..s.seq)
                        .map(|j| {
                            (0..s.head_dim)
                                .map(|d| {
                                    at(b, i, h * s.head_dim + d) * at(b, j, w + h * s.head_dim + d)
                                })
                                .sum::<f64>()
                                / (s.head_dim as f64).sqrt()
                        })
                        .collect();
                    let m = l.iter().cloned().fold(f64::MIN, f64::max);
                    let e: Vec<f64> = l.iter().map(|v| (v - m).exp()).collect();
                    let z: f64 = e.iter().sum();
                    for j in 0..s.seq {
                        p[((b * s.heads + h) * s.seq + i) * s.seq + j] = e[j] / z;
                    }
                    for d in 0..s.head_dim {
                        out[(b * s.seq + i) * w + h * s.head_dim + d] = (0..s.seq)
                            .map(|j| e[j] / z * at(b, j, 2 * w + h * s.head_dim + d))
                            .sum();
                    }
                }
            }
        }
        (out, p)
    }

    #[test]
    fn row_blocks_keep_the_score_block_in_l2() {
        assert_eq!(row_block(5_293), 64); // AffCorrs: 256x341 at stride 4
        assert_eq!(row_block(785), ROW_BLOCK); // 224² at stride 8
        assert_eq!(row_block(1_000_000), 32);
        for n in [1, 300, 5_293, 20_000] {
            let rb = row_block(n);
            assert!(
                rb.is_multiple_of(16) && (32..=ROW_BLOCK).contains(&rb),
                "{n}: {rb}"
            );
        }
    }

    #[test]
    fn streamed_attention_over_key_chunks_matches_naive() {
        // 1,100 keys: two full chunks and a ragged third, 5 row blocks (last ragged).
        let s = Shape {
            batch: 1,
            seq: 2 * KEY_CHUNK + 76,
            heads: 2,
            head_dim: 8,
        };
        let w = 16;
        let qkv: Vec<f32> = (0..s.seq * 3 * w)
            .map(|i| (((i * 53) % 97) as f32 - 48.0) / 16.0)
            .collect();
        let (want, want_p) = naive(&qkv, s);
        for mode in [AttentionProbs::None, AttentionProbs::ClsRow] {
            let mut out = Vec::new();
            let p = attention(&qkv, s, mode, &mut out).unwrap();
            let worst = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (f64::from(*a) - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 2e-5, "max |Δ| {worst} ({mode:?})");
            if mode == AttentionProbs::ClsRow {
                let p = p.unwrap();
                for (bh, row) in p.chunks(s.seq).enumerate() {
                    for (j, &v) in row.iter().enumerate() {
                        let r = want_p[bh * s.seq * s.seq + j];
                        assert!((f64::from(v) - r).abs() < 1e-6, "{v} vs {r}");
                    }
                }
            }
        }
    }

    #[test]
    fn blocked_attention_matches_naive_in_every_mode() {
        // seq 300 > ROW_BLOCK so several blocks (and a ragged last one) are used.
        let s = Shape {
            batch: 2,
            seq: 300,
            heads: 3,
            head_dim: 5,
        };
        let w = 15;
        let qkv: Vec<f32> = (0..2 * 300 * 3 * w)
            .map(|i| (((i * 37) % 101) as f32 - 50.0) / 20.0)
            .collect();
        let (want, want_p) = naive(&qkv, s);
        for mode in [
            AttentionProbs::None,
            AttentionProbs::ClsRow,
            AttentionProbs::Full,
        ] {
            let mut out = Vec::new();
            let p = attention(&qkv, s, mode, &mut out).unwrap();
            for (a, b) in out.iter().zip(&want) {
                assert!((f64::from(*a) - b).abs() < 2e-5, "{a} vs {b} ({mode:?})");
            }
            assert_eq!(p.is_some(), mode != AttentionProbs::None, "{mode:?}");
            let p = p.unwrap_or_default();
            match mode {
                AttentionProbs::None => {}
                AttentionProbs::ClsRow => {
                    assert_eq!(p.len(), 6 * 300);
                    for (bh, row) in p.chunks(300).enumerate() {
                        for (j, &v) in row.iter().enumerate() {
                            let r = want_p[bh * 300 * 300 + j];
                            assert!((f64::from(v) - r).abs() < 1e-6);
                        }
                    }
                }
                AttentionProbs::Full => {
                    assert_eq!(p.len(), want_p.len());
                    for (a, b) in p.iter().zip(&want_p) {
                        assert!((f64::from(*a) - b).abs() < 1e-6);
                    }
                }
            }
        }
    }
}
