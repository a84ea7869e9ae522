//! `tog kb add` with masks from clicks, through the binary, with the tiny
//! trained SAM (`tests/fixtures/sam/tiny_sam.safetensors` and its
//! hyper-parameters `tiny_sam_config.json`, which engine/tests/kb_prompted.rs
//! checks against the tiny config of tog-sam's tests).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use image::{Rgb, RgbImage};
use serde_json::Value;
use tog_engine::adapters::sam::{load_sam, sam_config_from_json, SamConfig};
use tog_engine::kb::prompted::{segment_reference, Click, ClickPrompt, ObjectSource};
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_kernels::BitMask;

use common::{fixture_path, inside, ok, ok_json, p, snapshot, stderr, stdout_json, tog};

const W: u32 = 160;
const H: u32 = 120;

const HANDLE: [u32; 4] = [20, 59, 80, 71];
const HEAD: [u32; 4] = [80, 50, 92, 80];

/// A hammer (red handle, grey head) and a blue square on black, as a PNG.
fn scene(dir: &Path) -> (RgbImage, PathBuf) {
    let img = RgbImage::from_fn(W, H, |x, y| {
        if inside(HANDLE, x, y) {
            Rgb([200, 30, 30])
        } else if inside(HEAD, x, y) {
            Rgb([120, 120, 120])
        } else if inside([115, 20, 145, 50], x, y) {
            Rgb([30, 30, 200])
        } else {
            Rgb([0, 0, 0])
        }
    });
    let path = dir.join("hammer.png");
    img.save(&path).unwrap();
    (img, path)
}

struct Fx {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
    kb: PathBuf,
    image: RgbImage,
    image_path: PathBuf,
}

fn fx() -> Fx {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let (image, image_path) = scene(&dir);
    Fx {
        kb: dir.join("kb"),
        dir,
        image,
        image_path,
        _tmp: tmp,
    }
}

fn tiny_checkpoint() -> PathBuf {
    fixture_path("sam/tiny_sam.safetensors")
}

fn tiny_config_path() -> PathBuf {
    fixture_path("sam/tiny_sam_config.json")
}

/// `tog kb add KB --key KEY --image … --description … --sam-… tiny` + `extra`.
fn add(f: &Fx, key: &str, extra: &[&str]) -> Output {
    add_with_config(f, key, &tiny_config_path(), extra)
}

fn add_with_config(f: &Fx, key: &str, config: &Path, extra: &[&str]) -> Output {
    let ckpt = tiny_checkpoint();
    let mut args = vec![
        "kb",
        "add",
        p(&f.kb),
        "--key",
        key,
        "--image",
        p(&f.image_path),
        "--description",
        "a red hammer",
        "--category",
        "hammer",
        "--sam-checkpoint",
        p(&ckpt),
        "--sam-config",
        p(config),
    ];
    args.extend_from_slice(extra);
    tog(&args)
}

/// The clicks of the worked example: two on the hammer, one on the handle
/// for `grasp` with a negative one on the head.
const CLICKS: [&str; 8] = [
    "--object-point",
    "50,65",
    "--object-point",
    "86,65",
    "--affordance-point",
    "grasp=50,65",
    "--affordance-negative-point",
    "grasp=86,65",
];

/// What the library (whose masks engine/tests/kb_prompted.rs compares with
/// the predictor's) makes of `CLICKS`.
fn expected(f: &Fx, object: ObjectSource) -> (BitMask, BitMask) {
    let path = tiny_config_path();
    let text = std::fs::read_to_string(&path).unwrap();
    let cfg = sam_config_from_json(SamConfig::vit_l(), &text, &path).unwrap();
    let (sam, _) = load_sam(&[tiny_checkpoint()], &cfg).unwrap();
    let grasp = ClickPrompt {
        clicks: vec![Click::positive(50.0, 65.0), Click::negative(86.0, 65.0)],
        bbox: None,
    };
    let m = segment_reference(&sam, &f.image, &object, &[("grasp".into(), grasp)]).unwrap();
    (m.object, m.affordances[0].mask.mask.clone())
}

fn hammer_prompt() -> ObjectSource {
    ObjectSource::Prompt(ClickPrompt {
        clicks: vec![Click::positive(50.0, 65.0), Click::positive(86.0, 65.0)],
        bbox: None,
    })
}

/// `tog kb check` on the directory succeeds.
fn check_ok(kb: &Path) {
    let v = ok_json(&tog(&["kb", "check", p(kb)]));
    assert_eq!(v["ok"], true, "{v}");
}

/// A failed add: exit 1, the message names every fragment, the knowledge base unchanged.
fn rejected(out: &Output, before: &BTreeMap<PathBuf, Vec<u8>>, kb: &Path, fragments: &[&str]) {
    assert_eq!(out.status.code(), Some(1), "{}", stderr(out));
    let msg = stderr(out);
    for f in fragments {
        assert!(msg.contains(f), "{f:?} not in: {msg}");
    }
    assert_eq!(&snapshot(kb), before, "the knowledge base changed");
}

#[test]
fn clicks_with_yes_store_the_predicted_masks_and_kb_check_accepts_them() {
    let f = fx();
    let preview = f.dir.join("preview");
    let mut extra = CLICKS.to_vec();
    extra.extend(["--preview", p(&preview), "--yes"]);
    let out = add(&f, "hammer_01", &extra);
    let v = ok_json(&out);
    assert_eq!(v["added"], true);
    assert_eq!(v["entry"]["mask"], "entries/hammer_01/mask.png");
    assert_eq!(
        v["entry"]["affordances"]["grasp"],
        "entries/hammer_01/aff_grasp.png"
    );
    let prompted = &v["prompted"];
    assert_eq!(
        prompted["object"]["prompt"]["points"],
        serde_json::json!([[50.0, 65.0], [86.0, 65.0]])
    );
    assert_eq!(
        prompted["affordances"]["grasp"]["prompt"]["negative_points"],
        serde_json::json!([[86.0, 65.0]])
    );
    assert_eq!(
        prompted["object"]["predicted_ious"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
    assert!(v["weights"]["tensors_used"].as_u64().unwrap() > 0);

    let (object, grasp) = expected(&f, hammer_prompt());
    let kb = KnowledgeBase::open(&KbSource::Dir(f.kb.clone())).unwrap();
    let e = kb.get("hammer_01").unwrap();
    assert_eq!(e.object_mask, object);
    assert_eq!(e.affordances["grasp"], grasp);
    assert_eq!(e.image, f.image);
    assert_eq!(prompted["object"]["area"], object.area());
    check_ok(&f.kb);
    // Written by the atomic path: nothing left besides the manifest and the entry.
    let mut names: Vec<String> = std::fs::read_dir(&f.kb)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["entries", "kb.json"]);

    let previews: Vec<&str> = v["previews"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert_eq!(
        previews,
        [
            p(&preview.join("object.png")),
            p(&preview.join("aff_grasp.png"))
        ]
    );
    for file in ["object.png", "aff_grasp.png"] {
        let img = image::open(preview.join(file)).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (W, H));
    }
}

#[test]
fn without_yes_nothing_is_written_and_the_entry_is_printed() {
    let f = fx();
    // Into a directory that does not exist: it is not created.
    let out = add(&f, "hammer_01", &CLICKS);
    let v = ok_json(&out);
    assert_eq!(v["added"], false);
    assert_eq!(v["would_add"]["key"], "hammer_01");
    assert!(
        stderr(&out).contains("re-run with --yes"),
        "{}",
        stderr(&out)
    );
    assert!(!f.kb.exists());

    // Into an existing knowledge base: byte-identical before and after, previews written.
    let mut yes = CLICKS.to_vec();
    yes.push("--yes");
    ok(&add(&f, "hammer_01", &yes));
    let before = snapshot(&f.kb);
    let preview = f.dir.join("look");
    let mut extra = CLICKS.to_vec();
    extra.extend(["--preview", p(&preview)]);
    let v = ok_json(&add(&f, "hammer_02", &extra));
    assert_eq!(v["added"], false);
    assert_eq!(v["would_add"]["mask"], "entries/hammer_02/mask.png");
    assert_eq!(snapshot(&f.kb), before);
    assert!(preview.join("object.png").is_file() && preview.join("aff_grasp.png").is_file());
    check_ok(&f.kb);
}

#[test]
fn a_mask_file_and_clicks_mix() {
    let f = fx();
    let mask = common::mask_png(&f.dir.join("mask.png"), W, H, &[HANDLE, HEAD]);
    let mut extra = vec!["--mask", p(&mask)];
    extra.extend_from_slice(&CLICKS[4..]);
    extra.push("--yes");
    let v = ok_json(&add(&f, "hammer_01", &extra));
    assert_eq!(v["added"], true);
    assert_eq!(v["prompted"]["object"], Value::Null);
    let file_mask = BitMask::from_gray(&image::open(&mask).unwrap().to_luma8());
    let (object, grasp) = expected(&f, ObjectSource::Mask(file_mask.clone()));
    assert_eq!(object, file_mask);
    let kb = KnowledgeBase::open(&KbSource::Dir(f.kb.clone())).unwrap();
    let e = kb.get("hammer_01").unwrap();
    assert_eq!(e.object_mask, file_mask);
    assert_eq!(e.affordances["grasp"], grasp);
    assert!(
        grasp.and_not(&file_mask).unwrap().is_empty(),
        "clipped to the object"
    );
    check_ok(&f.kb);

    // And the other way round: object from clicks, an affordance from a file.
    let handle = common::mask_png(&f.dir.join("handle.png"), W, H, &[HANDLE]);
    let aff = format!("grasp={}", p(&handle));
    let v = ok_json(&add(
        &f,
        "hammer_02",
        &["--object-point", "50,65", "--affordance", &aff, "--yes"],
    ));
    assert_eq!(v["added"], true);
    check_ok(&f.kb);
}

/// A knowledge base with one entry (from files), to check that bad adds leave it as it was.
fn existing(f: &Fx) -> BTreeMap<PathBuf, Vec<u8>> {
    let mask = common::mask_png(&f.dir.join("mask.png"), W, H, &[HANDLE, HEAD]);
    let out = tog(&[
        "kb",
        "add",
        p(&f.kb),
        "--key",
        "hammer_00",
        "--image",
        p(&f.image_path),
        "--mask",
        p(&mask),
        "--description",
        "a hammer",
    ]);
    ok(&out);
    snapshot(&f.kb)
}

#[test]
fn a_point_outside_the_image_is_an_error_and_nothing_is_written() {
    let f = fx();
    let before = existing(&f);
    let out = add(&f, "hammer_01", &["--object-point", "160,10", "--yes"]);
    rejected(
        &out,
        &before,
        &f.kb,
        &["point (160, 10)", "outside the 160x120 image", "unchanged"],
    );
    let out = add(
        &f,
        "hammer_01",
        &[
            "--object-point",
            "50,65",
            "--affordance-point",
            "grasp=-3,65",
            "--yes",
        ],
    );
    rejected(
        &out,
        &before,
        &f.kb,
        &["affordance 'grasp'", "outside the 160x120 image"],
    );
    assert!(out.stdout.is_empty(), "an error prints nothing on stdout");
}

#[test]
fn an_affordance_point_off_the_object_is_an_error_and_nothing_is_written() {
    let f = fx();
    let before = existing(&f);
    let mask = common::mask_png(&f.dir.join("handle_only.png"), W, H, &[HANDLE]);
    let out = add(
        &f,
        "hammer_01",
        &[
            "--mask",
            p(&mask),
            "--affordance-point",
            "grasp=5,5",
            "--yes",
        ],
    );
    rejected(
        &out,
        &before,
        &f.kb,
        &[
            "affordance 'grasp'",
            "point (5, 5) is not on the object mask",
            "x 20..80, y 59..71",
        ],
    );
}

#[test]
fn an_empty_mask_is_an_error_and_nothing_is_written() {
    let f = fx();
    let before = existing(&f);
    // No logit exceeds this threshold, so SAM's best mask is empty.
    let text = std::fs::read_to_string(tiny_config_path()).unwrap();
    let mut cfg: Value = serde_json::from_str(&text).unwrap();
    cfg["mask_threshold"] = Value::from(1.0e9);
    let blind = f.dir.join("blind.json");
    std::fs::write(&blind, cfg.to_string()).unwrap();
    let out = add_with_config(
        &f,
        "hammer_01",
        &blind,
        &["--object-point", "50,65", "--yes"],
    );
    rejected(
        &out,
        &before,
        &f.kb,
        &["object mask predicted from the prompts is empty"],
    );

    // An affordance whose mask misses the object (box on the top-right
    // corner given as the object; the tiny SAM's mask lies elsewhere).
    let corner = common::mask_png(&f.dir.join("corner.png"), W, H, &[[110, 0, 160, 40]]);
    let out = add(
        &f,
        "hammer_01",
        &[
            "--mask",
            p(&corner),
            "--affordance-box",
            "grasp=100,0,160,30",
            "--yes",
        ],
    );
    rejected(
        &out,
        &before,
        &f.kb,
        &["affordance 'grasp'", "empty on the object"],
    );
}

#[test]
fn an_unknown_affordance_name_is_an_error_and_nothing_is_written() {
    let f = fx();
    let before = existing(&f);
    for yes in [true, false] {
        let mut extra = vec![
            "--object-point",
            "50,65",
            "--affordance-point",
            "handel=50,65",
        ];
        if yes {
            extra.push("--yes");
        }
        let out = add(&f, "hammer_01", &extra);
        rejected(
            &out,
            &before,
            &f.kb,
            &[
                "'handel' is not in the vocabulary",
                "--extend-vocabulary",
                "nothing was written",
            ],
        );
        let v = stdout_json(&out);
        assert_eq!(v["added"], false);
        assert_eq!(v["problems"][0]["kind"], "unknown_affordance");
    }
}

#[test]
fn click_syntax_errors_are_usage_errors() {
    let f = fx();
    for bad in [
        ["--object-point", "50"],
        ["--object-point", "50,x"],
        ["--affordance-point", "50,65"],
        ["--object-box", "1,2,3"],
    ] {
        let out = add(&f, "hammer_01", &bad);
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {}", stderr(&out));
        assert!(stderr(&out).contains("expected"), "{}", stderr(&out));
    }
    // --preview draws masks made from clicks: it needs some.
    let mask = common::mask_png(&f.dir.join("mask.png"), W, H, &[HANDLE]);
    let out = add(&f, "hammer_01", &["--mask", p(&mask), "--preview", "x"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!f.kb.exists());
}
