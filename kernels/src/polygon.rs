//! Polygon → RLE exactly as pycocotools (`frPyObjects` on polygons, i.e.
//! `rleFrPoly`, then `merge` for multi-part objects).
//!
//! A polygon is a flat `[x0, y0, x1, y1, …]` list in COCO pixel coordinates.
//! pycocotools upsamples the outline by 5, walks every edge on the fine grid
//! (rounding half up: `(int)(v + 0.5)`), keeps the points where the outline
//! crosses a pixel column centre and turns those into column-major runs.
//! This module replays the same integer and `f64` steps, so the counts are
//! identical.
//!
//! Input rules (pycocotools itself would read out of bounds, truncate or
//! overflow on these): the coordinate count must be even and non-zero, all
//! coordinates finite and `|5·v| < 2^30`, and the upsampled outline at most
//! 2^24 points long; otherwise [`KernelError::InvalidInput`]. Note that
//! pycocotools' `frPyObjects` treats a list whose first element has exactly
//! 4 numbers as boxes, not polygons; use [`Rle::from_bbox`] for those.

use crate::error::{KernelError, Result};
use crate::rle::{merge, Rle};

/// Upsampling factor of `rleFrPoly`.
const SCALE: f64 = 5.0;
/// Largest accepted `|5·v|`.
const MAX_SCALED: f64 = (1u64 << 30) as f64;
/// Largest accepted number of upsampled outline points.
const MAX_POINTS: u64 = 1 << 24;

fn invalid(msg: String) -> KernelError {
    KernelError::InvalidInput(msg)
}

/// `(int)(SCALE * v + .5)` with the input rules checked.
fn scaled(v: f64) -> Result<i64> {
    let s = SCALE * v + 0.5;
    if !s.is_finite() || s.abs() >= MAX_SCALED {
        return Err(invalid(format!(
            "polygon coordinate {v} is not finite or too large"
        )));
    }
    Ok(s as i64)
}

/// One polygon to an RLE, as pycocotools' `rleFrPoly`.
pub fn polygon_to_rle(xy: &[f64], height: usize, width: usize) -> Result<Rle> {
    if xy.is_empty() || !xy.len().is_multiple_of(2) {
        return Err(invalid(format!(
            "polygon needs a non-zero, even number of coordinates, got {}",
            xy.len()
        )));
    }
    let n_pixels = Rle::empty(height, width)?
        .counts()
        .first()
        .copied()
        .unwrap_or(0);
    let k = xy.len() / 2;
    let mut x = Vec::with_capacity(k + 1);
    let mut y = Vec::with_capacity(k + 1);
    for p in xy.chunks_exact(2) {
        x.push(scaled(p[0])?);
        y.push(scaled(p[1])?);
    }
    x.push(x[0]);
    y.push(y[0]);
    let mut m: u64 = 0;
    for j in 0..k {
        m += (x[j] - x[j + 1])
            .unsigned_abs()
            .max((y[j] - y[j + 1]).unsigned_abs())
            + 1;
    }
    if m > MAX_POINTS {
        return Err(invalid(format!(
            "polygon outline too long ({m} upsampled points)"
        )));
    }
    // Dense points along the outline, on the 5× grid.
    let mut u: Vec<i64> = Vec::with_capacity(m as usize);
    let mut v: Vec<i64> = Vec::with_capacity(m as usize);
    for j in 0..k {
        let (mut xs, mut xe, mut ys, mut ye) = (x[j], x[j + 1], y[j], y[j + 1]);
        let dx = (xe - xs).abs();
        let dy = (ys - ye).abs();
        let flip = (dx >= dy && xs > xe) || (dx < dy && ys > ye);
        if flip {
            std::mem::swap(&mut xs, &mut xe);
            std::mem::swap(&mut ys, &mut ye);
        }
        if dx >= dy {
            // dx == dy == 0 gives 0/0 = NaN in pycocotools too; that point
            // never starts a column crossing, so its `v` is never read.
            let s = (ye - ys) as f64 / dx as f64;
            for d in 0..=dx {
                let t = if flip { dx - d } else { d };
                u.push(t + xs);
                v.push((ys as f64 + s * t as f64 + 0.5) as i64);
            }
        } else {
            let s = (xe - xs) as f64 / dy as f64;
            for d in 0..=dy {
                let t = if flip { dy - d } else { d };
                v.push(t + ys);
                u.push((xs as f64 + s * t as f64 + 0.5) as i64);
            }
        }
    }
    // Points where the outline crosses a pixel-column centre, downsampled.
    let (hf, wf) = (height as f64, width as f64);
    let mut a: Vec<u32> = Vec::new();
    for j in 1..u.len() {
        if u[j] == u[j - 1] {
            continue;
        }
        let xd = if u[j] < u[j - 1] { u[j] } else { u[j] - 1 } as f64;
        let xd = (xd + 0.5) / SCALE - 0.5;
        if xd.floor() != xd || xd < 0.0 || xd > wf - 1.0 {
            continue;
        }
        let yd = v[j].min(v[j - 1]) as f64;
        let mut yd = (yd + 0.5) / SCALE - 0.5;
        if yd < 0.0 {
            yd = 0.0;
        } else if yd > hf {
            yd = hf;
        }
        let yd = yd.ceil();
        // 0 <= xd <= w-1 and 0 <= yd <= h, so this is at most h*w.
        a.push((xd as u64 * height as u64 + yd as u64) as u32);
    }
    a.push(n_pixels);
    a.sort_unstable();
    let mut p = 0u32;
    for t in a.iter_mut() {
        let cur = *t;
        *t -= p;
        p = cur;
    }
    // Drop zero-length runs by joining their neighbours.
    let mut b: Vec<u32> = Vec::with_capacity(a.len());
    let mut j = 0;
    b.push(a[j]);
    j += 1;
    while j < a.len() {
        if a[j] > 0 {
            b.push(a[j]);
            j += 1;
        } else {
            j += 1;
            if j < a.len() {
                if let Some(last) = b.last_mut() {
                    *last += a[j];
                }
                j += 1;
            }
        }
    }
    Rle::new(height, width, b)
}

/// Several polygons of one object to one RLE: each through
/// [`polygon_to_rle`], then their union (pycocotools' `frPyObjects` +
/// `merge`, as `COCO.annToRLE`). An empty list is an error.
pub fn polygons_to_rle(polygons: &[Vec<f64>], height: usize, width: usize) -> Result<Rle> {
    let rles = polygons
        .iter()
        .map(|p| polygon_to_rle(p, height, width))
        .collect::<Result<Vec<_>>>()?;
    merge(&rles, false)
}

impl Rle {
    /// A box `[x, y, w, h]` to an RLE, as pycocotools' `frBbox` (the
    /// rectangle polygon through [`polygon_to_rle`]).
    pub fn from_bbox(bbox: [f64; 4], height: usize, width: usize) -> Result<Rle> {
        let (xs, ys) = (bbox[0], bbox[1]);
        let (xe, ye) = (xs + bbox[2], ys + bbox[3]);
        polygon_to_rle(&[xs, ys, xs, ye, xe, ye, xe, ys], height, width)
    }
}
