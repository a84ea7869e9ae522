//! Masked crop → centre pad → (resize), and its exact inverse for masks.
//!
//! The paper crops each masked object image to its box and pads it to
//! 256×256. Padding follows os_tog's `pad_PIL_image`: the pad of a side is
//! `(ds − w) // 2`, plus one on the left / top when `ds − w` is odd (Python
//! floor division). Two cases the paper leaves open:
//!
//! - **Boxes larger than the pad side.** os_tog keeps the same formula, so
//!   the padding is negative and torchvision's `Pad` *crops* the object
//!   (centre crop, the odd pixel cropped on the right / bottom). That is
//!   [`Oversize::CentreCrop`], the default, for parity with the reference.
//!   [`Oversize::Grow`] instead grows the square to `max(pad_side, w, h)` so
//!   no object pixel is lost, then resizes it to `out_side` (bilinear for
//!   images, nearest for masks).
//! - **A different pad side.** os_tog's affordance step pads to 300 and
//!   resizes to 256 ([`CropConfig::os_tog_affordance`]); its recognition
//!   step, and the paper, pad straight to 256 (the default).
//!
//! When no resize happens (`side == out_side`), [`CropGeometry::uncrop_mask`]
//! is the exact inverse of [`CropGeometry::crop_mask`] on the pixels the crop
//! keeps (all of the box unless a centre crop cut some off).

use image::{imageops, RgbImage};
use serde::{Deserialize, Serialize};
use tog_kernels::{BitMask, PixelBox};

use crate::error::{EngineError, Result};

/// What to do with a box larger than the pad side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Oversize {
    /// Negative padding: centre-crop to the pad side (os_tog / torchvision).
    CentreCrop,
    /// Grow the square to fit the box, then resize to `out_side`.
    Grow,
}

/// Sizes used by crop-and-pad.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(default)]
pub struct CropConfig {
    /// Side of the square the crop is centre-padded to.
    pub pad_side: u32,
    /// Side of the square handed to the networks (the padded square is resized to it).
    pub out_side: u32,
    /// Policy for boxes larger than `pad_side`.
    pub oversize: Oversize,
}

impl Default for CropConfig {
    fn default() -> Self {
        CropConfig {
            pad_side: 256,
            out_side: 256,
            oversize: Oversize::CentreCrop,
        }
    }
}

impl CropConfig {
    /// os_tog's affordance step: pad to 300, then resize to 256.
    pub fn os_tog_affordance() -> Self {
        CropConfig {
            pad_side: 300,
            out_side: 256,
            oversize: Oversize::CentreCrop,
        }
    }
}

/// Where a crop came from and how it was padded: everything the inverse needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CropGeometry {
    /// Source image width.
    pub src_width: u32,
    /// Source image height.
    pub src_height: u32,
    /// The crop box in the source (exclusive end).
    pub bbox: PixelBox,
    /// Padding added on the left of the crop (negative: columns cropped off).
    pub left: i64,
    /// Padding added on top of the crop (negative: rows cropped off).
    pub top: i64,
    /// Side of the padded square.
    pub side: u32,
    /// Side of the output square.
    pub out_side: u32,
}

/// os_tog's split of a padding total: Python `d // 2`, plus 1 when `d` is odd.
fn split_pad(total: i64) -> i64 {
    total.div_euclid(2) + total.rem_euclid(2)
}

impl CropGeometry {
    /// Geometry of the crop of `bbox` out of a `src_width`×`src_height` image.
    pub fn new(bbox: PixelBox, src_width: u32, src_height: u32, cfg: CropConfig) -> Result<Self> {
        if bbox.x1 > src_width || bbox.y1 > src_height || bbox.x0 >= bbox.x1 || bbox.y0 >= bbox.y1 {
            return Err(EngineError::Input(format!(
                "crop box {bbox:?} is empty or outside the {src_width}x{src_height} image"
            )));
        }
        if cfg.pad_side == 0 || cfg.out_side == 0 {
            return Err(EngineError::Input("crop sides must be positive".into()));
        }
        let side = match cfg.oversize {
            Oversize::CentreCrop => cfg.pad_side,
            Oversize::Grow => cfg.pad_side.max(bbox.width()).max(bbox.height()),
        };
        Ok(CropGeometry {
            src_width,
            src_height,
            bbox,
            left: split_pad(side as i64 - bbox.width() as i64),
            top: split_pad(side as i64 - bbox.height() as i64),
            side,
            out_side: cfg.out_side,
        })
    }

    /// Geometry for a mask's bounding box; fails on an empty mask.
    pub fn for_mask(mask: &BitMask, cfg: CropConfig) -> Result<Self> {
        let bbox = mask
            .bbox()
            .ok_or_else(|| EngineError::Input("cannot crop an empty mask".into()))?;
        let (w, h) = mask.dims();
        CropGeometry::new(bbox, w as u32, h as u32, cfg)
    }

    /// Whether the padded square is resized (then the mask inverse is nearest-neighbour, not exact).
    pub fn is_resized(&self) -> bool {
        self.side != self.out_side
    }

    /// Output pixel (`out_side` square) → padded-square pixel, nearest-neighbour.
    fn out_to_side(&self, i: u32) -> u32 {
        if !self.is_resized() {
            return i;
        }
        let v = ((i as f64 + 0.5) * self.side as f64 / self.out_side as f64).floor() as u32;
        v.min(self.side - 1)
    }

    /// Padded-square pixel → output pixel, nearest-neighbour.
    fn side_to_out(&self, j: u32) -> u32 {
        if !self.is_resized() {
            return j;
        }
        let v = ((j as f64 + 0.5) * self.out_side as f64 / self.side as f64).floor() as u32;
        v.min(self.out_side - 1)
    }

    /// The source pixel shown at padded-square pixel `(u, v)`, if it is not padding.
    fn side_to_src(&self, u: u32, v: u32) -> Option<(u32, u32)> {
        let (x, y) = (u as i64 - self.left, v as i64 - self.top);
        let (bw, bh) = (self.bbox.width() as i64, self.bbox.height() as i64);
        let inside = x >= 0 && y >= 0 && x < bw && y < bh;
        inside.then(|| (x as u32 + self.bbox.x0, y as u32 + self.bbox.y0))
    }

    /// The padded-square pixel showing source pixel `(x, y)` of the box, if the crop keeps it.
    fn src_to_side(&self, x: u32, y: u32) -> Option<(u32, u32)> {
        let u = (x - self.bbox.x0) as i64 + self.left;
        let v = (y - self.bbox.y0) as i64 + self.top;
        let side = self.side as i64;
        (u >= 0 && v >= 0 && u < side && v < side).then_some((u as u32, v as u32))
    }

    /// Crops `image` (zeroed outside `mask` when given) and pads it; resized
    /// bilinearly to `out_side` when the padded square is larger.
    pub fn crop_image(&self, image: &RgbImage, mask: Option<&BitMask>) -> Result<RgbImage> {
        if image.dimensions() != (self.src_width, self.src_height) {
            return Err(EngineError::Input(format!(
                "image is {}x{}, crop geometry expects {}x{}",
                image.width(),
                image.height(),
                self.src_width,
                self.src_height
            )));
        }
        if let Some(m) = mask {
            if m.dims() != (self.src_width as usize, self.src_height as usize) {
                return Err(EngineError::Input(
                    "mask size differs from the image size".into(),
                ));
            }
        }
        let mut padded = RgbImage::new(self.side, self.side);
        for y in self.bbox.y0..self.bbox.y1 {
            for x in self.bbox.x0..self.bbox.x1 {
                if !mask.is_none_or(|m| m.get(x as usize, y as usize)) {
                    continue;
                }
                if let Some((u, v)) = self.src_to_side(x, y) {
                    padded.put_pixel(u, v, *image.get_pixel(x, y));
                }
            }
        }
        if !self.is_resized() {
            return Ok(padded);
        }
        Ok(imageops::resize(
            &padded,
            self.out_side,
            self.out_side,
            imageops::FilterType::Triangle,
        ))
    }

    /// Crops and pads a source-sized mask into the `out_side` square.
    pub fn crop_mask(&self, mask: &BitMask) -> Result<BitMask> {
        if mask.dims() != (self.src_width as usize, self.src_height as usize) {
            return Err(EngineError::Input(format!(
                "mask is {}x{}, crop geometry expects {}x{}",
                mask.width(),
                mask.height(),
                self.src_width,
                self.src_height
            )));
        }
        let n = self.out_side as usize;
        Ok(BitMask::from_fn(n, n, |i, j| {
            let (u, v) = (self.out_to_side(i as u32), self.out_to_side(j as u32));
            self.side_to_src(u, v)
                .is_some_and(|(x, y)| mask.get(x as usize, y as usize))
        }))
    }

    /// Maps an `out_side` mask back to a source-sized mask: un-resize
    /// (nearest), un-pad (drop the padding) and un-crop (paste at the box).
    /// Pixels that fall on padding are discarded.
    pub fn uncrop_mask(&self, crop: &BitMask) -> Result<BitMask> {
        let n = self.out_side as usize;
        if crop.dims() != (n, n) {
            return Err(EngineError::Input(format!(
                "crop mask is {}x{}, expected {n}x{n}",
                crop.width(),
                crop.height()
            )));
        }
        let mut out = BitMask::new(self.src_width as usize, self.src_height as usize);
        if crop.is_empty() {
            return Ok(out);
        }
        for y in self.bbox.y0..self.bbox.y1 {
            for x in self.bbox.x0..self.bbox.x1 {
                let Some((u, v)) = self.src_to_side(x, y) else {
                    continue;
                };
                let (i, j) = (self.side_to_out(u), self.side_to_out(v));
                if crop.get(i as usize, j as usize) {
                    out.set(x as usize, y as usize, true);
                }
            }
        }
        Ok(out)
    }

    /// Maps an `out_side`-square point (continuous pixels) back to the source image.
    pub fn point_to_source(&self, x: f64, y: f64) -> (f64, f64) {
        let s = self.side as f64 / self.out_side as f64;
        (
            x * s - self.left as f64 + self.bbox.x0 as f64,
            y * s - self.top as f64 + self.bbox.y0 as f64,
        )
    }
}
