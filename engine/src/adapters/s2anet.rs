//! S²A-Net (tog-s2anet) as a scene-wide [`GraspProposer`]: every detection
//! of an mmrotate S²A-Net checkpoint becomes a grasp candidate.
//!
//! **Mapping** from mmrotate's box `(cx, cy, w, h, a)` (le135: `a` ∈
//! [−π/4, 3π/4), side `w` along `(cos a, sin a)` in the image frame, y down)
//! to the dataset's grasp `(cx, cy, w, h, θ)` (jaw opening `w` along θ,
//! finger width `h`, θ ∈ [−π/2, π/2)): with [`JawAxis::BoxWidth`] (the
//! default) the jaw axis is the box's `w` side, so `w` and `h` are kept and
//! `θ = a` folded by a half turn into [−π/2, π/2) (a parallel-jaw grasp is
//! the same rectangle under 180°; `a` ∈ [π/2, 3π/4) becomes `a − π`). This
//! is how the authors read their fine-tuned S²A-Net
//! (valerija-h/exploring_rotated_object_detection_models,
//! `evaluate_models.py`: the prediction's `w`, `h` and `a` are the grasp's
//! opening, finger width and angle). [`JawAxis::BoxHeight`] is for a
//! checkpoint trained with the other assignment: `w ↔ h`, `θ = a + π/2`
//! folded. The score is the detection's sigmoid score.
//!
//! **Bad input.** The class count is read from the checkpoint
//! (`odm_head.odm_cls.weight`; the FAM's `retina_cls` must agree). The angle
//! version is not stored in a checkpoint: le135 (the only S²A-Net version
//! mmrotate 0.3.4 ships) is assumed, and a le90 checkpoint needs
//! [`S2ANetConfig::angle_version`] set by the caller. Zero detections give an
//! empty list (the pipeline records `no_candidates`); non-finite or
//! degenerate boxes are dropped and reported in the diagnostics
//! [`GraspProposer::propose`] returns with the candidates.

use std::path::PathBuf;

use candle_core::{DType, Device};
use image::RgbImage;
use tog_s2anet::{Detection, Detections, Detector, S2ANet};
/// The model crate's types a caller needs to configure the network and
/// compare its stages (`tog parity s2anet`).
pub use tog_s2anet::{DetectorInspection, ReferenceDetections, S2ANetConfig};
use tog_weights::{KeyMap, LoadReport, Resolver};

use crate::error::{EngineError, Result};
use crate::stages::{GraspProposer, ProposalScope, StageOutput};
use crate::types::{wrap_half_pi, Diagnostic, DiagnosticCode, Grasp, Segment};

/// Stage name of the proposer.
pub const S2ANET_NAME: &str = "s2anet";
/// Manifest id of mmrotate's DOTA checkpoint (15 aerial-object classes:
/// an architecture check, not a grasp detector).
pub const S2ANET_DOTA_ID: &str = "s2anet-r50-fpn-dota-le135";
/// Stage name of S²A-Net on the DOTA weights (not grasp-trained).
pub const S2ANET_DOTA_NAME: &str = "s2anet-dota";

/// Which side of a detected box the gripper's jaws close along.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JawAxis {
    /// The box's `w` side (the authors' reading; default).
    #[default]
    BoxWidth,
    /// The box's `h` side.
    BoxHeight,
}

/// The grasp of one detection, or `None` when the box is not finite or has a side ≤ 0.
pub fn grasp_from_detection(d: &Detection, axis: JawAxis) -> Option<Grasp> {
    let [cx, cy, w, h, a] = d.rbox.map(f64::from);
    if ![cx, cy, w, h, a, f64::from(d.score)]
        .iter()
        .all(|v| v.is_finite())
        || w <= 0.0
        || h <= 0.0
    {
        return None;
    }
    let (w, h, theta) = match axis {
        JawAxis::BoxWidth => (w, h, a),
        JawAxis::BoxHeight => (h, w, a + std::f64::consts::FRAC_PI_2),
    };
    Some(Grasp {
        cx,
        cy,
        w,
        h,
        theta_rad: wrap_half_pi(theta),
        score: f64::from(d.score),
    })
}

/// The grasp candidates of a detector's output (by descending score) and
/// the diagnostics for what was dropped.
pub fn grasps_from_detections(
    dets: &Detections,
    axis: JawAxis,
    num_classes: usize,
) -> (Vec<Grasp>, Vec<Diagnostic>) {
    let mut notes = Vec::new();
    let mut grasps = Vec::with_capacity(dets.detections.len());
    let mut bad = 0usize;
    for d in &dets.detections {
        match grasp_from_detection(d, axis) {
            Some(g) => grasps.push(g),
            None => bad += 1,
        }
    }
    let (nf, dg) = (dets.dropped_non_finite + bad, dets.dropped_degenerate);
    if nf > 0 || dg > 0 {
        notes.push(Diagnostic::new(
            DiagnosticCode::Note,
            format!(
                "s2anet: dropped {nf} detection(s) with NaN/infinite boxes or scores and {dg} degenerate box(es) \
                 (a side below {} px) — a broken checkpoint or input?",
                tog_s2anet::postprocess::MIN_SIDE_PX
            ),
        ));
    }
    if grasps.is_empty() {
        notes.push(Diagnostic::new(
            DiagnosticCode::Note,
            format!(
                "s2anet: no detection above the score threshold ({} (box, class) pairs passed it before NMS)",
                dets.candidates
            ),
        ));
    }
    if num_classes > 1 {
        notes.push(Diagnostic::new(
            DiagnosticCode::Note,
            format!(
                "s2anet: the checkpoint has {num_classes} classes; every class's detections are grasp candidates \
                 (a grasp detector has one class)"
            ),
        ));
    }
    (grasps, notes)
}

/// The number of classes of an mmrotate S²A-Net checkpoint (rows of
/// `odm_head.odm_cls.weight` after renaming), read from the header only.
pub fn checkpoint_classes(files: &[PathBuf], keys: &KeyMap) -> Result<usize> {
    let (mut odm, mut fam) = (None, None);
    for f in files {
        for (name, shape) in
            tog_weights::tensor_shapes(f).map_err(|e| EngineError::stage(S2ANET_NAME, e))?
        {
            match keys.apply(&name).as_str() {
                "odm_head.odm_cls.weight" => odm = shape.first().copied(),
                "fam_head.retina_cls.weight" => fam = shape.first().copied(),
                _ => {}
            }
        }
    }
    let Some(n) = odm else {
        return Err(EngineError::stage(
            S2ANET_NAME,
            format!(
                "no `odm_head.odm_cls.weight` in {}: not an mmrotate S²A-Net checkpoint \
             (csuhan/s2anet's original checkpoints use other names and are not drop-in)",
                files
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    };
    if let Some(f) = fam.filter(|&f| f != n) {
        return Err(EngineError::stage(
            S2ANET_NAME,
            format!(
            "inconsistent checkpoint: odm_head.odm_cls has {n} classes, fam_head.retina_cls {f}"
        ),
        ));
    }
    if n == 0 {
        return Err(EngineError::stage(
            S2ANET_NAME,
            "odm_head.odm_cls.weight has 0 classes",
        ));
    }
    Ok(n)
}

/// S²A-Net detections as grasp candidates (scene scope).
pub struct S2ANetProposer {
    detector: Detector,
    /// How boxes map to grasps.
    pub jaw_axis: JawAxis,
    /// Most candidates returned (highest scores).
    pub max_candidates: usize,
    name: String,
}

impl S2ANetProposer {
    /// Wraps a built network.
    pub fn new(net: S2ANet) -> Self {
        Self {
            detector: Detector::new(net),
            jaw_axis: JawAxis::default(),
            max_candidates: 2000,
            name: S2ANET_NAME.to_string(),
        }
    }

    /// With another stage name (e.g. `s2anet-dota` for the architecture-check weights).
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// Loads an mmrotate checkpoint (`.pth` or safetensors) into `cfg` (the
    /// le135 R50-FPN preset when `None`) with the class count read from the
    /// checkpoint. `or_conv.indices` is used when present and rebuilt otherwise.
    pub fn load(
        files: &[PathBuf],
        keys: &KeyMap,
        cfg: Option<S2ANetConfig>,
    ) -> Result<(Self, LoadReport)> {
        let classes = checkpoint_classes(files, keys)?;
        let cfg = cfg
            .unwrap_or_else(S2ANetConfig::r50_fpn_le135)
            .with_classes(classes);
        let (net, report) =
            tog_weights::load_checkpoint_with(files, keys, DType::F32, &Device::Cpu, |vb| {
                S2ANet::new(&cfg, vb)
            })
            .map_err(|e| EngineError::stage(S2ANET_NAME, e))?;
        Ok((Self::new(net), report))
    }

    /// Loads the manifest's DOTA checkpoint through `resolver` (never downloads).
    pub fn load_dota(resolver: &Resolver) -> Result<(Self, LoadReport)> {
        let entry =
            tog_weights::entry(S2ANET_DOTA_ID).map_err(|e| EngineError::stage(S2ANET_NAME, e))?;
        let files = resolver
            .resolve(entry)
            .map_err(|e| EngineError::stage(S2ANET_NAME, e))?;
        Self::load(&files.weights(), &KeyMap::identity(), None)
    }

    /// Whether the manifest's DOTA checkpoint resolves.
    pub fn dota_found(resolver: &Resolver) -> bool {
        tog_weights::entry(S2ANET_DOTA_ID).is_ok_and(|e| resolver.resolve(e).is_ok())
    }

    /// The detector.
    pub fn detector(&self) -> &Detector {
        &self.detector
    }
}

impl GraspProposer for S2ANetProposer {
    fn name(&self) -> &str {
        &self.name
    }

    fn scope(&self) -> ProposalScope {
        ProposalScope::Scene
    }

    fn propose(
        &self,
        image: &RgbImage,
        _segments: &[Segment],
        _target: Option<usize>,
    ) -> Result<StageOutput<Vec<Grasp>>> {
        let dets = self
            .detector
            .detect(image)
            .map_err(|e| EngineError::stage(S2ANET_NAME, e))?;
        let classes = self.detector.net().config().num_classes;
        let (mut grasps, notes) = grasps_from_detections(&dets, self.jaw_axis, classes);
        grasps.truncate(self.max_candidates);
        Ok(StageOutput::new(grasps, notes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn det(rbox: [f32; 5]) -> Detection {
        Detection {
            rbox,
            score: 0.7,
            label: 0,
        }
    }

    fn same_rectangle(a: &Grasp, b: [f64; 5]) {
        let other = Grasp {
            cx: b[0],
            cy: b[1],
            w: b[2],
            h: b[3],
            theta_rad: b[4],
            score: 0.0,
        };
        let mut pa = a.corners().to_vec();
        let mut pb = other.corners().to_vec();
        let key = |p: &[f64; 2]| ((p[0] * 1e4).round() as i64, (p[1] * 1e4).round() as i64);
        pa.sort_by_key(key);
        pb.sort_by_key(key);
        for (x, y) in pa.iter().zip(&pb) {
            assert!(
                (x[0] - y[0]).abs() < 1e-4 && (x[1] - y[1]).abs() < 1e-4,
                "{pa:?} vs {pb:?}"
            );
        }
    }

    #[test]
    fn box_width_maps_to_jaw_opening_for_both_halves_of_the_le135_range() {
        // a in [−π/4, π/2): θ = a.
        let g =
            grasp_from_detection(&det([50.0, 40.0, 30.0, 10.0, 0.3]), JawAxis::BoxWidth).unwrap();
        assert!((g.theta_rad - 0.3).abs() < 1e-6);
        assert_eq!((g.w, g.h), (30.0, 10.0));
        same_rectangle(&g, [50.0, 40.0, 30.0, 10.0, 0.3]);
        // a in [π/2, 3π/4): folded by a half turn, the same rectangle.
        let a = 2.0f32;
        let g = grasp_from_detection(&det([50.0, 40.0, 30.0, 10.0, a]), JawAxis::BoxWidth).unwrap();
        assert!((g.theta_rad - (f64::from(a) - PI)).abs() < 1e-6);
        assert!((-PI / 2.0..PI / 2.0).contains(&g.theta_rad));
        same_rectangle(&g, [50.0, 40.0, 30.0, 10.0, f64::from(a)]);
        // A box taller than wide keeps w as the opening along a.
        let g = grasp_from_detection(&det([5.0, 6.0, 8.0, 20.0, -0.5]), JawAxis::BoxWidth).unwrap();
        assert_eq!((g.w, g.h), (8.0, 20.0));
        assert!((g.theta_rad + 0.5).abs() < 1e-6);
    }

    #[test]
    fn box_height_swaps_sides_and_turns_the_axis() {
        let g =
            grasp_from_detection(&det([50.0, 40.0, 30.0, 10.0, 0.3]), JawAxis::BoxHeight).unwrap();
        assert_eq!((g.w, g.h), (10.0, 30.0));
        assert!((g.theta_rad - (0.3 + PI / 2.0 - PI)).abs() < 1e-6);
        same_rectangle(&g, [50.0, 40.0, 30.0, 10.0, 0.3]);
    }

    #[test]
    fn broken_and_empty_outputs_give_diagnostics_not_panics() {
        assert!(
            grasp_from_detection(&det([f32::NAN, 0.0, 1.0, 1.0, 0.0]), JawAxis::BoxWidth).is_none()
        );
        assert!(grasp_from_detection(&det([0.0, 0.0, 0.0, 1.0, 0.0]), JawAxis::BoxWidth).is_none());
        let dets = Detections {
            detections: vec![
                det([1.0, 1.0, 4.0, 2.0, 0.0]),
                det([1.0, f32::INFINITY, 4.0, 2.0, 0.0]),
            ],
            candidates: 5,
            dropped_non_finite: 1,
            dropped_degenerate: 2,
        };
        let (g, notes) = grasps_from_detections(&dets, JawAxis::BoxWidth, 1);
        assert_eq!(g.len(), 1);
        assert_eq!(notes.len(), 1);
        assert!(
            notes[0].message.contains("dropped 2") && notes[0].message.contains("2 degenerate")
        );
        let (g, notes) = grasps_from_detections(&Detections::default(), JawAxis::BoxWidth, 3);
        assert!(g.is_empty());
        assert!(notes.iter().any(|n| n.message.contains("no detection")));
        assert!(notes.iter().any(|n| n.message.contains("3 classes")));
    }
}
