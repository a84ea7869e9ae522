//! Transformer layers on plain row-major `f32` buffers.
//!
//! A token activation is a `rows × dim` row-major `Vec<f32>` (rows = batch ×
//! sequence). Working on slices instead of candle tensors removes the
//! per-op allocation, the broadcast copies and the head transposes that make
//! candle's CPU transformer 2.5–3× slower than PyTorch; weights are read once
//! from a `VarBuilder` (so missing tensors still fail with their names).

mod attention;
mod linear;
mod norm;

pub use attention::{multi_head_attention, multi_head_attention_into, AttentionShape};
pub use linear::Linear;
pub use norm::LayerNorm;

use candle_core::{bail, DType, Result, Tensor};
use rayon::prelude::*;

/// Rows × columns below which elementwise passes stay on one thread.
const PAR_MIN: usize = 1 << 15;

/// Copies a tensor's values out as a flat `f32` vector (row-major).
pub fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()
}

/// In place `x = x * sigmoid(1.702 x)` (CLIP's QuickGELU).
pub fn quick_gelu(x: &mut [f32]) {
    let f = |v: &mut f32| *v /= 1.0 + (-1.702 * *v).exp();
    if x.len() >= PAR_MIN {
        x.par_chunks_mut(4096)
            .for_each(|c| c.iter_mut().for_each(f));
    } else {
        x.iter_mut().for_each(f);
    }
}

/// In place `x += y` (residual connections). Errors on a length mismatch.
pub fn add_assign(x: &mut [f32], y: &[f32]) -> Result<()> {
    if x.len() != y.len() {
        bail!("add_assign: lengths {} and {} differ", x.len(), y.len());
    }
    if x.len() >= PAR_MIN {
        x.par_chunks_mut(4096)
            .zip(y.par_chunks(4096))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
    } else {
        x.iter_mut().zip(y).for_each(|(a, b)| *a += b);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quick_gelu_matches_definition() {
        let mut x: Vec<f32> = (-50..50).map(|i| i as f32 / 7.0).collect();
        let want: Vec<f32> = x
            .iter()
            .map(|&v| v * (1.0 / (1.0 + (-1.702 * v).exp())))
            .collect();
        quick_gelu(&mut x);
        for (a, b) in x.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn add_assign_checks_lengths() {
        let mut x = vec![1.0, 2.0];
        add_assign(&mut x, &[0.5, 0.25]).unwrap();
        assert_eq!(x, vec![1.5, 2.25]);
        assert!(add_assign(&mut x, &[1.0]).is_err());
    }
}
