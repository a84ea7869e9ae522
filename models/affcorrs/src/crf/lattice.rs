//! The permutohedral lattice (Adams, Baek & Davis 2010) as densecrf's
//! `Permutohedral` class builds and applies it (`permutohedral.cpp`).
//!
//! `init`: each feature vector (already divided by its standard deviations) is
//! scaled by densecrf's `scale_factor[i] = (d+1)·√(2/3) / √((i+1)(i+2))`,
//! elevated onto the hyperplane Σx = 0 of R^{d+1}, rounded to the nearest
//! remainder-0 lattice point (ties to even, as the SSE path's
//! `_mm_cvtps_epi32` under round-to-nearest does), its simplex found by
//! ranking the residuals, and its d+1 enclosing vertices and barycentric
//! weights recorded. Vertices are numbered in order of first appearance, pixel
//! by pixel.
//!
//! `compute`: splat (each value times its barycentric weight onto its d+1
//! vertices), blur along each of the d+1 lattice directions in turn with
//! `v ← v + ½(v₋ + v₊)` (a missing neighbour counts as 0; directions 0..=d, or
//! d..=0 for `reverse`), slice (barycentric interpolation back, times
//! `α = 1/(1+2^-d)`). The result includes each pixel's own contribution.
//!
//! Bit-level choices reproduced from the reference as compiled on x86-64
//! (where `__SSE__` is always on and SSE4.1 is not assumed):
//! - the SSE `init` processes features in blocks of 4 and pads the last block
//!   with zero feature vectors, whose lattice vertices *are inserted* (they
//!   carry no value but relay the blur); we insert them too when N % 4 ≠ 0;
//! - splatting adds contributions in pixel order, starting from 0;
//! - slicing multiplies `(w·v)·α` for ≤ 2 values per pixel (`seqCompute`) and
//!   `(w·α)·v` for more (`sseCompute`).
//!
//! Keys are densecrf's `short` coordinates; features are limited to d ≤ 8
//! (the bilateral kernel has 5).
//!
//! Everything here is deterministic: the parallel loops compute each output
//! element independently, in the reference's order of summation.

use super::hash::{coord, pack, Key, LatticeHash, MAX_DIM};
use crate::error::{AffCorrsError, Result};
use rayon::prelude::*;

/// Points per parallel task in the splat/blur/slice loops.
const CHUNK: usize = 2048;

/// A permutohedral lattice built over N feature vectors of dimension d, able
/// to apply the (approximate) Gaussian filter
/// `out_i ≈ c · Σ_j exp(−½‖f_i − f_j‖²) · in_j` to any values.
#[derive(Debug, Clone)]
pub struct Permutohedral {
    n: usize,
    d: usize,
    /// Lattice points.
    m: usize,
    /// `(d+1)·n`: vertex index (into 0..m) of each pixel's simplex corner.
    offset: Vec<u32>,
    /// `(d+1)·n`: barycentric weight of each corner.
    barycentric: Vec<f32>,
    /// Splat as a gather: points' contributions in pixel order (CSR).
    splat_start: Vec<u32>,
    splat_pixel: Vec<u32>,
    splat_weight: Vec<f32>,
    /// `(d+1)·m·2`: blur neighbours along each direction, as index + 1 (0 = none).
    neighbors: Vec<u32>,
}

/// densecrf's per-pixel embedding: d+1 vertex keys (d coordinates each) and
/// barycentric weights.
fn embed(f: &[f32], scale: &[f32], canonical: &[i32], keys: &mut [Key], bary_out: &mut [f32]) {
    let d = f.len();
    let dp1 = (d + 1) as f32;
    let inv_dp1 = 1.0f32 / dp1;
    let mut elevated = [0.0f32; MAX_DIM + 1];
    let mut rem0 = [0.0f32; MAX_DIM + 1];
    let mut rank = [0i32; MAX_DIM + 1];
    let mut bary = [0.0f32; MAX_DIM + 2];
    // Elevate: y = E·f (p.5 of Adams et al.).
    let mut sm = 0.0f32;
    for j in (1..=d).rev() {
        let cf = f[j - 1] * scale[j - 1];
        elevated[j] = sm - (j as f32) * cf;
        sm += cf;
    }
    elevated[0] = sm;
    // Closest remainder-0 point by rounding each coordinate.
    let mut sum = 0i32;
    for i in 0..=d {
        let v = (inv_dp1 * elevated[i]).round_ties_even();
        rem0[i] = v * dp1;
        sum += v as i32;
    }
    // Rank of each coordinate's residual (which simplex we are in).

    for i in 0..d {
        let di = elevated[i] - rem0[i];
        for j in i + 1..=d {
            if di < elevated[j] - rem0[j] {
                rank[i] += 1;
            } else {
                rank[j] += 1;
            }
        }
    }
    // Bring the point back onto the plane when the rounded sum is not 0.
    let dp1i = (d + 1) as i32;
    for i in 0..=d {
        rank[i] += sum;
        if rank[i] < 0 {
            rank[i] += dp1i;
            rem0[i] += dp1;
        } else if rank[i] >= dp1i {
            rank[i] -= dp1i;
            rem0[i] -= dp1;
        }
    }
    // Barycentric coordinates (p.10).

    for i in 0..=d {
        let v = (elevated[i] - rem0[i]) * inv_dp1;
        let p = (d as i32 - rank[i]) as usize;
        bary[p] += v;
        bary[p + 1] -= v;
    }
    bary[0] += 1.0f32 + bary[d + 1];
    // The d+1 vertices (coordinates stored as `short`, as densecrf does).
    let mut key = [0i16; MAX_DIM];
    for r in 0..=d {
        for i in 0..d {
            key[i] = (rem0[i] as i32 + canonical[r * (d + 1) + rank[i] as usize]) as i16;
        }
        keys[r] = pack(&key[..d]);
        bary_out[r] = bary[r];
    }
}

impl Permutohedral {
    /// Builds the lattice over `features`, pixel-major (`n × d`, pixel i's
    /// features at `i*d..(i+1)*d`), each already divided by its standard
    /// deviation (densecrf's `init`).
    ///
    /// Errors on `d == 0` or `d > 8`, a length that is not a multiple of `d`, no points,
    /// non-finite features, or more than 2³¹ lattice corners.
    pub fn new(features: &[f32], d: usize) -> Result<Self> {
        if d == 0 || d > MAX_DIM || features.is_empty() || !features.len().is_multiple_of(d) {
            return Err(AffCorrsError::Input(format!(
                "permutohedral lattice: {} feature values is not a non-empty multiple of d = {d} (1 ≤ d ≤ {MAX_DIM})",
                features.len()
            )));
        }
        if let Some(p) = features.iter().position(|v| !v.is_finite()) {
            return Err(AffCorrsError::Input(format!(
                "permutohedral lattice: feature {} of point {} is {}",
                p % d,
                p / d,
                features[p]
            )));
        }
        let n = features.len() / d;
        if n.checked_add(4)
            .and_then(|v| v.checked_mul(d + 1))
            .is_none_or(|v| v >= i32::MAX as usize)
        {
            return Err(AffCorrsError::Input(format!(
                "permutohedral lattice: {n} points × {} corners is too many",
                d + 1
            )));
        }

        // Canonical simplex: canonical[i][j] = i for j ≤ d−i, else i − (d+1).
        let mut canonical = vec![0i32; (d + 1) * (d + 1)];
        for i in 0..=d {
            for j in 0..=d {
                canonical[i * (d + 1) + j] = if j <= d - i {
                    i as i32
                } else {
                    i as i32 - (d as i32 + 1)
                };
            }
        }
        // Expected standard deviation of the filter (p.6 of Adams et al.),
        // computed in double and stored in float, as densecrf does.
        let inv_std_dev = ((2.0f64 / 3.0).sqrt() * (d + 1) as f64) as f32;
        let scale: Vec<f32> = (0..d)
            .map(|i| (1.0 / (((i + 2) * (i + 1)) as f64).sqrt() * inv_std_dev as f64) as f32)
            .collect();

        // The SSE init's zero-padded tail of its last block of 4.
        let pad = if n.is_multiple_of(4) { 0 } else { 4 - n % 4 };
        let zeros = vec![0.0f32; d * pad];
        let all = n + pad;
        let kd = d + 1;
        let mut keys: Vec<Key> = vec![[0; MAX_DIM / 4]; all * kd];
        let mut barycentric = vec![0.0f32; all * (d + 1)];
        keys.par_chunks_mut(kd * CHUNK)
            .zip(barycentric.par_chunks_mut((d + 1) * CHUNK))
            .enumerate()
            .for_each(|(c, (kc, bc))| {
                for (t, (k, b)) in kc.chunks_mut(kd).zip(bc.chunks_mut(d + 1)).enumerate() {
                    let i = c * CHUNK + t;
                    let f = if i < n {
                        &features[i * d..(i + 1) * d]
                    } else {
                        &zeros[(i - n) * d..(i - n + 1) * d]
                    };
                    embed(f, &scale, &canonical, k, b);
                }
            });
        barycentric.truncate(n * (d + 1));

        // Number the vertices in order of first appearance.
        // Neighbouring pixels often share a simplex, so the previous pixel's
        // vertex with the same remainder is tried before the table.
        let mut table = LatticeHash::new(n / 2);
        let mut offset = vec![0u32; n * (d + 1)];
        for (i, key) in keys.iter().enumerate() {
            let id = match i.checked_sub(d + 1) {
                Some(prev) if keys[prev] == *key => offset
                    .get(prev)
                    .copied()
                    .unwrap_or_else(|| table.insert(key)),
                _ => table.insert(key),
            };
            if i < offset.len() {
                offset[i] = id;
            }
        }
        let m = table.len();

        // Splat as a gather (CSR, contributions in pixel order).
        let mut splat_start = vec![0u32; m + 1];
        for &o in &offset {
            splat_start[o as usize + 1] += 1;
        }
        for v in 0..m {
            splat_start[v + 1] += splat_start[v];
        }
        let mut fill: Vec<u32> = splat_start[..m].to_vec();
        let mut splat_pixel = vec![0u32; offset.len()];
        let mut splat_weight = vec![0.0f32; offset.len()];
        for (c, (&o, &w)) in offset.iter().zip(&barycentric).enumerate() {
            let slot = &mut fill[o as usize];
            splat_pixel[*slot as usize] = (c / (d + 1)) as u32;
            splat_weight[*slot as usize] = w;
            *slot += 1;
        }

        // Blur neighbours: along direction j, n1 = key − 1 (key_j + d) and
        // n2 = key + 1 (key_j − d) on the d stored coordinates.
        let mut neighbors = vec![0u32; (d + 1) * m * 2];
        neighbors
            .par_chunks_mut(2 * CHUNK)
            .enumerate()
            .for_each(|(c, out)| {
                let mut n1 = [0i16; MAX_DIM];
                let mut n2 = [0i16; MAX_DIM];
                for (t, pair) in out.chunks_mut(2).enumerate() {
                    let flat = c * CHUNK + t;
                    let (j, i) = (flat / m, flat % m);
                    let key = table.key(i);
                    for k in 0..d {
                        let v = coord(key, k);
                        n1[k] = v.wrapping_sub(1);
                        n2[k] = v.wrapping_add(1);
                    }
                    if j < d {
                        let v = coord(key, j);
                        n1[j] = v.wrapping_add(d as i16);
                        n2[j] = v.wrapping_sub(d as i16);
                    }
                    pair[0] = table.find(&pack(&n1[..d])).map_or(0, |e| e + 1);
                    pair[1] = table.find(&pack(&n2[..d])).map_or(0, |e| e + 1);
                }
            });

        Ok(Self {
            n,
            d,
            m,
            offset,
            barycentric,
            splat_start,
            splat_pixel,
            splat_weight,
            neighbors,
        })
    }

    /// Number of points (pixels) the lattice was built over.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the lattice has no points (never, once built).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Feature dimension d.
    pub fn dim(&self) -> usize {
        self.d
    }

    /// Number of lattice points (vertices that received a pixel, plus the
    /// zero-feature padding's).
    pub fn lattice_points(&self) -> usize {
        self.m
    }

    /// Filters `input` (pixel-major, `n × value_size`, pixel i's values at
    /// `i*value_size..`) into `out` (same layout): splat, blur along
    /// directions 0..=d (d..=0 when `reverse`), slice.
    pub fn compute(
        &self,
        input: &[f32],
        value_size: usize,
        reverse: bool,
        out: &mut [f32],
    ) -> Result<()> {
        let vs = value_size;
        if vs == 0 || input.len() != self.n * vs || out.len() != self.n * vs {
            return Err(AffCorrsError::Input(format!(
                "permutohedral filter: {} input / {} output values for {} points × {vs}",
                input.len(),
                out.len(),
                self.n
            )));
        }
        match vs {
            1 => self.compute_vs::<1>(input, reverse, out),
            2 => self.compute_vs::<2>(input, reverse, out),
            3 => self.compute_vs::<3>(input, reverse, out),
            4 => self.compute_vs::<4>(input, reverse, out),
            _ => self.compute_dyn(input, vs, reverse, out),
        }
        Ok(())
    }

    fn compute_vs<const VS: usize>(&self, input: &[f32], reverse: bool, out: &mut [f32]) {
        let mut values = vec![0.0f32; (self.m + 1) * VS];
        let mut scratch = vec![0.0f32; (self.m + 1) * VS];
        // Splat.
        values[VS..]
            .par_chunks_mut(VS * CHUNK)
            .enumerate()
            .for_each(|(c, vals)| {
                for (t, v) in vals.chunks_exact_mut(VS).enumerate() {
                    let p = c * CHUNK + t;
                    let (a, b) = (
                        self.splat_start[p] as usize,
                        self.splat_start[p + 1] as usize,
                    );
                    let mut acc = [0.0f32; VS];
                    for e in a..b {
                        let w = self.splat_weight[e];
                        let src = &input[self.splat_pixel[e] as usize * VS..][..VS];
                        for k in 0..VS {
                            acc[k] += w * src[k];
                        }
                    }
                    v.copy_from_slice(&acc);
                }
            });
        // Blur.
        for step in 0..=self.d {
            let j = if reverse { self.d - step } else { step };
            let nb = &self.neighbors[j * self.m * 2..(j + 1) * self.m * 2];
            let old = &values;
            scratch[VS..]
                .par_chunks_mut(VS * CHUNK)
                .enumerate()
                .for_each(|(c, new)| {
                    for (t, nv) in new.chunks_exact_mut(VS).enumerate() {
                        let i = c * CHUNK + t;
                        let (n1, n2) = (nb[2 * i] as usize, nb[2 * i + 1] as usize);
                        let o = &old[(i + 1) * VS..][..VS];
                        let a = &old[n1 * VS..][..VS];
                        let b = &old[n2 * VS..][..VS];
                        for k in 0..VS {
                            nv[k] = o[k] + 0.5 * (a[k] + b[k]);
                        }
                    }
                });
            std::mem::swap(&mut values, &mut scratch);
        }
        // Slice.
        let alpha = 1.0f32 / (1.0 + 2.0f32.powf(-(self.d as f32)));
        let d1 = self.d + 1;
        let seq = VS <= 2;
        out.par_chunks_mut(VS * CHUNK)
            .enumerate()
            .for_each(|(c, outs)| {
                for (t, o) in outs.chunks_exact_mut(VS).enumerate() {
                    let i = c * CHUNK + t;
                    let mut acc = [0.0f32; VS];
                    for j in 0..d1 {
                        let v = &values[(self.offset[i * d1 + j] as usize + 1) * VS..][..VS];
                        let w = self.barycentric[i * d1 + j];
                        if seq {
                            for k in 0..VS {
                                acc[k] += w * v[k] * alpha;
                            }
                        } else {
                            let wa = w * alpha;
                            for k in 0..VS {
                                acc[k] += wa * v[k];
                            }
                        }
                    }
                    o.copy_from_slice(&acc);
                }
            });
    }

    fn compute_dyn(&self, input: &[f32], vs: usize, reverse: bool, out: &mut [f32]) {
        let mut values = vec![0.0f32; (self.m + 1) * vs];
        let mut scratch = vec![0.0f32; (self.m + 1) * vs];
        values[vs..]
            .par_chunks_mut(vs * CHUNK)
            .enumerate()
            .for_each(|(c, vals)| {
                for (t, v) in vals.chunks_exact_mut(vs).enumerate() {
                    let p = c * CHUNK + t;
                    let (a, b) = (
                        self.splat_start[p] as usize,
                        self.splat_start[p + 1] as usize,
                    );
                    for e in a..b {
                        let w = self.splat_weight[e];
                        let src = &input[self.splat_pixel[e] as usize * vs..][..vs];
                        for (acc, s) in v.iter_mut().zip(src) {
                            *acc += w * s;
                        }
                    }
                }
            });
        for step in 0..=self.d {
            let j = if reverse { self.d - step } else { step };
            let nb = &self.neighbors[j * self.m * 2..(j + 1) * self.m * 2];
            let old = &values;
            scratch[vs..]
                .par_chunks_mut(vs * CHUNK)
                .enumerate()
                .for_each(|(c, new)| {
                    for (t, nv) in new.chunks_exact_mut(vs).enumerate() {
                        let i = c * CHUNK + t;
                        let (n1, n2) = (nb[2 * i] as usize, nb[2 * i + 1] as usize);
                        let o = &old[(i + 1) * vs..][..vs];
                        let a = &old[n1 * vs..][..vs];
                        let b = &old[n2 * vs..][..vs];
                        for k in 0..vs {
                            nv[k] = o[k] + 0.5 * (a[k] + b[k]);
                        }
                    }
                });
            std::mem::swap(&mut values, &mut scratch);
        }
        let alpha = 1.0f32 / (1.0 + 2.0f32.powf(-(self.d as f32)));
        let d1 = self.d + 1;
        out.par_chunks_mut(vs * CHUNK)
            .enumerate()
            .for_each(|(c, outs)| {
                for (t, o) in outs.chunks_exact_mut(vs).enumerate() {
                    let i = c * CHUNK + t;
                    o.fill(0.0);
                    for j in 0..d1 {
                        let v = &values[(self.offset[i * d1 + j] as usize + 1) * vs..][..vs];
                        let wa = self.barycentric[i * d1 + j] * alpha;
                        for (acc, x) in o.iter_mut().zip(v) {
                            *acc += wa * x;
                        }
                    }
                }
            });
    }
}
