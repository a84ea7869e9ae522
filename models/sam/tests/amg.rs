//! Automatic-mask-generator parity with segment-anything's
//! `SamAutomaticMaskGenerator` on the tiny trained SAM (tools/parity/sam.py).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::{fixture, image, tiny_sam};
use tog_kernels::Rle;
use tog_sam::{AmgConfig, OutputMode, SamAutomaticMaskGenerator, Segmentation};

fn config(kw: &serde_json::Value) -> AmgConfig {
    let mut c = AmgConfig {
        output_mode: OutputMode::CocoRle,
        ..AmgConfig::default()
    };
    for (k, v) in kw.as_object().unwrap() {
        match k.as_str() {
            "points_per_side" => c.points_per_side = Some(v.as_u64().unwrap() as usize),
            "points_per_batch" => c.points_per_batch = v.as_u64().unwrap() as usize,
            "pred_iou_thresh" => c.pred_iou_thresh = v.as_f64().unwrap() as f32,
            "stability_score_thresh" => c.stability_score_thresh = v.as_f64().unwrap() as f32,
            "crop_n_layers" => c.crop_n_layers = v.as_u64().unwrap() as usize,
            "crop_n_points_downscale_factor" => {
                c.crop_n_points_downscale_factor = v.as_u64().unwrap() as usize
            }
            "min_mask_region_area" => c.min_mask_region_area = v.as_u64().unwrap() as usize,
            other => panic!("fixture uses parameter {other} the test does not map"),
        }
    }
    c
}

#[test]
fn generator_matches_reference() {
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tog_testkit::fixture_path("sam/amg.json")).unwrap(),
    )
    .unwrap();
    let images = fixture("amg_images.safetensors");
    let sam = tiny_sam();
    let mut failures = Vec::new();
    let mut total = 0;
    let (mut worst_dp, mut worst_ds, mut worst_iou) = (0f64, 0f64, 1f64);
    for case in meta["cases"].as_array().unwrap() {
        let cname = case["config_name"].as_str().unwrap();
        let name = format!("{}/{cname}", case["image"].as_str().unwrap());
        let img = image(&images[case["image"].as_str().unwrap()]);
        let cfg = config(&case["config"]);
        let gen = SamAutomaticMaskGenerator::new(&sam, cfg.clone()).unwrap();
        let ours = gen.generate(&img).unwrap();
        let want = case["masks"].as_array().unwrap();
        total += want.len();
        // The fixture must exercise what it claims: tens of masks per image at
        // the default thresholds, and crop layers that yield masks.
        if cname == "default" {
            assert_eq!(cfg.pred_iou_thresh, AmgConfig::default().pred_iou_thresh);
            assert_eq!(
                cfg.stability_score_thresh,
                AmgConfig::default().stability_score_thresh
            );
            assert!(want.len() >= 20, "{name}: only {} masks", want.len());
        }
        if cfg.crop_n_layers > 0 {
            assert!(!want.is_empty(), "{name}: the crop case holds no mask");
        }
        if ours.len() != want.len() {
            failures.push(format!(
                "{name}: {} masks, reference {}",
                ours.len(),
                want.len()
            ));
            continue;
        }
        let ours_rle: Vec<Rle> = ours
            .iter()
            .map(|m| match &m.segmentation {
                Segmentation::CocoRle { size, counts } => {
                    Rle::from_compressed(size[0], size[1], counts).unwrap()
                }
                other => panic!("asked for COCO RLE, got {other:?}"),
            })
            .collect();
        let mut used = vec![false; ours.len()];
        for (i, w) in want.iter().enumerate() {
            let size = w["size"].as_array().unwrap();
            let rle = Rle::from_compressed(
                size[0].as_u64().unwrap() as usize,
                size[1].as_u64().unwrap() as usize,
                w["counts"].as_str().unwrap(),
            )
            .unwrap();
            let best = (0..ours.len())
                .filter(|&j| !used[j])
                .map(|j| (j, ours_rle[j].iou(&rle, false).unwrap()))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((j, iou)) = best else {
                failures.push(format!("{name} #{i}: no unmatched mask left"));
                continue;
            };
            used[j] = true;
            let dp = (ours[j].predicted_iou as f64 - w["predicted_iou"].as_f64().unwrap()).abs();
            let ds =
                (ours[j].stability_score as f64 - w["stability_score"].as_f64().unwrap()).abs();
            worst_dp = worst_dp.max(dp);
            worst_ds = worst_ds.max(ds);
            worst_iou = worst_iou.min(iou);
            if iou < 0.99 || dp > 1e-4 || ds > 1e-4 {
                failures.push(format!(
                    "{name} #{i}: mask IoU {iou:.4}, |Δ predicted_iou| {dp:.2e}, |Δ stability| {ds:.2e}"
                ));
            }
        }
        eprintln!("{name}: {} masks matched", want.len());
    }
    eprintln!(
        "{total} masks: min mask IoU {worst_iou}, max |Δ predicted_iou| {worst_dp:.2e}, max |Δ stability| {worst_ds:.2e}"
    );
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(
        total >= 40,
        "fixture holds only {total} masks in all: regenerate with a better-trained model"
    );
}

/// `generate_from_embedding` on a cached embedding is `generate` without the
/// encoder; with crop layers it is refused (each crop needs its own embedding).
#[test]
fn generating_from_a_cached_embedding_equals_generate() {
    let images = fixture("amg_images.safetensors");
    let sam = tiny_sam();
    let img = image(&images["a"]);
    let cfg = AmgConfig {
        points_per_side: Some(6),
        pred_iou_thresh: 0.6,
        stability_score_thresh: 0.8,
        min_mask_region_area: 40,
        output_mode: OutputMode::CocoRle,
        ..AmgConfig::default()
    };
    let gen = SamAutomaticMaskGenerator::new(&sam, cfg.clone()).unwrap();
    let direct = gen.generate(&img).unwrap();
    assert!(direct.len() > 5, "the case must produce masks");
    let emb = sam.embed_image(&img).unwrap();
    assert_eq!(gen.generate_from_embedding(&emb).unwrap(), direct);

    let crops = AmgConfig {
        crop_n_layers: 1,
        ..cfg
    };
    let err = SamAutomaticMaskGenerator::new(&sam, crops)
        .unwrap()
        .generate_from_embedding(&emb)
        .unwrap_err()
        .to_string();
    assert!(err.contains("crop_n_layers"), "{err}");
}
