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

/// Makes `out` hold `n` values that the caller overwrites in full: a buffer
/// already of that length (the reused activations of the next layer) is left
/// as it is; otherwise it is zero-filled, in parallel when large (a serial
/// fill of a multi-MB buffer, page faults included, held up every core).
pub(crate) fn size_for_overwrite(out: &mut Vec<f32>, n: usize) {
    if out.len() == n {
        return;
    }
    out.clear();
    if n >= PAR_MIN {
        out.par_extend(rayon::iter::repeat_n(0.0f32, n));
    } else {
        out.resize(n, 0.0);
    }
}

/// Sets `out` to `rows` copies of `row` (a bias before an accumulating product).
pub(crate) fn fill_rows(out: &mut Vec<f32>, row: &[f32], rows: usize) {
    size_for_overwrite(out, rows * row.len());
    if row.is_empty() {
        return;
    }
    if out.len() >= PAR_MIN {
        out.par_chunks_mut(row.len())
            .for_each(|r| r.copy_from_slice(row));
    } else {
        out.chunks_exact_mut(row.len())
            .for_each(|r| r.copy_from_slice(row));
    }
}

/// Copies a tensor's values out as a flat `f32` vector (row-major).
pub fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()
}

/// In place `x = x * sigmoid(1.702 x)` (CLIP's QuickGELU).
pub fn quick_gelu(x: &mut [f32]) {
    bias_quick_gelu(x, &[]);
}

/// In place `x = QuickGELU(x + bias)`, `bias` broadcast over rows of its
/// length (empty: no bias): the activation of a product made without its
/// bias ([`Linear::forward_into_unbiased`]), one pass instead of two.
/// `x + bias` rounds as the biased product does.
pub fn bias_quick_gelu(x: &mut [f32], bias: &[f32]) {
    let width = if bias.is_empty() { 4096 } else { bias.len() };
    let rows_per_task = (4096 / width).max(1) * width;
    if x.len() >= PAR_MIN {
        x.par_chunks_mut(rows_per_task)
            .for_each(|c| bias_quick_gelu_rows(c, bias));
    } else {
        bias_quick_gelu_rows(x, bias);
    }
}

#[inline(always)]
fn bias_quick_gelu_impl(x: &mut [f32], bias: &[f32]) {
    // x / (1 + e^(-1.702 x)) = x · sigmoid(1.702 x)
    let f = |v: f32| v / (1.0 + crate::fastmath::exp(-1.702 * v));
    if bias.is_empty() {
        x.iter_mut().for_each(|v| *v = f(*v));
    } else {
        for row in x.chunks_mut(bias.len()) {
            row.iter_mut().zip(bias).for_each(|(v, &b)| *v = f(*v + b));
        }
    }
}

crate::simd_dispatch! {
    /// [`bias_quick_gelu`] on one task's rows.
    fn bias_quick_gelu_rows => bias_quick_gelu_impl(x: &mut [f32], bias: &[f32])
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

/// In place `x += y + bias` with `bias` broadcast over `dim`-wide rows: a
/// residual connection onto a product made without its bias
/// ([`Linear::forward_into_unbiased`]). `y + bias` is rounded first, as the
/// biased product followed by [`add_assign`] rounds. Errors on a length mismatch.
pub fn add_bias_assign(x: &mut [f32], y: &[f32], bias: Option<&[f32]>) -> Result<()> {
    let Some(b) = bias else {
        return add_assign(x, y);
    };
    if x.len() != y.len() || b.is_empty() || !x.len().is_multiple_of(b.len()) {
        bail!(
            "add_bias_assign: lengths {} and {} differ or are not rows of {}",
            x.len(),
            y.len(),
            b.len()
        );
    }
    let row = |(xr, yr): (&mut [f32], &[f32])| {
        for ((a, &v), &c) in xr.iter_mut().zip(yr).zip(b) {
            *a += v + c;
        }
    };
    let rows_per_task = (4096 / b.len()).max(1) * b.len();
    if x.len() >= PAR_MIN {
        x.par_chunks_mut(rows_per_task)
            .zip(y.par_chunks(rows_per_task))
            .for_each(|(xs, ys)| xs.chunks_mut(b.len()).zip(ys.chunks(b.len())).for_each(row));
    } else {
        x.chunks_mut(b.len()).zip(y.chunks(b.len())).for_each(row);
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
    fn bias_quick_gelu_is_quick_gelu_of_the_biased_rows() {
        for rows in [3, PAR_MIN / 8 + 5] {
            let bias = [0.25f32, -1.5, 3.0, 0.0, 0.75, -0.125, 2.0, 1.0];
            let x: Vec<f32> = (0..rows * 8)
                .map(|i| ((i * 13) % 29) as f32 / 4.0 - 3.5)
                .collect();
            let mut want: Vec<f32> = x.iter().enumerate().map(|(i, v)| v + bias[i % 8]).collect();
            quick_gelu(&mut want);
            let mut got = x.clone();
            bias_quick_gelu(&mut got, &bias);
            assert_eq!(got, want, "{rows} rows");
        }
    }

    #[test]
    fn fill_rows_and_sizing_give_the_requested_contents() {
        for rows in [0, 3, PAR_MIN / 4 + 1] {
            let mut out = vec![7.0; 5];
            fill_rows(&mut out, &[1.0, -2.0, 3.0, 0.5], rows);
            assert_eq!(out.len(), rows * 4);
            assert!(out.chunks(4).all(|r| r == [1.0, -2.0, 3.0, 0.5]));
        }
        let mut out = vec![7.0; 6];
        size_for_overwrite(&mut out, 6);
        assert_eq!(
            out,
            vec![7.0; 6],
            "same length: left for the caller to overwrite"
        );
        size_for_overwrite(&mut out, PAR_MIN + 3);
        assert!(out.len() == PAR_MIN + 3 && out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn unbiased_product_plus_bias_rounds_as_the_biased_one() {
        let (k, o, rows) = (7, 5, PAR_MIN / 5 + 3);
        let w: Vec<f32> = (0..o * k)
            .map(|i| ((i * 13) % 17) as f32 / 9.0 - 0.9)
            .collect();
        let b: Vec<f32> = (0..o).map(|i| i as f32 * 0.37 - 0.6).collect();
        let lin = Linear::from_parts(w, Some(b.clone()), k, o).unwrap();
        let x: Vec<f32> = (0..rows * k)
            .map(|i| ((i * 7) % 23) as f32 / 11.0 - 1.0)
            .collect();
        let res: Vec<f32> = (0..rows * o).map(|i| ((i * 3) % 19) as f32 / 5.0).collect();
        let mut biased = Vec::new();
        lin.forward_into(&x, rows, &mut biased).unwrap();
        let mut want = res.clone();
        add_assign(&mut want, &biased).unwrap();
        let mut plain = Vec::new();
        lin.forward_into_unbiased(&x, rows, &mut plain).unwrap();
        let mut got = res.clone();
        add_bias_assign(&mut got, &plain, lin.bias()).unwrap();
        assert_eq!(got, want);
        assert!(add_bias_assign(&mut got, &plain[1..], lin.bias()).is_err());
        assert!(add_bias_assign(&mut got[1..], &plain[1..], lin.bias()).is_err());
    }

    #[test]
    fn add_assign_checks_lengths() {
        let mut x = vec![1.0, 2.0];
        add_assign(&mut x, &[0.5, 0.25]).unwrap();
        assert_eq!(x, vec![1.5, 2.25]);
        assert!(add_assign(&mut x, &[1.0]).is_err());
    }

    #[test]
    fn every_simd_path_of_bias_quick_gelu_gives_the_baselines_bits() {
        use crate::simd::{compare_builds, test_values};
        let x = test_values(7 * 45, 2, 9.0);
        let bias = test_values(45, 3, 1.0);
        for b in [&bias[..], &[]] {
            let want = compare_builds("bias_quick_gelu_rows", bias_quick_gelu_rows::on, |f| {
                let mut y = x.clone();
                f(&mut y, b);
                y
            });
            let mut y = x.clone();
            bias_quick_gelu_rows(&mut y, b);
            assert_eq!(y, want);
        }
    }
}
