//! RoIAlign as `torchvision.ops.roi_align`, on channels-last maps.
//!
//! Each output bin averages `grid_h × grid_w` bilinear samples taken at the
//! centres of a regular sub-grid of the bin. torchvision's CPU kernel is
//! followed step by step in `f32` (start = `x1 · scale − offset`, the
//! `max(size, 1)` floor of unaligned RoIs, samples further than one pixel
//! outside the map are zero, coordinates in `[-1, 0]` clamp to 0, the last
//! row/column clamps), and each channel accumulates its samples in the same
//! order, so results equal torchvision's float32 ones up to the last bit the
//! compiler keeps. Channels-last lets one set of bilinear weights serve all
//! channels of a sample with contiguous reads.

use candle_core::{bail, Result};
use rayon::prelude::*;

use crate::conv::FeatureMap;

/// RoIAlign's parameters (`output_size`, `spatial_scale`, `sampling_ratio`, `aligned`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiAlignSpec {
    /// Output bins `(height, width)`, torchvision's `output_size` (7×7 for
    /// Mask R-CNN's box head, 14×14 for its mask head; any rectangle, e.g. `(7, 5)`).
    pub output: (usize, usize),
    /// Feature-map pixels per image pixel (`1/stride`).
    pub spatial_scale: f32,
    /// Samples per bin side; `0` (or negative in torchvision) = adaptive `ceil(roi_size / output)`.
    pub sampling_ratio: usize,
    /// `aligned=True` shifts by half a pixel and drops the 1-pixel minimum RoI size.
    pub aligned: bool,
}

impl RoiAlignSpec {
    /// A square `output × output` RoIAlign (torchvision's `output_size=output`).
    pub fn square(output: usize, spatial_scale: f32, sampling_ratio: usize, aligned: bool) -> Self {
        Self {
            output: (output, output),
            spatial_scale,
            sampling_ratio,
            aligned,
        }
    }
}

/// One bilinear sample: the four neighbour offsets (in pixels of the image) and weights.
#[derive(Clone, Copy, Default)]
struct Sample {
    idx: [usize; 4],
    w: [f32; 4],
}

fn axis_sample(v: f32, size: usize) -> (usize, usize, f32) {
    let mut v = v;
    if v <= 0.0 {
        v = 0.0;
    }
    // Truncation of a non-negative value: torchvision's `(int) y`.
    let mut low = v as usize;
    let high;
    if low >= size - 1 {
        low = size - 1;
        high = low;
        v = low as f32;
    } else {
        high = low + 1;
    }
    (low, high, v - low as f32)
}

/// RoIAlign of `rois` (`[batch_index, x1, y1, x2, y2]` in image pixels) over
/// `x`: returns `(K, out_h, out_w, C)` channels-last (`spec.output = (out_h,
/// out_w)`), one image per RoI.
///
/// Errors when a batch index is out of range or the spec is degenerate.
pub fn roi_align(x: &FeatureMap, rois: &[[f32; 5]], spec: RoiAlignSpec) -> Result<FeatureMap> {
    let (h, w, c) = (x.height, x.width, x.channels);
    let (ph, pw) = spec.output;
    if ph == 0 || pw == 0 {
        bail!("roi_align: output size must be positive, got {ph}x{pw}");
    }
    let mut out = FeatureMap::zeros(rois.len(), ph, pw, c);
    if rois.is_empty() || c == 0 {
        return Ok(out);
    }
    for r in rois {
        let b = r[0];
        if !(b >= 0.0 && (b as usize) < x.batch && b.fract() == 0.0) {
            bail!(
                "roi_align: batch index {b} is not an image of the {}-image batch",
                x.batch
            );
        }
    }
    if h == 0 || w == 0 {
        return Ok(out);
    }
    out.data
        .par_chunks_mut(ph * pw * c)
        .zip(rois.par_iter())
        .for_each(|(dst, roi)| align_one(x, roi, spec, dst));
    Ok(out)
}

fn align_one(x: &FeatureMap, roi: &[f32; 5], spec: RoiAlignSpec, dst: &mut [f32]) {
    let (h, w, c) = (x.height, x.width, x.channels);
    let (out_h, out_w) = spec.output;
    let image = &x.data[(roi[0] as usize) * h * w * c..][..h * w * c];
    let offset = if spec.aligned { 0.5f32 } else { 0.0 };
    let scale = spec.spatial_scale;
    let start_w = roi[1] * scale - offset;
    let start_h = roi[2] * scale - offset;
    let end_w = roi[3] * scale - offset;
    let end_h = roi[4] * scale - offset;
    let mut roi_w = end_w - start_w;
    let mut roi_h = end_h - start_h;
    if !spec.aligned {
        roi_w = roi_w.max(1.0);
        roi_h = roi_h.max(1.0);
    }
    let bin_h = roi_h / out_h as f32;
    let bin_w = roi_w / out_w as f32;
    let grid_h = if spec.sampling_ratio > 0 {
        spec.sampling_ratio
    } else {
        (roi_h / out_h as f32).ceil() as usize
    };
    let grid_w = if spec.sampling_ratio > 0 {
        spec.sampling_ratio
    } else {
        (roi_w / out_w as f32).ceil() as usize
    };
    let count = (grid_h * grid_w).max(1) as f32;
    let mut samples: Vec<Option<Sample>> = Vec::with_capacity(grid_h * grid_w);
    let mut acc = vec![0.0f32; c];
    for ph in 0..out_h {
        for pw in 0..out_w {
            samples.clear();
            for iy in 0..grid_h {
                let y = start_h + ph as f32 * bin_h + (iy as f32 + 0.5) * bin_h / grid_h as f32;
                for ix in 0..grid_w {
                    let xx =
                        start_w + pw as f32 * bin_w + (ix as f32 + 0.5) * bin_w / grid_w as f32;
                    samples.push(sample(y, xx, h, w));
                }
            }
            acc.fill(0.0);
            for s in samples.iter().flatten() {
                let [a, b, cc, d] = s.idx.map(|i| &image[i * c..(i + 1) * c]);
                let [w1, w2, w3, w4] = s.w;
                for k in 0..c {
                    acc[k] += w1 * a[k] + w2 * b[k] + w3 * cc[k] + w4 * d[k];
                }
            }
            let o = &mut dst[(ph * out_w + pw) * c..][..c];
            for k in 0..c {
                o[k] = acc[k] / count;
            }
        }
    }
}

/// The bilinear neighbours of `(y, x)`, or `None` (a zero sample) when the
/// point lies more than one pixel outside the map.
fn sample(y: f32, x: f32, h: usize, w: usize) -> Option<Sample> {
    if y < -1.0 || y > h as f32 || x < -1.0 || x > w as f32 {
        return None;
    }
    let (y_low, y_high, ly) = axis_sample(y, h);
    let (x_low, x_high, lx) = axis_sample(x, w);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    Some(Sample {
        idx: [
            y_low * w + x_low,
            y_low * w + x_high,
            y_high * w + x_low,
            y_high * w + x_high,
        ],
        w: [hy * hx, hy * lx, ly * hx, ly * lx],
    })
}
