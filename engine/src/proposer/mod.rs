//! A training-free antipodal grasp proposer on a segment mask.
//!
//! For boundary pixels `p` (thinned to one per `sample_step_px` cell) with
//! outward normal `n_p`, rays are cast into the object along `−n_p` rotated
//! by `0` and `±α/2` (α = friction-cone half-angle). A ray walks through the
//! object in half-pixel steps until it first leaves the mask; the exit is
//! the opposite contact `q`. So a ring is grasped across its rim, never
//! across its hole. The pair is *antipodal* when the outward normal at `q`
//! lies within α of the ray direction `u` (and `−n_p` does by
//! construction). The gripper rectangle is centred between the contacts,
//! with jaw axis `u`, opening `w = thickness + 2·clearance` (kept when
//! `min_width_px ≤ w ≤ max_width_px`) and finger width `h`. Both finger
//! footprints — `finger_depth_px` × `h` rectangles just outside the
//! opening — must hold no pixel of the object, of any other segment, or
//! outside the image.
//!
//! **Score** = `a · c` with the antipodal alignment
//! `a = (min(−n_p·u, n_q·u) − cos α) / (1 − cos α)` ∈ [0, 1] and the
//! centre term `c = exp(−½ (d / r)²)`, where `d` is the distance from the
//! grasp centre to the mask's centroid and `r = √(area/π)` the mask's
//! equivalent radius (grasps near the centre of mass resist torque best).
//! Candidates then go through rotated NMS (IoU > `nms_iou` suppressed) and
//! the best `max_candidates` are returned, highest score first. Everything
//! is deterministic (raster-order sampling, stable ordering).

use image::RgbImage;
use serde::{Deserialize, Serialize};
use tog_kernels::BitMask;

use crate::error::{EngineError, Result};
use crate::stages::{GraspProposer, ProposalScope, StageOutput};
use crate::types::{wrap_half_pi, Grasp, Segment};

pub mod boundary;
pub mod nms;

use boundary::{boundary_points, SmoothField};

/// Parameters of the antipodal proposer (pixels and degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AntipodalConfig {
    /// Smallest jaw opening.
    pub min_width_px: f64,
    /// Largest jaw opening.
    pub max_width_px: f64,
    /// Finger width across the jaw axis (the grasp's `h`).
    pub finger_height_px: f64,
    /// Finger thickness along the jaw axis (the footprint checked for collisions).
    pub finger_depth_px: f64,
    /// Gap between each contact and its finger when the jaws are open.
    pub clearance_px: f64,
    /// Friction-cone half-angle α in degrees.
    pub friction_cone_deg: f64,
    /// Boundary thinning: one sample per cell of this side.
    pub sample_step_px: usize,
    /// σ of the Gaussian smoothing used for normals.
    pub smoothing_sigma_px: f64,
    /// Rotated-NMS IoU threshold.
    pub nms_iou: f64,
    /// Most candidates returned.
    pub max_candidates: usize,
}

impl Default for AntipodalConfig {
    fn default() -> Self {
        AntipodalConfig {
            min_width_px: 8.0,
            max_width_px: 120.0,
            finger_height_px: 16.0,
            finger_depth_px: 6.0,
            clearance_px: 4.0,
            friction_cone_deg: 20.0,
            sample_step_px: 3,
            smoothing_sigma_px: 2.0,
            nms_iou: 0.25,
            max_candidates: 100,
        }
    }
}

/// The antipodal proposer (scope: per target segment).
#[derive(Debug, Clone, Copy, Default)]
pub struct AntipodalProposer {
    /// Its parameters.
    pub config: AntipodalConfig,
}

impl GraspProposer for AntipodalProposer {
    fn name(&self) -> &str {
        "antipodal"
    }

    fn scope(&self) -> ProposalScope {
        ProposalScope::Segment
    }

    fn propose(
        &self,
        _image: &RgbImage,
        segments: &[Segment],
        target: Option<usize>,
    ) -> Result<StageOutput<Vec<Grasp>>> {
        let t = target.ok_or_else(|| EngineError::stage("antipodal", "needs a target segment"))?;
        let seg = segments.get(t).ok_or_else(|| {
            EngineError::stage(
                "antipodal",
                format!("target {t} out of {} segments", segments.len()),
            )
        })?;
        let others: Vec<&BitMask> = segments
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != t)
            .map(|(_, s)| &s.mask)
            .collect();
        Ok(propose_antipodal(&seg.mask, &others, &self.config)?.into())
    }
}

/// Whether any pixel centre inside the rectangle (centre `c`, axis `u`,
/// along-axis interval `[a0, a1]`, across half-width `hb`) is blocked.
fn footprint_blocked(
    mask: &BitMask,
    others: &[&BitMask],
    c: [f64; 2],
    u: [f64; 2],
    a: [f64; 2],
    hb: f64,
) -> bool {
    let (w, h) = mask.dims();
    let v = [-u[1], u[0]];
    let corners = [
        [
            c[0] + a[0] * u[0] - hb * v[0],
            c[1] + a[0] * u[1] - hb * v[1],
        ],
        [
            c[0] + a[1] * u[0] - hb * v[0],
            c[1] + a[1] * u[1] - hb * v[1],
        ],
        [
            c[0] + a[0] * u[0] + hb * v[0],
            c[1] + a[0] * u[1] + hb * v[1],
        ],
        [
            c[0] + a[1] * u[0] + hb * v[0],
            c[1] + a[1] * u[1] + hb * v[1],
        ],
    ];
    let xs = corners.iter().map(|p| p[0]);
    let ys = corners.iter().map(|p| p[1]);
    let (xmin, xmax) = (
        xs.clone().fold(f64::MAX, f64::min),
        xs.fold(f64::MIN, f64::max),
    );
    let (ymin, ymax) = (
        ys.clone().fold(f64::MAX, f64::min),
        ys.fold(f64::MIN, f64::max),
    );
    if xmin < 0.0 || ymin < 0.0 || xmax >= w as f64 || ymax >= h as f64 {
        return true; // reaches outside the image: unknown space, treated as blocked
    }
    for py in ymin.floor() as usize..=ymax.floor() as usize {
        for px in xmin.floor() as usize..=xmax.floor() as usize {
            let d = [px as f64 + 0.5 - c[0], py as f64 + 0.5 - c[1]];
            let (al, ac) = (d[0] * u[0] + d[1] * u[1], d[0] * v[0] + d[1] * v[1]);
            if al < a[0] || al > a[1] || ac.abs() > hb {
                continue;
            }
            if mask.get(px, py) || others.iter().any(|o| o.get(px, py)) {
                return true;
            }
        }
    }
    false
}

/// Antipodal candidates on `mask`, avoiding `others`; see the module docs.
pub fn propose_antipodal(
    mask: &BitMask,
    others: &[&BitMask],
    cfg: &AntipodalConfig,
) -> Result<Vec<Grasp>> {
    if let Some(o) = others.iter().find(|o| o.dims() != mask.dims()) {
        return Err(EngineError::Input(format!(
            "antipodal: obstacle mask {:?} differs from the target {:?}",
            o.dims(),
            mask.dims()
        )));
    }
    let Some(field) = SmoothField::new(mask, cfg.smoothing_sigma_px) else {
        return Ok(Vec::new());
    };
    let (sx, sy, n) = mask_moments(mask);
    let centroid = [sx / n, sy / n];
    let radius = (n / std::f64::consts::PI).sqrt().max(1.0);
    let alpha = cfg.friction_cone_deg.to_radians();
    let cos_a = alpha.cos();
    let mut out = Vec::new();
    for p in boundary_points(mask, &field, cfg.sample_step_px) {
        for delta in [0.0, -alpha / 2.0, alpha / 2.0] {
            let (s, c) = delta.sin_cos();
            let (nx, ny) = (-p.normal[0], -p.normal[1]);
            let u = [nx * c - ny * s, nx * s + ny * c];
            let Some(g) = grasp_along(mask, others, &field, [p.x, p.y], p.normal, u, cfg, cos_a)
            else {
                continue;
            };
            let d = ((g.cx - centroid[0]).powi(2) + (g.cy - centroid[1]).powi(2)).sqrt();
            let centre_term = (-0.5 * (d / radius).powi(2)).exp();
            out.push(Grasp {
                score: g.score * centre_term,
                ..g
            });
        }
    }
    let kept = nms::nms(&out, cfg.nms_iou)?;
    Ok(kept
        .into_iter()
        .take(cfg.max_candidates)
        .map(|i| out[i])
        .collect())
}

/// Σx, Σy (pixel centres) and the area of a mask.
fn mask_moments(mask: &BitMask) -> (f64, f64, f64) {
    let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0.0f64);
    if let Some(b) = mask.bbox() {
        for y in b.y0 as usize..b.y1 as usize {
            for x in b.x0 as usize..b.x1 as usize {
                if mask.get(x, y) {
                    sx += x as f64 + 0.5;
                    sy += y as f64 + 0.5;
                    n += 1.0;
                }
            }
        }
    }
    (sx, sy, n.max(1.0))
}

/// The grasp whose first contact is pixel `p` and whose jaw axis is `u`
/// (score = alignment term only), if it is antipodal, fits the jaw limits
/// and is collision-free.
#[allow(clippy::too_many_arguments)]
fn grasp_along(
    mask: &BitMask,
    others: &[&BitMask],
    field: &SmoothField,
    p: [usize; 2],
    n_p: [f64; 2],
    u: [f64; 2],
    cfg: &AntipodalConfig,
    cos_a: f64,
) -> Option<Grasp> {
    let start = [p[0] as f64 + 0.5, p[1] as f64 + 0.5];
    let max_t = cfg.max_width_px + 2.0;
    let (mut t, mut last_inside) = (0.5, p);
    loop {
        if t > max_t {
            return None;
        }
        let (x, y) = (start[0] + t * u[0], start[1] + t * u[1]);
        if x < 0.0 || y < 0.0 || !mask.get(x as usize, y as usize) {
            break;
        }
        last_inside = [x as usize, y as usize];
        t += 0.5;
    }
    // Contacts: half a pixel behind p, and midway between the last inside and first outside sample.
    let c1 = [start[0] - 0.5 * u[0], start[1] - 0.5 * u[1]];
    let c2 = [start[0] + (t - 0.25) * u[0], start[1] + (t - 0.25) * u[1]];
    let thickness = t + 0.25;
    let w = thickness + 2.0 * cfg.clearance_px;
    if w < cfg.min_width_px || w > cfg.max_width_px {
        return None;
    }
    let n_q = field.normal(last_inside[0], last_inside[1])?;
    let cos_p = -(n_p[0] * u[0] + n_p[1] * u[1]);
    let cos_q = n_q[0] * u[0] + n_q[1] * u[1];
    let worst = cos_p.min(cos_q);
    if worst < cos_a {
        return None;
    }
    let centre = [(c1[0] + c2[0]) / 2.0, (c1[1] + c2[1]) / 2.0];
    let hb = cfg.finger_height_px / 2.0;
    let (inner, outer) = (w / 2.0, w / 2.0 + cfg.finger_depth_px);
    if footprint_blocked(mask, others, centre, u, [inner, outer], hb)
        || footprint_blocked(mask, others, centre, u, [-outer, -inner], hb)
    {
        return None;
    }
    let alignment = if cos_a >= 1.0 {
        1.0
    } else {
        ((worst - cos_a) / (1.0 - cos_a)).clamp(0.0, 1.0)
    };
    Some(Grasp {
        cx: centre[0],
        cy: centre[1],
        w,
        h: cfg.finger_height_px,
        theta_rad: wrap_half_pi(u[1].atan2(u[0])),
        score: alignment,
    })
}
