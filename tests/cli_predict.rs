//! `tog predict` and `tog weights` through the binary, with no network and no
//! model weights: PNG / RLE segments, the mean-colour recognizer, the
//! aligned-transfer affordance baseline and the antipodal proposer.
//!
//! Documented behaviour under test: an object missing from the knowledge
//! base, an unknown task, unreadable inputs and missing weights exit 1 with
//! the reason on stderr and nothing on stdout; a scene with no segment (an
//! empty segments directory) exits 0 with `"grasp": null` and a
//! `no_segments` diagnostic.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{
    depth_png, f64s, fails_with, fixture_path, inside, ok_json, p, read_json_file, stderr,
    stdout_json, Rect,
};
use image::{GrayImage, Rgb, RgbImage};
use serde_json::{json, Value};
use tog_kernels::{BitMask, Rle};

const W: u32 = 240;
const H: u32 = 180;
const RED: [u8; 3] = [200, 30, 30];
const GREY: [u8; 3] = [120, 120, 120];
const BLUE: [u8; 3] = [30, 30, 200];

/// The scene's hammer: handle (the `grasp` affordance) and head; and a blue square.
const HANDLE: Rect = [30, 95, 130, 115];
const HEAD: Rect = [130, 80, 150, 130];
const SQUARE: Rect = [175, 20, 225, 70];

/// The knowledge-base hammer: same shape, elsewhere in its own image.
const KB_HANDLE: Rect = [20, 45, 120, 65];
const KB_HEAD: Rect = [120, 30, 140, 80];

fn tog(args: &[&str]) -> Output {
    tog_env(args, &[])
}

/// Runs the binary with an empty weights directory and hub cache (so no
/// weights can be found by accident) plus `env`.
fn tog_env(args: &[&str], env: &[(&str, &Path)]) -> Output {
    let empty = std::env::temp_dir().join("tog-cli-predict-no-weights");
    std::fs::create_dir_all(&empty).unwrap();
    let mut c = Command::new(env!("CARGO_BIN_EXE_tog"));
    c.args(args)
        .env_remove("TOG_WEIGHTS_DIR")
        .env("HF_HUB_CACHE", &empty)
        .env("HF_HOME", &empty);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn paint(img: &mut RgbImage, r: Rect, c: [u8; 3]) {
    for (x, y, px) in img.enumerate_pixels_mut() {
        if inside(r, x, y) {
            *px = Rgb(c);
        }
    }
}

fn mask_png(path: &Path, rects: &[Rect]) -> PathBuf {
    common::mask_png(path, W, H, rects)
}

fn bitmask(rects: &[Rect]) -> BitMask {
    BitMask::from_fn(W as usize, H as usize, |x, y| {
        rects.iter().any(|r| inside(*r, x as u32, y as u32))
    })
}

struct Fixture {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
    scene: PathBuf,
    kb: PathBuf,
    segments: PathBuf,
}

/// Writes the scene, its segment masks (square, hammer) and a one-entry
/// knowledge base made with `tog kb add`.
fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let mut scene = RgbImage::from_pixel(W, H, Rgb([235, 235, 235]));
    paint(&mut scene, HANDLE, RED);
    paint(&mut scene, HEAD, GREY);
    paint(&mut scene, SQUARE, BLUE);
    let scene_path = dir.join("scene.png");
    scene.save(&scene_path).unwrap();
    let segments = dir.join("segments");
    std::fs::create_dir_all(&segments).unwrap();
    mask_png(&segments.join("00_square.png"), &[SQUARE]);
    mask_png(&segments.join("01_hammer.png"), &[HANDLE, HEAD]);

    let mut kb_img = RgbImage::from_pixel(W, H, Rgb([235, 235, 235]));
    paint(&mut kb_img, KB_HANDLE, RED);
    paint(&mut kb_img, KB_HEAD, GREY);
    let src = dir.join("src");
    std::fs::create_dir_all(&src).unwrap();
    kb_img.save(src.join("hammer.png")).unwrap();
    mask_png(&src.join("object.png"), &[KB_HANDLE, KB_HEAD]);
    mask_png(&src.join("grasp.png"), &[KB_HANDLE]);
    let kb = dir.join("kb");
    let out = tog(&[
        "kb",
        "add",
        p(&kb),
        "--key",
        "hammer_01",
        "--image",
        p(&src.join("hammer.png")),
        "--mask",
        p(&src.join("object.png")),
        "--affordance",
        &format!("grasp={}", p(&src.join("grasp.png"))),
        "--description",
        "a red-handled hammer",
    ]);
    assert!(out.status.success(), "kb add: {}", stderr(&out));
    Fixture {
        _tmp: tmp,
        dir,
        scene: scene_path,
        kb,
        segments,
    }
}

/// `tog predict --image <scene> --kb <kb> --object OBJECT --task TASK`.
fn question<'a>(f: &'a Fixture, object: &'a str, task: &'a str) -> Vec<&'a str> {
    vec![
        "predict",
        "--image",
        p(&f.scene),
        "--kb",
        p(&f.kb),
        "--object",
        object,
        "--task",
        task,
    ]
}

fn predict(f: &Fixture, segments: &Path, task: &str, extra: &[&str]) -> Output {
    let mut args = question(f, "hammer_01", task);
    args.extend(["--segments", p(segments), "--recognizer", "mean-colour"]);
    args.extend_from_slice(extra);
    tog(&args)
}

/// A successful `hitting` prediction on the fixture's segments, plus `extra`.
fn hitting(f: &Fixture, extra: &[&str]) -> Value {
    ok_json(&predict(f, &f.segments, "hitting", extra))
}

fn grasp_centre(v: &Value) -> (f64, f64) {
    let g = &v["grasp"];
    (g["cx"].as_f64().unwrap(), g["cy"].as_f64().unwrap())
}

#[test]
fn offline_predict_grasps_the_handle_for_hitting() {
    let f = fixture();
    let viz = f.dir.join("viz");
    let trace_path = f.dir.join("trace.json");
    let v = hitting(&f, &["--viz", p(&viz), "--trace-out", p(&trace_path)]);

    assert_eq!(
        v["stages"],
        json!({"segmenter": "given-masks", "recognizer": "mean-colour",
               "affordance": "aligned-transfer", "proposer": "antipodal"})
    );
    let s = &v["summary"];
    assert_eq!(s["segments_raw"], 2);
    assert_eq!(s["segments_kept"], 2);
    assert_eq!(s["recognition"]["chosen_raw_index"], 1, "the hammer mask");
    assert_eq!(s["selection"], "task_region");
    assert!(s["in_region"].as_u64().unwrap() >= 1);

    // The hitting rule is `grasp`: the task region is the handle.
    let (cx, cy) = grasp_centre(&v);
    assert!(
        inside(HANDLE, cx.floor() as u32, cy.floor() as u32),
        "grasp centre ({cx}, {cy}) is not on the handle {HANDLE:?}"
    );
    let area = s["task_region_area"].as_u64().unwrap();
    assert!(area > 0 && area <= u64::from((HANDLE[2] - HANDLE[0]) * (HANDLE[3] - HANDLE[1])));
    assert_eq!(v["pose"], Value::Null);

    // The full trace: same grasp; the task region (COCO RLE) holds its centre.
    let trace = read_json_file(&trace_path);
    assert_eq!(trace["grasp"], v["grasp"]);
    let region: tog_engine::types::mask_rle::Rle =
        serde_json::from_value(trace["task_region"].clone()).unwrap();
    let region = tog_engine::types::mask_rle::decode(&region).unwrap();
    assert!(region.get(cx.floor() as usize, cy.floor() as usize));
    assert_eq!(region.area(), area);

    // --viz wrote decodable PNGs.
    let written = v["viz"].as_array().unwrap();
    assert!(!written.is_empty());
    for w in written {
        let path = PathBuf::from(w.as_str().unwrap());
        assert!(path.starts_with(&viz));
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), (W, H));
    }
}

#[test]
fn handover_avoids_the_handle() {
    let f = fixture();
    let out = predict(&f, &f.segments, "handover", &[]);
    let v = ok_json(&out);
    // handover is `NOT grasp`: the region is the hammer minus its handle (the head).
    let (cx, cy) = grasp_centre(&v);
    assert!(
        inside(HEAD, cx.floor() as u32, cy.floor() as u32),
        "grasp centre ({cx}, {cy}) is not on the head {HEAD:?}: {v}"
    );
}

#[test]
fn rle_segments_give_the_same_result_as_png_masks() {
    let f = fixture();
    let square = Rle::encode(&bitmask(&[SQUARE])).unwrap();
    let hammer = tog_engine::types::mask_rle::encode(&bitmask(&[HANDLE, HEAD])).unwrap();
    // One compressed-string RLE, one uncompressed inside a `segmentation` record.
    let list = json!([
        {"size": [H, W], "counts": square.to_compressed()},
        {"segmentation": hammer, "predicted_iou": 0.9},
    ]);
    let rle_path = f.dir.join("segments.json");
    std::fs::write(&rle_path, list.to_string()).unwrap();
    let a = stdout_json(&predict(&f, &f.segments, "hitting", &[]));
    let b = predict(&f, &rle_path, "hitting", &[]);
    let b = ok_json(&b);
    assert_eq!(a["grasp"], b["grasp"]);
    assert_eq!(a["summary"], b["summary"]);

    // A wrong-size RLE names the file and the record.
    std::fs::write(
        &rle_path,
        json!([{"size": [10, 10], "counts": [100]}]).to_string(),
    )
    .unwrap();
    let bad = predict(&f, &rle_path, "hitting", &[]);
    fails_with(&bad, &["segments.json", "[0]"]);
}

#[test]
fn depth_and_intrinsics_add_the_robot_pose() {
    let f = fixture();
    let depth = f.dir.join("depth.png");
    depth_png(&depth, W, H, 500);
    let k = f.dir.join("k.json");
    std::fs::write(&k, r#"{"fx": 600, "fy": 500, "ppx": 120, "ppy": 90}"#).unwrap();
    let v = hitting(&f, &["--depth", p(&depth), "--intrinsics", p(&k)]);
    let (cx, cy) = grasp_centre(&v);
    let pos = f64s(&v["pose"]["camera"]["position_m"]);
    // Pinhole back-projection at 500 mm.
    let want = [(cx - 120.0) * 0.5 / 600.0, (cy - 90.0) * 0.5 / 500.0, 0.5];
    for (g, w) in pos.iter().zip(want) {
        assert!((g - w).abs() < 1e-9, "{pos:?} vs {want:?}");
    }
    assert_eq!(v["pose_error"], Value::Null);

    // No valid depth at the grasp: a null pose with the reason, exit 0.
    depth_png(&depth, W, H, 0);
    let v = hitting(&f, &["--depth", p(&depth), "--intrinsics", p(&k)]);
    assert_eq!(v["pose"], Value::Null);
    assert!(v["pose_error"].as_str().unwrap().contains("no valid depth"));
    assert!(v["grasp"].is_object());
}

#[test]
fn question_errors_exit_1_with_the_reason() {
    let f = fixture();
    let mut args: Vec<String> = question(&f, "wrench_02", "hitting")
        .into_iter()
        .chain(["--segments", p(&f.segments), "--recognizer", "mean-colour"])
        .map(|s| s.to_string())
        .collect();
    let run = |a: &[String]| tog(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let out = run(&args);
    assert!(out.stdout.is_empty());
    fails_with(&out, &["wrench_02", "hammer_01"]);

    args[6] = "hammer_01".into();
    args[8] = "juggling".into();
    let out = run(&args);
    fails_with(&out, &["unknown task \"juggling\"", "handover"]);

    // A mask whose size differs from the scene names the file.
    let bad = f.dir.join("bad_segments");
    std::fs::create_dir_all(&bad).unwrap();
    GrayImage::new(10, 10).save(bad.join("m.png")).unwrap();
    args[8] = "hitting".into();
    args[10] = p(&bad).into();
    let out = run(&args);
    fails_with(&out, &["m.png", "10x10"]);

    // Neither --segments nor --segmenter.
    let mut args = question(&f, "hammer_01", "hitting");
    args.extend(["--recognizer", "mean-colour"]);
    let out = tog(&args);
    fails_with(&out, &["--segmenter sam"]);
}

#[test]
fn an_empty_segments_dir_gives_a_null_grasp_with_diagnostics() {
    let f = fixture();
    let empty = f.dir.join("no_segments");
    std::fs::create_dir_all(&empty).unwrap();
    let out = predict(&f, &empty, "hitting", &[]);
    let v = ok_json(&out);
    assert_eq!(v["grasp"], Value::Null);
    assert_eq!(v["summary"]["segments_raw"], 0);
    let codes: Vec<&str> = v["diagnostics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["code"].as_str().unwrap())
        .collect();
    assert_eq!(codes, ["no_segments"]);
    assert!(stderr(&out).contains("holds no segment"));
}

#[test]
fn missing_weights_name_the_file_and_the_pull_command() {
    let f = fixture();
    let weights = f.dir.join("weights");
    std::fs::create_dir_all(&weights).unwrap();
    let base = question(&f, "hammer_01", "hitting");
    let mut clip = base.clone();
    clip.extend(["--segments", p(&f.segments), "--recognizer", "clip"]);
    let out = tog_env(&clip, &[("TOG_WEIGHTS_DIR", &weights)]);
    let msg = fails_with(
        &out,
        &["model.safetensors", "tog weights pull clip-vit-b32"],
    );
    assert!(msg.contains(p(&weights)), "names where it looked: {msg}");

    let mut sam = base.clone();
    sam.extend(["--segmenter", "sam", "--recognizer", "mean-colour"]);
    let out = tog(&sam);
    fails_with(&out, &["model.safetensors", "tog weights pull sam-vit-l"]);

    // A checkpoint that is not ViT-L: the error names a tensor and the file.
    let tiny = fixture_path("sam/tiny_sam.safetensors");
    sam.extend(["--sam-checkpoint", p(&tiny)]);
    let out = tog(&sam);
    fails_with(&out, &["tiny_sam.safetensors", "image_encoder."]);
}

fn v_models(out: &Output) -> Vec<Value> {
    ok_json(out)["models"].as_array().unwrap().clone()
}

#[test]
fn weights_list_and_verify() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tog(&["weights", "list", "--weights-dir", p(tmp.path())]);
    let v = ok_json(&out);
    let clip = v["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["id"] == "clip-vit-b32")
        .unwrap()
        .clone();
    assert_eq!(clip["repo"], "openai/clip-vit-base-patch32");
    assert_eq!(clip["resolved"]["model.safetensors"], Value::Null);

    let out = tog(&[
        "weights",
        "verify",
        "clip-vit-b32",
        "--weights-dir",
        p(tmp.path()),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stdout_json(&out)["ok"], false);

    let fx = fixture_path("clip/tiny");
    for f in ["model.safetensors", "tokenizer.json", "config.json"] {
        std::fs::copy(fx.join(f), tmp.path().join(f)).unwrap();
    }
    let out = tog(&[
        "weights",
        "verify",
        "clip-vit-b32",
        "--weights-dir",
        p(tmp.path()),
    ]);
    let v = ok_json(&out);
    assert_eq!(v["ok"], true);
    assert!(v["models"][0]["load"]["tensors_used"].as_u64().unwrap() > 0);

    // SAM entries carry the hub's SHA-256: a file with other content fails.
    let sam = v_models(&tog(&["weights", "list"]))
        .into_iter()
        .find(|m| m["id"] == "sam-vit-b")
        .unwrap();
    assert_eq!(sam["repo"], "facebook/sam-vit-base");
    let other = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixture_path("sam/tiny_sam_hf.safetensors"),
        other.path().join("model.safetensors"),
    )
    .unwrap();
    let out = tog(&[
        "weights",
        "verify",
        "sam-vit-b",
        "--weights-dir",
        p(other.path()),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let v = stdout_json(&out);
    assert_eq!(v["ok"], false);
    let file = &v["models"][0]["files"][0];
    assert_eq!(
        file["expected_sha256"],
        "892c410e496344e527255ccdcb2cb7244a609acb5389c7c4fdba1288f861c579"
    );
    assert_eq!(file["ok"], false);

    let out = tog(&["weights", "verify", "nope"]);
    fails_with(&out, &["unknown model id"]);
}

#[test]
fn usage_errors_exit_2() {
    let f = fixture();
    let mut base = question(&f, "hammer_01", "hitting");
    base.extend(["--recognizer", "mean-colour"]);
    let with = |extra: &[&str]| {
        let mut a = base.clone();
        a.extend_from_slice(extra);
        tog(&a)
    };
    // --segments and --segmenter exclude each other; --depth needs --intrinsics; one KB source.
    let both = with(&["--segments", p(&f.segments), "--segmenter", "sam"]);
    assert_eq!(both.status.code(), Some(2), "{}", stderr(&both));
    let depth = with(&["--segments", p(&f.segments), "--depth", "d.png"]);
    assert_eq!(depth.status.code(), Some(2), "{}", stderr(&depth));
    assert!(stderr(&depth).contains("--intrinsics"));
    let two_kbs = with(&["--segments", p(&f.segments), "--kb-os-tog", "x.json"]);
    assert_eq!(two_kbs.status.code(), Some(2), "{}", stderr(&two_kbs));
}

#[test]
fn clip_recognizer_runs_with_weights_from_the_weights_dir() {
    // The tiny random CLIP fixture has exactly the manifest's files of clip-vit-b32.
    let f = fixture();
    let tiny = fixture_path("clip/tiny");
    let mut args = question(&f, "hammer_01", "hitting");
    args.extend(["--segments", p(&f.segments), "--recognizer", "clip"]);
    let out = tog_env(&args, &[("TOG_WEIGHTS_DIR", &tiny)]);
    let v = ok_json(&out);
    assert_eq!(v["stages"]["recognizer"], "clip-zero-shot");
    assert_eq!(v["weights"][0]["id"], "clip-vit-b32");
    assert!(v["weights"][0]["tensors_used"].as_u64().unwrap() > 0);
    let scores = f64s(&v["summary"]["recognition"]["scores"]);
    assert_eq!(scores.len(), 2);
    assert!(
        (scores.iter().sum::<f64>() - 1.0).abs() < 1e-5,
        "softmax: {scores:?}"
    );
    // A random tiny CLIP may pick either segment: a grasp, or a null with the reason.
    assert!(v["grasp"].is_object() || !v["diagnostics"].as_array().unwrap().is_empty());
    assert!(!v["stage_notes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n.as_str().unwrap().contains("mean-colour")));
}

/// `tog predict --segments … --recognizer <which>` on the fixture, plus `extra`.
fn recognize_with(f: &Fixture, which: &str, extra: &[&str]) -> Output {
    let mut args = question(f, "hammer_01", "hitting");
    args.extend(["--segments", p(&f.segments), "--recognizer", which]);
    args.extend_from_slice(extra);
    tog(&args)
}

fn resnet_fixture(name: &str) -> String {
    fixture_path(&format!("resnet/{name}"))
        .display()
        .to_string()
}

/// `--recognizer nnet` on the tiny bottleneck N-net saved with os_tog's names.
fn trained_nnet(f: &Fixture) -> Output {
    let ckpt = resnet_fixture("bottleneck_os_tog.pth");
    let arch = resnet_fixture("bottleneck.json");
    recognize_with(
        f,
        "nnet",
        &[
            "--nnet-checkpoint",
            &ckpt,
            "--key-map",
            "os-tog",
            "--resnet-arch",
            &arch,
        ],
    )
}

#[test]
fn nnet_runs_a_trained_checkpoint_with_os_tog_names() {
    let f = fixture();
    let ckpt = resnet_fixture("bottleneck_os_tog.pth");
    let arch = resnet_fixture("bottleneck.json");
    let v = ok_json(&trained_nnet(&f));
    assert_eq!(v["stages"]["recognizer"], "nnet");
    let scores = f64s(&v["summary"]["recognition"]["scores"]);
    assert_eq!(scores.len(), 2);
    assert!(
        scores.iter().all(|s| *s <= 0.0 && *s >= -2.0),
        "scores are −L2 distances of unit vectors: {scores:?}"
    );
    assert_eq!(v["weights"][0]["files"][0], ckpt.as_str());
    // Without the key map the names do not match: the error says which flag fixes it.
    fails_with(
        &recognize_with(
            &f,
            "nnet",
            &["--nnet-checkpoint", &ckpt, "--resnet-arch", &arch],
        ),
        &["conv1.weight", "--key-map os-tog"],
    );
}

#[test]
fn nnet_without_a_checkpoint_needs_the_imagenet_weights() {
    let f = fixture();
    fails_with(
        &recognize_with(&f, "nnet", &[]),
        &["model.safetensors", "tog weights pull resnet50-tv2-in1k"],
    );
}

#[test]
fn classifier_needs_matching_classes_and_reports_unknown_categories() {
    let f = fixture();
    let ckpt = resnet_fixture("bottleneck.pth");
    let arch = resnet_fixture("bottleneck.json");
    fails_with(
        &recognize_with(&f, "classifier", &["--classifier-checkpoint", &ckpt]),
        &["--classes FILE"],
    );
    let four = f.dir.join("four.txt");
    std::fs::write(&four, "hammer\nmug\nknife\nspoon\n").unwrap();
    fails_with(
        &recognize_with(
            &f,
            "classifier",
            &[
                "--classifier-checkpoint",
                &ckpt,
                "--classes",
                p(&four),
                "--resnet-arch",
                &arch,
            ],
        ),
        &["5 output classes", "lists 4"],
    );
    // A class named by the entry's key (hammer_01) is known; one naming neither key,
    // subcategory nor category is not.
    let known = f.dir.join("known.json");
    std::fs::write(&known, r#"["mug", "hammer_01", "knife", "spoon", "pan"]"#).unwrap();
    let v = ok_json(&recognize_with(
        &f,
        "classifier",
        &[
            "--classifier-checkpoint",
            &ckpt,
            "--classes",
            p(&known),
            "--resnet-arch",
            &arch,
        ],
    ));
    assert_eq!(v["stages"]["recognizer"], "resnet-classifier");
    let scores = f64s(&v["summary"]["recognition"]["scores"]);
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)), "{scores:?}");
    let unknown = f.dir.join("unknown.json");
    std::fs::write(&unknown, r#"["mug", "cup", "knife", "spoon", "pan"]"#).unwrap();
    let v = ok_json(&recognize_with(
        &f,
        "classifier",
        &[
            "--classifier-checkpoint",
            &ckpt,
            "--classes",
            p(&unknown),
            "--resnet-arch",
            &arch,
        ],
    ));
    assert_eq!(v["grasp"], Value::Null);
    assert_eq!(
        v["diagnostics"][0]["code"], "recognizer_not_applicable",
        "{v}"
    );
    // Flags of another recognizer are refused rather than ignored.
    fails_with(
        &recognize_with(&f, "mean-colour", &["--classes", p(&unknown)]),
        &["--classes is only used with another --recognizer"],
    );
}

#[test]
fn an_unreadable_reference_image_is_an_error_naming_it() {
    let f = fixture();
    // Corrupt the stored reference image of hammer_01.
    let image = f.kb.join("entries/hammer_01/image.png");
    assert!(image.is_file(), "kb layout changed");
    std::fs::write(&image, b"not a png").unwrap();
    let out = trained_nnet(&f);
    fails_with(&out, &["hammer_01"]);
    assert!(out.stdout.is_empty());
}

#[test]
fn affcorrs_needs_dino_weights_and_auto_falls_back_with_a_note() {
    let f = fixture();
    fails_with(
        &predict(&f, &f.segments, "hitting", &["--affordance", "affcorrs"]),
        &["dino-vits8", "tog weights pull dino-vits8"],
    );
    let v = hitting(&f, &[]);
    assert_eq!(v["stages"]["affordance"], "aligned-transfer");
    assert!(
        v["stage_notes"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n.as_str().unwrap().contains("tog weights pull dino-vits8")),
        "{}",
        v["stage_notes"]
    );
    let v = hitting(&f, &["--affordance", "aligned-transfer"]);
    assert!(!v["stage_notes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n.as_str().unwrap().contains("dino-vits8")));
}
