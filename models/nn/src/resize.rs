//! Resizing of 8-bit images, bit-exact with Pillow's `Image.resize(…,
//! BICUBIC | BILINEAR | LANCZOS)`.
//!
//! Pillow resamples in two separable passes (horizontal, then vertical), each
//! a convolution with the filter (cubic with a = −0.5, support 2; the
//! triangle, support 1; or Lanczos-3, support 3) whose support is stretched by the downscale factor
//! (antialiasing), with weights normalized per output pixel, converted to
//! 22-bit fixed point, and the result rounded and clamped to `0..=255`
//! between the passes. CLIP's OpenAI preprocessing (bicubic) and SAM's
//! `ResizeLongestSide` (bilinear) both go through exactly this path, and so
//! does AffCorrs' loading at 256 short side (Lanczos).

use candle_core::{bail, Result};

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's resampling filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    /// `Image.BILINEAR`: the triangle filter, support 1.
    Bilinear,
    /// `Image.BICUBIC`: the cubic filter with a = −0.5, support 2.
    Bicubic,
    /// `Image.LANCZOS` (`ANTIALIAS`): `sinc(x)·sinc(x/3)`, support 3.
    Lanczos,
}

impl Filter {
    fn support(self) -> f64 {
        match self {
            Filter::Bilinear => 1.0,
            Filter::Bicubic => 2.0,
            Filter::Lanczos => 3.0,
        }
    }

    fn weight(self, x: f64) -> f64 {
        match self {
            Filter::Bilinear => {
                let x = x.abs();
                if x < 1.0 {
                    1.0 - x
                } else {
                    0.0
                }
            }
            Filter::Bicubic => cubic(x),
            Filter::Lanczos => {
                if (-3.0..3.0).contains(&x) {
                    sinc(x) * sinc(x / 3.0)
                } else {
                    0.0
                }
            }
        }
    }
}

fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = x * std::f64::consts::PI;
        px.sin() / px
    }
}

fn cubic(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// Per output pixel: first input index and fixed-point weights.
struct Coeffs {
    starts: Vec<usize>,
    taps: usize,
    weights: Vec<i32>,
}

fn coeffs(filter: Filter, in_size: usize, out_size: usize) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filter.support() * filterscale;
    let taps = support.ceil() as usize * 2 + 1;
    let ss = 1.0 / filterscale;
    let mut starts = Vec::with_capacity(out_size);
    let mut weights = vec![0i32; out_size * taps];
    let mut k = vec![0.0f64; taps];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        // Pillow truncates towards zero with a C cast; both bounds are >= -0.5 + 0.5 here.
        let xmin = ((center - support + 0.5).max(0.0)) as usize;
        let xmax = (((center + support + 0.5) as usize).min(in_size))
            .saturating_sub(xmin)
            .min(taps);
        let mut ww = 0.0;
        for (x, kx) in k.iter_mut().enumerate().take(xmax) {
            let w = filter.weight((x as f64 + xmin as f64 - center + 0.5) * ss);
            *kx = w;
            ww += w;
        }
        let row = &mut weights[xx * taps..(xx + 1) * taps];
        for (x, slot) in row.iter_mut().enumerate() {
            let w = if x < xmax {
                if ww != 0.0 {
                    k[x] / ww
                } else {
                    k[x]
                }
            } else {
                0.0
            };
            let fixed = w * f64::from(1u32 << PRECISION_BITS);
            *slot = if fixed < 0.0 {
                (fixed - 0.5) as i32
            } else {
                (fixed + 0.5) as i32
            };
        }
        starts.push(xmin);
    }
    Coeffs {
        starts,
        taps,
        weights,
    }
}

#[inline]
fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes an interleaved 8-bit image (`channels` values per pixel, row-major)
/// from `width × height` to `out_width × out_height` as Pillow's BICUBIC does.
pub fn resize_bicubic_u8(
    src: &[u8],
    width: usize,
    height: usize,
    channels: usize,
    out_width: usize,
    out_height: usize,
) -> Result<Vec<u8>> {
    resize_u8(
        src,
        width,
        height,
        channels,
        out_width,
        out_height,
        Filter::Bicubic,
    )
}

/// Resizes an interleaved 8-bit image (`channels` values per pixel, row-major)
/// from `width × height` to `out_width × out_height` as Pillow's `resize` with
/// `filter` does.
pub fn resize_u8(
    src: &[u8],
    width: usize,
    height: usize,
    channels: usize,
    out_width: usize,
    out_height: usize,
    filter: Filter,
) -> Result<Vec<u8>> {
    if src.len() != width * height * channels || channels == 0 {
        bail!(
            "resize: buffer of {} bytes is not {width}x{height}x{channels}",
            src.len()
        );
    }
    if width == 0 || height == 0 || out_width == 0 || out_height == 0 {
        bail!("resize: empty image ({width}x{height} → {out_width}x{out_height})");
    }
    let round = 1i64 << (PRECISION_BITS - 1);
    let horizontal = if out_width != width {
        let c = coeffs(filter, width, out_width);
        let mut out = vec![0u8; out_width * height * channels];
        for y in 0..height {
            let row = &src[y * width * channels..(y + 1) * width * channels];
            for xx in 0..out_width {
                let w = &c.weights[xx * c.taps..(xx + 1) * c.taps];
                let start = c.starts[xx];
                for ch in 0..channels {
                    let mut acc = round;
                    for (t, &wt) in w.iter().enumerate() {
                        if let Some(&p) = row.get((start + t) * channels + ch) {
                            acc += i64::from(p) * i64::from(wt);
                        }
                    }
                    out[(y * out_width + xx) * channels + ch] = clip8(acc);
                }
            }
        }
        out
    } else {
        src.to_vec()
    };
    if out_height == height {
        return Ok(horizontal);
    }
    let c = coeffs(filter, height, out_height);
    let stride = out_width * channels;
    let mut out = vec![0u8; out_height * stride];
    for yy in 0..out_height {
        let w = &c.weights[yy * c.taps..(yy + 1) * c.taps];
        let start = c.starts[yy];
        let dst = &mut out[yy * stride..(yy + 1) * stride];
        for (i, d) in dst.iter_mut().enumerate() {
            let mut acc = round;
            for (t, &wt) in w.iter().enumerate() {
                if let Some(&p) = horizontal.get((start + t) * stride + i) {
                    if start + t < height {
                        acc += i64::from(p) * i64::from(wt);
                    }
                }
            }
            *d = clip8(acc);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_size_is_a_copy_and_constant_images_stay_constant() {
        let src: Vec<u8> = (0..5 * 4 * 3).map(|i| (i * 11 % 256) as u8).collect();
        assert_eq!(resize_bicubic_u8(&src, 5, 4, 3, 5, 4).unwrap(), src);
        let flat = vec![77u8; 37 * 23];
        assert!(resize_bicubic_u8(&flat, 37, 23, 1, 11, 50)
            .unwrap()
            .iter()
            .all(|&v| v == 77));
        assert!(resize_bicubic_u8(&flat, 37, 22, 1, 11, 50).is_err());
    }

    #[test]
    fn weights_sum_to_one_in_fixed_point() {
        for (i, o) in [(300, 224), (224, 300), (1000, 7), (3, 224)] {
            let c = coeffs(Filter::Bicubic, i, o);
            for w in c.weights.chunks(c.taps) {
                let s: i64 = w.iter().map(|&v| i64::from(v)).sum();
                assert!(
                    (s - (1 << PRECISION_BITS)).abs() <= c.taps as i64,
                    "{i}->{o}: {s}"
                );
            }
        }
    }
}
