//! Faults found by probing `tog` as a new user (issue 23), through the
//! binary: a closed stdout on every command, checkpoints of NaN weights in
//! every network, Standard-TOG questions its Mask R-CNN cannot answer, the
//! recognizer's confidence, and the smaller command-line cases.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::frameworks::{affcorrs_flags, fx};
use common::{fails_with, fixture_path, ok, ok_json, p, stderr, tog};
use serde_json::Value;

fn demo(rel: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("examples/demo")
        .join(rel)
        .display()
        .to_string()
}

/// `tog predict` on the committed demo scene, with `extra` stage flags.
fn demo_predict(extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "predict",
        "--image",
        &demo("scene.png"),
        "--kb",
        &demo("kb"),
        "--object",
        "hammer_01",
        "--task",
        "handover",
    ]
    .map(String::from)
    .to_vec();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn run(args: &[String]) -> std::process::Output {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    tog(&a)
}

/// Runs `tog args` with its stdout a pipe whose reader is already gone (as
/// `tog … | head -c0` once head has exited) and `stdin` on its stdin.
fn closed_stdout(args: &[String], stdin: &[u8]) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tog"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    {
        use std::io::Write;
        let mut i = child.stdin.take().unwrap();
        // The server may exit before reading everything: ignore EPIPE here.
        let _ = i.write_all(stdin);
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_closed_stdout_ends_every_command_quietly() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let s = |x: &Path| p(x).to_string();
    // Inputs the commands below need: a mini dataset, an oracle run on it,
    // a demo trace and a grasp.
    let data = t.join("mini");
    ok(&tog(&[
        "dataset",
        "mini",
        p(&data),
        "--scenes",
        "2",
        "--seed",
        "1",
        "--width",
        "96",
        "--height",
        "72",
    ]));
    let split = data.join("test_category");
    let run_dir = t.join("run");
    ok(&tog(&[
        "eval",
        "--split",
        p(&split),
        "--pipeline",
        "oracle",
        "--out",
        p(&run_dir),
    ]));
    let parts: Vec<PathBuf> = (1..=2).map(|k| t.join(format!("part{k}"))).collect();
    for (k, part) in parts.iter().enumerate() {
        ok(&tog(&[
            "eval",
            "--split",
            p(&split),
            "--pipeline",
            "oracle",
            "--out",
            p(part),
            "--shard",
            &format!("{}/2", k + 1),
        ]));
    }
    // `tog report` compares framework runs: one on the tiny networks.
    let fw_dir = t.join("fw");
    ok(&common::frameworks::eval(&data, &fw_dir, "os-tog", &[]));
    let trace = t.join("trace.json");
    let mut predict = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    predict.extend(["--trace-out".into(), s(&trace)]);
    ok(&run(&predict));
    let grasp = fixture_path("engine/grasp.json");
    let depth = t.join("depth.png");
    common::depth_png(&depth, 640, 480, 800);
    let mask = t.join("m.png");
    common::mask_png(&mask, 32, 24, &[[4, 4, 20, 20]]);
    let img = t.join("i.png");
    image::RgbImage::from_pixel(32, 24, image::Rgb([90, 20, 20]))
        .save(&img)
        .unwrap();
    let predictions = run_dir.join("predictions.jsonl");
    let annotations = split.join("annotations.json");

    let mut queries = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    queries.drain(5..9);
    queries.extend(
        [
            "--query",
            "hammer_01:handover",
            "--query",
            "mug_01:handover",
        ]
        .map(String::from),
    );
    let sv = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<String>>();
    let commands: Vec<(Vec<String>, Vec<u8>)> = vec![
        (sv(&["kb", "list", &demo("kb")]), vec![]),
        (sv(&["kb", "check", &demo("kb")]), vec![]),
        (
            sv(&[
                "kb",
                "add",
                p(&t.join("kb2")),
                "--key",
                "thing_01",
                "--image",
                p(&img),
                "--mask",
                p(&mask),
                "--affordance",
                &format!("grasp={}", p(&mask)),
                "--description",
                "a thing",
            ]),
            vec![],
        ),
        (predict.clone(), vec![]),
        (queries, vec![]),
        (
            sv(&[
                "pose",
                "--grasp",
                p(&grasp),
                "--depth",
                p(&depth),
                "--intrinsics",
                &fx("engine/intrinsics.json"),
            ]),
            vec![],
        ),
        (
            sv(&[
                "viz",
                "--image",
                &demo("scene.png"),
                "--trace",
                p(&trace),
                "--out",
                p(&t.join("viz")),
            ]),
            vec![],
        ),
        (
            sv(&[
                "score",
                "--annotations",
                p(&annotations),
                "--predictions",
                p(&predictions),
                "--json-out",
                p(&t.join("score.json")),
            ]),
            vec![],
        ),
        (
            sv(&["report", p(&fw_dir), "--out", p(&t.join("report"))]),
            vec![],
        ),
        (
            sv(&[
                "eval",
                "--split",
                p(&split),
                "--pipeline",
                "oracle",
                "--out",
                p(&t.join("run2")),
            ]),
            vec![],
        ),
        (
            sv(&[
                "eval",
                "merge",
                "--split",
                p(&split),
                "--out",
                p(&t.join("merged")),
                p(&parts[0]),
                p(&parts[1]),
            ]),
            vec![],
        ),
        (
            sv(&[
                "dataset", "mini", p(&t.join("mini2")), "--scenes", "1", "--width", "64",
                "--height", "48",
            ]),
            vec![],
        ),
        (sv(&["weights", "list"]), vec![]),
        (
            sv(&["weights", "verify", "clip-vit-b32", "--weights-dir", p(t)]),
            vec![],
        ),
        (
            {
                let mut a = sv(&["serve", "--kb", &demo("kb"), "--segments", &demo("segments")]);
                a.extend(sv(&["--recognizer", "mean-colour"]));
                a
            },
            format!(
                "{{\"image\": {:?}, \"queries\": [{{\"object\": \"hammer_01\", \"task\": \"handover\"}}]}}\n",
                demo("scene.png")
            )
            .into_bytes(),
        ),
    ];
    for (args, stdin) in &commands {
        let out = closed_stdout(args, stdin);
        let err = stderr(&out);
        assert!(
            !err.contains("panicked") && out.status.code() != Some(101),
            "tog {args:?} panicked on a closed stdout: {err}"
        );
        assert!(
            !err.to_lowercase().contains("broken pipe"),
            "tog {args:?} talks about the pipe: {err}"
        );
        // `weights verify` fails here (no CLIP files in the folder): that
        // exit status is its answer, not the pipe's.
        let expected = if args[0] == "weights" && args[1] == "verify" {
            1
        } else {
            0
        };
        assert_eq!(out.status.code(), Some(expected), "tog {args:?}: {err}");
    }
    // Files a command was asked to write are written whole even so.
    let score: Value =
        serde_json::from_str(&std::fs::read_to_string(t.join("score.json")).unwrap()).unwrap();
    assert!(score.get("trials").is_some(), "{score}");
    assert!(t.join("kb2/kb.json").is_file());
}

/// A copy of the safetensors file `src` at `dst` with every f32 and f16 value NaN.
fn nan_copy(src: &Path, dst: &Path) {
    let mut bytes = std::fs::read(src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut touched = 0;
    for (name, t) in header.as_object().unwrap() {
        let nan: &[u8] = match t["dtype"].as_str() {
            Some("F32") => &[0x00, 0x00, 0xc0, 0x7f],
            Some("F16") => &[0x00, 0x7e],
            _ => continue,
        };
        if name == "__metadata__" {
            continue;
        }
        let (a, b) = (
            t["data_offsets"][0].as_u64().unwrap() as usize,
            t["data_offsets"][1].as_u64().unwrap() as usize,
        );
        for c in bytes[8 + n + a..8 + n + b].chunks_exact_mut(nan.len()) {
            c.copy_from_slice(nan);
        }
        touched += 1;
    }
    assert!(touched > 0, "{} has no float tensor", src.display());
    std::fs::write(dst, bytes).unwrap();
}

#[test]
fn nan_weights_are_an_error_in_every_network() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let nan = |rel: &str, name: &str| -> String {
        let dst = t.join(name);
        nan_copy(&fixture_path(rel), &dst);
        p(&dst).to_string()
    };
    let segs = demo("segments");
    let colour = ["--segments", segs.as_str(), "--recognizer", "mean-colour"];
    let clip_dir = t.join("clip");
    std::fs::create_dir_all(&clip_dir).unwrap();
    nan_copy(
        &fixture_path("clip/tiny/model.safetensors"),
        &clip_dir.join("model.safetensors"),
    );
    for f in ["tokenizer.json", "config.json"] {
        std::fs::copy(fixture_path("clip/tiny").join(f), clip_dir.join(f)).unwrap();
    }
    let mut dino = affcorrs_flags(t);
    let i = dino.iter().position(|a| a == "--dino-checkpoint").unwrap();
    dino[i + 1] = nan("affcorrs/whole/dino.safetensors", "nan_dino.safetensors");
    let sam = nan("sam/tiny_sam.safetensors", "nan_sam.safetensors");
    let resnet = nan("resnet/bottleneck.safetensors", "nan_resnet.safetensors");
    let maskrcnn = nan("maskrcnn/model.safetensors", "nan_maskrcnn.safetensors");
    let s2anet = nan("s2anet/tiny.safetensors", "nan_s2anet.safetensors");
    let classes = t.join("classes.txt");
    std::fs::write(&classes, "hammer\nmug\nknife\nspoon\npan\n").unwrap();
    let cases: Vec<(&str, Vec<String>, String)> = vec![
        (
            "sam",
            [
                "--segmenter",
                "sam",
                "--sam-checkpoint",
                &sam,
                "--sam-config",
                &fx("sam/tiny_sam_config.json"),
                "--sam-points-per-side",
                "4",
                "--recognizer",
                "mean-colour",
            ]
            .map(String::from)
            .to_vec(),
            sam.clone(),
        ),
        (
            "clip",
            [
                "--segments",
                &segs,
                "--recognizer",
                "clip",
                "--weights-dir",
                p(&clip_dir),
            ]
            .map(String::from)
            .to_vec(),
            "model.safetensors".into(),
        ),
        (
            "dino",
            colour.iter().map(|s| s.to_string()).chain(dino).collect(),
            "nan_dino.safetensors".into(),
        ),
        (
            "n-net",
            [
                "--segments",
                &segs,
                "--recognizer",
                "nnet",
                "--nnet-checkpoint",
                &resnet,
                "--resnet-arch",
                &fx("resnet/bottleneck.json"),
            ]
            .map(String::from)
            .to_vec(),
            resnet.clone(),
        ),
        (
            "classifier",
            [
                "--segments",
                &segs,
                "--recognizer",
                "classifier",
                "--classifier-checkpoint",
                &resnet,
                "--classes",
                p(&classes),
                "--resnet-arch",
                &fx("resnet/bottleneck.json"),
            ]
            .map(String::from)
            .to_vec(),
            resnet.clone(),
        ),
        (
            "mask r-cnn",
            [
                "--segmenter",
                "maskrcnn",
                "--seg-maskrcnn-checkpoint",
                &maskrcnn,
                "--seg-maskrcnn-config",
                &fx("maskrcnn/config.json"),
                "--recognizer",
                "mean-colour",
            ]
            .map(String::from)
            .to_vec(),
            maskrcnn.clone(),
        ),
        (
            "s2anet",
            colour
                .iter()
                .map(|s| s.to_string())
                .chain(
                    [
                        "--grasps",
                        "s2anet",
                        "--s2anet-checkpoint",
                        &s2anet,
                        "--s2anet-config",
                        &fx("s2anet/tiny.json"),
                    ]
                    .map(String::from),
                )
                .collect(),
            s2anet.clone(),
        ),
    ];
    for (network, flags, file) in cases {
        let refs: Vec<&str> = flags.iter().map(String::as_str).collect();
        let out = run(&demo_predict(&refs));
        let msg = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{network}: {msg}");
        assert!(
            msg.contains("NaN or infinite") && msg.contains(&file),
            "{network}: the error should name the non-finite weights and {file}: {msg}"
        );
    }
}

#[test]
fn a_pth_load_prints_no_backtrace_with_rust_backtrace_set() {
    let out = Command::new(env!("CARGO_BIN_EXE_tog"))
        .args(demo_predict(&[
            "--segments",
            &demo("segments"),
            "--recognizer",
            "mean-colour",
            "--grasps",
            "s2anet",
            "--s2anet-checkpoint",
            &fx("s2anet/tiny.pth"),
            "--s2anet-config",
            &fx("s2anet/tiny.json"),
        ]))
        .env("RUST_BACKTRACE", "1")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .unwrap();
    ok(&out);
    let err = stderr(&out);
    assert!(
        !err.contains("stack backtrace") && err.lines().count() < 10,
        "stderr: {err}"
    );
}

#[test]
fn recognition_reports_its_score_and_margin_and_can_refuse_a_low_score() {
    let base = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    let v = ok_json(&run(&base));
    let r = &v["summary"]["recognition"];
    let scores: Vec<f64> = r["scores"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let chosen = r["chosen"].as_u64().unwrap() as usize;
    let score = r["score"].as_f64().unwrap();
    assert_eq!(score, scores[chosen]);
    let runner_up = scores
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != chosen)
        .map(|(_, s)| *s)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((r["margin"].as_f64().unwrap() - (score - runner_up)).abs() < 1e-12);
    assert!(v["grasp"].is_object(), "{v}");

    // Above the best score: the object counts as absent, no grasp, exit 0.
    let mut strict = base.clone();
    strict.extend(["--min-recognition-score".into(), format!("{}", score + 1.0)]);
    let v = ok_json(&run(&strict));
    assert!(v["grasp"].is_null(), "{v}");
    let codes = common::diagnostic_codes(&v);
    assert!(codes.iter().any(|c| c == "target_not_found"), "{codes:?}");
    // At or below it: as without the flag.
    let mut lax = base;
    lax.extend(["--min-recognition-score".into(), format!("{}", score - 1.0)]);
    assert!(ok_json(&run(&lax))["grasp"].is_object());
}

#[test]
fn smaller_command_line_faults() {
    // --threads 0 is a usage error (exit 2), not silently accepted.
    let out = tog(&["--threads", "0", "kb", "list", &demo("kb")]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));

    // A JPEG named .png is read by its content.
    let tmp = tempfile::tempdir().unwrap();
    let jpeg = tmp.path().join("scene.png");
    image::open(demo("scene.png"))
        .unwrap()
        .to_rgb8()
        .save_with_format(&jpeg, image::ImageFormat::Jpeg)
        .unwrap();
    let mut args = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    args[2] = p(&jpeg).to_string();
    ok(&run(&args));

    // An unknown task asked with --query is reported as that --query.
    let mut q = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    q.drain(5..9);
    q.extend(["--query".into(), "mug_01:pouring".into()]);
    fails_with(&run(&q), &["--query \"mug_01:pouring\"", "unknown task"]);

    // A duplicate key in the knowledge base stops predict, as `kb check` does.
    let kb = tmp.path().join("kb");
    copy_dir(Path::new(&demo("kb")), &kb);
    let mut manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(kb.join("kb.json")).unwrap()).unwrap();
    let first = manifest["entries"][0].clone();
    manifest["entries"].as_array_mut().unwrap().push(first);
    std::fs::write(kb.join("kb.json"), manifest.to_string()).unwrap();
    assert_eq!(tog(&["kb", "check", p(&kb)]).status.code(), Some(1));
    let mut dup = demo_predict(&[
        "--segments",
        &demo("segments"),
        "--recognizer",
        "mean-colour",
    ]);
    dup[4] = p(&kb).to_string();
    fails_with(&run(&dup), &["duplicate", "hammer_01"]);

    // `tog pose` and `tog predict` name the depth window alike.
    let tmp2 = tempfile::tempdir().unwrap();
    let depth = tmp2.path().join("d.png");
    common::depth_png(&depth, 640, 480, 800);
    for flag in ["--depth-window", "--window"] {
        ok(&tog(&[
            "pose",
            "--grasp",
            &fx("engine/grasp.json"),
            "--depth",
            p(&depth),
            "--intrinsics",
            &fx("engine/intrinsics.json"),
            flag,
            "3",
        ]));
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

#[test]
fn standard_tog_on_the_readme_mini_dataset_finishes_with_not_applicable_trials() {
    // The README's mini dataset (6 scenes, seed 0, 640×480) asks "screwing",
    // whose affordance `screw` the tiny Mask R-CNN's classes lack.
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("M");
    ok(&tog(&[
        "dataset",
        "mini",
        p(&data),
        "--scenes",
        "6",
        "--seed",
        "0",
    ]));
    let out_dir = tmp.path().join("run");
    ok(&common::frameworks::eval(
        &data,
        &out_dir,
        "standard-tog",
        &[],
    ));
    let records = common::frameworks::lines(&out_dir.join("predictions.jsonl"));
    let aff: Vec<&Value> = records
        .iter()
        .filter(|r| {
            common::diagnostic_codes(r)
                .iter()
                .any(|c| c == "affordance_not_applicable")
        })
        .collect();
    assert!(!aff.is_empty(), "no trial needs a missing affordance");
    for r in &aff {
        assert_eq!(r["not_applicable"], true, "{r}");
        assert_eq!(r["task"], "screwing", "{r}");
    }
    let na = records
        .iter()
        .filter(|r| r["not_applicable"] == true)
        .count();
    let report = common::read_json_file(&out_dir.join("report.json"));
    assert_eq!(report["trials"].as_u64().unwrap() as usize, records.len());
    assert_eq!(
        report["trials_not_applicable"].as_u64().unwrap() as usize,
        na
    );
}
