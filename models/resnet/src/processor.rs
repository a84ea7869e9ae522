//! Image → network input: torchvision's `ToTensor` + `Normalize` with the
//! ImageNet statistics, and Pillow-exact resizing.

use image::RgbImage;
use tog_nn::conv::FeatureMap;
use tog_nn::resize::{resize_u8, Filter};

use crate::error::{ResNetError, Result};

/// ImageNet channel means (torchvision's `Normalize`), RGB.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations, RGB.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// `(v / 255 − mean) / std` per channel, computed in f32 as torchvision does,
/// for a batch of equally sized images → `(N, H, W, 3)`.
pub fn normalize_imagenet(images: &[&RgbImage]) -> Result<FeatureMap> {
    let Some(first) = images.first() else {
        return Err(ResNetError::Input {
            message: "no image to normalize".into(),
        });
    };
    let (w, h) = first.dimensions();
    if w == 0 || h == 0 {
        return Err(ResNetError::Input {
            message: "an input image is empty (0 pixels)".into(),
        });
    }
    let mut data = Vec::with_capacity(images.len() * (w * h * 3) as usize);
    for (i, im) in images.iter().enumerate() {
        if im.dimensions() != (w, h) {
            return Err(ResNetError::Input {
                message: format!(
                    "image {i} is {:?}, the batch's first is {w}x{h}: resize or pad to one size",
                    im.dimensions()
                ),
            });
        }
        for px in im.as_raw().chunks_exact(3) {
            for c in 0..3 {
                data.push((f32::from(px[c]) / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]);
            }
        }
    }
    Ok(FeatureMap::from_nhwc(
        data,
        images.len(),
        h as usize,
        w as usize,
        3,
    )?)
}

/// Pillow's `resize((width, height), BILINEAR)` (what torchvision's `Resize`
/// does to a PIL image).
pub fn resize_bilinear(image: &RgbImage, width: u32, height: u32) -> Result<RgbImage> {
    let (w, h) = image.dimensions();
    let out = resize_u8(
        image.as_raw(),
        w as usize,
        h as usize,
        3,
        width as usize,
        height as usize,
        Filter::Bilinear,
    )?;
    RgbImage::from_raw(width, height, out).ok_or_else(|| ResNetError::Input {
        message: "resize produced a buffer of the wrong size".into(),
    })
}

/// Scales `v` to unit L2 norm (`torch.nn.functional.normalize`, eps 1e-12).
pub fn l2_normalize(v: &mut [f32]) {
    let norm = v
        .iter()
        .map(|x| f64::from(*x) * f64::from(*x))
        .sum::<f64>()
        .sqrt();
    let d = norm.max(1e-12) as f32;
    for x in v {
        *x /= d;
    }
}
