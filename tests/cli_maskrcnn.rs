//! `tog predict` with Mask R-CNN stages (the tiny torchvision-checked detector
//! of tests/fixtures/maskrcnn): `--segmenter maskrcnn` and Standard-TOG's
//! `--affordance maskrcnn`, and the errors of missing flags and files.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};

use common::{fails_with, fixture_path, mask_png, ok_json, p, strs, tog, Rect};

struct Fixture {
    _tmp: tempfile::TempDir,
    scene: PathBuf,
    kb: PathBuf,
    classes: PathBuf,
}

fn mrcnn(f: &str) -> String {
    fixture_path(&format!("maskrcnn/{f}")).display().to_string()
}

/// The detector's first fixture image as the scene, and a knowledge base whose
/// hammer reference is a rectangle of the same image.
fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let scene = PathBuf::from(mrcnn("image_0.png"));
    const OBJECT: Rect = [20, 20, 140, 100];
    const GRASP: Rect = [20, 20, 80, 100];
    mask_png(&dir.join("object.png"), 160, 120, &[OBJECT]);
    mask_png(&dir.join("grasp.png"), 160, 120, &[GRASP]);
    let kb = dir.join("kb");
    let out = tog(&[
        "kb",
        "add",
        p(&kb),
        "--key",
        "hammer_01",
        "--image",
        p(&scene),
        "--mask",
        p(&dir.join("object.png")),
        "--affordance",
        &format!("grasp={}", p(&dir.join("grasp.png"))),
        "--description",
        "a hammer",
    ]);
    assert!(
        out.status.success(),
        "kb add: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Label 2 is the class the random fixture detector finds most.
    let classes = dir.join("classes.txt");
    std::fs::write(&classes, "blade\ngrasp\nhead\n").unwrap();
    Fixture {
        _tmp: tmp,
        scene,
        kb: kb.clone(),
        classes,
    }
}

/// `tog predict` of the fixture's hammer for hitting, then `extra`.
fn predict_args<'a>(f: &'a Fixture, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "predict",
        "--image",
        p(&f.scene),
        "--kb",
        p(&f.kb),
        "--object",
        "hammer_01",
        "--task",
        "hitting",
        "--recognizer",
        "mean-colour",
    ];
    args.extend_from_slice(extra);
    args
}

fn predict(f: &Fixture, extra: &[&str]) -> std::process::Output {
    let args = predict_args(f, extra);
    tog(&args)
}

fn seg_flags() -> Vec<String> {
    vec![
        "--segmenter".into(),
        "maskrcnn".into(),
        "--seg-maskrcnn-checkpoint".into(),
        mrcnn("model.safetensors"),
        "--seg-maskrcnn-config".into(),
        mrcnn("config.json"),
    ]
}

fn aff_flags(classes: &Path) -> Vec<String> {
    vec![
        "--affordance".into(),
        "maskrcnn".into(),
        "--maskrcnn-checkpoint".into(),
        mrcnn("model_legacy.pth"),
        "--maskrcnn-config".into(),
        mrcnn("config.json"),
        "--maskrcnn-classes".into(),
        classes.display().to_string(),
        "--maskrcnn-min-score".into(),
        "0.0".into(),
    ]
}

#[test]
fn standard_tog_affordances_and_maskrcnn_segments_run_end_to_end() {
    let f = fixture();
    let mut flags = seg_flags();
    flags.extend(aff_flags(&f.classes));
    let v = ok_json(&predict(&f, &strs(&flags)));
    assert_eq!(v["stages"]["affordance"], "maskrcnn", "{v}");
    assert!(
        v["summary"]["segments_raw"].as_u64().unwrap() > 0,
        "{}",
        v["summary"]
    );
    assert_eq!(
        v["weights"].as_array().unwrap().len(),
        2,
        "{}",
        v["weights"]
    );
}

#[test]
fn maskrcnn_flags_and_files_are_checked() {
    let f = fixture();
    let seg = seg_flags();
    let mut no_ckpt = seg.clone();
    no_ckpt.extend(["--affordance".into(), "maskrcnn".into()]);
    fails_with(&predict(&f, &strs(&no_ckpt)), &["--maskrcnn-checkpoint"]);
    let mut no_classes = seg.clone();
    no_classes.extend(["--affordance", "maskrcnn", "--maskrcnn-checkpoint"].map(String::from));
    no_classes.push(mrcnn("model.safetensors"));
    fails_with(&predict(&f, &strs(&no_classes)), &["--maskrcnn-classes"]);
    let five = f.classes.with_file_name("five.txt");
    std::fs::write(&five, "a\nb\nc\nd\ne\n").unwrap();
    let mut bad = seg.clone();
    bad.extend(aff_flags(&five));
    fails_with(
        &predict(&f, &strs(&bad)),
        &["five.txt", "lists 5 classes", "4 outputs"],
    );
    // With an empty hub cache and no weights dir, the COCO default cannot resolve.
    let empty = tempfile::tempdir().unwrap();
    let args = predict_args(
        &f,
        &[
            "--segmenter",
            "maskrcnn",
            "--affordance",
            "aligned-transfer",
        ],
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tog"))
        .args(&args)
        .env_remove("TOG_WEIGHTS_DIR")
        .env("HF_HUB_CACHE", empty.path())
        .env("HF_HOME", empty.path())
        .output()
        .unwrap();
    fails_with(
        &out,
        &[
            "tog weights pull maskrcnn-r50-fpn-coco",
            "--seg-maskrcnn-checkpoint",
        ],
    );
}
