//! The stage contract: every stage returns its value with its diagnostics,
//! the pipeline carries them into the trace (no stage is asked afterwards,
//! no image is hashed to find its scene), and a stage's failure keeps the
//! model's error as its source.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::error::Error as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use image::{Rgb, RgbImage};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::baseline::{AlignedTransfer, MeanColourRecognizer};
use tog_engine::pipeline::fixed::{FixedGrasps, FixedSegmenter};
use tog_engine::pipeline::Pipeline;
use tog_engine::stages::{
    AffordanceRecognizer, GraspProposer, ObjectRecognizer, ProposalScope, ReferenceView,
    SceneFeatures, SegmentCrop, Segmenter, StageOutput, TargetKey,
};
use tog_engine::tasks::TaskTable;
use tog_engine::types::{Diagnostic, DiagnosticCode, Grasp, Segment};
use tog_engine::EngineError;
use tog_kernels::BitMask;

const W: usize = 160;
const H: usize = 120;

fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(W, H, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

fn painted(masks: &[(&BitMask, [u8; 3])]) -> RgbImage {
    let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([0, 0, 0]));
    for (m, c) in masks {
        for (x, y, p) in img.enumerate_pixels_mut() {
            if m.get(x as usize, y as usize) {
                *p = Rgb(*c);
            }
        }
    }
    img
}

/// A bar (`grasp` on its left half) and a square; the knowledge base holds the bar.
fn world() -> (RgbImage, Vec<BitMask>, KnowledgeBase) {
    let (left, right) = (rect(20, 50, 60, 70), rect(60, 50, 100, 70));
    let bar = left.or(&right).unwrap();
    let square = rect(110, 20, 150, 60);
    let image = painted(&[(&bar, [200, 30, 30]), (&square, [30, 30, 200])]);
    let entry = KbEntry {
        key: "bar_01".into(),
        category: "hammer".into(),
        subcategory: "bar_01".into(),
        description: "a bar".into(),
        image_path: PathBuf::from("bar_01.png"),
        image: image.clone(),
        object_mask: bar.clone(),
        affordances: BTreeMap::from([("grasp".to_string(), left)]),
        grasps: vec![],
    };
    let kb = KnowledgeBase::from_entries(
        vec![entry],
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap();
    (image, vec![square, bar], kb)
}

fn note(message: String) -> Diagnostic {
    Diagnostic::new(DiagnosticCode::Note, message)
}

/// A scene-wide proposer whose every call says which call it was: a trace
/// shows the note of the call that made its scene's candidates.
struct Numbered {
    calls: AtomicUsize,
}

impl GraspProposer for Numbered {
    fn name(&self) -> &str {
        "numbered"
    }
    fn scope(&self) -> ProposalScope {
        ProposalScope::Scene
    }
    fn propose(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        _target: Option<usize>,
    ) -> tog_engine::Result<StageOutput<Vec<Grasp>>> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        let grasp = Grasp {
            cx: 40.5,
            cy: 60.5,
            w: 20.0,
            h: 8.0,
            theta_rad: 0.0,
            score: 0.5,
        };
        Ok(StageOutput::new(
            vec![grasp],
            vec![note(format!("call {n}"))],
        ))
    }
}

fn notes(t: &tog_engine::types::Trace) -> Vec<&str> {
    t.diagnostics
        .iter()
        .filter(|d| d.code == DiagnosticCode::Note)
        .map(|d| d.message.as_str())
        .collect()
}

#[test]
fn a_proposers_diagnostics_stay_with_the_scene_that_made_them() {
    let (image, masks, kb) = world();
    let p = Pipeline::new(
        Box::new(FixedSegmenter { masks }),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(Numbered {
            calls: AtomicUsize::new(0),
        }),
    );
    // Two scenes of the very same pixels: only what each scene keeps tells
    // their candidates (and notes) apart.
    let a = p.prepare(image.clone()).unwrap();
    let b = p.prepare(image).unwrap();
    let first_a = p.query(&a, &kb, "bar_01", "hitting").unwrap();
    let first_b = p.query(&b, &kb, "bar_01", "hitting").unwrap();
    let again_a = p.query(&a, &kb, "bar_01", "handover").unwrap();
    assert_eq!(notes(&first_a), ["call 1"]);
    assert_eq!(notes(&first_b), ["call 2"]);
    // Cached in scene a with its candidates: not re-proposed, same note.
    assert_eq!(notes(&again_a), ["call 1"]);
    assert!(first_a.grasp.is_some() && again_a.grasp.is_some());
}

/// Wraps a stage and adds a note naming the method that ran.
struct Noting<T>(T);

impl Segmenter for Noting<FixedSegmenter> {
    fn name(&self) -> &str {
        "noting"
    }
    fn segment(&self, image: &RgbImage) -> tog_engine::Result<StageOutput<Vec<Segment>>> {
        let mut out = self.0.segment(image)?;
        out.diagnostics.push(note("segment".into()));
        Ok(out)
    }
}

impl ObjectRecognizer for Noting<MeanColourRecognizer> {
    fn name(&self) -> &str {
        "noting"
    }
    fn prepare(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> tog_engine::Result<StageOutput<SceneFeatures>> {
        let mut out = self.0.prepare(image, segments, crops)?;
        out.diagnostics.push(note("prepare".into()));
        Ok(out)
    }
    fn score(
        &self,
        features: &SceneFeatures,
        entry: &KbEntry,
    ) -> tog_engine::Result<StageOutput<Vec<f64>>> {
        let mut out = self.0.score(features, entry)?;
        out.diagnostics.push(note("score".into()));
        Ok(out)
    }
}

impl AffordanceRecognizer for Noting<AlignedTransfer> {
    fn name(&self) -> &str {
        "noting"
    }
    fn recognize(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
    ) -> tog_engine::Result<StageOutput<BitMask>> {
        let mut out = self.0.recognize(reference, target)?;
        out.diagnostics.push(note("recognize".into()));
        Ok(out)
    }
    fn recognize_target(
        &self,
        reference: &ReferenceView<'_>,
        target: &SegmentCrop,
        key: TargetKey,
    ) -> tog_engine::Result<StageOutput<BitMask>> {
        // The pipeline names the view it shows, so a stage can key work on it.
        let k = reference.key.as_ref().expect("the pipeline keys its views");
        assert_eq!(k.object, reference.entry.key);
        let mut out = self.recognize(reference, target)?;
        out.diagnostics
            .push(note(format!("segment {}", key.segment)));
        Ok(out)
    }
}

impl GraspProposer for Noting<FixedGrasps> {
    fn name(&self) -> &str {
        "noting"
    }
    fn scope(&self) -> ProposalScope {
        ProposalScope::Scene
    }
    fn propose(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        target: Option<usize>,
    ) -> tog_engine::Result<StageOutput<Vec<Grasp>>> {
        let mut out = self.0.propose(image, segments, target)?;
        out.diagnostics.push(note("propose".into()));
        Ok(out)
    }
}

#[test]
fn every_stages_diagnostics_reach_the_trace_in_stage_order() {
    let (image, masks, kb) = world();
    let p = Pipeline::new(
        Box::new(Noting(FixedSegmenter { masks })),
        Box::new(Noting(MeanColourRecognizer)),
        Box::new(Noting(AlignedTransfer::default())),
        Box::new(Noting(FixedGrasps::default())),
    );
    let scene = p.prepare(image).unwrap();
    assert_eq!(
        scene.diagnostics(),
        [note("segment".into()), note("prepare".into())]
    );
    for _ in 0..2 {
        let t = p.query(&scene, &kb, "bar_01", "hitting").unwrap();
        assert_eq!(
            notes(&t),
            [
                "segment",
                "prepare",
                "score",
                "recognize",
                "segment 1",
                "propose"
            ]
        );
    }
}

#[derive(Debug, thiserror::Error)]
#[error("the network overflowed")]
struct ModelError;

struct Failing;

impl GraspProposer for Failing {
    fn name(&self) -> &str {
        "failing"
    }
    fn scope(&self) -> ProposalScope {
        ProposalScope::Scene
    }
    fn propose(
        &self,
        _image: &RgbImage,
        _segments: &[Segment],
        _target: Option<usize>,
    ) -> tog_engine::Result<StageOutput<Vec<Grasp>>> {
        Err(EngineError::stage("failing", ModelError))
    }
}

#[test]
fn a_stage_error_keeps_the_model_error_as_its_source() {
    let (image, masks, kb) = world();
    let p = Pipeline::new(
        Box::new(FixedSegmenter { masks }),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(Failing),
    );
    let scene = p.prepare(image).unwrap();
    let err = p.query(&scene, &kb, "bar_01", "hitting").unwrap_err();
    assert!(
        matches!(&err, EngineError::Stage { stage, .. } if stage == "failing"),
        "{err:?}"
    );
    let source = err.source().expect("the model error");
    assert!(source.downcast_ref::<ModelError>().is_some(), "{source:?}");
    // Each cause once: the stage, then the model's words.
    assert_eq!(err.to_string(), "stage failing");
    assert_eq!(
        err.report().to_string(),
        "stage failing: the network overflowed"
    );
}
