//! Affordance alignment (paper Algorithm 2) and PIL-compatible rotation.
//!
//! For `r = i · (360 // n)`, `i = 0..n`, the reference masked crop is
//! rotated by `r` degrees counter-clockwise (as displayed) about the crop
//! centre and compared with the target crop by the sum of squared
//! differences over all pixels and channels; the first rotation with the
//! smallest cost wins (the paper's strict `<`). The reference image, its
//! object mask and its task-region mask are then rotated by it.
//!
//! The paper's Algorithm 2 masks the reference by the task region
//! (`c_I · c_Q`); [`AlignBy::ObjectMask`] masks it by the object mask
//! instead, which compares like with like (the target crop shows the whole
//! object). The default is the paper's.
//!
//! Rotation is PIL's `Image.rotate(angle)` (nearest neighbour,
//! `expand=False`, centre `(w/2, h/2)`, black fill), through
//! `tog_kernels::BitMask::rotate`, which reproduces it pixel for pixel.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::types::AlignmentTrace;

/// What masks the reference crop for the alignment cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlignBy {
    /// `c_I · c_Q` (paper Algorithm 2).
    TaskRegion,
    /// `c_I · c_M`: the whole reference object.
    ObjectMask,
}

/// Alignment settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct AlignConfig {
    /// Number of rotations tried (8 = 45° steps, as os_tog); 1 disables alignment.
    pub n_rotations: u32,
    /// Which mask the reference is compared under.
    pub by: AlignBy,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            n_rotations: 8,
            by: AlignBy::TaskRegion,
        }
    }
}

/// The reference after alignment, in the target crop's frame.
#[derive(Debug, Clone)]
pub struct Aligned {
    /// Rotated reference crop (masked by the object mask).
    pub image: RgbImage,
    /// Rotated reference object mask.
    pub object_mask: BitMask,
    /// Rotated reference task region `c_Q`.
    pub task_mask: BitMask,
    /// Cost of every rotation and the chosen one.
    pub trace: AlignmentTrace,
}

/// Sentinel of [`rotation_map`] for output pixels that sample outside the source.
const OUTSIDE: u32 = u32::MAX;

/// For a `w`×`h` image rotated by `angle_deg` like PIL, the source pixel
/// index (`y·w + x`) each output pixel shows, or [`OUTSIDE`].
///
/// Nearest-neighbour rotation is a pure index map, so it is obtained from
/// `tog_kernels`' PIL-exact mask rotation applied to the bit planes of the
/// source coordinates (and to an all-set mask for validity). Images and
/// masks rotated through it agree pixel for pixel with PIL and with each other.
fn rotation_map(w: usize, h: usize, angle_deg: f64) -> Result<Vec<u32>> {
    let bits = |n: usize| (usize::BITS - n.saturating_sub(1).leading_zeros()).max(1) as usize;
    let valid = BitMask::from_fn(w, h, |_, _| true).rotate(angle_deg, None)?;
    let plane =
        |f: &dyn Fn(usize, usize) -> bool| BitMask::from_fn(w, h, f).rotate(angle_deg, None);
    let xs = (0..bits(w))
        .map(|b| plane(&|x, _| (x >> b) & 1 == 1))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let ys = (0..bits(h))
        .map(|b| plane(&|_, y| (y >> b) & 1 == 1))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let mut map = vec![OUTSIDE; w * h];
    for y in 0..h {
        for x in 0..w {
            if !valid.get(x, y) {
                continue;
            }
            let sx: usize = xs
                .iter()
                .enumerate()
                .map(|(b, m)| (m.get(x, y) as usize) << b)
                .sum();
            let sy: usize = ys
                .iter()
                .enumerate()
                .map(|(b, m)| (m.get(x, y) as usize) << b)
                .sum();
            map[y * w + x] = (sy * w + sx) as u32;
        }
    }
    Ok(map)
}

/// Cached rotation maps by (width, height, angle bits).
type RotationMaps = HashMap<(usize, usize, u64), Arc<Vec<u32>>>;

/// Rotation maps are the same for every query (same crop side, same
/// angles), so they are kept; the cache is bounded and cleared when full.
fn cached_rotation_map(w: usize, h: usize, angle_deg: f64) -> Result<Arc<Vec<u32>>> {
    static CACHE: OnceLock<Mutex<RotationMaps>> = OnceLock::new();
    let key = (w, h, angle_deg.rem_euclid(360.0).to_bits());
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(m) = cache.lock().ok().and_then(|c| c.get(&key).cloned()) {
        return Ok(m);
    }
    let map = Arc::new(rotation_map(w, h, angle_deg)?);
    if let Ok(mut c) = cache.lock() {
        if c.len() >= 64 {
            c.clear();
        }
        c.insert(key, map.clone());
    }
    Ok(map)
}

/// Rotates an image by `angle_deg` counter-clockwise like PIL (nearest, black fill).
pub fn rotate_image(img: &RgbImage, angle_deg: f64) -> Result<RgbImage> {
    if angle_deg.rem_euclid(360.0) == 0.0 {
        return Ok(img.clone());
    }
    let (w, h) = img.dimensions();
    let map = cached_rotation_map(w as usize, h as usize, angle_deg)?;
    let src = img.as_raw();
    let mut out = RgbImage::new(w, h);
    for (i, px) in out.pixels_mut().enumerate() {
        let s = map[i];
        if s != OUTSIDE {
            let k = 3 * s as usize;
            *px = Rgb([src[k], src[k + 1], src[k + 2]]);
        }
    }
    Ok(out)
}

/// Rotates a mask by `angle_deg` counter-clockwise like PIL (nearest, unset fill).
pub fn rotate_mask(mask: &BitMask, angle_deg: f64) -> Result<BitMask> {
    Ok(mask.rotate(angle_deg, None)?)
}

/// Zeroes the pixels of `img` outside `mask`.
pub fn apply_mask(img: &RgbImage, mask: &BitMask) -> RgbImage {
    RgbImage::from_fn(img.width(), img.height(), |x, y| {
        if mask.get(x as usize, y as usize) {
            *img.get_pixel(x, y)
        } else {
            Rgb([0, 0, 0])
        }
    })
}

/// Sum of squared differences over every pixel and channel.
pub fn ssd(a: &RgbImage, b: &RgbImage) -> f64 {
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(p, q)| {
            let d = *p as f64 - *q as f64;
            d * d
        })
        .sum()
}

/// Aligns the reference crop (`ref_image`, already masked by its object mask,
/// with `ref_object` and `ref_task` in the same crop frame) to `target`.
pub fn align_reference(
    target: &RgbImage,
    ref_image: &RgbImage,
    ref_object: &BitMask,
    ref_task: &BitMask,
    cfg: &AlignConfig,
) -> Result<Aligned> {
    let (w, h) = target.dimensions();
    let dims = (w as usize, h as usize);
    if ref_image.dimensions() != (w, h) || ref_object.dims() != dims || ref_task.dims() != dims {
        return Err(EngineError::Input(format!(
            "alignment: reference crop {}x{} / masks {:?} {:?} differ from the target crop {w}x{h}",
            ref_image.width(),
            ref_image.height(),
            ref_object.dims(),
            ref_task.dims()
        )));
    }
    if cfg.n_rotations == 0 {
        return Err(EngineError::Input(
            "alignment needs at least one rotation".into(),
        ));
    }
    let compared = match cfg.by {
        AlignBy::TaskRegion => apply_mask(ref_image, ref_task),
        AlignBy::ObjectMask => apply_mask(ref_image, ref_object),
    };
    let step = 360 / cfg.n_rotations;
    let rotations_deg: Vec<f64> = (0..cfg.n_rotations).map(|i| (i * step) as f64).collect();
    let costs = rotations_deg
        .iter()
        .map(|&r| Ok(ssd(target, &rotate_image(&compared, r)?)))
        .collect::<Result<Vec<f64>>>()?;
    let mut best = 0;
    for (i, c) in costs.iter().enumerate() {
        if *c < costs[best] {
            best = i;
        }
    }
    let chosen_deg = rotations_deg[best];
    Ok(Aligned {
        image: rotate_image(ref_image, chosen_deg)?,
        object_mask: rotate_mask(ref_object, chosen_deg)?,
        task_mask: rotate_mask(ref_task, chosen_deg)?,
        trace: AlignmentTrace {
            rotations_deg,
            costs,
            chosen_deg,
        },
    })
}
