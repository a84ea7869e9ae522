//! torchvision's `MultiScaleRoIAlign` over P2..P5: each box is pooled from
//! the level the FPN paper's rule assigns it (`LevelMapper`), with RoIAlign
//! (`aligned=False`) at that level's scale.

use tog_nn::conv::FeatureMap;
use tog_nn::roi_align::{roi_align, RoiAlignSpec};

use crate::error::{MaskRcnnError, Result};

/// The pooler of one head: output size and sampling ratio.
#[derive(Clone, Copy, Debug)]
pub struct MultiScaleRoiAlign {
    /// Bins per side (7 boxes, 14 masks).
    pub output: usize,
    /// Samples per bin side (2).
    pub sampling_ratio: usize,
}

/// `_infer_scale`: `2^round(log2(feature_h / image_h))` from the first
/// (height) dimension, `log2` and rounding in `f32` as torchvision.
pub fn infer_scale(feature_h: usize, image_h: usize) -> f64 {
    let approx = (feature_h as f64 / image_h as f64) as f32;
    2f64.powf(f64::from(approx.log2().round_ties_even()))
}

/// `LevelMapper`: `floor(4 + log2(√area / 224) + 1e-6)` clamped to
/// `[k_min, k_max]`, as an index from `k_min`, in `f32`.
pub fn map_level(b: &[f32; 4], k_min: i64, k_max: i64) -> usize {
    let s = ((b[2] - b[0]) * (b[3] - b[1])).sqrt();
    let lvl = (4.0f32 + (s / 224.0).log2() + 1e-6f32).floor();
    let lvl = lvl.clamp(k_min as f32, k_max as f32);
    (lvl as i64 - k_min) as usize
}

impl MultiScaleRoiAlign {
    /// Pools `boxes` (resized-image frame) from `levels` (P2..P5 of one
    /// image) for an image resized to `image_h` rows: `(K, out, out, C)`.
    pub fn pool(
        &self,
        levels: &[FeatureMap],
        boxes: &[[f32; 4]],
        image_h: usize,
    ) -> Result<FeatureMap> {
        let Some(first) = levels.first() else {
            return Err(MaskRcnnError::Input {
                message: "no feature levels to pool from".into(),
            });
        };
        let scales: Vec<f64> = levels
            .iter()
            .map(|l| infer_scale(l.height, image_h))
            .collect();
        let k_min = (-(scales[0] as f32).log2()) as i64;
        let k_max = (-(scales[scales.len() - 1] as f32).log2()) as i64;
        let c = first.channels;
        let p = self.output;
        let mut out = FeatureMap::zeros(boxes.len(), p, p, c);
        let assigned: Vec<usize> = boxes.iter().map(|b| map_level(b, k_min, k_max)).collect();
        for (l, level) in levels.iter().enumerate() {
            let members: Vec<usize> = (0..boxes.len()).filter(|&i| assigned[i] == l).collect();
            if members.is_empty() {
                continue;
            }
            let rois: Vec<[f32; 5]> = members
                .iter()
                .map(|&i| [0.0, boxes[i][0], boxes[i][1], boxes[i][2], boxes[i][3]])
                .collect();
            let spec = RoiAlignSpec::square(p, scales[l] as f32, self.sampling_ratio, false);
            let pooled = roi_align(level, &rois, spec)?;
            let per = p * p * c;
            for (j, &i) in members.iter().enumerate() {
                out.data[i * per..][..per].copy_from_slice(&pooled.data[j * per..][..per]);
            }
        }
        Ok(out)
    }
}
