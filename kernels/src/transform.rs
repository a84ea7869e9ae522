//! Geometric transforms of [`BitMask`]s: crop, pad, paste, quarter-turn and
//! arbitrary-angle rotation.
//!
//! Arbitrary rotation reproduces Pillow's
//! `Image.rotate(angle, resample=NEAREST, expand=..., center=...)` on a mode
//! "L" or "1" image pixel for pixel: the same fast paths (copy, 180°, square
//! 90°/270° transposes when no centre is given), the same inverse affine
//! matrix (cos/sin rounded to 15 decimals), and the same sampling engines of
//! `libImaging/Geometry.c` (16.16 fixed point when the mapped corners stay
//! within ±32768, the scale-only table path when the matrix has no shear,
//! floating point otherwise). Pixels mapping outside the source are unset.

use crate::bitmask::{BitMask, PixelBox};
use crate::error::{KernelError, Result};

/// 64 bits of `row` starting at bit `start` (may be negative or past the
/// end; missing bits read as 0).
#[inline]
fn bits_at(row: &[u64], start: i64) -> u64 {
    if start <= -64 {
        return 0;
    }
    if start < 0 {
        return bits_at(row, 0) << (-start) as u32;
    }
    let s = start as usize;
    let (wi, sh) = (s / 64, (s % 64) as u32);
    let lo = row.get(wi).copied().unwrap_or(0);
    if sh == 0 {
        return lo;
    }
    let hi = row.get(wi + 1).copied().unwrap_or(0);
    (lo >> sh) | (hi << (64 - sh))
}

/// A `dst_w × dst_h` mask holding `src` with its pixel (0, 0) at
/// `(x_off, y_off)`; everything outside the canvas is clipped.
fn blit(src: &BitMask, dst_w: usize, dst_h: usize, x_off: i64, y_off: i64) -> BitMask {
    let wpr = BitMask::words_for_width(dst_w);
    let mut words = vec![0u64; wpr * dst_h];
    if !src.is_empty() {
        for (dy, row) in words.chunks_exact_mut(wpr.max(1)).enumerate().take(dst_h) {
            let sy = (dy as i64).saturating_sub(y_off);
            if sy < 0 || sy >= src.height() as i64 {
                continue;
            }
            let srow = src.row(sy as usize);
            for (k, w) in row.iter_mut().enumerate() {
                *w = bits_at(srow, (64 * k as i64).saturating_sub(x_off));
            }
        }
    }
    // from_words clears the bits past dst_w; the length is right by
    // construction, so the fallback is never taken.
    BitMask::from_words(dst_w, dst_h, words).unwrap_or_else(|_| BitMask::new(dst_w, dst_h))
}

fn invalid(msg: String) -> KernelError {
    KernelError::InvalidInput(msg)
}

/// Python's `round(v, 15)`: correctly rounded to 15 decimals, back to f64.
fn round15(v: f64) -> f64 {
    format!("{v:.15}").parse().unwrap_or(v)
}

impl BitMask {
    /// The pixels inside `b` (`x0 <= x < x1`, `y0 <= y < y1`) as a new
    /// `b.width() × b.height()` mask. A box reaching outside the mask or with
    /// `x1 < x0` / `y1 < y0` is an `InvalidInput` error.
    pub fn crop(&self, b: PixelBox) -> Result<BitMask> {
        if b.x0 > b.x1
            || b.y0 > b.y1
            || b.x1 as usize > self.width()
            || b.y1 as usize > self.height()
        {
            return Err(invalid(format!(
                "crop box {b:?} is not inside the {}x{} mask",
                self.width(),
                self.height()
            )));
        }
        Ok(blit(
            self,
            (b.x1 - b.x0) as usize,
            (b.y1 - b.y0) as usize,
            -(b.x0 as i64),
            -(b.y0 as i64),
        ))
    }

    /// [`crop`](Self::crop) to the `w × h` rectangle whose top-left pixel is
    /// `(x, y)`.
    pub fn crop_rect(&self, x: usize, y: usize, w: usize, h: usize) -> Result<BitMask> {
        let (Some(x1), Some(y1)) = (x.checked_add(w), y.checked_add(h)) else {
            return Err(invalid("crop rectangle overflows".into()));
        };
        let to32 =
            |v: usize| u32::try_from(v).map_err(|_| invalid("crop rectangle too large".into()));
        self.crop(PixelBox {
            x0: to32(x)?,
            y0: to32(y)?,
            x1: to32(x1)?,
            y1: to32(y1)?,
        })
    }

    /// Grows the canvas by unset margins: the result is
    /// `(left + width + right) × (top + height + bottom)`.
    pub fn pad(&self, top: usize, bottom: usize, left: usize, right: usize) -> Result<BitMask> {
        let w = self
            .width()
            .checked_add(left)
            .and_then(|v| v.checked_add(right));
        let h = self
            .height()
            .checked_add(top)
            .and_then(|v| v.checked_add(bottom));
        let (Some(w), Some(h)) = (w, h) else {
            return Err(invalid("padded size overflows".into()));
        };
        let (Ok(l), Ok(t)) = (i64::try_from(left), i64::try_from(top)) else {
            return Err(invalid("padding too large".into()));
        };
        if w.checked_mul(h).is_none() {
            return Err(invalid("padded size overflows".into()));
        }
        Ok(blit(self, w, h, l, t))
    }

    /// This mask placed on an unset `canvas_w × canvas_h` canvas with its
    /// top-left pixel at `(x, y)` (SAM's "uncrop"). Offsets may be negative
    /// and the mask may overhang any edge: pixels falling outside the canvas
    /// are dropped.
    pub fn paste(&self, canvas_w: usize, canvas_h: usize, x: i64, y: i64) -> BitMask {
        blit(self, canvas_w, canvas_h, x, y)
    }

    /// Pillow-style paste: a copy of `canvas` whose pixels inside this
    /// mask's rectangle (placed at `(x, y)`, clipped to the canvas) are
    /// replaced by this mask's pixels, set or unset.
    pub fn paste_over(&self, canvas: &BitMask, x: i64, y: i64) -> BitMask {
        let (cw, ch) = canvas.dims();
        let clip = |v: i64, hi: usize| v.clamp(0, hi as i64) as u32;
        let region = PixelBox {
            x0: clip(x, cw),
            y0: clip(y, ch),
            x1: clip(x.saturating_add(self.width() as i64), cw),
            y1: clip(y.saturating_add(self.height() as i64), ch),
        };
        let rect = BitMask::from_rect(cw, ch, region);
        let placed = blit(self, cw, ch, x, y);
        // Same sizes by construction: the fallbacks are never taken.
        canvas
            .and_not(&rect)
            .and_then(|c| c.or(&placed))
            .unwrap_or_else(|_| canvas.clone())
    }

    /// Rotation by `quarter_turns × 90°` counter-clockwise (negative turns
    /// rotate clockwise), like Pillow's `Transpose.ROTATE_90/180/270`.
    /// Odd turns swap width and height. Cost is proportional to the area.
    pub fn rotate90(&self, quarter_turns: i32) -> BitMask {
        let (w, h) = self.dims();
        match quarter_turns.rem_euclid(4) {
            0 => self.clone(),
            // CCW 90: source (x, y) -> destination (y, w - 1 - x).
            1 => self.scatter(h, w, |x, y| (y, w - 1 - x)),
            2 => self.scatter(w, h, |x, y| (w - 1 - x, h - 1 - y)),
            // CCW 270: source (x, y) -> destination (h - 1 - y, x).
            _ => self.scatter(h, w, |x, y| (h - 1 - y, x)),
        }
    }

    /// A `dw × dh` mask with bit `dst(x, y)` set for every set source pixel
    /// `(x, y)`; `dst` must map into the new canvas.
    fn scatter(
        &self,
        dw: usize,
        dh: usize,
        dst: impl Fn(usize, usize) -> (usize, usize),
    ) -> BitMask {
        let dwpr = BitMask::words_for_width(dw);
        let mut words = vec![0u64; dwpr * dh];
        if let Some(b) = self.bbox() {
            for y in b.y0 as usize..b.y1 as usize {
                for (k, &word) in self.row(y).iter().enumerate() {
                    let mut bits = word;
                    while bits != 0 {
                        let x = k * 64 + bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        let (dx, dy) = dst(x, y);
                        if let Some(d) = words.get_mut(dy * dwpr + dx / 64) {
                            *d |= 1u64 << (dx % 64);
                        }
                    }
                }
            }
        }
        BitMask::from_words(dw, dh, words).unwrap_or_else(|_| BitMask::new(dw, dh))
    }

    /// Pillow's `rotate(angle_deg, NEAREST, expand=False, center=center)`:
    /// counter-clockwise degrees about `center` (pixel-edge coordinates,
    /// default `(width / 2, height / 2)`), same canvas size. A non-finite
    /// angle or centre is an `InvalidInput` error.
    pub fn rotate(&self, angle_deg: f64, center: Option<(f64, f64)>) -> Result<BitMask> {
        self.rotate_impl(angle_deg, center, false)
    }

    /// Pillow's `rotate(angle_deg, NEAREST, expand=True)`: about the image
    /// centre, on a canvas grown to hold the whole rotated image.
    pub fn rotate_expand(&self, angle_deg: f64) -> Result<BitMask> {
        self.rotate_impl(angle_deg, None, true)
    }

    fn rotate_impl(&self, angle: f64, center: Option<(f64, f64)>, expand: bool) -> Result<BitMask> {
        if !angle.is_finite() || center.is_some_and(|(x, y)| !x.is_finite() || !y.is_finite()) {
            return Err(invalid(format!(
                "rotation angle {angle} / centre {center:?} not finite"
            )));
        }
        let (w, h) = self.dims();
        // Python's `angle % 360.0` (result in [0, 360)).
        let angle = angle.rem_euclid(360.0);
        if center.is_none() {
            if angle == 0.0 {
                return Ok(self.clone());
            }
            if angle == 180.0 {
                return Ok(self.rotate90(2));
            }
            if (angle == 90.0 || angle == 270.0) && (expand || w == h) {
                return Ok(self.rotate90(if angle == 90.0 { 1 } else { 3 }));
            }
        }
        let (cx, cy) = center.unwrap_or((w as f64 / 2.0, h as f64 / 2.0));
        let a = -angle.to_radians();
        let mut m = [
            round15(a.cos()),
            round15(a.sin()),
            0.0,
            round15(-a.sin()),
            round15(a.cos()),
            0.0,
        ];
        let tf =
            |m: &[f64; 6], x: f64, y: f64| (m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5]);
        let (c, f) = tf(&m, -cx, -cy);
        m[2] = c + cx;
        m[5] = f + cy;
        let (mut ow, mut oh) = (w, h);
        if expand {
            let corners = [
                (0.0, 0.0),
                (w as f64, 0.0),
                (w as f64, h as f64),
                (0.0, h as f64),
            ];
            let pts = corners.map(|(x, y)| tf(&m, x, y));
            let span = |vals: [f64; 4]| {
                let mx = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let mn = vals.iter().copied().fold(f64::INFINITY, f64::min);
                mx.ceil() - mn.floor()
            };
            let nw = span(pts.map(|p| p.0));
            let nh = span(pts.map(|p| p.1));
            if !(nw >= 0.0 && nh >= 0.0 && nw < 1e9 && nh < 1e9) {
                return Err(invalid("expanded rotation size out of range".into()));
            }
            let (c, f) = tf(&m, -(nw - w as f64) / 2.0, -(nh - h as f64) / 2.0);
            m[2] = c;
            m[5] = f;
            (ow, oh) = (nw as usize, nh as usize);
        }
        Ok(affine_nearest(self, ow, oh, &m))
    }
}

/// Pillow's `ImagingTransformAffine` with NEAREST for an 8-bit image.
fn affine_nearest(src: &BitMask, ow: usize, oh: usize, a: &[f64; 6]) -> BitMask {
    let (sw, sh) = (src.width() as i64, src.height() as i64);
    let wpr = BitMask::words_for_width(ow);
    let mut words = vec![0u64; wpr * oh];
    let mut put = |x: usize, y: usize| words[y * wpr + x / 64] |= 1u64 << (x % 64);
    let coord = |v: f64| if v < 0.0 { -1 } else { v as i64 };
    if src.is_empty() {
        // nothing to sample
    } else if a[1] == 0.0 && a[3] == 0.0 {
        // ImagingScaleAffine: tabulated columns, floating accumulation.
        let mut xo = a[2] + a[0] * 0.5;
        let mut yo = a[5] + a[4] * 0.5;
        let mut xintab = vec![0i64; ow];
        let (mut xmin, mut xmax) = (ow, 0usize);
        for (x, slot) in xintab.iter_mut().enumerate() {
            let xin = coord(xo);
            if xin >= 0 && xin < sw {
                xmax = x + 1;
                xmin = xmin.min(x);
                *slot = xin;
            }
            xo += a[0];
        }
        for y in 0..oh {
            let yi = coord(yo);
            if yi >= 0 && yi < sh {
                for (x, &xin) in xintab.iter().enumerate().take(xmax).skip(xmin) {
                    if src.get(xin as usize, yi as usize) {
                        put(x, y);
                    }
                }
            }
            yo += a[4];
        }
    } else {
        let fits = |x: f64, y: f64| {
            (x * a[0] + y * a[1] + a[2]).abs() < 32768.0
                && (x * a[3] + y * a[4] + a[5]).abs() < 32768.0
        };
        let (fw, fh) = (ow as f64, oh as f64);
        if fits(0.0, 0.0) && fits(fw, fh) && fits(0.0, fh) && fits(fw, 0.0) {
            // affine_fixed: 16.16 fixed point.
            let fix = |v: f64| (v * 65536.0 + 0.5).floor() as i64;
            let (a0, a1, a3, a4) = (fix(a[0]), fix(a[1]), fix(a[3]), fix(a[4]));
            let mut a2 = fix(a[2] + a[0] * 0.5 + a[1] * 0.5);
            let mut a5 = fix(a[5] + a[3] * 0.5 + a[4] * 0.5);
            for y in 0..oh {
                let (mut xx, mut yy) = (a2, a5);
                for x in 0..ow {
                    let (xin, yin) = (xx >> 16, yy >> 16);
                    if xin >= 0
                        && xin < sw
                        && yin >= 0
                        && yin < sh
                        && src.get(xin as usize, yin as usize)
                    {
                        put(x, y);
                    }
                    xx += a0;
                    yy += a3;
                }
                a2 += a1;
                a5 += a4;
            }
        } else {
            // Floating-point engine of ImagingTransformAffine.
            let mut xo = a[2] + a[1] * 0.5 + a[0] * 0.5;
            let mut yo = a[5] + a[4] * 0.5 + a[3] * 0.5;
            let inside = |v: f64, n: i64| v >= 0.0 && v < n as f64;
            for y in 0..oh {
                let (mut xx, mut yy) = (xo, yo);
                for x in 0..ow {
                    if inside(xx, sw) && inside(yy, sh) && src.get(xx as usize, yy as usize) {
                        put(x, y);
                    }
                    xx += a[0];
                    yy += a[3];
                }
                xo += a[1];
                yo += a[4];
            }
        }
    }
    BitMask::from_words(ow, oh, words).unwrap_or_else(|_| BitMask::new(ow, oh))
}
