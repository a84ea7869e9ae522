//! The three frameworks of the paper on the mini dataset with the tiny test
//! checkpoints of their networks, through the binary: shared by
//! `cli_eval_frameworks` and `cli_report`.

use std::path::Path;

use serde_json::Value;

use super::{fixture_path, ok, p, tog};

/// Writes a small mini dataset (4 scenes, 160×120) into `dir`.
pub fn mini(dir: &Path) {
    ok(&tog(&[
        "dataset",
        "mini",
        p(dir),
        "--scenes",
        "4",
        "--seed",
        "5",
        "--width",
        "160",
        "--height",
        "120",
    ]));
}

pub fn fx(rel: &str) -> String {
    fixture_path(rel).display().to_string()
}

/// AffCorrs on the tiny DINO of `tests/fixtures/affcorrs/whole` (12 blocks
/// and 6 heads of width 8, as AffCorrs' block 11 and saliency heads need),
/// at load size 128 with fewer clusters so that a run takes seconds
/// (`scratch` holds the settings file).
pub fn affcorrs_flags(scratch: &Path) -> Vec<String> {
    let settings = scratch.join("affcorrs.json");
    std::fs::write(
        &settings,
        r#"{"load_size": 128, "matching": {"n_kq": 5, "n_kt": 20, "n_kt_bg": 10}}"#,
    )
    .unwrap();
    vec![
        "--affordance".into(),
        "affcorrs".into(),
        "--dino-checkpoint".into(),
        fx("affcorrs/whole/dino.safetensors"),
        "--dino-config".into(),
        fx("affcorrs/whole/config.json"),
        "--affcorrs-config".into(),
        p(&settings).into(),
    ]
}

/// The stage flags of `framework` with the tiny checkpoints (`scratch` holds class lists).
pub fn framework_flags(framework: &str, scratch: &Path) -> Vec<String> {
    let mut f: Vec<String> = vec![
        "--framework".into(),
        framework.into(),
        "--sam-checkpoint".into(),
        fx("sam/tiny_sam.safetensors"),
        "--sam-config".into(),
        fx("sam/tiny_sam_config.json"),
        "--sam-points-per-side".into(),
        "8".into(),
    ];
    let arch = fx("resnet/bottleneck.json");
    match framework {
        "binary-tog" => {
            f.extend(["--weights-dir".into(), fx("clip/tiny")]);
            f.extend(affcorrs_flags(scratch));
        }
        "os-tog" => {
            f.extend([
                "--nnet-checkpoint".into(),
                fx("resnet/bottleneck_os_tog.pth"),
                "--key-map".into(),
                "os-tog".into(),
                "--resnet-arch".into(),
                arch,
            ]);
            f.extend(affcorrs_flags(scratch));
        }
        "standard-tog" => {
            // Five classes for the five outputs of the tiny classifier: the
            // mini dataset's other categories are unknown to it.
            let classes = scratch.join("classes.txt");
            std::fs::write(&classes, "hammer\nspoon\nspatula\nscrewdriver\npeeler\n").unwrap();
            let affs = scratch.join("affordances.txt");
            std::fs::write(&affs, "blade\ngrasp\nhead\n").unwrap();
            f.extend([
                "--classifier-checkpoint".into(),
                fx("resnet/bottleneck.pth"),
                "--classes".into(),
                p(&classes).into(),
                "--resnet-arch".into(),
                arch,
                "--maskrcnn-checkpoint".into(),
                fx("maskrcnn/model_legacy.pth"),
                "--maskrcnn-config".into(),
                fx("maskrcnn/config.json"),
                "--maskrcnn-classes".into(),
                p(&affs).into(),
                "--maskrcnn-min-score".into(),
                "0.0".into(),
                "--s2anet-checkpoint".into(),
                fx("s2anet/tiny.pth"),
                "--s2anet-config".into(),
                fx("s2anet/tiny.json"),
            ]);
        }
        other => panic!("no flags for {other}"),
    }
    f
}

/// `tog eval` of `framework` on the mini dataset in `data` into `out`.
pub fn eval(data: &Path, out: &Path, framework: &str, extra: &[&str]) -> std::process::Output {
    let split = data.join("test_category");
    let kb = data.join("reference/annotations.json");
    let flags = framework_flags(framework, data);
    let mut args: Vec<&str> = vec![
        "eval",
        "--split",
        p(&split),
        "--kb-td-tog",
        p(&kb),
        "--out",
        p(out),
    ];
    args.extend(flags.iter().map(String::as_str));
    args.extend_from_slice(extra);
    tog(&args)
}

pub fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}
