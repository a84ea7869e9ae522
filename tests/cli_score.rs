//! `tog score` and `tog eval` through the binary: the report of the parity
//! fixture, resumption after an interruption, and error messages.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;

use common::{fails_with, fixture_path, ok, p, read_json_file, stderr, tog};

fn fixture(name: &str) -> PathBuf {
    fixture_path("eval").join(name)
}

/// `tog score --annotations A --predictions P`.
fn score(annotations: &Path, predictions: &Path) -> Output {
    tog(&[
        "score",
        "--annotations",
        p(annotations),
        "--predictions",
        p(predictions),
    ])
}

#[test]
fn score_prints_markdown_and_writes_the_pycocotools_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let json_out = dir.path().join("r.json");
    let out = tog(&[
        "score",
        "--annotations",
        p(&fixture("category.annotations.json")),
        "--predictions",
        p(&fixture("category.predictions.jsonl")),
        "--json-out",
        p(&json_out),
    ]);
    ok(&out);
    let md = String::from_utf8_lossy(&out.stdout);
    assert!(md.contains("| Scenes | N | IoU | AP |"), "{md}");
    assert!(md.contains("| KC-KSC |"), "{md}");
    let report: Value = read_json_file(&json_out);
    let expected: Value = read_json_file(&fixture("category.expected.json"));
    let ap = report["segmentation"]["all"]["coco"]["ap"]
        .as_f64()
        .unwrap();
    let want = expected["segmentation"]["all"]["coco_class_agnostic"][0]
        .as_f64()
        .unwrap();
    assert!((ap - want).abs() < 1e-6, "{ap} vs {want}");
    let tog_acc = report["trial_metrics"]["all"]["tog_accuracy"]
        .as_f64()
        .unwrap();
    let want = expected["trial_metrics"]["all"]["tog_accuracy"]
        .as_f64()
        .unwrap();
    assert!((tog_acc - want).abs() < 1e-9);
    assert_eq!(report["split_kind"], "category");
}

fn split_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixture("category.annotations.json"),
        dir.path().join("annotations.json"),
    )
    .unwrap();
    dir
}

fn eval(split: &Path, out: &Path, limit: Option<&str>) -> Output {
    let mut args = vec![
        "eval",
        "--split",
        p(split),
        "--pipeline",
        "oracle",
        "--out",
        p(out),
    ];
    if let Some(l) = limit {
        args.extend(["--limit", l]);
    }
    tog(&args)
}

#[test]
fn interrupted_eval_resumes_to_the_same_report() {
    let split = split_dir();
    let full = tempfile::tempdir().unwrap();
    ok(&eval(split.path(), full.path(), None));
    let full_report = std::fs::read_to_string(full.path().join("report.json")).unwrap();
    let full_preds = std::fs::read_to_string(full.path().join("predictions.jsonl")).unwrap();

    // The oracle reaches every ground-truth metric.
    let r: Value = serde_json::from_str(&full_report).unwrap();
    let all = &r["trial_metrics"]["all"];
    assert_eq!(all["trials"], 67);
    assert_eq!(all["recognition_accuracy"], 1.0);
    assert_eq!(all["affordance_f1"], 1.0);
    assert_eq!(all["grasp_accuracy"], 1.0);
    assert_eq!(r["trials_predicted"], 67);

    // Stop after 7 trials, then cut the last record in half (a kill mid-write).
    let part = tempfile::tempdir().unwrap();
    ok(&eval(split.path(), part.path(), Some("7")));
    let preds = part.path().join("predictions.jsonl");
    let text = std::fs::read_to_string(&preds).unwrap();
    assert_eq!(text.lines().count(), 7);
    let partial: Value = read_json_file(&part.path().join("report.json"));
    assert_eq!(partial["trials_predicted"], 7);
    let cut = text.len() - text.lines().last().unwrap().len() / 2 - 1;
    std::fs::write(&preds, &text.as_bytes()[..cut]).unwrap();
    // Scoring the damaged file tolerates the truncated tail.
    let scored = score(&split.path().join("annotations.json"), &preds);
    ok(&scored);
    assert!(stderr(&scored).contains("line 7 is truncated"));
    // Resume in two steps.
    ok(&eval(split.path(), part.path(), Some("20")));
    let out = eval(split.path(), part.path(), None);
    ok(&out);
    assert!(stderr(&out).contains("26 already done"), "{}", stderr(&out));
    assert_eq!(
        std::fs::read_to_string(part.path().join("report.json")).unwrap(),
        full_report
    );
    assert_eq!(std::fs::read_to_string(&preds).unwrap(), full_preds);
    // A finished run resumed does nothing and reports the same.
    let again = eval(split.path(), part.path(), None);
    ok(&again);
    assert!(stderr(&again).contains("0 run now"));
    assert_eq!(
        std::fs::read_to_string(part.path().join("report.json")).unwrap(),
        full_report
    );
}

#[test]
fn malformed_predictions_name_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let preds = dir.path().join("p.jsonl");
    let good = std::fs::read_to_string(fixture("category.predictions.jsonl")).unwrap();
    let first = good.lines().next().unwrap();
    let mut bad: Value = serde_json::from_str(first).unwrap();
    bad["grasp"] =
        serde_json::json!({"cx": 1.0, "cy": 2.0, "w": 3.0, "h": "wide", "theta_rad": 0.0});
    std::fs::write(&preds, format!("{first}\n{bad}\n")).unwrap();
    let out = score(&fixture("category.annotations.json"), &preds);
    fails_with(&out, &["line 2", "grasp.h", "image 1"]);
}

#[test]
fn malformed_annotations_name_record_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds: Value = read_json_file(&fixture("category.annotations.json"));
    ds["annotations"][3]["grasps"][1] = serde_json::json!([10.0, 10.0, 5.0, 2.0]);
    let ann = dir.path().join("a.json");
    std::fs::write(&ann, ds.to_string()).unwrap();
    let out = score(&ann, &fixture("category.predictions.jsonl"));
    fails_with(&out, &["annotations[3] (id 4, image_id 4)", "grasps[1]"]);
}

/// Writes a one-scene split at `dir`: each object is a filled rectangle
/// `[x0, y0, x1, y1)` of one colour, with a `grasp` affordance on its left half.
fn write_rect_split(dir: &Path, objects: &[(&str, [u32; 4], [u8; 3])]) {
    let (w, h) = (96u32, 64u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([240, 240, 240]));
    let mut anns = Vec::new();
    let mut cats = Vec::new();
    let poly = |r: [u32; 4]| {
        let (a, b, c, d) = (
            r[0] as f64,
            r[1] as f64,
            r[2] as f64 - 1.0,
            r[3] as f64 - 1.0,
        );
        vec![a, b, c, b, c, d, a, d]
    };
    for (i, (name, r, c)) in objects.iter().enumerate() {
        for y in r[1]..r[3] {
            for x in r[0]..r[2] {
                img.put_pixel(x, y, image::Rgb(*c));
            }
        }
        let (cx, cy) = ((r[0] + r[2]) as f64 / 2.0, (r[1] + r[3]) as f64 / 2.0);
        cats.push(serde_json::json!({"id": i + 1, "name": name}));
        anns.push(serde_json::json!({
            "id": i + 1, "image_id": 1, "category_id": i + 1, "iscrowd": 0,
            "segmentation": [poly(*r)],
            "affordances": [{"aff_id": 1, "segmentation": [poly([r[0], r[1], (r[0] + r[2]) / 2, r[3]])]}],
            "grasps": [[cx, cy, 30.0, 8.0, 0.0]]
        }));
    }
    std::fs::create_dir_all(dir).unwrap();
    img.save(dir.join("scene.png")).unwrap();
    let ds = serde_json::json!({
        "images": [{"id": 1, "width": w, "height": h, "file_name": "scene.png"}],
        "categories": cats, "affordances": [{"id": 1, "name": "grasp"}], "annotations": anns
    });
    std::fs::write(dir.join("annotations.json"), ds.to_string()).unwrap();
}

#[test]
fn eval_runs_the_engine_baseline_against_a_td_tog_reference_kb() {
    let root = tempfile::tempdir().unwrap();
    let (red, blue) = ([200, 30, 30], [30, 40, 210]);
    // The reference split holds one single-object scene per subcategory; one
    // file is enough here (two objects, far apart).
    write_rect_split(
        &root.path().join("ref"),
        &[
            ("hammer_01", [4, 4, 40, 30], red),
            ("spoon_04", [50, 30, 90, 60], blue),
        ],
    );
    write_rect_split(
        &root.path().join("test"),
        &[
            ("spoon_04", [6, 6, 46, 30], blue),
            ("hammer_01", [52, 28, 88, 54], red),
        ],
    );
    let out = root.path().join("out");
    let (test_dir, ref_json) = (
        root.path().join("test"),
        root.path().join("ref/annotations.json"),
    );
    let args = [
        "eval",
        "--split",
        p(&test_dir),
        "--pipeline",
        "gt-segments-baseline",
        "--kb-td-tog",
        p(&ref_json),
        "--out",
        p(&out),
    ];
    let res = tog(&args);
    ok(&res);
    let r: Value = read_json_file(&out.join("report.json"));
    assert_eq!(r["trials"], 6);
    assert_eq!(r["trials_predicted"], 6);
    // Mean colour tells the two objects apart.
    assert_eq!(r["trial_metrics"]["all"]["recognition_accuracy"], 1.0);
    assert_eq!(r["segmentation"]["all"]["mean_best_iou"], 1.0);
    let preds = std::fs::read_to_string(out.join("predictions.jsonl")).unwrap();
    assert!(preds
        .lines()
        .all(|l| l.contains("\"pipeline\":\"gt-segments-baseline\"")));
    // Without a knowledge base the pipeline refuses to start.
    let bad = tog(&[
        "eval",
        "--split",
        p(&root.path().join("test")),
        "--pipeline",
        "gt-segments-baseline",
        "--out",
        p(&out),
    ]);
    fails_with(&bad, &["needs a knowledge base"]);
}
