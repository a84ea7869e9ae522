//! Fully connected layer with the bias fused into the product.

use super::to_vec;
use crate::gemm::{matmul, matmul_raw, MatRef, Threads};
use candle_core::{bail, Result};
use candle_nn::VarBuilder;
use rayon::prelude::*;

/// Width of one weight panel of [`Linear::into_panels`] (four AVX-512 registers).
const PANEL: usize = 64;

/// Rows of the input one panel product takes at a time: its block of the
/// input (≤ 256 × in_dim) stays in L2 while it meets every panel.
const PANEL_ROWS: usize = 256;

/// `y = x Wᵀ + b`; loads PyTorch's `(out, in)` weight.
///
/// The weight is kept transposed, `(in, out)` row-major: `gemm` then reads it
/// in place as the packed operand of its micro-kernel instead of repacking the
/// whole matrix on every call, which costs 25–40% for few-row inputs
/// (batch-1 image: 50 rows; text: ≤ 77 rows). Measured single-threaded on
/// 50×768×2304: 1.95 ms → 1.47 ms.
///
/// [`Self::into_panels`] stores the weight instead as column panels, each
/// contiguous: for the few-row products of batch-1 transformers, which stream
/// the weights once, reading `in × out` row-major walks the memory with a
/// stride of one row per step (a new 4 KiB page every step or two, which the
/// prefetchers do not follow), and the products run at half speed.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `(in_dim, out_dim)` row-major, or panels (see [`Self::into_panels`]).
    weight_t: Vec<f32>,
    /// Whether `weight_t` holds [`PANEL`]-column panels.
    panels: bool,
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
            panels: false,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// The same layer with its weight stored as column panels: panel `p`
    /// holds output columns `[64p, 64p + w)` (`w` = 64, less in the last) as
    /// an `in_dim × w` row-major block, the panels one after the other.
    /// Products then run panel by panel, `PANEL_ROWS` input rows at a
    /// time, the panels and row blocks split over the threads. Every output
    /// element is summed over the same `in_dim` products as before.
    pub fn into_panels(mut self) -> Self {
        if self.panels {
            return self;
        }
        let (k, n) = (self.in_dim, self.out_dim);
        let mut packed = Vec::with_capacity(k * n);
        for c0 in (0..n).step_by(PANEL) {
            let w = PANEL.min(n - c0);
            for r in 0..k {
                packed.extend_from_slice(&self.weight_t[r * n + c0..r * n + c0 + w]);
            }
        }
        self.weight_t = packed;
        self.panels = true;
        self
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
        if layers.iter().any(|l| l.panels) {
            bail!("linear concat: concatenate before into_panels");
        }
        Ok(Self {
            weight_t,
            panels: false,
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
        if self.panels {
            return self.panel_product(x, rows, out, bias.is_some());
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

    /// `out (+)= x · W` with `W` in panels: tasks are (row block, panel
    /// group) pairs, enough of them to occupy every thread.
    fn panel_product(
        &self,
        x: &[f32],
        rows: usize,
        out: &mut [f32],
        accumulate: bool,
    ) -> Result<()> {
        let (k, n) = (self.in_dim, self.out_dim);
        if rows == 0 || n == 0 {
            return Ok(());
        }
        let panels = n.div_ceil(PANEL);
        let row_blocks = rows.div_ceil(PANEL_ROWS);
        let threads = if rows * k * n < (1 << 19) {
            1
        } else {
            rayon::current_num_threads()
        };
        let groups = threads.div_ceil(row_blocks).clamp(1, panels);
        let per_group = panels.div_ceil(groups);
        let dst = SharedDst(out.as_mut_ptr(), out.len());
        let dst = &dst;
        let task = |t: usize| -> Result<()> {
            let (rb, g) = (t / groups, t % groups);
            let r0 = rb * PANEL_ROWS;
            let nr = PANEL_ROWS.min(rows - r0);
            let lhs = MatRef::row_major(&x[r0 * k..(r0 + nr) * k], nr, k);
            for p in g * per_group..((g + 1) * per_group).min(panels) {
                let c0 = p * PANEL;
                let w = PANEL.min(n - c0);
                let panel = &self.weight_t[c0 * k..c0 * k + w * k];
                let at = r0 * n + c0;
                // SAFETY: `out` is exclusively borrowed for the call; tasks
                // write disjoint (row block, panel) tiles of it, the tile
                // starts inside it and `matmul_raw` checks that it fits.
                unsafe {
                    matmul_raw(
                        dst.0.add(at),
                        dst.1 - at,
                        n,
                        accumulate,
                        lhs,
                        MatRef::row_major(panel, k, w),
                        Threads::Single,
                    )?;
                }
            }
            Ok(())
        };
        let tasks = row_blocks * groups;
        if tasks == 1 {
            task(0)
        } else {
            (0..tasks).into_par_iter().try_for_each(task)
        }
    }
}

/// An output buffer (pointer, length) whose disjoint tiles threads write at once.
#[derive(Clone, Copy)]
struct SharedDst(*mut f32, usize);

// SAFETY: only used for tiles that no two tasks share (see `panel_product`).
unsafe impl Send for SharedDst {}
unsafe impl Sync for SharedDst {}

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

    #[test]
    fn panels_give_the_same_products() {
        // Integer-valued: every summation order is exact. Widths with a
        // narrow last panel, row counts across the row-block size.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        for (k, n, rows) in [(300, 150, 7), (64, 64, 600), (33, 200, 257), (5, 3, 2)] {
            let w: Vec<f32> = (0..n * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
            let b: Vec<f32> = (0..n).map(|i| (i % 5) as f32).collect();
            let x: Vec<f32> = (0..rows * k).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
            let plain = Linear::from_parts(w, Some(b), k, n).unwrap();
            let packed = plain.clone().into_panels();
            let want = plain.forward(&x, rows).unwrap();
            let got = pool.install(|| packed.forward(&x, rows)).unwrap();
            assert_eq!(got, want, "{k}x{n}, {rows} rows");
            let mut unbiased = vec![1.0; 3];
            packed
                .forward_into_unbiased(&x, rows, &mut unbiased)
                .unwrap();
            let mut want_unbiased = Vec::new();
            plain
                .forward_into_unbiased(&x, rows, &mut want_unbiased)
                .unwrap();
            assert_eq!(unbiased, want_unbiased);
            assert!(Linear::concat(&[packed.clone(), packed]).is_err());
        }
    }
}
