//! COCO run-length encoding, byte-compatible with pycocotools.
//!
//! A mask of `height × width` pixels is read **column-major** (down the first
//! column, then the second, …) and stored as alternating run lengths, the
//! first run counting zeros (0 when the first pixel is set). This is exactly
//! pycocotools' `RLE` (`maskApi.c`): [`Rle::encode`] gives the same counts as
//! `mask.encode`, [`Rle::to_compressed`] the same bytes as its `counts`
//! string, [`Rle::to_bbox`] the same box as `toBbox`, [`Rle::iou`] the same
//! value as `mask.iou` (crowd or not), [`iou_matrix`] the same matrix and
//! [`merge`] the same counts as `mask.merge`.
//!
//! Every [`Rle`] is validated on construction: `height * width` fits a
//! `u32` (as pycocotools' counts do) and the counts sum to `height * width`.
//! One deliberate difference: for counts with zero-length runs *inside* the
//! list (never produced by pycocotools' encoders, only by hand-written
//! uncompressed RLE), pycocotools' merge/IoU walk can stop early when both
//! inputs hit such a run at the same pixel; here the walk always runs to the
//! end, so results follow the decoded pixels.

mod bits;
mod ops;
mod string;

use crate::bitmask::BitMask;
use crate::error::{KernelError, Result};

/// A validated COCO run-length encoding (column-major, first run zeros).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Rle {
    height: usize,
    width: usize,
    counts: Vec<u32>,
}

/// `height * width` as a `u64`, or an error when it does not fit a `u32`.
fn pixel_count(height: usize, width: usize) -> Result<u64> {
    let n = (height as u64)
        .checked_mul(width as u64)
        .filter(|&n| n <= u32::MAX as u64)
        .ok_or_else(|| {
            KernelError::InvalidRle(format!(
                "{height}x{width} pixels do not fit 32-bit run lengths"
            ))
        })?;
    Ok(n)
}

impl Rle {
    /// Builds an RLE from run lengths, checking that they sum to
    /// `height * width`.
    pub fn new(height: usize, width: usize, counts: Vec<u32>) -> Result<Rle> {
        let n = pixel_count(height, width)?;
        let sum: u64 = counts.iter().map(|&c| c as u64).sum();
        if sum != n {
            return Err(KernelError::InvalidRle(format!(
                "counts sum to {sum}, expected height*width = {height}*{width} = {n}"
            )));
        }
        Ok(Rle {
            height,
            width,
            counts,
        })
    }

    /// The all-zero mask (`counts = [height*width]`).
    pub fn empty(height: usize, width: usize) -> Result<Rle> {
        let n = pixel_count(height, width)?;
        Ok(Rle {
            height,
            width,
            counts: vec![n as u32],
        })
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// The run lengths, zeros first.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }
    /// Consumes the RLE, returning its run lengths.
    pub fn into_counts(self) -> Vec<u32> {
        self.counts
    }

    /// Encodes a mask as pycocotools' `mask.encode` does (column-major runs;
    /// the last run is always emitted, so an all-zero mask is
    /// `[height*width]` and a 0-pixel mask `[0]`). Only the 64×64 blocks
    /// under the mask's bounding box are transposed and scanned.
    pub fn encode(mask: &BitMask) -> Result<Rle> {
        let (width, height) = mask.dims();
        let n = pixel_count(height, width)?;
        let Some(bb) = mask.bbox() else {
            return Ok(Rle {
                height,
                width,
                counts: vec![n as u32],
            });
        };
        let (r0, r1) = (bb.y0 as usize, bb.y1 as usize);
        let (c0, c1) = ((bb.x0 as usize / 64) * 64, bb.x1 as usize);
        let (nrows, ncols) = (r1 - r0, c1 - c0);
        let wpc = nrows.div_ceil(64);
        let mut cols = vec![0u64; wpc * ncols];
        let span = bits::Span {
            src_wpr: mask.words_per_row(),
            src_row0: r0,
            nrows,
            src_word0: c0 / 64,
            ncols,
            dst_wpr: wpc,
            dst_row0: 0,
            dst_word0: 0,
        };
        bits::transpose_span(mask.words(), &mut cols, &span);
        let mut runs = bits::RunBuilder::new();
        runs.zeros(c0 * height);
        for col in cols.chunks_exact(wpc) {
            runs.zeros(r0);
            for (j, &word) in col.iter().enumerate() {
                runs.word(word, (nrows - j * 64).min(64) as u32);
            }
            runs.zeros(height - r1);
        }
        runs.zeros((width - c1) * height);
        Ok(Rle {
            height,
            width,
            counts: runs.finish(),
        })
    }

    /// Decodes to a bit-packed mask (only the blocks under the extent of
    /// the runs of ones are filled and transposed).
    pub fn decode(&self) -> Result<BitMask> {
        let (h, w) = (self.height, self.width);
        let wpr = BitMask::words_for_width(w);
        let mut rows = vec![0u64; wpr * h];
        // Extent of the set pixels: columns xs..=xe, rows ys..=ye.
        let (mut xs, mut xe, mut ys, mut ye) = (usize::MAX, 0, usize::MAX, 0);
        for (start, end) in self.one_runs() {
            let (x0, x1) = (start / h, (end - 1) / h);
            let (y0, y1) = if x0 == x1 {
                (start % h, (end - 1) % h)
            } else {
                (0, h - 1)
            };
            xs = xs.min(x0);
            xe = xe.max(x1);
            ys = ys.min(y0);
            ye = ye.max(y1);
        }
        if xs <= xe {
            let c0 = (xs / 64) * 64;
            let (ncols, nrows) = (xe + 1 - c0, ye + 1 - ys);
            let wpc = nrows.div_ceil(64);
            let mut cols = vec![0u64; wpc * ncols];
            for (start, end) in self.one_runs() {
                let (x0, x1) = (start / h, (end - 1) / h);
                for x in x0..=x1 {
                    let a = if x == x0 { start % h } else { 0 };
                    let b = if x == x1 { (end - 1) % h + 1 } else { h };
                    let col = &mut cols[(x - c0) * wpc..(x - c0 + 1) * wpc];
                    bits::set_bits(col, a - ys, b - ys);
                }
            }
            let span = bits::Span {
                src_wpr: wpc,
                src_row0: 0,
                nrows: ncols,
                src_word0: 0,
                ncols: nrows,
                dst_wpr: wpr,
                dst_row0: ys,
                dst_word0: c0 / 64,
            };
            bits::transpose_span(&cols, &mut rows, &span);
        }
        BitMask::from_words(w, h, rows)
    }

    /// Column-major `start..end` pixel ranges of the non-empty runs of ones.
    fn one_runs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let mut pos = 0usize;
        self.counts.iter().enumerate().filter_map(move |(i, &c)| {
            let start = pos;
            pos += c as usize;
            (i % 2 == 1 && c > 0).then_some((start, pos))
        })
    }

    /// Number of set pixels (sum of the odd-indexed runs), as `mask.area`.
    pub fn area(&self) -> u64 {
        self.counts
            .iter()
            .skip(1)
            .step_by(2)
            .map(|&c| c as u64)
            .sum()
    }

    /// Bounding box `[x, y, w, h]` exactly as pycocotools' `toBbox`
    /// (including its quirk: a run of ones that wraps from one column into
    /// a later one widens the box to the full height). Empty masks give
    /// `[0, 0, 0, 0]`.
    pub fn to_bbox(&self) -> [f64; 4] {
        let h = self.height as u32;
        let w = self.width as u32;
        let m = (self.counts.len() / 2) * 2;
        if m == 0 || h == 0 {
            return [0.0; 4];
        }
        let (mut xs, mut ys, mut xe, mut ye) = (w, h, 0u32, 0u32);
        let mut cc: u32 = 0;
        let mut xp: u32 = 0;
        for (j, &c) in self.counts[..m].iter().enumerate() {
            cc = cc.wrapping_add(c);
            let t = cc.wrapping_sub((j % 2) as u32);
            let y = t % h;
            let x = (t - y) / h;
            if j % 2 == 0 {
                xp = x;
            } else if xp < x {
                ys = 0;
                ye = h - 1;
            }
            xs = xs.min(x);
            xe = xe.max(x);
            ys = ys.min(y);
            ye = ye.max(y);
        }
        [
            xs as f64,
            ys as f64,
            xe.wrapping_sub(xs).wrapping_add(1) as f64,
            ye.wrapping_sub(ys).wrapping_add(1) as f64,
        ]
    }

    /// The compressed-string form of the counts, byte-identical to
    /// pycocotools' `rleToString` (the `counts` of `mask.encode`).
    pub fn to_compressed(&self) -> String {
        string::counts_to_string(&self.counts)
    }

    /// Parses pycocotools' compressed-string form (`rleFrString`) and
    /// validates it against `height * width`.
    pub fn from_compressed(height: usize, width: usize, s: &str) -> Result<Rle> {
        Self::from_compressed_bytes(height, width, s.as_bytes())
    }

    /// As [`Rle::from_compressed`], from raw bytes (any byte outside
    /// `'0'..='o'` is an error).
    pub fn from_compressed_bytes(height: usize, width: usize, s: &[u8]) -> Result<Rle> {
        let counts = string::string_to_counts(s)?;
        Rle::new(height, width, counts)
    }

    /// Run lengths of a compressed string without a size to check them
    /// against (`rleFrString` alone); errors as [`Rle::from_compressed`].
    pub fn counts_from_compressed(s: &[u8]) -> Result<Vec<u32>> {
        string::string_to_counts(s)
    }

    /// Fails unless `other` has the same size.
    pub fn check_same_size(&self, other: &Rle) -> Result<()> {
        crate::bitmask::check_dims((self.width, self.height), (other.width, other.height))
    }
}

pub use ops::{iou_matrix, merge};

/// Sets bits `b0..b1` of one packed row (shared with the rasteriser).
pub(crate) fn set_row_bits(words: &mut [u64], b0: usize, b1: usize) {
    bits::set_bits(words, b0, b1);
}

/// The `counts` field of COCO's RLE JSON: a compressed string or a list of
/// run lengths ("uncompressed RLE").
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum CocoCounts {
    /// pycocotools' compressed string.
    Compressed(String),
    /// Plain run lengths.
    Uncompressed(Vec<u32>),
}

/// COCO's RLE JSON object: `{"size": [height, width], "counts": …}`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CocoRle {
    /// `[height, width]`.
    pub size: [usize; 2],
    /// The run lengths, compressed or not.
    pub counts: CocoCounts,
}

impl TryFrom<CocoRle> for Rle {
    type Error = KernelError;
    fn try_from(v: CocoRle) -> Result<Rle> {
        let [h, w] = v.size;
        match v.counts {
            CocoCounts::Compressed(s) => Rle::from_compressed(h, w, &s),
            CocoCounts::Uncompressed(c) => Rle::new(h, w, c),
        }
    }
}

impl From<Rle> for CocoRle {
    fn from(r: Rle) -> CocoRle {
        CocoRle {
            size: [r.height, r.width],
            counts: CocoCounts::Compressed(r.to_compressed()),
        }
    }
}

impl serde::Serialize for Rle {
    /// Serialises as `{"size":[h,w],"counts":"<compressed string>"}`.
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        CocoRle::from(self.clone()).serialize(s)
    }
}

impl<'de> serde::Deserialize<'de> for Rle {
    /// Accepts compressed-string or list counts; validates them.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Rle, D::Error> {
        let v = CocoRle::deserialize(d)?;
        Rle::try_from(v).map_err(serde::de::Error::custom)
    }
}
