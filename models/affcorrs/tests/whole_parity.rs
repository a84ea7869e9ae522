//! The whole AffCorrs call against the reference (tools/parity/affcorrs.py's
//! `whole`: UCL-AffCorrs' AffCorrs_V1 with a tiny random DINO, pydensecrf,
//! k-means from the first rows) on three reference/target pairs, one of them
//! crops of a real photo.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use tog_affcorrs::dino::{Dino, DinoConfig};
use tog_affcorrs::matching::MatchConfig;
use tog_affcorrs::transfer::{AffCorrs, AffCorrsConfig, Mask};
use tog_testkit::{fixture_path, load_fixture};

fn path(rel: &str) -> std::path::PathBuf {
    fixture_path(&format!("affcorrs/whole/{rel}"))
}

fn mask_png(rel: &str) -> Mask {
    let m = image::open(path(rel)).unwrap().to_luma8();
    let (w, h) = m.dimensions();
    Mask::new(
        w as usize,
        h as usize,
        m.pixels().map(|p| p.0[0] > 127).collect(),
    )
    .unwrap()
}

fn tiny() -> AffCorrs {
    let cfg = DinoConfig::from_json_file(path("config.json")).unwrap();
    let vb = VarBuilder::from_tensors(
        load_fixture(path("dino.safetensors")),
        DType::F32,
        &Device::Cpu,
    );
    let dino = Dino::new(&cfg, vb).unwrap();
    AffCorrs::new(
        dino,
        AffCorrsConfig {
            load_size: 128,
            matching: MatchConfig {
                n_kq: 5,
                n_kt: 20,
                n_kt_bg: 10,
                first_rows_init: true,
                ..MatchConfig::default()
            },
            ..AffCorrsConfig::default()
        },
    )
    .unwrap()
}

/// A 0/1 uint8 tensor as cells.
fn bools(t: &candle_core::Tensor) -> Vec<bool> {
    t.flatten_all()
        .unwrap()
        .to_vec1::<u8>()
        .unwrap()
        .iter()
        .map(|v| *v != 0)
        .collect()
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

#[test]
fn part_masks_match_the_reference_on_three_pairs() {
    let ac = tiny();
    let expected = load_fixture(path("expected.safetensors"));
    for i in 0..3 {
        let src = image::open(path(&format!("pair_{i}_src.png")))
            .unwrap()
            .to_rgb8();
        let tgt = image::open(path(&format!("pair_{i}_tgt.png")))
            .unwrap()
            .to_rgb8();
        let part = mask_png(&format!("pair_{i}_part.png"));
        let tgt_mask = mask_png(&format!("pair_{i}_tgt_mask.png"));
        let s = ac.features(&src, false).unwrap();
        let t = ac.features(&tgt, false).unwrap();
        let out = ac.transfer(&s, &[part], &t, Some(&tgt_mask)).unwrap();
        let (h, w) = expected[&format!("part_{i}")].dims2().unwrap();
        let want = bools(&expected[&format!("part_{i}")]);
        assert_eq!(
            (out.parts[0].width, out.parts[0].height),
            (w, h),
            "pair {i}: load size"
        );
        let fg_want = bools(&expected[&format!("saliency_{i}")]);
        assert_eq!(
            out.foreground.data, fg_want,
            "pair {i}: target foreground on the patch grid"
        );
        let score = iou(&out.parts[0].data, &want);
        eprintln!(
            "pair {i}: part IoU vs reference {score:.4} ({} vs {} pixels)",
            out.parts[0].count(),
            want.iter().filter(|v| **v).count()
        );
        assert!(score >= 0.98, "pair {i}: IoU {score}");
    }
}

/// Degenerate inputs give a defined result with a diagnostic, never a panic or NaN.
#[test]
fn degenerate_inputs_are_defined() {
    let ac = tiny();
    let src = image::open(path("pair_0_src.png")).unwrap().to_rgb8();
    let part = mask_png("pair_0_part.png");
    let s = ac.features(&src, false).unwrap();
    // A uniform target: constant saliency → no foreground → an empty part.
    let uniform = image::RgbImage::from_pixel(150, 140, image::Rgb([128, 128, 128]));
    let t = ac.features(&uniform, true).unwrap();
    let out = ac
        .transfer(&s, std::slice::from_ref(&part), &t, None)
        .unwrap();
    assert_eq!(out.parts[0].count(), 0);
    assert!(
        !out.diagnostics.is_empty(),
        "a uniform image must say why nothing was found"
    );
    // A one-pixel target object and a one-pixel part: defined, finite.
    let tgt = image::open(path("pair_0_tgt.png")).unwrap().to_rgb8();
    let t = ac.features(&tgt, false).unwrap();
    let (w, h) = tgt.dimensions();
    let mut one = vec![false; (w * h) as usize];
    one[(h / 2 * w + w / 2) as usize] = true;
    let dot = Mask::new(w as usize, h as usize, one).unwrap();
    let out = ac
        .transfer(&s, std::slice::from_ref(&part), &t, Some(&dot))
        .unwrap();
    assert!(!out.diagnostics.is_empty());
    let (sw, sh) = src.dimensions();
    let mut p1 = vec![false; (sw * sh) as usize];
    p1[(sh / 2 * sw + sw / 2) as usize] = true;
    let tiny_part = Mask::new(sw as usize, sh as usize, p1).unwrap();
    let out = ac
        .transfer(&s, &[tiny_part], &t, Some(&mask_png("pair_0_tgt_mask.png")))
        .unwrap();
    assert_eq!(out.parts.len(), 1);
    // A tiny image is loaded up to the load size (finite descriptors); an empty one is an error.
    let f = ac.features(&image::RgbImage::new(3, 3), false).unwrap();
    assert!(f.descriptors.iter().all(|v| v.is_finite()));
    assert!(ac.features(&image::RgbImage::new(0, 0), false).is_err());
}

/// The parity taps come from the normal call's code: the same descriptors,
/// saliency and part masks, every stage in order, and the CRF's unary map is
/// the score map upsampled as `upsample_nearest` does.
#[test]
fn parity_taps_are_the_calls_own_stages() {
    use tog_affcorrs::transfer::{crf_unary, upsample_nearest};
    let ac = tiny();
    let src = image::open(path("pair_0_src.png")).unwrap().to_rgb8();
    let tgt = image::open(path("pair_0_tgt.png")).unwrap().to_rgb8();
    let part = mask_png("pair_0_part.png");
    let tgt_mask = mask_png("pair_0_tgt_mask.png");
    let mut taps = tog_nn::taps::Taps::new();
    let s = ac.features_taps(&src, &mut taps).unwrap();
    let plain = ac.features(&src, true).unwrap();
    assert_eq!(s.descriptors, plain.descriptors);
    assert_eq!(s.saliency, plain.saliency);
    let names: Vec<&str> = taps.iter().map(|t| t.name.as_str()).collect();
    let mut want = vec!["loaded", "input", "patch_embed", "tokens"];
    let blocks: Vec<String> = (0..12).map(|i| format!("blocks.{i}")).collect();
    want.extend(blocks.iter().map(String::as_str));
    want.extend(["key", "descriptors", "cls_attention", "saliency"]);
    assert_eq!(names, want);
    let (rows, cols) = s.grid;
    assert_eq!(
        taps.get("descriptors").unwrap().data.len(),
        rows * cols * s.dim
    );
    assert_eq!(taps.get("saliency").unwrap().data, plain.saliency.unwrap());
    assert_eq!(
        taps.get("tokens").unwrap().shape,
        vec![1, 1 + rows * cols, 48]
    );

    let t = ac.features(&tgt, false).unwrap();
    let prepared = ac.prepare_target(&t, Some(&tgt_mask)).unwrap();
    let mut taps = tog_nn::taps::Taps::new();
    let out = ac
        .transfer_taps(&s, std::slice::from_ref(&part), &t, &prepared, &mut taps)
        .unwrap();
    let plain = ac.transfer(&s, &[part], &t, Some(&tgt_mask)).unwrap();
    assert_eq!(out.parts[0].data, plain.parts[0].data);
    let unary = taps.get("crf_unary.0").unwrap();
    let (w, h) = (t.loaded.width() as usize, t.loaded.height() as usize);
    assert_eq!(unary.shape, vec![2, h, w]);
    // label 1 is constant; label 0 is piecewise constant on the grid's cells
    let not_part = unary.data[h * w];
    assert!(unary.data[h * w..].iter().all(|v| *v == not_part));
    let (trows, tcols) = t.grid;
    let cells: Vec<f32> = (0..trows * tcols)
        .map(|i| {
            let (r, c) = (i / tcols, i % tcols);
            unary.data[(r * h).div_ceil(trows) * w + (c * w).div_ceil(tcols)]
        })
        .collect();
    assert_eq!(
        unary.data[..h * w],
        upsample_nearest(&cells, trows, tcols, w, h)[..]
    );
    assert_eq!(
        unary.data,
        crf_unary(&cells, not_part, (trows, tcols), (w, h))
    );
}

/// `upsample_nearest` picks source cell `⌊i·in/out⌋`, as PyTorch's nearest
/// `Upsample(size)`: 2 → 5 rows reads rows 0, 0, 0, 1, 1; 3 → 4 columns reads
/// 0, 0, 1, 2.
#[test]
fn nearest_upsampling_floors_the_source_index() {
    use tog_affcorrs::transfer::upsample_nearest;
    let map = [0.0, 1.0, 2.0, 10.0, 11.0, 12.0];
    let up = upsample_nearest(&map, 2, 3, 4, 5);
    let row_a = [0.0, 0.0, 1.0, 2.0];
    let row_b = [10.0, 10.0, 11.0, 12.0];
    let want: Vec<f32> = [row_a, row_a, row_a, row_b, row_b].concat();
    assert_eq!(up, want);
    assert!(upsample_nearest(&[], 0, 0, 4, 4).is_empty());
}
