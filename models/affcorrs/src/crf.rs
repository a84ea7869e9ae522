//! Dense CRF (Krähenbühl & Koltun 2011/2013) as pydensecrf computes it —
//! pydensecrf wraps Krähenbühl's densecrf C++ code, whose `DenseCRF`,
//! `DenseKernel`, `PottsCompatibility` and `Permutohedral` we follow.
//!
//! AffCorrs (`models/crf.py::CRF`) calls it as
//! ```text
//! d = DenseCRF2D(W, H, 2)
//! d.setUnaryEnergy(U)                       # (2, H·W) energies, not −log p
//! d.addPairwiseGaussian(sxy=(3,3), compat=40, DIAG_KERNEL, NORMALIZE_SYMMETRIC)
//! d.addPairwiseBilateral(sxy=5, srgb=13, rgbim, compat=25, DIAG_KERNEL, NORMALIZE_SYMMETRIC)
//! Q = d.inference(10)
//! ```
//! which [`DenseCrf2d::affcorrs`] reproduces.
//!
//! Mean field (`DenseCRF::inference`): `Q ← softmax(−U)`, then `n_iter` times
//! `Q ← softmax(−U − Σ_k compat_k(K̃_k Q))`, with `softmax` densecrf's
//! `expAndNormalize` (subtract the column max, exp, divide by the sum) and,
//! for Potts weight w, `compat(x) = −w·x`. The kernel `K̃` of a pairwise term
//! is the lattice filter with the normalization of [`Normalization`]; for
//! `NORMALIZE_SYMMETRIC`, `K̃ Q = n ⊙ K(n ⊙ Q)` with `n = 1/√(K·1 + 1e-20)`
//! ("filtering ones"). The filter includes each pixel's own term (densecrf
//! does not subtract it). The kernel type (`DIAG_KERNEL`, densecrf's default
//! and AffCorrs's choice) only matters for learning: its parameters start at
//! one, so the lattice is built on the features as given.
//!
//! [`DenseCrf2d::inference_exact`] is the same mean field with the Gaussian
//! kernels summed directly (O(N²)), a test oracle for small images: it uses
//! `K_ij = exp(−½‖f_i − f_j‖²)` (i = j included); under any of the
//! normalizations it supports the lattice's overall scale cancels.

mod exact;
mod hash;
pub mod lattice;

pub use exact::MAX_PIXELS as EXACT_MAX_PIXELS;
pub use lattice::Permutohedral;

use crate::error::{AffCorrsError, Result};
use rayon::prelude::*;

/// How a pairwise kernel is normalized (densecrf's `NormalizationType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Normalization {
    /// `NO_NORMALIZATION`: the raw lattice filter.
    None,
    /// `NORMALIZE_BEFORE`: `K(Q / K·1)`.
    Before,
    /// `NORMALIZE_AFTER`: `K(Q) / K·1` (the NIPS 2011 paper's).
    After,
    /// `NORMALIZE_SYMMETRIC`: `n ⊙ K(n ⊙ Q)`, `n = 1/√(K·1)` (ICML 2013;
    /// pydensecrf's default and AffCorrs's).
    Symmetric,
}

/// Label compatibility of a pairwise term.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Compatibility {
    /// Potts with weight w (pydensecrf's `compat=<number>`): message `−w·K̃Q`.
    Potts(f32),
}

/// One pairwise term: features, lattice, normalization vector, compatibility.
#[derive(Debug, Clone)]
struct Pairwise {
    /// Pixel-major `n × d`, already divided by the standard deviations.
    features: Vec<f32>,
    d: usize,
    lattice: Permutohedral,
    /// Per-pixel factor of the normalization (unused for `None`).
    norm: Vec<f32>,
    normalization: Normalization,
    compat: Compatibility,
}

/// A dense CRF over a `width × height` image with `n_labels` labels
/// (pydensecrf's `DenseCRF2D`). Pixels are numbered row-major
/// (`y·width + x`); unaries and marginals are label-major
/// (`label·N + pixel`), the layout of pydensecrf's `(M, N)` arrays.
#[derive(Debug, Clone)]
pub struct DenseCrf2d {
    width: usize,
    height: usize,
    n_labels: usize,
    /// `n_labels × N` energies; zeros until set (as densecrf).
    unary: Vec<f32>,
    pairwise: Vec<Pairwise>,
}

/// AffCorrs's CRF parameters (`models/crf.py::CRF`).
pub mod affcorrs_params {
    /// Gaussian (positional) kernel standard deviation, pixels.
    pub const GAUSSIAN_SXY: f32 = 3.0;
    /// Gaussian kernel Potts weight.
    pub const GAUSSIAN_COMPAT: f32 = 40.0;
    /// Bilateral kernel positional standard deviation, pixels.
    pub const BILATERAL_SXY: f32 = 5.0;
    /// Bilateral kernel colour standard deviation (each of R, G, B).
    pub const BILATERAL_SRGB: f32 = 13.0;
    /// Bilateral kernel Potts weight.
    pub const BILATERAL_COMPAT: f32 = 25.0;
    /// Mean-field iterations.
    pub const ITERATIONS: usize = 10;
}

impl DenseCrf2d {
    /// An empty CRF (no unary, no pairwise terms). Errors when a size is 0,
    /// `n_labels` is 0, or the pixel count overflows.
    pub fn new(width: usize, height: usize, n_labels: usize) -> Result<Self> {
        let n = width
            .checked_mul(height)
            .filter(|&n| n > 0 && n < (u32::MAX as usize) / 8)
            .ok_or_else(|| {
                AffCorrsError::Input(format!(
                    "dense CRF: image size {width}×{height} is empty or too large"
                ))
            })?;
        if n_labels == 0 {
            return Err(AffCorrsError::Input(
                "dense CRF: needs at least one label".into(),
            ));
        }
        Ok(Self {
            width,
            height,
            n_labels,
            unary: vec![0.0; n * n_labels],
            pairwise: Vec::new(),
        })
    }

    /// AffCorrs's CRF in one call: `unary` energies (`n_labels × H·W`), the
    /// RGB image (`H·W·3`, row-major), Gaussian sxy 3 weight 40, bilateral
    /// sxy 5 srgb 13 weight 25, both Potts and symmetric-normalized.
    /// Run [`Self::inference`] with [`affcorrs_params::ITERATIONS`].
    pub fn affcorrs(
        width: usize,
        height: usize,
        n_labels: usize,
        unary: &[f32],
        rgb: &[u8],
    ) -> Result<Self> {
        use affcorrs_params as p;
        let mut crf = Self::new(width, height, n_labels)?;
        crf.set_unary_energy(unary)?;
        crf.add_pairwise_gaussian(
            p::GAUSSIAN_SXY,
            p::GAUSSIAN_SXY,
            Compatibility::Potts(p::GAUSSIAN_COMPAT),
            Normalization::Symmetric,
        )?;
        crf.add_pairwise_bilateral(
            p::BILATERAL_SXY,
            p::BILATERAL_SXY,
            [p::BILATERAL_SRGB; 3],
            rgb,
            Compatibility::Potts(p::BILATERAL_COMPAT),
            Normalization::Symmetric,
        )?;
        Ok(crf)
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of labels.
    pub fn n_labels(&self) -> usize {
        self.n_labels
    }

    fn n(&self) -> usize {
        self.width * self.height
    }

    /// Sets the unary energies (`setUnaryEnergy`): `n_labels × N`,
    /// label-major, lower energy = more likely. Errors on a wrong length or a
    /// non-finite value.
    pub fn set_unary_energy(&mut self, unary: &[f32]) -> Result<()> {
        if unary.len() != self.unary.len() {
            return Err(AffCorrsError::Input(format!(
                "dense CRF: unary has {} values, expected {} labels × {} pixels",
                unary.len(),
                self.n_labels,
                self.n()
            )));
        }
        if let Some(p) = unary.iter().position(|v| !v.is_finite()) {
            return Err(AffCorrsError::Input(format!(
                "dense CRF: unary energy of label {} at pixel {} is {}",
                p / self.n(),
                p % self.n(),
                unary[p]
            )));
        }
        self.unary.copy_from_slice(unary);
        Ok(())
    }

    /// Adds a pairwise term on arbitrary features (`addPairwiseEnergy`):
    /// pixel-major `N × d` (pixel i's features at `i*d..`), already divided
    /// by their standard deviations.
    pub fn add_pairwise_energy(
        &mut self,
        features: Vec<f32>,
        d: usize,
        compat: Compatibility,
        normalization: Normalization,
    ) -> Result<()> {
        if d == 0 || features.len() != self.n() * d {
            return Err(AffCorrsError::Input(format!(
                "dense CRF: {} feature values for {} pixels × d = {d}",
                features.len(),
                self.n()
            )));
        }
        let Compatibility::Potts(w) = compat;
        if !w.is_finite() {
            return Err(AffCorrsError::Input(format!("dense CRF: Potts weight {w}")));
        }
        let lattice = Permutohedral::new(&features, d)?;
        let n = self.n();
        // Normalization by filtering ones (densecrf's initLattice).
        let mut norm = vec![0.0f32; n];
        lattice.compute(&vec![1.0f32; n], 1, false, &mut norm)?;
        match normalization {
            Normalization::None => {}
            Normalization::Symmetric => norm
                .iter_mut()
                .for_each(|v| *v = (1.0 / (*v as f64 + 1e-20).sqrt()) as f32),
            Normalization::Before | Normalization::After => norm
                .iter_mut()
                .for_each(|v| *v = (1.0 / (*v as f64 + 1e-20)) as f32),
        }
        self.pairwise.push(Pairwise {
            features,
            d,
            lattice,
            norm,
            normalization,
            compat,
        });
        Ok(())
    }

    /// Adds a Gaussian (smoothness) kernel on pixel positions
    /// (`addPairwiseGaussian`): features `(x/sx, y/sy)`.
    pub fn add_pairwise_gaussian(
        &mut self,
        sx: f32,
        sy: f32,
        compat: Compatibility,
        normalization: Normalization,
    ) -> Result<()> {
        check_std("Gaussian sxy", &[sx, sy])?;
        let (w, h) = (self.width, self.height);
        let mut f = Vec::with_capacity(w * h * 2);
        for y in 0..h {
            for x in 0..w {
                f.push(x as f32 / sx);
                f.push(y as f32 / sy);
            }
        }
        self.add_pairwise_energy(f, 2, compat, normalization)
    }

    /// Adds a bilateral (appearance) kernel (`addPairwiseBilateral`):
    /// features `(x/sx, y/sy, r/sr, g/sg, b/sb)` from an RGB image,
    /// row-major `H·W·3`.
    pub fn add_pairwise_bilateral(
        &mut self,
        sx: f32,
        sy: f32,
        srgb: [f32; 3],
        rgb: &[u8],
        compat: Compatibility,
        normalization: Normalization,
    ) -> Result<()> {
        check_std("bilateral sxy", &[sx, sy])?;
        check_std("bilateral srgb", &srgb)?;
        let (w, h) = (self.width, self.height);
        if rgb.len() != w * h * 3 {
            return Err(AffCorrsError::Input(format!(
                "dense CRF: bilateral image has {} bytes, expected {h}×{w}×3",
                rgb.len()
            )));
        }
        let mut f = Vec::with_capacity(w * h * 5);
        for y in 0..h {
            for x in 0..w {
                let px = &rgb[(y * w + x) * 3..][..3];
                f.extend_from_slice(&[
                    x as f32 / sx,
                    y as f32 / sy,
                    px[0] as f32 / srgb[0],
                    px[1] as f32 / srgb[1],
                    px[2] as f32 / srgb[2],
                ]);
            }
        }
        self.add_pairwise_energy(f, 5, compat, normalization)
    }

    /// Mean-field inference (`inference(n_iter)`): the marginals Q,
    /// `n_labels × N` label-major, each pixel's column summing to 1.
    pub fn inference(&self, n_iter: usize) -> Result<Vec<f32>> {
        let (n, m) = (self.n(), self.n_labels);
        // Pixel-major working copies (densecrf's column-major M × N).
        let neg_unary = self.pixel_major_neg_unary();
        let mut q = vec![0.0f32; n * m];
        exp_and_normalize(&neg_unary, m, &mut q);
        let mut tmp = vec![0.0f32; n * m];
        let mut scaled = vec![0.0f32; n * m];
        let mut filtered = vec![0.0f32; n * m];
        for _ in 0..n_iter {
            tmp.copy_from_slice(&neg_unary);
            for pw in &self.pairwise {
                let pre = matches!(
                    pw.normalization,
                    Normalization::Symmetric | Normalization::Before
                );
                let post = matches!(
                    pw.normalization,
                    Normalization::Symmetric | Normalization::After
                );
                let input = if pre {
                    scale_rows(&q, &pw.norm, m, &mut scaled);
                    &scaled
                } else {
                    &q
                };
                pw.lattice.compute(input, m, false, &mut filtered)?;
                let Compatibility::Potts(w) = pw.compat;
                let neg_w = -w;
                let norm = &pw.norm;
                tmp.par_chunks_mut(m * 4096)
                    .zip(filtered.par_chunks(m * 4096))
                    .enumerate()
                    .for_each(|(c, (t, f))| {
                        for (i, (tp, fp)) in
                            t.chunks_exact_mut(m).zip(f.chunks_exact(m)).enumerate()
                        {
                            let s = norm[c * 4096 + i];
                            for (tv, &fv) in tp.iter_mut().zip(fp) {
                                let fv = if post { fv * s } else { fv };
                                *tv -= neg_w * fv;
                            }
                        }
                    });
            }
            exp_and_normalize(&tmp, m, &mut q);
        }
        Ok(to_label_major(&q, m))
    }

    /// The same mean field with each kernel summed exactly,
    /// `K_ij = exp(−½‖f_i − f_j‖²)`, in f64 (O(N²) time, 4·N² bytes per
    /// kernel): a test oracle. Errors above [`EXACT_MAX_PIXELS`] pixels or
    /// for [`Normalization::None`] (whose scale is the lattice's own).
    pub fn inference_exact(&self, n_iter: usize) -> Result<Vec<f32>> {
        exact::inference(self, n_iter)
    }

    /// `−U`, pixel-major.
    fn pixel_major_neg_unary(&self) -> Vec<f32> {
        let (n, m) = (self.n(), self.n_labels);
        let mut out = vec![0.0f32; n * m];
        for l in 0..m {
            for (i, &u) in self.unary[l * n..(l + 1) * n].iter().enumerate() {
                out[i * m + l] = -u;
            }
        }
        out
    }
}

/// Most likely label of each pixel from label-major marginals
/// (`n_labels × N`); ties go to the lower label (Eigen's `maxCoeff`).
pub fn argmax_labels(q: &[f32], n_labels: usize) -> Vec<u32> {
    if n_labels == 0 {
        return Vec::new();
    }
    let n = q.len() / n_labels;
    (0..n)
        .map(|i| {
            let mut best = 0;
            for l in 1..n_labels {
                if q[l * n + i] > q[best * n + i] {
                    best = l;
                }
            }
            best as u32
        })
        .collect()
}

fn check_std(what: &str, s: &[f32]) -> Result<()> {
    if s.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(())
    } else {
        Err(AffCorrsError::Input(format!(
            "dense CRF: {what} must be positive and finite, got {s:?}"
        )))
    }
}

/// densecrf's `expAndNormalize` per pixel: subtract the max, exp, divide by the sum.
fn exp_and_normalize(input: &[f32], m: usize, out: &mut [f32]) {
    out.par_chunks_mut(m * 4096)
        .zip(input.par_chunks(m * 4096))
        .for_each(|(o, x)| {
            for (op, xp) in o.chunks_exact_mut(m).zip(x.chunks_exact(m)) {
                let mx = xp.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0f32;
                for (ov, &xv) in op.iter_mut().zip(xp) {
                    *ov = (xv - mx).exp();
                    sum += *ov;
                }
                for ov in op.iter_mut() {
                    *ov /= sum;
                }
            }
        });
}

/// `out[i·m + l] = q[i·m + l] · s[i]`.
fn scale_rows(q: &[f32], s: &[f32], m: usize, out: &mut [f32]) {
    out.par_chunks_mut(m * 4096)
        .zip(q.par_chunks(m * 4096))
        .enumerate()
        .for_each(|(c, (o, x))| {
            for (i, (op, xp)) in o.chunks_exact_mut(m).zip(x.chunks_exact(m)).enumerate() {
                let f = s[c * 4096 + i];
                for (ov, &xv) in op.iter_mut().zip(xp) {
                    *ov = xv * f;
                }
            }
        });
}

fn to_label_major(q: &[f32], m: usize) -> Vec<f32> {
    let n = q.len() / m;
    let mut out = vec![0.0f32; q.len()];
    for (i, col) in q.chunks_exact(m).enumerate() {
        for (l, &v) in col.iter().enumerate() {
            out[l * n + i] = v;
        }
    }
    out
}
