//! Position-embedding interpolation as the AffCorrs extractor does it.
//!
//! `ViTExtractor._fix_pos_enc` (UCL-AffCorrs `models/extractor.py`, taken from
//! dino-vit-features) replaces DINO's `interpolate_pos_encoding` with:
//!
//! ```text
//! if npatch == N and w == h: return pos_embed          # the *pixel* sizes, not the grid
//! h0, w0 = 1 + (H - p) // stride, 1 + (W - p) // stride
//! F.interpolate(grid (1, D, G, G), scale_factor=((h0 + 0.1)/G, (w0 + 0.1)/G),
//!               mode='bicubic', align_corners=False, recompute_scale_factor=False)
//! ```
//!
//! (DINO's `prepare_tokens` unpacks `B, nc, w, h = x.shape`, so its `w` is
//! the height; the scale pairs still come out (rows, columns).) With a scale
//! factor and `recompute_scale_factor=False`, PyTorch sizes the output as
//! `floor(G · s)` (`upsample::compute_output_size`, a double product) and maps
//! output index `i` to the source coordinate `(i + ½)/s − ½` — the given
//! `1/s`, *not* `G/out` (`area_pixel_compute_scale` with a scale present).
//! The +0.1 makes `floor` land on `h0`, and shifts every sample by a
//! fraction of a cell compared with a size-based resize. Cubic convolution
//! with A = −0.75, taps clamped to the border (replicate), the source
//! coordinate itself not clamped; weights computed in `f32` as ATen's CPU
//! kernel does. The stock DINO model (stride = patch) follows the same rule
//! (`w0 = w // patch`, scale factor, `recompute_scale_factor` unset).

use candle_core::{bail, Result};

/// PyTorch's bicubic coefficient `A`.
const A: f32 = -0.75;

/// The four cubic-convolution weights for fractional offset `t ∈ [0, 1)`
/// (ATen's `get_cubic_upsample_coefficients`).
fn cubic_weights(t: f32) -> [f32; 4] {
    let c1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

/// Output length and, per output index, the four clamped source indices and weights
/// for `F.interpolate(…, scale_factor=s, mode='bicubic', align_corners=False,
/// recompute_scale_factor=False)` along one axis of length `input`.
fn axis_taps(input: usize, s: f64) -> Result<Vec<([usize; 4], [f32; 4])>> {
    if !(s.is_finite() && s > 0.0) || input == 0 {
        bail!("bicubic resize: scale factor {s} on an axis of {input} is not usable");
    }
    let out = (input as f64 * s).floor() as usize;
    // ATen: area_pixel_compute_scale → (float)(1.0 / scale); source index in float.
    let inv = (1.0 / s) as f32;
    let last = input as i64 - 1;
    Ok((0..out)
        .map(|i| {
            let src = inv * (i as f32 + 0.5) - 0.5;
            let f = src.floor();
            let w = cubic_weights(src - f);
            let f = f as i64;
            let idx = [0, 1, 2, 3].map(|j| (f - 1 + j).clamp(0, last) as usize);
            (idx, w)
        })
        .collect())
}

/// Bicubic resize of a channels-last `(h, w, c)` map by `scale = (s_rows, s_cols)`
/// with PyTorch's scale-factor semantics (module docs). Returns the map and its
/// `(rows, cols)`.
pub fn resize_bicubic_scale_factor(
    input: &[f32],
    (h, w, c): (usize, usize, usize),
    scale: (f64, f64),
) -> Result<(Vec<f32>, (usize, usize))> {
    if input.len() != h * w * c {
        bail!(
            "bicubic resize: {} values are not {h} x {w} x {c}",
            input.len()
        );
    }
    let rows = axis_taps(h, scale.0)?;
    let cols = axis_taps(w, scale.1)?;
    // Columns first into (h, ow, c), then rows.
    let ow = cols.len();
    let mut tmp = vec![0.0f32; h * ow * c];
    for y in 0..h {
        for (x, (idx, wt)) in cols.iter().enumerate() {
            let dst = &mut tmp[(y * ow + x) * c..(y * ow + x + 1) * c];
            for (&i, &wv) in idx.iter().zip(wt) {
                let src = &input[(y * w + i) * c..(y * w + i + 1) * c];
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += wv * s);
            }
        }
    }
    let oh = rows.len();
    let mut out = vec![0.0f32; oh * ow * c];
    for (y, (idx, wt)) in rows.iter().enumerate() {
        let dst = &mut out[y * ow * c..(y + 1) * ow * c];
        for (&i, &wv) in idx.iter().zip(wt) {
            let src = &tmp[i * ow * c..(i + 1) * ow * c];
            dst.iter_mut().zip(src).for_each(|(d, s)| *d += wv * s);
        }
    }
    Ok((out, (oh, ow)))
}

/// The patch position embeddings for an `nh × nw` token grid, from the
/// checkpoint's `g × g` grid (`patch_pos`, `(g·g) × dim` row-major), as the
/// AffCorrs extractor computes them for an `image_h × image_w` input.
pub fn interpolate_patch_pos_embed(
    patch_pos: &[f32],
    g: usize,
    dim: usize,
    (nh, nw): (usize, usize),
    (image_h, image_w): (usize, usize),
) -> Result<Vec<f32>> {
    if patch_pos.len() != g * g * dim {
        bail!(
            "pos_embed: {} patch values are not {g} x {g} x {dim}",
            patch_pos.len()
        );
    }
    // `npatch == N and w == h`: the pixel sizes are compared, not the grid.
    if nh * nw == g * g && image_h == image_w {
        return Ok(patch_pos.to_vec());
    }
    let gf = g as f64;
    let scale = ((nh as f64 + 0.1) / gf, (nw as f64 + 0.1) / gf);
    let (out, size) = resize_bicubic_scale_factor(patch_pos, (g, g, dim), scale)?;
    if size != (nh, nw) {
        // The reference asserts the same.
        bail!("pos_embed interpolation gave {size:?}, expected ({nh}, {nw})");
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_and_sizes_floor() {
        for t in [0.0, 0.25, 0.5, 0.9] {
            let s: f32 = cubic_weights(t).iter().sum();
            assert!((s - 1.0).abs() < 1e-6);
        }
        assert_eq!(cubic_weights(0.0), [0.0, 1.0, 0.0, 0.0]);
        for n in [1usize, 7, 15, 28, 63, 84] {
            assert_eq!(axis_taps(28, (n as f64 + 0.1) / 28.0).unwrap().len(), n);
        }
        assert!(axis_taps(28, 0.0).is_err());
    }

    #[test]
    fn constant_maps_stay_constant_and_identity_is_kept() {
        let g = 5;
        let pos = vec![0.75f32; g * g * 2];
        let out = interpolate_patch_pos_embed(&pos, g, 2, (3, 8), (20, 40)).unwrap();
        assert_eq!(out.len(), 3 * 8 * 2);
        assert!(out.iter().all(|v| (v - 0.75).abs() < 1e-6));
        let ramp: Vec<f32> = (0..g * g).map(|i| i as f32).collect();
        assert_eq!(
            interpolate_patch_pos_embed(&ramp, g, 1, (5, 5), (36, 36)).unwrap(),
            ramp
        );
        // Same grid but a non-square image: resampled with scale 5.1/5, so not the identity.
        let moved = interpolate_patch_pos_embed(&ramp, g, 1, (5, 5), (36, 37)).unwrap();
        assert!(moved.iter().zip(&ramp).any(|(a, b)| (a - b).abs() > 1e-3));
    }
}
