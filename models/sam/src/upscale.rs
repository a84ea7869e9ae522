//! The mask decoder's upscaling path, fused per prompt.
//!
//! Upstream runs `ConvTranspose2d(C, C/4, 2, 2) → LayerNorm2d → GELU →
//! ConvTranspose2d(C/4, C/8, 2, 2) → GELU` on the whole batch and then takes
//! the dot product of every pixel with the hypernetwork outputs. On a CPU the
//! batch-sized intermediates (268 MB per 16 prompts for real SAM after the first
//! convolution) cost more in memory traffic and page faults than in
//! arithmetic. Here each prompt runs the whole path on per-thread scratch
//! buffers, prompts in parallel:
//!
//! - a stride-2, 2×2 transposed convolution is one GEMM per pixel row, and
//!   its output rows, read as `(pixels·4, channels)`, are already the
//!   sub-pixels of the next level (in "patch-major" order), so the two
//!   convolutions, the norm and the activations never reorder memory;
//! - only the final `k` mask planes are scattered to image order.
//!
//! The arithmetic is upstream's, operation by operation (GEMM, bias, the
//! two-pass mean/variance norm, GELU), up to f32 rounding order.

use candle_core::{bail, Result, Tensor};
use candle_nn::VarBuilder;
use std::cell::RefCell;
use tog_nn::dense::LayerNorm;
use tog_nn::fastmath::gelu_in_place;
use tog_nn::gemm::{matmul, MatRef, Threads};

/// Weights of the upscaling path as plain row-major matrices.
#[derive(Debug, Clone)]
pub(crate) struct Upscaler {
    /// Model width `C`.
    c: usize,
    /// Channels after the first and second transposed convolution (`C/4`, `C/8`).
    o1: usize,
    o2: usize,
    /// `(C, 4·o1)`: column `(dy·2 + dx)·o1 + o`.
    w1: Vec<f32>,
    b1: Vec<f32>,
    /// `LayerNorm2d` over each pixel's `o1` channels.
    norm: LayerNorm,
    /// `(o1, 4·o2)`.
    w2: Vec<f32>,
    b2: Vec<f32>,
}

/// Pixels of the low-resolution grid one pass of [`Upscaler::run`] takes.
const UPSCALE_PIXELS: usize = 64;

thread_local! {
    /// Per-thread scratch: first level, second level, mask rows.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// `x ← (x + bias)` per row of `bias.len()` channels.
fn add_rows(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

impl Upscaler {
    /// Loads `output_upscaling.{0,1,3}` (below `vb`) for model width `c`:
    /// the transposed convolutions' weights `(C_in, O, dy, dx)` become
    /// `(C_in, 4·O)` matrices with column `(dy·2 + dx)·O + o`.
    pub(crate) fn load(c: usize, vb: &VarBuilder) -> Result<Self> {
        let (o1, o2) = (c / 4, c / 8);
        let vec = |t: Tensor| t.flatten_all()?.to_vec1::<f32>();
        let conv = |name: &str, cin: usize, o: usize| -> Result<(Vec<f32>, Vec<f32>)> {
            let w = vb.pp(name).get((cin, o, 2, 2), "weight")?;
            let w = w.permute((0, 2, 3, 1))?.contiguous()?;
            Ok((vec(w)?, vec(vb.pp(name).get(o, "bias")?)?))
        };
        let (w1, b1) = conv("0", c, o1)?;
        let (w2, b2) = conv("3", o1, o2)?;
        Ok(Upscaler {
            c,
            o1,
            o2,
            w1,
            b1,
            norm: LayerNorm::from_parts(
                vec(vb.pp("1").get(o1, "weight")?)?,
                vec(vb.pp("1").get(o1, "bias")?)?,
                1e-6,
            )?,
            w2,
            b2,
        })
    }

    /// Channels of the last level (`C/8`), the hypernetwork output width.
    pub(crate) fn out_channels(&self) -> usize {
        self.o2
    }

    /// One prompt: `keys (g·g, C)` row-major and `hyper (k, C/8)` → `out (k, 4g, 4g)`.
    pub(crate) fn run(&self, keys: &[f32], g: usize, hyper: &[f32], out: &mut [f32]) -> Result<()> {
        let (c, o1, o2) = (self.c, self.o1, self.o2);
        let n = g * g;
        let k = hyper.len() / o2.max(1);
        if keys.len() != n * c || hyper.len() != k * o2 || out.len() != k * 16 * n {
            bail!(
                "upscaler: keys {} / hyper {} / out {} do not fit a {g}×{g} grid of width {c}",
                keys.len(),
                hyper.len(),
                out.len()
            );
        }
        SCRATCH.with(|s| -> Result<()> {
            let mut s = s.borrow_mut();
            let (y1, y2, m) = &mut *s;
            let side = 4 * g;
            // A block of pixels at a time: its three levels (≤ 64 KB,
            // 128 KB and 16·k floats per 64 pixels) stay in L2 from one
            // product to the next, where the whole-prompt levels (4 MB, 8 MB
            // for SAM) went out to memory between every pass. Rows of a
            // product do not depend on each other, so the values are the same.
            for p0 in (0..n).step_by(UPSCALE_PIXELS) {
                let b = UPSCALE_PIXELS.min(n - p0);
                y1.resize(4 * b * o1, 0.0);
                y2.resize(16 * b * o2, 0.0);
                m.resize(16 * b * k, 0.0);
                // Level 1: (b, C)·(C, 4·o1) = (4b, o1) sub-pixel rows.
                matmul(
                    y1,
                    4 * o1,
                    false,
                    MatRef::row_major(&keys[p0 * c..(p0 + b) * c], b, c),
                    MatRef::row_major(&self.w1, c, 4 * o1),
                    Threads::Single,
                )?;
                add_rows(y1, &self.b1);
                // LayerNorm2d over each pixel's o1 channels.
                self.norm.forward_in_place(y1)?;
                gelu_in_place(y1);
                // Level 2: (4b, o1)·(o1, 4·o2) = (16b, o2).
                matmul(
                    y2,
                    4 * o2,
                    false,
                    MatRef::row_major(y1, 4 * b, o1),
                    MatRef::row_major(&self.w2, o1, 4 * o2),
                    Threads::Single,
                )?;
                add_rows(y2, &self.b2);
                gelu_in_place(y2);
                // Masks: (16b, o2)·(o2, k).
                matmul(
                    m,
                    k,
                    false,
                    MatRef::row_major(y2, 16 * b, o2),
                    MatRef::row_major(hyper, k, o2).t(),
                    Threads::Single,
                )?;
                // Row ((q·4 + s1)·4 + s2) of block pixel q, image pixel
                // p = (i, j), is output pixel (4i + 2·dy1 + dy2,
                // 4j + 2·dx1 + dx2) with s = dy·2 + dx.
                for q in 0..b {
                    let (i, j) = ((p0 + q) / g, (p0 + q) % g);
                    for s1 in 0..4 {
                        for s2 in 0..4 {
                            let r = (q * 4 + s1) * 4 + s2;
                            let y = 4 * i + 2 * (s1 / 2) + s2 / 2;
                            let x = 4 * j + 2 * (s1 % 2) + s2 % 2;
                            for (kk, &v) in m[r * k..(r + 1) * k].iter().enumerate() {
                                out[kk * 16 * n + y * side + x] = v;
                            }
                        }
                    }
                }
            }
            Ok(())
        })
    }
}
