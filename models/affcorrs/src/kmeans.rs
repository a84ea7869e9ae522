//! Cosine k-means as AffCorrs runs it (`fast_pytorch_kmeans.KMeans(mode='cosine',
//! max_iter=300)`, tolerance 1e-4), then the centroids L2-normalized.
//!
//! Each iteration assigns every row to the centroid of highest cosine
//! similarity (both sides L2-normalized; a zero centroid has similarity 0;
//! ties go to the lowest index), replaces each centroid by the plain mean of
//! its rows (an empty cluster becomes the zero vector: the reference's
//! `nan_to_num` of 0/0), and stops after the iteration whose centroid change
//! `Σ‖c_new − c_old‖²` is ≤ the tolerance, or after `max_iter` iterations.
//!
//! Initialisation: the reference draws `k` rows with replacement from torch's
//! global RNG, which cannot be reproduced outside torch. Here either the
//! caller gives the initial centroids (for parity with a reference run), or
//! `k` *distinct* rows are drawn by a seeded SplitMix64 partial Fisher–Yates
//! shuffle (deterministic for a seed; distinct rows avoid the duplicate
//! centroids — hence empty clusters — that drawing with replacement can
//! give). With fewer rows than clusters, every row is a centroid and the rest
//! start (and stay) empty.

use rayon::prelude::*;
use tog_nn::gemm::{matmul, MatRef, Threads};

use crate::error::{AffCorrsError, Result};

/// k-means settings (the reference's by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KMeansConfig {
    /// Number of clusters.
    pub k: usize,
    /// Iteration limit (AffCorrs: 300).
    pub max_iter: usize,
    /// Stop when the squared centroid change is at most this (fast_pytorch_kmeans: 1e-4).
    pub tol: f64,
    /// Seed of the initial draw (ignored when initial centroids are given).
    pub seed: u64,
}

impl KMeansConfig {
    /// `k` clusters with AffCorrs' settings and seed 0.
    pub fn new(k: usize) -> Self {
        Self {
            k,
            max_iter: 300,
            tol: 1e-4,
            seed: 0,
        }
    }
}

/// The result of [`cosine_kmeans`].
#[derive(Debug, Clone, PartialEq)]
pub struct KMeans {
    /// `k × dim` centroids, L2-normalized (zero rows for empty clusters).
    pub centroids: Vec<f32>,
    /// Feature width.
    pub dim: usize,
    /// The cluster of each row under the final (unnormalized-equivalent) centroids.
    pub labels: Vec<usize>,
    /// Iterations run.
    pub iterations: usize,
    /// Clusters that ended empty.
    pub empty_clusters: usize,
}

fn normalize_rows(x: &mut [f32], dim: usize) {
    for r in x.chunks_exact_mut(dim.max(1)) {
        let n = r
            .iter()
            .map(|v| f64::from(*v) * f64::from(*v))
            .sum::<f64>()
            .sqrt();
        let d = n.max(1e-12) as f32;
        for v in r {
            *v /= d;
        }
    }
}

/// The index of the most similar (cosine) normalized centroid for each
/// normalized row (first index on ties): similarities as one matrix product
/// per block of rows, `rows · centroidsᵀ`.
pub fn assign(rows: &[f32], centroids: &[f32], dim: usize) -> Result<Vec<usize>> {
    const BLOCK: usize = 256;
    let dim = dim.max(1);
    let k = centroids.len() / dim;
    if k == 0 {
        return Ok(vec![0; rows.len() / dim]);
    }
    let ct = MatRef::row_major(centroids, k, dim).t();
    let blocks: Vec<Result<Vec<usize>>> = rows
        .par_chunks(BLOCK * dim)
        .map(|block| {
            let n = block.len() / dim;
            let mut sims = vec![0.0f32; n * k];
            matmul(
                &mut sims,
                k,
                false,
                MatRef::row_major(block, n, dim),
                ct,
                Threads::Single,
            )?;
            Ok(sims
                .chunks_exact(k)
                .map(|row| {
                    let mut best = (0usize, f32::NEG_INFINITY);
                    for (c, &v) in row.iter().enumerate() {
                        if v > best.1 {
                            best = (c, v);
                        }
                    }
                    best.0
                })
                .collect())
        })
        .collect();
    let mut out = Vec::with_capacity(rows.len() / dim);
    for b in blocks {
        out.extend(b?);
    }
    Ok(out)
}

/// SplitMix64 step (seeded, platform-independent).
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `k` distinct row indices of `0..n` (all of them when `n ≤ k`), seeded.
pub fn seeded_rows(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut s = seed;
    let take = k.min(n);
    for i in 0..take {
        let j = i + (splitmix(&mut s) % (n - i) as u64) as usize;
        idx.swap(i, j);
    }
    idx.truncate(take);
    idx
}

/// Clusters `rows` (`n × dim`, row-major; L2-normalized inside) into `cfg.k`
/// cosine clusters, from `init` (`k × dim`) when given.
pub fn cosine_kmeans(
    rows: &[f32],
    dim: usize,
    cfg: &KMeansConfig,
    init: Option<&[f32]>,
) -> Result<KMeans> {
    if dim == 0 || !rows.len().is_multiple_of(dim) {
        return Err(AffCorrsError::Input(format!(
            "k-means: {} values are not rows of {dim}",
            rows.len()
        )));
    }
    if cfg.k == 0 {
        return Err(AffCorrsError::Input(
            "k-means needs at least one cluster".into(),
        ));
    }
    let n = rows.len() / dim;
    let k = cfg.k;
    let mut x = rows.to_vec();
    normalize_rows(&mut x, dim);
    let mut c = match init {
        Some(c0) => {
            if c0.len() != k * dim {
                return Err(AffCorrsError::Input(format!(
                    "k-means: initial centroids have {} values, expected {k} x {dim}",
                    c0.len()
                )));
            }
            c0.to_vec()
        }
        None => {
            let mut c0 = vec![0.0f32; k * dim];
            for (i, r) in seeded_rows(n, k, cfg.seed).into_iter().enumerate() {
                c0[i * dim..(i + 1) * dim].copy_from_slice(&x[r * dim..(r + 1) * dim]);
            }
            c0
        }
    };
    let mut iterations = 0;
    let mut counts = vec![0usize; k];
    for _ in 0..cfg.max_iter {
        iterations += 1;
        let mut cn = c.clone();
        normalize_rows(&mut cn, dim);
        let labels = assign(&x, &cn, dim)?;
        let mut sums = vec![0.0f32; k * dim];
        counts.iter_mut().for_each(|v| *v = 0);
        for (r, &l) in labels.iter().enumerate() {
            counts[l] += 1;
            for (s, v) in sums[l * dim..(l + 1) * dim]
                .iter_mut()
                .zip(&x[r * dim..(r + 1) * dim])
            {
                *s += v;
            }
        }
        let mut change = 0.0f64;
        let mut next = vec![0.0f32; k * dim];
        for j in 0..k {
            for d in 0..dim {
                let v = if counts[j] > 0 {
                    sums[j * dim + d] / counts[j] as f32
                } else {
                    0.0
                };
                let delta = f64::from(v) - f64::from(c[j * dim + d]);
                change += delta * delta;
                next[j * dim + d] = v;
            }
        }
        c = next;
        if change <= cfg.tol {
            break;
        }
    }
    normalize_rows(&mut c, dim);
    let labels = assign(&x, &c, dim)?;
    let empty_clusters = c
        .chunks_exact(dim)
        .filter(|r| r.iter().all(|v| *v == 0.0))
        .count();
    Ok(KMeans {
        centroids: c,
        dim,
        labels,
        iterations,
        empty_clusters,
    })
}
