//! Deformable 2-D convolution (Dai et al. 2017, v1: no modulation mask) on
//! channels-last maps, as `torchvision.ops.deform_conv2d(bias, mask=None)`
//! and mmcv's `DeformConv2d` with one offset group compute it.
//!
//! Tap `k = ky·kw + kx` of output pixel `(oy, ox)` reads the input at
//! `y = oy·sy − py + ky·dy + Δy_k`, `x = ox·sx − px + kx·dx + Δx_k`, where the
//! offsets are per output pixel, channel `2k` = `Δy_k` and `2k + 1` = `Δx_k`
//! (the reference's layout, here channels-last). The value is bilinear in the
//! four surrounding pixels with the reference's rule: 0 when `y ≤ −1`,
//! `y ≥ H`, `x ≤ −1` or `x ≥ W`; otherwise corners outside the image count 0
//! (so the weights of the inside corners are not renormalized). After the
//! sampling, the convolution is the same patch-matrix product as
//! [`Conv2d`](super::Conv2d): sampled patches of a tile of output pixels
//! times the `(kh·kw·Cin) × Cout` weight, the bias fused into the product.

use candle_core::{bail, Result};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::conv2d::{relu, Activation, Conv2d, ConvSpec, PatchGeometry as Sampler};
use super::feature::FeatureMap;
use crate::gemm::{matmul, MatRef, Threads};

/// A deformable convolution: a [`Conv2d`]'s weights (patch-matrix layout,
/// rows `(ky, kx, c)`, and bias) applied to offset-sampled patches.
#[derive(Clone, Debug)]
pub struct DeformConv2d {
    conv: Conv2d,
}

/// Bytes of sampled patches one tile aims for.
const TILE_PATCH_BYTES: usize = 1 << 20;

impl DeformConv2d {
    /// From PyTorch's `(Cout, Cin, kh, kw)` row-major weight and optional bias.
    pub fn from_torch(spec: ConvSpec, weight: &[f32], bias: Option<&[f32]>) -> Result<Self> {
        Ok(Self {
            conv: Conv2d::from_torch(spec, weight, bias)?,
        })
    }

    /// Loads `weight` (and `bias` when `with_bias`) from `vb`, PyTorch layout.
    pub fn load(spec: ConvSpec, with_bias: bool, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: Conv2d::load(spec, with_bias, vb)?,
        })
    }

    /// The layer's shape.
    pub fn spec(&self) -> &ConvSpec {
        self.conv.spec()
    }

    /// `act(deform_conv(x, offsets) + bias)`: `(N, H, W, Cin)` and offsets
    /// `(N, H', W', 2·kh·kw)` → `(N, H', W', Cout)`, where `(H', W')` is the
    /// ordinary convolution's output size.
    pub fn forward(
        &self,
        x: &FeatureMap,
        offsets: &FeatureMap,
        act: Activation,
    ) -> Result<FeatureMap> {
        let s = self.conv.spec();
        if x.channels != s.in_channels {
            bail!(
                "deformable convolution: input has {} channels, expected {}",
                x.channels,
                s.in_channels
            );
        }
        let (oh, ow) = s.output_size(x.height, x.width)?;
        let taps = s.kernel.0 * s.kernel.1;
        if (
            offsets.batch,
            offsets.height,
            offsets.width,
            offsets.channels,
        ) != (x.batch, oh, ow, 2 * taps)
        {
            bail!(
                "deformable convolution: offsets are {}x{}x{}x{}, expected {}x{oh}x{ow}x{}",
                offsets.batch,
                offsets.height,
                offsets.width,
                offsets.channels,
                x.batch,
                2 * taps
            );
        }
        let n_out = s.out_channels;
        let m = x.batch * oh * ow;
        let mut out = FeatureMap::zeros(x.batch, oh, ow, n_out);
        if m == 0 {
            return Ok(out);
        }
        let k = s.patch_len();
        let tile_rows = (TILE_PATCH_BYTES / 4 / k).clamp(32, 512);
        let sampler = Sampler::new(s, x, ow, oh);
        let rhs = MatRef::row_major(self.conv.weight(), k, n_out);
        let run_tile =
            |buf: &mut Vec<f32>, t: usize, dst: &mut [f32], threads: Threads| -> Result<()> {
                let rows = dst.len() / n_out;
                for d in dst.chunks_exact_mut(n_out) {
                    d.copy_from_slice(self.conv.bias());
                }
                buf.clear();
                buf.resize(rows * k, 0.0);
                sample_patches(&sampler, &x.data, &offsets.data, t * tile_rows, buf);
                matmul(
                    dst,
                    n_out,
                    true,
                    MatRef::row_major(&buf[..rows * k], rows, k),
                    rhs,
                    threads,
                )?;
                if act == Activation::Relu {
                    relu(dst);
                }
                Ok(())
            };
        let tiles = m.div_ceil(tile_rows);
        let threads = rayon::current_num_threads();
        if tiles >= 2 * threads && threads > 1 {
            out.data
                .par_chunks_mut(tile_rows * n_out)
                .enumerate()
                .try_for_each_init(Vec::new, |buf, (t, dst)| {
                    run_tile(buf, t, dst, Threads::Single)
                })?;
        } else {
            let mut buf = Vec::new();
            for (t, dst) in out.data.chunks_mut(tile_rows * n_out).enumerate() {
                run_tile(&mut buf, t, dst, Threads::Pool)?;
            }
        }
        Ok(out)
    }
}

crate::simd_dispatch!(
    /// Fills `dst` with the sampled patches of output pixels `row0..` (one
    /// `kh·kw·Cin` row each, as many rows as `dst` holds).
    fn sample_patches => sample_patches_imp(g: &Sampler, src: &[f32], offsets: &[f32], row0: usize, dst: &mut [f32])
);

#[inline(always)]
fn sample_patches_imp(g: &Sampler, src: &[f32], offsets: &[f32], row0: usize, dst: &mut [f32]) {
    let cin = g.cin;
    let taps = g.kh * g.kw;
    let plane = g.out_h * g.out_w;
    let (h, w) = (g.in_h as isize, g.in_w as isize);
    for (r, patch) in dst.chunks_exact_mut(taps * cin).enumerate() {
        let p = row0 + r;
        let (n, rem) = (p / plane, p % plane);
        let (oy, ox) = (rem / g.out_w, rem % g.out_w);
        let image = &src[n * g.in_h * g.in_w * cin..(n + 1) * g.in_h * g.in_w * cin];
        let off = &offsets[p * 2 * taps..(p + 1) * 2 * taps];
        for (t, cell) in patch.chunks_exact_mut(cin).enumerate() {
            let (ky, kx) = (t / g.kw, t % g.kw);
            let base_y =
                (oy * g.stride.0) as isize - g.padding.0 as isize + (ky * g.dilation.0) as isize;
            let base_x =
                (ox * g.stride.1) as isize - g.padding.1 as isize + (kx * g.dilation.1) as isize;
            // The reference adds the float offset to the integer position.
            let y = base_y as f32 + off[2 * t];
            let x = base_x as f32 + off[2 * t + 1];
            cell.fill(0.0);
            // NaN offsets fail every comparison below and sample nothing.
            if !(y > -1.0 && x > -1.0 && y < h as f32 && x < w as f32) {
                continue;
            }
            let (y0f, x0f) = (y.floor(), x.floor());
            let (y0, x0) = (y0f as isize, x0f as isize);
            let (ly, lx) = (y - y0f, x - x0f);
            let (hy, hx) = (1.0 - ly, 1.0 - lx);
            let corners = [
                (y0, x0, hy * hx),
                (y0, x0 + 1, hy * lx),
                (y0 + 1, x0, ly * hx),
                (y0 + 1, x0 + 1, ly * lx),
            ];
            for (cy, cx, wt) in corners {
                if cy < 0 || cx < 0 || cy >= h || cx >= w {
                    continue;
                }
                let o = (cy as usize * g.in_w + cx as usize) * cin;
                for (d, v) in cell.iter_mut().zip(&image[o..o + cin]) {
                    *d += wt * v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::Conv2d;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(7);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn zero_offsets_are_the_plain_convolution_and_integer_offsets_shift_it() {
        let spec = ConvSpec::new(5, 6, 3).padding(1);
        let w = values(6 * 5 * 9, 1);
        let b = values(6, 2);
        let x = FeatureMap::from_nhwc(values(9 * 11 * 5, 3), 1, 9, 11, 5).unwrap();
        let deform = DeformConv2d::from_torch(spec, &w, Some(&b)).unwrap();
        let plain = Conv2d::from_torch(spec, &w, Some(&b)).unwrap();
        let zero = FeatureMap::zeros(1, 9, 11, 18);
        let got = deform.forward(&x, &zero, Activation::Relu).unwrap();
        let want = plain.forward(&x, Activation::Relu, None).unwrap();
        for (g, e) in got.data.iter().zip(&want.data) {
            assert!((g - e).abs() < 1e-5, "{g} vs {e}");
        }
        // Δy = +1 everywhere: output row y is the plain convolution's row y + 1
        // (except the last row, whose bottom taps now read past the image).
        let mut down = FeatureMap::zeros(1, 9, 11, 18);
        for px in down.data.chunks_exact_mut(18) {
            for t in 0..9 {
                px[2 * t] = 1.0;
            }
        }
        let got = deform.forward(&x, &down, Activation::Identity).unwrap();
        let want = plain.forward(&x, Activation::Identity, None).unwrap();
        for y in 0..8 {
            for xx in 0..11 {
                for (g, e) in got.pixel(0, y, xx).iter().zip(want.pixel(0, y + 1, xx)) {
                    assert!((g - e).abs() < 1e-5);
                }
            }
        }
        // Shapes are checked.
        assert!(deform
            .forward(&x, &FeatureMap::zeros(1, 9, 11, 16), Activation::Identity)
            .is_err());
        assert!(DeformConv2d::from_torch(spec, &w[1..], None).is_err());
    }

    #[test]
    fn every_simd_path_of_sample_patches_gives_the_baselines_bits() {
        use crate::simd::compare_builds;
        let spec = ConvSpec::new(5, 6, 3).padding(1);
        let x = FeatureMap::from_nhwc(values(2 * 9 * 11 * 5, 3), 2, 9, 11, 5).unwrap();
        let (oh, ow) = spec.output_size(9, 11).unwrap();
        // Fractional offsets up to ±3 px: bilinear weights, corners outside the image.
        let offsets: Vec<f32> = values(2 * oh * ow * 18, 4)
            .iter()
            .map(|v| v * 3.0)
            .collect();
        let g = Sampler::new(&spec, &x, ow, oh);
        let k = spec.patch_len();
        for (row0, rows) in [(0, 2 * oh * ow), (13, 29)] {
            let want = compare_builds("sample_patches", sample_patches::on, |f| {
                let mut dst = vec![f32::NAN; rows * k];
                f(&g, &x.data, &offsets, row0, &mut dst);
                dst
            });
            let mut dst = vec![f32::NAN; rows * k];
            sample_patches(&g, &x.data, &offsets, row0, &mut dst);
            assert_eq!(dst, want);
        }
    }
}
