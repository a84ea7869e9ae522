//! Layer normalisation over the last axis.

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

    /// Normalises each `dim`-wide row of `x` into a new buffer.
    pub fn forward(&self, x: &[f32]) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.forward_into(x, &mut out)?;
        Ok(out)
    }

    /// As [`Self::forward`], writing into `out` (resized, allocation reused).
    pub fn forward_into(&self, x: &[f32], out: &mut Vec<f32>) -> Result<()> {
        let dim = self.weight.len();
        if dim == 0 || !x.len().is_multiple_of(dim) {
            bail!("layer norm: {} values are not rows of {dim}", x.len());
        }
        out.clear();
        out.resize(x.len(), 0.0);
        let row = |(o, r): (&mut [f32], &[f32])| self.row(r, o);
        if x.len() >= PAR_MIN {
            out.par_chunks_mut(dim).zip(x.par_chunks(dim)).for_each(row);
        } else {
            out.chunks_mut(dim).zip(x.chunks(dim)).for_each(row);
        }
        Ok(())
    }

    fn row(&self, x: &[f32], out: &mut [f32]) {
        let n = x.len() as f32;
        let mean = lane_sum(x.iter().copied()) / n;
        let var = lane_sum(x.iter().map(|v| (v - mean) * (v - mean))) / n;
        let inv = 1.0 / (var + self.eps).sqrt();
        for (((o, v), w), b) in out.iter_mut().zip(x).zip(&self.weight).zip(&self.bias) {
            *o = (v - mean) * inv * w + b;
        }
    }
}

/// Sum with eight interleaved accumulators (vectorises, and is more accurate than one running sum).
fn lane_sum(it: impl Iterator<Item = f32>) -> f32 {
    let mut acc = [0.0f32; 8];
    for (i, v) in it.enumerate() {
        acc[i & 7] += v;
    }
    acc.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_rows() {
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
}
