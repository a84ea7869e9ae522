//! 2-D convolution on channels-last maps: one matrix product per tile of output pixels.
//!
//! For output pixel `p` and weight `W` laid out `(kh·kw·Cin) × Cout`, the
//! convolution is `out[p] = bias + patch(p) · W`, where `patch(p)` is the
//! `kh·kw·Cin` input values under the kernel (zeros outside the image),
//! ordered `(ky, kx, c)`. Channels-last storage makes each tap a contiguous
//! run of `Cin` values, so the patch matrix of a tile of output pixels is a
//! handful of `memcpy`s; 1×1 stride-1 convolutions use the input itself as
//! the left operand. Bias, a residual input and the ReLU are applied to the
//! tile while it is in cache: the output is initialised with `bias (+
//! residual)` and the product accumulated into it (`gemm`'s `dst += lhs·rhs`).
//!
//! Batch normalization in inference mode is affine per output channel, so it
//! is folded into the weights and bias at load ([`Conv2d::fold_batch_norm`]):
//! `W' = W · γ/√(σ²+ε)`, `b' = (b − μ) · γ/√(σ²+ε) + β`.

use candle_core::{bail, Result};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::feature::FeatureMap;
use crate::dense::to_vec;
use crate::gemm::{matmul, MatRef, Threads};

/// The shape of a convolution: channels, kernel, stride, padding, dilation (as PyTorch's `Conv2d`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel `(height, width)`.
    pub kernel: (usize, usize),
    /// Stride `(y, x)`.
    pub stride: (usize, usize),
    /// Zero padding `(y, x)` on both sides.
    pub padding: (usize, usize),
    /// Dilation `(y, x)`.
    pub dilation: (usize, usize),
}

impl ConvSpec {
    /// A square `k×k` convolution, stride 1, no padding, no dilation.
    pub fn new(in_channels: usize, out_channels: usize, k: usize) -> Self {
        Self {
            in_channels,
            out_channels,
            kernel: (k, k),
            stride: (1, 1),
            padding: (0, 0),
            dilation: (1, 1),
        }
    }

    /// With stride `s` in both directions.
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = (s, s);
        self
    }

    /// With padding `p` on every side.
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = (p, p);
        self
    }

    /// Rows of the weight matrix: `kh · kw · Cin`.
    pub fn patch_len(&self) -> usize {
        self.kernel.0 * self.kernel.1 * self.in_channels
    }

    /// Output `(height, width)` for an input of `(h, w)` (PyTorch's floor rule).
    pub fn output_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let dim = |n: usize, k: usize, s: usize, p: usize, d: usize| -> Option<usize> {
            let span = d * (k - 1) + 1;
            (n + 2 * p).checked_sub(span).map(|r| r / s + 1)
        };
        match (
            dim(
                h,
                self.kernel.0,
                self.stride.0,
                self.padding.0,
                self.dilation.0,
            ),
            dim(
                w,
                self.kernel.1,
                self.stride.1,
                self.padding.1,
                self.dilation.1,
            ),
        ) {
            (Some(oh), Some(ow)) => Ok((oh, ow)),
            _ => bail!(
                "convolution {:?}: input {h}x{w} is smaller than the kernel",
                self.kernel
            ),
        }
    }

    fn validate(&self) -> Result<()> {
        let (kh, kw) = self.kernel;
        if self.in_channels == 0 || self.out_channels == 0 || kh == 0 || kw == 0 {
            bail!("convolution {self:?}: channels and kernel must be positive");
        }
        if self.stride.0 == 0 || self.stride.1 == 0 || self.dilation.0 == 0 || self.dilation.1 == 0
        {
            bail!("convolution {self:?}: stride and dilation must be positive");
        }
        Ok(())
    }
}

/// What follows the convolution inside the same pass over the output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Nothing.
    Identity,
    /// `max(0, x)`.
    Relu,
}

/// A convolution with its bias (and any folded batch norm), ready to run.
#[derive(Clone, Debug)]
pub struct Conv2d {
    spec: ConvSpec,
    /// `(kh·kw·Cin) × Cout`, row-major, rows ordered `(ky, kx, c)`.
    weight: Vec<f32>,
    /// `Cout` (zeros when the layer has none).
    bias: Vec<f32>,
}

/// Bytes of patch matrix a tile aims for (about an L2 cache's share).
const TILE_PATCH_BYTES: usize = 1 << 20;

impl Conv2d {
    /// Builds a convolution from PyTorch's `(Cout, Cin, kh, kw)` row-major weight
    /// and optional bias.
    pub fn from_torch(spec: ConvSpec, weight: &[f32], bias: Option<&[f32]>) -> Result<Self> {
        spec.validate()?;
        let (kh, kw) = spec.kernel;
        let (cin, cout) = (spec.in_channels, spec.out_channels);
        if weight.len() != cout * cin * kh * kw {
            bail!(
                "convolution {spec:?}: weight has {} values, expected {cout}x{cin}x{kh}x{kw}",
                weight.len()
            );
        }
        if bias.is_some_and(|b| b.len() != cout) {
            bail!("convolution {spec:?}: bias length is not {cout}");
        }
        let mut w = vec![0.0; weight.len()];
        for o in 0..cout {
            for c in 0..cin {
                for ky in 0..kh {
                    for kx in 0..kw {
                        let src = ((o * cin + c) * kh + ky) * kw + kx;
                        let row = (ky * kw + kx) * cin + c;
                        w[row * cout + o] = weight[src];
                    }
                }
            }
        }
        Ok(Self {
            spec,
            weight: w,
            bias: bias.map_or_else(|| vec![0.0; cout], <[f32]>::to_vec),
        })
    }

    /// Loads `weight` (and `bias` when `with_bias`) from `vb`, PyTorch layout.
    pub fn load(spec: ConvSpec, with_bias: bool, vb: VarBuilder) -> Result<Self> {
        let (kh, kw) = spec.kernel;
        let w = to_vec(&vb.get((spec.out_channels, spec.in_channels, kh, kw), "weight")?)?;
        let b = if with_bias {
            Some(to_vec(&vb.get(spec.out_channels, "bias")?)?)
        } else {
            None
        };
        Self::from_torch(spec, &w, b.as_deref())
    }

    /// Loads a bias-free convolution from `conv` and folds the inference-mode
    /// batch norm under `bn` (`weight`, `bias`, `running_mean`, `running_var`) into it.
    pub fn load_with_batch_norm(
        spec: ConvSpec,
        conv: VarBuilder,
        bn: VarBuilder,
        eps: f64,
    ) -> Result<Self> {
        let mut c = Self::load(spec, false, conv)?;
        let n = spec.out_channels;
        let get = |name: &str| -> Result<Vec<f32>> { to_vec(&bn.get(n, name)?) };
        c.fold_batch_norm(
            &get("weight")?,
            &get("bias")?,
            &get("running_mean")?,
            &get("running_var")?,
            eps,
        )?;
        Ok(c)
    }

    /// Folds `y = (x − mean) · gamma / √(var + eps) + beta` into the layer.
    pub fn fold_batch_norm(
        &mut self,
        gamma: &[f32],
        beta: &[f32],
        mean: &[f32],
        var: &[f32],
        eps: f64,
    ) -> Result<()> {
        let n = self.spec.out_channels;
        if [gamma.len(), beta.len(), mean.len(), var.len()] != [n; 4] {
            bail!("batch norm: parameters are not of length {n}");
        }
        let scale: Vec<f64> = (0..n)
            .map(|o| f64::from(gamma[o]) / (f64::from(var[o]) + eps).sqrt())
            .collect();
        for row in self.weight.chunks_exact_mut(n) {
            for (v, s) in row.iter_mut().zip(&scale) {
                *v = (f64::from(*v) * s) as f32;
            }
        }
        for o in 0..n {
            self.bias[o] = ((f64::from(self.bias[o]) - f64::from(mean[o])) * scale[o]
                + f64::from(beta[o])) as f32;
        }
        Ok(())
    }

    /// The layer's shape.
    pub fn spec(&self) -> &ConvSpec {
        &self.spec
    }

    /// The `(kh·kw·Cin) × Cout` patch-matrix weight (rows `(ky, kx, c)`).
    pub(super) fn weight(&self) -> &[f32] {
        &self.weight
    }

    /// The `Cout` bias (zeros when the layer has none).
    pub(super) fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// `act(conv(x) + bias + residual)`: `(N, H, W, Cin) → (N, H', W', Cout)`.
    ///
    /// `residual`, when given, must have the output's shape (a ResNet block's
    /// identity or downsampled input).
    pub fn forward(
        &self,
        x: &FeatureMap,
        act: Activation,
        residual: Option<&FeatureMap>,
    ) -> Result<FeatureMap> {
        let s = &self.spec;
        if x.channels != s.in_channels {
            bail!(
                "convolution {:?}: input has {} channels, expected {}",
                s.kernel,
                x.channels,
                s.in_channels
            );
        }
        let (oh, ow) = s.output_size(x.height, x.width)?;
        let n_out = s.out_channels;
        if let Some(r) = residual {
            if (r.batch, r.height, r.width, r.channels) != (x.batch, oh, ow, n_out) {
                bail!(
                    "convolution: residual is {}x{}x{}x{}, output is {}x{oh}x{ow}x{n_out}",
                    r.batch,
                    r.height,
                    r.width,
                    r.channels,
                    x.batch
                );
            }
        }
        let m = x.batch * oh * ow;
        let mut out = FeatureMap::zeros(x.batch, oh, ow, n_out);
        if m == 0 {
            return Ok(out);
        }
        let k = s.patch_len();
        let direct = s.kernel == (1, 1) && s.stride == (1, 1) && s.padding == (0, 0);
        let tile_rows = if direct {
            256
        } else {
            (TILE_PATCH_BYTES / 4 / k).clamp(64, 512)
        };
        let tiles = m.div_ceil(tile_rows);
        let threads = rayon::current_num_threads();
        let rhs = MatRef::row_major(&self.weight, k, n_out);
        let geometry = PatchGeometry::new(s, x, ow, oh);
        let run_tile =
            |buf: &mut Vec<f32>, t: usize, dst: &mut [f32], gemm: Threads| -> Result<()> {
                let row0 = t * tile_rows;
                let rows = dst.len() / n_out;
                for (r, d) in dst.chunks_exact_mut(n_out).enumerate() {
                    d.copy_from_slice(&self.bias);
                    if let Some(res) = residual {
                        let o = (row0 + r) * n_out;
                        for (v, a) in d.iter_mut().zip(&res.data[o..o + n_out]) {
                            *v += a;
                        }
                    }
                }
                let lhs = if direct {
                    MatRef::row_major(&x.data[row0 * k..(row0 + rows) * k], rows, k)
                } else {
                    buf.resize(rows * k, 0.0);
                    geometry.fill(&x.data, row0, rows, &mut buf[..rows * k]);
                    MatRef::row_major(&buf[..rows * k], rows, k)
                };
                matmul(dst, n_out, true, lhs, rhs, gemm)?;
                if act == Activation::Relu {
                    relu(dst);
                }
                Ok(())
            };
        if tiles >= 2 * threads && threads > 1 {
            out.data
                .par_chunks_mut(tile_rows * n_out)
                .enumerate()
                .try_for_each_init(Vec::new, |buf, (t, dst)| {
                    run_tile(buf, t, dst, Threads::Single)
                })?;
        } else if threads > 1 && n_out >= 2 * COLUMN_BLOCK_MIN {
            // Few output pixels (late stages, batch 1): split the output
            // channels instead, one column block per thread, each a
            // single-threaded product over all rows.
            self.forward_column_blocks(x, act, residual, &geometry, direct, m, &mut out.data)?;
        } else {
            let mut buf = Vec::new();
            for (t, dst) in out.data.chunks_mut(tile_rows * n_out).enumerate() {
                run_tile(&mut buf, t, dst, Threads::Pool)?;
            }
        }
        Ok(out)
    }

    /// The whole output as `threads` blocks of output channels computed in
    /// parallel (each into its own `m × block` buffer, then copied into place).
    #[allow(clippy::too_many_arguments)]
    fn forward_column_blocks(
        &self,
        x: &FeatureMap,
        act: Activation,
        residual: Option<&FeatureMap>,
        geometry: &PatchGeometry,
        direct: bool,
        m: usize,
        out: &mut [f32],
    ) -> Result<()> {
        let k = self.spec.patch_len();
        let n_out = self.spec.out_channels;
        let patches;
        let lhs_data: &[f32] = if direct {
            &x.data[..m * k]
        } else {
            let mut p = vec![0.0; m * k];
            geometry.fill(&x.data, 0, m, &mut p);
            patches = p;
            &patches
        };
        let threads = rayon::current_num_threads();
        let block = n_out
            .div_ceil(threads)
            .next_multiple_of(16)
            .max(COLUMN_BLOCK_MIN);
        let starts: Vec<usize> = (0..n_out).step_by(block).collect();
        let blocks: Vec<Result<(usize, Vec<f32>)>> = starts
            .par_iter()
            .map(|&c0| {
                let nb = block.min(n_out - c0);
                let mut dst = vec![0.0f32; m * nb];
                for (r, d) in dst.chunks_exact_mut(nb).enumerate() {
                    d.copy_from_slice(&self.bias[c0..c0 + nb]);
                    if let Some(res) = residual {
                        let o = r * n_out + c0;
                        for (v, a) in d.iter_mut().zip(&res.data[o..o + nb]) {
                            *v += a;
                        }
                    }
                }
                let rhs = MatRef {
                    data: &self.weight[c0..],
                    rows: k,
                    cols: nb,
                    row_stride: n_out,
                    col_stride: 1,
                };
                matmul(
                    &mut dst,
                    nb,
                    true,
                    MatRef::row_major(lhs_data, m, k),
                    rhs,
                    Threads::Single,
                )?;
                if act == Activation::Relu {
                    relu(&mut dst);
                }
                Ok((c0, dst))
            })
            .collect();
        for b in blocks {
            let (c0, dst) = b?;
            let nb = dst.len() / m;
            for (r, d) in dst.chunks_exact(nb).enumerate() {
                out[r * n_out + c0..r * n_out + c0 + nb].copy_from_slice(d);
            }
        }
        Ok(())
    }
}

/// Narrowest column block worth a thread of its own.
const COLUMN_BLOCK_MIN: usize = 32;

crate::simd_dispatch!(
    /// `x = max(0, x)` in place.
    pub fn relu => relu_imp(x: &mut [f32])
);

#[inline(always)]
fn relu_imp(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Where each output pixel's patch comes from (also the deformable
/// convolution's sampling geometry).
pub(super) struct PatchGeometry {
    pub(super) in_h: usize,
    pub(super) in_w: usize,
    pub(super) cin: usize,
    pub(super) out_h: usize,
    pub(super) out_w: usize,
    pub(super) kh: usize,
    pub(super) kw: usize,
    pub(super) stride: (usize, usize),
    pub(super) padding: (usize, usize),
    pub(super) dilation: (usize, usize),
}

impl PatchGeometry {
    pub(super) fn new(s: &ConvSpec, x: &FeatureMap, out_w: usize, out_h: usize) -> Self {
        Self {
            in_h: x.height,
            in_w: x.width,
            cin: x.channels,
            out_h,
            out_w,
            kh: s.kernel.0,
            kw: s.kernel.1,
            stride: s.stride,
            padding: s.padding,
            dilation: s.dilation,
        }
    }

    /// Writes the patches of output pixels `row0 .. row0 + rows` (batch-major) into `dst`.
    fn fill(&self, src: &[f32], row0: usize, rows: usize, dst: &mut [f32]) {
        let cin = self.cin;
        let k = self.kh * self.kw * cin;
        let plane = self.out_h * self.out_w;
        for (r, patch) in dst.chunks_exact_mut(k).take(rows).enumerate() {
            let p = row0 + r;
            let (n, rem) = (p / plane, p % plane);
            let (oy, ox) = (rem / self.out_w, rem % self.out_w);
            let image = n * self.in_h * self.in_w * cin;
            for ky in 0..self.kh {
                let row = &mut patch[ky * self.kw * cin..(ky + 1) * self.kw * cin];
                let iy =
                    (oy * self.stride.0 + ky * self.dilation.0) as isize - self.padding.0 as isize;
                if iy < 0 || iy >= self.in_h as isize {
                    row.fill(0.0);
                    continue;
                }
                let line = image + iy as usize * self.in_w * cin;
                let ix0 = (ox * self.stride.1) as isize - self.padding.1 as isize;
                if self.dilation.1 == 1 {
                    // Taps kx in [lo, hi) are inside the image and contiguous in memory.
                    let lo = (-ix0).clamp(0, self.kw as isize) as usize;
                    let hi = (self.in_w as isize - ix0).clamp(0, self.kw as isize) as usize;
                    row[..lo * cin].fill(0.0);
                    if hi > lo {
                        let a = line + (ix0 + lo as isize) as usize * cin;
                        row[lo * cin..hi * cin].copy_from_slice(&src[a..a + (hi - lo) * cin]);
                    }
                    row[hi.max(lo) * cin..].fill(0.0);
                } else {
                    for kx in 0..self.kw {
                        let ix = ix0 + (kx * self.dilation.1) as isize;
                        let cell = &mut row[kx * cin..(kx + 1) * cin];
                        if ix < 0 || ix >= self.in_w as isize {
                            cell.fill(0.0);
                        } else {
                            let a = line + ix as usize * cin;
                            cell.copy_from_slice(&src[a..a + cin]);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct NCHW-free reference: loops over every output and kernel tap.
    fn naive(spec: &ConvSpec, w: &[f32], b: &[f32], x: &FeatureMap) -> FeatureMap {
        let (oh, ow) = spec.output_size(x.height, x.width).unwrap();
        let (kh, kw) = spec.kernel;
        let (cin, cout) = (spec.in_channels, spec.out_channels);
        let mut out = FeatureMap::zeros(x.batch, oh, ow, cout);
        for n in 0..x.batch {
            for oy in 0..oh {
                for ox in 0..ow {
                    for o in 0..cout {
                        let mut acc = f64::from(b[o]);
                        for c in 0..cin {
                            for ky in 0..kh {
                                for kx in 0..kw {
                                    let iy = (oy * spec.stride.0 + ky * spec.dilation.0) as isize
                                        - spec.padding.0 as isize;
                                    let ix = (ox * spec.stride.1 + kx * spec.dilation.1) as isize
                                        - spec.padding.1 as isize;
                                    if iy < 0
                                        || ix < 0
                                        || iy >= x.height as isize
                                        || ix >= x.width as isize
                                    {
                                        continue;
                                    }
                                    let v = x.pixel(n, iy as usize, ix as usize)[c];
                                    acc += f64::from(v)
                                        * f64::from(w[((o * cin + c) * kh + ky) * kw + kx]);
                                }
                            }
                        }
                        out.data[((n * oh + oy) * ow + ox) * cout + o] = acc as f32;
                    }
                }
            }
        }
        out
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    fn check(spec: ConvSpec, batch: usize, h: usize, w: usize) {
        let x = FeatureMap::from_nhwc(
            values(batch * h * w * spec.in_channels, 1),
            batch,
            h,
            w,
            spec.in_channels,
        )
        .unwrap();
        let wt = values(spec.out_channels * spec.patch_len(), 2);
        let b = values(spec.out_channels, 3);
        let conv = Conv2d::from_torch(spec, &wt, Some(&b)).unwrap();
        let want = naive(&spec, &wt, &b, &x);
        let got = conv.forward(&x, Activation::Identity, None).unwrap();
        assert_eq!(
            (got.height, got.width),
            (want.height, want.width),
            "{spec:?}"
        );
        for (g, e) in got.data.iter().zip(&want.data) {
            assert!((g - e).abs() < 1e-4, "{spec:?}: {g} vs {e}");
        }
        // Residual + ReLU fused = ReLU(conv + residual).
        let res = FeatureMap::from_nhwc(
            values(want.data.len(), 4),
            batch,
            want.height,
            want.width,
            spec.out_channels,
        )
        .unwrap();
        let fused = conv.forward(&x, Activation::Relu, Some(&res)).unwrap();
        for ((f, e), r) in fused.data.iter().zip(&want.data).zip(&res.data) {
            assert!((f - (e + r).max(0.0)).abs() < 1e-4);
        }
    }

    #[test]
    fn matches_direct_convolution_for_every_shape_path() {
        check(ConvSpec::new(5, 7, 1), 2, 9, 11); // direct 1x1
        check(ConvSpec::new(5, 7, 1).stride(2), 1, 9, 11); // strided 1x1 (downsample)
        check(ConvSpec::new(3, 8, 7).stride(2).padding(3), 1, 23, 17); // stem
        check(ConvSpec::new(6, 4, 3).padding(1), 3, 5, 4);
        check(ConvSpec::new(6, 4, 3).stride(2).padding(1), 1, 7, 8);
        let mut dil = ConvSpec::new(4, 3, 3).padding(2);
        dil.dilation = (2, 2);
        check(dil, 1, 8, 9);
        check(ConvSpec::new(4, 6, 3).padding(1), 1, 1, 1); // every tap but the centre is padding
                                                           // Many tiles: the parallel path (tiles >= 2 x threads).
        check(ConvSpec::new(8, 16, 3).padding(1), 2, 40, 37);
        // Few pixels, many channels: the column-block path (with more than one thread).
        check(ConvSpec::new(8, 70, 3).padding(1), 1, 6, 5);
        check(ConvSpec::new(8, 96, 1), 1, 4, 4);
        check(ConvSpec::new(8, 80, 1).stride(2), 2, 5, 6);
    }

    #[test]
    fn batch_norm_folds_into_weights_and_bias() {
        let spec = ConvSpec::new(2, 3, 1);
        let wt = values(6, 5);
        let mut conv = Conv2d::from_torch(spec, &wt, None).unwrap();
        let (g, be, m, v) = (
            [1.5, 0.5, 2.0],
            [0.1, -0.2, 0.3],
            [0.2, -0.1, 0.0],
            [0.5, 2.0, 1.0],
        );
        conv.fold_batch_norm(&g, &be, &m, &v, 1e-5).unwrap();
        let x = FeatureMap::from_nhwc(vec![0.3, -0.7], 1, 1, 1, 2).unwrap();
        let y = conv.forward(&x, Activation::Identity, None).unwrap();
        for o in 0..3 {
            let z = f64::from(wt[o * 2]) * 0.3 + f64::from(wt[o * 2 + 1]) * -0.7;
            let want = (z - f64::from(m[o])) * f64::from(g[o]) / (f64::from(v[o]) + 1e-5).sqrt()
                + f64::from(be[o]);
            assert!((f64::from(y.data[o]) - want).abs() < 1e-6);
        }
        assert!(conv.fold_batch_norm(&g[..2], &be, &m, &v, 1e-5).is_err());
    }

    #[test]
    fn bad_shapes_are_errors() {
        let conv = Conv2d::from_torch(ConvSpec::new(3, 2, 3), &[0.0; 54], None).unwrap();
        assert!(conv
            .forward(&FeatureMap::zeros(1, 5, 5, 4), Activation::Identity, None)
            .is_err());
        assert!(conv
            .forward(&FeatureMap::zeros(1, 2, 2, 3), Activation::Identity, None)
            .is_err());
        assert!(Conv2d::from_torch(ConvSpec::new(3, 2, 3), &[0.0; 53], None).is_err());
        let res = FeatureMap::zeros(1, 2, 2, 2);
        assert!(conv
            .forward(&FeatureMap::zeros(1, 5, 5, 3), Activation::Relu, Some(&res))
            .is_err());
    }

    #[test]
    fn every_simd_path_of_relu_gives_the_baselines_bits() {
        use crate::simd::{compare_builds, test_values};
        let mut x = test_values(131, 9, 2.0);
        x[..3].copy_from_slice(&[0.0, -0.0, -1e-38]);
        let want = compare_builds("relu", relu::on, |f| {
            let mut y = x.clone();
            f(&mut y);
            y
        });
        let mut y = x.clone();
        relu(&mut y);
        assert_eq!(y, want);
    }
}
