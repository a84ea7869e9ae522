//! Layer normalization over the last axis.

use super::{to_vec, PAR_MIN};
use candle_core::{bail, Result};
use candle_nn::VarBuilder;
use rayon::prelude::*;

/// `y = (x - mean) / sqrt(var + eps) * weight + bias` per row (biased variance, as PyTorch).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    weight: Vec<f32>,
    bias: Vec<f32>,
    eps: f32,
}

impl LayerNorm {
    /// Loads `weight` and `bias` `(dim,)` from `vb`.
    pub fn load(dim: usize, eps: f32, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: to_vec(&vb.get(dim, "weight")?)?,
            bias: to_vec(&vb.get(dim, "bias")?)?,
            eps,
        })
    }

    /// Builds a layer norm from raw parts; errors when the lengths differ.
    pub fn from_parts(weight: Vec<f32>, bias: Vec<f32>, eps: f32) -> Result<Self> {
        if weight.len() != bias.len() {
            bail!(
                "layer norm: weight has {} values, bias {}",
                weight.len(),
                bias.len()
            );
        }
        Ok(Self { weight, bias, eps })
    }

    /// Normalizes each `dim`-wide row of `x` into a new buffer.
    pub fn forward(&self, x: &[f32]) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.forward_into(x, &mut out)?;
        Ok(out)
    }

    /// As [`Self::forward`], writing into `out` (resized, allocation reused).
    pub fn forward_into(&self, x: &[f32], out: &mut Vec<f32>) -> Result<()> {
        self.check(x.len())?;
        if x.len() >= PAR_MIN {
            let dim = self.weight.len();
            super::size_for_overwrite(out, x.len());
            out.par_chunks_mut(dim)
                .zip(x.par_chunks(dim))
                .for_each(|(r, src)| {
                    r.copy_from_slice(src);
                    normalize_rows(r, &self.weight, &self.bias, self.eps)
                });
        } else {
            out.clear();
            out.extend_from_slice(x);
            normalize_rows(out, &self.weight, &self.bias, self.eps);
        }
        Ok(())
    }

    /// Normalizes each `dim`-wide row of `x` in place on the calling thread
    /// (for use inside an outer parallel loop).
    pub fn forward_in_place(&self, x: &mut [f32]) -> Result<()> {
        self.check(x.len())?;
        normalize_rows(x, &self.weight, &self.bias, self.eps);
        Ok(())
    }

    fn check(&self, len: usize) -> Result<()> {
        let dim = self.weight.len();
        if dim == 0 || !len.is_multiple_of(dim) {
            bail!("layer norm: {len} values are not rows of {dim}");
        }
        Ok(())
    }
}

/// `Σ f(x_i)` with eight interleaved accumulators (element `i` into
/// accumulator `i mod 8`): vectorises, and is more accurate than one running sum.
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut chunks = x.chunks_exact(8);
    for ch in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(ch) {
            *a += f(v);
        }
    }
    for (a, &v) in acc.iter_mut().zip(chunks.remainder()) {
        *a += f(v);
    }
    acc.iter().sum()
}

/// Two-pass layer norm of every `w.len()`-wide row, in place.
#[inline(always)]
fn normalize_rows_impl(x: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
    let n = w.len() as f32;
    for row in x.chunks_exact_mut(w.len()) {
        let mean = lane_sum(row, |v| v) / n;
        let var = lane_sum(row, |v| (v - mean) * (v - mean)) / n;
        let inv = 1.0 / (var + eps).sqrt();
        for ((v, w), b) in row.iter_mut().zip(w).zip(b) {
            *v = (*v - mean) * inv * w + b;
        }
    }
}

crate::simd_dispatch! {
    /// [`normalize_rows_impl`] for the CPU at hand.
    fn normalize_rows => normalize_rows_impl(x: &mut [f32], w: &[f32], b: &[f32], eps: f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalizes_rows() {
        let ln =
            LayerNorm::from_parts(vec![1.0, 2.0, 1.0, 1.0], vec![0.0, 0.0, 1.0, 0.0], 0.0).unwrap();
        let y = ln
            .forward(&[1.0, 2.0, 3.0, 4.0, 2.0, 2.0, 2.0, 6.0])
            .unwrap();
        let s = 1.25f32.sqrt();
        let want = [-1.5 / s, -1.0 / s, 1.0 + 0.5 / s, 1.5 / s];
        for (a, b) in y[..4].iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
        assert!((y[7] - 3.0f32.sqrt()).abs() < 1e-6);
        assert!(ln.forward(&[1.0; 5]).is_err());
    }

    #[test]
    fn normalize_rows_matches_f64_layer_norm() {
        let c = 70usize;
        let w: Vec<f32> = (0..c).map(|i| 1.0 + i as f32 * 0.01).collect();
        let b: Vec<f32> = (0..c).map(|i| i as f32 * -0.02).collect();
        let x: Vec<f32> = (0..3 * c)
            .map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.7 + 3.0)
            .collect();
        let ln = LayerNorm::from_parts(w.clone(), b.clone(), 1e-5).unwrap();
        let mut got = x.clone();
        ln.forward_in_place(&mut got).unwrap();
        assert_eq!(
            ln.forward(&x).unwrap(),
            got,
            "in place and into a buffer agree"
        );
        for (r, g) in x.chunks(c).zip(got.chunks(c)) {
            let u = r.iter().map(|&v| f64::from(v)).sum::<f64>() / c as f64;
            let var = r.iter().map(|&v| (f64::from(v) - u).powi(2)).sum::<f64>() / c as f64;
            for i in 0..c {
                let want =
                    (f64::from(r[i]) - u) / (var + 1e-5).sqrt() * f64::from(w[i]) + f64::from(b[i]);
                assert!((f64::from(g[i]) - want).abs() < 2e-6, "{} vs {want}", g[i]);
            }
        }
    }

    #[test]
    fn every_simd_path_of_normalize_rows_gives_the_baselines_bits() {
        use crate::simd::{compare_builds, test_values};
        for (dim, rows) in [(768, 3), (45, 7), (5, 2)] {
            let mut x = test_values(dim * rows, 4, 3.0);
            // A constant row: variance 0, the result is the bias.
            x[..dim].fill(0.25);
            let (w, b) = (test_values(dim, 5, 2.0), test_values(dim, 6, 0.5));
            let want = compare_builds("normalize_rows", normalize_rows::on, |f| {
                let mut y = x.clone();
                f(&mut y, &w, &b, 1e-6);
                y
            });
            let mut y = x.clone();
            normalize_rows(&mut y, &w, &b, 1e-6);
            assert_eq!(y, want);
        }
    }
}
