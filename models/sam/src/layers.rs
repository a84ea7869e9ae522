//! Small layers shared by the SAM networks, on candle tensors.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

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
}

impl Norm {
    /// Loads `weight` and `bias` of length `dim`.
    pub(crate) fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Norm {
            weight: vb.get(dim, "weight")?,
            bias: vb.get(dim, "bias")?,
            eps: eps as f32,
        })
    }

    /// Normalises the last dimension.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = x.contiguous()?;
        candle_nn::ops::layer_norm(&x, &self.weight, &self.bias, self.eps)
    }
}

/// segment-anything's `LayerNorm2d` applied to a channels-last tensor: it
/// normalises over channels, which is the last dimension here. Same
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

    /// Normalises the last (channel) dimension.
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

/// Exact (erf) GELU, as `nn.GELU()`.
pub(crate) fn gelu(x: &Tensor) -> Result<Tensor> {
    x.gelu_erf()
}

/// A 2×2, stride-2 transposed convolution on channels-last input:
/// `(B, H, W, C) → (B, 2H, 2W, O)`; there is no overlap, so it is one GEMM.
#[derive(Debug, Clone)]
pub(crate) struct Up2 {
    wt: Tensor,
    bias: Tensor,
    out_ch: usize,
}

impl Up2 {
    /// Loads `weight` (`C × O × 2 × 2`, PyTorch's transposed layout) and `bias` (`O`).
    pub(crate) fn new(in_ch: usize, out_ch: usize, vb: VarBuilder) -> Result<Self> {
        let w = vb.get((in_ch, out_ch, 2, 2), "weight")?;
        // (C, O, dy, dx) → (C, dy, dx, O)
        let wt = w
            .permute((0, 2, 3, 1))?
            .contiguous()?
            .reshape((in_ch, 4 * out_ch))?;
        let bias = vb.get(out_ch, "bias")?;
        Ok(Up2 { wt, bias, out_ch })
    }

    /// `(B, H, W, C) → (B, 2H, 2W, O)`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let y = x.reshape((b * h * w, c))?.matmul(&self.wt)?;
        let y = y
            .reshape((b, h, w, 2, 2, self.out_ch))?
            .broadcast_add(&self.bias)?;
        y.permute((0, 1, 3, 2, 4, 5))?
            .contiguous()?
            .reshape((b, 2 * h, 2 * w, self.out_ch))
    }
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
