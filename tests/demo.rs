//! The README's main-job command on the committed demo (examples/demo/):
//! it must keep working on a fresh clone, without weights.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

fn predict(task: &str) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_tog"))
        .current_dir(root)
        .args([
            "predict",
            "--image",
            "examples/demo/scene.png",
            "--kb",
            "examples/demo/kb",
            "--object",
            "hammer_01",
            "--task",
            task,
            "--segments",
            "examples/demo/segments",
            "--recognizer",
            "mean-colour",
        ])
        .output()
        .expect("run tog");
    assert!(
        out.status.success(),
        "tog predict failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

fn centre(v: &serde_json::Value) -> (f64, f64) {
    let g = &v["grasp"];
    (g["cx"].as_f64().expect("cx"), g["cy"].as_f64().expect("cy"))
}

/// The demo hammer lies horizontally: handle x 40..=146, y 150..=164; head
/// x 146..=170, y 128..=186 (tools/demo/make_demo.py). Its KB reference is
/// upright, so the pipeline must also find the 270° alignment.
#[test]
fn readme_demo_handover_grasps_the_head_and_hitting_the_handle() {
    let handover = predict("handover");
    let (x, y) = centre(&handover);
    assert!(
        (146.0..=171.0).contains(&x) && (128.0..=187.0).contains(&y),
        "handover grasp at ({x}, {y})"
    );
    assert_eq!(handover["summary"]["recognition"]["chosen"], 0);
    assert_eq!(handover["summary"]["alignment_deg"], 270.0);

    let hitting = predict("hitting");
    let (x, y) = centre(&hitting);
    assert!(
        (40.0..146.0).contains(&x) && (150.0..=165.0).contains(&y),
        "hitting grasp at ({x}, {y})"
    );
}
