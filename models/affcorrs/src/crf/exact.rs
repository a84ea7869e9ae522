//! The exact O(N²) mean field: the test oracle for the lattice.
//!
//! Same iteration as [`super::DenseCrf2d::inference`], but every kernel is
//! the true Gaussian `K_ij = exp(−½‖f_i − f_j‖²)` (self term included, as the
//! lattice includes it), summed directly in f64. The lattice filter equals
//! `c·K` only approximately and for an unknown constant c; every supported
//! normalization divides c out (symmetric: `c/√c·√c`), so no constant is
//! needed here.

use super::{Compatibility, DenseCrf2d, Normalization};
use crate::error::{AffCorrsError, Result};
use rayon::prelude::*;

/// Largest image (pixels) the exact mean field accepts: 4·N² bytes per kernel.
pub const MAX_PIXELS: usize = 4096;

/// Dense kernel matrix and its normalization vector.
struct DenseKernel {
    k: Vec<f32>,
    /// `None` → identity (never: `None` is rejected).
    norm: Vec<f64>,
    pre: bool,
    post: bool,
    weight: f64,
}

pub(super) fn inference(crf: &DenseCrf2d, n_iter: usize) -> Result<Vec<f32>> {
    let (n, m) = (crf.n(), crf.n_labels);
    if n > MAX_PIXELS {
        return Err(AffCorrsError::Input(format!(
            "dense CRF: the exact mean field takes at most {MAX_PIXELS} pixels, got {n}"
        )));
    }
    let mut kernels = Vec::with_capacity(crf.pairwise.len());
    for pw in &crf.pairwise {
        if pw.normalization == Normalization::None {
            return Err(AffCorrsError::Input(
                "dense CRF: the exact mean field needs a normalized kernel (not Normalization::None)".into(),
            ));
        }
        let d = pw.d;
        let f = &pw.features;
        let mut k = vec![0.0f32; n * n];
        k.par_chunks_mut(n).enumerate().for_each(|(i, row)| {
            let fi = &f[i * d..(i + 1) * d];
            for (j, kv) in row.iter_mut().enumerate() {
                let fj = &f[j * d..(j + 1) * d];
                let d2: f64 = fi
                    .iter()
                    .zip(fj)
                    .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                    .sum();
                *kv = (-0.5 * d2).exp() as f32;
            }
        });
        let sums: Vec<f64> = k
            .par_chunks(n)
            .map(|r| r.iter().map(|&v| v as f64).sum())
            .collect();
        let (pre, post) = match pw.normalization {
            Normalization::Symmetric => (true, true),
            Normalization::Before => (true, false),
            _ => (false, true),
        };
        let norm = match pw.normalization {
            Normalization::Symmetric => sums.iter().map(|s| 1.0 / s.sqrt()).collect(),
            _ => sums.iter().map(|s| 1.0 / s).collect(),
        };
        let Compatibility::Potts(w) = pw.compat;
        kernels.push(DenseKernel {
            k,
            norm,
            pre,
            post,
            weight: w as f64,
        });
    }

    // Pixel-major f64 state.
    let neg_u: Vec<f64> = (0..n * m)
        .map(|t| -(crf.unary[(t % m) * n + t / m] as f64))
        .collect();
    let mut q = softmax(&neg_u, m);
    for _ in 0..n_iter {
        let mut logits = neg_u.clone();
        for kern in &kernels {
            let input: Vec<f64> = if kern.pre {
                (0..n * m).map(|t| q[t] * kern.norm[t / m]).collect()
            } else {
                q.clone()
            };
            let msg: Vec<f64> = kern
                .k
                .par_chunks(n)
                .enumerate()
                .flat_map_iter(|(i, row)| {
                    let mut acc = vec![0.0f64; m];
                    for (j, &kv) in row.iter().enumerate() {
                        for l in 0..m {
                            acc[l] += kv as f64 * input[j * m + l];
                        }
                    }
                    let s = if kern.post { kern.norm[i] } else { 1.0 };
                    acc.into_iter().map(move |v| v * s)
                })
                .collect();
            for (lv, mv) in logits.iter_mut().zip(&msg) {
                *lv += kern.weight * mv;
            }
        }
        q = softmax(&logits, m);
    }
    let mut out = vec![0.0f32; n * m];
    for (t, v) in q.iter().enumerate() {
        out[(t % m) * n + t / m] = *v as f32;
    }
    Ok(out)
}

fn softmax(x: &[f64], m: usize) -> Vec<f64> {
    let mut out = vec![0.0f64; x.len()];
    for (o, xp) in out.chunks_exact_mut(m).zip(x.chunks_exact(m)) {
        let mx = xp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut s = 0.0;
        for (ov, &xv) in o.iter_mut().zip(xp) {
            *ov = (xv - mx).exp();
            s += *ov;
        }
        o.iter_mut().for_each(|v| *v /= s);
    }
    out
}
