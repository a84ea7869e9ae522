//! What `tog predict` does on the demo, done by a program that embeds
//! tog-engine's service: the same answer record, pose included, byte for
//! byte once the wall times are taken out.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;

use serde_json::Value;
use tog_engine::framework::{Framework, FrameworkConfig, RecognizerSpec, SegmenterSpec};
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_engine::service::{
    self, DepthSource, ImageSource, PathPolicy, Question, SceneInput, SegmentsSource, Session,
};

/// The JSON text `text` without its wall times (the one field two runs
/// differ in). Both sides are parsed from text, so a float that prints the
/// same parses the same.
fn untimed(text: &str) -> Value {
    let mut v: Value = serde_json::from_str(text).unwrap();
    v.as_object_mut().unwrap().remove("timings");
    v
}

#[test]
fn an_embedding_program_gets_tog_predicts_answer() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let demo = root.join("examples/demo");
    let dir = tempfile::tempdir().unwrap();
    // A tilted table under the demo scene (depth grows along x), seen by a
    // camera 0.5 m above it.
    let (w, h) = image::image_dimensions(demo.join("scene.png")).unwrap();
    let depth = dir.path().join("depth.png");
    image::ImageBuffer::from_fn(w, h, |x, _| image::Luma([500u16 + x as u16]))
        .save(&depth)
        .unwrap();
    let intrinsics = dir.path().join("k.json");
    std::fs::write(
        &intrinsics,
        r#"{"fx": 610.5, "fy": 609.25, "ppx": 130.0, "ppy": 121.5}"#,
    )
    .unwrap();
    let base = dir.path().join("base.json");
    std::fs::write(
        &base,
        r#"{"matrix": [[0, -1, 0, 0.4], [-1, 0, 0, 0.1], [0, 0, -1, 0.9], [0, 0, 0, 1]]}"#,
    )
    .unwrap();
    let p = common::p;
    let (image, kb, segments) = (
        demo.join("scene.png"),
        demo.join("kb"),
        demo.join("segments"),
    );

    for task in ["handover", "hitting"] {
        let out = common::tog(&[
            "predict",
            "--image",
            p(&image),
            "--kb",
            p(&kb),
            "--segments",
            p(&segments),
            "--recognizer",
            "mean-colour",
            "--object",
            "hammer_01",
            "--task",
            task,
            "--depth",
            p(&depth),
            "--intrinsics",
            p(&intrinsics),
            "--base-from-camera",
            p(&base),
        ]);
        common::ok(&out);
        let cli = String::from_utf8(out.stdout).unwrap();

        // The same with tog-engine alone.
        let config = FrameworkConfig {
            segmenter: SegmenterSpec::Given,
            recognizer: RecognizerSpec::MeanColour,
            ..FrameworkConfig::default()
        };
        let kb = KnowledgeBase::open(&KbSource::Dir(kb.clone())).unwrap();
        let framework = Framework::new(&config, kb, &tog_weights::Resolver::new(None)).unwrap();
        let session = Session::new(framework);
        let files = PathPolicy::default();
        let mut depth_source = DepthSource::new(
            ImageSource::Path(depth.clone()),
            service::read_intrinsics(&files, &intrinsics).unwrap(),
        );
        depth_source.base_from_camera = Some(service::read_matrix(&files, &base).unwrap());
        let input = SceneInput::new(ImageSource::Path(image.clone()))
            .with_segments(SegmentsSource::Path(segments.clone()))
            .with_depth(depth_source);
        let scene = session.prepare(input).unwrap();
        let answer = session
            .ask(&scene, &Question::new("hammer_01", task))
            .unwrap();
        let embedded = serde_json::to_string_pretty(&answer.to_json().unwrap()).unwrap();
        assert!(untimed(&cli)["pose"]["base"].is_object(), "{cli}");
        assert_eq!(untimed(&embedded), untimed(&cli), "{task}");
    }
}

#[test]
fn typed_errors_name_what_is_wrong() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let demo = root.join("examples/demo");
    let config = FrameworkConfig {
        segmenter: SegmenterSpec::Given,
        recognizer: RecognizerSpec::MeanColour,
        ..FrameworkConfig::default()
    };
    let kb = KnowledgeBase::open(&KbSource::Dir(demo.join("kb"))).unwrap();
    let session =
        Session::new(Framework::new(&config, kb, &tog_weights::Resolver::new(None)).unwrap());
    let input = SceneInput::new(ImageSource::Path(demo.join("scene.png")))
        .with_segments(SegmentsSource::Path(demo.join("segments")));
    let scene = session.prepare(input).unwrap();
    let e = session
        .ask(&scene, &Question::new("wrench_02", "handover"))
        .unwrap_err();
    assert!(
        matches!(&e, service::ServiceError::UnknownObject { object, .. } if object == "wrench_02"),
        "{e}"
    );
    assert_eq!(e.kind(), service::ErrorKind::UnknownObject);
    assert_eq!(e.kind().http_status(), 422);
    let e = session
        .ask(&scene, &Question::new("hammer_01", "juggling"))
        .unwrap_err();
    assert!(
        matches!(e, service::ServiceError::UnknownTask { .. }),
        "{e}"
    );
    assert!(e.chain().contains("known tasks"), "{}", e.chain());
    let e = session.scene("never-sent").unwrap_err();
    assert_eq!(e.kind(), service::ErrorKind::UnknownScene);
    let e = session
        .prepare(SceneInput::new(ImageSource::Path(demo.join("kb"))))
        .unwrap_err();
    assert!(
        matches!(&e, service::ServiceError::BadInput { field: service::Field::Image, message } if message.contains("a folder")),
        "{e}"
    );
    // The JSON protocol of `tog serve`, in-process.
    let body = serde_json::json!({
        "id": 7, "image": demo.join("scene.png"), "segments": demo.join("segments"),
        "scene_id": "s", "queries": [{"object": "hammer_01", "task": "handover"}],
    });
    let r = session.respond(body.to_string().as_bytes()).to_json();
    assert_eq!(r["id"], 7);
    assert!(r["results"][0]["grasp"].is_object(), "{r}");
    assert_eq!(session.cached_scenes(), 1);
    let r =
        session.respond(br#"{"scene_id": "s", "queries": [{"object": "x", "task": "handover"}]}"#);
    assert_eq!(r.error_kind(), Some(service::ErrorKind::UnknownObject));
}

/// Lets `segment` through only when the gate is open, for images whose
/// first pixel is the marker; other images pass at once.
struct GatedSegmenter {
    inner: tog_engine::pipeline::fixed::FixedSegmenter,
    gate: std::sync::Arc<(std::sync::Mutex<bool>, std::sync::Condvar)>,
}

const MARKER: image::Rgb<u8> = image::Rgb([1, 2, 3]);

impl tog_engine::stages::Segmenter for GatedSegmenter {
    fn name(&self) -> &str {
        "gated"
    }
    fn segment(
        &self,
        image: &image::RgbImage,
    ) -> tog_engine::Result<tog_engine::stages::StageOutput<Vec<tog_engine::types::Segment>>> {
        if *image.get_pixel(0, 0) == MARKER {
            let (open, changed) = &*self.gate;
            let mut open = open.lock().unwrap();
            while !*open {
                open = changed.wait(open).unwrap();
            }
        }
        self.inner.segment(image)
    }
}

#[test]
fn a_scene_prepared_ahead_is_waited_for_while_other_scenes_are_answered() {
    use std::sync::{Arc, Condvar, Mutex};
    use std::time::{Duration, Instant};
    use tog_engine::framework::FrameworkBuilder;
    use tog_engine::service::{ScenePreparer, SceneState};

    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/demo");
    let scene_png = demo.join("scene.png");
    let image = image::open(&scene_png).unwrap().to_rgb8();
    let (w, h) = image.dimensions();
    let masks = service::read_segments(
        &PathPolicy::default(),
        SegmentsSource::Path(demo.join("segments")),
        w as usize,
        h as usize,
    )
    .unwrap();
    let gate = Arc::new((Mutex::new(false), Condvar::new()));
    let config = FrameworkConfig {
        recognizer: RecognizerSpec::MeanColour,
        ..FrameworkConfig::default()
    };
    let kb = KnowledgeBase::open(&KbSource::Dir(demo.join("kb"))).unwrap();
    let framework = FrameworkBuilder::new(config, kb)
        .segmenter(Box::new(GatedSegmenter {
            inner: tog_engine::pipeline::fixed::FixedSegmenter { masks },
            gate: gate.clone(),
        }))
        .build(&tog_weights::Resolver::new(None))
        .unwrap();
    let session = Arc::new(Session::new(framework));
    let preparer = ScenePreparer::start(session.clone()).unwrap();
    let q = Question::new("hammer_01", "handover");

    let mut marked = image.clone();
    marked.put_pixel(0, 0, MARKER);
    let id = preparer
        .submit(
            Some("slow".into()),
            SceneInput::new(ImageSource::Rgb(marked)),
        )
        .unwrap();
    assert_eq!(id, "slow");
    let until = Instant::now() + Duration::from_secs(30);
    while session.scene_state("slow").map(|s| s.0) != Some(SceneState::Preparing) {
        assert!(Instant::now() < until, "{:?}", session.scene_state("slow"));
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(preparer.preparing());
    // The same id cannot be submitted again while it is pending.
    let e = preparer
        .submit(
            Some("slow".into()),
            SceneInput::new(ImageSource::Rgb(image.clone())),
        )
        .unwrap_err();
    assert!(e.to_string().contains("still being prepared"), "{e}");
    // Another scene is prepared and answered meanwhile.
    let other = session
        .prepare(SceneInput::new(ImageSource::Path(scene_png.clone())))
        .unwrap();
    let inline = session.ask(&other, &q).unwrap();
    assert!(inline.record.grasp.is_some());
    assert_eq!(
        session.scene_state("slow").map(|s| s.0),
        Some(SceneState::Preparing)
    );
    // A question on the pending scene waits for it.
    let (tx, rx) = std::sync::mpsc::channel();
    let waiter = {
        let (session, q) = (session.clone(), q.clone());
        std::thread::spawn(move || {
            let scene = session.scene("slow").unwrap();
            tx.send(session.ask(&scene, &q).unwrap()).unwrap();
        })
    };
    assert!(
        rx.recv_timeout(Duration::from_millis(300)).is_err(),
        "answered before the scene was prepared"
    );
    *gate.0.lock().unwrap() = true;
    gate.1.notify_all();
    let answer = rx.recv_timeout(Duration::from_secs(30)).unwrap();
    waiter.join().unwrap();
    assert_eq!(answer.record.grasp, inline.record.grasp);
    assert_eq!(
        session.scene_state("slow").map(|s| s.0),
        Some(SceneState::Ready)
    );
    // The thread marks itself idle just after it hands the scene over.
    let until = Instant::now() + Duration::from_secs(10);
    while preparer.preparing() {
        assert!(Instant::now() < until, "the preparing thread stays busy");
        std::thread::sleep(Duration::from_millis(5));
    }
}
