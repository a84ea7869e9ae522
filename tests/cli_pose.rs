//! `tog pose` through the binary: hand-computed pose, base frame, errors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use image::{ImageBuffer, Luma};
use serde_json::Value;

fn tog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tog"))
        .args(args)
        .output()
        .unwrap()
}

fn fixture(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/engine")
        .join(name)
        .to_str()
        .unwrap()
        .to_string()
}

fn depth_png(dir: &Path, value: u16) -> String {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(640, 480, Luma([value]));
    let p = dir.join(format!("depth_{value}.png"));
    img.save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

fn close(v: &Value, want: &[f64]) {
    let got: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(got.len(), want.len());
    for (a, b) in got.iter().zip(want) {
        assert!((a - b).abs() < 1e-9, "{got:?} vs {want:?}");
    }
}

#[test]
fn pose_json_matches_the_hand_computation() {
    let dir = tempfile::tempdir().unwrap();
    let depth = depth_png(dir.path(), 1000);
    let out = tog(&[
        "pose",
        "--grasp",
        &fixture("grasp.json"),
        "--depth",
        &depth,
        "--intrinsics",
        &fixture("intrinsics.json"),
        "--base-from-camera",
        &fixture("base_from_camera.json"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    // X = 60/600, Y = 50/500, Z = 1000 × 0.001; width = 60/600 m.
    close(&v["camera"]["position_m"], &[0.1, 0.1, 1.0]);
    close(&v["camera"]["quaternion_xyzw"], &[0.0, 0.0, 0.0, 1.0]);
    close(&v["base"]["position_m"], &[0.6, -0.1, 0.2]);
    close(&v["base"]["approach"], &[0.0, 0.0, -1.0]);
    assert!((v["width_m"].as_f64().unwrap() - 0.1).abs() < 1e-12);
    // --depth-scale: the same raw depth in 0.1 mm units.
    let out = tog(&[
        "pose",
        "--grasp",
        &fixture("grasp.json"),
        "--depth",
        &depth,
        "--intrinsics",
        &fixture("intrinsics.json"),
        "--depth-scale",
        "0.0001",
    ]);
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
    let depth = depth_png(dir.path(), 2000);
    let out = tog(&[
        "pose",
        "--grasp",
        trace.to_str().unwrap(),
        "--depth",
        &depth,
        "--intrinsics",
        &fixture("intrinsics.json"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    close(&v["camera"]["position_m"], &[0.2, 0.2, 2.0]);
}

#[test]
fn pose_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let holes = depth_png(dir.path(), 0);
    let out = tog(&[
        "pose",
        "--grasp",
        &fixture("grasp.json"),
        "--depth",
        &holes,
        "--intrinsics",
        &fixture("intrinsics.json"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no valid depth") && err.contains("(380, 290)"),
        "{err}"
    );
    assert!(out.stdout.is_empty());

    // An 8-bit PNG is refused.
    let eight = dir.path().join("d8.png");
    image::GrayImage::from_pixel(4, 4, Luma([9]))
        .save(&eight)
        .unwrap();
    let out = tog(&[
        "pose",
        "--grasp",
        &fixture("grasp.json"),
        "--depth",
        eight.to_str().unwrap(),
        "--intrinsics",
        &fixture("intrinsics.json"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("16-bit"));

    // A null grasp (pipeline found none) and a missing file.
    let null = dir.path().join("null.json");
    std::fs::write(&null, r#"{"grasp": null}"#).unwrap();
    let depth = depth_png(dir.path(), 1000);
    let out = tog(&[
        "pose",
        "--grasp",
        null.to_str().unwrap(),
        "--depth",
        &depth,
        "--intrinsics",
        &fixture("intrinsics.json"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("null"));
    let out = tog(&[
        "pose",
        "--grasp",
        "/nonexistent/g.json",
        "--depth",
        &depth,
        "--intrinsics",
        &fixture("intrinsics.json"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/g.json"));
    // Usage error: clap exits 2.
    assert_eq!(tog(&["pose"]).status.code(), Some(2));
}
