//! Small layers shared by the SAM networks, on candle tensors.

use crate::fastmath;
use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;
use tog_nn::dense::LayerNorm;

/// `nn.Linear` with the weight stored transposed (`in × out`, contiguous) so
/// the product is one plain GEMM over all leading dimensions.
#[derive(Debug, Clone)]
pub(crate) struct Lin {
    wt: Tensor,
    bias: Option<Tensor>,
    out_dim: usize,
}

impl Lin {
    /// Loads `weight` (`out × in`) and, when `bias`, `bias` (`out`).
    pub(crate) fn new(in_dim: usize, out_dim: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let w = vb.get((out_dim, in_dim), "weight")?;
        let bias = if bias {
            Some(vb.get(out_dim, "bias")?)
        } else {
            None
        };
        Ok(Lin {
            wt: w.t()?.contiguous()?,
            bias,
            out_dim,
        })
    }

    /// The weight, transposed: `in × out`.
    pub(crate) fn weight_t(&self) -> &Tensor {
        &self.wt
    }

    /// `(…, in) → (…, out)`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let in_dim = dims.last().copied().unwrap_or(0);
        let rows = x.elem_count() / in_dim.max(1);
        let y = x.reshape((rows, in_dim))?.matmul(&self.wt)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out = dims;
        if let Some(l) = out.last_mut() {
            *l = self.out_dim;
        }
        y.reshape(out)
    }
}

/// `nn.LayerNorm` over the last dimension.
#[derive(Debug, Clone)]
pub(crate) struct Norm {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
    /// The same parameters for in-place row normalization of plain buffers.
    rows: LayerNorm,
}

impl Norm {
    /// Loads `weight` and `bias` of length `dim`.
    pub(crate) fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get(dim, "weight")?;
        let bias = vb.get(dim, "bias")?;
        Ok(Norm {
            rows: LayerNorm::from_parts(weight.to_vec1()?, bias.to_vec1()?, eps as f32)?,
            weight,
            bias,
            eps: eps as f32,
        })
    }

    /// Normalizes each row of `x` (rows of the norm's width) in place, on the
    /// calling thread.
    pub(crate) fn normalize_rows(&self, x: &mut [f32]) -> Result<()> {
        self.rows.forward_in_place(x)
    }

    /// Normalizes the last dimension.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = x.contiguous()?;
        candle_nn::ops::layer_norm(&x, &self.weight, &self.bias, self.eps)
    }
}

/// Runs `f` on the f32 elements of a CPU tensor, in row-major order,
/// without copying when the tensor is contiguous.
pub(crate) fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        candle_core::Storage::Cpu(cpu) => {
            let s = cpu.as_slice::<f32>()?;
            let (o1, o2) = layout
                .contiguous_offsets()
                .ok_or_else(|| candle_core::Error::Msg("tensor is not contiguous".into()))?;
            f(&s[o1..o2])
        }
        _ => candle_core::bail!("tog-sam runs on CPU tensors only"),
    }
}

/// segment-anything's `LayerNorm2d` applied to a channels-last tensor: it
/// normalizes over channels, which is the last dimension here. Same
/// arithmetic as upstream's mean/variance form.
#[derive(Debug, Clone)]
pub(crate) struct Norm2d {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl Norm2d {
    /// Loads `weight` and `bias` of length `channels`.
    pub(crate) fn new(channels: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Norm2d {
            weight: vb.get(channels, "weight")?,
            bias: vb.get(channels, "bias")?,
            eps,
        })
    }

    /// Normalizes the last (channel) dimension.
    pub(crate) fn forward_channels_last(&self, x: &Tensor) -> Result<Tensor> {
        let u = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&u)?;
        let s = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(s + self.eps)?.sqrt()?)?;
        xn.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// A `k × k`, stride-`k` 2-D convolution (no overlap, no padding) as one GEMM
/// on channels-last patches: `(B, C, H, W) → (B, H/k, W/k, O)`.
#[derive(Debug, Clone)]
pub(crate) struct PatchConv {
    lin: Lin,
    k: usize,
    in_ch: usize,
}

impl PatchConv {
    /// Loads `weight` (`O × C × k × k`) and `bias` (`O`).
    pub(crate) fn new(in_ch: usize, out_ch: usize, k: usize, vb: VarBuilder) -> Result<Self> {
        let w = vb.get((out_ch, in_ch, k, k), "weight")?;
        let bias = vb.get(out_ch, "bias")?;
        let wt = w.reshape((out_ch, in_ch * k * k))?.t()?.contiguous()?;
        Ok(PatchConv {
            lin: Lin {
                wt,
                bias: Some(bias),
                out_dim: out_ch,
            },
            k,
            in_ch,
        })
    }

    /// `(B, C, H, W) → (B, H/k, W/k, O)`; `H` and `W` must be multiples of `k`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let k = self.k;
        if c != self.in_ch || h % k != 0 || w % k != 0 {
            candle_core::bail!(
                "patch embedding: input {:?} is not (B, {}, k·m, k·n) with k = {k}",
                x.dims(),
                self.in_ch
            );
        }
        let (gh, gw) = (h / k, w / k);
        let patches = x
            .reshape((b, c, gh, k, gw, k))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b, gh, gw, c * k * k))?;
        self.lin.forward(&patches)
    }
}

/// Softmax over the last dimension of an f32 tensor, rows split over rayon.
pub(crate) fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    use rayon::prelude::*;
    let row = x.dim(D::Minus1)?;
    let mut v = x.flatten_all()?.to_vec1::<f32>()?;
    if let Some(rows_per_task) = (1usize << 14).checked_div(row) {
        let rows_per_task = rows_per_task.max(1);
        v.par_chunks_mut(rows_per_task * row)
            .for_each(|c| tog_nn::fastmath::softmax_rows(c, row, 1.0));
    }
    Tensor::from_vec(v, x.shape(), x.device())
}

/// Softmax over dimension 1 of an f32 tensor `(G, T, N)`, blocks split over rayon.
pub(crate) fn softmax_dim1(x: &Tensor) -> Result<Tensor> {
    use rayon::prelude::*;
    let (_, t, n) = x.dims3()?;
    let mut v = x.flatten_all()?.to_vec1::<f32>()?;
    if t * n > 0 {
        v.par_chunks_mut(t * n)
            .for_each(|c| fastmath::softmax_cols(c, t, n));
    }
    Tensor::from_vec(v, x.shape(), x.device())
}

/// Exact (erf) GELU, as `nn.GELU()` (see [`tog_nn::fastmath::gelu`]), over rayon.
pub(crate) fn gelu(x: &Tensor) -> Result<Tensor> {
    use rayon::prelude::*;
    let mut v = x.flatten_all()?.to_vec1::<f32>()?;
    v.par_chunks_mut(1 << 14)
        .for_each(tog_nn::fastmath::gelu_in_place);
    Tensor::from_vec(v, x.shape(), x.device())
}

impl Lin {
    /// A bias-free layer from an `out × in` weight.
    pub(crate) fn from_weight(w: &Tensor) -> Result<Self> {
        let (out_dim, _) = w.dims2()?;
        Ok(Lin {
            wt: w.t()?.contiguous()?,
            bias: None,
            out_dim,
        })
    }
}

/// `nn.Linear` on plain row-major buffers, multiplied on the calling
/// thread: the encoder splits its token rows over rayon itself and runs one
/// single-threaded product per row block (see `image_encoder`). The weight
/// is kept in PyTorch's `out × in` layout, which makes the transposed
/// product `W · xᵀ` (`out × rows`, what [`Dense::rows_t_into`] computes) the
/// direct one; `gemm` runs it 10–15% faster than `x · Wᵀ` on AVX-512.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    w: Vec<f32>,
    bias: Option<Vec<f32>>,
    in_dim: usize,
    out_dim: usize,
}

impl Dense {
    /// Loads `weight` (`out × in`) and, when `bias`, `bias` (`out`).
    pub(crate) fn new(in_dim: usize, out_dim: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let w = vb.get((out_dim, in_dim), "weight")?;
        let bias = if bias {
            Some(vb.get(out_dim, "bias")?.to_vec1::<f32>()?)
        } else {
            None
        };
        Ok(Dense {
            w: w.flatten_all()?.to_vec1::<f32>()?,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// Output width.
    pub(crate) fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// The bias, if any.
    pub(crate) fn bias(&self) -> Option<&[f32]> {
        self.bias.as_deref()
    }

    fn weight(&self) -> tog_nn::gemm::MatRef<'_> {
        tog_nn::gemm::MatRef::row_major(&self.w, self.out_dim, self.in_dim)
    }

    /// `out = W · xᵀ` (no bias), `out_dim × rows` row-major, for the `rows`
    /// rows of `x` (`rows × in_dim`, token-major). On the calling thread.
    pub(crate) fn rows_t_into(&self, x: &[f32], rows: usize, out: &mut [f32]) -> Result<()> {
        tog_nn::gemm::matmul(
            out,
            rows,
            false,
            self.weight(),
            tog_nn::gemm::MatRef::row_major(x, rows, self.in_dim).t(),
            tog_nn::gemm::Threads::Single,
        )
    }

    /// `out = W · xt` (no bias), `out_dim × cols` row-major, for `xt`
    /// (`in_dim × cols`, feature-major). On the calling thread.
    pub(crate) fn t_t_into(&self, xt: &[f32], cols: usize, out: &mut [f32]) -> Result<()> {
        tog_nn::gemm::matmul(
            out,
            cols,
            false,
            self.weight(),
            tog_nn::gemm::MatRef::row_major(xt, self.in_dim, cols),
            tog_nn::gemm::Threads::Single,
        )
    }
}
