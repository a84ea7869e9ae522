//! Multi-head scaled dot-product attention on a fused QKV activation.

use crate::fastmath::softmax_rows;
use crate::gemm::{matmul, matmul_raw, MatRef, Threads};
use candle_core::{bail, Result};
use rayon::prelude::*;

/// The dimensions of one attention call.
#[derive(Clone, Copy, Debug)]
pub struct AttentionShape {
    /// Number of sequences.
    pub batch: usize,
    /// Tokens per sequence.
    pub seq: usize,
    /// Number of heads.
    pub heads: usize,
    /// Width of one head; the model width is `heads * head_dim`.
    pub head_dim: usize,
    /// Whether token `i` may only attend to tokens `j <= i` (CLIP's text tower).
    pub causal: bool,
}

/// `softmax(q kᵀ · head_dim^-½ [+ causal mask]) v` for every head.
///
/// `qkv` is `(batch·seq) × 3·width` row-major with q, k and v side by side (as
/// [`super::Linear::concat`] of the three projections produces); the result is
/// `(batch·seq) × width`, heads concatenated, ready for the output projection.
pub fn multi_head_attention(qkv: &[f32], s: AttentionShape) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    multi_head_attention_into(qkv, s, &mut out)?;
    Ok(out)
}

/// As [`multi_head_attention`], writing into `out` (resized, allocation reused).
pub fn multi_head_attention_into(qkv: &[f32], s: AttentionShape, out: &mut Vec<f32>) -> Result<()> {
    let width = s.heads * s.head_dim;
    let (n, hd) = (s.seq, s.head_dim);
    if qkv.len() != s.batch * n * 3 * width {
        bail!(
            "attention: qkv has {} values, expected {} x {} x {}",
            qkv.len(),
            s.batch,
            n,
            3 * width
        );
    }
    let scale = (hd as f32).powf(-0.5);
    super::size_for_overwrite(out, s.batch * n * width);
    let dst = OutHeads(out.as_mut_ptr(), out.len());
    let dst = &dst;
    (0..s.batch * s.heads)
        .into_par_iter()
        .try_for_each(|bh| -> Result<()> {
            let (b, h) = (bh / s.heads, bh % s.heads);
            let base = b * n * 3 * width + h * hd;
            let view = |off: usize| MatRef {
                data: &qkv[base + off..],
                rows: n,
                cols: hd,
                row_stride: 3 * width,
                col_stride: 1,
            };
            let mut scores = vec![0.0f32; n * n];
            matmul(
                &mut scores,
                n,
                false,
                view(0),
                view(width).t(),
                Threads::Single,
            )?;
            for (i, row) in scores.chunks_mut(n).enumerate() {
                let valid = if s.causal { i + 1 } else { n };
                let (live, masked) = row.split_at_mut(valid);
                softmax_rows(live, valid, scale);
                masked.fill(0.0);
            }
            // The head's output goes straight into its columns of `out`.
            let at = b * n * width + h * hd;
            // SAFETY: `out` is exclusively borrowed; each (sequence, head)
            // task writes only its own `n × hd` block (columns h·hd.., rows
            // of sequence b), which `matmul_raw` bounds-checks.
            unsafe {
                matmul_raw(
                    dst.0.add(at),
                    dst.1 - at,
                    width,
                    false,
                    MatRef::row_major(&scores, n, n),
                    view(2 * width),
                    Threads::Single,
                )
            }
        })
}

/// The output buffer (pointer, length), written by the head tasks in disjoint blocks.
struct OutHeads(*mut f32, usize);

// SAFETY: only used for the disjoint per-head blocks of `multi_head_attention_into`.
unsafe impl Send for OutHeads {}
unsafe impl Sync for OutHeads {}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct evaluation of the attention formula, one head at a time.
    fn naive(qkv: &[f32], s: AttentionShape) -> Vec<f32> {
        let w = s.heads * s.head_dim;
        let at = |b: usize, t: usize, c: usize| qkv[(b * s.seq + t) * 3 * w + c];
        let mut out = vec![0.0; s.batch * s.seq * w];
        for b in 0..s.batch {
            for h in 0..s.heads {
                for i in 0..s.seq {
                    let js = if s.causal { i + 1 } else { s.seq };
                    let logits: Vec<f32> = (0..js)
                        .map(|j| {
                            (0..s.head_dim)
                                .map(|d| {
                                    at(b, i, h * s.head_dim + d) * at(b, j, w + h * s.head_dim + d)
                                })
                                .sum::<f32>()
                                / (s.head_dim as f32).sqrt()
                        })
                        .collect();
                    let m = logits.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v));
                    let e: Vec<f32> = logits.iter().map(|v| (v - m).exp()).collect();
                    let z: f32 = e.iter().sum();
                    for d in 0..s.head_dim {
                        out[(b * s.seq + i) * w + h * s.head_dim + d] = (0..js)
                            .map(|j| e[j] / z * at(b, j, 2 * w + h * s.head_dim + d))
                            .sum();
                    }
                }
            }
        }
        out
    }

    #[test]
    fn matches_naive_attention() {
        for causal in [false, true] {
            let s = AttentionShape {
                batch: 2,
                seq: 7,
                heads: 3,
                head_dim: 4,
                causal,
            };
            let qkv: Vec<f32> = (0..2 * 7 * 36)
                .map(|i| (((i * 37) % 101) as f32 - 50.0) / 25.0)
                .collect();
            let got = multi_head_attention(&qkv, s).unwrap();
            let want = naive(&qkv, s);
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b} (causal {causal})");
            }
        }
    }
}
