//! `tog kb list|check|add` through the binary.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};

use image::RgbImage;
use serde_json::json;

use common::{ok_json, p, snapshot, stdout_json, tog};

const W: u32 = 12;
const H: u32 = 10;

fn rgb(path: &Path, w: u32, h: u32) -> PathBuf {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 9]))
        .save(path)
        .unwrap();
    path.to_path_buf()
}

fn mask(path: &Path, w: u32, h: u32, r: [u32; 4]) -> PathBuf {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    common::mask_png(path, w, h, &[r])
}

#[test]
fn add_then_list_and_check_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let kb = t.join("kb");
    let image = rgb(&t.join("in/mug.png"), W, H);
    let m = mask(&t.join("in/mug_mask.png"), W, H, [2, 2, 10, 8]);
    let g = mask(&t.join("in/mug_handle.png"), W, H, [2, 2, 4, 8]);
    let grasps = t.join("in/grasps.json");
    std::fs::write(
        &grasps,
        "[[3, 5, 6, 2, 1.2], {\"cx\": 7, \"cy\": 5, \"w\": 4, \"h\": 2, \"theta_rad\": 0}]",
    )
    .unwrap();
    let out = tog(&[
        "kb",
        "add",
        p(&kb),
        "--key",
        "mug_01",
        "--image",
        p(&image),
        "--mask",
        p(&m),
        "--affordance",
        &format!("grasp={}", p(&g)),
        "--grasps",
        p(&grasps),
        "--description",
        "a blue round mug",
        "--category",
        "mug",
    ]);
    let added = ok_json(&out);
    assert_eq!(added["added"], json!(true));
    assert_eq!(added["entry"]["mask"], json!("entries/mug_01/mask.png"));

    let out = tog(&["kb", "list", p(&kb)]);
    let listed = ok_json(&out);
    let entries = listed["entries"].as_array().unwrap();
    assert_eq!(entries.len(), 1);
    let e = &entries[0];
    assert_eq!(e["key"], json!("mug_01"));
    assert_eq!(e["category"], json!("mug"));
    assert_eq!(e["affordances"], json!(["grasp"]));
    assert_eq!(e["grasps"], json!(2));
    assert_eq!(e["description"], json!("a blue round mug"));
    assert_eq!(e["tasks"], json!(["transport", "handover"]));
    assert_eq!(listed["problems"], json!(0));
    assert_eq!(listed["tasks"].as_array().unwrap().len(), 21);

    let out = tog(&["kb", "check", p(&kb)]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout_json(&out)["ok"], json!(true));

    // A task override adding a rule with an unknown affordance is reported by check.
    let tasks = t.join("tasks.json");
    std::fs::write(
        &tasks,
        r#"[{"name": "pouring", "rule": "NOT spout", "categories": ["mug"]}]"#,
    )
    .unwrap();
    let out = tog(&["kb", "check", p(&kb), "--tasks", p(&tasks)]);
    assert_eq!(out.status.code(), Some(1));
    let problems = stdout_json(&out)["problems"].clone();
    assert_eq!(problems[0]["kind"], json!("unknown_task_affordance"));
    assert_eq!(problems[0]["file"], json!(p(&tasks)));
}

#[test]
fn check_lists_every_problem_and_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let kb = tmp.path().join("kb");
    rgb(&kb.join("a/image.png"), W, H);
    mask(&kb.join("a/mask.png"), W, H, [1, 1, 5, 5]);
    mask(&kb.join("a/wide.png"), W + 2, H, [1, 1, 5, 5]);
    mask(&kb.join("a/empty.png"), W, H, [0, 0, 0, 0]);
    let manifest = json!({"format": "tog-kb", "version": 1, "entries": [
        {"key": "a_01", "description": "d", "image": "a/missing.png", "mask": "a/mask.png"},
        {"key": "a_02", "description": "d", "image": "a/image.png", "mask": "a/wide.png"},
        {"key": "a_03", "description": "d", "image": "a/image.png", "mask": "a/mask.png",
         "affordances": {"sing": "a/mask.png", "grasp": "a/empty.png"}, "grasps": [[1, 1, 0, 1, 0]]},
        {"key": "a_03", "description": "d", "image": "a/image.png", "mask": "a/mask.png"}
    ]});
    std::fs::write(
        kb.join("kb.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    let before = snapshot(&kb);
    let out = tog(&["kb", "check", p(&kb)]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(snapshot(&kb), before);
    let report = stdout_json(&out);
    assert_eq!(report["ok"], json!(false));
    let got: Vec<(String, String, String)> = report["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let file = PathBuf::from(p["file"].as_str().unwrap());
            let rel = file
                .strip_prefix(&kb)
                .unwrap()
                .to_str()
                .unwrap()
                .to_string();
            (
                p["kind"].as_str().unwrap().into(),
                rel,
                p["field"].as_str().unwrap().into(),
            )
        })
        .collect();
    let want = [
        ("missing_file", "a/missing.png", "entries[0] (a_01).image"),
        ("size_mismatch", "a/wide.png", "entries[1] (a_02).mask"),
        (
            "unknown_affordance",
            "kb.json",
            "entries[2] (a_03).affordances.sing",
        ),
        (
            "empty_mask",
            "a/empty.png",
            "entries[2] (a_03).affordances.grasp",
        ),
        ("bad_grasp", "kb.json", "entries[2] (a_03).grasps[0]"),
        ("duplicate_key", "kb.json", "entries[3] (a_03).key"),
    ];
    let want: Vec<(String, String, String)> = want
        .iter()
        .map(|(a, b, c)| (a.to_string(), b.to_string(), c.to_string()))
        .collect();
    assert_eq!(got, want);
    // Each problem is also a line on stderr naming file and field.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("a/wide.png: entries[1] (a_02).mask: mask is 14x10"),
        "{stderr}"
    );
    // list still works and counts the problems.
    let out = tog(&["kb", "list", p(&kb)]);
    assert!(out.status.success());
    assert_eq!(stdout_json(&out)["problems"], json!(6));
    assert_eq!(snapshot(&kb), before);
}

#[test]
fn a_failing_add_leaves_the_kb_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let kb = t.join("kb");
    let image = rgb(&t.join("in/x.png"), W, H);
    let m = mask(&t.join("in/m.png"), W, H, [2, 2, 6, 6]);
    let ok = tog(&[
        "kb",
        "add",
        p(&kb),
        "--key",
        "x_01",
        "--image",
        p(&image),
        "--mask",
        p(&m),
        "--description",
        "x",
    ]);
    common::ok(&ok);
    let before = snapshot(&kb);
    let wrong = mask(&t.join("in/wrong.png"), W, H + 1, [2, 2, 6, 6]);
    let cases: Vec<Vec<String>> = vec![
        // duplicate key
        vec!["--key".into(), "x_01".into(), "--mask".into(), p(&m).into()],
        // mask size mismatch
        vec![
            "--key".into(),
            "x_02".into(),
            "--mask".into(),
            p(&wrong).into(),
        ],
        // unknown affordance
        vec![
            "--key".into(),
            "x_03".into(),
            "--mask".into(),
            p(&m).into(),
            "--affordance".into(),
            format!("fly={}", p(&m)),
        ],
        // missing mask file
        vec![
            "--key".into(),
            "x_04".into(),
            "--mask".into(),
            p(&t.join("none.png")).into(),
        ],
        // bad key
        vec![
            "--key".into(),
            "../evil".into(),
            "--mask".into(),
            p(&m).into(),
        ],
    ];
    for extra in cases {
        let mut args: Vec<String> = vec![
            "kb".into(),
            "add".into(),
            p(&kb).into(),
            "--image".into(),
            p(&image).into(),
            "--description".into(),
            "x".into(),
        ];
        args.extend(extra.iter().cloned());
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = tog(&refs);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{extra:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r = stdout_json(&out);
        assert_eq!(r["added"], json!(false), "{extra:?}");
        assert!(!r["problems"].as_array().unwrap().is_empty());
        assert_eq!(
            snapshot(&kb),
            before,
            "{extra:?} changed the knowledge base"
        );
    }
    // Bad usage is exit code 2 from clap, with nothing written.
    let out = tog(&["kb", "add", p(&kb), "--key", "y"]);
    assert_eq!(out.status.code(), Some(2));
    let out = tog(&["kb", "list"]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(snapshot(&kb), before);
}

#[test]
fn lists_os_tog_and_td_tog_sources() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    rgb(&t.join("db/pan.png"), W, H);
    mask(&t.join("db/pan_m.png"), W, H, [1, 1, 9, 9]);
    mask(&t.join("db/pan_g.png"), W, H, [1, 1, 3, 9]);
    let db = t.join("db.json");
    let v = json!({"objects": [{"name": "pan", "img_path": "db/pan.png", "mask_path": "db/pan_m.png",
                                "affordances": [{"name": "grasp", "mask_path": "db/pan_g.png"}]}],
                   "tasks": [{"name": "frying", "constraints": "grasp"}]});
    std::fs::write(&db, v.to_string()).unwrap();
    let out = tog(&["kb", "list", "--os-tog", p(&db)]);
    let l = ok_json(&out);
    assert_eq!(l["entries"][0]["key"], json!("pan"));
    assert_eq!(
        l["entries"][0]["tasks"],
        json!(["transport", "handover", "frying"])
    );

    rgb(&t.join("split/images/pan_02.png"), W, H);
    let coco = json!({
        "images": [{"id": 1, "width": W, "height": H, "file_name": "pan_02.png"}],
        "categories": [{"id": 1, "name": "pan_02", "supercategory": "pan"}],
        "affordances": [{"id": 1, "name": "grasp"}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1,
                         "segmentation": [[1, 1, 1, 8, 8, 8, 8, 1]],
                         "affordances": [{"aff_id": 1, "segmentation": [[1, 1, 1, 8, 3, 8, 3, 1]]}],
                         "grasps": [[2, 4, 5, 2, 0.1]]}]
    });
    let json_path = t.join("split/reference.json");
    std::fs::write(&json_path, coco.to_string()).unwrap();
    let images = t.join("split/images");
    let out = tog(&[
        "kb",
        "list",
        "--td-tog",
        p(&json_path),
        "--images",
        p(&images),
    ]);
    let l = ok_json(&out);
    assert_eq!(l["entries"][0]["key"], json!("pan_02"));
    assert_eq!(l["entries"][0]["category"], json!("pan"));
    assert_eq!(l["entries"][0]["grasps"], json!(1));
    // `--kb-images` as `tog predict` names it; `--images` (above) stays an alias.
    let out = tog(&[
        "kb",
        "check",
        "--td-tog",
        p(&json_path),
        "--kb-images",
        p(&images),
    ]);
    assert_eq!(
        stdout_json(&out)["ok"],
        json!(true),
        "{}",
        common::stderr(&out)
    );
    let help = String::from_utf8_lossy(&tog(&["kb", "check", "--help"]).stdout).into_owned();
    assert!(
        help.contains("--kb-images") && help.contains("images"),
        "{help}"
    );
    let out = tog(&["kb", "check", "--td-tog", p(&json_path)]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "images default to the JSON's directory"
    );
    assert_eq!(
        stdout_json(&out)["problems"][0]["kind"],
        json!("missing_file")
    );
}
