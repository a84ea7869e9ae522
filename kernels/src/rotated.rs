//! Rotated rectangles `(cx, cy, w, h, θ)` in the image frame (x right,
//! y down, θ in radians).
//!
//! The side of length `w` runs along `u = (cos θ, sin θ)`, the side of
//! length `h` along `v = (−sin θ, cos θ)`; θ > 0 turns `u` from +x towards
//! +y (clockwise on screen). [`RotatedRect::corners`] returns
//! `c − w/2·u − h/2·v`, `c + w/2·u − h/2·v`, `c + w/2·u + h/2·v`,
//! `c − w/2·u + h/2·v`: for θ = 0 top-left, top-right, bottom-right,
//! bottom-left — a positive shoelace area in these coordinates.
//!
//! Defined values: a rectangle with `w == 0` or `h == 0` has area 0 and IoU
//! 0 with everything (also with itself). Non-finite fields, or negative `w`
//! or `h`, are [`KernelError::InvalidInput`].
//!
//! The intersection is exact convex clipping (Sutherland–Hodgman of one
//! rectangle by the four edge half-planes of the other, computed relative to
//! the first centre), then the shoelace area; identical, nested, touching
//! and disjoint pairs need no special case.

use crate::bitmask::BitMask;
use crate::error::{KernelError, Result};
use rayon::prelude::*;
use std::f64::consts::PI;

/// A rotated rectangle; see the module docs for the conventions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RotatedRect {
    /// Centre x (pixels, right).
    pub cx: f64,
    /// Centre y (pixels, down).
    pub cy: f64,
    /// Side length along `(cos θ, sin θ)`.
    pub w: f64,
    /// Side length along `(−sin θ, cos θ)`.
    pub h: f64,
    /// Rotation in radians.
    pub theta: f64,
}

/// Pairs of rectangles with more elements than this are processed in
/// parallel.
const PAR_MIN: usize = 2048;

impl RotatedRect {
    /// A rectangle from its five parameters.
    pub fn new(cx: f64, cy: f64, w: f64, h: f64, theta: f64) -> Self {
        RotatedRect {
            cx,
            cy,
            w,
            h,
            theta,
        }
    }

    /// Fails on non-finite fields or negative sides.
    pub fn validate(&self) -> Result<()> {
        let f = [self.cx, self.cy, self.w, self.h, self.theta];
        if f.iter().any(|v| !v.is_finite()) || self.w < 0.0 || self.h < 0.0 {
            return Err(KernelError::InvalidInput(format!(
                "rotated rectangle must have finite fields and w, h >= 0: {self:?}"
            )));
        }
        Ok(())
    }

    /// The four corners, in the order given in the module docs.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.theta.sin_cos();
        let (hw, hh) = (self.w / 2.0, self.h / 2.0);
        let (ux, uy) = (c * hw, s * hw);
        let (vx, vy) = (-s * hh, c * hh);
        [
            [self.cx - ux - vx, self.cy - uy - vy],
            [self.cx + ux - vx, self.cy + uy - vy],
            [self.cx + ux + vx, self.cy + uy + vy],
            [self.cx - ux + vx, self.cy - uy + vy],
        ]
    }

    /// `w * h`.
    pub fn area(&self) -> f64 {
        self.w * self.h
    }

    /// Whether the point lies inside or on the boundary.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        let u = dx * c + dy * s;
        let v = -dx * s + dy * c;
        u.abs() <= self.w / 2.0 && v.abs() <= self.h / 2.0
    }

    /// Rasterises onto a `width × height` mask: pixel `(x, y)` covers
    /// `[x, x+1) × [y, y+1)` and is set when its centre `(x + 0.5, y + 0.5)`
    /// satisfies [`RotatedRect::contains`] (boundary included).
    pub fn rasterize(&self, width: usize, height: usize) -> Result<BitMask> {
        self.validate()?;
        let wpr = BitMask::words_for_width(width);
        let mut words = vec![0u64; wpr * height];
        if width > 0 && self.area() > 0.0 {
            let cs = self.corners();
            let ymin = cs.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
            let ymax = cs.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
            let y0 = (ymin - 0.5).floor().max(0.0) as usize;
            let y1 = ((ymax - 0.5).ceil() + 1.0).clamp(0.0, height as f64) as usize;
            for y in y0..y1 {
                if let Some((a, b)) = self.row_span(y, width) {
                    crate::rle::set_row_bits(&mut words[y * wpr..(y + 1) * wpr], a, b + 1);
                }
            }
        }
        BitMask::from_words(width, height, words)
    }

    /// The columns `a..=b` of row `y` whose centres are inside, if any.
    fn row_span(&self, y: usize, width: usize) -> Option<(usize, usize)> {
        let yc = y as f64 + 0.5;
        let (s, c) = self.theta.sin_cos();
        let dy = yc - self.cy;
        // u = dx*c + dy*s in [-w/2, w/2];  v = -dx*s + dy*c in [-h/2, h/2].
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (k, off, half) in [(c, dy * s, self.w / 2.0), (-s, dy * c, self.h / 2.0)] {
            if k.abs() < 1e-300 {
                if off.abs() > half {
                    return None;
                }
                continue;
            }
            let (a, b) = ((-half - off) / k, (half - off) / k);
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
        if lo > hi + 2.0 {
            return None;
        }
        // Candidate columns, widened by one, then settled by `contains`.
        let last = width as f64 - 1.0;
        let xa = (lo + self.cx - 0.5).ceil() - 1.0;
        let xb = (hi + self.cx - 0.5).floor() + 1.0;
        let mut a = xa.clamp(0.0, last) as usize;
        let mut b = xb.clamp(0.0, last) as usize;
        let inside = |x: usize| self.contains(x as f64 + 0.5, yc);
        while a <= b && !inside(a) {
            a += 1;
        }
        while b > a && !inside(b) {
            b -= 1;
        }
        (a <= b && inside(a)).then_some((a, b))
    }
}

/// Signed twice-area of a polygon (shoelace).
fn shoelace2(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a[0] * b[1] - a[1] * b[0];
    }
    s
}

/// Intersection area of two positively oriented convex quadrilaterals,
/// given relative to a common origin.
fn clip_area(subject: &[[f64; 2]; 4], clip: &[[f64; 2]; 4]) -> f64 {
    // Each clip at most doubles the vertex count (at most 2 pushes per
    // edge, even when rounding makes the signs alternate), so 4 → 64 fits.
    let mut buf_a = [[0.0f64; 2]; 64];
    let mut buf_b = [[0.0f64; 2]; 64];
    buf_a[..4].copy_from_slice(subject);
    let mut n = 4usize;
    let (mut cur, mut nxt) = (&mut buf_a, &mut buf_b);
    for e in 0..4 {
        let (p0, p1) = (clip[e], clip[(e + 1) % 4]);
        let (ex, ey) = (p1[0] - p0[0], p1[1] - p0[1]);
        let side = |q: [f64; 2]| ex * (q[1] - p0[1]) - ey * (q[0] - p0[0]);
        let mut m = 0usize;
        for i in 0..n {
            let (a, b) = (cur[i], cur[(i + 1) % n]);
            let (sa, sb) = (side(a), side(b));
            if sa >= 0.0 {
                nxt[m] = a;
                m += 1;
            }
            if (sa >= 0.0) != (sb >= 0.0) {
                let t = sa / (sa - sb);
                nxt[m] = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                m += 1;
            }
        }
        n = m;
        if n < 3 {
            return 0.0;
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    (shoelace2(&cur[..n]) / 2.0).max(0.0)
}

fn relative(r: &RotatedRect, ox: f64, oy: f64) -> [[f64; 2]; 4] {
    let mut c = r.corners();
    for p in c.iter_mut() {
        p[0] -= ox;
        p[1] -= oy;
    }
    c
}

/// Intersection area of two validated rectangles.
fn inter_unchecked(a: &RotatedRect, b: &RotatedRect) -> f64 {
    if a.area() <= 0.0 || b.area() <= 0.0 {
        return 0.0;
    }
    let (dx, dy) = (a.cx - b.cx, a.cy - b.cy);
    let ra = (a.w * a.w + a.h * a.h).sqrt() / 2.0;
    let rb = (b.w * b.w + b.h * b.h).sqrt() / 2.0;
    if dx * dx + dy * dy > (ra + rb) * (ra + rb) {
        return 0.0;
    }
    clip_area(&relative(a, a.cx, a.cy), &relative(b, a.cx, a.cy))
}

fn iou_unchecked(a: &RotatedRect, b: &RotatedRect) -> f64 {
    if a == b {
        // Exactly 1 rather than clipping's 1 - O(ε).
        return if a.area() > 0.0 { 1.0 } else { 0.0 };
    }
    let i = inter_unchecked(a, b);
    if i <= 0.0 {
        return 0.0;
    }
    let u = a.area() + b.area() - i;
    if u <= 0.0 {
        0.0
    } else {
        (i / u).min(1.0)
    }
}

/// Exact intersection area of two rectangles.
pub fn intersection_area(a: &RotatedRect, b: &RotatedRect) -> Result<f64> {
    a.validate()?;
    b.validate()?;
    Ok(inter_unchecked(a, b))
}

/// IoU `I / (A1 + A2 − I)` of two rectangles (0 when either has zero area).
pub fn rotated_iou(a: &RotatedRect, b: &RotatedRect) -> Result<f64> {
    a.validate()?;
    b.validate()?;
    Ok(iou_unchecked(a, b))
}

fn validate_all(rs: &[RotatedRect]) -> Result<()> {
    rs.iter().try_for_each(RotatedRect::validate)
}

/// Element-wise IoU of `a[i]` with `b[i]` (equal lengths), in parallel for
/// long inputs.
pub fn rotated_iou_pairs(a: &[RotatedRect], b: &[RotatedRect]) -> Result<Vec<f64>> {
    if a.len() != b.len() {
        return Err(KernelError::InvalidInput(format!(
            "{} and {} rectangles cannot be paired",
            a.len(),
            b.len()
        )));
    }
    validate_all(a)?;
    validate_all(b)?;
    if a.len() >= PAR_MIN {
        Ok(a.par_iter()
            .zip(b)
            .map(|(p, q)| iou_unchecked(p, q))
            .collect())
    } else {
        Ok(a.iter().zip(b).map(|(p, q)| iou_unchecked(p, q)).collect())
    }
}

/// All-pairs IoU, row-major `a.len() × b.len()`.
pub fn rotated_iou_matrix(a: &[RotatedRect], b: &[RotatedRect]) -> Result<Vec<f64>> {
    validate_all(a)?;
    validate_all(b)?;
    let row = |p: &RotatedRect| b.iter().map(|q| iou_unchecked(p, q)).collect::<Vec<_>>();
    let rows: Vec<Vec<f64>> = if a.len() * b.len() >= PAR_MIN {
        a.par_iter().map(row).collect()
    } else {
        a.iter().map(row).collect()
    };
    Ok(rows.concat())
}

/// Rotated NMS: visits rectangles by descending score (ties by index) and
/// drops any whose IoU with a kept one exceeds `iou_threshold`; returns the
/// kept indices in visit order. Non-finite scores are errors.
pub fn rotated_nms(
    rects: &[RotatedRect],
    scores: &[f64],
    iou_threshold: f64,
) -> Result<Vec<usize>> {
    validate_all(rects)?;
    if scores.len() != rects.len() {
        return Err(KernelError::InvalidInput(format!(
            "{} scores for {} rectangles",
            scores.len(),
            rects.len()
        )));
    }
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(KernelError::InvalidInput(format!(
            "score {i} is not finite"
        )));
    }
    let order = crate::boxes::order_by_score(scores);
    Ok(crate::boxes::greedy_suppress(
        rects.len(),
        &order,
        |i, j| iou_unchecked(&rects[i], &rects[j]) > iou_threshold,
    ))
}

/// Difference of two angles modulo π, in `[0, π/2]` (a parallel-jaw grasp
/// is the same under a half turn). NaN in, NaN out.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}
