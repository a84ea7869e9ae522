//! Fully connected layer with the bias fused into the product.

use super::to_vec;
use crate::gemm::{matmul, MatRef, Threads};
use candle_core::{bail, Result};
use candle_nn::VarBuilder;

/// `y = x Wᵀ + b`; loads PyTorch's `(out, in)` weight.
///
/// The weight is kept transposed, `(in, out)` row-major: `gemm` then reads it
/// in place as the packed operand of its micro-kernel instead of repacking the
/// whole matrix on every call, which costs 25–40% for few-row inputs
/// (batch-1 image: 50 rows; text: ≤ 77 rows). Measured single-threaded on
/// 50×768×2304: 1.95 ms → 1.47 ms.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `(in_dim, out_dim)` row-major.
    weight_t: Vec<f32>,
    bias: Option<Vec<f32>>,
    in_dim: usize,
    out_dim: usize,
}

impl Linear {
    /// Loads `weight` `(out_dim, in_dim)` and, if `with_bias`, `bias` `(out_dim,)` from `vb`.
    pub fn load(in_dim: usize, out_dim: usize, with_bias: bool, vb: VarBuilder) -> Result<Self> {
        let weight = to_vec(&vb.get((out_dim, in_dim), "weight")?)?;
        let bias = if with_bias {
            Some(to_vec(&vb.get(out_dim, "bias")?)?)
        } else {
            None
        };
        Self::from_parts(weight, bias, in_dim, out_dim)
    }

    /// Builds a layer from a PyTorch-layout `(out_dim, in_dim)` row-major weight and
    /// an optional bias; errors when the lengths disagree with the dimensions.
    pub fn from_parts(
        weight: Vec<f32>,
        bias: Option<Vec<f32>>,
        in_dim: usize,
        out_dim: usize,
    ) -> Result<Self> {
        if weight.len() != in_dim * out_dim || bias.as_ref().is_some_and(|b| b.len() != out_dim) {
            bail!("linear: weight/bias lengths do not match ({out_dim}, {in_dim})");
        }
        let mut weight_t = vec![0.0; weight.len()];
        for (o, row) in weight.chunks_exact(in_dim.max(1)).enumerate() {
            for (i, &v) in row.iter().enumerate() {
                weight_t[i * out_dim + o] = v;
            }
        }
        Ok(Self {
            weight_t,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// Stacks layers with the same input along the output axis (q, k, v → one QKV product).
    pub fn concat(layers: &[Linear]) -> Result<Self> {
        let Some(first) = layers.first() else {
            bail!("linear concat: no layers")
        };
        let in_dim = first.in_dim;
        if layers
            .iter()
            .any(|l| l.in_dim != in_dim || l.bias.is_some() != first.bias.is_some())
        {
            bail!("linear concat: layers differ in input width or bias");
        }
        let out_dim = layers.iter().map(|l| l.out_dim).sum();
        // (in, out) layout: row i of the result is row i of every layer, side by side.
        let mut weight_t = Vec::with_capacity(in_dim * out_dim);
        for i in 0..in_dim {
            for l in layers {
                weight_t.extend_from_slice(&l.weight_t[i * l.out_dim..(i + 1) * l.out_dim]);
            }
        }
        let bias = first.bias.as_ref().map(|_| {
            layers
                .iter()
                .flat_map(|l| l.bias.iter().flatten().copied())
                .collect()
        });
        Ok(Self {
            weight_t,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// `x` is `rows × in_dim` row-major; returns `rows × out_dim`.
    pub fn forward(&self, x: &[f32], rows: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.forward_into(x, rows, &mut out)?;
        Ok(out)
    }

    /// The bias, if the layer has one.
    pub fn bias(&self) -> Option<&[f32]> {
        self.bias.as_deref()
    }

    /// As [`Self::forward`], writing into `out` (resized; its allocation is reused, which
    /// spares the page faults of a fresh multi-MB buffer per layer).
    pub fn forward_into(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        self.product_into(x, rows, out, true)
    }

    /// `x Wᵀ` without the bias, for a caller that adds [`Self::bias`] in a
    /// pass it makes anyway (the activation, the residual sum: see
    /// [`super::add_bias_assign`]) instead of filling `out` with it first.
    /// `(x Wᵀ) + b` then rounds exactly as `b + x Wᵀ` does.
    pub fn forward_into_unbiased(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        self.product_into(x, rows, out, false)
    }

    fn product_into(
        &self,
        x: &[f32],
        rows: usize,
        out: &mut Vec<f32>,
        with_bias: bool,
    ) -> Result<()> {
        if x.len() != rows * self.in_dim {
            bail!(
                "linear: input has {} values, expected {rows} x {}",
                x.len(),
                self.in_dim
            );
        }
        // With a bias the product accumulates onto it; without, it overwrites.
        let bias = self.bias.as_deref().filter(|_| with_bias);
        match bias {
            Some(b) => super::fill_rows(out, b, rows),
            None => super::size_for_overwrite(out, rows * self.out_dim),
        }
        let w = MatRef::row_major(&self.weight_t, self.in_dim, self.out_dim);
        matmul(
            out,
            self.out_dim,
            bias.is_some(),
            MatRef::row_major(x, rows, self.in_dim),
            w,
            Threads::Pool,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_and_concat_match_definition() {
        let a = Linear::from_parts(
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            Some(vec![0.5, -0.5]),
            3,
            2,
        )
        .unwrap();
        let b = Linear::from_parts(vec![-1.0, 0.0, 1.0], Some(vec![2.0]), 3, 1).unwrap();
        let x = [1.0, 0.0, -1.0, 2.0, 1.0, 0.0];
        assert_eq!(a.forward(&x, 2).unwrap(), vec![-1.5, -2.5, 4.5, 12.5]);
        let ab = Linear::concat(&[a, b]).unwrap();
        assert_eq!(
            ab.forward(&x, 2).unwrap(),
            vec![-1.5, -2.5, 0.0, 4.5, 12.5, 0.0]
        );
        assert!(ab.forward(&x[..5], 2).is_err());
    }
}
