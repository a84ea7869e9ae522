//! AffCorrs' soft part correspondence (`AffCorrs_V1.generate_source_clusters`,
//! `generate_target_clusters`, `find_part_correspondences`), on descriptors
//! already extracted.
//!
//! - Each source part: cosine k-means of the part's patch descriptors into
//!   `n_kq` clusters (`K_q`).
//! - Target: `n_kt` clusters of the foreground patches (`K_t`) and `n_kt_bg`
//!   of every `bg_sample_interval`-th background patch; each target patch is
//!   mapped to its most similar foreground centroid, or to "background" when
//!   the best background similarity beats them all.
//! - `P_ts = softmax_src(cos(K_t, S) / temp_ts)` over source patches;
//!   per part `P_qt = softmax_Kt(cos(K_q, K_t) / temp_qt)`,
//!   `S_fg[j] = Σ_r P_qt[r, j] · Σ_{p ∈ part} P_ts[j, p]`.
//! - The part's score map gives each target patch `S_fg` of its cluster (0
//!   for background); the "not part" map is the constant `0.5 · n_kq / n_kt`
//!   (0.0625). The two maps are the CRF's unary energies (label 0 = score,
//!   label 1 = constant), and label 1 wins where the score is high: the part.
//!
//! Cosine similarity is `pytorch_metric_learning`'s `CosineSimilarity`: both
//! sides L2-normalized (eps 1e-12), so a zero (empty-cluster) centroid has
//! similarity 0 with everything.

use tog_nn::gemm::{matmul, MatRef, Threads};

use crate::error::{AffCorrsError, Result};
use crate::kmeans::{cosine_kmeans, KMeans, KMeansConfig};

/// The reference's parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatchConfig {
    /// Clusters per source part (`N_Kq`, 10).
    pub n_kq: usize,
    /// Target foreground clusters (`N_Kt`, 80).
    pub n_kt: usize,
    /// Target background clusters (`N_Kt_bg`, 80).
    pub n_kt_bg: usize,
    /// Every how many background patches one is clustered (8).
    pub bg_sample_interval: usize,
    /// Target-to-source temperature (0.02).
    pub temp_ts: f32,
    /// Query-to-target temperature (0.2).
    pub temp_qt: f32,
    /// Seed of the k-means initialisations (the part index, 1 and 2 are added to it).
    pub seed: u64,
    /// Start every k-means from its first `k` rows instead of a seeded draw
    /// (for parity with a reference run started the same way).
    pub first_rows_init: bool,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self {
            n_kq: 10,
            n_kt: 80,
            n_kt_bg: 80,
            bg_sample_interval: 8,
            temp_ts: 0.02,
            temp_qt: 0.2,
            seed: 0,
            first_rows_init: false,
        }
    }
}

/// Descriptors of one image on its patch grid.
#[derive(Debug, Clone, Copy)]
pub struct GridDescriptors<'a> {
    /// `rows · cols × dim`, row-major over the grid.
    pub data: &'a [f32],
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
    /// Channels.
    pub dim: usize,
}

impl GridDescriptors<'_> {
    fn check(&self, what: &str) -> Result<()> {
        if self.dim == 0 || self.data.len() != self.rows * self.cols * self.dim {
            return Err(AffCorrsError::Input(format!(
                "{what} descriptors: {} values for a {}x{} grid of {}",
                self.data.len(),
                self.rows,
                self.cols,
                self.dim
            )));
        }
        Ok(())
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    fn select(&self, keep: impl Fn(usize) -> bool) -> Vec<f32> {
        (0..self.rows * self.cols)
            .filter(|i| keep(*i))
            .flat_map(|i| self.row(i).iter().copied())
            .collect()
    }
}

/// The unary maps of one part on the target grid, and what happened on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct PartScores {
    /// Per target patch: `S_fg` of its cluster (0 for background patches).
    pub score: Vec<f32>,
    /// The constant "not part" energy (`0.5 · n_kq / n_kt`).
    pub not_part: f32,
    /// Non-fatal findings (an empty part, too few patches for the clusters, …).
    pub diagnostics: Vec<String>,
}

/// The target's clusters, shared by every part.
#[derive(Debug, Clone)]
pub struct TargetClusters {
    /// Foreground centroids `n_kt × dim`, L2-normalized.
    pub foreground: KMeans,
    /// Background centroids.
    pub background: KMeans,
    /// Per target patch: its foreground cluster, or `n_kt` for background.
    pub assignment: Vec<usize>,
    /// Findings.
    pub diagnostics: Vec<String>,
}

fn normalized(v: &[f32]) -> Vec<f32> {
    let n = v
        .iter()
        .map(|x| f64::from(*x) * f64::from(*x))
        .sum::<f64>()
        .sqrt();
    let d = n.max(1e-12) as f32;
    v.iter().map(|x| x / d).collect()
}

/// `a · bᵀ` for row-major `a` (`n_a × dim`) and `b` (`n_b × dim`): the cosine
/// similarities of already normalized rows, `n_a × n_b`.
fn cosine_rows(a: &[f32], b: &[f32], dim: usize) -> Result<Vec<f32>> {
    let (na, nb) = (a.len() / dim, b.len() / dim);
    let mut out = vec![0.0f32; na * nb];
    if na > 0 && nb > 0 {
        matmul(
            &mut out,
            nb,
            false,
            MatRef::row_major(a, na, dim),
            MatRef::row_major(b, nb, dim).t(),
            Threads::Pool,
        )?;
    }
    Ok(out)
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn kmeans_or_empty(
    rows: &[f32],
    dim: usize,
    k: usize,
    seed: u64,
    first_rows: bool,
    what: &str,
    diags: &mut Vec<String>,
) -> Result<KMeans> {
    let n = rows.len() / dim;
    if n < k {
        diags.push(format!(
            "{what}: {n} patches for {k} clusters; {} clusters stay empty",
            k - n
        ));
    }
    if n == 0 {
        return Ok(KMeans {
            centroids: vec![0.0; k * dim],
            dim,
            labels: Vec::new(),
            iterations: 0,
            empty_clusters: k,
        });
    }
    let cfg = KMeansConfig {
        seed,
        ..KMeansConfig::new(k)
    };
    if first_rows && n >= k {
        let init: Vec<f32> = rows[..k * dim]
            .chunks_exact(dim)
            .flat_map(normalized)
            .collect();
        return cosine_kmeans(rows, dim, &cfg, Some(&init));
    }
    cosine_kmeans(rows, dim, &cfg, None)
}

/// Clusters the target (`foreground[i]`: patch `i` is foreground).
pub fn target_clusters(
    target: &GridDescriptors<'_>,
    foreground: &[bool],
    cfg: &MatchConfig,
) -> Result<TargetClusters> {
    target.check("target")?;
    if foreground.len() != target.rows * target.cols {
        return Err(AffCorrsError::Input(format!(
            "target foreground has {} cells, the grid {}",
            foreground.len(),
            target.rows * target.cols
        )));
    }
    let mut diagnostics = Vec::new();
    let fg = target.select(|i| foreground[i]);
    let bg_idx: Vec<usize> = (0..foreground.len()).filter(|i| !foreground[*i]).collect();
    let bg: Vec<f32> = bg_idx
        .iter()
        .step_by(cfg.bg_sample_interval.max(1))
        .flat_map(|i| target.row(*i).iter().copied())
        .collect();
    let dim = target.dim;
    let foreground_km = kmeans_or_empty(
        &fg,
        dim,
        cfg.n_kt,
        cfg.seed.wrapping_add(1),
        cfg.first_rows_init,
        "target foreground",
        &mut diagnostics,
    )?;
    let background_km = kmeans_or_empty(
        &bg,
        dim,
        cfg.n_kt_bg,
        cfg.seed.wrapping_add(2),
        cfg.first_rows_init,
        "target background",
        &mut diagnostics,
    )?;
    let n = foreground.len();
    let t_norm: Vec<f32> = (0..n).flat_map(|i| normalized(target.row(i))).collect();
    let fg_sims = cosine_rows(&t_norm, &foreground_km.centroids, dim)?;
    let bg_sims = cosine_rows(&t_norm, &background_km.centroids, dim)?;
    let (kf, kb) = (cfg.n_kt, background_km.centroids.len() / dim);
    let assignment = (0..n)
        .map(|i| {
            let mut best = (0usize, f32::NEG_INFINITY);
            for (j, &s) in fg_sims[i * kf..(i + 1) * kf].iter().enumerate() {
                if s > best.1 {
                    best = (j, s);
                }
            }
            let bg_best = bg_sims[i * kb..(i + 1) * kb]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max);
            // torch's argmax over [fg…, bg] takes the first maximum: background only when strictly better.
            if bg_best > best.1 {
                cfg.n_kt
            } else {
                best.0
            }
        })
        .collect();
    Ok(TargetClusters {
        foreground: foreground_km,
        background: background_km,
        assignment,
        diagnostics,
    })
}

fn softmax_in_place(v: &mut [f32], temp: f32) {
    let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut s = 0.0f64;
    for x in v.iter_mut() {
        *x = ((*x - m) / temp).exp();
        s += f64::from(*x);
    }
    for x in v.iter_mut() {
        *x = (f64::from(*x) / s) as f32;
    }
}

/// The unary maps of each source part (`parts[k][i]`: source patch `i` is in part `k`).
pub fn part_scores(
    source: &GridDescriptors<'_>,
    parts: &[Vec<bool>],
    target: &TargetClusters,
    cfg: &MatchConfig,
) -> Result<Vec<PartScores>> {
    source.check("source")?;
    let dim = source.dim;
    if target.foreground.dim != dim {
        return Err(AffCorrsError::Input(format!(
            "source descriptors have {dim} channels, the target's {}",
            target.foreground.dim
        )));
    }
    let n_src = source.rows * source.cols;
    let src_norm: Vec<f32> = (0..n_src).flat_map(|i| normalized(source.row(i))).collect();
    // P_ts: one row per target cluster, softmax over source patches.
    let kt: Vec<&[f32]> = target.foreground.centroids.chunks_exact(dim).collect();
    let sims = cosine_rows(&target.foreground.centroids, &src_norm, dim)?;
    let p_ts: Vec<Vec<f32>> = sims
        .chunks_exact(n_src.max(1))
        .map(|r| {
            let mut row = r.to_vec();
            softmax_in_place(&mut row, cfg.temp_ts);
            row
        })
        .collect();
    let not_part = 0.5 * cfg.n_kq as f32 / cfg.n_kt as f32;
    let mut out = Vec::with_capacity(parts.len());
    for (k, part) in parts.iter().enumerate() {
        if part.len() != n_src {
            return Err(AffCorrsError::Input(format!(
                "part {k} has {} cells, the source grid {n_src}",
                part.len()
            )));
        }
        let mut diagnostics = Vec::new();
        let rows = source.select(|i| part[i]);
        if rows.is_empty() {
            diagnostics.push(format!(
                "part {k} covers no source patch after resizing: its region is empty"
            ));
            out.push(PartScores {
                score: vec![0.0; target.assignment.len()],
                not_part,
                diagnostics,
            });
            continue;
        }
        let kq = kmeans_or_empty(
            &rows,
            dim,
            cfg.n_kq,
            cfg.seed.wrapping_add(10 + k as u64),
            cfg.first_rows_init,
            &format!("part {k}"),
            &mut diagnostics,
        )?;
        // Σ_r P_qt[r, j]: softmax over target clusters per query centroid, summed over queries.
        let mut qt_sum = vec![0.0f32; kt.len()];
        for q in kq.centroids.chunks_exact(dim) {
            let mut row: Vec<f32> = kt.iter().map(|c| dot(q, c)).collect();
            softmax_in_place(&mut row, cfg.temp_qt);
            for (s, v) in qt_sum.iter_mut().zip(&row) {
                *s += v;
            }
        }
        let s_fg: Vec<f32> = p_ts
            .iter()
            .zip(&qt_sum)
            .map(|(row, q)| {
                q * row
                    .iter()
                    .zip(part)
                    .filter(|(_, m)| **m)
                    .map(|(v, _)| *v)
                    .sum::<f32>()
            })
            .collect();
        let score = target
            .assignment
            .iter()
            .map(|&c| s_fg.get(c).copied().unwrap_or(0.0))
            .collect();
        out.push(PartScores {
            score,
            not_part,
            diagnostics,
        });
    }
    Ok(out)
}
