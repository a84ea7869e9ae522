//! torchvision's `GeneralizedRCNNTransform` (normalize, resize, pad to 32)
//! and the inverse maps of its `postprocess` (boxes back to the original
//! frame, masks pasted with the one-pixel padding trick).

use image::RgbImage;
use tog_kernels::BitMask;
use tog_nn::conv::FeatureMap;
use tog_nn::interpolate::resize_bilinear;

use crate::config::MaskRcnnConfig;
use crate::error::{MaskRcnnError, Result};

/// Images smaller than this on a side are refused (the backbone's stride).
pub const MIN_IMAGE_SIDE: u32 = 32;

/// The network input of one image and the sizes its outputs map back through.
#[derive(Clone, Debug)]
pub struct Transformed {
    /// Normalized, resized and zero-padded `(1, Hp, Wp, 3)`, `Hp`, `Wp` multiples of 32.
    pub input: FeatureMap,
    /// `(h, w)` after resizing, before padding (the frame of proposals and detections).
    pub resized: (usize, usize),
    /// `(h, w)` of the original image.
    pub original: (usize, usize),
}

/// The resized `(h, w)` of an `h × w` image: scale `min(min_size/short,
/// max_size/long)` in `f64`, each side `floor(side · scale)`, as torchvision
/// computes it in eager mode (then `interpolate(recompute_scale_factor=True)`).
pub fn resized_size(h: usize, w: usize, min_size: usize, max_size: usize) -> (usize, usize) {
    let (short, long) = (h.min(w) as f64, h.max(w) as f64);
    let scale = (min_size as f64 / short).min(max_size as f64 / long);
    (
        ((h as f64) * scale).floor() as usize,
        ((w as f64) * scale).floor() as usize,
    )
}

/// The transform of one RGB image.
///
/// Errors when a side is below [`MIN_IMAGE_SIDE`] pixels.
pub fn transform(image: &RgbImage, cfg: &MaskRcnnConfig) -> Result<Transformed> {
    let (w, h) = image.dimensions();
    if w < MIN_IMAGE_SIDE || h < MIN_IMAGE_SIDE {
        return Err(MaskRcnnError::Input {
            message: format!(
                "the image is {w}x{h}; Mask R-CNN needs at least {MIN_IMAGE_SIDE} pixels on each side \
                 (crop less tightly or upscale the image)"
            ),
        });
    }
    let (h, w) = (h as usize, w as usize);
    // `to_tensor` then `(x - mean) / std`, in f32 as torchvision.
    let mut data = Vec::with_capacity(h * w * 3);
    for px in image.pixels() {
        for c in 0..3 {
            let v = f32::from(px.0[c]) / 255.0;
            data.push((v - cfg.image_mean[c]) / cfg.image_std[c]);
        }
    }
    let normalized = FeatureMap::from_nhwc(data, 1, h, w, 3)?;
    let (rh, rw) = resized_size(h, w, cfg.min_size, cfg.max_size);
    if rh == 0 || rw == 0 {
        return Err(MaskRcnnError::Input {
            message: format!(
                "the image {w}x{h} is too elongated to resize (min_size {}, max_size {})",
                cfg.min_size, cfg.max_size
            ),
        });
    }
    let resized = resize_bilinear(&normalized, rh, rw)?;
    drop(normalized);
    let (ph, pw) = (rh.div_ceil(32) * 32, rw.div_ceil(32) * 32);
    let mut padded = FeatureMap::zeros(1, ph, pw, 3);
    for y in 0..rh {
        padded.data[y * pw * 3..][..rw * 3].copy_from_slice(&resized.data[y * rw * 3..][..rw * 3]);
    }
    Ok(Transformed {
        input: padded,
        resized: (rh, rw),
        original: (h, w),
    })
}

/// `resize_boxes`: from the resized frame to the original (ratios in `f32`).
pub fn boxes_to_original(
    boxes: &mut [[f32; 4]],
    resized: (usize, usize),
    original: (usize, usize),
) {
    let rh = original.0 as f32 / resized.0 as f32;
    let rw = original.1 as f32 / resized.1 as f32;
    for b in boxes {
        b[0] *= rw;
        b[1] *= rh;
        b[2] *= rw;
        b[3] *= rh;
    }
}

/// One mask resized onto its integer box, as `paste_mask_in_image` computes it.
struct Pasted {
    /// The resized padded mask, `h × w`, row-major.
    map: Vec<f32>,
    /// Its width.
    w: usize,
    /// The integer box `[x1, y1, x2, y2]` (inclusive ends) in the image.
    b: [i64; 4],
    /// The part inside the image: `x0..x1`, `y0..y1`.
    inside: (i64, i64, i64, i64),
}

/// The common part of [`paste_mask`] and [`paste_mask_probs`]: the mask is
/// zero-padded by one pixel, the box widened by `(m+2)/m` about its centre
/// and truncated to integers, the padded mask resized to the integer box
/// (`int(x2 − x1 + 1)` wide, at least 1).
fn paste(probs: &[f32], m: usize, bbox: [f32; 4], image: (usize, usize)) -> Result<Pasted> {
    let (im_h, im_w) = image;
    if probs.len() != m * m || m == 0 {
        return Err(MaskRcnnError::Input {
            message: format!("mask of {} values is not {m}x{m}", probs.len()),
        });
    }
    let pad = m + 2;
    let mut padded = vec![0.0f32; pad * pad];
    for y in 0..m {
        padded[(y + 1) * pad + 1..][..m].copy_from_slice(&probs[y * m..][..m]);
    }
    let scale = (pad as f64 / m as f64) as f32;
    let w_half = (bbox[2] - bbox[0]) * 0.5 * scale;
    let h_half = (bbox[3] - bbox[1]) * 0.5 * scale;
    let x_c = (bbox[2] + bbox[0]) * 0.5;
    let y_c = (bbox[3] + bbox[1]) * 0.5;
    // `.to(torch.int64)` truncates towards zero.
    let b = [x_c - w_half, y_c - h_half, x_c + w_half, y_c + h_half].map(|v| v as i64);
    let w = (b[2] - b[0] + 1).max(1) as usize;
    let h = (b[3] - b[1] + 1).max(1) as usize;
    let src = FeatureMap::from_nhwc(padded, 1, pad, pad, 1)?;
    let resized = resize_bilinear(&src, h, w)?;
    let inside = (
        b[0].max(0),
        (b[2] + 1).min(im_w as i64),
        b[1].max(0),
        (b[3] + 1).min(im_h as i64),
    );
    Ok(Pasted {
        map: resized.data,
        w,
        b,
        inside,
    })
}

/// `paste_masks_in_image` of one `m × m` mask probability map for a box in
/// the original frame, thresholded at `threshold` (`prob > threshold`).
///
/// The mask is zero-padded by one pixel, the box widened by `(m+2)/m`
/// about its centre and truncated to integers, the padded mask resized to
/// the integer box (`int(x2 − x1 + 1)` wide, at least 1) and the part inside
/// the image written.
pub fn paste_mask(
    probs: &[f32],
    m: usize,
    bbox: [f32; 4],
    image: (usize, usize),
    threshold: f32,
) -> Result<BitMask> {
    let (im_h, im_w) = image;
    let mut out = BitMask::new(im_w, im_h);
    let p = paste(probs, m, bbox, image)?;
    let (x0, x1, y0, y1) = p.inside;
    for y in y0..y1 {
        let my = (y - p.b[1]) as usize;
        for x in x0..x1 {
            let mx = (x - p.b[0]) as usize;
            if p.map[my * p.w + mx] > threshold {
                out.set(x as usize, y as usize, true);
            }
        }
    }
    Ok(out)
}

/// The pasted mask *probabilities* of [`paste_mask`], before thresholding:
/// `im_h × im_w` row-major, 0 outside the widened box (torchvision's
/// `paste_masks_in_image` output for one detection).
pub fn paste_mask_probs(
    probs: &[f32],
    m: usize,
    bbox: [f32; 4],
    image: (usize, usize),
) -> Result<Vec<f32>> {
    let (im_h, im_w) = image;
    let mut out = vec![0.0f32; im_h * im_w];
    let p = paste(probs, m, bbox, image)?;
    let (x0, x1, y0, y1) = p.inside;
    for y in y0..y1 {
        let my = (y - p.b[1]) as usize;
        for x in x0..x1 {
            let mx = (x - p.b[0]) as usize;
            out[y as usize * im_w + x as usize] = p.map[my * p.w + mx];
        }
    }
    Ok(out)
}
