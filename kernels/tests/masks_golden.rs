//! Golden tests of the mask kernels against fixtures written by
//! `tools/parity/kernels_masks.py` (numpy, Pillow, OpenCV).

// Test helpers outside #[test] fns may unwrap and panic on bad fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod masks_common;

use masks_common::{f64s, fixture, mask, masks, u64s};
use serde_json::Value;
use tog_kernels::components::{
    connected_components, remove_small_regions, Connectivity, RegionMode,
};
use tog_kernels::pairwise;
use tog_kernels::{BitMask, PixelBox};

fn assert_close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= 1e-12, "{what}[{k}]: got {g}, numpy {w}");
    }
}

#[test]
fn pairwise_matrices_match_numpy() {
    let fx = fixture("pairwise.json");
    let ms = masks(&fx["masks"]);
    assert_eq!(ms.len(), 20);
    assert_eq!(
        pairwise::intersection_matrix(&ms).unwrap(),
        u64s(&fx["intersection"])
    );
    assert_close(
        &pairwise::iou_matrix(&ms).unwrap(),
        &f64s(&fx["iou"]),
        "iou",
    );
    assert_close(
        &pairwise::subset_matrix(&ms).unwrap(),
        &f64s(&fx["subset"]),
        "subset",
    );
    let na = fx["between_split"].as_u64().unwrap() as usize;
    let (a, b) = ms.split_at(na);
    assert_close(
        &pairwise::iou_matrix_between(a, b).unwrap(),
        &f64s(&fx["iou_between"]),
        "iou_between",
    );
    // The per-pair methods agree with the matrix.
    let iou = f64s(&fx["iou"]);
    let inter = u64s(&fx["intersection"]);
    let n = ms.len();
    for i in 0..n {
        for j in 0..n {
            assert_eq!(ms[i].intersection(&ms[j]).unwrap(), inter[i * n + j]);
            assert!((ms[i].iou(&ms[j]).unwrap() - iou[i * n + j]).abs() <= 1e-12);
            assert_eq!(
                ms[i].union(&ms[j]).unwrap(),
                ms[i].area() + ms[j].area() - inter[i * n + j]
            );
        }
    }
}

#[test]
fn ssf_matches_the_papers_loop_in_numpy() {
    let fx = fixture("ssf.json");
    let ms = masks(&fx["masks"]);
    let cases = fx["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 6);
    for c in cases {
        let kept = pairwise::size_subset_filter(
            &ms,
            c["min_area"].as_u64().unwrap(),
            c["max_area"].as_u64().unwrap(),
            c["tau"].as_f64().unwrap(),
        )
        .unwrap();
        let want: Vec<usize> = u64s(&c["kept"]).into_iter().map(|v| v as usize).collect();
        assert_eq!(kept, want, "case {c:?}");
    }
}

fn describe(r: &Value) -> String {
    format!(
        "angle {} centre {} expand {}",
        r["angle"], r["center"], r["expand"]
    )
}

#[test]
fn rotation_matches_pillow_nearest() {
    let fx = fixture("rotate.json");
    let mut checked = 0;
    for case in fx["cases"].as_array().unwrap() {
        let m = mask(&case["mask"]);
        for r in case["rotations"].as_array().unwrap() {
            let angle = r["angle"].as_f64().unwrap();
            let want = mask(&r["out"]);
            let got = if r["expand"].as_bool().unwrap() {
                m.rotate_expand(angle).unwrap()
            } else {
                let c = r["center"]
                    .as_array()
                    .map(|c| (c[0].as_f64().unwrap(), c[1].as_f64().unwrap()));
                m.rotate(angle, c).unwrap()
            };
            assert_eq!(got.dims(), want.dims(), "{} on {:?}", describe(r), m.dims());
            assert!(
                got == want,
                "{} on {:?}: {} pixels differ",
                describe(r),
                m.dims(),
                got.and_not(&want).unwrap().area() + want.and_not(&got).unwrap().area()
            );
            checked += 1;
        }
        for (k, q) in case["quarter_turns"].as_array().unwrap().iter().enumerate() {
            assert!(
                m.rotate90(k as i32 + 1) == mask(q),
                "quarter turn {}",
                k + 1
            );
            assert!(
                m.rotate90(k as i32 + 1 - 4) == mask(q),
                "quarter turn {} - 4",
                k + 1
            );
        }
    }
    assert_eq!(checked, 4 * 10 * 6);
}

#[test]
fn components_match_opencv() {
    let fx = fixture("components.json");
    let mut checked = 0;
    for case in fx["cases"].as_array().unwrap() {
        let m = mask(&case["mask"]);
        for (key, conn) in [("4", Connectivity::Four), ("8", Connectivity::Eight)] {
            let Some(want) = case["components"].get(key) else {
                continue;
            };
            let c = connected_components(&m, conn);
            assert_eq!(
                c.len() + 1,
                want["n_labels"].as_u64().unwrap() as usize,
                "{key}-conn count"
            );
            assert_eq!(
                c.areas(),
                u64s(&want["areas"]).as_slice(),
                "{key}-conn areas"
            );
            assert_eq!(c.background_area(), want["background"].as_u64().unwrap());
            let boxes: Vec<PixelBox> = want["bboxes"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| {
                    let b = u64s(b);
                    let (x, y, w, h) = (b[0] as u32, b[1] as u32, b[2] as u32, b[3] as u32);
                    PixelBox {
                        x0: x,
                        y0: y,
                        x1: x + w,
                        y1: y + h,
                    }
                })
                .collect();
            assert_eq!(c.bboxes(), boxes.as_slice(), "{key}-conn boxes");
            if want["labels"].is_array() {
                let labels: Vec<u32> = u64s(&want["labels"])
                    .into_iter()
                    .map(|v| v as u32)
                    .collect();
                assert_eq!(c.label_image(), labels, "{key}-conn label image");
            }
            checked += 1;
        }
        for r in case["remove_small_regions"].as_array().unwrap() {
            let mode = match r["mode"].as_str().unwrap() {
                "holes" => RegionMode::Holes,
                _ => RegionMode::Islands,
            };
            let (got, changed) = remove_small_regions(&m, r["thresh"].as_f64().unwrap(), mode);
            assert_eq!(changed, r["changed"].as_bool().unwrap(), "{r:?}");
            assert!(
                got == mask(&r["out"]),
                "remove_small_regions {} {}",
                r["thresh"],
                r["mode"]
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 7 * (2 + 12) + 2);
}

#[test]
fn empty_inputs_give_empty_outputs() {
    let none: Vec<BitMask> = Vec::new();
    assert!(pairwise::iou_matrix(&none).unwrap().is_empty());
    assert!(pairwise::subset_matrix(&none).unwrap().is_empty());
    assert!(pairwise::intersection_matrix(&none).unwrap().is_empty());
    assert!(pairwise::size_subset_filter(&none, 400, 50_000, 0.75)
        .unwrap()
        .is_empty());
    let one = vec![BitMask::new(5, 5)];
    assert!(pairwise::iou_matrix_between(&one, &none)
        .unwrap()
        .is_empty());
    assert!(pairwise::iou_matrix_between(&none, &one)
        .unwrap()
        .is_empty());
    assert_eq!(pairwise::iou_matrix(&one).unwrap(), vec![0.0]);
    let zero = BitMask::new(0, 0);
    assert_eq!(connected_components(&zero, Connectivity::Eight).len(), 0);
    assert!(zero.rotate(33.0, None).unwrap().is_empty());
    assert_eq!(zero.rotate_expand(33.0).unwrap().area(), 0);
}

#[test]
fn size_mismatches_are_errors() {
    let a = vec![BitMask::new(10, 10), BitMask::new(10, 11)];
    let b = vec![BitMask::new(11, 10)];
    let is_mismatch =
        |e: tog_kernels::KernelError| matches!(e, tog_kernels::KernelError::SizeMismatch { .. });
    assert!(is_mismatch(pairwise::iou_matrix(&a).unwrap_err()));
    assert!(is_mismatch(pairwise::subset_matrix(&a).unwrap_err()));
    assert!(is_mismatch(pairwise::intersection_matrix(&a).unwrap_err()));
    assert!(is_mismatch(
        pairwise::iou_matrix_between(&a[..1], &b).unwrap_err()
    ));
    assert!(is_mismatch(
        pairwise::size_subset_filter(&a, 0, 1000, 0.5).unwrap_err()
    ));
    assert!(is_mismatch(a[0].intersection(&b[0]).unwrap_err()));
    assert!(is_mismatch(a[0].iou(&a[1]).unwrap_err()));
    let k = tog_kernels::popcount::scalar();
    assert!(is_mismatch(
        pairwise::intersection_with(&k, &a[0], &b[0]).unwrap_err()
    ));
}

#[test]
fn bad_geometry_is_an_error_not_a_panic() {
    let m = BitMask::from_fn(20, 10, |x, y| (x + y) % 3 == 0);
    assert!(m
        .crop(PixelBox {
            x0: 0,
            y0: 0,
            x1: 21,
            y1: 5
        })
        .is_err());
    assert!(m
        .crop(PixelBox {
            x0: 5,
            y0: 0,
            x1: 4,
            y1: 5
        })
        .is_err());
    assert!(m.crop_rect(usize::MAX, 0, 2, 2).is_err());
    assert!(m.crop_rect(19, 9, 2, 1).is_err());
    assert!(m.pad(usize::MAX, 1, 0, 0).is_err());
    assert!(m.rotate(f64::NAN, None).is_err());
    assert!(m.rotate(10.0, Some((f64::INFINITY, 0.0))).is_err());
    assert!(m.rotate_expand(f64::INFINITY).is_err());
    // Empty crops are fine and empty.
    let e = m
        .crop(PixelBox {
            x0: 3,
            y0: 3,
            x1: 3,
            y1: 7,
        })
        .unwrap();
    assert_eq!((e.dims(), e.area()), ((0, 4), 0));
    // Pasting far outside the canvas gives an empty canvas.
    assert!(m.paste(30, 30, 1000, -1000).is_empty());
    assert!(m.paste(30, 30, i64::MIN, i64::MAX).is_empty());
    assert_eq!(
        m.paste_over(&BitMask::new(4, 4), i64::MAX, i64::MIN).area(),
        0
    );
    // NaN thresholds select nothing.
    assert_eq!(
        remove_small_regions(&m, f64::NAN, RegionMode::Islands),
        (m.clone(), false)
    );
    let kept = pairwise::size_subset_filter(&[m.clone(), m.clone()], 0, 1000, f64::NAN).unwrap();
    assert_eq!(kept, vec![0, 1]);
}
