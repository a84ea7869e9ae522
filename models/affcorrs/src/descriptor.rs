//! Dense descriptors from a ViT facet, as AffCorrs' extractor (from
//! dino-vit-features) builds them: per-patch facet vectors with the heads
//! interleaved, log-binned over a 3-level neighbourhood, and the CLS-attention
//! saliency map.
//!
//! Facet layout in: `(heads, tokens, head_dim)` for the patch tokens only (CLS
//! dropped), tokens row-major over the `nh × nw` patch grid. A patch's
//! descriptor has `D = head_dim · heads` channels ordered `d · heads + h` (the
//! reference permutes `B×h×t×d → B×t×d×h` and flattens the last two).
//!
//! Log-binning (`hierarchy = 2`, 17 bins, `17 · D` channels, 6,528 for
//! ViT-S/8): bin order is level `k = 0, 1`, then row offset, then column
//! offset, each in `{−3ᵏ, 0, 3ᵏ}`, skipping the centre for `k > 0`. Level 0
//! reads the neighbour's own descriptor, level 1 the 3×3 mean around it
//! (`AvgPool2d(3, stride 1, pad 1, count_include_pad=False)`: cells outside
//! the grid are not counted). A neighbour outside the grid is replaced by the
//! nearest grid cell (clamped row and column), as the reference does.

use crate::error::{AffCorrsError, Result};

/// Number of bins of the reference's log-binned descriptor (`1 + 8 · 2`).
pub const LOG_BINS: usize = 17;

/// Interleaves heads: `(heads, tokens, head_dim)` → `tokens × (head_dim · heads)`,
/// channel `d · heads + h`.
pub fn interleave_heads(
    facet: &[f32],
    heads: usize,
    tokens: usize,
    head_dim: usize,
) -> Result<Vec<f32>> {
    if facet.len() != heads * tokens * head_dim {
        return Err(AffCorrsError::Input(format!(
            "facet has {} values, expected {heads} heads x {tokens} tokens x {head_dim}",
            facet.len()
        )));
    }
    let dim = heads * head_dim;
    let mut out = vec![0.0; tokens * dim];
    for h in 0..heads {
        for t in 0..tokens {
            let src = &facet[(h * tokens + t) * head_dim..(h * tokens + t + 1) * head_dim];
            for (d, v) in src.iter().enumerate() {
                out[t * dim + d * heads + h] = *v;
            }
        }
    }
    Ok(out)
}

/// 3×3 mean over the grid cells that exist (`count_include_pad=False`).
fn box_mean3(desc: &[f32], nh: usize, nw: usize, dim: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; desc.len()];
    for y in 0..nh {
        for x in 0..nw {
            let o = &mut out[(y * nw + x) * dim..(y * nw + x + 1) * dim];
            let mut acc = vec![0.0f32; dim];
            let mut n = 0u32;
            for yy in y.saturating_sub(1)..(y + 2).min(nh) {
                for xx in x.saturating_sub(1)..(x + 2).min(nw) {
                    for (a, v) in acc
                        .iter_mut()
                        .zip(&desc[(yy * nw + xx) * dim..(yy * nw + xx + 1) * dim])
                    {
                        *a += v;
                    }
                    n += 1;
                }
            }
            for (d, a) in o.iter_mut().zip(&acc) {
                *d = a / n as f32;
            }
        }
    }
    out
}

/// The log-binned descriptors of an `nh × nw` grid of `dim`-channel patch
/// descriptors (row-major): `nh · nw × (17 · dim)`.
pub fn log_bin(desc: &[f32], nh: usize, nw: usize, dim: usize) -> Result<Vec<f32>> {
    if desc.len() != nh * nw * dim || nh == 0 || nw == 0 {
        return Err(AffCorrsError::Input(format!(
            "descriptors have {} values, expected a non-empty {nh}x{nw} grid of {dim}",
            desc.len()
        )));
    }
    let pooled = box_mean3(desc, nh, nw, dim);
    let levels: [&[f32]; 2] = [desc, &pooled];
    let out_dim = LOG_BINS * dim;
    let mut out = vec![0.0f32; nh * nw * out_dim];
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    for y in 0..nh {
        for x in 0..nw {
            let cell = &mut out[(y * nw + x) * out_dim..(y * nw + x + 1) * out_dim];
            let mut bin = 0;
            for (k, src) in levels.iter().enumerate() {
                let step = 3isize.pow(k as u32);
                for dy in [-step, 0, step] {
                    for dx in [-step, 0, step] {
                        if k > 0 && dy == 0 && dx == 0 {
                            continue;
                        }
                        let (yy, xx) = (clamp(y as isize + dy, nh), clamp(x as isize + dx, nw));
                        cell[bin * dim..(bin + 1) * dim]
                            .copy_from_slice(&src[(yy * nw + xx) * dim..(yy * nw + xx + 1) * dim]);
                        bin += 1;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// The saliency map AffCorrs uses: the CLS row of a block's attention
/// probabilities (`(heads, tokens)`, patch columns only, CLS column dropped),
/// averaged over `heads_used`, min-max normalized to `[0, 1]`. A constant map
/// (max = min) gives NaN in the reference; here it gives all zeros, and the
/// caller is told through the returned flag (`true` = degenerate).
pub fn cls_saliency(
    cls_attention: &[f32],
    heads: usize,
    heads_used: &[usize],
) -> Result<(Vec<f32>, bool)> {
    if heads == 0 || !cls_attention.len().is_multiple_of(heads) {
        return Err(AffCorrsError::Input(format!(
            "CLS attention of {} values does not split into {heads} heads",
            cls_attention.len()
        )));
    }
    let tokens = cls_attention.len() / heads;
    if let Some(h) = heads_used.iter().find(|h| **h >= heads) {
        return Err(AffCorrsError::Input(format!(
            "saliency head {h} of a {heads}-head block"
        )));
    }
    let mut mean = vec![0.0f32; tokens];
    for &h in heads_used {
        for (m, v) in mean
            .iter_mut()
            .zip(&cls_attention[h * tokens..(h + 1) * tokens])
        {
            *m += v;
        }
    }
    for m in &mut mean {
        *m /= heads_used.len().max(1) as f32;
    }
    let (lo, hi) = mean
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Ok((vec![0.0; tokens], true));
    }
    Ok((mean.iter().map(|v| (v - lo) / (hi - lo)).collect(), false))
}
