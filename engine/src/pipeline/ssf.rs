//! Size-subset filtering (SSF, paper Algorithm 1) with the reason for every drop.
//!
//! Stage 1 keeps segments with `min_area < area < max_area` (strict). Stage 2
//! walks the survivors in order and drops survivor `i` when some *later*
//! survivor `j` (dropped or not in stage 2) has `|S_i ∧ S_j| / |S_i| > τ`;
//! the first such `j` is recorded.

use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::error::Result;
use crate::types::{DropReason, SsfDecision};

/// SSF thresholds (paper defaults: 400, 50 000, 0.75).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SsfConfig {
    /// Exclusive lower area bound (pixels).
    pub min_area: u64,
    /// Exclusive upper area bound (pixels).
    pub max_area: u64,
    /// Subset-ratio threshold τ.
    pub tau: f64,
}

impl Default for SsfConfig {
    fn default() -> Self {
        SsfConfig {
            min_area: 400,
            max_area: 50_000,
            tau: 0.75,
        }
    }
}

/// Runs SSF on `masks`; returns one decision per mask, in input order.
///
/// The kept set comes from `tog_kernels::pairwise::size_subset_filter`
/// (box-pruned, parallel); the recorded reason of a subset drop is the
/// first later survivor that exceeds τ. Fails only when the masks differ in size.
pub fn size_subset_filter(masks: &[BitMask], cfg: &SsfConfig) -> Result<Vec<SsfDecision>> {
    let kept =
        tog_kernels::pairwise::size_subset_filter(masks, cfg.min_area, cfg.max_area, cfg.tau)?;
    let mut is_kept = vec![false; masks.len()];
    for &i in &kept {
        is_kept[i] = true;
    }
    let size_ok = |m: &BitMask| cfg.min_area < m.area() && m.area() < cfg.max_area;
    let survivors: Vec<usize> = (0..masks.len()).filter(|&i| size_ok(&masks[i])).collect();
    let mut decisions: Vec<SsfDecision> = (0..masks.len())
        .map(|index| SsfDecision {
            index,
            dropped: None,
        })
        .collect();
    for (i, d) in decisions.iter_mut().enumerate() {
        if !size_ok(&masks[i]) {
            d.dropped = Some(DropReason::Size {
                area: masks[i].area(),
            });
        }
    }
    for (k, &i) in survivors.iter().enumerate() {
        if is_kept[i] {
            continue;
        }
        let si = &masks[i];
        for &j in &survivors[k + 1..] {
            // survivors have area > min_area >= 0, so the division is safe.
            let ratio = si.intersection(&masks[j])? as f64 / si.area() as f64;
            if ratio > cfg.tau {
                decisions[i].dropped = Some(DropReason::Subset { of: j, ratio });
                break;
            }
        }
    }
    Ok(decisions)
}

/// Indices of the kept masks, in order.
pub fn kept_indices(decisions: &[SsfDecision]) -> Vec<usize> {
    decisions
        .iter()
        .filter(|d| d.dropped.is_none())
        .map(|d| d.index)
        .collect()
}
