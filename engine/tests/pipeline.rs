//! Pipeline composition with deterministic stages: recognition argmax,
//! alignment, task-region transfer, grasp filtering/selection, fallbacks,
//! errors, scene caching and the trace.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use image::{Rgb, RgbImage};
use tog_engine::kb::{KbEntry, KbSource, KnowledgeBase};
use tog_engine::pipeline::align::{AlignBy, AlignConfig};
use tog_engine::pipeline::baseline::AlignedTransfer;
use tog_engine::pipeline::select::FallbackPolicy;
use tog_engine::pipeline::{
    baseline::MeanColourRecognizer,
    fixed::{FixedGrasps, FixedSegmenter},
};
use tog_engine::pipeline::{Pipeline, PipelineConfig};
use tog_engine::stages::{
    GraspProposer, ObjectRecognizer, ProposalScope, SceneFeatures, SegmentCrop, StageOutput,
};
use tog_engine::tasks::TaskTable;
use tog_engine::types::{DiagnosticCode, Grasp, Segment, Selection, Trace};
use tog_engine::EngineError;
use tog_kernels::BitMask;

const W: usize = 320;
const H: usize = 240;
const RED: [u8; 3] = [200, 30, 30];
const GREY: [u8; 3] = [120, 120, 120];
const BLUE: [u8; 3] = [30, 30, 200];

fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(W, H, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

fn paint(img: &mut RgbImage, m: &BitMask, c: [u8; 3]) {
    for y in 0..H {
        for x in 0..W {
            if m.get(x, y) {
                img.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
    }
}

/// A horizontal hammer with its origin (top-left of the handle) at (x, y):
/// handle 100×20 (red, the `grasp` affordance), head 20×50 (grey) on the right.
fn hammer_h(x: usize, y: usize) -> (BitMask, BitMask) {
    let handle = rect(x, y + 15, x + 100, y + 35);
    let head = rect(x + 100, y, x + 120, y + 50);
    (handle, head)
}

/// The same hammer rotated 90° counter-clockwise (as displayed): head on top.
fn hammer_v(x: usize, y: usize) -> (BitMask, BitMask) {
    let head = rect(x, y, x + 50, y + 20);
    let handle = rect(x + 15, y + 20, x + 35, y + 120);
    (handle, head)
}

fn entry(key: &str, category: &str, parts: (BitMask, BitMask), grasp_aff: bool) -> KbEntry {
    let (handle, head) = parts;
    let mut image = RgbImage::new(W as u32, H as u32);
    paint(&mut image, &handle, RED);
    paint(&mut image, &head, GREY);
    let mut affordances = BTreeMap::new();
    if grasp_aff {
        affordances.insert("grasp".to_string(), handle.clone());
    }
    affordances.insert("hit".to_string(), head.clone());
    KbEntry {
        key: key.into(),
        category: category.into(),
        subcategory: key.into(),
        description: format!("a {category}"),
        image_path: PathBuf::from(format!("{key}.png")),
        image,
        object_mask: handle.or(&head).unwrap(),
        affordances,
        grasps: vec![],
    }
}

fn kb(entries: Vec<KbEntry>) -> KnowledgeBase {
    KnowledgeBase::from_entries(
        entries,
        TaskTable::paper(),
        KbSource::Dir(PathBuf::from("mem")),
    )
    .unwrap()
}

struct SceneSpec {
    image: RgbImage,
    masks: Vec<BitMask>,
    handle: BitMask,
    head: BitMask,
    mug: BitMask,
}

/// Scene: a hammer (horizontal or vertical) and a blue "mug" square.
fn scene(vertical: bool) -> SceneSpec {
    let (handle, head) = if vertical {
        hammer_v(40, 60)
    } else {
        hammer_h(30, 100)
    };
    let mug = rect(220, 40, 280, 100);
    let mut image = RgbImage::from_pixel(W as u32, H as u32, Rgb([0, 0, 0]));
    paint(&mut image, &handle, RED);
    paint(&mut image, &head, GREY);
    paint(&mut image, &mug, BLUE);
    let hammer = handle.or(&head).unwrap();
    SceneSpec {
        image,
        masks: vec![mug.clone(), hammer],
        handle,
        head,
        mug,
    }
}

fn g(cx: f64, cy: f64, score: f64) -> Grasp {
    Grasp {
        cx,
        cy,
        w: 30.0,
        h: 10.0,
        theta_rad: 0.0,
        score,
    }
}

fn pipeline(spec: &SceneSpec, grasps: Vec<Grasp>, cfg: PipelineConfig) -> Pipeline {
    Pipeline::new(
        Box::new(FixedSegmenter {
            masks: spec.masks.clone(),
        }),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(FixedGrasps { grasps }),
    )
    .with_config(cfg)
}

fn default_kb() -> KnowledgeBase {
    kb(vec![entry("hammer_01", "hammer", hammer_h(60, 80), true)])
}

/// Grasps: on the handle (0.5), on the head (0.9), on the mug (0.95), off everything (0.99).
fn fixed_grasps_h() -> Vec<Grasp> {
    vec![
        g(60.5, 125.5, 0.5),
        g(140.5, 110.5, 0.9),
        g(250.0, 70.0, 0.95),
        g(5.0, 5.0, 0.99),
    ]
}

#[test]
fn hitting_selects_the_best_grasp_on_the_handle() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &default_kb(), "hammer_01", "hitting").unwrap();
    let rec = t.recognition.as_ref().unwrap();
    assert_eq!(rec.chosen, 1, "scores {:?}", rec.scores);
    assert_eq!(t.object_mask.as_ref(), Some(&spec.masks[1]));
    let align = t.alignment.as_ref().unwrap();
    assert_eq!(
        align.rotations_deg,
        vec![0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]
    );
    assert_eq!(align.chosen_deg, 0.0);
    // Same pose as the reference (only translated): Q̂ is exactly the scene's handle.
    assert_eq!(t.task_region.as_ref(), Some(&spec.handle));
    assert_eq!(t.in_region, vec![0]);
    assert_eq!(t.grasp, Some(fixed_grasps_h()[0]));
    assert_eq!(t.selection, Some(Selection::TaskRegion));
}

#[test]
fn handover_and_transport_use_the_not_rule_and_the_whole_object() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let k = default_kb();
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    assert_eq!(t.task_region.as_ref(), Some(&spec.head));
    assert_eq!(t.grasp, Some(fixed_grasps_h()[1]));
    let t = p.query(&sc, &k, "hammer_01", "transport").unwrap();
    assert!(
        t.alignment.is_none(),
        "transport skips affordance recognition"
    );
    assert!(t
        .diagnostics
        .iter()
        .any(|d| d.code == DiagnosticCode::RuleWithoutAffordance));
    assert_eq!(t.task_region.as_ref(), Some(&spec.masks[1]));
    assert_eq!(t.in_region, vec![0, 1]);
    assert_eq!(t.grasp, Some(fixed_grasps_h()[1]));
}

#[test]
fn alignment_finds_the_quarter_turn_and_transfers_the_handle() {
    let spec = scene(true);
    for by in [AlignBy::TaskRegion, AlignBy::ObjectMask] {
        let cfg = PipelineConfig {
            align: AlignConfig { n_rotations: 8, by },
            ..Default::default()
        };
        let p = pipeline(&spec, vec![], cfg);
        let sc = p.prepare(spec.image.clone()).unwrap();
        let t = p.query(&sc, &default_kb(), "hammer_01", "hitting").unwrap();
        let a = t.alignment.as_ref().unwrap();
        assert_eq!(a.chosen_deg, 90.0, "{by:?}: costs {:?}", a.costs);
        if by == AlignBy::ObjectMask {
            assert_eq!(a.costs[2], 0.0, "exact match at 90°");
        }
        assert_eq!(t.task_region.as_ref(), Some(&spec.handle), "{by:?}");
        // No candidates at all: diagnostics say so, no grasp, no panic.
        assert!(t
            .diagnostics
            .iter()
            .any(|d| d.code == DiagnosticCode::NoCandidates));
        assert!(t.grasp.is_none());
    }
}

#[test]
fn one_rotation_disables_alignment() {
    let spec = scene(true);
    let cfg = PipelineConfig {
        align: AlignConfig {
            n_rotations: 1,
            by: AlignBy::TaskRegion,
        },
        ..Default::default()
    };
    let p = pipeline(&spec, vec![], cfg);
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &default_kb(), "hammer_01", "hitting").unwrap();
    assert_eq!(t.alignment.as_ref().unwrap().rotations_deg, vec![0.0]);
    assert_ne!(t.task_region.as_ref(), Some(&spec.handle));
}

#[test]
fn unknown_object_and_unknown_task_are_typed_errors() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let k = default_kb();
    let e = p.query(&sc, &k, "spoon_02", "scooping").unwrap_err();
    assert!(
        matches!(e, EngineError::Input(ref m) if m.contains("spoon_02")),
        "{e}"
    );
    let e = p.query(&sc, &k, "hammer_01", "juggling").unwrap_err();
    assert!(
        matches!(e, EngineError::Input(ref m) if m.contains("juggling")),
        "{e}"
    );
}

#[test]
fn scene_without_segments_gives_a_diagnostic() {
    let spec = scene(false);
    // Nothing, or one mask of area 400 (not strictly above min_area).
    for masks in [vec![], vec![rect(0, 0, 20, 20)]] {
        let p = Pipeline::new(
            Box::new(FixedSegmenter { masks }),
            Box::new(MeanColourRecognizer),
            Box::new(AlignedTransfer::default()),
            Box::new(FixedGrasps {
                grasps: fixed_grasps_h(),
            }),
        );
        let sc = p.prepare(spec.image.clone()).unwrap();
        let t = p.query(&sc, &default_kb(), "hammer_01", "hitting").unwrap();
        assert!(t.grasp.is_none());
        assert!(t.recognition.is_none());
        assert_eq!(t.diagnostics[0].code, DiagnosticCode::NoSegments);
    }
}

#[test]
fn task_outside_the_category_scope_is_not_applicable() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &default_kb(), "hammer_01", "cutting").unwrap();
    assert!(t.grasp.is_none());
    assert_eq!(t.diagnostics[0].code, DiagnosticCode::TaskNotApplicable);
    // Without scope enforcement the `grasp` rule applies to the hammer.
    let cfg = PipelineConfig {
        enforce_task_scope: false,
        ..Default::default()
    };
    let p = pipeline(&spec, fixed_grasps_h(), cfg);
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &default_kb(), "hammer_01", "cutting").unwrap();
    assert_eq!(t.grasp, Some(fixed_grasps_h()[0]));
}

#[test]
fn required_affordance_missing_is_not_applicable() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let k = kb(vec![entry("hammer_01", "hammer", hammer_h(60, 80), false)]);
    let t = p.query(&sc, &k, "hammer_01", "hitting").unwrap();
    assert!(t.grasp.is_none() && t.task_region.is_none());
    assert!(t
        .diagnostics
        .iter()
        .any(|d| d.code == DiagnosticCode::TaskNotApplicable));
    // NOT grasp without a grasp mask: Q = M (os_tog) with a diagnostic.
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    assert!(t
        .diagnostics
        .iter()
        .any(|d| d.code == DiagnosticCode::MissingAffordance));
    assert_eq!(t.grasp, Some(fixed_grasps_h()[1]));
}

#[test]
fn empty_task_region_falls_back_or_gives_nothing() {
    let spec = scene(false);
    // An entry whose grasp affordance covers the whole object: NOT grasp leaves Q = ∅.
    let mut e = entry("hammer_01", "hammer", hammer_h(60, 80), true);
    e.affordances.insert("grasp".into(), e.object_mask.clone());
    let k = kb(vec![e]);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    let codes: Vec<_> = t.diagnostics.iter().map(|d| d.code).collect();
    assert!(
        codes.contains(&DiagnosticCode::EmptyReferenceRegion),
        "{codes:?}"
    );
    assert!(
        codes.contains(&DiagnosticCode::EmptyTaskRegion),
        "{codes:?}"
    );
    assert!(codes.contains(&DiagnosticCode::Fallback), "{codes:?}");
    assert_eq!(t.selection, Some(Selection::ObjectMask));
    assert_eq!(t.grasp, Some(fixed_grasps_h()[1]));

    let strict = PipelineConfig {
        fallback: FallbackPolicy::Strict,
        ..Default::default()
    };
    let p = pipeline(&spec, fixed_grasps_h(), strict);
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    assert!(t.grasp.is_none());
    assert!(t
        .diagnostics
        .iter()
        .any(|d| d.code == DiagnosticCode::NoCandidateInRegion));

    let any = PipelineConfig {
        fallback: FallbackPolicy::AnyCandidate,
        ..Default::default()
    };
    let only_off_object = vec![g(5.0, 5.0, 0.3)];
    let p = pipeline(&spec, only_off_object.clone(), any);
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    assert_eq!(t.selection, Some(Selection::AnyCandidate));
    assert_eq!(t.grasp, Some(only_off_object[0]));
}

#[test]
fn wrong_sized_segments_are_a_stage_error() {
    let spec = scene(false);
    let p = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: vec![BitMask::new(10, 10)],
        }),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(FixedGrasps::default()),
    );
    assert!(matches!(
        p.prepare(spec.image.clone()),
        Err(EngineError::Stage { .. })
    ));
    let seg = Segment::new(BitMask::new(10, 10), 1.0, "x");
    assert!(matches!(
        p.prepare_with_segments(spec.image, vec![seg]),
        Err(EngineError::Stage { .. })
    ));
}

/// Counts calls, to check scene-level caching.
struct Counting<T> {
    inner: T,
    calls: Arc<AtomicUsize>,
}

impl ObjectRecognizer for Counting<MeanColourRecognizer> {
    fn name(&self) -> &str {
        "counting"
    }
    fn prepare(
        &self,
        image: &RgbImage,
        segments: &[Segment],
        crops: &[SegmentCrop],
    ) -> tog_engine::Result<StageOutput<SceneFeatures>> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        self.inner.prepare(image, segments, crops)
    }
    fn score(&self, f: &SceneFeatures, e: &KbEntry) -> tog_engine::Result<StageOutput<Vec<f64>>> {
        self.inner.score(f, e)
    }
}

impl GraspProposer for Counting<FixedGrasps> {
    fn name(&self) -> &str {
        "counting"
    }
    fn scope(&self) -> ProposalScope {
        ProposalScope::Segment
    }
    fn propose(
        &self,
        i: &RgbImage,
        s: &[Segment],
        t: Option<usize>,
    ) -> tog_engine::Result<StageOutput<Vec<Grasp>>> {
        assert!(t.is_some(), "segment-scoped proposer gets a target");
        self.calls.fetch_add(1, Ordering::SeqCst);
        self.inner.propose(i, s, t)
    }
}

#[test]
fn scene_work_is_done_once_across_queries() {
    let spec = scene(false);
    let (rc, pc) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let p = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: spec.masks.clone(),
        }),
        Box::new(Counting {
            inner: MeanColourRecognizer,
            calls: rc.clone(),
        }),
        Box::new(AlignedTransfer::default()),
        Box::new(Counting {
            inner: FixedGrasps {
                grasps: fixed_grasps_h(),
            },
            calls: pc.clone(),
        }),
    );
    let sc = p.prepare(spec.image.clone()).unwrap();
    let k = default_kb();
    for task in ["hitting", "handover", "transport", "hitting"] {
        p.query(&sc, &k, "hammer_01", task).unwrap();
    }
    assert_eq!(rc.load(Ordering::SeqCst), 1);
    assert_eq!(
        pc.load(Ordering::SeqCst),
        1,
        "same target segment: proposals cached"
    );
    assert_eq!(sc.segments().len(), 2);
    assert_eq!(sc.crops()[1].image.dimensions(), (256, 256));
}

#[test]
fn trace_round_trips_through_json() {
    let spec = scene(false);
    let p = pipeline(&spec, fixed_grasps_h(), PipelineConfig::default());
    let sc = p.prepare(spec.image.clone()).unwrap();
    let t = p.query(&sc, &default_kb(), "hammer_01", "hitting").unwrap();
    let json = serde_json::to_string(&t).unwrap();
    let back: Trace = serde_json::from_str(&json).unwrap();
    assert_eq!(back, t);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["task_region"]["size"], serde_json::json!([H, W]));
    assert_eq!(v["selection"], "task_region");
    assert_eq!(
        v["reference_region"],
        serde_json::json!({"branch": "intersect", "affordance": "grasp"})
    );
    assert_eq!(v["stages"]["affordance"], "aligned-transfer");
    assert_eq!(v["stages"]["recognizer"], "mean-colour");
    let _ = &spec.mug;
}

#[test]
fn antipodal_proposer_end_to_end() {
    use tog_engine::proposer::AntipodalProposer;
    let spec = scene(false);
    let p = Pipeline::new(
        Box::new(FixedSegmenter {
            masks: spec.masks.clone(),
        }),
        Box::new(MeanColourRecognizer),
        Box::new(AlignedTransfer::default()),
        Box::new(AntipodalProposer::default()),
    );
    let sc = p.prepare(spec.image.clone()).unwrap();
    let k = default_kb();
    let t = p.query(&sc, &k, "hammer_01", "hitting").unwrap();
    let g = t.grasp.unwrap();
    assert_eq!(t.selection, Some(Selection::TaskRegion));
    assert!(spec.handle.get(g.cx as usize, g.cy as usize), "{g:?}");
    // Across the horizontal handle: jaw axis vertical.
    assert!(g.theta_rad.sin().abs() > 0.97, "{g:?}");
    // Every candidate lies on the hammer (a per-segment proposer).
    assert!(t
        .candidates
        .iter()
        .all(|c| spec.masks[1].get(c.cx as usize, c.cy as usize)));
    let t = p.query(&sc, &k, "hammer_01", "handover").unwrap();
    let g = t.grasp.unwrap();
    assert!(spec.head.get(g.cx as usize, g.cy as usize), "{g:?}");
}
