//! Bit-packed binary masks.
//!
//! A [`BitMask`] stores an H×W mask row-major, one bit per pixel, each row
//! padded to whole `u64` words (bit `x % 64` of word `x / 64` is pixel `x`).
//! The area and the bounding box are computed once when the mask is built and
//! kept in the struct, because pairwise work (IoU matrices, subset ratios)
//! reads them far more often than masks change.

use crate::error::{KernelError, Result};

/// Inclusive-exclusive pixel bounds of the set pixels of a mask:
/// `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct PixelBox {
    /// First column holding a set pixel.
    pub x0: u32,
    /// First row holding a set pixel.
    pub y0: u32,
    /// One past the last column holding a set pixel.
    pub x1: u32,
    /// One past the last row holding a set pixel.
    pub y1: u32,
}

impl PixelBox {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }
    /// Whether two boxes share at least one pixel.
    pub fn overlaps(&self, other: &PixelBox) -> bool {
        self.x0 < other.x1 && other.x0 < self.x1 && self.y0 < other.y1 && other.y0 < self.y1
    }
    /// COCO `[x, y, w, h]` form.
    pub fn to_xywh(&self) -> [f64; 4] {
        [
            self.x0 as f64,
            self.y0 as f64,
            self.width() as f64,
            self.height() as f64,
        ]
    }
}

/// A bit-packed H×W binary mask with cached area and bounding box.
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct BitMask {
    width: usize,
    height: usize,
    words_per_row: usize,
    words: Vec<u64>,
    area: u64,
    bbox: Option<PixelBox>,
}

impl std::fmt::Debug for BitMask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BitMask")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("area", &self.area)
            .field("bbox", &self.bbox)
            .finish()
    }
}

impl BitMask {
    /// Number of `u64` words needed for one row of `width` pixels.
    pub fn words_for_width(width: usize) -> usize {
        width.div_ceil(64)
    }

    /// An all-false mask.
    pub fn new(width: usize, height: usize) -> Self {
        let words_per_row = Self::words_for_width(width);
        BitMask {
            width,
            height,
            words_per_row,
            words: vec![0; words_per_row * height],
            area: 0,
            bbox: None,
        }
    }

    /// Builds a mask from packed row words (`height * words_for_width(width)`
    /// words). Bits past `width` in each row are cleared.
    pub fn from_words(width: usize, height: usize, mut words: Vec<u64>) -> Result<Self> {
        let words_per_row = Self::words_for_width(width);
        if words_per_row.checked_mul(height) != Some(words.len()) {
            return Err(KernelError::BufferLength {
                width,
                height,
                expected: words_per_row.saturating_mul(height),
                got: words.len(),
            });
        }
        let tail = width % 64;
        if tail != 0 {
            let keep = (1u64 << tail) - 1;
            for row in words.chunks_exact_mut(words_per_row) {
                if let Some(last) = row.last_mut() {
                    *last &= keep;
                }
            }
        }
        let mut m = BitMask {
            width,
            height,
            words_per_row,
            words,
            area: 0,
            bbox: None,
        };
        m.refresh();
        Ok(m)
    }

    /// Builds a mask by evaluating `f(x, y)` for every pixel.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> bool) -> Self {
        let mut m = Self::new(width, height);
        for y in 0..height {
            let row = &mut m.words[y * m.words_per_row..(y + 1) * m.words_per_row];
            for x in 0..width {
                if f(x, y) {
                    row[x / 64] |= 1u64 << (x % 64);
                }
            }
        }
        m.refresh();
        m
    }

    /// A `width × height` mask with exactly the pixels of `rect` set (the
    /// part of it inside the mask; an empty or outside box gives an empty
    /// mask).
    pub fn from_rect(width: usize, height: usize, rect: PixelBox) -> Self {
        let x0 = (rect.x0 as usize).min(width);
        let x1 = (rect.x1 as usize).min(width);
        let y0 = (rect.y0 as usize).min(height);
        let y1 = (rect.y1 as usize).min(height);
        let mut m = Self::new(width, height);
        if x0 < x1 && y0 < y1 {
            let wpr = m.words_per_row;
            for y in y0..y1 {
                let row = &mut m.words[y * wpr..(y + 1) * wpr];
                for (k, w) in row.iter_mut().enumerate() {
                    let (lo, hi) = (k * 64, k * 64 + 64);
                    let (a, b) = (x0.max(lo), x1.min(hi));
                    if a < b {
                        let n = b - a;
                        let bits = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
                        *w |= bits << (a - lo);
                    }
                }
            }
            m.area = ((x1 - x0) * (y1 - y0)) as u64;
            m.bbox = Some(PixelBox {
                x0: x0 as u32,
                y0: y0 as u32,
                x1: x1 as u32,
                y1: y1 as u32,
            });
        }
        m
    }

    /// Builds a mask from a row-major byte buffer: non-zero is set.
    pub fn from_u8(width: usize, height: usize, data: &[u8]) -> Result<Self> {
        check_len(width, height, data.len())?;
        Ok(Self::from_fn(width, height, |x, y| {
            data[y * width + x] != 0
        }))
    }

    /// Builds a mask from a row-major bool buffer.
    pub fn from_bools(width: usize, height: usize, data: &[bool]) -> Result<Self> {
        check_len(width, height, data.len())?;
        Ok(Self::from_fn(width, height, |x, y| data[y * width + x]))
    }

    /// Builds a mask from a grayscale image: non-zero is set.
    pub fn from_gray(img: &image::GrayImage) -> Self {
        let (w, h) = img.dimensions();
        let (w, h) = (w as usize, h as usize);
        let raw = img.as_raw();
        Self::from_fn(w, h, |x, y| raw[y * w + x] != 0)
    }

    /// Row-major bytes, 1 for set pixels and 0 elsewhere.
    pub fn to_u8(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.width * self.height);
        for y in 0..self.height {
            for x in 0..self.width {
                out.push(self.get(x, y) as u8);
            }
        }
        out
    }

    /// Row-major bools.
    pub fn to_bools(&self) -> Vec<bool> {
        self.to_u8().into_iter().map(|v| v != 0).collect()
    }

    /// A grayscale image, 255 for set pixels and 0 elsewhere.
    pub fn to_gray(&self) -> image::GrayImage {
        let data: Vec<u8> = self.to_u8().into_iter().map(|v| v * 255).collect();
        image::GrayImage::from_raw(self.width as u32, self.height as u32, data)
            .unwrap_or_else(|| image::GrayImage::new(self.width as u32, self.height as u32))
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// `(width, height)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    /// Words per packed row.
    pub fn words_per_row(&self) -> usize {
        self.words_per_row
    }
    /// The packed words, row-major.
    pub fn words(&self) -> &[u64] {
        &self.words
    }
    /// The packed words of row `y` (an empty slice when `y >= height`).
    pub fn row(&self, y: usize) -> &[u64] {
        let s = y.saturating_mul(self.words_per_row);
        self.words
            .get(s..s.saturating_add(self.words_per_row))
            .unwrap_or(&[])
    }
    /// Number of set pixels (cached).
    pub fn area(&self) -> u64 {
        self.area
    }
    /// Whether no pixel is set.
    pub fn is_empty(&self) -> bool {
        self.area == 0
    }
    /// Bounding box of the set pixels (cached); `None` for an empty mask.
    pub fn bbox(&self) -> Option<PixelBox> {
        self.bbox
    }

    /// Pixel value; out-of-range coordinates read as false.
    pub fn get(&self, x: usize, y: usize) -> bool {
        if x >= self.width || y >= self.height {
            return false;
        }
        (self.words[y * self.words_per_row + x / 64] >> (x % 64)) & 1 == 1
    }

    /// Sets one pixel. Out-of-range coordinates are ignored. Keeps the cached
    /// area and box exact (a cleared pixel on the box edge triggers a rescan).
    pub fn set(&mut self, x: usize, y: usize, value: bool) {
        if x >= self.width || y >= self.height {
            return;
        }
        let idx = y * self.words_per_row + x / 64;
        let bit = 1u64 << (x % 64);
        let was = self.words[idx] & bit != 0;
        if was == value {
            return;
        }
        if value {
            self.words[idx] |= bit;
            self.area += 1;
            let (xu, yu) = (x as u32, y as u32);
            self.bbox = Some(match self.bbox {
                None => PixelBox {
                    x0: xu,
                    y0: yu,
                    x1: xu + 1,
                    y1: yu + 1,
                },
                Some(b) => PixelBox {
                    x0: b.x0.min(xu),
                    y0: b.y0.min(yu),
                    x1: b.x1.max(xu + 1),
                    y1: b.y1.max(yu + 1),
                },
            });
        } else {
            self.words[idx] &= !bit;
            self.area -= 1;
            if let Some(b) = self.bbox {
                let (xu, yu) = (x as u32, y as u32);
                if xu == b.x0 || xu + 1 == b.x1 || yu == b.y0 || yu + 1 == b.y1 {
                    self.bbox =
                        compute_bbox(self.width, self.height, self.words_per_row, &self.words);
                }
            }
        }
    }

    /// Recomputes the cached area and box from the words.
    fn refresh(&mut self) {
        self.area = crate::popcount::popcount(&self.words);
        self.bbox = if self.area == 0 {
            None
        } else {
            compute_bbox(self.width, self.height, self.words_per_row, &self.words)
        };
    }

    /// Fails unless `other` has the same size.
    pub fn check_same_size(&self, other: &BitMask) -> Result<()> {
        check_dims(self.dims(), other.dims())
    }

    fn zip_words(&self, other: &BitMask, op: impl Fn(u64, u64) -> u64) -> Result<BitMask> {
        self.check_same_size(other)?;
        let words = self
            .words
            .iter()
            .zip(&other.words)
            .map(|(a, b)| op(*a, *b))
            .collect();
        BitMask::from_words(self.width, self.height, words)
    }

    /// Pixel-wise AND.
    pub fn and(&self, other: &BitMask) -> Result<BitMask> {
        self.zip_words(other, |a, b| a & b)
    }
    /// Pixel-wise OR.
    pub fn or(&self, other: &BitMask) -> Result<BitMask> {
        self.zip_words(other, |a, b| a | b)
    }
    /// Pixel-wise `self AND NOT other` (set difference).
    pub fn and_not(&self, other: &BitMask) -> Result<BitMask> {
        self.zip_words(other, |a, b| a & !b)
    }
    /// Pixel-wise complement (within the mask's size).
    pub fn not(&self) -> BitMask {
        let words = self.words.iter().map(|a| !a).collect();
        // from_words clears the padding bits; its only error is a length
        // mismatch, which cannot happen here.
        BitMask::from_words(self.width, self.height, words).unwrap_or_else(|_| self.clone())
    }

    /// `|self ∧ other|`, pruned by bounding boxes.
    pub fn intersection(&self, other: &BitMask) -> Result<u64> {
        self.check_same_size(other)?;
        Ok(crate::pairwise::intersection_unchecked(self, other))
    }
    /// `|self ∨ other|`.
    pub fn union(&self, other: &BitMask) -> Result<u64> {
        let i = self.intersection(other)?;
        Ok(self.area + other.area - i)
    }
    /// Intersection over union; 0 when both masks are empty.
    pub fn iou(&self, other: &BitMask) -> Result<f64> {
        let i = self.intersection(other)?;
        let u = self.area + other.area - i;
        Ok(if u == 0 { 0.0 } else { i as f64 / u as f64 })
    }
}

fn check_len(width: usize, height: usize, len: usize) -> Result<()> {
    if width.checked_mul(height) != Some(len) {
        return Err(KernelError::BufferLength {
            width,
            height,
            expected: width.saturating_mul(height),
            got: len,
        });
    }
    Ok(())
}

/// Bounding box of the set bits of packed rows.
pub(crate) fn compute_bbox(
    width: usize,
    height: usize,
    words_per_row: usize,
    words: &[u64],
) -> Option<PixelBox> {
    let _ = width;
    let mut y0 = None;
    let mut y1 = 0usize;
    let mut x0 = usize::MAX;
    let mut x1 = 0usize;
    for y in 0..height {
        let row = &words[y * words_per_row..(y + 1) * words_per_row];
        let mut any = false;
        for (wi, &w) in row.iter().enumerate() {
            if w != 0 {
                any = true;
                x0 = x0.min(wi * 64 + w.trailing_zeros() as usize);
                x1 = x1.max(wi * 64 + 64 - w.leading_zeros() as usize);
            }
        }
        if any {
            if y0.is_none() {
                y0 = Some(y);
            }
            y1 = y + 1;
        }
    }
    y0.map(|y0| PixelBox {
        x0: x0 as u32,
        y0: y0 as u32,
        x1: x1 as u32,
        y1: y1 as u32,
    })
}

/// Fails with [`KernelError::SizeMismatch`] unless the `(width, height)`
/// sizes agree (shared by the mask representations).
pub(crate) fn check_dims(expected: (usize, usize), got: (usize, usize)) -> Result<()> {
    if expected != got {
        return Err(KernelError::SizeMismatch {
            expected_w: expected.0,
            expected_h: expected.1,
            got_w: got.0,
            got_h: got.1,
        });
    }
    Ok(())
}
