//! Boundary pixels of a mask and their outward contour normals.
//!
//! Normals come from the gradient of the mask indicator smoothed by a
//! Gaussian (σ in pixels): the indicator falls from 1 inside to 0 outside,
//! so `−∇(G_σ * 1_M)` points out of the object and is insensitive to the
//! staircase of a rasterised contour.

use tog_kernels::{BitMask, PixelBox};

/// A boundary pixel with its unit outward normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryPoint {
    /// Column.
    pub x: usize,
    /// Row.
    pub y: usize,
    /// Unit outward normal (image frame).
    pub normal: [f64; 2],
}

/// The Gaussian-smoothed indicator of a mask over a window, with gradients.
#[derive(Debug, Clone)]
pub struct SmoothField {
    window: PixelBox,
    values: Vec<f64>,
}

fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f64 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

impl SmoothField {
    /// Smooths `mask` over its bounding box grown by `3σ + 2` pixels
    /// (clipped to the image); `None` for an empty mask.
    pub fn new(mask: &BitMask, sigma: f64) -> Option<Self> {
        let b = mask.bbox()?;
        let (w, h) = mask.dims();
        let margin = (3.0 * sigma.max(0.5)).ceil() as u32 + 2;
        let window = PixelBox {
            x0: b.x0.saturating_sub(margin),
            y0: b.y0.saturating_sub(margin),
            x1: (b.x1 + margin).min(w as u32),
            y1: (b.y1 + margin).min(h as u32),
        };
        let (ww, wh) = (window.width() as usize, window.height() as usize);
        let k = gaussian_kernel(sigma.max(0.5));
        let r = (k.len() / 2) as i64;
        // Separable blur; samples outside the window (and image) read as 0.
        let mut tmp = vec![0.0; ww * wh];
        for y in 0..wh {
            for x in 0..ww {
                let mut acc = 0.0;
                for (i, kv) in k.iter().enumerate() {
                    let sx = x as i64 + i as i64 - r;
                    if sx >= 0
                        && (sx as usize) < ww
                        && mask.get(window.x0 as usize + sx as usize, window.y0 as usize + y)
                    {
                        acc += kv;
                    }
                }
                tmp[y * ww + x] = acc;
            }
        }
        let mut values = vec![0.0; ww * wh];
        for y in 0..wh {
            for x in 0..ww {
                let mut acc = 0.0;
                for (i, kv) in k.iter().enumerate() {
                    let sy = y as i64 + i as i64 - r;
                    if sy >= 0 && (sy as usize) < wh {
                        acc += kv * tmp[sy as usize * ww + x];
                    }
                }
                values[y * ww + x] = acc;
            }
        }
        Some(SmoothField { window, values })
    }

    fn value(&self, x: i64, y: i64) -> f64 {
        let (x0, y0) = (self.window.x0 as i64, self.window.y0 as i64);
        let (ww, wh) = (self.window.width() as i64, self.window.height() as i64);
        let (lx, ly) = (x - x0, y - y0);
        if lx < 0 || ly < 0 || lx >= ww || ly >= wh {
            return 0.0;
        }
        self.values[(ly * ww + lx) as usize]
    }

    /// Unit outward normal at pixel `(x, y)` (central differences), or
    /// `None` where the smoothed gradient vanishes.
    pub fn normal(&self, x: usize, y: usize) -> Option<[f64; 2]> {
        let (x, y) = (x as i64, y as i64);
        let gx = (self.value(x + 1, y) - self.value(x - 1, y)) / 2.0;
        let gy = (self.value(x, y + 1) - self.value(x, y - 1)) / 2.0;
        let n = (gx * gx + gy * gy).sqrt();
        (n > 1e-6).then(|| [-gx / n, -gy / n])
    }
}

/// Whether `(x, y)` is a mask pixel with a 4-neighbour outside the mask (or the image).
pub fn is_boundary(mask: &BitMask, x: usize, y: usize) -> bool {
    let (w, h) = mask.dims();
    mask.get(x, y)
        && (x == 0
            || y == 0
            || x + 1 >= w
            || y + 1 >= h
            || !mask.get(x - 1, y)
            || !mask.get(x + 1, y)
            || !mask.get(x, y - 1)
            || !mask.get(x, y + 1))
}

/// Boundary pixels with normals, thinned to the first (raster order) per
/// `step`×`step` grid cell so the sample density is even along the contour.
pub fn boundary_points(mask: &BitMask, field: &SmoothField, step: usize) -> Vec<BoundaryPoint> {
    let Some(b) = mask.bbox() else {
        return Vec::new();
    };
    let step = step.max(1);
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for y in b.y0 as usize..b.y1 as usize {
        for x in b.x0 as usize..b.x1 as usize {
            if !is_boundary(mask, x, y) || !seen.insert((x / step, y / step)) {
                continue;
            }
            if let Some(normal) = field.normal(x, y) {
                out.push(BoundaryPoint { x, y, normal });
            } else {
                seen.remove(&(x / step, y / step));
            }
        }
    }
    out
}
