//! Preview overlays of the masks of a new entry, so that what clicks
//! produced can be seen before it is stored (`tog kb add --preview DIR`).
//!
//! One PNG per mask, on the reference image: the mask tinted blue with its
//! outline, positive clicks as green dots and negative clicks as red dots
//! (each ringed in black so it shows on any colour), the prompt's box in
//! yellow; an affordance's image also outlines the object mask in white, the
//! region it was clipped to. Files: `object.png` and `aff_<name>.png` (the
//! names of the stored masks).

use std::path::{Path, PathBuf};

use image::RgbImage;
use tog_kernels::BitMask;

use super::prompted::{ClickPrompt, ReferenceMasks};
use crate::error::{EngineError, Result};
use crate::viz::{draw_line, fill_mask, outline_mask, write_png_atomic};

const MASK: [u8; 3] = [0, 130, 200];
const OBJECT: [u8; 3] = [255, 255, 255];
const POSITIVE: [u8; 3] = [60, 200, 75];
const NEGATIVE: [u8; 3] = [230, 25, 75];
const RING: [u8; 3] = [0, 0, 0];
const BOX: [u8; 3] = [255, 225, 25];

/// `mask` over `image` with `prompt`'s clicks and box drawn; `object`, when
/// given, is outlined (the mask an affordance was clipped to).
pub fn render_mask_preview(
    image: &RgbImage,
    mask: &BitMask,
    prompt: Option<&ClickPrompt>,
    object: Option<&BitMask>,
) -> RgbImage {
    let mut img = image.clone();
    fill_mask(&mut img, mask, MASK, 0.45);
    outline_mask(&mut img, mask, MASK);
    if let Some(o) = object {
        outline_mask(&mut img, o, OBJECT);
    }
    let Some(prompt) = prompt else {
        return img;
    };
    // Dots a little larger on large images, never under 3 pixels across.
    let r = (image.width().min(image.height()) as f64 / 80.0).max(3.0);
    if let Some([x0, y0, x1, y1]) = prompt.bbox {
        let t = (r / 2.0).max(1.0);
        // Pixel (x, y) covers [x, x+1): the box's far edges are drawn on the last pixel inside.
        let (x1, y1) = (x1 - 1.0, y1 - 1.0);
        for (a, b) in [
            ([x0, y0], [x1, y0]),
            ([x1, y0], [x1, y1]),
            ([x1, y1], [x0, y1]),
            ([x0, y1], [x0, y0]),
        ] {
            draw_line(&mut img, a, b, BOX, t);
        }
    }
    for c in &prompt.clicks {
        let p = [c.x, c.y];
        draw_line(&mut img, p, p, RING, 2.0 * r + 2.0);
        let colour = if c.positive { POSITIVE } else { NEGATIVE };
        draw_line(&mut img, p, p, colour, 2.0 * r);
    }
    img
}

/// Writes one preview per mask of `masks` into `dir` (created if missing):
/// `object.png` (with the object's clicks when it came from a prompt) and
/// `aff_<name>.png` per prompted affordance. Returns the paths written.
pub fn write_previews(
    dir: &Path,
    image: &RgbImage,
    masks: &ReferenceMasks,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| EngineError::io(dir, e))?;
    let mut written = Vec::new();
    let object_prompt = masks.object_prompted.as_ref().map(|(p, _)| p);
    let object = render_mask_preview(image, &masks.object, object_prompt, None);
    let path = dir.join("object.png");
    write_png_atomic(&path, &object)?;
    written.push(path);
    for a in &masks.affordances {
        let img = render_mask_preview(image, &a.mask.mask, Some(&a.prompt), Some(&masks.object));
        let path = dir.join(format!("aff_{}.png", a.name));
        write_png_atomic(&path, &img)?;
        written.push(path);
    }
    Ok(written)
}
