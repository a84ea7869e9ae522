//! Reference masks from clicks (`tog_engine::kb::prompted`) with the tiny
//! trained SAM of tools/parity/sam.py (`tests/fixtures/sam/tiny_sam.safetensors`):
//! the masks are exactly the predictor's, they are stored by `add_entry`'s
//! atomic path, `check_add` writes nothing, and every bad prompt is an error.
//! The tiny model predicts a blob around each point whatever the image holds,
//! which is all exactness needs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use tog_engine::adapters::sam::{load_sam, sam_config_from_json, Sam, SamConfig};
use tog_engine::kb::preview::write_previews;
use tog_engine::kb::prompted::{
    check_reference_prompts, segment_reference, Click, ClickPrompt, ObjectSource, PromptSession,
};
use tog_engine::kb::{
    add_entry, check_add, AddOutcome, AddRequest, KbSource, KnowledgeBase, MaskSource,
};
use tog_engine::EngineError;
use tog_kernels::BitMask;
use tog_sam::{PointLabel, Prompt, SamPredictor};

#[path = "../../models/sam/tests/common/tiny.rs"]
mod tiny_sam;
use tiny_sam::tiny_config;

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/sam")
        .join(rel)
}

fn model_with(cfg: &SamConfig) -> Sam {
    load_sam(&[fixture("tiny_sam.safetensors")], cfg).unwrap().0
}

fn model() -> Sam {
    model_with(&tiny_config())
}

const W: usize = 160;
const H: usize = 120;

fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(W, H, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

/// A hammer (red handle, grey head) and a blue square on black.
fn scene() -> RgbImage {
    let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([0, 0, 0]));
    for (m, c) in [
        (rect(20, 59, 80, 71), [200, 30, 30]),
        (rect(80, 50, 92, 80), [120, 120, 120]),
        (rect(115, 20, 145, 50), [30, 30, 200]),
    ] {
        for (x, y, p) in img.enumerate_pixels_mut() {
            if m.get(x as usize, y as usize) {
                *p = Rgb(c);
            }
        }
    }
    img
}

fn prompt(clicks: &[Click], bbox: Option<[f64; 4]>) -> ClickPrompt {
    ClickPrompt {
        clicks: clicks.to_vec(),
        bbox,
    }
}

fn hammer_prompt() -> ClickPrompt {
    prompt(
        &[Click::positive(50.0, 65.0), Click::positive(86.0, 65.0)],
        None,
    )
}

fn affordance_prompts() -> Vec<(String, ClickPrompt)> {
    vec![
        ("grasp".into(), prompt(&[Click::positive(50.0, 65.0)], None)),
        (
            "hit".into(),
            prompt(
                &[Click::positive(86.0, 65.0), Click::negative(50.0, 65.0)],
                None,
            ),
        ),
    ]
}

/// segment-anything's interactive recipe written out on tog-sam's predictor:
/// multimask, the highest predicted IoU (first on ties), logits > threshold.
fn predictor_mask(sam: &Sam, img: &RgbImage, points: &[([f64; 2], bool)]) -> (BitMask, Vec<f32>) {
    let mut p = SamPredictor::new(sam);
    p.set_image(&tog_sam::RgbImage::new(W, H, img.as_raw().clone()).unwrap())
        .unwrap();
    let prompt = Prompt {
        points: points
            .iter()
            .map(|&(q, pos)| {
                let l = if pos {
                    PointLabel::Foreground
                } else {
                    PointLabel::Background
                };
                (q, l)
            })
            .collect(),
        ..Prompt::default()
    };
    let pred = p.predict(&[prompt], true).unwrap().remove(0);
    assert_eq!(pred.iou.len(), 3, "multimask gives 3 masks");
    let mut best = 0;
    for (i, v) in pred.iou.iter().enumerate() {
        if *v > pred.iou[best] {
            best = i;
        }
    }
    let t = sam.config.mask_threshold;
    let logits = &pred.logits[best];
    (
        BitMask::from_fn(W, H, |x, y| logits[y * W + x] > t),
        pred.iou,
    )
}

#[test]
fn the_tiny_config_json_is_the_tiny_config() {
    let path = fixture("tiny_sam_config.json");
    let text = std::fs::read_to_string(&path).unwrap();
    for base in [SamConfig::vit_b(), SamConfig::vit_l(), SamConfig::vit_h()] {
        assert_eq!(
            sam_config_from_json(base, &text, &path).unwrap(),
            tiny_config()
        );
    }
    let partial = r#"{"encoder": {"depth": 3}, "mask_threshold": 0.5}"#;
    let c = sam_config_from_json(SamConfig::vit_l(), partial, Path::new("p.json")).unwrap();
    assert_eq!(c.encoder.depth, 3);
    assert_eq!(c.mask_threshold, 0.5);
    assert_eq!(c.encoder.embed_dim, SamConfig::vit_l().encoder.embed_dim);

    let unknown = r#"{"encoder": {"dept": 3}}"#;
    let e = sam_config_from_json(SamConfig::vit_l(), unknown, Path::new("u.json")).unwrap_err();
    let m = e.to_string();
    assert!(m.contains("u.json") && m.contains("dept"), "{m}");
    let bad = r#"{"prompt_embed_dim": 100}"#;
    let m = sam_config_from_json(SamConfig::vit_l(), bad, Path::new("b.json"))
        .unwrap_err()
        .to_string();
    assert!(
        m.contains("b.json") && m.contains("prompt_embed_dim"),
        "{m}"
    );
}

#[test]
fn clicks_give_exactly_the_predictors_masks() {
    let sam = model();
    let img = scene();
    let got = segment_reference(
        &sam,
        &img,
        &ObjectSource::Prompt(hammer_prompt()),
        &affordance_prompts(),
    )
    .unwrap();

    let (object, ious) = predictor_mask(&sam, &img, &[([50.0, 65.0], true), ([86.0, 65.0], true)]);
    assert!(!object.is_empty());
    assert_eq!(got.object, object);
    let (p, m) = got.object_prompted.as_ref().unwrap();
    assert_eq!(p, &hammer_prompt());
    assert_eq!(m.mask, object);
    assert_eq!(m.predicted_ious, ious);

    let (grasp, _) = predictor_mask(&sam, &img, &[([50.0, 65.0], true)]);
    let (hit, hit_ious) =
        predictor_mask(&sam, &img, &[([86.0, 65.0], true), ([50.0, 65.0], false)]);
    assert_eq!(got.affordances.len(), 2);
    let (g, h) = (&got.affordances[0], &got.affordances[1]);
    assert_eq!((g.name.as_str(), h.name.as_str()), ("grasp", "hit"));
    assert_eq!(g.mask.mask, grasp.and(&object).unwrap());
    assert_eq!(g.mask.predicted_area, grasp.area());
    assert_eq!(h.mask.mask, hit.and(&object).unwrap());
    assert_eq!(h.mask.predicted_ious, hit_ious);
    assert!(!h.mask.mask.is_empty());

    // The session a GUI keeps gives the same masks, click by click.
    let s = PromptSession::new(&sam, &img).unwrap();
    assert_eq!(s.size(), (W, H));
    assert_eq!(s.object_mask(&hammer_prompt()).unwrap().mask, object);
    let aff = &affordance_prompts()[1].1;
    assert_eq!(
        s.affordance_mask("hit", aff, &object).unwrap().mask,
        h.mask.mask
    );
}

/// Every file's bytes under `dir`, by relative path.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(dir).unwrap().to_path_buf();
            if p.is_dir() {
                out.insert(rel.join(""), Vec::new());
                stack.push(p);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn request(image: &Path, key: &str) -> AddRequest {
    AddRequest {
        key: key.into(),
        image: image.to_path_buf(),
        description: "a hammer".into(),
        category: Some("hammer".into()),
        // `hit` is not in the built-in vocabulary.
        extend_vocabulary: true,
        ..AddRequest::default()
    }
}

#[test]
fn prompted_masks_are_stored_by_the_atomic_add_and_check_add_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let image_path = tmp.path().join("hammer.png");
    let img = scene();
    img.save(&image_path).unwrap();
    let sam = model();
    let masks = segment_reference(
        &sam,
        &img,
        &ObjectSource::Prompt(hammer_prompt()),
        &affordance_prompts(),
    )
    .unwrap();
    let mut req = request(&image_path, "hammer_01");
    masks.apply(&mut req);
    assert!(matches!(req.mask, MaskSource::Given { .. }));

    let kb_dir = tmp.path().join("kb");
    // A dry run into a directory that does not exist creates nothing.
    let AddOutcome::Checked(would) = check_add(&kb_dir, &req).unwrap() else {
        panic!("rejected")
    };
    assert!(!kb_dir.exists());
    let AddOutcome::Added(rec) = add_entry(&kb_dir, &req).unwrap() else {
        panic!("rejected")
    };
    assert_eq!(rec, would);
    let before = snapshot(&kb_dir);
    let mut second = request(&image_path, "hammer_02");
    masks.apply(&mut second);
    assert!(matches!(
        check_add(&kb_dir, &second).unwrap(),
        AddOutcome::Checked(_)
    ));
    assert_eq!(snapshot(&kb_dir), before, "check_add wrote something");

    let kb = KnowledgeBase::open(&KbSource::Dir(kb_dir.clone())).unwrap();
    let e = kb.get("hammer_01").unwrap();
    assert_eq!(e.object_mask, masks.object);
    assert_eq!(e.affordances["grasp"], masks.affordances[0].mask.mask);
    assert_eq!(e.affordances["hit"], masks.affordances[1].mask.mask);
    assert_eq!(e.image, img);

    // Previews: one per mask, the image's size, a positive click drawn green.
    let prev = tmp.path().join("preview");
    let files = write_previews(&prev, &img, &masks).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["object.png", "aff_grasp.png", "aff_hit.png"]);
    let o = image::open(&files[0]).unwrap().to_rgb8();
    assert_eq!(o.dimensions(), (W as u32, H as u32));
    assert_eq!(o.get_pixel(50, 65).0, [60, 200, 75]);
    let h = image::open(&files[2]).unwrap().to_rgb8();
    assert_eq!(
        h.get_pixel(50, 65).0,
        [230, 25, 75],
        "negative click in red"
    );
}

fn input_message(e: EngineError) -> String {
    match e {
        EngineError::Input(m) => m,
        other => panic!("expected an input error, got {other}"),
    }
}

#[test]
fn bad_prompts_are_errors_that_say_what_to_change() {
    let sam = model();
    let img = scene();
    let run = |object: ObjectSource, affs: &[(String, ClickPrompt)]| {
        input_message(segment_reference(&sam, &img, &object, affs).unwrap_err())
    };
    let at = |x: f64, y: f64| ObjectSource::Prompt(prompt(&[Click::positive(x, y)], None));

    for (x, y) in [(160.0, 10.0), (10.0, 120.0), (-0.5, 3.0), (f64::NAN, 1.0)] {
        let m = run(at(x, y), &[]);
        assert!(m.contains("outside the 160x120 image"), "{m}");
    }
    assert!(segment_reference(&sam, &img, &at(159.9, 119.9), &[]).is_ok());

    let m = run(
        ObjectSource::Prompt(prompt(&[], Some([10.0, 10.0, 5.0, 20.0]))),
        &[],
    );
    assert!(m.contains("not a box inside"), "{m}");
    let m = run(
        ObjectSource::Prompt(prompt(&[Click::negative(5.0, 5.0)], None)),
        &[],
    );
    assert!(m.contains("no positive point"), "{m}");

    // An affordance click off the object (given as a mask).
    let handle = rect(20, 59, 80, 71);
    let off = vec![(
        "grasp".to_string(),
        prompt(&[Click::positive(5.0, 5.0)], None),
    )];
    let m = run(ObjectSource::Mask(handle.clone()), &off);
    assert!(
        m.contains("affordance 'grasp'") && m.contains("not on the object mask"),
        "{m}"
    );
    assert!(m.contains("x 20..80, y 59..71"), "{m}");

    // An affordance box whose mask misses the object: empty after clipping.
    let corner = rect(110, 0, 160, 40);
    let boxed = vec![(
        "grasp".to_string(),
        prompt(&[], Some([100.0, 0.0, 160.0, 30.0])),
    )];
    let m = run(ObjectSource::Mask(corner), &boxed);
    assert!(m.contains("empty on the object"), "{m}");

    // An object prompt whose mask is empty (no logit above a huge threshold).
    let mut cfg = tiny_config();
    cfg.mask_threshold = 1e9;
    let blind = model_with(&cfg);
    let m = input_message(
        segment_reference(&blind, &img, &ObjectSource::Prompt(hammer_prompt()), &[]).unwrap_err(),
    );
    assert!(
        m.contains("object mask predicted from the prompts is empty"),
        "{m}"
    );

    // Names: files are named after them, and one prompt per affordance.
    let p = prompt(&[Click::positive(50.0, 65.0)], None);
    let m = run(
        ObjectSource::Mask(handle.clone()),
        &[("../x".to_string(), p.clone())],
    );
    assert!(m.contains("affordance name"), "{m}");
    let m = run(
        ObjectSource::Mask(handle.clone()),
        &[("grasp".to_string(), p.clone()), ("grasp".to_string(), p)],
    );
    assert!(m.contains("two prompts"), "{m}");
    let m = run(ObjectSource::Mask(rect(0, 0, 0, 0)), &[]);
    assert!(m.contains("no set pixel"), "{m}");

    // The same checks run without a model.
    assert!(check_reference_prompts(W, H, &at(200.0, 1.0), &[]).is_err());
    assert!(check_reference_prompts(W, H, &at(2.0, 1.0), &[]).is_ok());
}
