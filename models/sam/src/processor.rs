//! Pre- and post-processing around the networks: segment-anything's
//! `ResizeLongestSide` (Pillow bilinear resize of 8-bit RGB), normalization
//! and zero padding, the coordinate maps, and the upsampling of low-resolution
//! logits back to the image (`Sam.postprocess_masks`).

use crate::error::{input, Result};
use candle_core::{Device, Tensor};

/// `ResizeLongestSide.get_preprocess_shape`: `(h, w)` scaled so the longer
/// side is `target`, each rounded half up.
pub fn preprocess_shape(h: usize, w: usize, target: usize) -> (usize, usize) {
    let scale = target as f64 / h.max(w).max(1) as f64;
    let (nh, nw) = (h as f64 * scale, w as f64 * scale);
    ((nh + 0.5) as usize, (nw + 0.5) as usize)
}

/// Maps `(x, y)` in an `orig (h, w)` image to the resized-input frame (`apply_coords`).
pub fn apply_coords(p: [f64; 2], orig: (usize, usize), target: usize) -> [f64; 2] {
    let (nh, nw) = preprocess_shape(orig.0, orig.1, target);
    [
        p[0] * (nw as f64 / orig.1 as f64),
        p[1] * (nh as f64 / orig.0 as f64),
    ]
}

/// Maps an `[x0, y0, x1, y1]` box to the resized-input frame (`apply_boxes`).
pub fn apply_box(b: [f64; 4], orig: (usize, usize), target: usize) -> [f64; 4] {
    let a = apply_coords([b[0], b[1]], orig, target);
    let c = apply_coords([b[2], b[3]], orig, target);
    [a[0], a[1], c[0], c[1]]
}

/// Resizes interleaved RGB8 (`w × h × 3`) as Pillow's `Image.resize(…, BILINEAR)`
/// (tog-nn's Pillow-exact separable resampler): horizontal pass, rounding to
/// 8 bits, vertical pass.
pub fn resize_bilinear_rgb8(
    src: &[u8],
    w: usize,
    h: usize,
    ow: usize,
    oh: usize,
) -> Result<Vec<u8>> {
    if src.len() != w * h * 3 || w == 0 || h == 0 || ow == 0 || oh == 0 {
        return Err(input(format!(
            "resize: {} bytes is not a non-empty {w}x{h} RGB image (→ {ow}x{oh})",
            src.len()
        )));
    }
    tog_nn::resize::resize_u8(src, w, h, 3, ow, oh, tog_nn::resize::Filter::Bilinear)
        .map_err(|e| input(e.to_string()))
}

/// An 8-bit RGB image, row-major interleaved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub data: Vec<u8>,
}

/// Smallest side accepted (smaller images give degenerate embeddings and are rejected).
pub const MIN_SIDE: usize = 8;

impl RgbImage {
    /// Wraps RGB8 bytes, checking the size.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        if data.len() != width * height * 3 {
            return Err(input(format!(
                "{} bytes is not a {width}x{height} RGB8 image",
                data.len()
            )));
        }
        if width < MIN_SIDE || height < MIN_SIDE {
            return Err(input(format!(
                "image is {width}x{height}; SAM needs at least {MIN_SIDE} pixels per side (upscale it first)"
            )));
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Converts gray (1 channel), gray+alpha (2), RGB (3) or RGBA (4) 8-bit
    /// data: gray is replicated to RGB; alpha is dropped (not composited),
    /// which is what segment-anything's callers do with `image[..., :3]`.
    pub fn from_channels(
        width: usize,
        height: usize,
        channels: usize,
        data: &[u8],
    ) -> Result<Self> {
        if data.len() != width * height * channels {
            return Err(input(format!(
                "{} bytes is not a {width}x{height}x{channels} image",
                data.len()
            )));
        }
        let rgb: Vec<u8> = match channels {
            1 => data.iter().flat_map(|&g| [g, g, g]).collect(),
            2 => data
                .chunks_exact(2)
                .flat_map(|p| [p[0], p[0], p[0]])
                .collect(),
            3 => data.to_vec(),
            4 => data
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            c => {
                return Err(input(format!(
                    "{c}-channel images are not supported; give 1, 2, 3 or 4 channels"
                )))
            }
        };
        Self::new(width, height, rgb)
    }

    /// Converts 16-bit samples by keeping the high byte (`v >> 8`, Pillow's
    /// `I;16 → L` rule), then as [`RgbImage::from_channels`].
    pub fn from_u16(width: usize, height: usize, channels: usize, data: &[u16]) -> Result<Self> {
        let bytes: Vec<u8> = data.iter().map(|&v| (v >> 8) as u8).collect();
        Self::from_channels(width, height, channels, &bytes)
    }

    /// The pixels of `[x0, x1) × [y0, y1)`.
    pub fn crop(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Result<Self> {
        if x1 > self.width || y1 > self.height || x0 >= x1 || y0 >= y1 {
            return Err(input(format!(
                "crop [{x0}, {y0}, {x1}, {y1}] outside {}x{}",
                self.width, self.height
            )));
        }
        let mut data = Vec::with_capacity((x1 - x0) * (y1 - y0) * 3);
        for y in y0..y1 {
            data.extend_from_slice(
                &self.data[(y * self.width + x0) * 3..(y * self.width + x1) * 3],
            );
        }
        Ok(RgbImage {
            width: x1 - x0,
            height: y1 - y0,
            data,
        })
    }
}

/// The network input for one image: `(1, 3, S, S)` normalized and padded,
/// plus the sizes needed to undo it.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// `(1, 3, S, S)` f32.
    pub tensor: Tensor,
    /// `(h, w)` of the original image.
    pub original_size: (usize, usize),
    /// `(h, w)` after the longest-side resize.
    pub input_size: (usize, usize),
}

/// `ResizeLongestSide(S).apply_image`, then `(x - mean) / std` in f32 and
/// zero padding to `S × S` (`Sam.preprocess`).
pub fn prepare(
    img: &RgbImage,
    s: usize,
    mean: [f32; 3],
    std: [f32; 3],
    dev: &Device,
) -> Result<Prepared> {
    let (nh, nw) = preprocess_shape(img.height, img.width, s);
    let resized = resize_bilinear_rgb8(&img.data, img.width, img.height, nw, nh)?;
    let mut t = vec![0f32; 3 * s * s];
    for y in 0..nh {
        for x in 0..nw {
            for c in 0..3 {
                t[c * s * s + y * s + x] =
                    (f32::from(resized[(y * nw + x) * 3 + c]) - mean[c]) / std[c];
            }
        }
    }
    Ok(Prepared {
        tensor: Tensor::from_vec(t, (1, 3, s, s), dev)?,
        original_size: (img.height, img.width),
        input_size: (nh, nw),
    })
}

/// Source indices and weights of PyTorch's bilinear interpolation
/// (`align_corners=False`) along one axis, computed in f32 as upstream.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    pub(crate) i0: Vec<usize>,
    pub(crate) i1: Vec<usize>,
    pub(crate) w0: Vec<f32>,
    pub(crate) w1: Vec<f32>,
}

impl Axis {
    pub(crate) fn new(in_size: usize, out_size: usize) -> Self {
        let scale = in_size as f32 / out_size as f32;
        let mut a = Axis {
            i0: vec![],
            i1: vec![],
            w0: vec![],
            w1: vec![],
        };
        for o in 0..out_size {
            let src = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src as usize).min(in_size - 1);
            let i1 = (i0 + 1).min(in_size - 1);
            let l1 = src - i0 as f32;
            a.i0.push(i0);
            a.i1.push(i1);
            a.w0.push(1.0 - l1);
            a.w1.push(l1);
        }
        a
    }
}

/// `Sam.postprocess_masks` for one low-res logit plane (`lh × lw`, 4g on a side):
/// bilinear to `S × S`, crop to the resized input, bilinear to the original
/// size. Only the intermediate values that the second resize reads are computed.
#[derive(Debug, Clone)]
pub struct Upsampler {
    first_y: Axis,
    second_y: Axis,
    /// The second resize's two source columns of each output column `x`
    /// (`j = 0`: `second_x.i0[x]`, `j = 1`: `second_x.i1[x]`), traced back
    /// through the first resize's width pass: low-res columns `lo[j][x]`,
    /// `hi[j][x]` with weights `wlo[j][x]`, `whi[j][x]` (`first_x` at that
    /// intermediate column).
    lo: [Vec<usize>; 2],
    hi: [Vec<usize>; 2],
    wlo: [Vec<f32>; 2],
    whi: [Vec<f32>; 2],
    /// `second_x.w0`, `second_x.w1`.
    sw0: Vec<f32>,
    sw1: Vec<f32>,
    low: usize,
    /// `(h, w)` of the output.
    pub original_size: (usize, usize),
}

#[inline(always)]
fn lerp_rows_impl(dst: &mut [f32], a: &[f32], wa: f32, b: &[f32], wb: f32) {
    for ((d, &x), &y) in dst.iter_mut().zip(a).zip(b) {
        *d = x * wa + y * wb;
    }
}

tog_nn::simd_dispatch! {
    /// `dst = a·wa + b·wb`, element by element (no fused multiply-add).
    fn lerp_rows => lerp_rows_impl(dst: &mut [f32], a: &[f32], wa: f32, b: &[f32], wb: f32)
}

#[inline(always)]
fn lerp_cols_impl(dst: &mut [f32], a: &[f32], wa: &[f32], b: &[f32], wb: &[f32]) {
    for ((((d, &x), &u), &y), &v) in dst.iter_mut().zip(a).zip(wa).zip(b).zip(wb) {
        *d = x * u + y * v;
    }
}

tog_nn::simd_dispatch! {
    /// `dst = a⊙wa + b⊙wb`, element by element (no fused multiply-add).
    fn lerp_cols => lerp_cols_impl(dst: &mut [f32], a: &[f32], wa: &[f32], b: &[f32], wb: &[f32])
}

impl Upsampler {
    /// For low-res side `low`, network side `s`, resized input `(h, w)` and original `(h, w)`.
    pub fn new(
        low: usize,
        s: usize,
        input_size: (usize, usize),
        original_size: (usize, usize),
    ) -> Self {
        let second_x = Axis::new(input_size.1, original_size.1);
        let first_x = Axis::new(low, s);
        let trace = |cols: &[usize]| {
            (
                cols.iter().map(|&c| first_x.i0[c]).collect::<Vec<_>>(),
                cols.iter().map(|&c| first_x.i1[c]).collect::<Vec<_>>(),
                cols.iter().map(|&c| first_x.w0[c]).collect::<Vec<_>>(),
                cols.iter().map(|&c| first_x.w1[c]).collect::<Vec<_>>(),
            )
        };
        let (lo0, hi0, wlo0, whi0) = trace(&second_x.i0);
        let (lo1, hi1, wlo1, whi1) = trace(&second_x.i1);
        Upsampler {
            first_y: Axis::new(low, s),
            second_y: Axis::new(input_size.0, original_size.0),
            lo: [lo0, lo1],
            hi: [hi0, hi1],
            wlo: [wlo0, wlo1],
            whi: [whi0, whi1],
            sw0: second_x.w0,
            sw1: second_x.w1,
            low,
            original_size,
        }
    }

    /// Full-resolution logits (`h × w`, row-major) of one low-res plane.
    pub fn apply(&self, low_res: &[f32]) -> Vec<f32> {
        let (h, w) = self.original_size;
        let mut out = Vec::with_capacity(h * w);
        self.for_each_row(low_res, |_, row| out.extend_from_slice(row));
        out
    }

    /// Calls `f(y, row)` for every full-resolution row of one low-res plane,
    /// top to bottom, without materialising the plane.
    ///
    /// The arithmetic is PyTorch's, value by value: the first resize's width
    /// pass, its height pass, the second resize's width pass, its height
    /// pass, each `a·w₀ + b·w₁`. Only the order of work differs: the width
    /// pass of the first resize is evaluated once per low-res row, and only
    /// at the intermediate columns the second resize reads, already in the
    /// order it reads them (two planes, for its left and right source
    /// column); the intermediate rows are then made on demand from
    /// contiguous rows, and the last two are kept for the next output rows.
    /// No step gathers from an intermediate row.
    pub fn for_each_row(&self, low_res: &[f32], mut f: impl FnMut(usize, &[f32])) {
        let (oh, ow) = self.original_size;
        let lw = self.low;
        let (fy, sy) = (&self.first_y, &self.second_y);
        let lh = low_res.len() / lw.max(1);
        // Only the low-res rows the intermediate rows inside the resized
        // input read (3/4 of them for a 4:3 image).
        let used = match sy.i1.last() {
            Some(&r) => (fy.i1[r] + 1).min(lh),
            None => 0,
        };
        // wide[j]: row r holds the first resize's width pass of low-res row
        // r at intermediate column second_x.i{j}[x], for x in 0..ow.
        let mut wide = [vec![0f32; used * ow], vec![0f32; used * ow]];
        for (j, plane) in wide.iter_mut().enumerate() {
            let (lo, hi, wlo, whi) = (&self.lo[j], &self.hi[j], &self.wlo[j], &self.whi[j]);
            for (src, dst) in low_res.chunks_exact(lw).zip(plane.chunks_exact_mut(ow)) {
                for x in 0..ow {
                    dst[x] = src[lo[x]] * wlo[x] + src[hi[x]] * whi[x];
                }
            }
        }
        // Intermediate row r (the first resize's height pass) at the two
        // source columns of every output column, then the second resize's
        // width pass of it.
        let mut b = [vec![0f32; ow], vec![0f32; ow]];
        let mut second_row = |r: usize, out: &mut Vec<f32>| {
            let (ra, rb) = (fy.i0[r] * ow, fy.i1[r] * ow);
            for (dst, plane) in b.iter_mut().zip(&wide) {
                let (x0, x1) = (&plane[ra..ra + ow], &plane[rb..rb + ow]);
                lerp_rows(dst, x0, fy.w0[r], x1, fy.w1[r]);
            }
            out.resize(ow, 0.0);
            lerp_cols(out, &b[0], &self.sw0, &b[1], &self.sw1);
        };
        // The second resize reads intermediate rows in non-decreasing order:
        // keep the two latest.
        let mut rows: [(usize, Vec<f32>); 2] = [(usize::MAX, Vec::new()), (usize::MAX, Vec::new())];
        let mut out = vec![0f32; ow];
        for y in 0..oh {
            let (r0, r1) = (sy.i0[y], sy.i1[y]);
            for r in [r0, r1] {
                if rows[0].0 != r && rows[1].0 != r {
                    // Evict the older (smaller) row.
                    let slot = if rows[0].0 == usize::MAX
                        || (rows[1].0 != usize::MAX && rows[0].0 < rows[1].0)
                    {
                        0
                    } else {
                        1
                    };
                    second_row(r, &mut rows[slot].1);
                    rows[slot].0 = r;
                }
            }
            let get = |r: usize| {
                if rows[0].0 == r {
                    &rows[0].1
                } else {
                    &rows[1].1
                }
            };
            lerp_rows(&mut out, get(r0), sy.w0[y], get(r1), sy.w1[y]);
            f(y, &out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_simd_path_of_the_lerps_gives_the_baselines_bits() {
        use tog_testkit::simd::{compare_paths, each_path, test_values};
        // A length off the 8- and 16-lane widths, huge and signed-zero values.
        let n = 67;
        let mut a = test_values(n, 21, 1e3);
        let b = test_values(n, 22, 50.0);
        a[..4].copy_from_slice(&[-0.0, 3e38, -3e38, 1e-40]);
        let (wa, wb) = (test_values(n, 23, 1.0), test_values(n, 24, 1.0));
        let want = compare_paths("lerp_rows", |p| {
            let mut d = vec![0f32; n];
            lerp_rows::on(p).expect("available")(&mut d, &a, 0.3, &b, -0.7);
            d
        });
        let mut d = vec![0f32; n];
        lerp_rows(&mut d, &a, 0.3, &b, -0.7);
        assert_eq!(d, want);
        let want = compare_paths("lerp_cols", |p| {
            let mut d = vec![0f32; n];
            lerp_cols::on(p).expect("available")(&mut d, &a, &wa, &b, &wb);
            d
        });
        let mut d = vec![0f32; n];
        lerp_cols(&mut d, &a, &wa, &b, &wb);
        assert_eq!(d, want);
        // NaN in an input stays NaN on every path, and only there.
        let mut nan = b.clone();
        nan[5] = f32::NAN;
        nan[66] = f32::NAN;
        each_path("lerp_rows / lerp_cols NaN", |p| {
            let mut d = vec![0f32; n];
            lerp_rows::on(p).expect("available")(&mut d, &a, 0.3, &nan, -0.7);
            let mut e = vec![0f32; n];
            lerp_cols::on(p).expect("available")(&mut e, &a, &wa, &nan, &wb);
            for d in [d, e] {
                assert!(d[5].is_nan() && d[66].is_nan(), "{p}");
                assert_eq!(d.iter().filter(|x| x.is_nan()).count(), 2, "{p}");
            }
        });
    }

    #[test]
    fn preprocess_shape_rounds_half_up() {
        assert_eq!(preprocess_shape(480, 640, 1024), (768, 1024));
        assert_eq!(preprocess_shape(90, 120, 256), (192, 256));
        // 200 * 256 / 300 = 170.67 → 171
        assert_eq!(preprocess_shape(200, 300, 256), (171, 256));
    }

    #[test]
    fn conversions_are_documented_ones() {
        let g = RgbImage::from_channels(8, 8, 1, &[7u8; 64]).unwrap();
        assert!(g.data.iter().all(|&v| v == 7));
        let rgba: Vec<u8> = (0..64).flat_map(|_| [1u8, 2, 3, 200]).collect();
        let c = RgbImage::from_channels(8, 8, 4, &rgba).unwrap();
        assert_eq!(&c.data[..6], &[1, 2, 3, 1, 2, 3]);
        let w = RgbImage::from_u16(8, 8, 1, &[0x1234u16; 64]).unwrap();
        assert!(w.data.iter().all(|&v| v == 0x12));
    }

    #[test]
    fn bad_images_are_clear_errors() {
        let tiny = RgbImage::new(7, 20, vec![0; 7 * 20 * 3])
            .unwrap_err()
            .to_string();
        assert!(tiny.contains("at least 8"), "{tiny}");
        let short = RgbImage::new(10, 10, vec![0; 10]).unwrap_err().to_string();
        assert!(short.contains("10x10"), "{short}");
        let five = RgbImage::from_channels(8, 8, 5, &[0; 320])
            .unwrap_err()
            .to_string();
        assert!(five.contains("5-channel"), "{five}");
    }

    /// `postprocess_masks` written out plainly: the whole `S × S`
    /// intermediate (width pass, then height pass), cropped, then the second
    /// resize (width pass, then height pass).
    fn upsample_plainly(
        low: &[f32],
        lw: usize,
        s: usize,
        input: (usize, usize),
        orig: (usize, usize),
    ) -> Vec<f32> {
        let lh = low.len() / lw;
        let (fx, fy) = (Axis::new(lw, s), Axis::new(lw, s));
        let mut wide = vec![0f32; lh * s];
        for r in 0..lh {
            for c in 0..s {
                wide[r * s + c] =
                    low[r * lw + fx.i0[c]] * fx.w0[c] + low[r * lw + fx.i1[c]] * fx.w1[c];
            }
        }
        let mut big = vec![0f32; s * s];
        for r in 0..s {
            for c in 0..s {
                big[r * s + c] =
                    wide[fy.i0[r] * s + c] * fy.w0[r] + wide[fy.i1[r] * s + c] * fy.w1[r];
            }
        }
        let (sx, sy) = (Axis::new(input.1, orig.1), Axis::new(input.0, orig.0));
        let mut mid = vec![0f32; input.0 * orig.1];
        for r in 0..input.0 {
            for x in 0..orig.1 {
                mid[r * orig.1 + x] =
                    big[r * s + sx.i0[x]] * sx.w0[x] + big[r * s + sx.i1[x]] * sx.w1[x];
            }
        }
        let mut out = vec![0f32; orig.0 * orig.1];
        for y in 0..orig.0 {
            for x in 0..orig.1 {
                out[y * orig.1 + x] =
                    mid[sy.i0[y] * orig.1 + x] * sy.w0[y] + mid[sy.i1[y] * orig.1 + x] * sy.w1[y];
            }
        }
        out
    }

    #[test]
    fn upsampler_gives_the_plain_two_resizes_bit_for_bit() {
        // (low side, network side, resized input, original): SAM's 4:3 case
        // scaled down, a portrait one, an upscaling second resize, a square one.
        for (lw, s, input, orig) in [
            (16usize, 64usize, (48usize, 64usize), (30usize, 40usize)),
            (16, 64, (64, 36), (71, 40)),
            (8, 32, (24, 32), (50, 67)),
            (16, 64, (64, 64), (64, 64)),
        ] {
            let low: Vec<f32> = (0..lw * lw)
                .map(|i| ((i * 7919 % 211) as f32 - 105.0) * 0.173)
                .collect();
            let up = Upsampler::new(lw, s, input, orig);
            let got = up.apply(&low);
            let want = upsample_plainly(&low, lw, s, input, orig);
            assert_eq!(got.len(), want.len());
            let same = got
                .iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "{lw} {s} {input:?} {orig:?}");
        }
    }

    #[test]
    fn bilinear_axis_matches_pytorch_definition() {
        // 4 → 8, align_corners=False: src = (o + 0.5) / 2 - 0.5, clamped at 0.
        let a = Axis::new(4, 8);
        assert_eq!(a.i0, vec![0, 0, 0, 1, 1, 2, 2, 3]);
        assert_eq!(a.i1, vec![1, 1, 1, 2, 2, 3, 3, 3]);
        assert_eq!(a.w1, vec![0.0, 0.25, 0.75, 0.25, 0.75, 0.25, 0.75, 0.25]);
    }
}
