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
