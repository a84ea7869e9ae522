//! Image → network input as mmrotate's test pipeline makes it: `RResize`
//! (mmcv `imrescale`: fit into `scale × scale` keeping the aspect ratio,
//! OpenCV `INTER_LINEAR`), `Normalize` (RGB mean / std), `Pad`
//! (`size_divisor`, zeros bottom/right, after normalization).

use image::RgbImage;
use tog_nn::conv::FeatureMap;

use crate::error::{Result, S2ANetError};
use crate::postprocess::ImageGeometry;

/// mmrotate's `img_norm_cfg` mean (RGB, 0–255 scale).
pub const MEAN: [f32; 3] = [123.675, 116.28, 103.53];
/// mmrotate's `img_norm_cfg` std.
pub const STD: [f32; 3] = [58.395, 57.12, 57.375];

/// mmcv's `rescale_size((w, h), (scale, scale))`: the `(width, height)` after resizing.
pub fn rescaled_size(width: usize, height: usize, scale: usize) -> (usize, usize) {
    let (w, h) = (width as f64, height as f64);
    let s = scale as f64;
    let factor = (s / w.max(h)).min(s / w.min(h));
    ((w * factor + 0.5) as usize, (h * factor + 0.5) as usize)
}

/// A network input and the geometry to map detections back.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// `(1, H', W', 3)`, normalized, zero-padded to the divisor.
    pub input: FeatureMap,
    /// Resized size and per-axis scale.
    pub geometry: ImageGeometry,
}

/// Resizes, normalizes and pads `image` (RGB).
pub fn prepare(image: &RgbImage, scale: usize, pad_divisor: usize) -> Result<Prepared> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    if w == 0 || h == 0 || scale == 0 || pad_divisor == 0 {
        return Err(S2ANetError::Input {
            message: format!("cannot prepare a {w}x{h} image at scale {scale}"),
        });
    }
    let (nw, nh) = rescaled_size(w, h, scale);
    if nw == 0 || nh == 0 {
        return Err(S2ANetError::Input {
            message: format!("a {w}x{h} image resizes to {nw}x{nh} at scale {scale}: too thin"),
        });
    }
    let resized = resize_linear_cv2(image.as_raw(), w, h, nw, nh);
    Ok(Prepared {
        input: normalize_pad(&resized, nw, nh, pad_divisor)?,
        geometry: ImageGeometry {
            resized: (nh, nw),
            scale: ((nw as f64 / w as f64) as f32, (nh as f64 / h as f64) as f32),
        },
    })
}

/// mmcv's `imnormalize` (`(v − mean) · (1/std)` in f32, RGB) of a resized
/// 8-bit RGB image `width × height`, zero-padded bottom/right to multiples
/// of `pad_divisor` → `(1, H', W', 3)`.
pub fn normalize_pad(
    rgb: &[u8],
    width: usize,
    height: usize,
    pad_divisor: usize,
) -> Result<FeatureMap> {
    if rgb.len() != width * height * 3 || pad_divisor == 0 {
        return Err(S2ANetError::Input {
            message: format!(
                "{} bytes are not a {width}x{height} RGB image (or the pad divisor is 0)",
                rgb.len()
            ),
        });
    }
    let (ph, pw) = (
        height.div_ceil(pad_divisor) * pad_divisor,
        width.div_ceil(pad_divisor) * pad_divisor,
    );
    let mut data = vec![0.0f32; ph * pw * 3];
    let inv: [f32; 3] = std::array::from_fn(|c| (1.0 / f64::from(STD[c])) as f32);
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let v = f32::from(rgb[(y * width + x) * 3 + c]);
                data[(y * pw + x) * 3 + c] = (v - MEAN[c]) * inv[c];
            }
        }
    }
    Ok(FeatureMap::from_nhwc(data, 1, ph, pw, 3)?)
}

/// Source rows/columns and 11-bit fixed-point weights of each destination
/// coordinate, as OpenCV's `resize` computes them for `INTER_LINEAR`:
/// `f = (d + 0.5)·scale − 0.5` in f32, `s = ⌊f⌋`, weights
/// `round(2048·(1 − frac), 2048·frac)` (ties to even). Columns outside the
/// image are clamped *with* the weight reset to `(2048, 0)`; rows keep their
/// fractional weights and only their indices are clamped (so both taps of
/// an edge row read the same row, and OpenCV's per-tap rounding applies).
fn linear_taps(src: usize, dst: usize, clamp_weights: bool) -> Vec<([usize; 2], i32, i32)> {
    let scale = src as f64 / dst as f64;
    let last = src as isize - 1;
    (0..dst)
        .map(|d| {
            let mut f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as isize;
            f -= s as f32;
            if clamp_weights {
                if s < 0 {
                    s = 0;
                    f = 0.0;
                }
                if s >= last {
                    s = last;
                    f = 0.0;
                }
            }
            let a0 = ((1.0 - f) * 2048.0).round_ties_even() as i32;
            let a1 = (f * 2048.0).round_ties_even() as i32;
            let idx = [s.clamp(0, last) as usize, (s + 1).clamp(0, last) as usize];
            (idx, a0, a1)
        })
        .collect()
}

/// OpenCV `cv2.resize(src, (dw, dh), interpolation=INTER_LINEAR)` of an
/// 8-bit RGB image, bit for bit (checked against OpenCV 5.1 in the parity
/// tests): `linear_taps`, a horizontal pass into integers
/// (`v0·a0 + v1·a1`), and the vertical pass's SIMD rounding
/// `(((b0·(r0>>4))>>16) + ((b1·(r1>>4))>>16) + 2) >> 2`.
pub fn resize_linear_cv2(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    let xt = linear_taps(sw, dw, true);
    let yt = linear_taps(sh, dh, false);
    let hrow = |y: usize| -> Vec<i32> {
        let row = &src[y * sw * 3..(y + 1) * sw * 3];
        let mut out = vec![0i32; dw * 3];
        for (d, &([s0, s1], a0, a1)) in xt.iter().enumerate() {
            for c in 0..3 {
                let v0 = i32::from(row[s0 * 3 + c]);
                let v1 = i32::from(row[s1 * 3 + c]);
                out[d * 3 + c] = v0 * a0 + v1 * a1;
            }
        }
        out
    };
    let rows: Vec<Vec<i32>> = (0..sh).map(hrow).collect();
    let mut out = vec![0u8; dw * dh * 3];
    for (d, &([s0, s1], b0, b1)) in yt.iter().enumerate() {
        let (r0, r1) = (&rows[s0], &rows[s1]);
        for (i, o) in out[d * dw * 3..(d + 1) * dw * 3].iter_mut().enumerate() {
            let v = ((b0 * (r0[i] >> 4)) >> 16) + ((b1 * (r1[i] >> 4)) >> 16) + 2;
            *o = (v >> 2).clamp(0, 255) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescale_fits_the_long_side() {
        assert_eq!(rescaled_size(640, 480, 1024), (1024, 768));
        assert_eq!(rescaled_size(90, 200, 256), (115, 256));
    }

    #[test]
    fn padding_is_zero_and_geometry_is_per_axis() {
        let im = RgbImage::from_pixel(90, 200, image::Rgb([200, 100, 50]));
        let p = prepare(&im, 256, 32).unwrap();
        assert_eq!((p.input.height, p.input.width), (256, 128));
        assert_eq!(p.geometry.resized, (256, 115));
        assert_eq!(p.input.pixel(0, 10, 120), &[0.0, 0.0, 0.0]);
        let v = p.input.pixel(0, 10, 10)[0];
        assert!((v - (200.0 - MEAN[0]) / STD[0]).abs() < 1e-5);
        assert!((p.geometry.scale.0 - 115.0 / 90.0).abs() < 1e-6);
    }
}
