//! The pipeline's small exact algorithms against the paper's definitions:
//! SSF, crop/pad (os_tog `pad_PIL_image` offsets) and its inverse, PIL
//! rotation, alignment cost, grasp filtering (floor of the centre) and selection.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use image::{Rgb, RgbImage};
use proptest::prelude::*;
use tog_engine::pipeline::align::{
    align_reference, rotate_image, rotate_mask, ssd, AlignBy, AlignConfig,
};
use tog_engine::pipeline::crop::{CropConfig, CropGeometry, Oversize};
use tog_engine::pipeline::select::{best, in_region, select, FallbackPolicy};
use tog_engine::pipeline::ssf::{kept_indices, size_subset_filter, SsfConfig};
use tog_engine::types::{wrap_half_pi, DropReason, Grasp, Selection};
use tog_kernels::{BitMask, PixelBox};

fn rect(w: usize, h: usize, x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(w, h, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

#[test]
fn ssf_area_bounds_are_strict() {
    let (w, h) = (300, 300);
    // Areas 400, 401, 49 999, 50 000 (disjoint where possible is irrelevant: no subsets by area).
    let masks = vec![
        rect(w, h, 0, 0, 20, 20),     // 400: dropped
        rect(w, h, 0, 100, 401, 101), // width clipped to 300 → 300: dropped
        rect(w, h, 0, 200, 1, 200),   // empty: dropped
    ];
    let d = size_subset_filter(&masks, &SsfConfig::default()).unwrap();
    assert!(
        d.iter()
            .all(|d| matches!(d.dropped, Some(DropReason::Size { .. }))),
        "{d:?}"
    );
    let (w, h) = (400, 400);
    let masks = vec![
        BitMask::from_fn(w, h, |x, y| y * w + x < 401), // 401: kept
        BitMask::from_fn(w, h, |x, y| y * w + x < 49_999), // 49 999: kept (is a superset of the first)
        BitMask::from_fn(w, h, |x, y| y * w + x < 50_000), // 50 000: dropped
    ];
    let d = size_subset_filter(&masks, &SsfConfig::default()).unwrap();
    assert_eq!(d[2].dropped, Some(DropReason::Size { area: 50_000 }));
    // Mask 0 lies wholly in the later mask 1: a subset drop naming it.
    assert_eq!(d[0].dropped, Some(DropReason::Subset { of: 1, ratio: 1.0 }));
    assert_eq!(kept_indices(&d), vec![1]);
}

#[test]
fn ssf_subset_rule_only_looks_forward_and_is_strict() {
    let (w, h) = (100, 100);
    let big = rect(w, h, 0, 0, 40, 40); // 1600
    let inner = rect(w, h, 0, 0, 40, 20); // 800, fully inside big
                                          // 0.75 exactly: 600 of 800 pixels inside `big`.
    let three_quarters = rect(w, h, 0, 25, 40, 45); // rows 25..45: 15 rows in big → 600 / 800
    let cfg = SsfConfig {
        min_area: 0,
        ..Default::default()
    };
    // inner before big → dropped (ratio 1 > 0.75); big before inner → both kept.
    let d = size_subset_filter(&[inner.clone(), big.clone()], &cfg).unwrap();
    assert_eq!(kept_indices(&d), vec![1]);
    let d = size_subset_filter(&[big.clone(), inner], &cfg).unwrap();
    assert_eq!(kept_indices(&d), vec![0, 1]);
    let d = size_subset_filter(&[three_quarters, big], &cfg).unwrap();
    assert_eq!(kept_indices(&d), vec![0, 1], "ratio 0.75 is not > τ");
    // A custom τ.
    let cfg = SsfConfig {
        min_area: 0,
        max_area: 10_000,
        tau: 0.7,
    };
    let d =
        size_subset_filter(&[rect(w, h, 0, 25, 40, 45), rect(w, h, 0, 0, 40, 40)], &cfg).unwrap();
    assert_eq!(
        d[0].dropped,
        Some(DropReason::Subset { of: 1, ratio: 0.75 })
    );
}

#[test]
fn pad_offsets_follow_os_tog() {
    // os_tog pad_PIL_image: l = (ds-w)//2 (+1 when ds-w is odd), same for top.
    let cfg = CropConfig::default();
    let g = CropGeometry::new(
        PixelBox {
            x0: 10,
            y0: 20,
            x1: 15,
            y1: 26,
        },
        100,
        100,
        cfg,
    )
    .unwrap();
    assert_eq!((g.left, g.top, g.side), (126, 125, 256)); // 251 → 126 + 125; 250 → 125 + 125
    let g = CropGeometry::new(
        PixelBox {
            x0: 0,
            y0: 0,
            x1: 256,
            y1: 1,
        },
        300,
        300,
        cfg,
    )
    .unwrap();
    assert_eq!((g.left, g.top), (0, 128)); // 255 → 128 + 127
    assert!(!g.is_resized());
    // os_tog's framework: pad to 300 then resize to 256.
    let g = CropGeometry::new(
        PixelBox {
            x0: 0,
            y0: 0,
            x1: 100,
            y1: 51,
        },
        300,
        300,
        CropConfig::os_tog_affordance(),
    )
    .unwrap();
    assert_eq!((g.left, g.top, g.side, g.out_side), (100, 125, 300, 256));
    assert!(CropGeometry::new(
        PixelBox {
            x0: 0,
            y0: 0,
            x1: 5,
            y1: 5
        },
        4,
        4,
        cfg
    )
    .is_err());
}

#[test]
fn crop_image_masks_pads_and_places() {
    let mut img = RgbImage::from_pixel(40, 30, Rgb([9, 9, 9]));
    img.put_pixel(12, 7, Rgb([200, 100, 50]));
    let mask = rect(40, 30, 10, 5, 13, 8); // 3×3 box at (10,5)
    let g = CropGeometry::for_mask(
        &mask,
        CropConfig {
            pad_side: 8,
            out_side: 8,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!((g.left, g.top), (3, 3)); // 5 → 3 + 2
    let c = g.crop_image(&img, Some(&mask)).unwrap();
    assert_eq!(c.dimensions(), (8, 8));
    assert_eq!(*c.get_pixel(3 + 2, 3 + 2), Rgb([200, 100, 50]));
    assert_eq!(*c.get_pixel(3, 3), Rgb([9, 9, 9]));
    assert_eq!(*c.get_pixel(2, 3), Rgb([0, 0, 0]), "padding is black");
    let mut partial = mask.clone();
    partial.set(10, 5, false);
    let c = g.crop_image(&img, Some(&partial)).unwrap();
    assert_eq!(
        *c.get_pixel(3, 3),
        Rgb([0, 0, 0]),
        "outside the mask is black"
    );
}

proptest! {
    #[test]
    fn crop_uncrop_is_exact_without_resize(
        x0 in 0usize..150, y0 in 0usize..110, bw in 1usize..170, bh in 1usize..130, seed in any::<u64>()
    ) {
        let (w, h) = (320, 240);
        let (x1, y1) = ((x0 + bw).min(w), (y0 + bh).min(h));
        let mut s = seed | 1;
        let mask = BitMask::from_fn(w, h, |x, y| {
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            x >= x0 && x < x1 && y >= y0 && y < y1 && (s & 3 != 0 || (x == x0 && y == y0))
        });
        let g = CropGeometry::for_mask(&mask, CropConfig::default()).unwrap();
        prop_assert!(!g.is_resized());
        let crop = g.crop_mask(&mask).unwrap();
        prop_assert_eq!(crop.area(), mask.area());
        prop_assert_eq!(g.uncrop_mask(&crop).unwrap(), mask.clone());
        // Crop pixels on the padding never come back.
        let full = BitMask::from_fn(256, 256, |_, _| true);
        let back = g.uncrop_mask(&full).unwrap();
        prop_assert_eq!(back.area() as u32, g.bbox.width() * g.bbox.height());
        prop_assert_eq!(back.bbox(), mask.bbox());
    }
}

#[test]
fn oversized_crops_are_centre_cropped_like_os_tog() {
    let (w, h) = (640, 480);
    let mask = BitMask::from_fn(w, h, |x, y| {
        let (dx, dy) = (x as f64 - 320.0, y as f64 - 240.0);
        (dx / 200.0).powi(2) + (dy / 90.0).powi(2) <= 1.0
    });
    // Box 401×181 at (120, 150). os_tog: ds − w = −145 → l = −145//2 + 1 = −72, r = −73.
    let g = CropGeometry::for_mask(&mask, CropConfig::default()).unwrap();
    assert_eq!((g.left, g.top, g.side), (-72, 38, 256));
    assert!(!g.is_resized());
    let crop = g.crop_mask(&mask).unwrap();
    let kept = BitMask::from_fn(w, h, |x, _| (192..448).contains(&x));
    assert_eq!(g.uncrop_mask(&crop).unwrap(), mask.and(&kept).unwrap());
    let img = RgbImage::from_pixel(w as u32, h as u32, Rgb([50, 60, 70]));
    let c = g.crop_image(&img, Some(&mask)).unwrap();
    assert_eq!(c.dimensions(), (256, 256));
    assert_eq!(
        *c.get_pixel(0, 128),
        Rgb([50, 60, 70]),
        "column 0 shows source x = 192"
    );
}

#[test]
fn oversized_crops_grow_and_map_back_approximately() {
    let (w, h) = (640, 480);
    let mask = BitMask::from_fn(w, h, |x, y| {
        let (dx, dy) = (x as f64 - 320.0, y as f64 - 240.0);
        (dx / 200.0).powi(2) + (dy / 90.0).powi(2) <= 1.0
    });
    let cfg = CropConfig {
        oversize: Oversize::Grow,
        ..Default::default()
    };
    let g = CropGeometry::for_mask(&mask, cfg).unwrap();
    assert!(g.is_resized());
    assert_eq!((g.side, g.left, g.top), (401, 0, 110));
    let crop = g.crop_mask(&mask).unwrap();
    assert_eq!(crop.dims(), (256, 256));
    let back = g.uncrop_mask(&crop).unwrap();
    assert!(
        back.iou(&mask).unwrap() > 0.97,
        "{}",
        back.iou(&mask).unwrap()
    );
    let img = RgbImage::from_pixel(w as u32, h as u32, Rgb([50, 60, 70]));
    assert_eq!(
        g.crop_image(&img, Some(&mask)).unwrap().dimensions(),
        (256, 256)
    );
}

#[test]
fn rotation_matches_hand_transposition() {
    // PIL rotate(90) on a square: out(x, y) = in(n-1-y, x).
    let n = 6;
    let m = BitMask::from_fn(n, n, |x, y| (x * 7 + y * 3) % 5 == 0);
    let r = rotate_mask(&m, 90.0).unwrap();
    for y in 0..n {
        for x in 0..n {
            assert_eq!(r.get(x, y), m.get(n - 1 - y, x));
        }
    }
    let img = RgbImage::from_fn(n as u32, n as u32, |x, y| Rgb([x as u8, y as u8, 7]));
    let ri = rotate_image(&img, 90.0).unwrap();
    for y in 0..n as u32 {
        for x in 0..n as u32 {
            assert_eq!(*ri.get_pixel(x, y), *img.get_pixel(n as u32 - 1 - y, x));
        }
    }
    assert_eq!(rotate_image(&img, 360.0).unwrap(), img);
    // Image and mask rotations agree pixel for pixel at an arbitrary angle.
    let big = BitMask::from_fn(40, 40, |x, y| (x / 3 + y / 5) % 2 == 0);
    let as_img = RgbImage::from_fn(40, 40, |x, y| {
        if big.get(x as usize, y as usize) {
            Rgb([255; 3])
        } else {
            Rgb([0; 3])
        }
    });
    let (rm, ri) = (
        rotate_mask(&big, 45.0).unwrap(),
        rotate_image(&as_img, 45.0).unwrap(),
    );
    for y in 0..40 {
        for x in 0..40 {
            assert_eq!(rm.get(x, y), ri.get_pixel(x as u32, y as u32).0[0] == 255);
        }
    }
}

#[test]
fn alignment_cost_is_the_sum_of_squared_differences() {
    let n = 8u32;
    let target = RgbImage::from_fn(n, n, |x, _| {
        if x < 4 {
            Rgb([10, 0, 0])
        } else {
            Rgb([0, 0, 0])
        }
    });
    // Reference: the mirror image (right half lit); 180° brings it onto the target.
    let reference = RgbImage::from_fn(n, n, |x, _| {
        if x >= 4 {
            Rgb([10, 0, 0])
        } else {
            Rgb([0, 0, 0])
        }
    });
    let all = BitMask::from_fn(8, 8, |_, _| true);
    let cfg = AlignConfig {
        n_rotations: 4,
        by: AlignBy::ObjectMask,
    };
    let a = align_reference(&target, &reference, &all, &all, &cfg).unwrap();
    assert_eq!(a.trace.rotations_deg, vec![0.0, 90.0, 180.0, 270.0]);
    // 0°: 64 pixels differ by 10 → 6400; 90°/270°: half of them → 3200; 180°: 0.
    assert_eq!(a.trace.costs, vec![6400.0, 3200.0, 0.0, 3200.0]);
    assert_eq!(a.trace.chosen_deg, 180.0);
    assert_eq!(a.image, target);
    assert_eq!(ssd(&target, &target), 0.0);
    // Ties keep the first rotation (paper: strict `<`).
    let flat = RgbImage::from_pixel(n, n, Rgb([1, 1, 1]));
    let a = align_reference(&flat, &flat, &all, &all, &cfg).unwrap();
    assert_eq!(a.trace.chosen_deg, 0.0);
    // 360 // 7 = 51° steps, as the paper's integer division.
    let cfg7 = AlignConfig {
        n_rotations: 7,
        by: AlignBy::TaskRegion,
    };
    let a = align_reference(&flat, &flat, &all, &all, &cfg7).unwrap();
    assert_eq!(a.trace.rotations_deg[1], 51.0);
    assert!(align_reference(
        &flat,
        &flat,
        &all,
        &all,
        &AlignConfig {
            n_rotations: 0,
            ..cfg
        }
    )
    .is_err());
    assert!(align_reference(&flat, &RgbImage::new(4, 4), &all, &all, &cfg).is_err());
}

fn g(cx: f64, cy: f64, score: f64) -> Grasp {
    Grasp {
        cx,
        cy,
        w: 10.0,
        h: 5.0,
        theta_rad: 0.0,
        score,
    }
}

#[test]
fn grasp_filter_uses_the_floor_of_the_centre() {
    let region = rect(20, 10, 9, 5, 10, 6); // the single pixel (9, 5)
    let cands = [
        g(9.0, 5.0, 0.1),
        g(9.999, 5.999, 0.2),
        g(10.0, 5.0, 0.3),  // floor → (10, 5): outside
        g(8.999, 5.5, 0.4), // floor → (8, 5): outside
        g(-0.5, 5.0, 0.5),  // outside the image
        g(f64::NAN, 5.0, 0.6),
        g(20.0, 5.0, 0.7), // x = width: outside
    ];
    assert_eq!(in_region(&cands, &region), vec![0, 1]);
    assert_eq!(best(&cands, &[0, 1]), Some(1));
    let object = rect(20, 10, 0, 0, 20, 10);
    let mut diags = Vec::new();
    let s = select(&cands, &region, &object, FallbackPolicy::Strict, &mut diags);
    assert_eq!(s.chosen, Some((1, Selection::TaskRegion)));
    assert!(diags.is_empty());
}

#[test]
fn best_prefers_the_first_on_ties_and_ignores_nan() {
    let cands = [g(0.0, 0.0, 0.5), g(1.0, 0.0, f64::NAN), g(2.0, 0.0, 0.5)];
    assert_eq!(best(&cands, &[0, 1, 2]), Some(0));
    assert_eq!(best(&cands, &[1]), None);
    assert_eq!(best(&cands, &[]), None);
}

#[test]
fn angles_wrap_into_half_open_range() {
    use std::f64::consts::PI;
    assert_eq!(wrap_half_pi(PI / 2.0), -PI / 2.0);
    assert!((wrap_half_pi(PI) - 0.0).abs() < 1e-12);
    assert!((wrap_half_pi(3.0 * PI / 4.0) + PI / 4.0).abs() < 1e-12);
    assert!((wrap_half_pi(-PI / 4.0) + PI / 4.0).abs() < 1e-12);
}

/// Algorithm 1 of the paper, literally, on boolean grids.
fn ssf_reference(masks: &[Vec<bool>], min: u64, max: u64, tau: f64) -> Vec<usize> {
    let area = |m: &Vec<bool>| m.iter().filter(|v| **v).count() as u64;
    let s: Vec<usize> = (0..masks.len())
        .filter(|&i| min < area(&masks[i]) && area(&masks[i]) < max)
        .collect();
    let mut keep = Vec::new();
    for (k, &i) in s.iter().enumerate() {
        let remove = s[k + 1..].iter().any(|&j| {
            let inter = masks[i]
                .iter()
                .zip(&masks[j])
                .filter(|(a, b)| **a && **b)
                .count();
            inter as f64 / area(&masks[i]) as f64 > tau
        });
        if !remove {
            keep.push(i);
        }
    }
    keep
}

proptest! {
    #[test]
    fn ssf_matches_the_paper_algorithm(
        rects in proptest::collection::vec((0usize..30, 0usize..30, 1usize..30, 1usize..30), 1..12),
        tau in 0.3f64..0.95,
    ) {
        let (w, h) = (40, 40);
        let masks: Vec<BitMask> = rects
            .iter()
            .map(|&(x, y, bw, bh)| rect(w, h, x, y, x + bw, y + bh))
            .collect();
        let grids: Vec<Vec<bool>> = masks.iter().map(|m| m.to_bools()).collect();
        let cfg = SsfConfig { min_area: 20, max_area: 600, tau };
        let d = size_subset_filter(&masks, &cfg).unwrap();
        prop_assert_eq!(kept_indices(&d), ssf_reference(&grids, 20, 600, tau));
        for dec in &d {
            match &dec.dropped {
                Some(DropReason::Size { area }) => prop_assert!(*area <= 20 || *area >= 600),
                Some(DropReason::Subset { of, ratio }) => {
                    prop_assert!(*of > dec.index && *ratio > tau);
                    let inter = masks[dec.index].intersection(&masks[*of]).unwrap();
                    prop_assert_eq!(*ratio, inter as f64 / masks[dec.index].area() as f64);
                }
                None => {}
            }
        }
    }
}

#[test]
fn masks_serialise_as_coco_uncompressed_rle() {
    use tog_engine::types::Segment;
    // 3 wide, 2 high, pixel (1, 0) set. Column-major: 0 0 | 1 0 | 0 0 → [2, 1, 3].
    let mut m = BitMask::new(3, 2);
    m.set(1, 0, true);
    let v = serde_json::to_value(Segment::new(m.clone(), 0.5, "x")).unwrap();
    assert_eq!(
        v["mask"],
        serde_json::json!({"size": [2, 3], "counts": [2, 1, 3]})
    );
    let back: Segment = serde_json::from_value(v).unwrap();
    assert_eq!(back.mask, m);
    let bad = serde_json::json!({"mask": {"size": [2, 3], "counts": [2, 1]}, "score": 1.0, "source": "x", "bbox": null});
    assert!(serde_json::from_value::<Segment>(bad).is_err());
}
