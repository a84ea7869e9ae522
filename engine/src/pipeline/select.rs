//! Grasp filtering by the task region and selection of the best candidate.
//!
//! A candidate is *in* a region when the pixel holding its centre —
//! `(floor(cx), floor(cy))` — is set; a centre outside the image (or not
//! finite) is outside every region. The best candidate is the one with the
//! highest score; ties go to the earlier candidate; NaN scores never win.

use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::types::{Diagnostic, DiagnosticCode, Grasp, Selection};

/// What to do when no candidate lies in the task region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FallbackPolicy {
    /// No grasp (the paper's behaviour).
    Strict,
    /// Best candidate on the chosen object's mask; else none.
    ObjectMask,
    /// Best candidate on the object mask; else the best candidate anywhere.
    AnyCandidate,
}

/// Indices of the candidates whose centre pixel is set in `region`.
pub fn in_region(candidates: &[Grasp], region: &BitMask) -> Vec<usize> {
    let (w, h) = region.dims();
    candidates
        .iter()
        .enumerate()
        .filter(|(_, g)| g.centre_pixel(w, h).is_some_and(|(x, y)| region.get(x, y)))
        .map(|(i, _)| i)
        .collect()
}

/// The highest-scoring of `indices` (first on ties, NaN never chosen).
pub fn best(candidates: &[Grasp], indices: &[usize]) -> Option<usize> {
    let mut out: Option<usize> = None;
    for &i in indices {
        let s = candidates[i].score;
        if s.is_nan() {
            continue;
        }
        if out.is_none_or(|b| s > candidates[b].score) {
            out = Some(i);
        }
    }
    out
}

/// Result of [`select`].
#[derive(Debug, Clone, PartialEq)]
pub struct Selected {
    /// Candidates inside the task region.
    pub in_region: Vec<usize>,
    /// The chosen candidate and how it was chosen.
    pub chosen: Option<(usize, Selection)>,
}

/// Filters `candidates` by `region` and picks the best, applying `policy`
/// when the region holds none; every fallback is recorded in `diagnostics`.
pub fn select(
    candidates: &[Grasp],
    region: &BitMask,
    object: &BitMask,
    policy: FallbackPolicy,
    diagnostics: &mut Vec<Diagnostic>,
) -> Selected {
    let inside = in_region(candidates, region);
    if let Some(i) = best(candidates, &inside) {
        return Selected {
            in_region: inside,
            chosen: Some((i, Selection::TaskRegion)),
        };
    }
    if !candidates.is_empty() {
        diagnostics.push(Diagnostic::new(
            DiagnosticCode::NoCandidateInRegion,
            format!(
                "none of {} candidate(s) has its centre in the task region",
                candidates.len()
            ),
        ));
    }
    let mut chosen = None;
    if policy != FallbackPolicy::Strict {
        let on_object = in_region(candidates, object);
        if let Some(i) = best(candidates, &on_object) {
            diagnostics.push(Diagnostic::new(
                DiagnosticCode::Fallback,
                "fell back to the best candidate on the chosen object's mask",
            ));
            chosen = Some((i, Selection::ObjectMask));
        }
    }
    if chosen.is_none() && policy == FallbackPolicy::AnyCandidate {
        let all: Vec<usize> = (0..candidates.len()).collect();
        if let Some(i) = best(candidates, &all) {
            diagnostics.push(Diagnostic::new(
                DiagnosticCode::Fallback,
                "fell back to the best candidate anywhere in the scene",
            ));
            chosen = Some((i, Selection::AnyCandidate));
        }
    }
    Selected {
        in_region: inside,
        chosen,
    }
}
