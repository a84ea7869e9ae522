//! `tog pose` through the binary: hand-computed pose, base frame, errors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;
use std::process::Output;

use image::Luma;
use serde_json::Value;

use common::{depth_png, f64s, fails_with, fixture_path, ok_json, p, tog};

fn fixture(name: &str) -> String {
    p(&fixture_path("engine").join(name)).to_string()
}

fn depth(dir: &Path, value: u16) -> String {
    let path = depth_png(&dir.join(format!("depth_{value}.png")), 640, 480, value);
    p(&path).to_string()
}

/// `tog pose --grasp G --depth D --intrinsics <fixture>` plus `extra`.
fn pose(grasp: &str, depth: &str, extra: &[&str]) -> Output {
    let k = fixture("intrinsics.json");
    let mut args = vec![
        "pose",
        "--grasp",
        grasp,
        "--depth",
        depth,
        "--intrinsics",
        &k,
    ];
    args.extend_from_slice(extra);
    tog(&args)
}

fn close(v: &Value, want: &[f64]) {
    let got = f64s(v);
    assert_eq!(got.len(), want.len());
    for (a, b) in got.iter().zip(want) {
        assert!((a - b).abs() < 1e-9, "{got:?} vs {want:?}");
    }
}

#[test]
fn pose_json_matches_the_hand_computation() {
    let dir = tempfile::tempdir().unwrap();
    let depth = depth(dir.path(), 1000);
    let out = pose(
        &fixture("grasp.json"),
        &depth,
        &["--base-from-camera", &fixture("base_from_camera.json")],
    );
    let v = ok_json(&out);
    // X = 60/600, Y = 50/500, Z = 1000 × 0.001; width = 60/600 m.
    close(&v["camera"]["position_m"], &[0.1, 0.1, 1.0]);
    close(&v["camera"]["quaternion_xyzw"], &[0.0, 0.0, 0.0, 1.0]);
    close(&v["base"]["position_m"], &[0.6, -0.1, 0.2]);
    close(&v["base"]["approach"], &[0.0, 0.0, -1.0]);
    assert!((v["width_m"].as_f64().unwrap() - 0.1).abs() < 1e-12);
    // --depth-scale: the same raw depth in 0.1 mm units.
    let out = pose(&fixture("grasp.json"), &depth, &["--depth-scale", "0.0001"]);
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    close(&v["camera"]["position_m"], &[0.01, 0.01, 0.1]);
    assert!(v["base"].is_null());
}

#[test]
fn pose_accepts_a_trace_with_a_grasp_field() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("trace.json");
    let g: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("grasp.json")).unwrap()).unwrap();
    std::fs::write(
        &trace,
        serde_json::json!({"object": "x", "grasp": g}).to_string(),
    )
    .unwrap();
    let depth = depth(dir.path(), 2000);
    let out = pose(trace.to_str().unwrap(), &depth, &[]);
    let v = ok_json(&out);
    close(&v["camera"]["position_m"], &[0.2, 0.2, 2.0]);
}

#[test]
fn pose_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let holes = depth(dir.path(), 0);
    let out = pose(&fixture("grasp.json"), &holes, &[]);
    fails_with(&out, &["no valid depth", "(380, 290)"]);
    assert!(out.stdout.is_empty());

    // An 8-bit PNG is refused.
    let eight = dir.path().join("d8.png");
    image::GrayImage::from_pixel(4, 4, Luma([9]))
        .save(&eight)
        .unwrap();
    let out = pose(&fixture("grasp.json"), eight.to_str().unwrap(), &[]);
    fails_with(&out, &["16-bit"]);

    // A null grasp (pipeline found none) and a missing file.
    let null = dir.path().join("null.json");
    std::fs::write(&null, r#"{"grasp": null}"#).unwrap();
    let depth = depth(dir.path(), 1000);
    let out = pose(null.to_str().unwrap(), &depth, &[]);
    fails_with(&out, &["null"]);
    let out = pose("/nonexistent/g.json", &depth, &[]);
    fails_with(&out, &["/nonexistent/g.json"]);
    // Usage error: clap exits 2.
    assert_eq!(tog(&["pose"]).status.code(), Some(2));
}
